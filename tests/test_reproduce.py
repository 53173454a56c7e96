"""``crl reproduce --preset smoke`` end to end: every stage, every table, skipping and resuming."""

import json
import re
import shutil
import subprocess
import sys

import pytest

from crl.config import ReproduceConfig, build
from crl.evaluate.suites import SUITES
from crl.evaluate.study_report import outcome_summary
from crl.reproduce import plan, reproduce

pytestmark = pytest.mark.slow  # end-to-end: `pytest -m 'not slow'` is the fast inner loop

STAGES = ["collect"] + [f"{kind}-{o}-seed0" for o in ("rae", "crl", "inv", "decor") for kind in ("pretrain", "finetune")] \
    + [f"finetune-{b}-seed0" for b in ("autoaugment", "drac", "se")] \
    + [f"evaluate-{s}" for s in ("shapes", "weather", "cuboids", "scale-uavs", "scale-obstacles")]


def crl(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "crl", *args], capture_output=True, text=True, timeout=600, cwd=cwd)


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce") / "repro"
    result = crl("reproduce", "--preset", "smoke", "--out", str(out))
    assert result.returncode == 0, result.stderr[-3000:]
    return out, result.stdout


def test_plan_holds_every_stage_in_order():
    stages = plan(build(ReproduceConfig, "smoke", out="unused"))
    assert [s.id for s in stages] == STAGES
    cuboids = next(s for s in stages if s.id == "evaluate-cuboids").config
    assert [p.split("=")[0] for p in cuboids.policies] == ["rae", "crl", "inv", "decor", "autoaugment", "drac", "se",
                                                           "scripted"]
    shapes = next(s for s in stages if s.id == "evaluate-shapes").config
    assert [p.split("=")[0] for p in shapes.policies] == ["rae", "crl"]  # the baseline first: arrows compare to it


def test_online_setting_keeps_each_objectives_terms():
    stages = {s.id: s.config for s in plan(build(ReproduceConfig, "paper", out="unused", seeds=1))}
    for objective in ("rae", "crl", "inv", "decor"):
        finetune = stages[f"finetune-{objective}-seed0"]
        assert finetune.encoder_mode == "online-crl" and finetune.online_objective == objective
        assert finetune.encoder.endswith(f"pretrain/{objective}-seed0/encoder.pt")
    for baseline in ("autoaugment", "drac", "se"):
        assert stages[f"finetune-{baseline}-seed0"].mode_name == "scratch"
        assert stages[f"finetune-{baseline}-seed0"].method == baseline


def test_dry_run_prints_the_plan_and_runs_nothing(tmp_path):
    result = crl("reproduce", "--preset", "cpu", "--out", str(tmp_path / "never"), "--dry-run")
    assert result.returncode == 0, result.stderr
    assert "estimated time left" in result.stdout and "reduced against the paper's scale" in result.stdout
    assert "reproduce.seeds: paper 3 -> 1" in result.stdout
    assert "reproduce.baseline_finetune: paper {} -> {'episodes': 20" in result.stdout
    for stage in STAGES:
        assert stage in result.stdout
    assert not (tmp_path / "never").exists()


def test_cpu_preset_is_sized_under_two_and_a_half_hours():
    # The time model (measured unit costs) must keep the cpu study inside one working session.
    stages = plan(build(ReproduceConfig, "cpu", out="unused"))
    assert sum(s.estimate_s for s in stages) < 2.5 * 3600
    finetunes = {s.id: s.config for s in stages if s.kind == "finetune"}
    for baseline in ("autoaugment", "drac", "se"):  # table 7's rows: from scratch, on a reduced budget
        config = finetunes.pop(f"finetune-{baseline}-seed0")
        assert config.mode_name == "scratch" and config.episodes == 20 and config.updates_per_episode == 25
    assert all(config.mode_name == "frozen" for config in finetunes.values())


