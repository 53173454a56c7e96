"""Networks: shapes, depth scaling, init, heads, and the encoder file round-trip."""

import math

import pytest
import torch

from crl.errors import UserError
from crl.nets import (
    Actor,
    Critic,
    Decoder,
    Encoder,
    EncoderMetadata,
    EncoderSpec,
    conv_output_size,
    load_encoder,
    normalise_depth,
    read_encoder_file,
    save_encoder,
    torch_threads,
)


def test_conv_output_matches_sac_ae():
    assert conv_output_size(84, 4) == 35
    assert conv_output_size(32, 4) == 9
    with pytest.raises(UserError, match="too small"):
        conv_output_size(12, 4)


@pytest.mark.parametrize("size", [32, 33, 84])
def test_encoder_decoder_shapes(size):
    spec = EncoderSpec(image_size=size, stack=4, feature_dim=10)
    encoder, decoder = Encoder(spec), Decoder(spec)
    depth = torch.rand(3, 4, size, size) * 25.0
    features = encoder(depth)
    assert features.shape == (3, 10)
    assert features.abs().max() < 1.0  # tanh output
    assert decoder(features).shape == (3, 4, size, size)


def test_normalise_depth_clips_and_scales():
    depth = torch.tensor([0.0, 0.2, 10.1, 20.0, 50.0])
    scaled = normalise_depth(depth, 0.2, 20.0)
    assert torch.allclose(scaled, torch.tensor([0.0, 0.0, 0.5, 1.0, 1.0]))


def test_orthogonal_init():
    encoder = Encoder(EncoderSpec(image_size=32, feature_dim=8))
    w = encoder.fc.weight  # 8 x (32*9*9): orthonormal rows
    assert torch.allclose(w @ w.T, torch.eye(8), atol=1e-5)
    kernel = encoder.convs[1].weight
    assert kernel[:, :, 0, 0].abs().max() == 0  # delta-orthogonal: only the centre tap
    centre = kernel[:, :, 1, 1]
    gain = math.sqrt(2.0)
    assert torch.allclose(centre @ centre.T, gain**2 * torch.eye(32), atol=1e-4)


def test_detach_conv_stops_gradient_at_conv():
    encoder = Encoder(EncoderSpec(image_size=32, feature_dim=8))
    encoder(torch.rand(2, 4, 32, 32) * 5, detach_conv=True).sum().backward()
    assert encoder.convs[0].weight.grad is None
    assert encoder.fc.weight.grad is not None


def test_actor_bounds_and_log_prob():
    torch.manual_seed(0)
    actor = Actor(feature_dim=8, hidden_dim=32)
    features, goal, velocity = torch.randn(64, 8), torch.randn(64, 3), torch.randn(64, 3)
    mu, pi, log_pi, log_std = actor(features, goal, velocity)
    assert mu.shape == pi.shape == (64, 3) and log_pi.shape == (64, 1)
    assert pi.abs().max() <= 1.0 and mu.abs().max() <= 1.0
    assert log_std.min() >= -10.0 and log_std.max() <= 2.0
    assert torch.isfinite(log_pi).all()
    mu_only, pi_none, log_pi_none, _ = actor(features, goal, velocity, compute_pi=False, compute_log_pi=False)
    assert pi_none is None and log_pi_none is None
    assert torch.allclose(mu_only, mu)


def test_gaussian_log_prob_matches_torch_distribution():
    from crl.nets import gaussian_log_prob

    noise, log_std = torch.randn(5, 3), torch.randn(5, 3) * 0.3
    mu = torch.randn(5, 3)
    sample = mu + noise * log_std.exp()
    expected = torch.distributions.Normal(mu, log_std.exp()).log_prob(sample).sum(-1, keepdim=True)
    assert torch.allclose(gaussian_log_prob(noise, log_std), expected, atol=1e-5)


def test_twin_critic():
    critic = Critic(feature_dim=8, hidden_dim=32)
    q1, q2 = critic(torch.randn(4, 8), torch.randn(4, 3), torch.randn(4, 3), torch.rand(4, 3))
    assert q1.shape == q2.shape == (4, 1)
    assert not torch.allclose(q1, q2)  # independently initialised


