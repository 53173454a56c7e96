"""``crl reproduce --preset smoke`` end to end: every stage, every table, skipping and resuming."""

import csv
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from crl.config import ReproduceConfig, build
from crl.errors import UserError
from crl.evaluate.suites import SUITES
from crl.reproduce import makespan, plan, reproduce
from crl.reproduce.report import outcome_summary

# end-to-end: `pytest -m 'not slow'` is the fast inner loop
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("studies")]

STAGES = ["collect"] + [stage for o in ("rae-flown", "crl", "inv", "decor")
                         for stage in (f"pretrain-{o}-p0", f"finetune-{o}-frozen-p0-f0")] \
    + [f"finetune-{b}-scratch-f0" for b in ("autoaugment", "drac", "se")] \
    + ["finetune-random-frozen-f0", "finetune-control-frozen-p0-f0"] \
    + [f"evaluate-{s}" for s in ("generalisation", "shapes", "weather", "cuboids", "scale-uavs", "scale-obstacles")]


def crl(*args):
    return subprocess.run([sys.executable, "-m", "crl", *args], capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce") / "repro"
    result = crl("reproduce", "--preset", "smoke", "--out", str(out))
    assert result.returncode == 0, result.stderr[-3000:]
    return out, result.stdout


def label(entry) -> str:
    """A planned policy entry's label: a trained run's ``PolicySpec`` or a built-in's name."""
    return entry if isinstance(entry, str) else entry.label


def test_plan_holds_every_stage_in_order():
    stages = plan(build(ReproduceConfig, "smoke", out="unused"))
    assert [s.id for s in stages] == STAGES
    cuboids = next(s for s in stages if s.id == "evaluate-cuboids").config
    assert [label(p) for p in cuboids.policies] == ["rae-flown-frozen", "crl-frozen", "inv-frozen", "decor-frozen",
                                                           "autoaugment-scratch", "drac-scratch", "se-scratch",
                                                           "scripted"]
    shapes = next(s for s in stages if s.id == "evaluate-shapes").config
    assert [label(p) for p in shapes.policies] == ["rae-flown-frozen", "crl-frozen"]  # arrows compare to the first
    assert all(p.source.endswith(":best") for p in shapes.policies)
    assert [p.run.name for p in shapes.policies] == ["rae-flown-frozen-p0-f0", "crl-frozen-p0-f0"]  # the run as data
    study = next(s for s in stages if s.id == "evaluate-generalisation")
    assert [label(p) for p in study.config.policies] == ["rae-flown-frozen", "crl-frozen", "random-frozen",
                                                                "control-frozen", "rae-flown-frozen-last",
                                                                "crl-frozen-last", "seeker", "scripted", "oracle"]
    assert set(study.needs) == {"finetune-rae-flown-frozen-p0-f0", "finetune-crl-frozen-p0-f0",
                                "finetune-random-frozen-f0", "finetune-control-frozen-p0-f0"}
    anchor = next(s for s in stages if s.id == "finetune-random-frozen-f0").config
    assert (anchor.encoder, anchor.mode_name) == ("random", "frozen")
    control = next(s for s in stages if s.id == "finetune-control-frozen-p0-f0")  # the gate: RAE's encoder, coarser
    assert control.config.encoder.endswith("pretrain/rae-flown-p0/encoder.pt") and control.config.input_pooling == 32
    assert control.needs == ("pretrain-rae-flown-p0",) and control.config.mode_name == "frozen"


def test_nested_runs_share_finetune_seeds_across_arms():
    cfg = build(ReproduceConfig, "cpu", out="unused")
    stages = plan(cfg)
    finetunes = [s for s in stages if s.kind == "finetune" and s.config.encoder != "random"
                 and s.config.input_pooling == 1]
    by_arm = {}
    for stage in finetunes:
        arm = stage.id.removeprefix("finetune-").rsplit("-p", 1)[0]
        by_arm.setdefault(arm, []).append((stage.config.encoder.split("/")[-2], stage.config.seed))
    assert set(by_arm) == {"rae-flown-frozen", "crl-frozen"}
    for arm, runs in by_arm.items():
        method = arm.removesuffix("-frozen")
        assert runs == [(f"{method}-p{p}", f) for p in cfg.pretrain_seeds for f in cfg.finetune_seeds]
    assert sum(1 for s in stages if s.kind == "pretrain") == 2 * len(cfg.pretrain_seeds)


def test_jobs_time_model_runs_independent_stages_side_by_side():
    cfg = build(ReproduceConfig, "cpu", out="unused")
    stages = plan(cfg)
    serial, parallel = makespan(stages, 1), makespan(stages, 2)
    assert serial == pytest.approx(sum(s.estimate_s for s in stages))
    assert 0.5 * serial <= parallel < 0.62 * serial  # two cores busy, bar collection and the last evaluation
    done = {s.id for s in stages if s.kind in ("collect", "pretrain")}
    assert makespan(stages, 2, done) < parallel


def test_each_study_scene_flies_the_study_suite_on_the_same_policies():
    stages = {s.id: s for s in plan(build(ReproduceConfig, "cpu", out="runs/x", study_scenes=["paper", "hard"]))}
    primary, hard = stages["evaluate-generalisation"].config, stages["evaluate-generalisation-hard"].config
    assert (primary.scene, hard.scene) == ("paper", "hard")
    assert hard.policies == primary.policies and hard.out == "runs/x/eval/generalisation-hard"
    assert stages["evaluate-generalisation-hard"].needs == stages["evaluate-generalisation"].needs
    with pytest.raises(UserError, match="unknown scene 'nosuch'"):
        plan(build(ReproduceConfig, "cpu", out="unused", study_scenes=["paper", "nosuch"]))
    with pytest.raises(UserError, match="each once"):
        build(ReproduceConfig, "cpu", out="unused", study_scenes=["paper", "paper"])


def test_online_setting_keeps_each_objectives_terms():
    stages = {s.id: s.config for s in plan(build(ReproduceConfig, "paper", out="unused", pretrain_seeds=[0],
                                                 finetune_seeds=[0]))}
    for objective in ("rae-flown", "crl", "inv", "decor"):
        finetune = stages[f"finetune-{objective}-online-crl-p0-f0"]
        assert finetune.encoder_mode == "online-crl" and finetune.online_objective == objective
        assert finetune.encoder.endswith(f"pretrain/{objective}-p0/encoder.pt")
    for baseline in ("autoaugment", "drac", "se"):
        assert stages[f"finetune-{baseline}-scratch-f0"].mode_name == "scratch"
        assert stages[f"finetune-{baseline}-scratch-f0"].method == baseline


def test_a_study_logging_to_wandb_puts_each_arms_runs_in_one_group():
    logged = plan(build(ReproduceConfig, "smoke", out="s", finetune={"wandb_project": "p"},
                        pretrain={"wandb_project": "p"}))
    groups = {s.id: s.config.wandb_group for s in logged if s.kind in ("pretrain", "finetune")}
    assert groups["pretrain-crl-p0"] == "crl" and groups["finetune-crl-frozen-p0-f0"] == "crl-frozen"
    assert groups["finetune-random-frozen-f0"] == "random-frozen"
    assert {getattr(s.config, "wandb_group", None) for s in plan(build(ReproduceConfig, "smoke", out="s"))} == {None}


def test_dry_run_prints_the_plan_and_runs_nothing(tmp_path, crl_in_process):
    result = crl_in_process("reproduce", "--preset", "cpu", "--out", str(tmp_path / "never"), "--dry-run")
    assert result.returncode == 0, result.stderr
    assert "estimated time left" in result.stdout and "reduced against the paper's scale" in result.stdout
    assert "reproduce.baselines: paper ['autoaugment', 'drac', 'se'] -> []" in result.stdout
    assert "with --jobs 2" in result.stdout
    assert "design: 2 pretrain x 5 finetune seeds = 10 runs per arm (rae-flown, crl), trained by DAgger " \
        "from the oracle" in result.stdout
    for stage in ("collect", "pretrain-crl-p1", "finetune-rae-flown-frozen-p1-f2", "evaluate-generalisation"):
        assert stage in result.stdout
    assert not (tmp_path / "never").exists()


def test_cpu_preset_is_sized_under_two_and_a_half_hours():
    # The time model (measured unit costs) must keep the cpu study inside one working session.
    cfg = build(ReproduceConfig, "cpu", out="unused")
    stages = plan(cfg)
    assert cfg.jobs == 2 and makespan(stages, cfg.jobs) < 2.5 * 3600
    finetunes = [s.config for s in stages if s.kind == "finetune"]
    runs = len(cfg.objectives) * len(cfg.pretrain_seeds) * len(cfg.finetune_seeds)
    assert len(finetunes) == runs + 2 * cfg.anchor_runs and all(config.mode_name == "frozen" for config in finetunes)
    assert all(config.eval_every > 0 and config.eval_episodes > 0 for config in finetunes)


def test_smoke_reproduce_writes_every_table_and_figure(smoke_run):
    out, stdout = smoke_run
    report = (out / "REPORT.md").read_text()
    for title in (SUITES.get(name).title for name in SUITES):
        assert title in report
    for heading in ("The study (SAC): does CRL generalise better", "Decision rule, fixed before the run", "Per run",
                    "**Main effect** (primary)", "Sensitivity: the last policy", "Verdict (selected policies)",
                    "Does CRL beat RAE on unseen shapes?", "**Verdict.**", "**How those trials ended**",
                    "Reduced against the paper's scale",
                    "Difference against SAC + RAE", "How the trials ended", "Running it again",
                    "SAC + RAE + DrAC", "Encoders after pretraining"):
        assert heading in report, heading
    assert "| 74.4 | 62.5 |" in report  # the paper's cube CRL row, beside ours
    for figure in ("figures/answer.png", "figures/scalability.png", "figures/learning_curves.png",
                   "eval/shapes/trajectories.png", "eval/shapes/distance_speed.png"):
        assert (out / figure).is_file() and f"]({figure})" in report
    for stage in STAGES:
        marker = json.loads((out / "stages" / f"{stage}.json").read_text())
        assert marker["id"] == stage and marker["config"]
        assert (out / "configs" / f"{stage}.yaml").is_file()
    assert (out / "finetune" / "crl-frozen-p0-f0" / "policy.pt").is_file()
    assert (out / "finetune" / "crl-frozen-p0-f0" / "policies" / "episode-00002.pt").is_file()
    # the rule comes before the numbers
    assert report.index("Decision rule") < report.index("**Main effect** (primary)")


def test_every_json_artifact_parses_strictly(smoke_run):
    out, _ = smoke_run
    paths = list(out.rglob("*.json"))
    assert out / "study.json" in paths and out / "eval" / "shapes" / "metrics.json" in paths
    for path in paths:
        json.loads(path.read_text(), parse_constant=lambda name, path=path: pytest.fail(f"{path}: bare {name}"))


def test_training_validation_and_test_rows_carry_their_reset_seeds(smoke_run):
    out, _ = smoke_run
    run = out / "finetune" / "crl-frozen-p0-f0"
    train = {int(r["reset_seed"]) for r in csv.DictReader((run / "metrics.csv").open())}
    validation = {int(r["reset_seed"]) for r in csv.DictReader((run / "evaluations.csv").open())}
    test = {int(r["reset_seed"]) for r in csv.DictReader((out / "eval" / "generalisation" / "trials.csv").open())}
    assert train and validation and test
    assert not (train & validation) and not (test & (train | validation))


def test_evaluate_takes_best_or_last_of_a_run(smoke_run, tmp_path, crl_in_process):
    out, _ = smoke_run
    run = out / "finetune" / "crl-frozen-p0-f0"
    result = crl_in_process("evaluate", "--preset", "smoke", "--suite", "cuboids", "--policy", f"{run}:best",
                 "--policy", f"{run}:last", "--episodes", "1", "--set", "plots=false", "--out", str(tmp_path / "eval"))
    assert result.returncode == 0, result.stderr
    rows = list(csv.DictReader((tmp_path / "eval" / "trials.csv").open()))
    assert {r["policy"] for r in rows} == {"crl-frozen-p0-f0:best", "crl-frozen-p0-f0:last"}
    assert all(r["checkpoint"].endswith("policies/episode-00002.pt") for r in rows if r["policy"].endswith("best"))


def test_second_run_skips_finished_stages(smoke_run):
    out, _ = smoke_run
    result = reproduce(build(ReproduceConfig, "smoke", out=str(out)), show_progress=False, echo=lambda line: None)
    assert result.ran == [] and result.skipped == STAGES
    assert result.report.is_file()


def test_an_interrupted_stage_resumes_from_its_checkpoint(smoke_run):
    out, _ = smoke_run
    (out / "stages" / "finetune-crl-frozen-p0-f0.json").unlink()  # as if killed after its last checkpoint
    lines = []
    result = reproduce(build(ReproduceConfig, "smoke", out=str(out)), show_progress=False, echo=lines.append)
    assert result.ran == ["finetune-crl-frozen-p0-f0"]
    assert (out / "stages" / "finetune-crl-frozen-p0-f0.json").is_file()
    note = result.notes["finetune-crl-frozen-p0-f0"]
    assert note.startswith("resumed from episode 2 without its replay buffer")  # the smoke study keeps none
    assert note in (out / "REPORT.md").read_text()


def test_a_finished_stage_with_damaged_outputs_is_redone_and_reported(smoke_run):
    out, _ = smoke_run  # damaged in place: the redone stages leave the study whole for the tests after this one
    metrics = out / "eval" / "shapes" / "metrics.json"  # one edited number, still valid JSON: its checksum tells
    metrics.write_text(re.sub(r'"mean": [0-9.]+', '"mean": 1.0', metrics.read_text(), count=1))
    (out / "pretrain" / "rae-flown-p0" / "encoder.pt").write_bytes(b"damaged")
    result = reproduce(build(ReproduceConfig, "smoke", out=str(out)), show_progress=False, echo=lambda line: None)
    assert result.ran == ["pretrain-rae-flown-p0", "evaluate-shapes"]
    report = (out / "REPORT.md").read_text()
    for stage in result.ran:
        assert result.notes[stage].startswith("redone: its outputs were damaged") and result.notes[stage] in report
    assert "resumed from last.ckpt" in result.notes["pretrain-rae-flown-p0"]


def test_a_stage_run_again_with_the_same_output_keeps_every_stage_made_from_it(smoke_run, tmp_path):
    out = tmp_path / "study"
    shutil.copytree(smoke_run[0], out)
    (out / "stages" / "collect.json").unlink()  # as a damaged marker's message advises
    result = reproduce(build(ReproduceConfig, "smoke", out=str(out)), show_progress=False, echo=lambda line: None)
    assert result.ran == ["collect"] and sorted(result.skipped) == sorted(STAGES[1:])
    for stage in ("pretrain-crl-p0", "finetune-crl-frozen-p0-f0", "evaluate-shapes"):
        assert result.notes[stage].startswith("kept: what it was made from is unchanged")


def test_a_changed_input_reruns_every_stage_made_from_it_and_sets_its_old_run_aside(smoke_run, tmp_path):
    """Issue 35: after an input changed, the stages trained on the old one were skipped."""
    out = tmp_path / "study"
    shutil.copytree(smoke_run[0], out)
    for name in ("encoder.pt", "encoder.pt.sha256"):  # another valid encoder where crl-p0's was
        shutil.copy(out / "pretrain" / "inv-p0" / name, out / "pretrain" / "crl-p0" / name)
    old_policy = (out / "finetune" / "crl-frozen-p0-f0" / "policy.pt").read_bytes()
    result = reproduce(build(ReproduceConfig, "smoke", out=str(out)), show_progress=False, echo=lambda line: None)
    assert result.ran == ["finetune-crl-frozen-p0-f0", *STAGES[-6:]]  # every suite flies the crl arm
    note = result.notes["finetune-crl-frozen-p0-f0"]
    assert note.startswith("runs again: the output of pretrain-crl-p0, which it was made from, has changed")
    assert "moved to crl-frozen-p0-f0.superseded-1" in note and note in (out / "REPORT.md").read_text()
    assert (out / "finetune" / "crl-frozen-p0-f0.superseded-1" / "policy.pt").read_bytes() == old_policy  # kept

    stage = "finetune-rae-flown-frozen-p0-f0"  # killed mid-way, and what it started from changed since
    (out / "stages" / f"{stage}.json").unlink()
    (out / "stages" / f"{stage}.started.json").write_text(json.dumps({"inputs": {"pretrain-rae-flown-p0": "0"}}))
    result = reproduce(build(ReproduceConfig, "smoke", out=str(out)), show_progress=False, echo=lambda line: None)
    assert result.ran[0] == stage and "resumed" not in result.notes[stage]
    assert result.notes[stage].startswith("started afresh: the run made from other inputs was moved")
    assert not (out / "stages" / f"{stage}.started.json").exists()


def test_a_moved_folder_still_skips_and_other_settings_exit_2(smoke_run, tmp_path, crl_in_process):
    out, _ = smoke_run
    moved = tmp_path / "moved"
    shutil.copytree(out, moved)
    dry = crl_in_process("reproduce", "--preset", "smoke", "--out", str(moved), "--dry-run")
    assert dry.returncode == 0, dry.stderr
    stage_lines = [line for line in dry.stdout.splitlines() if re.match(r"\s+\d+\. ", line)]
    assert len(stage_lines) == len(STAGES) and all(" done " in line for line in stage_lines)
    result = crl_in_process("reproduce", "--preset", "smoke", "--out", str(moved), "--eval-episodes", "3")
    assert result.returncode == 2
    (line,) = result.stderr.strip().splitlines()
    assert "stage evaluate-generalisation" in line and "finished with other settings" in line and "episodes" in line


def trial_rows(path, out):
    """trials.csv rows with the run folder written as <out>, so that two folders compare."""
    return [{**r, "checkpoint": r["checkpoint"].replace(str(out), "<out>")} for r in csv.DictReader(path.open())]


@pytest.mark.slow
def test_jobs_2_gives_the_results_of_jobs_1(smoke_run, lean_study_on_two_jobs):
    out, _ = smoke_run
    parallel = lean_study_on_two_jobs.out  # the study's own stages, run with --jobs 2
    study = "eval/generalisation/trials.csv"
    assert trial_rows(parallel / study, parallel) == trial_rows(out / study, out)
    for run in ("rae-flown-frozen-p0-f0", "crl-frozen-p0-f0"):
        for name in ("evaluations.csv", "metrics.csv"):
            ours = [{k: v for k, v in r.items() if k not in ("seconds", "uav_steps_per_s", "updates_per_s")}
                    for r in csv.DictReader((parallel / "finetune" / run / name).open())]
            theirs = [{k: v for k, v in r.items() if k not in ("seconds", "uav_steps_per_s", "updates_per_s")}
                      for r in csv.DictReader((out / "finetune" / run / name).open())]
            assert ours == theirs, (run, name)


@pytest.mark.slow
def test_a_stage_killed_mid_way_is_run_again(tmp_path):
    out = tmp_path / "killed"
    settings = dict(objectives=["rae"], suites=["generalisation"], baselines=[])  # the cuboids suite's baselines
    command = [sys.executable, "-m", "crl", "reproduce", "--preset", "smoke", "--out", str(out), "--jobs", "2",
               "--objectives", "rae", "--suites", "generalisation", "--set", "baselines=[]"]
    stages = plan(build(ReproduceConfig, "smoke", out=str(out), **settings))

    def started_unfinished():
        return [s.id for s in stages if s.kind != "collect" and Path(s.config.out).exists()
                and not (out / "stages" / f"{s.id}.json").exists()]

    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 300
        while not started_unfinished() and process.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        os.kill(process.pid, signal.SIGTERM)  # reproduce alone: it must end its stage processes with it
        process.wait(timeout=60)
        for _ in range(100):  # then the process group (its stage processes) empties
            try:
                os.killpg(process.pid, 0)
            except ProcessLookupError:
                break
            time.sleep(0.1)
        else:
            pytest.fail("stage processes outlived reproduce")
    finally:
        try:
            os.killpg(process.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        process.wait()
    killed = started_unfinished()
    assert killed, "no stage was running when the run was killed"
    lines = []
    result = reproduce(build(ReproduceConfig, "smoke", out=str(out), **settings), show_progress=False,
                       echo=lines.append)
    assert set(killed) <= set(result.ran)
    assert not set(killed) & set(result.skipped)
    assert all((out / "stages" / f"{s.id}.json").is_file() for s in stages)


def test_bad_reproduce_inputs_exit_2(tmp_path, crl_in_process):
    for args, expected in ((["--preset", "huge"], "unknown preset 'huge'"),
                           (["--preset", "smoke", "--objectives", "crl,vae"], "unknown objective 'vae'"),
                           (["--preset", "smoke", "--suites", "shapes,moon"], "unknown suite 'moon'")):
        result = crl_in_process("reproduce", "--out", str(tmp_path / "x"), "--dry-run", *args)
        assert result.returncode == 2, args
        (line,) = result.stderr.strip().splitlines()
        assert expected in line


def test_outcome_summary_lists_the_largest_outcomes_first():
    summary = outcome_summary({"arrived": 0.29, "obstacle": 0.015, "uav": 0.0, "floor": 0.45, "out_of_volume": 0.004,
                               "timeout": 0.245})
    assert summary == "floor 45%, arrived 29%, timeout 24%, obstacle 2%"


@pytest.mark.parametrize("record", ["stages/collect.json", "pretrain/crl-p0/probe.json"])
@pytest.mark.parametrize("damage", ["truncated", "an object without its fields"])
def test_a_damaged_record_of_a_finished_study_is_one_line(smoke_run, tmp_path, crl_in_process, record, damage):
    """A stage marker the rerun reads to skip a stage, a probe.json the report reads: one line naming the file."""
    out, _ = smoke_run
    copy = tmp_path / "study"
    shutil.copytree(out, copy)
    path = copy / record
    path.write_text(path.read_text()[:40] if damage == "truncated" else "{}")
    result = crl_in_process("reproduce", "--preset", "smoke", "--out", str(copy))
    assert result.returncode == 2, result.stderr[-2000:]
    (line,) = result.stderr.strip().splitlines()[-1:]
    assert str(path) in line and "is damaged" in line and "Traceback" not in result.stderr
