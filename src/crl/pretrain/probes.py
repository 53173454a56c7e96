"""Representation probes: how invariant to the obstacle shape and how informative for the task.

- invariance ratio: mean ||z_a - z_b|| over intervention pairs (same instant, different shape)
  over mean ||z_i - z_j|| over random pairs (different instants, any variants); 0 is invariant;
- shape decodability: held-out accuracy of a linear (logistic) probe predicting the variant from
  z, beside chance = 1 / variants; nearer chance is more invariant;
- task information: held-out R^2 of a linear probe for d_min; for d_min on the obstacle rows
  alone (an obstacle, not the floor, is nearest in the frame: d_min below the floor's nearest
  depth in view, ``geometry.floor_distance_in_view``); for the distance from the UAV to the
  nearest obstacle surface (exact shape distances from the stored poses and the episodes table);
  and for the body-frame bearing of the nearest obstacle in the camera's horizontal field of view;
- pictures: the feature correlation heatmap and a grid of inputs beside reconstructions.

The linear probes fit on the training split and score on the validation split (the episodes the
encoder never saw); probing any other split fits on half of its episodes and scores on the rest.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from crl import seeds
from crl.data import PairedDepthDataset
from crl.data.reader import read_index
from crl.data.view import depth_image
from crl.errors import UserError, disk_full_is_user_error
from crl.external_encoders import build, is_factory
from crl.files import OutputFolder, claim_output_folder
from crl.jsonio import strict_dumps
from crl.locks import folder_lock
from crl.nets import Decoder, Encoder, EncoderSpec, check_spec, read_encoder_file, scaled_input
from crl.pretrain.probe_fits import (  # noqa: F401
    OBSTACLE_MARGIN,
    Embeddings,
    add_scene_targets,
    correlation_matrix,
    embed,
    fit_test_split,
    invariance_ratio,
    linear_classifier_accuracy,
    linear_probes,
    linear_r2,
    masked_r2,
    mean_abs_off_diagonal,
    nearest_visible_bearing,
    sample_indices,
    surface_distances,
)
from crl.run_files import PROBE_JSON, check_apart

PROBE_FILE = PROBE_JSON
CORRELATION_PNG = "probe_correlation.png"
RECONSTRUCTION_PNG = "probe_reconstruction.png"
PROBE_OUTPUTS = (PROBE_FILE, CORRELATION_PNG, RECONSTRUCTION_PNG)


# ---------------------------------------------------------------- the probe stage


@dataclass
class ProbeResult:
    encoder: str
    data: str
    split: str
    samples: int
    probes_fit_on: str
    variants: list[str]
    invariance_ratio: float
    intervention_distance: float
    random_distance: float
    shape_probe_accuracy: float
    shape_chance: float
    d_min_r2: float
    d_min_obstacle_r2: float | None
    """d_min R^2 on the rows where an obstacle, not the floor, is nearest in the frame."""
    obstacle_row_share: float | None
    """Share of the scored (instant, variant) rows that are obstacle rows."""
    surface_distance_r2: float | None
    """R^2 for the distance from the UAV to the nearest obstacle surface (variants with obstacles)."""
    bearing_r2: float | None
    bearing_samples: int
    mean_abs_correlation: float
    """Mean |off-diagonal| feature correlation: 0 is fully decorrelated."""
    objective: str | None = None
    files: list[str] = field(default_factory=list)

    def summary(self) -> str:
        def number(value):
            return "n/a" if value is None else f"{value:.3f}"

        return (
            f"invariance ratio {self.invariance_ratio:.3f}, shape probe {self.shape_probe_accuracy:.3f} "
            f"(chance {self.shape_chance:.3f}), d_min R^2 {self.d_min_r2:.3f} (obstacle rows "
            f"{number(self.d_min_obstacle_r2)}), surface distance R^2 {number(self.surface_distance_r2)}, "
            f"bearing R^2 {number(self.bearing_r2)}, mean |corr| {self.mean_abs_correlation:.3f}"
        )


def probe(
    encoder_path: str | Path, data_path: str | Path, out: str | Path | None = None, split: str = "val",
    val_fraction: float | None = None, seed: int | None = None, max_samples: int = 4096,
    batch_size: int = 256, device: str = "cpu", overwrite: bool = False,
) -> ProbeResult:
    """Probe an exported encoder on a split of a dataset; write probe.json and PNGs to ``out``.

    ``val_fraction`` and ``seed`` default to the ones the encoder was trained with (stored in
    its file), so ``split="val"`` is the held-out split of that training run. An ``out`` other than
    the encoder's run folder follows the output-folder rule (``crl.files.claim_output_folder``):
    ``overwrite`` writes into a folder of other files, never replacing them.
    """
    if not 1 <= max_samples <= 10_000_000:
        raise UserError(f"max_samples {max_samples} is not valid; need 1..10000000 instants to embed")
    run = None if is_factory(str(encoder_path)) else Path(encoder_path).parent  # a factory has no run folder
    out = Path(out) if out is not None else run
    if out is None:
        raise UserError(f"probing the encoder factory {str(encoder_path)!r} needs --out")
    check_apart(out, {"dataset": data_path})
    with contextlib.ExitStack() as held:
        # The encoder's run folder is locked while it is read and probed, so `pretrain --resume` cannot
        # replace it under the probe (a probe.json of the old encoder beside the new one); read-only: nobody can.
        if run is not None:
            held.enter_context(folder_lock(run, "pretrain run folder", allow_read_only=True))
        claim = None  # the run folder's probe files are its pretrain's own
        if run is None or out.resolve() != run.resolve():
            held.enter_context(folder_lock(out, "probe folder"))
            claim = functools.partial(claim_output_folder, out, "probe", PROBE_OUTPUTS, overwrite)
        with disk_full_is_user_error(out, "probe.json is written last, so none is complete: free some space and "
                                          "run it again"):
            return _probe(encoder_path, data_path, out, split, val_fraction, seed, max_samples, batch_size, device,
                          claim)


def _probe(encoder_path, data_path, out: Path, split, val_fraction, seed, max_samples, batch_size, device,
           claim: Callable[[], OutputFolder] | None):
    """``claim``: marks (and checks) the output folder, once every input has been read and found usable."""
    external = is_factory(str(encoder_path))
    training = {} if external else (loaded := read_encoder_file(encoder_path)).metadata.config
    val_fraction = training.get("val_fraction", 0.1) if val_fraction is None else val_fraction
    seed = training.get("seed", 0) if seed is None else seed
    variants = training.get("variants")
    index = read_index(data_path)  # the probed and the fitted split share one read of the small fields
    stack = int(index.dataset.manifest["config"]["sim"]["stack"]) if external else loaded.spec.stack
    dataset = PairedDepthDataset(data_path, stack, variants, split, val_fraction, seed, index)
    if external:  # a researcher's own module: checked by one pass on the dataset's shape
        encoder, decoder, objective = build(str(encoder_path), stack, dataset.image_size, device).module, None, None
    else:
        check_spec(loaded.spec, EncoderSpec.for_dataset(dataset), where=f"encoder {str(encoder_path)!r}")
        encoder, decoder, objective = loaded.encoder, loaded.decoder, loaded.metadata.objective
    fit_dataset = None
    if split == "val":  # fit the linear probes on the episodes the encoder trained on
        fit_dataset = PairedDepthDataset(data_path, stack, variants, "train", val_fraction, seed, index)
    if claim is not None:  # everything above only read; no picture of an earlier probe survives this one
        claim().clear()
    # The random pairs of the invariance ratio drawn from the stream pretrain's own probe draws them from: the same
    # encoder and split give the same probe.json as the pretrain that wrote it (it gave 0.627 against 0.566).
    return probe_encoder(encoder, decoder, dataset, out, str(encoder_path), split, max_samples, batch_size, device,
                         objective, seeds.seed_of("pretrain", seed), fit_dataset)


def probe_encoder(
    encoder: Encoder, decoder: Decoder | None, dataset: PairedDepthDataset, out: Path, encoder_name: str,
    split: str, max_samples: int = 4096, batch_size: int = 256, device: str = "cpu",
    objective: str | None = None, seed: int = 0, fit_dataset: PairedDepthDataset | None = None,
    fit_split: str = "train",
) -> ProbeResult:
    """Probe ``encoder`` on ``dataset``; the linear probes fit on ``fit_dataset`` if given, else on
    half of ``dataset``'s episodes."""
    variants = len(dataset.variants)
    if len(dataset) < 4:
        raise UserError(
            f"the {split} split of {str(dataset.path)!r} has {len(dataset)} rows; probes need at least 4 "
            "(collect more episodes or use --split all)"
        )
    if variants < 2:
        raise UserError(f"probes compare obstacle variants; {str(dataset.path)!r} has only {dataset.variants}")
    embeddings = embed(encoder, dataset, sample_indices(len(dataset), max_samples), batch_size, device=device)
    features = embeddings.features
    ratio, intervention, random = invariance_ratio(features, seed)
    if fit_dataset is not None and len(fit_dataset) >= 4:
        fitting = embed(encoder, fit_dataset, sample_indices(len(fit_dataset), max_samples), batch_size, device=device)
        scoring, fit_on = embeddings, f"{fit_split} split"
    else:
        half = fit_test_split(embeddings.episode)
        fitting, scoring, fit_on = embeddings.subset(half), embeddings.subset(~half), f"half of the {split} split"
    task = linear_probes(fitting, scoring)
    correlation = correlation_matrix(features.reshape(-1, features.shape[2]))

    out.mkdir(parents=True, exist_ok=True)
    files = [str(out / CORRELATION_PNG)]
    plot_correlation(correlation, out / CORRELATION_PNG)
    if decoder is not None:
        plot_reconstructions(encoder, decoder, embeddings.examples, dataset.variants, out / RECONSTRUCTION_PNG, device)
        files.append(str(out / RECONSTRUCTION_PNG))
    result = ProbeResult(
        encoder=encoder_name, data=str(dataset.path), split=split, samples=len(features), probes_fit_on=fit_on,
        variants=list(dataset.variants), invariance_ratio=ratio, intervention_distance=intervention,
        random_distance=random, shape_chance=1.0 / variants, **task,
        mean_abs_correlation=mean_abs_off_diagonal(correlation), objective=objective,
        files=files + [str(out / PROBE_FILE)],
    )
    (out / PROBE_FILE).write_text(strict_dumps(asdict(result), indent=2) + "\n")
    return result


