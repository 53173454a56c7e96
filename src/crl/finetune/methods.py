"""Finetune methods, registered by name: ``crl`` on a pretrained encoder, SAC+RAE and table 7's techniques.

A method is data, its own settings and optional hooks the agent calls: ``build_encoder``
(another encoder architecture, e.g. squeeze-excitation blocks), ``prepare_batch`` (change each
sampled batch, e.g. augment it) and ``critic_regulariser`` / ``actor_regulariser`` (a term each loss
adds: DrAC's, in ``crl.finetune.drac``). Its settings are a config dataclass it registers (as
robomimic's algorithms register theirs), set as ``FinetuneConfig.method_settings[name]``
(``--set method_settings.drac.coef=0.3``). Every method but ``crl`` trains its encoder from scratch
(SAC+RAE plus the technique). A new one is one ``register_method`` call (see docs/extending.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from crl.config import PRETRAINED_METHOD, FinetuneConfig, merge, to_dict
from crl.config.checks import check_finite, within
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
    build_encoder: Callable[[Any, Any], Any] | None = None
    """``(spec, settings) -> Encoder`` (``settings``: its ``settings_of(cfg)``); None: the plain SAC+AE encoder."""
    critic_regulariser: Callable[[Any, dict, Any, Any], tuple[Any, dict]] | None = None
    """``(agent, batch, q1, q2) -> (term, logged)``: a term the critic's loss adds (DrAC's value regulariser)."""
    actor_regulariser: Callable[[Any, dict, Any], tuple[Any, dict]] | None = None
    """``(agent, batch, actor features) -> (term, logged)``: a term the actor's loss adds."""
    log_columns: tuple[str, ...] = ()
    """Extra per-episode loss columns its updates report (they join ``metrics.csv``)."""
    settings: type | None = None
    """Its settings: a config dataclass (fields with defaults and docstrings, an optional ``validate()``) read from
    ``FinetuneConfig.method_settings[name]``; None: it has none."""
    former_fields: tuple[tuple[str, str], ...] = ()
    """(FinetuneConfig field, its setting) for settings that were FinetuneConfig fields once (``drac_coef`` ->
    ``coef``), so that a config stored then still loads (``stored_finetune_config``)."""

    @property
    def from_scratch(self) -> bool:
        return self.name != PRETRAINED_METHOD

    def settings_of(self, cfg: FinetuneConfig):
        """Its settings in ``cfg`` (defaults < ``cfg.method_settings[name]``), checked; None for a method without."""
        return plugin_settings(self.settings, cfg.method_settings.get(self.name), f"method_settings.{self.name}",
                               f"method {self.name!r}")

    def stored_settings(self, cfg: FinetuneConfig) -> dict[str, dict[str, Any]]:
        """``method_settings`` as a run records it: its own settings in full (the defaults written in)."""
        settings = self.settings_of(cfg)
        return {} if settings is None else {self.name: to_dict(settings)}


def plugin_settings(settings_class: type | None, given: dict | None, where: str, owner: str):
    """A plug-in's settings dataclass filled from ``given`` over its defaults and checked (finite, its own
    ``validate()``); None for a plug-in without settings, which refuses any."""
    given = given or {}
    if settings_class is None:
        if given:
            raise UserError(f"{where} {given!r} is not valid; {owner} has no settings")
        return None
    settings = merge(settings_class(), given, where)
    check_finite(settings, where)
    if hasattr(settings, "validate"):
        settings.validate()
    return settings


METHODS: Registry[FinetuneMethod] = Registry("method")


def register_method(method: FinetuneMethod, replace: bool = False) -> FinetuneMethod:
    return METHODS.register(method.name, method, replace=replace)


def get_method(name: str) -> FinetuneMethod:
    return METHODS.get(name)


def baseline_names() -> tuple[str, ...]:
    """The table 7 techniques: methods from scratch other than plain SAC+RAE."""
    return tuple(name for name, m in METHODS.items() if m.from_scratch and name != "rae")


def stored_finetune_config(data: dict[str, Any]) -> dict[str, Any]:
    """A stored ``FinetuneConfig`` (policy file, checkpoint) with the fields that became a method's settings moved
    into ``method_settings``: the run's own method keeps its value, the others' unused values go."""
    data = dict(data)
    settings = {name: dict(values) for name, values in (data.get("method_settings") or {}).items()}
    for name, method in METHODS.items():
        for former, setting in method.former_fields:
            if former in data:
                value = data.pop(former)
                if name == data.get("method"):
                    settings.setdefault(name, {}).setdefault(setting, value)
    return {**data, "method_settings": settings}


def check_finetune(cfg: FinetuneConfig) -> None:
    """The registered names a finetune run needs and every method's settings it gives (the config checked the rest)."""
    from crl.pretrain.objectives import get_objective
    from crl.sim import check_sim

    get_method(cfg.method_name).settings_of(cfg)
    for name in cfg.method_settings:  # reproduce gives one finetune section to every method's runs
        get_method(name).settings_of(cfg)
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


@dataclass
class DracSettings:
    """drac's settings (Raileanu et al.)."""

    coef: float = 0.1
    """Weight of its critic and actor regularisers."""

    def validate(self) -> None:
        within("method_settings.drac", self, {"coef": (0.0, 1e6)})


@dataclass
class SqueezeExcitationSettings:
    """se's settings (Hu et al.)."""

    reduction: int = 8
    """Channel reduction of each squeeze-excitation block (32 filters -> 4)."""

    def validate(self) -> None:
        within("method_settings.se", self, {"reduction": (1, 32)})


def _drac_critic(agent, batch: dict, q1, q2):
    from crl.finetune.drac import critic_regulariser

    return critic_regulariser(agent, batch, q1, q2)


def _drac_actor(agent, batch: dict, features):
    from crl.finetune.drac import actor_regulariser

    return actor_regulariser(agent, batch, features)


def _squeeze_excitation_encoder(spec, settings: SqueezeExcitationSettings):
    from crl.finetune.se import SEEncoder

    return SEEncoder(spec, settings.reduction)


register_method(FinetuneMethod(PRETRAINED_METHOD, "CRL (ours)"))
register_method(FinetuneMethod("rae", "SAC + RAE"))
register_method(FinetuneMethod("autoaugment", "SAC + RAE + AutoAugment", augments=True,
                               prepare_batch=_augment_observations))
register_method(FinetuneMethod("drac", "SAC + RAE + DrAC", augments=True, prepare_batch=_add_augmented_view,
                               critic_regulariser=_drac_critic, actor_regulariser=_drac_actor,
                               log_columns=("drac_critic", "drac_actor"), settings=DracSettings,
                               former_fields=(("drac_coef", "coef"),)))
register_method(FinetuneMethod("se", "SAC + RAE + SE", build_encoder=_squeeze_excitation_encoder,
                               settings=SqueezeExcitationSettings, former_fields=(("se_reduction", "reduction"),)))
