"""Metrics against hand-computed values: success, SPL, extra distance, velocity, outcomes, intervals."""

import math

import numpy as np
import pytest

from crl.evaluate import metrics


def trial(outcome, path, time, straight, **extra):
    return {"outcome": outcome, "path_length": path, "flight_time": time, "start_goal_distance": straight, **extra}


# A: arrived after a 12.5 m detour of a 10 m line in 10 s; B: crashed; C: flew the straight line; D: timed out.
RECORDS = [
    trial("arrived", 12.5, 10.0, 10.0),
    trial("obstacle", 2.0, 1.0, 5.0),
    trial("arrived", 8.0, 5.0, 8.0),
    trial("timeout", 20.0, 30.0, 11.0),
]


def test_success_rate_counts_only_arrivals():
    assert metrics.success_rate(RECORDS) == 0.5
    assert list(metrics.successes(RECORDS)) == [1.0, 0.0, 1.0, 0.0]


def test_spl_with_a_failed_trial_and_a_straight_path():
    # S_i l_i / max(p_i, l_i): 10/12.5 = 0.8, failed 0, straight 8/8 = 1, timeout 0 -> mean 0.45
    assert metrics.spl_terms(RECORDS) == pytest.approx([0.8, 0.0, 1.0, 0.0])
    assert metrics.spl(RECORDS) == pytest.approx(0.45)


def test_spl_of_a_path_shorter_than_the_line_is_one():
    # Arrival counts within 0.5 m of the goal, so a straight flight ends short of l.
    short = [trial("arrived", 9.6, 5.0, 10.0)]
    assert metrics.spl(short) == 1.0
    assert metrics.extra_distances(short)[0] == pytest.approx(-0.4)


def test_extra_distance_and_velocity_over_successful_trials():
    extra = metrics.extra_distances(RECORDS)
    assert extra[[0, 2]] == pytest.approx([2.5, 0.0])
    assert np.isnan(extra[[1, 3]]).all()
    mean, std = metrics.mean_std(extra)
    assert mean == pytest.approx(1.25)
    assert std == pytest.approx(math.sqrt(2 * 1.25**2))  # sample std of [2.5, 0]
    speed = metrics.average_velocities(RECORDS)
    assert metrics.mean_std(speed)[0] == pytest.approx((1.25 + 1.6) / 2)


def test_outcome_breakdown_sums_to_one():
    breakdown = metrics.outcome_breakdown(RECORDS)
    assert breakdown["arrived"] == 0.5 and breakdown["obstacle"] == 0.25 and breakdown["timeout"] == 0.25
    assert breakdown["uav"] == breakdown["floor"] == breakdown["out_of_volume"] == 0.0
    assert sum(breakdown.values()) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="flying"):
        metrics.outcome_breakdown([trial("flying", 1, 1, 1)])


def test_no_successes_gives_nan_not_zero_for_distance_and_speed():
    failed = [trial("uav", 1.0, 1.0, 4.0)]
    assert metrics.success_rate(failed) == 0.0
    assert math.isnan(metrics.mean_std(metrics.extra_distances(failed))[0])


def test_bootstrap_interval_of_a_constant_is_the_constant():
    assert metrics.bootstrap_interval(np.full(20, 0.3)) == pytest.approx((0.3, 0.3))


def test_bootstrap_resamples_whole_groups():
    values = np.array([1.0, 1.0, 0.0, 0.0])
    # One group: every resample is the whole set, so the interval collapses onto the mean.
    assert metrics.bootstrap_interval(values, np.zeros(4, int)) == pytest.approx((0.5, 0.5))
    # Two groups of identical trials: each resample's mean is 0, 0.5 or 1.
    low, high = metrics.bootstrap_interval(values, np.array([0, 0, 1, 1]), resamples=4000)
    assert (low, high) == (0.0, 1.0)
    # Seeded: the same call gives the same interval.
    rng = np.random.default_rng(1)
    noisy = rng.normal(size=200)
    assert metrics.bootstrap_interval(noisy, seed=3) == metrics.bootstrap_interval(noisy, seed=3)
    low, high = metrics.bootstrap_interval(noisy)
    assert low < noisy.mean() < high and high - low == pytest.approx(2 * 1.96 / math.sqrt(200), rel=0.2)


def test_paired_difference_of_shifted_values_is_exact():
    rng = np.random.default_rng(0)
    b = rng.uniform(size=50)
    assert metrics.paired_difference(b + 0.25, b) == pytest.approx((0.25, 0.25, 0.25))
    assert metrics.paired_difference(b, b) == pytest.approx((0.0, 0.0, 0.0))


def test_over_groups_gives_the_seed_to_seed_spread():
    records = [trial("arrived", 5, 5, 5, seed=0), trial("arrived", 5, 5, 5, seed=0),
               trial("timeout", 5, 5, 5, seed=1), trial("arrived", 5, 5, 5, seed=1)]
    over = metrics.over_groups(records, key=lambda r: r["seed"])
    assert over["success_rate"]["mean"] == pytest.approx(0.75)
    assert over["success_rate"]["std"] == pytest.approx(math.sqrt(0.125))  # sample std of [1.0, 0.5]
    assert over["success_rate"]["groups"] == 2


def test_compare_pairs_trials_and_averages_training_seeds():
    def rows(outcomes, checkpoint=0):
        return [trial(o, 5, 5, 5, episode=k, agent=0, checkpoint=checkpoint) for k, o in enumerate(outcomes)]

    better = rows(["arrived"] * 4, 0) + rows(["arrived", "arrived", "timeout", "timeout"], 1)  # 2 seeds: 1.0, 0.5
    worse = rows(["timeout", "timeout", "arrived", "timeout"])
    result = metrics.compare(better, worse, "success_rate", trial_key=lambda r: (r["episode"], r["agent"]),
                             group_key=lambda r: r["episode"], seed_key=lambda r: r["checkpoint"])
    assert result["trials"] == 4
    assert result["difference"] == pytest.approx(0.75 - 0.25)
    assert result["ci_low"] <= result["difference"] <= result["ci_high"]
    assert result["over_seeds"]["groups"] == 1  # only seed 0 exists on both sides
    assert result["over_seeds"]["mean"] == pytest.approx(1.0 - 0.25)


def test_summarise_is_plain_data():
    summary = metrics.summarise(RECORDS, seed_key=lambda r: 0)
    assert summary["trials"] == 4 and summary["successful_trials"] == 2
    assert summary["spl"]["mean"] == pytest.approx(0.45)
    assert summary["spl"]["ci_low"] <= 0.45 <= summary["spl"]["ci_high"]
    assert summary["over_seeds"]["success_rate"]["groups"] == 1
