"""docs/extending.md as tests: each walkthrough registers a new plug-in from this file and runs it at smoke.

Every test removes what it registered, so the rest of the session sees only the built-ins.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from crl.collect import collect
from crl.config import CollectConfig, EvaluateConfig, FinetuneConfig, PretrainConfig, SimConfig, build
from crl.errors import UserError
from crl.evaluate import evaluate
from crl.evaluate.suites import SUITES, Scenario, register_suite, suite_scenarios
from crl.finetune import finetune
from crl.finetune.algorithms import ALGORITHMS, TrainingAlgorithm, register_algorithm
from crl.finetune.augment import shift
from crl.finetune.dagger import imitation_loss
from crl.finetune.methods import METHODS, FinetuneMethod, register_method
from crl.finetune.run_log import loss_columns
from crl.nets import read_encoder_file
from crl.policy_source import make_policy
from crl.pretrain import pretrain
from crl.pretrain.losses import LOSS_TERMS, LossInputs, register_term
from crl.pretrain.objectives import OBJECTIVES, Objective, register_objective
from crl.registry import Registry
from crl.sim import MultiUAVEnv
from crl.sim.oracle import OraclePolicy
from crl.sim.shapes import SHAPES, Shape, register_shape
from crl.sim.weather import WEATHERS, _blobs, register_weather
from crl.sim.world import sample_scene

pytestmark = pytest.mark.slow


# ---------------------------------------------------------------- an objective (and a loss term)
def variance_hinge(inputs: LossInputs) -> torch.Tensor:
    """VICReg's variance term: each feature's std over the batch pushed up to 1, per view."""
    std = inputs.features.std(dim=0) + 1e-4  # [V, d]
    return torch.relu(1.0 - std).mean()


@pytest.fixture
def variance_objective():
    register_term("variance", weight=1.0, causal=True)(variance_hinge)
    register_objective(Objective("rae-variance", ("rec", "latent", "variance"), label="RAE + variance"))
    yield "rae-variance"
    OBJECTIVES.unregister("rae-variance")
    LOSS_TERMS.unregister("variance")


def test_a_new_objective_with_a_new_term_pretrains(variance_objective, smoke_dataset, tmp_path):
    cfg = build(PretrainConfig, "smoke", data=str(smoke_dataset), out=str(tmp_path / "run"),
                objective=variance_objective, max_steps=2)
    result = pretrain(cfg)
    assert read_encoder_file(result.encoder_path).metadata.objective == variance_objective
    logged = next((tmp_path / "run" / "logs").rglob("metrics.csv"))
    header = logged.read_text().splitlines()[0].split(",")
    assert "train/variance" in header and "train/rec" in header  # every registered term is logged
    assert "variance" in loss_columns()  # ... and finetune's metrics.csv has a column for it


def test_an_unregistered_objective_is_one_line_error(smoke_dataset, tmp_path):
    cfg = build(PretrainConfig, "smoke", data=str(smoke_dataset), out=str(tmp_path / "run"), objective="vicreg")
    with pytest.raises(UserError, match="unknown objective 'vicreg'; choose one of: crl, rae, rae-flown, inv, decor"):
        pretrain(cfg)


# ---------------------------------------------------------------- a shape
def test_a_new_shape_is_collected_and_changes_no_mixed_scene(tmp_path):
    mixed = build(SimConfig, "smoke", shape="mixed", num_obstacles=6)
    before = sample_scene(mixed, np.random.default_rng([5, 0])).obstacle_shapes

    @register_shape("octahedron")
    class Octahedron(Shape):
        def mesh(self):
            h = self.size / 2
            vertices = np.array([[h, 0, 0], [-h, 0, 0], [0, h, 0], [0, -h, 0], [0, 0, h], [0, 0, -h]])
            faces = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
            return vertices, faces

    try:
        assert sample_scene(mixed, np.random.default_rng([5, 0])).obstacle_shapes == before
        shape = Octahedron(1.0)
        assert shape.distance(np.zeros((1, 3)))[0] == pytest.approx(-0.5 / np.sqrt(3))
        assert shape.bounding_radius == pytest.approx(0.5)
        out = tmp_path / "data"
        collect(build(CollectConfig, "smoke", out=str(out), variants="cube,octahedron"), show_progress=False)
        with h5py.File(next((out / "shards").glob("*.h5"))) as shard:
            stored = {name.decode() for name in shard["episodes/obstacle_shape"][()].ravel()}
            depth = shard["depth"][()]
        assert stored == {"cube", "octahedron"}
        assert (depth[:, 0] != depth[:, 1]).any()  # the variant renders another obstacle
        with MultiUAVEnv(build(SimConfig, "smoke", shape="octahedron")) as env:
            env.reset(seed=1)
            assert set(env.scene.obstacle_shapes) == {"octahedron"}
        assert "octahedron" in [s.name for s in suite_scenarios("shapes")]  # table 5 gains a row
    finally:
        SHAPES.unregister("octahedron")


def test_shape_names_must_fit_the_dataset():
    with pytest.raises(ValueError, match="16 bytes"):
        register_shape("rhombicuboctahedron")(Shape)
    with pytest.raises(ValueError, match="scene variant"):
        register_shape("mixed")(Shape)
    assert "rhombicuboctahedron" not in SHAPES


# ---------------------------------------------------------------- a suite
@pytest.fixture
def fog_density():
    @register_suite("fog-density", "Fog of rising density, cube obstacles", "Fog intensity")
    def fog_density_suite(**counts):
        return [Scenario("fog-density", f"fog-{level}", f"{level:.1f}", None,
                         {"shape": "cube", "weather": "fog", "weather_intensity": level})
                for level in (0.2, 0.8)]

    yield "fog-density"
    SUITES.unregister("fog-density")


def test_a_new_suite_is_evaluated_and_tabled(fog_density, tmp_path):
    cfg = build(EvaluateConfig, "smoke", suite=fog_density, policies=["scripted", "random"], episodes=1,
                out=str(tmp_path / "eval"), plots=False)
    result = evaluate(cfg, show_progress=False)
    assert [s["name"] for s in result.metrics["scenarios"]] == ["fog-0.2", "fog-0.8"]
    table = (tmp_path / "eval" / "table.md").read_text()
    assert "Fog of rising density, cube obstacles" in table and "| Fog intensity |" in table
    with open(tmp_path / "eval" / "trials.csv", newline="") as f:
        assert {row["weather"] for row in csv.DictReader(f)} == {"fog"}


# ---------------------------------------------------------------- a finetune method
def shift_observations(agent, batch: dict) -> dict:
    """DrQ-style: train on shifted observations (the autoaugment pipeline's shift alone)."""
    full = torch.ones(len(batch["depth"]), device=batch["depth"].device)  # magnitude 1 for every sample
    return {**batch, "depth": shift(batch["depth"], full, agent.augment_generator),
            "next_depth": shift(batch["next_depth"], full, agent.augment_generator)}


@pytest.fixture
def shift_method():
    register_method(FinetuneMethod("shift", "SAC + RAE + shift", augments=True, prepare_batch=shift_observations))
    yield "shift"
    METHODS.unregister("shift")


def test_a_new_finetune_method_trains_and_its_policy_flies(shift_method, tmp_path):
    out = tmp_path / "run"
    cfg = build(FinetuneConfig, "smoke", out=str(out), method=shift_method)
    assert cfg.mode_name == "scratch"  # every method but crl trains its encoder from scratch
    result = finetune(cfg, show_progress=False)
    assert result.updates > 0
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert rows[-1]["rec"] != "" and rows[-1]["critic"] != ""
    policy = make_policy(str(result.policy_path), cfg.sim)
    assert policy.method == shift_method
    ours = evaluate(build(EvaluateConfig, "smoke", suite="cuboids", policies=[f"shift={result.policy_path}"],
                          episodes=1, out=str(tmp_path / "eval"), plots=False), show_progress=False)
    assert ours.labels == ["shift"]
    assert "SAC + RAE + shift" in (tmp_path / "eval" / "table.md").read_text()  # the report reads its label
    assert json.loads((tmp_path / "eval" / "metrics.json").read_text())["labels"] == ["shift"]


# ---------------------------------------------------------------- a training algorithm
def oracle_flies(runner, reset_seed, warmup):
    """Behaviour cloning: the oracle flies every step; its labels (the stored actions) fill the buffer."""
    runner.teacher = runner.teacher or OraclePolicy(runner.cfg.sim)
    return runner.rollout.run(reset_seed, teacher=runner.teacher, teacher_share=1.0, mixing=runner.random_actions)


def regress_on_labels(runner, batch, step):
    actor = runner.agent.actor
    mean, _, _, _ = actor(batch["features"], batch["goal"], batch["velocity"], compute_pi=False, compute_log_pi=False)
    loss = imitation_loss(mean, batch["action"])
    optimizer = runner.agent.optimizers["actor"]
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    return {"bc_loss": float(loss.detach())}


@pytest.fixture
def bc_algorithm():
    register_algorithm(TrainingAlgorithm("bc", "behaviour cloning", fly=oracle_flies, update=regress_on_labels,
                                         frozen_only=True, keeps_replay=True, log_columns=("bc_loss",)))
    yield "bc"
    ALGORITHMS.unregister("bc")


def test_a_new_training_algorithm_trains_and_its_policy_flies(bc_algorithm, tmp_path):
    cfg = build(FinetuneConfig, "smoke", out=str(tmp_path / "run"), encoder="random", encoder_mode="frozen",
                algorithm=bc_algorithm, updates_per_episode=3)
    result = finetune(cfg, show_progress=False)
    rows = list(csv.DictReader((tmp_path / "run" / "metrics.csv").open()))
    assert rows[-1]["bc_loss"] != "" and make_policy(str(result.policy_path), cfg.sim).algorithm == "bc"
    ours = evaluate(build(EvaluateConfig, "smoke", suite="cuboids", policies=[f"bc={result.policy_path}"],
                          episodes=1, out=str(tmp_path / "eval"), plots=False), show_progress=False)
    trials = list(csv.DictReader((tmp_path / "eval" / "trials.csv").open()))
    assert ours.labels == ["bc"] and {row["algorithm"] for row in trials} == {"bc"}


# ---------------------------------------------------------------- the registry itself
def test_registry_refuses_a_second_registration_and_lists_choices():
    things: Registry[int] = Registry("thing")
    things.register("one", 1)
    with pytest.raises(ValueError, match="registered already"):
        things.register("one", 2)
    things.register("one", 3, replace=True)
    assert things.get("one") == 3 and things.names() == ("one",)
    with pytest.raises(UserError, match="unknown thing 'two'; choose one of: one"):
        things.get("two")
    with pytest.raises(ValueError, match="without commas"):
        things.register("a,b", 4)


def test_entry_point_plugins_are_loaded_once(monkeypatch):
    """A package's ``crl.plugins`` entry point is imported by the CLI and each worker, once."""
    from crl import plugins

    loaded = []

    class Point:
        name = "fake-octahedron"

        def load(self):
            loaded.append(self.name)

    monkeypatch.setattr(plugins, "entry_points", lambda group: [Point()] if group == plugins.GROUP else [])
    monkeypatch.setattr(plugins, "_loaded", set())
    assert plugins.load_plugins() == ["fake-octahedron"]
    assert plugins.load_plugins() == [] and loaded == ["fake-octahedron"]


# ---------------------------------------------------------------- a weather model (docs/extending.md)
@pytest.fixture
def hail():
    @register_weather("hail")
    def hail_model(rng, shape, intensity, noise) -> None:
        # Hailstones: dense near blobs, and the returns they hide read as the far limit.
        noise["particles"] = _blobs(rng, shape, density=0.05 * intensity, near=0.3, far=2.0)
        noise["dropout_u"] = rng.random(shape, dtype=np.float32)
        noise["dropout_scale"] = np.float32(0.3 * intensity)

    yield "hail"
    WEATHERS.unregister("hail")


def test_a_new_weather_corrupts_every_variant_and_gains_a_weather_row(hail, tmp_path):
    names = [s.name for s in suite_scenarios("weather")]
    assert names[-1] == "hail" and not next(s for s in suite_scenarios("weather") if s.name == "hail").seen
    views = {}
    for weather in ("clear", "hail"):
        env = MultiUAVEnv(SimConfig(num_uavs=2, num_obstacles=2, image_size=32, weather=weather,
                                    weather_intensity=1.0))
        try:
            env.reset(seed=3)
            views[weather] = env.render_variants(["cube", "none"])
        finally:
            env.close()
    assert all((views["hail"][v] != views["clear"][v]).mean() > 0.01 for v in range(2))  # every variant corrupted
    cfg = build(EvaluateConfig, "smoke", suite="weather", policies=["scripted"], episodes=1,
                out=str(tmp_path / "eval"), plots=False)
    result = evaluate(cfg, show_progress=False)
    assert "hail" in [s["name"] for s in result.metrics["scenarios"]]
    assert "| Hail |" in (tmp_path / "eval" / "table.md").read_text()


def test_a_suite_naming_an_unregistered_weather_fails_before_any_episode(tmp_path):
    @register_suite("hail", "Hail", "Hail")
    def hail(**counts):
        return [Scenario("hail", "hail", "Hail", None, {"weather": "hail"})]

    try:
        cfg = build(EvaluateConfig, "smoke", suite="hail", policies=["scripted"], out=str(tmp_path / "eval"))
        with pytest.raises(UserError, match="unknown weather 'hail'"):
            evaluate(cfg, show_progress=False)
        assert not (tmp_path / "eval").exists()
    finally:
        SUITES.unregister("hail")


OWN_ENCODER = f"{Path(__file__).parents[1] / 'examples' / 'own_encoder.py'}:small_cnn"
"""docs/extending.md's worked example: a researcher's conv net in a file outside the package."""


def test_an_encoder_of_your_own_is_probed_finetuned_and_evaluated(smoke_dataset, tmp_path, crl_in_process):
    probed = crl_in_process("probe", OWN_ENCODER, str(smoke_dataset), "--out", str(tmp_path / "probe"))
    assert probed.returncode == 0, probed.stderr
    probe = json.loads((tmp_path / "probe" / "probe.json").read_text())
    assert probe["encoder"] == OWN_ENCODER and 0 <= probe["shape_probe_accuracy"] <= 1
    trained = crl_in_process("finetune", "--preset", "smoke", "--encoder", OWN_ENCODER, "--encoder-mode", "frozen",
                             "--out", str(tmp_path / "own"), "--quiet")
    assert trained.returncode == 0, trained.stderr
    payload = torch.load(tmp_path / "own" / "policy.pt", weights_only=True)
    assert payload["encoder_factory"] == OWN_ENCODER and payload["spec"]["feature_dim"] == 32  # its own width
    flown = crl_in_process("evaluate", "--preset", "smoke", "--policy", f"own={tmp_path / 'own' / 'policy.pt'}",
                           "--episodes", "2", "--seeds", "1", "--out", str(tmp_path / "eval"), "--quiet")
    assert flown.returncode == 0, flown.stderr
    with open(tmp_path / "eval" / "trials.csv", newline="") as handle:
        assert {row["policy"] for row in csv.DictReader(handle)} == {"own"}


def test_an_encoder_of_your_own_is_pretrained_with_an_objective_and_then_used_like_crls(smoke_dataset, tmp_path,
                                                                                       crl_in_process):
    """Issue 33: crl pretrain trains a researcher's module (crl's decoder on its features); its encoder.pt records
    the factory, so probe, finetune (frozen, slow, online-crl), evaluate and a resumed pretrain take it as crl's."""
    pre = tmp_path / "pre"
    pretrained = crl_in_process("pretrain", str(smoke_dataset), "--preset", "smoke", "--encoder", OWN_ENCODER,
                                "--objective", "crl", "--out", str(pre), "--max-steps", "2", "--quiet")
    assert pretrained.returncode == 0, pretrained.stderr
    from crl.nets import read_encoder_file

    loaded = read_encoder_file(pre / "encoder.pt")
    assert loaded.metadata.factory == OWN_ENCODER and type(loaded.encoder).__name__ == "SmallCNN"
    assert loaded.spec.feature_dim == 32 and loaded.decoder is not None
    checkpoint = torch.load(pre / "checkpoints" / "last.ckpt", weights_only=False)  # Lightning's own file
    assert checkpoint["hyper_parameters"]["encoder_factory"] == OWN_ENCODER  # a resume rebuilds the same module
    resumed = crl_in_process("pretrain", str(smoke_dataset), "--preset", "smoke", "--encoder", OWN_ENCODER,
                             "--objective", "crl", "--out", str(pre), "--max-steps", "3", "--max-epochs", "9",
                             "--resume", "last", "-q")
    assert resumed.returncode == 0, resumed.stderr
    assert read_encoder_file(pre / "encoder.pt").metadata.global_step == 3
    assert crl_in_process("probe", str(pre / "encoder.pt"), str(smoke_dataset), "--out",
                          str(tmp_path / "probe")).returncode == 0
    trained = crl_in_process("finetune", "--preset", "smoke", "--encoder", str(pre / "encoder.pt"), "--encoder-mode",
                             "frozen", "--out", str(tmp_path / "own"), "--quiet")
    assert trained.returncode == 0, trained.stderr
    payload = torch.load(tmp_path / "own" / "policy.pt", weights_only=True)
    assert payload["encoder_factory"] == OWN_ENCODER
    resumed_weights = read_encoder_file(pre / "encoder.pt").encoder.state_dict()
    assert all(torch.equal(payload["encoder"][k], v) for k, v in resumed_weights.items())  # frozen: as pretrained
    flown = crl_in_process("evaluate", "--preset", "smoke", "--policy", f"own={tmp_path / 'own' / 'policy.pt'}",
                           "--episodes", "1", "--seeds", "1", "--out", str(tmp_path / "eval"), "--quiet")
    assert flown.returncode == 0, flown.stderr
    for mode in ("slow", "online-crl"):  # SAC trains the module too: the actor reads it detached
        tuned = crl_in_process("finetune", "--preset", "smoke", "--encoder", str(pre / "encoder.pt"),
                               "--encoder-mode", mode, "--out", str(tmp_path / mode), "--quiet")
        assert tuned.returncode == 0, tuned.stderr
        payload = torch.load(tmp_path / mode / "policy.pt", weights_only=True)
        assert payload["encoder_factory"] == OWN_ENCODER
        assert not all(torch.equal(payload["encoder"][k], v) for k, v in resumed_weights.items())
    flown = crl_in_process("evaluate", "--preset", "smoke", "--policy", f"slow={tmp_path / 'slow'}:best",
                           "--episodes", "1", "--seeds", "1", "--out", str(tmp_path / "eval-slow"), "--quiet")
    assert flown.returncode == 0, flown.stderr


@pytest.mark.parametrize("factory, said", [
    ("fixed84", "does not take depth of shape [2, 4, 32, 32]"),
    ("not_a_module", "returned a int, not a torch.nn.Module"),
    ("absent", "has no function 'absent'"),
])
def test_an_encoder_of_your_own_that_does_not_fit_is_one_line_exit_2(smoke_dataset, tmp_path, crl_in_process,
                                                                        factory, said):
    (tmp_path / "mine.py").write_text("from torch import nn\n\n"
                                      "def fixed84():\n"
                                      "    return nn.Sequential(nn.Flatten(), nn.Linear(4 * 84 * 84, 8))\n\n"
                                      "def not_a_module():\n    return 3\n")
    source = f"{tmp_path / 'mine.py'}:{factory}"
    for args in (("probe", source, str(smoke_dataset), "--out", str(tmp_path / "probe")),
                 ("finetune", "--preset", "smoke", "--encoder", source, "--out", str(tmp_path / "own")),
                 ("pretrain", str(smoke_dataset), "--preset", "smoke", "--encoder", source, "--out",
                  str(tmp_path / "pre"))):
        result = crl_in_process(*args)
        assert result.returncode == 2 and said in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "own").exists() and not (tmp_path / "probe" / "probe.json").exists()
    assert not (tmp_path / "pre" / "encoder.pt").exists()


