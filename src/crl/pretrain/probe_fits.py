"""The probes' targets and fits: the pure probe math, the embeddings and scene targets they read, the linear probes."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from crl.data import PairedDepthDataset
from crl.errors import UserError
from crl.nets import Encoder
from crl.sim.geometry import floor_distance_in_view
from crl.sim.shapes import SHAPES
from crl.sim.world import obstacle_shape, obstacle_surface_distance

OBSTACLE_MARGIN = 0.99
"""A frame is an obstacle row when d_min is below this share of the floor's depth (the floor model matches
rendered frames to 1e-4, so 1 % only absorbs millimetre rounding)."""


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

    def subset(self, rows: np.ndarray) -> Embeddings:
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
        pose[:, :3], embeddings.episode, scene_of, [stored.index(v) for v in dataset.variants], sim)


def _text(value) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


def surface_distances(positions: np.ndarray, episodes: np.ndarray, scene_of: dict, variant_columns: list[int],
                      sim) -> np.ndarray:
    """[N, V] distance from each position to its episode's nearest obstacle surface under each variant
    (NaN for a variant without obstacles, such as ``none``), the shapes sized as the dataset's ``sim`` world."""
    result = np.full((len(positions), len(variant_columns)), np.nan)
    for episode in np.unique(episodes):
        rows = np.flatnonzero(episodes == episode)
        centres, yaws, shapes = scene_of[int(episode)]
        for v, column in enumerate(variant_columns):
            obstacles = [(obstacle_shape(name, sim), centre, float(yaw))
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
        result["d_min_obstacle_r2"] = masked_r2(fitting, scoring, fitting.d_min, scoring.d_min,
                                                obstacle_fit, obstacle_score)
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


