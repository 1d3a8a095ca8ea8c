"""Where the work runs: a local process pool (the default) or Ray (a local instance or a cluster).

One entry point, :func:`run_tasks`, for every command that fans out independent jobs
(``generate``'s samples, ``sweep``'s points' samples, ``experiment``'s views)::

    from moldsim.executor import ExecutorConfig, Resources, run_tasks, TaskFailed

    cfg = ExecutorConfig(kind="ray", workers=4, address=None)
    for key, result in run_tasks(job, [(key, args), ...], cfg, Resources(cpus=2, memory_bytes=4e9)):
        ...  # results arrive as tasks finish (in any order); a TaskFailed when the task itself died

Contract of ``job``: a module-level (picklable) function that catches its own errors and
returns them as a value (a sample failing for a reason of its own is data, not a crash),
so that what reaches :class:`TaskFailed` is only a task whose *process* died (SIGKILL, OOM
killer, a segfault). Ray retries those (``max_retries``, on any node) and then reports
them; the local pool reports them at once (a dead process breaks the whole pool: the
remaining tasks are reported failed too, and ``--resume`` redoes them).

Only the caller (the driver) writes shared records such as a manifest: jobs write their
own outputs atomically and return what the driver records.

Interruption (Ctrl-C, SIGTERM turned into KeyboardInterrupt): the generator cancels
what is queued, stops what runs (local: the pool's processes are terminated; Ray: the
tasks are cancelled with ``force=True``), shuts a Ray instance it started down, and
re-raises, so that the driver's ``finally`` / the CLI can say "interrupted".

Why hand-written: concurrent.futures and Ray each do the scheduling; this module only
gives both the same generator interface, the same thread budget per task and the same
failure semantics, so that the outputs are byte-identical whichever runs them.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from multiprocessing import get_context

from moldsim.errors import MoldsimError

EXECUTORS = ("local", "ray")
#: Samples per worker process before it is replaced. Measured (benchmarks/bench_jit_loop.py,
#: docs/scale_out.md): a long-lived worker renders no slower (CPU time within the +-20 % noise
#: of its controls over 60 samples), but its memory grows 1.7-2.3 MiB per sample without levelling
#: off (Dr.Jit's kernel and allocation caches), which over thousands of samples would outgrow the
#: memory a task declares. 100 bounds the growth to ~0.2 GiB (inside the 25 % margin of
#: simgen.pipeline.sample_memory_bytes) for one JIT warm-up (a few seconds) per 100 samples.
MAX_CALLS = 100
#: Ray's object store of a local instance: the tasks return small dicts, the scenario is
#: shipped once; Ray's minimum is 75 MiB.
LOCAL_OBJECT_STORE_BYTES = 100 * 1024 ** 2


@dataclass(frozen=True)
class Resources:
    """What one task needs: CPU cores (its render threads) and peak memory in bytes.

    Ray packs tasks on nodes by both (a node with 64 GB and 32 cores runs at most
    ``64 GB / memory_bytes`` full-resolution samples at once, whatever its core count)."""

    cpus: int = 1
    memory_bytes: int | None = None


@dataclass(frozen=True)
class ExecutorConfig:
    """``kind``: "local" or "ray"; ``workers``: tasks running at once (Ray: tasks in
    flight; on a cluster pass as many as it can run); ``address``: a Ray cluster to join
    (``ray://head:10001`` or ``auto``), None = start a local instance for this command
    and stop it after; ``max_retries``: Ray retries of a task whose worker process died;
    ``max_calls``: tasks per worker process before it is replaced (Ray's ``max_calls``;
    locally a fresh pool every ``workers * max_calls`` tasks; 0 = never; default
    :data:`MAX_CALLS`);
    ``ray_init``: extra ``ray.init`` keyword arguments."""

    kind: str = "local"
    workers: int = 1
    address: str | None = None
    max_retries: int = 3
    max_calls: int = MAX_CALLS
    ray_init: dict = field(default_factory=dict)


@dataclass(frozen=True)
class TaskFailed:
    """A task whose process died (after Ray's retries); ``message`` says how."""

    message: str


def threads_per_task(workers: int) -> int:
    """The render threads of one task when ``workers`` tasks share this machine's cores."""
    return max(1, (os.cpu_count() or 1) // max(1, workers))


def check_executor(cfg: ExecutorConfig) -> None:
    """One-line errors before any work: an unknown executor, Ray not installed."""
    if cfg.kind not in EXECUTORS:
        raise MoldsimError(f"--executor: must be one of {', '.join(EXECUTORS)}, got {cfg.kind!r}")
    if cfg.kind == "local" and cfg.address:
        raise MoldsimError("--address: only with --executor ray")
    if cfg.kind == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise MoldsimError("--executor ray: Ray is not installed; pip install -e '.[ray]'") from None


#: the environment variables that carry a task's thread budget (simgen.render, simgen.sensor)
THREAD_ENV = ("MOLDSIM_RENDER_THREADS", "MOLDSIM_SENSOR_THREADS")


def _set_threads(cpus: int) -> None:
    for key in THREAD_ENV:
        os.environ[key] = str(cpus)


def _local_worker_init(cpus: int) -> None:
    """A pool process: its thread budget; Ctrl-C is the driver's to handle (it terminates
    the pool), so a worker does not die with a traceback of its own."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _set_threads(cpus)


def _call(fn: Callable, cpus: int, args: tuple):
    """A task's body on a worker (local or Ray): its thread budget, then the job."""
    _set_threads(cpus)
    return fn(*args)


def _call_here(fn: Callable, cpus: int, args: tuple):
    """A task in this process, with its thread budget (``--task-cpus``) for its duration."""
    saved = {k: os.environ.get(k) for k in THREAD_ENV}
    _set_threads(cpus)
    try:
        return fn(*args)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def run_tasks(fn: Callable, jobs: Iterable[tuple[object, tuple]], cfg: ExecutorConfig,
              resources: Resources = Resources()) -> Iterator[tuple[object, object]]:
    """Run ``fn(*args)`` for every ``(key, args)`` of ``jobs``; yield ``(key, result)`` as
    each finishes (``result`` is ``fn``'s return value or a :class:`TaskFailed`)."""
    check_executor(cfg)
    jobs = list(jobs)
    if not jobs:
        return
    if cfg.kind == "ray":
        yield from _run_ray(fn, jobs, cfg, resources)
    elif cfg.workers <= 1 or len(jobs) == 1:
        for key, args in jobs:  # in this process: no start-up cost, and a debugger sees it
            yield key, _call_here(fn, resources.cpus, args)
    else:
        yield from _run_local(fn, jobs, cfg, resources)


def _run_local(fn, jobs, cfg: ExecutorConfig, resources: Resources):
    """The jobs on local worker processes, each process recycled after about
    ``cfg.max_calls`` tasks.

    Recycling is done here, by a fresh pool for every ``workers * max_calls`` jobs, not by
    ``ProcessPoolExecutor(max_tasks_per_child=...)``: on CPython 3.11 to 3.15.0b3 a pool
    whose worker exits at that limit can stop scheduling the queued tasks for good
    (python/cpython#115634; here ``moldsim generate --workers 2`` hung after sample 200 of
    300). The cost is one task's time at each pool's end, where a worker may idle."""
    per_pool = cfg.workers * cfg.max_calls if cfg.max_calls else len(jobs)
    for start in range(0, len(jobs), per_pool):
        yield from _run_pool(fn, jobs[start:start + per_pool], cfg, resources)


def _run_pool(fn, jobs, cfg: ExecutorConfig, resources: Resources):
    from concurrent.futures.process import BrokenProcessPool

    cpus = resources.cpus
    pool = ProcessPoolExecutor(max_workers=cfg.workers, mp_context=get_context("spawn"),
                               initializer=_local_worker_init, initargs=(cpus,))
    futures = {pool.submit(_call, fn, cpus, args): key for key, args in jobs}
    try:
        pending = set(futures)
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                try:
                    result = fut.result()
                except BrokenProcessPool as exc:
                    result = TaskFailed(f"worker process died ({exc})")
                yield futures[fut], result
        pool.shutdown(wait=True)
    except BaseException:  # Ctrl-C, or the consumer stopped: stop the workers, keep nothing running
        for p in list(getattr(pool, "_processes", {}).values()):
            p.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        raise


def check_resources(cfg: ExecutorConfig, resources: Resources) -> None:
    """One line if a connected Ray cluster has fewer cores or less memory in all than one task
    needs (Ray would queue it forever, waiting for a node that can run it)."""
    if cfg.kind != "ray":
        return
    import ray

    if not ray.is_initialized():
        return
    have = ray.cluster_resources()
    if resources.cpus > have.get("CPU", 0):
        raise MoldsimError(f"--task-cpus {resources.cpus}: a task needs {resources.cpus} cores, the Ray cluster "
                           f"has {have.get('CPU', 0):g} in all")
    if (resources.memory_bytes or 0) > have.get("memory", float("inf")):
        raise MoldsimError(f"a task needs {resources.memory_bytes / 2**30:.1f} GiB of memory (the scenario's "
                           f"resolution), the Ray cluster has {have['memory'] / 2**30:.1f} GiB in all")


@contextlib.contextmanager
def session(cfg: ExecutorConfig, resources: Resources = Resources()):
    """Keep one Ray connection (or local instance) for several :func:`run_tasks` calls
    (a sweep's points, an experiment's views); a no-op for the local executor. Without it
    each ``run_tasks`` call starts and stops its own (~6 s here)."""
    started = cfg.kind == "ray" and _ray_start(cfg, resources)
    try:
        yield
    finally:
        if started:
            import ray

            ray.shutdown()


def _ray_start(cfg: ExecutorConfig, resources: Resources) -> bool:
    """Connect to ``cfg.address`` or start a local instance, unless connected; True if it did."""
    import logging

    import ray

    if ray.is_initialized():
        return False
    kwargs = {"include_dashboard": False, "log_to_driver": False, "logging_level": logging.WARNING, **cfg.ray_init}
    if cfg.address:
        try:
            ray.init(address=cfg.address, **kwargs)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            first = (str(exc).strip().splitlines() or [""])[0]
            raise MoldsimError(f"--address {cfg.address}: cannot join the Ray cluster ({first})") from None
    else:  # a local instance for this command: this machine's cores (tasks need them), a small object store
        kwargs.setdefault("num_cpus", max(os.cpu_count() or 1, resources.cpus))
        kwargs.setdefault("object_store_memory", LOCAL_OBJECT_STORE_BYTES)
        ray.init(**kwargs)
    return True


def _run_ray(fn, jobs, cfg: ExecutorConfig, resources: Resources):
    import ray

    started = _ray_start(cfg, resources)
    try:
        check_resources(cfg, resources)
    except MoldsimError:
        if started:
            ray.shutdown()
        raise
    options = {"num_cpus": resources.cpus, "max_retries": cfg.max_retries, "retry_exceptions": False}
    if resources.memory_bytes:
        options["memory"] = int(resources.memory_bytes)
    if cfg.max_calls:
        options["max_calls"] = cfg.max_calls
    remote = ray.remote(**options)(_ray_sample)  # max_calls is an option of ray.remote only
    fn_ref = ray.put(fn)
    in_flight: dict = {}
    queue = list(reversed(jobs))
    window = max(1, cfg.workers)
    try:
        while queue or in_flight:
            while queue and len(in_flight) < window:  # a bounded window: 20 000 tasks need no 20 000 refs
                key, args = queue.pop()
                in_flight[remote.remote(fn_ref, resources.cpus, args)] = key
            done, _ = ray.wait(list(in_flight), num_returns=1)
            for ref in done:
                key = in_flight.pop(ref)
                try:
                    result = ray.get(ref)
                except ray.exceptions.RayError as exc:  # the worker died max_retries + 1 times, or the job raised
                    result = TaskFailed(_ray_message(exc))
                yield key, result
    except BaseException:
        for ref in in_flight:
            ray.cancel(ref, force=True)
        raise
    finally:
        if started:
            ray.shutdown()


def _ray_message(exc) -> str:
    """One line: the job's own exception (a RayTaskError's cause), else Ray's first line."""
    cause = getattr(exc, "cause", None)
    if not isinstance(cause, BaseException):
        cause = exc
    lines = str(cause).strip().splitlines()
    return f"{type(cause).__name__}: {lines[0] if lines else ''}"


def _ray_sample(fn_ref, cpus: int, args):
    """The Ray task (its name shows in the worker's process title: ``ray::_ray_sample``)."""
    return _call(fn_ref, cpus, args)
