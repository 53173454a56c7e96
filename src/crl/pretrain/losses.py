"""CRL losses as pure functions of feature batches (paper 3.4; docs/pretrain.md), registered as loss terms.

Two loss forms (``crl.pretrain.loss_forms.LOSS_FORMS``, whose pair terms are ``normalised_pair_terms``
and ``authors_pair_terms`` here), both summed over every pair of the batch's variants:

- ``normalised``: for features h_1, h_2 in R^{N x d}, z = (h - mean_N h) / std_N h (biased std);
  L_inv = (1/N) sum_i ||z1_i - z2_i||^2, L_decor = ||C_1 - I||_F^2 + ||C_2 - I||_F^2 with
  C_k = z_k^T z_k / N (whitened features reach exactly zero); depth reconstructed in [0, 1]. Its
  weights are the authors' pressure converted (``normalised_weights_from_authors``);
- ``authors``: the authors' ``ccaloss`` (``sac_ae_caps.py``) bit for bit: unbiased std,
  L_inv = sum_ij (z1_ij - z2_ij)^2 / d, C_k = z_k^T z_k / d; the flown view's depth reconstructed
  in metres; total rec + 1e-6 latent + 0.1 x the sum of the pairs' ccalosses.

Every registered term is computed for every objective and logged; only the objective's own terms
(``crl.pretrain.objectives``) enter the total: L = sum of base terms x weight + beta x (sum of
causal terms x weight). A loss is computed with a ``LossForm`` and ``LossWeights`` the caller
looked up (``LOSS_FORMS.get(loss.form)``, ``LossWeights.from_config(loss)``).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from itertools import combinations
from typing import TYPE_CHECKING

import torch
from torch.nn import functional as F

from crl.nets import scaled_input
from crl.pretrain.objectives import get_objective
from crl.registry import Registry

if TYPE_CHECKING:  # the registry imports the pair terms below when a loss is first computed
    from crl.pretrain.loss_forms import LossForm, LossWeights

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


def authors_cca_terms(h1: torch.Tensor, h2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(L_inv, ||I - C_1||^2 + ||I - C_2||^2) of the authors' ``ccaloss`` on raw features [N, d].

    Their arithmetic, step for step: torch's unbiased std, no epsilon, sums divided by d, and the
    identity as a float64 array (so the decorrelation sum is float64, as theirs is).
    """
    z1_norm = (h1 - h1.mean(0)) / h1.std(0)
    z2_norm = (h2 - h2.mean(0)) / h2.std(0)
    d = h1.shape[1]
    c1 = torch.mm(z1_norm.T, z1_norm) / d
    c2 = torch.mm(z2_norm.T, z2_norm) / d
    inv = (z1_norm - z2_norm).pow(2).sum() / d
    identity = torch.eye(d, dtype=torch.float64, device=h1.device)
    return inv, (identity - c1).pow(2).sum() + (identity - c2).pow(2).sum()


def authors_cca_loss(h1: torch.Tensor, h2: torch.Tensor, lambda_: float = 1e-3) -> torch.Tensor:
    """The authors' ``ccaloss(z1, z2)``: L_inv + lambda (||I - C_1||^2 + ||I - C_2||^2)."""
    inv, decor = authors_cca_terms(h1, h2)
    return inv + lambda_ * decor


