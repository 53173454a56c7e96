"""CRL losses against hand-computed values."""

import math

import pytest
import torch

from crl.pretrain.losses import (
    LossWeights, causal_terms, decorrelation_loss, feature_correlation, invariance_loss, latent_penalty,
    objective_loss, standardise_over_batch, standardise_per_instance,
)


def test_standardise_over_batch_by_hand():
    h = torch.tensor([[1.0, 10.0], [3.0, 10.0], [5.0, 10.0], [7.0, 10.0]])
    z = standardise_over_batch(h, eps=0.0 + 1e-12)
    # column 0: mean 4, biased std sqrt(5); column 1 is constant and stays 0 (no NaN).
    assert torch.allclose(z[:, 0], torch.tensor([-3.0, -1.0, 1.0, 3.0]) / math.sqrt(5.0), atol=1e-6)
    assert torch.equal(z[:, 1], torch.zeros(4))


def test_standardise_per_instance_by_hand():
    z = standardise_per_instance(torch.tensor([[1.0, 2.0, 3.0, 4.0]]), eps=1e-12)
    assert torch.allclose(z, torch.tensor([[-1.5, -0.5, 0.5, 1.5]]) / math.sqrt(1.25), atol=1e-6)


def test_identical_views_give_zero_invariance():
    h = torch.randn(16, 8)
    z = standardise_over_batch(h)
    assert invariance_loss(z, z.clone()) == 0
    assert causal_terms(torch.stack([h, h], dim=1))["inv"] == 0


def test_invariance_by_hand():
    z1 = torch.tensor([[0.0, 0.0], [1.0, 1.0]])
    z2 = torch.tensor([[1.0, 0.0], [1.0, 3.0]])
    # (1/N) * (1 + 4), N = 2
    assert invariance_loss(z1, z2) == pytest.approx(2.5)


def test_whitened_features_give_zero_decorrelation():
    # Columns of a scaled Hadamard matrix: zero mean, unit variance, orthogonal.
    hadamard = torch.tensor([[1, 1, 1, 1], [1, -1, 1, -1], [1, 1, -1, -1], [1, -1, -1, 1]], dtype=torch.float32)
    white = hadamard[:, 1:]  # drop the constant column: 3 zero-mean orthogonal dimensions
    z = standardise_over_batch(white, eps=1e-12)
    assert torch.allclose(feature_correlation(z), torch.eye(3), atol=1e-6)
    assert decorrelation_loss(z) == pytest.approx(0.0, abs=1e-10)


def test_decorrelation_by_hand():
    # Two identical standardised dimensions: C = [[1, 1], [1, 1]], ||C - I||^2 = 2.
    z = standardise_over_batch(torch.tensor([[1.0, 1.0], [-1.0, -1.0]]), eps=1e-12)
    assert decorrelation_loss(z) == pytest.approx(2.0, abs=1e-6)


def test_pairs_summed_over_three_variants():
    torch.manual_seed(0)
    features = torch.randn(32, 3, 5)
    terms = causal_terms(features)
    z = [standardise_over_batch(features[:, v]) for v in range(3)]
    expected_inv = invariance_loss(z[0], z[1]) + invariance_loss(z[0], z[2]) + invariance_loss(z[1], z[2])
    expected_decor = 2 * sum(decorrelation_loss(zv) for zv in z)  # each view is in two pairs
    assert terms["inv"] == pytest.approx(expected_inv.item(), rel=1e-5)
    assert terms["decor"] == pytest.approx(expected_decor.item(), rel=1e-5)


def test_latent_penalty_by_hand():
    assert latent_penalty(torch.tensor([[1.0, 2.0], [0.0, 2.0]])) == pytest.approx(0.5 * (5 + 4) / 2)


@pytest.mark.parametrize("objective, has_inv, has_decor", [
    ("crl", True, True), ("rae", False, False), ("inv", True, False), ("decor", False, True),
])
def test_objective_weights_each_term(objective, has_inv, has_decor):
    torch.manual_seed(1)
    features = torch.randn(8, 2, 4)
    reconstruction, target = torch.rand(8, 2, 1, 4, 4), torch.rand(8, 2, 1, 4, 4)
    weights = LossWeights(rec_weight=2.0, latent_weight=0.5, beta=0.3, inv_weight=0.7, decor_lambda=0.11)
    parts = objective_loss(objective, features, reconstruction, target, weights)
    expected = 2.0 * parts["rec"] + 0.5 * parts["latent"]
    expected = expected + 0.3 * (0.7 * parts["inv"] * has_inv + 0.11 * parts["decor"] * has_decor)
    assert parts["loss"].item() == pytest.approx(expected.item(), rel=1e-6)
    assert parts["inv"] > 0 and parts["decor"] > 0  # logged for every objective


@pytest.mark.parametrize("instance_norm", [False, True])
def test_gradients_flow_to_both_views(instance_norm):
    h1 = torch.randn(16, 6, requires_grad=True)
    h2 = torch.randn(16, 6, requires_grad=True)
    reconstruction = torch.rand(16, 2, 1, 3, 3, requires_grad=True)
    parts = objective_loss("crl", torch.stack([h1, h2], 1), reconstruction, torch.rand(16, 2, 1, 3, 3),
                           instance_norm=instance_norm)
    parts["loss"].backward()
    for tensor in (h1, h2, reconstruction):
        assert tensor.grad is not None and tensor.grad.abs().sum() > 0 and torch.isfinite(tensor.grad).all()


def test_invariance_gradient_pulls_views_together():
    torch.manual_seed(2)
    h = torch.randn(64, 4)
    h2 = (h + 0.5 * torch.randn(64, 4)).requires_grad_()
    optimiser = torch.optim.SGD([h2], lr=10.0)  # the loss averages over N = 64
    before = causal_terms(torch.stack([h, h2], 1))["inv"].item()
    for _ in range(30):
        optimiser.zero_grad()
        causal_terms(torch.stack([h, h2], 1))["inv"].backward()
        optimiser.step()
    assert causal_terms(torch.stack([h, h2.detach()], 1))["inv"].item() < 0.1 * before
