"""Gymnasium ids of the crl envs, added to Gymnasium's registry on ``import crl.sim``.

``gymnasium.make("crl/SingleUAV-v0", render_mode="rgb_array")`` after ``import crl.sim`` (or
``gymnasium.make("crl.sim:crl/SingleUAV-v0")``, which imports it); all UAVs as one vector env:
``gymnasium.make_vec("crl/MultiUAV-v0")``. Keyword arguments are ``SimConfig`` fields plus the
adapter options in ``crl.sim.adapters``. ``max_episode_steps`` is ``SimConfig.max_steps``'s
default; the env truncates at its own ``max_steps``, so pass both when changing the limit. A shorter
``max_episode_steps`` alone still ends episodes as ``outcome: timeout`` (``adapters.TimeLimitOutcome``,
added outside ``TimeLimit``).
"""

from __future__ import annotations

import gymnasium
from gymnasium.envs.registration import WrapperSpec

from crl.config import SimConfig

SINGLE_UAV_ID = "crl/SingleUAV-v0"
MULTI_UAV_ID = "crl/MultiUAV-v0"
MAX_EPISODE_STEPS = SimConfig().max_steps
TIMEOUT_OUTCOME = WrapperSpec("TimeLimitOutcome", "crl.sim.adapters:TimeLimitOutcome", {})


def register() -> None:
    """Idempotent: importing crl.sim again, or in a spawned worker, changes nothing."""
    if SINGLE_UAV_ID not in gymnasium.registry:
        gymnasium.register(SINGLE_UAV_ID, entry_point="crl.sim.adapters:SingleUAVGymEnv",
                           max_episode_steps=MAX_EPISODE_STEPS, additional_wrappers=(TIMEOUT_OUTCOME,))
    if MULTI_UAV_ID not in gymnasium.registry:
        gymnasium.register(MULTI_UAV_ID, vector_entry_point="crl.sim.adapters:MultiUAVVectorEnv",
                           max_episode_steps=MAX_EPISODE_STEPS)
