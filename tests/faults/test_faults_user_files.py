"""crl never touches what it did not write: an --out seeded with a user's files and foreign JSON
keeps every byte of them, whatever the command makes of the folder."""

from __future__ import annotations

import hashlib
import json

import pytest

from crl.config import EvaluateConfig, build
from crl.errors import UserError
from crl.evaluate import evaluate
from crl.files import OUTPUTS_MARKER

from .faults_helpers import one_error_line, run_crl

USER_FILES = {
    "notes.txt": "mine",
    "metrics.json": json.dumps({"figures": ["notes.txt", "table.md"], "by": "another tool"}),
    "table.md": "| my | table |",
    "trials.csv": "a,b\n1,2\n",
    "trajectories.png": "not crl's figure",
}


def digests(folder) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.iterdir() if p.is_file()}


@pytest.fixture
def user_folder(tmp_path):
    """A folder of someone else's files, crl's output names among them; the test checks every one after."""
    folder = tmp_path / "mine"
    folder.mkdir()
    for name, text in USER_FILES.items():
        (folder / name).write_text(text)
    before = digests(folder)
    yield folder
    after = digests(folder)
    assert {name: after.get(name) for name in before} == before, "a user's file was changed or deleted"


def smoke_evaluation(out, **settings) -> EvaluateConfig:
    return build(EvaluateConfig, "smoke", policies=["scripted"], out=str(out), episodes=1, seeds=1, **settings)


def test_evaluate_refuses_a_folder_crl_did_not_write_in_one_line(user_folder):
    """Cases 1 and 2: it deleted notes.txt (named in a foreign metrics.json) and replaced table.md."""
    result = run_crl("evaluate", "--policy", "scripted", "--episodes", "1", "--seeds", "1", "--out", user_folder)
    one_error_line(result, "holds files crl did not write", "--overwrite")


def test_overwrite_never_replaces_a_users_file(user_folder):
    with pytest.raises(UserError, match="holds metrics.json, table.md, trajectories.png, trials.csv, which crl did not"):
        evaluate(smoke_evaluation(user_folder, plots=False), show_progress=False, overwrite=True)
    assert not (user_folder / OUTPUTS_MARKER).exists()


def test_overwrite_writes_beside_files_of_other_names(tmp_path):
    home = tmp_path / "home"
    home.mkdir()
    (home / "notes.txt").write_text("mine")
    with pytest.raises(UserError, match="holds files crl did not write"):
        evaluate(smoke_evaluation(home, plots=False), show_progress=False)
    result = evaluate(smoke_evaluation(home, plots=False), show_progress=False, overwrite=True)
    assert (result.out / "table.md").is_file() and (home / "notes.txt").read_text() == "mine"


def test_a_rerun_replaces_only_what_its_marker_lists(tmp_path):
    out = tmp_path / "eval"
    first = evaluate(smoke_evaluation(out), show_progress=False)
    figures = {p.name for p in first.files if p.suffix == ".png"}
    assert figures and set(json.loads((out / OUTPUTS_MARKER).read_text())["files"]) >= figures
    (out / "notes.txt").write_text("added after the run")
    evaluate(smoke_evaluation(out, plots=False), show_progress=False)
    assert not any((out / name).exists() for name in figures), "no figure of the earlier run survives"
    assert (out / "notes.txt").read_text() == "added after the run"


def test_an_evaluation_written_before_markers_is_still_crls(tmp_path):
    out = tmp_path / "eval"
    evaluate(smoke_evaluation(out, plots=False), show_progress=False)
    (out / OUTPUTS_MARKER).unlink()  # as an older crl left it: its metrics.json holds the seed rule and versions
    evaluate(smoke_evaluation(out, plots=False), show_progress=False)
    assert (out / OUTPUTS_MARKER).is_file()


def test_a_folder_of_another_kind_of_crl_output_is_refused(tmp_path):
    out = tmp_path / "other"
    out.mkdir()
    (out / OUTPUTS_MARKER).write_text(json.dumps({"kind": "probe", "files": ["table.md"]}))
    with pytest.raises(UserError, match="holds crl probe output, not evaluation output"):
        evaluate(smoke_evaluation(out), show_progress=False, overwrite=True)
