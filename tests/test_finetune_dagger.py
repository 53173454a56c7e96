"""Imitation of the oracle (``algorithm=dagger``) on frozen features, and the positive control's coarser view."""

import csv

import pytest
import torch

from crl.config import FinetuneConfig, build
from crl.errors import UserError
from crl.finetune import finetune, load_policy
from crl.finetune.algorithms import ALGORITHMS
from crl.finetune.dagger import DaggerSettings, imitation_loss, oracle_share
from crl.nets import Actor


def rows(path):
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def dagger_config(tmp_path, out, episodes, resume=False, **options):
    return build(FinetuneConfig, "smoke", out=str(tmp_path / out), encoder="random", encoder_mode="frozen",
                 algorithm="dagger", episodes=episodes, updates_per_episode=3, resume=resume or None, **options)


def test_both_algorithms_are_registered():
    assert {"sac", "dagger"} <= set(ALGORITHMS.names())


def test_the_oracle_share_is_whole_in_the_warm_up_then_decays():
    settings = DaggerSettings(oracle_share=0.5, share_decay=0.5)
    assert [oracle_share(settings, k, 2) for k in range(5)] == [1.0, 1.0, 0.5, 0.25, 0.125]


def test_the_imitation_loss_falls_on_a_fixed_batch():
    torch.manual_seed(0)
    actor = Actor(8, hidden_dim=32)
    optimizer = torch.optim.Adam(actor.parameters(), lr=1e-3)
    features, goal, velocity = torch.randn(64, 8), torch.randn(64, 3), torch.randn(64, 3)
    label = torch.rand(64, 3) * 2 - 1
    losses = []
    for _ in range(50):
        mean, _, _, _ = actor(features, goal, velocity, compute_pi=False, compute_log_pi=False)
        loss = imitation_loss(mean, label)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.5 * losses[0]


def test_dagger_writes_a_policy_that_records_its_algorithm_and_resumes_exactly(tmp_path):
    whole = finetune(dagger_config(tmp_path, "whole", 3), show_progress=False)
    finetune(dagger_config(tmp_path, "parts", 2), show_progress=False)
    resumed = finetune(dagger_config(tmp_path, "parts", 3, resume=True), show_progress=False)
    assert "continues exactly" in resumed.resume_note  # the aggregate is kept whatever save_replay says
    a, b = rows(tmp_path / "whole" / "metrics.csv"), rows(tmp_path / "parts" / "metrics.csv")
    assert a[2]["imitation_loss"] == b[2]["imitation_loss"] and a[2]["return"] == b[2]["return"]
    one = torch.load(whole.policy_path, weights_only=True)
    two = torch.load(resumed.policy_path, weights_only=True)
    assert all(torch.equal(one["actor"][k], two["actor"][k]) for k in one["actor"])
    assert one["algorithm"] == "dagger" and one["finetune"]["algorithm_settings"]["dagger"]["share_decay"] == 0.8
    assert load_policy(whole.policy_path).finetune_config["algorithm"] == "dagger"


def test_evaluate_flies_an_imitation_policy_and_its_trials_name_the_algorithm(tmp_path, crl_in_process):
    result = finetune(dagger_config(tmp_path, "run", 1), show_progress=False)
    flown = crl_in_process("evaluate", "--policy", f"imitation={result.out}:best", "--policy", "oracle", "--suite",
                           "generalisation", "--preset", "smoke", "--out", str(tmp_path / "eval"), "--quiet")
    assert flown.returncode == 0, flown.stderr[-2000:]
    trials = rows(tmp_path / "eval" / "trials.csv")
    assert {t["algorithm"] for t in trials if t["policy"] == "imitation"} == {"dagger"}
    assert {t["algorithm"] for t in trials if t["policy"] == "oracle"} == {""}


def test_dagger_refuses_an_encoder_it_would_train(tmp_path):
    cfg = build(FinetuneConfig, "smoke", out=str(tmp_path / "run"), encoder_mode="scratch", algorithm="dagger")
    with pytest.raises(UserError, match="frozen encoder"):
        finetune(cfg, show_progress=False)


def test_the_positive_control_flies_the_coarser_view_it_was_trained_on(tmp_path):
    result = finetune(dagger_config(tmp_path, "pooled", 1, input_pooling=8), show_progress=False)
    policy = load_policy(result.policy_path)
    assert policy.spec.input_pooling == 8
    depth = torch.rand(2, policy.spec.stack, policy.spec.image_size, policy.spec.image_size) * 10
    coarse = policy.encoder.normalise(depth)
    assert torch.equal(coarse[..., :8, :8], coarse[..., :1, :1].expand_as(coarse[..., :8, :8]))


def test_the_coarsest_view_is_each_frames_mean_and_no_coarser():
    assert build(FinetuneConfig, "smoke", encoder="random", encoder_mode="frozen", input_pooling=32).input_pooling == 32
    with pytest.raises(UserError, match="does not fit the 32 px image"):
        build(FinetuneConfig, "smoke", encoder="random", encoder_mode="frozen", input_pooling=33)
