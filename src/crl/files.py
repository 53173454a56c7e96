"""Writing a file so that a crash never leaves half of it: a temporary name in the same folder, then a rename.

Readers (a resumed run, ``crl data check``, a second process) see the old file or the whole new
one, never a torn write. The temporary name carries the process id, so two processes writing the
same path never share a temporary file.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Callable, Iterator

from crl.checksums import replace_with_checksum


def temporary_path(path: str | Path, suffix: str = "") -> Path:
    """``path`` with ``.tmp-<pid>`` added; ``suffix`` keeps an extension some writers insist on (``.npz``)."""
    path = Path(path)
    return path.with_name(f"{path.name}.tmp-{os.getpid()}{suffix}")


@contextlib.contextmanager
def atomic_path(path: str | Path, suffix: str = "", checksum: bool = False) -> Iterator[Path]:
    """Yield a temporary path to write; on success it replaces ``path``, on an exception it is deleted.

    ``checksum``: also keep ``path``'s sha256 sidecar (``crl.checksums``), valid through a kill at any moment.
    """
    path = Path(path)
    temporary = temporary_path(path, suffix)
    try:
        yield temporary
        if checksum:
            replace_with_checksum(temporary, path)
        else:
            os.replace(temporary, path)
    finally:
        temporary.unlink(missing_ok=True)


def atomic_write(path: str | Path, write: Callable[[Path], object], suffix: str = "", checksum: bool = False) -> Path:
    """``write(temporary_path)``, then rename it to ``path`` (with its sha256 sidecar if ``checksum``)."""
    with atomic_path(path, suffix, checksum) as temporary:
        write(temporary)
    return Path(path)


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write(path, lambda temporary: temporary.write_text(text))