def test_a_suite_s_registry_attributes_decide_its_report_sections_and_plan():
    """The report and the plan read what a suite is for from its registration, not from a list of names."""
    from crl.config import ReproduceConfig, build
    from crl.evaluate.suites import SUITES, register_suite
    from crl.reproduce import plan

    assert [s for s in SUITES.names() if SUITES.get(s).ablation] == ["cuboids"]
    assert [s for s in SUITES.names() if SUITES.get(s).unseen_question] == ["shapes"]
    assert {s for s in SUITES.names() if "scalability" in SUITES.get(s).figures} == {"scale-uavs", "scale-obstacles"}

    @register_suite("more-cuboids", "More cuboids (an ablation of one's own)", "Scene", ablation=True)
    def more_cuboids(**counts):
        return SUITES.get("cuboids").scenarios(**counts)

    try:
        stages = plan(build(ReproduceConfig, "smoke", out="/tmp/unused", suites=["cuboids", "more-cuboids"]))
        flown = {s.config.suite: [p if isinstance(p, str) else p.label for p in s.config.policies]
                 for s in stages if s.kind == "evaluate"}
        assert flown["more-cuboids"] == flown["cuboids"] and "scripted" in flown["more-cuboids"]
    finally:
        SUITES.unregister("more-cuboids")


