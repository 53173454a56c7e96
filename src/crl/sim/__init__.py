"""The multi-UAV PyBullet world: shapes, dynamics, depth camera, weather, reward, envs."""

from crl.sim.env import MultiUAVEnv, check_sim

__all__ = ["MultiUAVEnv", "check_sim", "gymnasium_env", "parallel_env"]


def gymnasium_env(**sim_options):
    """A gymnasium.Env flying UAV 0; the others fly the scripted policy."""
    from crl.sim.adapters import SingleUAVGymEnv

    return SingleUAVGymEnv(**sim_options)


def parallel_env(**sim_options):
    """A PettingZoo ParallelEnv over all UAVs."""
    from crl.sim.adapters import MultiUAVParallelEnv

    return MultiUAVParallelEnv(**sim_options)
