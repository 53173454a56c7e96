"""The paired-depth HDF5 layout, versioned: field names, dtypes, shapes and units in one place.

A shard (and a packed file, which has the same layout) holds one row per UAV per step, ordered by
(episode, agent, step), plus an ``episodes`` group with one entry per episode. The writer, the
reader and ``crl data check`` all take their expectations from here; ``docs/dataset.md`` describes
the same fields for people.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

FORMAT_NAME = "crl-paired-depth"
FORMAT_VERSION = 2
"""Version 2 added the ``final`` group (what each UAV saw after its last step, so every row has its
next observation) and a ``unit`` attribute on every array. Readers still take version 1."""
FIRST_VERSION_WITH_FINAL = 2
DEPTH_SCALE = 1000.0
"""Stored depth units per metre: uint16 millimetres cover 0..65.535 m."""

COMPRESSIONS = ("gzip", "lzf", "zstd", "none")
"""Lossless depth compressions; ``zstd`` is Blosc/Zstd and needs ``hdf5plugin`` to read and write."""
DEFAULT_COMPRESSION = "gzip"
"""Chosen from the measurements in docs/dataset.md: the best ratio among filters plain h5py reads."""


@dataclass(frozen=True)
class Layout:
    """What fixes the per-row shapes of a dataset."""

    variants: tuple[str, ...]
    image_size: int
    num_uavs: int
    num_obstacles: int


@dataclass(frozen=True)
class Field:
    """One array: per row (shape after the row axis) or per episode (after the episode axis)."""

    name: str
    dtype: np.dtype
    unit: str
    description: str
    shape: Callable[[Layout], tuple[int, ...]] = lambda layout: ()


I32, I64, F32, BOOL = np.dtype("int32"), np.dtype("int64"), np.dtype("float32"), np.dtype("bool")
TEXT = np.dtype("S16")
"""Fixed-length ASCII for shape and outcome names: plain h5py reads them as numpy bytes. Longer names
are refused (``text_array``), never cut: shapes are registered with names of at most 16 bytes."""


def text_array(values) -> np.ndarray:
    """``values`` as ``TEXT``; a name longer than the field raises instead of being cut silently."""
    names = np.asarray(values, dtype=object)
    too_long = sorted({str(v) for v in names.ravel() if len(str(v).encode()) > TEXT.itemsize})
    if too_long:
        raise ValueError(f"names {too_long} are longer than the dataset's {TEXT.itemsize}-byte text field")
    return names.astype(TEXT)

ROW_FIELDS = (
    Field("episode", I64, "-", "episode index in the whole dataset"),
    Field("agent", I32, "-", "UAV index within the episode"),
    Field("step", I32, "-", "control step of the observation, 0 at reset"),
    Field("depth", np.dtype("uint16"), "mm", "newest depth frame, one per variant",
          lambda layout: (len(layout.variants), layout.image_size, layout.image_size)),
    Field("d_min", F32, "m", "minimum of each variant's stored depth frame", lambda layout: (len(layout.variants),)),
    Field("pose", F32, "m, rad", "world x, y, z, roll, pitch, yaw at the observation", lambda layout: (6,)),
    Field("velocity", F32, "m/s", "body-frame velocity at the observation", lambda layout: (3,)),
    Field("goal", F32, "m", "body-frame goal relative to the UAV", lambda layout: (3,)),
    Field("action", F32, "-", "behaviour action in [-1, 1] (forward, vertical, yaw rate)", lambda layout: (3,)),
    Field("reward", F32, "-", "reward received for the action"),
    Field("terminal", BOOL, "-", "the UAV arrived or crashed on this step (its last row)"),
    Field("truncated", BOOL, "-", "the episode hit its step limit on this step"),
)
ROW_FIELD_NAMES = tuple(f.name for f in ROW_FIELDS)

EPISODE_FIELDS = (
    Field("episode", I64, "-", "episode index in the whole dataset"),
    Field("reset_seed", I64, "-", "seed given to env.reset, from SeedSequence([seed, episode])"),
    Field("policy_seed", I64, "-", "seed of the behaviour policy for this episode"),
    Field("row_start", I64, "-", "first row of the episode in this file"),
    Field("row_count", I64, "-", "number of rows of the episode"),
    Field("steps", I32, "-", "control steps the episode lasted"),
    Field("start", F32, "m", "world start position per UAV", lambda layout: (layout.num_uavs, 3)),
    Field("goal_position", F32, "m", "world goal position per UAV", lambda layout: (layout.num_uavs, 3)),
    Field("obstacle_position", F32, "m", "world obstacle centres (same in every variant)",
          lambda layout: (layout.num_obstacles, 3)),
    Field("obstacle_yaw", F32, "rad", "obstacle yaw (same in every variant)", lambda layout: (layout.num_obstacles,)),
    Field("obstacle_shape", TEXT, "-", "obstacle shape per variant, in variant order",
          lambda layout: (len(layout.variants), layout.num_obstacles)),
    Field("outcome", TEXT, "-", "per UAV: arrived, obstacle, uav, floor, out_of_volume, timeout",
          lambda layout: (layout.num_uavs,)),
    Field("path_length", F32, "m", "flown path length per UAV", lambda layout: (layout.num_uavs,)),
    Field("flight_time", F32, "s", "time in the air per UAV", lambda layout: (layout.num_uavs,)),
    Field("start_goal_distance", F32, "m", "straight start-goal distance per UAV", lambda layout: (layout.num_uavs,)),
)
EPISODE_FIELD_NAMES = tuple(f.name for f in EPISODE_FIELDS)
EPISODES_GROUP = "episodes"

FINAL_OBSERVATION = ("depth", "d_min", "pose", "velocity", "goal")
"""What the collector hands the writer per UAV; the writer adds episode, agent and row."""
_ROW_FIELD = {f.name: f for f in ROW_FIELDS}
FINAL_FIELDS = (
    _ROW_FIELD["episode"], _ROW_FIELD["agent"],
    Field("row", I64, "-", "the UAV's last row in this file (its terminal or truncated row)"),
) + tuple(dataclasses.replace(_ROW_FIELD[name],
                              description=f"after the UAV's last action: {_ROW_FIELD[name].description}")
          for name in FINAL_OBSERVATION)
FINAL_FIELD_NAMES = tuple(f.name for f in FINAL_FIELDS)
FINAL_GROUP = "final"
"""One entry per UAV per episode, ordered like the rows by (episode, agent): the observation that
followed the UAV's last row. Every other row's next observation is the row after it."""

ATTR_UNIT = "unit"
"""Every array's unit (``-`` for counts, flags and names); ``description`` says what it holds."""
ATTR_DESCRIPTION = "description"


