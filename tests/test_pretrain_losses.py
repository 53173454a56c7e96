"""CRL losses against hand-computed values."""

import math

import pytest
import torch

from crl.pretrain.loss_forms import AUTHORS_WEIGHTS, LOSS_FORMS, LossForm, LossWeights, normalised_weights_from_authors
from crl.pretrain.losses import (
    authors_cca_loss,
    authors_cca_terms,
    causal_terms,
    decorrelation_loss,
    feature_correlation,
    invariance_loss,
    latent_penalty,
    objective_loss,
    reconstructs_flown_view_only,
    representation_loss,
    standardise_over_batch,
    standardise_per_instance,
)

NORMALISED, AUTHORS = LOSS_FORMS.get("normalised"), LOSS_FORMS.get("authors")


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
    assert causal_terms(torch.stack([h, h], dim=1), NORMALISED)["inv"] == 0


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
    terms = causal_terms(features, NORMALISED)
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
    parts = objective_loss(objective, features, reconstruction, target, weights, NORMALISED)
    expected = 2.0 * parts["rec"] + 0.5 * parts["latent"]
    expected = expected + 0.3 * (0.7 * parts["inv"] * has_inv + 0.11 * parts["decor"] * has_decor)
    assert parts["loss"].item() == pytest.approx(expected.item(), rel=1e-6)
    assert parts["inv"] > 0 and parts["decor"] > 0  # logged for every objective


@pytest.mark.parametrize("instance_norm", [False, True])
def test_gradients_flow_to_both_views(instance_norm):
    h1 = torch.randn(16, 6, requires_grad=True)
    h2 = torch.randn(16, 6, requires_grad=True)
    reconstruction = torch.rand(16, 2, 1, 3, 3, requires_grad=True)
    parts = objective_loss("crl", torch.stack([h1, h2], 1), reconstruction, torch.rand(16, 2, 1, 3, 3), LossWeights(),
                           NORMALISED,
                           instance_norm=instance_norm)
    parts["loss"].backward()
    for tensor in (h1, h2, reconstruction):
        assert tensor.grad is not None and tensor.grad.abs().sum() > 0 and torch.isfinite(tensor.grad).all()


def test_invariance_gradient_pulls_views_together():
    torch.manual_seed(2)
    h = torch.randn(64, 4)
    h2 = (h + 0.5 * torch.randn(64, 4)).requires_grad_()
    optimiser = torch.optim.SGD([h2], lr=10.0)  # the loss averages over N = 64
    before = causal_terms(torch.stack([h, h2], 1), NORMALISED)["inv"].item()
    for _ in range(30):
        optimiser.zero_grad()
        causal_terms(torch.stack([h, h2], 1), NORMALISED)["inv"].backward()
        optimiser.step()
    assert causal_terms(torch.stack([h, h2.detach()], 1), NORMALISED)["inv"].item() < 0.1 * before


# ---------------------------------------------------------------- the authors' form


def test_authors_cca_loss_by_hand_on_three_by_two():
    # Columns, with torch's unbiased std: [1, 2, 3] -> z = [-1, 0, 1]; [0, 0, 3] -> z = [-1, -1, 2] / sqrt(3);
    # the second view reverses column 0 and shifts column 1, so only column 0 differs: sum (dz)^2 = 8, / d = 4.
    # C = z^T z / d has unit diagonal and off-diagonal +-sqrt(3) / 2, so each ||I - C||^2 = 2 * 3 / 4 = 1.5.
    h1 = torch.tensor([[1.0, 0.0], [2.0, 0.0], [3.0, 3.0]])
    h2 = torch.tensor([[3.0, 1.0], [2.0, 1.0], [1.0, 4.0]])
    inv, decor = authors_cca_terms(h1, h2)
    assert inv.item() == pytest.approx(4.0, abs=1e-6)
    assert decor.item() == pytest.approx(3.0, abs=1e-6)
    assert authors_cca_loss(h1, h2).item() == pytest.approx(4.003, abs=1e-6)
    assert authors_cca_loss(h1, h2, lambda_=1.0).item() == pytest.approx(7.0, abs=1e-6)


