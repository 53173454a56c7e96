"""Every bad value is refused where it enters, naming the key and the value; nothing runs first."""

from __future__ import annotations

import pytest
import yaml

from crl.config import CollectConfig, EvaluateConfig, FinetuneConfig, PretrainConfig, ReproduceConfig, build
from crl.errors import UserError

NAN = float("nan")
CASES = [
    # (config class, YAML-like overrides, what the one-line message must hold)
    (CollectConfig, {"variants": 5}, "variants must be a list of text values, got 5"),
    (CollectConfig, {"sim": {"arena": 5}}, "sim.arena must be a list of 2 numbers, got 5"),
    (CollectConfig, {"sim": {"arena": [1, 2, 3]}}, "sim.arena must be a list of 2 numbers, got [1, 2, 3]"),
    (CollectConfig, {"sim": {"control_period": NAN}}, "sim.control_period nan is not a finite number"),
    (CollectConfig, {"sim": {"mass": 0}}, "sim.mass 0.0 is out of range"),
    (CollectConfig, {"sim": {"mass": -1}}, "sim.mass -1.0 is out of range"),
    (CollectConfig, {"sim": {"physics_hz": 1_000_000_000}}, "sim.physics_hz 1000000000 is out of range"),
    (CollectConfig, {"sim": {"physics_hz": 5000, "control_period": 5.0}}, "physics steps per control step"),
    (CollectConfig, {"sim": {"arena": [16, float("inf")]}}, "sim.arena (16.0, inf) is not a finite number"),
    (CollectConfig, {"seed": -1}, "seed -1 is not valid"),
    (CollectConfig, {"episodes": 100_000_000}, "episodes 100000000 is out of range; need 1..100000"),
    (CollectConfig, {"sim": {"num_uavs": 10_000}}, "sim.num_uavs 10000 is out of range"),
    (PretrainConfig, {"lr": NAN}, "lr nan is not a finite number"),
    (PretrainConfig, {"accelerator": "tpu"}, "unknown accelerator 'tpu'"),
    (PretrainConfig, {"devices": "0,x"}, "devices '0,x' is not valid"),
    (PretrainConfig, {"feature_dim": 100_000}, "feature_dim 100000 is out of range"),
    (PretrainConfig, {"seed": 2**40}, "seed 1099511627776 is out of range"),
    (FinetuneConfig, {"lr": NAN, "encoder_mode": "scratch"}, "lr nan is not a finite number"),
    (FinetuneConfig, {"replay_capacity": 1_000_000_000_000, "encoder_mode": "scratch"},
     "replay_capacity 1000000000000 is out of range"),
    (FinetuneConfig, {"gamma": NAN, "encoder_mode": "scratch"}, "gamma nan is not a finite number"),
    (EvaluateConfig, {"policies": ["scripted"], "uav_counts": [2, 500]}, "uav_counts [2, 500] is not valid"),
    (EvaluateConfig, {"policies": ["scripted"], "confidence": NAN}, "confidence nan is not a finite number"),
    (ReproduceConfig, {"eval_seeds": 5000}, "eval_seeds 5000 is out of range"),
]


@pytest.mark.parametrize("cls, overrides, message", CASES, ids=[m for _, _, m in CASES])
def test_a_bad_value_in_a_yaml_file_is_one_line_naming_key_and_value(cls, overrides, message, tmp_path):
    config_file = tmp_path / "bad.yaml"
    config_file.write_text(yaml.safe_dump(overrides))  # NaN and infinity as YAML writes them: .nan, .inf
    with pytest.raises(UserError) as error:
        build(cls, "smoke", config_file)
    assert message in str(error.value) and "\n" not in str(error.value)


def test_a_bad_flag_is_refused_the_same_way():
    """What ``--lr nan`` or ``--seed -1`` hand to ``build``."""
    with pytest.raises(UserError, match="lr nan is not a finite number"):
        build(PretrainConfig, "smoke", lr=NAN)
    with pytest.raises(UserError, match="seed -1 is out of range"):
        build(PretrainConfig, "smoke", seed=-1)


def test_a_yaml_file_that_is_not_utf8_is_one_line(tmp_path):
    path = tmp_path / "latin1.yaml"
    path.write_bytes("episodes: 3  # d\xe9j\xe0\n".encode("latin-1"))
    with pytest.raises(UserError, match="is not UTF-8 text"):
        build(CollectConfig, "smoke", path)


def test_gpu_indices_on_a_cpu_run_are_refused_before_training(smoke_dataset, tmp_path):
    import torch

    from crl.pretrain import pretrain

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA devices")
    cfg = build(PretrainConfig, "smoke", data=str(smoke_dataset), out=str(tmp_path / "run"), devices="0,1")
    with pytest.raises(UserError, match="devices '0,1' names GPU indices but this run trains on the CPU"):
        pretrain(cfg)
    assert not (tmp_path / "run").exists()


def test_probe_refuses_zero_samples(smoke_encoder, smoke_dataset, tmp_path):
    from crl.pretrain import probe

    with pytest.raises(UserError, match="max_samples 0 is not valid"):
        probe(smoke_encoder, smoke_dataset, tmp_path, max_samples=0)
