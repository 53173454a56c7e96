"""kill -9 of pretrain and finetune at a random moment, then a resume: the result equals an
uninterrupted run's. Subprocesses run on one torch thread, like the in-process references."""

from __future__ import annotations

import csv
import os
import random
import signal
import subprocess
import time

import pytest
import torch

from crl.config import FinetuneConfig, PretrainConfig, build

from .faults_helpers import CRL, kill9, wait_for

ONE_THREAD = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
PRETRAIN = ["--preset", "smoke", "--max-epochs", "4", "--max-steps", "-1", "--batch-size", "4"]
FINETUNE = ["--preset", "smoke", "--episodes", "4", "--encoder-mode", "frozen", "--set", "save_replay=true",
            "--no-progress"]


def start(*args) -> subprocess.Popen:
    return subprocess.Popen([*CRL, *map(str, args)], env=ONE_THREAD, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)


def run(*args) -> subprocess.CompletedProcess:
    return subprocess.run([*CRL, *map(str, args)], env=ONE_THREAD, capture_output=True, text=True, timeout=300)


def weights(path, key) -> dict:
    return torch.load(path, map_location="cpu", weights_only=True)[key]


def same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.slow
def test_pretrain_killed_at_a_random_moment_resumes_to_the_uninterrupted_encoder(smoke_dataset, tmp_path):
    from crl.pretrain import pretrain

    reference = pretrain(build(PretrainConfig, "smoke", data=str(smoke_dataset), out=str(tmp_path / "whole"),
                               max_epochs=4, max_steps=-1, batch_size=4))
    out = tmp_path / "killed"
    process = start("pretrain", smoke_dataset, *PRETRAIN, "--out", out)
    checkpoints = out / "checkpoints"
    assert wait_for(lambda: checkpoints.is_dir() and any(checkpoints.glob("epoch*.ckpt")), timeout=120, process=process)
    time.sleep(random.Random(16).uniform(0.0, 0.3))
    kill9(process)
    resume = ["--resume", "last"] if (checkpoints / "last.ckpt").is_file() else []
    finish = run("pretrain", smoke_dataset, *PRETRAIN, "--out", out, *resume)
    assert finish.returncode == 0, finish.stderr[-2000:]
    assert same(weights(out / "encoder.pt", "encoder"), weights(reference.encoder_path, "encoder"))


@pytest.mark.slow
def test_finetune_killed_at_a_random_moment_resumes_to_the_uninterrupted_policy(smoke_encoder, tmp_path):
    from crl.finetune import finetune

    reference = finetune(build(FinetuneConfig, "smoke", out=str(tmp_path / "whole"), episodes=4, encoder_mode="frozen",
                               encoder=str(smoke_encoder), save_replay=True, torch_threads=1), show_progress=False)
    out = tmp_path / "killed"
    process = start("finetune", *FINETUNE, "--encoder", smoke_encoder, "--out", out)
    assert wait_for(lambda: (out / "checkpoints" / "last.pt").is_file(), timeout=120, process=process)
    time.sleep(random.Random(16).uniform(0.0, 0.5))
    kill9(process)
    resume = ["--resume"] if (out / "checkpoints" / "last.pt").is_file() else []
    finish = run("finetune", *FINETUNE, "--encoder", smoke_encoder, "--out", out, *resume)
    assert finish.returncode == 0, finish.stderr[-2000:]
    assert same(weights(out / "policy.pt", "actor"), weights(reference.policy_path, "actor"))
    with open(out / "metrics.csv") as a, open(reference.out / "metrics.csv") as b:
        resumed, whole = list(csv.DictReader(a)), list(csv.DictReader(b))
    assert [(r["episode"], r["return"], r["critic"]) for r in resumed] == [
        (r["episode"], r["return"], r["critic"]) for r in whole]


@pytest.mark.slow
def test_pretrain_ctrl_c_exits_130(smoke_dataset, tmp_path):
    out = tmp_path / "interrupted"
    process = subprocess.Popen([*CRL, "pretrain", str(smoke_dataset), "--preset", "smoke", "--max-epochs", "1000",
                                "--max-steps", "-1", "--batch-size", "4", "--out", str(out)], env=ONE_THREAD,
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    assert wait_for(lambda: any((out / "checkpoints").glob("epoch*.ckpt")) if (out / "checkpoints").is_dir() else False,
                    timeout=120, process=process)
    process.send_signal(signal.SIGINT)
    try:
        _, stderr = process.communicate(timeout=60)
    finally:
        process.kill()  # one that ignored Ctrl-C would train on for the rest of the suite
    assert process.returncode == 130, stderr[-2000:]
