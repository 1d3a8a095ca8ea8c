"""Does one long-lived worker slow down or grow when it renders many scenes in a loop?

Mitsuba/Dr.Jit compiles a kernel per distinct scene and keeps caches; a worker that
renders thousands of samples (a Ray worker, a local pool process) could slow down or
leak. This renders ``--samples`` different samples of a scenario in ONE process and
prints, measured in this one run:

- the median time per sample of the first and the last ``--window`` samples, and their
  ratio (> 1.2 would say: recycle workers, e.g. Ray's ``max_calls``), both wall-clock and
  CPU time of the process (all its threads: on a shared machine the CPU time is the figure
  that other jobs' load does not inflate);
- the resident memory (RSS, MiB) after the first window and after the last sample, and
  the growth per sample;
- the first sample's time (it pays the JIT compile: what recycling a worker would cost);
- two controls, since samples differ (marker count, scene): the long-lived process
  renders samples 1..window again at the end (same samples, late in its life), and a
  FRESH process renders the last window's samples (after one warm-up sample): the ratio
  long-lived / fresh on the same samples is the measurement; the rest is the samples.

Usage: ``python benchmarks/bench_jit_loop.py [SCENARIO] [--samples 60] [--window 10] [--set KEY=VALUE ...]``
"""

from __future__ import annotations

import argparse
import resource
import statistics
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def rss_mib() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenario", nargs="?", default=str(REPO / "scenes/default.yaml"))
    ap.add_argument("--samples", type=int, default=60)
    ap.add_argument("--window", type=int, default=10)
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()

    from simgen.pipeline import render_sample
    from simgen.render import select_variant
    from simgen.scenario import load_scenario, parse_overrides

    sc = load_scenario(args.scenario, parse_overrides(args.overrides))
    print(f"scenario {sc.name} ({args.scenario}, --set {args.overrides}), variant "
          f"{select_variant(sc.fixed().render.variant)}, {args.samples} samples in one process")
    times, cpu, rss = [], [], []
    for i in range(args.samples):
        t0, c0 = time.perf_counter(), time.process_time()
        render_sample(sc, i, sc.seed)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        rss.append(rss_mib())
        if i % 10 == 0:
            print(f"  sample {i}: {times[-1]:.2f} s wall, {cpu[-1]:.2f} s CPU, RSS {rss[-1]:.0f} MiB", flush=True)
    w = args.window
    again = []
    for i in range(1, w + 1):
        c0 = time.process_time()
        render_sample(sc, i, sc.seed)
        again.append(time.process_time() - c0)
    last_idx = list(range(args.samples - w, args.samples))
    fresh = _fresh_cpu(args, last_idx)
    print(f"first sample (JIT compile): {times[0]:.2f} s wall, {cpu[0]:.2f} s CPU")
    for name, t in (("wall", times), ("CPU", cpu)):
        first, last = statistics.median(t[1:w + 1]), statistics.median(t[-w:])
        print(f"median {name} s/sample, samples 1..{w}: {first:.3f}; last {w}: {last:.3f}; "
              f"ratio last/first {last / first:.3f}")
    early = statistics.median(cpu[1:w + 1])
    print(f"same samples 1..{w}, CPU s: first time {early:.3f}, again after {args.samples} samples "
          f"{statistics.median(again):.3f}, ratio {statistics.median(again) / early:.3f}")
    print(f"same last {w} samples, CPU s: long-lived process {statistics.median(cpu[-w:]):.3f}, fresh process "
          f"{statistics.median(fresh):.3f}, ratio {statistics.median(cpu[-w:]) / statistics.median(fresh):.3f}")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"RSS after sample {w}: {rss[w]:.0f} MiB; after the last: {rss[-1]:.0f} MiB; growth "
          f"{(rss[-1] - rss[w]) / (len(rss) - 1 - w):.2f} MiB/sample; peak {peak:.0f} MiB")


def _fresh_cpu(args, indices: list[int]) -> list[float]:
    """CPU seconds of ``indices`` rendered by a fresh process (after one warm-up sample)."""
    import json
    import subprocess
    import sys

    code = ("import json, sys, time\nfrom simgen.pipeline import render_sample\n"
            "from simgen.scenario import load_scenario, parse_overrides\n"
            f"sc = load_scenario({args.scenario!r}, parse_overrides({args.overrides!r}))\n"
            f"render_sample(sc, {indices[0]}, sc.seed)\nout = []\n"
            f"for i in {indices!r}:\n    c0 = time.process_time(); render_sample(sc, i, sc.seed)\n"
            "    out.append(time.process_time() - c0)\nprint(json.dumps(out))\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                       env={**__import__("os").environ, "PYTHONPATH": str(REPO)})
    return json.loads(p.stdout.strip().splitlines()[-1])


if __name__ == "__main__":
    main()
