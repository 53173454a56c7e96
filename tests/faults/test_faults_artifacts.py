"""Integrity of what the stages write (checksums verified on load) and resumes that refuse what
they must, before writing anything."""

from __future__ import annotations

import shutil

import h5py
import pytest
import torch

from crl.config import EvaluateConfig, FinetuneConfig, PretrainConfig, build
from crl.errors import UserError


def flip_byte(path, offset=None) -> None:
    data = bytearray(path.read_bytes())
    offset = len(data) // 2 if offset is None else offset
    data[offset] ^= 0xFF
    path.write_bytes(bytes(data))


@pytest.fixture
def encoder_run(smoke_encoder, tmp_path):
    copy = tmp_path / "pretrain"
    shutil.copytree(smoke_encoder.parent, copy)
    return copy


@pytest.fixture
def policy_run(smoke_policy, tmp_path):
    copy = tmp_path / "finetune"
    shutil.copytree(smoke_policy.parent, copy)
    return copy


def test_a_byte_flipped_encoder_policy_or_checkpoint_is_refused(encoder_run, policy_run):
    from crl.finetune import load_policy
    from crl.finetune.checkpoints import read_checkpoint
    from crl.finetune.selection import read_scores
    from crl.nets import read_encoder_file

    for path, load in ((encoder_run / "encoder.pt", read_encoder_file), (policy_run / "policy.pt", load_policy),
                       (policy_run / "checkpoints" / "last.pt", read_checkpoint),
                       (policy_run / "evaluations.csv", lambda path: read_scores(path.parent))):  # RUN:best reads it
        load(path)  # intact: loads
        flip_byte(path)
        with pytest.raises(UserError, match="is damaged or was not written completely") as error:
            load(path)
        assert path.name in str(error.value) and "\n" not in str(error.value)


def test_finetune_on_a_damaged_encoder_stops_before_writing(encoder_run, tmp_path):
    from crl.finetune import finetune

    flip_byte(encoder_run / "encoder.pt")
    cfg = build(FinetuneConfig, "smoke", out=str(tmp_path / "ft"), encoder=str(encoder_run / "encoder.pt"))
    with pytest.raises(UserError, match="encoder file .* is damaged"):
        finetune(cfg, show_progress=False)
    assert not (tmp_path / "ft").exists()


@pytest.mark.parametrize("damage", ["missing", "truncated"])
def test_finetune_resume_with_a_missing_or_truncated_replay_is_one_line(policy_run, smoke_encoder, damage):
    from crl.finetune import finetune

    def config(episodes):
        return build(FinetuneConfig, "smoke", out=str(policy_run), encoder=str(smoke_encoder), encoder_mode="frozen",
                     save_replay=True, episodes=episodes, resume=True)

    finetune(config(3), show_progress=False)  # one more episode, checkpointed with its replay
    (replay,) = (policy_run / "checkpoints").glob("replay-*.npz")
    if damage == "missing":
        replay.unlink()
    else:
        replay.write_bytes(replay.read_bytes()[:100])
    before = (policy_run / "config.yaml").read_text()
    with pytest.raises(UserError, match="replay file .* (is missing|is damaged)") as error:
        finetune(config(4), show_progress=False)
    assert "\n" not in str(error.value)
    assert (policy_run / "config.yaml").read_text() == before


@pytest.mark.parametrize("change, named", [({"objective": "rae"}, "objective: 'crl' -> 'rae'"),
                                           ({"feature_dim": 20}, "feature_dim: 50 -> 20")])
def test_pretrain_resume_with_other_settings_is_refused_before_writing(encoder_run, smoke_dataset, change, named):
    from crl.pretrain import pretrain

    before = {p.name: p.stat().st_mtime_ns for p in encoder_run.iterdir()}
    cfg = build(PretrainConfig, "smoke", data=str(smoke_dataset), out=str(encoder_run), max_steps=2, resume="last",
                **change)
    with pytest.raises(UserError, match="--resume: the run in .* was trained with other settings") as error:
        pretrain(cfg)
    assert named in str(error.value)
    assert {p.name: p.stat().st_mtime_ns for p in encoder_run.iterdir()} == before


def test_pretrain_resume_on_a_dataset_collected_again_at_its_path_is_refused(tmp_path):
    """Case: the dataset at the same path recollected with another seed; the resume trained on the other data and
    rewrote data_fingerprint.txt (the encoder differed in 22 of 22 tensors)."""
    from crl.collect import collect
    from crl.config import CollectConfig
    from crl.pretrain import pretrain

    data, run = tmp_path / "paired", tmp_path / "run"
    collect(build(CollectConfig, "smoke", out=str(data)), show_progress=False)
    pretrain(build(PretrainConfig, "smoke", data=str(data), out=str(run), max_steps=1))
    collect(build(CollectConfig, "smoke", out=str(data), seed=5, overwrite=True), show_progress=False)
    before = {p.name: p.stat().st_mtime_ns for p in run.iterdir()}
    with pytest.raises(UserError, match="is not the one the run in .* trained on") as error:
        pretrain(build(PretrainConfig, "smoke", data=str(data), out=str(run), max_steps=2, resume="last"))
    assert "\n" not in str(error.value)
    assert {p.name: p.stat().st_mtime_ns for p in run.iterdir()} == before


