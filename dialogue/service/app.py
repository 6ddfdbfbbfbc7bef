"""The REST service (FastAPI): the only module that imports FastAPI.

Errors of the lower layers are mapped to HTTP statuses in one place (`_error_response`).
The model loads in a background thread started by the lifespan, so `/health` answers at once
and `/ready` answers 503 until both the model and the database are ready.
"""

from __future__ import annotations

import gc
import hashlib
import json
import logging
import math
import threading
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass
from importlib import resources
from typing import Annotated, Any

from fastapi import Body, Depends, FastAPI, Query, Request, Response
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import FileResponse, JSONResponse
from fastapi.routing import APIRoute
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

import inference as inf
from dialogue._errors import DialogueError, ModelUnavailableError
from dialogue.model.process import ModelProcess
from dialogue.model.seam import LanguageModel
from dialogue.service import schemas, views
from dialogue.service.security import KeyRing, RateLimiter, check_bind
from dialogue.service.settings import Settings, get_settings
from dialogue.sessions import turns
from dialogue.sessions.language import Language
from dialogue.sessions.manager import SessionManager
from dialogue.sessions.session import SessionError, SessionSettings
from dialogue.store.sql import EventStore, SequenceConflict, StoreError

log = logging.getLogger("clarify.service")
STATIC = resources.files("dialogue.service") / "static"


def load_language(app: FastAPI, settings: Settings, started: ModelProcess | None = None) -> None:
    """Build the Language: the model in its own process (`started` if one was started early,
    beside the service's imports), in this process, or none (templates and grounding)."""
    try:
        if settings.load_model:
            model: LanguageModel
            if started is not None or settings.model_process:
                process = started or ModelProcess(threads=settings.model_threads)
                app.state.model_process = process
                process.wait_ready()
                model = process
            else:
                from dialogue.model.transformers_backend import load_model

                model = load_model(threads=settings.model_threads)
            language = Language(
                model,
                phrase_with_model=settings.phrase_with_model,
                concurrency=settings.model_concurrency,
                phrase_wait_s=settings.phrase_wait_s,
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
    if not keys.enabled:
        log.warning(
            "auth is off: no API keys are configured and the server is bound to %s", config.host
        )

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        store = EventStore(config.database_url, sqlite_synchronous=config.sqlite_synchronous)
        app.state.settings = config
        app.state.store = store
        app.state.load_error = None
        app.state.manager = SessionManager(
            store,
            _render,
            domains_dir=config.domains_dir,
            cache_size=config.session_cache_size,
            turn_threads=config.turn_threads,
            text_queue=config.text_queue,
        )
        app.state.model_process = None
        if language is not None:
            app.state.manager.language = language
        else:
            threading.Thread(
                target=model_loader, args=(app, config), daemon=True, name="model-loader"
            ).start()
        yield
        if app.state.model_process is not None:
            app.state.model_process.close()
        store.close()

    app = FastAPI(
        title="Clarify",
        version="0.1.0",
        lifespan=lifespan,
        responses=schemas.ERROR_RESPONSES,
        description="Learn where a person wants things put from their corrections, "
        "and ask when unsure why.",
    )
    if config.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=config.cors_origins,
            allow_methods=["GET", "POST", "DELETE"],
            allow_headers=["Content-Type", "Authorization", "Idempotency-Key"],
        )
    app.state.in_flight_keys = set()
    app.add_middleware(
        GuardMiddleware,
        keys=keys,  # type: ignore[arg-type]
        limiter=RateLimiter(config.rate_limit_per_second, config.rate_limit_burst),
        max_body=config.max_body_bytes,
        max_in_flight=config.max_in_flight,
    )
    _install_routes(app)
    for exc_type in (DialogueError, inf.InferenceError, ValueError):
        app.add_exception_handler(exc_type, _error_response)  # type: ignore[arg-type]
    app.add_exception_handler(Replay, _replay_response)  # type: ignore[arg-type]
    app.add_exception_handler(RequestValidationError, _validation_response)  # type: ignore[arg-type]
    app.add_exception_handler(StarletteHTTPException, _method_not_allowed)  # type: ignore[arg-type]
    app.mount("/static", StaticFiles(directory=str(STATIC), check_dir=False), name="static")
    return app


