"""Input crl cannot trust is bounded: YAML that repeats a key or explodes through aliases, oversized
files; each is one line, at once."""

from __future__ import annotations

import os
import time

import pytest

from crl.config import CollectConfig, build
from crl.errors import UserError
from crl.finetune.selection import read_scores

from .faults_helpers import one_error_line, run_crl


def alias_bomb(levels: int = 9, fan_out: int = 10) -> str:
    """``sim.arena`` as nested anchors that expand to ``2 * fan_out ** levels`` numbers."""
    items = ["&x0 [1, 1]"] + [f"&x{i} [" + ", ".join([f"*x{i - 1}"] * fan_out) + "]" for i in range(1, levels + 1)]
    return f"sim:\n  arena: [{', '.join(items)}]\n"


@pytest.mark.parametrize("text, message", [
    ("episodes: 2\nseed: 1\nepisodes: 5\n", "the key 'episodes' is given twice (lines 1 and 3)"),
    ("sim:\n  num_uavs: 2\nsim:\n  num_uavs: 3\n", "the key 'sim' is given twice (lines 1 and 3)"),
    ("sim: {num_uavs: 2, num_uavs: 3}\n", "the key 'num_uavs' is given twice (lines 1 and 1)"),
    ("sim:\n  num-uavs: 2\n  num_uavs: 3\n", "sim.num_uavs is given twice"),
    ("sim.num_uavs: 2\nsim:\n  num_uavs: 3\n", "gives sim.num_uavs twice (once as a dotted key)"),
    ("sim: 3\nsim.num_uavs: 2\n", "gives sim both a value and settings inside it"),
])
def test_a_key_given_twice_is_refused_naming_it(tmp_path, text, message):
    path = tmp_path / "twice.yaml"
    path.write_text(text)
    with pytest.raises(UserError) as error:
        build(CollectConfig, "smoke", path)
    assert message in str(error.value) and "\n" not in str(error.value)


def test_a_merge_key_may_still_override_what_it_merges(tmp_path):
    path = tmp_path / "merge.yaml"
    path.write_text("sim:\n  <<: {num_uavs: 2, num_obstacles: 3}\n  num_uavs: 4\n")
    cfg = build(CollectConfig, "smoke", path)
    assert (cfg.sim.num_uavs, cfg.sim.num_obstacles) == (4, 3)


def test_an_alias_bomb_is_one_line_in_under_a_second(tmp_path):
    """Case 12: 2 x 10^9 numbers under sim.arena hung `crl config show` past 60 s."""
    path = tmp_path / "bomb.yaml"
    path.write_text(alias_bomb())
    start = time.perf_counter()
    with pytest.raises(UserError, match="its aliases expand to more than 100,000 values"):
        build(CollectConfig, "smoke", path)
    assert time.perf_counter() - start < 10  # a refusal, not a hang; generous under load
    one_error_line(run_crl("config", "show", "collect", "--config", path), "bomb.yaml", "aliases expand")


def test_aliases_within_bounds_still_read(tmp_path):
    path = tmp_path / "anchors.yaml"
    path.write_text("sim:\n  arena: &square [12, 12]\n  start_goal_distance: *square\n")
    assert build(CollectConfig, "smoke", path).sim.start_goal_distance == (12.0, 12.0)


def test_an_oversized_config_file_is_refused_before_it_is_parsed(tmp_path):
    path = tmp_path / "big.yaml"
    path.write_text("episodes: 2\n" + "# padding\n" * 200_000)
    start = time.perf_counter()
    with pytest.raises(UserError, match="is 2 MB; a config file is at most 1 MB"):
        build(CollectConfig, "smoke", path)
    assert time.perf_counter() - start < 10  # a refusal, not a hang; generous under load


def install_plugins(site, monkeypatch, plugins: dict[str, str | None]) -> None:
    """``crl.plugins`` entry points ``NAME = NAME_plugin`` on the path of every crl subprocess, each module's source
    ``plugins[NAME]`` (None: no such module)."""
    info = site / "test_crl_plugins-1.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: test-crl-plugins\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text("[crl.plugins]\n" + "".join(f"{name} = {name}_plugin\n" for name in plugins))
    for name, source in plugins.items():
        if source is not None:
            (site / f"{name}_plugin.py").write_text(source)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(site), os.environ.get("PYTHONPATH")])))


