"""Pictures of the simulator: every UAV's depth view beside a top-down map, and episode videos.

Drawn with OpenCV (``crl.data.view``'s drawing, shared with ``crl data view``), fast enough for
``render()`` at every step: the map's static part is drawn once per scene (``FlightPainter``).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from crl.config import SimConfig
from crl.data.view import COLOURS, Tile, TopDownMap, check_output, flight_picture, map_side, write_video
from crl.sim.builtin_policies import ScriptedPolicy
from crl.sim.env import MultiUAVEnv

TILES_PER_ROW = 4
STILL_SUFFIXES = (".png", ".jpg")


class FlightPainter:
    """Draws an env's picture; keeps each UAV's trail and the map of the current scene between calls."""

    def __init__(self, env: MultiUAVEnv):
        self.env = env
        self.trails: list[list[np.ndarray]] = []
        self._scene, self._map = None, None

    def restart(self) -> None:
        """Call after ``env.reset``: trails start at the UAVs' positions."""
        self.trails = [[p.copy()] for p in self.env.state.position]

    def advance(self) -> None:
        """Call after ``env.step``."""
        for trail, position in zip(self.trails, self.env.state.position):
            trail.append(position.copy())

    def draw(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """uint8 RGB: the newest depth frame of each UAV (outcome and d_min on it) and the top-down map
        with the trails since ``restart``."""
        env, cfg = self.env, self.env.config
        if self._scene is not env.scene:
            obstacles = env.scene.obstacles(cfg)
            self._map = TopDownMap(tuple(cfg.arena), np.array([centre for _, centre, _ in obstacles]),
                                   [shape.name for shape, _, _ in obstacles],
                                   np.array([shape.size for shape, _, _ in obstacles]), env.scene.starts,
                                   env.scene.goals, map_side(-(-env.num_uavs // TILES_PER_ROW)))
            self._scene = env.scene
        tiles = []
        for i in range(env.num_uavs):
            depth = obs["depth"][i, -1]
            outcome = "" if env.outcomes[i] == "flying" else env.outcomes[i]
            tiles.append(Tile(depth, f"UAV {i}", outcome, f"d_min {depth.min():.1f} m", COLOURS[i % 10]))
        rows = [tiles[start:start + TILES_PER_ROW] for start in range(0, len(tiles), TILES_PER_ROW)]
        trails = [np.array(trail) for trail in self.trails]
        title = f"{cfg.shape}, {cfg.weather}, step {env.step_count}"
        return flight_picture(rows, cfg.depth_max, self._map.draw(trails, list(range(env.num_uavs)), title))


def preview(config: SimConfig, out: Path, video: Path | None = None) -> list[Path]:
    """Write ``out`` (PNG of the first instant) and optionally ``video`` (MP4 of a scripted episode)."""
    written = []
    with MultiUAVEnv(config) as env:
        obs = env.reset(seed=config.seed)
        out = Path(out)
        if out.suffix.lower() not in STILL_SUFFIXES:
            out = out.with_name(out.name + ".png")
        out.parent.mkdir(parents=True, exist_ok=True)
        painter = FlightPainter(env)
        painter.restart()
        if not cv2.imwrite(str(out), cv2.cvtColor(painter.draw(obs), cv2.COLOR_RGB2BGR)):
            raise OSError(f"OpenCV could not write {str(out)!r}")
        written.append(out)
        if video is not None:
            written.append(record_video(env, ScriptedPolicy(config), Path(video), seed=config.seed))
    return written


def record_video(env: MultiUAVEnv, policy, path: Path, seed: int) -> Path:
    """An MP4 (or GIF) of one episode: depth views and the top-down map at each 0.2 s step."""
    from rich.progress import track

    check_output(path, (".mp4", ".gif"), overwrite=True)
    obs = env.reset(seed=seed)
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
