"""The Minari export keeps who flew and how it ended: per-step infos, the flown UAV as a reset option that
replays that UAV's flight in the recovered env, provenance without Minari's warnings, ``--overwrite``."""

import warnings

import numpy as np
import pytest

minari = pytest.importorskip("minari")

from crl.data import iterate_episodes  # noqa: E402
from crl.errors import UserError  # noqa: E402
from crl.integrations.minari import Provenance, export_minari  # noqa: E402

PROVENANCE = Provenance("A. Researcher", "a@example.org", "https://example.org/crl/tree/v0.1.0")


@pytest.fixture
def exported(smoke_dataset, tmp_path, monkeypatch):
    """The flown variant (cube) of the smoke dataset, collected with the scripted policy."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        dataset = export_minari(smoke_dataset, dataset_id="crl/smoke-cube-v0", provenance=PROVENANCE)
    return dataset, [str(w.message) for w in caught if "minari" in w.filename]


def test_each_step_says_who_flew_from_which_seed_and_how_it_ended(exported, smoke_dataset):
    dataset, _ = exported
    metadata = list(dataset.storage.get_episode_metadata(range(dataset.total_episodes)))
    for theirs, meta, mine in zip(dataset.iterate_episodes(), metadata, iterate_episodes(smoke_dataset), strict=True):
        steps = len(mine) + 1  # one info per observation, the reset's included
        np.testing.assert_array_equal(theirs.infos["agent"], np.full(steps, mine.agent))
        np.testing.assert_array_equal(theirs.infos["reset_seed"], np.full(steps, mine.reset_seed))
        assert [o.decode() for o in theirs.infos["outcome"]] == ["flying"] * (steps - 1) + [mine.outcome]
        assert meta["seed"] == mine.reset_seed and meta["options"] == {"agent": mine.agent}
    assert {int(e.infos["agent"][0]) for e in dataset.iterate_episodes()} == {0, 1}


def test_the_recovered_env_replays_uav_1s_flight(exported):
    """Reset with the episode's seed and options, then its actions: the stored observations again."""
    dataset, _ = exported
    metadata = list(dataset.storage.get_episode_metadata(range(dataset.total_episodes)))
    index = next(i for i, meta in enumerate(metadata) if meta["options"]["agent"] == 1)
    episode = dataset[index]
    env = dataset.recover_environment()
    obs, _ = env.reset(seed=metadata[index]["seed"], options=metadata[index]["options"])
    observations = [obs]
    for action in episode.actions:
        obs, _, terminated, truncated, info = env.step(action)
        observations.append(obs)
    for key in ("depth", "goal", "velocity"):  # stored depth is whole millimetres
        np.testing.assert_allclose(np.stack([o[key] for o in observations]), episode.observations[key], atol=5.1e-4)
    assert info["outcome"] == episode.infos["outcome"][-1].decode() and (terminated or truncated)
    first, _ = env.reset(seed=metadata[index]["seed"])  # without the option: UAV 0, another flight
    assert np.abs(first["goal"] - episode.observations["goal"][0]).max() > 0.1
    with pytest.raises(UserError, match="agent 5"):
        env.reset(seed=0, options={"agent": 5})
    env.close()


def test_provenance_is_written_without_minaris_warnings(exported):
    dataset, minari_warnings = exported
    assert minari_warnings == []
    assert dataset.storage.metadata["author"] == {PROVENANCE.author}
    assert dataset.storage.metadata["code_permalink"] == PROVENANCE.code_permalink
    assert Provenance(author="me").missing() == ["--author-email", "--code-permalink"]


def test_an_existing_export_needs_overwrite(exported, smoke_dataset):
    dataset, _ = exported
    with pytest.raises(UserError, match="--overwrite"):
        export_minari(smoke_dataset, dataset_id="crl/smoke-cube-v0")
    again = export_minari(smoke_dataset, dataset_id="crl/smoke-cube-v0", overwrite=True)
    assert again.total_episodes == dataset.total_episodes and again.total_steps == dataset.total_steps


def test_an_interrupted_export_leaves_nothing_minari_loads_and_the_earlier_one_whole(exported, smoke_dataset,
                                                                                     monkeypatch):
    """Ctrl-C after the first episode: no new dataset, no staging folder, the export it was replacing intact."""
    import crl.integrations.minari as module

    dataset, _ = exported
    root = minari.storage.get_dataset_path()
    before = sorted(p.relative_to(root) for p in root.rglob("*"))
    real = module.iterate_episodes

    def interrupted(path):
        for k, episode in enumerate(real(path)):
            if k == 1:
                raise KeyboardInterrupt
            yield episode

    monkeypatch.setattr(module, "iterate_episodes", interrupted)
    for dataset_id in ("crl/smoke-cube-v0", "crl/other-v0"):  # replacing one, and a new id
        with pytest.raises(KeyboardInterrupt):
            export_minari(smoke_dataset, dataset_id=dataset_id, overwrite=True)
    assert sorted(p.relative_to(root) for p in root.rglob("*")) == before
    assert list(minari.list_local_datasets()) == ["crl/smoke-cube-v0"]
    assert minari.load_dataset("crl/smoke-cube-v0").total_episodes == dataset.total_episodes
    # A staging folder a killed export left (its process gone) is removed by the next export.
    killed = root / f"{module.STAGING_PREFIX}999999999-dead"
    (killed / "crl").mkdir(parents=True)
    monkeypatch.setattr(module, "iterate_episodes", real)
    export_minari(smoke_dataset, dataset_id="crl/other-v0")
    assert not killed.exists() and sorted(minari.list_local_datasets()) == ["crl/other-v0", "crl/smoke-cube-v0"]
