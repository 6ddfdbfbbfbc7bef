"""The JSON codec for questions, answers and corrections: the one wire and log format.

The session log (`dialogue.sessions`), the service's views and the simulator's traces all write
and read questions and answers through these functions, so a stored event always decodes to the
value that produced it.

>>> q = FeatureQuestion("cup", ("colour", "material"))
>>> question_from_json(question_to_json(q)) == q
True
>>> answer_to_json(Answer(q, frozenset({"material"})))
{'value': ['material']}
"""

from __future__ import annotations

from typing import Any

from ._errors import QuestionError
from .evidence import (
    Answer,
    AnswerValue,
    Correction,
    FeatureQuestion,
    HypothesisQuestion,
    LocationQuestion,
    Question,
    StateQuestion,
)


def question_to_json(q: Question) -> dict[str, Any]:
    if isinstance(q, FeatureQuestion):
        return {"kind": "feature", "object": q.object, "features": list(q.features)}
    if isinstance(q, HypothesisQuestion):
        return {
            "kind": "hypothesis",
            "object": q.object,
            "condition": dict(q.condition),
            "locations": list(q.locations),
            "target": q.target,
            "covers": list(q.covers),
        }
    if isinstance(q, StateQuestion):
        return {"kind": "state", "object": q.object, "location": q.location}
    return {"kind": "location", "object": q.object}


def question_from_json(data: dict[str, Any]) -> Question:
    kind = data.get("kind")
    obj = str(data["object"])
    if kind == "feature":
        return FeatureQuestion(obj, tuple(data["features"]))
    if kind == "hypothesis":
        return HypothesisQuestion(
            obj,
            tuple((str(f), str(v)) for f, v in dict(data["condition"]).items()),
            tuple(data["locations"]),
            str(data["target"]),
            tuple(data["covers"]),
        )
    if kind == "state":
        return StateQuestion(obj, str(data["location"]))
    if kind == "location":
        return LocationQuestion(obj)
    raise QuestionError(f"unknown question kind {kind!r}")


def answer_value_to_json(value: object) -> Any:
    return sorted(value) if isinstance(value, frozenset) else value


def answer_to_json(a: Answer) -> dict[str, Any]:
    out: dict[str, Any] = {"value": answer_value_to_json(a.value)}
    if a.soft:
        out["soft"] = [[answer_value_to_json(v), p] for v, p in a.soft]
    return out


def answer_value_from_json(question: Question, value: Any) -> AnswerValue | None:
    if value is None:
        return None
    if isinstance(question, FeatureQuestion):
        return frozenset(str(v) for v in value)
    return str(value)


def answer_from_json(question: Question, data: dict[str, Any]) -> Answer:
    soft = tuple((answer_value_from_json(question, v), float(p)) for v, p in data.get("soft", []))
    return Answer(question, answer_value_from_json(question, data.get("value")), soft)


def correction_to_json(c: Correction) -> dict[str, Any]:
    return {"object": c.object, "robot": c.robot, "human": c.human}


def correction_from_json(data: dict[str, Any]) -> Correction:
    return Correction(str(data["object"]), str(data["robot"]), str(data["human"]))
