"""``crl pretrain``: the CRL encoder (or an ablation) trained offline on paired depth views.

``losses`` holds the pure loss functions (no Lightning import); ``pretrain`` and ``probe`` are
the stage functions.
"""

from __future__ import annotations

from typing import Any

__all__ = ["pretrain", "probe", "PretrainResult", "ProbeResult"]


def __getattr__(name: str) -> Any:
    # Lazy: importing crl.pretrain.losses (finetune's online CRL) should not import Lightning.
    if name in ("pretrain", "PretrainResult"):
        from crl.pretrain import train

        return getattr(train, name)
    if name in ("probe", "ProbeResult"):
        from crl.pretrain import probes

        return getattr(probes, name)
    raise AttributeError(f"module 'crl.pretrain' has no attribute {name!r}")
