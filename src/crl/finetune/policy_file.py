"""Policy files (``policy.pt``): what ``crl evaluate`` and ``crl collect --policy`` fly.

A policy file holds the actor and the actor's encoder (weights only), the encoder spec, the
simulator config it was trained in and the finetune settings that made it. ``load_policy``
checks the spec against the observations it will get and returns an object whose ``act``
maps a ``MultiUAVEnv`` observation to deterministic actions [N, 3] in [-1, 1]
(``crl.policy_source.make_policy`` resolves any policy by name).
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

import numpy as np
import torch

from crl.artifacts import ArtifactFormat, holding, read_artifact, write_artifact
from crl.config import FinetuneConfig, SimConfig, from_dict, to_dict
from crl.config.worlds import world_record
from crl.errors import UserError
from crl.finetune.methods import get_method, stored_finetune_config
from crl.nets import (
    Actor,
    Encoder,
    EncoderSpec,
    built_with,
    check_spec,
    cpu_state_dict,
    own_module,
    torch_threads,
)

POLICY_FILE = ArtifactFormat("crl-policy", 1, "policy file", "pass the policy.pt that `crl finetune` wrote")


def save_policy(path: str | Path, agent, cfg: FinetuneConfig, metadata: dict[str, Any] | None = None,
                encoder_factory: str | None = None) -> Path:
    """Write the agent's actor and actor encoder with the spec and configs (``crl.artifacts``); ``encoder_factory``
    where the encoder is a researcher's own module (``EncoderMetadata.factory``), which rebuilds it."""
    return write_artifact(path, POLICY_FILE, {
        "spec": agent.spec.to_dict(),
        "sim": to_dict(cfg.sim),
        **world_record(cfg.sim),
        "finetune": to_dict(cfg),
        "method": cfg.method_name,
        "encoder_mode": cfg.mode_name,
        "algorithm": cfg.algorithm,
        "hidden_dim": cfg.hidden_dim,
        "log_std_bounds": [cfg.log_std_min, cfg.log_std_max],
        "encoder": cpu_state_dict(agent.actor_encoder),
        "encoder_factory": encoder_factory,
        "actor": cpu_state_dict(agent.actor),
        "metadata": metadata or {},
    })


class TrainedPolicy:
    """The shared policy every UAV flies on its own observation (decentralised execution)."""

    def __init__(self, encoder: Encoder, actor: Actor, spec: EncoderSpec, sim_config: SimConfig,
                 finetune_config: dict[str, Any], method: str, encoder_mode: str, metadata: dict[str, Any],
                 path: Path | None = None, device: str | torch.device = "cpu"):
        self.encoder, self.actor = encoder.eval(), actor.eval()
        self.spec, self.sim_config = spec, sim_config
        self.finetune_config, self.method, self.encoder_mode = finetune_config, method, encoder_mode
        self.metadata, self.path = metadata, path
        self.device = torch.device(device)
        self.name = str(path) if path is not None else f"{method}/{encoder_mode}"
        self.algorithm = str(finetune_config.get("algorithm", "sac"))
        """The protocol that trained it (a policy file from before algorithms were trained by SAC)."""

    acts_on_flying = True
    """``act`` takes ``flying``: the evaluation's loop hands it the UAVs still in the air."""

    @torch.no_grad()
    def act(self, obs: dict[str, np.ndarray], flying: np.ndarray | None = None) -> np.ndarray:
        """Deterministic (mean) actions [N, 3] in [-1, 1] for a batched observation. With ``flying`` (a boolean
        mask), the encoder's convolutions see only those UAVs' views, each of their actions bit-identical to a
        pass over all; the others' actions are zero (the simulator ignores them)."""
        depth = torch.as_tensor(np.asarray(obs["depth"]), dtype=torch.float32, device=self.device)
        if depth.shape[1:] != (self.spec.stack, self.spec.image_size, self.spec.image_size):
            raise UserError(
                f"policy {self.name} expects depth stacks of {self.spec.stack} x {self.spec.image_size} x "
                f"{self.spec.image_size}, got {tuple(depth.shape[1:])}")
        goal = torch.as_tensor(np.asarray(obs["goal"]), dtype=torch.float32, device=self.device)
        velocity = torch.as_tensor(np.asarray(obs["velocity"]), dtype=torch.float32, device=self.device)
        flying = None if flying is None else np.asarray(flying, dtype=bool)
        with torch_threads(1) if self.device.type == "cpu" else contextlib.nullcontext():
            rows = None if flying is None else torch.as_tensor(flying, device=self.device)
            features = self.encoder(depth, rows=rows) if isinstance(self.encoder, Encoder) else self.encoder(depth)
            mu, _, _, _ = self.actor(features, goal, velocity, compute_pi=False, compute_log_pi=False)
        actions = mu.cpu().numpy().astype(np.float32)
        if flying is not None:
            actions[~flying] = 0.0
        return actions


def read_policy_file(path: str | Path) -> dict[str, Any]:
    return read_artifact(path, POLICY_FILE)


def load_policy(path: str | Path, sim_config: SimConfig | None = None,
                device: str | torch.device = "cpu") -> TrainedPolicy:
    """The policy in ``path``; with ``sim_config``, its observations must match the policy's encoder spec."""
    payload = read_policy_file(path)
    with holding(path, POLICY_FILE):  # what a checksummed file can still get wrong: one line
        spec = EncoderSpec.from_dict(payload["spec"])
        if sim_config is not None:
            check_spec(spec, EncoderSpec.from_sim(sim_config), where=f"policy {str(path)!r}")
        method = get_method(payload["method"])
        if payload.get("encoder_factory"):
            encoder = own_module(payload["encoder_factory"], spec, payload["encoder"])
        elif method.build_encoder is None:
            encoder = built_with(payload["encoder"], lambda: Encoder(spec))
        else:
            settings = method.settings_of(from_dict(FinetuneConfig, stored_finetune_config(payload["finetune"])))
            encoder = built_with(payload["encoder"], lambda: method.build_encoder(spec, settings))
        log_std_min, log_std_max = payload["log_std_bounds"]
        actor = built_with(payload["actor"], lambda: Actor(spec.feature_dim, hidden_dim=int(payload["hidden_dim"]),
                                                           log_std_min=log_std_min, log_std_max=log_std_max))
        return TrainedPolicy(
            encoder.to(device), actor.to(device), spec, from_dict(SimConfig, payload["sim"]), payload["finetune"],
            payload["method"], payload["encoder_mode"], dict(payload.get("metadata") or {}), Path(path), device)

