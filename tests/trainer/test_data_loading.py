"""Training windows stream from a dataset version with the features held once, in stable order."""

from __future__ import annotations

import numpy as np
import pytest

from dataset.schema import LABEL_TO_CLASS_3, N_CHANNELS, WINDOW_SAMPLES
from dataset.versions import read_version
from trainer.data import classes_for, load_windows, stable_order


@pytest.mark.parametrize("split", ["train", "test", None])
def test_streamed_windows_equal_the_whole_version_read_at_once(registered, split) -> None:
    ws, _ = registered
    table = read_version(ws.tables, "source", 1, split=split)
    expected_x = np.stack(table.column("features").to_numpy(zero_copy_only=False))
    classes = classes_for("3class")
    expected_y = [classes.index(LABEL_TO_CLASS_3[lab]) for lab in table.column("label").to_pylist()]

    windows = load_windows(ws.tables, "source", 1, split, "3class")
    assert len(windows) == table.num_rows > 0
    np.testing.assert_array_equal(windows.x, expected_x.reshape(-1, WINDOW_SAMPLES, N_CHANNELS))
    assert windows.y.tolist() == expected_y
    assert windows.run_ids.tolist() == table.column("run_id").to_pylist()


def test_stable_order_sorts_by_run_segment_and_start() -> None:
    runs = np.array(["b", "a", "a", "b", "a"], dtype=object)
    segments = np.array([0, 1, 0, 0, 0])
    starts = np.array([5, 1, 9, 2, 3])
    order = stable_order(runs, segments, starts)
    assert order is not None
    rows = list(zip(runs[order], segments[order], starts[order], strict=True))
    assert rows == [("a", 0, 3), ("a", 0, 9), ("a", 1, 1), ("b", 0, 2), ("b", 0, 5)]
    assert stable_order(runs[order], segments[order], starts[order]) is None
