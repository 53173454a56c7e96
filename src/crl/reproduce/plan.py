"""The study's plan: its arms, every stage with its config and estimate, and what it reduces against the paper."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from crl.config import (
    RANDOM_ENCODER,
    CollectConfig,
    EvaluateConfig,
    FinetuneConfig,
    PretrainConfig,
    ReproduceConfig,
    build,
    merge,
    preset_overrides,
    to_dict,
    validate,
)
from crl.config.evaluate import PolicySpec
from crl.config.roles import REPRODUCE_NEVER_LISTS, differences, fields_of_role, settings_set_by
from crl.config.worlds import WORLDS
from crl.errors import UserError, check_choice
from crl.evaluate.between_runs import STUDY_SUITE
from crl.evaluate.paper import MAIN_METHODS as PAPER_METHODS
from crl.evaluate.suites import SCENES, SUITES
from crl.external_encoders import canonical, is_factory
from crl.finetune.algorithms import get_algorithm
from crl.finetune.methods import baseline_names
from crl.pretrain.objectives import OBJECTIVES, get_objective
from crl.reproduce.stages import STAGE_KINDS, Stage
from crl.reproduce.time_model import estimate_collect, estimate_evaluate, estimate_finetune, estimate_pretrain
from crl.run_files import CONFIGS_DIR, ENCODER_PT, REPORT_MD
from crl.run_identity import Run
from crl.sim.env import check_sim

REPORT = REPORT_MD
MAIN_METHODS = tuple(name for name in PAPER_METHODS if name in OBJECTIVES)
"""The paper's comparison (tables 5, 6, figure 7): the other objectives fly only the ablation suite."""
REFERENCE_POLICIES = ("scripted",)
"""Flown beside the trained policies in the ablation suite, to show what a hand-written controller reaches."""
ANCHOR_POLICIES = ("seeker", "scripted", "oracle")
"""The study suite's built-in validity anchors: obstacle-blind below; a hand-written avoider and the privileged
planner (the headroom over every learned arm) above."""
RANDOM_ANCHOR = "random"
"""The trained lower anchor's method name: SAC on a frozen randomly initialised encoder (arm ``random-frozen``)."""
OWN_ENCODER = "own"
"""The objective an arm of ``ReproduceConfig.encoders`` records for its runs: an encoder crl did not pretrain."""
CONTROL_ANCHOR = "control"
"""The positive control's method name (arm ``control-frozen``): the SAC + RAE objective's encoder of the first
pretrain seed, frozen, fed each frame's mean depth alone (``input_pooling`` = the image size); the gate on the
endpoint's sensitivity (``crl.evaluate.between_runs.GATE_RULE``). Chosen by the probes (docs/protocols.md): blocks
down to 2 x 2 per frame keep this encoder's d_min and bearing R^2 (8 x 8: 0.678 and 0.339 against 0.675 and 0.340
intact; imitation students on it flew as well as intact ones); the whole frame leaves bearing R^2 -0.04 and
obstacle-row d_min R^2 0.30 against 0.46 (imitation: 30.4 % on cube against 64.2 %)."""


# ---------------------------------------------------------------- the plan


def stage_config(cls, cfg: ReproduceConfig, overrides: dict[str, Any], **settings):
    """The stage's config in the study's world at the preset (whose scale wins: smoke keeps its few obstacles),
    with the reproduce reductions and this run's paths on top."""
    # Not build(): a stage's defaults alone need not be valid (finetune's frozen mode wants an encoder).
    config = cls()
    if hasattr(config, "sim"):
        config = merge(config, {"sim": WORLDS.get(cfg.world)})
    config = merge(merge(config, preset_overrides(cls, cfg.preset)), overrides, cls.section)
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
    factory: str | None = None
    """An encoder of the researcher's own (``module:function``), for an arm of ``ReproduceConfig.encoders``."""

    @property
    def main(self) -> bool:
        return self.method in MAIN_METHODS

    def run(self, pretrain_seed: int | None, finetune_seed: int, objective: str, algorithm: str) -> Run:
        return Run(self.label, pretrain_seed, finetune_seed, objective, self.mode, algorithm)