async def _error_response(request: Request, exc: Exception) -> JSONResponse:
    """Every domain error to its HTTP status, in this one place."""
    headers: dict[str, str] = {}
    if isinstance(exc, SequenceConflict):
        status = 409
    elif isinstance(exc, StoreError):
        status, headers = 503, {"Retry-After": "1"}
    elif isinstance(exc, ModelUnavailableError):
        status, headers = 503, {"Retry-After": "5"}
    elif isinstance(exc, SessionError):
        status = exc.status
        if status == 503:
            headers = {"Retry-After": "2"}
    elif isinstance(exc, inf.EvidenceError | inf.QuestionError | inf.DomainError | ValueError):
        status = 422
    else:
        status = 500
    return JSONResponse({"detail": str(exc)}, status_code=status, headers=headers)


class Replay(Exception):  # noqa: N818 - control flow, not an error
    """A stored response to send again for a repeated Idempotency-Key."""

    def __init__(self, status: int, body: str) -> None:
        self.status = status
        self.body = body


async def _validation_response(request: Request, exc: RequestValidationError) -> JSONResponse:
    """Validation errors in the same {"detail": text} shape as every other error."""
    parts = []
    for error in exc.errors():
        where = ".".join(str(x) for x in error.get("loc", ()) if x != "body")
        parts.append(
            f"{where}: {error.get('msg', 'invalid')}" if where else str(error.get("msg", "invalid"))
        )
    return JSONResponse({"detail": "; ".join(parts) or "invalid request"}, status_code=422)


async def _method_not_allowed(request: Request, exc: StarletteHTTPException) -> Response:
    """405 with an Allow header naming every method of the path, not just one route's."""
    if exc.status_code != 405:
        return JSONResponse(
            {"detail": str(exc.detail)},
            status_code=exc.status_code,
            headers=getattr(exc, "headers", None),
        )
    methods: set[str] = set()
    for route in request.app.routes:
        if isinstance(route, APIRoute) and route.path_regex.match(request.url.path):
            methods |= route.methods or set()
    return JSONResponse(
        {"detail": "Method Not Allowed"},
        status_code=405,
        headers={"Allow": ", ".join(sorted(methods))},
    )


async def _replay_response(request: Request, exc: Replay) -> Response:
    return Response(
        exc.body,
        status_code=exc.status,
        media_type="application/json",
        headers={"Idempotent-Replayed": "true"},
    )


class GuardMiddleware:
    """Before any /v1 request: who is asking, whether they may now, and whether the body fits.

    A pure ASGI middleware so that oversized bodies are cut off while streaming and an
    overloaded server answers 503 with Retry-After instead of queueing without bound.
    """

    def __init__(
        self,
        app: ASGIApp,
        *,
        keys: KeyRing,
        limiter: RateLimiter,
        max_body: int,
        max_in_flight: int,
    ) -> None:
        self.app = app
        self.keys = keys
        self.limiter = limiter
        self.max_body = max_body
        self.max_in_flight = max_in_flight
        self.in_flight = 0

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or not scope["path"].startswith("/v1"):
            await self.app(scope, receive, send)
            return
        headers = {
            k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])
        }
        state = scope.setdefault("state", {})
        if self.keys.enabled:
            presented = headers.get("x-api-key")
            auth = headers.get("authorization", "")
            if auth.lower().startswith("bearer "):
                presented = auth[7:].strip()
            principal = self.keys.authenticate(presented)
            if principal is None:
                await _send_json(
                    send,
                    401,
                    {"detail": "a valid API key is required"},
                    {"WWW-Authenticate": "Bearer"},
                )
                return
            state["owner"], state["admin"] = principal.name, principal.admin
            client = f"key:{principal.name}"
        else:
            client = f"ip:{(scope.get('client') or ('local', 0))[0]}"
        wait = self.limiter.acquire(client)
        if wait > 0:
            await _send_json(
                send,
                429,
                {"detail": "rate limit exceeded"},
                {"Retry-After": str(max(1, math.ceil(wait)))},
            )
            return
        length = headers.get("content-length")
        if length is not None and (not length.isdigit() or int(length) > self.max_body):
            await _send_json(send, 413, {"detail": f"request body over {self.max_body} bytes"})
            return
        if self.in_flight >= self.max_in_flight:
            await _send_json(
                send, 503, {"detail": "the server is busy; retry shortly"}, {"Retry-After": "1"}
            )
            return
        received = 0

        async def limited_receive() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_body:
                    raise BodyTooLarge()
            return message

        self.in_flight += 1
        try:
            await self.app(scope, limited_receive, send)
        except BodyTooLarge:
            await _send_json(send, 413, {"detail": f"request body over {self.max_body} bytes"})
        finally:
            self.in_flight -= 1


