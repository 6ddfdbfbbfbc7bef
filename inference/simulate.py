"""The paper's interaction loop with a simulated person: place, correct or accept, maybe ask."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .belief import Belief
from .domain import Domain, ExplicitSpace
from .engine import initial_belief
from .evidence import (
    Answer,
    AnswerValue,
    Correction,
    FeatureQuestion,
    HypothesisQuestion,
    LocationQuestion,
    Question,
    StateQuestion,
    UserModel,
)
from .explicit import ExplicitBelief
from .family import FamilyBelief
from .person import SimulatedPerson
from .policy import Moment, Policy
from .questions import follow_up_questions, rank_questions


@dataclass(frozen=True, slots=True)
class Step:
    object: str
    robot_placement: str
    human_placement: str
    question: Question | None
    question_gain: float | None
    answer: Answer | None
    posterior: tuple[tuple[str, float], ...]


@dataclass(frozen=True, slots=True)
class Trace:
    domain: str
    true_preference: str
    policy: str
    steps: tuple[Step, ...]
    final_posterior: tuple[tuple[str, float], ...]
    final_belief: Belief

    @property
    def corrections(self) -> int:
        return sum(s.robot_placement != s.human_placement for s in self.steps)

    @property
    def questions(self) -> int:
        return sum(s.question is not None for s in self.steps)

    def to_json(self) -> dict[str, Any]:
        return {
            "domain": self.domain,
            "true_preference": self.true_preference,
            "policy": self.policy,
            "steps": [
                {
                    "object": s.object,
                    "robot_placement": s.robot_placement,
                    "human_placement": s.human_placement,
                    "question": None if s.question is None else question_to_json(s.question),
                    "question_gain": s.question_gain,
                    "answer": None if s.answer is None else answer_to_json(s.answer),
                    "posterior": dict(s.posterior),
                }
                for s in self.steps
            ],
            "final_posterior": dict(self.final_posterior),
            "summary": {"corrections": self.corrections, "questions": self.questions},
        }


def posterior_items(belief: Belief) -> tuple[tuple[str, float], ...]:
    """Hypothesis name -> probability (explicit) or feature subset -> probability (family)."""
    if isinstance(belief, ExplicitBelief):
        return tuple(belief.posterior().items())
    if isinstance(belief, FamilyBelief):
        return tuple(belief.subset_posterior().items())
    raise TypeError(f"unknown belief type {type(belief).__name__}")


def run_episode(
    domain: Domain,
    person: SimulatedPerson,
    policy: Policy,
    rng: np.random.Generator,
    *,
    user_model: UserModel | None = None,
    objects: Sequence[str] | None = None,
) -> Trace:
    """One pass over the objects: the robot places each, the person reacts, the robot may ask."""
    belief = initial_belief(domain, user_model)
    order = list(objects) if objects is not None else [o.name for o in domain.objects]
    steps = []
    placed: dict[str, str] = {}
    for name in order:
        obj = domain.object(name)
        robot = belief.best_location(obj)
        reaction = person.react(domain, obj, robot, rng)
        belief = belief.observe(reaction)
        moment: Moment = "correction" if isinstance(reaction, Correction) else "acceptance"
        human = reaction.human if isinstance(reaction, Correction) else robot
        placed[name] = human
        ranked = (
            rank_questions(belief, follow_up_questions(domain, name, order, placed))
            if policy.considers(belief, moment)
            else []
        )
        question = policy.choose(belief, ranked, moment, rng) if ranked else None
        answer = None
        gain = None
        if question is not None:
            gain = next(s.gain for s in ranked if s.question == question)
            answer = person.answer(domain, question, rng)
            belief = belief.observe(answer)
        steps.append(Step(name, robot, human, question, gain, answer, posterior_items(belief)))
    true_name = person.tree.name
    return Trace(domain.name, true_name, policy.name, tuple(steps), posterior_items(belief), belief)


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
    raise ValueError(f"unknown question kind {kind!r}")


def answer_value_to_json(value: object) -> Any:
    return sorted(value) if isinstance(value, frozenset) else value


def answer_to_json(a: Answer) -> dict[str, Any]:
    out: dict[str, Any] = {"value": answer_value_to_json(a.value)}
    if a.soft:
        out["soft"] = [[answer_value_to_json(v), p] for v, p in a.soft]
    return out


def true_tree(domain: Domain, name: str) -> SimulatedPerson:
    """A truthful person holding the domain's tree called `name`."""
    if not isinstance(domain.hypotheses, ExplicitSpace):
        raise ValueError("name a tree only for explicit spaces; pass a tree for the family")
    for tree in domain.hypotheses.trees:
        if tree.name == name:
            return SimulatedPerson(tree)
    known = [t.name for t in domain.hypotheses.trees]
    raise ValueError(f"no tree named {name!r}; trees are {known}")


def answer_value_from_json(question: Question, value: Any) -> AnswerValue | None:
    if value is None:
        return None
    if isinstance(question, FeatureQuestion):
        return frozenset(str(v) for v in value)
    return str(value)


def answer_from_json(question: Question, data: dict[str, Any]) -> Answer:
    soft = tuple((answer_value_from_json(question, v), float(p)) for v, p in data.get("soft", []))
    return Answer(question, answer_value_from_json(question, data.get("value")), soft)
