"""crl never touches what it did not write: an --out seeded with a user's files and foreign JSON
keeps every byte of them, whatever the command makes of the folder."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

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
    with pytest.raises(UserError,
                       match="holds metrics.json, table.md, trajectories.png, trials.csv, which crl did not"):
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


def smoke_probe(encoder, dataset, out, overwrite=False):
    from crl.pretrain import probe

    return probe(encoder, dataset, out, split="all", max_samples=16, overwrite=overwrite)


def test_probe_refuses_a_folder_crl_did_not_write_and_overwrite_writes_beside_it(user_folder, smoke_encoder,
                                                                                smoke_dataset):
    with pytest.raises(UserError, match="holds files crl did not write"):
        smoke_probe(smoke_encoder, smoke_dataset, user_folder)
    result = smoke_probe(smoke_encoder, smoke_dataset, user_folder, overwrite=True)
    assert {Path(f).name for f in result.files} <= set(json.loads((user_folder / OUTPUTS_MARKER).read_text())["files"])


def test_probe_never_replaces_a_users_probe_json_and_a_rerun_replaces_its_own(tmp_path, smoke_encoder, smoke_dataset):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "probe.json").write_text("{}")
    with pytest.raises(UserError, match="holds probe.json, which crl did not write"):
        smoke_probe(smoke_encoder, smoke_dataset, mine, overwrite=True)
    assert (mine / "probe.json").read_text() == "{}"
    out = tmp_path / "probe"
    first = json.loads(Path(smoke_probe(smoke_encoder, smoke_dataset, out).files[-1]).read_text())
    (out / "probe_reconstruction.png").write_text("an earlier probe's picture")  # listed by the marker: crl's
    (out / "notes.txt").write_text("mine")
    smoke_probe(smoke_encoder, smoke_dataset, out)
    assert json.loads((out / "probe.json").read_text())["invariance_ratio"] == first["invariance_ratio"]
    assert (out / "probe_reconstruction.png").read_bytes() != b"an earlier probe's picture"
    assert (out / "notes.txt").read_text() == "mine"


def test_probe_cli_refuses_a_users_folder_in_one_line(user_folder, smoke_encoder, smoke_dataset):
    result = run_crl("probe", smoke_encoder, smoke_dataset, "--out", user_folder, "--split", "all",
                     "--max-samples", 16)
    one_error_line(result, "holds files crl did not write", "--overwrite")


@pytest.fixture
def minari_export(smoke_dataset, tmp_path, monkeypatch):
    """``export(overwrite)`` exports the smoke dataset as crl/smoke-cube-v0; returns it and the dataset's folder."""
    pytest.importorskip("minari")
    from crl.integrations.minari import export_minari

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    folder = tmp_path / "minari" / "crl" / "smoke-cube-v0"

    def export(overwrite=False):
        return export_minari(smoke_dataset, dataset_id="crl/smoke-cube-v0", overwrite=overwrite)

    return export, folder


def test_export_overwrite_never_deletes_a_file_beside_crls_export(minari_export):
    export, folder = minari_export
    export()
    (folder / "notes.txt").write_text("mine")
    with pytest.raises(UserError, match="holds notes.txt, which crl did not write and will not delete"):
        export(overwrite=True)  # minari.delete_dataset removed the whole folder, notes.txt with it
    assert (folder / "notes.txt").read_text() == "mine" and (folder / "data" / "main_data.hdf5").is_file()
    (folder / "notes.txt").unlink()
    assert export(overwrite=True).total_episodes > 0 and (folder / OUTPUTS_MARKER).is_file()


def test_export_overwrite_never_deletes_a_minari_dataset_crl_did_not_make(minari_export):
    export, folder = minari_export
    export()
    (folder / OUTPUTS_MARKER).unlink()
    metadata = json.loads((folder / "data" / "metadata.json").read_text())
    (folder / "data" / "metadata.json").write_text(json.dumps({**metadata, "requirements": ["d4rl"],
                                                                "algorithm_name": "another tool"}))
    before = digests(folder / "data")
    with pytest.raises(UserError, match="was not exported by crl, which will not delete it"):
        export(overwrite=True)
    assert digests(folder / "data") == before


