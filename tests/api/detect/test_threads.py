"""Serving a detect stream leaves the process's torch thread count as it was.

The batcher runs its forward passes on one intra-op thread; ``torch.set_num_threads`` also sets
the count every thread starts with, so setting it carelessly slows every later request thread.
"""

from __future__ import annotations

import json
import threading

import torch
from fastapi.testclient import TestClient

from api.http.app import create_app
from api.services.detect_stream import encode_binary
from tests.conftest import make_tokens

from .test_websocket import samples


def fresh_thread_count() -> int:
    """What a thread started now runs torch with."""
    seen: list[int] = []
    thread = threading.Thread(target=lambda: seen.append(torch.get_num_threads()))
    thread.start()
    thread.join()
    return seen[0]


def test_serving_a_stream_leaves_the_process_thread_count_alone(served):
    before = torch.get_num_threads()
    torch.set_num_threads(3)  # a count a batcher's one thread cannot be mistaken for
    try:
        tokens = make_tokens(served.settings)
        app = create_app(served.settings, run_worker=False)  # its own, fresh batchers
        headers = {"Authorization": f"Bearer {tokens['viewer']}"}
        path = "/api/v1/models/contact-3class/detect?version=1&policy=argmax"
        with TestClient(app) as client, client.websocket_connect(path, headers=headers) as socket:
            assert json.loads(socket.receive_text())["type"] == "ready"
            socket.send_bytes(encode_binary(*samples(300)))
            socket.send_text(json.dumps({"type": "finish"}))
            got = []
            while not got or got[-1]["type"] != "summary":
                got.append(json.loads(socket.receive_text()))
        assert got[-1]["samples"] == 300 and any(m["type"] == "decisions" for m in got)
        (batcher,) = app.state.detect_batchers.values()
        assert batcher.calls > 0
        if "ATen parallel backend: OpenMP" in torch.__config__.parallel_info():
            assert batcher.threads == 1  # its own thread's count (per thread under OpenMP)
        assert torch.get_num_threads() == 3
        assert fresh_thread_count() == 3
    finally:
        torch.set_num_threads(before)
