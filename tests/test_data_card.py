"""The dataset card: ``crl collect`` writes README.md and stats.json, whose statistics match the data
counted here by hand; ``crl data card`` rewrites them keeping the licence and author; ``crl data check``
catches a stats.json that disagrees with the data; the output-folder marker lists both files."""

import json
import shutil

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from crl.cli import app
from crl.collect import collect
from crl.config import CollectConfig, build
from crl.data import check, schema
from crl.data.card import CARD_FILES, CARD_NAME
from crl.data.manifest import open_dataset
from crl.data.pack import pack
from crl.data.shard import open_h5
from crl.data.stats import STATS_NAME, StatsAccumulator, dataset_stats, read_stats, stats_disagreement
from crl.errors import UserError
from crl.files import OUTPUTS_MARKER

runner = CliRunner()


def all_rows(folder) -> dict[str, np.ndarray]:
    """Every row field and episode-table entry of the dataset, read whole (it is tiny)."""
    parts: dict[str, list] = {}
    for file in open_dataset(folder).files:
        with open_h5(file) as handle:
            for name in ("depth", "velocity", "goal", "action", "reward", "d_min"):
                parts.setdefault(name, []).append(handle[name][:])
            for name in ("outcome", "obstacle_shape"):
                parts.setdefault(name, []).append(handle[schema.EPISODES_GROUP][name][:])
    return {name: np.concatenate(values) for name, values in parts.items()}


@pytest.fixture
def dataset(smoke_dataset, tmp_path):
    folder = tmp_path / "paired"
    shutil.copytree(smoke_dataset, folder)
    return folder


def test_collect_writes_a_card_whose_statistics_match_the_data(smoke_dataset):
    stats = json.loads((smoke_dataset / STATS_NAME).read_text())
    manifest = json.loads((smoke_dataset / "manifest.json").read_text())
    data = all_rows(smoke_dataset)
    depth_max = manifest["config"]["sim"]["depth_max"]
    assert stats["rows"] == len(data["depth"]) == manifest["rows"]
    assert stats["episodes"] == manifest["episodes"]
    for index, variant in enumerate(manifest["variants"]):
        metres = data["depth"][:, index].astype(np.float64) / 1000
        found = stats["depth"][variant]
        assert found["pixels"] == metres.size
        assert found["mean"] == pytest.approx(metres.mean(), rel=1e-12)
        assert found["std"] == pytest.approx(metres.std(), rel=1e-9)
        assert (found["min"], found["max"]) == (metres.min(), metres.max())
        for q in (5, 50, 95):
            assert found[f"p{q}"] == pytest.approx(np.percentile(metres, q, method="inverted_cdf"))
        assert found["at_depth_max"] == pytest.approx(np.mean(metres >= depth_max))
        shapes, counts = np.unique(data["obstacle_shape"][:, index], return_counts=True)
        assert stats["obstacles"][variant] == {s.decode(): int(n) for s, n in zip(shapes, counts)}
    outcomes, counts = np.unique(data["outcome"], return_counts=True)
    assert stats["outcomes"] == {o.decode(): int(n) for o, n in zip(outcomes, counts)}
    for name in ("velocity", "goal", "action", "reward", "d_min"):
        values = data[name].reshape(len(data[name]), -1).astype(np.float64)
        assert stats["fields"][name]["mean"] == pytest.approx(values.mean(axis=0))
        assert stats["fields"][name]["std"] == pytest.approx(values.std(axis=0), abs=1e-9)
        assert stats["fields"][name]["max"] == pytest.approx(values.max(axis=0))
    card = (smoke_dataset / CARD_NAME).read_text()
    assert card.startswith("---\n") and "license: unknown" in card
    assert f"| {manifest['variants'][0]} | {stats['depth'][manifest['variants'][0]]['mean']:.3g} |" in card
    assert set(CARD_FILES) <= set(json.loads((smoke_dataset / OUTPUTS_MARKER).read_text())["files"])
    assert check(smoke_dataset).ok


def test_statistics_do_not_depend_on_how_the_rows_are_split():
    """The histogram sums are exact: two blocks give what one gives (check feeds blocks of its own size)."""
    manifest = {"fingerprint": "f", "variants": ["cube"], "image_size": 4, "num_uavs": 1, "num_obstacles": 0,
                "config": {"sim": {"depth_max": 20.0}}}
    depth = np.random.default_rng(0).integers(200, 20001, size=(10, 1, 4, 4)).astype(np.uint16)
    whole, split = StatsAccumulator(manifest), StatsAccumulator(manifest)
    whole.add_depth(depth)
    split.add_depth(depth[:3])
    split.add_depth(depth[3:])
    assert whole.result()["depth"] == split.result()["depth"]
    assert whole.result()["depth"]["cube"]["mean"] == pytest.approx(depth.mean() / 1000, rel=1e-12)


