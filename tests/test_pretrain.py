"""``crl pretrain`` end to end on the tiny real dataset: CLI runs, resume, export, probes, errors."""

import json
import shutil
import subprocess
import sys

import pytest
import torch
from typer.testing import CliRunner

from crl.cli import app
from crl.config import PRESETS, PretrainConfig, SimConfig, build, merge
from crl.data import PairedDepthDataset
from crl.errors import UserError
from crl.nets import EncoderSpec, load_encoder, read_encoder_file
from crl.pretrain.loss_forms import LOSS_FORMS
from crl.pretrain.train import loader_workers

SMOKE_SPEC = EncoderSpec.from_sim(merge(SimConfig(), PRESETS["smoke"]["sim"]))


def run_cli(*args, timeout=120):
    """``python -m crl ...`` in a subprocess: the real exit code and stderr."""
    return subprocess.run([sys.executable, "-m", "crl", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.slow
@pytest.mark.parametrize("objective, form", [
    ("crl", "normalised"), ("crl", "authors"), ("rae", "normalised"), ("rae-flown", "normalised"),
    ("inv", "normalised"), ("decor", "normalised"),
])
def test_smoke_run_per_objective_through_cli(objective, form, smoke_dataset, tmp_path):
    out = tmp_path / f"{objective}-{form}"
    result = CliRunner().invoke(app, [
        "pretrain", str(smoke_dataset), "--out", str(out), "--preset", "smoke", "--objective", objective,
        "--max-steps", "2", "--loss-form", form,
    ])
    assert result.exit_code == 0, result.output
    assert "probes: invariance ratio" in result.output
    encoder = load_encoder(out / "encoder.pt", expected_spec=SMOKE_SPEC)
    assert encoder(torch.rand(3, 4, 32, 32) * 20).shape == (3, 50)
    assert read_encoder_file(out / "encoder.pt").metadata.objective == objective
    assert (out / "checkpoints" / "last.ckpt").is_file()
    assert (out / "config.yaml").is_file()
    assert (out / "logs" / "version_0" / "metrics.csv").is_file()
    assert any((out / "tensorboard" / "version_0").glob("events.out.tfevents.*"))
    probe = json.loads((out / "probe.json").read_text())
    assert probe["objective"] == objective and probe["shape_chance"] == pytest.approx(1 / 3)
    assert probe["split"] == "val" and probe["probes_fit_on"] == "train split"
    assert 0.0 <= probe["invariance_ratio"] and 0.0 <= probe["shape_probe_accuracy"] <= 1.0
    assert (out / "probe_correlation.png").stat().st_size > 0
    assert (out / "probe_reconstruction.png").stat().st_size > 0
    assert {"d_min_obstacle_r2", "obstacle_row_share", "surface_distance_r2"} <= set(probe)
    # The weights the form gave are written into the artifacts, so later defaults can't change them.
    stored = read_encoder_file(out / "encoder.pt").metadata.loss
    assert stored["form"] == form and stored["beta"] == LOSS_FORMS.get(form).weights["beta"]
    assert stored["inv_weight"] == LOSS_FORMS.get(form).weights["inv_weight"]


@pytest.mark.slow
def test_resume_continues_from_checkpoint(smoke_dataset, tmp_path):
    from crl.pretrain import pretrain

    out = tmp_path / "run"
    settings = dict(data=str(smoke_dataset), out=str(out), max_epochs=3)
    first = pretrain(build(PretrainConfig, "smoke", max_steps=2, **settings))
    assert first.global_step == 2
    with pytest.raises(UserError, match="already holds a pretrain run"):
        pretrain(build(PretrainConfig, "smoke", max_steps=4, **settings))
    second = pretrain(build(PretrainConfig, "smoke", max_steps=4, resume="last", **settings))
    assert second.global_step == 4 and second.resumed_from.endswith("last.ckpt")
    resumed_steps = [int(line.split(",")[1]) for line in
                     (out / "logs" / "version_1" / "metrics.csv").read_text().splitlines()[1:]]
    assert min(resumed_steps) == 2  # picked up where the first run stopped, not from 0
    with pytest.raises(UserError, match="does not exist"):
        pretrain(build(PretrainConfig, "smoke", resume=str(tmp_path / "nope.ckpt"), **settings))


def test_exported_encoder_matches_checkpoint(smoke_encoder):
    from crl.pretrain.module import PretrainModule

    module = PretrainModule.load_from_checkpoint(smoke_encoder.parent / "checkpoints" / "last.ckpt",
                                                 map_location="cpu")
    contents = read_encoder_file(smoke_encoder)
    assert contents.spec == module.spec == SMOKE_SPEC
    depth = torch.rand(4, 4, 32, 32) * 20
    with torch.no_grad():
        assert torch.equal(contents.encoder(depth), module.encoder.eval()(depth))
        assert torch.equal(contents.decoder(contents.encoder(depth)), module.decoder(module.encoder(depth)))
    assert contents.metadata.config["objective"] == "crl"


@pytest.mark.slow
def test_probe_command_writes_json_and_pictures(smoke_encoder, smoke_dataset, tmp_path):
    result = CliRunner().invoke(app, ["probe", str(smoke_encoder), str(smoke_dataset),
                                      "--out", str(tmp_path), "--split", "all"])
    assert result.exit_code == 0, result.output
    probe = json.loads((tmp_path / "probe.json").read_text())
    assert probe["split"] == "all" and probe["variants"] == ["cube", "sphere", "none"]
    assert probe["probes_fit_on"] == "half of the all split"
    assert probe["samples"] == len(PairedDepthDataset(smoke_dataset, split="all"))
    assert (tmp_path / "probe_correlation.png").is_file() and (tmp_path / "probe_reconstruction.png").is_file()


def test_datamodule_batches_and_episode_split(smoke_dataset):
    from crl.pretrain.datamodule import PairedDataModule

    data = PairedDataModule(str(smoke_dataset), None, batch_size=4, num_workers=0)
    assert data.stack == 4  # taken from the dataset's sim config
    batch = next(iter(data.train_dataloader()))
    assert batch["depth"].shape == (4, 3, 4, 32, 32) and batch["depth"].dtype == torch.float32
    train_episodes = set(data.train_set.episodes.tolist())
    assert train_episodes and train_episodes.isdisjoint(data.val_set.episodes.tolist())
    with pytest.raises(UserError, match="batch size 1000 is larger"):
        PairedDataModule(str(smoke_dataset), None, batch_size=1000, num_workers=0)


def test_datamodule_reads_a_packed_file_like_the_folder(smoke_dataset, tmp_path):
    from crl.data import pack
    from crl.pretrain.datamodule import PairedDataModule

    packed = pack(smoke_dataset, tmp_path / "smoke.h5")
    from_folder = PairedDataModule(str(smoke_dataset), None, batch_size=4, num_workers=0)
    from_file = PairedDataModule(str(packed), None, batch_size=4, num_workers=0)
    assert len(from_file.train_set) == len(from_folder.train_set)
    assert torch.equal(from_file.val_set[3]["depth"], from_folder.val_set[3]["depth"])


def test_invariance_objective_needs_two_variants(smoke_dataset, tmp_path):
    from crl.pretrain import pretrain

    cfg = build(PretrainConfig, "smoke", data=str(smoke_dataset), out=str(tmp_path / "one"), variants="cube")
    with pytest.raises(UserError, match="needs two or more obstacle variants"):
        pretrain(cfg)


@pytest.mark.slow
def test_mismatched_spec_fails_with_both_specs(smoke_encoder, smoke_dataset, tmp_path):
    # The encoder is 32 x 32; a dataset rendered at 40 x 40 must be refused by name.
    from crl.collect import collect
    from crl.config import CollectConfig

    other = tmp_path / "forty"
    collect(build(CollectConfig, "smoke", out=str(other), episodes=1, **{"sim.image_size": 40}), show_progress=False)
    completed = run_cli("probe", smoke_encoder, other, "--out", tmp_path / "probe")
    assert completed.returncode == 2, completed.stderr
    message = completed.stderr.strip()
    assert message.count("\n") == 0 and "Traceback" not in message
    assert "32x32" in message and "40x40" in message and "image_size" in message


@pytest.mark.parametrize("damage", ["missing", "foreign"])
def test_missing_or_foreign_dataset_exits_2(damage, tmp_path, crl_in_process):
    data = tmp_path / "data"
    if damage == "foreign":
        data.mkdir()
        (data / "notes.txt").write_text("not a dataset")
    completed = crl_in_process("pretrain", data, "--out", tmp_path / "run", "--preset", "smoke")
    assert completed.returncode == 2, completed.stderr
    assert completed.stderr.startswith("error: ") and completed.stderr.count("\n") == 1
    assert str(data) in completed.stderr
    assert not (tmp_path / "run" / "checkpoints").exists()


@pytest.mark.slow
def test_foreign_encoder_file_exits_2(smoke_dataset, tmp_path, crl_in_process):
    fake = tmp_path / "encoder.pt"
    shutil.copy(smoke_dataset / "manifest.json", fake)
    completed = crl_in_process("probe", fake, smoke_dataset, "--out", tmp_path / "probe")
    assert completed.returncode == 2 and "is not a crl encoder file" in completed.stderr


def test_gpu_training_with_mixed_precision(require_gpu, smoke_dataset, tmp_path):
    from crl.pretrain import pretrain

    cfg = build(PretrainConfig, "smoke", data=str(smoke_dataset), out=str(tmp_path / "gpu"), max_steps=3,
                accelerator="gpu", devices="1", precision="16-mixed")
    result = pretrain(cfg)
    assert result.global_step == 3
    assert load_encoder(result.encoder_path, expected_spec=SMOKE_SPEC).fc.weight.dtype == torch.float32


def test_bad_trainer_settings_are_one_line_user_errors(smoke_dataset, tmp_path):
    from crl.pretrain import pretrain

    with pytest.raises(UserError, match="precision 'float7'") as error:  # refused by validate(), in build()
        pretrain(build(PretrainConfig, "smoke", data=str(smoke_dataset), out=str(tmp_path / "bad"), precision="float7"))
    assert "\n" not in str(error.value)
    cfg = build(PretrainConfig, "smoke", data=str(smoke_dataset), out=str(tmp_path / "bad"), strategy="no-such")
    with pytest.raises(UserError, match="Lightning refuses") as error:
        pretrain(cfg)
    assert "\n" not in str(error.value)
    assert not (tmp_path / "bad").exists()  # refused before anything was written


def test_loader_workers_auto_is_none_on_the_cpu_and_two_on_a_gpu():
    assert loader_workers(-1, gpu=False) == 0
    assert loader_workers(-1, gpu=True) == 2
    assert loader_workers(3, gpu=False) == 3
