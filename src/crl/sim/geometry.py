"""Pure geometry: rotations, frames, depth-buffer conversion and obstacle distances.

Everything here is a function of arrays, batched over a leading axis where that is cheap,
so the simulator, the scripted policy and the tests share one implementation.
"""

from __future__ import annotations

import numpy as np


def rotation_matrices(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Body-to-world rotations R = Rz(yaw) Ry(pitch) Rx(roll), shape [N, 3, 3]."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.stack(
        [
            np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
            np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
            np.stack([-sp, cp * sr, cp * cr], -1),
        ],
        -2,
    )


def world_to_heading(vectors: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Express world vectors [N, 3] in each UAV's heading frame (x forward, z up, no tilt)."""
    c, s = np.cos(yaw), np.sin(yaw)
    x, y, z = vectors[..., 0], vectors[..., 1], vectors[..., 2]
    return np.stack([c * x + s * y, -s * x + c * y, z], -1)


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2 * np.pi) - np.pi


def quaternion_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) quaternion of R = Rz(yaw) Ry(pitch) Rx(roll), as PyBullet expects."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return (
        float(sr * cp * cy - cr * sp * sy),
        float(cr * sp * cy + sr * cp * sy),
        float(cr * cp * sy - sr * sp * cy),
        float(cr * cp * cy + sr * sp * sy),
    )


def zbuffer_to_planar(zbuffer: np.ndarray, near: float, far: float) -> np.ndarray:
    """OpenGL depth buffer in [0, 1] to distance along the optical axis (metres)."""
    return far * near / (far - (far - near) * zbuffer)


def ray_scale(height: int, width: int, fov_deg: float) -> np.ndarray:
    """Per-pixel factor sqrt(1 + u^2 + v^2) turning planar depth into distance along the ray."""
    tan_half = np.tan(np.radians(fov_deg) / 2)
    u = (2 * (np.arange(width) + 0.5) / width - 1) * tan_half * width / height
    v = (2 * (np.arange(height) + 0.5) / height - 1) * tan_half
    return np.sqrt(1 + u[None, :] ** 2 + v[:, None] ** 2).astype(np.float32)


def box_distance(local: np.ndarray, half_extents: np.ndarray) -> np.ndarray:
    """Signed distance from points [..., 3] (box frame) to an axis-aligned box."""
    q = np.abs(local) - half_extents
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    inside = np.minimum(q.max(axis=-1), 0.0)
    return outside + inside


def sphere_distance(local: np.ndarray, radius: float) -> np.ndarray:
    return np.linalg.norm(local, axis=-1) - radius


def cylinder_distance(local: np.ndarray, radius: float, half_height: float) -> np.ndarray:
    """Signed distance to a z-axis cylinder centred at the origin."""
    radial = np.linalg.norm(local[..., :2], axis=-1) - radius
    axial = np.abs(local[..., 2]) - half_height
    q = np.stack([radial, axial], -1)
    return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)


