"""``crl data view``: pictures of a dataset, and the OpenCV drawing every flight picture shares.

Two outputs: a PNG of chosen rows (the variants of each side by side), or a video of one episode
(``--episode``): every variant's depth per UAV, a top-down map of the flight so far and the step,
outcome and d_min written on it, one frame per stored step. The drawing functions take plain arrays,
so the simulator's ``render()`` (``crl.sim.adapters``, ``crl sim preview``) draws the same picture
from a live env; they live here because ``crl.data`` may not import ``crl.sim``.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from crl.config import SimConfig, from_dict
from crl.data import schema
from crl.data.manifest import open_dataset
from crl.data.shard import open_h5
from crl.errors import UserError, disk_full_is_user_error
from crl.files import atomic_path, atomic_write

TILE = 96
"""Side of one depth tile in pixels (depth images are scaled to it, nearest neighbour). Small pictures
keep video encoding cheap: RecordVideo's cost is mostly encoding, in proportion to the pixels."""
LABEL = 16
"""Height of the text band above each tile."""
NOTE = 14
"""Height of a note's band on a tile."""
MAP_SIDE = 256
"""The top-down map's smallest side; it grows to the height of the tiles beside it (``map_side``)."""
FONT = cv2.FONT_HERSHEY_SIMPLEX
TEXT_COLOUR = (20, 20, 20)
BACKGROUND = 255
COLOURS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
           (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]
"""Matplotlib's tab10 in RGB: UAV i is drawn in colour i mod 10 on the map."""
PICTURE_SUFFIXES = (".png", ".pdf", ".svg", ".jpg")
VIDEO_SUFFIXES = (".mp4", ".gif")
VIDEO_FPS = 5
"""One frame per 0.2 s control step: the simulator's rate."""
VIRIDIS = cv2.cvtColor(cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], cv2.COLORMAP_VIRIDIS),
                       cv2.COLOR_BGR2RGB)[:, 0]
"""RGB of each uint8 level; indexing it is several times faster than ``cv2.applyColorMap`` per frame."""


def depth_image(depth: np.ndarray, depth_max: float) -> np.ndarray:
    """uint8 RGB [..., 3] of depth in metres [...], the one colouring of every depth picture crl draws: viridis
    with near bright (yellow at 0 m) and far dark (purple at ``depth_max`` and beyond), as a depth camera's
    inverse-depth view reads."""
    levels = np.rint((1.0 - np.clip(np.asarray(depth) / depth_max, 0.0, 1.0)) * 255)
    return VIRIDIS[levels.astype(np.uint8)]


def depth_colourbar(figure, axes, depth_max: float) -> None:
    """A matplotlib colour bar beside ``axes`` for pictures of ``depth_image``: its colours, 0 m at the bright end."""
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import ListedColormap, Normalize

    scale = ScalarMappable(Normalize(0.0, depth_max), ListedColormap(VIRIDIS[::-1] / 255.0))
    figure.colorbar(scale, ax=axes, shrink=0.8, label="depth (m): near bright, far dark")


@dataclass
class Tile:
    """One depth frame of a picture: ``label`` above it, the notes ``top`` and ``bottom`` on it."""

    depth: np.ndarray
    """Metres [H, W]."""
    label: str
    top: str = ""
    bottom: str = ""
    colour: tuple[int, int, int] = TEXT_COLOUR
    """Of the label: the UAV's colour on the map links its tiles to its trail."""


