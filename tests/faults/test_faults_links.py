"""crl follows no link it did not make: a symlinked lock or log file is refused or replaced, never written through;
a Minari id is checked before anything is created; preview files follow the output-file rule; a bad
CRL_PROGRESS_INTERVAL is one line."""

from __future__ import annotations

import os
import re

import pytest

from crl.errors import UserError
from crl.finetune.run_log import RunLog
from crl.integrations.minari import check_dataset_id
from crl.locks import LOCK_NAME, folder_lock, lock_holder
from crl.progress import plain_interval_s
from crl.run_files import METRICS_CSV

from .faults_helpers import one_error_line, run_crl


@pytest.mark.parametrize("link, kind", [("symlink_to", "is a symbolic link"),
                                        ("hardlink_to", "is a hard link (2 names for one file)")])
def test_a_linked_lock_is_refused_and_its_target_left_as_it_was(tmp_path, crl_in_process, link, kind):
    """The probe's cases: collect, data card and an evaluate rerun truncated a symlinked lock's target and wrote
    'pid N' in it; a hard-linked one (issue 35, 2b) had `pid N: crl collect` written into the user's file."""
    victim = tmp_path / "notes.txt"
    victim.write_text("my notes")
    folder = tmp_path / "out"
    folder.mkdir()
    getattr(folder / LOCK_NAME, link)(victim)
    for call in (lambda: folder_lock(folder, "output folder").__enter__(), lambda: lock_holder(folder)):
        with pytest.raises(UserError, match=re.escape(kind)):
            call()
    assert victim.read_text() == "my notes"
    one_error_line(crl_in_process("evaluate", "--policy", "scripted", "--preset", "smoke", "--episodes", "1",
                                  "--seeds", "1", "--out", folder), kind, "remove it")
    assert victim.read_text() == "my notes"


def test_a_fifo_lock_is_refused_at_once_not_waited_on(tmp_path):
    """The probe's case: a .crl-lock FIFO made data check hang."""
    os.mkfifo(tmp_path / LOCK_NAME)
    with pytest.raises(UserError, match="not a regular file"):
        lock_holder(tmp_path)


def test_a_resumed_runs_symlinked_log_is_replaced_not_written_through(tmp_path):
    """The probe's case: finetune --resume rewrote a symlinked metrics.csv's target with open('w')."""
    victim = tmp_path / "victim.csv"
    victim.write_text("episode,mine\n1,kept\n")
    out = tmp_path / "run"
    out.mkdir()
    (out / METRICS_CSV).symlink_to(victim)
    RunLog(out, resume_episode=0).tensorboard.close()
    assert victim.read_text() == "episode,mine\n1,kept\n"
    assert not (out / METRICS_CSV).is_symlink() \
        and "episode" in (out / METRICS_CSV).read_text().splitlines()[0].split(",")


@pytest.mark.parametrize("dataset_id", ["crl/../../escape-v0", "/tmp/escape-v0", "crl/..-v0", "crl/paired",
                                        "crl//paired-v0", ""])
def test_a_minari_id_that_could_leave_minaris_folder_is_refused(dataset_id):
    with pytest.raises(UserError, match="is not a Minari id"):
        check_dataset_id(dataset_id)


def test_minari_ids_of_every_nesting_are_accepted():
    for dataset_id in ("crl/paired-cube-v0", "D4RL/door/human-v2", "paired.cube_1-v10"):
        assert check_dataset_id(dataset_id) == dataset_id


def test_an_escaping_minari_id_creates_nothing(smoke_dataset, tmp_path, monkeypatch, crl_in_process):
    minari_root = tmp_path / "minari" / "datasets"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(minari_root))
    result = crl_in_process("data", "export", smoke_dataset, "--dataset-id", "crl/../../escape-v0")
    one_error_line(result, "is not a Minari id")
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # neither Minari's folder nor the escape


def test_preview_refuses_existing_files_unless_told_to_overwrite(tmp_path, crl_in_process):
    picture, video = tmp_path / "mine.png", tmp_path / "vid.mp4"
    picture.write_bytes(b"my picture")
    video.write_bytes(b"my video")
    one_error_line(crl_in_process("sim", "preview", "--preset", "smoke", "--out", picture),
                   "already exists", "--overwrite")
    one_error_line(crl_in_process("sim", "preview", "--preset", "smoke", "--out", tmp_path / "new.png",
                                  "--video", video),
                   "already exists")
    assert picture.read_bytes() == b"my picture" and video.read_bytes() == b"my video"
    assert not (tmp_path / "new.png").exists()  # refused before anything was written
    assert crl_in_process("sim", "preview", "--preset", "smoke", "--out", picture, "--overwrite").returncode == 0
    assert picture.read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize("value", ["abc", "", "-1", "nan", "inf"])
def test_a_bad_progress_interval_is_one_line(value, monkeypatch):
    monkeypatch.setenv("CRL_PROGRESS_INTERVAL", value)
    with pytest.raises(UserError, match="CRL_PROGRESS_INTERVAL"):
        plain_interval_s()


def test_a_bad_progress_interval_on_a_command_is_one_line_and_exit_2(tmp_path, monkeypatch):
    monkeypatch.setenv("CRL_PROGRESS_INTERVAL", "abc")  # the subprocess inherits it
    result = run_crl("collect", "--preset", "smoke", "--out", tmp_path / "data")
    one_error_line(result, "CRL_PROGRESS_INTERVAL='abc' is not a number of seconds")
