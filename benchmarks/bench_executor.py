"""Samples per minute under both executors, 1 and 2 workers, side by side in one run.

Runs ``moldsim generate SCENARIO --count N`` as a user does (a fresh process each, the
same seed) with ``--executor local`` and ``--executor ray`` and ``--workers 1`` and ``2``,
interleaved (local 1, ray 1, local 2, ray 2, ... for ``--repeats``) so that the shared
machine's load drifts alike on all, and prints:

- samples/min of each configuration (median over repeats);
- Ray's overhead per sample against the local executor with the same workers: the
  whole command, and without the start and stop of Ray's local instance (measured
  apart, in its own process: ``ray.init`` + ``ray.shutdown``), which a long run pays
  once (goal <= 5 %);
- whether the four datasets are byte-identical (they must be).

Usage: ``python benchmarks/bench_executor.py [SCENARIO] [--samples 4] [--repeats 1] [--set KEY=VALUE ...]``
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CONFIGS = [("local", 1), ("ray", 1), ("local", 2), ("ray", 2)]
RAY_START = ("import time, logging; t = time.perf_counter(); import ray; "
             "ray.init(num_cpus=os.cpu_count(), object_store_memory=100 * 1024 ** 2, include_dashboard=False, "
             "logging_level=logging.WARNING); ray.shutdown(); print(time.perf_counter() - t)")


def _bytes(out: Path) -> dict:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*"))
            if p.is_file() and p.name not in ("run_args.json", ".moldsim.lock")}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenario", nargs="?", default=str(REPO / "scenes/default.yaml"))
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    tmp = Path(tempfile.mkdtemp(prefix="moldsim-bench-executor-"))
    sets = [a for kv in args.overrides for a in ("--set", kv)]
    print(f"{args.scenario} {sets}, {args.samples} samples per run, {os.cpu_count()} cores, "
          f"{args.repeats} repeat(s)", flush=True)
    times = {c: [] for c in CONFIGS}
    starts = []
    try:
        for r in range(args.repeats):
            starts.append(float(subprocess.run([sys.executable, "-c", "import os; " + RAY_START], env=env,
                                               capture_output=True, text=True, check=True).stdout.split()[-1]))
            for kind, workers in CONFIGS:
                out = tmp / f"{kind}{workers}-{r}"
                t0 = time.perf_counter()
                p = subprocess.run([sys.executable, "-m", "moldsim", "generate", args.scenario, "--count",
                                    str(args.samples), "--seed", "0", "--out", str(out), "--executor", kind,
                                    "--workers", str(workers), "--no-progress", *sets],
                                   env=env, capture_output=True, text=True)
                times[(kind, workers)].append(time.perf_counter() - t0)
                if p.returncode:
                    sys.exit(f"{kind} {workers}: {p.stderr}")
                print(f"  {kind:5s} x{workers}: {times[(kind, workers)][-1]:.1f} s", flush=True)
        ref = _bytes(tmp / "local1-0")
        same = all(_bytes(tmp / f"{k}{w}-{r}") == ref for k, w in CONFIGS for r in range(args.repeats))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    n = args.samples
    start = statistics.median(starts)
    print(f"\nRay local instance start + stop: {start:.1f} s (median of {len(starts)})")
    print(f"{'executor':10s}{'workers':>8s}{'s/run':>9s}{'samples/min':>13s}")
    for kind, workers in CONFIGS:
        t = statistics.median(times[(kind, workers)])
        print(f"{kind:10s}{workers:8d}{t:9.1f}{60 * n / t:13.2f}")
    for workers in (1, 2):
        loc, ray = statistics.median(times[("local", workers)]), statistics.median(times[("ray", workers)])
        print(f"Ray overhead, {workers} worker(s): {(ray - loc) / n:+.2f} s/sample = {(ray - loc) / loc:+.1%} "
              f"(whole command); without Ray's start/stop {(ray - start - loc) / n:+.2f} s/sample = "
              f"{(ray - start - loc) / loc:+.1%} (goal <= 5 %)")
    print(f"byte-identical datasets (all {len(CONFIGS) * args.repeats} runs): {'yes' if same else 'NO'}")


if __name__ == "__main__":
    main()
