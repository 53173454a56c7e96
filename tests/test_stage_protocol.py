"""The stage protocol (crl.reproduce.stages): each kind runs, resumes, checks its outputs, asks for resources and
hands the report what it reads itself, so running a stage, verifying it, requesting its machine, printing the plan
and writing REPORT.md never test its kind's name."""

import dataclasses
import json
from pathlib import Path
from types import SimpleNamespace

import pytest

from crl import run_files
from crl.checksums import replace_with_checksum
from crl.config import ReproduceConfig, build
from crl.reproduce import Stage, outputs_problem, plan, run_stage
from crl.reproduce import stages as kinds
from crl.reproduce.report_study import finetune_runs, study_stages
from crl.reproduce.stages import GPU_SHARE, PROBE_KEYS, STAGE_KINDS, StageKind
from crl.reproduce.study import format_plan

pytestmark = pytest.mark.xdist_group("test_stage_protocol")  # its module fixtures are built once, on one worker


@pytest.fixture(scope="module")
def smoke_stages():
    """One stage of each kind from a smoke plan of 2 workers and 4 jobs (nothing runs)."""
    return {s.kind: s for s in plan(build(ReproduceConfig, "smoke", out="/tmp/unused-study", workers=2, jobs=4))}


def test_every_planned_stage_has_a_registered_kind_that_names_its_command(smoke_stages):
    assert set(smoke_stages) == set(STAGE_KINDS.names()) == {"collect", "pretrain", "finetune", "evaluate"}
    for kind, stage in smoke_stages.items():
        assert stage.protocol is STAGE_KINDS.get(kind)
        assert stage.command.startswith(f"crl {kind} ") and stage.command.endswith(f"configs/{stage.id}.yaml")
    assert smoke_stages["pretrain"].command.startswith(f"crl pretrain {smoke_stages['collect'].config.out} --config")


def test_ray_requests_each_stage_s_cores_and_a_gpu_share_for_training(smoke_stages):
    def request(kind, device, cluster_cpus):
        stage = smoke_stages[kind]
        return stage.protocol.resources(stage.cores, device, cluster_cpus)

    assert [smoke_stages[k].cores for k in ("collect", "pretrain", "finetune", "evaluate")] == [2, 1, 1, 2]
    assert request("collect", "cuda", 16) == {"num_cpus": 2}
    assert request("finetune", "cuda", 16) == {"num_cpus": 1, "num_gpus": GPU_SHARE}
    assert request("pretrain", "cuda:1", 16) == {"num_cpus": 1, "num_gpus": GPU_SHARE}
    assert request("pretrain", "cpu", 16) == {"num_cpus": 1}
    assert request("evaluate", "cuda", 1) == {"num_cpus": 1}  # never more than the cluster has


def test_a_stage_keeps_at_most_jobs_cores_busy(smoke_stages):
    collect = smoke_stages["collect"]
    assert collect.protocol.cores(collect.config, 1) == 1
    assert collect.protocol.cores(dataclasses.replace(collect.config, workers=3), 8) == 3


@pytest.mark.parametrize("kind, checkpoint, resume", [("pretrain", run_files.LAST_CKPT, "last"),
                                                       ("finetune", run_files.LAST_PT, True)])
def test_a_training_stage_resumes_only_where_its_last_checkpoint_is(smoke_stages, tmp_path, kind, checkpoint, resume):
    config = dataclasses.replace(smoke_stages[kind].config, out=str(tmp_path))
    protocol = STAGE_KINDS.get(kind)
    assert protocol.resumed(config) == config
    (tmp_path / run_files.CHECKPOINTS_DIR).mkdir()
    (tmp_path / run_files.CHECKPOINTS_DIR / checkpoint).write_bytes(b"kept")
    assert protocol.resumed(config) == dataclasses.replace(config, resume=resume)


def test_run_stage_calls_the_kind_s_function_and_writes_its_summary_and_resume_note(smoke_stages, monkeypatch):
    called = {}

    def fake(name, result):
        def stage_function(config, show_progress):
            called[name] = (config, show_progress)
            return result
        monkeypatch.setattr(kinds, name, stage_function)

    fake("collect", SimpleNamespace(summary=lambda: "collected", shards_skipped=2))
    fake("pretrain", SimpleNamespace(encoder_path="p/encoder.pt", global_step=7, resumed_from="c/last.ckpt"))
    fake("finetune", SimpleNamespace(summary=lambda: "trained", resume_note=None))
    fake("evaluate", SimpleNamespace(summary=lambda: "flown"))
    outcomes = {kind: run_stage(stage, show_progress=False) for kind, stage in smoke_stages.items()}
    assert outcomes == {
        "collect": ("collected", "resumed: kept 2 complete shard(s)"),
        "pretrain": ("p/encoder.pt (step 7)",
                     "resumed from last.ckpt (weights, optimizer and step restored by Lightning)"),
        "finetune": ("trained", None),
        "evaluate": ("flown", None)}
    assert all(called[kind] == (stage.config, False) for kind, stage in smoke_stages.items())


def _stage_in(stage: Stage, out: Path) -> Stage:
    return dataclasses.replace(stage, config=dataclasses.replace(stage.config, out=str(out)))


