"""The LightningModule: encoder + decoder trained with one registered objective (crl, rae, inv, decor, ...).

It holds the networks and the losses only; devices, precision, checkpoints and logs are the
Trainer's. A batch is a ``PairedDepthDataset`` batch: ``depth`` [B, V, stack, H, W] in metres.
"""

from __future__ import annotations

import dataclasses

import lightning.pytorch as pl
import torch

from crl.config import LossConfig, from_dict, to_dict
from crl.external_encoders import build, canonical
from crl.locks import is_secondary_rank
from crl.nets import Decoder, Encoder, EncoderSpec
from crl.orphans import exit_with_parent
from crl.pretrain.loss_forms import LOSS_FORMS, LossWeights
from crl.pretrain.losses import representation_loss
from crl.pretrain.objectives import get_objective


class PretrainModule(pl.LightningModule):
    def __init__(
        self, spec: dict, objective: str = "crl", loss: dict | None = None, lr: float = 1e-3,
        decoder_weight_decay: float = 1e-7, encoder_factory: str | None = None,
    ):
        """``spec`` and ``loss`` (a ``LossConfig``) are plain dicts so that checkpoints hold plain hyperparameters.
        ``encoder_factory``: a researcher's own encoder (``crl.external_encoders``) in place of crl's; the decoder is
        crl's, on its features."""
        super().__init__()
        if is_secondary_rank():  # a DDP rank Lightning started (crl.orphans): it ends with rank 0, kill -9 included
            exit_with_parent()
        get_objective(objective)  # an unknown name fails here, before any network is built
        self.save_hyperparameters()
        self.spec = EncoderSpec.from_dict(spec)
        self.objective = objective
        self.loss_config = from_dict(LossConfig, loss or {})
        self.weights = LossWeights.from_config(self.loss_config)
        self.loss_form = LOSS_FORMS.get(self.loss_config.form)
        self.lr = lr
        self.decoder_weight_decay = decoder_weight_decay
        if encoder_factory:
            built = build(encoder_factory, self.spec.stack, self.spec.image_size)
            self.encoder = built.module.train()
            self.spec = dataclasses.replace(self.spec, feature_dim=built.feature_dim)
        else:
            self.encoder = Encoder(self.spec)
        self.decoder = Decoder(self.spec)

    def forward(self, depth: torch.Tensor) -> torch.Tensor:
        """Depth in metres [B, stack, H, W] -> features [B, feature_dim]."""
        return self.encoder(depth)

    def losses(self, depth: torch.Tensor) -> dict[str, torch.Tensor]:
        return representation_loss(self.encoder, self.decoder, depth, self.objective, self.weights, self.loss_form,
                                   self.loss_config.instance_norm)

    def training_step(self, batch: dict, batch_index: int) -> torch.Tensor:
        parts = self.losses(batch["depth"])
        self.log_dict({f"train/{k}": v for k, v in parts.items()}, prog_bar=False, batch_size=len(batch["depth"]))
        self.log("loss", parts["loss"], prog_bar=True, logger=False, batch_size=len(batch["depth"]))
        return parts["loss"]

    def validation_step(self, batch: dict, batch_index: int) -> None:
        parts = self.losses(batch["depth"])
        self.log_dict(
            {f"val/{k}": v for k, v in parts.items()}, batch_size=len(batch["depth"]), sync_dist=True,
        )

    def configure_optimizers(self):
        # SAC+AE: the decoder alone carries a small weight decay.
        return torch.optim.Adam([
            {"params": self.encoder.parameters()},
            {"params": self.decoder.parameters(), "weight_decay": self.decoder_weight_decay},
        ], lr=self.lr)

    @classmethod
    def from_config(cls, cfg, spec: EncoderSpec) -> PretrainModule:
        return cls(spec.to_dict(), cfg.objective, to_dict(cfg.loss), cfg.lr, cfg.decoder_weight_decay,
                   canonical(cfg.encoder) if cfg.encoder else None)
