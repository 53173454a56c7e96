"""The dataset card: ``README.md`` (what it is, how it was made, counts, depth statistics, licence, author)
and ``stats.json`` (``crl.data.stats``) beside the manifest, for whoever receives the folder.

The README opens with YAML front matter as Hugging Face dataset cards do (``license``, ``author``,
``author_email``, ``pretty_name``, ``tags``), so hubs and tools read the licence without parsing
prose. Rewriting the card (``crl data card``, or ``crl collect`` finishing a dataset) keeps the
licence and author fields already there unless new ones are given. Everything else is made from
the manifest and the data alone, so two collections of the same data write the same bytes.

Both files follow the output-folder rule (``crl.files``): crl lists them in the folder's marker
(kind ``dataset``) before writing them, replaces only files its marker lists, and ``crl collect
--overwrite`` deletes them with the rest of the dataset.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import yaml

from crl.data.manifest import MANIFEST_NAME, SHARDS_DIR, load_manifest, open_dataset
from crl.data.stats import STATS_NAME, dataset_stats
from crl.errors import UserError
from crl.files import OutputFolder, atomic_write_text, temporaries_of
from crl.jsonio import strict_dumps
from crl.locks import folder_lock

CARD_NAME = "README.md"
CARD_FILES = (CARD_NAME, STATS_NAME)
DATASET_KIND = "dataset"
"""The output-folder marker's kind in a dataset folder."""


@dataclass
class CardFields:
    """What only a person can say about a dataset; None keeps what the card says already (or leaves it empty)."""

    license: str | None = None
    """An SPDX identifier (``cc-by-4.0``) or ``other``; the card says ``unknown`` until one is given."""
    author: str | None = None
    author_email: str | None = None

    def complete(self) -> bool:
        """Every field given: the card's own are not needed (nor read, so a damaged card can be replaced)."""
        return all(getattr(self, f.name) is not None for f in dataclasses.fields(self))

    def over(self, earlier: CardFields) -> CardFields:
        """These fields where given, else ``earlier``'s."""
        return CardFields(**{f.name: getattr(self, f.name) if getattr(self, f.name) is not None
                             else getattr(earlier, f.name) for f in dataclasses.fields(self)})


def dataset_folder(folder: Path) -> OutputFolder:
    """The folder's output listing (kind ``dataset``): what its marker lists."""
    return OutputFolder.read(folder, DATASET_KIND, choose="dataset folder")


def foreign_card_files(folder: Path) -> list[str]:
    """Card files in ``folder`` that crl's marker does not list (a user's own README): never replaced."""
    owned = dataset_folder(folder).owned
    return [name for name in CARD_FILES if (folder / name).exists() and name not in owned]


def read_card_fields(folder: Path) -> CardFields:
    """The licence and author fields of the card in ``folder`` (empty where there is none, or it is not crl's)."""
    path = folder / CARD_NAME
    if CARD_NAME not in dataset_folder(folder).owned or not path.is_file():
        return CardFields()
    replace = (f"fix it, or replace the card with `crl data card {folder} --license ID --author NAME "
               "--author-email ADDRESS` (all three: the card is then not read)")
    try:
        text = path.read_text()
    except UnicodeDecodeError as error:
        raise UserError(f"{str(path)!r} is not UTF-8 text (byte {error.start}); {replace}") from None
    front = text.split("---\n", 2)[1] if text.startswith("---\n") and text.count("---\n") >= 2 else ""
    try:
        found = yaml.safe_load(front) or {}
    except yaml.YAMLError as error:
        raise UserError(f"{str(path)!r} front matter is not YAML ({str(error).splitlines()[0]}); {replace}") from None
    if not isinstance(found, dict):
        found = {}
    values = {f.name: found.get(f.name) for f in dataclasses.fields(CardFields)}
    return CardFields(**{k: (None if v in (None, "unknown", "") else str(v)) for k, v in values.items()})