def has_final(version: int) -> bool:
    return version >= FIRST_VERSION_WITH_FINAL


def groups(version: int) -> tuple[tuple[str, tuple[Field, ...]], ...]:
    """(group path, fields) of a file of ``version``; the row fields live at the file's root."""
    layout = (("", ROW_FIELDS), (EPISODES_GROUP, EPISODE_FIELDS))
    return layout + (((FINAL_GROUP, FINAL_FIELDS),) if has_final(version) else ())


def label(group: str, name: str) -> str:
    return f"{group}/{name}" if group else name

# File attributes every shard and packed file carries.
ATTR_FORMAT = "format"
ATTR_VERSION = "version"
ATTR_VARIANTS = "variants"
ATTR_CONFIG = "config"
"""JSON of the collect settings that decide the data (the manifest holds the full config)."""
ATTR_FINGERPRINT = "fingerprint"
"""sha256 of the settings that decide the data; shards of one dataset share it."""
ATTR_FIRST_EPISODE = "first_episode"
ATTR_EPISODE_COUNT = "episode_count"
ATTR_ROWS = "rows"
ATTR_COMPRESSION = "compression"
ATTR_CRL_VERSION = "crl_version"
ATTR_MANIFEST = "manifest"
ATTR_CONTENT_SHA256 = "content_sha256"
"""Packed files: sha256 over every array's values (``shard.content_sha256``), checked by ``crl data check``."""
ATTR_STATS = "stats"
"""Packed files: the folder's ``stats.json`` contents (``crl.data.stats``), so the statistics travel with the file."""
"""Packed files only: the JSON manifest of the folder they were packed from."""


def depth_to_millimetres(depth_m: np.ndarray) -> np.ndarray:
    """Metres -> uint16 millimetres, rounded; refuses values uint16 can't hold instead of wrapping."""
    # float32 keeps millimetres exact to well under 0.01 mm up to 65 m; NaN fails both bounds.
    millimetres = np.rint(np.asarray(depth_m, dtype=np.float32) * np.float32(DEPTH_SCALE))
    low, high = (millimetres.min(), millimetres.max()) if millimetres.size else (0, 0)
    if not (0 <= low and high <= np.iinfo(np.uint16).max):
        raise ValueError(f"depth outside 0..65.535 m or not finite: [{low / DEPTH_SCALE}, {high / DEPTH_SCALE}]")
    return millimetres.astype(np.uint16)


def millimetres_to_metres(depth_mm: np.ndarray) -> np.ndarray:
    return np.asarray(depth_mm, dtype=np.float32) / np.float32(DEPTH_SCALE)


def stack_rows(row: int, step: int, stack: int) -> np.ndarray:
    """Rows of the frames stacked for ``row`` (oldest first); the first frame repeats at episode start.

    Rows of one UAV in one episode are consecutive with steps 0, 1, 2, ..., so the frame ``j``
    steps back is row ``row - j`` unless that would cross the episode start.
    """
    back = np.arange(stack - 1, -1, -1)
    return row - np.minimum(back, step)


def dataset_options(compression: str) -> dict:
    """h5py ``create_dataset`` keywords for a compression name (fletcher32 checksums every chunk)."""
    if compression == "gzip":
        return {"compression": "gzip", "compression_opts": 4, "shuffle": True, "fletcher32": True}
    if compression == "lzf":
        return {"compression": "lzf", "shuffle": True, "fletcher32": True}
    if compression == "zstd":
        try:
            import hdf5plugin
        except ImportError:
            from crl.errors import UserError

            raise UserError("compression 'zstd' needs hdf5plugin: pip install 'crl[blosc]'") from None
        return {**hdf5plugin.Blosc(cname="zstd", clevel=5, shuffle=hdf5plugin.Blosc.BITSHUFFLE), "fletcher32": True}
    if compression == "none":
        return {"fletcher32": True}
    raise ValueError(f"unknown compression {compression!r}")


def rows_per_chunk(layout: Layout, target_bytes: int = 128 * 1024) -> int:
    """Whole rows per depth chunk, close to ``target_bytes`` (64-256 KiB: large enough to compress well,
    small enough to read one row cheaply)."""
    row_bytes = len(layout.variants) * layout.image_size**2 * 2
    return max(1, target_bytes // row_bytes)