def test_encoder_file_round_trip(tmp_path):
    spec = EncoderSpec(image_size=32, stack=2, feature_dim=6)
    encoder, decoder = Encoder(spec), Decoder(spec)
    path = save_encoder(tmp_path / "encoder.pt", encoder, decoder, EncoderMetadata(objective="crl"))
    depth = torch.rand(2, 2, 32, 32) * 20
    loaded = load_encoder(path, expected_spec=EncoderSpec(image_size=32, stack=2))
    assert loaded.spec == spec
    assert torch.equal(loaded(depth), encoder(depth))
    contents = read_encoder_file(path)
    assert contents.metadata == EncoderMetadata(objective="crl")
    assert torch.load(path, weights_only=True)["metadata"] == {"objective": "crl"}  # only the fields set are stored
    assert torch.equal(contents.decoder(encoder(depth)), decoder(encoder(depth)))


def test_load_encoder_spec_mismatch_names_both(tmp_path):
    path = save_encoder(tmp_path / "encoder.pt", Encoder(EncoderSpec(image_size=32, feature_dim=6)))
    with pytest.raises(UserError) as error:
        load_encoder(path, expected_spec=EncoderSpec(image_size=84))
    message = str(error.value)
    assert "32x32" in message and "84x84" in message and "image_size" in message
    assert "\n" not in message


def test_load_encoder_missing_or_foreign(tmp_path):
    with pytest.raises(UserError, match="does not exist"):
        load_encoder(tmp_path / "nope.pt")
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint")
    with pytest.raises(UserError, match="not a crl encoder"):
        load_encoder(garbage)
    other = tmp_path / "other.pt"
    torch.save({"state_dict": {}}, other)
    with pytest.raises(UserError, match="not a crl encoder"):
        load_encoder(other)


def test_spec_from_sim_config():
    from crl.config import PRESETS, SimConfig, merge

    sim = merge(SimConfig(), PRESETS["smoke"]["sim"])
    spec = EncoderSpec.from_sim(sim, feature_dim=16)
    assert (spec.image_size, spec.stack, spec.depth_min, spec.depth_max) == (32, 4, 0.2, 20.0)
    assert spec.feature_dim == 16
    assert spec.input_mismatches(EncoderSpec(image_size=32)) == []
    assert spec.input_mismatches(EncoderSpec(image_size=32, depth_mode="planar")) == ["depth_mode"]


def test_torch_threads_restores_the_callers_setting():
    before = torch.get_num_threads()
    with torch_threads(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before


def test_actor_gaussian_is_the_pre_squash_distribution_of_forward():
    torch.manual_seed(0)
    actor = Actor(feature_dim=6, hidden_dim=16)
    features, goal, velocity = torch.randn(4, 6), torch.randn(4, 3), torch.randn(4, 3)
    mu, log_std = actor.gaussian(features, goal, velocity)
    mean_action, _, _, forward_log_std = actor(features, goal, velocity, compute_pi=False, compute_log_pi=False)
    torch.testing.assert_close(mean_action, torch.tanh(mu))
    torch.testing.assert_close(forward_log_std, log_std)


def test_loading_a_policy_computes_no_initialisation_it_would_overwrite(smoke_policy, monkeypatch):
    from crl.finetune import load_policy

    computed = []
    real = torch.nn.init.orthogonal_

    def counting(tensor, *args, **kwargs):
        if not tensor.is_meta:
            computed.append(tuple(tensor.shape))
        return real(tensor, *args, **kwargs)

    monkeypatch.setattr(torch.nn.init, "orthogonal_", counting)
    policy = load_policy(smoke_policy)
    assert computed == []
    stored = torch.load(smoke_policy, weights_only=True)
    assert all(torch.equal(policy.actor.state_dict()[k], v) for k, v in stored["actor"].items())
    assert not any(t.is_meta for t in policy.encoder.state_dict().values())


@pytest.mark.parametrize("size", [32, 84])
def test_features_of_some_rows_are_bit_identical_to_a_pass_over_all(size):
    """Evaluation runs the convolutions on the UAVs still flying only: their features must not change by a bit."""
    from crl.finetune.se import SEEncoder

    generator = torch.Generator().manual_seed(size)
    for encoder in (Encoder(EncoderSpec(image_size=size)).eval(), SEEncoder(EncoderSpec(image_size=size)).eval()):
        with torch.no_grad():
            for n in (1, 3, 8):
                depth = torch.rand((n, 4, size, size), generator=generator) * 10
                for rows in (torch.rand(n, generator=generator) < 0.5, torch.ones(n, dtype=torch.bool)):
                    if rows.any():
                        assert torch.equal(encoder(depth, rows=rows)[rows], encoder(depth)[rows])
