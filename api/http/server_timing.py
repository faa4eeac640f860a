"""``Server-Timing`` on every HTTP response but the crash page (``SecurityHeaders`` answers
that, outside): how long the app took to start answering (``app``), and of that, how long the
request waited for its turn at the database or a bulk read (``turn``), worked in that turn's
thread (``work``) and checked its token (``auth``).

A client's latency also holds the network, the server's accept queue and, in a load test on
the same machine, the client's own queue for the CPU. These figures hold only the app's own
time (``app`` also holds reading the request's body, network time for an upload), so a slow
answer can be placed: outside the app, waiting for a turn, or in the work.
Browsers show them in their developer tools (W3C Server Timing); ``benchmarks/load.py``
records them beside the client's figure.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar

from starlette.datastructures import MutableHeaders
from starlette.types import ASGIApp, Message, Receive, Scope, Send

# The request's figures, in seconds. A dict shared by the request's tasks and threads (each
# gets a copy of the context, holding this same dict), so a figure recorded anywhere lands.
_figures: ContextVar[dict[str, float] | None] = ContextVar("server_timing", default=None)


@contextmanager
def timed(name: str) -> Iterator[None]:
    """Add the block's wall time to the current request's ``name`` figure (none outside a
    request)."""
    began = time.perf_counter()
    try:
        yield
    finally:
        figures = _figures.get()
        if figures is not None:
            figures[name] = figures.get(name, 0.0) + time.perf_counter() - began


class ServerTiming:
    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        began = time.perf_counter()
        figures: dict[str, float] = {}
        token = _figures.set(figures)

        async def send_with_timing(message: Message) -> None:
            if message["type"] == "http.response.start":
                entries = {"app": time.perf_counter() - began} | figures
                value = ", ".join(f"{name};dur={1000 * s:.1f}" for name, s in entries.items())
                MutableHeaders(scope=message).append("Server-Timing", value)
            await send(message)

        try:
            await self.app(scope, receive, send_with_timing)
        finally:
            _figures.reset(token)
