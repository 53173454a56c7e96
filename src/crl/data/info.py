"""``crl data info``: what a dataset holds, how big it is on disk, and the config it was made with."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import yaml

from crl.data import schema
from crl.data.manifest import open_dataset
from crl.data.shard import open_h5

SUMMARY_KEYS = ("format", "version", "crl_version", "created", "rows", "episodes", "num_uavs", "num_obstacles",
                "variants", "image_size", "compression")
"""Manifest entries ``to_dict`` repeats at its top level."""


@dataclass
class DatasetInfo:
    path: Path
    packed: bool
    manifest: dict
    files: int
    bytes_on_disk: int
    raw_bytes: int
    """What the row and episode arrays would take uncompressed."""
    depth_bytes_on_disk: int
    depth_raw_bytes: int
    damaged: list[str]
    """Listed files that are missing, of the wrong size or unreadable (``crl data check`` says more)."""

    @property
    def compression_ratio(self) -> float:
        return self.raw_bytes / max(self.bytes_on_disk, 1)

    @property
    def depth_compression_ratio(self) -> float:
        return self.depth_raw_bytes / max(self.depth_bytes_on_disk, 1)

    @property
    def status(self) -> str:
        m = self.manifest
        if self.damaged:
            return f"damaged: {'; '.join(self.damaged[:3])}; run crl data check {self.path}"
        return "complete" if m["complete"] else f"unfinished: {len(m['shards'])} of {m['shard_count']} shards"

    def to_dict(self) -> dict:
        """What ``describe`` says, for scripts (``crl data info --json``); sizes in bytes."""
        m = self.manifest
        summary = {key: m[key] for key in SUMMARY_KEYS}
        return {"path": str(self.path), "packed": self.packed, "status": self.status, "complete": m["complete"],
                "damaged": self.damaged, **summary, "files": self.files, "bytes_on_disk": self.bytes_on_disk,
                "raw_bytes": self.raw_bytes, "depth_bytes_on_disk": self.depth_bytes_on_disk,
                "depth_raw_bytes": self.depth_raw_bytes, "compression_ratio": self.compression_ratio,
                "depth_compression_ratio": self.depth_compression_ratio, "seeds": m["seeds"], "config": m["config"]}

    def describe(self) -> str:
        m = self.manifest
        rows = max(m["rows"], 1)
        status = self.status
        lines = [
            f"dataset      {self.path}{' (packed)' if self.packed else ''}",
            f"format       {m['format']} v{m['version']}, written by crl {m['crl_version']} at {m['created']}",
            f"status       {status}",
            f"rows         {m['rows']} (one UAV at one step)",
            f"episodes     {m['episodes']} in {self.files} file(s), "
            f"{m['num_uavs']} UAVs, {m['num_obstacles']} obstacles",
            f"variants     {', '.join(m['variants'])} (first is the one flown)",
            f"image size   {m['image_size']} x {m['image_size']} px, stored as uint16 mm",
            f"on disk      {_size(self.bytes_on_disk)} ({self.bytes_on_disk / rows:.0f} B/row), "
            f"raw {_size(self.raw_bytes)}",
            f"compression  {m['compression']}: {self.compression_ratio:.2f}x overall, "
            f"{self.depth_compression_ratio:.2f}x on depth",
            f"seed         {m['seeds']['base']} ({m['seeds']['rule']})",
            "config:",
        ]
        config = yaml.safe_dump(m["config"], sort_keys=False).rstrip().splitlines()
        return "\n".join(lines + ["  " + line for line in config])


def info(path: str | Path) -> DatasetInfo:
    dataset = open_dataset(path, require_complete=False)
    raw = depth_raw = depth_disk = disk = 0
    damaged = []
    sizes = [entry["bytes"] for entry in dataset.manifest["shards"]] if not dataset.packed else [None]
    for file, size in zip(dataset.files, sizes):
        if not file.is_file():
            damaged.append(f"{file.name} is missing")
            continue
        if size is not None and file.stat().st_size != size:
            damaged.append(f"{file.name} has {file.stat().st_size} bytes, the manifest says {size}")
            continue
        disk += file.stat().st_size
        try:
            with open_h5(file) as handle:
                version = int(handle.attrs.get(schema.ATTR_VERSION, 1))
                names = [schema.label(group, f.name) for group, fields in schema.groups(version) for f in fields]
                raw += sum(handle[name].nbytes for name in names if name in handle)
                depth_raw += handle["depth"].nbytes
                depth_disk += handle["depth"].id.get_storage_size()
        except (OSError, KeyError) as error:
            damaged.append(f"{file.name} can't be read ({str(error).splitlines()[0]})")
    return DatasetInfo(Path(path), dataset.packed, dataset.manifest, len(dataset.files), disk, raw, depth_disk,
                       depth_raw, damaged)


def _size(count: int) -> str:
    size = float(count)
    for unit in ("B", "KiB", "MiB"):
        if size < 1024:
            return f"{size:.0f} B" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1024
    return f"{size:.1f} GiB"
