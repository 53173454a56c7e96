"""The stage commands' per-setting flags, made from the config fields' ``Flag`` metadata (``crl.config.options``).

Users' scripts spell these flags: each stays, and each reaches the setting it names, with the preset,
``--config`` and ``--set`` around it as before.
"""

from dataclasses import dataclass, field

import pytest
import typer.main
from typer.testing import CliRunner

import crl.cli
import crl.cli_options
from crl.cli import app
from crl.cli_options import config_flags
from crl.config import build
from crl.config.options import Flag, field_docs, flag_fields
from crl.errors import UserError

FLAGS = {
    ("sim", "preview"): ["--shape", "--weather", "--seed"],
    ("collect",): ["--out", "--episodes", "--workers", "--variants", "--policy", "--backend", "--ray-address",
                   "--compression", "--seed", "--overwrite"],
    ("pretrain",): ["data", "--out", "--objective", "--variants", "--max-epochs", "--max-steps", "--batch-size", "--lr",
                    "--loss-form", "--resume", "--seed"],
    ("finetune",): ["--out", "--encoder", "--encoder-mode", "--method", "--episodes", "--device", "--resume", "--seed"],
    ("evaluate",): ["--policy", "--suite", "--scene", "--episodes", "--seeds", "--seed", "--out", "--video",
                    "--workers", "--learning-curves"],
    ("reproduce",): ["--out", "--objectives", "--pretrain-seeds", "--finetune-seeds", "--selection", "--jobs",
                     "--suites", "--eval-episodes", "--workers", "--dry-run", "--device", "--backend", "--ray-address"],
}
"""The flags a user's script may spell, pinned: a field that loses its ``Flag`` fails here, not in their script."""


def command(path):
    group = typer.main.get_command(app)
    for name in path:
        group = group.commands[name]
    return group


@pytest.mark.parametrize("path", FLAGS, ids=" ".join)
def test_every_settings_flag_is_on_its_command_with_help_from_its_field(path):
    params = {(p.opts[0] if p.param_type_name == "option" else p.name): p for p in command(path).params}
    assert set(FLAGS[path]) <= set(params), set(FLAGS[path]) - set(params)
    for name in FLAGS[path]:
        text = params[name].help or ""
        assert "{" not in text and "``" not in text, (name, text)  # templates filled, markup plain
    if path == ("collect",):
        assert params["--seed"].help == "Base seed: episode k is seeded from (seed, k) alone."  # the docstring
        assert "Delete a dataset already in --out" in params["--overwrite"].help  # ``out`` reads as its flag
        assert "scripted, seeker, random or oracle (built in" in params["--policy"].help  # a registry's names


@pytest.fixture
def built(monkeypatch):
    """Run a command up to its ``build(...)`` and return the config it made (no stage runs)."""
    made = []

    def capture(*args, **kwargs):
        made.append(build(*args, **kwargs))
        raise UserError("stop")

    monkeypatch.setattr(crl.cli_options, "build", capture)

    def run(*args):
        result = CliRunner().invoke(app, [*map(str, args)])
        assert made and "stop" in str(result.exception), result.output
        return made.pop()

    return run


def test_flags_reach_their_settings(built, tmp_path):
    cfg = built("pretrain", "some/data", "--loss-form", "normalised", "--variants", "cube,sphere", "--max-steps", 3,
                "--lr", "1e-4", "--resume", "last")
    assert (cfg.data, cfg.loss.form, cfg.variants, cfg.max_steps, cfg.lr, cfg.resume) == (
        "some/data", "normalised", ["cube", "sphere"], 3, 1e-4, "last")
    cfg = built("evaluate", "--policy", "scripted", "--policy", "a=x.pt", "--learning-curves", "runs/f", "--seeds", 2)
    assert (cfg.policies, cfg.learning_curves, cfg.seeds) == (["scripted", "a=x.pt"], ["runs/f"], 2)
    cfg = built("sim", "preview", "--shape", "sphere", "--weather", "fog", "--seed", 7)
    assert (cfg.shape, cfg.weather, cfg.seed) == ("sphere", "fog", 7)
    cfg = built("finetune", "--method", "rae", "--resume", "--device", "cpu", "--episodes", 4)
    assert (cfg.method, cfg.resume, cfg.device, cfg.episodes) == ("rae", True, "cpu", 4)
    cfg = built("reproduce", "--pretrain-seeds", "0,1", "--objectives", "crl,rae", "--dry-run", "--jobs", 2)
    assert (cfg.pretrain_seeds, cfg.objectives, cfg.dry_run, cfg.jobs) == ([0, 1], ["crl", "rae"], True, 2)


