"""The study's report sections: endpoints, detectable effects and rules before any number, anchors before the
verdict, no verdict where a gate fails, and every "excludes 0" either crossed or labelled within-run only."""

import csv
from types import SimpleNamespace

import pytest
from study_trials import rates, synthetic_trials

from crl.evaluate.between_runs import Design, components_of, design_table, plan_from_pilot, study
from crl.evaluate.tables import comparison_table
from crl.reproduce.report import answer
from crl.reproduce.report_designs import design_section, pilot_lines
from crl.reproduce.report_study import secondary_sections, study_section
from crl.reproduce.stages import STAGE_KINDS

RAE, CRL = "rae-flown-frozen", "crl-frozen"
ARMS = {RAE: rates(0.6, 0.62, 0.9, sphere=0.6), CRL: rates(0.66, 0.7, 0.92, sphere=0.65),
        "control-frozen": rates(0.3, 0.3, 0.9, sphere=0.3)}  # the positive control, detected
ANCHORS = {"seeker": rates(0.3, 0.35, 1.0, sphere=0.3), "scripted": rates(0.9, 0.9, 1.0, sphere=0.9)}


def config(pretrain=(0, 1, 2), finetune=(0, 1, 2)):
    return SimpleNamespace(selection="best", pretrain_seeds=list(pretrain), finetune_seeds=list(finetune),
                           eval_seeds=1, eval_episodes=20)


def statistics(pretrain=(0, 1, 2), finetune=(0, 1, 2), arms=ARMS, built_in=ANCHORS, seed=0) -> dict:
    trials = synthetic_trials(arms, pretrain, finetune, run_sd=0.04, layout_sd=0.05, seed=seed, built_in=built_in)
    return {"best": study(trials, RAE, CRL, resamples=300)}


def test_endpoints_detectable_effects_and_rules_come_before_any_number_and_anchors_before_the_verdict():
    text = "\n".join(study_section(config(), [], statistics()))
    first_number = text.index("| **Main effect** (primary)")
    for stated in ("**Primary: the main effect**", "**Secondary: the DiD**", "table 5: CRL +5.6 pp on unseen",
                   "minimum detectable effect at 80% power", "**Decision rule, fixed before the run**",
                   "**Gates, fixed before the run**"):
        assert text.index(stated) < first_number, stated
    assert text.index("### Validity anchors") < text.index("**Verdict (selected policies).**")
    assert "from this study's own spread (computed after the run" in text
    assert ("Anchors not flown in this evaluation: random (lower), oracle (upper)."
            in text)  # seeker and scripted were flown
    assert "| Seeker | lower: flies straight at the goal" in text
    assert "**Verdict (selected policies).** Main effect: " in text and "policies).** No verdict" not in text
    assert "Each arm's own gap" in text and "loses more" not in text


def test_a_pilot_states_the_detectable_effect_and_one_run_gives_no_verdict():
    pilot = components_of(statistics(pretrain=(0, 1), finetune=(0, 1), seed=2)["best"])
    text = "\n".join(study_section(config((0,), (0,)), [], statistics((0,), (0,)), pilot=pilot))
    assert "from the pilot's variance components" in text and "not known" not in text
    assert "**Verdict (selected policies).** No verdict: " in text and "has 1 run(s)" in text
    unknown = "\n".join(study_section(config((0,), (0,)), [], statistics((0,), (0,))))
    assert unknown.count("minimum detectable effect not known") == 2


def test_a_world_check_reports_the_anchors_the_gate_and_the_finding_before_saying_no_verdict():
    arms = {RAE: ARMS[RAE], "random-frozen": rates(0.7, 0.7, 0.95, sphere=0.7),
            "control-frozen": rates(0.65, 0.65, 0.95, sphere=0.65)}
    trials = synthetic_trials(arms, run_sd=0.04, layout_sd=0.05, seed=0, built_in=ANCHORS)
    text = "\n".join(study_section(config(), [], {"best": study(trials, RAE, None, resamples=300)}))
    assert text.index("### Validity anchors") < text.index("Sensitivity gate: reference - positive control on cube")
    assert "**the endpoint is not shown sensitive**" in text and "| random-frozen | lower: a frozen" in text
    assert "Finding (no gate): reference - random encoder on cube" in text
    assert text.index("Sensitivity gate") < text.index("**Verdict.** No verdict: no trials of a 'crl' arm")


