"""UAV dynamics, batched over all UAVs: a quadrotor rigid body and a kinematic stand-in.

The quadrotor is a Newton-Euler rigid body integrated at ``physics_hz`` (240 Hz), driven by
four rotor thrusts from a cascaded controller: velocity PID (table 2 gains; its output is a
tilt/thrust command in units of g, as AirSim's velocity controller produces angle set-points)
-> attitude P -> body-rate P (table 2's angular Kp, N m per rad/s) -> X-frame motor mixer with
thrust limits. It is a compiled (numba) kernel over the UAV axis rather than PyBullet bodies:
per-body API calls at 240 Hz would cost more than rendering the depth images.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba
import numpy as np

from crl.config import SimConfig

GRAVITY = 9.81


@dataclass
class UAVState:
    """World-frame state of N UAVs."""

    position: np.ndarray
    velocity: np.ndarray
    euler: np.ndarray  # roll, pitch, yaw
    body_rates: np.ndarray = field(default=None)
    velocity_integral: np.ndarray = field(default=None)

    def __post_init__(self):
        n = len(self.position)
        if self.body_rates is None:
            self.body_rates = np.zeros((n, 3))
        if self.velocity_integral is None:
            self.velocity_integral = np.zeros((n, 3))

    def copy(self) -> UAVState:
        return UAVState(*(a.copy() for a in (self.position, self.velocity, self.euler, self.body_rates,
                                              self.velocity_integral)))


def scale_actions(actions: np.ndarray, config: SimConfig) -> np.ndarray:
    """Policy output in [-1, 1]^3 -> (forward m/s in (0, vmax), vertical m/s, yaw rate rad/s)."""
    a = np.clip(np.asarray(actions, dtype=np.float64), -1.0, 1.0)
    return np.stack(
        [(a[:, 0] + 1) / 2 * config.max_forward_speed, a[:, 1] * config.max_vertical_speed,
         a[:, 2] * config.max_yaw_rate], -1)


class KinematicDynamics:
    """Velocity commands are followed exactly; no tilt. For tests and quick experiments."""

    def __init__(self, config: SimConfig):
        self.config = config

    def reset(self) -> None:
        pass

    def advance(self, state: UAVState, command: np.ndarray, dt: float, steps: int, moving: np.ndarray) -> None:
        for _ in range(steps):
            yaw = state.euler[:, 2]
            velocity = np.stack([command[:, 0] * np.cos(yaw), command[:, 0] * np.sin(yaw), command[:, 1]], -1)
            m = moving[:, None]
            state.velocity[:] = np.where(m, velocity, state.velocity)
            state.position += m * state.velocity * dt
            state.euler[:, 2] = np.where(moving, yaw + command[:, 2] * dt, yaw)


class QuadrotorDynamics:
    """Rigid body + rotor thrusts + cascaded PID for every UAV (a compiled kernel)."""

    # Not in the paper's tables: a rotor-arm quad of table 3's mass and size.
    inertia = (5.0e-3, 5.0e-3, 9.0e-3)
    arm = 0.12  # rotor distance from the centre (m)
    yaw_moment_ratio = 0.016  # rotor drag torque per newton of thrust (m)
    thrust_to_weight = 2.2
    attitude_kp = 8.0  # attitude error (rad) -> body-rate set-point (rad/s)
    max_tilt = 0.6  # rad
    linear_drag = 0.1  # 1/s
    integral_limit = 1.0  # anti-windup bound on the integrated velocity error (m)
    # Two-degree-of-freedom PID: the proportional term sees 0.3 of the set-point, which keeps
    # table 2's strong integral gain from overshooting by 40 % on a step command.
    setpoint_weight = 0.3

    def __init__(self, config: SimConfig):
        self.config = config
        weight = config.mass * GRAVITY
        d = self.arm / np.sqrt(2)
        k = self.yaw_moment_ratio
        # X frame: rotors at (+,+) (-,+) (-,-) (+,-) in body x, y; spins alternate.
        self.mix = np.array([[1, 1, 1, 1], [d, d, -d, -d], [-d, d, d, -d], [k, -k, k, -k]], dtype=np.float64)
        self.unmix = np.linalg.inv(self.mix)
        self.params = np.array([
            config.mass, weight, self.thrust_to_weight * weight / 4, *self.inertia,
            config.velocity_kp, config.velocity_ki, config.velocity_kd, config.angular_kp,
            self.attitude_kp, self.max_tilt, config.max_angular_velocity, self.linear_drag,
            self.integral_limit, self.setpoint_weight], dtype=np.float64)

    def reset(self) -> None:
        pass

    def advance(self, state: UAVState, command: np.ndarray, dt: float, steps: int, moving: np.ndarray) -> None:
        """Integrate ``steps`` physics steps of ``dt`` for the ``moving`` UAVs, in place."""
        _integrate(state.position, state.velocity, state.euler, state.body_rates, state.velocity_integral,
                   np.ascontiguousarray(command, dtype=np.float64), moving, dt, steps, self.params, self.mix,
                   self.unmix)


@numba.njit(cache=True, fastmath=False)
def _integrate(pos, vel, euler, omega, integ, command, moving, dt, steps, params, mix, unmix):  # pragma: no cover
    mass, weight, max_rotor = params[0], params[1], params[2]
    inertia = params[3:6]
    kp, ki, rate_kp = params[6], params[7], params[9]  # params[8], velocity_kd, has no D term here (table 2: 0)
    att_kp, max_tilt, max_rate, drag, int_lim = params[10], params[11], params[12], params[13], params[14]
    setpoint_weight = params[15]
    wrench = np.empty(4)
    rotor = np.empty(4)
    for i in range(pos.shape[0]):
        if not moving[i]:
            continue
        for _ in range(steps):
            roll, pitch, yaw = euler[i, 0], euler[i, 1], euler[i, 2]
            cy, sy = np.cos(yaw), np.sin(yaw)
            cr, sr = np.cos(roll), np.sin(roll)
            cp, sp = np.cos(pitch), np.sin(pitch)
            # Velocity loop in the heading frame (table 2): ideal-form PID, in g, with set-point weighting.
            vhx = cy * vel[i, 0] + sy * vel[i, 1]
            vhy = -sy * vel[i, 0] + cy * vel[i, 1]
            target = (command[i, 0], 0.0, command[i, 1])
            measured = (vhx, vhy, vel[i, 2])
            u = np.empty(3)
            for a in range(3):
                integ[i, a] = min(max(integ[i, a] + (target[a] - measured[a]) * dt, -int_lim), int_lim)
                u[a] = kp * (setpoint_weight * target[a] - measured[a] + ki * integ[i, a])
            # Tilt set-points: pitch forward to accelerate, roll against sideways drift.
            pitch_sp = min(max(np.arctan(u[0]), -max_tilt), max_tilt)
            roll_sp = min(max(-np.arctan(u[1]), -max_tilt), max_tilt)
            thrust = weight * (1 + u[2]) / max(cr * cp, 0.5)
            # Attitude -> body-rate set-points bounded by table 3's max angular velocity -> torques.
            rate_sp = (min(max(att_kp * (roll_sp - roll), -max_rate), max_rate),
                       min(max(att_kp * (pitch_sp - pitch), -max_rate), max_rate),
                       min(max(command[i, 2], -max_rate), max_rate))
            wrench[0] = thrust
            for a in range(3):
                wrench[a + 1] = rate_kp * (rate_sp[a] - omega[i, a])
            # Motor mixer with per-rotor thrust limits, then the wrench the rotors really make.
            for r in range(4):
                f = unmix[r, 0] * wrench[0] + unmix[r, 1] * wrench[1] + unmix[r, 2] * wrench[2] \
                    + unmix[r, 3] * wrench[3]
                rotor[r] = min(max(f, 0.0), max_rotor)
            for a in range(4):
                wrench[a] = mix[a, 0] * rotor[0] + mix[a, 1] * rotor[1] + mix[a, 2] * rotor[2] + mix[a, 3] * rotor[3]
            # Euler's equations for the body rates (semi-implicit Euler).
            p, q, r = omega[i, 0], omega[i, 1], omega[i, 2]
            ix, iy, iz = inertia[0], inertia[1], inertia[2]
            p += dt * (wrench[1] - (q * r * iz - r * q * iy)) / ix
            q += dt * (wrench[2] - (r * p * ix - p * r * iz)) / iy
            r += dt * (wrench[3] - (p * q * iy - q * p * ix)) / iz
            omega[i, 0], omega[i, 1], omega[i, 2] = p, q, r
            # Newton's law with the thrust along body z.
            acc = wrench[0] / mass
            ax = (cy * sp * cr + sy * sr) * acc - drag * vel[i, 0]
            ay = (sy * sp * cr - cy * sr) * acc - drag * vel[i, 1]
            az = cp * cr * acc - drag * vel[i, 2] - GRAVITY
            vel[i, 0] += ax * dt
            vel[i, 1] += ay * dt
            vel[i, 2] += az * dt
            for a in range(3):
                pos[i, a] += vel[i, a] * dt
            euler[i, 0] += dt * (p + (sr * q + cr * r) * sp / cp)
            euler[i, 1] += dt * (cr * q - sr * r)
            euler[i, 2] += dt * (sr * q + cr * r) / cp


def make_dynamics(config: SimConfig):
    return QuadrotorDynamics(config) if config.dynamics == "quadrotor" else KinematicDynamics(config)
