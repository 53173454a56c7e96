"""Pure geometry, shapes, scene layout and reward against hand-computed values."""

import dataclasses

import numpy as np
import pytest

from crl.config import SimConfig
from crl.sim import geometry
from crl.sim.shapes import SHAPES, make_shape, scene_shapes
from crl.sim.world import detect_crashes, sample_scene, step_reward

UNSEEN = SimConfig().mixed_shapes


def test_zbuffer_conversion_hits_the_planes():
    near, far = 0.05, 20.0
    planar = geometry.zbuffer_to_planar(np.array([0.0, 1.0]), near, far)
    np.testing.assert_allclose(planar, [near, far])


def test_ray_scale_is_one_on_axis_and_sqrt3_in_corners_at_90_degrees():
    scale = geometry.ray_scale(101, 101, 90.0)
    assert scale[50, 50] == pytest.approx(1.0)
    assert scale[0, 0] == pytest.approx(np.sqrt(1 + 2 * (100 / 101) ** 2), rel=1e-5)


def test_rotations_are_orthonormal_and_yaw_turns_x_into_y():
    r = geometry.rotation_matrices(np.array([0.3]), np.array([-0.2]), np.array([1.1]))[0]
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    yaw_only = geometry.rotation_matrices(np.zeros(1), np.zeros(1), np.array([np.pi / 2]))[0]
    np.testing.assert_allclose(yaw_only @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_world_to_heading_puts_the_goal_ahead():
    goal = geometry.world_to_heading(np.array([[0.0, 3.0, 1.0]]), np.array([np.pi / 2]))
    np.testing.assert_allclose(goal, [[3.0, 0.0, 1.0]], atol=1e-12)


@pytest.mark.parametrize("name", SHAPES)
def test_shapes_have_comparable_size_and_a_surface(name):
    shape = make_shape(name, 1.0)
    assert shape.distance(np.zeros((1, 3)))[0] < 0  # centre is inside
    assert shape.distance(np.array([[3.0, 0, 0]]))[0] > 1.5  # far point is outside
    # Straight below the centre every shape's surface is a horizontal face (or the sphere's pole):
    # going 0.3 m further down adds exactly 0.3 m.
    below = shape.distance(np.array([[0, 0, -1.5], [0, 0, -1.8]]))
    assert below[0] > 0 and below[1] - below[0] == pytest.approx(0.3, abs=1e-9)
    assert shape.bounding_radius >= np.abs(shape.distance(np.zeros((1, 3))))[0]


def test_convex_hull_2d_drops_inner_and_edge_points_and_runs_counter_clockwise():
    points = np.array([[1, 1], [0, 0], [2, 0], [2, 2], [0, 2], [1, 0], [0.5, 1.5]])
    np.testing.assert_array_equal(geometry.convex_hull_2d(points), [[0, 0], [2, 0], [2, 2], [0, 2]])


def test_to_world_undoes_to_local():
    points, centre = np.random.default_rng(0).normal(size=(5, 3)), np.array([1.0, -2.0, 4.0])
    np.testing.assert_allclose(geometry.to_world(geometry.to_local(points, centre, 0.7), centre, 0.7), points)


def test_a_triangle_prism_is_drawn_as_its_turned_triangle_from_above_and_a_rectangle_from_the_side():
    """Issue 33: the trajectory figure drew a triangle prism as a square. Its outline is the simulator's own
    triangle, placed as PyBullet places the visual (``quaternion_from_euler(0, 0, yaw)``, i.e. Rz(yaw))."""
    shape, centre, yaw = SHAPES.get("triangle")(2.0), np.array([1.0, -3.0, 5.0]), 0.7
    vertices, _ = shape.mesh()
    placed = vertices @ geometry.rotation_matrices(np.zeros(1), np.zeros(1), np.array([yaw]))[0].T + centre
    top = shape.outline(centre, yaw, (0, 1))
    assert len(top) == 3
    np.testing.assert_allclose(np.sort(top, axis=0), np.sort(placed[:3, :2], axis=0), atol=1e-12)
    # On the crash geometry's surface at every height of the prism, and just outside it beyond each corner.
    for z in (centre[2] - 0.9, centre[2], centre[2] + 0.9):
        corners = np.c_[top, np.full(3, z)]
        np.testing.assert_allclose(shape.distance(geometry.to_local(corners, centre, yaw)), 0.0, atol=1e-9)
        beyond = centre + 1.01 * (corners - centre) * [1, 1, 0] + [0, 0, z - centre[2]]
        assert (shape.distance(geometry.to_local(beyond, centre, yaw)) > 0).all()
    front = shape.outline(centre, yaw, (0, 2))
    x, z = placed[:, 0], placed[:, 2]
    np.testing.assert_allclose(np.sort(front, axis=0), [[x.min(), z.min()], [x.min(), z.min()],
                                                        [x.max(), z.max()], [x.max(), z.max()]], atol=1e-12)


@pytest.mark.parametrize("name", SHAPES)
def test_every_shape_is_drawn_from_a_closed_outward_surface_on_its_crash_geometry(name):
    shape, centre, yaw = SHAPES.get(name)(2.0), np.array([0.5, 1.0, 4.0]), -1.2
    vertices, triangles = shape.surface()
    np.testing.assert_allclose(shape.distance(vertices), 0.0, atol=1e-9)  # the vertices lie on the shape
    a, b, c = vertices[triangles[:, 0]], vertices[triangles[:, 1]], vertices[triangles[:, 2]]
    assert (np.einsum("ij,ij->i", np.cross(b - a, c - a), a + b + c) > 0).all()  # every triangle faces out
    grid = (np.arange(64) + 0.5) / 16 - 2  # cells of 1/16 m over [-2, 2]^3: the shape's volume counted
    inside = (shape.distance(np.stack(np.meshgrid(grid, grid, grid), -1)) < 0).sum() / 16 ** 3
    volume = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6  # closed: the divergence theorem holds
    assert volume == pytest.approx(inside, rel=0.03)
    for axes in ((0, 1), (0, 2), (1, 2)):
        outline = shape.outline(centre, yaw, axes)
        x, y = outline.T
        assert len(outline) >= 3 and np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)) > 0  # counter-clockwise
        corners = np.zeros((len(outline), 3))
        corners[:, list(axes)] = outline
        other = 3 - sum(axes)
        # Each corner of the silhouette is a surface point seen edge-on: some depth along the hidden axis touches it.
        depths = centre[other] + np.linspace(-2, 2, 801)
        seen = np.repeat(corners[:, None], len(depths), axis=1)
        seen[..., other] = depths
        touching = np.abs(shape.distance(geometry.to_local(seen, centre, yaw))).min(axis=1)
        assert touching.max() < 0.01