def test_design_section_marks_the_chosen_design():
    parts = components_of(statistics(pretrain=(0, 1), finetune=(0, 1), seed=2)["best"])
    designs = [Design(p, f, 20) for p in (1, 2, 3) for f in (1, 2, 3)]
    rows = design_table(parts, designs, lambda d: 600.0 * d.runs_per_arm)
    text = "\n".join(design_section(rows, budget_s=3000.0))
    chosen = [line for line in text.splitlines() if "**chosen**" in line]
    # 600 s a run: 3000 s buys at most 5 runs per arm, and the most runs that fit (2 x 2) are the narrowest.
    assert len(chosen) == 1 and chosen[0].startswith("| 2 x 2 | 20 | 4 | 0.67 h |")
    assert "No design fits" in "\n".join(design_section(rows, budget_s=60.0))


def comparison(low: float, high: float) -> dict:
    return {"difference": (low + high) / 2, "ci_low": low, "ci_high": high, "trials": 160,
            "over_seeds": {"mean": (low + high) / 2, "std": 0.1, "groups": 9}}


def test_episode_level_excludes_0_is_labelled_within_run_only_and_gives_no_verdict():
    doc = {"suite": "shapes", "labels": [RAE, CRL], "config": {"confidence": 0.95},
           "scenarios": [{"label": "Mixed", "comparisons": {CRL: {"success_rate": comparison(-0.058, -0.004),
                                                                   "spl": comparison(-0.05, -0.01)}}}]}
    header = comparison_table(doc)[0]
    assert "Interval excludes 0 (within-run only" in header
    outcomes = {"arrived": 0.9, "obstacle": 0.05, "timeout": 0.05}
    result = {"success_rate": {"mean": 0.9}, "spl": {"mean": 0.85}, "outcomes": outcomes}
    docs = {"shapes": {"labels": [RAE, CRL], "pooled": {"unseen": {
        "scenarios": ["triangle"], "results": {RAE: result, CRL: result},
        "comparisons": {CRL: {"success_rate": comparison(-0.058, -0.004), "spl": comparison(-0.05, -0.01)}}}}}}
    text = "\n".join(answer(docs["shapes"]))
    assert "**Verdict.** None from this section" in text and "within-run only" in text
    assert "does worse" not in text and "beats" not in text


def write_trials(path, trials):
    """``trials`` as ``crl evaluate`` writes them (the fields ``read_trials`` types included)."""
    fields = {"suite": "generalisation", "seen": "True", "checkpoint_index": 0, "reset_seed": 0, "outcome": "arrived",
              "crashed": False, "path_length": 1.0, "flight_time": 1.0, "start_goal_distance": 1.0, "num_uavs": 8,
              "num_obstacles": 4}
    rows = [{**fields, **t} for t in trials]
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def test_a_secondary_scene_flown_in_another_world_is_labelled_transfer_and_gets_no_verdict(tmp_path):
    def stage(name, scene=None):
        config = SimpleNamespace(suite="generalisation", scene=scene, out=str(tmp_path / name), confidence=0.95,
                                 bootstrap_resamples=200, seed=0)
        return SimpleNamespace(kind="evaluate", protocol=STAGE_KINDS.get("evaluate"), config=config,
                               id=f"evaluate-{name}")

    stages = [stage("generalisation"), stage("generalisation-hard", "hard")]
    trials = synthetic_trials(ARMS, run_sd=0.04, layout_sd=0.05, seed=1)
    write_trials(tmp_path / "generalisation" / "trials.csv", trials)
    write_trials(tmp_path / "generalisation-hard" / "trials.csv",
                 [{**t, "world": "hard", "transfer": True} for t in trials])
    lines, found = secondary_sections(stages, "best")
    text = "\n".join(lines)
    assert found["hard"]["best"]["transfer"] and "**Transfer**" in text
    assert "**Verdict (selected policies).** No verdict: the policies were flown in another world" in text