def reconstruction_loss(reconstruction: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean squared error on depth scaled to [0, 1] (SAC+AE's RAE term)."""
    return F.mse_loss(reconstruction, target)


def latent_penalty(h: torch.Tensor) -> torch.Tensor:
    """0.5 ||h||^2 per sample, averaged (SAC+AE's latent L2)."""
    return 0.5 * h.pow(2).sum(dim=-1).mean()


def normalised_pair_terms(h_a: torch.Tensor, h_b: torch.Tensor,
                          instance_norm: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``normalised`` form's (L_inv, L_decor(a) + L_decor(b)) of two views' raw features."""
    z_a, z_b = normalise_features(h_a, instance_norm), normalise_features(h_b, instance_norm)
    return invariance_loss(z_a, z_b), decorrelation_loss(z_a) + decorrelation_loss(z_b)


def authors_pair_terms(h_a: torch.Tensor, h_b: torch.Tensor, instance_norm: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``authors`` form's: their ``ccaloss`` terms."""
    if instance_norm:
        raise ValueError("the authors' form standardises over the batch; instance_norm is the normalised form's")
    return authors_cca_terms(h_a, h_b)


def causal_terms(features: torch.Tensor, form: LossForm, instance_norm: bool = False) -> dict[str, torch.Tensor]:
    """L_inv and L_decor summed over every pair of variants, in the loss form ``form``.

    ``features`` is [N, V, d]: the same N instants seen under V obstacle variants. For each
    pair (a, b), L_inv(a, b) and L_decor(a) + L_decor(b) are added (for V = 3 the authors'
    three ccalosses); with V = 1 only the decorrelation of the one view is defined.
    """
    pair_terms = form.pair_terms
    num_variants = features.shape[1]
    pairs = list(combinations(range(num_variants), 2))
    if not pairs:
        return {"inv": features.new_zeros(()),
                "decor": pair_terms(features[:, 0], features[:, 0], instance_norm)[1] / 2}
    terms = [pair_terms(features[:, a], features[:, b], instance_norm) for a, b in pairs]
    return {"inv": sum(inv for inv, _ in terms), "decor": sum(decor for _, decor in terms)}


def reconstructs_flown_view_only(objective: str, form: LossForm) -> bool:
    """The authors reconstruct the observation (the flown view) only; so does an objective on the flown view. An
    objective that names what it rebuilds (``rae``: every view) keeps that under any form."""
    chosen = get_objective(objective)
    if chosen.views == "flown":
        return True
    if chosen.reconstructs is not None:
        return chosen.reconstructs == "flown"
    return form.flown_view_only


@dataclass(frozen=True)
class LossTerm:
    name: str
    compute: Callable[[LossInputs], torch.Tensor]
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
    """One batch's features [N, V, d], reconstructions and targets [N, V', stack, H, W] of its first V' views
    (V' = V, or 1 where only the flown view is reconstructed), shared by the terms."""

    def __init__(self, features: torch.Tensor, reconstruction: torch.Tensor, target: torch.Tensor, form: LossForm,
                 instance_norm: bool = False, depth_range: float = 1.0):
        self.features, self.reconstruction, self.target = features, reconstruction, target
        self.instance_norm, self.form, self.depth_range = instance_norm, form, depth_range

    @functools.cached_property
    def causal(self) -> dict[str, torch.Tensor]:
        """L_inv and L_decor together: they share the normalised features."""
        return causal_terms(self.features, self.form, self.instance_norm)


@register_term("rec", weight="rec_weight")
def _reconstruction(inputs: LossInputs) -> torch.Tensor:
    rec = reconstruction_loss(inputs.reconstruction, inputs.target)
    if inputs.form.depth_in_metres:  # the MSE of depth in metres, ``depth_range`` m per unit
        rec = rec * inputs.depth_range**2
    return rec


@register_term("latent", weight="latent_weight")
def _latent(inputs: LossInputs) -> torch.Tensor:
    return latent_penalty(inputs.features[:, :inputs.reconstruction.shape[1]])  # of the reconstructed views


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
    weights: LossWeights, form: LossForm, instance_norm: bool = False, depth_range: float = 1.0,
) -> dict[str, torch.Tensor]:
    """The total loss of ``objective`` and every registered term (unweighted, detached), for logging.

    ``features`` [N, V, d]; ``reconstruction`` and ``target`` [N, V', stack, H, W] in [0, 1] for the first
    V' views (1 where ``reconstructs_flown_view_only``); ``depth_range`` is metres per unit of the target.
    """
    own = get_objective(objective).terms
    # Batch statistics and z^T z lose too much in half precision: keep the losses in float32.
    inputs = LossInputs(features.float(), reconstruction.float(), target.float(), form, instance_norm, depth_range)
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


def representation_loss(
    encoder, decoder, views: torch.Tensor, objective: str, weights: LossWeights, form: LossForm,
    instance_norm: bool = False,
) -> dict[str, torch.Tensor]:
    """``objective_loss`` of an encoder and decoder on ``views`` [N, V, stack, H, W] of depth in metres (the flown
    view first): what pretraining and online-crl finetuning both minimise.

    Every view goes through the encoder in one pass (only the first for an objective on the flown view); the
    decoder rebuilds the views ``reconstructs_flown_view_only`` leaves, against their depth scaled to [0, 1].
    """
    if get_objective(objective).views == "flown":
        views = views[:, :1]
    size, variants = views.shape[:2]
    features = encoder(views.flatten(0, 1)).view(size, variants, -1)
    rebuilt = views[:, :1] if reconstructs_flown_view_only(objective, form) else views
    reconstruction = decoder(features[:, :rebuilt.shape[1]].flatten(0, 1))
    target = scaled_input(rebuilt.flatten(0, 1), decoder.spec)  # the decoder's spec: any encoder's own or not
    return objective_loss(
        objective, features, reconstruction.view(size, -1, *reconstruction.shape[1:]),
        target.view(size, -1, *target.shape[1:]), weights, form, instance_norm,
        depth_range=decoder.spec.depth_max - decoder.spec.depth_min,
    )
