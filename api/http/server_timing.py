"""``Server-Timing: app;dur=<ms>`` on every HTTP response: how long the app took to start
answering, from the moment it was handed the request.

A client's latency also holds the network, the server's accept queue and, in a load test on
the same machine, the client's own queue for the CPU. This figure holds only the app's own
time (a wait for a database or bulk-read turn included), so a slow answer can be placed on
one side or the other. Browsers show it in their developer tools (W3C Server Timing);
``benchmarks/load.py`` records it beside the client's figure.
"""

from __future__ import annotations

import time

from starlette.datastructures import MutableHeaders
from starlette.types import ASGIApp, Message, Receive, Scope, Send


class ServerTiming:
    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        began = time.perf_counter()

        async def send_with_timing(message: Message) -> None:
            if message["type"] == "http.response.start":
                ms = 1000 * (time.perf_counter() - began)
                MutableHeaders(scope=message).append("Server-Timing", f"app;dur={ms:.1f}")
            await send(message)

        await self.app(scope, receive, send_with_timing)
