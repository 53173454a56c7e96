"""Weather models: identity at intensity 0, seeded, and each with its own image statistics."""

import numpy as np
import pytest

from crl.sim.weather import corrupt, sample_noise

SHAPE = (2, 48, 48)


def scene_depth():
    rows = np.linspace(20, 2, SHAPE[1], dtype=np.float32)[:, None]  # far at the top, near at the bottom
    depth = np.broadcast_to(rows, SHAPE[1:]).copy()
    depth[20:30, 20:30] = 4.0  # an obstacle
    return np.stack([depth, depth])


def corrupted(weather, intensity, seed=0):
    noise = sample_noise(weather, intensity, 0.0, SHAPE, np.random.default_rng(seed))
    return corrupt(scene_depth(), noise, 0.2, 20.0)


@pytest.mark.parametrize("weather", ["clear", "rain", "snow", "dust", "fog"])
def test_intensity_zero_is_the_identity(weather):
    np.testing.assert_array_equal(corrupted(weather, 0.0), scene_depth())


@pytest.mark.parametrize("weather", ["rain", "snow", "dust", "fog"])
def test_weather_is_seeded_and_stays_in_range(weather):
    a, b, c = corrupted(weather, 0.7, 1), corrupted(weather, 0.7, 1), corrupted(weather, 0.7, 2)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert a.min() >= 0.2 and a.max() <= 20.0 and a.dtype == np.float32


def statistics(depth):
    clean = scene_depth()
    return {
        "near_fraction": float(((depth < 3.0) & (clean >= 3.0)).mean()),  # new close returns
        "far_fraction": float(((depth == 20.0) & (clean < 20.0)).mean()),  # returns lost to the far limit
        "capped_far": float(((clean > 10) & (depth < 10)).mean()),  # far range cut short
        "grain": float(np.median(np.abs(depth - clean) / clean)),  # per-pixel jitter
    }


def test_each_weather_changes_the_statistics_differently():
    s = {w: statistics(corrupted(w, 0.8)) for w in ("rain", "snow", "dust", "fog")}
    # Rain and snow add near returns, snow many more; dust drops far returns and adds grain; fog caps range.
    assert s["rain"]["near_fraction"] > 0.005 and s["snow"]["near_fraction"] > s["rain"]["near_fraction"]
    assert s["dust"]["far_fraction"] > 0.05 and s["dust"]["grain"] > 0.01
    assert s["fog"]["capped_far"] > 0.3
    for weather in ("rain", "snow", "dust"):
        assert s[weather]["capped_far"] < 0.1
    assert s["fog"]["near_fraction"] == 0 and s["fog"]["far_fraction"] == 0


def test_noise_is_shared_across_variants():
    noise = sample_noise("snow", 0.9, 0.02, SHAPE, np.random.default_rng(3))
    a, b = scene_depth(), scene_depth()
    b[:, 20:30, 20:30] = 6.0  # another obstacle shape, same place
    ca, cb = corrupt(a, noise, 0.2, 20.0), corrupt(b, noise, 0.2, 20.0)
    differs = ca != cb
    assert not differs[:, :20].any() and not differs[:, 30:].any()
