"""Scenario suites (paper 4.3, tables 5-8, figure 7) and the episode seeds every method meets.

A scenario is a name and a few ``SimConfig`` overrides on top of the preset's world. Episode k
of evaluation seed j is seeded from (base seed, j, k) alone (the ``test`` stream of ``crl.seeds``), never from the method or the
scenario, so every method meets exactly the same episodes, and the scenarios of one suite that
keep the UAV and obstacle counts (shapes, weather) share the same layouts too: only the obstacle
shape or the weather differs between them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from crl.config import SEEN_SHAPES, SEEN_WEATHERS, SimConfig, validate
from crl.errors import check_choice
from crl.seeds import RULES, evaluation_episode

SUITES = ("generalisation", "shapes", "weather", "cuboids", "scale-uavs", "scale-obstacles")
STUDY_SCENARIOS = ("cube", "mixed", "no-obstacles")
"""The generalisation suite: the seen shape, unseen shapes (one drawn per obstacle) and a control without
obstacles, all on the same layouts (obstacles are drawn after the starts and goals), so that per layout
SR(unseen) - SR(cube) is the shape effect and SR(no obstacles) - SR(cube) what obstacles decide at all."""
SEED_RULE = RULES["test"]

SHAPE_ROWS = ("cube", "sphere", "triangle", "cylinder", "pentahedron", "cuboid", "mixed")  # table 5's order
WEATHER_ROWS = ("rain", "snow", "dust", "fog")  # table 6's order
UAV_COUNTS = (2, 4, 6, 8, 10, 12, 14)
OBSTACLE_COUNTS = (2, 4, 6, 8)
PLAYGROUND_OBSTACLES = 4  # "a playground scene that includes four unseen cuboid obstacles" (paper 4.3.3, 4.3.5)


@dataclass(frozen=True)
class Scenario:
    suite: str
    name: str
    label: str
    seen: bool | None
    """Whether training met this condition (cube/sphere, clear/rain); None where it does not apply."""
    sim: dict[str, Any] = field(default_factory=dict)
    """Overrides on the base ``SimConfig``."""
    count: int | None = None
    """The UAV or obstacle count a scale scenario varies (figure 7's x axis)."""

    def config(self, base: SimConfig) -> SimConfig:
        config = dataclasses.replace(base, **self.sim)
        validate(config)
        return config


def suite_scenarios(suite: str, uav_counts=UAV_COUNTS, obstacle_counts=OBSTACLE_COUNTS) -> list[Scenario]:
    """The scenarios of one suite, in the paper's row order."""
    check_choice("suite", suite, SUITES)
    if suite == "generalisation":
        return [Scenario(suite, "cube", "Cube", True, {"shape": "cube", "weather": "clear"}),
                Scenario(suite, "mixed", "Unseen shapes (mixed)", False, {"shape": "mixed", "weather": "clear"}),
                Scenario(suite, "no-obstacles", "No obstacles", None,
                         {"shape": "cube", "weather": "clear", "num_obstacles": 0})]
    if suite == "shapes":
        return [Scenario(suite, shape, shape.capitalize(), shape in SEEN_SHAPES, {"shape": shape, "weather": "clear"})
                for shape in SHAPE_ROWS]
    if suite == "weather":
        return [Scenario(suite, name, name.capitalize(), name in SEEN_WEATHERS, {"shape": "cube", "weather": name})
                for name in WEATHER_ROWS]
    cuboids = {"shape": "cuboid", "weather": "clear"}
    if suite == "cuboids":
        return [Scenario(suite, "cuboids", "Four cuboids", False, {**cuboids, "num_obstacles": PLAYGROUND_OBSTACLES})]
    if suite == "scale-uavs":
        return [Scenario(suite, f"uavs-{n}", f"{n} UAVs", False,
                         {**cuboids, "num_uavs": int(n), "num_obstacles": PLAYGROUND_OBSTACLES}, int(n))
                for n in uav_counts]
    return [Scenario(suite, f"obstacles-{n}", f"{n} obstacles", False, {**cuboids, "num_obstacles": int(n)}, int(n))
            for n in obstacle_counts]


def episode_seeds(seed: int, eval_seed: int, episodes: int) -> list[tuple[int, int]]:
    """(reset seed, policy seed) of each episode of one evaluation seed: a function of (seed, j, k) alone."""
    return [evaluation_episode(seed, eval_seed, k) for k in range(episodes)]
