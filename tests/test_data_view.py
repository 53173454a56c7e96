"""``crl data view --episode``: one frame per stored step, of the size it reports, showing the stored depth;
near bright in the video and in the PNG of rows alike; ``--overwrite`` for an existing output;
``crl data info --json``."""

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
from matplotlib.axes import Axes
from typer.testing import CliRunner

from crl.cli import app
from crl.data import PairedDepthDataset, info, iterate_episodes, schema
from crl.data.view import LABEL, TILE, Tile, depth_image, episode_frames, flight_picture, read_episode, view

runner = CliRunner()


def video_frames(path) -> list[np.ndarray]:
    if path.suffix == ".gif":
        ok, animation = cv2.imreadanimation(str(path))
        assert ok
        return list(animation.frames)
    capture, frames = cv2.VideoCapture(str(path)), []
    while True:
        ok, frame = capture.read()
        if not ok:
            return frames
        frames.append(frame)


def flight_steps(dataset, episode: int, uav: int | None = None) -> int:
    """The episode's steps as the dataset's rows count them: the longest flight, or one UAV's."""
    return max(len(e) for e in iterate_episodes(dataset) if e.episode == episode and uav in (None, e.agent))


@pytest.mark.parametrize("uav, suffix", [(None, ".mp4"), (1, ".gif")])
def test_the_video_has_one_frame_per_stored_step(smoke_dataset, tmp_path, uav, suffix):
    out = tmp_path / f"flight{suffix}"
    args = ["data", "view", str(smoke_dataset), "--episode", "1", "--out", str(out)] + (["--uav", "1"] if uav else [])
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    frames = video_frames(out)
    assert len(frames) == flight_steps(smoke_dataset, 1, uav) > 0
    rows = 2 if uav is None else 1  # a row of variant tiles per UAV
    height, width = frames[0].shape[:2]
    assert f"{len(frames)} frames of {width} x {height} px" in result.output
    variants = len(info(smoke_dataset).manifest["variants"])
    assert width == variants * TILE + max(256, rows * (TILE + LABEL)) and height >= rows * (TILE + LABEL)


def test_a_frame_shows_each_variant_of_the_stored_row(smoke_dataset):
    """The tile of UAV u, variant v in frame t is that row's stored depth, on the viewer's colour scale."""
    stored = read_episode(smoke_dataset, 0)
    first, step = next(iterate_episodes(smoke_dataset)), 5  # episode 0, UAV 0
    frame = list(episode_frames(stored))[step]
    for v in range(len(stored.variants)):
        depth = schema.millimetres_to_metres(first.depth[step, v])
        expected = cv2.resize(depth_image(depth, stored.depth_max), (TILE, TILE), interpolation=cv2.INTER_NEAREST)
        tile = frame[LABEL:LABEL + TILE, v * TILE:(v + 1) * TILE]
        middle = slice(16, TILE - 16)  # the notes are written on the tile's top and bottom
        np.testing.assert_array_equal(tile[middle], expected[middle])


def luminance(rgb: np.ndarray) -> float:
    return float(np.asarray(rgb, np.float64)[:3] @ [0.299, 0.587, 0.114])


def test_near_is_bright_in_the_episode_video_and_in_the_pairs_png(smoke_dataset, tmp_path, monkeypatch):
    """Issue 33: the video drew near bright and the PNG of rows near dark; both colour through ``depth_image``."""
    depth = np.full((8, 8), 18.0, np.float32)
    depth[:4] = 1.0  # near above, far below
    frame = flight_picture([[Tile(depth, "uav 0")]], 20.0, np.full((256, 256, 3), 255, np.uint8))
    tile = frame[LABEL:LABEL + TILE, :TILE]
    assert luminance(tile[TILE // 4, TILE // 2]) > luminance(tile[3 * TILE // 4, TILE // 2]) + 100

    shown, imshow = [], Axes.imshow
    monkeypatch.setattr(Axes, "imshow", lambda axes, image, *args, **kwargs: (
        shown.append(np.asarray(image)), imshow(axes, image, *args, **kwargs))[1])
    view(smoke_dataset, tmp_path / "pairs.png", rows=[0])
    dataset = PairedDepthDataset(smoke_dataset, stack=1, split="all")
    stored = dataset[0]["depth"][:, -1].numpy()
    dataset.close()
    assert len(shown) == len(stored)
    for image, depth in zip(shown, stored):
        near = np.unravel_index(depth.argmin(), depth.shape)
        far = np.unravel_index(depth.argmax(), depth.shape)
        assert depth[near] < depth[far] and image.shape == (*depth.shape, 3)
        assert luminance(image[near]) > luminance(image[far])


def test_an_existing_output_needs_overwrite(smoke_dataset, tmp_path):
    """Issue 25 case 3: a second view used to replace the first file silently."""
    out = tmp_path / "mine.png"
    out.write_bytes(b"keep me")
    result = subprocess.run([sys.executable, "-m", "crl", "data", "view", str(smoke_dataset), "--out", str(out)],
                            capture_output=True, text=True, timeout=120)
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1 and "--overwrite" in lines[0], result.stderr
    assert out.read_bytes() == b"keep me"
    result = runner.invoke(app, ["data", "view", str(smoke_dataset), "--out", str(out), "--overwrite"])
    assert result.exit_code == 0 and out.read_bytes()[:4] == b"\x89PNG"


def test_info_json_is_what_info_reads(smoke_dataset):
    result = runner.invoke(app, ["data", "info", str(smoke_dataset), "--json"])
    assert result.exit_code == 0, result.output
    found = json.loads(result.output)
    expected = info(smoke_dataset)
    assert found["rows"] == expected.manifest["rows"] and found["variants"] == expected.manifest["variants"]
    assert found["bytes_on_disk"] == expected.bytes_on_disk and found["status"] == "complete"
    assert found["config"] == expected.manifest["config"]