def arms(cfg: ReproduceConfig) -> list[Arm]:
    """The study's arms: each objective's encoder under ``encoder_mode``, then table 7's baselines. RAE and CRL
    get every pretrain x finetune seed; the others the first pretrain seed x ``secondary_runs`` finetune seeds."""
    finetune_seeds = tuple(int(s) for s in cfg.finetune_seeds)
    few = finetune_seeds[:cfg.secondary_runs]
    out = []
    for objective in cfg.objectives:
        main = objective in MAIN_METHODS
        out.append(Arm(f"{objective}-{cfg.encoder_mode}", objective, cfg.encoder_mode,
                       f"{objective} encoder ({' + '.join(get_objective(objective).terms)}), {cfg.encoder_mode}",
                       tuple(int(s) for s in (cfg.pretrain_seeds if main else cfg.pretrain_seeds[:1])),
                       finetune_seeds if main else few))
    for entry in cfg.encoders:
        name, _, source = (part.strip() for part in entry.partition("="))
        if not is_factory(source):
            raise UserError(f"encoder {entry!r}: {source!r} is not module:function or file.py:function")
        out.append(Arm(f"{name}-frozen", name, "frozen", f"{name}: your encoder ({source}), frozen", (None,),
                       finetune_seeds, factory=canonical(source)))
    for baseline in cfg.baselines:
        out.append(Arm(f"{baseline}-scratch", baseline, "scratch", f"{baseline}: SAC+RAE from scratch on images",
                       (None,), few))
    if cfg.anchors:
        out.append(Arm(f"{RANDOM_ANCHOR}-frozen", RANDOM_ANCHOR, "frozen", "random encoder, frozen (anchor)",
                       (None,), finetune_seeds[:cfg.anchor_runs]))
        reference = control_objective(cfg)
        if reference is not None:
            out.append(Arm(f"{CONTROL_ANCHOR}-frozen", CONTROL_ANCHOR, "frozen",
                           f"positive control: the {reference} encoder on each frame's mean depth, frozen (the gate)",
                           (int(cfg.pretrain_seeds[0]),), finetune_seeds[:cfg.anchor_runs]))
    return out


def control_objective(cfg: ReproduceConfig) -> str | None:
    """The objective whose encoder the positive control coarsens: the study's reference (SAC + RAE) arm's."""
    return next((o for o in cfg.objectives if o in MAIN_METHODS and PAPER_METHODS[o] == "sac_rae"), None)


def lightning_device(device: str) -> dict[str, str]:
    """``--device`` in Lightning's terms: cuda:1 -> accelerator gpu on device index 1; auto stays Lightning's auto."""
    if device == "auto":
        return {}
    if device == "cpu":
        return {"accelerator": "cpu"}
    index = device.partition(":")[2]
    return {"accelerator": "gpu", **({"devices": f"{index},"} if index else {})}


def _stage(cfg: ReproduceConfig, stage_id: str, kind: str, config, describe: str, estimate_s: float,
           needs: tuple[str, ...] = (), run: Run | None = None) -> Stage:
    """A stage whose command line (its config saved under ``configs/``) and cores its kind gives."""
    protocol = STAGE_KINDS.get(kind)
    command = protocol.command(config, str(Path(cfg.out) / CONFIGS_DIR / f"{stage_id}.yaml"))
    return Stage(stage_id, kind, config, describe, estimate_s, command, needs, protocol.cores(config, cfg.jobs), run,
                 str(Path(cfg.out).resolve()))


def wandb_group(settings: dict, group: str) -> dict:
    """W&B runs of one arm (one objective, for pretraining) in one group, where the study logs to W&B at all: a
    group set without a project would make every finished stage of an earlier study read as other settings."""
    return {"wandb_group": group} if settings.get("wandb_project") else {}