# ---------------------------------------------------------------- pictures


def plot_correlation(correlation: np.ndarray, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(5.5, 4.5))
    image = axes.imshow(correlation, vmin=-1, vmax=1, cmap="RdBu_r")
    axes.set_title(f"feature correlation (mean |off-diag| {mean_abs_off_diagonal(correlation):.3f})")
    axes.set_xlabel("feature")
    axes.set_ylabel("feature")
    figure.colorbar(image, ax=axes)
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)


def plot_reconstructions(encoder: Encoder, decoder: Decoder, examples: torch.Tensor, variants: list[str],
                         path: Path, device: str | torch.device = "cpu") -> None:
    """Newest frame of each example and variant (scaled to [0, 1], coloured as every depth picture: ``depth_image``)
    above its reconstruction."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k, v = examples.shape[:2]
    decoder = decoder.to(device).eval()
    with torch.no_grad():
        views = examples.flatten(0, 1).to(device)
        inputs = scaled_input(views, decoder.spec)[:, -1].cpu().view(k, v, *views.shape[-2:])  # what it rebuilds
        rebuilt = decoder(encoder(views))[:, -1].clamp(0, 1).cpu().view(k, v, *views.shape[-2:])
    figure, axes = plt.subplots(2 * v, k, figsize=(1.6 * k, 1.7 * 2 * v), squeeze=False)
    for column in range(k):
        for variant in range(v):
            for offset, (images, label) in enumerate(((inputs, "input"), (rebuilt, "recon"))):
                ax = axes[2 * variant + offset, column]
                ax.imshow(depth_image(images[column, variant].numpy(), 1.0))
                ax.set_xticks([])
                ax.set_yticks([])
                if column == 0:
                    ax.set_ylabel(f"{variants[variant]}\n{label}", fontsize=8)
    figure.suptitle("depth (newest frame, scaled; near bright) and reconstruction")
    figure.tight_layout()
    figure.savefig(path, dpi=80)
    plt.close(figure)