def test_check_names_a_stats_value_that_disagrees_with_the_data(dataset):
    stats = json.loads((dataset / STATS_NAME).read_text())
    variant = next(iter(stats["depth"]))
    stats["depth"][variant]["std"] += 0.5
    (dataset / STATS_NAME).write_text(json.dumps(stats))
    report = check(dataset)
    assert report.problems == [report.problems[0]] and f"depth.{variant}.std" in report.problems[0]
    assert "crl data card" in report.problems[0]
    result = runner.invoke(app, ["data", "check", str(dataset)])
    assert result.exit_code == 1 and "stats.json disagrees with the data" in result.output

    assert runner.invoke(app, ["data", "card", str(dataset)]).exit_code == 0
    assert check(dataset).ok

    (dataset / STATS_NAME).write_text("{not json")
    (problem,) = check(dataset).problems
    assert "stats.json" in problem and "not readable JSON" in problem


def test_a_packed_file_carries_the_statistics_and_check_verifies_them(dataset, tmp_path):
    folder_stats = json.loads((dataset / STATS_NAME).read_text())
    packed = pack(dataset, tmp_path / "paired.h5")
    assert read_stats(packed) == folder_stats
    assert stats_disagreement(folder_stats, dataset_stats(packed)) is None  # float sums in another order
    assert check(packed).ok

    # A folder without crl's stats.json packs statistics computed from its data: the same numbers.
    (dataset / STATS_NAME).unlink()
    again = pack(dataset, tmp_path / "again.h5")
    assert stats_disagreement(folder_stats, read_stats(again)) is None

    altered = json.loads(json.dumps(folder_stats))
    variant = next(iter(altered["depth"]))
    altered["depth"][variant]["mean"] += 0.25
    with h5py.File(again, "r+") as handle:  # as a hand-edited file would carry it
        handle.attrs[schema.ATTR_STATS] = json.dumps(altered)
    (problem,) = check(again).problems
    assert "stats attribute disagrees with the data" in problem and f"depth.{variant}.mean" in problem
    assert "pack its folder again" in problem


def test_data_card_keeps_the_licence_and_author_and_refuses_a_users_readme(dataset):
    before = (dataset / STATS_NAME).read_bytes()
    result = runner.invoke(app, ["data", "card", str(dataset), "--licence", "cc-by-4.0", "--author", "Ada",
                                 "--author-email", "ada@example.org"])
    assert result.exit_code == 0, result.output
    assert runner.invoke(app, ["data", "card", str(dataset)]).exit_code == 0  # nothing given: kept
    card = (dataset / CARD_NAME).read_text()
    assert "license: cc-by-4.0" in card and "author: Ada" in card and "Ada <ada@example.org>" in card
    assert (dataset / STATS_NAME).read_bytes() == before, "the statistics depend on the data alone"

    (dataset / CARD_NAME).unlink()
    marker = json.loads((dataset / OUTPUTS_MARKER).read_text())
    (dataset / OUTPUTS_MARKER).write_text(json.dumps({**marker, "files": [STATS_NAME]}))
    (dataset / CARD_NAME).write_text("my own notes\n")
    result = runner.invoke(app, ["data", "card", str(dataset)])
    assert isinstance(result.exception, UserError) and "README.md, which crl did not write" in str(result.exception)
    assert (dataset / CARD_NAME).read_text() == "my own notes\n"


def test_a_cards_licence_and_author_survive_collect_extending_the_dataset(dataset):
    """Case: extending a dataset with `crl collect` silently dropped the licence and author given to `data card`."""
    given = runner.invoke(app, ["data", "card", str(dataset), "--licence", "cc-by-4.0", "--author", "Ada"])
    assert given.exit_code == 0, given.output
    episodes = open_dataset(dataset).manifest["episodes"]
    collect(build(CollectConfig, "smoke", out=str(dataset), episodes=episodes + 2), show_progress=False)
    card = (dataset / CARD_NAME).read_text()
    assert open_dataset(dataset).manifest["episodes"] == episodes + 2
    assert "license: cc-by-4.0" in card and "author: Ada" in card


def test_collect_rerun_and_overwrite_rewrite_the_same_card(dataset):
    config = build(CollectConfig, "smoke", out=str(dataset))
    card, stats = (dataset / CARD_NAME).read_bytes(), (dataset / STATS_NAME).read_bytes()
    (dataset / CARD_NAME).unlink()
    collect(config, show_progress=False)  # nothing to collect: only the missing card is written
    assert (dataset / CARD_NAME).read_bytes() == card
    collect(build(CollectConfig, "smoke", out=str(dataset), overwrite=True), show_progress=False)
    assert (dataset / STATS_NAME).read_bytes() == stats
    assert (dataset / CARD_NAME).read_text().split("crl collect` (crl")[1].split("):")[1] == \
        card.decode().split("crl collect` (crl")[1].split("):")[1], "only the creation time may differ"


def test_the_minari_export_takes_the_author_from_the_card(dataset, tmp_path, monkeypatch):
    pytest.importorskip("minari")
    import minari

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    assert runner.invoke(app, ["data", "card", str(dataset), "--author", "Ada",
                               "--author-email", "a@b.org"]).exit_code == 0
    result = runner.invoke(app, ["data", "export", str(dataset), "--dataset-id", "crl/card-cube-v0",
                                 "--code-permalink", "https://example.org/crl"])
    assert result.exit_code == 0, result.output
    assert "note:" not in result.output  # nothing left empty
    metadata = minari.load_dataset("crl/card-cube-v0").storage.metadata
    assert metadata["author"] == {"Ada"} and metadata["author_email"] == {"a@b.org"}
