"""Writing a file so that a crash never leaves half of it: a temporary name in the same folder, then a rename.

Readers (a resumed run, ``crl data check``, a second process) see the old file or the whole new
one, never a torn write. The temporary name carries the process id, so two processes writing the
same path never share a temporary file.

Output folders follow one rule (``claim_output_folder``): crl writes only into a folder that is
new, empty or marked by crl for that kind of output, and deletes or replaces only the files its
marker lists, ``--overwrite`` or not.
"""

from __future__ import annotations

import contextlib
import glob
import json
import os
import re
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path, PurePosixPath

from crl.checksums import replace_with_checksum
from crl.errors import UserError
from crl.locks import LOCK_NAME

OUTPUTS_MARKER = ".crl-outputs.json"
"""What crl wrote into an output folder: ``{"kind": ..., "files": [...]}``, written before the files."""


def temporary_path(path: str | Path, suffix: str = "") -> Path:
    """``path`` with ``.tmp-<pid>`` added; ``suffix`` keeps an extension some writers insist on (``.npz``)."""
    path = Path(path)
    return path.with_name(f"{path.name}.tmp-{os.getpid()}{suffix}")


TEMPORARY_SUFFIX = r"\.tmp-(?:\d+|[0-9a-f]{12})(?:\.[A-Za-z0-9]+)?"
"""What crl's writers add to a name while writing it: a pid (``temporary_path``) or a shard's 12 hex digits, then
at most an extension. A user's ``name.tmp-draft`` does not match, so crl never deletes it."""


def is_temporary(candidate: str) -> bool:
    return re.fullmatch(r".+" + TEMPORARY_SUFFIX, candidate) is not None


def is_temporary_of(candidate: str, name: str) -> bool:
    return re.fullmatch(re.escape(name) + TEMPORARY_SUFFIX, candidate) is not None


def temporaries_of(path: Path) -> list[Path]:
    """What killed writes of ``path`` left beside it."""
    return [p for p in path.parent.glob(f"{glob.escape(path.name)}.tmp-*") if is_temporary_of(p.name, path.name)]


def is_inside_name(name: str) -> bool:
    """A relative path that stays inside its folder (no absolute path, no ``..``): what a marker may list."""
    parts = PurePosixPath(name).parts
    return bool(parts) and not PurePosixPath(name).is_absolute() and "\\" not in name \
        and all(part not in ("..", ".") for part in parts)


def passes_through_link(folder: Path, name: str) -> bool:
    """Whether a folder on the way from ``folder`` to its file ``name`` is a symbolic link: crl writes no link, so
    deleting by such a name would delete a file somewhere else."""
    parents = PurePosixPath(name).parts[:-1]
    return any(folder.joinpath(*parents[:depth]).is_symlink() for depth in range(1, len(parents) + 1))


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


def atomic_write_text(path: str | Path, text: str, checksum: bool = False) -> Path:
    return atomic_write(path, lambda temporary: temporary.write_text(text), checksum=checksum)


def set_aside(path: Path) -> Path:
    """Rename ``path`` to the first free ``NAME.superseded-N`` beside it, and return that: what a study does with a
    run made from inputs that have changed since, so that nothing the folder holds is lost."""
    number = 1
    while (moved := path.with_name(f"{path.name}.superseded-{number}")).exists() or moved.is_symlink():
        number += 1
    path.rename(moved)
    return moved


class OutputFolder:
    """An output folder a command may write: ``owned`` are the names crl's marker lists there."""

    def __init__(self, path: Path, kind: str, owned: Iterable[str], marked: bool = True):
        self.path, self.kind, self.owned, self.marked = path, kind, set(owned), marked

    @classmethod
    def read(cls, folder: Path, kind: str, earlier: Iterable[str] = (), choose: str = "--out") -> OutputFolder:
        """What crl's marker in ``folder`` lists (``earlier`` where it has none); a marker of another kind of
        output is refused, the message asking for another ``choose`` (how the user named the folder)."""
        marker = read_outputs_marker(folder)
        if marker is None:
            return cls(folder, kind, earlier, marked=False)
        if marker["kind"] != kind:
            raise UserError(f"{str(folder)!r} holds crl {marker['kind']} output, not {kind} output; "
                            f"choose another {choose}")
        escaping = [name for name in marker["files"] if not isinstance(name, str) or not is_inside_name(name)
                    or passes_through_link(folder, name)]
        if escaping:  # damage, never an instruction: crl deletes nothing by such a listing
            raise UserError(f"{str(folder / OUTPUTS_MARKER)!r} lists {escaping[0]!r}, which is not a file inside "
                            f"{str(folder)!r}; the marker is damaged or not crl's, so nothing was deleted; remove "
                            f"the marker (and the outputs it should list) to write there again")
        return cls(folder, kind, marker["files"])

    def claim(self, names: Iterable[str]) -> None:
        """List ``names`` in the marker before they are written, so that a kill after leaves them crl's."""
        self.owned |= set(names)
        atomic_write_text(self.path / OUTPUTS_MARKER, json.dumps({"kind": self.kind, "files": sorted(self.owned)}))

    def clear(self) -> None:
        """Delete every file the marker lists, and what a killed write of one of them left."""
        for name in self.owned:
            (self.path / name).unlink(missing_ok=True)
            for leftover in temporaries_of(self.path / name):
                leftover.unlink(missing_ok=True)


def read_outputs_marker(folder: Path) -> dict | None:
    """The marker's contents, or None where there is none or it is not crl's (unreadable, not a listing)."""
    try:
        marker = json.loads((folder / OUTPUTS_MARKER).read_text())
    except (OSError, ValueError):
        return None
    if isinstance(marker, dict) and isinstance(marker.get("kind"), str) and isinstance(marker.get("files"), list):
        return marker
    return None


def claim_output_folder(folder: str | Path, kind: str, names: Iterable[str], overwrite: bool = False,
                        earlier: Iterable[str] = (), offers_overwrite: bool = True) -> OutputFolder:
    """Check that ``kind`` output ``names`` may be written into ``folder`` (held locked), and mark it.

    The folder must be new, empty (but for its lock), or hold crl's marker for ``kind``; anything
    else needs ``overwrite``. Even then a file of one of ``names`` that crl's marker does not list is
    never replaced. ``earlier``: the files an older crl wrote there before markers existed,
    recognised by the caller. ``offers_overwrite``: whether the command has ``--overwrite`` (the refusal says so).
    """
    folder = Path(folder)
    names = list(names)
    output = OutputFolder.read(folder, kind, earlier)
    owned = output.owned
    present = {path.name for path in folder.iterdir() if path.name != LOCK_NAME
               and not path.name.startswith(OUTPUTS_MARKER)} if folder.is_dir() else set()
    if not output.marked and not owned and present and not overwrite:
        listed = ", ".join(sorted(present)[:3]) + (", ..." if len(present) > 3 else "")
        raise UserError(f"--out {str(folder)!r} holds files crl did not write ({listed}); choose a new or empty "
                        "folder" + (", or pass --overwrite to write beside them" if offers_overwrite else ""))
    clashes = sorted((present & set(names)) - owned)
    if clashes:
        raise UserError(f"--out {str(folder)!r} holds {', '.join(clashes)}, which crl did not write and will not "
                        "replace; move it away or choose another --out")
    output.claim(names)
    return output