def test_pretrain_on_damaged_data_points_to_data_check(smoke_dataset, tmp_path):
    from crl.pretrain import pretrain

    data = tmp_path / "paired"
    shutil.copytree(smoke_dataset, data)
    shard = data / "shards" / "shard-00000.h5"
    with h5py.File(shard, "r") as handle:
        chunk = handle["depth"].id.get_chunk_info(0)
    flip_byte(shard, chunk.byte_offset + chunk.size // 2)  # same size: only the chunk's Fletcher-32 notices
    cfg = build(PretrainConfig, "smoke", data=str(data), out=str(tmp_path / "run"))
    with pytest.raises(UserError, match=f"run `crl data check {data}`") as error:
        pretrain(cfg)
    assert "\n" not in str(error.value)


def test_finetune_restores_the_callers_torch_threads_even_when_it_fails(tmp_path):
    from crl.finetune import finetune

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        cfg = build(FinetuneConfig, "smoke", out=str(tmp_path / "none"), encoder_mode="scratch", resume=True,
                    torch_threads=1)
        with pytest.raises(UserError, match="holds no checkpoint"):
            finetune(cfg, show_progress=False)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_evaluate_refuses_a_text_learning_curve_before_touching_its_folder(tmp_path):
    """Clearing an earlier run's figures is tests/faults/test_faults_user_files.py's."""
    from crl.evaluate import evaluate

    out = tmp_path / "eval"
    text = tmp_path / "text.txt"
    text.write_text("not a log")
    cfg = build(EvaluateConfig, "smoke", policies=["scripted"], out=str(out), episodes=1, learning_curves=[str(text)])
    with pytest.raises(UserError, match="is not a CSV log"):
        evaluate(cfg, show_progress=False)
    assert not out.exists(), "refused before anything was written"


def test_a_figure_path_without_suffix_is_reported_as_written(smoke_dataset, tmp_path):
    from crl.data import view

    written = view(smoke_dataset, tmp_path / "adir")
    assert written == tmp_path / "adir.png" and written.is_file()


def test_pretrain_resume_last_skips_a_truncated_last_checkpoint(encoder_run):
    from crl.pretrain.train import resolve_resume

    last = encoder_run / "checkpoints" / "last.ckpt"
    (epoch,) = (encoder_run / "checkpoints").glob("epoch*.ckpt")
    assert resolve_resume("last", encoder_run) == str(last)
    last.write_bytes(last.read_bytes()[:1000])  # killed while Lightning wrote it
    assert resolve_resume("last", encoder_run) == str(epoch)
    epoch.write_bytes(b"")
    with pytest.raises(UserError, match="is damaged or truncated"):
        resolve_resume("last", encoder_run)


def test_a_pretrain_run_copied_elsewhere_resumes_from_its_newest_checkpoint_each_time(encoder_run, smoke_dataset):
    """Issue 35: the copy wrote last-v1.ckpt beside the copied last.ckpt, and its next resume read the stale one."""
    from crl.pretrain import pretrain

    def resumed(steps: int):
        return pretrain(build(PretrainConfig, "smoke", data=str(smoke_dataset), out=str(encoder_run), resume="last",
                              max_epochs=20, max_steps=steps), show_progress=False)

    first = resumed(8)
    second = resumed(12)  # encoder_run is a copy of another run's folder
    assert first.global_step == 8 and second.global_step == 12
    assert not list((encoder_run / "checkpoints").glob("last-v*.ckpt"))


def test_a_run_without_its_config_yaml_refuses_resume(encoder_run, policy_run, smoke_dataset, smoke_encoder):
    """Case 6: without config.yaml, `--resume last --objective rae` continued a crl run as rae."""
    from crl.finetune import finetune
    from crl.pretrain import pretrain

    for run in (encoder_run, policy_run):
        (run / "config.yaml").unlink()
    before = {p.name: p.stat().st_mtime_ns for p in encoder_run.iterdir()}
    with pytest.raises(UserError, match="--resume: the run in .* has no config.yaml, so its settings can't be checked"):
        pretrain(build(PretrainConfig, "smoke", data=str(smoke_dataset), out=str(encoder_run), max_steps=2,
                       resume="last", objective="rae"))
    assert {p.name: p.stat().st_mtime_ns for p in encoder_run.iterdir()} == before
    with pytest.raises(UserError, match="has no config.yaml"):
        finetune(build(FinetuneConfig, "smoke", out=str(policy_run), encoder=str(smoke_encoder),
                       encoder_mode="frozen", episodes=3, resume=True), show_progress=False)
    assert not (policy_run / "config.yaml").exists()


def test_probe_is_refused_while_another_process_writes_the_encoders_run(encoder_run, smoke_dataset, tmp_path):
    """Case 4: probe read the encoder a `pretrain --resume` was about to replace, and wrote its probe.json."""
    from crl.locks import folder_lock
    from crl.pretrain import probe

    with folder_lock(encoder_run, "pretrain run folder"):  # as the resumed pretrain holds it
        with pytest.raises(UserError, match="is being written by another crl process"):
            probe(encoder_run / "encoder.pt", smoke_dataset, tmp_path / "probe")
    assert not (tmp_path / "probe" / "probe.json").exists()
    assert probe(encoder_run / "encoder.pt", smoke_dataset, tmp_path / "probe").files


def test_finetune_resume_takes_its_encoder_however_spelt_and_refuses_another(smoke_encoder, tmp_path, monkeypatch):
    """Minor of issue 25: the same encoder spelt as another path was refused on resume."""
    import torch.nn

    from crl.finetune import finetune
    from crl.nets import read_encoder_file, save_encoder

    monkeypatch.chdir(tmp_path)
    (tmp_path / "pre").mkdir()
    shutil.copy(smoke_encoder, tmp_path / "pre" / "encoder.pt")
    shutil.copy(f"{smoke_encoder}.sha256", tmp_path / "pre" / "encoder.pt.sha256")
    (tmp_path / "link.pt").symlink_to(tmp_path / "pre" / "encoder.pt")
    loaded = read_encoder_file(smoke_encoder)
    torch.nn.init.zeros_(next(loaded.encoder.parameters()))
    save_encoder(tmp_path / "other.pt", loaded.encoder, loaded.decoder, loaded.metadata)

    def run(encoder, episodes):
        cfg = build(FinetuneConfig, "smoke", out=str(tmp_path / "run"), encoder=encoder, encoder_mode="frozen",
                    eval_episodes=0, episodes=episodes, resume=episodes > 1)
        return finetune(cfg, show_progress=False)

    run(str(tmp_path / "pre" / "encoder.pt"), 1)
    for episodes, spelling in enumerate(("pre/encoder.pt", "./pre/encoder.pt", "link.pt", "pre/../pre/encoder.pt"),
                                        start=2):
        assert run(spelling, episodes).resumed_from_episode == episodes - 1, spelling
    monkeypatch.chdir(tmp_path / "pre")  # the checkpoint's relative path was the last launch's, from tmp_path
    assert run("encoder.pt", 6).resumed_from_episode == 5
    with pytest.raises(UserError, match=r"was made with other settings \(encoder\)"):
        run(str(tmp_path / "other.pt"), 7)
    shutil.copy(tmp_path / "other.pt", tmp_path / "pre" / "encoder.pt")  # trained again at the same path
    shutil.copy(tmp_path / "other.pt.sha256", tmp_path / "pre" / "encoder.pt.sha256")
    with pytest.raises(UserError, match=r"is not the file the run .* started with \(its sha256 differs"):
        run("encoder.pt", 7)


def _rewritten(path, change) -> None:
    """``change`` applied to the payload, saved again with a sidecar that matches: damage the checksum cannot see."""
    from crl.checksums import replace_with_checksum

    payload = torch.load(path, weights_only=True)
    change(payload)
    temporary = path.with_name(path.name + ".tmp-test")
    torch.save(payload, temporary)
    replace_with_checksum(temporary, path)


def _first(weights: dict) -> str:
    return next(iter(weights))


DAMAGE = {
    "NaN weights": (lambda p: p["actor"].__setitem__(_first(p["actor"]), p["actor"][_first(p["actor"])] * float("nan")),
                    "NaN or infinite"),
    "a missing tensor": (lambda p: p["actor"].pop(_first(p["actor"])), "Missing key"),
    "a tensor of another shape": (lambda p: p["encoder"].__setitem__(_first(p["encoder"]), torch.zeros(3, 3)),
                                  "size mismatch"),
    "a missing entry": (lambda p: p.pop("actor"), "no entry 'actor'"),
    "a value of another type": (lambda p: p.__setitem__("hidden_dim", "x"), "invalid literal"),
}


@pytest.mark.parametrize("damage", list(DAMAGE))
def test_a_checksummed_policy_that_cannot_fly_is_one_line_exit_2(policy_run, crl_in_process, damage):
    """The sidecar matches (the file was written so), yet the payload is not a policy: one line, never a traceback,
    and a policy with NaN weights is not flown as all timeouts with exit 0."""
    change, said = DAMAGE[damage]
    policy = policy_run / "policy.pt"
    _rewritten(policy, change)
    result = crl_in_process("evaluate", "--preset", "smoke", "--policy", f"x={policy}", "--episodes", "1",
                            "--seeds", "1", "--out", str(policy_run.parent / "eval"))
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert said in result.stderr and str(policy) in result.stderr
