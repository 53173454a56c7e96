"""Finetune methods, registered by name: ``crl`` on a pretrained encoder, SAC+RAE and table 7's techniques.

A method is data plus two optional hooks the agent calls: ``build_encoder`` (another encoder
architecture, e.g. squeeze-excitation blocks) and ``prepare_batch`` (change each sampled batch,
e.g. augment it; a batch holding ``augmented`` depth also gets DrAC's regularisers, weighted by
``drac_coef``). Every method but ``crl`` trains its encoder from scratch (SAC+RAE plus the
technique). A new one is one ``register_method`` call (see docs/extending.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from crl.config import PRETRAINED_METHOD, FinetuneConfig
from crl.errors import UserError
from crl.registry import Registry

BatchHook = Callable[[Any, dict], dict]
"""``prepare_batch(agent, batch) -> batch``; ``agent.augmentation(depth)`` is a seeded augmentation when
the method sets ``augments``."""


@dataclass(frozen=True)
class FinetuneMethod:
    name: str
    label: str
    """How tables and plots name its policies."""
    augments: bool = False
    """Give the agent a seeded augmentation (``agent.augmentation``), checkpointed with it."""
    prepare_batch: BatchHook | None = None
    build_encoder: Callable[[Any, FinetuneConfig], Any] | None = None
    """``(spec, cfg) -> Encoder``; None: the plain SAC+AE encoder."""
    log_columns: tuple[str, ...] = ()
    """Extra per-episode loss columns its updates report (they join ``metrics.csv``)."""

    @property
    def from_scratch(self) -> bool:
        return self.name != PRETRAINED_METHOD


METHODS: Registry[FinetuneMethod] = Registry("method")


def register_method(method: FinetuneMethod, replace: bool = False) -> FinetuneMethod:
    return METHODS.register(method.name, method, replace=replace)


def get_method(name: str) -> FinetuneMethod:
    return METHODS.get(name)


def baseline_names() -> tuple[str, ...]:
    """The table 7 techniques: methods from scratch other than plain SAC+RAE."""
    return tuple(name for name, m in METHODS.items() if m.from_scratch and name != "rae")


def check_finetune(cfg: FinetuneConfig) -> None:
    """The registered names a finetune run needs (the config checked the rest)."""
    from crl.pretrain.objectives import get_objective
    from crl.sim import check_sim

    get_method(cfg.method_name)
    if cfg.online_objective is not None:
        get_objective(cfg.online_objective)
    check_sim(cfg.sim, list(cfg.intervention_variants))


def check_views(cfg: FinetuneConfig, objective: str) -> None:
    """An invariance term compares the flown shape with at least one other intervention view."""
    from crl.pretrain.objectives import get_objective

    needed = get_objective(objective).min_views
    others = [v for v in cfg.intervention_variants if v != cfg.sim.shape]
    if needed > 1 and len(others) < needed - 1:
        raise UserError(
            f"online objective {objective!r} needs an intervention variant other than the flown shape "
            f"{cfg.sim.shape!r}; e.g. --variants {cfg.sim.shape},sphere"
        )


def _augment_observations(agent, batch: dict) -> dict:
    return {**batch, "depth": agent.augmentation(batch["depth"]), "next_depth": agent.augmentation(batch["next_depth"])}


def _add_augmented_view(agent, batch: dict) -> dict:
    return {**batch, "augmented": agent.augmentation(batch["depth"])}


def _squeeze_excitation_encoder(spec, cfg: FinetuneConfig):
    from crl.finetune.se import SEEncoder

    return SEEncoder(spec, cfg.se_reduction)


register_method(FinetuneMethod(PRETRAINED_METHOD, "CRL (ours)"))
register_method(FinetuneMethod("rae", "SAC + RAE"))
register_method(FinetuneMethod("autoaugment", "SAC + RAE + AutoAugment", augments=True,
                               prepare_batch=_augment_observations))
register_method(FinetuneMethod("drac", "SAC + RAE + DrAC", augments=True, prepare_batch=_add_augmented_view,
                               log_columns=("drac_critic", "drac_actor")))
register_method(FinetuneMethod("se", "SAC + RAE + SE", build_encoder=_squeeze_excitation_encoder))
