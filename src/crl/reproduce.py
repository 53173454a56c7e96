"""``reproduce(cfg)``: the whole study at one scale, written up in one ``REPORT.md``.

collect the paired dataset -> pretrain each objective (crl, rae, inv, decor) per pretrain seed
-> finetune a policy per finetune seed on each encoder (nested runs; every arm gets the same
finetune seeds) -> evaluate every suite on each run's selected policy -> REPORT.md with the
study's between-run statistics (``crl.evaluate.between_runs``).

With ``jobs`` > 1 independent stages run at once, each in a process of its own with its own torch
threads, as soon as the stages they need have finished; the time model (``makespan``) plans the
same way.

Each stage is the plain stage function (``collect``, ``pretrain``, ``finetune``, ``evaluate``)
called with a config built from the preset (the stages' own preset sections) and the
reproduce preset's reductions. A finished stage leaves ``stages/<id>.json`` holding its full
config; a rerun skips a stage whose marker holds the same config, resumes an interrupted
pretrain or finetune from its last checkpoint, and refuses a marker made with other settings.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import multiprocessing
import os
import shlex
import signal
import sys
import time
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from crl.collect import collect
from crl.config import (CollectConfig, EvaluateConfig, FinetuneConfig, PretrainConfig, ReproduceConfig, build,
                        dump_yaml, merge, preset_overrides, to_dict, validate)
from crl.checksums import verify_checksum
from crl.errors import UserError, check_choice
from crl.evaluate import evaluate
from crl.evaluate.between_runs import STUDY_SUITE, run_name
from crl.evaluate.runner import BUILT_IN
from crl.evaluate.study_report import write_report
from crl.evaluate.suites import SUITES, suite_scenarios
from crl.files import atomic_write_text
from crl.jsonio import strict_dumps
from crl.finetune import finetune
from crl.finetune.methods import baseline_names
from crl.locks import folder_lock
from crl.pretrain import pretrain
from crl.pretrain.objectives import get_objective
from crl.progress import duration as _duration
from crl.provenance import git_commit, machine  # noqa: F401 (re-exported: tests and notebooks read them here)
from crl.run_files import (CHECKPOINTS_DIR, CONFIGS_DIR, ENCODER_PT, LAST_CKPT, LAST_PT, METRICS_JSON, POLICY_PT,
                           REPORT_MD, REPRODUCE_YAML, STAGES_DIR, TABLE_MD)
from crl.sim.env import check_sim

REPORT = REPORT_MD
MAIN_METHODS = ("rae", "crl")
"""The paper's comparison (tables 5, 6, figure 7): the other objectives fly only the ablation suite."""
ABLATION_SUITES = ("cuboids",)
REFERENCE_POLICIES = ("scripted",)
"""Flown beside the trained policies in the ablation suite, to show what a hand-written controller reaches."""


@dataclass
class Stage:
    id: str
    kind: str
    config: Any
    describe: str
    estimate_s: float
    command: str
    needs: tuple[str, ...] = ()
    """Stages that must finish first (their outputs are this stage's inputs)."""
    cores: int = 1
    """Cores it keeps busy (collection and evaluation run ``workers`` processes)."""


@dataclass
class ReproduceResult:
    out: Path
    report: Path | None
    ran: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)
    estimate_s: float = 0.0
    notes: dict[str, str] = field(default_factory=dict)
    """How a stage ran when not plainly: resumed (and from what), or redone because its outputs were damaged."""
    wall_s: float = 0.0
    """Wall-clock time of the stages this call ran (with --jobs > 1 less than their sum)."""

    def summary(self) -> str:
        if self.report is None:
            return f"dry run: {len(self.ran) + len(self.skipped)} stages, estimated {_duration(self.estimate_s)}"
        return (f"{self.out}: ran {len(self.ran)} stage(s) in {_duration(self.wall_s)}, skipped {len(self.skipped)} "
                f"finished before; report {self.report}")


