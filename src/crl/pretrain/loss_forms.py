"""Loss forms, registered once by name: how the CRL terms are computed and weighted (torch-free, like objectives).

A form is its own CRL weights, the units of the reconstruction, which views are reconstructed and
its pair terms: the function of two views' raw features that gives L_inv and L_decor (the math is
in ``crl.pretrain.losses``, imported when a loss is first computed, so that the CLI and reports read
this registry without torch). ``LossWeights`` are the weights a loss is computed with. Two forms are
built in:

- ``normalised``: z standardised with the biased std, L_inv averaged over the batch, C = z^T z / N,
  depth in [0, 1], every view reconstructed; its weights are the authors' pressure converted;
- ``authors``: the authors' ``ccaloss`` (Gaofei-Han/CRL ``sac_ae_caps.py``): unbiased std, sums divided
  by d, the flown view's depth reconstructed in metres, weights 0.1 x (L_inv + 1e-3 L_decor).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from crl.config import LossConfig
from crl.registry import Registry

PairTerms = Callable[[Any, Any, bool], tuple[Any, Any]]
"""(raw features of view a [N, d], of view b [N, d], instance_norm) -> (L_inv, L_decor(a) + L_decor(b)), tensors."""


@dataclass(frozen=True)
class LossForm:
    name: str
    weights: dict[str, float]
    """Its own beta, inv_weight and decor_lambda (``LossConfig`` overrides any of them)."""
    pair_terms: PairTerms
    """Its L_inv and L_decor of a pair of views (``crl.pretrain.losses.causal_terms`` sums them over the pairs)."""
    depth_in_metres: bool = False
    """Reconstruction MSE of depth in metres (the authors') rather than in [0, 1]."""
    flown_view_only: bool = False
    """Reconstruct (and penalise the latent of) the flown view only, as the authors' ``update_decoder`` does."""
    label: str = ""


LOSS_FORMS: Registry[LossForm] = Registry("loss form")


def register_form(form: LossForm, replace: bool = False) -> LossForm:
    return LOSS_FORMS.register(form.name, form, replace=replace)


def normalised_weights_from_authors(
    beta: float = 0.1, inv_weight: float = 1.0, decor_lambda: float = 1e-3, batch_size: int = 128,
    feature_dim: int = 50, depth_range: float = 19.8,
) -> dict[str, float]:
    """The normalised form's (beta, inv_weight, decor_lambda) that put the authors' pressure on the features.

    With z_authors = sqrt((N-1)/N) z, the authors' L_inv is (N-1)/d times ours and their C is (N-1)/d
    times ours, so their off-diagonal decorrelation is ((N-1)/d)^2 times ours (the diagonal is constant
    once z is standardised: no gradient). Their reconstruction is in metres, depth_range^2 times our
    [0, 1]-scaled MSE; dividing their whole loss by that (Adam does not see a constant factor) gives
    our weights. docs/pretrain.md writes the numbers out.
    """
    ratio = (batch_size - 1) / feature_dim
    scale = depth_range**2
    return {"beta": beta, "inv_weight": inv_weight * ratio / scale, "decor_lambda": decor_lambda * ratio**2 / scale}



def resolve_loss(loss: LossConfig) -> LossConfig:
    """``loss`` with its form's weights written in where it leaves them unset (what artifacts store)."""
    form = LOSS_FORMS.get(loss.form)
    return dataclasses.replace(loss, **{name: form.weights[name] if getattr(loss, name) is None else getattr(loss, name)
                                        for name in form.weights})


def _normalised_pair_terms(h_a, h_b, instance_norm: bool):
    from crl.pretrain.losses import normalised_pair_terms

    return normalised_pair_terms(h_a, h_b, instance_norm)


def _authors_pair_terms(h_a, h_b, instance_norm: bool):
    from crl.pretrain.losses import authors_pair_terms

    return authors_pair_terms(h_a, h_b, instance_norm)


AUTHORS_WEIGHTS = {"beta": 0.1, "inv_weight": 1.0, "decor_lambda": 1e-3}
"""sac_ae_caps.py: ``contrastive_loss * 0.1``, ``lambda_param = 1e-3``; L_inv enters ccaloss unweighted."""
register_form(LossForm("normalised", normalised_weights_from_authors(**AUTHORS_WEIGHTS), _normalised_pair_terms,
                       label="normalised (the authors' pressure)"))
register_form(LossForm("authors", AUTHORS_WEIGHTS, _authors_pair_terms, depth_in_metres=True, flown_view_only=True,
                       label="the authors' ccaloss"))


@dataclass(frozen=True)
class LossWeights:
    """L = rec_weight * L_rec + latent_weight * latent + beta * (inv_weight * L_inv + decor_lambda * L_decor)."""

    rec_weight: float = 1.0
    latent_weight: float = 1e-6
    beta: float = LOSS_FORMS.get("normalised").weights["beta"]
    inv_weight: float = LOSS_FORMS.get("normalised").weights["inv_weight"]
    decor_lambda: float = LOSS_FORMS.get("normalised").weights["decor_lambda"]

    @classmethod
    def from_config(cls, loss: LossConfig) -> LossWeights:
        resolved = resolve_loss(loss)
        return cls(resolved.rec_weight, resolved.latent_weight, resolved.beta,
                   resolved.inv_weight, resolved.decor_lambda)