def test_smoke_reproduce_writes_every_table_and_figure(smoke_run):
    out, stdout = smoke_run
    report = (out / "REPORT.md").read_text()
    for title in (SUITES.get(name).title for name in SUITES):
        assert title in report
    for heading in ("Does CRL beat RAE on unseen shapes?", "**Verdict.**", "**How those trials ended**",
                    "Reduced against the paper's scale",
                    "Difference against SAC + RAE", "How the trials ended", "Running it again",
                    "SAC + RAE + DrAC", "Encoders after pretraining"):
        assert heading in report, heading
    assert "| 74.4 | 62.5 |" in report  # the paper's cube CRL row, beside ours
    for figure in ("figures/scalability.png", "figures/learning_curves.png", "eval/shapes/trajectories.png",
                   "eval/shapes/distance_speed.png"):
        assert (out / figure).is_file() and f"]({figure})" in report
    for stage in STAGES:
        marker = json.loads((out / "stages" / f"{stage}.json").read_text())
        assert marker["id"] == stage and marker["config"]
        assert (out / "configs" / f"{stage}.yaml").is_file()
    assert (out / "finetune" / "crl-seed0" / "policy.pt").is_file()


def test_second_run_skips_finished_stages(smoke_run):
    out, _ = smoke_run
    result = reproduce(build(ReproduceConfig, "smoke", out=str(out)), show_progress=False, echo=lambda line: None)
    assert result.ran == [] and result.skipped == STAGES
    assert result.report.is_file()


def test_an_interrupted_stage_resumes_from_its_checkpoint(smoke_run):
    out, _ = smoke_run
    (out / "stages" / "finetune-crl-seed0.json").unlink()  # as if killed after its last checkpoint
    lines = []
    result = reproduce(build(ReproduceConfig, "smoke", out=str(out)), show_progress=False, echo=lines.append)
    assert result.ran == ["finetune-crl-seed0"]
    assert (out / "stages" / "finetune-crl-seed0.json").is_file()
    note = result.notes["finetune-crl-seed0"]
    assert note.startswith("resumed from episode 2 without its replay buffer")  # the smoke study keeps none
    assert note in (out / "REPORT.md").read_text()


def test_a_finished_stage_with_damaged_outputs_is_redone_and_reported(smoke_run, tmp_path):
    out, _ = smoke_run
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    shutil.rmtree(copy / "eval" / "shapes")
    (copy / "pretrain" / "rae-seed0" / "encoder.pt").write_bytes(b"damaged")
    result = reproduce(build(ReproduceConfig, "smoke", out=str(copy)), show_progress=False, echo=lambda line: None)
    assert result.ran == ["pretrain-rae-seed0", "evaluate-shapes"]
    report = (copy / "REPORT.md").read_text()
    for stage in result.ran:
        assert result.notes[stage].startswith("redone: its outputs were damaged") and result.notes[stage] in report
    assert "resumed from last.ckpt" in result.notes["pretrain-rae-seed0"]


def test_a_moved_folder_still_skips_and_other_settings_exit_2(smoke_run, tmp_path):
    out, _ = smoke_run
    moved = tmp_path / "moved"
    shutil.copytree(out, moved)
    dry = crl("reproduce", "--preset", "smoke", "--out", str(moved), "--dry-run")
    assert dry.returncode == 0, dry.stderr
    stage_lines = [line for line in dry.stdout.splitlines() if re.match(r"\s+\d+\. ", line)]
    assert len(stage_lines) == len(STAGES) and all(" done " in line for line in stage_lines)
    result = crl("reproduce", "--preset", "smoke", "--out", str(moved), "--eval-episodes", "3")
    assert result.returncode == 2
    (line,) = result.stderr.strip().splitlines()
    assert "stage evaluate-shapes" in line and "finished with other settings" in line and "episodes" in line


def test_bad_reproduce_inputs_exit_2(tmp_path):
    for args, expected in ((["--preset", "huge"], "unknown preset 'huge'"),
                           (["--preset", "smoke", "--objectives", "crl,vae"], "unknown objective 'vae'"),
                           (["--preset", "smoke", "--suites", "shapes,moon"], "unknown suite 'moon'")):
        result = crl("reproduce", "--out", str(tmp_path / "x"), "--dry-run", *args)
        assert result.returncode == 2, args
        (line,) = result.stderr.strip().splitlines()
        assert expected in line


def test_outcome_summary_lists_the_largest_outcomes_first():
    summary = outcome_summary({"arrived": 0.29, "obstacle": 0.015, "uav": 0.0, "floor": 0.45, "out_of_volume": 0.004,
                               "timeout": 0.245})
    assert summary == "floor 45%, arrived 29%, timeout 24%, obstacle 2%"
