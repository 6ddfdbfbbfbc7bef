"""What `/metrics` serves, in the Prometheus text format (prometheus-client).

- requests and their latency by route (the path template, never a session id), method and
  status;
- turns stored, by kind (structured or free text), and the parse path of free-text turns
  (grounding alone, or the model, as the turn's events record it);
- sequence-conflict retries inside the server, and the conflicts that still reached a client;
- requests shed with 503, by their error code;
- the model queue (free-text requests in this process waiting for or in the model) and the
  latency of each model call.

Under `clarify serve --workers N` every worker writes its samples to files in
`PROMETHEUS_MULTIPROC_DIR` (set by `clarify serve`) and `/metrics`, whichever worker answers,
sums them; with one process they live in memory.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Sequence

from prometheus_client import (
    CONTENT_TYPE_LATEST,
    REGISTRY,
    CollectorRegistry,
    Counter,
    Gauge,
    Histogram,
    generate_latest,
)
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from dialogue.model.seam import Generation, LanguageModel
from dialogue.service.logs import access_log
from dialogue.sessions.session import Event

REQUESTS = Counter("clarify_requests", "HTTP requests answered", ["route", "method", "status"])
LATENCY = Histogram(
    "clarify_request_seconds",
    "HTTP request latency, first byte in to last byte out",
    ["route", "method", "status"],
    buckets=(0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30),
)
TURNS = Counter("clarify_turns", "Turns stored", ["kind"])
PARSE_PATH = Counter("clarify_parse_path", "Free-text turns by how they were read", ["path"])
CONFLICT_RETRIES = Counter(
    "clarify_sequence_conflict_retries",
    "Writes that lost the race for a session to another process and were computed again",
)
CONFLICTS = Counter(
    "clarify_sequence_conflicts",
    "Writes that still lost after every retry (answered 409 sequence_conflict)",
)
SHED = Counter("clarify_shed", "Requests answered 503, by error code", ["code"])
MODEL_QUEUE = Gauge(
    "clarify_model_queue_depth",
    "Free-text requests waiting for or in the model",
    multiprocess_mode="livesum",
)
MODEL_CALLS = Histogram(
    "clarify_model_call_seconds",
    "Latency of one model call as the server sees it",
    ["call"],
    buckets=(0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2, 4, 8, 16, 60, 120),
)


def exposition() -> tuple[bytes, str]:
    """The metrics page: this process's, or every worker's summed (multiprocess mode)."""
    if os.environ.get("PROMETHEUS_MULTIPROC_DIR"):
        from prometheus_client import multiprocess

        registry = CollectorRegistry()
        multiprocess.MultiProcessCollector(registry)  # type: ignore[no-untyped-call]
        return generate_latest(registry), CONTENT_TYPE_LATEST
    return generate_latest(REGISTRY), CONTENT_TYPE_LATEST


class TurnMetrics:
    """The session manager's observer: counts turns, conflicts and the text queue, and the
    parse path of each free-text turn as its events record it (`act.read.by`)."""

    def turn_done(self, reads_text: bool, events: Sequence[Event]) -> None:
        TURNS.labels(kind="text" if reads_text else "structured").inc()
        if reads_text:
            for event in events:
                act = event.payload.get("act")
                read = act.get("read") if isinstance(act, dict) else None
                if isinstance(read, dict) and read.get("by") in ("grounding", "model"):
                    PARSE_PATH.labels(path=read["by"]).inc()
                    return

    def conflict_retry(self) -> None:
        CONFLICT_RETRIES.inc()

    def conflict_escaped(self) -> None:
        CONFLICTS.inc()

    def text_queue(self, depth: int) -> None:
        MODEL_QUEUE.set(depth)


class MeteredModel:
    """A `LanguageModel` that times each call."""

    def __init__(self, model: LanguageModel) -> None:
        self.model = model
        self.name = model.name

    def score(self, prefix: str, prompt: str, continuations: Sequence[str]) -> list[float]:
        started = time.perf_counter()
        try:
            return self.model.score(prefix, prompt, continuations)
        finally:
            MODEL_CALLS.labels(call="score").observe(time.perf_counter() - started)

    def classify(
        self, prefix: str, segments: Sequence[str], choices: Sequence[Sequence[str]]
    ) -> list[list[float]]:
        started = time.perf_counter()
        try:
            return self.model.classify(prefix, segments, choices)
        finally:
            MODEL_CALLS.labels(call="classify").observe(time.perf_counter() - started)

    def prepare(self, prefix: str, text: str) -> None:
        started = time.perf_counter()
        try:
            self.model.prepare(prefix, text)
        finally:
            MODEL_CALLS.labels(call="prepare").observe(time.perf_counter() - started)

    def generate(
        self,
        prefix: str,
        prompt: str,
        *,
        max_new_tokens: int,
        time_budget_s: float,
        num_samples: int = 1,
        temperature: float = 0.7,
        seed: int = 0,
        stop: Sequence[str] = ("\n",),
        hints: Sequence[str] = (),
    ) -> list[Generation]:
        started = time.perf_counter()
        try:
            return self.model.generate(
                prefix,
                prompt,
                max_new_tokens=max_new_tokens,
                time_budget_s=time_budget_s,
                num_samples=num_samples,
                temperature=temperature,
                seed=seed,
                stop=stop,
                hints=hints,
            )
        finally:
            MODEL_CALLS.labels(call="generate").observe(time.perf_counter() - started)


class MetricsMiddleware:
    """Counts and times every HTTP request by its route template and status, counts 503s by
    their error code, and writes one access-log line per request (with its request id)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        status = 500
        shed_body: list[bytes] = []

        async def send_and_watch(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
            elif message["type"] == "http.response.body" and status == 503:
                shed_body.append(message.get("body", b""))
            await send(message)

        try:
            await self.app(scope, receive, send_and_watch)
        finally:
            seconds = time.perf_counter() - started
            route = getattr(scope.get("route"), "path", None) or "unmatched"
            method = scope.get("method", "")
            labels = {"route": route, "method": method, "status": str(status)}
            REQUESTS.labels(**labels).inc()
            LATENCY.labels(**labels).observe(seconds)
            if status == 503 and scope.get("path", "").startswith("/v1"):
                SHED.labels(code=_code(b"".join(shed_body))).inc()
            access_log.info(
                "%s %s %d",
                method,
                scope.get("path", ""),
                status,
                extra={"route": route, "status": status, "ms": round(seconds * 1e3, 2)},
            )


def _code(body: bytes) -> str:
    try:
        code = json.loads(body).get("code")
    except (ValueError, AttributeError):
        return "unknown"
    return code if isinstance(code, str) and len(code) <= 40 else "unknown"
