"""Stable-Baselines3 with crl: a features extractor that loads ``encoder.pt``, and SB3 policies flown
by ``crl evaluate --policy sb3:PATH`` (and ``crl collect --policy sb3:PATH``).

    from stable_baselines3 import SAC
    model = SAC("MultiInputPolicy", gymnasium.make("crl/SingleUAV-v0"),
                policy_kwargs={"features_extractor_class": EncoderFeaturesExtractor,
                               "features_extractor_kwargs": {"encoder_path": "runs/crl/encoder.pt"}})

Needs ``pip install 'crl[rl]'``.
"""

from __future__ import annotations

import contextlib
import zipfile
from pathlib import Path

import numpy as np
import torch
from gymnasium import spaces

from crl.errors import UserError
from crl.integrations import SB3_PREFIX, sb3_source
from crl.nets import Encoder, EncoderSpec, load_encoder, policy_input, torch_threads

try:
    import supersuit
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
    from stable_baselines3.common.vec_env import VecMonitor
    from supersuit.vector.sb3_vector_wrapper import SB3VecEnvWrapper
except ImportError:  # pragma: no cover - the message names the extra
    raise UserError("crl.integrations.sb3 needs Stable-Baselines3 and SuperSuit: pip install 'crl[rl]'") from None

OBSERVATION_KEYS = ("depth", "goal", "velocity")


def observation_spec(observation_space: spaces.Dict, **architecture) -> EncoderSpec:
    """The encoder input the env gives: stack and image size from the depth shape, range from its bounds."""
    if not isinstance(observation_space, spaces.Dict) or set(observation_space.spaces) != set(OBSERVATION_KEYS):
        raise UserError(f"the encoder extractor takes crl's Dict observation {OBSERVATION_KEYS}, "
                        f"not {observation_space}; make the env with observation='dict'")
    depth = observation_space["depth"]
    stack, height, width = depth.shape
    if height != width:
        raise UserError(f"depth images must be square, got {height} x {width}")
    low = float(depth.low.min())  # crl's envs say 0 (black death's empty observation): keep the default range then
    return EncoderSpec(image_size=int(height), stack=int(stack), depth_min=low if low > 0 else EncoderSpec.depth_min,
                       depth_max=float(depth.high.max()), **architecture)


class EncoderFeaturesExtractor(BaseFeaturesExtractor):
    """[encoder(depth), goal, velocity], the input crl's own SAC heads get (``crl.nets.policy_input``).

    ``encoder_path``: an ``encoder.pt`` from ``crl pretrain`` (its image size and stack must match
    the env's); None starts from a fresh encoder. ``frozen``: the encoder's weights take no
    gradient (the paper's frozen-CRL arm); otherwise they train with the SB3 policy.
    """

    def __init__(self, observation_space: spaces.Dict, encoder_path: str | None = None, frozen: bool = True):
        spec = observation_spec(observation_space)
        if encoder_path is None:
            encoder = Encoder(spec)
        else:
            encoder = load_encoder(encoder_path)
            mismatched = [name for name in ("image_size", "stack")
                          if getattr(encoder.spec, name) != getattr(spec, name)]
            if mismatched:
                raise UserError(f"encoder {str(encoder_path)!r} expects {encoder.spec.describe()} but the env gives "
                                f"{spec.stack} x {spec.image_size} px depth (differs in {', '.join(mismatched)})")
        super().__init__(observation_space, features_dim=encoder.feature_dim + 6)
        self.encoder, self.frozen = encoder, bool(frozen)
        if self.frozen:
            self.encoder.requires_grad_(False)

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        with torch.no_grad() if self.frozen else contextlib.nullcontext():
            features = self.encoder(observations["depth"])
        return policy_input(features, observations["goal"], observations["velocity"])


