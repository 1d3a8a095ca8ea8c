"""False positives of a trained detector on the real captures (which hold no markers).

Usage: ``python benchmarks/bench_real_captures.py MODEL.pt [--captures DIR] [--threshold 0.5]``
Prints, per capture, the detections above the score threshold (goal: none) and the
highest score seen, with the inference time.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def report_false_positives(model, meta, captures, threshold: float = 0.5, tta: bool = False) -> int:
    """Print, per real capture in ``captures``, the detections >= ``threshold``, the highest
    score and the time; return the total (goal: 0). Also used by bench_paper_map.py."""
    from detector.capture import read_capture
    from detector.infer import box_centre, detect_capture

    camera = ROOT / "assets" / "cameras" / "bfs-u3-51s5p-c.yaml"
    total = 0
    for path in sorted(Path(captures).glob("*_IMX250MZR.png")):
        t0 = time.perf_counter()
        dets = detect_capture(model, meta, read_capture(path, camera), 1, 0.0, box_centre, tta=tta)
        dt = time.perf_counter() - t0
        above = [d for d in dets if d["score"] >= threshold]
        total += len(above)
        best = max((d["score"] for d in dets), default=0.0)
        print(f"{path.name}: {len(above)} detection(s) >= {threshold} (highest score {best:.3f}), {dt:.2f} s")
    print(f"total false positives{' (mirror TTA)' if tta else ''}: {total} on the real captures (goal: 0)")
    return total


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model")
    ap.add_argument("--captures", default=str(ROOT.parent / "shared" / "real-captures"))
    ap.add_argument("--threshold", type=float, default=0.5)
    args = ap.parse_args()
    from detector.model import load_checkpoint

    model, meta = load_checkpoint(args.model)
    report_false_positives(model, meta, args.captures, args.threshold)


if __name__ == "__main__":
    main()
