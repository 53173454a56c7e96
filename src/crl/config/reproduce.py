"""``crl reproduce``'s settings."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

from crl.config.checks import MAX_WORKERS, check_device, positive, within
from crl.config.presets import PRESETS
from crl.errors import UserError, check_choice


@dataclass
class ReproduceConfig:
    """``crl reproduce``: collect, pretrain four objectives, finetune each, evaluate every suite, report."""

    section: ClassVar[str] = "reproduce"

    preset: str = "paper"
    """Scale of every stage's config (the stages' own preset sections), reduced further by the dicts below."""
    out: str = "runs/repro"
    objectives: list[str] = field(default_factory=lambda: ["rae", "crl", "inv", "decor"])
    """Pretrain objectives, one policy each; the first is the baseline every table compares against."""
    baselines: list[str] = field(default_factory=lambda: ["autoaugment", "drac", "se"])
    """Table 7's techniques on SAC+RAE, finetuned from scratch (image replay) and flown in the cuboids suite."""
    seeds: int = 3
    """Training seeds: pretrain and finetune once per seed (the paper's scale uses 3)."""
    encoder_mode: str = "online-crl"
    """Finetune encoder mode: the paper's online CRL (each objective's terms kept online), or ``frozen``."""
    suites: list[str] = field(default_factory=lambda: ["shapes", "weather", "cuboids", "scale-uavs", "scale-obstacles"])
    eval_episodes: int = 50
    eval_seeds: int = 1
    """Evaluation seeds per trained policy (episode sets); seed-to-seed spread comes from the training seeds."""
    workers: int = 1
    """Collection and evaluation processes."""
    collect: dict[str, Any] = field(default_factory=dict)
    """Overrides on the preset's CollectConfig (e.g. fewer episodes)."""
    pretrain: dict[str, Any] = field(default_factory=dict)
    finetune: dict[str, Any] = field(default_factory=dict)
    baseline_finetune: dict[str, Any] = field(default_factory=dict)
    """Overrides for the table 7 baselines' finetune, on top of ``finetune`` (they learn from images: slow on CPUs)."""
    evaluate: dict[str, Any] = field(default_factory=dict)
    dry_run: bool = False
    """Print the plan and its estimated time; run nothing."""
    device: str = "auto"
    """Where pretrain and finetune train: ``cpu``, ``cuda``, ``cuda:N`` or ``auto`` (CUDA when present)."""

    def validate(self) -> None:
        check_choice("preset", self.preset, PRESETS)
        if not self.objectives:
            raise UserError("objectives is empty; give e.g. rae,crl,inv,decor")
        if len(set(self.objectives)) != len(self.objectives):
            raise UserError(f"objectives {','.join(self.objectives)} repeat a name; give each once")
        check_choice("encoder mode", self.encoder_mode, ("frozen", "slow", "online-crl"))
        positive("seeds", self.seeds, "at least 1 training seed")
        positive("eval_episodes", self.eval_episodes, "at least 1 episode")
        positive("eval_seeds", self.eval_seeds, "at least 1 evaluation seed")
        positive("workers", self.workers, "at least 1 worker")
        within("", self, {"seeds": (1, 100), "eval_episodes": (1, 1_000_000), "eval_seeds": (1, 1000),
                          "workers": (1, MAX_WORKERS)})
        check_device(self.device)
