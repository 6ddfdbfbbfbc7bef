"""A dialogue session as a log of events, and the state machine that replays it.

The loop of the paper: propose a placement, take the person's acceptance or correction, update the
belief, maybe ask a question, read the answer, update, move on. `Session.apply` is the only way
state changes, and it never calls the model: model output (question wording, answer parses) is
recorded in the events, so replaying a log always rebuilds the same belief.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

import inference as inf
from dialogue._errors import DialogueError
from inference.codec import (
    answer_from_json,
    answer_to_json,
    question_from_json,
    question_to_json,
)

EventType = Literal["created", "proposed", "accepted", "corrected", "asked", "answered", "said"]


class SessionError(DialogueError):
    """A request that does not fit the session's state or its domain (the client can fix it).

    Plain exception types, free of HTTP: the service alone maps them to statuses."""


class NotFoundError(SessionError):
    """The session, or an object named in the request, does not exist (for this caller)."""


class ConflictError(SessionError):
    """The request is valid but not now: another question is pending, nothing is proposed, a
    request with the same idempotency key is still running."""


class UnavailableError(SessionError):
    """The request cannot be served now but may be later (the model loading or busy)."""


class CorruptLogError(DialogueError):
    """A stored event log does not replay: a bug or a damaged database, never the client's."""


@dataclass(frozen=True, slots=True)
class SessionSettings:
    """Per-session policy and user-model settings."""

    policy: str = "eig"
    cost: float = 0.15
    threshold: float = 0.55
    beta: float = 2.0
    alpha: float = 0.8
    epsilon: float = 0.1
    feature_likelihood: inf.evidence.FeatureLikelihood = "normalized"
    max_reasks: int = 2

    def __post_init__(self) -> None:
        inf.make_policy(self.policy, threshold=self.threshold, cost=self.cost)
        self.user_model()
        if not 0 <= self.max_reasks <= 10:
            raise ValueError(f"max_reasks must be between 0 and 10, got {self.max_reasks!r}")

    def user_model(self) -> inf.UserModel:
        return inf.UserModel(self.beta, self.alpha, self.epsilon, self.feature_likelihood)

    def make_policy(self) -> inf.Policy:
        return inf.make_policy(self.policy, threshold=self.threshold, cost=self.cost)

    def to_json(self) -> dict[str, Any]:
        return {
            "policy": self.policy,
            "cost": self.cost,
            "threshold": self.threshold,
            "beta": self.beta,
            "alpha": self.alpha,
            "epsilon": self.epsilon,
            "feature_likelihood": self.feature_likelihood,
            "max_reasks": self.max_reasks,
        }


@dataclass(slots=True)
class Event:
    """One log entry: `belief` is the belief summary after the event (for audit and replay
    checks); the belief itself is always rebuilt from the payloads."""

    seq: int
    type: EventType
    payload: dict[str, Any]
    belief: dict[str, Any] = field(default_factory=dict)
    created_at: float = 0.0


@dataclass(frozen=True, slots=True)
class PendingQuestion:
    seq: int
    question: inf.Question
    text: str
    reasks: int = 0
    # After "did you mean its material?": the features a "yes" would answer.
    suggest: tuple[str, ...] = ()


def belief_summary(belief: inf.Belief, top: int = 50) -> dict[str, Any]:
    """A compact, JSON-able view: bars over hypotheses (explicit) or feature subsets (family)."""
    if isinstance(belief, inf.ExplicitBelief):
        names = [t.name for t in belief.compiled.trees]
        probs = belief.posterior_array
        if len(names) > top:
            keep = sorted(np.argsort(-probs, kind="stable")[:top])
            names, probs = [names[i] for i in keep], probs[keep]
        bars = [[n, round(float(p), 12)] for n, p in zip(names, probs, strict=True)]
        kind = "explicit"
    elif isinstance(belief, inf.FamilyBelief):
        bars = [[n, round(p, 12)] for n, p in belief.subset_posterior().items()]
        kind = "family"
    else:
        raise TypeError(f"unknown belief {type(belief).__name__}")
    return {
        "kind": kind,
        "bars": bars,
        "entropy": round(belief.entropy(), 9),
        # 0 while exact; else a bound on the total-variation distance to the exact posterior
        "dropped_mass_bound": belief.dropped_mass_bound(),
    }