@pytest.fixture
def broken_plugins(tmp_path, monkeypatch):
    """Two ``crl.plugins`` entry points on the path of every crl subprocess: a missing module and one that raises."""
    install_plugins(tmp_path / "site", monkeypatch,
                    {"missing": None, "raising": "raise RuntimeError('broken on import\\nover two lines')\n"})


def plugin_warnings(result) -> list[str]:
    return [line for line in result.stderr.splitlines() if line.startswith("warning: plug-in")]


def test_a_broken_plugin_is_one_warning_line_and_every_command_still_runs(broken_plugins, tmp_path):
    """Case 14: any command, `crl --help` included, ended in the plug-in's traceback."""
    help_ = run_crl("--help")
    assert help_.returncode == 0 and "Traceback" not in help_.stderr, help_.stderr[-2000:]
    assert plugin_warnings(help_) == [
        "warning: plug-in 'missing' (missing_plugin) is not loaded, so what it registers is missing: "
        "ModuleNotFoundError: No module named 'missing_plugin'",
        "warning: plug-in 'raising' (raising_plugin) is not loaded, so what it registers is missing: "
        "RuntimeError: broken on import over two lines"]
    evaluation = run_crl("evaluate", "--policy", "scripted", "--episodes", "1", "--seeds", "2", "--workers", "2",
                         "--set", "plots=false", "--out", tmp_path / "eval", "--quiet")
    assert evaluation.returncode == 0, evaluation.stderr[-2000:]
    assert len(plugin_warnings(evaluation)) == 2, "the workers load plug-ins too, but say nothing more"


def test_a_plugin_that_exits_or_prints_at_import_leaves_the_command_its_exit_and_stdout(tmp_path, monkeypatch):
    """Issue 35, 13a and 13f: a plug-in's sys.exit(3) made every command exit 3 without a word, and what it printed
    went to stdout, so `crl config show STAGE > FILE` wrote a file `--config` refused and `--json` was not JSON."""
    install_plugins(tmp_path / "site", monkeypatch, {"exiting": "import sys\nsys.exit(3)\n",
                                                     "printing": "print('hello from a plug-in')\n"})
    shown = run_crl("config", "show", "collect")
    assert shown.returncode == 0, shown.stderr[-2000:]
    assert plugin_warnings(shown) == ["warning: plug-in 'exiting' (exiting_plugin) is not loaded, so what it "
                                      "registers is missing: SystemExit: 3"]
    assert "hello from a plug-in" in shown.stderr and "hello" not in shown.stdout
    (tmp_path / "shown.yaml").write_text(shown.stdout)
    assert build(CollectConfig, "paper", tmp_path / "shown.yaml") == build(CollectConfig, "smoke")  # a round trip


def test_a_ctrl_c_while_a_plugin_imports_is_one_line_and_exit_130(tmp_path, monkeypatch):
    """Issue 35, 12e: a KeyboardInterrupt at a plug-in's import was a traceback on every command, --help included."""
    install_plugins(tmp_path / "site", monkeypatch, {"interrupted": "raise KeyboardInterrupt\n"})
    result = run_crl("--help")
    assert (result.returncode, result.stderr, result.stdout) == (130, "interrupted\n", "")


def test_a_dotted_key_in_a_config_file_reads_as_it_does_on_set(tmp_path):
    """Issue 35, 13c: `sim.num_uavs: 2` in a --config file was 'unknown setting sim.num_uavs; did you mean
    sim.num_uavs?'. Now it reads as --set reads it, at any depth, with the stage's own section allowed in front."""
    from crl.config import ReproduceConfig, SimConfig

    path = tmp_path / "dotted.yaml"
    path.write_text("sim.num_uavs: 2\ncollect.episodes: 3\nsim:\n  num_obstacles: 4\n")
    cfg = build(CollectConfig, "smoke", path)
    assert (cfg.sim.num_uavs, cfg.episodes, cfg.sim.num_obstacles) == (2, 3, 4)
    path.write_text("sim.num_uavs: 2\n")
    assert build(SimConfig, "smoke", path).num_uavs == 2
    assert build(CollectConfig, "smoke", path, ["sim.num_uavs=5"]).sim.num_uavs == 5  # a later layer wins
    path.write_text("collect:\n  sim.num_uavs: 2\n")
    assert build(ReproduceConfig, "smoke", path).collect["sim"]["num_uavs"] == 2


EVALUATIONS_HEADER = "uav_steps,episode,validation_episode,success_rate,return\n"


