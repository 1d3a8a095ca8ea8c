"""Writing outputs safely: check the destination before the work, write atomically, and
one writer per dataset folder.

- :func:`check_out_folder` / :func:`check_out_file`: one-line errors for an output that
  cannot be written, checked before any work and without creating anything.
- :func:`atomic_path`: a temporary name in the destination's folder, renamed into place
  only when the write succeeded (a failure, a full disk included, leaves nothing).
- :func:`staged_folder`: the same for a folder of outputs (files appear only when all of
  them were written).
- :class:`FolderLock`: an OS-level lock (``fcntl.flock``) on a folder for its one writer;
  the kernel drops it when its process ends, however it ends (SIGKILL included);
  :func:`check_unlocked` tells a reader whether a writer is at work.
"""

from __future__ import annotations

import contextlib
import datetime
import fcntl
import os
import shutil
import socket
import tempfile
from pathlib import Path

from moldsim.errors import MoldsimError

LOCK_NAME = ".moldsim.lock"


def _nearest_existing(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_out_folder(path: str | Path) -> None:
    """``path`` is a folder that exists and can be written, or that can be created."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise MoldsimError(f"{path}: exists and is not a folder")
    base = _nearest_existing(path)
    if not base.is_dir():
        raise MoldsimError(f"{path}: cannot write there ({base} is not a folder)")
    if base == path.absolute():
        try:  # a real write: os.access is wrong on read-only mounts seen through some layers
            fd, probe = tempfile.mkstemp(dir=path, prefix=".write-test-")
            os.close(fd)
            os.unlink(probe)
        except OSError as exc:
            raise MoldsimError(f"{path}: cannot write there ({exc.strerror})") from None
    elif not os.access(base, os.W_OK | os.X_OK):
        raise MoldsimError(f"{path}: cannot write there (no permission to create it in {base})")


def check_out_file(path: str | Path) -> None:
    """``path`` can be written as a file: not a folder, its folder writable or creatable."""
    path = Path(path)
    if path.is_dir():
        raise MoldsimError(f"{path}: is a folder; give a file name")
    check_out_folder(path.absolute().parent)


@contextlib.contextmanager
def atomic_path(path: str | Path):
    """Yield a temporary path next to ``path`` (same suffix, so writers that go by the
    extension work); it replaces ``path`` when the block succeeds and is removed when it
    fails. An ``OSError`` (e.g. a full disk) becomes a one-line :class:`MoldsimError`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}")
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_umask())
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except OSError as exc:
        raise MoldsimError(f"{path}: cannot write ({exc.strerror or exc}); nothing was written") from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_text_atomic(path: str | Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def atomic_leftovers(folder: str | Path, names) -> list[tuple[Path, str | None]]:
    """The temporary files that :func:`atomic_path` (for ``folder / NAME``, each of
    ``names``) and :func:`check_out_folder`'s write probe leave behind when their process
    is SIGKILLed mid-write (the kill skips their clean-up), each as ``(path, NAME)``, NAME
    None for the probe. A writer holding the folder's :class:`FolderLock` may delete them:
    no other writer can be at work."""
    folder = Path(folder)
    found = {p: None for p in folder.glob(".write-test-*")}
    for name in names:
        stem, suffix = Path(name).stem, Path(name).suffix
        found.update((p, name) for p in folder.glob(f".{stem}.*.tmp{suffix}"))
    return sorted((p, name) for p, name in found.items() if p.is_file())


def remove_dead_writers_folders(parent: str | Path) -> list[Path]:
    """Remove the hidden folders that :func:`published_folder` left in ``parent`` for
    processes that are gone (``.NAME.tmp-PID`` with no process PID on this machine: killed
    mid-write); a live PID's folder may be another run at work and is kept. Returns the
    folders removed. For folders no lock protects (an experiment's views); a writer holding
    a :class:`FolderLock` may remove every such folder."""
    removed = []
    for d in sorted(Path(parent).glob(".*.tmp-*")):
        pid = d.name.rsplit("-", 1)[-1]
        if not (d.is_dir() and pid.isdigit()) or _alive(int(pid)):
            continue
        shutil.rmtree(d, ignore_errors=True)
        removed.append(d)
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


@contextlib.contextmanager
def published_folder(final: str | Path):
    """Yield a hidden temporary folder beside ``final`` (``.NAME.tmp-PID``, which a resume
    sweeps away when a killed run leaves it); when the block succeeds it becomes ``final``
    in one rename, or is dropped when ``final`` already exists (an earlier complete copy
    is kept: a resume never redoes work); when it fails it is removed."""
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.parent / f".{final.name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        yield tmp
        if final.exists():
            shutil.rmtree(tmp)
        else:
            os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


@contextlib.contextmanager
def staged_folder(out: str | Path):
    """Yield a hidden staging folder inside ``out``; when the block succeeds its files are
    moved into ``out`` (each with an atomic rename); when it fails they are removed, and
    so is ``out`` if this call created it and it is empty."""
    out = Path(out)
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(dir=out, prefix=".staging-"))
    try:
        yield stage
        for src in sorted(p for p in stage.rglob("*") if p.is_file()):
            dst = out / src.relative_to(stage)
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, dst)
    except OSError as exc:
        raise MoldsimError(f"{out}: cannot write ({exc.strerror or exc}); nothing was written") from None
    finally:
        shutil.rmtree(stage, ignore_errors=True)
        if created and out.is_dir() and not any(out.iterdir()):
            out.rmdir()


class FolderLock:
    """Exclusive ``flock`` on ``folder/.moldsim.lock`` for one writer of a folder.

    The holder writes who it is (what, pid, host, start time) into the lock file, so that
    a refused process can say who holds it."""

    def __init__(self, folder: str | Path, what: str):
        self.folder, self.what = Path(folder), what
        self.fd: int | None = None

    def __enter__(self) -> "FolderLock":
        self.fd = _try_lock(self.folder, os.O_RDWR | os.O_CREAT, fcntl.LOCK_EX)
        os.ftruncate(self.fd, 0)
        now = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
        os.write(self.fd, f"moldsim {self.what} (pid {os.getpid()} on {socket.gethostname()}, since {now})\n".encode())
        return self

    def __exit__(self, *exc) -> None:
        if self.fd is not None:
            os.close(self.fd)  # closing the last descriptor releases the lock
            self.fd = None


def check_unlocked(folder: str | Path) -> None:
    """One-line error if a writer holds ``folder``'s lock (creates nothing, holds nothing)."""
    if (Path(folder) / LOCK_NAME).exists():
        os.close(_try_lock(Path(folder), os.O_RDONLY, fcntl.LOCK_SH))


def _try_lock(folder: Path, flags: int, kind: int) -> int:
    path = folder / LOCK_NAME
    fd = os.open(path, flags, 0o666)
    try:
        fcntl.flock(fd, kind | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        holder = path.read_text(errors="replace").strip() or "another process"
        raise MoldsimError(f"{folder}: in use by {holder}; wait for it to finish (the lock goes when that "
                           "process ends), or use another folder") from None
    return fd


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
