"""Table 7 baselines: depth augmentations, the DrAC terms, the SE encoder, a smoke run per method."""

import dataclasses

import pytest
import torch
from typer.testing import CliRunner

from crl.cli import app
from crl.config import FinetuneConfig, SimConfig, build
from crl.errors import UserError
from crl.finetune import finetune, load_policy
from crl.finetune.agent import SACAgent
from crl.finetune.augment import OPERATIONS, augment, cutout, noise, rotate, shift, zoom
from crl.finetune.drac import gaussian_kl
from crl.finetune.se import SEEncoder
from crl.nets import EncoderSpec

SPEC = EncoderSpec(image_size=32, stack=4, feature_dim=8)
OPERATION_FUNCTIONS = {"shift": shift, "zoom": zoom, "rotate": rotate, "noise": noise,
                       "cutout": lambda d, m, g: cutout(d, m, g, 20.0)}


def depth_batch(size=16, seed=0):
    g = torch.Generator().manual_seed(seed)
    return 0.2 + 19.8 * torch.rand(size, 4, 32, 32, generator=g)


def method_config(method: str, **changes) -> FinetuneConfig:
    return dataclasses.replace(build(FinetuneConfig, "smoke", method=method), **changes)


def test_augment_keeps_shape_dtype_range_and_is_seeded():
    depth = depth_batch()
    first = augment(depth, torch.Generator().manual_seed(1), 0.2, 20.0)
    again = augment(depth, torch.Generator().manual_seed(1), 0.2, 20.0)
    other = augment(depth, torch.Generator().manual_seed(2), 0.2, 20.0)
    assert first.shape == depth.shape and first.dtype == depth.dtype
    assert first.min() >= 0.2 and first.max() <= 20.0
    assert torch.equal(first, again) and not torch.equal(first, other)
    assert not torch.equal(first, depth)


@pytest.mark.parametrize("name", OPERATIONS)
def test_each_operation_keeps_the_stack_consistent(name):
    depth = depth_batch(size=4)
    stack_of_copies = depth[:, :1].repeat(1, 4, 1, 1)  # four identical frames
    out = OPERATION_FUNCTIONS[name](stack_of_copies, torch.ones(4), torch.Generator().manual_seed(0))
    assert out.shape == stack_of_copies.shape and out.dtype == stack_of_copies.dtype
    if name != "noise":  # geometric operations move every frame of a stack alike
        assert torch.allclose(out[:, 0], out[:, 3])
    assert not torch.allclose(out, stack_of_copies)
    identity = OPERATION_FUNCTIONS[name](depth, torch.zeros(4), torch.Generator().manual_seed(0))
    assert torch.allclose(identity, depth, atol=1e-3)  # magnitude 0 does nothing (up to resampling)


def test_cutout_reads_the_maximum_depth():
    depth = depth_batch(size=8)
    out = cutout(depth, torch.ones(8), torch.Generator().manual_seed(3), 20.0)
    changed = out != depth
    assert changed.any() and torch.all(out[changed] == 20.0)


def test_drac_terms_vanish_for_the_identity_augmentation():
    torch.manual_seed(0)
    agent = SACAgent(method_config("drac"), SPEC)
    agent.augmentation = lambda depth: depth.clone()
    g = torch.Generator().manual_seed(0)
    batch = {"depth": depth_batch(8), "next_depth": depth_batch(8, seed=1),
             "goal": torch.randn(8, 3, generator=g), "velocity": torch.randn(8, 3, generator=g),
             "action": torch.rand(8, 3, generator=g) * 2 - 1, "reward": torch.randn(8, 1, generator=g),
             "not_done": torch.ones(8, 1), "next_goal": torch.randn(8, 3, generator=g),
             "next_velocity": torch.randn(8, 3, generator=g)}
    losses = agent.update(batch, 0)
    assert losses["drac_critic"] == pytest.approx(0.0, abs=1e-10)
    assert losses["drac_actor"] == pytest.approx(0.0, abs=1e-10)
    agent.augmentation = lambda depth: depth.flip(-1)
    losses = agent.update(batch, 2)
    assert losses["drac_critic"] > 0 and losses["drac_actor"] > 0


