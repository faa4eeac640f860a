"""Settings, from flags or ``CONTACTLAB_*`` environment variables (INTERFACE.md)."""

from __future__ import annotations

from functools import cache
from pathlib import Path

from pydantic_settings import BaseSettings, SettingsConfigDict

from dataset import DataLayout


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="CONTACTLAB_")

    data_dir: Path = Path("./contactlab-data")
    database_url: str | None = None
    storage_url: str | None = None
    mlflow_uri: str | None = None
    ray_address: str | None = None
    upload_limit_bytes: int = 4 << 30  # 4 GiB
    retrain_enabled: bool = True  # the retrain policy's default; the stored policy overrides

    @property
    def layout(self) -> DataLayout:
        return DataLayout(self.data_dir)

    @property
    def resolved_database_url(self) -> str:
        return self.database_url or f"sqlite:///{self.layout.database_file.resolve()}"


@cache
def get_settings() -> Settings:
    return Settings()
