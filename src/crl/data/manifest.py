"""The manifest of a dataset folder, and opening a dataset given as a folder or a packed file.

``manifest.json`` names the format and version, the full config, the seeds, the variants, the
counts and every complete shard with its size and sha256. Collection writes it before the first
shard and rewrites it (atomically) as shards complete, so a folder with shards always has one.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import h5py

from crl.data import schema
from crl.errors import UserError
from crl.files import atomic_write_text
from crl.jsonio import strict_dumps

MANIFEST_NAME = "manifest.json"
SHARDS_DIR = "shards"
RUN_ONLY_SETTINGS = ("out", "workers", "backend", "ray_address", "overwrite")
"""Collect settings that change how a dataset is made but not what it holds."""


def data_settings(config: dict) -> dict:
    return {k: v for k, v in config.items() if k not in RUN_ONLY_SETTINGS}


def fingerprint(config: dict, policy_sha256: str | None = None) -> str:
    """sha256 of what decides the data: the data settings and, for a checkpoint policy, its bytes."""
    import hashlib

    # Not the episode count: episode k is seeded from (seed, k) alone, so more episodes extend the same data.
    identity = {k: v for k, v in data_settings(config).items() if k != "episodes"}
    if policy_sha256 is not None:  # a checkpoint rewritten under the same path is another policy
        identity = {**identity, "policy_sha256": policy_sha256}
    return hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()


def setting_differences(old: dict, new: dict, where: str = "") -> list[str]:
    """``["sim.num_uavs: 2 -> 4", ...]`` for the data settings that differ."""
    changes = []
    for key in sorted(set(old) | set(new)):
        if not where and key in RUN_ONLY_SETTINGS:
            continue
        path = f"{where}.{key}" if where else key
        before, after = old.get(key), new.get(key)
        if isinstance(before, dict) and isinstance(after, dict):
            changes += setting_differences(before, after, path)
        elif before != after:
            changes.append(f"{path}: {before!r} -> {after!r}")
    return changes


def new_manifest(config: dict, layout: schema.Layout, seeds: dict, shard_count: int,
                 policy_sha256: str | None = None) -> dict:
    """The manifest of a dataset about to be collected; shards are added as they complete."""
    import crl

    return {
        "format": schema.FORMAT_NAME,
        "version": schema.FORMAT_VERSION,
        "crl_version": crl.__version__,
        "created": now(),
        "complete": False,
        "config": config,
        "fingerprint": fingerprint(config, policy_sha256),
        "policy_sha256": policy_sha256,
        "seeds": seeds,
        "variants": list(layout.variants),
        "image_size": layout.image_size,
        "stack": config["sim"]["stack"],
        "num_uavs": layout.num_uavs,
        "num_obstacles": layout.num_obstacles,
        "compression": config["compression"],
        "episodes": config["episodes"],
        "episodes_per_shard": config["episodes_per_shard"],
        "rows": 0,
        "shard_count": shard_count,
        "shards": [],
    }


def now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def save_manifest(folder: str | Path, manifest: dict) -> None:
    atomic_write_text(Path(folder) / MANIFEST_NAME, strict_dumps(manifest, indent=2) + "\n")


def load_manifest(folder: str | Path) -> dict:
    """The folder's manifest, refusing what this crl can't read (one-line UserErrors)."""
    folder = Path(folder)
    if not folder.exists():
        raise UserError(f"dataset {str(folder)!r} does not exist")
    path = folder / MANIFEST_NAME
    if not path.is_file():
        raise UserError(f"{str(folder)!r} is not a crl dataset: it has no {MANIFEST_NAME}")
    try:
        manifest = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise UserError(f"{str(path)!r} is not valid JSON ({error})") from None
    if not isinstance(manifest, dict):
        raise UserError(f"{str(path)!r} is not a crl manifest")
    check_format(manifest.get("format"), manifest.get("version"), str(path))
    return manifest


def check_format(name, version, where: str) -> None:
    if name != schema.FORMAT_NAME:
        raise UserError(f"{where!r} is not a crl paired dataset (format {name!r}, expected {schema.FORMAT_NAME!r})")
    if not isinstance(version, int) or version < 1:
        raise UserError(f"{where!r} has schema version {version!r}; expected an integer 1..{schema.FORMAT_VERSION}")
    if version > schema.FORMAT_VERSION:
        raise UserError(
            f"{where!r} has schema version {version}, newer than this crl reads "
            f"(up to {schema.FORMAT_VERSION}); upgrade crl"
        )


@dataclass
class DatasetFiles:
    """A readable dataset: its manifest and its HDF5 files in row order (one if packed)."""

    manifest: dict
    files: list[Path]
    packed: bool


def open_dataset(path: str | Path, require_complete: bool = True) -> DatasetFiles:
    """Accept a dataset folder or a packed ``.h5``; refuse missing, foreign and future ones."""
    path = Path(path)
    if path.is_dir() or not path.exists():
        manifest = load_manifest(path)
        if require_complete and not manifest.get("complete"):
            done, planned = len(manifest.get("shards", [])), manifest.get("shard_count")
            raise UserError(
                f"dataset {str(path)!r} is unfinished ({done} of {planned} shards); "
                "rerun the same crl collect command to finish it"
            )
        files = [path / SHARDS_DIR / shard["name"] for shard in manifest["shards"]]
        return DatasetFiles(manifest, files, packed=False)
    return DatasetFiles(packed_manifest(path), [path], packed=True)


def packed_manifest(path: Path) -> dict:
    try:
        with h5py.File(path, "r") as handle:
            attrs = dict(handle.attrs)
    except OSError:
        raise UserError(f"{str(path)!r} is neither a dataset folder nor an HDF5 file") from None
    name = attrs.get(schema.ATTR_FORMAT)
    check_format(name.decode() if isinstance(name, bytes) else name,
                 int(attrs[schema.ATTR_VERSION]) if schema.ATTR_VERSION in attrs else None, str(path))
    if schema.ATTR_MANIFEST not in attrs:
        raise UserError(f"{str(path)!r} is a single shard, not a packed dataset; give its dataset folder")
    return json.loads(attrs[schema.ATTR_MANIFEST])


def layout_of(manifest: dict) -> schema.Layout:
    return schema.Layout(tuple(manifest["variants"]), int(manifest["image_size"]),
                         int(manifest["num_uavs"]), int(manifest["num_obstacles"]))