def test_pilot_lines_report_the_components_and_the_chosen_design():
    pilot = statistics(pretrain=(0, 1), finetune=(0, 1), seed=2)["best"]
    plan = plan_from_pilot(pilot, lambda d: 600.0 * d.runs_per_arm, budget_s=3000.0,
                           designs=[Design(p, f, 20) for p in (1, 2, 3) for f in (1, 2, 3)])
    text = "\n".join(pilot_lines(pilot, plan))
    assert "Pilot: 2 pretrain x 2 finetune seeds per arm, 20 shared layouts" in text
    assert "| Main effect (primary) |" in text and "**chosen**" in text
    assert "Chosen: 2 pretrain x 2 finetune seeds, 20 layouts (0.67 h with --jobs 2)" in text
    assert "- A 6.0 pp half-width on the main effect: " in text and "- A 4.0 pp half-width on the DiD: " in text
    one_run = statistics(pretrain=(0,), finetune=(0,))["best"]
    assert "cannot size the study" in "\n".join(pilot_lines(one_run, {"designs": []}))


def test_a_study_beside_another_protocol_reports_two_sections_with_their_own_gates(tmp_path):
    from crl.config import ReproduceConfig, build, dump_yaml
    from crl.errors import UserError
    from crl.reproduce.study import read_beside

    sac = tmp_path / "sac"  # the paper's protocol, flown without the positive control
    sac.mkdir()
    dump_yaml(build(ReproduceConfig, "smoke", out=str(sac)), sac / "reproduce.yaml")
    sac_arms = {RAE: ARMS[RAE], CRL: ARMS[CRL]}
    write_trials(sac / "eval" / "generalisation" / "trials.csv",
                 [{**t, "algorithm": ""} for t in synthetic_trials(sac_arms, run_sd=0.04, layout_sd=0.05, seed=3)])
    beside_cfg, beside_stages, beside = read_beside(str(sac))
    assert beside["best"]["protocol"] == "SAC"  # a trials.csv from before the column: SAC, the only one then
    imitation = [{**t, "algorithm": "" if t["checkpoint"] == t["policy"] else "dagger"}
                 for t in synthetic_trials(ARMS, run_sd=0.04, layout_sd=0.05, seed=0, built_in=ANCHORS)]
    main = {"best": {**study(imitation, RAE, CRL, resamples=300), "protocol": "DAgger from the oracle"}}
    text = "\n".join(study_section(config(), [], main))
    other = "\n".join(study_section(beside_cfg, beside_stages, beside, title="## Beside it: SAC"))
    assert text.startswith("## The study (DAgger from the oracle): does CRL") and other.startswith("## Beside it: SAC")
    assert "**Verdict (selected policies).** Main effect: " in text
    assert "**Verdict (selected policies).** No verdict: the positive control" in other  # its own gate, failing
    (tmp_path / "empty").mkdir()
    with pytest.raises(UserError, match="is not a folder that crl reproduce wrote"):
        read_beside(str(tmp_path / "empty"))


@pytest.mark.parametrize("folder", ["cpu_study", "cpu_study_sac"])
def test_a_committed_study_recomputes_from_its_own_trials(folder):
    """docs/cpu_study (imitation) and docs/cpu_study_sac (SAC, the paper's protocol): each run's numbers
    recomputed from the committed trials.csv are the ones its study.json reports."""
    import json
    from pathlib import Path

    from crl.reproduce.study import read_beside

    path = Path(__file__).resolve().parents[1] / "docs" / folder
    cfg, _, statistics = read_beside(str(path))
    committed = json.loads((path / "study.json").read_text())[cfg.selection]["per_run"]
    recomputed = statistics[cfg.selection]["per_run"]
    assert len(recomputed) == len(committed) >= 12
    for ours, theirs in zip(recomputed, committed):
        assert ours == pytest.approx(theirs), (ours["arm"], ours["pretrain_seed"], ours["finetune_seed"])
