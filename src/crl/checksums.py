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


def _write_sidecar(path: Path, digests: list[str]) -> None:
    """Under a temporary name first, so the sidecar is whole or absent."""
    target = sidecar(path)
    temporary = target.with_name(target.name + f".tmp-{os.getpid()}")
    temporary.write_text("".join(f"{digest}  {path.name}\n" for digest in digests))
    os.replace(temporary, target)


def replace_with_checksum(temporary: str | Path, path: str | Path) -> Path:
    """Rename the finished ``temporary`` to ``path`` and keep the sidecar right through a kill at any moment.

    While the rename happens the sidecar lists both the old and the new digest, so whichever
    file a kill leaves at ``path`` verifies; afterwards it lists only the new one.
    """
    path = Path(path)
    new = sha256_of(temporary)
    old = listed_digests(path)[:1] if path.is_file() else []
    _write_sidecar(path, [new, *old])
    os.replace(temporary, path)
    _write_sidecar(path, [new])
    return path


def listed_digests(path: str | Path) -> list[str]:
    target = sidecar(path)
    if not target.is_file():
        return []
    return [line.split()[0] for line in target.read_text(errors="replace").splitlines() if line.split()]


def verify_checksum(path: str | Path, what: str, hint: str) -> None:
    """Raise a UserError if ``path`` has a sidecar and its bytes don't match it."""
    path = Path(path)
    target = sidecar(path)
    if not target.is_file():
        return
    if sha256_of(path) not in listed_digests(path):
        raise UserError(
            f"{what} {str(path)!r} is damaged or was not written completely: its sha256 differs from "
            f"{target.name}; {hint}"
        )
