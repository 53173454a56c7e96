"""Scenario suites (paper 4.3, tables 5-8, figure 7), registered by name, and the episode seeds every method meets.

A scenario is a name and a few ``SimConfig`` overrides on top of the preset's world. Episode k
of evaluation seed j is seeded from (base seed, j, k) alone (the ``test`` stream of ``crl.seeds``), never from
the method or the scenario, so every method meets exactly the same episodes, and the scenarios of one suite that
keep the UAV and obstacle counts (shapes, weather) share the same layouts too: only the obstacle
shape or the weather differs between them.

A new suite is one function decorated with ``@register_suite(name, title, first_column)`` that
returns its scenarios (see docs/extending.md).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from crl.config import SimConfig
from crl.registry import Registry
from crl.seeds import RULES, evaluation_episode
from crl.sim.env import check_sim
from crl.sim.shapes import SHAPES
from crl.sim.weather import WEATHERS

SEED_RULE = RULES["test"]

UAV_COUNTS = (2, 4, 6, 8, 10, 12, 14)
OBSTACLE_COUNTS = (2, 4, 6, 8)
SCENES: Registry[dict[str, Any]] = Registry("scene")
"""Scene options under every suite, as ``SimConfig`` overrides: ``paper`` is the base world as configured;
``hard`` (the secondary analysis) has 2.5 m obstacles on the paths, so that obstacles decide more trials
even of the scripted avoider (docs/dataset.md, benchmarks/bench_scene.py). It keeps the suites' counts,
so it composes with every suite."""
SCENES.register("paper", {})
SCENES.register("hard", {"obstacle_size": 2.5})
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
        """The base world with this scenario's overrides, its values and registered names checked."""
        config = dataclasses.replace(base, **self.sim)
        check_sim(config)
        return config


@dataclass(frozen=True)
class Suite:
    name: str
    scenarios: Callable[..., list[Scenario]]
    """``scenarios(uav_counts=..., obstacle_counts=...) -> [Scenario]`` in the table's row order."""
    title: str
    """The heading of its tables."""
    first_column: str
    """What its rows vary, heading the tables' first column."""
    figures: tuple[str, ...] = ()
    """The study report's figures it feeds: ``scalability`` (figure 7), ``trajectories`` (figure 8),
    ``distance_speed`` (figure 9)."""
    ablation: bool = False
    """``crl reproduce`` flies every arm in it (the main comparison's and the others), beside the scripted avoider."""
    unseen_question: bool = False
    """Its pooled unseen rows answer the paper's question with episodes resampled (the report's table 5 section)."""


SUITES: Registry[Suite] = Registry("suite")


def register_suite(name: str, title: str, first_column: str, figures: tuple[str, ...] = (), ablation: bool = False,
                   unseen_question: bool = False):
    """Decorator: ``scenarios(uav_counts, obstacle_counts)`` becomes suite ``name``; the rest is what the study
    report and plan do with it (``Suite``'s fields)."""

    def add(scenarios):
        SUITES.register(name, Suite(name, scenarios, title, first_column, tuple(figures), ablation, unseen_question))
        return scenarios

    return add


def suite_scenarios(suite: str, uav_counts=UAV_COUNTS, obstacle_counts=OBSTACLE_COUNTS,
                    scene: str = "paper") -> list[Scenario]:
    """The scenarios of one suite, in the paper's row order, in the world of the ``scene`` option."""
    world = SCENES.get(scene)
    return [dataclasses.replace(s, sim={**world, **s.sim})
            for s in SUITES.get(suite).scenarios(uav_counts=uav_counts, obstacle_counts=obstacle_counts)]


def shape_rows() -> tuple[str, ...]:
    """Table 5's rows: every registered shape (the paper's six first), then ``mixed``."""
    return SHAPES.names() + ("mixed",)


@register_suite("generalisation", "Generalisation: cube, unseen shapes and no obstacles on shared layouts (the study)",
                "Scene")
def generalisation(**counts) -> list[Scenario]:
    """The study's suite: the seen shapes, unseen shapes (one drawn per obstacle) and a control without obstacles,
    on the same layouts (obstacles are drawn after the starts and goals), so that per layout SR(unseen) - SR(cube)
    is the shape effect, SR(sphere) - SR(cube) a seen-shape control (near 0 once shapes block alike) and
    SR(no obstacles) - SR(cube) what obstacles decide at all."""
    return [Scenario("generalisation", "cube", "Cube", True, {"shape": "cube", "weather": "clear"}),
            Scenario("generalisation", "sphere", "Sphere (seen control)", True,
                     {"shape": "sphere", "weather": "clear"}),
            Scenario("generalisation", "mixed", "Unseen shapes (mixed)", False, {"shape": "mixed", "weather": "clear"}),
            Scenario("generalisation", "no-obstacles", "No obstacles", None,
                     {"shape": "cube", "weather": "clear", "num_obstacles": 0})]


@register_suite("shapes", "Obstacle shapes, clear weather (paper table 5)", "Obstacle shape",
                figures=("trajectories", "distance_speed"), unseen_question=True)
def shapes(**counts) -> list[Scenario]:
    return [Scenario("shapes", shape, shape.capitalize(), shape in SHAPES and SHAPES.get(shape).seen,
                     {"shape": shape, "weather": "clear"})
            for shape in shape_rows()]


@register_suite("weather", "Weather, cube obstacles (paper table 6)", "Weather", figures=("distance_speed",))
def weather(**counts) -> list[Scenario]:
    """Table 6's rows: every registered weather but clear (the base world's)."""
    return [Scenario("weather", name, name.capitalize(), model.seen, {"shape": "cube", "weather": name})
            for name, model in WEATHERS.items() if name != "clear"]


CUBOIDS = {"shape": "cuboid", "weather": "clear"}


@register_suite("cuboids", "Four unseen cuboids: methods and loss ablation (paper tables 7 and 8)", "Scene",
                ablation=True)
def cuboids(**counts) -> list[Scenario]:
    return [Scenario("cuboids", "cuboids", "Four cuboids", False, {**CUBOIDS, "num_obstacles": PLAYGROUND_OBSTACLES})]


@register_suite("scale-uavs", "Number of UAVs, four cuboids (paper figure 7, left)", "UAVs", figures=("scalability",))
def scale_uavs(uav_counts=UAV_COUNTS, **counts) -> list[Scenario]:
    return [Scenario("scale-uavs", f"uavs-{n}", f"{n} UAVs", False,
                     {**CUBOIDS, "num_uavs": int(n), "num_obstacles": PLAYGROUND_OBSTACLES}, int(n))
            for n in uav_counts]


@register_suite("scale-obstacles", "Number of obstacles, cuboids (paper figure 7, right)", "Obstacles",
                figures=("scalability",))
def scale_obstacles(obstacle_counts=OBSTACLE_COUNTS, **counts) -> list[Scenario]:
    return [Scenario("scale-obstacles", f"obstacles-{n}", f"{n} obstacles", False,
                     {**CUBOIDS, "num_obstacles": int(n)}, int(n))
            for n in obstacle_counts]


def episode_seeds(seed: int, eval_seed: int, episodes: int) -> list[tuple[int, int]]:
    """(reset seed, policy seed) of each episode of one evaluation seed: a function of (seed, j, k) alone."""
    return [evaluation_episode(seed, eval_seed, k) for k in range(episodes)]
