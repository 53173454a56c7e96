"""Pure geometry, shapes, scene layout and reward against hand-computed values."""

import numpy as np
import pytest

from crl.config import SimConfig
from crl.sim import geometry
from crl.sim.shapes import SHAPES, make_shape
from crl.sim.world import sample_scene, step_reward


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
    lengths = np.linalg.norm(a.goals - a.starts, axis=1)
    assert (lengths <= cfg.max_start_goal_distance).all()
    assert (np.abs(points[:, :2]) <= 8).all() and (points[:, 2] >= cfg.min_altitude).all()
    assert len(a.obstacle_shapes) == 4 and set(a.obstacle_shapes) == {"cube"}


def test_reward_matches_the_papers_formula():
    cfg = SimConfig()
    r = step_reward(np.array([5.0, 5.0, 1.0, 3.0]), np.array([4.0, 4.5, 0.3, 2.0]),
                    arrived=np.array([False, False, True, False]), crashed=np.array([False, False, False, True]),
                    d_min=np.array([10.0, 2.0, 6.0, 1.0]), config=cfg)
    expected = [3 * 1.0, 3 * 0.5 - 0.05 * 3.0, 50.0, 3 * 1.0 - 10.0]
    np.testing.assert_allclose(r, expected, rtol=1e-6)
