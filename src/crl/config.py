"""Typed configs, presets and YAML round-trip: the one source of defaults.

A config is built as defaults < preset < YAML file < command-line flags. A preset is a small
dict of overrides per section; the ``sim`` section applies to every config that holds a
``SimConfig``, so artifacts made at one preset fit each other (image size, stack, variants).
"""

from __future__ import annotations

import dataclasses
import math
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
        for name in ("arena", "body_size"):
            if len(getattr(self, name)) != 3:
                raise UserError(f"sim.{name} {list(getattr(self, name))} is not valid; need 3 numbers: x, y and z")
        if any(a <= 0 for a in self.arena):
            raise UserError(f"arena {self.arena} must be positive in x, y and z")
        _within("sim", self, {
            "num_uavs": (1, MAX_UAVS), "num_obstacles": (0, MAX_OBSTACLES), "obstacle_size": (None, 20.0),
            "volume_margin": (0.0, 1000.0), "max_start_goal_distance": (1e-3, 10_000.0), "min_separation": (0.0, 100.0),
            "min_altitude": (0.0, self.arena[2]), "physics_hz": (1, 10_000), "control_period": (None, 10.0),
            "max_forward_speed": (1e-3, 100.0), "max_vertical_speed": (1e-3, 100.0), "max_yaw_rate": (1e-3, 10.0),
            "velocity_kp": (0.0, 1e3), "velocity_ki": (0.0, 1e3), "velocity_kd": (0.0, 1e3), "angular_kp": (0.0, 1e3),
            "mass": (1e-3, 100.0), "max_angular_velocity": (1e-3, 100.0), "collision_radius": (1e-3, 10.0),
            "stack": (1, 64), "depth_max": (None, 1000.0), "sensor_noise": (0.0, 1.0), "max_steps": (1, 100_000),
            "arrival_radius": (1e-3, 100.0), "safe_distance": (1e-3, 1000.0), "seed": (0, MAX_SEED),
        })
        if max(self.arena) > 1000.0 or min(self.body_size) <= 0 or max(self.body_size) > 10.0:
            raise UserError(f"sim.arena {self.arena} (0..1000 m) or sim.body_size {self.body_size} (0..10 m) is out of range")
        substeps = self.physics_hz * self.control_period
        if not 1 <= substeps <= MAX_SUBSTEPS:
            raise UserError(
                f"sim.physics_hz {self.physics_hz} x sim.control_period {self.control_period} gives {substeps:g} physics "
                f"steps per control step; need 1..{MAX_SUBSTEPS} (the default is 240 Hz x 0.2 s = 48)"
            )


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
    """``process`` (local worker processes) or ``ray`` (the same shard tasks on a Ray cluster)."""
    ray_address: str | None = None
    """Ray cluster address; unset means ``RAY_ADDRESS`` from the environment, else a local Ray."""
    compression: str = "gzip"
    """Depth compression: gzip (+shuffle), lzf, zstd (Blosc, needs hdf5plugin) or none; see docs/dataset.md."""
    seed: int = 0
    """Base seed: episode k is seeded from (seed, k) alone."""
    overwrite: bool = False
    """Delete a dataset already in ``out`` and start over (else a rerun resumes it)."""

    def validate(self) -> None:
        _positive("episodes", self.episodes, "at least 1 episode")
        _positive("episodes_per_shard", self.episodes_per_shard, "at least 1 episode per shard")
        _positive("workers", self.workers, "at least 1 worker")
        if not self.variants:
            raise UserError("variants is empty; give at least one, e.g. cube,sphere")
        for name in self.variants:
            check_choice("variant", name, VARIANT_SHAPES)
        if len(set(self.variants)) != len(self.variants):
            raise UserError(f"variants {','.join(self.variants)} repeat a name; give each once")
        if self.variants[0] not in SCENE_SHAPES:
            raise UserError(
                f"first variant {self.variants[0]!r} is the one the UAVs fly with; "
                f"choose one of: {', '.join(SCENE_SHAPES)}"
            )
        check_choice("backend", self.backend, ("process", "ray"))
        from crl.data.schema import COMPRESSIONS

        check_choice("compression", self.compression, COMPRESSIONS)
        if self.seed < 0:
            raise UserError(f"seed {self.seed} is not valid; need an integer >= 0")
        # The manifest lists every episode's seeds, and the run plans every shard up front.
        _within("", self, {"episodes": (1, MAX_EPISODES), "episodes_per_shard": (1, 10_000), "workers": (1, MAX_WORKERS),
                           "seed": (0, MAX_SEED)})


