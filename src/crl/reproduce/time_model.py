"""How long the study takes: measured CPU costs per unit of work, assumed GPU rates for the stages that train on
CUDA, and the schedule with ``--jobs``."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from crl.config import CollectConfig, EvaluateConfig, FinetuneConfig, PretrainConfig
from crl.config.evaluate import PolicySpec
from crl.config.worlds import world_name
from crl.errors import UserError
from crl.evaluate.between_runs import POSITIVE_CONTROL, RANDOM_ARM
from crl.evaluate.paper import arm_method
from crl.evaluate.suites import suite_scenarios
from crl.finetune.algorithms import get_algorithm
from crl.policy_source import BUILT_IN
from crl.pretrain.objectives import get_objective
from crl.progress import duration as _duration
from crl.reproduce.stages import Stage

# ---------------------------------------------------------------- time model
# CPU seconds per unit of work on one core of the 2-core machine this was sized on, at 84 x 84 px
# (torch at one thread; process time, so that the machine's other users did not inflate them).
# Rendering and convolutions scale with the pixel count. Measured in isolation: a CRL step on 128
# pairs 2.6 s, on 64 pairs 1.0 s; a frozen-encoder SAC update at hidden 1024 50 ms, at 256 5.4 ms;
# an online-crl update on 128 image stacks 3.4 s; an env step of 8 UAVs 3.2 ms. Checked against
# whole runs at the cpu preset: finetune 8 episodes x 400 updates took 38.8 CPU-s (5.6 ms per update
# plus 2.8 ms per flown UAV-step: env, policy, replay), evaluate 6 episodes 11.9 CPU-s (2.8-3.2 ms
# per flown UAV-step; the policy acts for the whole batch of UAVs every step). Pretraining was refitted on
# the cpu study (300 steps of 64 instants x 3 views at 84 px, --jobs 2 on a quiet machine): CRL 617-632 s,
# the flown-view RAE, which encodes one view of the three it reads, 280-307 s.
SECONDS: dict[str, float] = {
    "collect_row": 2.5e-3,
    "pretrain_image": 2.2 / 256,  # per image the objective encodes, forward + backward
    "pretrain_read": 0.43 / 256,  # per image of every variant read from the dataset
    "pretrain_overhead": 15.0,  # Lightning start, validation, export, probes
    "sac_latent_base": 2.0e-3,
    "sac_latent_hidden": 48e-3,  # x (hidden / 1024)^2 x batch / 128
    "uav_step_trained": 2.8e-3,  # env + policy (+ replay while training), per flown UAV-step
    "uav_step_scripted": 0.8e-3,
    "oracle_plan": 1.2e-3,  # the oracle's planning per UAV-step, timed in flight (benchmarks/bench_flight.py: 1.13 ms)
    "run_overhead": 3.0,
    "evaluate_start": 12.0,  # worker processes starting, each task building its world (a study-world residual)
}
SAC_IMAGE_SECONDS = {"online-crl": 3.4, "scratch": 2.4, "slow": 1.5}
"""SAC on images, per update of 128 stacks, by encoder mode (the rest of ``SECONDS`` is per unit of its own)."""
FLIGHT_FRACTION = {"collect": 0.25, "finetune": 0.6, "evaluate": 0.3}
"""Mean share of the step limit a UAV flies in the default world (measured: scripted collection 33 of 150 steps, an
early finetune 0.54; evaluated policies 0.52 when young, 0.26 when trained, as in the cpu study's 91-94 % success).
Evaluation also flies a best policy that is the last one only once (24 of the study's 36 listed), which the
plan cannot know, so its estimate stays on the high side."""
WORLD_FLIGHT_FRACTION = {
    "study": {"collect": 0.33, "finetune": 0.20, "evaluate": 0.16, "seeker": 0.10, "scripted": 0.27},
}
"""The same shares where a world's step limit is far above its flights (the ``study`` world's 200 steps): measured
on a cpu-preset study of one run (collection 31,770 rows of 96,000; a 20-episode DAgger run's training flights
6,281 UAV-steps of 32,000; its evaluation 0.16 of the limit, the oracle's 0.16, the seeker's 0.10, the scripted
avoider's 0.27). A built-in policy's own entry, where it has one, is its evaluation share."""
WORLD_COLLECT_ROW = {"study": 5.3e-3}
"""``SECONDS["collect_row"]`` in a world whose obstacles cover more of each view (the ``study`` world's eight 2 m
obstacles: 31,770 rows of 3 variants in 100 s on 2 workers, 6.3 ms per row and worker)."""


def flight_fraction(sim, kind: str, policy: str = "") -> float:
    """The share of ``sim``'s step limit a UAV flies in a stage of ``kind``; ``policy``: an evaluated built-in's."""
    measured = WORLD_FLIGHT_FRACTION.get(world_name(sim), {})
    return measured.get(policy, measured.get(kind, FLIGHT_FRACTION[kind]))


# GPU rates, for stages whose config trains on CUDA (finetune ``device`` cuda, pretrain ``accelerator`` gpu).
# ASSUMPTIONS, NOT MEASUREMENTS: no CUDA machine has been lent to this project, so benchmarks/gpu_smoke.sh has never
# run; its figures replace these once it does. Everything else keeps its measured CPU cost on the node: PyBullet
# renders and steps on the CPU, the dataset is read and decompressed on the CPU, and each core of the node is taken to
# fly a trained policy at this machine's rate (``SECONDS["uav_step_trained"]``: 2.8 ms, about 357 UAV-steps/s).
GPU_SAC_UPDATES_PER_S = 50.0
"""Assumed SAC updates/s of one finetune stage on a frozen encoder's latents (hidden 1024, batch 128: the defaults,
not rescaled for others) while up to 16 such stages share one GPU (about 800/s for the GPU; small MLPs are bound
by kernel launches, not arithmetic). The CPU's measured rate is 20/s per core (50 ms). SAC on images
(``online-crl``, ``slow``, ``scratch``) keeps its CPU cost: its GPU rate is not modelled."""
GPU_PRETRAIN_IMAGES_PER_S = 5_000.0
"""Assumed images/s the pretraining objective encodes (forward + backward) in one pretrain stage on the GPU at 84 px
while the study's pretrainings share it. The CPU's measured rate is 116/s per core (8.6 ms). Reading the dataset
(``SECONDS["pretrain_read"]``, 1.7 ms per image on one core) stays on the CPU and then dominates."""
PLAN_CORES_ENV = "CRL_PLAN_CORES"
"""Environment variable: the cores of the machine a plan is for, where it is not the machine planning it (a dry run
of a 16-core GPU node's study on a laptop: ``CRL_PLAN_CORES=16``); unset, this machine's CPU count."""


def plan_cores() -> int:
    """Cores a collection or evaluation's ``workers`` can use: ``PLAN_CORES_ENV``, else this machine's CPU count."""
    value = os.environ.get(PLAN_CORES_ENV, "").strip()
    if not value:
        return os.cpu_count() or 1
    if not value.isdigit() or int(value) < 1:
        raise UserError(f"{PLAN_CORES_ENV}={value!r} is not valid; give the planned machine's cores, e.g. 16")
    return int(value)


def _pixels(sim) -> float:
    return max((sim.image_size / 84) ** 2, 0.15)


def estimate_collect(cfg: CollectConfig) -> float:
    rows = cfg.episodes * cfg.sim.num_uavs * cfg.sim.max_steps * flight_fraction(cfg.sim, "collect")
    row = WORLD_COLLECT_ROW.get(world_name(cfg.sim), SECONDS["collect_row"])
    per_row = row * _pixels(cfg.sim) * (0.6 + 0.4 * len(cfg.variants) / 2)
    return SECONDS["run_overhead"] + rows * per_row / max(1, min(cfg.workers, plan_cores()))


def estimate_pretrain(cfg: PretrainConfig, collect: CollectConfig) -> float:
    rows = collect.episodes * collect.sim.num_uavs * collect.sim.max_steps * flight_fraction(collect.sim, "collect")
    steps_per_epoch = max(1, int(rows * (1 - cfg.val_fraction)) // cfg.batch_size)
    steps = steps_per_epoch * cfg.max_epochs
    if cfg.max_steps > 0:
        steps = min(steps, cfg.max_steps)
    variants = len(cfg.variants or collect.variants)
    encoded = 1 if get_objective(cfg.objective).views == "flown" else variants
    image = 1 / GPU_PRETRAIN_IMAGES_PER_S if cfg.accelerator in ("gpu", "cuda") else SECONDS["pretrain_image"]
    per_row = variants * SECONDS["pretrain_read"] + encoded * image
    return SECONDS["pretrain_overhead"] + steps * cfg.batch_size * per_row * _pixels(collect.sim) * (
        1 + cfg.val_fraction / 3)


def estimate_finetune(cfg: FinetuneConfig) -> float:
    mode = cfg.mode_name
    if mode == "frozen" and cfg.device.startswith("cuda"):
        update = 1 / GPU_SAC_UPDATES_PER_S
    elif mode == "frozen":
        update = (SECONDS["sac_latent_base"]
                  + SECONDS["sac_latent_hidden"] * (cfg.hidden_dim / 1024) ** 2 * cfg.batch_size / 128)
    else:
        update = SAC_IMAGE_SECONDS[mode] * cfg.batch_size / 128 * _pixels(cfg.sim)
    episodes = cfg.episodes + cfg.eval_episodes * (1 + (cfg.episodes // cfg.eval_every if cfg.eval_every else 0))
    flying = episodes * cfg.sim.num_uavs * cfg.sim.max_steps * flight_fraction(cfg.sim, "finetune")
    # an imitation algorithm's teacher plans every training step the student flies
    teaching = cfg.episodes * cfg.sim.num_uavs * cfg.sim.max_steps * flight_fraction(cfg.sim, "finetune") * (
        SECONDS["oracle_plan"] if get_algorithm(cfg.algorithm).teacher == "oracle" else 0.0)
    return SECONDS["run_overhead"] + cfg.episodes * cfg.updates_per_episode * update + flying * SECONDS[
        "uav_step_trained"] * _pixels(cfg.sim) + teaching


def estimate_evaluate(cfg: EvaluateConfig) -> float:
    total = 0.0
    for scenario in suite_scenarios(cfg.suite, cfg.uav_counts, cfg.obstacle_counts, cfg.scene):
        sim = scenario.config(cfg.sim)
        limit = cfg.episodes * cfg.seeds * sim.num_uavs * sim.max_steps
        for policy in cfg.policies:
            source = policy.source if isinstance(policy, PolicySpec) else policy.rpartition("=")[2]
            uav_steps = limit * flight_fraction(sim, "evaluate", source if source in BUILT_IN else "")
            per_step = SECONDS["uav_step_scripted" if source in BUILT_IN else "uav_step_trained"] * _pixels(sim)
            total += uav_steps * (per_step + (SECONDS["oracle_plan"] if source == "oracle" else 0.0))
    return SECONDS["run_overhead"] + SECONDS["evaluate_start"] + total / max(1, min(cfg.workers, plan_cores()))


# ---------------------------------------------------------------- time with --jobs


def critical_paths(stages: list[Stage]) -> dict[str, float]:
    """Per stage: its estimate plus the longest chain of estimates of the stages that need it, transitively."""
    needed_by: dict[str, list[Stage]] = {}
    for stage in stages:
        for need in stage.needs:
            needed_by.setdefault(need, []).append(stage)
    paths: dict[str, float] = {}
    for stage in reversed(stages):  # plan order puts every stage after what it needs
        paths[stage.id] = stage.estimate_s + max((paths[s.id] for s in needed_by.get(stage.id, [])), default=0.0)
    return paths


def startable(waiting: list[Stage], running: list[Stage], finished: set[str], jobs: int,
              paths: dict[str, float] | None = None) -> list[Stage]:
    """The waiting stages to start now: what they need has finished and their cores are free (a stage wanting more
    cores than ``jobs`` starts alone); longest critical path first (``paths``), so that the pretraining every later
    finetune waits for is not left behind the finetunes that could run beside it, then plan order."""
    used = sum(s.cores for s in running)
    chosen = []
    order = sorted(waiting, key=lambda s: -paths[s.id]) if paths else waiting
    for stage in order:
        if all(n in finished for n in stage.needs) and (used + stage.cores <= jobs or used == 0):
            chosen.append(stage)
            used += stage.cores
    return chosen


def makespan(stages: list[Stage], jobs: int, done: set[str] | frozenset[str] = frozenset()) -> float:
    """Wall time of the stages left when up to ``jobs`` cores' worth run at once: the scheduler's own rule
    (``startable``: a stage starts once what it needs has finished and its cores are free, longest critical path
    first), on the estimates."""
    finish = {s.id: 0.0 for s in stages if s.id in done}
    running: list[tuple[float, Stage]] = []
    waiting = [s for s in stages if s.id not in done]
    paths = critical_paths(stages)
    now = 0.0
    while waiting or running:
        for stage in startable(waiting, [s for _, s in running], set(finish), jobs, paths):
            running.append((now + stage.estimate_s, stage))
            waiting.remove(stage)
        if not running:
            raise ValueError("the stages' needs form a cycle or name a missing stage")
        running.sort(key=lambda item: item[0])
        now, stage = running.pop(0)
        finish[stage.id] = now
    return now


@dataclass(frozen=True)
class _Work:
    """A stage as ``makespan`` sees it, for designs that have no plan yet."""

    id: str
    estimate_s: float
    needs: tuple[str, ...] = ()
    cores: int = 1


def design_seconds(pretrain_seeds: int, finetune_seeds: int, layouts: int, pretrain_s: Mapping[str, float],
                   finetune_s: Mapping[str, float], evaluate_s: float, jobs: int = 2, collect_s: float = 0.0,
                   anchor_finetune_s: Sequence[float] = (), anchor_evaluate_s: float = 0.0) -> float:
    """Wall time of a study design with ``jobs`` cores, from per-stage estimates the caller passes (measured in a
    pilot, ``pilot_costs``, or this module's ``estimate_*``), on the scheduler's own rule (``makespan``): a
    collection, then per arm (keys of ``finetune_s``) ``pretrain_seeds`` pretrainings (``pretrain_s[arm]`` seconds
    each; an arm absent from ``pretrain_s`` or at 0 trains on no pretrained encoder) and ``pretrain_seeds x
    finetune_seeds`` finetunes (``finetune_s[arm]`` each), the anchor runs whatever the design
    (``anchor_finetune_s``, one entry a run), then one evaluation of ``evaluate_s`` per (run, layout) on one core,
    spread over ``jobs`` cores, plus ``anchor_evaluate_s`` per layout for the built-in anchors."""
    work = [_Work("collect", collect_s)]
    for arm, finetune in finetune_s.items():
        for p in range(pretrain_seeds):
            needs = ("collect",)
            if pretrain_s.get(arm, 0.0) > 0:
                work.append(_Work(f"pretrain-{arm}-p{p}", pretrain_s[arm], needs))
                needs = (f"pretrain-{arm}-p{p}",)
            work += [_Work(f"finetune-{arm}-p{p}-f{f}", finetune, needs) for f in range(finetune_seeds)]
    work += [_Work(f"finetune-anchor-{i}", s, ("collect",)) for i, s in enumerate(anchor_finetune_s)]
    runs = [w.id for w in work if w.id.startswith("finetune-")]
    work.append(_Work("evaluate", (len(runs) * evaluate_s + anchor_evaluate_s) * layouts / jobs, tuple(runs), jobs))
    return makespan(work, jobs)


def pilot_costs(stages: list[Stage], seconds: Mapping[str, float], suite: str) -> dict:
    """``design_seconds``' per-stage estimates from a finished pilot (keyword arguments, bar the design):
    ``seconds`` (stage id -> wall seconds, as ``crl reproduce`` measures them; a stage without one counts its
    estimate); per arm the mean pretraining and finetune, the random-encoder anchor's and the positive control's runs
    apart (their number does not grow with the design); the evaluation of ``suite`` per (run, layout) on one core
    (its wall time x its cores, built-in anchors and every scene included)."""
    def took(stage: Stage) -> float:
        return float(seconds.get(stage.id, stage.estimate_s))

    by_id = {stage.id: stage for stage in stages}
    pretrain: dict[str, list[float]] = {}
    finetune: dict[str, list[float]] = {}
    anchors: list[float] = []
    for stage in stages:
        if stage.kind != "finetune":
            continue
        if stage.run is None:
            continue
        arm = stage.run.arm
        if arm_method(arm) in (RANDOM_ARM, POSITIVE_CONTROL):  # anchors: their runs do not grow with a design
            anchors.append(took(stage))
            continue
        finetune.setdefault(arm, []).append(took(stage))
        pretrain.setdefault(arm, []).extend(took(by_id[n]) for n in stage.needs if by_id[n].kind == "pretrain")
    evaluations = [s for s in stages if s.kind == "evaluate" and s.config.suite == suite]
    runs = sum(len(v) for v in finetune.values()) + len(anchors)
    layouts = evaluations[0].config.episodes * evaluations[0].config.seeds if evaluations else 0
    cpu = sum(took(s) * s.cores for s in evaluations)
    return {"collect_s": sum(took(s) for s in stages if s.kind == "collect"),
            "pretrain_s": {arm: sum(v) / len(v) for arm, v in pretrain.items() if v},
            "finetune_s": {arm: sum(v) / len(v) for arm, v in finetune.items()}, "anchor_finetune_s": anchors,
            "evaluate_s": cpu / (runs * layouts) if runs and layouts else 0.0}


LONG_RUN_S = 3 * 3600
"""A run estimated above this starts only when confirmed (``--yes``): no accidental 1,000-hour study."""


def confirm_long_run(what: str, estimate_s: float, confirmed: bool) -> None:
    """Refuse to start work estimated above ``LONG_RUN_S`` unless ``confirmed``."""
    if estimate_s > LONG_RUN_S and not confirmed:
        raise UserError(
            f"{what} is estimated at {_duration(estimate_s)} on this machine (the time model in crl.reproduce: "
            "measured CPU costs, assumed GPU rates), "
            f"above the {LONG_RUN_S / 3600:.0f} h that start without confirmation; add --yes to start it, "
            "or choose a smaller --preset")

