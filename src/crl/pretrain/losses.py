"""CRL losses as pure functions of feature batches (paper 3.4; DESIGN "CRL losses").

For a batch of N paired stacks with encoder features h_1, h_2 in R^{N x d}:
standardise each dimension over the batch, z = (h - mean_N h) / std_N h; then
L_inv = (1/N) sum_i ||z1_i - z2_i||^2 and L_decor = ||C_1 - I||_F^2 + ||C_2 - I||_F^2 with
C_k = z_k^T z_k / N. Dividing C by N (the authors divide by d) makes I reachable: whitened
features give exactly zero. With more than two variants both terms are summed over every pair.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import torch
from torch.nn import functional as F

from crl.config import PretrainConfig

OBJECTIVES = PretrainConfig.OBJECTIVES
"""crl = rec + inv + decor; rae = rec only (SAC+RAE); inv and decor are the table 8 ablations."""

EPSILON = 1e-5  # keeps a constant dimension from dividing by zero


def standardise_over_batch(h: torch.Tensor, eps: float = EPSILON) -> torch.Tensor:
    """Each feature dimension to mean 0, (biased) std 1 over the batch: [N, d] -> [N, d]."""
    centred = h - h.mean(dim=0, keepdim=True)
    return centred / torch.sqrt(centred.pow(2).mean(dim=0, keepdim=True) + eps)


def standardise_per_instance(h: torch.Tensor, eps: float = EPSILON) -> torch.Tensor:
    """The paper's eq. 9: each sample to mean 0 over its own features, [N, d] -> [N, d].

    Scaled to std 1 rather than the paper's 1/sqrt(d): that only divides L_inv by d, and std 1
    keeps C = z^T z / N able to reach I and the loss weights comparable with the batch option.
    """
    centred = h - h.mean(dim=1, keepdim=True)
    return centred / torch.sqrt(centred.pow(2).mean(dim=1, keepdim=True) + eps)


def normalise_features(h: torch.Tensor, instance_norm: bool = False) -> torch.Tensor:
    return standardise_per_instance(h) if instance_norm else standardise_over_batch(h)


def invariance_loss(z1: torch.Tensor, z2: torch.Tensor) -> torch.Tensor:
    """(1/N) sum_i ||z1_i - z2_i||^2 on normalised features."""
    return (z1 - z2).pow(2).sum(dim=1).mean()


def feature_correlation(z: torch.Tensor) -> torch.Tensor:
    """C = z^T z / N, [d, d]: the correlation matrix when z is standardised over the batch."""
    return z.T @ z / z.shape[0]


def decorrelation_loss(z: torch.Tensor) -> torch.Tensor:
    """||C - I||_F^2 for one view's normalised features."""
    identity = torch.eye(z.shape[1], device=z.device, dtype=z.dtype)
    return (feature_correlation(z) - identity).pow(2).sum()


def reconstruction_loss(reconstruction: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean squared error on depth scaled to [0, 1] (SAC+AE's RAE term)."""
    return F.mse_loss(reconstruction, target)


def latent_penalty(h: torch.Tensor) -> torch.Tensor:
    """0.5 ||h||^2 per sample, averaged (SAC+AE's latent L2)."""
    return 0.5 * h.pow(2).sum(dim=-1).mean()


@dataclass(frozen=True)
class LossWeights:
    """L = rec_weight * L_rec + latent_weight * latent + beta * (inv_weight * L_inv + decor_lambda * L_decor)."""

    rec_weight: float = PretrainConfig.rec_weight
    latent_weight: float = PretrainConfig.latent_weight
    beta: float = PretrainConfig.beta
    inv_weight: float = PretrainConfig.inv_weight
    decor_lambda: float = PretrainConfig.decor_lambda


def uses_invariance(objective: str) -> bool:
    return objective in ("crl", "inv")


def uses_decorrelation(objective: str) -> bool:
    return objective in ("crl", "decor")


def causal_terms(features: torch.Tensor, instance_norm: bool = False) -> dict[str, torch.Tensor]:
    """L_inv and L_decor summed over every pair of variants.

    ``features`` is [N, V, d]: the same N instants seen under V obstacle variants. For each
    pair (a, b), L_inv(z_a, z_b) and L_decor(z_a) + L_decor(z_b) are added, as DESIGN defines
    the two-view loss; with V = 1 only the decorrelation of the one view is defined.
    """
    num_variants = features.shape[1]
    z = [normalise_features(features[:, v], instance_norm) for v in range(num_variants)]
    per_view = [decorrelation_loss(zv) for zv in z]
    pairs = list(combinations(range(num_variants), 2))
    if not pairs:
        return {"inv": features.new_zeros(()), "decor": per_view[0]}
    inv = sum(invariance_loss(z[a], z[b]) for a, b in pairs)
    decor = sum(per_view[a] + per_view[b] for a, b in pairs)
    return {"inv": inv, "decor": decor}


def objective_loss(
    objective: str, features: torch.Tensor, reconstruction: torch.Tensor, target: torch.Tensor,
    weights: LossWeights = LossWeights(), instance_norm: bool = False,
) -> dict[str, torch.Tensor]:
    """The total loss of ``objective`` and its parts (unweighted, detached), for logging.

    ``features`` [N, V, d]; ``reconstruction`` and ``target`` [N, V, stack, H, W] in [0, 1].
    """
    # Batch statistics and z^T z lose too much in half precision: keep the losses in float32.
    features, reconstruction, target = features.float(), reconstruction.float(), target.float()
    rec = reconstruction_loss(reconstruction, target)
    latent = latent_penalty(features)
    parts = causal_terms(features, instance_norm)
    # Every objective logs both terms; only its own enter the loss (rae: neither).
    causal = features.new_zeros(())
    if uses_invariance(objective):
        causal = causal + weights.inv_weight * parts["inv"]
    if uses_decorrelation(objective):
        causal = causal + weights.decor_lambda * parts["decor"]
    loss = weights.rec_weight * rec + weights.latent_weight * latent + weights.beta * causal
    return {
        "loss": loss, "rec": rec, "latent": latent,
        "inv": parts["inv"].detach(), "decor": parts["decor"].detach(),
    }
