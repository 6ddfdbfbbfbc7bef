"""Running the app under uvicorn with the limits a public server needs.

- h11 (not httptools, which has no header limit): the request line and headers together fit
  in `max_header_bytes`, which also bounds their count;
- the request line and headers must arrive within `header_timeout_s` (uvicorn times out only
  idle keep-alive connections): a client that trickles headers is cut off;
- at most `max_connections` connections at once;
- X-Forwarded-For and -Proto are believed only from `trusted_proxies`;
- logs are JSON lines with the request id (logs.py), and `clarify.access` replaces uvicorn's
  access log.

`run_workers` serves with N worker processes on one port (uvicorn's own supervisor, which
restarts a worker that dies); each worker builds its app with `worker_app` from the settings
in its environment, which `clarify serve` sets from its flags.
"""

from __future__ import annotations

import asyncio
import multiprocessing
import os
import signal
import threading
import time
from typing import Any

import h11
import uvicorn
from uvicorn.protocols.http.h11_impl import H11Protocol

from dialogue.service.logs import log_config
from dialogue.service.settings import Settings


class HeaderTimeoutH11Protocol(H11Protocol):
    """h11 with a deadline for each request's line and headers."""

    header_timeout_s: float = 10.0

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        self._header_timer: asyncio.TimerHandle | None = None
        super().connection_made(transport)
        self._arm_header_timer()  # a connection that sends nothing at all is cut off too

    def data_received(self, data: bytes) -> None:
        if self.conn.their_state is h11.IDLE:  # this data begins or continues a request head
            self._arm_header_timer()
        super().data_received(data)
        if self.conn.their_state is not h11.IDLE:
            self._cancel_header_timer()

    def connection_lost(self, exc: Exception | None) -> None:
        self._cancel_header_timer()
        super().connection_lost(exc)

    def _arm_header_timer(self) -> None:
        if self._header_timer is None:
            self._header_timer = self.loop.call_later(self.header_timeout_s, self._header_timeout)

    def _cancel_header_timer(self) -> None:
        if self._header_timer is not None:
            self._header_timer.cancel()
            self._header_timer = None

    def _header_timeout(self) -> None:
        self._header_timer = None
        if self.conn.their_state is h11.IDLE and not self.transport.is_closing():
            self.transport.close()


class ClarifyH11Protocol(HeaderTimeoutH11Protocol):
    """The protocol this process serves with; a module-level class, so that uvicorn can hand
    it to worker processes (its deadline is set from the settings in each process)."""


def uvicorn_options(settings: Settings, log_level: str) -> dict[str, Any]:
    ClarifyH11Protocol.header_timeout_s = settings.header_timeout_s
    trusted = settings.trusted_proxies
    return {
        "host": settings.host,
        "port": settings.port,
        "http": ClarifyH11Protocol,
        "log_level": log_level,
        "log_config": log_config(settings.log_format, log_level),
        "access_log": False,
        "h11_max_incomplete_event_size": settings.max_header_bytes,
        "limit_concurrency": settings.max_connections,
        "proxy_headers": bool(trusted),
        "forwarded_allow_ips": ",".join(trusted) if trusted else "",
        "server_header": False,
    }


def run(app: Any, settings: Settings, log_level: str) -> None:
    uvicorn.run(app, **uvicorn_options(settings, log_level))


def run_workers(settings: Settings, log_level: str) -> None:
    """`settings.workers` processes on one port; each reads its settings from the
    environment (the caller has put there what its flags set)."""
    uvicorn.run(
        f"{__name__}:worker_app",
        factory=True,
        workers=settings.workers,
        **uvicorn_options(settings, log_level),
    )


def worker_app() -> Any:
    """The app of one worker process (uvicorn calls this in each)."""
    from dialogue.service.app import create_app

    settings = Settings()
    ClarifyH11Protocol.header_timeout_s = settings.header_timeout_s
    _exit_with_parent()
    return create_app(settings)


def _exit_with_parent(every_s: float = 0.5) -> None:
    """A worker whose supervisor died (`kill -9` of `clarify serve`) shuts down instead of
    serving on alone: uvicorn's workers do not notice it themselves."""
    # The supervisor that spawned this worker (it may have died before this worker got here,
    # so not whatever os.getppid() says now).
    spawner = multiprocessing.parent_process()
    parent = spawner.pid if spawner is not None else os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(every_s)
        os.kill(os.getpid(), signal.SIGTERM)  # uvicorn's own graceful shutdown

    threading.Thread(target=watch, daemon=True, name="parent-watch").start()
