"""``crl finetune``: online SAC for all UAVs on one shared policy over a (pretrained) encoder.

``agent`` holds the SAC+AE networks and update rule, ``methods`` the registered finetune
methods, ``replay`` the buffers (latents for a frozen encoder, depth frames otherwise),
``rollout`` the episode loop that fills them, ``run_log`` and ``checkpoints`` the run folder,
``policy_file`` the policy files that evaluation and collection load, and ``train`` the stage
(``finetune``). Submodules are imported on first use, so reading the method registry costs no torch.
"""

from __future__ import annotations

from typing import Any

__all__ = ["finetune", "FinetuneResult", "load_policy", "save_policy", "TrainedPolicy"]


def __getattr__(name: str) -> Any:
    if name in ("finetune", "FinetuneResult"):
        from crl.finetune import train

        return getattr(train, name)
    if name in ("load_policy", "save_policy", "TrainedPolicy"):
        from crl.finetune import policy_file

        return getattr(policy_file, name)
    raise AttributeError(f"module 'crl.finetune' has no attribute {name!r}")
