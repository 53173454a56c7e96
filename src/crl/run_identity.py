"""A trial's run as data: which arm trained it, how, and from which seeds.

The study's plan makes one ``Run`` per finetune stage and hands it to ``crl evaluate`` inside the policy entry;
evaluate writes it into every trial as columns (``RUN_COLUMNS``), and the between-run statistics read it back
from there. Nothing recovers a run from a folder name, except the reader of a trials.csv from before the columns.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

RUN_COLUMNS = ("arm", "objective", "encoder_mode", "algorithm", "pretrain_seed", "finetune_seed")
"""trials.csv's identity columns; ``pretrain_seed`` is empty for a run without pretraining."""


@dataclass(frozen=True)
class Run:
    """One trained network: its arm and the seeds that made it. Two runs are the same run when arm and seeds
    agree (the pairing key across arms); objective, encoder mode and algorithm describe it."""

    arm: str = ""
    """The study's arm (``crl-frozen``), or the policy's label outside a study; a built-in policy's own name."""
    pretrain_seed: int | None = None
    """``None``: no pretraining (a baseline from scratch, the random encoder, a built-in policy)."""
    finetune_seed: int = 0
    objective: str = field(default="", compare=False)
    """The pretraining objective of its encoder (``crl``, ``rae-flown``), ``random``, or a baseline's name."""
    encoder_mode: str = field(default="", compare=False)
    algorithm: str = field(default="", compare=False)
    """The protocol that trained its policy head (``sac``, ``dagger``); empty for built-in and SB3 policies."""

    @property
    def key(self) -> tuple:
        return (self.pretrain_seed, self.finetune_seed)

    @property
    def name(self) -> str:
        """Its folder name in a study: ``crl-frozen-p0-f2`` (no ``-p`` without pretraining)."""
        return self.arm + ("" if self.pretrain_seed is None else f"-p{self.pretrain_seed}") + f"-f{self.finetune_seed}"

    def columns(self) -> dict[str, Any]:
        return {"arm": self.arm, "objective": self.objective, "encoder_mode": self.encoder_mode,
                "algorithm": self.algorithm, "pretrain_seed": "" if self.pretrain_seed is None else self.pretrain_seed,
                "finetune_seed": self.finetune_seed}

    @classmethod
    def of(cls, row: Mapping[str, Any]) -> Run:
        """The run a trial row's identity columns name (typed or as read from CSV)."""
        pretrain = row["pretrain_seed"]
        return cls(str(row["arm"]), None if pretrain in ("", None) else int(pretrain), int(row["finetune_seed"]),
                   str(row.get("objective") or ""), str(row.get("encoder_mode") or ""), str(row.get("algorithm") or ""))