@dataclass
class PretrainConfig:
    """``crl pretrain``: the CRL encoder (or an ablation) trained offline on a paired dataset."""

    section: ClassVar[str] = "pretrain"

    data: str = "data/paired"
    out: str = "runs/pretrain"
    objective: str = "crl"
    """``crl`` (rec + inv + decor), ``rae`` (rec only), ``inv`` or ``decor`` (table 8 ablations)."""
    variants: list[str] | None = None
    """Variants to pair (default: all the dataset has); inv and crl need two or more."""
    stack: int | None = None
    """Frames per observation; None takes the dataset's ``sim.stack`` so finetune's spec matches."""
    feature_dim: int = 50
    max_epochs: int = 20
    max_steps: int = -1
    batch_size: int = 128
    lr: float = 1e-3
    rec_weight: float = 1.0
    latent_weight: float = 1e-6
    beta: float = 0.1
    """Weight of the CRL term: beta * (inv_weight * inv + decor_lambda * decor) (authors' code: 0.1)."""
    inv_weight: float = 0.1
    """Measured on a cpu-preset dataset (docs/pretrain.md, 3 epochs): at 1.0 the invariance term makes the encoder
    drop the obstacles altogether (d_min R^2 0.46 against RAE's 0.57); 0.1 keeps them (0.53) while
    the invariance ratio stays well below RAE's (0.16 against 0.25)."""
    decor_lambda: float = 0.0066
    """The authors' 1e-3 was for C = z^T z / d; with C = z^T z / N it is about 1e-3 * (N / d)^2 at
    their batch 128 and d = 50, which gives the same pressure on the off-diagonal correlations."""
    decoder_weight_decay: float = 1e-7
    instance_norm: bool = False
    """The paper's per-instance normalisation (eq. 9) instead of per-dimension batch standardising."""
    val_fraction: float = 0.1
    num_workers: int = -1
    """DataLoader worker processes; -1: 0 when training on the CPU (the loader alone is ~14x faster than
    training, and workers take cores from it: a/b 0.95 with 0 workers, 0.73 with 2 on 2 cores,
    benchmarks/bench_pretrain.py), 2 on a GPU."""
    accelerator: str = "auto"
    devices: str = "auto"
    num_nodes: int = 1
    strategy: str = "auto"
    precision: str = "32-true"
    resume: str | None = None
    """A Lightning ``.ckpt`` to continue, or ``last`` for ``out``'s newest."""
    seed: int = 0

    OBJECTIVES: ClassVar[tuple[str, ...]] = ("crl", "rae", "inv", "decor")

    def validate(self) -> None:
        check_choice("objective", self.objective, self.OBJECTIVES)
        if self.batch_size is None or self.batch_size < 2:
            raise UserError(f"batch size {self.batch_size} is not valid; the CRL terms need batches of >= 2 pairs")
        _positive("lr", self.lr, "a learning rate > 0")
        _positive("feature_dim", self.feature_dim, "a feature count >= 1")
        if self.stack is not None:
            _positive("stack", self.stack, "a frame count >= 1 (or leave it unset for the dataset's)")
        if self.max_epochs < 1 and self.max_steps < 1:
            raise UserError(f"max_epochs {self.max_epochs} and max_steps {self.max_steps}: give one >= 1")
        _at_least("num_workers", self.num_workers, -1)
        _positive("num_nodes", self.num_nodes, "a node count >= 1")
        if not 0.0 <= self.val_fraction < 1.0:
            raise UserError(f"val_fraction {self.val_fraction} is outside [0, 1)")
        for name in ("rec_weight", "latent_weight", "beta", "inv_weight", "decor_lambda", "decoder_weight_decay"):
            _at_least(name, getattr(self, name), 0.0)
        _within("", self, {
            "batch_size": (2, 65_536), "lr": (None, 1.0), "feature_dim": (1, 4096), "max_epochs": (-1, 1_000_000),
            "max_steps": (-1, 10**9), "num_workers": (-1, 64), "num_nodes": (1, 1024), "seed": (0, MAX_SEED),
            **{name: (0.0, 1e6) for name in ("rec_weight", "latent_weight", "beta", "inv_weight", "decor_lambda",
                                              "decoder_weight_decay")},
        })
        if self.stack is not None:
            _within("", self, {"stack": (1, 64)})
        check_choice("accelerator", self.accelerator, ACCELERATORS)
        check_choice("precision", self.precision, PRECISIONS)
        text = str(self.devices).strip()
        indices = [part.strip() for part in text.split(",")]
        if not (text == "auto" or all(part.isdigit() for part in indices)) or (text.isdigit() and int(text) < 1):
            raise UserError(f"devices {self.devices!r} is not valid; use auto, a count such as 2, or indices such as 0,1")


