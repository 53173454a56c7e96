"""The manifest of a dataset folder, and opening a dataset given as a folder or a packed file.

``manifest.json`` names the format and version, the full config, the seeds, the variants, the
counts and every complete shard with its size and sha256. Collection writes it before the first
shard and rewrites it (atomically) as shards complete, so a folder with shards always has one.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import h5py

from crl.config import RESUME_MAY_CHANGE, CollectConfig, differences, without_roles
from crl.data import schema
from crl.errors import UserError
from crl.files import atomic_write_text
from crl.jsonio import strict_dumps

MANIFEST_NAME = "manifest.json"
SHARDS_DIR = "shards"
MADE_BY = ("machine", "run")
"""Roles of the collect settings that change how a dataset is made but not what it holds."""


def data_settings(config: dict) -> dict:
    return without_roles(config, CollectConfig, MADE_BY)


def fingerprint(config: dict, policy_sha256: str | None = None) -> str:
    """sha256 of what decides the data: the data settings and, for a checkpoint policy, its bytes."""
    import hashlib

    # Nor the episode count, which a rerun may raise: episode k is seeded from (seed, k) alone, so more extend the data.
    identity = without_roles(config, CollectConfig, RESUME_MAY_CHANGE)
    if policy_sha256 is not None:  # a checkpoint rewritten under the same path is another policy
        identity = {**identity, "policy_sha256": policy_sha256}
    return hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()


def setting_differences(old: dict, new: dict) -> list[str]:
    """``["sim.num_uavs: 2 -> 4", ...]`` for the data settings that differ."""
    return [f"{path}: {before!r} -> {after!r}"
            for path, (before, after) in sorted(differences(old, new, MADE_BY, CollectConfig).items())]


def new_manifest(config: dict, layout: schema.Layout, seeds: dict, shard_count: int,
                 policy_sha256: str | None = None) -> dict:
    """The manifest of a dataset about to be collected; shards are added as they complete."""
    import crl
    from crl.config import SimConfig, from_dict
    from crl.config.worlds import world_record

    return {
        "format": schema.FORMAT_NAME,
        "version": schema.FORMAT_VERSION,
        "crl_version": crl.__version__,
        "created": now(),
        "complete": False,
        "config": config,
        **world_record(from_dict(SimConfig, config["sim"])),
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
    return datetime.now(UTC).isoformat(timespec="seconds")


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


MANIFEST_KEYS = ("format", "version", "config", "fingerprint", "policy_sha256", "seeds", "variants", "image_size",
                 "num_uavs", "num_obstacles", "episodes", "episodes_per_shard", "rows", "shard_count",
                 "shards", "complete", "crl_version", "created")
COUNT_KEYS = ("image_size", "num_uavs", "num_obstacles", "episodes", "episodes_per_shard", "rows", "shard_count")
SHARD_ENTRY_COUNTS = ("first_episode", "episodes", "rows", "bytes")
SHARD_NAME = re.compile(r"shard-\d{5,}\.h5")
SHA256 = re.compile(r"[0-9a-f]{64}")


def _is_count(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def manifest_problems(manifest: dict) -> list[str]:
    """What makes a manifest unusable: missing keys, wrong types, malformed shard entries."""
    missing = [key for key in MANIFEST_KEYS if key not in manifest]
    if missing:
        return [f"manifest lacks {', '.join(missing)}"]
    problems = [f"manifest {key} {manifest[key]!r} is not a count"
                for key in COUNT_KEYS if not _is_count(manifest[key])]
    if not isinstance(manifest["config"], dict):
        problems.append(f"manifest config {manifest['config']!r} is not a mapping of settings")
    if not isinstance(manifest["complete"], bool):
        problems.append(f"manifest complete {manifest['complete']!r} is not true or false")
    variants = manifest["variants"]
    if not isinstance(variants, list) or not variants or not all(isinstance(v, str) for v in variants):
        problems.append(f"manifest variants {variants!r} is not a list of names")
    seeds = manifest["seeds"]
    if not isinstance(seeds, dict) or not {"base", "rule", "episodes"} <= set(seeds):
        problems.append("manifest seeds must hold base, rule and episodes")
    shards = manifest["shards"]
    if not isinstance(shards, list):
        return problems + [f"manifest shards {shards!r} is not a list of shard entries"]
    for index, entry in enumerate(shards):
        label = f"manifest shards[{index}]"
        if not isinstance(entry, dict):
            problems.append(f"{label} {entry!r} is not a shard entry")
            continue
        name = entry.get("name")
        if not isinstance(name, str) or not SHARD_NAME.fullmatch(name):
            problems.append(f"{label} has no valid name (found {name!r}, expected shard-NNNNN.h5)")
        for key in SHARD_ENTRY_COUNTS:
            if not _is_count(entry.get(key)):
                problems.append(f"{label} {key} {entry.get(key)!r} is not a count")
        if not isinstance(entry.get("sha256"), str) or not SHA256.fullmatch(entry["sha256"]):
            problems.append(f"{label} sha256 {entry.get('sha256')!r} is not a sha256 digest")
    return problems


def fingerprint_problem(manifest: dict) -> str | None:
    """The manifest's settings must hash to its fingerprint: an edited setting (say ``sim.stack``) shows here."""
    if fingerprint(manifest["config"], manifest.get("policy_sha256")) != manifest["fingerprint"]:
        return ("manifest config does not match its fingerprint: its settings were edited after collection "
                "(recollect, or restore the manifest)")
    return None