def test_a_cube_turned_by_a_quarter_turn_has_the_same_square_from_above():
    cube = SHAPES.get("cube")(2.0)
    square = [[-1, -1], [1, -1], [1, 1], [-1, 1]]
    np.testing.assert_allclose(cube.outline(np.zeros(3), 0.0, (0, 1)), square, atol=1e-12)
    np.testing.assert_allclose(np.sort(cube.outline(np.zeros(3), np.pi / 2, (0, 1)), axis=0), np.sort(square, axis=0),
                               atol=1e-12)
    diamond = cube.outline(np.zeros(3), np.pi / 4, (0, 1))
    np.testing.assert_allclose(np.abs(diamond).max(axis=0), [np.sqrt(2), np.sqrt(2)])


def test_box_and_sphere_distances_are_exact():
    cube, sphere = make_shape("cube", 1.0), make_shape("sphere", 1.0)
    assert cube.distance(np.array([[1.5, 1.5, 0.0]]))[0] == pytest.approx(np.sqrt(2))
    assert sphere.distance(np.array([[0.0, 2.0, 0.0]]))[0] == pytest.approx(1.5)


def test_scene_respects_arena_separation_and_distance_and_is_seeded():
    cfg = SimConfig()
    a = sample_scene(cfg, np.random.default_rng([7, 0]))
    b = sample_scene(cfg, np.random.default_rng([7, 0]))
    np.testing.assert_array_equal(a.starts, b.starts)
    points = np.concatenate([a.starts, a.goals, a.obstacle_positions])
    d = geometry.pairwise_distances(points)
    assert d.min() >= cfg.min_separation - 1e-9
    horizontal = np.linalg.norm(a.goals[:, :2] - a.starts[:, :2], axis=1)
    assert ((8.0 <= horizontal) & (horizontal <= 10.0)).all()  # the authors' 8-10 m
    assert (np.abs(points[:, :2]) <= 8).all()
    assert len(a.obstacle_shapes) == 4 and set(a.obstacle_shapes) == {"cube"}