# ---------------------------------------------------------------- time model
# CPU seconds per unit of work on one core of the 2-core machine this was sized on, at 84 x 84 px
# (torch at one thread; process time, so that the machine's other users did not inflate them).
# Rendering and convolutions scale with the pixel count. Measured in isolation: a CRL step on 128
# pairs 2.6 s, on 64 pairs 1.0 s; a frozen-encoder SAC update at hidden 1024 50 ms, at 256 5.4 ms;
# an online-crl update on 128 image stacks 3.4 s; an env step of 8 UAVs 3.2 ms. Checked against
# whole runs at the cpu preset: finetune 8 episodes x 400 updates took 38.8 CPU-s (5.6 ms per update
# plus 2.8 ms per flown UAV-step: env, policy, replay), evaluate 6 episodes 11.9 CPU-s (2.8-3.2 ms
# per flown UAV-step; the policy acts for the whole batch of UAVs every step).
SECONDS = {
    "collect_row": 2.5e-3,
    "pretrain_image": 2.6 / 256,  # per image (batch x variants) forward + backward
    "pretrain_overhead": 15.0,  # Lightning start, validation, export, probes
    "sac_latent_base": 2.0e-3,
    "sac_latent_hidden": 48e-3,  # x (hidden / 1024)^2 x batch / 128
    "sac_image": {"online-crl": 3.4, "scratch": 2.4, "slow": 1.5},  # per update of 128 stacks
    "uav_step_trained": 2.8e-3,  # env + policy (+ replay while training), per flown UAV-step
    "uav_step_scripted": 0.8e-3,
    "run_overhead": 3.0,
}
FLIGHT_FRACTION = {"collect": 0.25, "finetune": 0.6, "evaluate": 0.55}
"""Mean share of the step limit a UAV flies (measured: scripted collection 33 of 150 steps, an early
finetune 0.54, an evaluated policy 0.52)."""


def _pixels(sim) -> float:
    return max((sim.image_size / 84) ** 2, 0.15)


def estimate_collect(cfg: CollectConfig) -> float:
    rows = cfg.episodes * cfg.sim.num_uavs * cfg.sim.max_steps * FLIGHT_FRACTION["collect"]
    per_row = SECONDS["collect_row"] * _pixels(cfg.sim) * (0.6 + 0.4 * len(cfg.variants) / 2)
    return SECONDS["run_overhead"] + rows * per_row / max(1, min(cfg.workers, os.cpu_count() or 1))


