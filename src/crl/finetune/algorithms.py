"""Training algorithms for the policy head, registered by name: the paper's online SAC and imitation of the oracle.

An algorithm is how one training episode is flown and what an update does with a sampled batch; everything
else (the actor network, the encoder modes, replay, validation, checkpoint selection, policy files, seeds and
scenes) is shared, so ``crl evaluate`` and ``crl reproduce`` fly any algorithm's policy alike. Its settings
are a config dataclass it registers, set as ``FinetuneConfig.algorithm_settings[name]``
(``--set algorithm_settings.dagger.share_decay=0.7``). A new one is one ``register_algorithm`` call in a file
of its own (docs/extending.md); a built-in keeps its code in its own file (``crl.finetune.dagger``) and is
registered here beside ``sac``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from crl.config import FinetuneConfig, to_dict
from crl.errors import UserError
from crl.finetune import dagger
from crl.finetune.methods import plugin_settings
from crl.registry import Registry


@dataclass(frozen=True)
class TrainingAlgorithm:
    name: str
    label: str
    """How reports name the protocol (e.g. "SAC", "DAgger from the oracle")."""
    fly: Callable[[Any, int, bool], Any]
    """``fly(finetuner, reset_seed, warmup) -> EpisodeStats``: one training episode, filling the runner's buffer."""
    update: Callable[[Any, dict, int], dict[str, float]]
    """``update(finetuner, batch, step) -> logged losses``: one update on a sampled batch."""
    settings: type | None = None
    """Its settings dataclass (read from ``FinetuneConfig.algorithm_settings[name]``); None: it has none."""
    frozen_only: bool = False
    """It trains the head on a frozen encoder's features alone (the replay holds features)."""
    keeps_replay: bool = False
    """Its buffer is its training set (an aggregate, not a window): checkpoints always keep it, so resume is exact."""
    log_columns: tuple[str, ...] = ()
    teacher: str | None = None
    """The built-in policy that labels its training states (the time model adds its planning cost)."""

    def settings_of(self, cfg: FinetuneConfig):
        """Its settings in ``cfg`` (defaults < ``cfg.algorithm_settings[name]``), checked; None for one without."""
        return plugin_settings(self.settings, cfg.algorithm_settings.get(self.name),
                               f"algorithm_settings.{self.name}", f"algorithm {self.name!r}")

    def stored_settings(self, cfg: FinetuneConfig) -> dict[str, dict[str, Any]]:
        """``algorithm_settings`` as a run records it: its own settings in full (the defaults written in)."""
        settings = self.settings_of(cfg)
        return {} if settings is None else {self.name: to_dict(settings)}


ALGORITHMS: Registry[TrainingAlgorithm] = Registry("algorithm")


def register_algorithm(algorithm: TrainingAlgorithm, replace: bool = False) -> TrainingAlgorithm:
    return ALGORITHMS.register(algorithm.name, algorithm, replace=replace)


def get_algorithm(name: str) -> TrainingAlgorithm:
    return ALGORITHMS.get(name)


def check_algorithm(cfg: FinetuneConfig) -> TrainingAlgorithm:
    """The run's algorithm, its settings and the encoder mode it needs, checked before any work."""
    algorithm = get_algorithm(cfg.algorithm)
    algorithm.settings_of(cfg)
    for name in cfg.algorithm_settings:  # reproduce gives one finetune section to every algorithm's runs
        get_algorithm(name).settings_of(cfg)
    if algorithm.frozen_only and cfg.mode_name != "frozen":
        raise UserError(f"algorithm {algorithm.name!r} trains the policy head on a frozen encoder's features, but "
                        f"encoder mode is {cfg.mode_name!r}; "
                        "give --encoder-mode frozen with --encoder PATH (or random)")
    return algorithm


def _fly_sac(runner, reset_seed: int, warmup: bool):
    return runner.rollout.run(reset_seed, runner.random_actions if warmup else None)


def _update_sac(runner, batch: dict, step: int) -> dict[str, float]:
    return runner.agent.update(batch, step)


register_algorithm(TrainingAlgorithm("sac", "SAC", fly=_fly_sac, update=_update_sac))
register_algorithm(TrainingAlgorithm("dagger", "DAgger from the oracle", fly=dagger.fly, update=dagger.update,
                                     settings=dagger.DaggerSettings, frozen_only=True, keeps_replay=True,
                                     log_columns=("imitation_loss",), teacher="oracle"))
