"""``stats.json``: what a dataset holds in numbers, computed in one streaming pass (flat memory).

Depth is counted into one histogram of its uint16 millimetres per variant (65,536 bins, 0.5 MiB
each), so mean, std, min, max, percentiles and the share of pixels at ``depth_max`` (nothing in
range) are exact, and the same whatever the order the blocks come in. The low-dimensional fields
(velocity, goal, action, reward, d_min) get per-component mean, std, min and max from float64
sums, the counts come from the episode tables. Stds are population stds (``ddof=0``), as
LeRobot's ``stats.json`` has them, for normalising an encoder's inputs.

``crl data card`` writes the file beside the manifest, ``crl collect`` when it finishes a dataset,
``crl data pack`` carries it into the packed file's ``stats`` attribute, and ``crl data check``
recomputes it while it reads the data and names the first value that disagrees (``stats_disagreement``).
"""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path

import numpy as np

from crl.data import schema
from crl.data.manifest import layout_of, open_dataset
from crl.data.shard import open_h5
from crl.errors import UserError

STATS_NAME = "stats.json"
STATS_FORMAT = "crl-dataset-stats"
STATS_VERSION = 1
BLOCK_ROWS = 1024
"""Rows read at once: a few MiB of depth at 84 px and three variants."""
PERCENTILES = (5, 50, 95)
FIELDS = ("velocity", "goal", "action", "reward", "d_min")
"""Row fields summarised per component (d_min: one component per variant)."""
_UNITS = {field.name: field.unit for field in schema.ROW_FIELDS}
_DEPTH_BINS = int(np.iinfo(np.uint16).max) + 1


class StatsAccumulator:
    """Sums of one pass over a dataset's rows; ``add_depth`` and ``add_rows`` may come from separate reads
    (``crl data check`` feeds the depth blocks it reads anyway)."""

    def __init__(self, manifest: dict):
        self.manifest = manifest
        self.layout = layout_of(manifest)
        self.depth_max_mm = int(round(float(manifest["config"]["sim"]["depth_max"]) * schema.DEPTH_SCALE))
        self.histograms = np.zeros((len(self.layout.variants), _DEPTH_BINS), dtype=np.int64)
        self.sums: dict[str, dict[str, np.ndarray]] = {}
        self.rows = 0
        self.episodes = 0
        self.outcomes: Counter[str] = Counter()
        self.steps: Counter[int] = Counter()
        self.obstacles = {variant: Counter() for variant in self.layout.variants}

    def add_depth(self, block: np.ndarray) -> None:
        """uint16 mm [rows, variants, H, W]."""
        for index in range(block.shape[1]):
            self.histograms[index] += np.bincount(block[:, index].ravel(), minlength=_DEPTH_BINS)

    def add_rows(self, handle) -> None:
        """The low-dimensional fields and the episode table of one open HDF5 file, in blocks."""
        rows = handle["episode"].shape[0]
        self.rows += rows
        for start in range(0, rows, BLOCK_ROWS):
            for name in FIELDS:
                values = handle[name][start:start + BLOCK_ROWS].astype(np.float64)
                values = values.reshape(len(values), -1)  # reward [rows] -> [rows, 1]
                sums = self.sums.setdefault(name, {"sum": 0.0, "square": 0.0, "min": np.inf, "max": -np.inf})
                sums["sum"] = sums["sum"] + values.sum(axis=0)
                sums["square"] = sums["square"] + np.square(values).sum(axis=0)
                if len(values):
                    sums["min"] = np.minimum(sums["min"], values.min(axis=0))
                    sums["max"] = np.maximum(sums["max"], values.max(axis=0))
        table = handle[schema.EPISODES_GROUP]
        self.episodes += table["episode"].shape[0]
        for start in range(0, table["episode"].shape[0], BLOCK_ROWS):
            self.outcomes.update(_names(table["outcome"][start:start + BLOCK_ROWS]))
            self.steps.update(int(s) for s in table["steps"][start:start + BLOCK_ROWS])
            shapes = table["obstacle_shape"][start:start + BLOCK_ROWS]  # [episodes, variants, obstacles]
            for index, variant in enumerate(self.layout.variants):
                self.obstacles[variant].update(_names(shapes[:, index]))

    def merge(self, other: StatsAccumulator) -> None:
        """Add another accumulator's sums (one shard's, from a worker process): in shard order, the same
        statistics as one pass, to the last bits of the float sums."""
        self.histograms += other.histograms
        for name, theirs in other.sums.items():
            mine = self.sums.setdefault(name, {"sum": 0.0, "square": 0.0, "min": np.inf, "max": -np.inf})
            mine["sum"], mine["square"] = mine["sum"] + theirs["sum"], mine["square"] + theirs["square"]
            mine["min"], mine["max"] = np.minimum(mine["min"], theirs["min"]), np.maximum(mine["max"], theirs["max"])
        self.rows += other.rows
        self.episodes += other.episodes
        self.outcomes.update(other.outcomes)
        self.steps.update(other.steps)
        for variant, counts in other.obstacles.items():
            self.obstacles[variant].update(counts)

    def add_file(self, handle) -> None:
        self.add_rows(handle)
        depth = handle["depth"]
        for start in range(0, depth.shape[0], BLOCK_ROWS):
            self.add_depth(depth[start:start + BLOCK_ROWS])

    def result(self) -> dict:
        """What ``stats.json`` holds (plain JSON types; None where no row defines a value)."""
        m = self.manifest
        return {
            "format": STATS_FORMAT, "version": STATS_VERSION, "fingerprint": m["fingerprint"],
            "rows": self.rows, "episodes": self.episodes, "uav_episodes": sum(self.outcomes.values()),
            "variants": list(self.layout.variants), "image_size": self.layout.image_size,
            "depth_max": self.depth_max_mm / schema.DEPTH_SCALE,
            "outcomes": dict(sorted(self.outcomes.items())),
            "episode_steps": _steps_summary(self.steps),
            "obstacles": {variant: dict(sorted(counts.items())) for variant, counts in self.obstacles.items()},
            "depth": {variant: self._depth_summary(histogram)
                      for variant, histogram in zip(self.layout.variants, self.histograms)},
            "fields": {name: self._field_summary(name) for name in FIELDS},
        }

    def _depth_summary(self, histogram: np.ndarray) -> dict:
        count = int(histogram.sum())
        if count == 0:
            return {"unit": "m", "pixels": 0, **dict.fromkeys(("mean", "std", "min", "max", "at_depth_max"))}
        values = np.arange(_DEPTH_BINS, dtype=object)  # Python ints: exact sums at any dataset size
        used = np.flatnonzero(histogram)
        counts = histogram[used].astype(object)
        total, squares = int((values[used] * counts).sum()), int((values[used] ** 2 * counts).sum())
        cumulative = np.cumsum(histogram)
        scale = schema.DEPTH_SCALE
        summary = {"unit": "m", "pixels": count, "mean": total / count / scale,
                   "std": math.sqrt(count * squares - total * total) / count / scale,
                   "min": int(used[0]) / scale, "max": int(used[-1]) / scale}
        for q in PERCENTILES:  # nearest rank: the smallest value with at least q % of the pixels at or below it
            summary[f"p{q}"] = int(np.searchsorted(cumulative, math.ceil(q / 100 * count))) / scale
        summary["at_depth_max"] = int(histogram[self.depth_max_mm:].sum()) / count
        return summary

    def _field_summary(self, name: str) -> dict:
        sums = self.sums.get(name)
        if sums is None or self.rows == 0:
            return {"unit": _UNITS[name], **dict.fromkeys(("mean", "std", "min", "max"))}
        mean = sums["sum"] / self.rows
        std = np.sqrt(np.maximum(sums["square"] / self.rows - mean**2, 0.0))
        return {"unit": _UNITS[name], **{key: [float(v) for v in np.atleast_1d(value)] for key, value in
                                          (("mean", mean), ("std", std), ("min", sums["min"]), ("max", sums["max"]))}}