ENCODER_MODES = ("frozen", "slow", "scratch", "online-crl")
PRETRAINED_ENCODER_MODES = ("frozen", "slow")
"""Encoder modes that need ``--encoder``; ``online-crl`` may start from one, ``scratch`` never does."""
METHODS = ("crl", "rae", "autoaugment", "drac", "se")
BASELINE_METHODS = ("rae", "autoaugment", "drac", "se")
"""SAC+RAE and the table 7 techniques added to it: each trains its encoder from scratch."""
ONLINE_OBJECTIVES = ("crl", "rae", "inv", "decor")


@dataclass
class FinetuneConfig:
    """``crl finetune``: online SAC for every UAV on top of a (pretrained) encoder. Table 4 defaults."""

    section: ClassVar[str] = "finetune"

    sim: SimConfig = field(default_factory=SimConfig)
    """The training scene: cube obstacles and clear weather by default, as the paper trains."""
    out: str = "runs/finetune"
    encoder: str | None = None
    """``encoder.pt`` from ``crl pretrain``: needed by ``frozen`` and ``slow``, optional for ``online-crl``."""
    encoder_mode: str | None = None
    """``frozen`` (features in the replay), ``slow``, ``scratch`` (SAC+RAE) or ``online-crl`` (algorithm 1);
    unset: ``scratch`` for the baseline methods, else ``frozen``."""
    method: str | None = None
    """``crl``, or a table 7 baseline: ``rae`` (SAC+RAE), ``autoaugment``, ``drac`` or ``se`` (SAC+RAE plus
    augmented replay, the DrAC regulariser or squeeze-excitation blocks); unset: ``rae`` for scratch, else ``crl``."""
    online_objective: str | None = None
    """online-crl: the representation loss kept online, ``crl``, ``rae``, ``inv`` or ``decor``; unset: the
    pretrained encoder's own objective (``crl`` without an encoder)."""
    drac_coef: float = 0.1
    """drac: weight of its critic and actor regularisers."""
    se_reduction: int = 8
    """se: channel reduction of each squeeze-excitation block (32 filters -> 4)."""
    feature_dim: int = 50
    """Feature size of a scratch encoder (a pretrained encoder brings its own)."""
    episodes: int = 150
    updates_per_episode: int = 400
    """Table 4 "update times": SAC updates after each episode."""
    batch_size: int = 128
    replay_capacity: int = 20_000
    warmup_episodes: int = 5
    """Episodes flown with uniform random actions before the policy acts (updates run from the first)."""
    gamma: float = 0.99
    lr: float = 1e-3
    """Actor and critic learning rate; also the encoder's and decoder's in scratch and online-crl (SAC+AE)."""
    encoder_lr: float = 1e-4
    """The ``slow`` mode's encoder learning rate."""
    alpha_lr: float = 1e-4
    init_temperature: float = 0.1
    tau_q: float = 0.01
    tau_encoder: float = 0.05
    critic_target_update_every: int = 2
    actor_update_every: int = 2
    log_std_min: float = -10.0
    log_std_max: float = 2.0
    hidden_dim: int = 1024
    latent_weight: float = 1e-6
    """RAE: weight of 0.5 ||h||^2 (SAC+AE)."""
    decoder_weight_decay: float = 1e-7
    beta: float = 0.1
    """online-crl: weight of the CRL term, beta * (inv_weight * L_inv + decor_lambda * L_decor)."""
    inv_weight: float = 1.0
    decor_lambda: float = 1e-3
    intervention_variants: list[str] = field(default_factory=lambda: ["cube", "sphere"])
    """online-crl: shapes every instant is rendered with; the flown shape's view is the observation itself."""
    eval_every: int = 0
    """Greedy evaluation every this many episodes (and before the first and after the last); 0: only after."""
    eval_episodes: int = 10
    """Episodes per evaluation (their own seeds, never trained on); 0 turns evaluation off."""
    checkpoint_every: int = 10
    save_replay: bool = False
    """Also keep the replay buffer with each checkpoint, so that --resume continues exactly."""
    device: str = "cpu"
    """``cpu``, ``cuda``, ``cuda:N`` or ``auto`` (CUDA when present)."""
    torch_threads: int = 1
    """CPU threads for torch (0: torch's default). One is fastest here: the simulator and the small
    networks alternate, and extra threads on a busy 2-core machine made an encoder pass ~10x slower."""
    resume: bool = False
    """Continue the run in ``out`` from its last checkpoint."""
    seed: int = 0

    def validate(self) -> None:
        if self.encoder_mode is not None:
            check_choice("encoder mode", self.encoder_mode, ENCODER_MODES)
        if self.method is not None:
            check_choice("method", self.method, METHODS)
        mode, method = self.mode_name, self.method_name
        if method in BASELINE_METHODS and mode != "scratch":
            raise UserError(
                f"method {method!r} is SAC+RAE-based and trains its encoder from scratch, but encoder mode is "
                f"{mode!r}; drop --encoder-mode (or give scratch), or choose --method crl"
            )
        if method == "crl" and mode == "scratch":
            raise UserError("encoder mode 'scratch' is the SAC+RAE baseline; give --method rae (or leave it out), "
                            "or choose frozen, slow or online-crl for crl")
        if self.online_objective is not None:
            check_choice("online objective", self.online_objective, ONLINE_OBJECTIVES)
        if mode in PRETRAINED_ENCODER_MODES and not self.encoder:
            raise UserError(
                f"encoder mode {mode!r} needs --encoder PATH (the encoder.pt from `crl pretrain`); "
                "or choose --encoder-mode scratch or online-crl"
            )
        if mode == "scratch" and self.encoder:
            raise UserError(
                f"encoder mode 'scratch' starts from random weights but --encoder {self.encoder!r} was given; "
                "drop --encoder or choose frozen, slow or online-crl"
            )
        for name in ("episodes", "updates_per_episode", "batch_size", "replay_capacity", "feature_dim",
                     "hidden_dim", "checkpoint_every", "critic_target_update_every", "actor_update_every"):
            _positive(name, getattr(self, name), "an integer >= 1")
        for name in ("warmup_episodes", "eval_every", "eval_episodes", "seed", "torch_threads"):
            _at_least(name, getattr(self, name), 0)
        for name in ("lr", "encoder_lr", "alpha_lr", "init_temperature", "se_reduction"):
            _positive(name, getattr(self, name), "a value > 0")
        for name in ("gamma", "tau_q", "tau_encoder"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise UserError(f"{name} {getattr(self, name)} is outside [0, 1]")
        if self.batch_size > self.replay_capacity:
            raise UserError(f"batch size {self.batch_size} is larger than the replay capacity {self.replay_capacity}")
        _within("", self, {
            "episodes": (1, 1_000_000), "updates_per_episode": (1, 1_000_000), "batch_size": (1, 65_536),
            "replay_capacity": (1, MAX_REPLAY), "feature_dim": (1, 4096), "hidden_dim": (1, 65_536),
            "warmup_episodes": (0, 1_000_000), "eval_every": (0, 1_000_000), "eval_episodes": (0, 100_000),
            "checkpoint_every": (1, 1_000_000), "critic_target_update_every": (1, 1_000_000),
            "actor_update_every": (1, 1_000_000), "torch_threads": (0, 1024), "seed": (0, MAX_SEED),
            "lr": (None, 1.0), "encoder_lr": (None, 1.0), "alpha_lr": (None, 1.0), "init_temperature": (None, 1e3),
            "se_reduction": (1, 32), "drac_coef": (0.0, 1e6), "latent_weight": (0.0, 1e6),
            "decoder_weight_decay": (0.0, 1e6), "beta": (0.0, 1e6), "inv_weight": (0.0, 1e6), "decor_lambda": (0.0, 1e6),
            "log_std_min": (-100.0, 100.0), "log_std_max": (-100.0, 100.0),
        })
        if not self.log_std_min < self.log_std_max:
            raise UserError(f"log-std bounds [{self.log_std_min}, {self.log_std_max}] must satisfy min < max")
        for name in self.intervention_variants:
            check_choice("intervention variant", name, VARIANT_SHAPES)
        if self.drac_coef < 0:
            raise UserError(f"drac_coef {self.drac_coef} is not valid; need a weight >= 0")
        objective = self.online_objective or (None if self.encoder else "crl")  # else: the encoder file's
        if mode == "online-crl" and objective is not None:
            self.check_variants(objective)
        if not (self.device in ("cpu", "cuda", "auto") or self.device.startswith("cuda:")):
            raise UserError(f"unknown device {self.device!r}; choose cpu, cuda, cuda:N or auto")

    def check_variants(self, objective: str) -> None:
        """The invariance term compares the flown shape with at least one other."""
        if objective in ("crl", "inv") and not [v for v in self.intervention_variants if v != self.sim.shape]:
            raise UserError(
                f"online objective {objective!r} needs an intervention variant other than the flown shape "
                f"{self.sim.shape!r}; e.g. --variants {self.sim.shape},sphere"
            )

    @property
    def mode_name(self) -> str:
        if self.encoder_mode is not None:
            return self.encoder_mode
        return "scratch" if self.method in BASELINE_METHODS else "frozen"

    @property
    def method_name(self) -> str:
        return self.method or ("rae" if self.mode_name == "scratch" else "crl")


@dataclass
class EvaluateConfig:
    """``crl evaluate``: policies x a scenario suite -> trial records, metrics, tables, plots."""

    section: ClassVar[str] = "evaluate"

    sim: SimConfig = field(default_factory=SimConfig)
    """The base world; each scenario of the suite overrides a few fields (shape, weather, counts)."""
    policies: list[str] = field(default_factory=list)
    """``scripted``, ``random`` or policy checkpoints, each optionally ``LABEL=PATH``. The first is the
    reference the tables compare against; checkpoints sharing a label are that method's training seeds."""
    suite: str = "shapes"
    """shapes (table 5), weather (table 6), cuboids (tables 7-8), scale-uavs or scale-obstacles (figure 7)."""
    episodes: int = 50
    """Episodes per scenario and evaluation seed; every method meets the same ones."""
    seeds: int = 3
    """Evaluation seeds: each is its own set of ``episodes`` episodes (spread over seeds)."""
    seed: int = 0
    """Base seed: episode k of evaluation seed j is seeded from (seed, j, k) alone."""
    out: str = "runs/eval"
    video: str | None = None
    """Also write an MP4 of the first policy's first episode in the first scenario."""
    uav_counts: list[int] = field(default_factory=lambda: [2, 4, 6, 8, 10, 12, 14])
    obstacle_counts: list[int] = field(default_factory=lambda: [2, 4, 6, 8])
    workers: int = 1
    """Processes running (scenario, seed) tasks side by side."""
    confidence: float = 0.95
    bootstrap_resamples: int = 2000
    learning_curves: list[str] = field(default_factory=list)
    """Finetune run folders (or their CSV logs) to plot as learning curves."""
    plots: bool = True

    def validate(self) -> None:
        from crl.evaluate.suites import SUITES

        check_choice("suite", self.suite, SUITES)
        if not self.policies:
            raise UserError("no policy given; pass --policy scripted, random or a policy checkpoint")
        _positive("episodes", self.episodes, "at least 1 episode")
        _positive("seeds", self.seeds, "at least 1 evaluation seed")
        _positive("workers", self.workers, "at least 1 worker")
        _positive("bootstrap_resamples", self.bootstrap_resamples, "at least 1 resample")
        if not 0 < self.confidence < 1:
            raise UserError(f"confidence {self.confidence} is not valid; need a level in (0, 1) such as 0.95")
        for name, counts, least in (("uav_counts", self.uav_counts, 1), ("obstacle_counts", self.obstacle_counts, 0)):
            try:
                ok = bool(counts) and all(int(c) >= least for c in counts)
            except ValueError:
                ok = False
            if not ok:
                raise UserError(f"{name} {counts} is not valid; need a list of counts >= {least} such as 2,4,6,8")
            most = MAX_UAVS if name == "uav_counts" else MAX_OBSTACLES
            if max(int(c) for c in counts) > most:
                raise UserError(f"{name} {counts} is not valid; the simulator takes at most {most}")
        _within("", self, {"episodes": (1, 1_000_000), "seeds": (1, 1000), "workers": (1, MAX_WORKERS),
                           "bootstrap_resamples": (1, 10_000_000), "seed": (0, MAX_SEED)})


@dataclass
class ReproduceConfig:
    """``crl reproduce``: collect, pretrain four objectives, finetune each, evaluate every suite, report."""

    section: ClassVar[str] = "reproduce"

    preset: str = "paper"
    """Scale of every stage's config (the stages' own preset sections), reduced further by the dicts below."""
    out: str = "runs/repro"
    objectives: list[str] = field(default_factory=lambda: ["rae", "crl", "inv", "decor"])
    """Pretrain objectives, one policy each; the first is the baseline every table compares against."""
    baselines: list[str] = field(default_factory=lambda: ["autoaugment", "drac", "se"])
    """Table 7's techniques on SAC+RAE, finetuned from scratch (image replay) and flown in the cuboids suite."""
    seeds: int = 3
    """Training seeds: pretrain and finetune once per seed (the paper's scale uses 3)."""
    encoder_mode: str = "online-crl"
    """Finetune encoder mode: the paper's online CRL (each objective's terms kept online), or ``frozen``."""
    suites: list[str] = field(default_factory=lambda: ["shapes", "weather", "cuboids", "scale-uavs", "scale-obstacles"])
    eval_episodes: int = 50
    eval_seeds: int = 1
    """Evaluation seeds per trained policy (episode sets); seed-to-seed spread comes from the training seeds."""
    workers: int = 1
    """Collection and evaluation processes."""
    collect: dict[str, Any] = field(default_factory=dict)
    """Overrides on the preset's CollectConfig (e.g. fewer episodes)."""
    pretrain: dict[str, Any] = field(default_factory=dict)
    finetune: dict[str, Any] = field(default_factory=dict)
    baseline_finetune: dict[str, Any] = field(default_factory=dict)
    """Overrides for the table 7 baselines' finetune, on top of ``finetune`` (they learn from images: slow on CPUs)."""
    evaluate: dict[str, Any] = field(default_factory=dict)
    dry_run: bool = False
    """Print the plan and its estimated time; run nothing."""

    def validate(self) -> None:
        from crl.evaluate.suites import SUITES

        check_choice("preset", self.preset, PRESETS)
        if not self.objectives:
            raise UserError("objectives is empty; give e.g. rae,crl,inv,decor")
        for name in self.objectives:
            check_choice("objective", name, ("crl", "rae", "inv", "decor"))
        if len(set(self.objectives)) != len(self.objectives):
            raise UserError(f"objectives {','.join(self.objectives)} repeat a name; give each once")
        for name in self.baselines:
            check_choice("baseline", name, ("autoaugment", "drac", "se"))
        for name in self.suites:
            check_choice("suite", name, SUITES)
        check_choice("encoder mode", self.encoder_mode, ("frozen", "slow", "online-crl"))
        _positive("seeds", self.seeds, "at least 1 training seed")
        _positive("eval_episodes", self.eval_episodes, "at least 1 episode")
        _positive("eval_seeds", self.eval_seeds, "at least 1 evaluation seed")
        _positive("workers", self.workers, "at least 1 worker")
        _within("", self, {"seeds": (1, 100), "eval_episodes": (1, 1_000_000), "eval_seeds": (1, 1000),
                           "workers": (1, MAX_WORKERS)})


# Presets: the same scale for every command. ``paper`` is the defaults.
PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "smoke": {
        "sim": {"num_uavs": 2, "num_obstacles": 2, "image_size": 32, "max_steps": 12},
        "collect": {"episodes": 2, "episodes_per_shard": 1},
        "pretrain": {"max_epochs": 1, "max_steps": 4, "batch_size": 8, "num_workers": 0},
        "finetune": {"episodes": 2, "updates_per_episode": 2, "batch_size": 8, "warmup_episodes": 1,
                     "hidden_dim": 32, "checkpoint_every": 1, "replay_capacity": 1000, "eval_episodes": 1},
        "evaluate": {"episodes": 2, "seeds": 1, "uav_counts": [2, 4], "obstacle_counts": [1, 2],
                     "bootstrap_resamples": 200},
        "reproduce": {"preset": "smoke", "seeds": 1, "encoder_mode": "frozen", "eval_episodes": 1, "eval_seeds": 1},
    },
    "cpu": {
        "sim": {"image_size": 84},
        "collect": {"episodes": 60, "episodes_per_shard": 10},
        "pretrain": {"max_epochs": 8, "batch_size": 128},
        # lr 3e-4, not table 4's 1e-3: at 1e-3 two of five frozen-CRL runs diverged (in the cpu study Q 37 -> 115, then a
        # hovering policy that times out); with 3e-4 the same seed trained (docs/finetune.md).
        "finetune": {"episodes": 150, "hidden_dim": 256, "lr": 3e-4, "eval_every": 50, "eval_episodes": 6},
        "evaluate": {"episodes": 20, "seeds": 2},
        # Sized to finish on 2 cores in under 2.5 h: one training seed, frozen encoders, short pretraining, and
        # table 7 baselines cut to 20 episodes x 25 updates of batch 32 (SAC on images from scratch costs
        # ~2.4 s per batch-128 update on a CPU core), so their rows show barely trained policies.
        "reproduce": {"preset": "cpu", "seeds": 1, "encoder_mode": "frozen", "eval_episodes": 20,
                      "eval_seeds": 1, "workers": 2, "pretrain": {"max_steps": 400, "batch_size": 64},
                      "baseline_finetune": {"episodes": 20, "updates_per_episode": 25, "batch_size": 32,
                                            "warmup_episodes": 2}},
    },
    "paper": {},
}


