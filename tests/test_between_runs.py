"""The study's endpoints, anchors, gates and verdicts on synthetic and hand-made trials."""

import numpy as np
import pytest
from study_trials import rates, synthetic_trials

from crl.evaluate.between_runs import (
    DECISION_MARGIN,
    MIN_RUNS,
    Estimate,
    Run,
    decide,
    estimate,
    gap_reading,
    one_level_samples,
    study,
    success_table,
    two_level_samples,
)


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


def hand_made_trials() -> list[dict]:
    """Two arms x two run pairs x two layouts x two UAVs, in cube, mixed and no-obstacle scenes.

    Per (run, layout) SR: rae cube 1.0, mixed 0.5, none 1.0 (gap -0.5); crl cube 0.5, mixed 0.5, none 1.0 (gap 0):
    DiD = 0 - (-0.5) = +0.5; main effect 0.5 - 0.5 = 0; f_obs rae 0, crl 0.5. In rae's runs UAV 1 fails in
    mixed only (flip rate 0.5); in crl's UAV 0 fails in cube and arrives in mixed, UAV 1 the other way (1.0).
    """
    success = {
        "rae": {"cube": (1, 1), "mixed": (1, 0), "no-obstacles": (1, 1)},
        "crl": {"cube": (0, 1), "mixed": (1, 0), "no-obstacles": (1, 1)},
    }
    trials = []
    for arm, scenes in success.items():
        for pretrain, finetune in ((0, 0), (0, 1)):
            run = Run(f"{arm}-frozen", pretrain, finetune, arm, "frozen", "sac")
            folder = f"runs/finetune/{run.name}"
            for scenario, outcomes in scenes.items():
                for episode in (0, 1):
                    for agent, arrived in enumerate(outcomes):
                        trials.append({"policy": f"{arm}-frozen", "checkpoint": f"{folder}/policies/episode-00020.pt",
                                       "scenario": scenario, "eval_seed": 0, "episode": episode, "agent": agent,
                                       "success": bool(arrived), **run.columns()})
    return trials


def test_did_main_effect_f_obs_and_flip_rate_on_hand_made_trials():
    result = study(hand_made_trials(), "rae-frozen", "crl-frozen", resamples=300)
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
    # No spread anywhere: the interval is the point.
    assert result["did"]["low"] == pytest.approx(0.5) and result["did"]["high"] == pytest.approx(0.5)
    # Two runs per arm, no spread, rae's SR cube 100% and f_obs 0: no verdict, and every failing gate is named.
    verdict = result["verdict"]
    assert not verdict["given"] and verdict["primary"] == verdict["secondary"] == "no verdict"
    reasons = " | ".join(verdict["reasons"])
    for phrase in ("rae-frozen has 2 run(s)", "crl-frozen has 2 run(s)", "main effect has zero variance",
                   "DiD has zero variance", "rae-frozen's SR cube is 100.0%", "rae-frozen's f_obs is +0.0 pp"):
        assert phrase in reasons, phrase
    assert "crl-frozen's f_obs" not in reasons and "crl-frozen's SR cube" not in reasons  # 50%, +50 pp: fine


def test_a_run_is_read_from_its_trials_columns_and_two_files_cannot_claim_one():
    trials = hand_made_trials()
    table = success_table(trials, "crl-frozen")
    assert set(table) == {Run("crl-frozen", 0, 0), Run("crl-frozen", 0, 1)}
    assert next(iter(table)).objective == "crl" and next(iter(table)).algorithm == "sac"  # it describes the run
    clash = [dict(t, checkpoint="elsewhere/policy.pt") if t["finetune_seed"] == 1 else t for t in trials]
    clash = [dict(t, finetune_seed=0) for t in clash]
    with pytest.raises(ValueError, match="name the same run"):
        success_table(clash, "crl-frozen")


# ---------------------------------------------------------------- gates, on hand-made studies

RAE, CRL, POSITIVE = "rae-flown-frozen", "crl-frozen", "control-frozen"
GOOD = {RAE: rates(0.6, 0.6, 0.9), CRL: rates(0.65, 0.7, 0.9)}
DETECTED = {POSITIVE: rates(0.3, 0.3, 0.9)}
"""A positive control 30 pp below the reference on cube: the sensitivity gate holds."""


def gated(arms=GOOD, control=DETECTED, **options) -> dict:
    settings = dict(run_sd=0.04, layout_sd=0.05, seed=3)
    settings.update(options)
    return study(synthetic_trials({**arms, **control}, **settings), RAE, CRL, resamples=400)


def test_a_study_that_passes_every_gate_gets_a_verdict_under_the_rule():
    result = gated()
    assert result["gates"] == [] and result["verdict"]["given"]
    assert result["verdict"]["decisions"]["main_effect"] == decide(result["main_effect"])
    assert result["anchors"]["missing"] == ["random", "seeker", "scripted", "oracle"]  # not flown: said, no gate
    assert result["anchors"]["sensitive"] is True
    assert result["worlds"] == ["study"] and result["transfer"] is False


