"""CRL losses as pure functions of feature batches (paper 3.4; docs/pretrain.md), registered as loss terms.

For a batch of N paired stacks with encoder features h_1, h_2 in R^{N x d}:
standardise each dimension over the batch, z = (h - mean_N h) / std_N h; then
L_inv = (1/N) sum_i ||z1_i - z2_i||^2 and L_decor = ||C_1 - I||_F^2 + ||C_2 - I||_F^2 with
C_k = z_k^T z_k / N. Dividing C by N (the authors divide by d) makes I reachable: whitened
features give exactly zero. With more than two variants both terms are summed over every pair.

Every registered term is computed for every objective and logged; only the objective's own terms
(``crl.pretrain.objectives``) enter the total: L = sum of base terms x weight + beta x (sum of
causal terms x weight).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from itertools import combinations
from typing import Callable

import torch
from torch.nn import functional as F

from crl.config import PretrainConfig
from crl.pretrain.objectives import get_objective
from crl.registry import Registry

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


def causal_terms(features: torch.Tensor, instance_norm: bool = False) -> dict[str, torch.Tensor]:
    """L_inv and L_decor summed over every pair of variants.

    ``features`` is [N, V, d]: the same N instants seen under V obstacle variants. For each
    pair (a, b), L_inv(z_a, z_b) and L_decor(z_a) + L_decor(z_b) are added, as
    docs/pretrain.md defines the two-view loss; with V = 1 only the decorrelation of the one view is defined.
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


@dataclass(frozen=True)
class LossTerm:
    name: str
    compute: Callable[["LossInputs"], torch.Tensor]
    weight: str | float
    """A ``LossWeights`` field naming its weight, or a fixed weight."""
    causal: bool = False
    """Inside beta * (...), with the invariance and decorrelation terms."""


LOSS_TERMS: Registry[LossTerm] = Registry("loss term")


def register_term(name: str, weight: str | float, causal: bool = False, replace: bool = False):
    """Decorator: ``compute(inputs: LossInputs) -> scalar tensor`` becomes loss term ``name``."""

    def add(compute):
        LOSS_TERMS.register(name, LossTerm(name, compute, weight, causal), replace=replace)
        return compute

    return add


class LossInputs:
    """One batch's features [N, V, d], reconstructions and targets [N, V, stack, H, W], shared by the terms."""

    def __init__(self, features: torch.Tensor, reconstruction: torch.Tensor, target: torch.Tensor,
                 instance_norm: bool = False):
        self.features, self.reconstruction, self.target = features, reconstruction, target
        self.instance_norm = instance_norm

    @functools.cached_property
    def causal(self) -> dict[str, torch.Tensor]:
        """L_inv and L_decor together: they share the normalised features."""
        return causal_terms(self.features, self.instance_norm)


@register_term("rec", weight="rec_weight")
def _reconstruction(inputs: LossInputs) -> torch.Tensor:
    return reconstruction_loss(inputs.reconstruction, inputs.target)


@register_term("latent", weight="latent_weight")
def _latent(inputs: LossInputs) -> torch.Tensor:
    return latent_penalty(inputs.features)


@register_term("inv", weight="inv_weight", causal=True)
def _invariance(inputs: LossInputs) -> torch.Tensor:
    return inputs.causal["inv"]


@register_term("decor", weight="decor_lambda", causal=True)
def _decorrelation(inputs: LossInputs) -> torch.Tensor:
    return inputs.causal["decor"]


def term_weight(term: LossTerm, weights: LossWeights) -> float:
    return getattr(weights, term.weight) if isinstance(term.weight, str) else float(term.weight)


def logged_terms(objective: str) -> tuple[str, ...]:
    """Terms an online update logs: all of them once any causal term is computed, else the objective's own."""
    own = get_objective(objective).terms
    if any(LOSS_TERMS.get(name).causal for name in own):
        return LOSS_TERMS.names()
    return own


def objective_loss(
    objective: str, features: torch.Tensor, reconstruction: torch.Tensor, target: torch.Tensor,
    weights: LossWeights = LossWeights(), instance_norm: bool = False,
) -> dict[str, torch.Tensor]:
    """The total loss of ``objective`` and every registered term (unweighted, detached), for logging.

    ``features`` [N, V, d]; ``reconstruction`` and ``target`` [N, V, stack, H, W] in [0, 1].
    """
    own = get_objective(objective).terms
    # Batch statistics and z^T z lose too much in half precision: keep the losses in float32.
    inputs = LossInputs(features.float(), reconstruction.float(), target.float(), instance_norm)
    values = {name: term.compute(inputs) for name, term in LOSS_TERMS.items()}
    base, causal = None, inputs.features.new_zeros(())
    for name in own:
        term = LOSS_TERMS.get(name)
        weighted = term_weight(term, weights) * values[name]
        if term.causal:
            causal = causal + weighted
        else:
            base = weighted if base is None else base + weighted
    if base is None:
        base = inputs.features.new_zeros(())
    loss = base + weights.beta * causal
    return {"loss": loss, **{name: value.detach() for name, value in values.items()}}
