"""``crl data``: inspect, validate, view, pack and export paired datasets (the group ``crl.cli`` mounts).

``_one_of`` and ``QuietOption`` live here because both this group and ``crl.cli`` use them.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Optional

import typer

from crl.errors import UserError, check_choice


def _one_of(names) -> str:
    """Choices as help text, read from the registries (a registered plug-in shows up here)."""
    names = list(names)
    return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} or {names[-1]}"



data_app = typer.Typer(help="Inspect, validate, view, pack and export paired datasets.")

DatasetArgument = typer.Argument(..., help="Dataset folder or packed .h5 file.")


def switch(default: bool, *names: str, **options):
    """An option that takes no value: typer's help would print it as ``--overwrite <bool>``, which reads as if it
    took ``--overwrite true`` (refused as an extra argument)."""
    return typer.Option(default, *names, metavar="", **options)


QuietOption = switch(False, "--quiet", "-q", help="Warnings and errors only; no progress.")


@data_app.command("info")
def data_info(
    path: Path = DatasetArgument,
    as_json: bool = switch(False, "--json", help="Print one JSON object (sizes in bytes) for scripts."),
) -> None:
    """Rows, episodes, variants, image size, size on disk, compression ratio and config."""
    import json

    from crl.data import info

    found = info(path)
    typer.echo(json.dumps(found.to_dict(), indent=2) if as_json else found.describe())


AUTO_WORKERS_BYTES = 128 * 2**20
"""Above this size ``crl data check`` checks shards in parallel by default (measured on 2 cores: 2 workers took 5.6 s
against 7.6 s at 225 MiB, and 2.7 s against 1.2 s at 1 MiB, where starting them is most of the time)."""


@data_app.command("check")
def data_check(path: Path = DatasetArgument, quiet: bool = switch(
        False, "--quiet", "-q", help="Problems only; nothing on stdout for a dataset that is ok."),
        workers: int = typer.Option(0, "--workers", help="Processes checking shards at once (default 0: one per "
                                    "core for a dataset over 128 MiB, else 1; the report is the same whatever the "
                                    "number).")) -> None:
    """Validate schema, checksums, counts, ordering and pairing; exit 1 naming each problem."""
    from crl.data import check
    from crl.data.check import dataset_bytes

    if workers < 0:
        raise UserError(f"--workers must be 0 (automatic) or more, got {workers}")
    if workers == 0:  # a worker's start (a new interpreter, crl's imports) costs seconds: worth it on big data only
        workers = (os.cpu_count() or 1) if dataset_bytes(path) > AUTO_WORKERS_BYTES else 1
    try:
        report = check(path, workers, show_progress=not quiet)
    except KeyboardInterrupt:  # typer would turn it into an exit code that main() drops
        typer.echo(f"interrupted: {path} was only read, nothing changed", err=True)
        sys.exit(130)
    for problem in report.problems:
        typer.echo(f"problem: {problem}", err=True)
    if not report.ok:
        typer.echo(f"{path}: {len(report.problems)} problem(s)", err=True)
        sys.exit(1)  # not typer.Exit: app(standalone_mode=False) in main() returns its code instead of exiting
    if not quiet:
        typer.echo(f"{path}: ok ({report.files_checked} file(s), {report.rows_checked} rows)")


@data_app.command("card")
def data_card(
    path: Path = typer.Argument(..., help="Dataset folder (complete)."),
    license: Optional[str] = typer.Option(
        None, "--license", "--licence", help="Licence, an SPDX id such as cc-by-4.0 (default: what the card says)."),
    author: Optional[str] = typer.Option(None, "--author", help="Who made the dataset (default: what the card says)."),
    author_email: Optional[str] = typer.Option(None, "--author-email", help="Contact (default: what the card says)."),
    quiet: bool = QuietOption,
) -> None:
    """Rewrite the dataset card: README.md (what, how, counts, depth statistics, licence, author) and stats.json."""
    from crl.data.card import CardFields, card

    written = card(path, CardFields(license=license, author=author, author_email=author_email))
    if not quiet:
        typer.echo(f"wrote {', '.join(str(p) for p in written)}")


@data_app.command("view")
def data_view(
    path: Path = DatasetArgument,
    out: Optional[Path] = typer.Option(
        None, "--out",
        help="PNG of rows (default pairs.png), or with --episode an .mp4 or .gif (default episode-K.mp4)."),
    rows: Optional[str] = typer.Option(None, "--rows", help="Comma list of dataset rows (default: spread)."),
    count: int = typer.Option(4, "--count", help="How many rows when --rows is not given."),
    episode: Optional[int] = typer.Option(
        None, "--episode", help="Write a video of this episode: every variant's depth, the map, step, outcome, d_min."),
    uav: Optional[int] = typer.Option(None, "--uav", help="With --episode: only this UAV (default: all of them)."),
    overwrite: bool = switch(False, "--overwrite", help="Replace --out if it exists."),
    quiet: bool = QuietOption,
) -> None:
    """Write a PNG of paired frames (the variants of each row side by side), or a video of one episode."""
    from crl.data.view import view, view_episode

    if episode is None:
        if uav is not None:
            raise UserError("--uav picks a UAV of an episode; give --episode K with it")
        try:
            chosen = [int(r) for r in rows.split(",")] if rows else None
        except ValueError:
            raise UserError(f"--rows {rows!r} must be a comma list of integers, e.g. 0,10,20") from None
        written = view(path, out or Path('pairs.png'), chosen, count, overwrite)
        if not quiet:
            typer.echo(f"wrote {written}")
        return
    if rows is not None:
        raise UserError("--rows and --episode are two kinds of output; give one of them")
    video = view_episode(path, episode, out or Path(f"episode-{episode}.mp4"), uav, overwrite)
    if not quiet:
        typer.echo(f"wrote {video.path} ({video.frames} frames of {video.width} x {video.height} px, one per step)")


@data_app.command("pack")
def data_pack(
    path: Path = typer.Argument(..., help="Dataset folder."),
    out: Path = typer.Argument(..., help="The .h5 file to write."),
    quiet: bool = QuietOption,
) -> None:
    """Join a dataset folder's shards into one self-contained .h5 for sharing."""
    from crl.data import pack

    try:
        written = pack(path, out)
    except KeyboardInterrupt:  # typer would turn it into an exit code that main() drops
        typer.echo(f"interrupted: nothing was written to {out}", err=True)
        sys.exit(130)
    if not quiet:
        typer.echo(f"wrote {written}")


