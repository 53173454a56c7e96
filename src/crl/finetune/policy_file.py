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

from crl.checksums import verify_checksum
from crl.config import FinetuneConfig, SimConfig, from_dict, to_dict
from crl.config.worlds import world_record
from crl.errors import UserError
from crl.finetune.methods import get_method
from crl.nets import Actor, Encoder, EncoderSpec, atomic_torch_save, check_spec, cpu_state_dict, torch_threads

POLICY_FORMAT = "crl-policy"
POLICY_FORMAT_VERSION = 1


def save_policy(path: str | Path, agent, cfg: FinetuneConfig, metadata: dict[str, Any] | None = None) -> Path:
    """Write the agent's actor and actor encoder with the spec and configs (under a temporary name first)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": POLICY_FORMAT,
        "version": POLICY_FORMAT_VERSION,
        "spec": agent.spec.to_dict(),
        "sim": to_dict(cfg.sim),
        **world_record(cfg.sim),
        "finetune": to_dict(cfg),
        "method": cfg.method_name,
        "encoder_mode": cfg.mode_name,
        "hidden_dim": cfg.hidden_dim,
        "se_reduction": agent.se_reduction,
        "log_std_bounds": [cfg.log_std_min, cfg.log_std_max],
        "encoder": cpu_state_dict(agent.actor_encoder),
        "actor": cpu_state_dict(agent.actor),
        "metadata": metadata or {},
    }
    atomic_torch_save(payload, path)
    return path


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

    @torch.no_grad()
    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Deterministic (mean) actions [N, 3] in [-1, 1] for a batched observation."""
        depth = torch.as_tensor(np.asarray(obs["depth"]), dtype=torch.float32, device=self.device)
        if depth.shape[1:] != (self.spec.stack, self.spec.image_size, self.spec.image_size):
            raise UserError(
                f"policy {self.name} expects depth stacks of {self.spec.stack} x {self.spec.image_size} x "
                f"{self.spec.image_size}, got {tuple(depth.shape[1:])}")
        goal = torch.as_tensor(np.asarray(obs["goal"]), dtype=torch.float32, device=self.device)
        velocity = torch.as_tensor(np.asarray(obs["velocity"]), dtype=torch.float32, device=self.device)
        with torch_threads(1) if self.device.type == "cpu" else contextlib.nullcontext():
            mu, _, _, _ = self.actor(self.encoder(depth), goal, velocity, compute_pi=False, compute_log_pi=False)
        return mu.cpu().numpy().astype(np.float32)


def read_torch_file(path: str | Path, file_format: str, version: int, what: str, hint: str) -> dict[str, Any]:
    """A weights-only torch file of ``file_format`` at ``version``; anything else is a UserError ending in ``hint``."""
    path = Path(path)
    verify_checksum(path, what, hint)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # pickle, zip or weights-only errors all mean "not ours"
        raise UserError(f"{str(path)!r} is not a {what} ({type(error).__name__}); {hint}") from None
    if not isinstance(payload, dict) or payload.get("format") != file_format:
        raise UserError(f"{str(path)!r} is not a {what}; {hint}")
    if payload.get("version") != version:
        raise UserError(f"{what} {str(path)!r} has format version {payload.get('version')}; "
                        f"this crl reads version {version}")
    return payload


def read_policy_file(path: str | Path) -> dict[str, Any]:
    hint = "pass the policy.pt that `crl finetune` wrote"
    if not Path(path).is_file():
        raise UserError(f"policy file {str(path)!r} does not exist; {hint}")
    return read_torch_file(path, POLICY_FORMAT, POLICY_FORMAT_VERSION, "crl policy file", hint)


def load_policy(path: str | Path, sim_config: SimConfig | None = None,
                device: str | torch.device = "cpu") -> TrainedPolicy:
    """The policy in ``path``; with ``sim_config``, its observations must match the policy's encoder spec."""
    payload = read_policy_file(path)
    spec = EncoderSpec.from_dict(payload["spec"])
    if sim_config is not None:
        check_spec(spec, EncoderSpec.from_sim(sim_config), where=f"policy {str(path)!r}")
    build = get_method(payload["method"]).build_encoder
    encoder = Encoder(spec) if build is None else build(spec, from_dict(FinetuneConfig, payload["finetune"]))
    encoder.load_state_dict(payload["encoder"])
    log_std_min, log_std_max = payload["log_std_bounds"]
    actor = Actor(spec.feature_dim, hidden_dim=int(payload["hidden_dim"]), log_std_min=log_std_min,
                  log_std_max=log_std_max)
    actor.load_state_dict(payload["actor"])
    return TrainedPolicy(
        encoder.to(device), actor.to(device), spec, from_dict(SimConfig, payload["sim"]), payload["finetune"],
        payload["method"], payload["encoder_mode"], dict(payload.get("metadata") or {}), Path(path), device)

