"""The command line a new user meets: usage errors, --set, config show, the plan guard, resume, imports.

Usage errors go through the console script's entry point (``crl.cli.main``), most of them in this process (a new
interpreter's imports cost a second a call) and a few through the installed ``crl`` script in a subprocess, as a
user would: each must be exit 2 and one line on stderr, with no traceback, whatever typer version the declared
range allows.
"""

import ast
import importlib.metadata
import json
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from crl.cli import app
from crl.config import CollectConfig, FinetuneConfig, PretrainConfig, ReproduceConfig, SimConfig, build
from crl.errors import UserError
from crl.progress import StageProgress
from crl.reproduce import LONG_RUN_S, confirm_long_run

ROOT = Path(__file__).resolve().parents[1]
CRL = str(Path(sys.executable).with_name("crl"))  # the venv's script, also when the venv is not activated


def crl(*args, cwd=None, timeout=120):
    return subprocess.run([CRL, *map(str, args)], capture_output=True, text=True, timeout=timeout, cwd=cwd)


def one_error_line(result, code=2) -> str:
    assert result.returncode == code, (result.returncode, result.stderr[-2000:])
    assert "Traceback" not in result.stderr, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    return lines[0]


# ---------------------------------------------------------------- usage errors
USAGE_ERRORS = [
    (["nosuch"], "No such command 'nosuch'"),
    (["sim", "nosuch"], "No such command 'nosuch'"),
    (["collect", "--episode", "3"], "--episodes"),  # the typo and its correction
    (["collect", "--episodes", "abc"], "--episodes"),
    (["collect", "--set", "episodes"], "KEY=VALUE"),
    (["data", "info"], "Missing argument"),
    (["data", "check"], "Missing argument"),
    (["data", "view", "x", "--count", "many"], "--count"),
    (["data", "pack", "x"], "Missing argument"),
    (["pretrain", "--max-steps", "x"], "--max-steps"),
    (["probe"], "Missing argument"),
    (["probe", "enc.pt", "data"], "Missing option '--out'"),
    (["finetune", "--nosuch"], "No such option"),
    (["evaluate", "--episodes", "abc"], "--episodes"),
    (["reproduce", "--jobs", "many"], "--jobs"),
    (["sim", "preview", "--seed", "x"], "--seed"),
    (["config", "show"], "Missing argument"),
    (["config", "show", "colect"], "unknown stage 'colect'"),
    (["config", "show", "collect", "--set", "sim.num_uav=3"], "did you mean sim.num_uavs"),
    (["collect", "--set", "episodes=2.7"], "episodes must be an integer, got 2.7"),
    (["collect", "--set", "overwrite=maybe"], "overwrite must be true or false, got 'maybe'"),
    (["evaluate", "--policy", "scripted", "--set", "num_uavs=4"], "did you mean sim.num_uavs"),
]


@pytest.mark.parametrize("args, expected", USAGE_ERRORS, ids=[" ".join(a) for a, _ in USAGE_ERRORS])
def test_usage_errors_are_one_line_and_exit_2(args, expected, crl_in_process):
    line = one_error_line(crl_in_process(*args))
    assert expected in line, line


def test_the_console_script_in_its_own_process_gives_the_same_one_line():
    """What the runs in this process can't see: a library printing as it is imported, or the script's own entry."""
    for args, expected in ((["collect", "--episode", "3"], "--episodes"),  # typer's usage error, before any import
                           (["evaluate", "--policy", "scripted", "--set", "num_uavs=4"], "did you mean sim.num_uavs")):
        line = one_error_line(crl(*args))
        assert expected in line, line


@pytest.mark.parametrize("text, expected", [
    ("episodes: 2.7\n", "episodes must be an integer, got 2.7"),
    ("overwrite: maybe\n", "overwrite must be true or false, got 'maybe'"),
    ("sim:\n  num_uavz: 3\n", "did you mean sim.num_uavs"),
    ("sim: 3\n", "sim must be a mapping"),
    ("variants: {a: 1}\n", "variants must be a list"),
])
def test_bad_yaml_values_are_one_line_and_exit_2(tmp_path, text, expected, crl_in_process):
    (tmp_path / "bad.yaml").write_text(text)
    line = one_error_line(crl_in_process("collect", "--config", tmp_path / "bad.yaml", "--out", tmp_path / "data"))
    assert expected in line and not (tmp_path / "data").exists(), line