def test_starts_goals_and_obstacles_fly_in_the_band_above_the_floor():
    cfg = SimConfig()
    assert cfg.flight_band == (3.0, 7.0)
    heights = np.concatenate([
        np.concatenate([s.starts, s.goals, s.obstacle_positions])[:, 2]
        for s in (sample_scene(cfg, np.random.default_rng([seed, 0])) for seed in range(20))])
    assert (heights >= 3.0).all() and (heights <= 7.0).all()
    assert heights.min() < 3.5 and heights.max() > 6.5  # the whole 4 m band is used
    low = sample_scene(dataclasses.replace(cfg, flight_band=(1.0, 2.0), start_goal_distance=(2.0, 12.0)),
                       np.random.default_rng(0))
    assert (np.concatenate([low.starts, low.goals])[:, 2] <= 2.0).all()


def test_the_floor_stays_a_crash_and_the_ceiling_sits_above_the_band():
    cfg = SimConfig()
    scene = sample_scene(cfg, np.random.default_rng(0))
    positions = np.array([[0.0, 0.0, 0.05], [0.0, 0.0, 8.5], [0.0, 0.0, 9.5]])
    kinds = detect_crashes(positions, np.ones(3, bool),
                           dataclasses.replace(scene, obstacle_positions=np.zeros((0, 3)), obstacle_yaws=np.zeros(0),
                                               obstacle_shapes=[]), cfg)
    assert kinds == ["floor", "", "out_of_volume"]


def test_mixed_draws_different_unseen_shapes():
    for seed in range(10):
        shapes = scene_shapes("mixed", 4, np.random.default_rng(seed), UNSEEN)
        assert len(set(shapes)) == 4 and set(shapes) <= set(UNSEEN)
    six = scene_shapes("mixed", 6, np.random.default_rng(0), UNSEEN)
    assert set(six) == set(UNSEEN) and max(six.count(s) for s in six) == 2  # as even as six allows


def test_reward_matches_the_papers_formula():
    cfg = SimConfig()
    r = step_reward(np.array([5.0, 5.0, 1.0, 3.0]), np.array([4.0, 4.5, 0.3, 2.0]),
                    arrived=np.array([False, False, True, False]), crashed=np.array([False, False, False, True]),
                    d_min=np.array([10.0, 2.0, 6.0, 1.0]), config=cfg)
    expected = [3 * 1.0, 3 * 0.5 - 0.05 * 3.0, 50.0, 3 * 1.0 - 10.0]
    np.testing.assert_allclose(r, expected, rtol=1e-6)


def test_floor_distance_in_view_of_a_level_camera():
    # PyBullet samples the bottom pixel row on the lower edge of the field of view: 45 deg down at 90 deg.
    position, level = np.array([[0.0, 0.0, 3.0], [0.0, 0.0, 6.0]]), np.zeros((2, 3))
    planar = geometry.floor_distance_in_view(position, level, 90.0, 32, perspective=False)
    np.testing.assert_allclose(planar, [3.0, 6.0])
    ray = geometry.floor_distance_in_view(position, level, 90.0, 32, perspective=True)
    np.testing.assert_allclose(ray, np.array([3.0, 6.0]) * geometry.ray_scale(32, 32, 90.0)[-1].min(), rtol=1e-6)
    nose_up = geometry.floor_distance_in_view(position[:1], np.array([[0.0, -0.9, 0.0]]), 90.0, 32)
    assert nose_up[0] == np.inf  # pitched up past 45 deg: no floor in the frame