class Session:
    """Working state of one session, rebuilt by replaying its events."""

    def __init__(
        self, session_id: str, domain: inf.Domain, settings: SessionSettings, order: tuple[str, ...]
    ) -> None:
        self.id = session_id
        self.domain = domain
        self.settings = settings
        self.order = order
        self.belief: inf.Belief = inf.initial_belief(domain, settings.user_model())
        self.placements: dict[str, str] = {}
        self.proposal: tuple[str, str] | None = None
        self.pending: PendingQuestion | None = None
        self.awaiting_location = False
        # The place of a correction whose object the robot asked about ("Which one do you
        # mean?"): the reply "the red one" then needs no place.
        self.which_location: str | None = None
        self.seq = 0
        self.created_at = 0.0
        self.last_belief: dict[str, Any] = belief_summary(self.belief)

    # ---------------------------------------------------------------- replay

    @classmethod
    def replay(cls, session_id: str, events: list[Event]) -> Session:
        if not events or events[0].type != "created":
            raise CorruptLogError(f"session {session_id} has no creation event")
        first = events[0].payload
        domain = inf.parse_domain(first["domain"], source=f"session {session_id}")
        settings = SessionSettings(**first["settings"])
        session = cls(session_id, domain, settings, tuple(first["order"]))
        session.seq = 1
        session.created_at = events[0].created_at
        for event in events[1:]:
            session.apply(event)
        return session

    def copy(self) -> Session:
        # The belief is immutable, so a shallow copy of the containers is a full snapshot.
        clone = copy.copy(self)
        clone.placements = dict(self.placements)
        return clone

    def apply(self, event: Event) -> None:
        """The state transition for one event (no model calls, no I/O)."""
        if event.seq != self.seq + 1 and not (event.type == "created" and event.seq == 1):
            raise CorruptLogError(f"event {event.seq} does not follow event {self.seq}")
        p = event.payload
        if event.type == "proposed":
            self.proposal = (p["object"], p["location"])
            self.awaiting_location = False
        elif event.type == "accepted":
            self.belief = self.belief.observe(inf.Acceptance(p["object"], p["location"]))
            self._placed(p["object"], p["location"])
        elif event.type == "corrected":
            self.belief = self.belief.observe(inf.Correction(p["object"], p["robot"], p["human"]))
            self._placed(p["object"], p["human"])
        elif event.type == "asked":
            question = question_from_json(p["question"])
            self.pending = PendingQuestion(event.seq, question, p["text"])
        elif event.type == "answered":
            if self.pending is None:
                raise CorruptLogError("an answer event without a pending question")
            answer = answer_from_json(self.pending.question, p["evidence"])
            self.belief = self.belief.observe(answer)
            if p.get("unclear") and p.get("reask"):
                self.pending = PendingQuestion(
                    self.pending.seq,
                    self.pending.question,
                    self.pending.text,
                    self.pending.reasks + 1,
                    tuple(p.get("suggest", ())),
                )
            else:
                self.pending = None
        elif event.type == "said":
            self.awaiting_location = bool(p.get("awaiting_location", False))
        else:
            raise CorruptLogError(f"unknown event type {event.type!r}")
        self.which_location = p.get("which_location") if event.type == "said" else None
        self.seq = event.seq
        self.last_belief = summary = belief_summary(self.belief)
        if event.belief and not _same_summary(event.belief, summary):
            raise CorruptLogError(f"replaying event {event.seq} gave a different belief")

    def _placed(self, obj: str, location: str) -> None:
        self.placements[obj] = location
        if self.proposal is not None and self.proposal[0] == obj:
            self.proposal = None
        self.awaiting_location = False

    # ---------------------------------------------------------------- views

    @property
    def next_object(self) -> str | None:
        for name in self.order:
            if name not in self.placements:
                return name
        return None

    @property
    def done(self) -> bool:
        return self.next_object is None and self.pending is None and self.proposal is None

    def ranked_questions(self, obj: str, after_feedback: bool = False) -> list[inf.ScoredQuestion]:
        """Candidates about `obj` by information gain; right after feedback on `obj`, the
        follow-up candidates (`inference.follow_up_questions`)."""
        if after_feedback:
            questions = inf.follow_up_questions(self.domain, obj, self.order, self.placements)
        else:
            questions = inf.candidate_questions(self.domain, obj, self.order)
        return inf.rank_questions(self.belief, questions)

    def rng(self) -> np.random.Generator:
        """Deterministic per session and step, so a random policy replays identically."""
        return np.random.default_rng([int(self.id[:16], 16) if _is_hex(self.id) else 0, self.seq])


def _is_hex(text: str) -> bool:
    try:
        int(text[:16], 16)
    except ValueError:
        return False
    return True


def _same_summary(a: Mapping[str, Any], b: Mapping[str, Any]) -> bool:
    if a.get("kind") != b.get("kind") or len(a.get("bars", [])) != len(b.get("bars", [])):
        return False
    for (na, pa), (nb, pb) in zip(a["bars"], b["bars"], strict=True):
        if na != nb or not math.isclose(pa, pb, rel_tol=0, abs_tol=1e-9):
            return False
    return True


def new_event(session: Session, type_: EventType, payload: dict[str, Any]) -> Event:
    """Apply an event to `session` (a working copy) and return it with its belief summary."""
    event = Event(session.seq + 1, type_, payload)
    session.apply(event)
    event.belief = session.last_belief
    return event


def creation_event(
    domain: inf.Domain, settings: SessionSettings, order: tuple[str, ...] | None = None
) -> Event:
    names = order if order is not None else tuple(o.name for o in domain.objects)
    for name in names:
        try:
            domain.object(name)
        except KeyError:
            raise SessionError(f"unknown object {name!r} in the object order") from None
    if len(set(names)) != len(names):
        raise SessionError("the object order names an object twice")
    return Event(
        1,
        "created",
        {
            "domain": inf.domain_to_json(domain),
            "settings": settings.to_json(),
            "order": list(names),
        },
    )


__all__ = [
    "ConflictError",
    "CorruptLogError",
    "Event",
    "NotFoundError",
    "PendingQuestion",
    "Session",
    "SessionError",
    "SessionSettings",
    "UnavailableError",
    "answer_to_json",
    "belief_summary",
    "creation_event",
    "new_event",
    "question_to_json",
]
