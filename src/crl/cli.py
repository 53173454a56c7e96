"""The ``crl`` command line: a thin layer that builds a config and calls a stage function.

Every stage command reads defaults < ``--preset`` < ``--config file.yaml`` < its flags <
``--set key=value``; ``crl config show STAGE`` prints the result. A UserError or a usage error is
one line on stderr and exit 2; an OS error on a path is one line and exit 1.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import Optional

import typer

import crl
from crl.cli_config import SETTINGS_HELP, config_app
from crl.cli_data import data_app, switch
from crl.cli_options import QuietOption, VerboseOption, setup_cli_logging, stage_options
from crl.config import (
    ENCODER_MODES,
    CollectConfig,
    EvaluateConfig,
    FinetuneConfig,
    PretrainConfig,
    ReproduceConfig,
    SimConfig,
)
from crl.errors import UserError
from crl.evaluate.suites import SCENES, SUITES
from crl.finetune.algorithms import ALGORITHMS
from crl.finetune.methods import METHODS
from crl.plugins import load_plugins
from crl.pretrain.loss_forms import LOSS_FORMS
from crl.pretrain.objectives import OBJECTIVES
from crl.sim.builtin_policies import BUILT_IN_POLICIES
from crl.sim.shapes import SCENE_VARIANTS, SHAPES, variant_names
from crl.sim.weather import WEATHERS

try:
    load_plugins()  # entry-point plug-ins register before the help texts below read the registries
except KeyboardInterrupt:  # a Ctrl-C while a plug-in imports: before main() can catch it
    typer.echo("interrupted", err=True)
    sys.exit(130)

CHOICES = {
    "shapes": SHAPES.names() + SCENE_VARIANTS[:1], "weathers": WEATHERS.names(), "variants": variant_names(),
    "policies": BUILT_IN_POLICIES, "objectives": OBJECTIVES.names(), "loss_forms": LOSS_FORMS.names(),
    "encoder_modes": ENCODER_MODES, "methods": METHODS.names(), "algorithms": ALGORITHMS.names(),
    "suites": SUITES.names(), "scenes": SCENES.names(),
}
"""The registries' names that the config fields' help templates (``Flag("{objectives}.")``) name."""


app = typer.Typer(
    name="crl",
    help=(
        "Causal representation learning of depth images for multi-UAV collision avoidance.\n\n"
        "Every stage runs at --preset smoke unless told otherwise: a seconds-long check, not a study "
        "(--preset cpu: hours on a laptop; paper: the paper's scale). `crl config show STAGE` prints its settings."
    ),
    rich_markup_mode="rich",
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)
sim_app = typer.Typer(help="Look at the simulator.")
app.add_typer(sim_app, name="sim")
app.add_typer(data_app, name="data")
app.add_typer(config_app, name="config")

YesOption = switch(False, "--yes", "-y", help="Start even when the estimate is above 3 hours.")


def _help_without_command(ctx: typer.Context) -> None:
    if ctx.invoked_subcommand is None:
        typer.echo(ctx.get_help())
        raise typer.Exit()


def _version(value: bool) -> None:
    if value:
        typer.echo(f"crl {crl.__version__}")
        raise typer.Exit()


@app.callback(invoke_without_command=True)
def _main(
    ctx: typer.Context,
    version: bool = switch(False, "--version", callback=_version, is_eager=True, help="Print the version."),
) -> None:
    """crl: collect paired depth data, pretrain the CRL encoder, finetune SAC, evaluate."""
    _help_without_command(ctx)


for _group in (sim_app, data_app, config_app):
    _group.callback(invoke_without_command=True)(_help_without_command)


# ---------------------------------------------------------------- sim
@sim_app.command("preview", epilog=SETTINGS_HELP.format(stage="sim"))
@stage_options(SimConfig, CHOICES)
def sim_preview(
    cfg: SimConfig,
    show: bool,
    out: Path = typer.Option(Path("preview.png"), "--out", help="PNG: every UAV's depth view and a top-down map."),
    video: Optional[Path] = typer.Option(None, "--video", help="Also write an MP4 of a scripted episode."),
    overwrite: bool = switch(False, "--overwrite", help="Replace --out and --video if they exist."),
) -> None:
    """Write a picture of one scene (and optionally a video of a scripted episode)."""
    from crl.sim.preview import preview

    for path in preview(cfg, out, video, overwrite):
        if show:  # --quiet: warnings and errors only, on every command
            typer.echo(f"wrote {path}")


# ---------------------------------------------------------------- collect + data
@app.command("collect", epilog=SETTINGS_HELP.format(stage="collect"))
@stage_options(CollectConfig, CHOICES)
def collect_command(
    cfg: CollectConfig,
    show: bool,
) -> None:
    """Fly a behaviour policy and record every instant once per obstacle variant (paired HDF5 shards)."""
    from crl.collect import collect

    try:
        result = collect(cfg, show_progress=show)
    except KeyboardInterrupt:  # typer would turn it into an exit code that main() drops
        typer.echo(f"interrupted: complete shards are kept; rerun the same command to resume {cfg.out}", err=True)
        sys.exit(130)
    if show:
        typer.echo(result.summary())


# ---------------------------------------------------------------- pretrain + probe
@app.command("pretrain", epilog=SETTINGS_HELP.format(stage="pretrain"))
@stage_options(PretrainConfig, CHOICES)
def pretrain_command(
    cfg: PretrainConfig,
    show: bool,
) -> None:
    """Train the encoder: crl pretrain DATA --out runs/NAME (loss weights, devices, precision: --set)."""
    from crl.pretrain import pretrain

    result = pretrain(cfg, show_progress=show)
    if not result.is_global_zero or not show:  # other ranks of a multi-process run wrote nothing; --quiet
        return
    typer.echo(f"wrote {result.encoder_path} (step {result.global_step})")
    if result.probe is not None:
        typer.echo(f"probes: {result.probe.summary()}")


@app.command("probe")
def probe_command(
    encoder: Path = typer.Argument(..., help="encoder.pt from `crl pretrain`."),
    data: Path = typer.Argument(..., help="Dataset folder or packed .h5."),
    out: Path = typer.Option(..., "--out", help="Folder for probe.json and the PNGs."),
    split: str = typer.Option("val", "--split", help="train, val or all (the split the encoder was trained with)."),
    max_samples: int = typer.Option(4096, "--max-samples", help="Instants to embed at most."),
    device: str = typer.Option("auto", "--device", help="cpu, cuda, cuda:N or auto (CUDA when present)."),
    overwrite: bool = switch(
        False, "--overwrite", help="Write into a folder that holds other files (crl never replaces them)."),
    quiet: bool = QuietOption,
    verbose: bool = VerboseOption,
) -> None:
    """Probe an encoder: invariance ratio, shape and d_min/bearing linear probes, pictures."""
    from crl.finetune.train import resolve_device
    from crl.pretrain import probe

    show = setup_cli_logging(quiet, verbose)
    result = probe(encoder, data, out, split=split, max_samples=max_samples, device=str(resolve_device(device)),
                   overwrite=overwrite)
    if not show:
        return
    typer.echo(f"probes: {result.summary()}")
    for path in result.files:
        typer.echo(f"wrote {path}")


# ---------------------------------------------------------------- finetune
@app.command("finetune", epilog=SETTINGS_HELP.format(stage="finetune"))
@stage_options(FinetuneConfig, CHOICES)
def finetune_command(
    cfg: FinetuneConfig,
    show: bool,
    progress: bool = switch(True, "--progress/--no-progress", help="Show the progress bar."),
    yes: bool = YesOption,
) -> None:
    """Train the shared SAC policy online in the simulator: crl finetune --out runs/NAME --encoder ENCODER."""
    from crl.finetune import finetune
    from crl.reproduce import confirm_long_run, estimate_finetune

    confirm_long_run(f"crl finetune --out {cfg.out}", estimate_finetune(cfg), yes)
    result = finetune(cfg, show_progress=show and progress)
    if show:
        typer.echo(result.summary())


# ---------------------------------------------------------------- evaluate + reproduce
@app.command("evaluate", epilog=SETTINGS_HELP.format(stage="evaluate"))
@stage_options(EvaluateConfig, CHOICES)
def evaluate_command(
    cfg: EvaluateConfig,
    show: bool,
    overwrite: bool = switch(
        False, "--overwrite", help="Write into a folder that holds other files (crl never replaces them)."),
) -> None:
    """Fly policies through a scenario suite on the same episodes; write trials, metrics, a table and plots."""
    from crl.evaluate import evaluate

    result = evaluate(cfg, show_progress=show, overwrite=overwrite)
    if show:
        typer.echo(result.summary())
        for path in result.files:
            typer.echo(f"wrote {path}")


@app.command("reproduce", epilog=SETTINGS_HELP.format(stage="reproduce"))
@stage_options(ReproduceConfig, CHOICES)
def reproduce_command(
    cfg: ReproduceConfig,
    show: bool,
    yes: bool = YesOption,
) -> None:
    """The whole study: collect, pretrain four objectives, finetune each, evaluate every suite, REPORT.md.

    A plan estimated above 3 hours is printed and refused unless --yes is given.
    """
    from crl.reproduce import reproduce
    from crl.reproduce.running import STUDY_KEPT, disk_full_in_study

    say = typer.echo if show or cfg.dry_run else lambda *_: None  # --quiet: the plan only when it is the output
    with disk_full_in_study(cfg.out, STUDY_KEPT):  # the study's own files (REPORT.md, configs); stages name theirs
        say(reproduce(cfg, show_progress=show, echo=say, confirmed=yes).summary())


# ---------------------------------------------------------------- the entry point
def _usage_line(error: typer.TyperException) -> str:
    """``crl collect: No such option: --episode Did you mean --episodes?`` on one line."""
    ctx = getattr(error, "ctx", None)
    where = f"{ctx.command_path}: " if ctx is not None else ""
    hint = f" (see {ctx.command_path} --help)" if ctx is not None else ""
    return f"error: {where}{' '.join(error.format_message().split())}{hint}"


def _os_error_line(error: OSError) -> str:
    """A full disk or a read-only --out names the path; the traceback stays behind --verbose."""
    reason = " ".join((error.strerror or str(error)).split())
    paths = [str(p) for p in (error.filename, error.filename2) if p]
    return f"error: {reason}: {' -> '.join(paths)}" if paths else f"error: {reason}"


def _refuse_empty_out(args: list[str]) -> None:
    """``--out ""`` would write into the current directory (``Path("")`` is ``.``), on any command."""
    for arg, following in zip(args, args[1:] + [None]):
        if (arg == "--out" and following is not None and not following.strip()) or (
                arg.startswith("--out=") and not arg.removeprefix("--out=").strip()):
            raise UserError("--out is empty; give a folder or file name, e.g. --out runs/NAME")


def main() -> None:
    """Entry point: a user or usage error is one line on stderr and exit 2; an OS error (a full disk included)
    one line and exit 1."""
    try:
        _refuse_empty_out(sys.argv[1:])
        # Without standalone mode typer returns (not raises) the code of typer.Exit and Ctrl-C.
        code = app(standalone_mode=False)
        sys.exit(code if isinstance(code, int) else 0)
    except UserError as error:
        typer.echo(f"error: {' '.join(str(error).split())}", err=True)
        sys.exit(error.exit_code)
    except typer.TyperException as error:
        # typer >= 0.29 vendors click: its usage errors (unknown option or command, missing argument,
        # bad value) derive from typer.TyperException and carry click's exit code, 2.
        typer.echo(_usage_line(error), err=True)
        sys.exit(getattr(error, "exit_code", 2))
    except typer.Exit as exit_:
        sys.exit(exit_.exit_code)
    except typer.Abort:
        typer.echo("aborted", err=True)
        sys.exit(130)
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        sys.exit(130)
    except OSError as error:
        if logging.getLogger("crl").isEnabledFor(logging.DEBUG):
            raise
        typer.echo(_os_error_line(error), err=True)
        sys.exit(1)
