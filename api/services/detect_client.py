"""A client of ``WS /api/v1/models/{name}/detect``: streams samples, collects what comes back.

Samples go as binary frames (``detect_stream.RECORD``), one per source message when paced by
the log's clock, or ``batch`` at a time as fast as the server keeps up: the client keeps at
most half the server's queue in flight (it reads ``samples`` processed back from every
decisions message), so an unpaced replay loses nothing. Each decisions message names the
frame that completed its windows; the time from sending that frame to receiving its decisions
is the end-to-end latency (of every frame up to it: a server behind cuts queued frames as one).
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import urlencode, urlsplit, urlunsplit

import numpy as np

from dataset.errors import BadInputError

from .detect_stream import encode_binary


class StreamRefusedError(BadInputError):
    """The server closed the socket: a bad token, an unknown model, a malformed frame."""


@dataclass
class ClientRun:
    ready: dict[str, Any] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)
    windows: int = 0
    latency_s: list[float] = field(default_factory=list)
    behind: list[dict[str, Any]] = field(default_factory=list)
    closed: tuple[int, str] | None = None


def detect_url(url: str, policy: str | None = None) -> str:
    parts = urlsplit(url)
    if parts.scheme not in ("ws", "wss"):
        raise BadInputError(f"not a WebSocket URL: {url!r} (ws://HOST/api/v1/models/NAME/detect)")
    query = (
        parts.query + ("&" if parts.query else "") + urlencode({"policy": policy} if policy else {})
    )
    return urlunsplit(parts._replace(query=query))


def stream(
    url: str,
    token: str | None,
    samples: Iterable[tuple[np.ndarray, np.ndarray]],
    *,
    realtime: bool = False,
    batch: int = 200,
    on_event: Callable[[dict[str, Any]], None] | None = None,
) -> ClientRun:
    """Send every sample, ask for the end, and return what the server said."""
    from websockets.exceptions import ConnectionClosed, InvalidURI
    from websockets.sync.client import connect

    run = ClientRun()
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    try:
        socket = connect(url, additional_headers=headers, max_size=2**24)
    except (OSError, InvalidURI) as err:
        raise BadInputError(f"cannot reach {url}: {err}") from err
    with socket:
        run.ready = _first(socket, run)
        sent_at: dict[int, float] = {}
        processed = [0]
        queue_frames = int(run.ready.get("queue_frames", 32))
        reader = threading.Thread(
            target=_read, args=(socket, run, sent_at, processed, on_event), daemon=True
        )
        reader.start()
        frames, sent = 0, 0
        try:
            for t, x in _frames(samples, 1 if realtime else batch, realtime):
                while not realtime and sent - processed[0] > len(t) * queue_frames // 2:
                    time.sleep(0.0005)
                frames += 1
                sent_at[frames] = time.perf_counter()
                socket.send(encode_binary(t, x))
                sent += len(t)
            socket.send(json.dumps({"type": "finish"}))
        except ConnectionClosed:
            pass
        reader.join()
    if run.closed and run.closed[0] != 1000:
        raise StreamRefusedError(f"the server closed the stream ({run.closed[0]}): {run.closed[1]}")
    return run


def _first(socket: Any, run: ClientRun) -> dict[str, Any]:
    from websockets.exceptions import ConnectionClosed

    try:
        ready: dict[str, Any] = json.loads(socket.recv())
    except ConnectionClosed as err:
        code, reason = (err.rcvd.code, err.rcvd.reason) if err.rcvd else (1006, "no reason")
        raise StreamRefusedError(f"the server refused the stream ({code}): {reason}") from err
    return ready


def _read(
    socket: Any,
    run: ClientRun,
    sent_at: dict[int, float],
    processed: list[int],
    on_event: Callable[[dict[str, Any]], None] | None,
) -> None:
    from websockets.exceptions import ConnectionClosed

    try:
        for text in socket:
            message = json.loads(text)
            kind = message.pop("type")
            if kind == "decisions":
                run.windows += len(message["t_ns"])
                processed[0] = message["samples"]
                now = time.perf_counter()
                for frame in [f for f in sent_at if f <= message["frame"]]:  # cut together
                    run.latency_s.append(now - sent_at.pop(frame))
            elif kind == "event" and message.pop("state") == "closed" and on_event:
                on_event(message)
            elif kind == "behind":
                run.behind.append(message)
            elif kind == "summary":
                run.summary = message
    except ConnectionClosed:
        pass
    close = socket.close_code, socket.close_reason
    run.closed = (close[0] or 1006, close[1] or "")


def _frames(
    samples: Iterable[tuple[np.ndarray, np.ndarray]], size: int, realtime: bool
) -> Iterable[tuple[np.ndarray, np.ndarray]]:
    """Frames of ``size`` samples, paced by their stamps when ``realtime``."""
    ts: list[np.ndarray] = []
    xs: list[np.ndarray] = []
    first: int | None = None
    started = 0.0
    for t, x in samples:
        if realtime:
            if first is None:
                first, started = int(t[0]), time.perf_counter()
            wait = started + (int(t[-1]) - first) / 1e9 - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
        ts.append(t)
        xs.append(x)
        if sum(len(a) for a in ts) >= size:
            yield np.concatenate(ts), np.concatenate(xs)
            ts, xs = [], []
    if ts:
        yield np.concatenate(ts), np.concatenate(xs)