class BodyTooLarge(Exception):  # noqa: N818
    pass


async def _send_json(
    send: Send, status: int, body: dict[str, Any], headers: dict[str, str] | None = None
) -> None:
    payload = json.dumps(body).encode()
    raw = [(b"content-type", b"application/json"), (b"content-length", str(len(payload)).encode())]
    raw += [(k.lower().encode(), v.encode()) for k, v in (headers or {}).items()]
    await send({"type": "http.response.start", "status": status, "headers": raw})
    await send({"type": "http.response.body", "body": payload})


# Dependencies are `async def` because FastAPI runs a plain `def` dependency in the thread
# pool: three thread hops per request for three attribute reads.
async def get_manager(request: Request) -> SessionManager:
    manager: SessionManager = request.app.state.manager
    return manager


ManagerDep = Annotated[SessionManager, Depends(get_manager)]


async def get_owner(request: Request) -> str | None:
    """The principal a session belongs to (no keys configured: everyone is the same owner)."""
    owner: str | None = getattr(request.state, "owner", None)
    return owner


OwnerDep = Annotated[str | None, Depends(get_owner)]


async def get_admin(request: Request) -> bool:
    return bool(getattr(request.state, "admin", False))


AdminDep = Annotated[bool, Depends(get_admin)]


@dataclass(frozen=True, slots=True)
class Idempotency:
    key: str
    request_hash: str

    def stored(self, status: int) -> tuple[str, str, int]:
        return self.key, self.request_hash, status


async def get_idempotency(
    request: Request, manager: ManagerDep, owner: OwnerDep
) -> AsyncIterator[Idempotency | None]:
    """Same key and body: the stored response again; other body: 422; still running: 409."""
    key = request.headers.get("idempotency-key")
    if key is None:
        yield None
        return
    if not 1 <= len(key) <= 200 or not key.isprintable():
        raise SessionError("Idempotency-Key must be 1 to 200 printable characters")
    body = await request.body()
    digest = hashlib.sha256(
        request.method.encode() + b" " + request.url.path.encode() + b"\n" + body
    ).hexdigest()
    scoped = f"{owner or '-'}:{key}"
    import anyio

    stored = await anyio.to_thread.run_sync(manager.store.stored_response, scoped)
    if stored is not None:
        if stored.request_hash != digest:
            raise SessionError("this Idempotency-Key was used with a different request body")
        raise Replay(stored.status, stored.body)
    in_flight: set[str] = request.app.state.in_flight_keys
    if scoped in in_flight:
        raise SessionError("a request with this Idempotency-Key is still in flight", 409)
    in_flight.add(scoped)
    try:
        yield Idempotency(scoped, digest)
    finally:
        in_flight.discard(scoped)


IdempotencyDep = Annotated[Idempotency | None, Depends(get_idempotency)]


def _render(turn: turns.Turn) -> str:
    return views.turn_out(turn).model_dump_json()


def _turn_response(body: str, status: int = 200) -> Response:
    # The body was rendered from schemas.TurnOut already (in the worker thread, and stored
    # under the Idempotency-Key if one came): sent as it is, not validated and dumped again.
    return Response(body, status_code=status, media_type="application/json")


