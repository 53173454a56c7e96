"""``crl evaluate`` through the command line: a trained policy beside a scripted one, and bad inputs."""

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow  # end-to-end: `pytest -m 'not slow'` is the fast inner loop


def crl(*args):
    return subprocess.run([sys.executable, "-m", "crl", *args], capture_output=True, text=True, timeout=300)


def one_error_line(result, *expected):
    assert result.returncode == 2, (result.stdout, result.stderr[-2000:])
    (line,) = result.stderr.strip().splitlines()
    for text in expected:
        assert text in line, line
    return line


def test_evaluate_a_trained_policy_with_video_and_learning_curves(smoke_policy, tmp_path):
    out = tmp_path / "eval"
    result = crl("evaluate", "--policy", f"crl={smoke_policy}", "--policy", "scripted", "--suite", "cuboids",
                 "--episodes", "2", "--seeds", "2", "--preset", "smoke", "--out", str(out),
                 "--video", str(out / "episode.mp4"), "--learning-curves", str(smoke_policy.parent))
    assert result.returncode == 0, result.stderr[-3000:]
    assert "cuboids: success crl" in result.stdout
    for name in ("trials.csv", "metrics.json", "table.md", "trajectories.png", "distance_speed.png",
                 "learning_curves.png", "episode.mp4"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["labels"] == ["crl", "scripted"]
    assert doc["scenarios"][0]["results"]["crl"]["trials"] == 2 * 2 * 2  # seeds x episodes x UAVs
    table = (out / "table.md").read_text()
    assert "| Four cuboids | Unseen | CRL (ours) |" in table and "| 74.4 | 62.5 |" in table


def test_unknown_suite_exits_2(crl_in_process):
    one_error_line(crl_in_process("evaluate", "--policy", "scripted", "--suite", "moon", "--preset", "smoke"),
                   "unknown suite 'moon'", "shapes", "scale-obstacles")


def test_missing_checkpoint_exits_2(tmp_path, crl_in_process):
    one_error_line(crl_in_process("evaluate", "--policy", str(tmp_path / "nope.pt"), "--preset", "smoke",
                                  "--out", str(tmp_path)),
                   "nope.pt", "does not exist", "scripted, seeker, random")


def test_a_file_that_is_not_a_policy_exits_2(tmp_path, crl_in_process):
    bogus = tmp_path / "policy.pt"
    bogus.write_text("not a checkpoint")
    one_error_line(crl_in_process("evaluate", "--policy", str(bogus), "--preset", "smoke", "--out", str(tmp_path)),
                   "is not a crl policy file")


def test_checkpoint_from_another_image_size_exits_2(smoke_policy, tmp_path):
    # Trained at the smoke preset's 32 px; the cpu preset renders 84 px. A process of its own, as a user runs it:
    # the refusal comes after torch and the policy file are loaded, where a library printing would show.
    one_error_line(crl("evaluate", "--policy", str(smoke_policy), "--preset", "cpu", "--episodes", "1",
                       "--out", str(tmp_path)), "32x32", "84x84", "image_size", "--set sim.image_size=32")


def test_no_policy_exits_2(tmp_path, crl_in_process):
    one_error_line(crl_in_process("evaluate", "--preset", "smoke", "--out", str(tmp_path)), "no policy given")


@pytest.mark.parametrize("flag, value, expected", [("--episodes", "0", "episodes 0"), ("--seeds", "-1", "seeds -1")])
def test_bad_counts_exit_2(flag, value, expected, tmp_path, crl_in_process):
    one_error_line(crl_in_process("evaluate", "--policy", "scripted", flag, value,
                                  "--preset", "smoke", "--out", str(tmp_path)),
                   expected)


def test_a_policy_entry_given_as_data_carries_its_run_into_every_trial(smoke_policy, tmp_path):
    """What ``crl reproduce`` writes: the run travels with the entry; a plain path's run is its file's record."""
    import yaml

    from crl.evaluate.trials_file import read_trials
    from crl.run_identity import Run

    run = {"arm": "crl-frozen", "pretrain_seed": 3, "finetune_seed": 0, "objective": "crl", "encoder_mode": "frozen",
           "algorithm": "sac"}
    config = tmp_path / "evaluate.yaml"
    config.write_text(yaml.safe_dump({"policies": [{"source": str(smoke_policy), "label": "crl-frozen", "run": run},
                                                   f"plain={smoke_policy}", "scripted"]}))
    args = ("--preset", "smoke", "--suite", "shapes", "--episodes", "1", "--seeds", "1")
    result = crl("evaluate", "--config", str(config), *args, "--out", str(tmp_path / "eval"))
    assert result.returncode == 0, result.stderr[-3000:]
    runs = {t["policy"]: Run.of(t) for t in read_trials(tmp_path / "eval" / "trials.csv")}
    assert runs["crl-frozen"] == Run("crl-frozen", 3, 0) and runs["crl-frozen"].objective == "crl"
    assert runs["plain"] == Run("plain", 0, 0)  # the policy file's finetune seed and its encoder's pretrain seed
    assert (runs["plain"].encoder_mode, runs["plain"].algorithm) == ("frozen", "sac")
    assert runs["scripted"] == Run("scripted", None, 0) and runs["scripted"].algorithm == ""
    config.write_text(yaml.safe_dump({"policies": [{"source": str(smoke_policy), "run": {**run, "finetune_seed": 5}}]}))
    one_error_line(crl("evaluate", "--config", str(config), *args, "--out", str(tmp_path / "other")),
                   "was trained with finetune seed 0", "crl-frozen-p3-f5")
