"""The message rules everywhere: bad input is one line and exit 2, whatever the command; what the
machine refuses is one line naming the path and exit 1; `config show` refuses what its command refuses."""

from __future__ import annotations

import sys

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
    assert {" ".join(c) for c in commands_with_out()} >= {"collect", "evaluate", "reproduce", "sim preview", "data view"}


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
    """Case 16: it exited 2 as if the input were bad."""
    (tmp_path / "eval" / ".crl-lock").mkdir(parents=True)
    result = run_crl("evaluate", "--policy", "scripted", "--episodes", "1", "--out", tmp_path / "eval")
    one_error_line(result, "can't write evaluation folder (is a directory)", str(tmp_path / "eval" / ".crl-lock"),
                   code=1)