@pytest.mark.parametrize("random_cube", [0.1, 0.6, 0.9])
def test_the_sensitivity_gate_decides_whatever_the_random_encoder_does(random_cube):
    random_arm = {"random-frozen": rates(random_cube, random_cube, 0.9)}
    detected = gated({**GOOD, **random_arm})
    assert detected["verdict"]["given"] and detected["anchors"]["random_difference"] is not None
    missed = gated({**GOOD, **random_arm}, control={POSITIVE: rates(0.55, 0.55, 0.9)})  # 5 pp: not detected
    assert not missed["verdict"]["given"] and missed["anchors"]["sensitive"] is False
    assert any("not shown sensitive" in reason for reason in missed["verdict"]["reasons"])


def test_no_positive_control_gives_no_verdict():
    result = gated(control={})
    assert not result["verdict"]["given"] and result["anchors"]["control_loss"] is None
    assert any("positive control" in reason and "was not flown" in reason for reason in result["verdict"]["reasons"])


def test_one_run_per_arm_gives_no_verdict():
    result = gated(pretrain_seeds=(0,), finetune_seeds=(0,))
    assert not result["verdict"]["given"]
    assert any(f"has 1 run(s), fewer than the {MIN_RUNS}" in reason for reason in result["verdict"]["reasons"])


def test_zero_variance_endpoints_give_no_verdict():
    # Every run and layout the same: 5 of 8 UAVs arrive on cube, 6 on unseen, 8 without obstacles.
    arms = {RAE: rates(5 / 8, 5 / 8, 1.0), CRL: rates(5 / 8, 6 / 8, 1.0)}
    result = gated(arms, deterministic=True, run_sd=0.0, layout_sd=0.0)
    reasons = result["verdict"]["reasons"]
    assert result["main_effect"]["low"] == result["main_effect"]["high"] == pytest.approx(0.125)
    assert any("main effect has zero variance" in r for r in reasons)
    assert any("DiD has zero variance" in r for r in reasons)
    assert not any("SR cube" in r or "f_obs" in r or "run(s)" in r for r in reasons)  # the other gates hold


def test_f_obs_below_the_margin_gives_no_verdict():
    arms = {RAE: rates(0.6, 0.6, 0.61), CRL: rates(0.65, 0.7, 0.9)}
    result = gated(arms, deterministic=True, run_sd=0.0, layout_sd=0.2)
    assert result["arms"][RAE]["f_obs"]["value"] < DECISION_MARGIN
    assert [r for r in result["verdict"]["reasons"] if "f_obs" in r] == [
        f"{RAE}'s f_obs is {100 * result['arms'][RAE]['f_obs']['value']:+.1f} pp, below the +3 pp margin: obstacles "
        "decide too little for a shape effect of that size to exist"]


@pytest.mark.parametrize("cube", [0.0, 1.0])
def test_sr_cube_at_0_or_100_percent_gives_no_verdict(cube):
    arms = {RAE: rates(cube, 0.5, 1.0), CRL: rates(0.6, 0.7, 0.95)}
    result = gated(arms, deterministic=True, run_sd=0.0, layout_sd=0.0)
    assert any(f"{RAE}'s SR cube is {100 * cube:.1f}%, outside 10-95%" in r for r in result["verdict"]["reasons"])
    assert not result["verdict"]["given"]


def test_smoke_sized_study_of_zeros_gives_no_verdict():
    # What the smoke preset makes: one run per arm, nothing arrives anywhere.
    arms = {RAE: rates(0.0, 0.0, 0.0), CRL: rates(0.0, 0.0, 0.0)}
    result = gated(arms, pretrain_seeds=(0,), finetune_seeds=(0,), layouts=2, run_sd=0.0, layout_sd=0.0)
    assert not result["verdict"]["given"] and len(result["verdict"]["reasons"]) >= 5


# ---------------------------------------------------------------- anchors


def test_anchors_the_oracle_and_the_random_encoder_as_a_finding():
    arms = {**GOOD, **DETECTED, "random-frozen": rates(0.5, 0.5, 0.8, sphere=0.5)}
    arms = {label: {**r, "sphere": r.get("sphere", r["cube"])} for label, r in arms.items()}
    built_in = {"seeker": rates(0.3, 0.35, 1.0, sphere=0.3), "scripted": rates(0.9, 0.9, 1.0, sphere=0.9),
                "oracle": rates(0.97, 0.97, 1.0, sphere=0.97)}
    result = study(synthetic_trials(arms, built_in=built_in, run_sd=0.02, layout_sd=0.05, seed=5), RAE, CRL,
                   resamples=400)
    anchors = result["anchors"]
    assert anchors["missing"] == [] and set(anchors["rows"]) == {"random", "control", "seeker", "scripted", "oracle"}
    assert anchors["rows"]["random"]["label"] == "random-frozen" and anchors["rows"]["seeker"]["runs"] == 1
    assert anchors["rows"]["oracle"]["sr_cube"]["value"] > 0.9
    for row in anchors["rows"].values():
        assert {"sr_cube", "f_obs", "sphere_gap", "flip_rate"} <= set(row)
    assert "sphere_gap" in result["arms"][RAE] and "sphere" in result["scenarios"]
    # SAC + RAE 60% against the random encoder's 50%: a finding of about +10 pp, no gate.
    assert anchors["random_difference"]["value"] == pytest.approx(0.1, abs=0.06)
    assert result["verdict"]["given"]


