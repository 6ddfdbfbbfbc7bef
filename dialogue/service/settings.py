"""Service settings, from the environment (prefix CLARIFY_) or the `clarify serve` flags."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="CLARIFY_", extra="ignore")

    database_url: str = "sqlite:///clarify.db"
    # NORMAL survives a crash or kill -9 of the server; FULL also survives power loss.
    sqlite_synchronous: str = "NORMAL"
    host: str = "127.0.0.1"
    port: int = 8000
    domains_dir: Path | None = None
    load_model: bool = True
    # The model in its own process (start-up beside the service's, GIL and crashes apart).
    model_process: bool = True
    phrase_with_model: bool = True
    model_threads: int = Field(default=2, ge=1, le=64)
    model_concurrency: int = Field(default=1, ge=1, le=16)
    # Free-text requests at once (reading or waiting for the model); more get 503 at once.
    text_queue: int = Field(default=8, ge=1, le=1024)
    # Worker threads for structured turns (CPU work under one GIL: more only contend).
    turn_threads: int = Field(default=4, ge=1, le=64)
    # How long a question's wording may wait for a busy model before the template is used.
    phrase_wait_s: float = Field(default=1.0, ge=0, le=60)
    session_cache_size: int = Field(default=256, ge=1)
    max_body_bytes: int = Field(default=1_000_000, ge=1_000)
    cors_origins: list[str] = []
    # "name=sha256hex,name2=sha256hex" (see `clarify hash-key`); empty means auth off, which is
    # only allowed on a loopback address.
    api_keys: str = ""
    admin_keys: str = ""
    rate_limit_per_second: float = Field(default=200.0, gt=0)
    rate_limit_burst: int = Field(default=400, ge=1)
    # Past this many /v1 requests at once the server answers 503 + Retry-After at once rather
    # than queue: at ~1.5 ms of CPU per structured turn, 64 queued is ~100 ms of waiting.
    max_in_flight: int = Field(default=64, ge=1)

    def key_entries(self) -> tuple[list[str], list[str]]:
        def split(text: str) -> list[str]:
            return [e.strip() for e in text.split(",") if e.strip()]

        return split(self.api_keys), split(self.admin_keys)


@lru_cache
def get_settings() -> Settings:
    return Settings()