@dataclass
class TopDownMap:
    """The arena seen from above: obstacles, starts (dots) and goals (stars) drawn once per scene;
    each frame adds the trails flown so far and every UAV's position (triangle)."""

    arena: tuple[float, float]
    obstacle_positions: np.ndarray
    obstacle_names: list[str]
    obstacle_sizes: np.ndarray
    """Per obstacle, the diameter of the disc drawn for it (m)."""
    starts: np.ndarray
    goals: np.ndarray
    side: int = MAP_SIDE

    def __post_init__(self):
        half_x, half_y = self.arena[0] / 2 + 1, self.arena[1] / 2 + 1
        self._scale = (self.side - 2 * LABEL) / (2 * max(half_x, half_y))
        self._centre = np.array([self.side / 2, self.side / 2 + LABEL / 2])
        background = np.full((self.side, self.side, 3), BACKGROUND, np.uint8)
        corner = self._pixel(np.array([-half_x + 1, half_y - 1])), self._pixel(np.array([half_x - 1, -half_y + 1]))
        cv2.rectangle(background, tuple(corner[0]), tuple(corner[1]), (200, 200, 200), 1)
        for centre, name, size in zip(self.obstacle_positions, self.obstacle_names, self.obstacle_sizes):
            radius = max(int(round(size / 2 * self._scale)), 2)
            cv2.circle(background, tuple(self._pixel(centre)), radius, (160, 160, 160), -1, cv2.LINE_AA)
            _text_centred(background, name, self._pixel(centre))
        for i, (start, goal) in enumerate(zip(self.starts, self.goals)):
            cv2.circle(background, tuple(self._pixel(start)), 4, COLOURS[i % 10], -1, cv2.LINE_AA)
            cv2.drawMarker(background, tuple(self._pixel(goal)), COLOURS[i % 10], cv2.MARKER_STAR, 12, 2)
        self._background = background

    def _pixel(self, xy: np.ndarray) -> np.ndarray:
        """World x right, y up -> image column, row."""
        point = np.asarray(xy, np.float64)[..., :2] * [1.0, -1.0]
        return np.rint(self._centre + point * self._scale).astype(np.int32)

    def draw(self, trails: list[np.ndarray], uavs: list[int], title: str) -> np.ndarray:
        """``trails[j]`` [steps, 2+] is UAV ``uavs[j]``'s positions so far, the last one where it is now."""
        image = self._background.copy()
        for uav, trail in zip(uavs, trails):
            colour = COLOURS[uav % 10]
            points = self._pixel(trail)
            cv2.polylines(image, [points.reshape(-1, 1, 2)], False, colour, 1, cv2.LINE_AA)
            cv2.drawMarker(image, tuple(points[-1]), colour, cv2.MARKER_TRIANGLE_UP, 10, 2)
        cv2.putText(image, title, (4, LABEL - 3), FONT, 0.42, TEXT_COLOUR, 1, cv2.LINE_AA)
        return image


def map_side(tile_rows: int) -> int:
    return max(MAP_SIDE, tile_rows * (TILE + LABEL))


def _text_centred(image: np.ndarray, text: str, at: np.ndarray) -> None:
    (width, height), _ = cv2.getTextSize(text, FONT, 0.32, 1)
    cv2.putText(image, text, (int(at[0] - width / 2), int(at[1] + height / 2)), FONT, 0.32, TEXT_COLOUR, 1,
                cv2.LINE_AA)


def flight_picture(rows: list[list[Tile]], depth_max: float, top_down: np.ndarray) -> np.ndarray:
    """uint8 RGB: the tiles in rows left of the map, depth near bright and far dark (``depth_image``);
    even sides, as video codecs want. Drawn into one canvas: this runs every step."""
    columns = max(len(row) for row in rows)
    height = max(len(rows) * (TILE + LABEL), top_down.shape[0])
    height += height % 2
    picture = np.full((height, columns * TILE + top_down.shape[1], 3), BACKGROUND, np.uint8)
    tiles = [tile for row in rows for tile in row]
    coloured = depth_image(np.stack([t.depth for t in tiles]), depth_max)
    corners = [(r * (TILE + LABEL), c * TILE) for r, row in enumerate(rows) for c in range(len(row))]
    for tile, image, (y, x) in zip(tiles, coloured, corners):
        picture[y + LABEL:y + LABEL + TILE, x:x + TILE] = cv2.resize(image, (TILE, TILE),
                                                                      interpolation=cv2.INTER_NEAREST)
        cv2.putText(picture, tile.label, (x + 2, y + LABEL - 4), FONT, 0.38, tile.colour, 1, cv2.LINE_AA)
        for text, offset in ((tile.top, 0), (tile.bottom, TILE - NOTE)):
            if text:  # white on a dark band reads on every colour of the colour map
                top = y + LABEL + offset
                (width, _), _ = cv2.getTextSize(text, FONT, 0.36, 1)
                cv2.rectangle(picture, (x, top), (x + width + 4, top + NOTE - 1), (40, 40, 40), -1)
                cv2.putText(picture, text, (x + 2, top + NOTE - 4), FONT, 0.36, (255, 255, 255), 1, cv2.LINE_AA)
    picture[:top_down.shape[0], columns * TILE:] = top_down
    return picture


def check_output(out: Path, suffixes: tuple[str, ...], overwrite: bool) -> Path:
    """Refuse a suffix the writer can't make and an existing file without ``overwrite``."""
    if out.suffix.lower() not in suffixes:
        raise UserError(f"can't write {str(out)!r}: its suffix must be one of {', '.join(suffixes)}")
    if out.exists() and not overwrite:
        raise UserError(f"{str(out)!r} already exists; pass --overwrite to replace it")
    return out


