"""What the robot believes now: its proposal, the questions it could ask, the belief."""

from __future__ import annotations

from fastapi import APIRouter

from dialogue.service import schemas, views
from dialogue.service.deps import ManagerDep, PrincipalDep
from dialogue.sessions import turns
from dialogue.sessions.session import ConflictError
from inference.codec import question_to_json

router = APIRouter(prefix="/v1/sessions/{session_id}", tags=["robot"])


@router.get("/proposal", response_model=schemas.ProposalDetailOut)
async def get_proposal(
    session_id: str, manager: ManagerDep, caller: PrincipalDep
) -> schemas.ProposalDetailOut:
    session = await manager.get(session_id, caller.owner, caller.admin)
    if session.proposal is None:
        raise ConflictError("nothing is proposed now")
    obj, loc = session.proposal
    return schemas.ProposalDetailOut(
        object=obj,
        location=loc,
        label=session.domain.location(loc).label,
        distribution=session.belief.location_distribution(obj),
    )


@router.get("/questions", response_model=list[schemas.RankedQuestionOut])
async def get_questions(
    session_id: str,
    manager: ManagerDep,
    caller: PrincipalDep,
    object: str | None = None,
) -> list[schemas.RankedQuestionOut]:
    session = await manager.get(session_id, caller.owner, caller.admin)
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


@router.get("/belief", response_model=schemas.BeliefOut)
async def get_belief(
    session_id: str, manager: ManagerDep, caller: PrincipalDep
) -> schemas.BeliefOut:
    return views.belief_out(
        await manager.get(session_id, caller.owner, caller.admin), every_object=True
    )
