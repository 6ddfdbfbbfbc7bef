"""Answer cases in the eval-case schema: one JSON object a line, validated with pydantic.

The schema of `evals/datasets/*.jsonl`, of the templated training answers
(`dialogue.parsing.training.synth`) and of what the calibration is fit on
(`dialogue.parsing.training.fit`), so it lives with the parser rather than with the evals:

    {"id": ..., "domain": ..., "object": {"name": ..., "features": {...}},
     "question": {"kind": "features" | "confirm" | "location", ...},
     "answer": "...", "expected": {"features": [...]} | {"answer": ...} | {"location": ...}
                                  | {"unclear": true}}
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from dialogue.parsing._asked import AskConfirm, Asked, AskFeatures, AskLocation, ParseContext
from inference import DomainError
from inference.domain import Domain, load_domain

__all__ = ["EvalCase", "EvalCaseError", "load_cases"]


class EvalCaseError(ValueError):
    """A dataset line that does not fit the case schema; names the file and line."""


class _Object(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str = Field(min_length=1)
    features: dict[str, str]


class _Question(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: Literal["features", "confirm", "location"]
    features: list[str] | None = None
    text: str | None = None
    locations: dict[str, str] | None = None

    @model_validator(mode="after")
    def _fields(self) -> _Question:
        need = {"features": "features", "confirm": "text", "location": "locations"}[self.kind]
        if not getattr(self, need):
            raise ValueError(f"a {self.kind} question needs a non-empty {need!r}")
        return self


class _Expected(BaseModel):
    model_config = ConfigDict(extra="forbid")
    features: list[str] | None = None
    answer: Literal["yes", "no", "unsure"] | None = None
    location: str | None = None
    unclear: Literal[True] | None = None

    @model_validator(mode="after")
    def _one(self) -> _Expected:
        given = [
            k for k in ("features", "answer", "location", "unclear") if getattr(self, k) is not None
        ]
        if len(given) != 1:
            raise ValueError(
                f"expected must hold exactly one of features/answer/location/unclear, got {given}"
            )
        return self


class _Case(BaseModel):
    model_config = ConfigDict(extra="forbid")
    id: str
    domain: str
    category: str | None = None  # what makes the answer hard ("synonym", "complement", ...)
    object: _Object
    question: _Question
    answer: str
    expected: _Expected

    @model_validator(mode="after")
    def _fits(self) -> _Case:
        q, e = self.question, self.expected
        if e.features is not None:
            if q.kind != "features":
                raise ValueError(f"expected features for a {q.kind} question")
            extra = set(e.features) - set(q.features or ())
            if extra:
                raise ValueError(f"expected features {sorted(extra)} were not offered")
        if e.answer is not None and q.kind != "confirm":
            raise ValueError(f"expected a yes/no answer for a {q.kind} question")
        if e.location is not None:
            if q.kind != "location":
                raise ValueError(f"expected a location for a {q.kind} question")
            if e.location not in (q.locations or {}):
                raise ValueError(f"expected location {e.location!r} was not offered")
        return self


@dataclass(frozen=True, slots=True)
class EvalCase:
    id: str
    domain: str
    answer: str
    asked: Asked
    context: ParseContext
    expected: dict[str, Any]
    category: str | None = None


def _asked(q: _Question) -> Asked:
    if q.kind == "features":
        return AskFeatures(tuple(q.features or ()))
    if q.kind == "confirm":
        return AskConfirm(q.text or "")
    return AskLocation(tuple((q.locations or {}).items()))


def _expected(e: _Expected) -> dict[str, Any]:
    if e.features is not None:
        return {"features": sorted(e.features)}
    if e.answer is not None:
        return {"answer": e.answer}
    if e.location is not None:
        return {"location": e.location}
    return {"unclear": True}


def load_cases(path: Path, domain_dirs: Sequence[Path] = ()) -> list[EvalCase]:
    """Parse and validate every line; errors name the file and the line.

    A case's domain is loaded by name (shipped, from `domain_dirs`, or from the `domains/` folder
    beside the dataset) for its feature values; a domain that cannot be found leaves the parser
    only the object's own values.
    """
    domain_dirs = (*domain_dirs, path.parent / "domains")
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise EvalCaseError(f"{path}: cannot read: {exc}") from exc
    domains: dict[str, Domain | None] = {}
    cases: list[EvalCase] = []
    seen: set[str] = set()
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        where = f"{path}:{number}"
        try:
            raw = json.loads(line)
        except json.JSONDecodeError as exc:
            raise EvalCaseError(f"{where}: invalid JSON: {exc.msg}") from exc
        try:
            case = _Case.model_validate(raw)
        except ValidationError as exc:
            problems = "; ".join(
                f"{'.'.join(str(p) for p in err['loc']) or '<case>'}: {err['msg']}"
                for err in exc.errors()
            )
            raise EvalCaseError(f"{where}: {problems}") from exc
        if case.id in seen:
            raise EvalCaseError(f"{where}: duplicate case id {case.id!r}")
        seen.add(case.id)
        if case.domain not in domains:
            try:
                domains[case.domain] = load_domain(case.domain, extra_dirs=domain_dirs)
            except DomainError:
                domains[case.domain] = None  # unknown domain: the object's own values only
        domain = domains[case.domain]
        if domain is not None:
            known = set(domain.feature_names)
            if not set(case.object.features) <= known:
                domain = None
        context = ParseContext.from_object(case.object.name, case.object.features, domain)
        cases.append(
            EvalCase(
                case.id,
                case.domain,
                case.answer,
                _asked(case.question),
                context,
                _expected(case.expected),
                case.category,
            )
        )
    if not cases:
        raise EvalCaseError(f"{path}: no cases")
    return cases
