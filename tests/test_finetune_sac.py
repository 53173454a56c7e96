"""SAC pieces: target update, squashed-Gaussian log-prob, temperature, encoder modes, replay buffers."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from crl.config import FinetuneConfig, build
from crl.finetune.agent import SACAgent, soft_update, temperature_loss
from crl.finetune.replay import ImageReplayBuffer, LatentReplayBuffer
from crl.nets import Actor, Encoder, EncoderSpec

SPEC = EncoderSpec(image_size=32, stack=4, feature_dim=8)


def smoke_config(mode: str, **changes) -> FinetuneConfig:
    cfg = build(FinetuneConfig, "smoke", encoder_mode="scratch")
    return dataclasses.replace(cfg, encoder_mode=mode, **changes)


def image_batch(size: int = 8, seed: int = 0, variants: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    depth = 0.2 + 19.8 * torch.rand(size, 5, 32, 32, generator=g)
    batch = {
        "depth": depth[:, :4], "next_depth": depth[:, 1:],
        "goal": torch.randn(size, 3, generator=g), "velocity": torch.randn(size, 3, generator=g),
        "action": torch.rand(size, 3, generator=g) * 2 - 1, "reward": torch.randn(size, 1, generator=g),
        "not_done": torch.ones(size, 1), "next_goal": torch.randn(size, 3, generator=g),
        "next_velocity": torch.randn(size, 3, generator=g),
    }
    if variants:
        batch["variants"] = 0.2 + 19.8 * torch.rand(size, variants, 4, 32, 32, generator=g)
    return batch


def parameters(module: torch.nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def changed(before: list[torch.Tensor], module: torch.nn.Module) -> list[bool]:
    return [not torch.equal(b, p.detach()) for b, p in zip(before, module.parameters())]


def test_soft_update_is_a_convex_step():
    torch.manual_seed(0)
    source, target = torch.nn.Linear(4, 3), torch.nn.Linear(4, 3)
    expected = [0.99 * t.detach() + 0.01 * s.detach() for t, s in zip(target.parameters(), source.parameters())]
    soft_update(target, source, 0.01)
    for got, want in zip(target.parameters(), expected):
        assert torch.allclose(got, want, atol=1e-7)
    soft_update(target, source, 1.0)
    for got, want in zip(target.parameters(), source.parameters()):
        assert torch.equal(got, want)


def _squashed_log_density(mu: float, log_std: float, action: np.ndarray) -> np.ndarray:
    """log density of tanh(u), u ~ N(mu, std), from the Gaussian and a finite-difference Jacobian."""
    u = np.arctanh(action)
    std = math.exp(log_std)
    gaussian = -0.5 * ((u - mu) / std) ** 2 - log_std - 0.5 * math.log(2 * math.pi)
    h = 1e-6
    jacobian = (np.tanh(u + h) - np.tanh(u - h)) / (2 * h)
    return gaussian - np.log(jacobian)


def test_actor_log_prob_matches_numeric_density():
    torch.manual_seed(3)
    actor = Actor(feature_dim=8, hidden_dim=16, log_std_min=-3.0, log_std_max=1.0)
    features, goal, velocity = torch.randn(256, 8), torch.randn(256, 3), torch.randn(256, 3)
    with torch.no_grad():
        _, pi, log_pi, log_std = actor(features, goal, velocity)
        mu_raw = actor.trunk(torch.cat([features, goal, velocity], -1)).chunk(2, -1)[0]
    pi64 = pi.double().clamp(-1 + 1e-6, 1 - 1e-6).numpy()
    reference = np.zeros(len(pi64))
    for dim in range(3):
        reference += np.array([_squashed_log_density(m, s, np.array([a]))[0] for m, s, a in
                               zip(mu_raw[:, dim].tolist(), log_std[:, dim].tolist(), pi64[:, dim])])
    # The actor adds 1e-6 inside log(1 - tanh^2): only noticeable where the action is saturated.
    unsaturated = (np.abs(pi64) < 0.999).all(axis=1)
    assert unsaturated.sum() > 100
    np.testing.assert_allclose(log_pi.squeeze(1).double().numpy()[unsaturated], reference[unsaturated],
                               rtol=1e-3, atol=1e-3)


def test_squashed_density_integrates_to_one():
    from crl.nets import gaussian_log_prob, squash

    mu, log_std = torch.tensor([[0.4]]), torch.tensor([[-0.3]])
    actions = torch.linspace(-1 + 1e-5, 1 - 1e-5, 200_001, dtype=torch.float64)[:, None]
    u = torch.atanh(actions)
    noise = (u - mu.double()) / log_std.double().exp()
    _, _, log_pi = squash(mu.double(), u, gaussian_log_prob(noise, log_std.double()))
    mass = torch.trapezoid(log_pi.exp().squeeze(1), actions.squeeze(1)).item()
    assert mass == pytest.approx(1.0, abs=2e-3)


def test_temperature_rises_when_entropy_is_below_target():
    log_alpha = torch.zeros((), requires_grad=True)
    low_entropy_log_pi = torch.full((16, 1), 5.0)  # entropy -5 < target -3
    temperature_loss(log_alpha, low_entropy_log_pi, target_entropy=-3.0).backward()
    assert log_alpha.grad < 0  # gradient descent raises alpha


def test_frozen_encoder_unchanged_and_heads_learn():
    torch.manual_seed(0)
    pretrained = Encoder(SPEC)
    agent = SACAgent(smoke_config("frozen"), SPEC, encoder=pretrained)
    encoder_before, actor_before, critic_before = (parameters(agent.encoder), parameters(agent.actor),
                                                   parameters(agent.critic))
    buffer = LatentReplayBuffer(64, SPEC.feature_dim, seed=0)
    rng = np.random.default_rng(0)
    n = 64
    buffer.add(rng.uniform(-1, 1, (n, 8)), rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), rng.uniform(-1, 1, (n, 3)),
               rng.normal(size=n), rng.random(n) < 0.1, rng.uniform(-1, 1, (n, 8)), rng.normal(size=(n, 3)),
               rng.normal(size=(n, 3)))
    for step in range(4):
        agent.update(buffer.sample(16), step)
    assert not any(changed(encoder_before, agent.encoder))
    assert all(torch.equal(a, b) for a, b in zip(agent.encoder.parameters(), pretrained.parameters()))
    assert all(changed(actor_before, agent.actor)) and all(changed(critic_before, agent.critic))
    assert agent.decoder is None and "encoder" not in agent.optimizers  # nothing else may train it


def test_slow_encoder_changes_through_the_critic_only():
    torch.manual_seed(0)
    pretrained = Encoder(SPEC)
    cfg = smoke_config("slow")
    agent = SACAgent(cfg, SPEC, encoder=pretrained)
    assert all(a is b for a, b in zip(agent.actor_encoder.convs.parameters(), agent.encoder.convs.parameters()))
    assert agent.optimizers["critic"].param_groups[1]["lr"] == cfg.encoder_lr
    encoder_before, target_before = parameters(agent.encoder), parameters(agent.target_encoder)
    batch = image_batch()

    conv_before = parameters(agent.encoder.convs)
    agent.update_actor_and_alpha(batch)  # the actor's loss must not move the shared convs
    assert not any(changed(conv_before, agent.encoder.convs))

    for step in range(1, 4):
        agent.update(batch, step)
    assert all(changed(encoder_before, agent.encoder))
    # The target encoder follows the encoder by tau_encoder at every other update (steps 2).
    assert any(changed(target_before, agent.target_encoder))
    step_size = max((p - b).abs().max().item() for p, b in zip(agent.encoder.parameters(), encoder_before))
    assert step_size < 10 * cfg.encoder_lr  # Adam moves each weight by about lr per update


def test_scratch_and_online_crl_train_a_decoder():
    torch.manual_seed(0)
    scratch = SACAgent(smoke_config("scratch"), SPEC)
    losses = scratch.update(image_batch(), 0)
    assert {"critic", "actor", "rec", "latent"} <= losses.keys() and "inv" not in losses
    online = SACAgent(smoke_config("online-crl"), SPEC)
    losses = online.update(image_batch(variants=1), 0)
    assert {"rec", "inv", "decor"} <= losses.keys()
    assert all(math.isfinite(v) for v in losses.values())


def test_latent_buffer_wraps_and_samples_reproducibly():
    buffer = LatentReplayBuffer(5, 2, seed=7)
    for start in range(0, 8, 2):
        ids = np.arange(start, start + 2, dtype=np.float32)
        buffer.add(np.stack([ids, ids], 1), np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((2, 3)), ids,
                   np.array([False, True]), np.zeros((2, 2)), np.zeros((2, 3)), np.zeros((2, 3)))
    assert len(buffer) == 5 and buffer.position == 3
    assert sorted(buffer.arrays["reward"][:, 0].tolist()) == [3, 4, 5, 6, 7]  # 0..2 overwritten
    assert set(buffer.arrays["not_done"][:, 0].tolist()) == {0.0, 1.0}
    other = LatentReplayBuffer(5, 2, seed=7)
    other.arrays = {k: v.copy() for k, v in buffer.arrays.items()}
    other.load_state(buffer.state())
    assert torch.equal(buffer.sample(4)["reward"], other.sample(4)["reward"])


def test_image_buffer_keeps_millimetres_and_the_next_stack(tmp_path):
    rng = np.random.default_rng(0)
    frames = rng.uniform(0.2, 20.0, (3, 5, 32, 32)).astype(np.float32)
    variants = rng.uniform(0.2, 20.0, (3, 1, 4, 32, 32)).astype(np.float32)
    buffer = ImageReplayBuffer(10, 4, 32, num_variants=1, seed=0)
    zeros = np.zeros((3, 3))
    buffer.add(frames[:, :4], zeros, zeros, zeros, np.ones(3), np.zeros(3, bool), frames[:, 1:], zeros, zeros,
               variants=variants)
    assert buffer.arrays["depth"].dtype == np.uint16
    batch = buffer.sample(6)
    assert batch["depth"].shape == (6, 4, 32, 32) and batch["variants"].shape == (6, 1, 4, 32, 32)
    assert torch.equal(batch["next_depth"][:, :3], batch["depth"][:, 1:])
    stored = {tuple(np.round(s[0, 0, :2].numpy(), 3)) for s in batch["depth"]}
    assert stored <= {tuple(np.round(f[0, 0, :2], 3)) for f in frames}
    assert np.abs(buffer.sample(3)["depth"].numpy() - 0).min() >= 0.2 - 5e-4
    restored = ImageReplayBuffer(10, 4, 32, num_variants=1, seed=0)
    buffer.save(tmp_path / "replay.npz")
    restored.load(tmp_path / "replay.npz")
    restored.load_state(buffer.state())
    assert torch.equal(restored.sample(4)["next_depth"], buffer.sample(4)["next_depth"])
    with pytest.raises(ValueError, match="shifted"):
        buffer.add(frames[:, :4], zeros, zeros, zeros, np.ones(3), np.zeros(3, bool), frames[:, :4], zeros, zeros,
                   variants=variants)


def test_run_state_is_what_a_checkpoint_keeps_entry_by_entry():
    """The typed run state a checkpoint serialises: its fields are the checkpoint's entries, as before it was typed."""
    import numpy as np

    from crl.finetune.checkpoints import RunState

    state = RunState(episode=3, updates=6, uav_steps=40, seconds=1.5, recent_success=[0.0, 0.5],
                     evaluations=[{"episode": 3, "success_rate": 0.5}])
    stored = state.to_dict()
    assert list(stored) == ["episode", "updates", "uav_steps", "seconds", "recent_success", "evaluations"]
    assert RunState.from_dict({**stored, "rng": {}, "replay_file": None}) == state
    loaded = RunState.from_dict({**stored, "episode": np.int64(3), "seconds": 2, "recent_success": (1.0,)})
    assert type(loaded.episode) is int and type(loaded.seconds) is float and loaded.recent_success == [1.0]
    assert RunState() == RunState(0, 0, 0, 0.0, [], [])


