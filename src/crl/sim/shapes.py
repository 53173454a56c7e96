"""Obstacle shapes at a comparable size: their geometry and their PyBullet visuals, registered by name.

``size`` is the cube's side; the sphere and cylinder have that diameter, the cuboid is
size x size x 2 size (the paper's 0.1 x 0.1 x 0.2 m), the triangle prism has sides and height
``size``, the pentahedron (square pyramid) a size x size base and height ``size``.

Sizing rules (``SimConfig.shape_sizing``): ``equal`` builds every shape at ``obstacle_size`` as above,
so the shapes block different shares of the paths (the pentahedron a third of the cube's volume);
``paths`` (the default) scales each shape by its ``path_scale`` so that, placed as the world places
obstacles, it blocks as many of the UAVs' start-goal paths as the cube (``crl.sim.world.path_blocking``),
and "unseen - cube" compares shapes, not sizes; ``matched`` (this round's first rule, kept so runs made
with it mean what they meant) scales by ``blocking_scale``, matched on straight lines through a uniform
window (``geometry.blocked_area``), which undercounts how often flat-topped and low shapes meet a path.

A new shape is one class decorated with ``@register_shape("name")``: a convex polytope gives
only ``mesh`` (distance, bounding radius, visual and the figures' outlines follow from it); a curved
shape gives ``distance``, ``bounding_radius``, ``create_visual`` and ``surface`` (a tessellation the
figures draw; without it they draw its bounding sphere). Registering a shape changes no existing
scene: ``mixed`` draws from the names in ``SimConfig.mixed_shapes``, not from this registry.
"""

from __future__ import annotations

import functools
from typing import ClassVar

import numpy as np

from crl.registry import Registry
from crl.sim import geometry

NAME_BYTES = 16
"""Datasets store shape names as 16 ASCII bytes (``crl.data.schema.TEXT``): longer names are refused."""

SCENE_VARIANTS = ("mixed", "none")
"""Scene variants beside the shapes: ``mixed`` draws one of ``SimConfig.mixed_shapes`` per obstacle, ``none``
renders no obstacles."""


SURFACE_SEGMENTS = 48
"""Segments around a curved shape's ``surface``: its outline is within 0.25 % of the true circle."""


def _check_shape_name(name: str) -> None:
    if name in SCENE_VARIANTS:
        raise ValueError(f"shape name {name!r} is taken by a scene variant ({', '.join(SCENE_VARIANTS)})")
    if not name.isascii() or len(name.encode()) > NAME_BYTES:
        raise ValueError(f"shape name {name!r} must be ASCII of at most {NAME_BYTES} bytes (datasets store it so)")


class Shape:
    """One obstacle of extent ``size`` metres in its own frame (centred, yawed about z)."""

    name: ClassVar[str] = ""
    seen: ClassVar[bool] = False
    """Whether the paper's training meets this shape (cube and sphere); the shapes suite labels rows by it."""
    blocking_scale: ClassVar[float | None] = None
    """Size multiplier under ``matched`` sizing, precomputed by ``matched_scale`` at ``MATCHED_AT``; ``None``
    (a plug-in shape) computes it on first use."""
    path_scale: ClassVar[float | None] = None
    """Size multiplier under ``paths`` sizing, precomputed by ``crl.sim.world.solve_path_scale``; ``None`` (a
    plug-in shape) solves it on first use in each process (seconds; set it on the class to skip that)."""

    def __init__(self, size: float):
        self.size = float(size)

    @functools.cached_property
    def bounding_radius(self) -> float:
        """Radius of the smallest centred sphere holding the shape (a cheap first crash test)."""
        return float(np.linalg.norm(self.mesh()[0], axis=1).max())

    def distance(self, local: np.ndarray) -> np.ndarray:
        """Signed distance from points [..., 3] in the obstacle frame to the surface."""
        return geometry.convex_distance(local, *self._planes)

    @functools.cached_property
    def _planes(self) -> tuple[np.ndarray, np.ndarray]:
        return _planes(*self.mesh())

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """Vertices [V, 3] and outward-wound triangles [T, 3] of a polytope shape."""
        raise ValueError(f"{self.name} has an analytic shape, not a mesh")

    def surface(self) -> tuple[np.ndarray, np.ndarray]:
        """Vertices [V, 3] and outward-wound triangles [T, 3] of the surface the figures draw: a polytope's
        ``mesh``; a curved shape's tessellation (``SURFACE_SEGMENTS`` around)."""
        if type(self).mesh is Shape.mesh:  # a curved plug-in shape that tessellates nothing
            return sphere_surface(self.bounding_radius)
        return self.mesh()

    def outline(self, centre: np.ndarray, yaw: float, axes: tuple[int, int] = (0, 1)) -> np.ndarray:
        """The obstacle at ``centre`` turned by ``yaw`` (as the world places it), seen along the world axis not in
        ``axes``: the corners [K, 2] of its silhouette in world coordinates ``axes``, counter-clockwise. The shapes
        are convex, so the silhouette is the hull of the projected ``surface`` vertices."""
        vertices = geometry.to_world(self.surface()[0], np.asarray(centre, np.float64), yaw)
        return geometry.convex_hull_2d(vertices[:, list(axes)])

    def create_visual(self, client) -> int:
        """A PyBullet visual shape (no collision: crashes are checked geometrically)."""
        import pybullet as p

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


