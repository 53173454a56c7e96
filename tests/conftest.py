"""Shared fixtures: one tiny real dataset and one tiny encoder that many tests reuse, and one lean study."""

import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch

# Keep the suite inside its budget on 2 cores.
torch.set_num_threads(1)

STUDIES = "studies"
"""The xdist group of the test files that share the session's smoke studies (``lean_study_on_two_jobs``):
pytest-xdist's ``--dist loadgroup`` (pyproject's addopts) runs a group on one worker, so each study is built once. A
file with module-scoped fixtures is its own group for the same reason; every other test goes to whichever worker is
free."""


def pytest_collection_modifyitems(items):
    """The studies first: they are the longest group, so one worker starts them while the other takes the rest."""
    def in_studies(item) -> bool:
        mark = item.get_closest_marker("xdist_group")
        return mark is not None and mark.args == (STUDIES,)

    items.sort(key=lambda item: not in_studies(item))  # a stable sort: the file order is kept otherwise


@pytest.fixture
def require_gpu():
    if not torch.cuda.is_available():
        pytest.skip("needs a CUDA device")


@pytest.fixture
def crl_in_process(monkeypatch, capsys):
    """Run ``crl ARGS`` through the console script's entry point (``crl.cli.main``) in this process and return a
    ``subprocess.CompletedProcess`` (exit code, stdout, stderr). It skips a new interpreter's imports, a second or
    more a call; whether anything prints on import is left to the tests that run the real script."""
    from crl.cli import main

    def run(*args):
        argv = ["crl", *map(str, args)]
        monkeypatch.setattr(sys, "argv", argv)
        capsys.readouterr()
        try:
            main()
            code = 0
        except SystemExit as exit_:
            code = exit_.code if isinstance(exit_.code, int) else int(exit_.code is not None)
        out, err = capsys.readouterr()
        return subprocess.CompletedProcess(argv, code, out, err)

    return run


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


@dataclass(frozen=True)
class Study:
    """A finished ``crl reproduce`` folder and the arguments (bar ``--out``) it was run with."""

    out: Path
    args: tuple[str, ...]


@pytest.fixture(scope="session")
def lean_study_on_two_jobs(tmp_path_factory):
    """``crl reproduce --preset smoke --jobs 2`` on the study's own stages only (collect, two pretrains, two
    finetunes and the random-encoder anchor, one evaluation; no baselines, which only the cuboids suite flies), run
    once for the tests that compare it with ``--jobs 1`` and with ``--backend ray``. Read it, don't change it."""
    args = ("--preset", "smoke", "--jobs", "2", "--objectives", "rae-flown,crl", "--suites", "generalisation",
            "--set", "baselines=[]")
    out = tmp_path_factory.mktemp("lean_study") / "study"
    result = subprocess.run([sys.executable, "-m", "crl", "reproduce", "--out", str(out), *args],
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    return Study(out, args)