MAX_SEED = 2**32 - 1
"""Seeds must fit numpy's and Lightning's seed_everything (unsigned 32-bit)."""
MAX_EPISODES = 100_000
"""Collect: ~0.5 TB at the paper's scale; the manifest lists each episode's seeds (~2.5 MB at this bound)."""
MAX_UAVS = 100
MAX_OBSTACLES = 200
MAX_WORKERS = 1024
MAX_REPLAY = 10_000_000
"""Transitions; an image replay of this many 4-frame 84 px stacks would already need ~700 GB."""
MAX_SUBSTEPS = 10_000
"""Physics steps per control step (physics_hz x control_period): above it a single step takes minutes."""
ACCELERATORS = ("auto", "cpu", "gpu", "cuda", "mps")
PRECISIONS = ("64-true", "32-true", "16-mixed", "bf16-mixed", "16-true", "bf16-true", "64", "32", "16", "bf16")
"""Lightning's precision names."""


def _positive(name: str, value, accepted: str) -> None:
    if value is None or not value > 0:  # "not >": NaN fails too
        raise UserError(f"{name} {value} is not valid; need {accepted}")


def _at_least(name: str, value, minimum) -> None:
    if value is None or not value >= minimum:
        raise UserError(f"{name} {value} is not valid; need >= {minimum}")


