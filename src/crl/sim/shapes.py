"""The six obstacle shapes at a comparable size: their geometry and their PyBullet visuals.

``size`` is the cube's side; the sphere and cylinder have that diameter, the cuboid is
size x size x 2 size (the paper's 0.1 x 0.1 x 0.2 m), the triangle prism has sides and height
``size``, the pentahedron (square pyramid) a size x size base and height ``size``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from crl.config import UNSEEN_SHAPES
from crl.sim import geometry


@dataclass(frozen=True)
class Shape:
    name: str
    size: float

    @property
    def half_height(self) -> float:
        return self.size if self.name == "cuboid" else self.size / 2

    @functools.cached_property
    def bounding_radius(self) -> float:
        """Radius of the smallest centred sphere holding the shape (a cheap first crash test)."""
        s = self.size
        radii = {"cube": np.sqrt(3) / 2 * s, "cuboid": np.sqrt(1.5) * s, "sphere": s / 2, "cylinder": s / np.sqrt(2)}
        if self.name in radii:
            return float(radii[self.name])
        return float(np.linalg.norm(self.mesh()[0], axis=1).max())

    def distance(self, local: np.ndarray) -> np.ndarray:
        """Signed distance from points [..., 3] in the obstacle frame to the surface."""
        s = self.size
        if self.name == "cube":
            return geometry.box_distance(local, np.full(3, s / 2))
        if self.name == "cuboid":
            return geometry.box_distance(local, np.array([s / 2, s / 2, s]))
        if self.name == "sphere":
            return geometry.sphere_distance(local, s / 2)
        if self.name == "cylinder":
            return geometry.cylinder_distance(local, s / 2, s / 2)
        return geometry.convex_distance(local, *self._planes)

    @functools.cached_property
    def _planes(self) -> tuple[np.ndarray, np.ndarray]:
        return _planes(*self.mesh())

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """Vertices [V, 3] and outward-wound triangles [T, 3] of the polytope shapes."""
        s = self.size
        if self.name == "triangle":
            r = s / np.sqrt(3)  # circumradius of the equilateral triangle
            angles = np.radians([90, 210, 330])
            ring = np.stack([r * np.cos(angles), r * np.sin(angles)], -1)
            vertices = np.concatenate([np.c_[ring, np.full(3, -s / 2)], np.c_[ring, np.full(3, s / 2)]])
            faces = np.array([[0, 2, 1], [3, 4, 5], [0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4], [2, 0, 3], [2, 3, 5]])
            return vertices, faces
        if self.name == "pentahedron":
            h = s / 2
            vertices = np.array([[-h, -h, -h], [h, -h, -h], [h, h, -h], [-h, h, -h], [0, 0, h]])
            faces = np.array([[0, 2, 1], [0, 3, 2], [0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]])
            return vertices, faces
        raise ValueError(f"{self.name} has an analytic shape, not a mesh")

    def create_visual(self, client) -> int:
        """A PyBullet visual shape (no collision: crashes are checked geometrically)."""
        import pybullet as p

        s = self.size
        if self.name == "cube":
            return client.createVisualShape(p.GEOM_BOX, halfExtents=[s / 2] * 3)
        if self.name == "cuboid":
            return client.createVisualShape(p.GEOM_BOX, halfExtents=[s / 2, s / 2, s])
        if self.name == "sphere":
            return client.createVisualShape(p.GEOM_SPHERE, radius=s / 2)
        if self.name == "cylinder":
            return client.createVisualShape(p.GEOM_CYLINDER, radius=s / 2, length=s)
        vertices, faces = self.mesh()
        # One copy of each vertex per face, so every triangle gets its own flat normal.
        corners = vertices[faces.reshape(-1)]
        normals, _ = _planes(vertices, faces)
        return client.createVisualShape(
            p.GEOM_MESH,
            vertices=corners.tolist(),
            indices=list(range(len(corners))),
            normals=np.repeat(normals, 3, axis=0).tolist(),
        )


def _planes(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit outward normals and offsets of a convex mesh's faces."""
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    normals = np.cross(b - a, c - a)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return normals, np.einsum("ij,ij->i", normals, a)


def scene_shapes(variant: str, count: int, rng: np.random.Generator) -> list[str]:
    """Shape names of ``count`` obstacles for a scene variant; ``mixed`` draws unseen shapes."""
    if variant == "mixed":
        return [str(s) for s in rng.choice(UNSEEN_SHAPES, size=count)]
    if variant == "none":
        return []
    return [variant] * count
