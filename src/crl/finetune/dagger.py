"""DAgger from the oracle on a frozen encoder: imitation as a second way to train the same actor head.

The student (the actor on the frozen features) flies; the oracle (``crl.sim.oracle``) labels every state the
student visits with the action it would take there; the actor's mean action regresses on the aggregate of those
labels (the replay buffer, kept whole by every checkpoint). With probability ``share`` each UAV flies the
oracle's action instead of the student's for that step; ``share`` is 1 during the warm-up episodes (behaviour
cloning of the oracle's own flights) and decays by ``share_decay`` per episode after them (Ross et al. 2011).
Frozen features make it cheap: an update touches only the actor's MLP, and a run's cost is its flights.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from crl.config.checks import within
from crl.sim.oracle import OraclePolicy

if TYPE_CHECKING:  # torch is imported where a run trains: the registry, and every CLI command, load without it
    import torch


@dataclass
class DaggerSettings:
    """dagger's settings."""

    oracle_share: float = 0.5
    """Probability that a UAV flies the oracle's action in the first episode after the warm-up."""
    share_decay: float = 0.8
    """Factor on ``oracle_share`` per further episode (0: the student alone from the second)."""

    def validate(self) -> None:
        within("algorithm_settings.dagger", self, {"oracle_share": (0.0, 1.0), "share_decay": (0.0, 1.0)})


def imitation_loss(mean_action: torch.Tensor, label: torch.Tensor) -> torch.Tensor:
    """Mean squared error between the student's deterministic (tanh-squashed mean) action and the oracle's."""
    from torch.nn import functional

    return functional.mse_loss(mean_action, label)


def oracle_share(settings: DaggerSettings, episode: int, warmup_episodes: int) -> float:
    """Probability of the oracle's action in training episode ``episode`` (0-based)."""
    if episode < warmup_episodes:
        return 1.0
    return settings.oracle_share * settings.share_decay ** (episode - warmup_episodes)


def fly(runner, reset_seed: int, warmup: bool):
    runner.teacher = runner.teacher or OraclePolicy(runner.cfg.sim)
    share = oracle_share(runner.algorithm_settings, runner.state.episode, runner.cfg.warmup_episodes)
    return runner.rollout.run(reset_seed, teacher=runner.teacher, teacher_share=share, mixing=runner.random_actions)


def update(runner, batch: dict, step: int) -> dict[str, float]:
    from crl.finetune.agent import check_finite

    agent = runner.agent
    mean_action, _, _, _ = agent.actor(batch["features"], batch["goal"], batch["velocity"], compute_pi=False,
                                       compute_log_pi=False)
    loss = imitation_loss(mean_action, batch["action"])
    check_finite("imitation", loss)
    optimizer = agent.optimizers["actor"]
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    return {"imitation_loss": float(loss.detach())}

