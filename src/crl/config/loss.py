"""The representation loss's settings, one home for ``crl pretrain`` and online-crl ``crl finetune``."""

from __future__ import annotations

from dataclasses import dataclass, field

from crl.config.checks import check_ranges
from crl.config.options import Flag
from crl.errors import UserError

CRL_WEIGHT_NAMES = ("beta", "inv_weight", "decor_lambda")


@dataclass
class LossConfig:
    """L = rec_weight L_rec + latent_weight 0.5||h||^2 + beta sum over pairs (inv_weight L_inv + decor_lambda L_decor).

    ``form`` is a registered loss form (``crl.pretrain.losses.LOSS_FORMS``) that computes the terms and
    brings its own CRL weights; a weight set here overrides the form's. Artifacts store the weights in use
    (``crl.pretrain.losses.resolve_loss``), so a later change of a form's defaults changes no run.
    """

    form: str = field(default="authors", metadata={"flag": Flag(
        "{loss_forms}: how the CRL terms are computed (docs/pretrain.md).", name="--loss-form")})
    """``authors`` (their ccaloss bit for bit, the flown view's depth reconstructed in metres; its pressure grows
    with the batch, as theirs does) or ``normalised`` (biased std, C = z^T z / N, depth in [0, 1], the authors'
    batch-128 pressure at any batch). Chosen by measurement: docs/pretrain.md, "The defaults in the new band"."""
    beta: float | None = field(default=None, metadata={"range": (0.0, None)})
    """Weight of the CRL term; unset: the form's."""
    inv_weight: float | None = field(default=None, metadata={"range": (0.0, None)})
    """Weight of L_inv inside the CRL term; unset: the form's."""
    decor_lambda: float | None = field(default=None, metadata={"range": (0.0, None)})
    """Weight of L_decor inside the CRL term; unset: the form's."""
    rec_weight: float = field(default=1.0, metadata={"range": (0.0, None)})
    latent_weight: float = field(default=1e-6, metadata={"range": (0.0, None)})
    """Weight of 0.5 ||h||^2 (SAC+AE's, and the authors')."""
    instance_norm: bool = False
    """normalised form only: the paper's per-instance normalisation (eq. 9) instead of batch standardising."""

    def validate(self) -> None:
        check_ranges("", self)  # each weight's own range (its metadata): unset weights are the form's
        if self.instance_norm and self.form == "authors":
            raise UserError("instance_norm belongs to the normalised loss form; the authors' form standardises over "
                            "the batch (drop --instance-norm, or use --loss-form normalised)")
