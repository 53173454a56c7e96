"""Seed streams: salted, so that no test layout is a training, validation or collection layout."""

import csv
import json

import pytest

from crl import seeds
from crl.config import PRESETS, EvaluateConfig, FinetuneConfig, ReproduceConfig, build
from crl.finetune.selection import ValidationScore, read_scores, select, validation_scores
from crl.jsonio import strict_dumps


def layouts_of(preset: str) -> dict[str, set[int]]:
    """Every reset seed (= layout) each stream gives at a preset, over all its seeds."""
    study = build(ReproduceConfig, preset, out="unused")
    finetune = build(FinetuneConfig, preset, encoder_mode="scratch", method="rae")
    evaluate = build(EvaluateConfig, preset, policies=["scripted"])
    finetune_seeds = sorted(set(study.finetune_seeds) | {0, 1, 2})
    episodes = max(finetune.episodes, 200)
    test_episodes = max(study.eval_episodes, evaluate.episodes, 50)
    return {
        "train": {seeds.training_episode(s, k) for s in finetune_seeds for k in range(episodes)},
        "validation": {seeds.validation_episode(s, k) for s in finetune_seeds
                       for k in range(max(finetune.eval_episodes, 20))},
        "collect": {seeds.collect_episode(s, k)[0] for s in (0, 1, 2) for k in range(200)},
        "test": {seeds.evaluation_episode(evaluate.seed + b, j, k)[0]
                 for b in (0, 1)
                 for j in range(max(study.eval_seeds, evaluate.seeds, 3)) for k in range(test_episodes)},
    }


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_no_test_layout_is_a_training_validation_or_collection_layout(preset):
    streams = layouts_of(preset)
    for name in ("train", "validation", "collect"):
        assert not streams["test"] & streams[name], name
    assert not streams["train"] & streams["validation"]
    assert not streams["collect"] & (streams["train"] | streams["validation"])


def test_the_old_collision_is_gone():
    # Before the salts finetune seed 0's training episode k and evaluation seed 0's episode k were one scene.
    assert {seeds.training_episode(0, k) for k in range(20)}.isdisjoint(
        seeds.evaluation_episode(0, 0, k)[0] for k in range(20))


def test_streams_are_functions_of_their_indices_and_fit_int64():
    assert seeds.training_episode(3, 7) == seeds.training_episode(3, 7) != seeds.training_episode(4, 7)
    assert seeds.evaluation_episode(0, 1, 2) != seeds.evaluation_episode(0, 2, 1)
    values = [seeds.training_episode(s, k) for s in range(3) for k in range(100)]
    assert all(0 <= v < 2**63 for v in values) and len(set(values)) == len(values)
    assert 0 <= seeds.seed_of("init", 5) < 2**32
    assert len(set(seeds.SALTS.values())) == len(seeds.SALTS) == len(seeds.RULES)
    with pytest.raises(KeyError):
        seeds.stream("nope", 0)


def test_record_names_every_stream_it_used():
    record = seeds.record(["train", "validation"], 4)
    assert record["seed"] == 4 and set(record["streams"]) == {"train", "validation"}
    assert record["streams"]["train"]["salt"] == seeds.SALTS["train"]


def write_evaluations(path, rows):
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, ["episode", "validation_episode", "success_rate"])
        writer.writeheader()
        writer.writerows(rows)


def test_selection_takes_the_best_validation_and_the_later_on_a_tie(tmp_path):
    # Validations after episodes 0, 20, 40, 60, 80: two episodes each; 20 and 60 tie at 0.75, 80 is the last.
    success = {0: (0.0, 0.0), 20: (0.5, 1.0), 40: (0.5, 0.5), 60: (1.0, 0.5), 80: (0.25, 0.25)}
    write_evaluations(tmp_path / "evaluations.csv", [
        {"episode": e, "validation_episode": k, "success_rate": s} for e, pair in success.items()
        for k, s in enumerate(pair)])
    scores = read_scores(tmp_path)
    assert [s.episode for s in scores] == [0, 20, 40, 60, 80]
    assert scores[1] == ValidationScore(20, 0.75, 2)
    assert select(scores, "best").episode == 60
    assert select(scores, "last").episode == 80
    assert select(validation_scores([{"episode": 5, "success_rate": 0.0}]), "best").episode == 5


def test_strict_json_has_no_bare_nan():
    text = strict_dumps({"a": float("nan"), "b": [1.0, float("inf")], "c": {"d": -float("inf"), "e": 2}})
    assert json.loads(text, parse_constant=lambda name: pytest.fail(f"bare {name}")) == {
        "a": None, "b": [1.0, None], "c": {"d": None, "e": 2}}