def foreign_shard_problem(attrs, manifest: dict) -> str | None:
    """Whether a shard (its HDF5 attributes) was made by this dataset's collection: its fingerprint is the
    manifest's and its own settings hash to it. A shard of another dataset, renamed and listed with its sha256,
    passes every size and digest test and fails here."""
    if attrs.get(schema.ATTR_FINGERPRINT) != manifest["fingerprint"]:
        return "was made with other settings than the manifest's (fingerprint differs)"
    try:
        own = fingerprint(json.loads(attrs.get(schema.ATTR_CONFIG, "")), manifest.get("policy_sha256"))
    except (json.JSONDecodeError, TypeError, AttributeError):
        own = None
    if own != manifest["fingerprint"]:
        return "config attribute does not match its fingerprint (its settings were edited)"
    return None


def unlisted_shard_problem(attrs, episodes, manifest: dict, entry: dict | None) -> str | None:
    """Whether a shard (its attributes and its rows' episode numbers) is the one the manifest's ``entry`` lists
    (None: a packed file, the whole dataset): ``foreign_shard_problem``, and the listed episodes, no others. What
    readers check of ``crl data check``'s work: sizes and sha256 only the manifest vouches for, and only check
    hashes every shard."""
    problem = foreign_shard_problem(attrs, manifest)
    if problem is None and entry is not None:
        listed = range(entry["first_episode"], entry["first_episode"] + entry["episodes"])
        if sorted({int(e) for e in episodes}) != list(listed):
            problem = f"holds other episodes than the manifest lists for it ({entry['first_episode']} on)"
    return problem


def copy_problem(manifest: dict) -> str | None:
    """The entries that repeat a setting of the config (which the fingerprint covers) or add up the shard entries
    must agree with them: readers take the seed, variants and sizes from these, and a flipped digit there would
    otherwise be read as another dataset's."""
    config = manifest["config"]
    sim = config.get("sim") if isinstance(config.get("sim"), dict) else {}
    copies = {"seeds.base": (manifest["seeds"]["base"], config.get("seed")),
              "variants": (manifest["variants"], config.get("variants")),
              "compression": (manifest["compression"], config.get("compression")),
              "episodes_per_shard": (manifest["episodes_per_shard"], config.get("episodes_per_shard")),
              **{key: (manifest[key], sim.get(key)) for key in ("image_size", "stack", "num_uavs", "num_obstacles")}}
    if manifest["complete"]:
        copies["rows"] = (manifest["rows"], sum(entry["rows"] for entry in manifest["shards"]))
    differing = [f"{key} {stored!r}, the config says {expected!r}" if key != "rows" else
                 f"rows {stored!r}, its shards hold {expected!r}"
                 for key, (stored, expected) in copies.items() if stored != expected]
    return f"manifest {differing[0]} (it was edited or damaged)" if differing else None


def usable_manifest(manifest: dict, where: str) -> dict:
    """``manifest`` if it is well formed, its fingerprint holds and its copies agree, else a one-line UserError."""
    problems = manifest_problems(manifest)
    problem = problems[0] if problems else fingerprint_problem(manifest) or copy_problem(manifest)
    if problem is not None:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise UserError(f"{where!r}: {problem}{more}; run crl data check for the whole list")
    return manifest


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
        usable_manifest(manifest, str(path / MANIFEST_NAME))
        files = [path / SHARDS_DIR / shard["name"] for shard in manifest["shards"]]
        if require_complete:
            for entry, file in zip(manifest["shards"], files):
                if not file.is_file() or file.stat().st_size != entry["bytes"]:
                    state = "missing" if not file.is_file() else f"{file.stat().st_size} bytes, not {entry['bytes']}"
                    raise UserError(f"{file.name} of dataset {str(path)!r} is damaged ({state}); "
                                    f"run crl data check {path}")
        return DatasetFiles(manifest, files, packed=False)
    return DatasetFiles(usable_manifest(packed_manifest(path), str(path)), [path], packed=True)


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
    try:
        manifest = json.loads(attrs[schema.ATTR_MANIFEST])
    except (json.JSONDecodeError, UnicodeDecodeError, TypeError):
        raise UserError(f"{str(path)!r}: its manifest attribute is not valid JSON") from None
    if not isinstance(manifest, dict):
        raise UserError(f"{str(path)!r}: its manifest attribute is not a crl manifest")
    return manifest


def layout_of(manifest: dict) -> schema.Layout:
    return schema.Layout(tuple(manifest["variants"]), int(manifest["image_size"]),
                         int(manifest["num_uavs"]), int(manifest["num_obstacles"]))
