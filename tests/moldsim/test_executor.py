"""moldsim.executor: every task's result once, whichever executor; a dead process is a
TaskFailed (Ray: after retrying it); a task that raises is not retried."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from moldsim.errors import MoldsimError
from moldsim.executor import ExecutorConfig, Resources, TaskFailed, check_executor, run_tasks


def square_and_threads(x: int) -> tuple[int, str]:
    return x * x, os.environ.get("MOLDSIM_RENDER_THREADS", "")


def pid(_: int) -> int:
    return os.getpid()


def die_once(marker: str, x: int) -> int:
    """Kills its own process the first time it runs (as SIGKILL would), then works."""
    m = Path(marker)
    if not m.exists():
        m.write_text("died")
        os._exit(9)
    return x + 100


def always_die(x: int) -> int:
    os._exit(9)


def raise_and_count(folder: str, x: int) -> int:
    """Records each call, then raises: an error of the task's own."""
    Path(folder, f"call-{os.getpid()}-{len(list(Path(folder).iterdir()))}").write_text("x")
    raise ValueError(f"bad draw {x}")


def test_local_serial_and_pool_return_every_result_once():
    jobs = [(k, (k,)) for k in range(5)]
    before = os.environ.get("MOLDSIM_RENDER_THREADS")
    serial = dict(run_tasks(square_and_threads, jobs, ExecutorConfig(workers=1), Resources(cpus=1)))
    assert serial == {k: (k * k, "1") for k in range(5)}  # --task-cpus holds in this process too
    assert os.environ.get("MOLDSIM_RENDER_THREADS") == before  # and only while a task runs
    pool = dict(run_tasks(square_and_threads, jobs, ExecutorConfig(workers=2), Resources(cpus=3)))
    assert pool == {k: (k * k, "3") for k in range(5)}  # each worker got its thread budget


def test_local_workers_are_replaced_after_max_calls():
    # a fresh pool for every workers * max_calls = 2 jobs: no process outlives its pool
    pids = dict(run_tasks(pid, [(k, (k,)) for k in range(6)], ExecutorConfig(workers=2, max_calls=1)))
    pools = [{pids[k] for k in (2 * j, 2 * j + 1)} for j in range(3)]
    assert not (pools[0] & pools[1] or pools[1] & pools[2] or pools[0] & pools[2])
    assert os.getpid() not in pids.values()


def test_a_pool_past_its_workers_max_calls_finishes_every_task():
    """python/cpython#115634: ProcessPoolExecutor(max_tasks_per_child=2) with a backlog hangs
    once a worker exits at its limit (here: 2 workers, 2 calls each, 11 jobs). Run in a
    child process with a timeout, so that a hang fails the test instead of stalling it."""
    import subprocess
    import sys

    code = ("from moldsim.executor import ExecutorConfig, run_tasks\n"
            "import operator\n"
            "out = dict(run_tasks(operator.neg, [(k, (k,)) for k in range(11)], ExecutorConfig(workers=2, max_calls=2)))\n"
            "assert out == {k: -k for k in range(11)}, out\n"
            "print('ok')\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                         cwd=Path(__file__).resolve().parents[2])
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr


def test_a_dead_local_worker_is_a_task_failed():
    results = dict(run_tasks(always_die, [(k, (k,)) for k in range(2)], ExecutorConfig(workers=2)))
    assert sorted(results) == [0, 1] and all(isinstance(r, TaskFailed) for r in results.values())


def test_unknown_executor_and_address_without_ray_are_one_line():
    with pytest.raises(MoldsimError, match="--executor"):
        check_executor(ExecutorConfig(kind="dask"))
    with pytest.raises(MoldsimError, match="--address"):
        check_executor(ExecutorConfig(kind="local", address="ray://x:10001"))


def test_ray_retries_a_dead_worker_and_does_not_retry_an_error(tmp_path):
    pytest.importorskip("ray", reason="ray is not installed (pip install -e '.[ray]')")
    import sys

    import ray
    from ray import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # Ray's workers cannot import a test module
    ray.init(num_cpus=2, object_store_memory=80 * 1024 ** 2, include_dashboard=False, log_to_driver=False)
    try:
        cfg = ExecutorConfig(kind="ray", workers=2)
        died = dict(run_tasks(die_once, [(0, (str(tmp_path / "marker"), 1))], cfg))
        assert died == {0: 101} and (tmp_path / "marker").read_text() == "died"  # killed, retried, done
        calls = tmp_path / "calls"
        calls.mkdir()
        failed = dict(run_tasks(raise_and_count, [(0, (str(calls), 7))], cfg))
        assert isinstance(failed[0], TaskFailed) and "bad draw 7" in failed[0].message
        assert len(list(calls.iterdir())) == 1  # ran once: an error of its own is not retried
        given_up = dict(run_tasks(always_die, [(0, (1,))], ExecutorConfig(kind="ray", max_retries=1)))
        assert isinstance(given_up[0], TaskFailed)  # a task that always kills its worker ends, too
        with pytest.raises(MoldsimError, match="needs 3 cores, the Ray cluster has 2"):
            next(run_tasks(pid, [(0, (0,))], ExecutorConfig(kind="ray"), Resources(cpus=3)))  # never queued
        with pytest.raises(MoldsimError, match="GiB of memory"):
            next(run_tasks(pid, [(0, (0,))], cfg, Resources(memory_bytes=2 ** 50)))
    finally:
        ray.shutdown()
