"""``crl evaluate``'s settings."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

from crl.config.checks import MAX_OBSTACLES, MAX_SEED, MAX_UAVS, MAX_WORKERS, check_ranges, positive
from crl.config.options import Flag
from crl.config.sim import SimConfig
from crl.errors import UserError
from crl.run_identity import Run


@dataclass
class PolicySpec:
    """A policy entry as data, as ``crl reproduce`` writes it: the run it comes from travels with it into every
    trial, so nothing downstream reads a run back from a folder name."""

    source: str = ""
    """What a text entry gives after ``LABEL=``: a built-in policy, a policy.pt, RUN:best or RUN:last."""
    label: str = ""
    """The method it belongs to; empty: as for a text entry (the run folder, or the built-in's name)."""
    run: Run | None = None


@dataclass
class EvaluateConfig:
    """``crl evaluate``: policies x a scenario suite -> trial records, metrics, tables, plots."""

    section: ClassVar[str] = "evaluate"

    sim: SimConfig = field(default_factory=SimConfig)
    """The base world; each scenario of the suite overrides a few fields (shape, weather, counts)."""
    policies: list[str | PolicySpec] = field(default_factory=list, metadata={"role": "input", "flag": Flag(
        "{policies:,}, a policy.pt, RUN:best or RUN:last (a finetune run folder's kept policy by validation), "
        "or LABEL=...; repeat for more (the first is the reference).", name="--policy", repeat=True)})
    """``scripted``, ``seeker``, ``random`` or policy checkpoints, each optionally ``LABEL=PATH``. The first is the
    reference the tables compare against; checkpoints sharing a label are that method's training seeds. A config
file may give an entry as a mapping (``PolicySpec``: source, label, run)."""
    suite: str = field(default="shapes", metadata={"flag": Flag("{suites}.")})
    """A registered suite (``crl.evaluate.suites``): shapes (table 5), weather (table 6), cuboids (tables 7-8),
    scale-uavs or scale-obstacles (figure 7)."""
    scene: str = field(default="paper", metadata={
        "flag": Flag("{scenes}: the world under every scenario (hard: 2.5 m obstacles).")})
    """A registered scene option (``crl.evaluate.suites.SCENES``) under every scenario: ``paper`` (the base world) or
    ``hard`` (2.5 m obstacles on the paths: the secondary analysis, where obstacles decide more trials)."""
    episodes: int = field(default=50, metadata={"range": (1, 1_000_000), "flag": Flag()})
    """Episodes per scenario and evaluation seed; every method meets the same ones."""
    seeds: int = field(default=3, metadata={"range": (1, 1000), "flag": Flag()})
    """Evaluation seeds: each is its own set of ``episodes`` episodes (spread over seeds)."""
    seed: int = field(default=0, metadata={"range": (0, MAX_SEED), "role": "arm", "flag": Flag()})
    """Base seed: episode k of evaluation seed j is seeded from (seed, j, k) alone."""
    out: str = field(default="runs/eval", metadata={
        "role": "run", "flag": Flag("Folder for trials.csv, metrics.json, table.md and plots.")})
    video: str | None = field(default=None, metadata={"role": "run", "flag": Flag()})
    """Also write an MP4 of the first policy's first episode in the first scenario."""
    uav_counts: list[int] = field(default_factory=lambda: [2, 4, 6, 8, 10, 12, 14])
    obstacle_counts: list[int] = field(default_factory=lambda: [2, 4, 6, 8])
    workers: int = field(default=1, metadata={"range": (1, MAX_WORKERS), "role": "machine", "flag": Flag()})
    """Processes running (scenario, seed) tasks side by side."""
    confidence: float = 0.95
    bootstrap_resamples: int = field(default=2000, metadata={"range": (1, 10_000_000)})
    learning_curves: list[str] = field(default_factory=list, metadata={"role": "input", "flag": Flag(
        "A finetune run folder (or CSV log) to plot; repeat for more.", repeat=True)})
    """Finetune run folders (or their CSV logs) to plot as learning curves."""
    plots: bool = field(default=True, metadata={"role": "run"})

    def validate(self) -> None:
        if not self.policies:
            raise UserError("no policy given; pass --policy scripted, seeker, random or a policy checkpoint")
        positive("episodes", self.episodes, "at least 1 episode")
        positive("seeds", self.seeds, "at least 1 evaluation seed")
        positive("workers", self.workers, "at least 1 worker")
        positive("bootstrap_resamples", self.bootstrap_resamples, "at least 1 resample")
        if not 0 < self.confidence < 1:
            raise UserError(f"confidence {self.confidence} is not valid; need a level in (0, 1) such as 0.95")
        for name, counts, least in (("uav_counts", self.uav_counts, 1), ("obstacle_counts", self.obstacle_counts, 0)):
            try:
                ok = bool(counts) and all(int(c) >= least for c in counts)
            except ValueError:
                ok = False
            if not ok:
                raise UserError(f"{name} {counts} is not valid; need a list of counts >= {least} such as 2,4,6,8")
            most = MAX_UAVS if name == "uav_counts" else MAX_OBSTACLES
            if max(int(c) for c in counts) > most:
                raise UserError(f"{name} {counts} is not valid; the simulator takes at most {most}")
        check_ranges("", self)  # each field's own range (its metadata)