def _names(values: np.ndarray) -> list[str]:
    return [v.decode() if isinstance(v, bytes) else str(v) for v in np.asarray(values).ravel()]


def _steps_summary(steps: Counter) -> dict:
    episodes = sum(steps.values())
    if not episodes:
        return dict.fromkeys(("mean", "min", "max"))
    return {"mean": sum(s * n for s, n in steps.items()) / episodes, "min": min(steps), "max": max(steps)}


def dataset_stats(path: str | Path) -> dict:
    """``stats.json``'s contents for a complete dataset folder or packed file, in one pass over its rows."""
    dataset = open_dataset(path)
    accumulator = StatsAccumulator(dataset.manifest)
    for file in dataset.files:
        with open_h5(file) as handle:
            accumulator.add_file(handle)
    return accumulator.result()


def read_stats(path: Path) -> dict | None:
    """A folder's ``stats.json`` or a packed file's ``stats`` attribute, or None where there is none; an
    unreadable one is a one-line UserError."""
    path = Path(path)
    if path.is_file():
        where, fix = f"{str(path)!r}'s {schema.ATTR_STATS} attribute", "pack its folder again"
        try:
            with open_h5(path) as handle:
                text = handle.attrs.get(schema.ATTR_STATS)
        except OSError as error:
            raise UserError(f"{where} is not readable ({error}); {fix}") from None
        if text is None:
            return None
    else:
        where, fix = repr(str(path / STATS_NAME)), f"rewrite it with crl data card {path}"
        if not (path / STATS_NAME).is_file():
            return None
        try:
            text = (path / STATS_NAME).read_text()
        except OSError as error:
            raise UserError(f"{where} is not readable ({error}); {fix}") from None
    try:
        stats = json.loads(text)
    except ValueError as error:
        raise UserError(f"{where} is not readable JSON ({error}); {fix}") from None
    if not isinstance(stats, dict) or stats.get("format") != STATS_FORMAT:
        raise UserError(f"{where} is not a crl {STATS_FORMAT} file; {fix}")
    return stats


def stats_disagreement(stored, computed, where: str = "") -> str | None:
    """The first place ``stored`` (read from ``stats.json``) differs from ``computed``, as one phrase; None if
    they agree (floats to 1e-9 relative: JSON keeps them exactly, the tolerance covers nothing but printing)."""
    if isinstance(computed, dict) and isinstance(stored, dict):
        for key in sorted(set(computed) | set(stored)):
            inner = f"{where}.{key}" if where else key
            if key not in stored or key not in computed:
                return f"{inner} is {'missing there' if key not in stored else 'not in the data'}"
            found = stats_disagreement(stored[key], computed[key], inner)
            if found:
                return found
        return None
    if isinstance(computed, list) and isinstance(stored, list) and len(computed) == len(stored):
        for index, (a, b) in enumerate(zip(stored, computed)):
            found = stats_disagreement(a, b, f"{where}[{index}]")
            if found:
                return found
        return None
    numbers = (int, float)
    if isinstance(computed, numbers) and isinstance(stored, numbers) and not isinstance(stored, bool):
        if math.isclose(stored, computed, rel_tol=1e-9, abs_tol=1e-12):
            return None
    elif stored == computed:
        return None
    return f"{where} is {stored!r} there, {computed!r} in the data"
