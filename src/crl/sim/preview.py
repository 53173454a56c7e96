"""Pictures of the simulator: every UAV's depth view beside a top-down map, and episode videos.

Drawn with OpenCV (``crl.data.view``'s drawing, shared with ``crl data view``), fast enough for
``render()`` at every step: the map's static part is drawn once per scene (``FlightPainter``).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from crl.config import SimConfig
from crl.data.view import COLOURS, VIDEO_SUFFIXES, Tile, TopDownMap, check_output, flight_picture, map_side, write_video
from crl.files import atomic_path
from crl.sim.builtin_policies import ScriptedPolicy, bind_world
from crl.sim.env import MultiUAVEnv

TILES_PER_ROW = 4
STILL_SUFFIXES = (".png", ".jpg")


class FlightPainter:
    """Draws an env's picture; keeps each UAV's trail and the map of the current scene between calls."""

    def __init__(self, env: MultiUAVEnv):
        self.env = env
        # Every UAV's position at each step since restart, one buffer filled in place so a frame
        # copies no trail: rows [:_flown] hold the flight so far.
        self._positions = np.zeros((0, env.num_uavs, 3))
        self._flown = 0
        self._scene, self._tile_rows, self._map = None, 0, None

    @property
    def trails(self) -> list[np.ndarray]:
        """Per UAV, its positions since ``restart`` [steps + 1, 3] (views of the buffer)."""
        flown = self._positions[:self._flown]
        return [flown[:, i] for i in range(self.env.num_uavs)]

    def restart(self) -> None:
        """Call after ``env.reset``: trails start at the UAVs' positions."""
        self._positions = np.empty((self.env.config.max_steps + 1, self.env.num_uavs, 3))
        self._flown = 0
        self.advance()

    def advance(self) -> None:
        """Call after ``env.step``."""
        if self._flown == len(self._positions):  # stepped on past the episode's end
            self._positions = np.concatenate([self._positions, np.empty_like(self._positions)])
        self._positions[self._flown] = self.env.state.position
        self._flown += 1

    def draw(self, obs: dict[str, np.ndarray], uavs: list[int] | None = None) -> np.ndarray:
        """uint8 RGB: the newest depth frame of each of ``uavs`` (all by default; outcome and d_min on
        it) and the top-down map with every UAV's trail since ``restart``. Fewer tiles make a smaller
        picture, which is what a video encoder's time is proportional to."""
        env, cfg = self.env, self.env.config
        uavs = list(range(env.num_uavs)) if uavs is None else list(uavs)
        tile_rows = -(-len(uavs) // TILES_PER_ROW)
        if self._scene is not env.scene or self._tile_rows != tile_rows:
            obstacles = env.scene.obstacles(cfg)
            self._map = TopDownMap(tuple(cfg.arena), np.array([centre for _, centre, _ in obstacles]),
                                   [shape.name for shape, _, _ in obstacles],
                                   np.array([shape.size for shape, _, _ in obstacles]), env.scene.starts,
                                   env.scene.goals, map_side(tile_rows))
            self._scene, self._tile_rows = env.scene, tile_rows
        tiles = []
        for i in uavs:
            depth = obs["depth"][i, -1]
            outcome = "" if env.outcomes[i] == "flying" else env.outcomes[i]
            tiles.append(Tile(depth, f"UAV {i}", outcome, f"d_min {depth.min():.1f} m", COLOURS[i % 10]))
        rows = [tiles[start:start + TILES_PER_ROW] for start in range(0, len(tiles), TILES_PER_ROW)]
        title = f"{cfg.shape}, {cfg.weather}, step {env.step_count}"
        return flight_picture(rows, cfg.depth_max, self._map.draw(self.trails, list(range(env.num_uavs)), title))


def preview(config: SimConfig, out: Path, video: Path | None = None, overwrite: bool = False) -> list[Path]:
    """Write ``out`` (PNG of the first instant) and optionally ``video`` (MP4 of a scripted episode); a file that
    exists is refused before anything is flown unless ``overwrite`` (the rule of every crl output file)."""
    out = Path(out)
    if out.suffix.lower() not in STILL_SUFFIXES:
        out = out.with_name(out.name + ".png")
    check_output(out, STILL_SUFFIXES, overwrite)
    if video is not None:
        video = check_output(Path(video), VIDEO_SUFFIXES, overwrite)
    written = []
    with MultiUAVEnv(config) as env:
        obs = env.reset(seed=config.seed)
        out.parent.mkdir(parents=True, exist_ok=True)
        painter = FlightPainter(env)
        painter.restart()
        with atomic_path(out, suffix=out.suffix) as temporary:
            if not cv2.imwrite(str(temporary), cv2.cvtColor(painter.draw(obs), cv2.COLOR_RGB2BGR)):
                raise OSError(f"OpenCV could not write {str(out)!r}")
        written.append(out)
        if video is not None:
            written.append(record_video(env, ScriptedPolicy(config), video, seed=config.seed))
    return written


def record_video(env: MultiUAVEnv, policy, path: Path, seed: int) -> Path:
    """An MP4 (or GIF) of one episode: depth views and the top-down map at each 0.2 s step."""
    from rich.progress import track

    check_output(path, (".mp4", ".gif"), overwrite=True)
    obs = env.reset(seed=seed)
    bind_world(policy, env)
    painter = FlightPainter(env)
    painter.restart()

    def frames():
        nonlocal obs
        for _ in track(range(env.config.max_steps + 1), description="video", transient=True):
            yield painter.draw(obs)
            if not env.active.any():
                return
            obs, *_ = env.step(policy.act(obs))
            painter.advance()

    write_video(frames(), path)
    return path
