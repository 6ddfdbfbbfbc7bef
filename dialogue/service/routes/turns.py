"""What changes a session: a chat message, a robot's observation, an answer to a question.

Each runs as one turn in the session manager (one at a time per session, stored in one
transaction) and answers with the rendered turn.
"""

from __future__ import annotations

import time
from typing import Annotated

from fastapi import APIRouter, Body, Response

import inference as inf
from dialogue.service import schemas, views
from dialogue.service.deps import Caller, Idempotency, IdempotencyDep, ManagerDep, PrincipalDep
from dialogue.sessions import turns
from dialogue.sessions.language import Language
from dialogue.sessions.manager import SessionManager, TurnFn
from dialogue.sessions.session import Session

router = APIRouter(prefix="/v1/sessions/{session_id}")


async def run_turn(
    manager: SessionManager,
    session_id: str,
    caller: Caller,
    idem: Idempotency | None,
    apply: TurnFn,
    reads_text: bool = False,
) -> Response:
    """One turn through the manager as `caller`, stored under `idem`, answered as rendered."""
    stored = idem.stored(200) if idem else None
    rendered = await manager.run(
        session_id, caller.owner, apply, caller.admin, stored, reads_text=reads_text
    )
    return views.turn_response(rendered)


@router.post("/messages", response_model=schemas.TurnOut, tags=["chat"])
async def post_message(
    session_id: str,
    body: schemas.MessageIn,
    manager: ManagerDep,
    caller: PrincipalDep,
    idem: IdempotencyDep,
) -> Response:
    started = time.monotonic()  # the turn's budget counts from the request's arrival

    def apply(s: Session, lang: Language) -> turns.Turn:
        return turns.chat(s, body.text, lang, lang.budget(started))

    return await run_turn(manager, session_id, caller, idem, apply, reads_text=True)


@router.post("/observations", response_model=schemas.TurnOut, tags=["robot"])
async def post_observation(
    session_id: str,
    body: Annotated[schemas.Observation, Body()],
    manager: ManagerDep,
    caller: PrincipalDep,
    idem: IdempotencyDep,
) -> Response:
    started = time.monotonic()

    def apply(s: Session, lang: Language) -> turns.Turn:
        budget = lang.budget(started)
        if isinstance(body, schemas.StateIn):
            return turns.observe_state(s, body.placements, lang, budget)
        location = body.location if isinstance(body, schemas.CorrectionIn) else None
        return turns.observe(s, body.kind, body.object, location, lang, budget=budget)

    return await run_turn(manager, session_id, caller, idem, apply)


@router.post("/answers", response_model=schemas.TurnOut, tags=["robot"])
async def post_answer(
    session_id: str,
    body: schemas.AnswerIn,
    manager: ManagerDep,
    caller: PrincipalDep,
    idem: IdempotencyDep,
) -> Response:
    started = time.monotonic()

    def apply(s: Session, lang: Language) -> turns.Turn:
        if body.text is not None:
            return turns.answer_text(s, body.text, lang, lang.budget(started))
        value: inf.AnswerValue | None
        if body.features is not None:
            value = frozenset(body.features)
        else:
            value = body.answer if body.answer is not None else body.location
        return turns.answer_structured(s, value, lang)

    return await run_turn(
        manager, session_id, caller, idem, apply, reads_text=body.text is not None
    )