@pytest.mark.parametrize("kind, weights", [("pretrain", run_files.ENCODER_PT), ("finetune", run_files.POLICY_PT)])
def test_a_training_stage_s_weights_must_be_there_and_match_their_checksum(smoke_stages, tmp_path, kind, weights):
    stage = _stage_in(smoke_stages[kind], tmp_path)
    assert outputs_problem(stage) == f"{tmp_path / weights} is missing"
    (tmp_path / "new").write_bytes(b"weights")
    replace_with_checksum(tmp_path / "new", tmp_path / weights)
    assert outputs_problem(stage) is None
    (tmp_path / weights).write_bytes(b"weighs")
    assert "is damaged or was not written completely" in outputs_problem(stage)


def test_an_evaluation_needs_its_table_and_a_readable_metrics_file(smoke_stages, tmp_path):
    stage = _stage_in(smoke_stages["evaluate"], tmp_path)
    assert outputs_problem(stage) == f"{tmp_path / run_files.METRICS_JSON} is missing"
    (tmp_path / run_files.METRICS_JSON).write_text("{")
    assert outputs_problem(stage) == f"{tmp_path / run_files.TABLE_MD} is missing"
    (tmp_path / run_files.TABLE_MD).write_text("| table |")
    assert outputs_problem(stage) == f"{tmp_path / run_files.METRICS_JSON} is not valid JSON"
    (tmp_path / run_files.METRICS_JSON).write_text(json.dumps({"success": 1.0}))
    assert outputs_problem(stage) is None


def test_a_collection_without_a_dataset_is_a_one_line_problem(smoke_stages, tmp_path):
    problem = outputs_problem(_stage_in(smoke_stages["collect"], tmp_path))
    assert problem and "\n" not in problem and str(tmp_path) in problem


def test_each_kind_hands_the_report_its_own_files(smoke_stages, tmp_path):
    """What REPORT.md reads: an evaluation's suite, a finetune run's arm, divergence and log, an encoder's probes."""
    stages = {kind: _stage_in(stage, tmp_path / kind) for kind, stage in smoke_stages.items()}
    for stage in stages.values():
        Path(stage.config.out).mkdir()
    finetune, pretrain = stages["finetune"], stages["pretrain"]
    assert [s.protocol.divergence(s.config) for s in stages.values()] == [None] * 4
    assert [s.protocol.probes(s.config) for s in stages.values()] == [None] * 4
    assert not any(s.protocol.logs_episodes(s.config) for s in stages.values())
    diverged = {"episode": 3, "updates": 75, "error": "nan"}
    (Path(finetune.config.out) / run_files.DIVERGED_JSON).write_text(json.dumps(diverged))
    (Path(finetune.config.out) / run_files.METRICS_CSV).write_text("episode,return\n1,0.5\n")
    probe = {key: 0.5 for key in PROBE_KEYS}
    (Path(pretrain.config.out) / run_files.PROBE_JSON).write_text(json.dumps(probe))
    assert finetune.protocol.divergence(finetune.config) == (
        "diverged in episode 3 (update 75); its validated best is tested")
    assert finetune.protocol.logs_episodes(finetune.config)
    assert pretrain.protocol.probes(pretrain.config) == probe
    assert [s.protocol.suite(s.config) for s in stages.values()] == [None, None, None, stages["evaluate"].config.suite]
    assert {k: s.protocol.seed_role for k, s in stages.items()} == {
        "collect": "collection", "pretrain": None, "finetune": None, "evaluate": "test"}
    # The plan's run, though this folder's name ("finetune") is no run name: nothing is read back from names.
    assert finetune_runs([finetune, pretrain]) == {finetune.config.out: finetune.run}
    assert (finetune.run.encoder_mode, finetune.run.algorithm) == (finetune.config.mode_name, finetune.config.algorithm)


def test_the_plan_says_which_stages_want_a_gpu_it_does_not_model():
    cfg = build(ReproduceConfig, "smoke", out="/tmp/unused-study", baselines=[], encoder_mode="frozen")
    frozen = plan(cfg)
    first = next(i for i, s in enumerate(frozen) if s.protocol.name == "finetune")
    on_images = [dataclasses.replace(s, config=dataclasses.replace(s.config, encoder_mode="scratch", encoder=None))
                 if i == first else s for i, s in enumerate(frozen)]
    assert [i for i, s in enumerate(on_images) if s.protocol.unmodelled_gpu_work(s.config)] == [first]
    line = "(SAC on images, the online-crl and scratch stages, is modelled at CPU speed"
    assert line not in format_plan(cfg, frozen, set())
    assert line in format_plan(cfg, on_images, set())
    assert line not in format_plan(cfg, on_images, {on_images[first].id})  # finished: nothing of it is estimated


def test_a_new_kind_is_one_registered_subclass(tmp_path):
    """Running, verifying and requesting resources go through the protocol alone: a kind unknown to running.py works."""

    @kinds.register_kind
    class TouchStage(StageKind):
        name = "touch"

        def call(self, config, show_progress):
            (Path(config.out) / "touched").write_text("yes")
            return SimpleNamespace(summary=lambda: f"touched {config.out}")

        def check_outputs(self, out):
            return None if (out / "touched").is_file() else f"{out / 'touched'} is missing"

    try:
        stage = Stage("touch", "touch", SimpleNamespace(out=str(tmp_path)), "touch a file", 0.0, "crl touch")
        assert outputs_problem(stage) == f"{tmp_path / 'touched'} is missing"
        assert run_stage(stage, show_progress=False) == (f"touched {tmp_path}", None)
        assert outputs_problem(stage) is None
        assert stage.protocol.resources(stage.cores, "cuda", 4) == {"num_cpus": 1}  # trains nothing: no GPU share
        assert study_stages([stage]) == [] and finetune_runs([stage]) == {}  # it gives the report nothing to read
    finally:
        STAGE_KINDS.unregister("touch")
