"""Service settings, from the environment (prefix CLARIFY_) or the `clarify serve` flags."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from dialogue.model import Dtype


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="CLARIFY_", extra="ignore")

    database_url: str = "sqlite:///clarify.db"
    # NORMAL survives a crash or kill -9 of the server; FULL also survives power loss.
    sqlite_synchronous: str = "NORMAL"
    # Connections one server process may hold to a database server (not SQLite): at most
    # pool_size + max_overflow; every process of the deployment counts against the server's
    # max_connections (PostgreSQL: 100 by default). A request that waits longer than
    # pool_timeout_s for a connection gets 503.
    database_pool_size: int = Field(default=5, ge=1, le=1000)
    database_max_overflow: int = Field(default=5, ge=0, le=1000)
    database_pool_timeout_s: float = Field(default=10.0, gt=0, le=600)
    # A write that lost the race for a session to another process is computed again on the
    # fresh state this many times before the client gets 409 sequence_conflict.
    conflict_retries: int = Field(default=5, ge=0, le=100)
    # Server processes on this port (`clarify serve --workers N`); they share one model.
    workers: int = Field(default=1, ge=1, le=64)
    # Set by `clarify serve` for its workers: the model process's socket and key (not for
    # operators to set).
    model_socket: str | None = None
    model_authkey: str | None = None
    # "module:function" building a stand-in for the real model in the model process (tests).
    model_factory: str | None = None
    # "json" (one object per line, with the request id) or "text".
    log_format: Literal["json", "text"] = "json"
    host: str = "127.0.0.1"
    port: int = 8000
    # Domain files (or folders of them) a request may name, by file name without ".json";
    # loaded and checked once at start-up. A request never names a path.
    domains: list[Path] = []
    load_model: bool = True
    # The model in its own process (start-up beside the service's, GIL and crashes apart).
    model_process: bool = True
    phrase_with_model: bool = True
    # The model starts on a question's reading while the person answers (in its idle time).
    prepare_readings: bool = True
    model_threads: int = Field(default=2, ge=1, le=64)
    # The model's precision: "auto" is bfloat16 on a CPU with fast bfloat16 products (AVX-512,
    # AMX) and float32 on one without (AVX2 only), where bfloat16 runs some 4 times slower.
    model_dtype: Dtype = "auto"
    model_concurrency: int = Field(default=1, ge=1, le=16)
    # Free-text requests at once (reading or waiting for the model); more get 503 at once.
    text_queue: int = Field(default=8, ge=1, le=1024)
    # Worker threads for structured turns (CPU work under one GIL: more only contend).
    turn_threads: int = Field(default=4, ge=1, le=64)
    # How long a question's wording may wait for a busy model before the template is used.
    phrase_wait_s: float = Field(default=1.0, ge=0, le=60)
    # Every turn answers within this, from the request's arrival: past it the question is worded
    # by the template and the message read by grounding alone (the session log says which).
    turn_budget_s: float = Field(default=1.5, gt=0, le=60)
    session_cache_size: int = Field(default=256, ge=1)
    # and at most this many belief cells in all (about 32 bytes each: 32M is about 1 GB)
    session_cache_cells: int = Field(default=32_000_000, ge=1)
    max_body_bytes: int = Field(default=1_000_000, ge=1_000)
    cors_origins: list[str] = []
    # "name=sha256hex,name2=sha256hex" (see `clarify hash-key`); empty means auth off, which is
    # only allowed on a loopback address.
    api_keys: str = ""
    admin_keys: str = ""
    rate_limit_per_second: float = Field(default=200.0, gt=0)
    rate_limit_burst: int = Field(default=400, ge=1)
    # Where the rate limit is counted: "database" shares it between every process on the
    # database (PostgreSQL only), "process" counts per process, "auto" is "database" on
    # PostgreSQL and "process" on SQLite.
    rate_limit_scope: Literal["auto", "database", "process"] = "auto"
    # Past this many /v1 requests at once the server answers 503 + Retry-After at once rather
    # than queue: at ~1.5 ms of CPU per structured turn, 64 queued is ~100 ms of waiting.
    max_in_flight: int = Field(default=64, ge=1)
    # One caller's share of those slots (a key; with auth off there is one caller, the
    # machine's user). None: a quarter of max_in_flight with keys, all of it without.
    max_in_flight_per_client: int | None = Field(default=None, ge=1)
    # A request body slower than this is refused 408 (it holds a connection, never a slot).
    body_timeout_s: float = Field(default=10.0, gt=0, le=600)
    # Failed key checks per client address: past the burst, 429 without checking the key.
    auth_failures_per_second: float = Field(default=1.0, gt=0)
    auth_failure_burst: int = Field(default=20, ge=1)
    # With auth off only loopback Host names are served; these names are served too.
    allowed_hosts: list[str] = []
    # The request line and headers must fit in max_header_bytes and max_headers (431), and,
    # under `clarify serve`, arrive within header_timeout_s; at most max_connections at once;
    # X-Forwarded-For / -Proto are believed only from these proxy addresses.
    header_timeout_s: float = Field(default=10.0, gt=0, le=600)
    max_header_bytes: int = Field(default=16_384, ge=1_024, le=1_048_576)
    max_headers: int = Field(default=100, ge=10, le=10_000)
    max_connections: int = Field(default=1_000, ge=1)
    trusted_proxies: list[str] = []

    def per_client_share(self, keyed: bool) -> int:
        if self.max_in_flight_per_client is not None:
            return self.max_in_flight_per_client
        return max(1, self.max_in_flight // 4) if keyed else self.max_in_flight

    def key_entries(self) -> tuple[list[str], list[str]]:
        def split(text: str) -> list[str]:
            return [e.strip() for e in text.split(",") if e.strip()]

        return split(self.api_keys), split(self.admin_keys)


@lru_cache
def get_settings() -> Settings:
    return Settings()