@pytest.mark.slow
def test_an_encoder_of_your_own_is_an_arm_of_a_study(tmp_path, crl_in_process):
    """The worked example's last step: the same encoder beside SAC + RAE in a smoke study, compared in REPORT.md."""
    out = tmp_path / "study"
    args = ("reproduce", "--preset", "smoke", "--objectives", "rae-flown", "--suites", "generalisation",
            "--set", "baselines=[]", "--set", "anchors=false", "--encoder", f"own={OWN_ENCODER}", "--out", str(out))
    result = crl_in_process(*args)
    assert result.returncode == 0, result.stderr
    payload = torch.load(out / "finetune" / "own-frozen-f0" / "policy.pt", weights_only=True)
    assert payload["encoder_factory"] == OWN_ENCODER and payload["encoder_mode"] == "frozen"
    with open(out / "eval" / "generalisation" / "trials.csv", newline="") as handle:
        own = [row for row in csv.DictReader(handle) if row["policy"] == "own-frozen"]
    assert own and {(r["arm"], r["objective"], r["pretrain_seed"], r["finetune_seed"]) for r in own} == {
        ("own-frozen", "own", "", "0")}
    report = (out / "REPORT.md").read_text()
    assert "## Encoders of your own against SAC + RAE" in report and "| `own-frozen` | 1 |" in report
    for bad, said in ((f"random={OWN_ENCODER}", "is an objective, a baseline or an anchor"),
                      ("own=not-a-factory", "is not valid; give NAME=module:function")):
        refused = crl_in_process(*args[:-2], "--encoder", bad, "--out", str(tmp_path / "other"), "--dry-run")
        assert refused.returncode == 2 and said in refused.stderr and len(refused.stderr.strip().splitlines()) == 1


