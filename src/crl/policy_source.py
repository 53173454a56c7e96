"""A policy by name, as ``crl evaluate --policy`` and ``crl collect --policy`` take it.

``scripted`` or ``random`` (``crl.sim.builtin_policies``, fresh and seeded), ``sb3:PATH`` (a
Stable-Baselines3 model, ``crl.integrations.sb3``) or the path of a ``policy.pt`` from ``crl
finetune`` (``crl.finetune.policy_file``). It sits above the simulator and the trainer, so that
neither depends on the other; torch and SB3 are imported only when such a policy flies.
"""

from __future__ import annotations

from crl.config import SimConfig
from crl.integrations import sb3_source
from crl.sim.builtin_policies import BUILT_IN_POLICIES, builtin_policy

BUILT_IN = tuple(BUILT_IN_POLICIES)


def is_file_source(name: str) -> bool:
    """Whether ``name`` names a file (a crl policy file or an SB3 model), not a built-in policy."""
    return name not in BUILT_IN_POLICIES


def source_path(name: str) -> str:
    """The file behind a policy source (``sb3:PATH`` or ``sb3-trusted:PATH`` -> ``PATH``)."""
    sb3 = sb3_source(name)
    return name if sb3 is None else str(sb3[0])


def make_policy(name: str, config: SimConfig, seed: int = 0):
    """The policy ``name`` for observations of ``config``; built-in ones are seeded with ``seed``."""
    if name in BUILT_IN_POLICIES:
        return builtin_policy(name, config, seed)
    if sb3_source(name):
        from crl.integrations.sb3 import load_sb3_policy  # the optional crl[rl] extra

        return load_sb3_policy(name, config)
    from crl.finetune.policy_file import load_policy  # torch only where a trained policy flies

    return load_policy(name, config)
