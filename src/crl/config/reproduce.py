"""``crl reproduce``'s settings."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any, ClassVar

from crl.config.checks import MAX_WORKERS, check_device, check_ranges, positive
from crl.config.options import Flag
from crl.config.presets import PRESETS
from crl.config.worlds import WORLDS
from crl.errors import UserError, check_choice


@dataclass
class ReproduceConfig:
    """``crl reproduce``: collect, pretrain four objectives, finetune each, evaluate every suite, report."""

    section: ClassVar[str] = "reproduce"

    preset: str = "paper"
    """Scale of every stage's config (the stages' own preset sections), reduced further by the dicts below."""
    world: str = "study"
    """The registered world (``crl.config.worlds``) every stage runs in, collection to test: ``study`` is the one
    calibrated so that obstacles, and so shapes, decide enough outcomes (docs/world.md)."""
    out: str = field(default="runs/repro", metadata={
        "role": "run", "flag": Flag("Run folder: data, encoders, policies, evaluations, REPORT.md.")})
    objectives: list[str] = field(default_factory=lambda: ["rae-flown", "crl", "inv", "decor"], metadata={
        "flag": Flag("Comma list of {objectives}.")})
    """Pretrain objectives, one arm each; the first is the baseline every table compares against (the paper's
    SAC+RAE, which reconstructs the flown view only)."""
    encoders: list[str] = field(default_factory=list, metadata={"role": "arm", "flag": Flag(
        "NAME=module:function or NAME=file.py:function: an encoder of your own, flown frozen as an arm of the "
        "study beside the objectives'; repeat for more.", name="--encoder", repeat=True)})
    """Encoders of a researcher's own (``crl.external_encoders``): each is an arm ``NAME-frozen`` with every finetune
    seed and no pretraining, flown in the study suite with the anchors, and compared with SAC + RAE in the report."""
    baselines: list[str] = field(default_factory=lambda: ["autoaugment", "drac", "se"], metadata={"role": "scale"})
    """Table 7's techniques on SAC+RAE, finetuned from scratch (image replay) and flown in the cuboids suite."""
    pretrain_seeds: list[int] = field(default_factory=lambda: [0, 1, 2], metadata={"role": "scale",
        "flag": Flag("Comma list: one encoder per seed and objective.")})
    """One encoder per seed and objective (the ``pretrain`` seed stream)."""
    finetune_seeds: list[int] = field(default_factory=lambda: [0, 1, 2], metadata={"role": "scale",
        "flag": Flag("Comma list: one policy per seed on each encoder (the same for every arm).")})
    """One policy per seed on each encoder: nested runs, pretrain seed x finetune seed. Every arm gets the
    same finetune seeds (training scenes, warm-up actions), so arms pair run by run."""
    anchors: bool = True
    """Fly the study suite's validity anchors beside the arms: ``seeker`` (obstacle-blind) and a frozen random
    encoder (``random-frozen``, the arms' training budget) below; the positive control (``control-frozen``: the
    SAC + RAE encoder on block-averaged depth, the gate on the endpoint's sensitivity); ``scripted`` and the
    ``oracle`` (the ceiling) above."""
    anchor_runs: int = 1
    """Finetune seeds of the random-encoder anchor and of the positive control (the first of ``finetune_seeds``)."""
    secondary_runs: int = field(default=1, metadata={"role": "scale"})
    """Runs of the arms outside the main comparison (inv, decor, table 7's baselines): the first pretrain seed
    x this many finetune seeds. Their rows describe a method, they do not test one."""
    selection: str = field(default="best", metadata={
        "flag": Flag("Policy tested per run: best (validation) or last.")})
    """Which kept policy of a run is tested (fixed before anything runs, the same for every arm): ``best``
    validation success, ties to the later (``crl.finetune.selection``), or ``last``."""
    sensitivity_last: bool = True
    """Also test the main arms' last policies on the study suite, reported beside the selected ones."""
    jobs: int = field(default=1, metadata={"role": "machine", "flag": Flag()})
    """Stages run at once (each in its own process) where the stages they need have finished."""
    torch_threads: int = field(default=1, metadata={"role": "machine"})
    """torch CPU threads of each stage (the same whatever --jobs is, so results do not depend on it)."""
    encoder_mode: str = field(default="online-crl", metadata={"role": "scale"})
    """Finetune encoder mode: the paper's online CRL (each objective's terms kept online), or ``frozen``."""
    suites: list[str] = field(default_factory=lambda: ["generalisation", "shapes", "weather", "cuboids", "scale-uavs",
                                                       "scale-obstacles"], metadata={
        "flag": Flag("Comma list of {suites}.")})
    """``generalisation`` answers the study's question (cube, unseen shapes and no obstacles on shared layouts)."""
    study_scenes: list[str] = field(default_factory=lambda: ["paper"])
    """Scene options (``crl.evaluate.suites.SCENES``) the study suite flies in, on the same policies and layouts:
    the first is the primary analysis the decision rule reads; each other one is a secondary analysis (``hard``,
    where obstacles decide more outcomes, so that shapes have more to decide)."""
    eval_episodes: int = field(default=50, metadata={"range": (1, 1_000_000), "role": "scale",
        "sets": ("evaluate.episodes",), "flag": Flag("Episodes per scenario and seed.")})
    """Episodes per scenario of every evaluate stage (``sets``: the stage settings it decides,
    listed once as its own)."""
    eval_seeds: int = field(default=1, metadata={"range": (1, 1000), "role": "scale", "sets": ("evaluate.seeds",)})
    """Evaluation seeds per trained policy (episode sets); seed-to-seed spread comes from the training seeds."""
    workers: int = field(default=1, metadata={"range": (1, MAX_WORKERS), "role": "machine", "flag": Flag()})
    """Collection and evaluation processes."""
    collect: dict[str, Any] = field(default_factory=dict)
    """Overrides on the preset's CollectConfig (e.g. fewer episodes)."""
    pretrain: dict[str, Any] = field(default_factory=dict)
    finetune: dict[str, Any] = field(default_factory=dict)
    baseline_finetune: dict[str, Any] = field(default_factory=dict, metadata={"role": "scale"})
    """Overrides for the table 7 baselines' finetune, on top of ``finetune`` (they learn from images: slow on CPUs)."""
    evaluate: dict[str, Any] = field(default_factory=dict)
    dry_run: bool = field(default=False, metadata={"role": "run", "flag": Flag()})
    """Print the plan and its estimated time; run nothing."""
    pilot: str = field(default="", metadata={"role": "input"})
    """A pilot study's ``study.json``: its variance parts state this study's detectable effects before it runs."""
    beside: str = field(default="", metadata={"role": "input"})
    """A finished ``crl reproduce`` folder trained under another protocol (e.g. the paper's SAC beside imitation):
    its study is recomputed from its own trials.csv under this run's rules and gates, a second section of REPORT.md."""
    budget_h: float = 2.5
    """Hours of this machine (``jobs`` cores) the next study may take: the design the study's own spread
    recommends (``PILOT.md``, written when there are >= 2 pretrain and >= 2 finetune seeds) is the best within it."""
    device: str = field(default="auto", metadata={"role": "machine", "flag": Flag()})
    """Where pretrain and finetune train: ``cpu``, ``cuda``, ``cuda:N`` or ``auto`` (CUDA when present)."""
    backend: str = field(default="process", metadata={
        "role": "machine", "flag": Flag("process (this machine) or ray (each stage a Ray task).")})
    """How stages run: ``process`` (this machine, ``jobs`` cores' worth at once) or ``ray`` (each stage a Ray task
    asking for its cores, and a GPU share with ``device`` cuda; on a local Ray instance of ``jobs`` CPUs, or the
    cluster at ``ray_address``)."""
    ray_address: str | None = field(default=None, metadata={"role": "machine", "flag": Flag()})
    """The Ray cluster for ``backend`` ray (``ray://HEAD:10001``; else ``RAY_ADDRESS``, else a local instance)."""

    def validate(self) -> None:
        check_choice("preset", self.preset, PRESETS)
        WORLDS.check(self.world)
        if not self.objectives:
            raise UserError("objectives is empty; give e.g. rae,crl,inv,decor")
        if not self.study_scenes or len(set(self.study_scenes)) != len(self.study_scenes):
            raise UserError(f"study_scenes {self.study_scenes} must name one or more scenes, "
                            "each once (e.g. paper,hard)")
        if len(set(self.objectives)) != len(self.objectives):
            raise UserError(f"objectives {','.join(self.objectives)} repeat a name; give each once")
        check_choice("encoder mode", self.encoder_mode, ("frozen", "slow", "online-crl"))
        names = [entry.partition("=")[0].strip() for entry in self.encoders]
        for entry, name in zip(self.encoders, names):
            source = entry.partition("=")[2].strip()
            if not re.fullmatch(r"[a-z][a-z0-9_]*", name) or ":" not in source:  # the factory: crl.reproduce.plan
                raise UserError(f"encoder {entry!r} is not valid; give NAME=module:function or NAME=file.py:function "
                                "(NAME: lower-case letters, digits, _)")
            if name in self.objectives or name in self.baselines or name in ("random", "control"):
                raise UserError(f"encoder name {name!r} is an objective, a baseline or an anchor of the study; "
                                "give your encoder another name")
        if len(set(names)) != len(names):
            raise UserError(f"encoders {','.join(names)} repeat a name; give each once")
        for name in ("pretrain_seeds", "finetune_seeds"):
            values = getattr(self, name)
            if not values or len(set(values)) != len(values) or any(int(v) < 0 for v in values):
                raise UserError(f"{name} {values} is not valid; need distinct seeds >= 0, e.g. 0,1,2")
        check_choice("selection", self.selection, ("best", "last"))
        positive("secondary_runs", self.secondary_runs, "at least 1 run")
        positive("anchor_runs", self.anchor_runs, "at least 1 run")
        positive("jobs", self.jobs, "at least 1 stage at a time")
        if self.torch_threads < 0:
            raise UserError(f"torch_threads {self.torch_threads} is not valid; need >= 0 (0: torch's choice)")
        positive("eval_episodes", self.eval_episodes, "at least 1 episode")
        positive("eval_seeds", self.eval_seeds, "at least 1 evaluation seed")
        positive("workers", self.workers, "at least 1 worker")
        check_ranges("", self)  # each field's own range (its metadata)
        check_device(self.device)
        check_choice("backend", self.backend, ("process", "ray"))
        if self.ray_address and self.backend != "ray":
            raise UserError(f"ray_address {self.ray_address!r} needs backend ray (--backend ray)")
        if self.backend == "ray" and self.device.startswith("cuda:"):
            raise UserError(f"device {self.device!r} with backend ray: give cuda (Ray picks each stage's GPU)")
        if not 0 < self.budget_h <= 10_000:
            raise UserError(f"budget_h {self.budget_h} is not valid; give hours > 0, e.g. 2.5")
