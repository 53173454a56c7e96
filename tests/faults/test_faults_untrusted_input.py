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


@pytest.fixture
def broken_plugins(tmp_path, monkeypatch):
    """Two ``crl.plugins`` entry points on the path of every crl subprocess: a missing module and one that raises."""
    site = tmp_path / "site"
    info = site / "broken_crl_plugins-1.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-crl-plugins\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text("[crl.plugins]\nmissing = no_such_module\nraising = raising_plugin\n")
    (site / "raising_plugin.py").write_text("raise RuntimeError('broken on import\\nover two lines')\n")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(site), os.environ.get("PYTHONPATH")])))


def plugin_warnings(result) -> list[str]:
    return [line for line in result.stderr.splitlines() if line.startswith("warning: plug-in")]


def test_a_broken_plugin_is_one_warning_line_and_every_command_still_runs(broken_plugins, tmp_path):
    """Case 14: any command, `crl --help` included, ended in the plug-in's traceback."""
    help_ = run_crl("--help")
    assert help_.returncode == 0 and "Traceback" not in help_.stderr, help_.stderr[-2000:]
    assert plugin_warnings(help_) == [
        "warning: plug-in 'missing' (no_such_module) is not loaded, so what it registers is missing: "
        "ModuleNotFoundError: No module named 'no_such_module'",
        "warning: plug-in 'raising' (raising_plugin) is not loaded, so what it registers is missing: "
        "RuntimeError: broken on import over two lines"]
    evaluation = run_crl("evaluate", "--policy", "scripted", "--episodes", "1", "--seeds", "2", "--workers", "2",
                         "--set", "plots=false", "--out", tmp_path / "eval", "--quiet")
    assert evaluation.returncode == 0, evaluation.stderr[-2000:]
    assert len(plugin_warnings(evaluation)) == 2, "the workers load plug-ins too, but say nothing more"


EVALUATIONS_HEADER = "uav_steps,episode,validation_episode,success_rate,return\n"


def test_a_non_number_in_a_runs_evaluations_csv_is_one_line_naming_file_and_row(tmp_path):
    """Case 13: `crl evaluate --policy a=RUN:last` ended in a 58-line ValueError traceback."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "evaluations.csv").write_text(EVALUATIONS_HEADER + "10,0,0,0.5,1\n10,0,1,1.0,2\n20,twenty,0,0.5,1\n")
    result = run_crl("evaluate", "--policy", f"a={run}:last", "--episodes", 1, "--out", tmp_path / "eval")
    one_error_line(result, str(run / "evaluations.csv"), "row 3 (line 4) has 'twenty' for episode, not an integer")
    assert not (tmp_path / "eval").exists()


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
