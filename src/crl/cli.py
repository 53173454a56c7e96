"""The ``crl`` command line: a thin layer that builds a config and calls a stage function.

Every command takes ``--preset`` and ``--config file.yaml``; flags override both. A UserError
is printed as one line and exits 2.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer

import crl
from crl.errors import UserError

app = typer.Typer(
    name="crl",
    help="Causal representation learning of depth images for multi-UAV collision avoidance.",
    rich_markup_mode="rich",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)
sim_app = typer.Typer(help="Look at the simulator.", no_args_is_help=True)
data_app = typer.Typer(help="Inspect, validate, view and pack paired datasets.", no_args_is_help=True)
app.add_typer(sim_app, name="sim")
app.add_typer(data_app, name="data")

PresetOption = typer.Option("paper", "--preset", help="Scale preset: smoke, cpu or paper.")
ConfigOption = typer.Option(None, "--config", help="YAML file of settings (between preset and flags).")


def _version(value: bool) -> None:
    if value:
        typer.echo(f"crl {crl.__version__}")
        raise typer.Exit()


@app.callback()
def _main(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version."),
) -> None:
    """crl: collect paired depth data, pretrain the CRL encoder, finetune SAC, evaluate."""


# ---------------------------------------------------------------- sim
@sim_app.command("preview")
def sim_preview(
    out: Path = typer.Option(Path("preview.png"), "--out", help="PNG: every UAV's depth view and a top-down map."),
    video: Optional[Path] = typer.Option(None, "--video", help="Also write an MP4 of a scripted episode."),
    shape: Optional[str] = typer.Option(None, "--shape", help="Obstacle shape (cube, sphere, triangle, ...)."),
    weather: Optional[str] = typer.Option(None, "--weather", help="clear, rain, snow, dust or fog."),
    weather_intensity: Optional[float] = typer.Option(None, "--weather-intensity", help="0..1."),
    uavs: Optional[int] = typer.Option(None, "--uavs", help="Number of UAVs."),
    obstacles: Optional[int] = typer.Option(None, "--obstacles", help="Number of obstacles."),
    image_size: Optional[int] = typer.Option(None, "--image-size", help="Depth image side in pixels."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Scene seed."),
    preset: str = PresetOption,
    config: Optional[Path] = ConfigOption,
) -> None:
    """Write a picture of one scene (and optionally a video of a scripted episode)."""
    from crl.config import SimConfig, build
    from crl.sim.preview import preview

    sim = build(
        SimConfig, preset, config, shape=shape, weather=weather, weather_intensity=weather_intensity,
        num_uavs=uavs, num_obstacles=obstacles, image_size=image_size, seed=seed,
    )
    written = preview(sim, out, video)
    for path in written:
        typer.echo(f"wrote {path}")


# ---------------------------------------------------------------- collect + data (owner: data/collect)


# ---------------------------------------------------------------- pretrain (owner: pretrain)


# ---------------------------------------------------------------- finetune (owner: finetune)


# ---------------------------------------------------------------- evaluate + reproduce (owner: evaluate)


def main() -> None:
    """Entry point: user errors become one line on stderr and exit code 2."""
    try:
        app(standalone_mode=False)
    except UserError as error:
        typer.echo(f"error: {error}", err=True)
        sys.exit(2)
    except typer.Exit as exit_:
        sys.exit(exit_.exit_code)
    except typer.Abort:
        typer.echo("aborted", err=True)
        sys.exit(130)
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        sys.exit(130)
    except Exception as error:  # click usage errors carry their own exit code
        import click

        if isinstance(error, click.exceptions.ClickException):
            error.show()
            sys.exit(error.exit_code)
        raise
