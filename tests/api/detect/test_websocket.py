"""``WS /api/v1/models/{name}/detect`` under a real uvicorn server, and its CLI client."""

from __future__ import annotations

import json
import threading

import numpy as np
import psutil
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from api.http.routes import detect as route
from api.services.detect_stream import QUEUE_FRAMES, encode_binary
from api.services.replay import LogSamples
from tests.conftest import Cli

from .conftest import MODEL

P = 1_000_000  # a 1 kHz source
T0 = 1_700_000_000_000_000_000


def url(base: str, query: str = "version=1&policy=argmax") -> str:
    return f"{base}/models/contact-3class/detect?{query}"


def samples(n: int, start: int = 0) -> tuple[np.ndarray, np.ndarray]:
    t = T0 + (start + np.arange(n, dtype=np.int64)) * P
    return t, np.random.default_rng(start).normal(size=(n, 28))


def closed_with(socket) -> tuple[int, str]:
    with pytest.raises(ConnectionClosed) as caught:
        while True:
            socket.recv(timeout=30)
    return caught.value.rcvd.code, caught.value.rcvd.reason


def test_over_the_socket_the_cli_gets_the_local_events(served, live):
    base, tokens = live
    cli = Cli(served.settings.data_dir)
    log = next(iter(served.logs.values()))
    *local, local_summary = cli.json("detect", str(log), "--model", MODEL, "--policy", "argmax")
    *remote, summary = cli.json(
        "detect", str(log), "--url", url(base, "version=1"), "--policy", "argmax",
        "--token", tokens["viewer"],
    )  # fmt: skip
    assert remote == local and len(local) > 0
    assert summary["steps"] == local_summary["steps"] and summary["dropped_samples"] == 0
    assert summary["events"] == local_summary["events"]
    assert (summary["version"], summary["policy"]) == (1, "argmax")
    assert 0 < summary["step_latency_ms"]["p50"] <= summary["step_latency_ms"]["p99"]


def test_json_samples_and_message_fields_are_decided_like_binary_ones(live):
    base, tokens = live
    t, x = samples(400)
    headers = {"Authorization": f"Bearer {tokens['viewer']}"}
    decided = []
    for frames in (
        [encode_binary(t, x)],
        [json.dumps([[int(a), *b.tolist()] for a, b in zip(t, x, strict=True)])],
    ):
        with connect(url(base), additional_headers=headers) as socket:
            assert json.loads(socket.recv())["type"] == "ready"
            for frame in frames:
                socket.send(frame)
            socket.send(json.dumps({"type": "finish"}))
            got = [json.loads(m) for m in socket]
        decided.append([m for m in got if m["type"] == "decisions"])
        assert got[-1]["type"] == "summary" and got[-1]["samples"] == 400
    labels = [[label for m in run for label in m["label"]] for run in decided]
    assert labels[0] == labels[1] and len(labels[0]) > 0


@pytest.mark.parametrize(
    ("headers", "query", "code", "reason"),
    [
        ({}, "", 4401, "missing bearer token"),
        ({"Authorization": "Bearer nope"}, "", 4401, "unknown token"),
        ({}, "token=nope", 4401, "unknown token"),
    ],
)
def test_a_missing_or_bad_token_is_refused_before_any_sample(live, headers, query, code, reason):
    base, _ = live
    with connect(url(base, query or "version=1"), additional_headers=headers) as socket:
        assert closed_with(socket) == (code, reason)


def test_a_role_below_the_sockets_is_refused_with_4403(live, monkeypatch):
    """Every role may detect (viewer is the lowest); raised, the floor refuses a viewer."""
    base, tokens = live
    monkeypatch.setattr(route, "ROLE", "admin")
    headers = {"Authorization": f"Bearer {tokens['viewer']}"}
    with connect(url(base), additional_headers=headers) as socket:
        assert closed_with(socket) == (4403, "this needs the admin role; the token has viewer")
    headers = {"Authorization": f"Bearer {tokens['admin']}"}
    with connect(url(base), additional_headers=headers) as socket:
        assert json.loads(socket.recv())["type"] == "ready"