def test_an_export_made_before_markers_is_still_crls(minari_export):
    export, folder = minari_export
    export()
    (folder / OUTPUTS_MARKER).unlink()  # as an older crl left it: Minari's metadata names crl
    export(overwrite=True)
    assert json.loads((folder / OUTPUTS_MARKER).read_text()) == {"kind": "minari export",
                                                                "files": ["data/main_data.hdf5", "data/metadata.json"]}


RUN_COMMANDS = {
    "pretrain": lambda folder, data: ("pretrain", data, "--preset", "smoke", "--max-steps", 2, "--out", folder),
    "finetune": lambda folder, data: ("finetune", "--preset", "smoke", "--episodes", 1, "--encoder-mode", "scratch",
                                      "--no-progress", "--out", folder),
    "reproduce": lambda folder, data: ("reproduce", "--preset", "smoke", "--out", folder),
}


@pytest.mark.parametrize("overwrite", [False, True], ids=["plain", "--overwrite"])
@pytest.mark.parametrize("command", [pytest.param("pretrain"), pytest.param("finetune"),
                                     pytest.param("reproduce", marks=pytest.mark.slow)])
def test_run_commands_keep_every_byte_of_a_users_out_folder(user_folder, smoke_dataset, command, overwrite):
    """pretrain, finetune and reproduce --out: the fixture checks every file's hash after the command. A folder of a
    user's files is refused in one line before anything is written (``crl.run_files.claim_run_folder``); they have
    no --overwrite (usage error, one line): a run is written into a new folder, never beside other files."""
    from .faults_helpers import invoke

    result = invoke(*RUN_COMMANDS[command](user_folder, smoke_dataset), "--quiet", *(["--overwrite"] * overwrite))
    if overwrite:
        one_error_line(result, "No such option: --overwrite")
        return
    one_error_line(result, "holds files crl did not write")


def test_a_run_folder_an_older_crl_made_is_still_crls(tmp_path):
    """Before markers, a run folder is recognised by its signature files; a user's folder with one of them is not."""
    from crl.files import read_outputs_marker
    from crl.run_files import claim_run_folder

    old = tmp_path / "old"
    (old / "checkpoints").mkdir(parents=True)
    (old / "config.yaml").write_text("seed: 0\n")
    (old / "metrics.csv").write_text("episode\n")
    claim_run_folder(old, "finetune run")
    assert {"config.yaml", "checkpoints", "metrics.csv"} <= set(read_outputs_marker(old)["files"])
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "config.yaml").write_text("mine: 1\n")
    with pytest.raises(UserError, match="holds files crl did not write") as refused:
        claim_run_folder(mine, "pretrain run")
    assert "--overwrite" not in str(refused.value)  # run commands have none
    with pytest.raises(UserError, match="holds crl finetune run output, not study output"):
        claim_run_folder(old, "study")


def test_collect_overwrite_deletes_only_what_crl_recorded(smoke_dataset, tmp_path):
    """Case: `collect --overwrite` deleted a manifest.json and shards/part1.bin of a folder crl never wrote, and a
    user's shards/NOTES.txt beside crl's shards."""
    import shutil

    from crl.collect import collect
    from crl.config import CollectConfig

    foreign = tmp_path / "foreign"
    (foreign / "shards").mkdir(parents=True)
    (foreign / "manifest.json").write_text('{"mine": 1}')
    (foreign / "shards" / "part1.bin").write_text("data")
    with pytest.raises(UserError, match="holds a manifest.json that crl did not write"):
        collect(build(CollectConfig, "smoke", out=str(foreign), overwrite=True), show_progress=False)
    assert (foreign / "manifest.json").read_text() == '{"mine": 1}' and (foreign / "shards" / "part1.bin").is_file()

    ours = tmp_path / "ours"
    shutil.copytree(smoke_dataset, ours)
    (ours / "shards" / "NOTES.txt").write_text("mine")
    (ours / "shards" / "shard-00000.h5.tmp-draft").write_text("mine too")  # not a name crl writes
    from crl.data.reader import read_index

    read_index(ours)  # writes the row index, which the new data would only make stale
    assert (ours / "index.npz").is_file()
    collect(build(CollectConfig, "smoke", out=str(ours), seed=3, overwrite=True), show_progress=False)
    assert not (ours / "index.npz").exists()
    assert (ours / "shards" / "NOTES.txt").read_text() == "mine"
    assert (ours / "shards" / "shard-00000.h5.tmp-draft").read_text() == "mine too"
    assert json.loads((ours / "manifest.json").read_text())["config"]["seed"] == 3
