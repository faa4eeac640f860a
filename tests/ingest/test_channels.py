"""Channel order and the sign of e and ė, on logs with known constant values."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from ingest.simulate import simulate_run, write_log

JOINT = np.arange(1, 8, dtype=float)


def constant_run():
    run = simulate_run(1.0, seed=5)
    n = len(run.stamp_ns)
    q = np.tile(np.linspace(-1, 1, 7), (n, 1))
    return dataclasses.replace(
        run,
        q=q,
        q_d=q + 0.01 * JOINT,  # e = q_d - q = +0.01 j
        dq=np.full((n, 7), 0.5),
        dq_d=0.5 - 0.02 * JOINT[None, :].repeat(n, 0),  # ė = -0.02 j
        tau_J=np.tile(JOINT, (n, 1)),
        tau_ext=np.tile(10 + JOINT, (n, 1)),
    )


@pytest.mark.parametrize(
    "fmt", ["rosbag1", "rosbag2"]
)  # flat FrankaState and nested FrankaRobotState
def test_channels_are_tau_J_tau_ext_e_edot_with_e_equal_qd_minus_q(fmt, tmp_path: Path, cli):
    path = tmp_path / ("log.bag" if fmt == "rosbag1" else "log")
    write_log(constant_run(), path, fmt)
    (run,) = cli.json("ingest", str(path))
    cli.json("windows", run["run_id"], "--out", str(tmp_path / "w.parquet"))
    features = np.stack(
        pq.read_table(tmp_path / "w.parquet").column("features").to_numpy(zero_copy_only=False)
    )
    expected_row = np.concatenate([JOINT, 10 + JOINT, 0.01 * JOINT, -0.02 * JOINT])
    windows = features.reshape(len(features), 28, 28)  # (window, sample, channel)
    np.testing.assert_allclose(windows, np.broadcast_to(expected_row, windows.shape), rtol=1e-5)