def test_an_unknown_model_is_4404(live):
    base, tokens = live
    headers = {"Authorization": f"Bearer {tokens['viewer']}"}
    with connect(f"{base}/models/nope/detect", additional_headers=headers) as socket:
        assert closed_with(socket) == (4404, "no model nope@champion")


@pytest.mark.parametrize(
    ("frame", "reason"),
    [
        (b"\0" * 100, "binary frame of 100 bytes: not records of 120 bytes"),
        ("[[1, 2, 3]]", "sample 0 is not [stamp_ns, 28 channels] nor a message's fields"),
        ("not json", "text frame is not JSON"),
        ("nan", "non-finite value in the sample stamped"),
        ("back", "clock jumps backwards by 1000.0 ms"),
    ],
)
def test_malformed_frames_close_with_the_reason_and_others_are_served(live, frame, reason):
    base, tokens = live
    headers = {"Authorization": f"Bearer {tokens['viewer']}"}
    with connect(url(base), additional_headers=headers) as good:
        good.recv()
        good.send(encode_binary(*samples(300)))
        with connect(url(base), additional_headers=headers) as bad:
            bad.recv()
            t, x = samples(300)
            if frame == "nan":
                x[5, 3] = np.nan
                frame = encode_binary(t, x)
            elif frame == "back":
                bad.send(encode_binary(t, x))
                frame = encode_binary(t[-1:] - 1000 * P, x[-1:])
            bad.send(frame)
            code, why = closed_with(bad)
            assert code == 1007 and why.startswith(reason), why
        good.send(encode_binary(*samples(300, start=300)))
        good.send(json.dumps({"type": "finish"}))
        last = [json.loads(m) for m in good][-1]
        assert last["type"] == "summary" and last["samples"] == 600
        assert last["dropped_samples"] == 0


def test_a_flood_is_told_it_is_behind_and_memory_stays_bounded(live):
    """500 frames of 1,024 samples (61 MB as sent, 115 MB decoded) as fast as the socket takes
    them: the server keeps at most its queue (7 MB decoded), drops and counts the rest."""
    base, tokens = live
    me = psutil.Process()
    before = me.memory_info().rss
    peak = [before]
    stop = threading.Event()

    def watch() -> None:
        while not stop.wait(0.05):
            peak[0] = max(peak[0], me.memory_info().rss)

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    n, frames = 1024, 500
    headers = {"Authorization": f"Bearer {tokens['viewer']}"}
    with connect(url(base), additional_headers=headers, ping_interval=None) as socket:
        socket.recv()
        x = np.zeros((n, 28))
        for i in range(frames):
            socket.send(encode_binary(T0 + (i * n + np.arange(n)) * P, x))
        socket.send(json.dumps({"type": "finish"}))
        got = [json.loads(m) for m in socket]
    stop.set()
    watcher.join()
    behind = [m for m in got if m["type"] == "behind"]
    summary = got[-1]
    assert summary["type"] == "summary" and behind
    assert summary["dropped_frames"] > 0
    assert summary["dropped_samples"] == summary["dropped_frames"] * n
    assert summary["samples"] + summary["dropped_samples"] == n * frames
    assert behind[-1]["dropped_frames"] <= summary["dropped_frames"]
    assert peak[0] - before < 60 * 2**20, (peak[0] - before) / 2**20
    assert QUEUE_FRAMES * n * 28 * 8 < 10 * 2**20  # what the queue may hold, decoded


def test_the_cli_client_reports_a_refusal_in_one_line(served, live):
    base, _ = live
    cli = Cli(served.settings.data_dir)
    log = next(iter(served.logs.values()))
    result = cli("detect", str(log), "--url", url(base), "--token", "nope")
    assert result.exit_code == 2
    assert "the server refused the stream (4401): unknown token" in result.stderr
    result = cli("detect", str(log), "--url", "http://x/")
    assert result.exit_code == 2 and "not a WebSocket URL" in result.stderr
    assert LogSamples(log).path == log
