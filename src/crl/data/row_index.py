"""The verified row index of a dataset folder: every row's small fields, kept beside the manifest.

Reading them means opening every shard and verifying its episode table: 12 s at 328 shards before the first batch.
``index.npz`` keeps what that read gave, with a sha256 sidecar and a key of each shard as it was then (the manifest's
name, size and sha256, the file's size and modification time in ns). A reader uses it only when its sidecar verifies
and every shard's key is unchanged; otherwise (a shard rewritten, the dataset extended, the index edited) the rows
are read again from the shards and the index rewritten. It is written only into a folder whose output marker is
crl's, listed in that marker (so ``collect --overwrite`` removes it), and not at all where the folder is read-only.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from crl.checksums import sidecar, verify_checksum
from crl.data.card import DATASET_KIND, dataset_folder
from crl.errors import UserError
from crl.files import OutputFolder, atomic_write

INDEX_NAME = "index.npz"
INDEX_VERSION = 1


INDEX_FILES = (INDEX_NAME, sidecar(INDEX_NAME).name)


def remove_row_index(folder: Path) -> None:
    """Delete the index crl wrote in ``folder`` (the dataset starts over: it would only be rebuilt)."""
    OutputFolder(folder, DATASET_KIND, dataset_folder(folder).owned & set(INDEX_FILES)).clear()


def shard_keys(manifest: dict, files: list[Path]) -> str:
    """What identifies the shards as the index read them: any rewrite of one changes its size or time."""
    keys = []
    for entry, file in zip(manifest["shards"], files):
        stat = file.stat()
        keys.append([entry["name"], entry["bytes"], entry["sha256"], stat.st_size, stat.st_mtime_ns])
    return json.dumps({"version": INDEX_VERSION, "fingerprint": manifest["fingerprint"], "shards": keys})


def load_row_index(folder: Path, manifest: dict, files: list[Path], owned: set[str]) -> dict[str, np.ndarray] | None:
    """The stored arrays, or None where there is no index crl wrote, it does not verify, or a shard has changed."""
    path = folder / INDEX_NAME
    if INDEX_NAME not in owned or not path.is_file():
        return None
    try:
        verify_checksum(path, "row index", "")
        with np.load(path, allow_pickle=False) as stored:
            if str(stored["key"]) != shard_keys(manifest, files):
                return None
            return {name: stored[name] for name in stored.files if name != "key"}
    except (UserError, OSError, ValueError, KeyError):  # damaged or edited: read the shards instead
        return None


def save_row_index(folder: Path, manifest: dict, files: list[Path], arrays: dict[str, np.ndarray], claim) -> bool:
    """Write the index (``claim(names)`` lists it in the folder's marker first); False where the folder refuses."""
    buffer = io.BytesIO()
    np.savez(buffer, key=np.array(shard_keys(manifest, files)), **arrays)
    try:
        claim(list(INDEX_FILES))
        atomic_write(folder / INDEX_NAME, lambda temporary: temporary.write_bytes(buffer.getvalue()), checksum=True)
    except OSError:  # a read-only or full folder: the next reader reads the shards again
        return False
    return True