def test_gaussian_kl_matches_the_closed_form():
    mu_p, log_std_p = torch.tensor([[0.0, 1.0]]), torch.tensor([[0.0, -0.5]])
    mu_q, log_std_q = torch.tensor([[1.0, 1.0]]), torch.tensor([[0.0, 0.0]])
    # dim 0: (1 + 1) / 2 - 0.5 = 0.5; dim 1: 0.5 + e^-1 / 2 - 0.5
    assert gaussian_kl(mu_p, log_std_p, mu_q, log_std_q).item() == pytest.approx(0.5 + 0.5 + torch.e ** -1 / 2 - 0.5)
    assert gaussian_kl(mu_p, log_std_p, mu_p, log_std_p).item() == 0.0


def test_se_encoder_shape_sharing_and_critic_updates():
    encoder = SEEncoder(SPEC, reduction=8)
    assert encoder(depth_batch(3)).shape == (3, SPEC.feature_dim)
    assert encoder.excitations[0].squeeze.out_features == 4  # 32 filters / 8
    torch.manual_seed(0)
    agent = SACAgent(method_config("se"), SPEC)
    assert isinstance(agent.encoder, SEEncoder) and isinstance(agent.actor_encoder, SEEncoder)
    assert all(a is b for a, b in zip(agent.actor_encoder.excitations.parameters(),
                                      agent.encoder.excitations.parameters()))
    before = [p.detach().clone() for p in agent.encoder.excitations.parameters()]
    g = torch.Generator().manual_seed(0)
    batch = {"depth": depth_batch(8), "next_depth": depth_batch(8, seed=1), "goal": torch.randn(8, 3, generator=g),
             "velocity": torch.randn(8, 3, generator=g), "action": torch.rand(8, 3, generator=g) * 2 - 1,
             "reward": torch.randn(8, 1, generator=g), "not_done": torch.ones(8, 1),
             "next_goal": torch.randn(8, 3, generator=g), "next_velocity": torch.randn(8, 3, generator=g)}
    agent.update_actor_and_alpha(batch)  # the actor never moves the shared trunk
    assert all(torch.equal(b, p) for b, p in zip(before, agent.encoder.excitations.parameters()))
    agent.update_critic(batch)
    assert all(not torch.equal(b, p) for b, p in zip(before, agent.encoder.excitations.parameters()))


def test_method_and_mode_must_agree(tmp_path):
    assert build(FinetuneConfig, "smoke", method="drac").mode_name == "scratch"
    assert build(FinetuneConfig, "smoke", encoder_mode="scratch").method_name == "rae"
    with pytest.raises(UserError, match="method 'se' is SAC\\+RAE-based"):
        build(FinetuneConfig, "smoke", method="se", encoder_mode="frozen", encoder="x.pt")
    with pytest.raises(UserError, match="unknown method 'dropout'"):  # the method registry's check, as finetune starts
        finetune(build(FinetuneConfig, "smoke", method="dropout", out=str(tmp_path / "never")), show_progress=False)
    assert not (tmp_path / "never").exists()


@pytest.mark.slow
@pytest.mark.parametrize("method", ["rae", "autoaugment", "drac", "se"])
def test_smoke_run_per_method(method, tmp_path):
    out = tmp_path / method
    result = CliRunner().invoke(app, ["finetune", "--preset", "smoke", "--out", str(out), "--method", method,
                                      "--no-progress"])
    assert result.exit_code == 0, result.output
    policy = load_policy(out / "policy.pt", build(SimConfig, "smoke"))
    assert policy.method == method and policy.encoder_mode == "scratch"
    assert isinstance(policy.encoder, SEEncoder) == (method == "se")
    header = (out / "metrics.csv").read_text().splitlines()
    last = dict(zip(header[0].split(","), header[-1].split(",")))
    assert (last["drac_critic"] != "") == (method == "drac")