def card(path: str | Path, fields: CardFields | None = None) -> list[Path]:
    """``crl data card``: rewrite a complete dataset folder's card, holding its writer lock (not during a collect)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UserError(f"{str(path)!r} is a file; a card is written into a dataset folder (pack the folder after)")
    load_manifest(path)  # a folder that is no dataset is refused before the lock creates anything in it
    with folder_lock(path, "dataset folder"):
        return write_card(path, fields)


def write_card(folder: str | Path, fields: CardFields | None = None) -> list[Path]:
    """Compute the statistics (one pass over the data) and write ``stats.json`` and ``README.md``; the caller holds
    the folder's lock."""
    folder = Path(folder)
    foreign = foreign_card_files(folder)
    if foreign:
        raise UserError(f"{str(folder)!r} holds {', '.join(foreign)}, which crl did not write and will not replace; "
                        "move it away and run crl data card again")
    fields = fields or CardFields()
    fields = fields if fields.complete() else fields.over(read_card_fields(folder))
    manifest = open_dataset(folder).manifest
    stats = dataset_stats(folder)
    output = dataset_folder(folder)
    for name in sorted(set(CARD_FILES) & output.owned):  # what a write killed earlier left
        for leftover in temporaries_of(folder / name):
            leftover.unlink(missing_ok=True)
    output.claim(CARD_FILES)  # listed before they are written: a kill leaves them crl's
    atomic_write_text(folder / STATS_NAME, strict_dumps(stats, indent=2) + "\n")
    atomic_write_text(folder / CARD_NAME, card_text(folder.name, manifest, stats, fields))
    return [folder / STATS_NAME, folder / CARD_NAME]


def remove_card(folder: Path) -> None:
    """Delete the card files crl wrote (the data is about to change: a card must never describe other data)."""
    OutputFolder(folder, DATASET_KIND, dataset_folder(folder).owned & set(CARD_FILES)).clear()


