"""Probe math against hand-computed values."""

import math

import numpy as np
import pytest

from crl.config import SimConfig
from crl.pretrain.probes import (
    correlation_matrix,
    fit_test_split,
    invariance_ratio,
    linear_classifier_accuracy,
    linear_r2,
    mean_abs_off_diagonal,
    nearest_visible_bearing,
)


def test_invariance_ratio_zero_for_identical_views():
    rng = np.random.default_rng(0)
    h = rng.normal(size=(50, 1, 8))
    ratio, intervention, random = invariance_ratio(np.concatenate([h, h], axis=1))
    assert ratio == 0.0 and intervention == 0.0 and random > 0


def test_invariance_ratio_near_one_when_views_are_unrelated():
    features = np.random.default_rng(1).normal(size=(2000, 2, 8))
    ratio, _, _ = invariance_ratio(features)
    assert ratio == pytest.approx(1.0, abs=0.03)


def test_invariance_ratio_by_hand():
    # Two instants, views differ by 1 along x; instants differ by 10 along y: intervention = 1.
    features = np.array([[[0, 0], [1, 0]], [[0, 10], [1, 10]]], dtype=float)
    ratio, intervention, random = invariance_ratio(features)
    assert intervention == 1.0
    assert math.sqrt(100) <= random <= math.sqrt(101)  # random pairs cross instants: 10 or sqrt(101)
    assert ratio == pytest.approx(1.0 / random)


def test_linear_classifier_separable_and_chance():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(400, 5))
    y = (x[:, 0] > 0).astype(int)
    assert linear_classifier_accuracy(x[:200], y[:200], x[200:], y[200:], 2) > 0.95
    noise_labels = rng.integers(0, 2, size=400)
    assert abs(linear_classifier_accuracy(x[:200], noise_labels[:200], x[200:], noise_labels[200:], 2) - 0.5) < 0.1


def test_linear_r2_exact_and_uninformative():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(300, 4))
    y = 2.0 * x[:, 1] - x[:, 3] + 5.0
    assert linear_r2(x[:150], y[:150], x[150:], y[150:], ridge=0.0) == pytest.approx(1.0, abs=1e-9)
    unrelated = rng.normal(size=300)
    assert linear_r2(x[:150], unrelated[:150], x[150:], unrelated[150:]) < 0.05


def test_correlation_matrix_by_hand():
    a = np.array([1.0, -1.0, 1.0, -1.0])
    features = np.stack([a, -a, np.ones(4)], axis=1)  # third dimension is constant
    expected = np.array([[1, -1, 0], [-1, 1, 0], [0, 0, 0]], dtype=float)
    assert np.allclose(correlation_matrix(features), expected)
    assert mean_abs_off_diagonal(np.eye(3)) == 0.0


def test_fit_test_split_by_episode_or_by_half():
    episodes = np.array([3, 3, 5, 5, 7, 7, 9])
    fit = fit_test_split(episodes)
    assert set(episodes[fit]) == {3, 7} and set(episodes[~fit]) == {5, 9}
    assert fit_test_split(np.zeros(5)).tolist() == [True, True, False, False, False]


def test_nearest_visible_bearing_by_hand():
    # UAV at the origin facing +y (yaw 90 deg), 90 deg field of view.
    pose = np.array([[0, 0, 1, 0, 0, math.pi / 2]], dtype=float)
    ahead_left = [-1.0, 3.0, 1.0]  # 3 m ahead, 1 m to the left: bearing +atan(1/3)
    far_ahead = [0.0, 9.0, 1.0]
    behind = [0.0, -1.0, 1.0]  # nearest, but outside the field of view
    bearing = nearest_visible_bearing(pose, np.array([[far_ahead, ahead_left, behind]]), fov_deg=90)
    assert bearing[0] == pytest.approx(math.atan2(1, 3))
    assert np.isnan(nearest_visible_bearing(pose, np.array([[behind]]), fov_deg=90)[0])