def _install_routes(app: FastAPI) -> None:
    @app.get("/health", response_model=schemas.HealthOut, tags=["ops"])
    async def health() -> dict[str, str]:
        return {"status": "ok"}

    @app.get(
        "/ready",
        response_model=schemas.ReadyOut,
        tags=["ops"],
        responses={503: {"model": schemas.ReadyOut}},
    )
    async def ready(request: Request, manager: ManagerDep) -> Any:
        import anyio

        database = await anyio.to_thread.run_sync(manager.store.ping)
        body = {"model": manager.language is not None, "database": database}
        if body["model"] and database:
            return body
        return JSONResponse(body, status_code=503, headers={"Retry-After": "1"})

    @app.get("/", include_in_schema=False)
    async def page() -> FileResponse:
        return FileResponse(str(STATIC / "index.html"))

    @app.get("/v1/domains", tags=["sessions"])
    async def domains() -> list[str]:
        return inf.shipped_domain_names()

    @app.post("/v1/sessions", status_code=201, response_model=schemas.TurnOut, tags=["sessions"])
    async def create_session(
        body: schemas.SessionCreate, manager: ManagerDep, owner: OwnerDep, idem: IdempotencyDep
    ) -> Response:
        domain = manager.resolve_domain(body.domain)
        settings = SessionSettings(
            policy=body.policy.name,
            cost=body.policy.cost,
            threshold=body.policy.threshold,
            beta=body.user_model.beta,
            alpha=body.user_model.alpha,
            epsilon=body.user_model.epsilon,
            feature_likelihood=body.user_model.feature_likelihood,
        )
        return _turn_response(
            await manager.create(
                owner, domain, settings, body.objects, idem.stored(201) if idem else None
            ),
            201,
        )

    @app.get("/v1/sessions", response_model=list[schemas.SessionSummaryOut], tags=["sessions"])
    async def list_sessions(
        manager: ManagerDep,
        owner: OwnerDep,
        admin: AdminDep,
        limit: Annotated[int, Query(ge=1, le=1000)] = 100,
        offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
    ) -> list[schemas.SessionSummaryOut]:
        import anyio

        rows = await anyio.to_thread.run_sync(
            lambda: manager.store.list_sessions(owner, admin, limit, offset)
        )
        return [
            schemas.SessionSummaryOut(
                id=r.id, domain=r.domain, created_at=r.created_at, event_count=r.event_count
            )
            for r in rows
        ]

    @app.get("/v1/sessions/{session_id}", response_model=schemas.SessionOut, tags=["sessions"])
    async def get_session(
        session_id: str, manager: ManagerDep, owner: OwnerDep, admin: AdminDep
    ) -> schemas.SessionOut:
        return views.session_out(await manager.get(session_id, owner, admin))

    @app.delete("/v1/sessions/{session_id}", status_code=204, tags=["sessions"])
    async def delete_session(
        session_id: str, manager: ManagerDep, owner: OwnerDep, admin: AdminDep, idem: IdempotencyDep
    ) -> Response:
        import anyio

        await manager.delete(session_id, owner, admin)
        if idem is not None:
            await anyio.to_thread.run_sync(
                lambda: manager.store.remember_response(idem.key, idem.request_hash, 204, "")
            )
        return Response(status_code=204)

    @app.post("/v1/sessions/{session_id}/messages", response_model=schemas.TurnOut, tags=["chat"])
    async def post_message(
        session_id: str,
        body: schemas.MessageIn,
        manager: ManagerDep,
        owner: OwnerDep,
        admin: AdminDep,
        idem: IdempotencyDep,
    ) -> Response:
        return _turn_response(
            await manager.run(
                session_id,
                owner,
                lambda s, lang: turns.chat(s, body.text, lang),
                admin,
                idem.stored(200) if idem else None,
                reads_text=True,
            )
        )

    @app.post(
        "/v1/sessions/{session_id}/observations", response_model=schemas.TurnOut, tags=["robot"]
    )
    async def post_observation(
        session_id: str,
        body: Annotated[schemas.Observation, Body()],
        manager: ManagerDep,
        owner: OwnerDep,
        admin: AdminDep,
        idem: IdempotencyDep,
    ) -> Response:
        def apply(s: Any, lang: Language) -> turns.Turn:
            if isinstance(body, schemas.StateIn):
                return turns.observe_state(s, body.placements, lang)
            location = body.location if isinstance(body, schemas.CorrectionIn) else None
            return turns.observe(s, body.kind, body.object, location, lang)

        return _turn_response(
            await manager.run(session_id, owner, apply, admin, idem.stored(200) if idem else None)
        )

    @app.post("/v1/sessions/{session_id}/answers", response_model=schemas.TurnOut, tags=["robot"])
    async def post_answer(
        session_id: str,
        body: schemas.AnswerIn,
        manager: ManagerDep,
        owner: OwnerDep,
        admin: AdminDep,
        idem: IdempotencyDep,
    ) -> Response:
        given = [
            k for k in ("features", "answer", "location", "text") if getattr(body, k) is not None
        ]
        if len(given) != 1:
            raise SessionError("give exactly one of features, answer, location or text")

        def apply(s: Any, lang: Language) -> turns.Turn:
            if body.text is not None:
                return turns.answer_text(s, body.text, lang)
            value: inf.AnswerValue | None
            if body.features is not None:
                value = frozenset(body.features)
            else:
                value = body.answer if body.answer is not None else body.location
            return turns.answer_structured(s, value, lang)

        return _turn_response(
            await manager.run(
                session_id,
                owner,
                apply,
                admin,
                idem.stored(200) if idem else None,
                reads_text=body.text is not None,
            )
        )

    @app.get(
        "/v1/sessions/{session_id}/proposal",
        response_model=schemas.ProposalDetailOut,
        tags=["robot"],
    )
    async def get_proposal(
        session_id: str, manager: ManagerDep, owner: OwnerDep, admin: AdminDep
    ) -> schemas.ProposalDetailOut:
        session = await manager.get(session_id, owner, admin)
        if session.proposal is None:
            raise SessionError("nothing is proposed now", 409)
        obj, loc = session.proposal
        return schemas.ProposalDetailOut(
            object=obj,
            location=loc,
            label=session.domain.location(loc).label,
            distribution=session.belief.location_distribution(obj),
        )

    @app.get(
        "/v1/sessions/{session_id}/questions",
        response_model=list[schemas.RankedQuestionOut],
        tags=["robot"],
    )
    async def get_questions(
        session_id: str,
        manager: ManagerDep,
        owner: OwnerDep,
        admin: AdminDep,
        object: str | None = None,
    ) -> list[schemas.RankedQuestionOut]:
        from inference.codec import question_to_json

        session = await manager.get(session_id, owner, admin)
        target = object or (session.proposal[0] if session.proposal else session.next_object)
        if target is None:
            return []
        turns.require_object(session, target)
        return [
            schemas.RankedQuestionOut(
                kind=q.question.kind, structured=question_to_json(q.question), gain=q.gain
            )
            for q in session.ranked_questions(target)
        ]

    @app.get("/v1/sessions/{session_id}/belief", response_model=schemas.BeliefOut, tags=["robot"])
    async def get_belief(
        session_id: str, manager: ManagerDep, owner: OwnerDep, admin: AdminDep
    ) -> schemas.BeliefOut:
        return views.belief_out(await manager.get(session_id, owner, admin), every_object=True)

    @app.get(
        "/v1/sessions/{session_id}/events", response_model=list[schemas.EventOut], tags=["robot"]
    )
    async def get_events(
        session_id: str, manager: ManagerDep, owner: OwnerDep, admin: AdminDep
    ) -> list[schemas.EventOut]:
        events = await manager.events(session_id, owner, admin)
        return [
            schemas.EventOut(
                seq=e.seq, type=e.type, payload=e.payload, belief=e.belief, created_at=e.created_at
            )
            for e in events
        ]
