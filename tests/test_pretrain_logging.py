"""What pretraining leaves for experiment trackers, and pretraining on 2 processes (DDP over gloo)."""

import subprocess
import sys
import types

import pytest

from crl.nets import load_encoder, read_encoder_file


def tensorboard_run(run_folder):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    (version,) = {events.parent for events in (run_folder / "tensorboard").rglob("events.out.tfevents.*")}
    accumulator = EventAccumulator(str(version))  # every events file of the launch (training, then the summary)
    accumulator.Reload()
    return accumulator


def test_hparams_tab_gets_the_settings_and_the_final_probes(smoke_encoder):
    from tensorboard.plugins.hparams import plugin_data_pb2

    run = tensorboard_run(smoke_encoder.parent)
    scalars = run.Tags()["scalars"]
    for name in ("probe/invariance_ratio", "probe/shape_probe_accuracy", "probe/d_min_r2",
                 "probe/mean_abs_correlation"):
        assert name in scalars
    assert "hp_metric" not in scalars  # Lightning's -1 placeholder is gone
    plugin = run.PluginTagToContent("hparams")
    session = [plugin_data_pb2.HParamsPluginData.FromString(c) for c in plugin.values()]
    starts = [s.session_start_info for s in session if s.HasField("session_start_info")]
    assert starts and {"objective", "lr", "batch_size", "seed"} <= set(starts[-1].hparams)
    assert starts[-1].hparams["objective"].string_value == "crl"
    experiment = [s.experiment for s in session if s.HasField("experiment")][-1]
    assert {"train/loss", "probe/d_min_r2"} <= {m.name.tag for m in experiment.metric_infos}


def test_a_run_writes_one_event_file_with_each_point_once(smoke_encoder):
    events = list((smoke_encoder.parent / "tensorboard").rglob("events.out.tfevents.*"))
    assert len(events) == 1, events
    run = tensorboard_run(smoke_encoder.parent)
    for name in run.Tags()["scalars"]:
        steps = [event.step for event in run.Scalars(name)]
        assert len(set(steps)) == len(steps), (name, steps)


@pytest.mark.slow
def test_pretrain_on_two_cpu_processes_with_ddp(smoke_dataset, smoke_encoder, tmp_path):
    """Lightning's DDP over gloo: as many optimizer steps as one process (max_steps), one encoder.pt."""
    single = read_encoder_file(smoke_encoder).metadata  # the session's 1-process run: smoke preset, max_steps 2
    out = tmp_path / "ddp"
    result = subprocess.run(
        [sys.executable, "-m", "crl", "pretrain", str(smoke_dataset), "--preset", "smoke", "--out", str(out),
         "--set", "accelerator=cpu", "--set", "devices=2", "--set", "strategy=ddp", "--max-steps", "2",
         "--max-epochs", "5"],
        capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "GLOBAL_RANK: 1" in result.stderr and "distributed_backend=gloo" in result.stderr
    assert result.stdout.count("wrote ") == 1  # only rank 0 writes and reports
    ddp = read_encoder_file(out / "encoder.pt").metadata
    assert ddp.global_step == single.global_step == 2
    assert ddp.config["devices"] == "2" and ddp.config["strategy"] == "ddp"
    load_encoder(out / "encoder.pt")


def test_wandb_is_off_by_default_and_a_missing_install_is_one_line(smoke_dataset, tmp_path, monkeypatch):
    from crl.config import PretrainConfig, build
    from crl.errors import UserError
    from crl.pretrain import pretrain

    assert PretrainConfig().wandb_project is None
    monkeypatch.setitem(sys.modules, "wandb", None)  # as if not installed: importing it raises ImportError
    with pytest.raises(UserError, match=r"pip install 'crl\[wandb\]'"):
        pretrain(build(PretrainConfig, "smoke", data=str(smoke_dataset), out=str(tmp_path / "run"), max_steps=1,
                       wandb_project="crl-test"))


def test_a_pretrain_run_goes_into_its_wandb_group(smoke_dataset, tmp_path, monkeypatch):
    """Issue 33: W&B runs had no group. wandb is an optional extra, so the module and Lightning's WandbLogger are
    stand-ins here: a CSV logger that records what WandbLogger was given."""
    import lightning.pytorch.loggers
    from lightning.pytorch.loggers import CSVLogger

    from crl.config import PretrainConfig, build
    from crl.pretrain import pretrain

    made, finished = [], []

    class RecordingLogger(CSVLogger):
        def __init__(self, **kwargs):
            made.append(kwargs)
            super().__init__(kwargs["save_dir"], name="wandb-stand-in")

        @property
        def experiment(self):
            writer = super().experiment
            writer.finish = lambda: finished.append(True)
            return writer

    assert PretrainConfig().wandb_group is None
    monkeypatch.setitem(sys.modules, "wandb", types.ModuleType("wandb"))
    monkeypatch.setattr(lightning.pytorch.loggers, "WandbLogger", RecordingLogger)
    out = tmp_path / "crl-p0"
    pretrain(build(PretrainConfig, "smoke", data=str(smoke_dataset), out=str(out), max_steps=1,
                   wandb_project="crl-test", wandb_group="crl"))
    (kwargs,) = made
    assert (kwargs["project"], kwargs["group"], kwargs["name"]) == ("crl-test", "crl", out.name)
    assert finished  # the run is closed at the end, as a real W&B run is


@pytest.mark.slow
def test_wandb_offline_run_gets_the_curves_and_the_probes(smoke_dataset, tmp_path):
    pytest.importorskip("wandb")
    import os

    out = tmp_path / "run"
    # A process of its own: wandb's service finishes writing the run log when the process exits.
    result = subprocess.run(
        [sys.executable, "-m", "crl", "pretrain", str(smoke_dataset), "--preset", "smoke", "--out", str(out),
         "--max-steps", "2", "--set", "wandb_project=crl-test"],
        capture_output=True, text=True, timeout=300,
        env={**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true"})
    assert result.returncode == 0, result.stderr[-3000:]
    (log,) = (out / "wandb").glob("offline-run-*/run-*.wandb")
    recorded = log.read_bytes()  # wandb's protobuf log keeps metric names as plain UTF-8
    for name in (b"train/loss", b"probe/d_min_r2", b"probe/invariance_ratio", b"inv_weight"):
        assert name in recorded, name