def plan(cfg: ReproduceConfig) -> list[Stage]:  # noqa: C901 (19: the arms and their runs; to split)
    """Every stage of the study, in an order that respects what each needs, with its config and estimated time."""
    validate(cfg)
    for name in cfg.objectives:
        get_objective(name)
    for name in cfg.baselines:
        check_choice("baseline", name, baseline_names())
    for name in cfg.suites:
        SUITES.check(name)
    for name in cfg.study_scenes:
        SCENES.check(name)
    out = Path(cfg.out)
    stages = []
    collect = stage_config(CollectConfig, cfg, cfg.collect, out=str(out / "data"), workers=cfg.workers)
    check_sim(collect.sim, collect.variants)
    stages.append(_stage(cfg, "collect", "collect", collect,
                         f"{collect.episodes} episodes x {collect.sim.num_uavs} UAVs, {collect.sim.image_size} px, "
                         f"variants {','.join(collect.variants)}", estimate_collect(collect)))
    runs: dict[str, list[Stage]] = {}
    pretrained: dict[str, str] = {}
    """Each pretrain stage's encoder file by stage id (the positive control reuses the reference's)."""
    for arm in arms(cfg):
        for pretrain_seed in arm.pretrain_seeds:
            encoder, needs, online, objective = None, (), {}, arm.method
            if pretrain_seed is not None:
                objective = control_objective(cfg) if arm.method == CONTROL_ANCHOR else arm.method
                name = f"{objective}-p{pretrain_seed}"
                if f"pretrain-{name}" not in pretrained:
                    pretrain = stage_config(PretrainConfig, cfg, cfg.pretrain, data=collect.out,
                                            out=str(out / "pretrain" / name), objective=objective,
                                            seed=pretrain_seed, **lightning_device(cfg.device),
                                            **wandb_group(cfg.pretrain, objective))
                    steps = "" if pretrain.max_steps < 0 else f", at most {pretrain.max_steps} steps"
                    stages.append(_stage(cfg, f"pretrain-{name}", "pretrain", pretrain,
                                         f"{objective}, pretrain seed {pretrain_seed}, {pretrain.max_epochs} epochs"
                                         f"{steps}, batch {pretrain.batch_size}",
                                         estimate_pretrain(pretrain, collect), needs=("collect",)))
                    pretrained[f"pretrain-{name}"] = str(Path(pretrain.out) / ENCODER_PT)
                encoder, needs = pretrained[f"pretrain-{name}"], (f"pretrain-{name}",)
                # Online, each objective keeps its own loss while SAC trains (rae: reconstruction only).
                online = {"online_objective": arm.method} if arm.mode == "online-crl" else {}
            for finetune_seed in arm.finetune_seeds:
                name = Run(arm.label, pretrain_seed, finetune_seed).name
                if arm.factory is not None:  # the same budget on a researcher's own encoder
                    settings, objective = dict(encoder=arm.factory, encoder_mode="frozen", method="crl"), OWN_ENCODER
                elif arm.method == RANDOM_ANCHOR:  # the arms' SAC budget on features that know nothing of depth
                    settings = dict(encoder=RANDOM_ENCODER, encoder_mode="frozen", method="crl")
                elif arm.method == CONTROL_ANCHOR:  # the same budget on the reference encoder's coarser view
                    settings = dict(encoder=encoder, encoder_mode="frozen", method="crl",
                                    input_pooling=collect.sim.image_size)
                elif encoder is None:
                    settings = dict(overrides=cfg.baseline_finetune, method=arm.method, encoder_mode="scratch")
                else:  # the finetune method is "crl" for every pretrained encoder; its objective is the arm
                    settings = dict(encoder=encoder, encoder_mode=arm.mode, method="crl", **online)
                base: dict = {**cfg.finetune, **settings.pop("overrides", {})}
                # One unstable run must not stop a study of many: it ends, is counted and its validated best tested.
                finetune = stage_config(FinetuneConfig, cfg, base, out=str(out / "finetune" / name),
                                        seed=finetune_seed, device=cfg.device, keep_on_divergence=True, **settings,
                                        **wandb_group(base, arm.label))
                stage = _stage(cfg, f"finetune-{name}", "finetune", finetune,
                               f"{arm.describe}; {get_algorithm(finetune.algorithm).label}, "
                               f"finetune seed {finetune_seed}, "
                               f"{finetune.episodes} episodes x {finetune.updates_per_episode} updates, "
                               f"hidden {finetune.hidden_dim}",
                               estimate_finetune(finetune), needs=needs,
                               run=arm.run(pretrain_seed, finetune_seed, objective, finetune.algorithm))
                stages.append(stage)
                runs.setdefault(arm.label, []).append(stage)
    anchor = [label for label in runs if label.startswith((f"{RANDOM_ANCHOR}-", f"{CONTROL_ANCHOR}-"))]
    own = [a.label for a in arms(cfg) if a.factory is not None]
    main = [a.label for a in arms(cfg) if a.main and a.label in runs] or [
        label for label in runs if label not in anchor + own]
    for suite in cfg.suites:
        ablation = SUITES.get(suite).ablation
        labels = [label for label in runs if label not in anchor] if ablation else main
        if suite == STUDY_SUITE:
            labels = labels + [label for label in own if label not in labels] + anchor
        specs: list[str | PolicySpec] = [PolicySpec(f"{run.config.out}:{cfg.selection}", label, run.run)
                                          for label in labels for run in runs[label]]
        if suite == STUDY_SUITE and cfg.sensitivity_last and cfg.selection != "last":
            specs += [PolicySpec(f"{run.config.out}:last", f"{label}-last", run.run)
                      for label in main for run in runs[label]]
        if ablation:
            specs += list(REFERENCE_POLICIES)
        if suite == STUDY_SUITE and cfg.anchors:
            specs += list(ANCHOR_POLICIES)
        # The study suite flies once per study scene; the first keeps the suite's own name (and folder).
        shown = list(dict.fromkeys(spec.label if isinstance(spec, PolicySpec) else spec for spec in specs))
        lasts = any(isinstance(s, PolicySpec) and s.source.endswith(":last") for s in specs)
        described = (f"{', '.join(shown)} ({cfg.selection} of each run"
                     f"{', and the last' if lasts and cfg.selection != 'last' else ''}"
                     f"); {cfg.eval_episodes} episodes x {cfg.eval_seeds} seed(s) per scenario")
        scenes = cfg.study_scenes if suite == STUDY_SUITE else [None]
        for index, scene in enumerate(scenes):
            name = suite if index == 0 else f"{suite}-{scene}"
            evaluate = stage_config(EvaluateConfig, cfg, cfg.evaluate, suite=suite, policies=specs,
                                    episodes=cfg.eval_episodes, seeds=cfg.eval_seeds, workers=cfg.workers,
                                    out=str(out / "eval" / name), **({"scene": scene} if scene else {}))
            stages.append(_stage(cfg, f"evaluate-{name}", "evaluate", evaluate,
                                 described + (f", scene {scene}" if index else ""), estimate_evaluate(evaluate),
                                 needs=tuple(run.id for label in labels for run in runs[label])))
    return stages