def test_online_crl_reads_the_encoders_pretraining_loss():
    """One home for the CRL weights: online-crl takes the loss form and weights the encoder was pretrained with."""
    from crl.config import LossConfig
    from crl.finetune.train import resolve
    from crl.nets import EncoderMetadata
    from crl.pretrain.loss_forms import AUTHORS_WEIGHTS, LOSS_FORMS

    cfg = FinetuneConfig(encoder_mode="online-crl")
    pretrained = EncoderMetadata(objective="crl", loss={**vars(LossConfig(form="authors")), **AUTHORS_WEIGHTS})
    loss = resolve(cfg, pretrained).loss
    assert loss.form == "authors" and (loss.beta, loss.inv_weight, loss.decor_lambda) == (0.1, 1.0, 1e-3)
    fresh = resolve(cfg, EncoderMetadata()).loss  # no encoder: the default form with its own weights
    default = LossConfig().form
    assert fresh.form == default and fresh.inv_weight == LOSS_FORMS.get(default).weights["inv_weight"]
    set_here = LossConfig(form="normalised", beta=0.5)
    chosen = resolve(dataclasses.replace(cfg, loss=set_here), pretrained).loss  # set here: it wins
    assert chosen.form == "normalised" and chosen.beta == 0.5


def test_a_method_owns_its_settings_with_defaults_ranges_and_a_set_spelling(tmp_path):
    from crl.finetune.methods import DracSettings, SqueezeExcitationSettings, check_finetune, get_method

    assert get_method("drac").settings_of(method_config("drac")) == DracSettings(coef=0.1)
    assert get_method("rae").settings_of(method_config("rae")) is None
    cfg = build(FinetuneConfig, "smoke", method="se", sets=["method_settings.se.reduction=4"])
    assert get_method("se").settings_of(cfg) == SqueezeExcitationSettings(reduction=4)
    assert get_method("se").stored_settings(cfg) == {"se": {"reduction": 4}}
    agent = SACAgent(cfg, SPEC)
    assert agent.encoder.excitations[0].squeeze.out_features == 8  # 32 filters / 4
    assert SACAgent(method_config("drac"), SPEC).method_settings.coef == 0.1
    for sets, message in ((["method_settings.drac.coef=-1"], r"method_settings.drac.coef -1.0 is out of range"),
                          (["method_settings.se.reduction=64"], r"method_settings.se.reduction 64 is out of range"),
                          (["method_settings.se.ratio=4"], r"unknown setting 'method_settings.se.ratio'"),
                          (["method_settings.dropout.p=1"], r"unknown method 'dropout'"),
                          (["method_settings.rae.coef=1"], r"method 'rae' has no settings")):
        with pytest.raises(UserError, match=message):
            check_finetune(build(FinetuneConfig, "smoke", method="drac", sets=sets))


def test_a_policy_file_from_before_methods_owned_their_settings_loads(tmp_path):
    """Policy files stored drac_coef and se_reduction in their finetune config (and se_reduction beside it)."""
    from crl.finetune.methods import stored_finetune_config
    from crl.finetune.policy_file import save_policy

    cfg = build(FinetuneConfig, "smoke", method="se", sets=["method_settings.se.reduction=4"])
    agent = SACAgent(cfg, SPEC)
    path = save_policy(tmp_path / "policy.pt", agent, cfg)
    payload = torch.load(path, weights_only=True)
    old_config = {k: v for k, v in payload["finetune"].items() if k != "method_settings"}
    payload["finetune"] = {**old_config, "drac_coef": 0.1, "se_reduction": 4}
    payload["se_reduction"] = 4
    path.unlink()
    path.with_name("policy.pt.sha256").unlink()
    torch.save(payload, path)
    policy = load_policy(path)
    assert isinstance(policy.encoder, SEEncoder) and policy.encoder.reduction == 4
    depth = depth_batch(2)
    assert torch.equal(policy.encoder(depth), agent.actor_encoder.eval()(depth))
    # the run's own method keeps its former field; another method's unused value goes
    upgraded = stored_finetune_config({"method": "drac", "drac_coef": 0.5, "se_reduction": 8, "lr": 1e-3})
    assert upgraded == {"method": "drac", "lr": 1e-3, "method_settings": {"drac": {"coef": 0.5}}}


def test_a_registered_method_brings_its_own_settings(tmp_path):
    from dataclasses import dataclass

    from crl.finetune.methods import METHODS, FinetuneMethod, register_method

    @dataclass
    class DropSettings:
        rate: float = 0.25

    register_method(FinetuneMethod("drop", "SAC + RAE + drop", settings=DropSettings))
    try:
        cfg = build(FinetuneConfig, "smoke", method="drop", sets=["method_settings.drop.rate=0.5"])
        assert SACAgent(cfg, SPEC).method_settings == DropSettings(rate=0.5)
    finally:
        METHODS.unregister("drop")
