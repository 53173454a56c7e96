"""Each config field's role (machine, run, resume-safe, input, arm, or the default: it decides the result) and the
one ``differences()`` that resume checks, dataset fingerprints and a study's reductions read it through."""

import dataclasses
import hashlib
import importlib
import json
import pkgutil

import pytest

import crl.config
from crl.config import (
    RESULT,
    RESUME_MAY_CHANGE,
    ROLES,
    CollectConfig,
    FinetuneConfig,
    PretrainConfig,
    ReproduceConfig,
    build,
    differences,
    role_of,
    to_dict,
    without_roles,
)
from crl.config.checks import Above
from crl.config.roles import REPRODUCE_NEVER_LISTS, settings_set_by
from crl.data.manifest import data_settings, fingerprint, setting_differences
from crl.errors import UserError
from crl.finetune.checkpoints import check_resumable
from crl.run_files import CONFIG_YAML


def finetune_config(check: bool = True, **settings) -> FinetuneConfig:
    """A smoke SAC+RAE config (it needs no encoder file); ``check=False`` lets a test give an encoder too."""
    return build(FinetuneConfig, "smoke", check=check, method="rae", **settings)


def config_classes() -> list[type]:
    """Every dataclass the config package defines, found by walking its modules (a new config is covered)."""
    found = {}
    for module in pkgutil.iter_modules(crl.config.__path__):
        loaded = importlib.import_module(f"crl.config.{module.name}")
        for value in vars(loaded).values():
            if dataclasses.is_dataclass(value) and isinstance(value, type) and value.__module__ == loaded.__name__:
                found[value.__name__] = value
    return list(found.values())


def test_every_config_field_declares_a_role_of_the_closed_vocabulary():
    classes = config_classes()
    assert {"CollectConfig", "PretrainConfig", "FinetuneConfig", "EvaluateConfig", "ReproduceConfig", "SimConfig",
            "LossConfig"} <= {cls.__name__ for cls in classes}
    for cls in classes:
        for f in dataclasses.fields(cls):
            assert role_of(cls, f.name) in set(ROLES) | {RESULT}, f"{cls.__name__}.{f.name}"
            assert set(f.metadata) <= {"role", "absent_means", "sets", "range", "flag"}, \
                f"{cls.__name__}.{f.name}: {dict(f.metadata)}"


def test_a_role_outside_the_vocabulary_is_refused():
    @dataclasses.dataclass
    class Fast:
        speed: int = dataclasses.field(default=1, metadata={"role": "fast"})

    with pytest.raises(ValueError, match="Fast.speed declares role 'fast'"):
        role_of(Fast, "speed")
    assert role_of(Fast, "retired") == RESULT and role_of(None, "anything") == RESULT


def test_the_roles_reproduce_what_each_stage_lets_change():
    """The settings a resumed run may change and those a dataset ignores are the lists they replaced."""
    def may_change(cls):
        return {f.name for f in dataclasses.fields(cls) if role_of(cls, f.name) in RESUME_MAY_CHANGE}

    assert may_change(PretrainConfig) == {"resume", "max_epochs", "max_steps", "num_workers", "accelerator", "devices",
                                          "num_nodes", "strategy", "out"}
    assert may_change(FinetuneConfig) == {"episodes", "resume", "device", "torch_threads", "checkpoint_every",
                                          "save_replay", "eval_every", "eval_episodes", "out"}
    assert may_change(CollectConfig) == {"out", "workers", "backend", "ray_address", "overwrite", "episodes"}
    assert {f.name for f in dataclasses.fields(CollectConfig)} - set(data_settings(to_dict(CollectConfig()))) == {
        "out", "workers", "backend", "ray_address", "overwrite"}


@pytest.mark.parametrize("preset", ["smoke", "paper"])
def test_the_dataset_fingerprint_is_the_one_existing_datasets_hold(preset):
    config = to_dict(build(CollectConfig, preset, workers=3, backend="ray", out="elsewhere", episodes=7))
    before = {k: v for k, v in config.items() if k not in ("out", "workers", "backend", "ray_address", "overwrite",
                                                           "episodes")}  # the rule before roles, spelt out
    assert fingerprint(config) == hashlib.sha256(json.dumps(before, sort_keys=True).encode()).hexdigest()
    assert fingerprint(config) == fingerprint(to_dict(build(CollectConfig, preset)))
    assert fingerprint({**config, "retired_setting": 1}) != fingerprint(config)  # a stored setting still counts


