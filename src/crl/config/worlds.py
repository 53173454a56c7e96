"""Named worlds, and the identity every artifact records of the world it was made in.

A world is the part of ``SimConfig`` a study holds fixed from collection to test: obstacle size and
sizing rule, arena, flight band, path geometry, dynamics, episode length and reward. What the suites
vary on purpose inside a world (``CONDITIONS``: counts, shape, weather, noise) and how the camera sees
it (``OBSERVATION``, checked separately against each encoder's input spec) are not part of it. A policy
flown in a world whose identity differs from the one it was trained in is a transfer trial, never a
silent one.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from typing import Any

from crl.config.sim import SimConfig
from crl.registry import Registry

CONDITIONS = ("num_uavs", "num_obstacles", "shape", "mixed_shapes", "weather", "weather_intensity", "sensor_noise")
"""Varied by the suites' rows inside one world (figure 7's counts, table 5's shapes, table 6's weather)."""
OBSERVATION = ("image_size", "stack", "fov_deg", "depth_min", "depth_max", "depth_mode", "renderer")
NOT_WORLD = CONDITIONS + OBSERVATION + ("seed",)
"""Every other field is the world's: a new SimConfig field counts as part of it unless listed here."""

WORLDS: Registry[dict[str, Any]] = Registry("world")
"""Settings that make a named world, applied over ``SimConfig``'s defaults and a preset's scale."""
WORLDS.register("paper", {"obstacle_size": 1.0, "num_obstacles": 4, "shape_sizing": "paths"})
"""``SimConfig``'s defaults: the authors' layout at 1 m obstacles. Obstacles decide ~3-4 pp of a trained policy's
trials there (the first cpu study), too few for a shape effect to show."""
WORLDS.register("study", {"obstacle_size": 2.0, "num_obstacles": 8, "max_steps": 200, "shape_sizing": "paths"})
"""The study world (docs/world.md, chosen by a sweep with trained runs): trained SAC+RAE succeeds on 76 % of cube
trials, obstacles decide 22 pp of its outcomes, crashes outnumber timeouts, and SAC on a frozen random encoder
is 21 pp below it (2 runs each; the interval is wide). A 40 s episode (200 steps) turns the timeouts of larger
obstacles into outcomes."""
WORLDS.register("study-hard", {"obstacle_size": 2.5, "num_obstacles": 8, "max_steps": 200, "shape_sizing": "paths"})
"""The study world under the ``hard`` scene option (2.5 m obstacles): flown only as transfer."""
WORLDS.register("study-v1", {"obstacle_size": 1.5, "num_obstacles": 8, "shape_sizing": "matched"})
"""The first study world, where the committed pilot (docs/cpu_study/pilot) ran: 1.5 m obstacles, 150 steps, shapes
matched on straight lines; obstacles decide 12 pp of trained SAC+RAE's outcomes there."""
WORLDS.register("legacy", {"obstacle_size": 1.0, "num_obstacles": 4, "shape_sizing": "equal"})
"""The first cpu study's world (docs/cpu_study in git history): the paper's layout, shapes at equal size."""

def world_fields(sim: SimConfig) -> dict[str, Any]:
    """The fields that make ``sim``'s world, as plain data."""
    return {f.name: _plain(getattr(sim, f.name)) for f in dataclasses.fields(sim) if f.name not in NOT_WORLD}


def world_id(sim: SimConfig) -> str:
    """A short fingerprint of the world: equal for two configs exactly when their world fields are equal."""
    text = json.dumps(world_fields(sim), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def world_config(name: str, base: SimConfig | None = None) -> SimConfig:
    """``base`` (default: ``SimConfig()``) in the named world."""
    return dataclasses.replace(base or SimConfig(), **WORLDS.get(name))


def world_name(sim: SimConfig) -> str:
    """The registered world ``sim`` is in (at any image size, counts or shape), else ``custom-<id>`` (a smoke
    preset's short episodes too: the fingerprint, not the name, decides what is transfer)."""
    identity = world_id(sim)
    for name in WORLDS.names():
        if world_id(world_config(name)) == identity:
            return name
    return f"custom-{identity}"


def world_record(sim: SimConfig) -> dict[str, str]:
    """What an artifact stores of its world: the name a reader can look up and the fingerprint that decides."""
    return {"world": world_name(sim), "world_id": world_id(sim)}


DESCRIBED = ("obstacle_size", "num_obstacles", "shape_sizing", "arena", "max_steps")
"""What a plan or report shows of a world (the fingerprint covers every world field)."""


def describe_world(sim: SimConfig) -> str:
    """``study (obstacle_size 1.5, num_obstacles 8, ...; id 9e77...)``: one line for plans and reports."""
    shown = ", ".join(f"{name} {_plain(getattr(sim, name))}" for name in DESCRIBED)
    return f"{world_name(sim)} ({shown}; id {world_id(sim)})"


def _plain(value):
    return list(value) if isinstance(value, tuple) else value