def test_an_os_error_on_the_output_path_is_one_line_naming_it(tmp_path, crl_in_process):
    (tmp_path / "file").write_text("not a folder")
    line = one_error_line(crl_in_process("sim", "preview", "--out", tmp_path / "file" / "p.png"), code=1)
    assert str(tmp_path / "file") in line, line


def test_bare_groups_print_their_help(crl_in_process):
    for args in ([], ["data"], ["config"]):
        result = crl_in_process(*args)
        assert result.returncode == 0 and "Usage:" in result.stdout, result.stderr


# ---------------------------------------------------------------- --set and YAML typing
def test_set_values_are_typed_by_their_field():
    cfg = build(CollectConfig, "smoke", sets=[
        "sim.num_uavs=3", "collect.episodes=4", "sim.weather_intensity=1e-3", "overwrite=yes", "variants=cube,none",
        "sim.arena=[4, 5]", "sim.flight_band=[2, 6]", "ray_address=null", "episodes_per_shard=2.0",
    ])
    assert (cfg.sim.num_uavs, cfg.episodes, cfg.episodes_per_shard) == (3, 4, 2)
    assert cfg.sim.weather_intensity == 0.001 and cfg.overwrite is True and cfg.ray_address is None
    assert cfg.variants == ["cube", "none"] and cfg.sim.arena == (4.0, 5.0) and cfg.sim.flight_band == (2.0, 6.0)
    assert build(PretrainConfig, "smoke", sets=["devices=2", "variants=[cube, sphere]"]).devices == "2"


@pytest.mark.parametrize("assignment, message", [
    ("episodes=2.7", "episodes must be an integer, got 2.7"),
    ("episodes=true", "episodes must be an integer"),
    ("overwrite=maybe", "overwrite must be true or false"),
    ("sim.arena=[1, 2, 3]", "sim.arena must be a list of 2 numbers"),
    ("sim.image_size=big", "sim.image_size must be an integer"),
    ("policy=[a, b]", "policy must be text"),
    ("seed=", "seed needs a value"),
    ("num_uavs=3", "did you mean sim.num_uavs?"),
    ("episodez=3", "did you mean episodes?"),
])
def test_set_refuses_wrong_types_and_unknown_keys(assignment, message):
    with pytest.raises(UserError, match=re.escape(message)):
        build(CollectConfig, "smoke", sets=[assignment])


def test_set_adds_to_reproduce_stage_overrides():
    preset = build(ReproduceConfig, "cpu").pretrain
    cfg = build(ReproduceConfig, "cpu", sets=["pretrain.lr=1e-4", "collect.sim.num_uavs=4"])
    assert cfg.pretrain == {**preset, "lr": 1e-4} and cfg.collect["sim"] == {"num_uavs": 4}


def test_flags_are_overridden_by_set():
    assert build(CollectConfig, "smoke", sets=["episodes=5"], episodes=3).episodes == 5


# ---------------------------------------------------------------- config show
def test_config_show_prints_the_set_value():
    result = CliRunner().invoke(app, ["config", "show", "collect", "--preset", "smoke", "--set", "sim.num_uavs=3"])
    assert result.exit_code == 0, result.output
    assert yaml.safe_load(result.stdout)["sim"]["num_uavs"] == 3
    assert "\n  num_uavs: 3\n" in result.stdout