def card_text(name: str, manifest: dict, stats: dict, fields: CardFields) -> str:
    config, sim = manifest["config"], manifest["config"]["sim"]
    variants = manifest["variants"]
    front = {"pretty_name": f"crl paired depth dataset {name}", "license": fields.license or "unknown",
             "author": fields.author, "author_email": fields.author_email,
             "tags": ["robotics", "depth", "multi-uav", "collision-avoidance", "crl"]}
    outcomes = stats["outcomes"]
    uav_episodes = max(stats["uav_episodes"], 1)
    steps = stats["episode_steps"]
    lines = [
        "---", yaml.safe_dump(front, sort_keys=False).rstrip(), "---", "",
        f"# {name}", "",
        "## What it is", "",
        f"Paired depth views of multi-UAV flights: each row is one UAV at one control step, its newest depth frame "
        f"rendered once per obstacle variant ({', '.join(variants)}; the first is the one flown) with the poses "
        f"unchanged, plus its pose, velocity, goal, action and reward. Format `{manifest['format']}` version "
        f"{manifest['version']}: HDF5 shards in `{SHARDS_DIR}/` that plain h5py reads, listed with their sha256 in "
        f"`{MANIFEST_NAME}`; statistics in `{STATS_NAME}`.", "",
        "## How it was made", "",
        f"`crl collect` (crl {manifest['crl_version']}, {manifest['created']}): the `{config['policy']}` behaviour "
        f"policy flew {manifest['episodes']} episodes of {sim['num_uavs']} UAVs among {sim['num_obstacles']} "
        f"obstacles in the PyBullet world `{manifest.get('world', '?')}` (id `{manifest.get('world_id', '?')}`). "
        f"Episode k is seeded from (seed {manifest['seeds']['base']}, k) alone ({manifest['seeds']['rule']}), so the "
        "same command makes the same data with any number of workers.", "",
        "## Config summary", "",
        "| setting | value |", "|---|---|",
        *[f"| {key} | {value} |" for key, value in _config_summary(config)], "",
        f"The full config is in `{MANIFEST_NAME}` (`crl data info {name}` prints it).", "",
        "## Counts", "",
        f"{stats['rows']} rows, {stats['episodes']} episodes, {stats['uav_episodes']} UAV flights in "
        f"{manifest['shard_count']} shards; episodes lasted {_span(steps)} steps.", "",
        "| outcome | UAV flights | share |", "|---|---|---|",
        *[f"| {outcome} | {count} | {count / uav_episodes:.1%} |" for outcome, count in outcomes.items()], "",
        "| variant | obstacles by shape |", "|---|---|",
        *[f"| {variant} | {', '.join(f'{shape} {count}' for shape, count in shapes.items()) or '-'} |"
          for variant, shapes in stats["obstacles"].items()], "",
        "## Depth statistics", "",
        f"Metres over every pixel of every row's frame (population std; percentiles by nearest rank); "
        f"\"at depth_max\" is the share of pixels at the {_number(stats['depth_max'])} m clip, where nothing is in "
        "range.", "",
        "| variant | mean | std | min | p5 | p50 | p95 | max | at depth_max |", "|---|---|---|---|---|---|---|---|---|",
        *[f"| {variant} | " + " | ".join(_number(depth[key])
                                         for key in ("mean", "std", "min", "p5", "p50", "p95", "max"))
          + f" | {_share(depth['at_depth_max'])} |" for variant, depth in stats["depth"].items()], "",
        "## Licence and author", "",
        f"Licence: {fields.license or 'unknown (not given)'}. Author: {fields.author or 'not given'}"
        f"{f' <{fields.author_email}>' if fields.author_email else ''}. Set them with "
        f"`crl data card {name} --license ID --author NAME --author-email ADDRESS`.", "",
        "## Reading it", "",
        "```",
        f"crl data info {name}      # what it holds (--json for scripts)",
        f"crl data check {name}     # checksums, counts, pairing and these statistics",
        f"crl data view {name} --episode 0 --out flight.mp4",
        "```", "",
        "Or in Python: `crl.data.PairedDepthDataset(path)` for torch, `crl.data.iterate_episodes(path)` for one UAV "
        "flight at a time, or h5py on any shard.", "",
    ]
    return "\n".join(lines)


SUMMARY_SETTINGS = ("image_size", "stack", "depth_min", "depth_max", "depth_mode", "fov_deg", "renderer", "dynamics",
                    "shape", "obstacle_size", "shape_sizing", "weather", "weather_intensity", "sensor_noise",
                    "max_steps", "control_period")
"""Sim settings the card shows; the manifest has them all."""


def _config_summary(config: dict) -> list[tuple[str, str]]:
    sim = config["sim"]
    rows = [("variants", ", ".join(config["variants"])), ("policy", config["policy"]),
            ("episodes", config["episodes"]), ("num_uavs", sim["num_uavs"]), ("num_obstacles", sim["num_obstacles"])]
    rows += [(f"sim.{key}", sim[key]) for key in SUMMARY_SETTINGS if key in sim]
    rows += [("compression", config["compression"]), ("seed", config["seed"])]
    return [(key, f"`{value}`") for key, value in rows]


def _number(value) -> str:
    return "-" if value is None else f"{value:.3g}" if isinstance(value, float) else str(value)


def _span(steps: dict) -> str:
    if steps["min"] is None or steps["min"] == steps["max"]:
        return _number(steps["min"])
    return f"{steps['min']}-{steps['max']} (mean {_number(steps['mean'])})"


def _share(value) -> str:
    return "-" if value is None else f"{value:.1%}"


def card_exists(folder: Path) -> bool:
    """Both card files are there and crl's (a collect that finds them leaves a finished dataset untouched)."""
    return all((folder / name).is_file() for name in CARD_FILES) and set(CARD_FILES) <= dataset_folder(folder).owned