class SeedableSuperSuitVecEnv(SB3VecEnvWrapper):
    """SuperSuit's SB3 wrapper with the ``seed()`` SB3 calls for ``PPO(..., seed=...)`` (the seed goes to
    the next reset; world copy ``i`` gets ``seed + i``, SuperSuit's rule) and a ``get_attr`` read from
    each world's env (SB3 asks for ``render_mode``): SuperSuit's ``ConcatVecEnv`` has neither."""

    _next_seed = None

    def seed(self, seed: int | None = None):
        self._next_seed = seed
        return [seed] * self.num_envs

    def reset(self, seed: int | None = None, options: dict | None = None):
        seed, self._next_seed = (self._next_seed if seed is None else seed), None
        observations, self.reset_infos = self.venv.reset(seed=seed, options=options)
        return observations

    def get_attr(self, attr_name: str, indices=None) -> list:
        worlds = [vector.par_env for vector in self.venv.vec_envs for _ in range(vector.num_envs)]
        return [getattr(worlds[i], attr_name) for i in self._get_indices(indices)]


class UAVEpisodeMonitor(VecMonitor):
    """SB3's ``VecMonitor`` for black death: entry ``i``'s episode is UAV ``i``'s own flight.

    Under black death every UAV is done when the world's episode ends, so a plain ``VecMonitor``
    reports the world's length for a UAV that crashed on its first step. Here a UAV's length counts
    the steps until its ``info["outcome"]`` leaves ``"flying"`` (the step it arrived, crashed or
    timed out included); its return needs no care, black death's later rewards are zero. The
    ``episode`` info still comes on the world's last step, where SB3 (and ``evaluate_policy``)
    look for it, with ``t`` the time it is written.
    """

    def __init__(self, venv, filename: str | None = None, info_keywords: tuple[str, ...] = ()):
        super().__init__(venv, filename, info_keywords)
        self._flying = np.ones(self.num_envs, bool)

    def reset(self):
        self._flying[:] = True
        return super().reset()

    def step_wait(self):
        self.episode_lengths -= ~self._flying  # VecMonitor adds every world step; a finished UAV's cancel
        obs, rewards, dones, infos = super().step_wait()
        self._flying &= np.array([info.get("outcome") == "flying" for info in infos])
        self._flying |= dones.astype(bool)  # the world started again (SuperSuit gives uint8)
        return obs, rewards, dones, infos


def supersuit_vec_env(copies: int = 1, **options) -> UAVEpisodeMonitor:
    """Every UAV of ``copies`` worlds as one SB3 VecEnv by SuperSuit's standard route (black death),
    monitored per UAV (``UAVEpisodeMonitor``; wrapping it in another ``VecMonitor`` would report the
    world's lengths again). ``options`` go to ``crl.sim.parallel_env`` (``observation="box"`` or
    ``"dict"``, ``SimConfig`` fields)."""
    from crl.sim import parallel_env

    vector = supersuit.pettingzoo_env_to_vec_env_v1(parallel_env(black_death=True, **options))
    return UAVEpisodeMonitor(SeedableSuperSuitVecEnv(
        supersuit.concat_vec_envs_v1(vector, copies, num_cpus=0, base_class="gymnasium")))


ON_POLICY_SIGNATURES = (("clip_range", "PPO"), ("gae_lambda", "A2C"))
"""Saved settings only each on-policy algorithm has: their policies live in ``stable_baselines3.common``."""


def sb3_algorithm(data: dict) -> str:
    """The SB3 algorithm class name of a model's saved data; "" when it cannot be told."""
    module = getattr(data.get("policy_class"), "__module__", "")  # stable_baselines3.sac.policies
    if module.startswith("stable_baselines3.") and not module.startswith("stable_baselines3.common."):
        name = module.split(".")[1].upper()
        if name == "TD3" and data.get("policy_delay") == 1 and data.get("target_noise_clip") == 0.0:
            return "DDPG"  # TD3's policy class with DDPG's settings: SB3's DDPG is that TD3
        return name
    return next((name for key, name in ON_POLICY_SIGNATURES if key in data), "")


