"""Typed configs, presets and YAML round-trip: the one source of defaults.

A config is built as defaults < preset < YAML file < command-line flags. A preset is a small
dict of overrides per section; the ``sim`` section applies to every config that holds a
``SimConfig``, so artifacts made at one preset fit each other (image size, stack, variants).
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import yaml

from crl.errors import UserError, check_choice

SEEN_SHAPES = ("cube", "sphere")
UNSEEN_SHAPES = ("triangle", "cylinder", "pentahedron", "cuboid")
SHAPES = SEEN_SHAPES + UNSEEN_SHAPES
SCENE_SHAPES = SHAPES + ("mixed",)  # what a scene may be built with
VARIANT_SHAPES = SCENE_SHAPES + ("none",)  # what an intervention may render
WEATHERS = ("clear", "rain", "snow", "dust", "fog")
SEEN_WEATHERS = ("clear", "rain")


@dataclass
class SimConfig:
    """The multi-UAV world. Defaults follow the paper (tables 2-3) and the authors' code."""

    section: ClassVar[str] = "sim"

    num_uavs: int = 8
    num_obstacles: int = 4
    shape: str = "cube"
    """Obstacle shape the UAVs fly with (``mixed`` draws an unseen shape per obstacle)."""
    obstacle_size: float = 1.0
    """Side (cube), diameter (sphere) or comparable extent in metres; the paper's 0.1 m is 2 px at 2 m."""
    arena: tuple[float, float, float] = (16.0, 16.0, 4.0)
    """Starts, goals and obstacles are drawn inside this x, y, z box (metres, centred at x=y=0, z from 0)."""
    volume_margin: float = 2.0
    """Leaving the arena by more than this (or above its ceiling) is a crash."""
    max_start_goal_distance: float = 12.0
    min_separation: float = 2.0
    """Minimum distance between any two starts, goals and obstacle centres (authors' code)."""
    min_altitude: float = 1.0
    """Lowest start, goal and obstacle-centre height."""
    obstacles_on_paths: bool = True
    """Place obstacles near the start-goal lines so that they are in the way (else uniform)."""
    dynamics: str = "quadrotor"
    """``quadrotor`` (rigid body, rotor thrusts, cascaded PID at 240 Hz) or ``kinematic`` (tests)."""
    physics_hz: int = 240
    control_period: float = 0.2
    max_forward_speed: float = 2.0
    max_vertical_speed: float = 0.5
    max_yaw_rate: float = 0.5
    velocity_kp: float = 0.2
    """Table 2: outer velocity loop gains (acceleration command per m/s of error)."""
    velocity_ki: float = 2.0
    velocity_kd: float = 0.0
    angular_kp: float = 0.25
    mass: float = 0.8
    body_size: tuple[float, float, float] = (0.2413, 0.1143, 0.0762)
    max_angular_velocity: float = 2.5
    collision_radius: float = 0.15
    """Sphere around the UAV used for crash checks against obstacles, UAVs and the floor."""
    image_size: int = 84
    stack: int = 4
    fov_deg: float = 90.0
    depth_min: float = 0.2
    depth_max: float = 20.0
    depth_mode: str = "perspective"
    """``perspective``: distance along each pixel's ray (AirSim DepthPerspective); ``planar``: along the axis."""
    renderer: str = "tiny"
    """``tiny`` (CPU TinyRenderer) or ``egl`` (hardware OpenGL where available, else an error)."""
    weather: str = "clear"
    weather_intensity: float = 0.5
    sensor_noise: float = 0.0
    """Std of multiplicative Gaussian depth noise; 0 means none."""
    max_steps: int = 150
    arrival_radius: float = 0.5
    arrival_reward: float = 50.0
    goal_weight: float = 3.0
    collision_penalty: float = -10.0
    avoid_weight: float = 0.05
    safe_distance: float = 5.0
    seed: int = 0

    def validate(self) -> None:
        check_choice("shape", self.shape, SCENE_SHAPES)
        check_choice("weather", self.weather, WEATHERS)
        check_choice("dynamics", self.dynamics, ("quadrotor", "kinematic"))
        check_choice("depth mode", self.depth_mode, ("perspective", "planar"))
        check_choice("renderer", self.renderer, ("tiny", "egl"))
        _positive("num_uavs", self.num_uavs, "at least 1 UAV")
        _at_least("num_obstacles", self.num_obstacles, 0)
        _positive("obstacle_size", self.obstacle_size, "a size in metres > 0")
        _positive("stack", self.stack, "a frame count >= 1")
        _positive("max_steps", self.max_steps, "a step count >= 1")
        _positive("physics_hz", self.physics_hz, "a rate in Hz > 0")
        _positive("control_period", self.control_period, "seconds > 0")
        if not 16 <= self.image_size <= 512:
            raise UserError(
                f"image size {self.image_size} can't be made by the camera and encoder; "
                "choose 16..512 pixels (84 is the paper's)"
            )
        if not 0.0 <= self.weather_intensity <= 1.0:
            raise UserError(f"weather intensity {self.weather_intensity} is outside [0, 1]")
        if not 0 < self.depth_min < self.depth_max:
            raise UserError(f"depth range [{self.depth_min}, {self.depth_max}] must satisfy 0 < min < max")
        if not 1.0 <= self.fov_deg <= 170.0:
            raise UserError(f"field of view {self.fov_deg} deg must be within 1..170")
        if self.sensor_noise < 0:
            raise UserError(f"sensor noise {self.sensor_noise} must be >= 0")
        if any(a <= 0 for a in self.arena):
            raise UserError(f"arena {self.arena} must be positive in x, y and z")