def test_a_flag_not_given_leaves_the_setting_to_preset_config_and_set(built, tmp_path):
    (tmp_path / "c.yaml").write_text("episodes: 7\noverwrite: true\n")
    cfg = built("collect", "--config", tmp_path / "c.yaml")  # a switch left off does not turn overwrite off
    assert (cfg.episodes, cfg.overwrite, cfg.variants) == (7, True, build(crl.config.CollectConfig, "smoke").variants)
    cfg = built("collect", "--config", tmp_path / "c.yaml", "--episodes", 3, "--set", "workers=2")
    assert (cfg.episodes, cfg.workers) == (3, 2)
    assert built("collect", "--episodes", 3, "--set", "episodes=5").episodes == 5  # --set has the last word
    assert built("evaluate", "--set", "policies=[seeker]").policies == ["seeker"]  # an empty repeat is not given


def test_a_docstring_is_help_and_its_braces_are_not_a_template():
    @dataclass
    class Example:
        count: int = field(default=1, metadata={"flag": Flag()})
        """How many; ``{count}`` of them, unlike ``name``."""
        name: str = field(default="x", metadata={"flag": Flag("{words}.", name="--label")})
        """Not read: the Flag has help."""
        hidden: int = 0
        """No flag."""

    assert field_docs(Example)["hidden"] == "No flag."
    made = {f.path: f for f in flag_fields(Example)}
    assert list(made) == ["count", "name"] and made["name"].option == "--label"
    app_ = typer.Typer()

    @app_.command()
    @config_flags(Example, {"words": ["a", "b", "c"]})
    def show(flags: dict) -> None:
        typer.echo(repr(flags))

    params = {p.opts[0]: p for p in typer.main.get_command(app_).params}
    assert params["--count"].help == "How many; {count} of them, unlike --label."
    assert params["--label"].help == "a, b or c."
    result = CliRunner().invoke(app_, ["--label", "y"])
    assert result.output.strip() == "{'count': None, 'name': 'y'}"


@pytest.mark.parametrize("path", FLAGS, ids=" ".join)
def test_every_stage_command_ends_with_the_common_options(path):
    """One block (crl.cli_options.COMMON) gives every stage command the same five, last, in one order."""
    options = [p.opts[0] for p in command(path).params if p.param_type_name == "option"]
    assert options[-5:] == ["--preset", "--config", "--set", "--quiet", "--verbose"]
    assert "-q" in command(path).params[-2].opts and "-v" in command(path).params[-1].opts


def test_a_command_parameter_that_is_also_a_flag_is_refused():
    with pytest.raises(ValueError, match="seed"):
        @config_flags(crl.config.SimConfig, {"shapes": ["cube"], "weathers": ["clear"]})
        def preview(flags: dict, seed: int = 0) -> None:
            """Two --seed options."""


TYPER_COMPLETION = ("--install-completion", "--show-completion")


def test_no_option_that_takes_no_value_is_shown_as_taking_one():
    """Case: help showed `--overwrite <bool>`, and `--overwrite true` was then refused as an extra argument."""
    import typer.main

    from crl.cli import app

    def walk(command):
        yield command
        for sub in getattr(command, "commands", {}).values():
            yield from walk(sub)

    shown = []
    for command in walk(typer.main.get_command(app)):
        for parameter in command.params:
            # typer's own option class, not click's; its shell-completion options are typer's to render
            if getattr(parameter, "is_flag", False) and parameter.opts[0] not in TYPER_COMPLETION:
                shown.append((command.name, parameter.opts[0], parameter.metavar))
    assert shown and all(metavar == "" for _, _, metavar in shown), [s for s in shown if s[2] != ""]
