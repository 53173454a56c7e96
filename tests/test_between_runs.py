"""Two-level bootstrap, DiD, f_obs and the flip rate on synthetic and hand-made trials."""

import numpy as np
import pytest

from crl.evaluate.between_runs import (DECISION_MARGIN, Run, estimate, one_level_samples, run_folder, study,
                                       two_level_samples)


def synthetic_runs(between_sd: float, runs: int = 9, layouts: int = 25, seed: int = 0) -> np.ndarray:
    """[runs, layouts] success rates: 0.7 + a run effect (sd ``between_sd``) + layout noise (8 UAVs)."""
    rng = np.random.default_rng(seed)
    p = np.clip(0.7 + rng.normal(0, between_sd, size=(runs, 1)) + rng.normal(0, 0.05, size=(runs, layouts)), 0, 1)
    return rng.binomial(8, p) / 8


def width(samples: np.ndarray) -> float:
    low, high = np.quantile(samples, [0.025, 0.975])
    return high - low


def test_two_level_interval_widens_with_between_run_variance_and_one_level_does_not():
    rng = np.random.default_rng(1)
    widths = {sd: [] for sd in (0.0, 0.1, 0.2)}
    one = {sd: [] for sd in widths}
    for repeat in range(5):
        for sd in widths:
            values = synthetic_runs(sd, seed=repeat)
            widths[sd].append(width(two_level_samples(values, 1000, rng)))
            one[sd].append(width(one_level_samples(values, 1000, rng)))
    two_level = [np.mean(widths[sd]) for sd in widths]
    one_level = [np.mean(one[sd]) for sd in one]
    assert two_level[0] < two_level[1] < two_level[2]
    assert two_level[2] > 3 * two_level[0]
    # The one-level interval sees only layout noise: about the same width whatever the run-to-run spread.
    assert max(one_level) < 1.5 * min(one_level)
    assert one_level[2] < 0.5 * two_level[2]
    # Its normal-theory width for sd 0.2 over 9 runs is ~2 x 1.96 x 0.2 / 3 = 0.26.
    assert 0.15 < two_level[2] < 0.4


def test_estimate_of_constant_runs_is_exact():
    result = estimate(np.full((4, 6), 0.5), resamples=200)
    assert result.value == result.low == result.high == 0.5 and result.runs == 4 and result.layouts == 6


def hand_made_trials() -> tuple[list[dict], dict]:
    """Two arms x two run pairs x two layouts x two UAVs, in cube, mixed and no-obstacle scenes.

    Per (run, layout) SR: rae cube 1.0, mixed 0.5, none 1.0 (gap -0.5); crl cube 0.5, mixed 0.5, none 1.0 (gap 0):
    DiD = 0 - (-0.5) = +0.5; main effect 0.5 - 0.5 = 0; f_obs rae 0, crl 0.5. In rae's runs UAV 1 fails in
    mixed only (flip rate 0.5); in crl's UAV 0 fails in cube and arrives in mixed, UAV 1 the other way (1.0).
    """
    success = {
        "rae": {"cube": (1, 1), "mixed": (1, 0), "no-obstacles": (1, 1)},
        "crl": {"cube": (0, 1), "mixed": (1, 0), "no-obstacles": (1, 1)},
    }
    trials, runs = [], {}
    for arm, scenes in success.items():
        for pretrain, finetune in ((0, 0), (0, 1)):
            folder = f"runs/finetune/{arm}-frozen-p{pretrain}-f{finetune}"
            runs[folder] = Run(f"{arm}-frozen", pretrain, finetune)
            for scenario, outcomes in scenes.items():
                for episode in (0, 1):
                    for agent, arrived in enumerate(outcomes):
                        trials.append({"policy": f"{arm}-frozen", "checkpoint": f"{folder}/policies/episode-00020.pt",
                                       "scenario": scenario, "eval_seed": 0, "episode": episode, "agent": agent,
                                       "success": bool(arrived)})
    return trials, runs


def test_did_main_effect_f_obs_and_flip_rate_on_hand_made_trials():
    trials, runs = hand_made_trials()
    result = study(trials, runs, "rae-frozen", "crl-frozen", resamples=300)
    assert result["paired"] and result["layouts"] == 2
    assert result["did"]["value"] == pytest.approx(0.5)
    assert result["main_effect"]["value"] == pytest.approx(0.0)
    assert result["seen_effect"]["value"] == pytest.approx(-0.5)
    assert result["arms"]["rae-frozen"]["f_obs"]["value"] == pytest.approx(0.0)
    assert result["arms"]["crl-frozen"]["f_obs"]["value"] == pytest.approx(0.5)
    assert result["arms"]["rae-frozen"]["flip_rate"]["value"] == pytest.approx(0.5)
    assert result["arms"]["crl-frozen"]["flip_rate"]["value"] == pytest.approx(1.0)
    assert len(result["per_run"]) == 4
    row = result["per_run"][0]
    assert row == {"arm": "rae-frozen", "pretrain_seed": 0, "finetune_seed": 0, "sr_cube": 1.0, "sr_unseen": 0.5,
                   "sr_no_obstacles": 1.0, "shape_gap": -0.5, "f_obs": 0.0, "flip_rate": 0.5}
    # No spread anywhere: the interval is the point, and the DiD of +50 pp lies above 0.
    assert result["did"]["low"] == pytest.approx(0.5) and result["did"]["high"] == pytest.approx(0.5)
    assert result["verdict"]["primary"].startswith("CRL generalises better")
    assert "f_obs" in result["verdict"]["caveat"]  # rae's obstacles decide nothing here


def test_a_did_interval_below_the_margin_says_no_useful_benefit():
    trials, runs = hand_made_trials()
    for trial in trials:  # crl now loses to unseen shapes like rae: DiD 0
        if trial["policy"] == "crl-frozen" and trial["scenario"] == "cube":
            trial["success"] = True
    result = study(trials, runs, "rae-frozen", "crl-frozen", resamples=300)
    assert result["did"]["value"] == pytest.approx(0.0) and result["did"]["high"] < DECISION_MARGIN
    assert result["verdict"]["primary"].startswith("no useful shape-specific benefit")


def test_run_folder_of_either_policy_file():
    assert run_folder("runs/a/policies/episode-00020.pt") == run_folder("runs/a/policy.pt") == "runs/a"
