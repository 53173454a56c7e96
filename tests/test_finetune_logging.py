"""Finetune's curves are indexed by environment steps (UAV transitions), as SB3's and CleanRL's are."""

import csv
import math
import sys
import types

import pytest

from crl.finetune.run_log import SB3_EPISODES, STEP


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
    assert [step for step, _ in logged["rollout/ep_rew_mean"]] == steps
    # SB3's meaning: the mean over the last 100 UAV episodes, here the last ceil(100 / num_uavs) world episodes
    returns, window = [float(r["return"]) for r in rows], math.ceil(SB3_EPISODES / 2)  # the smoke preset's 2 UAVs
    rolling = [sum(returns[max(0, i + 1 - window):i + 1]) / len(returns[max(0, i + 1 - window):i + 1])
               for i in range(len(returns))]
    assert [value for _, value in logged["rollout/ep_rew_mean"]] == pytest.approx(rolling)
    assert [value for _, value in logged["time/episode"]] == [float(r["episode"]) for r in rows]
    assert [step for step, _ in logged["train/critic_loss"]] == [int(r[STEP]) for r in rows if r["critic"]]
    with (run / "evaluations.csv").open() as handle:
        evaluations = list(csv.DictReader(handle))
    validations = sorted({int(r[STEP]) for r in evaluations})
    assert [step for step, _ in logged["eval/success_rate"]] == validations
    assert int(evaluations[-1][STEP]) == steps[-1]  # the last evaluation follows the last episode


def test_tags_follow_sb3_where_they_mean_the_same_and_the_run_has_an_hparams_tab(smoke_policy):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.plugins.hparams import plugin_data_pb2

    from crl.finetune.run_log import loss_columns, tag

    run = smoke_policy.parent
    logged = scalars(run)
    sb3 = {"rollout/ep_rew_mean", "rollout/success_rate", "train/actor_loss", "train/critic_loss", "train/ent_coef",
           "train/ent_coef_loss", "train/n_updates", "eval/mean_reward", "eval/success_rate"}
    assert sb3 <= set(logged)
    assert not any(name.startswith("loss/") for name in logged) and "train/return" not in logged
    tags = [tag(column) for column in ("episode", "return", "success_rate", "updates", *loss_columns())]
    assert len(set(tags)) == len(tags)  # no two columns share a tag
    for name, points in logged.items():  # each point once
        assert len({step for step, _ in points}) == len(points), name
    assert len(list((run / "tensorboard").rglob("events.out.tfevents.*"))) == 1
    accumulator = EventAccumulator(str(run / "tensorboard"))
    accumulator.Reload()
    plugin = accumulator.PluginTagToContent("hparams")
    session = [plugin_data_pb2.HParamsPluginData.FromString(c) for c in plugin.values()]
    (start,) = [s.session_start_info for s in session if s.HasField("session_start_info")]
    assert start.hparams["encoder_mode"].string_value == "frozen" and "sim/num_uavs" in start.hparams
    (experiment,) = [s.experiment for s in session if s.HasField("experiment")]
    assert {m.name.tag for m in experiment.metric_infos} == {"eval/success_rate", "eval/mean_reward",
                                                             "rollout/success_rate", "rollout/ep_rew_mean"}


def test_wandb_missing_is_one_line_for_finetune(tmp_path, monkeypatch):
    from crl.config import FinetuneConfig, build
    from crl.errors import UserError
    from crl.finetune import finetune

    assert FinetuneConfig().wandb_project is None
    monkeypatch.setitem(sys.modules, "wandb", None)
    with pytest.raises(UserError, match=r"pip install 'crl\[wandb\]'"):
        finetune(build(FinetuneConfig, "smoke", out=str(tmp_path / "run"), encoder_mode="scratch",
                       wandb_project="crl-test"), show_progress=False)


class FakeWandb(types.ModuleType):
    """A stand-in ``wandb`` module (the extra is optional): records each ``init``'s arguments."""

    def __init__(self):
        super().__init__("wandb")
        self.inits: list[dict] = []

    def init(self, **kwargs):
        self.inits.append(kwargs)
        return types.SimpleNamespace(id=kwargs.get("id") or "fake-run", log=lambda *args, **kw: None,
                                     finish=lambda: None)


def test_a_finetune_run_goes_into_its_wandb_group(tmp_path, monkeypatch):
    """Issue 33: W&B runs had no group, so a study's runs of one arm did not show together."""
    from crl.config import FinetuneConfig, build
    from crl.finetune import finetune

    assert FinetuneConfig().wandb_group is None
    fake = FakeWandb()
    monkeypatch.setitem(sys.modules, "wandb", fake)
    out = tmp_path / "crl-frozen-p0-f0"
    finetune(build(FinetuneConfig, "smoke", out=str(out), encoder_mode="scratch", wandb_project="crl-test",
                   wandb_group="crl-frozen"), show_progress=False)
    (init,) = fake.inits
    assert (init["project"], init["group"], init["name"]) == ("crl-test", "crl-frozen", out.name)
    assert (out / "wandb_run_id").read_text() == "fake-run\n"


@pytest.mark.slow
def test_wandb_offline_run_gets_the_finetune_curves(tmp_path):
    pytest.importorskip("wandb")
    import os
    import subprocess

    out = tmp_path / "run"
    result = subprocess.run(  # its own process: wandb's service finishes the run log at exit
        [sys.executable, "-m", "crl", "finetune", "--preset", "smoke", "--out", str(out), "--encoder-mode", "scratch",
         "--no-progress", "--set", "wandb_project=crl-test"],
        capture_output=True, text=True, timeout=300,
        env={**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true"})
    assert result.returncode == 0, result.stderr[-3000:]
    (log,) = (out / "wandb").glob("offline-run-*/run-*.wandb")
    recorded = log.read_bytes()
    for name in (b"rollout/ep_rew_mean", b"rollout/success_rate", b"train/critic_loss", b"eval/success_rate",
                 b"encoder_mode"):
        assert name in recorded, name
    assert (out / "wandb_run_id").is_file()


def test_ep_rew_mean_is_a_mean_over_the_last_episodes_and_resumes_where_it_was(tmp_path, monkeypatch):
    """Case: TensorBoard's rollout/ep_rew_mean was one episode's return, SB3's a 100-episode mean: overlaid curves
    meant different things. A resumed run's window starts from its kept rows, as an uninterrupted one's would."""
    from crl.finetune.run_log import LOGGED_EPISODE_COLUMNS, RunLog

    def row(episode: int, value: float) -> dict:
        return {**dict.fromkeys(LOGGED_EPISODE_COLUMNS, 0.0), STEP: 10 * episode, "episode": episode,
                "return": value, "reset_seed": 0, "seconds": 0.0, "random_actions": 0}

    logged = []
    monkeypatch.setattr(RunLog, "_scalars", lambda self, scalars, step: logged.append(scalars["rollout/ep_rew_mean"]))
    log = RunLog(tmp_path, None, num_uavs=40)  # a window of ceil(100 / 40) = 3 world episodes
    for episode, value in enumerate([3.0, 6.0, 9.0, 12.0], start=1):
        log.episode(row(episode, value))
    log.close()
    assert logged == pytest.approx([3.0, 4.5, 6.0, 9.0])
    resumed = RunLog(tmp_path, 3, resume_step=30, num_uavs=40)  # kept: episodes 1-3
    resumed.episode(row(4, 12.0))
    resumed.close()
    assert logged[-1] == pytest.approx(9.0)  # (6 + 9 + 12) / 3, as without the resume
