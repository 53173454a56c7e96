"""``crl data export --format minari``: a paired dataset as a Minari dataset of one variant.

Each Minari episode is one UAV's flight (``crl.data.iterate_episodes``): ``T + 1`` Dict
observations exactly as ``crl/SingleUAV-v0`` gives them (``depth`` float32 metres, stacked as
the simulator stacks, ``velocity``, ``goal``), ``T`` actions, rewards, terminations and
truncations, and ``T + 1`` infos: ``agent`` (the UAV), ``reset_seed`` and ``outcome`` (bytes:
``flying`` until the last step, then how it ended). The episode's ``seed`` is the world's
``env.reset`` seed and its ``options`` are ``{"agent": UAV}``: ``recover_environment()`` makes
``crl/SingleUAV-v0`` with the dataset's sim settings (obstacles of the exported variant), and
``reset(seed=seed, options=options)`` there starts that UAV's flight, the other UAVs flying the
scripted policy (the same flight again when the dataset was collected with ``--policy scripted``
and the flown variant is exported).

Minari writes under ``MINARI_DATASETS_PATH`` (default ``~/.minari/datasets``). Stacks are stored
whole and as float32 (Minari has no frame stacking), so the export is much larger than crl's
uint16 single frames; the paired variants, the integrity checks and the mm depth stay crl's own.

Minari writes only a dataset folder that does not exist yet, so ``--overwrite`` deletes the
earlier export first, but only one crl made (its ``.crl-outputs.json`` marker, or for an export
from before markers its metadata naming crl) and only when nothing else is in the folder: a
Minari dataset of another tool, or a file a user put beside crl's, is never deleted.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import re
import secrets
import shutil
import warnings
from pathlib import Path

import gymnasium
import numpy as np

from crl.config import SimConfig, from_dict, to_dict
from crl.data import schema
from crl.data.episodes import iterate_episodes
from crl.data.manifest import open_dataset
from crl.errors import UserError, check_choice
from crl.files import OUTPUTS_MARKER, OutputFolder
from crl.interrupt import interrupt_at_safe_points, raise_if_interrupted
from crl.locks import LOCK_NAME
from crl.sim import SINGLE_UAV_ID

try:
    import minari
    from minari.data_collector import EpisodeBuffer
except ImportError:  # pragma: no cover - the message names the extra
    raise UserError("the Minari export needs minari: pip install 'crl[rl]'") from None

EPISODES_PER_WRITE = 8
"""UAV episodes held in memory between writes (stacked float32 depth is large)."""
EXPORT_KIND = "minari export"
MINARI_FILES = ("data/main_data.hdf5", "data/metadata.json")
"""What ``minari.create_dataset_from_buffers`` writes into a dataset's folder."""


DATASET_ID = re.compile(r"([A-Za-z0-9][A-Za-z0-9_.-]*/)*[A-Za-z0-9][A-Za-z0-9_.-]*-v[0-9]+")
"""Minari's ``namespace/name-vN`` (namespaces may nest); each part starts with a letter or digit, so no id is
absolute or climbs out with ``..``: checked before anything is created."""


def check_dataset_id(dataset_id: str) -> str:
    if not DATASET_ID.fullmatch(dataset_id) or "/../" in f"/{dataset_id}/":
        raise UserError(f"dataset id {dataset_id!r} is not a Minari id (namespace/name-vN, e.g. crl/paired-cube-v0: "
                        "letters, digits, '_', '.', '-', no absolute path or '..')")
    return dataset_id


def default_dataset_id(path: Path, variant: str) -> str:
    name = re.sub(r"[^a-z0-9]+", "-", path.stem.lower()).strip("-") or "paired"
    return f"crl/{name}-{variant}-v0"


def env_spec(sim: SimConfig, variant: str) -> gymnasium.envs.registration.EnvSpec:
    """``crl/SingleUAV-v0`` with the dataset's sim settings and the variant as the flown shape (``none``,
    no obstacles, is a view, not a scene: the dataset's own shape stays)."""
    kwargs = to_dict(dataclasses.replace(sim, shape=sim.shape if variant == "none" else variant))
    return dataclasses.replace(gymnasium.spec(SINGLE_UAV_ID), kwargs=kwargs, max_episode_steps=sim.max_steps)


