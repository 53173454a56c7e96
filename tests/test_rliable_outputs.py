"""rliable's outputs by its definitions: IQM, probability of improvement, performance profiles and their stratified
bootstrap intervals, checked on a fixed array against rliable 1.2.0's own numbers, and in a study's report."""

import numpy as np
import pytest
from study_trials import rates, synthetic_trials

from crl.evaluate.between_runs import (
    iqm,
    probability_of_improvement,
    rliable_summary,
    score_distribution,
    stratified_bootstrap,
    study,
)

# A fixed [runs, tasks] pair (5 runs x 3 scenes), and what rliable 1.2.0 gives on it (metrics.aggregate_iqm,
# metrics.probability_of_improvement, library.create_performance_profile at these taus), computed once with
# rliable==1.2.0, arch==7.2.0, pandas 2.3.3, scipy 1.17.1.
X = np.array([[0.71, 0.69, 0.70], [0.64, 0.66, 0.60], [0.72, 0.70, 0.75], [0.74, 0.79, 0.77], [0.59, 0.57, 0.64]])
Y = np.array([[0.89, 0.88, 0.87], [0.62, 0.66, 0.65], [0.57, 0.60, 0.54], [0.62, 0.62, 0.68], [0.74, 0.75, 0.57]])
RLIABLE = {"iqm_x": 0.6888888888888889, "iqm_y": 0.66, "pi_xy": 0.56, "profile_x": [1.0, 0.8, 0.4, 0.0]}
TAUS = np.array([0.5, 0.6, 0.7, 0.8])


def test_iqm_is_the_mean_of_the_middle_half_of_every_score():
    flat = np.sort(X.ravel())  # 15 scores: 3 cut from each end
    assert iqm(X) == pytest.approx(flat[3:12].mean())
    assert iqm(np.arange(8.0)) == pytest.approx(np.mean([2, 3, 4, 5]))


def test_probability_of_improvement_counts_pairs_and_ties_half_per_task():
    brute = np.mean([np.mean([(a > b) + 0.5 * (a == b) for a in X[:, t] for b in Y[:, t]]) for t in range(3)])
    assert probability_of_improvement(X, Y) == pytest.approx(brute)
    assert probability_of_improvement(X, X) == pytest.approx(0.5)
    assert probability_of_improvement(X, Y) + probability_of_improvement(Y, X) == pytest.approx(1.0)


def test_performance_profile_is_the_share_above_each_threshold_per_task():
    profile = score_distribution(X, TAUS)
    assert profile.tolist() == pytest.approx([np.mean([(X[:, t] > tau).mean() for t in range(3)]) for tau in TAUS])
    assert np.all(np.diff(profile) <= 0)  # falls with the threshold


def test_the_numbers_match_rliables_on_a_fixed_array():
    assert iqm(X) == pytest.approx(RLIABLE["iqm_x"], abs=1e-12)
    assert iqm(Y) == pytest.approx(RLIABLE["iqm_y"], abs=1e-12)
    assert probability_of_improvement(X, Y) == pytest.approx(RLIABLE["pi_xy"], abs=1e-12)
    assert score_distribution(X, TAUS).tolist() == pytest.approx(RLIABLE["profile_x"], abs=1e-12)


def test_stratified_bootstrap_resamples_runs_within_each_task_and_covers_the_estimate():
    low, high = stratified_bootstrap(iqm, [X], resamples=500, seed=1)
    assert low <= iqm(X) <= high and high - low > 0
    constant = np.full((4, 3), 0.6)
    assert stratified_bootstrap(iqm, [constant], resamples=50) == (pytest.approx(0.6), pytest.approx(0.6))
    again = stratified_bootstrap(iqm, [X], resamples=500, seed=1)
    assert again == (low, high)  # seeded


def test_a_study_result_gives_iqm_per_arm_and_the_probability_of_improvement():
    arms = {"rae-flown-frozen": rates(0.6, 0.62, 0.9, sphere=0.6), "crl-frozen": rates(0.75, 0.78, 0.92, sphere=0.74)}
    trials = synthetic_trials(arms, run_sd=0.03, layout_sd=0.05, seed=4)
    result = study(trials, "rae-flown-frozen", "crl-frozen", resamples=200)
    summary = rliable_summary(result, resamples=300)
    assert summary["tasks"] == ["cube", "sphere", "unseen shapes"]
    assert summary["arms"]["crl-frozen"]["iqm"]["value"] > summary["arms"]["rae-flown-frozen"]["iqm"]["value"]
    improvement = summary["improvement"]
    assert (improvement["of"], improvement["over"]) == ("crl-frozen", "rae-flown-frozen")
    assert improvement["low"] <= improvement["value"] <= improvement["high"] and improvement["value"] > 0.8
    assert len(summary["arms"]["crl-frozen"]["profile"]["value"]) == len(summary["taus"])
