"""The SAC+AE agent (Yarats et al.) on a shared conv encoder, with four ways to treat the encoder.

- ``frozen``: the pretrained encoder is fixed; the replay buffer holds its features, so an
  update touches only the MLP heads (what makes CPU training practical).
- ``slow``: the pretrained encoder is trained by the critic loss with its own small learning
  rate (``encoder_lr``); its target copy follows with ``tau_encoder``.
- ``scratch``: a random encoder trained by the critic loss and the RAE decoder loss (SAC+RAE).
- ``online-crl``: like ``scratch`` (or from a pretrained encoder) plus the CRL invariance and
  decorrelation terms on the intervention views kept in the replay buffer (paper algorithm 1).

As in SAC+AE the actor has its own encoder head (fc + LayerNorm) on the critic's conv layers,
which it never updates (``detach_conv``); the critic's target holds its own encoder copy. A
researcher's own module (``crl.external_encoders``) has no such split: under ``slow`` and
``online-crl`` the actor reads the critic's module with its features detached, so only the critic
loss (and online-crl's representation terms) train it.

The table 7 baselines are SAC+RAE (``scratch``) plus one technique, chosen by ``method`` (the
registry in ``crl.finetune.methods``): ``autoaugment`` trains on augmented replay samples
(observation and next observation), ``drac`` adds Raileanu et al.'s regularisers (Q and the policy
on an augmented observation pulled towards their values on the original; the method's own hooks,
``crl.finetune.drac``), ``se`` puts squeeze-excitation blocks in the encoder.
"""

from __future__ import annotations

import copy
import math

import torch
from torch import nn
from torch.nn import functional as F

from crl import seeds
from crl.config import ENCODER_MODES, LossConfig
from crl.errors import UserError
from crl.finetune.augment import augment
from crl.finetune.methods import get_method
from crl.nets import ACTION_DIM, Actor, Critic, Decoder, Encoder, EncoderSpec
from crl.pretrain.loss_forms import LOSS_FORMS, LossWeights
from crl.pretrain.losses import logged_terms, representation_loss
from crl.pretrain.objectives import needs_views

DECODER_MODES = ("scratch", "online-crl")
"""Modes that train a decoder beside the encoder (the RAE term, plus CRL for online-crl)."""


def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """target <- (1 - tau) * target + tau * source, parameter by parameter."""
    with torch.no_grad():
        for target_param, source_param in zip(target.parameters(), source.parameters()):
            target_param.lerp_(source_param, tau)


def critic_loss(q1: torch.Tensor, q2: torch.Tensor, target_q: torch.Tensor) -> torch.Tensor:
    """Both Q heads regressed on the same soft Bellman target."""
    return F.mse_loss(q1, target_q) + F.mse_loss(q2, target_q)


