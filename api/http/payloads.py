"""Windows over HTTP: tables as responses (Arrow IPC stream, streamed; Parquet; JSON), and the
windows of a predict request as JSON or as an Arrow IPC stream."""

from __future__ import annotations

import io
from collections.abc import Iterator
from typing import Literal

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
from fastapi import Response
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, StreamingResponse
from pydantic import ValidationError

from dataset.schema import WINDOW_FEATURES
from trainer.errors import TrainerError

from .schemas import PREDICT_MAX_WINDOWS, PredictRequest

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


def predict_windows(data: bytes, content_type: str, version: int | None) -> PredictRequest:
    """A predict request's body: JSON ``{"windows": [[784 values], ...], "version"}`` or an
    Arrow IPC stream with a ``features`` column of 784 values a row (the windows' own schema;
    the version then comes from the query). Validated whole, in one pass over the bytes."""
    if content_type == ARROW_TYPE:
        return PredictRequest.model_construct(windows=_arrow_windows(data), version=version)
    try:
        return PredictRequest.model_validate_json(data)
    except ValidationError as err:  # reported as FastAPI reports a body it validated
        raise RequestValidationError(
            [e | {"loc": ("body", *e["loc"])} for e in err.errors(include_url=False)]
        ) from None


def window_array(windows: list[list[float]] | np.ndarray) -> np.ndarray:
    """(n, 784) float32, or a one-line reason (422) naming the first window that is not."""
    if isinstance(windows, list):
        for i, window in enumerate(windows):
            if len(window) != WINDOW_FEATURES:
                raise _ragged(i, len(window))
    x = np.asarray(windows, dtype=np.float32)
    if not np.isfinite(x).all():
        raise TrainerError("windows must hold finite numbers only")
    return x


def _ragged(i: int, n: int) -> TrainerError:
    return TrainerError(
        f"window {i} has {n} values; every window needs {WINDOW_FEATURES} (28 × 28, row-major)"
    )


def _arrow_windows(data: bytes) -> np.ndarray:
    try:
        table = pa.ipc.open_stream(data).read_all()
    except (pa.ArrowInvalid, OSError) as err:
        raise TrainerError(f"the body is not an Arrow IPC stream: {err}") from None
    if "features" not in table.column_names:
        raise TrainerError("an Arrow body needs a 'features' column: 784 values a window")
    if not 1 <= table.num_rows <= PREDICT_MAX_WINDOWS:
        raise TrainerError(
            f"at most {PREDICT_MAX_WINDOWS} windows a request; got {table.num_rows}"
            if table.num_rows
            else "no windows: send at least one"
        )
    column = table.column("features").combine_chunks()
    kind = column.type
    if not (pa.types.is_list(kind) or pa.types.is_fixed_size_list(kind)) or not (
        pa.types.is_floating(kind.value_type) or pa.types.is_integer(kind.value_type)
    ):
        raise TrainerError(f"'features' must be lists of numbers; got {kind}")
    lengths = pc.fill_null(pc.list_value_length(column), 0).to_numpy()
    if (bad := np.flatnonzero(lengths != WINDOW_FEATURES)).size:
        raise _ragged(int(bad[0]), int(lengths[bad[0]]))
    values = column.flatten()
    if values.null_count:
        raise TrainerError("windows must hold finite numbers only")
    matrix: np.ndarray = values.to_numpy(zero_copy_only=False)  # pyarrow's stubs say Any
    return matrix.reshape(-1, WINDOW_FEATURES)
