"""The message rules everywhere: bad input is one line and exit 2, whatever the command; what the
machine refuses is one line naming the path and exit 1; `config show` refuses what its command refuses."""

from __future__ import annotations

import errno
import subprocess
import sys
from pathlib import Path

import pytest
import typer

from crl import cli

from .faults_helpers import one_error_line, run_crl


def commands_with_out() -> list[list[str]]:
    def walk(command, path):
        for name, sub in getattr(command, "commands", {}).items():
            yield from walk(sub, [*path, name])
        if any("--out" in getattr(parameter, "opts", []) for parameter in command.params):
            yield path

    return list(walk(typer.main.get_command(cli.app), []))


def test_every_command_with_out_is_found():
    assert {" ".join(c) for c in commands_with_out()} >= {"collect", "evaluate", "reproduce",
                                                          "sim preview", "data view"}


@pytest.mark.parametrize("command", commands_with_out(), ids=" ".join)
@pytest.mark.parametrize("spelling", [["--out", ""], ["--out", "  "], ["--out="]])
def test_an_empty_out_is_one_line_on_every_command(command, spelling, monkeypatch, capsys):
    """Case 9: `crl collect --out ""` wrote its dataset into the current directory."""
    monkeypatch.setattr(sys, "argv", ["crl", *command, *spelling])
    with pytest.raises(SystemExit) as exit_:
        cli.main()
    assert exit_.value.code == 2
    assert capsys.readouterr().err == "error: --out is empty; give a folder or file name, e.g. --out runs/NAME\n"


@pytest.mark.parametrize("command, folder", [
    (["evaluate", "--policy", "scripted", "--episodes", "1"], "evaluation folder"),
    (["collect", "--preset", "smoke"], "dataset folder"),  # it wrote its dataset into the current directory
])
def test_an_empty_out_from_a_setting_is_refused_before_the_current_directory_is_touched(tmp_path, monkeypatch,
                                                                                        command, folder):
    monkeypatch.chdir(tmp_path)
    result = run_crl(*command, "--set", 'out=""', "--quiet")
    one_error_line(result, f"the {folder} is empty")
    assert list(tmp_path.iterdir()) == []


def test_config_show_refuses_a_study_stage_setting_that_reproduce_refuses(tmp_path):
    """Case 17: `config show` exited 0 on a key that `crl reproduce` refuses."""
    show = run_crl("config", "show", "reproduce", "--set", "pretrain.nosuch.deep=1")
    run = run_crl("reproduce", "--dry-run", "--set", "pretrain.nosuch.deep=1", "--out", tmp_path / "study")
    assert one_error_line(show, "unknown setting 'pretrain.nosuch'") == one_error_line(run)


def test_a_lock_file_that_is_a_folder_is_an_os_error(tmp_path):
    """Case 16: it exited 2 as if the input were bad. Issue 35, 13d: it blamed the folder, not its lock file."""
    (tmp_path / "eval" / ".crl-lock").mkdir(parents=True)
    result = run_crl("evaluate", "--policy", "scripted", "--episodes", "1", "--out", tmp_path / "eval")
    one_error_line(result, "can't write evaluation folder's lock file (is a directory)",
                   str(tmp_path / "eval" / ".crl-lock"), code=1)


FULL_ARTIFACT_WRITE = """
import resource, signal, sys
import torch
from crl.artifacts import ArtifactFormat, write_artifact
from crl.errors import DiskFullError, disk_full_is_user_error
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG instead of killing
resource.setrlimit(resource.RLIMIT_FSIZE, (64 * 1024, resource.RLIM_INFINITY))
try:
    with disk_full_is_user_error(sys.argv[1], "kept"):
        write_artifact(sys.argv[1] + "/policy.pt", ArtifactFormat("f", 1, "file", "-"), {"w": torch.zeros(100_000)})
except DiskFullError as error:
    print(error)
"""


