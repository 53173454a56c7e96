"""The pure parts of the dataset format: depth units, frame stacking, splits, chunk sizes."""

import numpy as np
import pytest

from crl.data import schema
from crl.data.reader import split_episodes
from crl.errors import UserError


def test_depth_is_stored_as_rounded_millimetres():
    depth = np.array([0.2, 1.2344, 1.2346, 20.0], dtype=np.float32)
    stored = schema.depth_to_millimetres(depth)
    assert stored.dtype == np.uint16
    assert stored.tolist() == [200, 1234, 1235, 20000]
    np.testing.assert_allclose(schema.millimetres_to_metres(stored), [0.2, 1.234, 1.235, 20.0], rtol=0, atol=1e-6)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -0.01, 65.6])
def test_depth_that_uint16_millimetres_cannot_hold_is_refused(bad):
    with pytest.raises(ValueError):
        schema.depth_to_millimetres(np.array([1.0, bad]))


def test_stack_rows_repeat_the_first_frame_at_episode_start():
    # Rows 10, 11, 12, ... are steps 0, 1, 2, ... of one UAV.
    assert schema.stack_rows(10, 0, 4).tolist() == [10, 10, 10, 10]
    assert schema.stack_rows(11, 1, 4).tolist() == [10, 10, 10, 11]
    assert schema.stack_rows(12, 2, 4).tolist() == [10, 10, 11, 12]
    assert schema.stack_rows(15, 5, 4).tolist() == [12, 13, 14, 15]
    assert schema.stack_rows(15, 5, 1).tolist() == [15]


def test_split_is_by_episode_disjoint_and_covers_everything():
    episodes = np.arange(20)
    train = split_episodes(episodes, "train", 0.25, seed=3)
    val = split_episodes(episodes, "val", 0.25, seed=3)
    assert len(val) == 5 and len(train) == 15
    assert not set(train) & set(val)
    assert sorted(set(train) | set(val)) == episodes.tolist()
    assert split_episodes(episodes, "all", 0.25, seed=3).tolist() == episodes.tolist()
    assert split_episodes(episodes, "val", 0.25, seed=4).tolist() != val.tolist()


def test_two_episodes_still_give_a_validation_episode():
    assert len(split_episodes(np.arange(2), "val", 0.1, seed=0)) == 1
    assert len(split_episodes(np.arange(2), "val", 0.0, seed=0)) == 0


def test_unknown_split_and_bad_fraction_are_user_errors():
    with pytest.raises(UserError, match="split"):
        split_episodes(np.arange(4), "test", 0.1, 0)
    with pytest.raises(UserError, match="val_fraction"):
        split_episodes(np.arange(4), "val", 1.5, 0)


def test_depth_chunks_are_whole_rows_near_128_kib():
    layout = schema.Layout(("cube", "sphere"), 84, 8, 4)
    rows = schema.rows_per_chunk(layout)
    row_bytes = 2 * 84 * 84 * 2
    assert rows == 4 and 64 * 1024 <= rows * row_bytes <= 256 * 1024
    assert schema.rows_per_chunk(schema.Layout(("cube",), 512, 8, 4)) == 1