EXPORT_FORMATS = ("minari",)


@data_app.command("export")
def data_export(
    path: Path = DatasetArgument,
    format: str = typer.Option("minari", "--format", help=f"{_one_of(EXPORT_FORMATS)}."),
    variant: Optional[str] = typer.Option(None, "--variant",
                                          help="Obstacle variant to export (default: the flown one)."),
    dataset_id: Optional[str] = typer.Option(
        None, "--dataset-id", help="Minari id (default crl/NAME-VARIANT-v0), written under MINARI_DATASETS_PATH."),
    author: Optional[str] = typer.Option(
        None, "--author", help="Author named in the Minari metadata (default: the dataset card's)."),
    author_email: Optional[str] = typer.Option(
        None, "--author-email", help="Contact in the Minari metadata (default: the dataset card's)."),
    code_permalink: Optional[str] = typer.Option(
        None, "--code-permalink", help="Link to the versioned code that made the data, for the Minari metadata."),
    overwrite: bool = switch(False, "--overwrite", help="Replace a Minari dataset of the same id."),
    quiet: bool = QuietOption,
) -> None:
    """Export one variant for offline-RL tools: a Minari dataset, one episode per UAV flight (crl[rl])."""
    check_choice("export format", format, EXPORT_FORMATS)
    from crl.data.card import CardFields, read_card_fields
    from crl.integrations.minari import Provenance, export_minari

    card = read_card_fields(path) if path.is_dir() else CardFields()  # the dataset card's, where not given
    provenance = Provenance(author or card.author, author_email or card.author_email, code_permalink)
    try:
        exported = export_minari(path, variant=variant, dataset_id=dataset_id, overwrite=overwrite,
                                 provenance=provenance)
    except KeyboardInterrupt:  # typer would turn it into an exit code that main() drops
        typer.echo(f"interrupted: nothing was exported ({dataset_id or 'the Minari dataset'} is as it was)", err=True)
        sys.exit(130)
    if provenance.missing():
        typer.echo(f"note: no {', '.join(provenance.missing())} given; the Minari metadata leaves them empty",
                   err=True)
    if not quiet:
        typer.echo(f"wrote Minari dataset {exported.spec.dataset_id} ({exported.total_episodes} episodes, "
                   f"{exported.total_steps} steps) to {exported.spec.data_path}")