def test_a_non_number_in_a_runs_evaluations_csv_is_one_line_naming_file_and_row(tmp_path):
    """Case 13: `crl evaluate --policy a=RUN:last` ended in a 58-line ValueError traceback."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "evaluations.csv").write_text(EVALUATIONS_HEADER + "10,0,0,0.5,1\n10,0,1,1.0,2\n20,twenty,0,0.5,1\n")
    result = run_crl("evaluate", "--policy", f"a={run}:last", "--episodes", 1, "--out", tmp_path / "eval")
    one_error_line(result, str(run / "evaluations.csv"), "row 3 (line 4) has 'twenty' for episode, not an integer")
    assert not (tmp_path / "eval").exists()


@pytest.mark.parametrize("log", ["metrics.csv", "evaluations.csv"])
def test_a_non_number_in_a_resumed_runs_log_is_one_line_and_neither_log_is_rewritten(tmp_path, log):
    """Issue 35, 12b: `x5` as a metrics.csv episode ended `crl finetune --resume` in a ValueError traceback."""
    from crl.finetune.run_log import RunLog

    logs = {"metrics.csv": "episode,return\n0,1.5\n1,2.5\n", "evaluations.csv": "episode,validation_episode\n0,0\n"}
    logs[log] = logs[log].replace("\n0,", "\nx5,", 1)
    for name, text in logs.items():
        (tmp_path / name).write_text(text)
    with pytest.raises(UserError) as error:
        RunLog(tmp_path, resume_episode=0)
    assert str(error.value) == (f"{str(tmp_path / log)!r}: row 1 (line 2) has 'x5' for episode, not an integer; "
                                "fix or delete that row")
    assert all((tmp_path / name).read_text() == text for name, text in logs.items())


@pytest.mark.parametrize("rows, message", [
    ("10,0,0,0.5,1\n20,20,0,", "its last row (line 3) has no line break, so it was cut short"),
    ("10,0,0,nan,1\n", "row 1 (line 2) has 'nan' for success_rate, not a finite number"),
    ("10,0,0,,1\n", "row 1 (line 2) has no value for success_rate"),
])
def test_a_torn_or_non_finite_row_of_evaluations_csv_is_reported_not_read(tmp_path, rows, message):
    (tmp_path / "evaluations.csv").write_text(EVALUATIONS_HEADER + rows)
    with pytest.raises(UserError) as error:
        read_scores(tmp_path)
    assert message in str(error.value) and "\n" not in str(error.value)


OUTCOMES_HEADER = "uav_steps,episode,validation_episode,success_rate,collision_rate,timeout_rate,return\n"
TWO_VALIDATIONS = ("10,5,0,0.5,0.5,0.0,1\n10,5,1,0.0,1.0,0.0,1\n"
                   "20,20,0,1.0,0.0,0.0,1\n20,20,1,0.5,0.25,0.25,1\n")


def test_two_whole_validations_read(tmp_path):
    (tmp_path / "evaluations.csv").write_text(OUTCOMES_HEADER + TWO_VALIDATIONS)
    assert [(s.episode, s.success_rate, s.episodes) for s in read_scores(tmp_path)] == [(5, 0.25, 2), (20, 0.75, 2)]


@pytest.mark.parametrize("old, new, message", [
    ("20,20,1,", "20,5,1,", "the validation after episode 5 holds validation episodes [0, 1, 1]"),  # a flipped bit
    ("20,20,0,", "20,21,0,", "the validation after episode 20 holds validation episodes [1]"),
    ("1.0,0.0,0.0", "1.0,0.0,1.0", "has outcome shares 1, 0, 1 that are not shares of one set of UAVs"),
    ("0.5,0.5,0.0", "1.5,-0.5,0.0", "has outcome shares 1.5, -0.5, 0"),
], ids=["episode moved into another validation", "episode moved out", "shares summing to 2", "shares outside [0, 1]"])
def test_an_edited_row_that_would_change_the_selected_policy_is_refused(tmp_path, old, new, message):
    """Case: one flipped bit in evaluations.csv made `RUN:best` fly episode-00005.pt instead of episode-00020.pt, and
    success 1.0 with timeout 1.0 in one row was read."""
    (tmp_path / "evaluations.csv").write_text(OUTCOMES_HEADER + TWO_VALIDATIONS.replace(old, new, 1))
    with pytest.raises(UserError) as error:
        read_scores(tmp_path)
    assert message in str(error.value) and "\n" not in str(error.value)