def test_a_full_disk_while_an_artifact_is_written_is_the_disk_full_line(tmp_path):
    """Issue 35, 12f: torch.save reports a full disk as a RuntimeError (`file write failed`), which reached the user
    as a 27-line traceback from finetune; a file size limit fails a write as a full disk does (EFBIG)."""
    result = subprocess.run([sys.executable, "-c", FULL_ARTIFACT_WRITE, str(tmp_path)], capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 0 and "Traceback" not in result.stderr, result.stderr[-2000:]
    assert result.stdout == f"no space left writing {str(tmp_path)!r} (File too large); kept\n"
    assert sorted(path.name for path in tmp_path.iterdir()) == []  # nor a temporary left


def no_space(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")  # as write() reports it: no file name


def test_a_full_disk_before_a_finetunes_first_checkpoint_does_not_advise_resume(tmp_path, monkeypatch):
    """Issue 35: it advised --resume, which a run without a checkpoint then refuses."""
    from crl.config import FinetuneConfig, build
    from crl.errors import DiskFullError
    from crl.finetune import train

    monkeypatch.setattr(train, "write_checkpoint", no_space)
    with pytest.raises(DiskFullError) as error:
        train.finetune(build(FinetuneConfig, "smoke", out=str(tmp_path / "run"), eval_episodes=0, encoder="random"),
                       show_progress=False)
    assert str(error.value).endswith("no checkpoint was written yet: free some space and run it again (without "
                                     "--resume)")


def test_a_full_disk_in_view_and_probe_names_the_output_and_leaves_no_picture(smoke_dataset, smoke_encoder,
                                                                               tmp_path, monkeypatch):
    """Issue 35: both said only 'File too large' (view could leave a 0-byte PNG)."""
    from crl.data.view import view
    from crl.errors import DiskFullError
    from crl.pretrain import probes

    monkeypatch.setattr("matplotlib.figure.Figure.savefig", no_space)
    with pytest.raises(DiskFullError, match=r"no space left writing .*pairs.png.*nothing was written"):
        view(smoke_dataset, tmp_path / "pairs.png")
    assert not list(tmp_path.iterdir())
    monkeypatch.setattr(probes, "_probe", no_space)
    with pytest.raises(DiskFullError, match=r"no space left writing .*probe.* probe.json is written last"):
        probes.probe(smoke_encoder, smoke_dataset, tmp_path / "probe")


def test_a_full_disk_during_evaluate_names_the_folder_and_what_was_kept(tmp_path, monkeypatch, capsys):
    """Case 15: it printed 'No space left on device' alone."""
    from crl.evaluate import runner

    monkeypatch.setattr(runner, "atomic_write_text", no_space)
    out = tmp_path / "eval"
    monkeypatch.setattr(sys, "argv", ["crl", "evaluate", "--policy", "scripted", "--episodes", "1", "--seeds", "1",
                                      "--set", "plots=false", "--out", str(out), "--quiet"])
    with pytest.raises(SystemExit) as exit_:
        cli.main()
    assert exit_.value.code == 1
    assert capsys.readouterr().err == (f"error: no space left writing {str(out)!r} (No space left on device); an "
                                       "evaluation writes its files at its end, so none is complete: free some space "
                                       "and run it again\n")


def test_a_full_disk_during_reproduce_names_the_stage_folder_and_says_the_same_command_goes_on(tmp_path, monkeypatch):
    """Case 15 for reproduce: a stage's own advice (--resume) becomes the study's, and its marker's write is named."""
    from crl.config import ReproduceConfig, build
    from crl.errors import DiskFullError
    from crl.reproduce import plan, running
    from crl.reproduce import stages as kinds

    stages = {stage.kind: stage for stage in plan(build(ReproduceConfig, "smoke", out=str(tmp_path / "study")))}

    def pretrain_fills_the_disk(config, **kwargs):
        raise DiskFullError(config.out, "No space left on device", "continue with --resume last")

    monkeypatch.setattr(kinds, "collect", no_space)
    monkeypatch.setattr(kinds, "pretrain", pretrain_fills_the_disk)
    monkeypatch.setattr(running, "atomic_write_text", no_space)
    for kind, where in [("collect", stages["collect"].config.out), ("pretrain", stages["pretrain"].config.out)]:
        with pytest.raises(DiskFullError) as error:
            running.run_stage(stages[kind], show_progress=False)
        assert str(error.value) == (f"no space left writing {str(where)!r} (No space left on device); stage "
                                    f"{stages[kind].id} did not finish and "
                                    f"resumes from what it kept; {running.STUDY_KEPT}")
    with pytest.raises(DiskFullError, match="stage .* finished but has no marker, so it runs again") as error:
        running._mark(tmp_path / "study", stages["collect"], 1.0, "done", {})
    assert error.value.where == str(running._marker(tmp_path / "study", stages["collect"]))


def test_quiet_commands_print_nothing_on_success(tmp_path, smoke_dataset, monkeypatch, capsys):
    """Minor: `crl evaluate --quiet` printed its summary; `crl data check` had no --quiet. collect and the data
    commands that write printed their `wrote` line under --quiet too."""
    for argv in (["evaluate", "--policy", "scripted", "--episodes", "1", "--seeds", "1", "--set", "plots=false",
                  "--out", str(tmp_path / "eval"), "--quiet"], ["data", "check", str(smoke_dataset), "--quiet"],
                 ["collect", "--episodes", "1", "--out", str(tmp_path / "data"), "--quiet"],
                 ["data", "view", str(smoke_dataset), "--out", str(tmp_path / "view.png"), "--quiet"],
                 ["data", "pack", str(smoke_dataset), str(tmp_path / "packed.h5"), "--quiet"]):
        monkeypatch.setattr(sys, "argv", ["crl", *argv])
        with pytest.raises(SystemExit) as exit_:
            cli.main()
        assert exit_.value.code == 0 and capsys.readouterr().out == ""
    assert (tmp_path / "eval" / "table.md").is_file() and (tmp_path / "packed.h5").is_file()


@pytest.mark.parametrize("kind", ["a FIFO", "a folder", "a device"])
def test_a_config_that_is_not_a_regular_file_says_what_it_is(tmp_path, crl_in_process, kind):
    """Case: `--config` given a FIFO, a folder or /dev/null said the file "does not exist" (a FIFO could block)."""
    import os

    path = {"a FIFO": tmp_path / "fifo", "a folder": tmp_path, "a device": Path(os.devnull)}[kind]
    if kind == "a FIFO":
        os.mkfifo(path)
    result = crl_in_process("collect", "--config", str(path), "--out", str(tmp_path / "out"))
    (line,) = result.stderr.strip().splitlines()
    assert result.returncode == 2 and str(path) in line and "does not exist" not in line
    assert ("is a folder" if kind == "a folder" else "is not a regular file") in line