@dataclass
class CollectConfig:
    """``crl collect``: roll out a behaviour policy and record paired depth views."""

    section: ClassVar[str] = "collect"

    sim: SimConfig = field(default_factory=SimConfig)
    out: str = "data/paired"
    episodes: int = 20
    episodes_per_shard: int = 10
    workers: int = 1
    variants: list[str] = field(default_factory=lambda: ["cube", "sphere"])
    """Obstacle variants rendered at every instant; the first is the one the UAVs fly with."""
    policy: str = "scripted"
    """``scripted``, ``random`` or a policy checkpoint from ``crl finetune``."""
    backend: str = "process"
    ray_address: str | None = None
    compression: str = "gzip"
    seed: int = 0
    overwrite: bool = False


@dataclass
class PretrainConfig:
    """``crl pretrain``: the CRL encoder (or an ablation) trained offline on a paired dataset."""

    section: ClassVar[str] = "pretrain"

    data: str = "data/paired"
    out: str = "runs/pretrain"
    objective: str = "crl"
    """``crl`` (rec + inv + decor), ``rae`` (rec only), ``inv`` or ``decor`` (table 8 ablations)."""
    variants: list[str] | None = None
    stack: int = 4
    feature_dim: int = 50
    max_epochs: int = 20
    max_steps: int = -1
    batch_size: int = 128
    lr: float = 1e-3
    rec_weight: float = 1.0
    latent_weight: float = 1e-6
    beta: float = 0.1
    """Weight of the CRL term: beta * (inv + decor_lambda * decor) (authors' code)."""
    inv_weight: float = 1.0
    decor_lambda: float = 1e-3
    decoder_weight_decay: float = 1e-7
    instance_norm: bool = False
    """The paper's per-instance normalisation (eq. 9) instead of per-dimension batch standardising."""
    val_fraction: float = 0.1
    num_workers: int = 2
    accelerator: str = "auto"
    devices: str = "auto"
    num_nodes: int = 1
    strategy: str = "auto"
    precision: str = "32-true"
    resume: str | None = None
    seed: int = 0


@dataclass
class FinetuneConfig:
    """``crl finetune``: online SAC for every UAV on top of a (pretrained) encoder. Table 4 defaults."""

    section: ClassVar[str] = "finetune"

    sim: SimConfig = field(default_factory=SimConfig)
    out: str = "runs/finetune"
    encoder: str | None = None
    encoder_mode: str = "frozen"
    method: str = "crl"
    episodes: int = 150
    updates_per_episode: int = 400
    batch_size: int = 128
    replay_capacity: int = 20_000
    warmup_episodes: int = 5
    gamma: float = 0.99
    lr: float = 1e-3
    encoder_lr: float = 1e-4
    alpha_lr: float = 1e-4
    init_temperature: float = 0.1
    tau_q: float = 0.01
    tau_encoder: float = 0.05
    critic_target_update_every: int = 2
    actor_update_every: int = 2
    hidden_dim: int = 1024
    intervention_variants: list[str] = field(default_factory=lambda: ["cube", "sphere"])
    checkpoint_every: int = 10
    save_replay: bool = False
    device: str = "cpu"
    resume: bool = False
    seed: int = 0


# Presets: the same scale for every command. ``paper`` is the defaults.
PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "smoke": {
        "sim": {"num_uavs": 2, "num_obstacles": 2, "image_size": 32, "max_steps": 12},
        "collect": {"episodes": 2, "episodes_per_shard": 1},
        "pretrain": {"max_epochs": 1, "max_steps": 4, "batch_size": 8, "num_workers": 0},
        "finetune": {"episodes": 2, "updates_per_episode": 2, "batch_size": 8, "warmup_episodes": 1,
                     "hidden_dim": 32, "checkpoint_every": 1, "replay_capacity": 1000},
    },
    "cpu": {
        "sim": {"image_size": 84},
        "collect": {"episodes": 60, "episodes_per_shard": 10},
        "pretrain": {"max_epochs": 8, "batch_size": 128},
        "finetune": {"episodes": 150},
    },
    "paper": {},
}