def write_video(frames: Iterable[np.ndarray], out: Path, fps: int = VIDEO_FPS) -> tuple[int, int, int]:
    """RGB frames of one size as an MP4 (mp4v, streamed) or an animated GIF, written atomically;
    returns the frame count, width and height."""
    out.parent.mkdir(parents=True, exist_ok=True)
    frames = iter(frames)
    first = next(frames)
    count = 1
    with atomic_path(out, suffix=out.suffix) as temporary:
        if out.suffix.lower() == ".gif":
            if not hasattr(cv2, "imwriteanimation"):
                raise UserError(f"writing a GIF needs OpenCV 4.11 or newer (this is {cv2.__version__}); "
                                "write an .mp4 instead")
            animation = cv2.Animation()
            animation.frames = [cv2.cvtColor(f, cv2.COLOR_RGB2BGR) for f in (first, *frames)]
            animation.durations = [int(1000 / fps)] * len(animation.frames)
            count = len(animation.frames)
            written = cv2.imwriteanimation(str(temporary), animation)
        else:
            writer = cv2.VideoWriter(str(temporary), cv2.VideoWriter_fourcc(*"mp4v"), fps, first.shape[1::-1])
            written = writer.isOpened()
            writer.write(cv2.cvtColor(first, cv2.COLOR_RGB2BGR))
            for frame in frames:
                writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
                count += 1
            writer.release()
        if not written:
            raise UserError(f"OpenCV can't write {str(out)!r}")
    return count, first.shape[1], first.shape[0]


@dataclass
class StoredEpisode:
    """One episode's rows for the chosen UAVs, read straight from its file."""

    episode: int
    uavs: list[int]
    variants: list[str]
    obstacle_names: list[str]
    """Per obstacle, its shape in every variant (``cube/sphere``)."""
    top_down: TopDownMap
    depth: list[np.ndarray]
    """Per UAV, uint16 mm [T_u + 1, V, H, W]: the rows, then the final observation."""
    d_min: list[np.ndarray]
    position: list[np.ndarray]
    outcome: list[str]
    depth_max: float

    @property
    def steps(self) -> int:
        return max(len(d) - 1 for d in self.depth)


def read_episode(path: str | Path, episode: int, uav: int | None = None) -> StoredEpisode:
    dataset = open_dataset(path)
    manifest = dataset.manifest
    if not schema.has_final(manifest["version"]):
        raise UserError(f"dataset {str(path)!r} is version {manifest['version']}, which stores no final "
                        "observations; recollect it with this crl to view an episode")
    if not 0 <= episode < manifest["episodes"]:
        raise UserError(f"episode {episode} is outside the dataset's 0..{manifest['episodes'] - 1}")
    if uav is not None and not 0 <= uav < manifest["num_uavs"]:
        raise UserError(f"uav {uav} is outside the dataset's 0..{manifest['num_uavs'] - 1}")
    uavs = [uav] if uav is not None else list(range(manifest["num_uavs"]))
    for file in dataset.files:
        with open_h5(file) as handle:
            table = handle[schema.EPISODES_GROUP]
            entries = np.flatnonzero(table["episode"][:] == episode)
            if len(entries):
                return _episode_from(handle, int(entries[0]), episode, uavs, manifest)
    raise UserError(f"episode {episode} is in none of the files of {str(path)!r}; run crl data check {path}")


def _episode_from(handle, entry: int, episode: int, uavs: list[int], manifest: dict) -> StoredEpisode:
    table = handle[schema.EPISODES_GROUP]
    start, count = int(table["row_start"][entry]), int(table["row_count"][entry])
    agents = handle["agent"][start:start + count]
    final = handle[schema.FINAL_GROUP]
    final_rows = np.flatnonzero(final["episode"][:] == episode)
    final_agent = final["agent"][final_rows]
    sim = from_dict(SimConfig, manifest["config"]["sim"])
    shapes = [[name.decode() for name in per_variant] for per_variant in table["obstacle_shape"][entry]]
    names = ["/".join(dict.fromkeys(variant[m] for variant in shapes)) for m in range(len(shapes[0]))]
    # Sizes as obstacle_size: a sizing rule's per-shape scale is the simulator's, which crl.data can't import.
    top_down = TopDownMap(tuple(sim.arena), table["obstacle_position"][entry], names,
                          np.full(len(names), sim.obstacle_size), table["start"][entry], table["goal_position"][entry],
                          map_side(len(uavs)))
    depth, d_min, position = [], [], []
    for uav in uavs:
        rows = start + np.flatnonzero(agents == uav)
        last = int(final_rows[np.flatnonzero(final_agent == uav)[0]])
        depth.append(np.concatenate([handle["depth"][rows[0]:rows[-1] + 1], final["depth"][last:last + 1]]))
        d_min.append(np.concatenate([handle["d_min"][rows[0]:rows[-1] + 1], final["d_min"][last:last + 1]]))
        position.append(np.concatenate([handle["pose"][rows[0]:rows[-1] + 1, :3], final["pose"][last:last + 1, :3]]))
    outcomes = [table["outcome"][entry][uav].decode() for uav in uavs]
    return StoredEpisode(episode, uavs, list(manifest["variants"]), names, top_down, depth, d_min, position, outcomes,
                         sim.depth_max)


