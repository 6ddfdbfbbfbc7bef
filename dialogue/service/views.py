"""Sessions as response bodies: the one place internal state is turned into public JSON."""

from __future__ import annotations

import threading
from collections import OrderedDict
from typing import Any

from starlette.responses import Response

import inference as inf
from dialogue.phrasing import location_phrase
from dialogue.service import schemas
from dialogue.sessions.session import PendingQuestion, Session
from dialogue.sessions.turns import Reply, Turn
from inference.codec import question_to_json

# Every response carries the session's domain, which never changes: built once per domain object
# (kept alive here, so an id is never reused while its entry lives).
_DOMAIN_OUT: OrderedDict[int, tuple[inf.Domain, schemas.DomainOut]] = OrderedDict()
_DOMAIN_OUT_SIZE = 512
_DOMAIN_OUT_LOCK = threading.Lock()


def domain_out(domain: inf.Domain) -> schemas.DomainOut:
    with _DOMAIN_OUT_LOCK:
        hit = _DOMAIN_OUT.get(id(domain))
        if hit is not None and hit[0] is domain:
            _DOMAIN_OUT.move_to_end(id(domain))
            return hit[1]
    out = _build_domain_out(domain)
    with _DOMAIN_OUT_LOCK:
        _DOMAIN_OUT[id(domain)] = (domain, out)
        while len(_DOMAIN_OUT) > _DOMAIN_OUT_SIZE:
            _DOMAIN_OUT.popitem(last=False)
    return out


def _build_domain_out(domain: inf.Domain) -> schemas.DomainOut:
    return schemas.DomainOut(
        name=domain.name,
        description=domain.description,
        features={f.name: list(f.values) for f in domain.features},
        locations=[
            schemas.LocationOut(id=loc.id, label=loc.label, in_=location_phrase(loc))
            for loc in domain.locations
        ],
        location_groups={g: list(m) for g, m in domain.location_groups},
        objects=[schemas.ObjectOut(name=o.name, features=o.as_dict()) for o in domain.objects],
        hypothesis_space="family" if isinstance(domain.hypotheses, inf.TreeFamily) else "explicit",
    )


def belief_out(session: Session, every_object: bool = False) -> schemas.BeliefOut:
    summary = session.last_belief  # belief_summary(session.belief), kept by every event
    # Only the objects still to place: the full table is GET /belief's, not every turn's.
    todo = [o for o in session.domain.objects if every_object or o.name not in session.placements]
    predictive = session.belief.location_distributions(todo)
    return schemas.BeliefOut(
        kind=summary["kind"],
        entropy=summary["entropy"],
        normalized_entropy=session.belief.normalized_entropy(),
        bars=[schemas.BarOut(label=n, probability=p) for n, p in summary["bars"]],
        predictive=predictive,
        dropped_mass_bound=summary.get("dropped_mass_bound", 0.0),
    )


def question_out(session: Session, pending: PendingQuestion) -> schemas.QuestionOut:
    q = pending.question
    options: dict[str, Any]
    if isinstance(q, inf.FeatureQuestion):
        options = {"features": list(q.features)}
    elif isinstance(q, inf.LocationQuestion):
        options = {"locations": {loc.id: loc.label for loc in session.domain.locations}}
    else:
        options = {"answers": ["yes", "no", "unsure"]}
    return schemas.QuestionOut(
        id=pending.seq,
        kind=q.kind,  # type: ignore[arg-type]
        text=pending.text,
        object=q.object,
        structured=question_to_json(q),
        options=options,
    )


def proposal_out(session: Session, proposal: tuple[str, str] | None) -> schemas.ProposalOut | None:
    if proposal is None:
        return None
    obj, loc = proposal
    return schemas.ProposalOut(object=obj, location=loc, label=session.domain.location(loc).label)


def session_out(session: Session) -> schemas.SessionOut:
    s = session.settings
    return schemas.SessionOut(
        id=session.id,
        created_at=session.created_at,
        domain=domain_out(session.domain),
        policy={
            "name": s.policy,
            "cost": s.cost,
            "threshold": s.threshold,
            "beta": s.beta,
            "alpha": s.alpha,
            "epsilon": s.epsilon,
            "feature_likelihood": s.feature_likelihood,
        },
        placements=dict(session.placements),
        proposal=proposal_out(session, session.proposal),
        pending_question=None
        if session.pending is None
        else question_out(session, session.pending),
        next_object=session.next_object,
        done=session.done,
        event_count=session.seq,
        belief=belief_out(session),
    )


def message_out(session: Session, reply: Reply) -> schemas.MessageOut:
    question = None
    if (
        reply.question_seq is not None
        and session.pending is not None
        and session.pending.seq == reply.question_seq
    ):
        question = question_out(session, session.pending)
    return schemas.MessageOut(
        kind=reply.kind,
        text=reply.text,
        question=question,
        proposal=proposal_out(session, reply.proposal),
    )


def turn_out(turn: Turn) -> schemas.TurnOut:
    return schemas.TurnOut(
        messages=[message_out(turn.session, r) for r in turn.replies],
        session=session_out(turn.session),
    )


def render_turn(turn: Turn) -> str:
    """The response body of a turn; also what an Idempotency-Key stores (the same bytes)."""
    return turn_out(turn).model_dump_json()


def turn_response(body: str, status: int = 200) -> Response:
    # The body was rendered from schemas.TurnOut already (in the worker thread, and stored
    # under the Idempotency-Key if one came): sent as it is, not validated and dumped again.
    return Response(body, status_code=status, media_type="application/json")