def _ccaloss_in_numpy(h1, h2, lambda_=1e-3):
    """DESIGN's formula for the authors' ccaloss, in float64 numpy (an independent computation)."""
    import numpy as np

    a, b = h1.double().numpy(), h2.double().numpy()
    za, zb = ((x - x.mean(0)) / x.std(0, ddof=1) for x in (a, b))
    d = a.shape[1]
    decor = sum(((np.eye(d) - z.T @ z / d) ** 2).sum() for z in (za, zb))
    return ((za - zb) ** 2).sum() / d + lambda_ * decor


def test_authors_form_is_their_update_decoder_loss_over_three_views():
    torch.manual_seed(3)
    features = torch.randn(16, 3, 5)  # cube, sphere, none
    reconstruction, target = torch.rand(16, 1, 2, 4, 4), torch.rand(16, 1, 2, 4, 4)
    weights = LossWeights(**AUTHORS_WEIGHTS)
    parts = objective_loss("crl", features, reconstruction, target, weights, AUTHORS, depth_range=19.8)
    cube, sphere, none = features[:, 0], features[:, 1], features[:, 2]
    rec = torch.nn.functional.mse_loss(reconstruction * 19.8, target * 19.8)  # metres
    latent = (0.5 * cube.pow(2).sum(1)).mean()
    contrastive = _ccaloss_in_numpy(cube, sphere) + _ccaloss_in_numpy(cube, none) + _ccaloss_in_numpy(sphere, none)
    expected = rec.item() + 1e-6 * latent.item() + contrastive * 0.1
    assert authors_cca_loss(cube, sphere).item() == pytest.approx(_ccaloss_in_numpy(cube, sphere), rel=1e-6)
    assert parts["loss"].item() == pytest.approx(expected, rel=1e-6)


def test_normalised_weights_carry_the_authors_pressure():
    """The documented conversion, and the normalised form's weights that come from it."""
    converted = normalised_weights_from_authors(**AUTHORS_WEIGHTS, batch_size=128, feature_dim=50, depth_range=19.8)
    assert converted["beta"] == 0.1
    assert converted["inv_weight"] == pytest.approx(2.54 / 392.04)  # (N - 1) / d over the depth range squared
    assert converted["decor_lambda"] == pytest.approx(1e-3 * 2.54**2 / 392.04)
    assert LOSS_FORMS.get("normalised").weights == converted
    assert LossWeights() == LossWeights(**converted)
    # The same pressure: the authors' CRL gradient, divided by their rec scale, is the normalised form's.
    torch.manual_seed(4)
    n, d, scale = 12, 5, 3.0
    h = torch.randn(n, 3, d, requires_grad=True)
    weights = normalised_weights_from_authors(batch_size=n, feature_dim=d, depth_range=scale)
    theirs_terms, ours_terms = causal_terms(h, AUTHORS), causal_terms(h, NORMALISED)
    theirs = 0.1 * (theirs_terms["inv"] + 1e-3 * theirs_terms["decor"]) / scale**2
    ours = weights["beta"] * (weights["inv_weight"] * ours_terms["inv"] + weights["decor_lambda"] * ours_terms["decor"])
    grad_theirs, = torch.autograd.grad(theirs, h)
    grad_ours, = torch.autograd.grad(ours, h)
    assert torch.allclose(grad_theirs.float(), grad_ours, rtol=1e-3, atol=1e-7)