WIDE_ENCODER = """
import torch
from torch import nn


def wide(features=8, scale=20.0):
    torch.manual_seed(1)
    return nn.Sequential(nn.Conv2d(4, 4, 3, stride=4), nn.AdaptiveAvgPool2d(2), nn.Flatten(), nn.Linear(16, features),
                         nn.Tanh())
"""


def test_an_encoder_of_your_own_takes_keyword_arguments_weights_and_an_entry_point(smoke_dataset, tmp_path,
                                                                                      crl_in_process, monkeypatch):
    """``file.py:function(features=16, weights='w.pt')``: the factory's arguments, then crl loads the weights; the
    policy file keeps the weights it trained on, so evaluate needs neither the file nor the weights' path again."""
    import importlib.metadata

    from crl.external_encoders import ENTRY_POINTS, build, canonical

    (tmp_path / "mine.py").write_text(WIDE_ENCODER)
    trained = build(f"{tmp_path / 'mine.py'}:wide(features=16)", 4, 32).module
    with torch.no_grad():
        for parameter in trained.parameters():
            parameter.add_(1.0)  # weights the factory alone does not give
    torch.save(trained.state_dict(), tmp_path / "w.pt")
    monkeypatch.chdir(tmp_path)
    source = "mine.py:wide(features=16, weights='w.pt')"
    built = build(source, 4, 32)
    assert built.feature_dim == 16 and all(torch.equal(a, b) for a, b in zip(
        built.module.state_dict().values(), trained.state_dict().values()))
    assert canonical(source) == f"{tmp_path / 'mine.py'}:wide(features=16, weights={str(tmp_path / 'w.pt')!r})"
    result = crl_in_process("finetune", "--preset", "smoke", "--encoder", source, "--encoder-mode", "frozen",
                            "--out", str(tmp_path / "own"), "--quiet")
    assert result.returncode == 0, result.stderr
    (tmp_path / "w.pt").unlink()  # the policy file has the weights: evaluate does not read them again
    flown = crl_in_process("evaluate", "--preset", "smoke", "--policy", f"own={tmp_path / 'own' / 'policy.pt'}",
                           "--episodes", "1", "--seeds", "1", "--set", "plots=false", "--out", str(tmp_path / "eval"),
                           "--quiet")
    assert flown.returncode == 0, flown.stderr
    for bad, said in (("mine.py:wide(16)", "must be keywords with literal values"),
                      ("mine.py:wide(features=16, weights='absent.pt')", "do not load into the module"),
                      ("entry:nobody",
                       f"no installed package declares 'nobody' in the entry-point group {ENTRY_POINTS!r}")):
        refused = crl_in_process("probe", bad, str(smoke_dataset), "--out", str(tmp_path / "probe"))
        assert refused.returncode == 2 and said in refused.stderr and len(refused.stderr.strip().splitlines()) == 1
    point = importlib.metadata.EntryPoint("theirs", "mine_package:wide", ENTRY_POINTS)
    monkeypatch.setattr(importlib.metadata, "entry_points", lambda group=None: [point] if group == ENTRY_POINTS else [])
    monkeypatch.syspath_prepend(str(tmp_path / "pkg"))
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "mine_package.py").write_text(WIDE_ENCODER)
    assert canonical("entry:theirs(features=4)") == "mine_package:wide(features=4)"
    assert build("entry:theirs(features=4)", 4, 32).feature_dim == 4