@pytest.mark.parametrize("stage, cls, sets", [
    ("sim", SimConfig, ["weather=fog"]),
    ("collect", CollectConfig, ["sim.num_uavs=3", "variants=cube,sphere,none"]),
    ("pretrain", PretrainConfig, ["loss.beta=0.5", "loss.form=authors", "stack=2"]),
    ("finetune", FinetuneConfig, ["encoder_mode=online-crl", "sim.shape=sphere", "intervention_variants=sphere,cube"]),
    ("reproduce", ReproduceConfig, ["collect={episodes: 3}", "finetune_seeds=0,1"]),
])
def test_config_show_round_trips_through_config(tmp_path, stage, cls, sets):
    args = ["config", "show", stage, "--preset", "cpu"] + [a for s in sets for a in ("--set", s)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    (tmp_path / "shown.yaml").write_text(result.stdout)
    expected = build(cls, "cpu", sets=sets)
    for preset in ("smoke", "paper"):  # the file holds every setting: the preset underneath does not matter
        assert build(cls, preset, tmp_path / "shown.yaml") == expected


def test_config_show_names_what_the_stage_would_refuse():
    result = CliRunner().invoke(app, ["config", "show", "finetune"])
    assert result.exit_code != 0 and "encoder_mode: null" in result.stdout
    assert "needs --encoder" in str(result.exception)


@pytest.mark.slow
def test_shown_config_is_what_collect_and_pretrain_run_with(tmp_path, crl_in_process):
    shown = crl_in_process("config", "show", "collect", "--preset", "smoke", "--set", "sim.num_uavs=3",
                "--set", f"out={tmp_path / 'data'}", "--set", "episodes=1")
    assert shown.returncode == 0, shown.stderr
    (tmp_path / "collect.yaml").write_text(shown.stdout)
    ran = crl("collect", "--config", tmp_path / "collect.yaml", "--preset", "paper", cwd=tmp_path)  # the script
    assert ran.returncode == 0, ran.stderr
    manifest = json.loads((tmp_path / "data" / "manifest.json").read_text())
    assert manifest["config"] == yaml.safe_load(shown.stdout) and manifest["num_uavs"] == 3
    # Output is not a terminal here: plain progress lines, no redrawn bar.
    assert "collect: 1/1 episodes (100%)" in ran.stderr and "\r" not in ran.stderr and "\x1b[" not in ran.stderr

    # pretrain takes its dataset from the YAML (no DATA argument) and stores exactly the shown config.
    shown = crl_in_process("config", "show", "pretrain", "--set", f"data={tmp_path / 'data'}", "--set", "max_steps=1",
                "--set", f"out={tmp_path / 'run'}", "--set", "objective=rae")
    assert shown.returncode == 0, shown.stderr
    (tmp_path / "pretrain.yaml").write_text(shown.stdout)
    ran = crl("pretrain", "--config", tmp_path / "pretrain.yaml", "--quiet", timeout=300)
    assert ran.returncode == 0, ran.stderr
    assert (tmp_path / "run" / "config.yaml").read_text() == shown.stdout
    assert "pretrain:" not in ran.stderr and "GPU available" not in ran.stderr and "\r" not in ran.stderr
    assert ran.stderr.strip() == ""  # not even a warning Lightning gives about itself (its LeafSpec deprecation)


# ---------------------------------------------------------------- the plan guard and the default preset
def test_a_plan_above_the_limit_refuses_without_yes(tmp_path, crl_in_process):
    result = crl_in_process("reproduce", "--preset", "paper", "--out", tmp_path / "study")
    line = one_error_line(result)
    assert "--yes" in line and " h " in line, line
    assert "estimated time left" in result.stdout and "pretrain-crl-p0" in result.stdout  # the plan is shown
    assert not (tmp_path / "study").exists()


def test_confirm_long_run():
    confirm_long_run("x", LONG_RUN_S, confirmed=False)  # at the limit: starts
    confirm_long_run("x", LONG_RUN_S + 1, confirmed=True)
    with pytest.raises(UserError, match="add --yes"):
        confirm_long_run("x", LONG_RUN_S + 1, confirmed=False)


def test_a_finetune_above_the_limit_refuses_without_yes(tmp_path, crl_in_process):
    line = one_error_line(crl_in_process("finetune", "--preset", "paper", "--method", "rae", "--out", tmp_path / "run"))
    assert "--yes" in line and not (tmp_path / "run").exists(), line


def test_the_default_preset_is_smoke_and_help_says_so(crl_in_process):
    result = crl("reproduce", "--out", "never", "--dry-run")  # the installed script: its plan, its imports
    assert result.returncode == 0 and result.stdout.startswith("crl reproduce --preset smoke"), result.stderr
    assert "smoke (default" in crl_in_process("collect", "--help").stdout
    assert "crl config show" in crl_in_process("finetune", "--help").stdout


def test_reproduce_device_reaches_pretrain_and_finetune():
    from crl.reproduce import plan

    stages = plan(build(ReproduceConfig, "smoke", out="unused", device="cpu"))
    assert all(s.config.accelerator == "cpu" for s in stages if s.kind == "pretrain")
    assert all(s.config.device == "cpu" for s in stages if s.kind == "finetune")
    assert FinetuneConfig().device == "auto"


# ---------------------------------------------------------------- resume
def test_finetune_resumes_the_same_folder_spelt_another_way(tmp_path, monkeypatch):
    from crl.finetune import finetune

    monkeypatch.chdir(tmp_path)
    settings = dict(encoder_mode="online-crl", eval_episodes=0)
    finetune(build(FinetuneConfig, "smoke", out="runs/x", **settings), show_progress=False)
    for spelling, episodes in (("./runs/x/", 3), (str(tmp_path / "runs" / "x"), 4)):  # and more episodes
        result = finetune(build(FinetuneConfig, "smoke", out=spelling, resume=True, episodes=episodes, **settings),
                          show_progress=False)
        assert result.resumed_from_episode == episodes - 1 and result.episodes == episodes


def test_collect_extends_a_dataset_with_more_episodes(tmp_path, monkeypatch):
    from crl.collect import collect
    from crl.data import check

    monkeypatch.chdir(tmp_path)
    collect(build(CollectConfig, "smoke", out="data", episodes=1), show_progress=False)
    result = collect(build(CollectConfig, "smoke", out="./data/", episodes=2), show_progress=False)
    assert result.shards_skipped == 1 and check(tmp_path / "data").ok
    with pytest.raises(UserError, match="holds 2 episodes"):
        collect(build(CollectConfig, "smoke", out="data", episodes=1), show_progress=False)


# ---------------------------------------------------------------- progress
def test_plain_progress_lines(caplog):
    caplog.set_level("INFO", logger="crl")
    with StageProgress("finetune", 3, show=True, plain=True, interval_s=0) as progress:
        progress.update(1, "return 2.0")
        progress.advance(2)
    lines = [r.getMessage() for r in caplog.records]
    assert lines[0] == "finetune: 0/3 episodes (0%), 0 s elapsed"
    assert lines[1].startswith("finetune: 1/3 episodes (33%)") and "ETA" in lines[1] and lines[1].endswith("return 2.0")
    assert lines[-1].startswith("finetune: 3/3 episodes (100%)") and len(lines) == 3


# ---------------------------------------------------------------- declared imports
def _declared_distributions() -> set[str]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    requirements = project["dependencies"] + [r for extra in project.get("optional-dependencies", {}).values()
                                              for r in extra]
    return {_normalise(re.match(r"[A-Za-z0-9_.-]+", r).group()) for r in requirements}


def _normalise(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _third_party_imports() -> dict[str, str]:
    """Top-level module -> the first file importing it, for every absolute import in src/crl."""
    found = {}
    for path in sorted((ROOT / "src" / "crl").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.partition(".")[0]
                if top != "crl" and top not in sys.stdlib_module_names:
                    found.setdefault(top, str(path.relative_to(ROOT)))
    return found


def test_every_third_party_import_is_declared():
    declared = _declared_distributions()
    providers = importlib.metadata.packages_distributions()
    undeclared = []
    for module, where in _third_party_imports().items():
        # Not installed here (an optional extra): the import name must then be the distribution's.
        distributions = providers.get(module, [module])
        if not any(_normalise(d) in declared for d in distributions):
            undeclared.append(f"{module} ({where}; from {', '.join(distributions)})")
    assert not undeclared, f"imported but not declared in pyproject.toml: {undeclared}"


def test_lightning_tips_are_dropped_and_library_messages_shown_once(capsys):
    import logging

    from crl.progress import _StderrHandler, adopt_lightning_logging, setup_logging

    root = logging.getLogger()
    before = list(root.handlers), root.level
    try:
        setup_logging(logging.INFO)
        adopt_lightning_logging()  # as pretrain does once Lightning is imported
        lightning = logging.getLogger("lightning.pytorch.utilities.rank_zero")
        shown = f"GPU available: False, used: False (test {id(capsys)})"  # a message no earlier test showed
        for _ in range(2):  # two pretrain stages in one reproduce
            lightning.info(shown)
            lightning.info("💡 Tip: For seamless cloud logging, try installing litlogger")
        logging.getLogger("crl.progress").info("pretrain: 1/4 steps")
        logging.getLogger("crl.progress").info("pretrain: 1/4 steps")  # crl's own lines are never deduplicated
        lines = capsys.readouterr().err.splitlines()
        assert lines == [shown, "pretrain: 1/4 steps", "pretrain: 1/4 steps"]
        setup_logging(logging.WARNING)  # --quiet
        lightning.info("TPU available: False")
        assert capsys.readouterr().err == ""
    finally:
        for handler in [h for h in root.handlers if isinstance(h, _StderrHandler)]:
            root.removeHandler(handler)
        root.handlers[:], root.level = before[0], before[1]
        logging.captureWarnings(False)
