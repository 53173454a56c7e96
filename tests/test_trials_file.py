"""trials.csv keeps a sha256 sidecar that every read verifies; one from before the sidecar still reads."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from crl.checksums import listed_digests, sha256_of, sidecar
from crl.errors import UserError
from crl.evaluate.trials_file import read_trials, write_trials
from crl.files import OUTPUTS_MARKER
from crl.run_identity import RUN_COLUMNS, Run

pytestmark = pytest.mark.xdist_group("test_trials_file")  # its module fixtures are built once, on one worker

PILOT_TRIALS = Path(__file__).parents[1] / "docs" / "cpu_study_sac" / "pilot" / "eval" / "generalisation" / "trials.csv"


def rows(count: int = 3) -> list[dict]:
    return [{"suite": "shapes", "scenario": "cube", "seen": True, "policy": "scripted", "checkpoint": "scripted",
             "checkpoint_index": 0, "eval_seed": 0, "episode": 0, "reset_seed": 1234567 + agent, "agent": agent,
             "outcome": "arrived", "success": True, "crashed": False, "path_length": 8.25, "flight_time": 5.0,
             "start_goal_distance": 8.0, "num_uavs": count, "num_obstacles": 2, "shape": "cube", "weather": "clear",
             "world": "study", "world_id": "9e7797846c04", "transfer": False} for agent in range(count)]


def test_a_written_trials_file_has_a_sidecar_and_reads_back(tmp_path):
    path = write_trials(rows(), tmp_path / "trials.csv")
    assert listed_digests(path) == [sha256_of(path)] and not list(tmp_path.glob("*.tmp-*"))
    assert [t["reset_seed"] for t in read_trials(path)] == [1234567, 1234568, 1234569]


@pytest.mark.parametrize("old, new", [("1234568", "1234578"), (",weather,", ",weathes,"), ("\r\n", "\n")],
                         ids=["a digit", "a header letter", "a line break"])
def test_a_change_that_keeps_the_csv_well_formed_is_refused_in_one_line(tmp_path, old, new):
    """Each of these reads as other trials (another seed, a missing column, the same rows) without the sidecar."""
    path = write_trials(rows(), tmp_path / "trials.csv")
    text = path.read_bytes().decode()
    path.write_bytes(text.replace(old, new, 1).encode())
    with pytest.raises(UserError) as raised:
        read_trials(path)
    message = str(raised.value)
    assert "\n" not in message and str(path) in message and "trials.csv.sha256" in message


def test_a_trials_file_from_before_the_sidecar_still_reads():
    """The committed pilot study's trials.csv has no sidecar: ``crl reproduce`` still rewrites its report."""
    assert not sidecar(PILOT_TRIALS).exists()
    trials = read_trials(PILOT_TRIALS)
    with PILOT_TRIALS.open(newline="") as f:
        assert len(trials) == sum(1 for _ in csv.DictReader(f)) > 0
    assert all(isinstance(t["reset_seed"], int) for t in trials)

    # Its runs are derived once, here, from what it has: the run folders' names (the file predates the columns).
    runs = {(t["policy"], Run.of(t)) for t in trials}
    assert ("crl-frozen", Run("crl-frozen", 1, 1)) in runs and ("random-frozen", Run("random-frozen", None, 0)) in runs
    assert {t["algorithm"] for t in trials if t["checkpoint"] not in ("seeker", "scripted")} == {"sac"}


def test_a_trial_carries_its_run_as_columns(tmp_path):
    run = Run("crl-frozen", 1, 2, "crl", "frozen", "dagger")
    path = write_trials([{**row, "policy": "crl-frozen", "checkpoint": "../../finetune/elsewhere/policy.pt",
                          **run.columns()} for row in rows()], tmp_path / "trials.csv")
    with path.open(newline="") as f:
        header = next(csv.reader(f))
    assert header[-len(RUN_COLUMNS):] == list(RUN_COLUMNS)
    (trial, *_) = read_trials(path)
    assert Run.of(trial) == run and (trial["objective"], trial["encoder_mode"], trial["algorithm"]) == (
        "crl", "frozen", "dagger")  # not "elsewhere": the columns say it, not the folder


KILLED_EVALUATION = """
import os, sys
from crl import checksums
from crl.config import EvaluateConfig, build
from crl.evaluate import evaluate

real, target, calls = os.replace, sys.argv[2], []

def dying(source, destination):  # kill -9 at the chosen rename of the trials file or its sidecar
    calls.append(os.path.basename(destination))
    if calls.count(target) == int(sys.argv[3]):
        os._exit(137)
    real(source, destination)

checksums.os.replace = dying
evaluate(build(EvaluateConfig, "smoke", policies=["scripted"], out=sys.argv[1], episodes=1, seeds=1, plots=False),
         show_progress=False)
"""


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory) -> bytes:
    from crl.config import EvaluateConfig, build
    from crl.evaluate import evaluate

    out = tmp_path_factory.mktemp("uninterrupted")
    evaluate(build(EvaluateConfig, "smoke", policies=["scripted"], out=str(out), episodes=1, seeds=1, plots=False),
             show_progress=False)
    return (out / "trials.csv").read_bytes()


@pytest.mark.slow
@pytest.mark.parametrize("target, call", [("trials.csv", 1), ("trials.csv.sha256", 2)],
                         ids=["before the rename", "after the rename, before the sidecar lists only it"])
def test_an_evaluation_killed_while_its_trials_are_written_reruns_to_identical_trials(uninterrupted, tmp_path,
                                                                                      target, call):
    from crl.config import EvaluateConfig, build
    from crl.evaluate import evaluate

    out = tmp_path / "eval"
    killed = subprocess.run([sys.executable, "-c", KILLED_EVALUATION, str(out), target, str(call)],
                            capture_output=True, text=True, timeout=300)
    assert killed.returncode == 137, killed.stderr[-2000:]
    assert "trials.csv.sha256" in json.loads((out / OUTPUTS_MARKER).read_text())["files"]
    if (out / "trials.csv").is_file():  # what the kill left is whole and verifies
        assert (out / "trials.csv").read_bytes() == uninterrupted and read_trials(out / "trials.csv")
    evaluate(build(EvaluateConfig, "smoke", policies=["scripted"], out=str(out), episodes=1, seeds=1, plots=False),
             show_progress=False)
    assert (out / "trials.csv").read_bytes() == uninterrupted
    assert listed_digests(out / "trials.csv") == [sha256_of(out / "trials.csv")]
    assert not list(out.glob("*.tmp-*"))