@dataclasses.dataclass
class Provenance:
    """Who made the export, for Minari's metadata. Minari's warning about each one left out is dropped;
    ``missing`` names them for one line instead (``crl data export`` prints it)."""

    author: str | None = None
    author_email: str | None = None
    code_permalink: str | None = None

    def missing(self) -> list[str]:
        return [f"--{field.name.replace('_', '-')}"
                for field in dataclasses.fields(self) if getattr(self, field.name) is None]


def episode_infos(uav_episode) -> dict[str, np.ndarray]:
    """Minari's per-step infos (one per observation): who flew, the world's seed, how it stood."""
    steps = len(uav_episode) + 1
    outcome = ["flying"] * (steps - 1) + [uav_episode.outcome]
    return {"agent": np.full(steps, uav_episode.agent, np.int64),
            "reset_seed": np.full(steps, uav_episode.reset_seed, np.int64), "outcome": schema.text_array(outcome)}


def export_minari(path: str | Path, variant: str | None = None, dataset_id: str | None = None,
                  provenance: Provenance | None = None, overwrite: bool = False):
    """Write the Minari dataset; returns the ``minari.MinariDataset``.

    Whole or absent: the dataset is written into a hidden staging folder of Minari's root (Minari lists and
    loads no hidden folder) and moved to its id's folder only when complete, after an earlier export it replaces
    is removed; Ctrl-C (at an episode's end) or an error removes the staging folder and leaves any earlier export
    as it was. A staging folder that a killed export left is removed by the next export."""
    path = Path(path)
    manifest = open_dataset(path).manifest
    if not schema.has_final(manifest["version"]):
        raise UserError(f"dataset {str(path)!r} is version {manifest['version']}, which stores no final observations; "
                        f"recollect it with this crl (version {schema.FORMAT_VERSION}) to export it")
    variants = list(manifest["variants"])
    variant = variant or variants[0]
    check_choice("variant of this dataset", variant, variants)
    sim = from_dict(SimConfig, manifest["config"]["sim"])
    dataset_id = check_dataset_id(dataset_id or default_dataset_id(path, variant))
    folder = minari.storage.get_dataset_path(dataset_id)
    earlier = earlier_export(dataset_id, folder, overwrite)  # refused now, not after the export
    root = minari.storage.get_dataset_path()
    remove_dead_staging(root)
    staging = root / f"{STAGING_PREFIX}{os.getpid()}-{secrets.token_hex(4)}"
    provenance = provenance or Provenance()
    spec = env_spec(sim, variant)
    description = (f"crl paired depth dataset {path.name}, variant {variant}: one episode per UAV flight, "
                   f"{manifest['config']['policy']} behaviour policy, {sim.num_uavs} UAVs per world.")
    try:
        with interrupt_at_safe_points(), _datasets_root(staging):
            exported, pending = None, []
            for index, uav_episode in enumerate(iterate_episodes(path)):
                raise_if_interrupted()
                pending.append(EpisodeBuffer(
                    id=index, seed=uav_episode.reset_seed, options={"agent": uav_episode.agent},
                    observations=uav_episode.observations(sim.stack, variant), actions=uav_episode.actions,
                    rewards=uav_episode.rewards, terminations=uav_episode.terminations,
                    truncations=uav_episode.truncations, infos=episode_infos(uav_episode)))
                if len(pending) == EPISODES_PER_WRITE:
                    exported = _write(exported, pending, dataset_id, spec, description, manifest, provenance)
                    pending = []
            if pending or exported is None:
                _write(exported, pending, dataset_id, spec, description, manifest, provenance)
            raise_if_interrupted()
        if earlier is not None:
            remove_export(folder, earlier)
        folder.parent.mkdir(parents=True, exist_ok=True)
        os.replace(staging / dataset_id, folder)
    finally:
        shutil.rmtree(staging, ignore_errors=True)  # crl's own, uniquely named folder
    OutputFolder(folder, EXPORT_KIND, ()).claim(MINARI_FILES)  # Minari made the folder; an older export is known
    return minari.load_dataset(dataset_id)


