"""Pretraining objectives, registered by name: which loss terms each adds up and which views it uses.

An objective is data: the names of its terms (registered in ``crl.pretrain.losses.LOSS_TERMS``),
how many obstacle variants (views) of each instant it needs, which of them it uses, and how
reports name it. A new objective that reuses existing terms is one ``register_objective`` call;
a new term is one ``@register_term`` function (see docs/extending.md). This module imports no
torch, so the CLI, configs' consumers and reports can read the registry cheaply.
"""

from __future__ import annotations

from dataclasses import dataclass

from crl.registry import Registry

VIEWS = ("all", "flown")
"""``all``: every variant of the batch goes through the loss; ``flown``: only the first (the flown shape's)."""


@dataclass(frozen=True)
class Objective:
    name: str
    terms: tuple[str, ...]
    """Loss terms that enter the total, each times its weight (``crl.pretrain.losses.LOSS_TERMS``)."""
    min_views: int = 1
    """Variants per instant the objective needs (2 for an invariance term: it compares views)."""
    views: str = "all"
    reconstructs: str | None = None
    """Views the decoder rebuilds: ``all``, ``flown``, or None for the loss form's choice (the authors' form
    rebuilds the flown view). ``views="flown"`` rebuilds the flown view whatever this says."""
    label: str = ""
    """How tables and plots name a policy trained with it."""
    paper_ablation_row: str | None = None
    """Its row of the paper's table 8 (loss ablation), if the paper has one."""

    def __post_init__(self):
        if self.views not in VIEWS:
            raise ValueError(f"objective {self.name!r}: views {self.views!r} must be one of {', '.join(VIEWS)}")
        if self.reconstructs not in (None, *VIEWS):
            raise ValueError(f"objective {self.name!r}: reconstructs {self.reconstructs!r} must be None or one of "
                             f"{', '.join(VIEWS)}")
        if self.min_views < 1 or (self.views == "flown" and self.min_views != 1):
            raise ValueError(f"objective {self.name!r}: min_views {self.min_views} does not fit views {self.views!r}")


OBJECTIVES: Registry[Objective] = Registry("objective")


def register_objective(objective: Objective, replace: bool = False) -> Objective:
    return OBJECTIVES.register(objective.name, objective, replace=replace)


def get_objective(name: str) -> Objective:
    return OBJECTIVES.get(name)


def needs_views(name: str) -> bool:
    """Whether the objective compares two or more views of each instant (an invariance term)."""
    return get_objective(name).min_views > 1


register_objective(Objective("crl", ("rec", "latent", "inv", "decor"), min_views=2, label="CRL (ours)",
                             paper_ablation_row="both"))
# Rebuilding every view is what this objective is, whatever the loss form (a shape augmentation of its own).
register_objective(Objective("rae", ("rec", "latent"), reconstructs="all", label="SAC + RAE (all views)"))
# The paper's SAC+RAE baseline never met the other shapes: it reconstructs the flown (cube) view alone. It is
# also table 8's "neither" row: CRL (authors' form, which reconstructs the flown view) without its two terms.
register_objective(Objective("rae-flown", ("rec", "latent"), views="flown", label="SAC + RAE (flown view)",
                             paper_ablation_row="neither"))
register_objective(Objective("inv", ("rec", "latent", "inv"), min_views=2, label="Invariance only",
                             paper_ablation_row="invariance"))
register_objective(Objective("decor", ("rec", "latent", "decor"), label="Decorrelation only",
                             paper_ablation_row="decorrelation"))
