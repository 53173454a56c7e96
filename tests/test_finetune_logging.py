"""Finetune's curves are indexed by environment steps (UAV transitions), as SB3's and CleanRL's are."""

import csv
import sys

import pytest

from crl.finetune.run_log import STEP


def scalars(run_folder):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    accumulator = EventAccumulator(str(run_folder / "tensorboard"))
    accumulator.Reload()
    return {tag: [(e.step, e.value) for e in accumulator.Scalars(tag)] for tag in accumulator.Tags()["scalars"]}


def test_tensorboard_and_csv_are_indexed_by_environment_steps(smoke_policy):
    run = smoke_policy.parent
    with (run / "metrics.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert next(iter(rows[0])) == STEP == "uav_steps"  # the first column; episode stays a column
    steps = [int(r[STEP]) for r in rows]
    assert steps == sorted(steps) and steps[0] > 0 and len(set(steps)) == len(steps)
    logged = scalars(run)
    assert [step for step, _ in logged["train/return"]] == steps
    assert [value for _, value in logged["train/episode"]] == [float(r["episode"]) for r in rows]
    assert [step for step, _ in logged["loss/critic"]] == [int(r[STEP]) for r in rows if r["critic"]]
    with (run / "evaluations.csv").open() as handle:
        evaluations = list(csv.DictReader(handle))
    assert [step for step, _ in logged["eval/success_rate"]] == [int(r[STEP]) for r in evaluations]
    assert int(evaluations[-1][STEP]) == steps[-1]  # the last evaluation follows the last episode


def test_wandb_missing_is_one_line_for_finetune(tmp_path, monkeypatch):
    from crl.config import FinetuneConfig, build
    from crl.errors import UserError
    from crl.finetune import finetune

    assert FinetuneConfig().wandb_project is None
    monkeypatch.setitem(sys.modules, "wandb", None)
    with pytest.raises(UserError, match=r"pip install 'crl\[wandb\]'"):
        finetune(build(FinetuneConfig, "smoke", out=str(tmp_path / "run"), encoder_mode="scratch",
                       wandb_project="crl-test"), show_progress=False)


@pytest.mark.slow
def test_wandb_offline_run_gets_the_finetune_curves(tmp_path):
    pytest.importorskip("wandb")
    import os
    import subprocess

    out = tmp_path / "run"
    result = subprocess.run(  # its own process: wandb's service finishes the run log at exit
        [sys.executable, "-m", "crl", "finetune", "--preset", "smoke", "--out", str(out), "--encoder-mode", "scratch",
         "--no-progress", "--set", "wandb_project=crl-test"],
        capture_output=True, text=True, timeout=300, env={**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true"})
    assert result.returncode == 0, result.stderr[-3000:]
    (log,) = (out / "wandb").glob("offline-run-*/run-*.wandb")
    recorded = log.read_bytes()
    for name in (b"train/return", b"train/success_rate", b"loss/critic", b"eval/success_rate", b"encoder_mode"):
        assert name in recorded, name
    assert (out / "wandb_run_id").is_file()