def actor_loss(alpha: torch.Tensor, log_pi: torch.Tensor, q1: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
    """KL(pi || exp(Q / alpha)) up to a constant: E[alpha * log pi - min Q]."""
    return (alpha * log_pi - torch.min(q1, q2)).mean()


def temperature_loss(log_alpha: torch.Tensor, log_pi: torch.Tensor, target_entropy: float) -> torch.Tensor:
    """Raise alpha while the policy's entropy is below the target, lower it above."""
    return (log_alpha.exp() * (-log_pi - target_entropy).detach()).mean()


class LossNotFinite(UserError):
    """A loss became NaN or inf; the update that produced it was not applied."""


def check_finite(name: str, loss: torch.Tensor) -> None:
    if not torch.isfinite(loss).all():
        raise LossNotFinite(f"{name} loss is {loss.item()}")


class SACAgent(nn.Module):
    """Networks, optimizers and the update rule; it knows nothing of where batches come from.

    ``cfg`` is a ``FinetuneConfig`` (its table 4 hyperparameters); ``encoder`` and ``decoder``
    are the pretrained networks, if any. A batch is what the replay buffer of the mode samples.
    """

    def __init__(self, cfg, spec: EncoderSpec, encoder: Encoder | None = None, decoder: Decoder | None = None,
                 device: str | torch.device = "cpu"):
        super().__init__()
        self.cfg, self.spec, self.mode, self.method = cfg, spec, cfg.mode_name, cfg.method_name
        if self.mode not in ENCODER_MODES:
            raise UserError(f"unknown encoder mode {self.mode!r}; choose one of: {', '.join(ENCODER_MODES)}")
        self.target_entropy = -float(ACTION_DIM)
        self.technique = get_method(self.method)
        self.method_settings = self.technique.settings_of(cfg)
        """The method's own settings (``crl.finetune.methods``), or None."""
        self.online_objective = cfg.online_objective or "crl"

        own = encoder is not None and not isinstance(encoder, Encoder)  # a researcher's own (crl.external_encoders)
        if own:
            self.encoder = encoder
        else:
            self.encoder = self.make_encoder()
            if encoder is not None:
                self.encoder.load_state_dict(encoder.state_dict())
        if self.mode == "frozen":
            self.encoder.requires_grad_(False)
            self.encoder.eval()
            self.actor_encoder = self.encoder
            self.target_encoder = None
        else:
            if own:  # no conv trunk to share apart from a head: the actor reads the critic's module, detached
                self.actor_encoder = self.encoder
            else:
                self.actor_encoder = self.make_encoder()
                self.actor_encoder.load_state_dict(self.encoder.state_dict())
                self.actor_encoder.copy_conv_weights_from(self.encoder)
            self.target_encoder = copy.deepcopy(self.encoder)
            self.target_encoder.requires_grad_(False)

        d = spec.feature_dim
        self.actor = Actor(d, hidden_dim=cfg.hidden_dim, log_std_min=cfg.log_std_min, log_std_max=cfg.log_std_max)
        self.critic = Critic(d, hidden_dim=cfg.hidden_dim)
        self.critic_target = copy.deepcopy(self.critic)
        self.critic_target.requires_grad_(False)
        self.log_alpha = nn.Parameter(torch.tensor(math.log(cfg.init_temperature)))

        self.decoder = None
        if self.mode in DECODER_MODES:
            self.decoder = Decoder(spec)
            if decoder is not None:
                self.decoder.load_state_dict(decoder.state_dict())
        self.loss_config = cfg.loss or LossConfig()  # finetune resolves it: the encoder's pretraining loss
        self.loss_weights = LossWeights.from_config(self.loss_config)
        self.loss_form = LOSS_FORMS.get(self.loss_config.form)
        self.to(device)
        self.device = torch.device(device)
        self.optimizers = self._make_optimizers()
        self.augmentation = None
        """depth [B, S, H, W] -> augmented depth (autoaugment and drac); seeded, its state is checkpointed."""
        if self.technique.augments:
            self.augment_generator = torch.Generator(device=self.device)
            self.augment_generator.manual_seed(seeds.seed_of("augment", cfg.seed))
            self.augmentation = lambda depth: augment(depth, self.augment_generator, spec.depth_min, spec.depth_max)

    @property
    def views_needed(self) -> bool:
        """Whether updates need the intervention views (online-crl with an invariance term)."""
        return self.mode == "online-crl" and needs_views(self.online_objective)

    def make_encoder(self) -> Encoder:
        build = self.technique.build_encoder
        return Encoder(self.spec) if build is None else build(self.spec, self.method_settings)

    # ---------------------------------------------------------------- setup
    def _make_optimizers(self) -> dict[str, torch.optim.Optimizer]:
        cfg = self.cfg
        shared = {id(p) for p in self.encoder.parameters()}
        actor_params = list(self.actor.parameters())
        if self.mode != "frozen":  # the actor's own fc + LayerNorm; the conv trunk is the critic's
            actor_params += [p for p in self.actor_encoder.parameters() if id(p) not in shared]
        critic_groups = [{"params": list(self.critic.parameters()), "lr": cfg.lr}]
        if self.mode != "frozen":
            encoder_lr = cfg.encoder_lr if self.mode == "slow" else cfg.lr
            critic_groups.append({"params": list(self.encoder.parameters()), "lr": encoder_lr})
        optimizers = {
            "actor": torch.optim.Adam(actor_params, lr=cfg.lr, betas=(0.9, 0.999)),
            "critic": torch.optim.Adam(critic_groups, lr=cfg.lr, betas=(0.9, 0.999)),
            # SAC+AE: beta_1 = 0.5 for the temperature.
            "alpha": torch.optim.Adam([self.log_alpha], lr=cfg.alpha_lr, betas=(0.5, 0.999)),
        }
        if self.decoder is not None:
            optimizers["encoder"] = torch.optim.Adam(self.encoder.parameters(), lr=cfg.lr)
            optimizers["decoder"] = torch.optim.Adam(
                self.decoder.parameters(), lr=cfg.lr, weight_decay=cfg.decoder_weight_decay)
        return optimizers

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.exp()

    @property
    def uses_images(self) -> bool:
        """Whether the replay buffer must hold images (else it holds the frozen encoder's features)."""
        return self.mode != "frozen"

    # ---------------------------------------------------------------- acting
    @torch.no_grad()
    def encode(self, depth: torch.Tensor) -> torch.Tensor:
        """The actor's features of depth stacks [B, stack, H, W] in metres."""
        return self.actor_encoder(depth)

    @torch.no_grad()
    def act_on_features(self, features, goal, velocity, sample: bool) -> torch.Tensor:
        mu, pi, _, _ = self.actor(features, goal, velocity, compute_pi=sample, compute_log_pi=False)
        return pi if sample else mu

    # ---------------------------------------------------------------- learning
    def _features(self, batch: dict, encoder: nn.Module | None, next_: bool = False,
                  detach_conv: bool = False) -> torch.Tensor:
        if self.mode == "frozen":
            return batch["next_features" if next_ else "features"]
        depth = batch["next_depth" if next_ else "depth"]
        if isinstance(encoder, Encoder):
            return encoder(depth, detach_conv=detach_conv)
        features = encoder(depth)  # a module of a researcher's own: detached whole where crl's detaches its convs
        return features.detach() if detach_conv else features

    def update_critic(self, batch: dict) -> dict[str, float]:
        with torch.no_grad():
            next_features = self._features(batch, self.actor_encoder, next_=True)
            _, next_action, next_log_pi, _ = self.actor(next_features, batch["next_goal"], batch["next_velocity"])
            target_features = self._features(batch, self.target_encoder, next_=True)
            target_q1, target_q2 = self.critic_target(
                target_features, batch["next_goal"], batch["next_velocity"], next_action)
            target_v = torch.min(target_q1, target_q2) - self.alpha * next_log_pi
            target_q = batch["reward"] + batch["not_done"] * self.cfg.gamma * target_v
        features = self._features(batch, self.encoder)
        q1, q2 = self.critic(features, batch["goal"], batch["velocity"], batch["action"])
        loss = critic_loss(q1, q2, target_q)
        logged = {}
        if self.technique.critic_regulariser is not None:  # the method's own term (DrAC's)
            term, logged = self.technique.critic_regulariser(self, batch, q1, q2)
            loss = loss + term
        check_finite("critic", loss)
        self._step("critic", loss)
        return {"critic": loss.item(), "q": q1.mean().item(), **logged}

    def update_actor_and_alpha(self, batch: dict) -> dict[str, float]:
        features = self._features(batch, self.actor_encoder, detach_conv=True)
        _, pi, log_pi, log_std = self.actor(features, batch["goal"], batch["velocity"])
        critic_features = self._features(batch, self.encoder, detach_conv=True).detach()
        q1, q2 = self.critic(critic_features, batch["goal"], batch["velocity"], pi)
        loss = actor_loss(self.alpha.detach(), log_pi, q1, q2)
        logged = {}
        if self.technique.actor_regulariser is not None:
            term, logged = self.technique.actor_regulariser(self, batch, features)
            loss = loss + term
        check_finite("actor", loss)
        alpha_loss = temperature_loss(self.log_alpha, log_pi, self.target_entropy)
        check_finite("temperature", alpha_loss)
        self._step("actor", loss)
        self._step("alpha", alpha_loss)
        entropy = -log_pi.mean().item()
        return {"actor": loss.item(), "alpha_loss": alpha_loss.item(), "alpha": self.alpha.item(), "entropy": entropy,
                **logged}

    def update_representation(self, batch: dict) -> dict[str, float]:
        """The RAE term (scratch) or RAE + CRL terms on the paired views (online-crl)."""
        views = batch["depth"][:, None]
        if self.views_needed:
            views = torch.cat([views, batch["variants"]], dim=1)
        objective = self.online_objective if self.mode == "online-crl" else "rae"
        parts = representation_loss(self.encoder, self.decoder, views, objective, self.loss_weights, self.loss_form,
                                    self.loss_config.instance_norm)
        check_finite("representation", parts["loss"])
        self.optimizers["encoder"].zero_grad()
        self.optimizers["decoder"].zero_grad()
        parts["loss"].backward()
        self.optimizers["encoder"].step()
        self.optimizers["decoder"].step()
        return {"representation": parts["loss"].item(),
                **{name: parts[name].item() for name in logged_terms(objective)}}

    def update_targets(self) -> None:
        soft_update(self.critic_target, self.critic, self.cfg.tau_q)
        if self.target_encoder is not None:
            soft_update(self.target_encoder, self.encoder, self.cfg.tau_encoder)

    def update(self, batch: dict, step: int) -> dict[str, float]:
        """One SAC+AE update; ``step`` counts updates from 0 and sets the actor and target cadence."""
        if self.technique.prepare_batch is not None:
            batch = self.technique.prepare_batch(self, batch)
        losses = self.update_critic(batch)
        if step % self.cfg.actor_update_every == 0:
            losses.update(self.update_actor_and_alpha(batch))
        if step % self.cfg.critic_target_update_every == 0:
            self.update_targets()
        if self.decoder is not None:
            losses.update(self.update_representation(batch))
        return losses

    def _step(self, name: str, loss: torch.Tensor) -> None:
        optimizer = self.optimizers[name]
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    # ---------------------------------------------------------------- state
    def training_state(self) -> dict:
        state = {"networks": self.state_dict(),
                 "optimizers": {name: opt.state_dict() for name, opt in self.optimizers.items()}}
        if self.augmentation is not None:
            state["augment_rng"] = self.augment_generator.get_state()
        return state

    def load_training_state(self, state: dict) -> None:
        self.load_state_dict(state["networks"])
        for name, optimizer in self.optimizers.items():
            optimizer.load_state_dict(state["optimizers"][name])
        if self.augmentation is not None:
            self.augment_generator.set_state(state["augment_rng"])