def episode_frames(stored: StoredEpisode) -> Iterator[np.ndarray]:
    """One picture per stored step. A UAV shows its row of that step while it flies; once it has
    finished, its final observation and its outcome."""
    for step in range(stored.steps):
        tile_rows, trails, status = [], [], []
        for j, uav in enumerate(stored.uavs):
            flown = len(stored.depth[j]) - 1
            at = min(step, flown)
            outcome = stored.outcome[j] if step >= flown - 1 else "flying"
            depth = schema.millimetres_to_metres(stored.depth[j][at])
            note = "" if outcome == "flying" else outcome
            tile_rows.append([Tile(depth[v], f"uav {uav} {name}", note, f"d_min {stored.d_min[j][at, v]:.1f} m",
                                   COLOURS[uav % 10]) for v, name in enumerate(stored.variants)])
            trails.append(stored.position[j][:at + 1])
            status.append(outcome)
        title = f"episode {stored.episode} step {step}/{stored.steps}"
        if len(stored.uavs) == 1:
            title += f" uav {stored.uavs[0]}: {status[0]}"
        else:
            title += f": {sum(s == 'flying' for s in status)} flying"
        yield flight_picture(tile_rows, stored.depth_max, stored.top_down.draw(trails, stored.uavs, title))


@dataclass
class EpisodeVideo:
    path: Path
    frames: int
    width: int
    height: int


def view_episode(path: str | Path, episode: int, out: str | Path, uav: int | None = None,
                 overwrite: bool = False) -> EpisodeVideo:
    """Write ``out`` (.mp4 or .gif): episode ``episode`` of the dataset, one UAV or all of them."""
    out = check_output(Path(out), VIDEO_SUFFIXES, overwrite)
    return EpisodeVideo(out, *write_video(episode_frames(read_episode(path, episode, uav)), out))


def view(path: str | Path, out: str | Path = "pairs.png", rows: list[int] | None = None, count: int = 4,
         overwrite: bool = False) -> Path:
    """Write ``out``: one line per dataset row (``rows``, or ``count`` spread over the dataset), one
    column per variant, each frame in metres on the same colour scale (``depth_image``: near bright)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from crl.data.reader import PairedDepthDataset

    out = Path(out)
    if out.suffix.lower() not in PICTURE_SUFFIXES:
        out = out.with_name(out.name + ".png")  # what matplotlib would write; report the real name
    check_output(out, PICTURE_SUFFIXES, overwrite)
    dataset = PairedDepthDataset(path, stack=1, split="all")
    if count < 1:
        raise UserError(f"count {count} is not valid; need at least 1 row to show")
    if rows is None:
        rows = np.linspace(0, len(dataset) - 1, min(count, len(dataset))).round().astype(int).tolist()
    for row in rows:
        if not 0 <= row < len(dataset):
            raise UserError(f"row {row} is outside the dataset's 0..{len(dataset) - 1}")
    depth_max = dataset.sim_config.depth_max
    variants = dataset.variants
    figure, axes = plt.subplots(len(rows), len(variants), figsize=(2.2 * len(variants), 2.2 * len(rows)),
                                squeeze=False)
    for line, row in enumerate(rows):
        sample = dataset[row]
        for column, name in enumerate(variants):
            axis = axes[line, column]
            axis.imshow(depth_image(sample["depth"][column, -1].numpy(), depth_max))
            axis.set_xticks([])
            axis.set_yticks([])
            if line == 0:
                axis.set_title(name)
            if column == 0:
                axis.set_ylabel(f"ep {int(sample['episode'])} uav {int(sample['agent'])}\nstep {int(sample['step'])}",
                                fontsize=8)
    figure.suptitle(f"{Path(path).name}: paired depth (0..{depth_max:g} m, near bright)", fontsize=9)
    figure.tight_layout()
    depth_colourbar(figure, axes, depth_max)
    out.parent.mkdir(parents=True, exist_ok=True)
    with disk_full_is_user_error(out, "nothing was written: free some space and run it again"):
        atomic_write(out, lambda temporary: figure.savefig(temporary, dpi=100), suffix=out.suffix)  # whole or absent
    plt.close(figure)
    dataset.close()
    return out