def estimate_pretrain(cfg: PretrainConfig, collect: CollectConfig) -> float:
    rows = collect.episodes * collect.sim.num_uavs * collect.sim.max_steps * FLIGHT_FRACTION["collect"]
    steps_per_epoch = max(1, int(rows * (1 - cfg.val_fraction)) // cfg.batch_size)
    steps = steps_per_epoch * cfg.max_epochs
    if cfg.max_steps > 0:
        steps = min(steps, cfg.max_steps)
    variants = len(cfg.variants or collect.variants)
    return SECONDS["pretrain_overhead"] + steps * cfg.batch_size * variants * SECONDS["pretrain_image"] * _pixels(
        collect.sim) * (1 + cfg.val_fraction / 3)


def estimate_finetune(cfg: FinetuneConfig) -> float:
    mode = cfg.mode_name
    if mode == "frozen":
        update = (SECONDS["sac_latent_base"]
                  + SECONDS["sac_latent_hidden"] * (cfg.hidden_dim / 1024) ** 2 * cfg.batch_size / 128)
    else:
        update = SECONDS["sac_image"][mode] * cfg.batch_size / 128 * _pixels(cfg.sim)
    episodes = cfg.episodes + cfg.eval_episodes * (1 + (cfg.episodes // cfg.eval_every if cfg.eval_every else 0))
    flying = episodes * cfg.sim.num_uavs * cfg.sim.max_steps * FLIGHT_FRACTION["finetune"]
    return SECONDS["run_overhead"] + cfg.episodes * cfg.updates_per_episode * update + flying * SECONDS[
        "uav_step_trained"] * _pixels(cfg.sim)


def estimate_evaluate(cfg: EvaluateConfig) -> float:
    total = 0.0
    for scenario in suite_scenarios(cfg.suite, cfg.uav_counts, cfg.obstacle_counts, cfg.scene):
        sim = scenario.config(cfg.sim)
        uav_steps = cfg.episodes * cfg.seeds * sim.num_uavs * sim.max_steps * FLIGHT_FRACTION["evaluate"]
        for policy in cfg.policies:
            built_in = policy.rpartition("=")[2] in BUILT_IN
            total += uav_steps * SECONDS["uav_step_scripted" if built_in else "uav_step_trained"] * _pixels(sim)
    return SECONDS["run_overhead"] + total / max(1, min(cfg.workers, os.cpu_count() or 1))


# ---------------------------------------------------------------- the plan


def stage_config(cls, cfg: ReproduceConfig, overrides: dict[str, Any], **settings):
    """The stage's config at the preset, with the reproduce reductions and this run's paths on top."""
    # Not build(): a stage's defaults alone need not be valid (finetune's frozen mode wants an encoder).
    config = merge(merge(cls(), preset_overrides(cls, cfg.preset)), overrides, cls.section)
    config = merge(config, settings)
    validate(config)
    return config


@dataclass(frozen=True)
class Arm:
    """One method of the study: what it trains (objective, encoder mode) and which runs it gets."""

    label: str
    """``<objective or baseline>-<encoder mode>``, e.g. ``crl-frozen``: the name every table uses."""
    method: str
    mode: str
    describe: str
    pretrain_seeds: tuple[int | None, ...]
    """``None``: no pretraining (table 7's baselines learn their encoder from scratch)."""
    finetune_seeds: tuple[int, ...]

    @property
    def main(self) -> bool:
        return self.method in MAIN_METHODS

    def run_name(self, pretrain_seed: int | None, finetune_seed: int) -> str:
        return run_name(self.label, pretrain_seed, finetune_seed)


def arms(cfg: ReproduceConfig) -> list[Arm]:
    """The study's arms: each objective's encoder under ``encoder_mode``, then table 7's baselines. RAE and CRL
    get every pretrain x finetune seed; the others the first pretrain seed x ``secondary_runs`` finetune seeds."""
    finetune_seeds = tuple(int(s) for s in cfg.finetune_seeds)
    few = finetune_seeds[:cfg.secondary_runs]
    out = []
    for objective in cfg.objectives:
        main = objective in MAIN_METHODS
        out.append(Arm(f"{objective}-{cfg.encoder_mode}", objective, cfg.encoder_mode,
                       f"{objective} encoder ({' + '.join(get_objective(objective).terms)}), {cfg.encoder_mode} in SAC",
                       tuple(int(s) for s in (cfg.pretrain_seeds if main else cfg.pretrain_seeds[:1])),
                       finetune_seeds if main else few))
    for baseline in cfg.baselines:
        out.append(Arm(f"{baseline}-scratch", baseline, "scratch", f"{baseline}: SAC+RAE from scratch on images",
                       (None,), few))
    return out


def lightning_device(device: str) -> dict[str, str]:
    """``--device`` in Lightning's terms: cuda:1 -> accelerator gpu on device index 1; auto stays Lightning's auto."""
    if device == "auto":
        return {}
    if device == "cpu":
        return {"accelerator": "cpu"}
    index = device.partition(":")[2]
    return {"accelerator": "gpu", **({"devices": f"{index},"} if index else {})}


def _config_file(cfg: ReproduceConfig, stage_id: str) -> str:
    return str(Path(cfg.out) / CONFIGS_DIR / f"{stage_id}.yaml")


def plan(cfg: ReproduceConfig) -> list[Stage]:
    """Every stage of the study, in an order that respects what each needs, with its config and estimated time."""
    validate(cfg)
    for name in cfg.objectives:
        get_objective(name)
    for name in cfg.baselines:
        check_choice("baseline", name, baseline_names())
    for name in cfg.suites:
        SUITES.check(name)
    out = Path(cfg.out)
    stages = []
    collect = stage_config(CollectConfig, cfg, cfg.collect, out=str(out / "data"), workers=cfg.workers)
    check_sim(collect.sim, collect.variants)
    stages.append(Stage("collect", "collect", collect,
                        f"{collect.episodes} episodes x {collect.sim.num_uavs} UAVs, {collect.sim.image_size} px, "
                        f"variants {','.join(collect.variants)}",
                        estimate_collect(collect), f"crl collect --config {_config_file(cfg, 'collect')}",
                        cores=min(cfg.workers, cfg.jobs)))
    runs: dict[str, list[Stage]] = {}
    for arm in arms(cfg):
        for pretrain_seed in arm.pretrain_seeds:
            encoder, needs, online = None, (), {}
            if pretrain_seed is not None:
                name = f"{arm.method}-p{pretrain_seed}"
                pretrain = stage_config(PretrainConfig, cfg, cfg.pretrain, data=collect.out,
                                        out=str(out / "pretrain" / name), objective=arm.method, seed=pretrain_seed,
                                        **lightning_device(cfg.device))
                steps = "" if pretrain.max_steps < 0 else f", at most {pretrain.max_steps} steps"
                stages.append(Stage(f"pretrain-{name}", "pretrain", pretrain,
                                    f"{arm.method}, pretrain seed {pretrain_seed}, {pretrain.max_epochs} epochs{steps}, "
                                    f"batch {pretrain.batch_size}", estimate_pretrain(pretrain, collect),
                                    f"crl pretrain {collect.out} --config {_config_file(cfg, f'pretrain-{name}')}",
                                    needs=("collect",)))
                encoder, needs = str(Path(pretrain.out) / ENCODER_PT), (f"pretrain-{name}",)
                # Online, each objective keeps its own loss while SAC trains (rae: reconstruction only).
                online = {"online_objective": arm.method} if arm.mode == "online-crl" else {}
            for finetune_seed in arm.finetune_seeds:
                name = arm.run_name(pretrain_seed, finetune_seed)
                if encoder is None:
                    settings = dict(overrides=cfg.baseline_finetune, method=arm.method, encoder_mode="scratch")
                else:  # the finetune method is "crl" for every pretrained encoder; its objective is the arm
                    settings = dict(encoder=encoder, encoder_mode=arm.mode, method="crl", **online)
                overrides = settings.pop("overrides", {})
                finetune = stage_config(FinetuneConfig, cfg, {**cfg.finetune, **overrides},
                                        out=str(out / "finetune" / name), seed=finetune_seed, device=cfg.device,
                                        **settings)
                stage = Stage(f"finetune-{name}", "finetune", finetune,
                              f"{arm.describe}; finetune seed {finetune_seed}, {finetune.episodes} episodes x "
                              f"{finetune.updates_per_episode} updates, hidden {finetune.hidden_dim}",
                              estimate_finetune(finetune), f"crl finetune --config {_config_file(cfg, f'finetune-{name}')}",
                              needs=needs)
                stages.append(stage)
                runs.setdefault(arm.label, []).append(stage)
    main = [a.label for a in arms(cfg) if a.main and a.label in runs] or list(runs)
    for suite in cfg.suites:
        labels = list(runs) if suite in ABLATION_SUITES else main
        specs = [f"{label}={run.config.out}:{cfg.selection}" for label in labels for run in runs[label]]
        if suite == STUDY_SUITE and cfg.sensitivity_last and cfg.selection != "last":
            specs += [f"{label}-last={run.config.out}:last" for label in main for run in runs[label]]
        if suite in ABLATION_SUITES:
            specs += list(REFERENCE_POLICIES)
        evaluate = stage_config(EvaluateConfig, cfg, cfg.evaluate, suite=suite, policies=specs,
                                episodes=cfg.eval_episodes, seeds=cfg.eval_seeds, workers=cfg.workers,
                                out=str(out / "eval" / suite))
        shown = list(dict.fromkeys(spec.partition("=")[0] for spec in specs))
        stages.append(Stage(f"evaluate-{suite}", "evaluate", evaluate,
                            f"{', '.join(shown)} ({cfg.selection} of each run"
                            f"{', and the last' if any(s.endswith(':last') for s in specs) and cfg.selection != 'last' else ''}"
                            f"); {evaluate.episodes} episodes x {evaluate.seeds} seed(s) per scenario",
                            estimate_evaluate(evaluate),
                            f"crl evaluate --config {_config_file(cfg, f'evaluate-{suite}')}",
                            needs=tuple(run.id for label in labels for run in runs[label]),
                            cores=min(cfg.workers, cfg.jobs)))
    return stages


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


def makespan(stages: list[Stage], jobs: int, done: set[str] = frozenset()) -> float:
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


REPRODUCE_SCALE = ("pretrain_seeds", "finetune_seeds", "secondary_runs", "encoder_mode", "baselines",
                   "baseline_finetune", "eval_episodes", "eval_seeds")
MACHINE_SETTINGS = ("device", "accelerator", "devices", "workers", "num_workers", "torch_threads")
"""Where and how fast a stage runs, not what it makes: a rerun on another machine may change them."""
NOT_SCALE = ("out", "data", "encoder", "policies", "seed", "objective", "method") + MACHINE_SETTINGS
"""Settings that are paths or machine choices, not the study's scale."""
LISTED_ABOVE = {("evaluate", "episodes"), ("evaluate", "seeds"), ("finetune", "encoder_mode"),
                ("finetune", "online_objective")}
"""Stage settings that follow from a reproduce setting and need no second line."""


def reductions(cfg: ReproduceConfig, stages: list[Stage]) -> list[tuple[str, Any, Any]]:
    """(setting, the paper's scale, this run) for every setting this run changes against ``--preset paper``."""
    paper = build(ReproduceConfig, "paper", out=cfg.out, objectives=cfg.objectives, suites=cfg.suites,
                  workers=cfg.workers)
    rows = [(f"reproduce.{name}", getattr(paper, name), getattr(cfg, name))
            for name in REPRODUCE_SCALE if getattr(paper, name) != getattr(cfg, name)]
    paper_stages = {}
    for stage in plan(paper):  # the first stage of each kind (the main arms' come first)
        paper_stages.setdefault(stage.kind, stage)
    compared = set()
    for stage in stages:
        reference = paper_stages.get(stage.kind)
        if reference is None or stage.kind in compared:  # one stage of each kind says it all
            continue
        compared.add(stage.kind)
        for key, (ours, theirs) in _differences(to_dict(stage.config), to_dict(reference.config)).items():
            leaf = key.split(".")[-1]
            if leaf in NOT_SCALE or (stage.kind, leaf) in LISTED_ABOVE:
                continue
            rows.append((f"{stage.kind}.{key}", theirs, ours))
    return rows


def _differences(ours: dict, theirs: dict, prefix: str = "") -> dict[str, tuple[Any, Any]]:
    out = {}
    for key, value in ours.items():
        other = theirs.get(key)
        name = f"{prefix}{key}"
        if isinstance(value, dict) and isinstance(other, dict):
            out.update(_differences(value, other, name + "."))
        elif value != other:
            out[name] = (value, other)
    return out


# ---------------------------------------------------------------- markers


def _marker(out: Path, stage: Stage) -> Path:
    return out / STAGES_DIR / f"{stage.id}.json"


def _relative(settings: dict, out: str) -> dict:
    """The settings with the run folder's path written as ``<out>``, so that a moved folder still matches."""
    return json.loads(json.dumps(settings).replace(json.dumps(str(out))[1:-1], "<out>"))


def _unmachined(settings: dict) -> dict:
    return {k: v for k, v in settings.items() if k not in MACHINE_SETTINGS}


def finished(out: Path, stage: Stage) -> bool:
    """Whether the stage finished before with this very config; a marker with another config is an error."""
    marker = _marker(out, stage)
    if not marker.is_file():
        return False
    recorded = json.loads(marker.read_text())
    before = _relative(_unmachined(recorded["config"]), recorded.get("out", str(out)))
    now = _relative(_unmachined(to_dict(stage.config)), str(out))
    if json.dumps(before, sort_keys=True) != json.dumps(now, sort_keys=True):
        differs = sorted(_differences(now, before))
        raise UserError(
            f"stage {stage.id} in {str(out)!r} finished with other settings (differs in {', '.join(differs[:5])}); "
            f"choose another --out, or delete {str(marker)!r} to run it again")
    return True


def _mark(out: Path, stage: Stage, seconds: float, summary: str) -> None:
    marker = _marker(out, stage)
    marker.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(marker, strict_dumps({"id": stage.id, "seconds": seconds,
                                          "finished_at": time.strftime("%Y-%m-%d %H:%M:%S"), "summary": summary,
                                          "out": str(out), "config": to_dict(stage.config)}, indent=1))


def outputs_problem(stage: Stage) -> str | None:
    """Why a finished stage's outputs can't be used (missing or damaged), else None; cheap checks only."""
    out = Path(stage.config.out)
    try:
        if stage.kind == "collect":
            from crl.data import open_dataset

            open_dataset(out)  # complete, every shard of its listed size, fingerprint intact
        elif stage.kind in ("pretrain", "finetune"):
            path = out / (ENCODER_PT if stage.kind == "pretrain" else POLICY_PT)
            if not path.is_file():
                return f"{path} is missing"
            verify_checksum(path, path.name, "running the stage again")
        else:
            for name in (METRICS_JSON, TABLE_MD):
                if not (out / name).is_file():
                    return f"{out / name} is missing"
            json.loads((out / METRICS_JSON).read_text())
    except UserError as error:
        return str(error)
    except (json.JSONDecodeError, UnicodeDecodeError):
        return f"{out / METRICS_JSON} is not valid JSON"
    return None


def run_stage(stage: Stage, show_progress: bool) -> tuple[str, str | None]:
    """Call the stage function; an interrupted pretrain or finetune continues from its last checkpoint.

    Returns the stage's summary and, when it resumed, how.
    """
    config = stage.config
    if stage.kind == "collect":
        result = collect(config, show_progress=show_progress)
        note = f"resumed: kept {result.shards_skipped} complete shard(s)" if result.shards_skipped else None
        return result.summary(), note
    if stage.kind == "pretrain":
        if (Path(config.out) / CHECKPOINTS_DIR / LAST_CKPT).is_file():
            config = dataclasses.replace(config, resume="last")
        result = pretrain(config, show_progress=show_progress)
        note = None
        if result.resumed_from:
            note = f"resumed from {Path(result.resumed_from).name} (weights, optimizer and step restored by Lightning)"
        return f"{result.encoder_path} (step {result.global_step})", note
    if stage.kind == "finetune":
        if (Path(config.out) / CHECKPOINTS_DIR / LAST_PT).is_file():
            config = dataclasses.replace(config, resume=True)
        result = finetune(config, show_progress=show_progress)
        return result.summary(), result.resume_note
    return evaluate(config, show_progress=show_progress).summary(), None


# ---------------------------------------------------------------- the stage


def format_plan(cfg: ReproduceConfig, stages: list[Stage], done: set[str]) -> str:
    lines = [f"crl reproduce --preset {cfg.preset} --out {cfg.out}: {len(stages)} stages"]
    width = max(len(s.id) for s in stages)
    for i, stage in enumerate(stages, 1):
        status = "done" if stage.id in done else f"~{_duration(stage.estimate_s)}"
        lines.append(f"  {i:2d}. {stage.id:<{width}}  {status:>9}  {stage.describe}")
    remaining = sum(s.estimate_s for s in stages if s.id not in done)
    wall = makespan(stages, cfg.jobs, done)
    lines.append(f"estimated time left: {_duration(wall)} with --jobs {cfg.jobs} ({_duration(remaining)} of stage time) "
                 f"on a free 2-core machine like the one it was sized on (a model of measured CPU costs per unit of "
                 f"work, torch on {cfg.torch_threads or 'all'} thread(s) per stage, collection and evaluation in "
                 f"{cfg.workers} worker(s); not a measurement of this run)")
    if any(s.kind == "finetune" and s.config.mode_name != "frozen" and s.id not in done for s in stages):
        lines.append("  (SAC on images, the online-crl and scratch stages, is modelled at CPU speed: it wants a GPU, "
                     "and its time there is not modelled)")
    rows = reductions(cfg, stages)
    if rows:
        lines.append(f"reduced against the paper's scale ({len(rows)} settings):")
        lines += [f"  {name}: paper {paper!r} -> {ours!r}" for name, paper, ours in rows]
    else:
        lines.append("the paper's scale: nothing reduced")
    return "\n".join(lines)


class StageFailed(RuntimeError):
    """A stage ended without finishing (an error, or its process was killed); its marker was not written."""


@contextlib.contextmanager
def torch_threads(count: int):
    """torch on ``count`` CPU threads (0: leave torch's choice) while a stage runs, restored afterwards."""
    import torch

    before = torch.get_num_threads()
    if count:
        torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def run_stage_alone(stage: Stage, threads: int) -> tuple[str, str | None]:
    """A stage in a process of its own (``--jobs`` > 1): its own torch threads, no progress bars."""
    with torch_threads(threads):
        return run_stage(stage, show_progress=False)


def run_stages(cfg: ReproduceConfig, stages: list[Stage], done: set[str], result: ReproduceResult,
               show_progress: bool, echo) -> None:
    """Run the stages not done: one after another in this process (``jobs`` 1), or up to ``jobs`` cores' worth at
    once, each in a fresh process, as soon as what it needs has finished. Only a stage that returned gets its
    marker, so a stage killed mid-way runs again on the next call (pretrain and finetune from their checkpoint)."""
    out = Path(cfg.out)
    number = {s.id: i for i, s in enumerate(stages, 1)}
    total = len(stages)

    def started(stage: Stage) -> float:
        echo(f"[{number[stage.id]}/{total}] {stage.id}: {stage.describe} (estimated {_duration(stage.estimate_s)})")
        if stage.id in result.notes:  # redone: its outputs were damaged
            echo(f"[{number[stage.id]}/{total}] {stage.id}: {result.notes[stage.id]}")
        return time.perf_counter()

    def finish(stage: Stage, start: float, outcome: tuple[str, str | None]) -> None:
        summary, note = outcome  # how it resumed, for REPORT.md
        if note:
            result.notes[stage.id] = f"{result.notes[stage.id]}; {note}" if stage.id in result.notes else note
        seconds = time.perf_counter() - start
        _mark(out, stage, seconds, summary)
        result.ran.append(stage.id)
        result.seconds[stage.id] = seconds
        echo(f"[{number[stage.id]}/{total}] {stage.id}: done in {_duration(seconds)}")

    waiting = [s for s in stages if s.id not in done]
    if cfg.jobs == 1:
        for stage in waiting:
            start = started(stage)
            with torch_threads(cfg.torch_threads):
                outcome = run_stage(stage, show_progress)
            finish(stage, start, outcome)
        return
    finished_ids = set(done)
    paths = critical_paths(stages)
    running: dict[Future, tuple[Stage, ProcessPoolExecutor, float]] = {}
    failures: list[str] = []
    context = multiprocessing.get_context("spawn")  # PyBullet and torch state must not be forked
    previous = signal.signal(signal.SIGTERM, _exit_on_sigterm)
    try:
        while waiting or running:
            if not failures:
                for stage in startable(waiting, [s for s, _, _ in running.values()], finished_ids, cfg.jobs, paths):
                    start = started(stage)
                    executor = ProcessPoolExecutor(1, mp_context=context)
                    running[executor.submit(run_stage_alone, stage, cfg.torch_threads)] = (stage, executor, start)
                    waiting.remove(stage)
            if not running:
                break
            ended, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in ended:
                stage, executor, start = running.pop(future)
                executor.shutdown()
                try:
                    outcome = future.result()
                except UserError:
                    raise
                except Exception as error:  # noqa: BLE001 - reported below, after the others finish
                    cause = "its process was killed" if isinstance(error, BrokenProcessPool) else repr(error)
                    failures.append(f"{stage.id} ({cause})")
                    echo(f"[{number[stage.id]}/{total}] {stage.id}: did not finish: {cause}")
                    continue
                finish(stage, start, outcome)
                finished_ids.add(stage.id)
    finally:
        signal.signal(signal.SIGTERM, previous)
        for _, executor, _ in running.values():
            executor.shutdown(wait=False, cancel_futures=True)
        for child in multiprocessing.active_children():  # a stage still running (an error, Ctrl-C, SIGTERM) ends too:
            child.kill()  # Lightning catches SIGTERM, and an orphan would keep writing into the run folder
    if failures:
        raise StageFailed(f"stage(s) {', '.join(failures)} did not finish; the finished ones are kept, run the same "
                          "command again to redo the rest")


def _exit_on_sigterm(signum, frame):
    raise SystemExit(128 + signum)


LONG_RUN_S = 3 * 3600
"""A run estimated above this starts only when confirmed (``--yes``): no accidental 1,000-hour study."""


def confirm_long_run(what: str, estimate_s: float, confirmed: bool) -> None:
    """Refuse to start work estimated above ``LONG_RUN_S`` unless ``confirmed``."""
    if estimate_s > LONG_RUN_S and not confirmed:
        raise UserError(
            f"{what} is estimated at {_duration(estimate_s)} on this machine (the CPU time model in crl.reproduce), "
            f"above the {LONG_RUN_S / 3600:.0f} h that start without confirmation; add --yes to start it, "
            "or choose a smaller --preset")


def reproduce(cfg: ReproduceConfig, show_progress: bool = True, echo=print, confirmed: bool = False) -> ReproduceResult:
    """Run (or with ``dry_run`` only print) the plan; a plan above ``LONG_RUN_S`` needs ``confirmed``."""
    stages = plan(cfg)
    out = Path(cfg.out)
    with contextlib.ExitStack() as held:  # the study folder's writer lock, from its first write on
        return _reproduce(cfg, stages, out, show_progress, echo, confirmed,
                          lambda: held.enter_context(folder_lock(out, "study folder")))


def _reproduce(cfg: ReproduceConfig, stages: list[Stage], out: Path, show_progress: bool, echo,
               confirmed: bool, lock_out) -> ReproduceResult:
    done = {s.id for s in stages if finished(out, s)}
    notes = {}
    for stage in stages:  # a marker says a stage finished; its outputs must say so too
        problem = outputs_problem(stage) if stage.id in done else None
        if problem is not None:
            done.discard(stage.id)
            notes[stage.id] = f"redone: its outputs were damaged ({problem})"
    echo(format_plan(cfg, stages, done))
    result = ReproduceResult(out, None, estimate_s=makespan(stages, cfg.jobs, done), notes=notes)
    if cfg.dry_run:
        result.ran = [s.id for s in stages if s.id not in done]
        result.skipped = sorted(done)
        return result
    confirm_long_run(f"crl reproduce --preset {cfg.preset} --out {cfg.out}", result.estimate_s, confirmed)
    lock_out()
    out.mkdir(parents=True, exist_ok=True)
    dump_yaml(cfg, out / REPRODUCE_YAML)
    (out / CONFIGS_DIR).mkdir(exist_ok=True)
    for stage in stages:
        dump_yaml(stage.config, out / CONFIGS_DIR / f"{stage.id}.yaml")
    for stage in stages:
        if stage.id in done:
            result.skipped.append(stage.id)
            result.seconds[stage.id] = json.loads(_marker(out, stage).read_text())["seconds"]
    if result.skipped:
        echo(f"skipped {len(result.skipped)} stage(s) finished before: {', '.join(result.skipped)}")
    wall = time.perf_counter()
    run_stages(cfg, stages, done, result, show_progress, echo)
    result.wall_s = time.perf_counter() - wall
    result.report = write_report(cfg, stages, result, reductions(cfg, stages), command_lines(cfg))
    return result


def command_lines(cfg: ReproduceConfig) -> str:
    """The command as typed (when it came from the CLI) and its exact equivalent from the saved config."""
    exact = f"crl reproduce --preset {cfg.preset} --config {shlex.quote(str(Path(cfg.out) / REPRODUCE_YAML))}"
    if Path(sys.argv[0]).name in ("crl", "__main__.py") and "reproduce" in sys.argv[1:2]:
        return "crl " + " ".join(shlex.quote(a) for a in sys.argv[1:]) + "\n" + exact
    return exact