def test_a_world_check_without_a_crl_arm_gives_the_anchors_and_the_separation():
    # Calibrating a world: SAC + RAE and the anchors flown, no CRL arm (`--set objectives=[rae-flown]`).
    arms = {RAE: rates(0.7, 0.7, 0.9), "random-frozen": rates(0.8, 0.8, 0.95)}
    built_in = {"seeker": rates(0.2, 0.2, 1.0)}
    result = study(synthetic_trials(arms, built_in=built_in, run_sd=0.02, layout_sd=0.05, seed=5), RAE, None,
                   resamples=400)
    assert "error" in result and "verdict" not in result
    check = result["world_check"]
    assert set(check["arms"]) == {RAE} and check["arms"][RAE]["runs"] == 9 and check["layouts"] > 0
    assert check["anchors"]["missing"] == ["control", "scripted", "oracle"] and check["anchors"]["sensitive"] is None
    assert check["anchors"]["random_difference"]["value"] == pytest.approx(-0.1, abs=0.06)


# ---------------------------------------------------------------- the decision rule and its wording


def interval(low: float, high: float) -> Estimate:
    return Estimate((low + high) / 2, low, high, 9, 20, low, high)


def test_decision_rule_on_each_kind_of_interval():
    assert decide(interval(0.01, 0.08)) == "supports"
    assert decide(interval(0.005, 0.02)) == "supports"  # real but smaller than the margin: still above 0
    assert decide(interval(-0.05, 0.02)) == "refutes"  # rules out a benefit of the margin's size
    assert decide(interval(-0.08, -0.01)) == "refutes"
    assert decide(interval(-0.02, 0.06)) == "inconclusive"


def test_gap_reading_names_the_arm_that_moves():
    arms = {CRL: {"shape_gap": {"value": -0.003, "low": -0.045, "high": 0.037}},
            RAE: {"shape_gap": {"value": 0.054, "low": 0.022, "high": 0.087}}}
    text = gap_reading(arms, RAE, CRL)
    assert "crl-frozen -0.3 [-4.5, +3.7] pp" in text and "rae-flown-frozen +5.4 [+2.2, +8.7] pp" in text
    assert f"Only {RAE}'s gap excludes 0 (it gains on unseen shapes)" in text and "loses more" not in text


def test_a_run_that_diverged_in_one_arm_drops_its_pair_and_the_rest_stay_paired():
    trials = synthetic_trials(GOOD, run_sd=0.04, layout_sd=0.05, seed=3)
    gone = "crl-frozen-p1-f2"
    trials = [t for t in trials if gone not in t["checkpoint"]]
    result = study(trials, RAE, CRL, resamples=300)
    assert result["arms"][CRL]["runs"] == 8 and result["arms"][RAE]["runs"] == 9  # each arm's own estimates: all
    assert result["paired"] and result["main_effect"]["runs"] == 8  # the endpoints: the 8 pairs both arms have
    assert result["components"]["main_effect"] is not None
    # Computed by hand from the per-run table: the mean over the 8 common pairs of CRL - RAE on unseen.
    rows = {(r["arm"], r["pretrain_seed"], r["finetune_seed"]): r["sr_unseen"] for r in result["per_run"]}
    pairs = [(p, f) for p in range(3) for f in range(3) if (p, f) != (1, 2)]
    assert result["main_effect"]["value"] == pytest.approx(
        np.mean([rows[(CRL, p, f)] - rows[(RAE, p, f)] for p, f in pairs]))


def test_a_transfer_scene_gives_no_verdict():
    trials = synthetic_trials({**GOOD, **DETECTED}, run_sd=0.04, layout_sd=0.05, seed=3)
    assert study(trials, RAE, CRL, resamples=200)["verdict"]["given"]
    for trial in trials:
        trial["transfer"], trial["world"] = "True", "hard"  # as trials.csv reads back
    result = study(trials, RAE, CRL, resamples=200)
    assert result["transfer"] and result["worlds"] == ["hard"] and not result["verdict"]["given"]
    assert result["verdict"]["reasons"][0].startswith("the policies were flown in another world")