SHAPES: Registry[type[Shape]] = Registry("shape", check_name=_check_shape_name)


def register_shape(name: str, seen: bool = False):
    """Class decorator: register a ``Shape`` subclass under ``name``."""

    def add(cls: type[Shape]) -> type[Shape]:
        cls.name, cls.seen = name, seen
        return SHAPES.register(name, cls)

    return add


SIZINGS = ("paths", "matched", "equal")
"""``SimConfig.shape_sizing`` rules; a config stored before the field existed meant ``equal``."""
MATCHED_AT = (1.5, 0.15)
"""(obstacle size, collision radius) of the study world, where the built-in ``blocking_scale`` values were solved.
The scale hardly depends on them (the clearance is a tenth of the size): tests/test_sim_geometry.py checks it."""


def make_shape(name: str, size: float, sizing: str = "equal") -> Shape:
    """Shape ``name`` for an ``obstacle_size`` of ``size`` under the ``equal`` or ``matched`` rule (``paths``
    needs the world's placement: ``crl.sim.world.obstacle_shape``)."""
    cls = SHAPES.get(name)
    if sizing == "equal":
        return cls(size)
    if sizing != "matched":
        raise ValueError(f"shape sizing {sizing!r} is not built here; known: equal, matched "
                         "(paths: crl.sim.world.obstacle_shape)")
    scale = cls.blocking_scale if cls.blocking_scale is not None else matched_scale(name, *MATCHED_AT)
    return cls(size * scale)


@functools.cache
def matched_scale(name: str, size: float, clearance: float, reference: str = "cube", iterations: int = 6) -> float:
    """The size multiplier at which shape ``name`` blocks as many straight lines as the ``reference`` at ``size``.

    Blocked area grows about as the square of the size, so each step rescales by the square root of the
    area ratio; six steps settle it to well under a percent.
    """

    def area(shape: Shape) -> float:
        return geometry.blocked_area(shape.distance, shape.bounding_radius, clearance)

    target, scale = area(SHAPES.get(reference)(size)), 1.0
    for _ in range(iterations):
        scale *= float(np.sqrt(target / area(SHAPES.get(name)(size * scale))))
    return scale


def seen_shapes() -> tuple[str, ...]:
    return tuple(name for name, cls in SHAPES.items() if cls.seen)


def variant_names() -> tuple[str, ...]:
    """What an obstacle variant may be: every registered shape, ``mixed`` and ``none``."""
    return SHAPES.names() + SCENE_VARIANTS


def _outward(vertices: np.ndarray, triangles: list[list[int]]) -> tuple[np.ndarray, np.ndarray]:
    """``vertices`` and ``triangles`` of a convex surface about the origin, each triangle wound to face outward."""
    wound = np.array(triangles)
    a, b, c = vertices[wound[:, 0]], vertices[wound[:, 1]], vertices[wound[:, 2]]
    inward = np.einsum("ij,ij->i", np.cross(b - a, c - a), a + b + c) < 0
    wound[inward] = wound[inward][:, ::-1]
    return vertices, wound


def revolved_surface(radii: np.ndarray, heights: np.ndarray,
                     segments: int = SURFACE_SEGMENTS) -> tuple[np.ndarray, np.ndarray]:
    """The surface swept about z by the profile (``radii``, ``heights``), bottom to top: a ring of ``segments``
    vertices per profile point, one vertex where the radius is 0 (a pole or a cap's centre)."""
    angles = 2 * np.pi * np.arange(segments) / segments
    vertices: list[np.ndarray] = []
    rings = []
    for radius, height in zip(radii, heights):
        if radius == 0:
            rings.append([len(vertices)] * segments)
            vertices.append(np.array([0.0, 0.0, height]))
        else:
            rings.append(list(range(len(vertices), len(vertices) + segments)))
            ring = np.stack([radius * np.cos(angles), radius * np.sin(angles), np.full(segments, height)], -1)
            vertices += list(ring)
    triangles = []
    for lower, upper in zip(rings, rings[1:]):
        for j in range(segments):
            k = (j + 1) % segments
            if lower[j] != lower[k]:
                triangles.append([lower[j], lower[k], upper[k]])
            if upper[j] != upper[k]:
                triangles.append([lower[j], upper[k], upper[j]])
    return _outward(np.array(vertices), triangles)