def test_linear_probes_on_invariant_features_that_carry_d_min():
    import torch

    from crl.pretrain.probes import Embeddings, linear_probes

    def embeddings(seed, n=300):
        rng = np.random.default_rng(seed)
        d_min = rng.uniform(0.5, 5.0, size=n)
        bearing = np.where(rng.random(n) < 0.8, rng.uniform(-0.7, 0.7, size=n), np.nan)
        view = np.stack([d_min, np.nan_to_num(bearing), rng.normal(size=n)], axis=1)
        features = np.stack([view, view], axis=1)  # both variants identical: shape is undecodable
        index = np.arange(n)
        return Embeddings(features, np.stack([d_min, d_min], 1), index, index, index, torch.zeros(1), bearing)

    result = linear_probes(embeddings(0), embeddings(1))
    assert result["d_min_r2"] == pytest.approx(1.0, abs=1e-3)
    assert result["bearing_r2"] == pytest.approx(1.0, abs=1e-3)
    assert result["shape_probe_accuracy"] == pytest.approx(0.5, abs=0.05)
    assert result["bearing_samples"] == int(np.isfinite(embeddings(1).bearing).sum())


def test_obstacle_surface_distance_on_a_scene_with_a_known_distance():
    from crl.pretrain.probes import surface_distances
    from crl.sim.shapes import make_shape
    from crl.sim.world import obstacle_surface_distance

    centres, yaws = np.array([[3.0, 0.0, 5.0], [0.0, 4.0, 5.0]]), np.array([0.0, 0.3])
    uav = np.array([[0.0, 0.0, 5.0], [3.0, 0.0, 7.0]])
    # A 1 m cube 3 m ahead (face at 2.5 m) and a 1 m sphere 4 m aside (surface at 3.5 m); the second UAV is
    # 2 m above the cube's centre, 1.5 m above its top face.
    cubes = [(make_shape("cube", 1.0), c, y) for c, y in zip(centres, yaws)]
    np.testing.assert_allclose(obstacle_surface_distance(uav, cubes), [2.5, 1.5])
    scene_of = {7: (centres, yaws, [["cube", "sphere"], ["none", "none"]])}
    distances = surface_distances(uav, np.array([7, 7]), scene_of, [0, 1], SimConfig(obstacle_size=1.0))
    np.testing.assert_allclose(distances[:, 0], [2.5, 1.5])
    assert np.isnan(distances[:, 1]).all()  # the ``none`` view has no obstacle to be near


def test_obstacle_rows_are_where_the_floor_is_not_nearest():
    import torch

    from crl.pretrain.probes import Embeddings

    d_min = np.array([[1.0, 1.0, 4.0], [4.0, 4.0, 4.0]])  # an obstacle at 1 m, then only the floor at 4 m
    e = Embeddings(np.zeros((2, 3, 2)), d_min, np.zeros(2), np.zeros(2), np.zeros(2), torch.zeros(1),
                   floor_distance=np.array([4.0, 4.0]))
    np.testing.assert_array_equal(e.obstacle_rows(), [[True, True, False], [False, False, False]])


def test_linear_probes_on_obstacle_rows_and_surface_distance():
    import torch

    from crl.pretrain.probes import Embeddings, linear_probes

    def embeddings(seed, n=400):
        rng = np.random.default_rng(seed)
        surface = rng.uniform(0.5, 8.0, size=n)
        floor = np.full(n, 5.0)
        d_min = np.minimum(surface, floor)  # the floor caps d_min: a probe for it measures the floor
        view = np.stack([surface, rng.normal(size=n)], axis=1)
        index = np.arange(n)
        return Embeddings(np.stack([view, view], 1), np.stack([d_min, d_min], 1), index, index, index, torch.zeros(1),
                          floor_distance=floor, surface_distance=np.stack([surface, surface], 1))

    result = linear_probes(embeddings(0), embeddings(1))
    assert result["surface_distance_r2"] == pytest.approx(1.0, abs=1e-3)
    assert result["d_min_obstacle_r2"] == pytest.approx(1.0, abs=1e-3)  # below the floor, d_min is the surface
    assert result["d_min_r2"] < 0.95  # all rows: the floor's cap makes it non-linear
    assert result["obstacle_row_share"] == pytest.approx(np.mean(embeddings(1).d_min < 0.99 * 5.0))


def test_crl_probe_of_an_encoder_gives_its_pretrains_own_probe(smoke_encoder, smoke_dataset, tmp_path):
    """Case: `crl probe` gave another invariance ratio (0.627) than pretrain's probe of the same encoder and split
    (0.566): its random pairs were drawn from another seed."""
    import json

    from crl.pretrain import probe

    ours = probe(smoke_encoder, smoke_dataset, tmp_path / "probe")
    pretrains = json.loads((smoke_encoder.parent / "probe.json").read_text())
    for key in ("invariance_ratio", "random_distance", "shape_probe_accuracy", "d_min_r2"):
        assert getattr(ours, key) == pretrains[key], key
