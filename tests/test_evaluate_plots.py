"""The trajectory figure (figure 8) draws each obstacle as the simulator builds it: its silhouette in each view."""

import numpy as np
import pytest

from crl.evaluate import plots
from crl.sim.shapes import SHAPES

VIEWS = ((0, 1), (0, 2), (1, 2))
"""The top, front and side views' world axes, in the order of the figure's panels after the perspective."""


def one_episode(**scene) -> dict[str, np.ndarray]:
    positions = np.linspace([-6.0, 0.0, 4.0], [6.0, 1.0, 5.0], 10)[:, None]  # [T, 1 UAV, 3]
    return {"positions": positions, "flying": np.ones((10, 1), bool), "starts": positions[0], "goals": positions[-1],
            **scene}


@pytest.fixture
def drawn(monkeypatch):
    """The figures ``plot_trajectories`` would save."""
    figures = []
    monkeypatch.setattr(plots, "save_figure", lambda figure, path, tight=True: figures.append(figure) or path)
    return figures


def test_each_view_draws_each_obstacles_outline_at_its_yaw(drawn, tmp_path):
    """Issue 33: a triangle prism was drawn as a square; now every view shows the silhouette ``Shape.outline``."""
    names, sizes, yaws = ["triangle", "sphere"], [2.0, 1.5], [0.4, 1.0]
    centres = np.array([[0.0, 2.0, 5.0], [3.0, -2.0, 4.0]])
    scene = {"obstacle_positions": centres, "obstacle_shapes": np.array(names), "obstacle_sizes": np.array(sizes),
             "obstacle_yaws": np.array(yaws)}
    plots.plot_trajectories({"scripted": one_episode(**scene)}, tmp_path / "t.png")
    (figure,) = drawn
    perspective, *views = figure.axes
    assert len(perspective.collections) >= len(names)  # the surfaces, besides the markers
    for ax, axes in zip(views, VIEWS):
        assert len(ax.patches) == len(names)
        for patch, name, size, centre, yaw in zip(ax.patches, names, sizes, centres, yaws):
            expected = SHAPES.get(name)(size).outline(centre, yaw, axes)
            np.testing.assert_allclose(patch.get_xy()[:len(expected)], expected)
    top_triangle = views[0].patches[0].get_xy()
    assert len(np.unique(top_triangle.round(9), axis=0)) == 3


def test_a_trajectory_recorded_before_shapes_and_yaws_draws_unturned_cubes():
    old = one_episode(obstacle_positions=np.array([[1.0, 1.0, 5.0]]), obstacle_size=np.array(2.0))
    ((shape, centre, yaw),) = plots.trajectory_obstacles(old)
    assert (shape.name, shape.size, yaw) == ("cube", 2.0, 0.0)
    np.testing.assert_allclose(shape.outline(centre, yaw, (0, 1)), [[0, 0], [2, 0], [2, 2], [0, 2]], atol=1e-12)