STAGING_PREFIX = ".crl-export-"
"""A staging folder's name in Minari's root: this prefix, the exporting process's id and a random token."""


@contextlib.contextmanager
def _datasets_root(root: Path):
    """Minari reads ``MINARI_DATASETS_PATH`` on every call: for the block, its root is ``root``."""
    before = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = before


def remove_dead_staging(root: Path) -> None:
    """Staging folders in ``root`` whose export process is gone (killed): crl made them, nothing reads them."""
    for staging in root.glob(f"{STAGING_PREFIX}*"):
        pid = staging.name.removeprefix(STAGING_PREFIX).partition("-")[0]
        if staging.is_dir() and not staging.is_symlink() and pid.isdigit() and not _alive(int(pid)):
            shutil.rmtree(staging, ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def earlier_export(dataset_id: str, folder: Path, overwrite: bool) -> set[str] | None:
    """What an export into ``folder`` (Minari's folder of ``dataset_id``) must remove first: with ``overwrite``,
    the files of an export crl made there (None: no folder), refused unless the folder holds nothing else."""
    if not folder.exists():
        return None
    if not overwrite:
        raise UserError(f"Minari dataset {dataset_id!r} exists ({str(folder)!r}); pass --overwrite to replace it")
    export = OutputFolder.read(folder, EXPORT_KIND, choose="--dataset-id")
    owned = export.owned if export.marked else set(MINARI_FILES) if _made_by_crl(folder) else set()
    files = {str(path.relative_to(folder)) for path in folder.rglob("*") if not path.is_dir()}
    if files and not owned:
        raise UserError(f"Minari dataset {dataset_id!r} ({str(folder)!r}) was not exported by crl, which will not "
                        "delete it; delete it yourself (minari delete) or choose another --dataset-id")
    foreign = sorted(files - owned - {OUTPUTS_MARKER, LOCK_NAME})
    if foreign:
        listed = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
        raise UserError(f"{str(folder)!r} holds {listed}, which crl did not write and will not delete (Minari "
                        "writes only a new folder); move them away or choose another --dataset-id")
    return files & (owned | {OUTPUTS_MARKER, LOCK_NAME})


def remove_export(folder: Path, files: set[str]) -> None:
    """``earlier_export``'s files, then the folders they leave empty and ``folder`` itself."""
    for name in sorted(files):
        (folder / name).unlink()
    for directory in sorted((p for p in folder.rglob("*") if p.is_dir()), key=lambda p: len(p.parts), reverse=True):
        directory.rmdir()
    folder.rmdir()


def _made_by_crl(folder: Path) -> bool:
    """An export from before markers: Minari's metadata names crl as the requirement and the collector."""
    try:
        metadata = json.loads((folder / "data" / "metadata.json").read_text())
        return metadata.get("requirements") == ["crl"] and str(metadata.get("algorithm_name")).startswith("crl ")
    except (OSError, ValueError, AttributeError):
        return False


def _write(exported, buffers: list, dataset_id: str, spec, description: str, manifest: dict, provenance: Provenance):
    if exported is not None:
        exported.update_dataset_from_buffer(buffers)
        return exported
    try:
        with warnings.catch_warnings():  # one per missing field, several lines each: Provenance.missing says it in one
            warnings.filterwarnings("ignore", message=r"`(author|author_email|code_permalink)` is set to None")
            return minari.create_dataset_from_buffers(
                dataset_id, buffers, env=spec, eval_env=spec,
                algorithm_name=f"crl collect --policy {manifest['config']['policy']}", description=description,
                requirements=["crl"], **dataclasses.asdict(provenance))
    except ValueError as error:  # an id Minari can't parse
        raise UserError(f"can't create Minari dataset {dataset_id!r}: {error}") from None