def load_model(path: str | Path, trusted: bool = False):
    """An SB3 model zip, its algorithm read from the saved policy class or settings (SAC, TD3, PPO, A2C, ...).
    Its pickled entries are built without running code (``crl.integrations.sb3_files``) unless ``trusted``."""
    import stable_baselines3

    from crl.integrations.sb3_files import model_data, safe_objects

    path = Path(path)
    hint = "pass sb3:PATH of a model saved with model.save(PATH)"
    if not path.is_file():
        raise UserError(f"SB3 model {str(path)!r} does not exist; {hint}")
    try:
        data = model_data(path)
    except (zipfile.BadZipFile, KeyError, ValueError, OSError) as error:  # not a zip, no data entry, not JSON
        raise UserError(f"{str(path)!r} is not an SB3 model ({type(error).__name__}); {hint}") from None
    if not isinstance(data, dict):
        raise UserError(f"{str(path)!r} is not an SB3 model (its data is not a mapping); {hint}")
    custom = {}
    if trusted:
        try:
            from stable_baselines3.common.save_util import load_from_zip_file

            data, _, _ = load_from_zip_file(path, device="cpu", load_data=True)
        except ModuleNotFoundError as error:  # a custom policy or features extractor defined in the user's code
            raise UserError(f"SB3 model {str(path)!r} needs the module {error.name!r}, which is not importable "
                            "here; install it or put its folder on PYTHONPATH") from None
        except Exception as error:  # zip, JSON or pickle errors all mean "not an SB3 model"
            raise UserError(f"{str(path)!r} is not an SB3 model ({type(error).__name__}); {hint}") from None
    else:
        custom = safe_objects(data, path)
        data = {**data, **custom}
    name = sb3_algorithm(data)
    algorithm = getattr(stable_baselines3, name, None) if name else None
    if algorithm is None:
        module = getattr(data.get("policy_class"), "__module__", "")
        raise UserError(f"can't tell the SB3 algorithm of {str(path)!r} (policy from {module or 'unknown'}); {hint}")
    return algorithm.load(path, device="cpu", custom_objects=custom or None)


class SB3Policy:
    """An SB3 model flying every UAV on its own observation, deterministically (crl's ``act`` protocol)."""

    def __init__(self, model, path: Path):
        self.model, self.path, self.name = model, path, f"{SB3_PREFIX}{path}"
        self.boxed = isinstance(model.observation_space, spaces.Box)

    def check_observations(self, observation_space: spaces.Dict) -> None:
        """Refuse before flying if the model was trained on other observations than the sim gives."""
        expected = spaces.flatten_space(observation_space) if self.boxed else observation_space
        if self.boxed:
            same = expected.shape == self.model.observation_space.shape
        else:
            same = all(expected[key].shape == self.model.observation_space[key].shape for key in OBSERVATION_KEYS)
        if not same:
            raise UserError(f"SB3 model {str(self.path)!r} was trained on observations {self.model.observation_space}, "
                            f"this evaluation gives {expected}; evaluate at the settings it was trained with")

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        batch = {key: np.asarray(obs[key], np.float32) for key in OBSERVATION_KEYS}
        if self.boxed:  # gymnasium.spaces.flatten's order: depth, goal, velocity
            batch = np.concatenate([batch[key].reshape(len(batch["goal"]), -1) for key in OBSERVATION_KEYS], axis=1)
        with torch_threads(1):
            actions, _ = self.model.predict(batch, deterministic=True)
        return np.asarray(actions, np.float32).reshape(-1, 3)


def load_sb3_policy(source: str, sim_config) -> SB3Policy:
    """``sb3:PATH`` (or ``sb3-trusted:PATH``) -> a policy for ``MultiUAVEnv`` observations at ``sim_config``."""
    from crl.sim.adapters import observation_space

    path, trusted = sb3_source(source)
    policy = SB3Policy(load_model(path, trusted), path)
    policy.check_observations(observation_space(sim_config))
    return policy
