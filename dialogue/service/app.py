"""The app factory: settings, the lifespan (store, session manager, the model loading in the
background), the middleware, the routers and the error handlers.

The model loads in a background thread started by the lifespan, so `/health` answers at once
and structured turns are served as soon as the database is; `/ready` reports the database and
the model apart, and free-text turns get 503 until the model is ready. Routes live in
`routes/`, their dependencies in `deps.py`, and the mapping of errors to statuses in `errors.py`.
"""

from __future__ import annotations

import gc
import logging
import threading
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.staticfiles import StaticFiles

import inference as inf
from dialogue.model.process import ModelClient, ModelProcess
from dialogue.model.seam import LanguageModel
from dialogue.service import schemas, views
from dialogue.service.errors import RequestIdMiddleware, install_error_handlers
from dialogue.service.guard import GuardMiddleware, RateLimit
from dialogue.service.metrics import MeteredModel, MetricsMiddleware, TurnMetrics
from dialogue.service.routes import ROUTERS
from dialogue.service.routes.page import STATIC
from dialogue.service.security import ConfigurationError, KeyRing, RateLimiter, check_bind
from dialogue.service.settings import Settings, get_settings
from dialogue.service.web import (
    HeaderLimitMiddleware,
    LoopbackHostMiddleware,
    SecurityHeadersMiddleware,
)
from dialogue.sessions.language import Language
from dialogue.sessions.manager import DOMAIN_NAME, SessionManager
from dialogue.store.ratelimit import SharedRateLimiter
from dialogue.store.sql import EventStore

log = logging.getLogger("clarify.service")


def load_language(app: FastAPI, settings: Settings, started: ModelProcess | None = None) -> None:
    """Build the Language: the machine's shared model process (`settings.model_socket`, under
    `--workers`), the model in its own process (`started` if one was started early, beside the
    service's imports), in this process, or none (templates and grounding)."""
    try:
        if settings.load_model:
            model: LanguageModel
            if settings.model_socket is not None:
                client = ModelClient(
                    settings.model_socket, bytes.fromhex(settings.model_authkey or "")
                )
                app.state.model_client = client
                client.wait_ready()
                model = client
            elif started is not None or settings.model_process:
                process = started or ModelProcess(
                    threads=settings.model_threads,
                    dtype=settings.model_dtype,
                    factory=settings.model_factory,
                )
                app.state.model_process = process
                process.wait_ready()
                model = process
            else:
                from dialogue.model.torch_backend import load_serving_model

                model = load_serving_model(
                    threads=settings.model_threads, dtype=settings.model_dtype
                )
            language = Language(
                MeteredModel(model),
                phrase_with_model=settings.phrase_with_model,
                prepare_readings=settings.prepare_readings,
                concurrency=settings.model_concurrency,
                phrase_wait_s=settings.phrase_wait_s,
                turn_budget_s=settings.turn_budget_s,
            )
        else:
            language = Language(None)
        # What start-up loaded (the service's modules; with the model in this process, its
        # hundreds of thousands of torch objects too) lives as long as the process: moved out of
        # the collector's way, so a full collection later does not walk it again.
        gc.freeze()
        app.state.manager.language = language
        log.info("language ready: %s", language.name)
    except Exception as exc:  # a failed load must show in /ready, not kill the server
        app.state.load_error = str(exc)
        log.exception("loading the language model failed")


def served_domains(paths: list[Path]) -> dict[str, inf.Domain]:
    """The shipped domains and the operator's (files, or folders of `*.json` files), by file
    name without ".json"; a bad file stops the start-up, naming the file and the problem."""
    domains = {name: inf.load_domain(name) for name in inf.shipped_domain_names()}
    files: list[Path] = []
    for path in paths:
        files += sorted(path.glob("*.json")) if path.is_dir() else [path]
    for file in files:
        name = file.name.removesuffix(".json")
        if not DOMAIN_NAME.fullmatch(name):
            raise ConfigurationError(f"domain file {str(file)!r}: the name {name!r} is not a name")
        if name in domains:
            raise ConfigurationError(f"domain file {str(file)!r}: {name!r} is served already")
        try:
            domains[name] = inf.load_domain(file)
        except inf.DomainError as exc:
            where = f"at {exc.path}: " if exc.path else ""
            raise ConfigurationError(f"domain file {str(file)!r}: {where}{exc.problem}") from exc
    return domains


