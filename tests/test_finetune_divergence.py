"""A run that diverges inside a study ends, keeps its validated policies and says so; alone it fails."""

import json

import pytest

from crl.config import FinetuneConfig, build
from crl.errors import UserError
from crl.finetune import finetune
from crl.finetune.agent import LossNotFinite
from crl.finetune.train import Finetuner


@pytest.fixture
def diverges_in_episode_two(monkeypatch):
    train_episode = Finetuner.train_episode

    def unstable(self):
        if self.state.episode == 1:
            raise LossNotFinite("critic loss is nan")
        return train_episode(self)

    monkeypatch.setattr(Finetuner, "train_episode", unstable)


def run(tmp_path, smoke_encoder, **settings):
    cfg = build(FinetuneConfig, "smoke", out=str(tmp_path / "run"), encoder=str(smoke_encoder), encoder_mode="frozen",
                episodes=3, eval_every=1, **settings)
    return finetune(cfg, show_progress=False)


def test_a_study_run_that_diverges_keeps_its_validated_policies(diverges_in_episode_two, tmp_path, smoke_encoder):
    result = run(tmp_path, smoke_encoder, keep_on_divergence=True)
    record = json.loads((tmp_path / "run" / "diverged.json").read_text())
    assert record["episode"] == 2 and "nan" in record["error"] and "diverged in episode 2" in result.diverged
    assert result.episodes == 1 and [e["episode"] for e in result.evaluations] == [0, 1]
    assert sorted(p.name for p in (tmp_path / "run" / "policies").glob("*.pt")) \
        == ["episode-00000.pt", "episode-00001.pt"]


def test_alone_a_diverging_run_fails_with_the_loss_named(diverges_in_episode_two, tmp_path, smoke_encoder):
    with pytest.raises(UserError, match="critic loss is nan"):
        run(tmp_path, smoke_encoder)
    assert not (tmp_path / "run" / "diverged.json").exists()