def test_differences_on_each_kind_of_setting():
    old = to_dict(finetune_config())
    new = to_dict(finetune_config(check=False, device="cpu", out="runs/b", episodes=9, encoder="e.pt", seed=4,
                        lr=0.5, **{"sim.num_uavs": 3, "sim.seed": 2, "method_settings.drac.coef": 0.3}))
    every = differences(old, new, cls=FinetuneConfig)
    assert list(every) == ["sim.num_uavs", "sim.seed", "out", "encoder", "method_settings.drac", "episodes", "lr",
                           "device", "seed"]  # new's field order, nested settings by dotted path
    assert every["sim.num_uavs"] == (2, 3) and every["method_settings.drac"] == (None, {"coef": 0.3})
    assert list(differences(old, new, ("machine",), FinetuneConfig)) == [k for k in every if k != "device"]
    assert "out" not in differences(old, new, ("run",), FinetuneConfig)
    assert "episodes" not in differences(old, new, ("resume-safe",), FinetuneConfig)
    assert "encoder" not in differences(old, new, ("input",), FinetuneConfig)
    assert {"seed", "sim.seed"}.isdisjoint(differences(old, new, ("arm",), FinetuneConfig))  # roles of nested configs
    assert list(differences(old, new, RESUME_MAY_CHANGE, FinetuneConfig)) == [
        "sim.num_uavs", "sim.seed", "encoder", "method_settings.drac", "lr", "seed"]
    assert list(differences(old, new, REPRODUCE_NEVER_LISTS, FinetuneConfig)) == [
        "sim.num_uavs", "method_settings.drac", "episodes", "lr"]  # a study's scale


def test_differences_pass_retired_settings_and_read_missing_ones_as_their_default():
    current = to_dict(PretrainConfig())
    stored = {**current, "loss_form": "authors", "wandb_project": None}  # a field since retired
    assert differences(stored, current, cls=PretrainConfig) == {}
    assert differences({**stored, "loss_form": "x"}, current) == {"loss_form": ("x", None)}  # plain dicts: every key
    assert differences({k: v for k, v in current.items() if k != "wandb_project"}, current, cls=PretrainConfig) == {}
    assert differences({**current, "lr": 0.5}, current, cls=PretrainConfig) == {"lr": (0.5, current["lr"])}
    older = {k: v for k, v in current.items() if k != "shuffle_block_rows"}  # written before the field existed
    assert differences(older, current, cls=PretrainConfig) == {}
    assert differences(older, {**current, "shuffle_block_rows": 8}, cls=PretrainConfig) == {
        "shuffle_block_rows": (1, 8)}
    assert differences(older, current) == {"shuffle_block_rows": (None, 1)}  # a plain dict declares no default


def test_a_collect_rerun_names_the_data_settings_that_differ_only():
    old = to_dict(build(CollectConfig, "smoke"))
    new = to_dict(build(CollectConfig, "smoke", workers=4, out="b", overwrite=True, episodes=9, seed=3,
                        **{"sim.num_uavs": 3}))
    assert setting_differences(old, new) == ["episodes: 2 -> 9", "seed: 0 -> 3", "sim.num_uavs: 2 -> 3"]
    assert without_roles(new, CollectConfig, ("machine", "run")) == data_settings(new)


def test_a_finetune_resume_may_change_how_long_and_where_but_nothing_else(tmp_path):
    (tmp_path / CONFIG_YAML).write_text("{}\n")
    cfg = finetune_config(out=str(tmp_path))
    state = {"config": to_dict(cfg)}
    check_resumable(finetune_config(out=str(tmp_path), episodes=9, device="cpu", torch_threads=2,
                          eval_every=3, eval_episodes=2, checkpoint_every=5, save_replay=True, resume=True), state)
    for change, named in (({"lr": 0.5}, "lr"), ({"sim.num_uavs": 3}, "sim.num_uavs"), ({"seed": 1}, "seed"),
                          ({"wandb_project": "p"}, "wandb_project")):
        with pytest.raises(UserError, match=f"other settings \\({named}\\)"):
            check_resumable(finetune_config(out=str(tmp_path), **change), state)


def test_a_study_lists_what_its_settings_set_once():
    assert settings_set_by(ReproduceConfig) == {"evaluate.episodes", "evaluate.seeds"}


def test_a_finetune_field_is_refused_just_past_the_range_its_metadata_declares():
    bounded = [f for f in dataclasses.fields(FinetuneConfig) if "range" in f.metadata]
    assert len(bounded) == 24
    beside = {"batch_size": {"replay_capacity": 100_000}, "replay_capacity": {"batch_size": 1},
              "log_std_min": {"log_std_max": 100.0},
              "log_std_max": {"log_std_min": -100.0}}  # the checks between fields pass at every tested value
    for f in bounded:
        low, high = f.metadata["range"]
        step = 1 if isinstance(low, int) else 1e-3
        inside = [float(low) + step if isinstance(low, Above) else low, high]
        for value in inside[:1] if f.name == "log_std_min" else inside[1:] if f.name == "log_std_max" else inside:
            assert getattr(finetune_config(**beside.get(f.name, {}), **{f.name: value}), f.name) == value
        for value in (float(low) if isinstance(low, Above) else low - step, high + step):
            with pytest.raises(UserError, match=f"^{f.name} .* is out of range; need "):
                finetune_config(**beside.get(f.name, {}), **{f.name: value})
    with pytest.raises(UserError, match=r"lr 0.0 is out of range; need > 0.0 and <= 1.0"):
        finetune_config(lr=0.0)
