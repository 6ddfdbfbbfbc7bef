"""The paper's interaction loop with a simulated person: place, correct or accept, maybe ask."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .belief import Belief
from .codec import answer_to_json, question_to_json
from .domain import Domain, ExplicitSpace
from .engine import initial_belief
from .evidence import (
    Answer,
    Correction,
    Question,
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
    dropped_mass_bound: float = 0.0  # 0 while the belief is exact (see Belief.dropped_mass_bound)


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
                    "dropped_mass_bound": s.dropped_mass_bound,
                }
                for s in self.steps
            ],
            "final_posterior": dict(self.final_posterior),
            "summary": {
                "corrections": self.corrections,
                "questions": self.questions,
                "dropped_mass_bound": self.final_belief.dropped_mass_bound(),
            },
        }

    def write_json(self, path: str | Path) -> None:
        """The trace as JSON, one step per line.

        Same document as `to_json`; `json.dumps` with `indent` falls back to the pure-Python
        encoder, which spent 0.55 s of a 1.3 s run on 1,000 trees, so each step is encoded
        compactly by the C encoder instead.
        """
        data = self.to_json()
        steps = data.pop("steps")
        head = json.dumps(data)[1:-1]
        body = ",\n".join(json.dumps(step) for step in steps)
        text = "{" + head + ',\n"steps": [\n' + body + "\n]}\n"
        Path(path).write_text(text, encoding="utf-8")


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
        steps.append(
            Step(
                name,
                robot,
                human,
                question,
                gain,
                answer,
                posterior_items(belief),
                belief.dropped_mass_bound(),
            )
        )
    true_name = person.tree.name
    return Trace(domain.name, true_name, policy.name, tuple(steps), posterior_items(belief), belief)


def true_tree(domain: Domain, name: str) -> SimulatedPerson:
    """A truthful person holding the domain's tree called `name`."""
    if not isinstance(domain.hypotheses, ExplicitSpace):
        raise ValueError("name a tree only for explicit spaces; pass a tree for the family")
    for tree in domain.hypotheses.trees:
        if tree.name == name:
            return SimulatedPerson(tree)
    known = [t.name for t in domain.hypotheses.trees]
    raise ValueError(f"no tree named {name!r}; trees are {known}")
