"""The multi-UAV world's settings (paper tables 2-3, the authors' code)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

from crl.config.checks import MAX_OBSTACLES, MAX_SEED, MAX_SUBSTEPS, MAX_UAVS, check_ranges, positive
from crl.config.options import Flag
from crl.errors import UserError, check_choice


@dataclass
class SimConfig:
    """The multi-UAV world. Defaults follow the paper (tables 2-3) and the authors' code."""

    section: ClassVar[str] = "sim"

    num_uavs: int = field(default=8, metadata={"range": (1, MAX_UAVS)})
    num_obstacles: int = field(default=4, metadata={"range": (0, MAX_OBSTACLES)})
    shape: str = field(default="cube", metadata={"flag": Flag("Obstacle shape: {shapes}.")})
    """Obstacle shape the UAVs fly with: a registered shape, or ``mixed`` (one of ``mixed_shapes`` per obstacle)."""
    mixed_shapes: list[str] = field(default_factory=lambda: ["triangle", "cylinder", "pentahedron", "cuboid"])
    """What ``mixed`` draws from: the paper's unseen shapes. Named here, not taken from the shape registry, so
    registering a new shape changes no ``mixed`` scene, dataset or seed."""
    obstacle_size: float = field(default=1.0, metadata={"range": (None, 20.0)})
    """Side (cube), diameter (sphere) or comparable extent in metres; the paper's 0.1 m is 2 px at 2 m."""
    shape_sizing: str = field(default="paths", metadata={"absent_means": "equal"})
    """``paths``: each shape scaled to block as many of the UAVs' paths as the cube, placed as the world places
    obstacles (``crl.sim.shapes``, docs/world.md); ``matched``: the first matching rule, on straight lines through
    a uniform window; ``equal``: every shape built at ``obstacle_size`` (what datasets and runs made before this
    field meant)."""
    arena: tuple[float, float] = (16.0, 16.0)
    """Starts, goals and obstacles are drawn inside this x, y box (metres, centred at x = y = 0)."""
    flight_band: tuple[float, float] = (3.0, 7.0)
    """Lowest and highest start, goal and obstacle-centre height above the floor (authors' code: 3-7 m). A band
    that starts near the floor lets the floor set d_min in most frames (docs/dataset.md); the floor stays a crash."""
    start_goal_distance: tuple[float, float] = (8.0, 10.0)
    """Horizontal start-goal distance range in metres (authors' ``generate_points`` at their maxdist 12)."""
    volume_margin: float = field(default=2.0, metadata={"range": (0.0, 1000.0)})
    """Leaving the arena, or rising above the band, by more than this is a crash."""
    min_separation: float = field(default=2.0, metadata={"range": (0.0, 100.0)})
    """Minimum distance between any two starts, goals and obstacle centres (authors' code)."""
    obstacles_on_paths: bool = True
    """Place obstacles near the start-goal lines so that they are in the way (else uniform)."""
    dynamics: str = "quadrotor"
    """``quadrotor`` (rigid body, rotor thrusts, cascaded PID at 240 Hz) or ``kinematic`` (tests)."""
    physics_hz: int = field(default=240, metadata={"range": (1, 10_000)})
    control_period: float = field(default=0.2, metadata={"range": (None, 10.0)})
    max_forward_speed: float = field(default=2.0, metadata={"range": (1e-3, 100.0)})
    max_vertical_speed: float = field(default=0.5, metadata={"range": (1e-3, 100.0)})
    max_yaw_rate: float = field(default=0.5, metadata={"range": (1e-3, 10.0)})
    velocity_kp: float = field(default=0.2, metadata={"range": (0.0, 1e3)})
    """Table 2: outer velocity loop gains (acceleration command per m/s of error)."""
    velocity_ki: float = field(default=2.0, metadata={"range": (0.0, 1e3)})
    velocity_kd: float = field(default=0.0, metadata={"range": (0.0, 1e3)})
    angular_kp: float = field(default=0.25, metadata={"range": (0.0, 1e3)})
    mass: float = field(default=0.8, metadata={"range": (1e-3, 100.0)})
    body_size: tuple[float, float, float] = (0.2413, 0.1143, 0.0762)
    max_angular_velocity: float = field(default=2.5, metadata={"range": (1e-3, 100.0)})
    collision_radius: float = field(default=0.15, metadata={"range": (1e-3, 10.0)})
    """Sphere around the UAV used for crash checks against obstacles, UAVs and the floor."""
    image_size: int = 84
    stack: int = field(default=4, metadata={"range": (1, 64)})
    fov_deg: float = 90.0
    depth_min: float = 0.2
    depth_max: float = field(default=20.0, metadata={"range": (None, 1000.0)})
    depth_mode: str = "perspective"
    """``perspective``: distance along each pixel's ray (AirSim DepthPerspective); ``planar``: along the axis."""
    renderer: str = "tiny"
    """``tiny`` (CPU TinyRenderer) or ``egl`` (hardware OpenGL where available, else an error)."""
    weather: str = field(default="clear", metadata={"flag": Flag("{weathers}.")})
    weather_intensity: float = 0.5
    sensor_noise: float = field(default=0.0, metadata={"range": (0.0, 1.0)})
    """Std of multiplicative Gaussian depth noise; 0 means none."""
    max_steps: int = field(default=150, metadata={"range": (1, 100_000)})
    arrival_radius: float = field(default=0.5, metadata={"range": (1e-3, 100.0)})
    arrival_reward: float = 50.0
    goal_weight: float = 3.0
    collision_penalty: float = -10.0
    avoid_weight: float = 0.05
    safe_distance: float = field(default=5.0, metadata={"range": (1e-3, 1000.0)})
    seed: int = field(default=0, metadata={"range": (0, MAX_SEED), "role": "arm", "flag": Flag("Scene seed.")})

    def steps_to_nearest_goal(self) -> int:
        """Control steps a straight flight at full forward speed takes to the nearest goal this world places."""
        reach = max(0.0, min(self.start_goal_distance) - self.arrival_radius)
        return math.ceil(reach / (self.max_forward_speed * self.control_period))

    def short_episode_note(self) -> str | None:
        """Why every trial times out, when episodes are shorter than any flight to a goal (the smoke preset's)."""
        needed = self.steps_to_nearest_goal()
        if self.max_steps >= needed:
            return None
        return (f"episodes of {self.max_steps} steps are shorter than the {needed} steps a straight flight at full "
                f"speed takes to the nearest goal ({min(self.start_goal_distance):g} m at {self.max_forward_speed:g} "
                f"m/s), so every trial times out by construction and success rates here are 0 whatever flies; "
                f"give --set sim.max_steps={4 * needed} (or --preset cpu) for rates that measure something")

    def validate(self) -> None:
        check_choice("dynamics", self.dynamics, ("quadrotor", "kinematic"))
        check_choice("depth mode", self.depth_mode, ("perspective", "planar"))
        check_choice("renderer", self.renderer, ("tiny", "egl"))
        check_choice("shape sizing", self.shape_sizing, ("paths", "matched", "equal"))
        positive("num_uavs", self.num_uavs, "at least 1 UAV")
        positive("obstacle_size", self.obstacle_size, "a size in metres > 0")
        positive("stack", self.stack, "a frame count >= 1")
        positive("max_steps", self.max_steps, "a step count >= 1")
        positive("physics_hz", self.physics_hz, "a rate in Hz > 0")
        positive("control_period", self.control_period, "seconds > 0")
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
        if not self.mixed_shapes or "mixed" in self.mixed_shapes or "none" in self.mixed_shapes:
            raise UserError(f"mixed_shapes {self.mixed_shapes} is not valid; "
                            "name one or more shapes, e.g. triangle,cuboid")
        if len(self.arena) != 2 or any(a <= 0 for a in self.arena):
            raise UserError(f"arena {list(self.arena)} is not valid; give a positive x, y size in metres such as 16,16")
        low, high = (tuple(self.flight_band) + (None, None))[:2]
        if len(self.flight_band) != 2 or not 0 < low < high:
            raise UserError(
                f"flight band {list(self.flight_band)} is not valid; give the lowest and highest height above the "
                "floor in metres, 0 < low < high, such as 3,7")
        shortest, longest = (tuple(self.start_goal_distance) + (None, None))[:2]
        if len(self.start_goal_distance) != 2 or not 0 <= shortest <= longest:
            raise UserError(
                f"start-goal distance {list(self.start_goal_distance)} is not valid; "
                "give a horizontal range in metres, 0 <= shortest <= longest, such as 8,10")
        if len(self.body_size) != 3:
            raise UserError(f"sim.body_size {list(self.body_size)} is not valid; need 3 numbers: x, y and z")
        check_ranges("sim", self)  # each field's own range (its metadata)
        if max(self.arena) > 1000.0 or max(self.flight_band) > 1000.0 or min(self.body_size) <= 0 \
                or max(self.body_size) > 10.0:
            raise UserError(f"sim.arena {list(self.arena)}, sim.flight_band {list(self.flight_band)} (up to 1000 m) or "
                            f"sim.body_size {list(self.body_size)} (0..10 m) is out of range")
        substeps = self.physics_hz * self.control_period
        if not 1 <= substeps <= MAX_SUBSTEPS:
            raise UserError(
                f"sim.physics_hz {self.physics_hz} x sim.control_period {self.control_period} gives {substeps:g} "
                f"physics steps per control step; need 1..{MAX_SUBSTEPS} (the default is 240 Hz x 0.2 s = 48)"
            )
