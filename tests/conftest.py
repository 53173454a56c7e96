"""Shared fixtures: one tiny real dataset and one tiny encoder that many tests reuse."""

import pytest
import torch

# Keep the suite inside its budget on 2 cores.
torch.set_num_threads(1)


@pytest.fixture
def require_gpu():
    if not torch.cuda.is_available():
        pytest.skip("needs a CUDA device")


@pytest.fixture(scope="session")
def smoke_dataset(tmp_path_factory):
    """Path (pathlib.Path) to the folder of one tiny real paired dataset, made once per session by
    ``crl.collect.collect`` at the ``smoke`` preset: 2 episodes in 2 shards, 2 UAVs, 32 x 32 px,
    variants cube (flown) and sphere. Read it, don't change it: copy it first to damage it."""
    from crl.collect import collect
    from crl.config import CollectConfig, build

    out = tmp_path_factory.mktemp("smoke_dataset") / "paired"
    collect(build(CollectConfig, "smoke", out=str(out)), show_progress=False)
    return out


@pytest.fixture(scope="session")
def smoke_encoder(smoke_dataset, tmp_path_factory):
    """Path to a tiny real ``encoder.pt`` (with decoder) trained for 2 CRL steps on ``smoke_dataset``
    by ``crl.pretrain.pretrain`` at the ``smoke`` preset: 32 x 32 px, stack 4, 50 features. Its run
    folder (checkpoints, logs, probe.json) is the file's parent."""
    from crl.config import PretrainConfig, build
    from crl.pretrain import pretrain

    out = tmp_path_factory.mktemp("smoke_encoder") / "run"
    result = pretrain(build(PretrainConfig, "smoke", data=str(smoke_dataset), out=str(out), max_steps=2))
    return result.encoder_path


@pytest.fixture(scope="session")
def smoke_policy(smoke_encoder, tmp_path_factory):
    """Path to a tiny real ``policy.pt`` trained by ``crl.finetune.finetune`` at the ``smoke`` preset on
    ``smoke_encoder`` (frozen): 2 episodes, 2 UAVs, 32 x 32 px. Load it with ``crl.finetune.load_policy``;
    its run folder (metrics.csv, checkpoints/) is the file's parent."""
    from crl.config import FinetuneConfig, build
    from crl.finetune import finetune

    out = tmp_path_factory.mktemp("smoke_policy") / "run"
    cfg = build(FinetuneConfig, "smoke", out=str(out), encoder=str(smoke_encoder), encoder_mode="frozen")
    return finetune(cfg, show_progress=False).policy_path
