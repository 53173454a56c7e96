"""``crl finetune`` end to end at the smoke preset: every encoder mode, resume, policies, bad inputs."""

import csv
import subprocess
import sys

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from crl.cli import app
from crl.config import FinetuneConfig, SimConfig, build
from crl.errors import UserError
from crl.finetune import agent as agent_module
from crl.finetune import finetune, load_policy
from crl.nets import Encoder, EncoderSpec, read_encoder_file, save_encoder
from crl.sim import MultiUAVEnv

pytestmark = pytest.mark.xdist_group("test_finetune_cli")  # its module fixtures are built once, on one worker


def rows(path):
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def fly_one_step(policy, sim: SimConfig) -> np.ndarray:
    with MultiUAVEnv(sim) as env:
        actions = policy.act(env.reset(seed=5))
    assert actions.shape == (sim.num_uavs, 3) and actions.dtype == np.float32
    assert np.all(np.abs(actions) <= 1.0)
    return actions


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["frozen", "slow", "scratch", "online-crl"])
def test_smoke_run_through_the_cli(mode, smoke_encoder, tmp_path):
    out = tmp_path / mode
    args = ["finetune", "--preset", "smoke", "--out", str(out), "--encoder-mode", mode, "--no-progress"]
    if mode != "scratch":
        args += ["--encoder", str(smoke_encoder)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "2 episodes" in result.output
    for name in ("config.yaml", "metrics.csv", "evaluations.csv", "policy.pt", "checkpoints/last.pt",
                 "learning_curve.png"):
        assert (out / name).is_file(), name
    assert list((out / "tensorboard").iterdir())
    logged = rows(out / "metrics.csv")
    assert [int(r["episode"]) for r in logged] == [1, 2]
    assert logged[0]["random_actions"] == "1" and logged[1]["random_actions"] == "0"
    assert float(logged[-1]["critic"]) >= 0 and logged[-1]["actor"] != ""
    assert (logged[-1]["inv"] != "") == (mode == "online-crl")
    assert (logged[-1]["rec"] != "") == (mode in ("scratch", "online-crl"))

    policy = load_policy(out / "policy.pt", build(SimConfig, "smoke"))
    assert policy.encoder_mode == mode and policy.method == ("rae" if mode == "scratch" else "crl")
    assert policy.sim_config == build(SimConfig, "smoke")
    fly_one_step(policy, policy.sim_config)
    pretrained = read_encoder_file(smoke_encoder).encoder.state_dict()
    same = all(torch.equal(v, pretrained[k]) for k, v in policy.encoder.state_dict().items())
    assert same == (mode == "frozen")  # frozen: the pretrained weights, untouched


def test_policy_checkpoint_flies_in_collect_and_checks_the_spec(smoke_policy):
    from crl.policy_source import make_policy

    sim = build(SimConfig, "smoke")
    policy = make_policy(str(smoke_policy), sim, seed=0)
    first = fly_one_step(policy, sim)
    np.testing.assert_array_equal(first, fly_one_step(policy, sim))  # deterministic mean action
    with pytest.raises(UserError, match=r"32x32 px.*84x84 px"):
        load_policy(smoke_policy, build(SimConfig, "smoke", image_size=84))


@pytest.mark.slow
def test_resume_continues_like_an_uninterrupted_run(smoke_encoder, tmp_path):
    def config(out, episodes, resume=False):
        return build(FinetuneConfig, "smoke", out=str(tmp_path / out), encoder_mode="scratch", episodes=episodes,
                     updates_per_episode=3, save_replay=True, resume=resume or None)

    whole = finetune(config("whole", 3), show_progress=False)
    finetune(config("parts", 2), show_progress=False)
    with pytest.raises(UserError, match="already holds a finetune run"):
        finetune(config("parts", 3), show_progress=False)
    resumed = finetune(config("parts", 3, resume=True), show_progress=False)
    assert resumed.resumed_from_episode == 2 and resumed.episodes == 3 and resumed.updates == whole.updates
    a, b = rows(tmp_path / "whole" / "metrics.csv"), rows(tmp_path / "parts" / "metrics.csv")
    assert len(a) == len(b) == 3
    for key in ("return", "success_rate", "episode_steps", "uav_steps", "critic", "actor", "rec"):
        assert a[2][key] == b[2][key], key
    one = torch.load(whole.policy_path, weights_only=True)["actor"]
    two = torch.load(resumed.policy_path, weights_only=True)["actor"]
    assert all(torch.equal(one[k], two[k]) for k in one)


@pytest.mark.slow
def test_nan_loss_stops_and_keeps_the_last_good_checkpoint(tmp_path, monkeypatch):
    cfg = build(FinetuneConfig, "smoke", out=str(tmp_path / "run"), encoder_mode="scratch", episodes=3)
    calls = {"n": 0}
    real = agent_module.critic_loss

    def poisoned(q1, q2, target):
        calls["n"] += 1
        loss = real(q1, q2, target)
        return loss * float("nan") if calls["n"] > 2 else loss  # episode 2's updates go bad

    monkeypatch.setattr(agent_module, "critic_loss", poisoned)
    with pytest.raises(UserError, match=r"critic loss is nan at update 2 \(episode 2\).*episode 1\) is kept"):
        finetune(cfg, show_progress=False)
    state = torch.load(tmp_path / "run" / "checkpoints" / "last.pt", weights_only=True)
    assert state["episode"] == 1
    actor = state["agent"]["networks"]
    assert all(torch.isfinite(v).all() for v in actor.values() if v.is_floating_point())
    load_policy(tmp_path / "run" / "policy.pt")


@pytest.fixture(scope="module")
def big_encoder(tmp_path_factory):
    """An exported 84 x 84 encoder: the wrong size for the smoke preset's 32 x 32 observations."""
    return save_encoder(tmp_path_factory.mktemp("enc") / "encoder.pt", Encoder(EncoderSpec(image_size=84)))


@pytest.mark.slow
def test_bad_inputs_exit_2_with_one_line(tmp_path, big_encoder, crl_in_process):
    base = ["finetune", "--preset", "smoke", "--no-progress"]
    cases = {
        "no encoder": (["--out", str(tmp_path / "a")], ["encoder mode 'frozen' needs --encoder"]),
        "missing file": (["--out", str(tmp_path / "b"), "--encoder", str(tmp_path / "nope.pt")],
                         ["nope.pt", "does not exist"]),
        "mismatched spec": (["--out", str(tmp_path / "c"), "--encoder", str(big_encoder)],
                            ["84x84 px", "32x32 px", "image_size"]),
        "unknown mode": (["--out", str(tmp_path / "d"), "--encoder-mode", "thawed"],
                         ["thawed", "frozen, slow, scratch, online-crl"]),
    }
    for name, (args, fragments) in cases.items():
        if name == "mismatched spec":  # a process of its own, refused once torch and the encoder file are loaded
            result = subprocess.run([sys.executable, "-m", "crl", *base, *args], capture_output=True, text=True,
                                    timeout=120)
        else:
            result = crl_in_process(*base, *args)
        lines = [line for line in result.stderr.splitlines() if line.strip() and "pybullet build time" not in line]
        assert result.returncode == 2, (name, result.stderr)
        assert len(lines) == 1 and lines[0].startswith("error: "), (name, result.stderr)
        for fragment in fragments:
            assert fragment in lines[0], (name, lines[0])
        out = args[1]
        assert not (tmp_path / out).exists(), name  # refused before the run folder was made
