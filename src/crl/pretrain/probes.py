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

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from crl.run_files import PROBE_JSON
from crl.data import PairedDepthDataset
from crl.errors import UserError
from crl.jsonio import strict_dumps
from crl.nets import Decoder, Encoder, EncoderSpec, check_spec, read_encoder_file
from crl.sim.geometry import floor_distance_in_view
from crl.sim.shapes import SHAPES, make_shape
from crl.sim.world import obstacle_surface_distance

PROBE_FILE = PROBE_JSON
OBSTACLE_MARGIN = 0.99
"""A frame is an obstacle row when d_min is below this share of the floor's depth (the floor model matches
rendered frames to 1e-4, so 1 % only absorbs millimetre rounding)."""
CORRELATION_PNG = "probe_correlation.png"
RECONSTRUCTION_PNG = "probe_reconstruction.png"


# ---------------------------------------------------------------- pure probe math


def invariance_ratio(features: np.ndarray, seed: int = 0) -> tuple[float, float, float]:
    """(ratio, intervention distance, random distance) for features [N, V, d], V >= 2."""
    n, variants = features.shape[:2]
    if variants < 2 or n < 2:
        raise UserError(f"the invariance ratio needs >= 2 variants and >= 2 instants; got {variants} and {n}")
    pairs = [(a, b) for a in range(variants) for b in range(a + 1, variants)]
    intervention = np.mean([np.linalg.norm(features[:, a] - features[:, b], axis=1).mean() for a, b in pairs])
    rng = np.random.default_rng(seed)
    i = rng.integers(0, n, size=4 * n)
    j = (i + rng.integers(1, n, size=4 * n)) % n  # never the same instant
    va, vb = rng.integers(0, variants, size=4 * n), rng.integers(0, variants, size=4 * n)
    random = np.linalg.norm(features[i, va] - features[j, vb], axis=1).mean()
    return float(intervention / max(random, 1e-12)), float(intervention), float(random)


def _standardiser(x_fit: np.ndarray):
    mean, std = x_fit.mean(0), x_fit.std(0) + 1e-6
    return lambda x: (x - mean) / std


def linear_classifier_accuracy(
    x_fit: np.ndarray, y_fit: np.ndarray, x_test: np.ndarray, y_test: np.ndarray, classes: int,
    weight_decay: float = 1e-3, iterations: int = 200,
) -> float:
    """Held-out accuracy of multinomial logistic regression (L-BFGS, L2 penalty)."""
    scale = _standardiser(x_fit)
    xf = torch.as_tensor(scale(x_fit), dtype=torch.float64)
    xt = torch.as_tensor(scale(x_test), dtype=torch.float64)
    yf = torch.as_tensor(y_fit, dtype=torch.long)
    weight = torch.zeros(xf.shape[1], classes, dtype=torch.float64, requires_grad=True)
    bias = torch.zeros(classes, dtype=torch.float64, requires_grad=True)
    optimiser = torch.optim.LBFGS([weight, bias], max_iter=iterations, line_search_fn="strong_wolfe")

    def closure():
        optimiser.zero_grad()
        loss = torch.nn.functional.cross_entropy(xf @ weight + bias, yf) + weight_decay * weight.pow(2).sum()
        loss.backward()
        return loss

    optimiser.step(closure)
    with torch.no_grad():
        predicted = (xt @ weight + bias).argmax(1).numpy()
    return float((predicted == np.asarray(y_test)).mean())


def linear_r2(x_fit: np.ndarray, y_fit: np.ndarray, x_test: np.ndarray, y_test: np.ndarray,
              ridge: float = 1e-2) -> float:
    """Held-out R^2 of ridge regression: 1 - SSE / SST on the test set (can be negative)."""
    scale = _standardiser(x_fit)
    xf = np.hstack([scale(x_fit), np.ones((len(x_fit), 1))])
    xt = np.hstack([scale(x_test), np.ones((len(x_test), 1))])
    penalty = ridge * len(xf) * np.eye(xf.shape[1])
    penalty[-1, -1] = 0.0  # no penalty on the intercept
    coefficients = np.linalg.solve(xf.T @ xf + penalty, xf.T @ y_fit)
    residual = y_test - xt @ coefficients
    total = ((y_test - y_test.mean()) ** 2).sum()
    return float(1.0 - (residual**2).sum() / max(total, 1e-12))


