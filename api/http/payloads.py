"""Window tables as HTTP responses: Arrow IPC stream (streamed), Parquet or JSON."""

from __future__ import annotations

import io
from collections.abc import Iterator
from typing import Literal

import pyarrow as pa
import pyarrow.parquet as pq
from fastapi import Response
from fastapi.responses import JSONResponse, StreamingResponse

WindowFormat = Literal["arrow", "parquet", "json"]
ARROW_TYPE = "application/vnd.apache.arrow.stream"
PARQUET_TYPE = "application/vnd.apache.parquet"
STREAM_ROWS = 8192
# OpenAPI ``responses`` of a route that returns windows in any of the three formats.
WINDOW_RESPONSES = {
    200: {
        "content": {ARROW_TYPE: {}, PARQUET_TYPE: {}, "application/json": {}},
        "description": "Windows, one row each.",
    }
}


class _Sink:
    """A write-only file that hands its bytes over as they come."""

    def __init__(self) -> None:
        self.parts: list[bytes] = []
        self.closed = False

    def write(self, data: bytes) -> int:
        self.parts.append(bytes(data))
        return len(data)

    def flush(self) -> None:
        pass

    def take(self) -> bytes:
        data, self.parts = b"".join(self.parts), []
        return data


def arrow_stream(table: pa.Table) -> Iterator[bytes]:
    sink = _Sink()
    with pa.ipc.new_stream(pa.PythonFile(sink, mode="w"), table.schema) as writer:
        yield sink.take()
        for batch in table.to_batches(max_chunksize=STREAM_ROWS):
            writer.write_batch(batch)
            yield sink.take()
    yield sink.take()


def windows_response(table: pa.Table, fmt: WindowFormat) -> Response:
    if fmt == "arrow":
        return StreamingResponse(arrow_stream(table), media_type=ARROW_TYPE)
    if fmt == "parquet":
        buffer = io.BytesIO()
        pq.write_table(table, buffer)
        return Response(buffer.getvalue(), media_type=PARQUET_TYPE)
    return JSONResponse(table.to_pylist())
