"""sha256 sidecars for the torch and numpy files crl writes (encoders, policies, checkpoints, replay).

``encoder.pt`` gets ``encoder.pt.sha256`` beside it, in ``sha256sum`` format (``sha256sum -c``
checks it too). Readers verify it before unpickling anything: hashing a file costs a few ms per
MB, far less than loading it, and a flipped byte would otherwise load as silently wrong weights.
A file without a sidecar (written by hand or by another tool) is read unverified.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from crl.errors import UserError

SUFFIX = ".sha256"


def sha256_of(path: str | Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def sidecar(path: str | Path) -> Path:
    path = Path(path)
    return path.with_name(path.name + SUFFIX)


def write_checksum(path: str | Path) -> Path:
    """Write ``path``'s sidecar (under a temporary name first, so it is whole or absent)."""
    path = Path(path)
    target = sidecar(path)
    temporary = target.with_name(target.name + f".tmp-{os.getpid()}")
    temporary.write_text(f"{sha256_of(path)}  {path.name}\n")
    os.replace(temporary, target)
    return target


def verify_checksum(path: str | Path, what: str, hint: str) -> None:
    """Raise a UserError if ``path`` has a sidecar and its bytes don't match it."""
    path = Path(path)
    target = sidecar(path)
    if not target.is_file():
        return
    expected = target.read_text(errors="replace").split()[:1]
    if expected != [sha256_of(path)]:
        raise UserError(
            f"{what} {str(path)!r} is damaged or was not written completely: its sha256 differs from "
            f"{target.name}; {hint}"
        )
