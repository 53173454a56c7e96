"""The multi-UAV PyBullet world: shapes, dynamics, depth camera, weather, reward, envs.

Importing it registers the Gymnasium ids ``crl/SingleUAV-v0`` and ``crl/MultiUAV-v0``.
"""

from crl.sim.env import MultiUAVEnv, check_sim
from crl.sim.registration import MULTI_UAV_ID, SINGLE_UAV_ID, register

__all__ = ["MULTI_UAV_ID", "SINGLE_UAV_ID", "MultiUAVEnv", "check_sim", "gymnasium_env", "parallel_env"]

register()


def gymnasium_env(**options):
    """A gymnasium.Env flying UAV 0; the others fly the scripted policy (``gymnasium.make(SINGLE_UAV_ID)``
    adds the registry's spec and time limit)."""
    from crl.sim.adapters import SingleUAVGymEnv

    return SingleUAVGymEnv(**options)


def parallel_env(**options):
    """A PettingZoo ParallelEnv over all UAVs (``black_death=True`` keeps finished UAVs present)."""
    from crl.sim.adapters import MultiUAVParallelEnv

    return MultiUAVParallelEnv(**options)