def correlation_matrix(features: np.ndarray) -> np.ndarray:
    """Pearson correlation between feature dimensions, [d, d] (constant dimensions give 0)."""
    centred = features - features.mean(0)
    std = centred.std(0)
    z = centred / np.where(std > 1e-12, std, np.inf)
    return z.T @ z / len(z)


def mean_abs_off_diagonal(matrix: np.ndarray) -> float:
    d = matrix.shape[0]
    return float(np.abs(matrix[~np.eye(d, dtype=bool)]).mean()) if d > 1 else 0.0


def fit_test_split(episodes: np.ndarray) -> np.ndarray:
    """Boolean mask of the rows to fit on: every other episode, or the first half of one episode."""
    unique = np.unique(episodes)
    if len(unique) >= 2:
        return np.isin(episodes, unique[::2])
    mask = np.zeros(len(episodes), dtype=bool)
    mask[: len(episodes) // 2] = True
    return mask


def nearest_visible_bearing(
    pose: np.ndarray, obstacles: np.ndarray, fov_deg: float,
) -> np.ndarray:
    """Body-frame horizontal bearing (rad, left positive) of the nearest obstacle centre within
    the horizontal field of view, NaN where none is; ``pose`` [N, 6] (x, y, z, roll, pitch, yaw),
    ``obstacles`` [N, K, 3] world centres."""
    relative = obstacles - pose[:, None, :3]
    bearing = np.arctan2(relative[..., 1], relative[..., 0]) - pose[:, None, 5]
    bearing = (bearing + np.pi) % (2 * np.pi) - np.pi
    distance = np.linalg.norm(relative, axis=-1)
    visible = np.abs(bearing) <= math.radians(fov_deg) / 2
    distance = np.where(visible, distance, np.inf)
    nearest = distance.argmin(axis=1)
    chosen = bearing[np.arange(len(pose)), nearest]
    return np.where(np.isfinite(distance.min(axis=1)), chosen, np.nan)


# ---------------------------------------------------------------- reading what the probes need


@dataclass
class Embeddings:
    features: np.ndarray  # [N, V, d]
    d_min: np.ndarray  # [N, V]
    episode: np.ndarray  # [N]
    agent: np.ndarray
    step: np.ndarray
    examples: torch.Tensor  # [k, V, stack, H, W] metres, for the reconstruction grid
    bearing: np.ndarray | None = None
    """[N] rad of the nearest obstacle in view (NaN where none is), None if the data can't tell."""
    floor_distance: np.ndarray | None = None
    """[N] the floor's nearest depth in the frame (inf: not in view), None if the data can't tell."""
    surface_distance: np.ndarray | None = None
    """[N, V] m from the UAV to the nearest obstacle surface of each variant (NaN: the variant has none)."""

    def subset(self, rows: np.ndarray) -> "Embeddings":
        def pick(values):
            return None if values is None else values[rows]

        return Embeddings(
            self.features[rows], self.d_min[rows], self.episode[rows], self.agent[rows], self.step[rows],
            self.examples, pick(self.bearing), pick(self.floor_distance), pick(self.surface_distance),
        )

    def obstacle_rows(self) -> np.ndarray | None:
        """[N, V] True where an obstacle (or, rarely, another UAV) is nearer than the floor in the frame."""
        if self.floor_distance is None:
            return None
        return self.d_min < OBSTACLE_MARGIN * self.floor_distance[:, None]


def sample_indices(length: int, max_samples: int) -> np.ndarray:
    """At most ``max_samples`` evenly spaced items, so every episode of the split is represented."""
    return np.unique(np.linspace(0, length - 1, min(max_samples, length)).round().astype(int))


def embed(encoder: Encoder, dataset: PairedDepthDataset, indices: np.ndarray, batch_size: int = 256,
          examples: int = 6, device: str | torch.device = "cpu") -> Embeddings:
    encoder = encoder.to(device).eval()
    subset = torch.utils.data.Subset(dataset, indices.tolist())
    loader = torch.utils.data.DataLoader(subset, batch_size=batch_size, shuffle=False)
    parts: dict[str, list] = {"features": [], "d_min": [], "episode": [], "agent": [], "step": []}
    kept: list[torch.Tensor] = []
    with torch.no_grad():
        for batch in loader:
            depth = batch["depth"]
            b, v = depth.shape[:2]
            features = encoder(depth.flatten(0, 1).to(device)).view(b, v, -1)
            parts["features"].append(features.float().cpu().numpy())
            for name in ("d_min", "episode", "agent", "step"):
                parts[name].append(batch[name].numpy())
            if sum(len(k) for k in kept) < examples:
                kept.append(depth[: examples - sum(len(k) for k in kept)])
    joined = {name: np.concatenate(values) for name, values in parts.items()}
    embeddings = Embeddings(examples=torch.cat(kept), **joined)
    add_scene_targets(dataset, embeddings)
    return embeddings


def add_scene_targets(dataset: PairedDepthDataset, embeddings: Embeddings) -> None:
    """Fill in the bearing, floor depth and obstacle-surface distance of each embedded row from the
    stored poses and episodes table (left None if the files lack those fields)."""
    from crl.data.reader import open_h5

    pose_of, scene_of = {}, {}
    stored = list(dataset.manifest["variants"])
    for path in dataset.files:
        with open_h5(path) as handle:
            if "pose" not in handle or "episodes" not in handle or "obstacle_position" not in handle["episodes"]:
                return
            keys = zip(handle["episode"][:], handle["agent"][:], handle["step"][:])
            pose = handle["pose"][:]
            pose_of.update({(int(e), int(a), int(s)): pose[r] for r, (e, a, s) in enumerate(keys)})
            table = handle["episodes"]
            for episode, centres, yaws, shapes in zip(table["episode"][:].tolist(), table["obstacle_position"][:],
                                                     table["obstacle_yaw"][:], table["obstacle_shape"][:]):
                scene_of[episode] = (centres, yaws, [[_text(n) for n in row] for row in shapes])
    keys = list(zip(embeddings.episode.tolist(), embeddings.agent.tolist(), embeddings.step.tolist()))
    pose = np.stack([pose_of[k] for k in keys]).astype(np.float64)
    sim = dataset.sim_config
    embeddings.floor_distance = floor_distance_in_view(
        pose[:, :3], pose[:, 3:], sim.fov_deg, sim.image_size, sim.depth_mode == "perspective",
        mount=sim.body_size[0] / 2 + 0.01)
    centres = np.stack([scene_of[k[0]][0] for k in keys])
    if centres.shape[1] == 0:
        return
    embeddings.bearing = nearest_visible_bearing(pose, centres, sim.fov_deg)
    embeddings.surface_distance = surface_distances(
        pose[:, :3], embeddings.episode, scene_of, [stored.index(v) for v in dataset.variants], sim.obstacle_size)


def _text(value) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


def surface_distances(positions: np.ndarray, episodes: np.ndarray, scene_of: dict, variant_columns: list[int],
                      size: float) -> np.ndarray:
    """[N, V] distance from each position to its episode's nearest obstacle surface under each variant
    (NaN for a variant without obstacles, such as ``none``)."""
    result = np.full((len(positions), len(variant_columns)), np.nan)
    for episode in np.unique(episodes):
        rows = np.flatnonzero(episodes == episode)
        centres, yaws, shapes = scene_of[int(episode)]
        for v, column in enumerate(variant_columns):
            obstacles = [(make_shape(name, size), centre, float(yaw))
                         for name, centre, yaw in zip(shapes[column], centres, yaws) if name in SHAPES]
            if obstacles:
                result[rows, v] = obstacle_surface_distance(positions[rows], obstacles)
    return result


def masked_r2(fitting: Embeddings, scoring: Embeddings, target_fit: np.ndarray, target_score: np.ndarray,
              mask_fit: np.ndarray, mask_score: np.ndarray, minimum: int = 8) -> float | None:
    """R^2 of a linear probe for a per-(instant, variant) target on the masked rows only; None with too few."""
    d = fitting.features.shape[2]
    if mask_fit.sum() < minimum or mask_score.sum() < minimum:
        return None
    return linear_r2(fitting.features[mask_fit].reshape(-1, d), target_fit[mask_fit],
                     scoring.features[mask_score].reshape(-1, d), target_score[mask_score])


def linear_probes(fitting: Embeddings, scoring: Embeddings) -> dict:
    """Shape accuracy, d_min R^2 (all rows and obstacle rows), obstacle-surface distance R^2 and bearing R^2
    of linear probes fit on one set, scored on the other."""
    variants, d = fitting.features.shape[1:]

    def flat(e: Embeddings):  # [n, V, d] -> [n * V, d], rows ordered (instant, variant)
        return e.features.reshape(-1, d)

    def labels(e: Embeddings):
        return np.tile(np.arange(variants), len(e.features))

    result = {
        "shape_probe_accuracy": linear_classifier_accuracy(
            flat(fitting), labels(fitting), flat(scoring), labels(scoring), variants),
        "d_min_r2": linear_r2(flat(fitting), fitting.d_min.reshape(-1), flat(scoring), scoring.d_min.reshape(-1)),
        "d_min_obstacle_r2": None, "obstacle_row_share": None, "surface_distance_r2": None,
        "bearing_r2": None, "bearing_samples": 0,
    }
    obstacle_fit, obstacle_score = fitting.obstacle_rows(), scoring.obstacle_rows()
    if obstacle_fit is not None and obstacle_score is not None:
        result["obstacle_row_share"] = float(obstacle_score.mean())
        result["d_min_obstacle_r2"] = masked_r2(fitting, scoring, fitting.d_min, scoring.d_min, obstacle_fit, obstacle_score)
    if fitting.surface_distance is not None and scoring.surface_distance is not None:
        result["surface_distance_r2"] = masked_r2(
            fitting, scoring, fitting.surface_distance, scoring.surface_distance,
            np.isfinite(fitting.surface_distance), np.isfinite(scoring.surface_distance))
    if fitting.bearing is not None and scoring.bearing is not None:
        fit_seen, score_seen = np.isfinite(fitting.bearing), np.isfinite(scoring.bearing)
        result["bearing_samples"] = int(score_seen.sum())
        if fit_seen.sum() >= 8 and score_seen.sum() >= 8:
            # Every variant sees the same bearing: fit on all of them.
            result["bearing_r2"] = linear_r2(
                fitting.features[fit_seen].reshape(-1, d), np.repeat(fitting.bearing[fit_seen], variants),
                scoring.features[score_seen].reshape(-1, d), np.repeat(scoring.bearing[score_seen], variants),
            )
    return result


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
    batch_size: int = 256, device: str = "cpu",
) -> ProbeResult:
    """Probe an exported encoder on a split of a dataset; write probe.json and PNGs to ``out``.

    ``val_fraction`` and ``seed`` default to the ones the encoder was trained with (stored in
    its file), so ``split="val"`` is the held-out split of that training run.
    """
    if not 1 <= max_samples <= 10_000_000:
        raise UserError(f"max_samples {max_samples} is not valid; need 1..10000000 instants to embed")
    loaded = read_encoder_file(encoder_path)
    training = loaded.metadata.get("config", {})
    val_fraction = training.get("val_fraction", 0.1) if val_fraction is None else val_fraction
    seed = training.get("seed", 0) if seed is None else seed
    variants = training.get("variants")
    dataset = PairedDepthDataset(data_path, loaded.spec.stack, variants, split, val_fraction, seed)
    check_spec(loaded.spec, EncoderSpec.for_dataset(dataset), where=f"encoder {str(encoder_path)!r}")
    fit_dataset = None
    if split == "val":  # fit the linear probes on the episodes the encoder trained on
        fit_dataset = PairedDepthDataset(data_path, loaded.spec.stack, variants, "train", val_fraction, seed)
    out = Path(out) if out is not None else Path(encoder_path).parent
    return probe_encoder(
        loaded.encoder, loaded.decoder, dataset, out, str(encoder_path), split, max_samples, batch_size,
        device, loaded.metadata.get("objective"), seed, fit_dataset,
    )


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
    """Newest frame of each example and variant (scaled to [0, 1]) above its reconstruction."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k, v = examples.shape[:2]
    decoder = decoder.to(device).eval()
    with torch.no_grad():
        views = examples.flatten(0, 1).to(device)
        inputs = encoder.normalise(views)[:, -1].cpu().view(k, v, *views.shape[-2:])
        rebuilt = decoder(encoder(views))[:, -1].clamp(0, 1).cpu().view(k, v, *views.shape[-2:])
    figure, axes = plt.subplots(2 * v, k, figsize=(1.6 * k, 1.7 * 2 * v), squeeze=False)
    for column in range(k):
        for variant in range(v):
            for offset, (images, label) in enumerate(((inputs, "input"), (rebuilt, "recon"))):
                ax = axes[2 * variant + offset, column]
                ax.imshow(images[column, variant].numpy(), vmin=0, vmax=1, cmap="viridis")
                ax.set_xticks([])
                ax.set_yticks([])
                if column == 0:
                    ax.set_ylabel(f"{variants[variant]}\n{label}", fontsize=8)
    figure.suptitle("depth (newest frame, scaled) and reconstruction")
    figure.tight_layout()
    figure.savefig(path, dpi=80)
    plt.close(figure)