def test_rae_flown_reconstructs_only_the_flown_view():
    torch.manual_seed(5)
    features = torch.randn(8, 3, 4)
    target = torch.rand(8, 1, 1, 4, 4)
    parts = objective_loss("rae-flown", features[:, :1], target + 0.1, target, LossWeights(), NORMALISED)
    assert parts["rec"].item() == pytest.approx(0.01, rel=1e-4)
    assert parts["latent"].item() == pytest.approx(latent_penalty(features[:, 0]).item(), rel=1e-6)
    authors = objective_loss("crl", features, target + 0.1, target, LossWeights(), AUTHORS, depth_range=2.0)
    assert authors["rec"].item() == pytest.approx(0.04, rel=1e-4)  # metres: (0.1 x 2 m)^2
    assert authors["latent"].item() == pytest.approx(latent_penalty(features[:, 0]).item(), rel=1e-6)
    assert parts["loss"].item() == pytest.approx(0.01 + 1e-6 * parts["latent"].item(), rel=1e-4)
    assert reconstructs_flown_view_only("rae-flown", NORMALISED) and not reconstructs_flown_view_only("rae", NORMALISED)
    assert not reconstructs_flown_view_only("rae", AUTHORS)  # rebuilding every view is what rae is
    assert reconstructs_flown_view_only("crl", AUTHORS) and not reconstructs_flown_view_only("crl", NORMALISED)
    assert reconstructs_flown_view_only("crl", AUTHORS)  # they reconstruct the observation only


@pytest.mark.parametrize("objective, form, rebuilt_views", [
    ("crl", "normalised", 3), ("crl", "authors", 1), ("rae", "authors", 3), ("rae-flown", "normalised", 1)])
def test_representation_loss_encodes_every_view_and_rebuilds_the_ones_it_should(objective, form, rebuilt_views):
    """The sequence pretraining and online-crl share, step by step: encode, decode the rebuilt views, score."""
    from crl.nets import Decoder, Encoder, EncoderSpec

    torch.manual_seed(2)
    spec = EncoderSpec(image_size=32, stack=2, feature_dim=6)
    encoder, decoder = Encoder(spec), Decoder(spec)
    views = torch.rand(5, 3, 2, 32, 32) * 20
    weights = LossWeights(**AUTHORS_WEIGHTS) if form == "authors" else LossWeights()
    parts = representation_loss(encoder, decoder, views, objective, weights, LOSS_FORMS.get(form))
    used = views[:, :1] if objective == "rae-flown" else views
    features = encoder(used.flatten(0, 1)).view(5, used.shape[1], -1)
    rebuilt = used[:, :rebuilt_views]
    reconstruction = decoder(features[:, :rebuilt_views].flatten(0, 1)).view(5, rebuilt_views, 2, 32, 32)
    target = encoder.normalise(rebuilt)
    expected = objective_loss(objective, features, reconstruction, target, weights, LOSS_FORMS.get(form),
                              depth_range=19.8)
    assert set(parts) == set(expected)
    for name in parts:
        assert torch.equal(parts[name], expected[name]), name


def test_a_loss_form_is_one_registration_with_its_pair_terms():
    """A new form is one ``register_form``: its weights, units, views and pair terms (here L_inv alone, no L_decor)."""
    from crl.pretrain.loss_forms import register_form

    def inv_only(h_a, h_b, instance_norm):
        return invariance_loss(standardise_over_batch(h_a), standardise_over_batch(h_b)), h_a.new_zeros(())

    form = register_form(LossForm("inv-only", {"beta": 1.0, "inv_weight": 1.0, "decor_lambda": 0.0}, inv_only))
    try:
        torch.manual_seed(6)
        features = torch.randn(8, 2, 4)
        terms = causal_terms(features, LOSS_FORMS.get("inv-only"))
        assert terms["decor"] == 0 and terms["inv"] == causal_terms(features, NORMALISED)["inv"]
        from crl.config import LossConfig

        assert LossWeights.from_config(LossConfig(form="inv-only")).decor_lambda == 0.0
        assert form.pair_terms is inv_only
    finally:
        LOSS_FORMS.unregister("inv-only")
