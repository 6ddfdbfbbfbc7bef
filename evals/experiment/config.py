"""The experiment's configuration as frozen specs: people, policies, answer forms, the
hypothesis space, effort and the grids. `schema.py` reads them from a config file."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import inference as inf
from inference.domain import Tree
from inference.evidence import UserModel
from inference.policy import Policy
from inference.questions import QUESTION_KINDS


class ConfigError(ValueError):
    """An experiment config that does not validate; names the key and the bad value."""


@dataclass(frozen=True, slots=True)
class PersonSpec:
    """A kind of simulated person (see `inference.person.SimulatedPerson`)."""

    name: str
    correction_beta: float | None = None
    skip_correction: float = 0.0
    wrong_answer: float = 0.0
    dont_know: float = 0.0

    def person(self, tree: Tree) -> inf.SimulatedPerson:
        return inf.SimulatedPerson(
            tree, self.correction_beta, self.skip_correction, self.wrong_answer, self.dont_know
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "correction_beta": self.correction_beta,
            "skip_correction": self.skip_correction,
            "wrong_answer": self.wrong_answer,
            "dont_know": self.dont_know,
        }


@dataclass(frozen=True, slots=True)
class PolicySpec:
    """When to ask: 'never', 'always', 'entropy' (threshold), 'eig' (cost) or 'random'."""

    kind: str
    threshold: float = 0.55
    cost: float = 0.1

    @property
    def label(self) -> str:
        if self.kind == "eig":
            return f"eig@{self.cost:g}"
        if self.kind == "entropy":
            return f"entropy@{self.threshold:g}"
        return self.kind

    def policy(self) -> Policy:
        return inf.make_policy(self.kind, threshold=self.threshold, cost=self.cost)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"name": self.kind, "label": self.label}
        if self.kind == "eig":
            out["cost"] = self.cost
        if self.kind == "entropy":
            out["threshold"] = self.threshold
        return out


ParserName = Literal["grounded", "lm"]
CandidateRule = Literal["after-feedback", "all"]
CANDIDATE_RULES = ("after-feedback", "all")
EvidenceMode = Literal["soft", "top"]


@dataclass(frozen=True, slots=True)
class AnswerForm:
    """Structured answers (parser None), or free text read back by the project's parser.

    evidence 'soft' feeds the parse probabilities to the belief; 'top' only the top reading.
    """

    name: str
    parser: ParserName | None = None
    evidence: EvidenceMode = "soft"
    typo_rate: float = 0.12
    threads: int = 1

    @property
    def free_text(self) -> bool:
        return self.parser is not None

    def to_json(self) -> dict[str, Any]:
        if self.parser is None:
            return {"name": self.name}
        return {
            "name": self.name,
            "parser": self.parser,
            "evidence": self.evidence,
            "typo_rate": self.typo_rate,
        }


@dataclass(frozen=True, slots=True)
class HypothesisSpec:
    explicit_size: int = 100
    family_prior_share: float = 0.5
    max_depth: int = 3
    split_probability: float = 0.5

    def to_json(self) -> dict[str, Any]:
        return {
            "explicit_size": self.explicit_size,
            "family_prior_share": self.family_prior_share,
            "max_depth": self.max_depth,
            "split_probability": self.split_probability,
        }


@dataclass(frozen=True, slots=True)
class EffortSpec:
    """Simulated human effort: a cost per correction and per answer, by question kind."""

    correction: float = 1.0
    answer: tuple[tuple[str, float], ...] = tuple((k, 0.5) for k in QUESTION_KINDS)

    def answer_cost(self, kind: str) -> float:
        return dict(self.answer)[kind]

    def to_json(self) -> dict[str, Any]:
        return {"correction": self.correction, "answer": dict(self.answer)}


@dataclass(frozen=True, slots=True)
class GridSpec:
    name: str
    domains: tuple[str, ...]
    episodes: int
    people: tuple[PersonSpec, ...]
    policies: tuple[PolicySpec, ...]
    answer_forms: tuple[AnswerForm, ...]
    objects_per_episode: int | None
    question_kinds: tuple[str, ...] = QUESTION_KINDS
    candidates: CandidateRule = "after-feedback"

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "domains": list(self.domains),
            "episodes": self.episodes,
            "people": [p.name for p in self.people],
            "policies": [p.label for p in self.policies],
            "answer_forms": [f.name for f in self.answer_forms],
            "objects_per_episode": self.objects_per_episode,
            "question_kinds": list(self.question_kinds),
            "candidates": self.candidates,
        }


@dataclass(frozen=True, slots=True)
class ExperimentConfig:
    name: str
    description: str
    seed: int
    user_model: UserModel
    hypotheses: HypothesisSpec
    effort: EffortSpec
    grids: tuple[GridSpec, ...]
    source: str = field(default="<memory>", compare=False)

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "description": self.description,
            "seed": self.seed,
            "user_model": {
                "beta": self.user_model.beta,
                "alpha": self.user_model.alpha,
                "epsilon": self.user_model.epsilon,
                "feature_likelihood": self.user_model.feature_likelihood,
            },
            "hypotheses": self.hypotheses.to_json(),
            "effort": self.effort.to_json(),
            "people": _unique_json(p for g in self.grids for p in g.people),
            "policies": _unique_json(p for g in self.grids for p in g.policies),
            "answer_forms": _unique_json(f for g in self.grids for f in g.answer_forms),
            "grids": [g.to_json() for g in self.grids],
        }


class _ToJson(Protocol):
    def to_json(self) -> dict[str, Any]: ...


def _unique_json(items: Iterator[_ToJson]) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for item in items:
        data = item.to_json()
        if data not in out:
            out.append(data)
    return out
