"""The crossed bootstrap's coverage, the variance decomposition and what designs buy, on synthetic studies."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from study_trials import rates, synthetic_trials

from crl.config import ReproduceConfig, build
from crl.evaluate.between_runs import (
    Components,
    Design,
    best_design,
    candidate_designs,
    cheapest_design,
    components_of,
    crossed_samples,
    decompose,
    design_table,
    flat_arm,
    half_width,
    least_levels,
    minimum_detectable_effect,
    plan_from_pilot,
    study,
    two_level_samples,
)
from crl.reproduce import makespan, plan, reproduce
from crl.reproduce.time_model import (
    GPU_SAC_UPDATES_PER_S,
    PLAN_CORES_ENV,
    SECONDS,
    design_seconds,
    estimate_finetune,
    flight_fraction,
    pilot_costs,
)

PILOT = Path(__file__).resolve().parents[1] / "docs" / "cpu_study_sac" / "pilot" / "study.json"


def crossed_study(rng, pretrain=0.0, finetune=0.0, run=0.0, layout=0.0, within=0.0, shape=(3, 3, 20),
                  uavs: int | None = 8, mean=0.6) -> np.ndarray:
    """[pretrain, finetune, layouts] per-(run, layout) SRs: the mean plus normal effects with these sds (finetune
    seeds crossed with pretrain seeds, layouts with runs), then ``uavs`` Bernoulli UAVs per layout (None: the
    probability itself)."""
    p, f, n = shape
    value = (mean + rng.normal(0, pretrain, (p, 1, 1)) + rng.normal(0, finetune, (1, f, 1))
             + rng.normal(0, run, (p, f, 1)) + rng.normal(0, layout, (1, 1, n)) + rng.normal(0, within, (p, f, n)))
    if uavs is None:
        return value
    return rng.binomial(uavs, np.clip(value, 0, 1)) / uavs


def test_crossed_interval_covers_where_the_nested_one_understates_a_layout_effect():
    # A strong layout effect (sd 15 pp, shared by every run) and a weak run effect: 9 runs x 20 layouts, 8 UAVs.
    settings = dict(finetune=0.03, layout=0.15, within=0.05, shape=(1, 9, 20))
    truth = float(np.clip(0.6 + np.random.default_rng(9).normal(0, np.sqrt(0.03 ** 2 + 0.15 ** 2 + 0.05 ** 2),
                                                                2_000_000), 0, 1).mean())
    rng = np.random.default_rng(0)
    covered = {"crossed": 0, "nested": 0}
    widths = {"crossed": [], "nested": []}
    repeats = 150
    for _ in range(repeats):
        values = crossed_study(rng, **settings)
        arm = flat_arm(values[0])
        samples = {"crossed": values.mean() + crossed_samples([(1.0, arm, values)], 500, rng),
                   "nested": two_level_samples(values[0], 500, rng)}
        for name, x in samples.items():
            low, high = np.quantile(x, [0.025, 0.975])
            covered[name] += low <= truth <= high
            widths[name].append(high - low)
    coverage = {name: count / repeats for name, count in covered.items()}
    assert 0.89 <= coverage["crossed"] <= 0.99, coverage  # nominal 95% (Monte Carlo sd ~1.8 pp)
    assert coverage["nested"] < 0.85, coverage
    assert np.mean(widths["crossed"]) > 1.3 * np.mean(widths["nested"])


def test_crossed_interval_of_a_paired_difference_covers_where_layouts_favour_one_arm():
    # Each arm has its own layout effect (sd 10 pp): some layouts suit CRL, some RAE, the same for every run.
    rng = np.random.default_rng(6)
    seeds = (0, 1, 2)
    covered = {"crossed": 0, "nested": 0}
    repeats = 120
    for _ in range(repeats):
        arms = []
        for mean in (0.6, 0.65):
            values = crossed_study(rng, pretrain=0.02, finetune=0.02, run=0.02, layout=0.10, within=0.05, mean=mean)
            arms.append((flat_arm(values[0]), values))
        terms = []
        for sign, (arm, values) in zip((1.0, -1.0), arms):
            arm.pretrain_seeds, arm.finetune_seeds, arm.present = seeds, seeds, np.ones((3, 3), dtype=bool)
            terms.append((sign, arm, values))
        value = arms[0][1].mean() - arms[1][1].mean()
        samples = {"crossed": value + crossed_samples(terms, 400, rng),
                   "nested": two_level_samples((arms[0][1] - arms[1][1]).reshape(9, 20), 400, rng)}
        for name, x in samples.items():
            low, high = np.quantile(x, [0.025, 0.975])
            covered[name] += low <= -0.05 <= high  # the true difference (no clipping at these rates, to 0.1 pp)
    coverage = {name: count / repeats for name, count in covered.items()}
    assert 0.88 <= coverage["crossed"] <= 0.99, coverage
    assert coverage["nested"] < 0.85, coverage


def test_crossed_bootstrap_variance_is_what_the_components_project():
    rng = np.random.default_rng(4)
    values = crossed_study(rng, pretrain=0.04, finetune=0.05, run=0.03, layout=0.06, within=0.05, shape=(4, 4, 30))
    parts = decompose(values)
    arm = flat_arm(values[0])  # reshaped below into the seeds' grid
    arm.pretrain_seeds, arm.finetune_seeds, arm.present = (0, 1, 2, 3), (0, 1, 2, 3), np.ones((4, 4), dtype=bool)
    samples = crossed_samples([(1.0, arm, values)], 20_000, rng)
    assert samples.var() == pytest.approx(parts.variance(Design(4, 4, 30)), rel=0.1)
    # The episodes-only replicates see layouts and within-run noise only.
    within = crossed_samples([(1.0, arm, values)], 20_000, rng, runs_fixed=True)
    assert within.var() == pytest.approx(parts.layout / 30 + parts.within_run / (16 * 30), rel=0.1)


def test_decomposition_recovers_known_components():
    sds = dict(pretrain=0.05, finetune=0.04, run=0.03, layout=0.06, within=0.08)
    rng = np.random.default_rng(1)
    found = [decompose(crossed_study(rng, **sds, shape=(8, 8, 40), uavs=None)) for _ in range(40)]
    for name, sd in sds.items():
        field = "within_run" if name == "within" else name
        mean = np.mean([getattr(c, field) for c in found])
        assert mean == pytest.approx(sd ** 2, rel=0.25), (name, mean, sd ** 2)
    assert all(c.measured == Design(8, 8, 40) and not c.lower_bound for c in found)


def test_decomposition_names_what_it_cannot_measure_and_what_it_clamps():
    rng = np.random.default_rng(2)
    one_pretrain = decompose(crossed_study(rng, finetune=0.05, within=0.05, shape=(1, 4, 20), uavs=None))
    assert one_pretrain.pretrain is None and one_pretrain.finetune > 0 and one_pretrain.lower_bound
    assert "one pretrain seed" in " ".join(one_pretrain.notes)
    one_finetune = decompose(crossed_study(rng, pretrain=0.05, within=0.05, shape=(4, 1, 20), uavs=None))
    assert one_finetune.finetune is None and one_finetune.pretrain > 0 and one_finetune.lower_bound
    # No layout effect at all: its moment estimate comes out negative about half the time, and is clamped to 0.
    clamped = [decompose(crossed_study(rng, pretrain=0.05, within=0.05, shape=(3, 3, 20), uavs=None))
               for _ in range(20)]
    hits = [c for c in clamped if "layout" in c.clamped]
    assert hits and all(c.layout == 0.0 and "set to 0:" in " ".join(c.notes) for c in hits)
    assert decompose(np.zeros((1, 1, 20))) is None  # one run: nothing to separate
    # Runs missing from the design (a diverged run) drop its pretrain seed from the decomposition.
    present = np.ones((3, 3), dtype=bool)
    present[2, 1] = False
    partial = decompose(crossed_study(rng, pretrain=0.05, within=0.05, uavs=None), present)
    assert partial.measured == Design(2, 3, 20) and "incomplete pretrain seed" in partial.notes[0]


def test_design_table_and_the_design_chosen_within_a_budget():
    parts = Components(pretrain=0.002, finetune=0.001, run=0.0005, layout=0.0004, within_run=0.03,
                       measured=Design(2, 2, 20))
    # Hand-computed: 0.002/3 + 0.001/3 + 0.0005/9 + 0.0004/20 + 0.03/180.
    variance = 0.002 / 3 + 0.001 / 3 + 0.0005 / 9 + 0.0004 / 20 + 0.03 / 180
    assert parts.variance(Design(3, 3, 20)) == pytest.approx(variance)
    assert half_width(parts, Design(3, 3, 20)) == pytest.approx(1.959964 * np.sqrt(variance), rel=1e-5)
    assert minimum_detectable_effect(parts, Design(3, 3, 20)) == pytest.approx(
        (1.959964 + 0.841621) * np.sqrt(variance), rel=1e-5)
    designs = candidate_designs(range(1, 5), range(1, 5), (20, 40))

    def seconds(d: Design) -> float:
        return design_seconds(d.pretrain_seeds, d.finetune_seeds, d.layouts, {"crl": 660, "rae-flown": 290},
                              {"crl": 315, "rae-flown": 315}, evaluate_s=3.0)

    rows = design_table({"main_effect": parts, "did": None}, designs, seconds)
    assert len(rows) == 32 and all(set(r["endpoints"]) == {"main_effect"} for r in rows)
    budget = 2.5 * 3600
    best = best_design(rows, budget)
    fitting = [r for r in rows if r["seconds"] <= budget]
    assert best["seconds"] <= budget
    assert best["endpoints"]["main_effect"]["half_width"] == min(r["endpoints"]["main_effect"]["half_width"]
                                                                  for r in fitting)
    assert best_design(rows, 60.0) is None


def test_design_seconds_follows_the_scheduler():
    # One core: everything in sequence. 2 arms x 2 x 2 runs (crl pretrained, scratch not), 10 layouts at 1.5 s.
    one_core = design_seconds(2, 2, 10, {"crl": 100.0}, {"crl": 50.0, "scratch": 20.0}, evaluate_s=1.5, jobs=1,
                              collect_s=30.0, anchor_evaluate_s=2.0)
    assert one_core == pytest.approx(30 + 2 * 100 + 4 * 50 + 4 * 20 + (8 * 1.5 + 2.0) * 10)
    two_cores = design_seconds(2, 2, 10, {"crl": 100.0}, {"crl": 50.0, "scratch": 20.0}, evaluate_s=1.5, jobs=2,
                               collect_s=30.0, anchor_evaluate_s=2.0)
    assert one_core / 2 <= two_cores < one_core
    assert design_seconds(3, 3, 20, {"crl": 660}, {"crl": 315}, 3.0) > design_seconds(3, 2, 20, {"crl": 660},
                                                                                        {"crl": 315}, 3.0)


def test_plan_from_pilot_picks_within_the_budget():
    arms = {"rae-flown-frozen": rates(0.6, 0.62, 0.9), "crl-frozen": rates(0.66, 0.7, 0.92)}
    pilot = study(synthetic_trials(arms, (0, 1), (0, 1), run_sd=0.05, layout_sd=0.05, seed=8),
                  "rae-flown-frozen", "crl-frozen", resamples=200)
    plan = plan_from_pilot(pilot, lambda d: 500.0 * d.runs_per_arm + 10.0 * d.layouts, budget_s=5000.0)
    assert plan["chosen"]["seconds"] <= 5000.0 and len(plan["designs"]) == len(candidate_designs())
    assert plan["components"]["main_effect"].measured == Design(2, 2, 20)


def test_pilot_costs_time_the_cpu_plan_as_the_scheduler_does():
    cfg = build(ReproduceConfig, "cpu", out="unused")
    stages = plan(cfg)
    costs = pilot_costs(stages, {}, "generalisation")  # no measured seconds: every stage at its estimate
    assert {"rae-flown-frozen", "crl-frozen"} <= set(costs["finetune_s"])
    assert not any(arm.startswith("random") for arm in costs["finetune_s"])  # anchor runs do not grow with a design
    design = (len(cfg.pretrain_seeds), len(cfg.finetune_seeds), cfg.eval_episodes * cfg.eval_seeds)
    assert design_seconds(*design, jobs=cfg.jobs, **costs) == pytest.approx(makespan(stages, cfg.jobs), rel=0.02)


def test_what_a_target_half_width_needs():
    parts = Components(pretrain=0.0, finetune=0.03, run=0.0, layout=0.0004, within_run=0.03,
                       measured=Design(3, 3, 20))
    # The finetune part alone must stay under (0.06 / 1.96)^2 = 0.000937: F >= 0.03 / 0.000937 = 32.02 -> 33.
    assert least_levels(parts, 0.06) == {"pretrain_seeds": 1, "finetune_seeds": 33, "layouts": 1}
    rows = design_table({"main_effect": parts}, candidate_designs(), lambda d: 100.0 * d.runs_per_arm + d.layouts)
    assert cheapest_design(rows, "main_effect", 0.06) is None  # 12 finetune seeds at most among the candidates
    reachable = cheapest_design(rows, "main_effect", 0.12)
    assert reachable["endpoints"]["main_effect"]["half_width"] <= 0.12
    assert all(r["seconds"] >= reachable["seconds"] for r in rows
               if r["endpoints"]["main_effect"]["half_width"] <= 0.12)


def test_the_gpu_preset_meets_the_pilots_3pp_sizing_and_plans_without_a_gpu(tmp_path, monkeypatch):
    cfg = build(ReproduceConfig, "gpu", out=str(tmp_path / "gpu"))
    main = components_of(json.loads(PILOT.read_text())["best"])["main_effect"]
    seeds, layouts = (len(cfg.pretrain_seeds), len(cfg.finetune_seeds)), cfg.eval_episodes * cfg.eval_seeds
    assert half_width(main, Design(*seeds, layouts)) <= 0.03
    # Sized, not oversized: one pretrain or finetune seed fewer misses 3 pp.
    assert half_width(main, Design(seeds[0] - 1, seeds[1], layouts)) > 0.03
    assert half_width(main, Design(seeds[0], seeds[1] - 1, layouts)) > 0.03
    assert (cfg.device, cfg.jobs, cfg.workers, cfg.encoder_mode) == ("cuda", 16, 16, "frozen")

    # Its dry run on a machine without CUDA, planned for a 16-core node (fewer seeds: the same stages, faster).
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setenv(PLAN_CORES_ENV, "16")
    small = build(ReproduceConfig, "gpu", out=str(tmp_path / "gpu"), pretrain_seeds=[0], finetune_seeds=[0, 1],
                  anchor_runs=1, dry_run=True)
    printed = []
    result = reproduce(small, echo=printed.append)
    assert "finetune-crl-frozen-p0-f1" in printed[0] and "estimated time left" in printed[0]
    assert result.estimate_s > 0 and not (tmp_path / "gpu").exists()
    finetune = next(s for s in plan(small) if s.kind == "finetune")
    assert (finetune.config.episodes, finetune.config.updates_per_episode) == (150, 400)  # the paper's budget
    assert finetune.config.device == "cuda" and finetune.config.lr == 3e-4
    flown = (150 + 8 * (1 + 150 // 30)) * finetune.config.sim.num_uavs * finetune.config.sim.max_steps
    expected = (SECONDS["run_overhead"] + 150 * 400 / GPU_SAC_UPDATES_PER_S
                + flown * flight_fraction(finetune.config.sim, "finetune") * SECONDS["uav_step_trained"])
    assert finetune.estimate_s == pytest.approx(expected)  # the assumed GPU rate, not the CPU's
    assert estimate_finetune(dataclasses.replace(finetune.config, device="cpu")) > finetune.estimate_s


def test_an_imitation_run_is_estimated_with_its_teachers_planning():
    from crl.config import FinetuneConfig, build

    sac = build(FinetuneConfig, "cpu", encoder="random", encoder_mode="frozen", device="cpu")
    dagger = dataclasses.replace(sac, algorithm="dagger")
    teaching = (sac.episodes * sac.sim.num_uavs * sac.sim.max_steps * flight_fraction(sac.sim, "finetune")
                * SECONDS["oracle_plan"])
    assert estimate_finetune(dagger) - estimate_finetune(sac) == pytest.approx(teaching)
