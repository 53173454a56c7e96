"""Markers and temp names decide what crl deletes: a marker listing a name outside its folder is damage (refused,
nothing deleted), and a user's file that merely looks like one of crl's temp files is never one."""

from __future__ import annotations

import json

import pytest

from crl.config import EvaluateConfig, build
from crl.errors import UserError
from crl.evaluate import evaluate
from crl.files import OUTPUTS_MARKER, OutputFolder, is_temporary, is_temporary_of, temporary_path

from .faults_helpers import one_error_line, run_crl


def smoke_evaluation(out) -> EvaluateConfig:
    return build(EvaluateConfig, "smoke", policies=["scripted"], out=str(out), episodes=1, seeds=1, plots=False)


@pytest.mark.parametrize("listed", ["../victim.txt", "up/victim.txt"])
def test_a_marker_listing_a_name_outside_its_folder_deletes_nothing(tmp_path, listed):
    """The probe's cases: a rerun deleted ../victim.txt (and an absolute path), then ended in a traceback; and
    (issue 35, 1b) up/victim.txt, where up is a link in the folder to the folder above."""
    victim = tmp_path / "victim.txt"
    victim.write_text("mine")
    out = tmp_path / "eval"
    evaluate(smoke_evaluation(out), show_progress=False)
    (out / "up").symlink_to(tmp_path)
    marker = json.loads((out / OUTPUTS_MARKER).read_text())
    (out / OUTPUTS_MARKER).write_text(json.dumps({**marker, "files": [*marker["files"], listed]}))
    result = run_crl("evaluate", "--policy", "scripted", "--episodes", "1", "--seeds", "1", "--out", out)
    one_error_line(result, "is not a file inside", "nothing was deleted")
    assert victim.read_text() == "mine" and (out / "trials.csv").exists()


def test_a_users_look_alike_temp_files_survive_a_rerun(tmp_path):
    out = tmp_path / "eval"
    evaluate(smoke_evaluation(out), show_progress=False)
    mine = [out / "trials.csv.tmp-annotated", out / "table.md.tmp-draft", out / "metrics.json.tmp-2024backup"]
    for path in mine:
        path.write_text("mine")
    killed = temporary_path(out / "trials.csv")  # what a killed write of crl's own left
    killed.write_text("half")
    evaluate(smoke_evaluation(out), show_progress=False)
    assert all(path.read_text() == "mine" for path in mine) and not killed.exists()


def test_temp_names_are_crls_own_only():
    assert is_temporary_of("trials.csv.tmp-123", "trials.csv") and is_temporary_of("a.npz.tmp-9.npz", "a.npz")
    assert is_temporary("shard-00001.h5.tmp-0123456789ab")
    assert not is_temporary_of("trials.csv.tmp-annotated", "trials.csv") and not is_temporary("packed.h5.tmp-mine")


@pytest.mark.parametrize("escaping", ["/etc/passwd", "sub/../../victim.txt", "..", "", 3])
def test_the_marker_check_is_where_every_output_folder_reads_it(tmp_path, escaping):
    (tmp_path / OUTPUTS_MARKER).write_text(json.dumps({"kind": "probe", "files": ["probe.json", escaping]}))
    with pytest.raises(UserError, match="is not a file inside"):
        OutputFolder.read(tmp_path, "probe")


def test_a_resumed_finetune_removes_what_a_killed_checkpoint_write_left_and_nothing_else(smoke_encoder, tmp_path):
    """The probe's case: SIGTERM of finetune left checkpoints/last.pt.tmp-PID, which resume never removed."""
    from crl.config import FinetuneConfig
    from crl.finetune import finetune

    def run(episodes, resume):
        return finetune(build(FinetuneConfig, "smoke", out=str(tmp_path / "run"), episodes=episodes, resume=resume,
                              encoder_mode="frozen", encoder=str(smoke_encoder), torch_threads=1), show_progress=False)

    run(2, False)
    checkpoints = tmp_path / "run" / "checkpoints"
    killed, sidecar_left, mine = (checkpoints / "last.pt.tmp-4242", checkpoints / "last.pt.sha256.tmp-4242",
                                  checkpoints / "last.pt.tmp-mine")
    for path in (killed, sidecar_left, mine):
        path.write_bytes(b"partial")
    run(3, True)
    assert not killed.exists() and not sidecar_left.exists() and mine.read_bytes() == b"partial"


HOLD_A_STUDY = """
import sys, time
from crl.locks import folder_lock
with folder_lock(sys.argv[1], "study"):
    print("held", flush=True)
    time.sleep(120)
"""


def test_a_running_study_holds_its_folder_against_other_commands_but_not_its_stages(tmp_path):
    """The probe's case: while crl reproduce ran, another command could write (and --overwrite) inside its folder."""
    import subprocess
    import sys

    from crl.locks import writing_for

    study = tmp_path / "study"
    holder = subprocess.Popen([sys.executable, "-c", HOLD_A_STUDY, str(study)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        result = run_crl("evaluate", "--policy", "scripted", "--episodes", "1", "--seeds", "1", "--set", "plots=false",
                         "--out", study / "eval" / "mine")
        one_error_line(result, "is inside", str(study), "another crl process is writing")
        assert not (study / "eval").exists()  # refused before it made anything
        with writing_for(study):  # one of the study's own stages (crl.reproduce.running.run_stage)
            evaluate(smoke_evaluation(study / "eval" / "stage"), show_progress=False)
        assert (study / "eval" / "stage" / "trials.csv").is_file()
    finally:
        holder.kill()
        holder.wait()
    evaluate(smoke_evaluation(study / "eval" / "mine"), show_progress=False)  # the study ended: free again


@pytest.mark.parametrize("where", ["inside", "around"])
def test_a_run_folder_inside_its_dataset_or_holding_it_is_refused_before_anything_is_written(smoke_dataset, tmp_path,
                                                                                              where):
    """Issue 35: `pretrain D --out D/shards/run` was accepted, and `collect --out D --overwrite` took the run."""
    import shutil

    data = tmp_path / "paired"
    shutil.copytree(smoke_dataset, data)
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    out = data / "shards" / "run" if where == "inside" else tmp_path
    for command in (["pretrain", data, "--preset", "smoke", "--out", out],
                    ["probe", smoke_dataset.parent / "no-such-encoder.pt", data, "--out", out]):
        one_error_line(run_crl(*command), "is inside the dataset" if where == "inside" else "holds the dataset")
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before
