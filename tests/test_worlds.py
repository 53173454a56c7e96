"""Worlds: identity recorded in every artifact, transfer labelled, shapes matched in what they block."""

import dataclasses
import json
import shutil

import h5py
import pytest
import torch

from crl.checksums import sha256_of
from crl.config import EvaluateConfig, SimConfig, build, from_dict, to_dict
from crl.config.worlds import WORLDS, world_config, world_id, world_name, world_record
from crl.data import manifest as manifest_module
from crl.data import schema
from crl.data.reader import PairedDepthDataset
from crl.evaluate.runner import evaluate
from crl.evaluate.trials_file import read_trials
from crl.sim import geometry
from crl.sim.shapes import MATCHED_AT, SHAPES, make_shape
from crl.sim.world import PATHS_AT, obstacle_shape, path_blocking, path_layouts, solve_path_scale


def blocked(name: str, sizing: str, size: float = MATCHED_AT[0]) -> float:
    shape = make_shape(name, size, sizing)
    return geometry.blocked_area(shape.distance, shape.bounding_radius, MATCHED_AT[1], yaws=8, grid=24, samples=48)


def test_matched_shapes_block_as_many_straight_lines_as_the_cube():
    cube = blocked("cube", "matched")
    for name in SHAPES.names():
        assert blocked(name, "matched") == pytest.approx(cube, rel=0.05), name


def test_path_matched_shapes_block_as_many_of_the_world_s_paths_as_the_cube():
    sim = dataclasses.replace(SimConfig(), **PATHS_AT)
    local = path_layouts(300)

    def share(name, sizing):
        return path_blocking(obstacle_shape(name, dataclasses.replace(sim, shape_sizing=sizing)), local,
                             sim.collision_radius)

    cube = share("cube", "paths")
    assert cube == share("cube", "equal") and 0.1 < cube < 0.25
    for name in SHAPES.names():
        assert share(name, "paths") == pytest.approx(cube, rel=0.04), name
    assert share("pentahedron", "equal") < 0.9 * cube < share("pentahedron", "matched") < 0.99 * cube  # why paths
    assert SimConfig().shape_sizing == "paths"


def test_a_plug_in_shape_s_path_scale_is_solved_like_the_built_in_ones():
    assert solve_path_scale("cylinder", layouts=300) == pytest.approx(SHAPES.get("cylinder").path_scale, abs=0.04)


def test_equal_sizing_keeps_the_old_unequal_blocking():
    cube = blocked("cube", "equal")
    assert blocked("pentahedron", "equal") < 0.75 * cube and blocked("sphere", "equal") < 0.75 * cube
    assert blocked("cuboid", "equal") > 1.5 * cube
    assert make_shape("cube", 2.0, "matched").size == make_shape("cube", 2.0, "equal").size == 2.0


def test_blocked_area_of_a_sphere_is_its_inflated_disc():
    radius, clearance = 1.0, 0.2
    area = geometry.blocked_area(lambda p: geometry.sphere_distance(p, radius), radius, clearance, yaws=4, grid=60)
    assert area == pytest.approx(3.14159 * (radius + clearance) ** 2, rel=0.02)


def test_a_config_stored_before_the_sizing_rule_keeps_its_old_meaning():
    old = to_dict(SimConfig())
    del old["shape_sizing"]
    assert from_dict(SimConfig, old).shape_sizing == "equal"
    assert from_dict(SimConfig, {**old, "shape_sizing": "matched"}).shape_sizing == "matched"
    assert from_dict(SimConfig, {**old, "shape_sizing": "paths"}).shape_sizing == "paths"


def test_world_identity_ignores_what_suites_vary_and_names_registered_worlds():
    study = world_config("study")
    varied = dataclasses.replace(study, shape="sphere", num_uavs=3, num_obstacles=0, weather="rain", image_size=32)
    assert world_id(varied) == world_id(study) and world_name(varied) == "study"
    assert world_id(dataclasses.replace(study, obstacle_size=2.5)) != world_id(study)
    assert world_name(SimConfig()) == "paper"
    assert world_name(dataclasses.replace(SimConfig(), shape_sizing="equal")) == "legacy"
    assert world_name(dataclasses.replace(SimConfig(), arena=(30.0, 30.0))).startswith("custom-")
    assert set(WORLDS.names()) >= {"paper", "study", "legacy"}


def test_an_old_dataset_loads_under_its_old_sizing_rule(smoke_dataset, tmp_path):
    copy = tmp_path / "old"
    shutil.copytree(smoke_dataset, copy)
    document = json.loads((copy / "manifest.json").read_text())
    del document["config"]["sim"]["shape_sizing"]
    for key in ("world", "world_id"):
        document.pop(key)
    document["fingerprint"] = manifest_module.fingerprint(document["config"], document.get("policy_sha256"))
    for entry in document["shards"]:  # an old collection's shards carry its settings and fingerprint too
        shard = copy / "shards" / entry["name"]
        with h5py.File(shard, "a") as handle:
            handle.attrs[schema.ATTR_CONFIG] = json.dumps(document["config"])
            handle.attrs[schema.ATTR_FINGERPRINT] = document["fingerprint"]
        entry.update(sha256=sha256_of(shard), bytes=shard.stat().st_size)
    (copy / "manifest.json").write_text(json.dumps(document))
    assert PairedDepthDataset(copy).sim_config.shape_sizing == "equal"
    assert PairedDepthDataset(smoke_dataset).sim_config.shape_sizing == "paths"


def test_datasets_encoders_and_policies_record_their_world(smoke_dataset, smoke_encoder, smoke_policy):
    manifest = json.loads((smoke_dataset / "manifest.json").read_text())
    sim = from_dict(SimConfig, manifest["config"]["sim"])
    assert {k: manifest[k] for k in ("world", "world_id")} == world_record(sim)
    encoder = torch.load(smoke_encoder, map_location="cpu", weights_only=False)
    assert encoder["metadata"]["world_id"] == world_id(sim)
    policy = torch.load(smoke_policy, map_location="cpu", weights_only=False)
    assert policy["world_id"] == world_id(from_dict(SimConfig, policy["sim"]))


def test_a_policy_flown_in_another_world_is_labelled_transfer(smoke_policy, tmp_path):
    common = dict(policies=[f"sac={smoke_policy}", "scripted"], suite="generalisation", episodes=1, seeds=1,
                  bootstrap_resamples=50)
    home = evaluate(build(EvaluateConfig, "smoke", out=str(tmp_path / "home"), **common), show_progress=False)
    away = evaluate(build(EvaluateConfig, "smoke", out=str(tmp_path / "away"), scene="hard", **common),
                    show_progress=False)
    home_trials, away_trials = read_trials(home.out / "trials.csv"), read_trials(away.out / "trials.csv")
    assert not any(t["transfer"] for t in home_trials)
    assert all(t["transfer"] == (t["policy"] == "sac") for t in away_trials)
    assert {t["world_id"] for t in home_trials} != {t["world_id"] for t in away_trials}
    assert "(transfer)" in (away.out / "table.md").read_text() \
        and "(transfer)" not in (home.out / "table.md").read_text()
    checkpoint = next(t["checkpoint"] for t in home_trials if t["policy"] == "sac")
    assert not checkpoint.startswith("/") and (home.out / checkpoint).resolve() == smoke_policy.resolve()
