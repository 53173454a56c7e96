"""``crl config``: the settings every stage command reads, and ``crl config show`` (the group ``crl.cli`` mounts).

The ``--preset``, ``--config`` and ``--set`` options live here beside the command that prints what
they make: ``crl.cli``'s stage commands take the same three.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from crl.errors import check_choice

DEFAULT_PRESET = "smoke"
"""What runs without --preset: a seconds-long check that the command works, never a long job."""

config_app = typer.Typer(help="See the settings a stage runs with.")

SETTINGS_HELP = (
    "Settings come from defaults < --preset < --config < flags < --set; "
    "`crl config show {stage} --preset P` prints every setting with its value."
)
PresetOption = typer.Option(
    DEFAULT_PRESET, "--preset",
    help="Scale: smoke (default; seconds, checks that it runs), cpu (hours on a laptop), paper (the paper's scale) or "
         "gpu (the paper's scale; for reproduce, a powered study for one GPU node: docs/gpu.md).",
)
ConfigOption = typer.Option(None, "--config", help="YAML file of settings, e.g. from `crl config show`.")
SetOption = typer.Option(
    None, "--set", metavar="KEY=VALUE",
    help="Any setting, e.g. --set sim.num_uavs=4 (repeatable; values are YAML: 3, 1e-3, true, cube,sphere).",
)


# ---------------------------------------------------------------- config
STAGES = ("sim", "collect", "pretrain", "finetune", "evaluate", "reproduce")


def _stage_class(stage: str):
    from crl import config

    check_choice("stage", stage, STAGES)
    return {"sim": config.SimConfig, "collect": config.CollectConfig, "pretrain": config.PretrainConfig,
            "finetune": config.FinetuneConfig, "evaluate": config.EvaluateConfig,
            "reproduce": config.ReproduceConfig}[stage]


@config_app.command("show")
def config_show(
    stage: str = typer.Argument(..., help=f"One of: {', '.join(STAGES)} (sim: `crl sim preview`)."),
    preset: str = PresetOption,
    config: Optional[Path] = ConfigOption,
    sets: Optional[list[str]] = SetOption,
) -> None:
    """Print, as YAML, every setting the stage would run with; pass it back with --config.

    A setting the stage would refuse (e.g. finetune's frozen mode without an encoder) is printed
    and named on stderr, with exit 2.
    """
    from crl.config import build, config_yaml, validate

    cfg = build(_stage_class(stage), preset, config, sets, check=False)
    typer.echo(config_yaml(cfg), nl=False)
    validate(cfg)
    if stage in STAGE_CHECKS:
        STAGE_CHECKS[stage](cfg)


def _plan_study(cfg) -> None:
    """A study's per-stage settings (``pretrain.lr``) are checked where it builds each stage's config."""
    from crl.reproduce import plan

    plan(cfg)


STAGE_CHECKS = {"reproduce": _plan_study}
"""What a stage command refuses beyond ``validate()``, so that `config show` refuses it too."""
