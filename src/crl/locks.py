"""One writer per artifact folder: an exclusive ``flock`` on ``<folder>/.crl-lock`` while a stage writes.

A second ``crl`` command writing the same folder is refused before it touches anything else (it
would otherwise delete the first one's partial files or interleave its checkpoints). The lock
belongs to the open file, so the kernel drops it when the process ends in any way, ``kill -9``
included, and a stale lock file never blocks a rerun. The file itself is left in place:
deleting it would let a third process lock a fresh file while the second still holds the old one.

On NFS, Linux emulates ``flock`` with POSIX byte-range locks that the server arbitrates (NFSv4, or
NFSv3 with lockd), so writers on different clients exclude each other; on a mount with ``nolock``
or ``local_lock=flock`` the lock only excludes writers on the same machine.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import stat
import sys
from collections.abc import Callable
from pathlib import Path

from crl.errors import UserError

LOCK_NAME = ".crl-lock"
READ_ONLY_ERRORS = (errno.EROFS, errno.EACCES, errno.EPERM)


def lock_path(folder: str | Path) -> Path:
    return Path(folder) / LOCK_NAME


def is_secondary_rank() -> bool:
    """True in the worker processes of a distributed launch (DDP ranks > 0), which write nothing of their own."""
    return any(os.environ.get(name, "0") not in ("", "0") for name in ("RANK", "LOCAL_RANK", "NODE_RANK"))


def check_lock_file(folder: str | Path) -> None:
    """A lock file crl did not make (a symbolic or hard link to a user's file, a FIFO) is refused, never followed:
    crl would otherwise write its pid into the user's file, or hang opening a FIFO. A folder there stays an OS error
    (exit 1)."""
    path = lock_path(folder)
    try:
        found = os.lstat(path)
    except OSError:  # none yet (or unreadable: the open that follows says so)
        return
    mode = found.st_mode
    if stat.S_ISDIR(mode):  # the open that follows fails, an OS error
        return
    kind = ("a symbolic link" if stat.S_ISLNK(mode) else "not a regular file" if not stat.S_ISREG(mode)
            else f"a hard link ({found.st_nlink} names for one file)" if found.st_nlink > 1 else "")
    if kind:
        raise UserError(f"{str(path)!r} is {kind}: crl keeps its own lock file there and follows no link; "
                        "remove it and run again")


def lock_holder(folder: str | Path) -> str | None:
    """Who writes ``folder`` now (``pid N: crl collect``), or None; for readers, which take no lock.

    It asks for a shared lock and lets go at once: a writer starting in that instant is refused as
    if the folder were busy.
    """
    check_lock_file(folder)
    return _probe(lock_path(folder))


def _probe(path: Path) -> str | None:
    """What the lock file at ``path`` says of its holder while one holds it, else None (none there either)."""
    try:
        handle = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError:  # no lock file: nobody has written there since locks exist
        return None
    try:
        fcntl.flock(handle, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return os.pread(handle, 200, 0).decode(errors="replace").strip() or "unknown"
    except OSError:
        return None
    finally:
        os.close(handle)  # releases a lock it got
    return None


_STUDIES: list[Path] = []
"""The study folders whose stages this process is running (``writing_for``)."""


@contextlib.contextmanager
def writing_for(study: str | Path):
    """For a study's stage: the study's own lock, held by ``crl reproduce`` above the stage's folder, lets it write."""
    _STUDIES.append(Path(study).resolve())
    try:
        yield
    finally:
        _STUDIES.pop()


def enclosing_writer(folder: str | Path) -> tuple[Path, str] | None:
    """The nearest folder above ``folder`` whose writer lock another process holds (a running study: its stages
    write inside it, and nothing else may), with who holds it; None where there is none, or it is the study
    whose stage this is (``writing_for``)."""
    for parent in Path(folder).resolve().parents:
        if parent in _STUDIES:
            return None
        holder = _held_by_another(parent)
        if holder is not None:
            return parent, holder
    return None


def _held_by_another(folder: Path) -> str | None:
    """Who holds ``folder``'s lock, unless it is this process or the lock file is not crl's kind (never followed)."""
    path = lock_path(folder)
    try:
        if not stat.S_ISREG(os.lstat(path).st_mode):
            return None
    except OSError:
        return None
    holder = _probe(path)
    return None if holder is None or holder.startswith(f"pid {os.getpid()}:") else holder


@contextlib.contextmanager
def folder_lock(folder: str | Path, what: str, allow_read_only: bool = False):
    """Hold ``folder``'s writer lock for the block (creating the folder); yields whether it is writable.

    With ``allow_read_only`` a folder on read-only media yields False instead of failing, so the
    caller can still check that there is nothing left to write.
    """
    if not str(folder).strip():  # Path("") is the current directory
        raise UserError(f"the {what} is empty; give a folder, e.g. --out runs/NAME")
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise UserError(f"{what} {str(folder)!r} is a file; give a folder")
    check_lock_file(folder)
    enclosing = enclosing_writer(folder)
    if enclosing is not None:
        raise UserError(f"{what} {str(folder)!r} is inside {str(enclosing[0])!r}, which another crl process is writing "
                        f"({enclosing[1]}); wait for it to finish, or choose a folder outside it")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        handle = os.open(lock_path(folder), os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK, 0o644)
    except OSError as error:
        if error.errno in READ_ONLY_ERRORS and allow_read_only and folder.is_dir():
            yield False
            return
        # The machine refused, not the input (a read-only --out, a lock file that is a folder): exit 1. Where the
        # lock file is there, it is what can't be written, not the folder.
        target = f"{what}'s lock file" if os.path.lexists(lock_path(folder)) else what
        raise OSError(error.errno, f"can't write {target} ({(error.strerror or str(error)).lower()})",
                      error.filename or str(folder)) from None
    try:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(handle, 200, 0).decode(errors="replace").strip() or "unknown"
            raise UserError(
                f"{what} {str(folder)!r} is being written by another crl process ({holder}); "
                "wait for it to finish, or choose another --out"
            ) from None
        os.ftruncate(handle, 0)
        os.pwrite(handle, f"pid {os.getpid()}: {' '.join(sys.argv[:2]) or 'python'}\n".encode(), 0)
        yield True
    finally:
        os.close(handle)  # releases the lock


@contextlib.contextmanager
def held_from_first_write(lock: Callable[[], contextlib.AbstractContextManager]):
    """For a stage's whole call: yields ``lock_out()``, which enters ``lock()`` (its folder's writer lock and what
    comes with it) the first time it is called and holds it to the end of the block. A stage reads and checks
    everything first and calls ``lock_out()`` just before its first write, so a bad input never waits on, or
    takes, another process's folder."""
    with contextlib.ExitStack() as held:
        entered = []

        def lock_out() -> None:
            if not entered:
                held.enter_context(lock())
                entered.append(True)

        yield lock_out
