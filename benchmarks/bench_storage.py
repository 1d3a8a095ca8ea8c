"""Bytes per sample in the full and the compact layout, from ONE render written both ways.

Renders sample ``--index`` of a scenario once (default ``scenes/paper.yaml``: full
resolution, 10-frame bursts), writes it with ``layout="full"`` and ``layout="compact"``,
and prints each file's size, the totals and their ratio, the time to regenerate the burst
on read (:func:`simgen.storage.read_frames`) against reading the full layout's PNGs, and
whether the regenerated frames are the full write's (they must be). Also the process's
peak memory (VmHWM), the figure a Ray task declares (:func:`simgen.pipeline.sample_memory_bytes`).

Usage: ``python benchmarks/bench_storage.py [SCENARIO] [--index 0] [--set KEY=VALUE ...]``
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def _hwm_mib() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenario", nargs="?", default=str(REPO / "scenes/paper.yaml"))
    ap.add_argument("--index", type=int, default=0)
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()

    from simgen.pipeline import render_sample, sample_memory_bytes, write_sample
    from simgen.scenario import load_scenario, parse_overrides
    from simgen.storage import read_frames

    sc = load_scenario(args.scenario, parse_overrides(args.overrides))
    t0 = time.perf_counter()
    res = render_sample(sc, args.index, sc.seed)
    t_render = time.perf_counter() - t0
    tmp = Path(tempfile.mkdtemp(prefix="moldsim-bench-storage-"))
    try:
        sizes = {}
        for layout in ("full", "compact"):
            d = tmp / layout
            d.mkdir()
            write_sample(res, sc, d, layout)
            sample = d / f"{args.index:06d}"
            sizes[layout] = {str(p.relative_to(sample)): p.stat().st_size for p in sorted(sample.rglob("*"))
                             if p.is_file()}
        h, w = res.frames.shape[1:]
        print(f"{args.scenario} {args.overrides}, sample {args.index}: {w}x{h} px, burst {len(res.frames)}, "
              f"render + sensor + truth {t_render:.1f} s; peak memory {_hwm_mib():.0f} MiB "
              f"(a Ray task declares {sample_memory_bytes(res.scene) / 2**20:.0f} MiB)")
        for layout, files in sizes.items():
            burst = sum(v for k, v in files.items() if k.startswith("burst/"))
            listing = ", ".join(f"{k} {v / 1e6:.1f}" for k, v in files.items() if not k.startswith("burst/"))
            print(f"  {layout:8s} {sum(files.values()) / 1e6:8.1f} MB: {listing}"
                  + (f", burst/ {burst / 1e6:.1f} ({len(res.frames) - 1} frames)" if burst else "") + " (MB)")
        print(f"  compact / full: {sum(sizes['compact'].values()) / sum(sizes['full'].values()):.3f}")
        sample = f"{args.index:06d}"
        t0 = time.perf_counter()
        full = read_frames(tmp / "full" / sample)
        t_full = time.perf_counter() - t0
        t0 = time.perf_counter()
        compact = read_frames(tmp / "compact" / sample)
        t_compact = time.perf_counter() - t0
        print(f"  reading the burst: full (PNG decode) {t_full:.2f} s, compact (regenerated) {t_compact:.2f} s; "
              f"identical frames: {'yes' if np.array_equal(full, compact) else 'NO'}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
