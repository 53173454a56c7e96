"""DrAC (Raileanu et al.): the +DrAC baseline's regularisers, owned by its method (``crl.finetune.methods``).

On an augmented view of each sampled observation (``batch["augmented"]``, added by the method's batch hook), Q is
pulled towards its stopped value on the original, and the policy's pre-squash Gaussian towards the original's
(KL), each weighted by the method's ``coef``. The SAC agent only adds what these hooks return.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F


def drac_critic_term(q1_augmented, q2_augmented, q1, q2) -> torch.Tensor:
    """DrAC's value regulariser for twin Q: Q on the augmented observation against the stopped Q on the original."""
    return F.mse_loss(q1_augmented, q1.detach()) + F.mse_loss(q2_augmented, q2.detach())


def gaussian_kl(mu_p, log_std_p, mu_q, log_std_q) -> torch.Tensor:
    """KL(p || q) of diagonal Gaussians, summed over dimensions and averaged over the batch.

    For the tanh-squashed policy this is also the KL of the squashed distributions: KL is
    unchanged by the same invertible map applied to both.
    """
    variance_p, variance_q = (2 * log_std_p).exp(), (2 * log_std_q).exp()
    kl = log_std_q - log_std_p + (variance_p + (mu_p - mu_q).pow(2)) / (2 * variance_q) - 0.5
    return kl.sum(-1).mean()


def critic_regulariser(agent, batch: dict, q1: torch.Tensor, q2: torch.Tensor) -> tuple[torch.Tensor, dict]:
    augmented = agent.encoder(batch["augmented"])
    q1_augmented, q2_augmented = agent.critic(augmented, batch["goal"], batch["velocity"], batch["action"])
    term = drac_critic_term(q1_augmented, q2_augmented, q1, q2)
    return agent.method_settings.coef * term, {"drac_critic": term.item()}


def actor_regulariser(agent, batch: dict, features: torch.Tensor) -> tuple[torch.Tensor, dict]:
    """KL(pi(.|original), stopped || pi(.|augmented)) of the pre-squash Gaussians."""
    goal, velocity = batch["goal"], batch["velocity"]
    with torch.no_grad():
        mu, log_std = agent.actor.gaussian(features.detach(), goal, velocity)
    mu_augmented, log_std_augmented = agent.actor.gaussian(
        agent.actor_encoder(batch["augmented"], detach_conv=True), goal, velocity)
    term = gaussian_kl(mu, log_std, mu_augmented, log_std_augmented)
    return agent.method_settings.coef * term, {"drac_actor": term.item()}
