"""The README's defaults and statuses are the code's: each figure it states is read back here."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from api.http.payloads import STREAM_ROWS
from api.jobs.retrain import DEFAULT_POLICY
from api.services.errors import ERRORS
from api.services.log_archives import BadArchiveError
from api.services.settings import Settings
from dataset.schema import WindowSpec
from dataset.window_labels import SUBSTANTIAL
from ingest.errors import UnsupportedLogError
from ingest.pipeline import MAX_GAP_NS

README = (Path(__file__).parents[1] / "README.md").read_text()
SIZES = {"KiB": 1 << 10, "MiB": 1 << 20, "GiB": 1 << 30}


def stated(pattern: str) -> str:
    """The one figure the README states where ``pattern`` matches (group 1)."""
    found = re.findall(pattern, README)
    assert found, f"the README no longer says {pattern!r}"
    assert len(set(found)) == 1, f"the README says {pattern!r} differently: {found}"
    return found[0]


def size(text: str) -> int:
    number, unit = text.split()
    return int(number) * SIZES[unit]


def status_of(kind: type[Exception]) -> int:
    return next(status for error, status, _ in ERRORS if issubclass(kind, error))


def test_upload_and_body_limits() -> None:
    settings = Settings(data_dir=Path("unused"))
    limit = stated(r"`CONTACTLAB_UPLOAD_LIMIT_BYTES`, default (\d+ [KMG]iB)")
    assert size(limit) == settings.upload_limit_bytes
    assert int(stated(r"`CONTACTLAB_ARCHIVE_SIZE_FACTOR` \(default (\d+)\)")) == (
        settings.archive_size_factor
    )
    assert int(stated(r"`CONTACTLAB_ARCHIVE_MAX_FILES` \(([\d,]+)\)").replace(",", "")) == (
        settings.archive_max_files
    )
    body = stated(r"`CONTACTLAB_BODY_LIMIT_BYTES` \((\d+ [KMG]iB)\)")
    assert size(body) == settings.body_limit_bytes


def test_upload_refusals_have_the_statuses_the_readme_gives() -> None:
    assert stated(r"refused as the bytes arrive: (\d{3})") == "413"
    assert stated(r"or an entry that would leave its\s+folder \(absolute, `..`, a link\): (\d{3})")
    assert status_of(BadArchiveError) == 422 and status_of(UnsupportedLogError) == 422
    assert stated(r"\(truncated, no Panda topic\): (\d{3}) at upload") == "422"


@pytest.mark.parametrize(
    ("pattern", "value"),
    [
        (r"streamed in ([\d,]+)-row batches", STREAM_ROWS),
        (r"\(default (\d+)\) labelled windows exist", DEFAULT_POLICY["min_new_windows"]),
        (r"`debounce_minutes` \(default (\d+)\)", DEFAULT_POLICY["debounce_minutes"]),
        (r"windows start every \*\*(\d+) samples", WindowSpec().stride),
    ],
)
def test_defaults(pattern: str, value: float) -> None:
    assert float(stated(pattern).replace(",", "")) == value


def test_the_gap_rule_and_the_ambiguity_rule() -> None:
    assert int(stated(r"any gap longer than (\d+) ms")) * 1_000_000 == MAX_GAP_NS
    assert "a second label covers at least a quarter" in README and SUBSTANTIAL == 0.25


def test_job_lease_defaults() -> None:
    settings = Settings(data_dir=Path("unused"))
    assert float(stated(r"`CONTACTLAB_JOB_LEASE_S`, default (\d+) s")) == settings.job_lease_s
    assert float(stated(r"`CONTACTLAB_JOB_HEARTBEAT_S`, default (\d+) s")) == (
        settings.job_heartbeat_s
    )
    assert float(stated(r"`CONTACTLAB_JOB_LEASE_S` \| (\d+) \|")) == settings.job_lease_s
