"""Request and response bodies of the REST API (pydantic, kept apart: requests are what a client
may send, responses what it gets back; no internal arrays leak into either)."""

from __future__ import annotations

import unicodedata
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    StringConstraints,
    model_validator,
)


def _storable(text: str) -> str:
    """No control characters (a NUL cannot be stored in PostgreSQL) and no lone surrogates
    (they cannot be encoded in a response); tabs and newlines are fine."""
    for ch in text:
        if unicodedata.category(ch) in ("Cc", "Cs") and ch not in "\t\n\r":
            raise ValueError(f"must not contain the character U+{ord(ch):04X}")
    return text


Text = Annotated[str, StringConstraints(max_length=2000), AfterValidator(_storable)]
Name = Annotated[str, StringConstraints(min_length=1, max_length=200), AfterValidator(_storable)]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class PolicyIn(Strict):
    name: Literal["never", "always", "entropy", "eig", "random"] = "eig"
    cost: float = Field(default=0.15, ge=0, le=100)
    threshold: float = Field(default=0.55, ge=0, le=1)


class UserModelIn(Strict):
    beta: float = Field(default=2.0, ge=0, le=50)
    alpha: float = Field(default=0.8, gt=0, lt=1)
    epsilon: float = Field(default=0.1, gt=0, lt=0.5)
    feature_likelihood: Literal["paper", "normalized"] = "normalized"


class SessionCreate(Strict):
    domain: Name | dict[str, Any] = Field(
        description="a shipped domain's name, or an inline domain object"
    )
    policy: PolicyIn = PolicyIn()
    user_model: UserModelIn = UserModelIn()
    objects: list[Name] | None = Field(
        default=None, max_length=1000, description="the order of objects to place"
    )


class MessageIn(Strict):
    text: Text


class AcceptanceIn(Strict):
    kind: Literal["acceptance"]
    object: Name


class CorrectionIn(Strict):
    kind: Literal["correction"]
    object: Name
    location: Name


class StateIn(Strict):
    kind: Literal["state"]
    placements: dict[Name, Name] = Field(max_length=1000)


Observation = Annotated[AcceptanceIn | CorrectionIn | StateIn, Field(discriminator="kind")]


class AnswerIn(Strict):
    """Exactly one of: a feature set, a yes/no/unsure answer, a location id, or free text."""

    features: list[Name] | None = Field(default=None, max_length=50)
    answer: Literal["yes", "no", "unsure"] | None = None
    location: Name | None = None
    text: Text | None = None

    @model_validator(mode="after")
    def _exactly_one(self) -> AnswerIn:
        given = [
            k for k in ("features", "answer", "location", "text") if getattr(self, k) is not None
        ]
        if len(given) != 1:
            raise ValueError(
                f"give exactly one of features, answer, location or text, got {given or 'none'}"
            )
        return self


# ---------------------------------------------------------------- responses


class LocationOut(BaseModel):
    # "in" is a Python keyword: the field is `in_`, sent as "in" (as in the domain file).
    model_config = ConfigDict(serialize_by_alias=True, validate_by_name=True)

    id: str
    label: str
    in_: str = Field(
        validation_alias="in",
        serialization_alias="in",
        description='how the robot says an object is there ("in the whites basket"): the '
        "domain file's own phrase, or one made from the label",
    )


class ObjectOut(BaseModel):
    name: str
    features: dict[str, str]


class DomainOut(BaseModel):
    name: str
    description: str
    features: dict[str, list[str]]
    locations: list[LocationOut]
    location_groups: dict[str, list[str]]
    objects: list[ObjectOut]
    hypothesis_space: Literal["explicit", "family"]


class BarOut(BaseModel):
    label: str
    probability: float


class BeliefOut(BaseModel):
    kind: Literal["explicit", "family"]
    entropy: float
    normalized_entropy: float
    bars: list[BarOut]
    predictive: dict[str, dict[str, float]]
    dropped_mass_bound: float = Field(
        0.0,
        description="0 while the belief is exact; else an upper bound on the posterior mass "
        "dropped to stay within the engine's budget (total-variation distance to the exact "
        "posterior)",
    )


class QuestionOut(BaseModel):
    id: int = Field(description="the seq of the event that asked it")
    kind: Literal["feature", "hypothesis", "state", "location"]
    text: str
    object: str
    structured: dict[str, Any]
    options: dict[str, Any]


class ProposalOut(BaseModel):
    object: str
    location: str
    label: str


class SessionOut(BaseModel):
    id: str
    created_at: float
    domain: DomainOut
    policy: dict[str, Any]
    placements: dict[str, str]
    proposal: ProposalOut | None
    pending_question: QuestionOut | None
    next_object: str | None
    done: bool
    event_count: int
    belief: BeliefOut


class SessionSummaryOut(BaseModel):
    id: str
    domain: str
    created_at: float
    event_count: int


class MessageOut(BaseModel):
    kind: Literal["proposal", "question", "reask", "ack", "done", "info"]
    text: str
    question: QuestionOut | None = None
    proposal: ProposalOut | None = None


class TurnOut(BaseModel):
    messages: list[MessageOut]
    session: SessionOut


class ProposalDetailOut(ProposalOut):
    distribution: dict[str, float]


class RankedQuestionOut(BaseModel):
    kind: str
    structured: dict[str, Any]
    gain: float


class EventOut(BaseModel):
    seq: int
    type: str
    payload: dict[str, Any]
    belief: dict[str, Any]
    created_at: float


class HealthOut(BaseModel):
    status: Literal["ok"]


class ReadyOut(BaseModel):
    database: bool = Field(description="the database answers: structured turns are served")
    model: bool = Field(description="the model has loaded (or none is configured): free text")
    model_state: Literal["loading", "ready", "failed", "off"]


class ErrorOut(BaseModel):
    detail: str
    code: str | None = Field(default=None, description="a stable machine-readable error code")
    request_id: str | None = Field(
        default=None, description="on 500: the id under which the server logged the error"
    )


ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    code: {"model": ErrorOut, "description": text}
    for code, text in [
        (400, "the body could not be read"),
        (401, "missing or wrong API key"),
        (404, "unknown session or object"),
        (
            409,
            "the request does not fit the session's state, or is still in flight; code "
            "sequence_conflict (with Retry-After): other processes kept writing to the session, "
            "nothing was applied, send it again",
        ),
        (413, "request body too large"),
        (422, "invalid request"),
        (429, "rate limit exceeded (see Retry-After)"),
        (500, "a bug in the server, logged under the request id (also in X-Request-ID)"),
        (503, "not ready or overloaded (see Retry-After)"),
    ]
}