def sphere_surface(radius: float, segments: int = SURFACE_SEGMENTS) -> tuple[np.ndarray, np.ndarray]:
    """A UV sphere: ``segments`` around, ``segments // 2`` bands from pole to pole (the equator a ring of it)."""
    polar = np.pi * np.arange(segments // 2 + 1) / (segments // 2)
    radii = radius * np.sin(polar)
    radii[[0, -1]] = 0.0
    return revolved_surface(radii, -radius * np.cos(polar), segments)


def _planes(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit outward normals and offsets of a convex mesh's faces."""
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    normals = np.cross(b - a, c - a)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return normals, np.einsum("ij,ij->i", normals, a)


class _Box(Shape):
    def half_extents(self) -> np.ndarray:
        raise NotImplementedError

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * self.half_extents()
        # Corner i is at + along x, y, z where bit 2, 1, 0 of i is set; the sides -x, +x, -y, +y, -z, +z:
        sides = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
        return _outward(corners, [triangle for a, b, c, d in sides for triangle in ([a, b, c], [a, c, d])])

    @functools.cached_property
    def bounding_radius(self) -> float:
        return float(np.linalg.norm(self.half_extents()))

    def distance(self, local: np.ndarray) -> np.ndarray:
        return geometry.box_distance(local, self.half_extents())

    def create_visual(self, client) -> int:
        import pybullet as p

        return client.createVisualShape(p.GEOM_BOX, halfExtents=self.half_extents().tolist())


@register_shape("cube", seen=True)
class Cube(_Box):
    blocking_scale = path_scale = 1.0
    def half_extents(self) -> np.ndarray:
        return np.full(3, self.size / 2)

    @functools.cached_property
    def bounding_radius(self) -> float:
        return float(np.sqrt(3) / 2 * self.size)


@register_shape("sphere", seen=True)
class Sphere(Shape):
    blocking_scale, path_scale = 1.3391, 1.3487
    @functools.cached_property
    def bounding_radius(self) -> float:
        return self.size / 2

    def distance(self, local: np.ndarray) -> np.ndarray:
        return geometry.sphere_distance(local, self.size / 2)

    def surface(self) -> tuple[np.ndarray, np.ndarray]:
        return sphere_surface(self.size / 2)

    def create_visual(self, client) -> int:
        import pybullet as p

        return client.createVisualShape(p.GEOM_SPHERE, radius=self.size / 2)


@register_shape("triangle")
class TrianglePrism(Shape):
    blocking_scale, path_scale = 1.0914, 1.1564
    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        s = self.size
        r = s / np.sqrt(3)  # circumradius of the equilateral triangle
        angles = np.radians([90, 210, 330])
        ring = np.stack([r * np.cos(angles), r * np.sin(angles)], -1)
        vertices = np.concatenate([np.c_[ring, np.full(3, -s / 2)], np.c_[ring, np.full(3, s / 2)]])
        faces = np.array([[0, 2, 1], [3, 4, 5], [0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4], [2, 0, 3], [2, 3, 5]])
        return vertices, faces


@register_shape("cylinder")
class Cylinder(Shape):
    blocking_scale, path_scale = 1.1144, 1.1487
    @functools.cached_property
    def bounding_radius(self) -> float:
        return float(self.size / np.sqrt(2))

    def distance(self, local: np.ndarray) -> np.ndarray:
        return geometry.cylinder_distance(local, self.size / 2, self.size / 2)

    def surface(self) -> tuple[np.ndarray, np.ndarray]:
        r = h = self.size / 2
        return revolved_surface(np.array([0.0, r, r, 0.0]), np.array([-h, -h, h, h]))

    def create_visual(self, client) -> int:
        import pybullet as p

        return client.createVisualShape(p.GEOM_CYLINDER, radius=self.size / 2, length=self.size)


@register_shape("pentahedron")
class SquarePyramid(Shape):
    blocking_scale, path_scale = 1.3164, 1.3923
    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        h = self.size / 2
        vertices = np.array([[-h, -h, -h], [h, -h, -h], [h, h, -h], [-h, h, -h], [0, 0, h]])
        faces = np.array([[0, 2, 1], [0, 3, 2], [0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]])
        return vertices, faces


@register_shape("cuboid")
class Cuboid(_Box):
    blocking_scale, path_scale = 0.7159, 0.7569
    def half_extents(self) -> np.ndarray:
        return np.array([self.size / 2, self.size / 2, self.size])

    @functools.cached_property
    def bounding_radius(self) -> float:
        return float(np.sqrt(1.5) * self.size)


def scene_shapes(variant: str, count: int, rng: np.random.Generator, mixed_shapes) -> list[str]:
    """Shape names of ``count`` obstacles for a scene variant.

    ``mixed`` draws from ``mixed_shapes``, all different while there are enough of them (the paper's
    mixed scene holds four different ones); beyond that each appears as evenly as the count allows.
    """
    if variant == "mixed":
        pool = tuple(mixed_shapes)
        rounds = -(-count // len(pool))  # whole permutations, cut to ``count``
        drawn = np.concatenate([rng.permutation(pool) for _ in range(rounds)])[:count] if count else []
        return [str(s) for s in drawn]
    if variant == "none":
        return []
    return [variant] * count
