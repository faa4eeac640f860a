"""The streaming detector: its windows are ingest's, its decisions the model's, its events
the runs of its decisions."""

from __future__ import annotations

import numpy as np
import pytest

from api.services.detect import Detector, load_model
from api.services.ingest import ingest_path
from api.services.replay import LogSamples
from api.services.settings import Settings
from api.services.workspace import Workspace
from ingest import InvalidLogError
from ingest.stream import message_channels
from trainer.decision import Policy
from trainer.events import streams

from .conftest import MODEL


def online_windows(detector: Detector, samples) -> tuple[np.ndarray, np.ndarray]:
    """Every window the detector cuts, one sample at a time."""
    starts, features = [], []
    for t, x in samples:
        batch = detector.cut(t, x)
        starts.append(batch.t_start_ns), features.append(batch.features)
    batch = detector.samples.finish()
    starts.append(batch.t_start_ns), features.append(batch.features)
    return np.concatenate(starts), np.concatenate(features)


def stored(ws: Workspace, run_id: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    table = ws.windows.read_run(run_id)
    features = table.column("features").combine_chunks().flatten().to_numpy()
    return (
        table.column("t_start_ns").to_numpy(),
        table.column("segment").to_numpy(),
        features.reshape(table.num_rows, -1),
    )


def test_online_windows_equal_the_stride_1_windows_table(served, served_ws):
    model = load_model(served_ws, MODEL)
    for run_id, log in served.logs.items():
        starts, features = online_windows(Detector(model), LogSamples(log))
        table_starts, _, table_features = stored(served_ws, run_id)
        np.testing.assert_array_equal(starts, table_starts)
        np.testing.assert_allclose(features, table_features, rtol=1e-6, atol=1e-6)


def test_online_windows_hold_every_window_of_the_default_stride_table(served, served_ws, tmp_path):
    """Ingested at the default stride (14): each stored window is one of the online ones, and
    the protocol's stride-1 windows rebuilt from the table are the online ones up to its tail."""
    run_id, log = next(iter(served.logs.items()))
    ws = Workspace(Settings(data_dir=tmp_path / "data"))
    try:
        (outcome,) = ingest_path(ws, log)
        starts, segments, features = stored(ws, outcome.run.run_id)
    finally:
        ws.close()
    assert np.all(np.diff(starts[segments == 0]) == 14 * 5_000_000)
    online_starts, online = online_windows(Detector(load_model(served_ws, MODEL)), LogSamples(log))
    at = np.searchsorted(online_starts, starts)
    np.testing.assert_array_equal(online_starts[at], starts)
    np.testing.assert_allclose(online[at], features, rtol=1e-6, atol=1e-6)
    from dataset import WindowSpec

    for stream in streams(run_id, starts, segments, features.reshape(-1), WindowSpec()):
        first = np.searchsorted(online_starts, stream.start_ns)
        np.testing.assert_array_equal(online_starts[first], stream.start_ns)
        np.testing.assert_allclose(
            online[first], stream.x.reshape(len(first), -1), rtol=1e-6, atol=1e-6
        )


def events_by_hand(t_ns, probs, k, period_ns, classes):
    """Debounce written out plainly, then each maximal run of one reported contact class."""
    predicted = probs.argmax(axis=1)
    reported, current, candidate, agreeing = [], 0, 0, 0
    for c in predicted:
        if c in (current, 0):
            current, agreeing = c, 0
        else:
            agreeing = agreeing + 1 if c == candidate and agreeing else 1
            candidate = c
            if agreeing >= k:
                current, agreeing = c, 0
        reported.append(current)
    events, i = [], 0
    while i < len(reported):
        c = reported[i]
        j = i
        while j < len(reported) and reported[j] == c:
            j += 1
        if c != 0:
            onset = i
            while onset > 0 and predicted[onset - 1] == c:
                onset -= 1
            end = t_ns[j] if j < len(t_ns) else t_ns[-1] + period_ns
            mean = float(np.mean(probs[i:j, c]))
            events.append((classes[c], int(t_ns[onset]), int(t_ns[i]), int(end), mean))
        i = j
    return events


@pytest.mark.parametrize("k", [1, 4])
def test_events_are_the_runs_of_the_policys_decisions(served, served_ws, k):
    model = load_model(served_ws, MODEL, Policy.parse("argmax" if k == 1 else f"debounce:{k}"))
    run_id, log = next(iter(served.logs.items()))
    detector = Detector(model)
    found = []
    for t, x in LogSamples(log):
        found += detector.push(t, x).closed
    found += detector.finish().closed
    starts, segments, features = stored(served_ws, run_id)
    assert set(segments.tolist()) == {0}  # one segment: a run of decisions never restarts
    t_ns = starts + 27 * model.spec.period_ns
    probs = model.probabilities(features)
    expected = events_by_hand(t_ns, probs, k, model.spec.period_ns, model.classes)
    assert len(found) == len(expected) > 0
    for event, (label, start, first, end, probability) in zip(found, expected, strict=True):
        assert (event.label, event.start_ns, event.first_detected_ns, event.end_ns) == (
            label, start, first, end,
        )  # fmt: skip
        assert event.probability == pytest.approx(probability, abs=1e-5)
        assert event.first_detected_ns - event.start_ns >= (k - 1) * model.spec.period_ns


def test_a_message_s_fields_give_its_28_channels():
    rng = np.random.default_rng(0)
    v = {name: rng.normal(size=7) for name in ("effort", "tau", "q", "q_d", "dq", "dq_d")}
    ros2 = {
        "measured_joint_state": {"effort": v["effort"].tolist(), "position": v["q"].tolist(),
                                 "velocity": v["dq"].tolist()},
        "desired_joint_state": {"position": v["q_d"].tolist(), "velocity": v["dq_d"].tolist()},
        "tau_ext_hat_filtered": {"effort": v["tau"].tolist()},
    }  # fmt: skip
    expected = np.concatenate([v["effort"], v["tau"], v["q_d"] - v["q"], v["dq_d"] - v["dq"]])
    np.testing.assert_allclose(message_channels("franka_msgs/msg/FrankaRobotState", ros2), expected)
    ros1 = {"tau_J": v["effort"], "tau_ext_hat_filtered": v["tau"], "q": v["q"],
            "q_d": v["q_d"], "dq": v["dq"], "dq_d": v["dq_d"]}  # fmt: skip
    np.testing.assert_allclose(message_channels("franka_msgs/FrankaState", ros1), expected)
    with pytest.raises(InvalidLogError, match="not a Panda state message type: 'std_msgs/Int8'"):
        message_channels("std_msgs/Int8", ros1)
    del ros1["dq_d"]
    with pytest.raises(InvalidLogError, match="FrankaState message without field dq_d"):
        message_channels("franka_msgs/FrankaState", ros1)
    ros1["dq_d"] = [1.0, 2.0]
    with pytest.raises(InvalidLogError, match="field dq_d is not 7 numbers"):
        message_channels("franka_msgs/FrankaState", ros1)