def convex_distance(local: np.ndarray, normals: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Distance bound max_k(n_k . x - d_k) to a convex polytope of planes.

    Exact inside and on faces; near edges and corners it underestimates the distance, so
    crash checks with it are conservative by at most the collision radius.
    """
    return (local @ normals.T - offsets).max(axis=-1)


def to_local(points: np.ndarray, centre: np.ndarray, yaw: float) -> np.ndarray:
    """World points [..., 3] into an obstacle frame rotated by ``yaw`` about z."""
    d = points - centre
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1], d[..., 2]], -1)


def to_world(local: np.ndarray, centre: np.ndarray, yaw: float) -> np.ndarray:
    """Points [..., 3] of an obstacle frame rotated by ``yaw`` about z into the world (``to_local``'s inverse)."""
    c, s = np.cos(yaw), np.sin(yaw)
    x, y = local[..., 0], local[..., 1]
    return np.stack([c * x - s * y, s * x + c * y, local[..., 2]], -1) + centre


def convex_hull_2d(points: np.ndarray) -> np.ndarray:
    """The corners [K, 2] of the convex hull of points [N, 2], counter-clockwise from the lowest-leftmost, without
    points on its edges (Andrew's monotone chain)."""
    unique = np.unique(np.round(np.asarray(points, np.float64), 12), axis=0)  # sorted by x, then y
    if len(unique) < 3:
        return unique

    def half(ordered: np.ndarray) -> list[np.ndarray]:
        chain: list[np.ndarray] = []
        for point in ordered:
            while len(chain) >= 2 and _turn(chain[-2], chain[-1], point) <= 1e-12:  # not a left turn
                chain.pop()
            chain.append(point)
        return chain[:-1]  # its last point starts the other half

    return np.array(half(unique) + half(unique[::-1]))


def _turn(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    """z of (b - a) x (c - a): positive when a -> b -> c turns left."""
    return float((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))


def pairwise_distances(points: np.ndarray) -> np.ndarray:
    """[N, N] Euclidean distances, +inf on the diagonal."""
    d = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)
    np.fill_diagonal(d, np.inf)
    return d


def floor_distance_in_view(position: np.ndarray, euler: np.ndarray, fov_deg: float, image_size: int,
                           perspective: bool = True, mount: float = 0.0, chunk: int = 256) -> np.ndarray:
    """The smallest depth any pixel of a square front camera reads off the floor (z = 0), [N]; inf: not in view.

    Pixel rays as PyBullet's renderer samples them (row i at 2(i+1)/n - 1 of the half-height below the
    axis, column j at 2j/n - 1 of the half-width to the right; checked against rendered frames to 1e-4),
    converted like ``DepthCamera.to_depth``: planar, times ``ray_scale`` for perspective depth.
    ``mount`` is the camera's offset along the body x axis.
    """
    tan_half = np.tan(np.radians(fov_deg) / 2)
    below = (2 * (np.arange(image_size) + 1) / image_size - 1) * tan_half
    right = (2 * np.arange(image_size) / image_size - 1) * tan_half
    v, u = np.meshgrid(below, right, indexing="ij")
    rays = np.stack([np.ones(v.size), -u.ravel(), -v.ravel()], -1)  # camera = body frame: x forward, z up
    scale = ray_scale(image_size, image_size, fov_deg).ravel() if perspective else np.ones(v.size)
    rotations = rotation_matrices(euler[:, 0], euler[:, 1], euler[:, 2])
    eye_height = position[:, 2] + mount * rotations[:, 2, 0]
    nearest = np.empty(len(position))
    for first in range(0, len(position), chunk):
        rows = slice(first, first + chunk)
        down = -np.einsum("nj,rj->nr", rotations[rows, 2], rays)  # how fast each ray descends per metre forward
        with np.errstate(divide="ignore"):
            planar = np.where(down > 1e-9, eye_height[rows, None] / np.maximum(down, 1e-9), np.inf)
        nearest[rows] = (planar * scale[None]).min(axis=1)
    return nearest


def blocked_area(distance, reach: float, clearance: float, yaws: int = 16,
                 tilts: tuple[float, ...] = (-0.25, 0.0, 0.25), grid: int = 40, samples: int = 80) -> float:
    """Mean area (m^2) of the cross-section in which a straight flight line passes within ``clearance`` of a shape.

    ``distance`` maps local points [..., 3] to the signed surface distance of a shape centred at the origin;
    ``reach`` bounds its extent. Lines run along ``yaws`` evenly spaced headings at each vertical slope in
    ``tilts`` (paths climb or sink up to 4 m over 8-10 m), through a regular ``grid`` x ``grid`` window: the
    same lines for every shape, so two shapes' areas compare without sampling noise. It is the share of
    straight paths a shape blocks, up to the window's area: equal areas, equal blocking.
    """
    half = reach + clearance
    offsets = (np.arange(grid) + 0.5) / grid * 2 * half - half
    along = np.linspace(-half, half, samples)
    a, b, t = np.meshgrid(offsets, offsets, along, indexing="ij")
    hits = []
    for yaw in np.arange(yaws) * np.pi / yaws:  # a line and its reverse block alike: half a turn covers all
        for slope in tilts:
            direction = np.array([np.cos(yaw), np.sin(yaw), slope])
            direction /= np.linalg.norm(direction)
            side = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
            up = np.cross(direction, side)
            points = a[..., None] * side + b[..., None] * up + t[..., None] * direction
            hits.append((distance(points).min(axis=-1) < clearance).mean())
    return float(np.mean(hits) * (2 * half) ** 2)
