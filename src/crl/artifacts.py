"""Versioned artifact files: the one writer and reader of ``encoder.pt``, ``policy.pt`` and ``checkpoints/last.pt``.

An artifact file is a weights-only torch file holding a dict that opens with its format name and
version (``{"format": "crl-encoder", "version": 1, ...}``), written under a temporary name and
renamed with its sha256 sidecar (``crl.files.atomic_write``, ``crl.checksums``). Reading verifies
the sidecar before unpickling, loads with ``weights_only=True`` (plain data and tensors, never
code), and refuses a missing, damaged, foreign or other-version file with a one-line ``UserError``
that names the file and what to do. Each kind of file is an ``ArtifactFormat``; what it holds
beyond the format and version is its owner's (``crl.nets``, ``crl.finetune.policy_file``,
``crl.finetune.checkpoints``).
"""

from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from crl.checksums import verify_checksum
from crl.errors import UserError
from crl.files import atomic_write


@dataclass(frozen=True)
class ArtifactFormat:
    """One kind of artifact file: the name and version stored in it and how errors name it."""

    name: str
    """Stored as ``payload["format"]``: a file of another format is not this kind."""
    version: int
    """Stored as ``payload["version"]``: the only one this crl reads."""
    noun: str
    """How messages name the file (``encoder file``)."""
    hint: str
    """What to do about a missing or foreign file (``pass the encoder.pt that `crl pretrain` wrote``)."""
    damaged_hint: str = ""
    """What to do about a damaged one; empty: ``hint``."""


def write_artifact(path: str | Path, file_format: ArtifactFormat, contents: dict[str, Any]) -> Path:
    """``{"format", "version", **contents}`` to ``path`` (its folder made), atomically, with its sha256 sidecar.

    The file is built in memory and written by Python: torch's own writer reports a full disk as a RuntimeError
    (``file write failed``) that no disk-full handling recognises, Python's as an ``OSError`` with its errno.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"format": file_format.name, "version": file_format.version, **contents}
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    return atomic_write(path, lambda temporary: temporary.write_bytes(buffer.getbuffer()), checksum=True)


def read_artifact(path: str | Path, file_format: ArtifactFormat,
                  map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """The payload of an artifact file of ``file_format``; a missing, damaged, foreign or other-version file is a
    UserError."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{file_format.noun} {str(path)!r} does not exist; {file_format.hint}")
    verify_checksum(path, file_format.noun, file_format.damaged_hint or file_format.hint)
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as error:  # pickle, zip or weights-only errors all mean "not ours"
        raise UserError(f"{str(path)!r} is not a crl {file_format.noun} ({type(error).__name__}); "
                        f"{file_format.hint}") from None
    if not isinstance(payload, dict) or payload.get("format") != file_format.name:
        raise UserError(f"{str(path)!r} is not a crl {file_format.noun}; {file_format.hint}")
    if payload.get("version") != file_format.version:
        raise UserError(f"{file_format.noun} {str(path)!r} has format version {payload.get('version')}; "
                        f"this crl reads version {file_format.version}")
    return payload


@contextlib.contextmanager
def holding(path: str | Path, file_format: ArtifactFormat):
    """Around building networks from a payload that passed its checksum: what can still be wrong inside it (an entry
    missing, weights of another shape, NaN weights, a value of another type) is one line naming the file."""
    try:
        yield
    except UserError:
        raise
    except (KeyError, TypeError, ValueError, RuntimeError, AttributeError, IndexError) as error:
        detail = " ".join(line.strip() for line in str(error).splitlines() if line.strip())[:300]
        if isinstance(error, KeyError):
            detail = f"no entry {detail}"
        raise UserError(f"{file_format.noun} {str(path)!r} does not hold a usable {file_format.noun} ({detail}); "
                        f"{file_format.damaged_hint or file_format.hint}") from None