def shares_rate_limit(config: Settings, store: EventStore) -> bool:
    """Whether the rate limit is counted in the database, for every process on it."""
    postgres = store.engine.dialect.name == "postgresql"
    if config.rate_limit_scope == "database" and not postgres:
        raise ConfigurationError(
            "CLARIFY_RATE_LIMIT_SCOPE=database needs a PostgreSQL database, got "
            f"{store.engine.dialect.name}"
        )
    return config.rate_limit_scope == "database" or (config.rate_limit_scope == "auto" and postgres)


def create_app(
    settings: Settings | None = None,
    *,
    language: Language | None = None,
    model_loader: Callable[[FastAPI, Settings], None] = load_language,
) -> FastAPI:
    """The ASGI app. `language` injects a ready Language (tests); otherwise it loads in the
    background according to `settings`."""
    config = settings or get_settings()
    keys = KeyRing(*config.key_entries())
    check_bind(config.host, keys)
    domains = served_domains(config.domains)
    if not keys.enabled:
        log.warning(
            "auth is off: no API keys are configured and the server is bound to %s", config.host
        )

    rate_limit = RateLimit(RateLimiter(config.rate_limit_per_second, config.rate_limit_burst))

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        store = EventStore(
            config.database_url,
            sqlite_synchronous=config.sqlite_synchronous,
            pool_size=config.database_pool_size,
            max_overflow=config.database_max_overflow,
            pool_timeout_s=config.database_pool_timeout_s,
        )
        app.state.settings = config
        app.state.store = store
        app.state.load_error = None
        app.state.turn_metrics = TurnMetrics()
        app.state.manager = SessionManager(
            store,
            views.render_turn,
            domains=domains,
            cache_size=config.session_cache_size,
            cache_cells=config.session_cache_cells,
            turn_threads=config.turn_threads,
            text_queue=config.text_queue,
            conflict_retries=config.conflict_retries,
            observer=app.state.turn_metrics,
        )
        shared = None
        if shares_rate_limit(config, store):
            shared = SharedRateLimiter(
                config.database_url,
                config.rate_limit_per_second,
                config.rate_limit_burst,
                rate_limit.local.acquire,
            )
            rate_limit.shared = shared
        app.state.model_process = None
        app.state.model_client = None
        if language is not None:
            app.state.manager.language = language
        else:
            threading.Thread(
                target=model_loader, args=(app, config), daemon=True, name="model-loader"
            ).start()
        yield
        rate_limit.shared = None
        if shared is not None:
            shared.close()
        if app.state.model_process is not None:
            app.state.model_process.close()
        if app.state.model_client is not None:
            app.state.model_client.close()
        store.close()

    app = FastAPI(
        title="Clarify",
        version="0.1.0",
        lifespan=lifespan,
        responses=schemas.ERROR_RESPONSES,
        description="Learn where a person wants things put from their corrections, "
        "and ask when unsure why.",
    )
    # Middleware added later runs earlier. From the outside in: the request id (and the 500
    # for a bug), the metrics and access log, the security headers, the head size, the Host
    # check (auth off), CORS (so that a preflight never needs a key), then the guard.
    app.state.in_flight_keys = set()
    app.add_middleware(
        GuardMiddleware,
        keys=keys,  # type: ignore[arg-type]
        limiter=rate_limit,  # type: ignore[arg-type]
        auth_failures=RateLimiter(config.auth_failures_per_second, config.auth_failure_burst),
        max_body=config.max_body_bytes,
        max_in_flight=config.max_in_flight,
        max_in_flight_per_client=config.per_client_share(keys.enabled),
        body_timeout_s=config.body_timeout_s,
    )
    if config.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=config.cors_origins,
            allow_methods=["GET", "POST", "DELETE"],
            allow_headers=["Content-Type", "Authorization", "X-API-Key", "Idempotency-Key"],
            expose_headers=["Retry-After", "X-Request-ID", "Idempotent-Replayed"],
        )
    if not keys.enabled:
        app.add_middleware(
            LoopbackHostMiddleware,
            extra=frozenset(config.allowed_hosts),  # type: ignore[arg-type]
        )
    app.add_middleware(
        HeaderLimitMiddleware,
        max_bytes=config.max_header_bytes,  # type: ignore[arg-type]
        max_count=config.max_headers,  # type: ignore[arg-type]
    )
    app.add_middleware(SecurityHeadersMiddleware)
    app.add_middleware(MetricsMiddleware)
    app.add_middleware(RequestIdMiddleware)
    for router in ROUTERS:
        app.include_router(router)
    install_error_handlers(app)
    app.mount("/static", StaticFiles(directory=str(STATIC), check_dir=False), name="static")
    return app
