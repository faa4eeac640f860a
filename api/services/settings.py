"""Settings, from flags or ``CONTACTLAB_*`` environment variables (INTERFACE.md)."""

from __future__ import annotations

import os
from functools import cache
from pathlib import Path

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from dataset import DataLayout
from dataset.storage import TableStore, s3_options_from_env


def usable_cores() -> int:
    """The cores this process may run on: its CPU affinity (a container's or taskset's
    limit), not the host's count."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="CONTACTLAB_")

    data_dir: Path = Path("./contactlab-data")
    database_url: str | None = None
    storage_url: str | None = None
    mlflow_uri: str | None = None
    ray_address: str | None = None
    upload_limit_bytes: int = 16 << 30  # 16 GiB: an hour of a 1 kHz Panda log is about 9 GB
    # An archive may expand to this many times the upload limit, in at most this many entries.
    archive_size_factor: int = 4
    archive_max_files: int = 10_000
    body_limit_bytes: int = 4 << 20  # any other request body (JSON): a few hundred windows
    # A resumable upload nobody has written to for this long is removed with its bytes (tus's
    # expiration extension), and so is a finished one's record this long after it finished.
    upload_ttl_s: float = Field(default=24 * 3600.0, gt=0, allow_inf_nan=False)
    retrain_enabled: bool = True  # the retrain policy's default; the stored policy overrides
    # Database connections per process: half for requests that read, a quarter for requests
    # that write (SQLite: one, its single writer), the rest for authentication and the worker.
    db_pool_size: int = Field(default=20, ge=4)
    # The longest a request waits for a connection, a write turn or a lock: then 503 Retry-After.
    db_wait_s: float = Field(default=5.0, gt=0, allow_inf_nan=False)
    # Plots' signals and pages of windows served at once per process (0: one per usable core,
    # at most a quarter of db_pool_size, shared out among `serve --workers N`'s processes);
    # the others wait their turn on the event loop, holding no thread, up to db_wait_s (then
    # 503 Retry-After).
    bulk_read_slots: int = Field(default=0, ge=0)
    # A claimed job's lease: renewed every ``job_heartbeat_s`` while it runs; a job whose lease
    # has been out for ``job_lease_s`` lost its worker and is failed by any other (api.jobs).
    job_lease_s: float = Field(default=60.0, gt=0, allow_inf_nan=False)
    job_heartbeat_s: float = Field(default=10.0, gt=0, allow_inf_nan=False)

    @model_validator(mode="after")
    def _heartbeat_within_lease(self) -> Settings:
        if self.job_heartbeat_s * 2 > self.job_lease_s:
            raise ValueError("job_heartbeat_s must be at most half of job_lease_s")
        return self

    @property
    def layout(self) -> DataLayout:
        return DataLayout(self.data_dir)

    def table_store(self) -> TableStore:
        """The data dir's tables folder, or ``<storage_url>/tables`` on S3."""
        if not self.storage_url:
            return TableStore.local(self.layout.tables_dir)
        if not self.storage_url.startswith("s3://"):
            raise ValueError(
                f"unsupported storage URL {self.storage_url!r}: use s3://bucket/prefix"
            )
        root = self.storage_url.rstrip("/") + "/tables"
        return TableStore(root, self.layout.tables_dir, s3_options_from_env(dict(os.environ)))

    def without_paths(self, text: str) -> str:
        """``text`` with the data dir's absolute path cut off: no server path in a response."""
        for root in {str(self.data_dir.resolve()), str(self.data_dir.absolute())}:
            text = text.replace(root + os.sep, "").replace(root, ".")
        return text

    @property
    def resolved_database_url(self) -> str:
        return self.database_url or f"sqlite:///{self.layout.database_file.resolve()}"


@cache
def get_settings() -> Settings:
    return Settings()
