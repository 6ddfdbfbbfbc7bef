"""The REST service (FastAPI): the only module that imports FastAPI.

Errors of the lower layers are mapped to HTTP statuses in one place (`_error_response`).
The model loads in a background thread started by the lifespan, so `/health` answers at once
and `/ready` answers 503 until both the model and the database are ready.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from importlib import resources
from typing import Annotated, Any

from fastapi import Body, Depends, FastAPI, Request, Response
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles

import inference as inf
from dialogue import schemas, turns, views
from dialogue._errors import DialogueError
from dialogue.language import Language
from dialogue.manager import SessionManager
from dialogue.session import SessionError, SessionSettings
from dialogue.settings import Settings, get_settings
from dialogue.store import EventStore, SequenceConflict, StoreError

log = logging.getLogger("clarify.service")
STATIC = resources.files("dialogue") / "static"


def _load_language(app: FastAPI, settings: Settings) -> None:
    try:
        if settings.load_model:
            from dialogue.model_transformers import load_model

            model = load_model(threads=settings.model_threads)
            language = Language(model, phrase_with_model=settings.phrase_with_model,
                                concurrency=settings.model_concurrency)
        else:
            language = Language(None)
        app.state.manager.language = language
        log.info("language ready: %s", language.name)
    except Exception as exc:  # a failed load must show in /ready, not kill the server
        app.state.load_error = str(exc)
        log.exception("loading the language model failed")


def create_app(settings: Settings | None = None, *, language: Language | None = None,
               model_loader: Callable[[FastAPI, Settings], None] = _load_language) -> FastAPI:
    """The ASGI app. `language` injects a ready Language (tests); otherwise it loads in the
    background according to `settings`."""
    config = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        store = EventStore(config.database_url)
        app.state.settings = config
        app.state.store = store
        app.state.load_error = None
        app.state.manager = SessionManager(store, domains_dir=config.domains_dir,
                                           cache_size=config.session_cache_size)
        if language is not None:
            app.state.manager.language = language
        else:
            threading.Thread(target=model_loader, args=(app, config), daemon=True,
                             name="model-loader").start()
        yield
        store.close()

    app = FastAPI(title="Clarify", version="0.1.0", lifespan=lifespan,
                  description="Learn where a person wants things put from their corrections, "
                              "and ask when unsure why.")
    if config.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=config.cors_origins,
                           allow_methods=["GET", "POST", "DELETE"],
                           allow_headers=["Content-Type", "Authorization", "Idempotency-Key"])
    _install_routes(app)
    for exc_type in (DialogueError, inf.InferenceError, ValueError):
        app.add_exception_handler(exc_type, _error_response)  # type: ignore[arg-type]
    app.mount("/static", StaticFiles(directory=str(STATIC), check_dir=False), name="static")
    return app


async def _error_response(request: Request, exc: Exception) -> JSONResponse:
    """Every domain error to its HTTP status, in this one place."""
    headers: dict[str, str] = {}
    if isinstance(exc, SequenceConflict):
        status = 409
    elif isinstance(exc, StoreError):
        status, headers = 503, {"Retry-After": "1"}
    elif isinstance(exc, SessionError):
        status = exc.status
        if status == 503:
            headers = {"Retry-After": "2"}
    elif isinstance(exc, inf.EvidenceError | inf.QuestionError | inf.DomainError | ValueError):
        status = 422
    else:
        status = 500
    return JSONResponse({"detail": str(exc)}, status_code=status, headers=headers)


def get_manager(request: Request) -> SessionManager:
    manager: SessionManager = request.app.state.manager
    return manager


ManagerDep = Annotated[SessionManager, Depends(get_manager)]


def get_owner(request: Request) -> str | None:
    """The principal a session belongs to (no keys configured: everyone is the same owner)."""
    owner: str | None = getattr(request.state, "owner", None)
    return owner


OwnerDep = Annotated[str | None, Depends(get_owner)]


def get_admin(request: Request) -> bool:
    return bool(getattr(request.state, "admin", False))


AdminDep = Annotated[bool, Depends(get_admin)]


def _install_routes(app: FastAPI) -> None:
    @app.get("/health", response_model=schemas.HealthOut, tags=["ops"])
    async def health() -> dict[str, str]:
        return {"status": "ok"}

    @app.get("/ready", response_model=schemas.ReadyOut, tags=["ops"],
             responses={503: {"model": schemas.ReadyOut}})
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

    @app.post("/v1/sessions", status_code=201, response_model=schemas.TurnOut,
              tags=["sessions"])
    async def create_session(body: schemas.SessionCreate, manager: ManagerDep,
                             owner: OwnerDep) -> schemas.TurnOut:
        domain = manager.resolve_domain(body.domain)
        settings = SessionSettings(
            policy=body.policy.name, cost=body.policy.cost, threshold=body.policy.threshold,
            beta=body.user_model.beta, alpha=body.user_model.alpha,
            epsilon=body.user_model.epsilon,
            feature_likelihood=body.user_model.feature_likelihood)
        turn = await manager.create(owner, domain, settings, body.objects)
        return views.turn_out(turn)

    @app.get("/v1/sessions", response_model=list[schemas.SessionSummaryOut], tags=["sessions"])
    async def list_sessions(manager: ManagerDep, owner: OwnerDep, admin: AdminDep,
                            limit: int = 100, offset: int = 0) -> list[schemas.SessionSummaryOut]:
        import anyio

        if not 1 <= limit <= 1000 or offset < 0:
            raise SessionError("limit must be 1..1000 and offset >= 0")
        rows = await anyio.to_thread.run_sync(
            lambda: manager.store.list_sessions(owner, admin, limit, offset))
        return [schemas.SessionSummaryOut(id=r.id, domain=r.domain, created_at=r.created_at,
                                          event_count=r.event_count) for r in rows]

    @app.get("/v1/sessions/{session_id}", response_model=schemas.SessionOut, tags=["sessions"])
    async def get_session(session_id: str, manager: ManagerDep, owner: OwnerDep,
                          admin: AdminDep) -> schemas.SessionOut:
        return views.session_out(await manager.get(session_id, owner, admin))

    @app.delete("/v1/sessions/{session_id}", status_code=204, tags=["sessions"])
    async def delete_session(session_id: str, manager: ManagerDep, owner: OwnerDep,
                             admin: AdminDep) -> Response:
        await manager.delete(session_id, owner, admin)
        return Response(status_code=204)

    @app.post("/v1/sessions/{session_id}/messages", response_model=schemas.TurnOut,
              tags=["chat"])
    async def post_message(session_id: str, body: schemas.MessageIn, manager: ManagerDep,
                           owner: OwnerDep, admin: AdminDep) -> schemas.TurnOut:
        turn = await manager.run(session_id, owner,
                                 lambda s, lang: turns.chat(s, body.text, lang), admin)
        return views.turn_out(turn)

    @app.post("/v1/sessions/{session_id}/observations", response_model=schemas.TurnOut,
              tags=["robot"])
    async def post_observation(session_id: str,
                               body: Annotated[schemas.Observation, Body()],
                               manager: ManagerDep, owner: OwnerDep,
                               admin: AdminDep) -> schemas.TurnOut:
        def apply(s: Any, lang: Language) -> turns.Turn:
            if isinstance(body, schemas.StateIn):
                return turns.observe_state(s, body.placements, lang)
            location = body.location if isinstance(body, schemas.CorrectionIn) else None
            return turns.observe(s, body.kind, body.object, location, lang)

        return views.turn_out(await manager.run(session_id, owner, apply, admin))

    @app.post("/v1/sessions/{session_id}/answers", response_model=schemas.TurnOut,
              tags=["robot"])
    async def post_answer(session_id: str, body: schemas.AnswerIn, manager: ManagerDep,
                          owner: OwnerDep, admin: AdminDep) -> schemas.TurnOut:
        given = [k for k in ("features", "answer", "location", "text")
                 if getattr(body, k) is not None]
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

        return views.turn_out(await manager.run(session_id, owner, apply, admin))

    @app.get("/v1/sessions/{session_id}/proposal", response_model=schemas.ProposalDetailOut,
             tags=["robot"])
    async def get_proposal(session_id: str, manager: ManagerDep, owner: OwnerDep,
                           admin: AdminDep) -> schemas.ProposalDetailOut:
        session = await manager.get(session_id, owner, admin)
        if session.proposal is None:
            raise SessionError("nothing is proposed now", 409)
        obj, loc = session.proposal
        return schemas.ProposalDetailOut(object=obj, location=loc,
                                         label=session.domain.location(loc).label,
                                         distribution=session.belief.location_distribution(obj))

    @app.get("/v1/sessions/{session_id}/questions",
             response_model=list[schemas.RankedQuestionOut], tags=["robot"])
    async def get_questions(session_id: str, manager: ManagerDep, owner: OwnerDep,
                            admin: AdminDep, object: str | None = None
                            ) -> list[schemas.RankedQuestionOut]:
        from inference.simulate import question_to_json

        session = await manager.get(session_id, owner, admin)
        target = object or (session.proposal[0] if session.proposal else session.next_object)
        if target is None:
            return []
        turns.require_object(session, target)
        return [schemas.RankedQuestionOut(kind=q.question.kind,
                                          structured=question_to_json(q.question), gain=q.gain)
                for q in session.ranked_questions(target)]

    @app.get("/v1/sessions/{session_id}/belief", response_model=schemas.BeliefOut,
             tags=["robot"])
    async def get_belief(session_id: str, manager: ManagerDep, owner: OwnerDep,
                         admin: AdminDep) -> schemas.BeliefOut:
        return views.belief_out(await manager.get(session_id, owner, admin))

    @app.get("/v1/sessions/{session_id}/events", response_model=list[schemas.EventOut],
             tags=["robot"])
    async def get_events(session_id: str, manager: ManagerDep, owner: OwnerDep,
                         admin: AdminDep) -> list[schemas.EventOut]:
        events = await manager.events(session_id, owner, admin)
        return [schemas.EventOut(seq=e.seq, type=e.type, payload=e.payload, belief=e.belief,
                                 created_at=e.created_at) for e in events]