def _within(section: str, config, ranges: dict[str, tuple]) -> None:
    """Each named field within its inclusive (low, high) bounds; None leaves a side to the checks above."""
    for name, (low, high) in ranges.items():
        value = getattr(config, name)
        if (low is not None and not value >= low) or (high is not None and not value <= high):
            key = f"{section}.{name}" if section else name
            accepted = f"{low}..{high}" if low is not None and high is not None else (
                f"<= {high}" if low is None else f">= {low}")
            raise UserError(f"{key} {value!r} is out of range; need {accepted}")


def check_finite(config, where: str = "") -> None:
    """Every float setting (and tuple of floats) of ``config`` is a finite number: NaN passes every comparison."""
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        values = value if isinstance(value, tuple) else (value,)
        if any(isinstance(v, float) and not math.isfinite(v) for v in values):
            key = f"{where}.{f.name}" if where else f.name
            raise UserError(f"{key} {value!r} is not a finite number")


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
    if origin in (tuple, list):
        if origin is list and isinstance(value, str):
            value = [v.strip() for v in value.split(",") if v.strip()]
        if not isinstance(value, (list, tuple)):
            raise UserError(f"{where} must be a list, got {value!r}")
        return tuple(float(v) for v in value) if origin is tuple else list(value)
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
    except UnicodeDecodeError as error:
        raise UserError(f"config file {str(path)!r} is not UTF-8 text (byte {error.start}); save it as UTF-8") from None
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
    """Run ``validate()`` on the config and every nested config that has one (finite numbers first)."""
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            validate(value)
    check_finite(config, "sim" if isinstance(config, SimConfig) else "")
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
