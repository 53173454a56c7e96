"""Range checks shared by the configs' ``validate()``: one-line UserErrors naming the bad key and value."""

from __future__ import annotations

import dataclasses
import math

from crl.errors import UserError

MAX_SEED = 2**32 - 1
"""Seeds must fit numpy's and Lightning's seed_everything (unsigned 32-bit)."""
MAX_EPISODES = 100_000
"""Collect: ~0.5 TB at the paper's scale; the manifest lists each episode's seeds (~2.5 MB at this bound)."""
MAX_UAVS = 100
MAX_OBSTACLES = 200
MAX_WORKERS = 1024
MAX_REPLAY = 10_000_000
"""Transitions; an image replay of this many 4-frame 84 px stacks would already need ~700 GB."""
MAX_SUBSTEPS = 10_000
"""Physics steps per control step (physics_hz x control_period): above it a single step takes minutes."""


def check_device(device: str) -> None:
    index = device.removeprefix("cuda:")
    if not (device in ("cpu", "cuda", "auto") or (device.startswith("cuda:") and index.isdigit())):
        raise UserError(f"unknown device {device!r}; choose cpu, cuda, cuda:N or auto")


def positive(name: str, value, accepted: str) -> None:
    if value is None or not value > 0:  # "not >": NaN fails too
        raise UserError(f"{name} {value} is not valid; need {accepted}")


class Above(float):
    """A lower bound the value must exceed, not reach: ``(Above(0.0), 1.0)`` is a learning rate's range."""


def within(section: str, config, ranges: dict[str, tuple]) -> None:
    """Each named field within its inclusive (low, high) bounds (an ``Above`` low excluded); None leaves a side open,
    and a field set to None (an optional setting left to its source, such as the data's stack) is not checked."""
    for name, (low, high) in ranges.items():
        value = getattr(config, name)
        if value is None:
            continue
        above = isinstance(low, Above)
        if (low is not None and not (value > low if above else value >= low)) or (
                high is not None and not value <= high):
            key = f"{section}.{name}" if section else name
            if above:
                accepted = f"> {float(low)}" + (f" and <= {high}" if high is not None else "")
            else:
                accepted = f"{low}..{high}" if low is not None and high is not None else (
                    f"<= {high}" if low is None else f">= {low}")
            raise UserError(f"{key} {value!r} is out of range; need {accepted}")


def check_ranges(section: str, config) -> None:
    """Every field of ``config`` within the ``range`` its metadata declares (``within``'s bounds), once per field."""
    within(section, config, {f.name: f.metadata["range"] for f in dataclasses.fields(config) if "range" in f.metadata})


def check_finite(config, where: str = "") -> None:
    """Every float setting (and tuple of floats) of ``config`` is a finite number: NaN passes every comparison."""
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        values = value if isinstance(value, tuple) else (value,)
        if any(isinstance(v, float) and not math.isfinite(v) for v in values):
            key = f"{where}.{f.name}" if where else f.name
            raise UserError(f"{key} {value!r} is not a finite number")