def reductions(cfg: ReproduceConfig, stages: list[Stage]) -> list[tuple[str, Any, Any]]:
    """(setting, the paper's scale, this run) for every setting this run changes against ``--preset paper``."""
    paper = build(ReproduceConfig, "paper", out=cfg.out, objectives=cfg.objectives, suites=cfg.suites,
                  workers=cfg.workers)
    rows = [(f"reproduce.{name}", getattr(paper, name), getattr(cfg, name))
            for name in fields_of_role(ReproduceConfig, "scale") if getattr(paper, name) != getattr(cfg, name)]
    paper_stages = {}
    for stage in plan(paper):  # the first stage of each kind (the main arms' come first)
        paper_stages.setdefault(stage.kind, stage)
    compared, set_by_reproduce = set(), settings_set_by(ReproduceConfig)
    for stage in stages:
        reference = paper_stages.get(stage.kind)
        if reference is None or stage.kind in compared:  # one stage of each kind says it all
            continue
        compared.add(stage.kind)
        for key, (theirs, ours) in differences(to_dict(reference.config), to_dict(stage.config),
                                               REPRODUCE_NEVER_LISTS, type(stage.config)).items():
            if f"{stage.kind}.{key}" not in set_by_reproduce:  # its reproduce setting has a line already
                rows.append((f"{stage.kind}.{key}", theirs, ours))
    return rows


