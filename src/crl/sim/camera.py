"""Depth rendering: one PyBullet scene per obstacle variant, a body-fixed front camera.

Each variant (cube, sphere, none, ...) lives in its own DIRECT client holding the ground, that
variant's obstacles and a visual body per UAV. Rendering a variant only copies the UAV poses
into its scene, so the intervention has no side effect on the flight: the dynamics live
elsewhere (``dynamics.py``) and never see these scenes.
"""

from __future__ import annotations

import contextlib
import os
import sys

import numpy as np

from crl.config import SimConfig
from crl.errors import UserError
from crl.sim import geometry
from crl.sim.world import obstacle_shape

PARKED = (0.0, 0.0, -100.0)  # under the ground: out of every view
RENDER_NEAR = 0.05  # below the 0.2 m clip so that close obstacles are not cut by the near plane


class VariantScene:
    """A PyBullet scene of one obstacle variant, with UAV bodies that mirror the flight."""

    def __init__(self, config: SimConfig, num_uavs: int):
        p = import_pybullet()  # before pybullet_utils, which imports it too
        from pybullet_utils import bullet_client

        self.config = config
        with _quiet_stdout():  # PyBullet's C code prints a banner per connection
            self.client = bullet_client.BulletClient(connection_mode=p.DIRECT)
        self.renderer = p.ER_TINY_RENDERER
        if config.renderer == "egl":
            self.renderer = _load_egl(self.client)
        ground = self.client.createVisualShape(p.GEOM_BOX, halfExtents=[200, 200, 0.05])
        self.client.createMultiBody(baseMass=0, baseVisualShapeIndex=ground, basePosition=[0, 0, -0.05])
        body = self.client.createVisualShape(p.GEOM_BOX, halfExtents=[s / 2 for s in config.body_size])
        self.uavs = [self.client.createMultiBody(baseMass=0, baseVisualShapeIndex=body, basePosition=PARKED)
                     for _ in range(num_uavs)]
        self.obstacles: list[int] = []
        self._visuals: dict[str, int] = {}
        self.synced_version = -1

    def set_obstacles(self, shapes: list[str], positions: np.ndarray, yaws: np.ndarray) -> None:
        for body in self.obstacles:
            self.client.removeBody(body)
        self.obstacles = []
        for name, position, yaw in zip(shapes, positions, yaws):
            if name not in self._visuals:
                self._visuals[name] = obstacle_shape(name, self.config).create_visual(self.client)
            self.obstacles.append(self.client.createMultiBody(
                baseMass=0, baseVisualShapeIndex=self._visuals[name], basePosition=position.tolist(),
                baseOrientation=geometry.quaternion_from_euler(0, 0, float(yaw))))

    def sync(self, positions: np.ndarray, euler: np.ndarray, visible: np.ndarray, version: int) -> None:
        if version == self.synced_version:
            return
        for body, position, angles, show in zip(self.uavs, positions, euler, visible):
            if show:
                self.client.resetBasePositionAndOrientation(body, position.tolist(),
                                                            geometry.quaternion_from_euler(*angles))
            else:
                self.client.resetBasePositionAndOrientation(body, PARKED, (0, 0, 0, 1))
        self.synced_version = version

    def zbuffer(self, view: list[float], projection: list[float]) -> np.ndarray:
        size = self.config.image_size
        _, _, _, depth, _ = self.client.getCameraImage(
            size, size, viewMatrix=view, projectionMatrix=projection, renderer=self.renderer,
            flags=self.client.ER_NO_SEGMENTATION_MASK, shadow=0)
        return np.asarray(depth, dtype=np.float32).reshape(size, size)

    def close(self) -> None:
        try:
            self.client.disconnect()
        except Exception:  # already gone at interpreter exit
            pass


class DepthCamera:
    """Front camera rigidly attached to the body (it tilts with the UAV)."""

    def __init__(self, config: SimConfig):
        p = import_pybullet()

        self.config = config
        self.projection = p.computeProjectionMatrixFOV(config.fov_deg, 1.0, RENDER_NEAR, config.depth_max)
        self.scale = (geometry.ray_scale(config.image_size, config.image_size, config.fov_deg)
                      if config.depth_mode == "perspective" else None)
        self.mount = np.array([config.body_size[0] / 2 + 0.01, 0.0, 0.0])
        self._p = p

    def view_matrices(self, positions: np.ndarray, euler: np.ndarray) -> list:
        rotations = geometry.rotation_matrices(euler[:, 0], euler[:, 1], euler[:, 2])
        eyes = positions + rotations @ self.mount
        forward, up = rotations[:, :, 0], rotations[:, :, 2]
        return [self._p.computeViewMatrix(eye.tolist(), (eye + f).tolist(), u.tolist())
                for eye, f, u in zip(eyes, forward, up)]

    def to_depth(self, zbuffer: np.ndarray) -> np.ndarray:
        """z-buffer -> metres (planar or along the ray), clipped to [depth_min, depth_max]."""
        depth = geometry.zbuffer_to_planar(zbuffer, RENDER_NEAR, self.config.depth_max)
        if self.scale is not None:
            depth *= self.scale
        np.minimum(depth, self.config.depth_max, out=depth)
        return np.maximum(depth, self.config.depth_min, out=depth)


@contextlib.contextmanager
def _quiet_stdout(fds: tuple[int, ...] = (1,)):
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(fd) for fd in fds]
    devnull = os.open(os.devnull, os.O_WRONLY)
    for fd in fds:
        os.dup2(devnull, fd)
    try:
        yield
    finally:
        for fd, copy in zip(fds, saved):
            os.dup2(copy, fd)
            os.close(copy)
        os.close(devnull)


def import_pybullet():
    """pybullet, its C code's "pybullet build time" banner on stderr kept out of crl's one-line errors."""
    if "pybullet" not in sys.modules:
        with _quiet_stdout((1, 2)):
            import pybullet  # noqa: F401
    return sys.modules["pybullet"]


def _load_egl(client) -> int:
    import pkgutil

    import pybullet as p

    egl = pkgutil.get_loader("eglRenderer")
    plugin = client.loadPlugin(egl.get_filename(), "_eglRendererPlugin") if egl else -1
    if plugin < 0:
        raise UserError("renderer 'egl' is not available on this machine (no EGL plugin); use renderer 'tiny'")
    return p.ER_BULLET_HARDWARE_OPENGL