def _positive(name: str, value, accepted: str) -> None:
    if value is None or value <= 0:
        raise UserError(f"{name} {value} is not valid; need {accepted}")


def _at_least(name: str, value, minimum) -> None:
    if value is None or value < minimum:
        raise UserError(f"{name} {value} is not valid; need >= {minimum}")


def _coerce(value: Any, annotation: Any, where: str) -> Any:
    """Turn YAML/CLI values into the field's declared type (tuples from lists, nested configs)."""
    if isinstance(annotation, str):
        annotation = eval(annotation, globals())  # postponed annotations of this module
    origin = typing.get_origin(annotation)
    if dataclasses.is_dataclass(annotation):
        if not isinstance(value, dict):
            raise UserError(f"{where} must be a mapping of settings, got {value!r}")
        return merge(annotation(), value, where)
    if origin in (typing.Union, types.UnionType):
        if value is None:
            return None
        options = [a for a in typing.get_args(annotation) if a is not type(None)]
        return _coerce(value, options[0], where)
    if origin is tuple:
        return tuple(float(v) for v in value)
    if origin is list:
        if isinstance(value, str):
            value = [v.strip() for v in value.split(",") if v.strip()]
        return list(value)
    if annotation is bool and isinstance(value, str):
        return value.lower() in ("1", "true", "yes", "on")
    if annotation in (int, float) and not isinstance(value, bool):
        try:
            return annotation(value)
        except (TypeError, ValueError):
            raise UserError(f"{where} must be a number, got {value!r}") from None
    return value


def merge(config, overrides: dict[str, Any], where: str = ""):
    """Return a copy of ``config`` with ``overrides`` (nested dicts for nested configs) applied."""
    if not overrides:
        return config
    hints = typing.get_type_hints(type(config))
    names = {f.name for f in dataclasses.fields(config)}
    changes = {}
    for key, value in overrides.items():
        key = key.replace("-", "_")
        path = f"{where}.{key}" if where else key
        if key not in names:
            raise UserError(f"unknown setting {path!r}; known: {', '.join(sorted(names))}")
        current = getattr(config, key)
        if dataclasses.is_dataclass(current) and isinstance(value, dict):
            changes[key] = merge(current, value, path)
        else:
            changes[key] = _coerce(value, hints[key], path)
    return dataclasses.replace(config, **changes)


def preset_overrides(cls, preset: str) -> dict[str, Any]:
    """The preset's overrides for ``cls``, with the ``sim`` section routed into its SimConfig."""
    check_choice("preset", preset, PRESETS)
    sections = PRESETS[preset]
    overrides = dict(sections.get(cls.section, {}))
    if "sim" in {f.name for f in dataclasses.fields(cls)} and "sim" in sections:
        overrides["sim"] = {**sections["sim"], **overrides.get("sim", {})}
    return overrides


def load_yaml(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise UserError(f"config file {str(path)!r} does not exist")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as error:
        raise UserError(f"config file {str(path)!r} is not valid YAML: {error}".splitlines()[0]) from None
    if not isinstance(data, dict):
        raise UserError(f"config file {str(path)!r} must hold a mapping of settings")
    return data


def build(cls, preset: str = "paper", config_file: str | Path | None = None, **flags):
    """defaults < preset < YAML file < flags (flags given as None are left out)."""
    config = merge(cls(), preset_overrides(cls, preset))
    if config_file is not None:
        config = merge(config, load_yaml(config_file))
    config = merge(config, _nest({k: v for k, v in flags.items() if v is not None}))
    validate(config)
    return config


def _nest(flat: dict[str, Any]) -> dict[str, Any]:
    """``{"sim.num_uavs": 4}`` -> ``{"sim": {"num_uavs": 4}}``."""
    nested: dict[str, Any] = {}
    for key, value in flat.items():
        *parents, leaf = key.split(".")
        target = nested
        for parent in parents:
            target = target.setdefault(parent, {})
        target[leaf] = value
    return nested


def validate(config) -> None:
    """Run ``validate()`` on the config and every nested config that has one."""
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            validate(value)
    if hasattr(config, "validate"):
        config.validate()


def to_dict(config) -> dict[str, Any]:
    """Plain data (lists, not tuples) for YAML and JSON artifacts."""

    def plain(value):
        if isinstance(value, tuple):
            return [plain(v) for v in value]
        if isinstance(value, list):
            return [plain(v) for v in value]
        if isinstance(value, dict):
            return {k: plain(v) for k, v in value.items()}
        return value

    return plain(dataclasses.asdict(config))


def from_dict(cls, data: dict[str, Any]):
    """Rebuild a config stored in an artifact."""
    return merge(cls(), data)


def dump_yaml(config, path: str | Path) -> None:
    Path(path).write_text(yaml.safe_dump(to_dict(config), sort_keys=False))
