"""``crl data pack``: join a dataset folder's shards into one self-contained ``.h5`` for sharing.

The packed file has a shard's layout (rows of every episode, one episode table) plus the folder's
manifest as the ``manifest`` attribute, so every reader takes it in place of the folder.
"""

from __future__ import annotations

from pathlib import Path

from crl.data import schema
from crl.data.manifest import layout_of, open_dataset
from crl.data.shard import ShardWriter, iter_episodes, sha256_of
from crl.errors import UserError
from crl.jsonio import strict_dumps


def pack(folder: str | Path, out: str | Path) -> Path:
    dataset = open_dataset(folder)
    if dataset.packed:
        raise UserError(f"{str(folder)!r} is already a packed file; give a dataset folder")
    out = Path(out)
    if out.suffix != ".h5":
        raise UserError(f"pack output {str(out)!r} must end in .h5")
    if out.exists():
        raise UserError(f"{str(out)!r} exists; remove it or choose another name")
    manifest = dataset.manifest
    for entry, path in zip(manifest["shards"], dataset.files):
        if not path.is_file() or path.stat().st_size != entry["bytes"] or sha256_of(path) != entry["sha256"]:
            raise UserError(f"{path.name} of {str(folder)!r} is missing or damaged; run crl data check")
    attrs = {
        schema.ATTR_CONFIG: strict_dumps(manifest["config"]),
        schema.ATTR_FINGERPRINT: manifest["fingerprint"],
        schema.ATTR_FIRST_EPISODE: 0,
        schema.ATTR_MANIFEST: strict_dumps(manifest),
    }
    # On disk, not in memory: a packed file holds the whole dataset. An older dataset packs in its own
    # version: the packed file holds exactly what the shards hold.
    # Its own checksum (the packed file's bytes differ from every shard's), written before the rename.
    with ShardWriter(out, layout_of(manifest), manifest["compression"], attrs, in_memory=False,
                     version=manifest["version"], content_digest=True) as writer:
        for path in dataset.files:
            for rows, episode, final in iter_episodes(path):
                writer.append_episode(rows, episode, final)
    return out
