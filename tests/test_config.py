"""Configs: precedence defaults < preset < YAML < flags, YAML round trip, clear errors."""

import pytest

from crl.config import PRESETS, CollectConfig, SimConfig, build, dump_yaml, from_dict, to_dict
from crl.errors import UserError


def test_precedence_defaults_preset_yaml_flags(tmp_path):
    assert build(SimConfig).image_size == 84
    assert build(SimConfig, "smoke").image_size == PRESETS["smoke"]["sim"]["image_size"]
    yaml_file = tmp_path / "c.yaml"
    yaml_file.write_text("image_size: 40\nnum_uavs: 3\n")
    cfg = build(SimConfig, "smoke", yaml_file, num_uavs=5)
    assert (cfg.image_size, cfg.num_uavs) == (40, 5)


def test_the_sim_section_of_a_preset_reaches_nested_configs():
    collect = build(CollectConfig, "smoke")
    assert collect.sim.image_size == build(SimConfig, "smoke").image_size
    assert collect.episodes == PRESETS["smoke"]["collect"]["episodes"]


def test_yaml_round_trip(tmp_path):
    cfg = build(CollectConfig, "smoke", None, **{"sim.weather": "fog", "variants": "cube,sphere,none"})
    path = tmp_path / "collect.yaml"
    dump_yaml(cfg, path)
    again = build(CollectConfig, "paper", path)
    assert again == cfg
    assert from_dict(CollectConfig, to_dict(cfg)) == cfg
    assert isinstance(again.sim.arena, tuple)


@pytest.mark.parametrize("overrides, words", [
    ({"num_obstacles": -1}, ["num_obstacles"]),
    ({"weather_intensity": 2.0}, ["2.0", "[0, 1]"]),
    ({"colour": "red"}, ["colour", "num_uavs"]),
    ({"num_uavs": "many"}, ["num_uavs", "many"]),
])
def test_bad_values_name_themselves(overrides, words):
    with pytest.raises(UserError) as error:
        build(SimConfig, "paper", None, **overrides)
    assert all(w in str(error.value) for w in words)


def test_registered_names_are_checked_by_their_owner():
    """The config layer imports no simulator: a shape or weather name is checked by crl.sim."""
    from crl.sim import check_sim

    for overrides, words in (({"shape": "torus"}, ["torus", "cube"]), ({"weather": "hail"}, ["hail", "fog"]),
                             ({"mixed_shapes": ["cube", "torus"]}, ["torus", "cuboid"])):
        with pytest.raises(UserError) as error:
            check_sim(build(SimConfig, "paper", None, **overrides))
        assert all(w in str(error.value) for w in words)


def test_unknown_preset():
    with pytest.raises(UserError, match="smoke"):
        build(SimConfig, "huge")


@pytest.mark.parametrize("devices, lightning", [("auto", "auto"), ("2", 2), ("0,1", [0, 1]), ("0, 1", [0, 1]),
                                                ("0", None), ("1,", None), ("two", None)])
def test_pretrain_devices_are_parsed_once_for_the_check_and_for_lightning(devices, lightning):
    from crl.config import PretrainConfig

    if lightning is None:
        with pytest.raises(UserError, match="devices"):
            build(PretrainConfig, "smoke", devices=devices)
    else:
        assert build(PretrainConfig, "smoke", devices=devices).lightning_devices() == lightning


def test_episodes_too_short_for_any_flight_are_named():
    smoke, cpu = build(SimConfig, "smoke"), build(SimConfig, "cpu")
    assert smoke.steps_to_nearest_goal() == 19  # (8 m - 0.5 m arrival radius) at 2 m/s, 0.2 s steps
    assert "times out by construction" in smoke.short_episode_note()
    assert cpu.short_episode_note() is None