def test_a_checkpoint_round_trips_through_the_loop_s_state_dict(tmp_path):
    """The loop owns its state: a second loop given the first's ``state_dict`` (as ``last.pt`` holds it) has the
    same one, networks, optimizers, counters, RNGs and replay counters alike, and trains the same next episode."""
    from crl.finetune.checkpoints import read_checkpoint, write_checkpoint
    from crl.finetune.train import Finetuner

    cfg = dataclasses.replace(smoke_config("scratch", episodes=2, warmup_episodes=1), out=str(tmp_path / "run"))
    first, second = Finetuner(cfg), Finetuner(cfg)
    try:
        first.train_episode()
        write_checkpoint(first.out, first.state_dict(), first.buffer)
        stored = read_checkpoint(first.out / "checkpoints" / "last.pt")
        second.load_state_dict(stored)
        second.buffer.load(first.out / "checkpoints" / stored["replay_file"])
        a, b = first.state_dict(), second.state_dict()
        assert a["episode"] == b["episode"] == 1 and a["rng"]["random_actions"] == b["rng"]["random_actions"]
        assert a["buffer"] == b["buffer"]
        for name, tensor in a["agent"]["networks"].items():
            assert torch.equal(tensor, b["agent"]["networks"][name]), name
        returns = []
        for loop in (first, second):  # torch's RNG is one per process: each loop starts from the stored one
            torch.set_rng_state(stored["rng"]["torch"])
            returns.append(loop.train_episode()["return"])
        assert returns[0] == returns[1]
        for name, tensor in first.agent.state_dict().items():
            assert torch.equal(tensor, second.agent.state_dict()[name]), name
    finally:
        first.close()
        second.close()
