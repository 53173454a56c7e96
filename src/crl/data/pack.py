"""``crl data pack``: join a dataset folder's shards into one self-contained ``.h5`` for sharing.

The packed file has a shard's layout (rows of every episode, one episode table) plus the folder's
manifest as the ``manifest`` attribute, so every reader takes it in place of the folder, and its
statistics (``stats.json``) as the ``stats`` attribute: the folder's own file where crl wrote it
(no second pass over the data), else computed here. It is
written as ``OUT.h5.tmp-*`` and renamed when whole; what a killed pack left is deleted by the next
pack to the same name.
"""

from __future__ import annotations

import errno
import fcntl
import os
from pathlib import Path

from crl.data import schema
from crl.data.card import dataset_folder
from crl.data.manifest import layout_of, open_dataset, unlisted_shard_problem
from crl.data.shard import ShardWriter, iter_episodes, open_h5, sha256_of
from crl.data.stats import STATS_NAME, dataset_stats, read_stats
from crl.errors import UserError
from crl.files import temporaries_of
from crl.interrupt import interrupt_at_safe_points, raise_if_interrupted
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
    remove_killed_packs(out)
    manifest = dataset.manifest
    for entry, path in zip(manifest["shards"], dataset.files):
        if not path.is_file() or path.stat().st_size != entry["bytes"] or sha256_of(path) != entry["sha256"]:
            raise UserError(f"{path.name} of {str(folder)!r} is missing or damaged; run crl data check")
        with open_h5(path) as handle:  # another shard, listed with its own sha256
            problem = unlisted_shard_problem(handle.attrs, handle["episode"][:], manifest, entry)
        if problem is not None:
            raise UserError(f"{path.name} of {str(folder)!r} {problem}: it is not the dataset's own shard; run "
                            "crl data check")
    attrs = {
        schema.ATTR_CONFIG: strict_dumps(manifest["config"]),
        schema.ATTR_FINGERPRINT: manifest["fingerprint"],
        schema.ATTR_FIRST_EPISODE: 0,
        schema.ATTR_MANIFEST: strict_dumps(manifest),
        schema.ATTR_STATS: strict_dumps(_folder_stats(Path(folder))),
    }
    # On disk, not in memory: a packed file holds the whole dataset. An older dataset packs in its own
    # version: the packed file holds exactly what the shards hold.
    # Its own checksum (the packed file's bytes differ from every shard's), written before the rename.
    # Ctrl-C only sets a flag here, taken between episodes (one raised inside h5py's destructors was dropped and the
    # pack ran to its end, exit 0); the writer's temporary file goes with it, nothing is left under ``out``.
    with interrupt_at_safe_points(), ShardWriter(out, layout_of(manifest), manifest["compression"], attrs,
                                                 in_memory=False, version=manifest["version"],
                                                 content_digest=True) as writer:
        for path in dataset.files:
            for rows, episode, final in iter_episodes(path):
                raise_if_interrupted()
                writer.append_episode(rows, episode, final)
    return out


def _folder_stats(folder: Path) -> dict:
    """The folder's ``stats.json`` where crl wrote it (removed whenever the data changes), else computed now."""
    stats = read_stats(folder) if STATS_NAME in dataset_folder(folder).owned else None
    return stats if stats is not None else dataset_stats(folder)


def remove_killed_packs(out: Path) -> None:
    """Delete the temporary files of packs of ``out`` that were killed: those no process has open for writing
    (HDF5 holds an exclusive ``flock`` on a file it writes). A pack to the same name under way is refused.
    With HDF5's locking turned off nothing tells a live pack's file from a dead one's, so nothing is deleted."""
    if os.environ.get("HDF5_USE_FILE_LOCKING", "").upper() == "FALSE":
        return
    for temporary in temporaries_of(out):
        try:
            handle = os.open(temporary, os.O_RDONLY)
        except FileNotFoundError:  # its pack just finished or gave up
            continue
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise UserError(f"{str(out)!r} is being packed by another process ({temporary.name} is open); "
                            "wait for it, or choose another name") from None
        except OSError as error:  # no flock on this file system: leave the file, it may be another's
            if error.errno not in (errno.ENOLCK, errno.EOPNOTSUPP, errno.EINVAL):
                raise
            continue
        finally:
            os.close(handle)
        temporary.unlink(missing_ok=True)
