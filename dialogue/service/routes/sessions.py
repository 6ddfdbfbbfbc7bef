"""Sessions as a resource: create, list, read, delete, and read the event log."""

from __future__ import annotations

from typing import Annotated

import anyio
from fastapi import APIRouter, Query, Response

from dialogue.service import schemas, views
from dialogue.service.deps import IdempotencyDep, ManagerDep, PrincipalDep
from dialogue.sessions.session import SessionSettings

router = APIRouter(prefix="/v1/sessions")


@router.post("", status_code=201, response_model=schemas.TurnOut, tags=["sessions"])
async def create_session(
    body: schemas.SessionCreate, manager: ManagerDep, caller: PrincipalDep, idem: IdempotencyDep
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
    stored = idem.stored(201) if idem else None
    body_json = await manager.create(caller.owner, domain, settings, body.objects, stored)
    return views.turn_response(body_json, 201)


@router.get("", response_model=list[schemas.SessionSummaryOut], tags=["sessions"])
async def list_sessions(
    manager: ManagerDep,
    caller: PrincipalDep,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
) -> list[schemas.SessionSummaryOut]:
    rows = await anyio.to_thread.run_sync(
        lambda: manager.store.list_sessions(caller.owner, caller.admin, limit, offset)
    )
    return [
        schemas.SessionSummaryOut(
            id=r.id, domain=r.domain, created_at=r.created_at, event_count=r.event_count
        )
        for r in rows
    ]


@router.get("/{session_id}", response_model=schemas.SessionOut, tags=["sessions"])
async def get_session(
    session_id: str, manager: ManagerDep, caller: PrincipalDep
) -> schemas.SessionOut:
    return views.session_out(await manager.get(session_id, caller.owner, caller.admin))


@router.delete("/{session_id}", status_code=204, tags=["sessions"])
async def delete_session(
    session_id: str, manager: ManagerDep, caller: PrincipalDep, idem: IdempotencyDep
) -> Response:
    stored = idem.stored(204) if idem else None
    await manager.delete(session_id, caller.owner, caller.admin, stored)
    return Response(status_code=204)


@router.get("/{session_id}/events", response_model=list[schemas.EventOut], tags=["robot"])
async def get_events(
    session_id: str, manager: ManagerDep, caller: PrincipalDep
) -> list[schemas.EventOut]:
    events = await manager.events(session_id, caller.owner, caller.admin)
    return [
        schemas.EventOut(
            seq=e.seq, type=e.type, payload=e.payload, belief=e.belief, created_at=e.created_at
        )
        for e in events
    ]
