"""The config file: pydantic models that validate it, each error naming the key and the value."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import inference as inf
from inference.evidence import UserModel
from inference.questions import QUESTION_KINDS

from .config import (
    CANDIDATE_RULES,
    AnswerForm,
    ConfigError,
    EffortSpec,
    EvidenceMode,
    ExperimentConfig,
    GridSpec,
    HypothesisSpec,
    ParserName,
    PersonSpec,
    PolicySpec,
)

_Entry = TypeVar("_Entry")

TOP_KEYS = {
    "name",
    "description",
    "seed",
    "episodes",
    "domains",
    "objects_per_episode",
    "hypotheses",
    "user_model",
    "people",
    "policies",
    "question_kinds",
    "candidates",
    "answer_forms",
    "effort",
    "grids",
}
GRID_KEYS = {
    "name",
    "question_kinds",
    "candidates",
    "domains",
    "episodes",
    "people",
    "policies",
    "answer_forms",
    "objects_per_episode",
}


def load_config(path: str | Path) -> ExperimentConfig:
    """Read and validate an experiment config file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read config: {exc}") from exc
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(
            f"{p}: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}"
        ) from exc
    return parse_config(data, source=str(p))


def parse_config(data: Any, source: str = "<memory>") -> ExperimentConfig:
    """Validate a decoded config; every error names the key and the bad value."""
    v = _Validator(source)
    top = v.mapping(data, "")
    v.only_keys(top, TOP_KEYS, "")
    name = v.string(top.get("name", "experiment"), "name")
    description = top.get("description", "")
    if not isinstance(description, str):
        v.fail("description", "must be a string", description)
    seed = v.integer(top.get("seed", 0), "seed", minimum=0)
    model = _parse_user_model(v, top.get("user_model", {}))
    hypotheses = _parse_hypotheses(v, top.get("hypotheses", {}))
    effort = _parse_effort(v, top.get("effort", {}))
    defaults = {
        "domains": top.get("domains", inf.shipped_domain_names()),
        "episodes": top.get("episodes", 200),
        "people": top.get("people", [{"name": "exact"}]),
        "policies": top.get("policies", [{"name": n} for n in inf.POLICY_NAMES]),
        "answer_forms": top.get("answer_forms", [{"name": "structured"}]),
        "objects_per_episode": top.get("objects_per_episode"),
        "question_kinds": top.get("question_kinds", list(QUESTION_KINDS)),
        "candidates": top.get("candidates", "after-feedback"),
    }
    # Top-level people, policies and answer forms: grids may name them instead of repeating them.
    people = _parse_people(v, defaults["people"], "people", {})
    policies = _parse_policies(v, defaults["policies"], "policies", {})
    forms = _parse_forms(v, defaults["answer_forms"], "answer_forms", {})
    known_people = {p.name: p for p in people}
    known_policies = {p.label: p for p in policies}
    known_forms = {f.name: f for f in forms}
    grids_raw = v.list(top.get("grids", [{"name": "main"}]), "grids")
    if not grids_raw:
        v.fail("grids", "must hold at least one grid", grids_raw)
    grids = []
    for i, raw in enumerate(grids_raw):
        path = f"grids[{i}]"
        entry = v.mapping(raw, path)
        v.only_keys(entry, GRID_KEYS, path)
        merged = {**defaults, **entry}
        gname = v.string(entry.get("name", f"grid{i}"), f"{path}.name")

        def where(key: str, path: str = path, entry: dict[str, Any] = entry) -> str:
            """Errors name the grid's key when the grid sets it, else the top-level default."""
            return f"{path}.{key}" if key in entry else key

        domains = _parse_domains(v, merged["domains"], where("domains"))
        episodes = v.integer(merged["episodes"], where("episodes"), minimum=1)
        per = merged["objects_per_episode"]
        if per is not None:
            per = v.integer(per, where("objects_per_episode"), minimum=1)
        grids.append(
            GridSpec(
                gname,
                domains,
                episodes,
                _parse_people(v, merged["people"], where("people"), known_people),
                _parse_policies(v, merged["policies"], where("policies"), known_policies),
                _parse_forms(v, merged["answer_forms"], where("answer_forms"), known_forms),
                per,
                _parse_kinds(v, merged["question_kinds"], where("question_kinds")),
                "all"
                if v.choice(merged["candidates"], CANDIDATE_RULES, where("candidates")) == "all"
                else "after-feedback",
            )
        )
    names = [g.name for g in grids]
    for i, gname in enumerate(names):
        if names.index(gname) != i:
            v.fail(f"grids[{i}].name", "duplicate grid name", gname)
    return ExperimentConfig(
        name, description, seed, model, hypotheses, effort, tuple(grids), source
    )


def _parse_kinds(v: _Validator, raw: Any, path: str) -> tuple[str, ...]:
    items = v.list(raw, path)
    if not items:
        v.fail(path, "must name at least one question kind", items)
    kinds = tuple(v.choice(k, QUESTION_KINDS, f"{path}[{i}]") for i, k in enumerate(items))
    if len(set(kinds)) != len(kinds):
        v.fail(path, "must not repeat a kind", items)
    return kinds


class _Validator:
    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, path: str, message: str, value: Any) -> None:
        raise ConfigError(f"{self.source}: {path or '<top>'}: {message}, got {value!r}")

    def mapping(self, raw: Any, path: str) -> dict[str, Any]:
        if not isinstance(raw, dict) or not all(isinstance(k, str) for k in raw):
            self.fail(path, "must be an object", raw)
        return dict(raw)

    def list(self, raw: Any, path: str) -> list[Any]:
        if not isinstance(raw, list):
            self.fail(path, "must be a list", raw)
        return list(raw)

    def only_keys(self, entry: Mapping[str, Any], allowed: set[str], path: str) -> None:
        for key in entry:
            if key not in allowed:
                where = f"{path}.{key}" if path else key
                self.fail(where, f"unknown key; expected one of {sorted(allowed)}", key)

    def string(self, raw: Any, path: str) -> str:
        if not isinstance(raw, str) or not raw.strip():
            self.fail(path, "must be a non-empty string", raw)
        return str(raw)

    def integer(self, raw: Any, path: str, minimum: int) -> int:
        if isinstance(raw, bool) or not isinstance(raw, int) or raw < minimum:
            self.fail(path, f"must be an integer >= {minimum}", raw)
        return int(raw)

    def number(
        self, raw: Any, path: str, low: float, high: float = math.inf, open_low: bool = False
    ) -> float:
        ok = isinstance(raw, int | float) and not isinstance(raw, bool) and math.isfinite(raw)
        if ok:
            ok = (raw > low if open_low else raw >= low) and raw <= high
        if not ok:
            bound = f"> {low}" if open_low else f">= {low}"
            if high != math.inf:
                bound += f" and <= {high}"
            self.fail(path, f"must be a number {bound}", raw)
        return float(raw)

    def probability(self, raw: Any, path: str) -> float:
        return self.number(raw, path, 0.0, 1.0)

    def choice(self, raw: Any, options: Sequence[str], path: str) -> str:
        if raw not in options:
            self.fail(path, f"must be one of {list(options)}", raw)
        return str(raw)


def _parse_user_model(v: _Validator, raw: Any) -> UserModel:
    entry = v.mapping(raw, "user_model")
    v.only_keys(entry, {"beta", "alpha", "epsilon", "feature_likelihood"}, "user_model")
    beta = v.number(entry.get("beta", 2.0), "user_model.beta", 0.0)
    alpha = v.number(entry.get("alpha", 0.8), "user_model.alpha", 0.0, 1.0, open_low=True)
    if alpha >= 1:
        v.fail("user_model.alpha", "must lie strictly between 0 and 1", alpha)
    eps = v.number(entry.get("epsilon", 0.1), "user_model.epsilon", 0.0, 0.5, open_low=True)
    if eps >= 0.5:
        v.fail("user_model.epsilon", "must lie strictly between 0 and 0.5", eps)
    likelihood = v.choice(
        entry.get("feature_likelihood", "normalized"),
        ("normalized", "paper"),
        "user_model.feature_likelihood",
    )
    return UserModel(beta, alpha, eps, "paper" if likelihood == "paper" else "normalized")


def _parse_hypotheses(v: _Validator, raw: Any) -> HypothesisSpec:
    entry = v.mapping(raw, "hypotheses")
    v.only_keys(
        entry,
        {"explicit_size", "family_prior_share", "max_depth", "split_probability"},
        "hypotheses",
    )
    return HypothesisSpec(
        v.integer(entry.get("explicit_size", 100), "hypotheses.explicit_size", minimum=2),
        v.probability(entry.get("family_prior_share", 0.5), "hypotheses.family_prior_share"),
        v.integer(entry.get("max_depth", 3), "hypotheses.max_depth", minimum=1),
        v.probability(entry.get("split_probability", 0.5), "hypotheses.split_probability"),
    )


def _parse_effort(v: _Validator, raw: Any) -> EffortSpec:
    entry = v.mapping(raw, "effort")
    v.only_keys(entry, {"correction", "answer"}, "effort")
    correction = v.number(entry.get("correction", 1.0), "effort.correction", 0.0)
    answer_raw = entry.get("answer", 0.5)
    if isinstance(answer_raw, dict):
        v.only_keys(answer_raw, set(QUESTION_KINDS), "effort.answer")
        missing = [k for k in QUESTION_KINDS if k not in answer_raw]
        if missing:
            v.fail(
                "effort.answer",
                f"must give a cost for every kind {list(QUESTION_KINDS)}",
                answer_raw,
            )
        costs = tuple(
            (k, v.number(answer_raw[k], f"effort.answer.{k}", 0.0)) for k in QUESTION_KINDS
        )
    else:
        cost = v.number(answer_raw, "effort.answer", 0.0)
        costs = tuple((k, cost) for k in QUESTION_KINDS)
    return EffortSpec(correction, costs)


def _parse_domains(v: _Validator, raw: Any, path: str) -> tuple[str, ...]:
    items = v.list(raw, path)
    if not items:
        v.fail(path, "must name at least one domain", items)
    shipped = inf.shipped_domain_names()
    out = tuple(v.choice(d, shipped, f"{path}[{i}]") for i, d in enumerate(items))
    if len(set(out)) != len(out):
        v.fail(path, "must not repeat a domain", items)
    return out


def _parse_entries(
    v: _Validator,
    raw: Any,
    path: str,
    known: Mapping[str, _Entry],
    noun: str,
    section: str,
    parse_entry: Callable[[dict[str, Any], str], _Entry],
    name_of: Callable[[_Entry], str],
) -> tuple[_Entry, ...]:
    """A non-empty list of entries, each inline (`parse_entry`) or, where `known` is given, the
    name of one defined in the top-level `section`; no two with the same name."""
    items = v.list(raw, path)
    if not items:
        v.fail(path, f"must hold at least one {noun}", items)
    out: list[_Entry] = []
    for i, item in enumerate(items):
        where = f"{path}[{i}]"
        if isinstance(item, str) and known:
            if item not in known:
                what = noun.split()[-1]
                v.fail(where, f"names no {what} defined in '{section}' ({sorted(known)})", item)
            out.append(known[item])
            continue
        out.append(parse_entry(v.mapping(item, where), where))
    _no_duplicates(v, path, [name_of(e) for e in out])
    return tuple(out)


def _parse_people(
    v: _Validator, raw: Any, path: str, known: Mapping[str, PersonSpec]
) -> tuple[PersonSpec, ...]:
    def person(entry: dict[str, Any], where: str) -> PersonSpec:
        v.only_keys(
            entry,
            {"name", "correction_beta", "skip_correction", "wrong_answer", "dont_know"},
            where,
        )
        beta_raw = entry.get("correction_beta")
        beta = None if beta_raw is None else v.number(beta_raw, f"{where}.correction_beta", 0.0)
        return PersonSpec(
            v.string(entry.get("name"), f"{where}.name"),
            beta,
            v.probability(entry.get("skip_correction", 0.0), f"{where}.skip_correction"),
            v.probability(entry.get("wrong_answer", 0.0), f"{where}.wrong_answer"),
            v.probability(entry.get("dont_know", 0.0), f"{where}.dont_know"),
        )

    return _parse_entries(v, raw, path, known, "person", "people", person, lambda p: p.name)


def _parse_policies(
    v: _Validator, raw: Any, path: str, known: Mapping[str, PolicySpec]
) -> tuple[PolicySpec, ...]:
    def policy(entry: dict[str, Any], where: str) -> PolicySpec:
        v.only_keys(entry, {"name", "threshold", "cost"}, where)
        kind = v.choice(entry.get("name"), inf.POLICY_NAMES, f"{where}.name")
        if "threshold" in entry and kind != "entropy":
            v.fail(f"{where}.threshold", "only the 'entropy' policy takes a threshold", kind)
        if "cost" in entry and kind != "eig":
            v.fail(f"{where}.cost", "only the 'eig' policy takes a cost", kind)
        return PolicySpec(
            kind,
            v.probability(entry.get("threshold", 0.55), f"{where}.threshold"),
            v.number(entry.get("cost", 0.1), f"{where}.cost", 0.0),
        )

    return _parse_entries(v, raw, path, known, "policy", "policies", policy, lambda p: p.label)


def _parse_forms(
    v: _Validator, raw: Any, path: str, known: Mapping[str, AnswerForm]
) -> tuple[AnswerForm, ...]:
    def form(entry: dict[str, Any], where: str) -> AnswerForm:
        v.only_keys(entry, {"name", "parser", "evidence", "typo_rate", "threads"}, where)
        fname = v.string(entry.get("name"), f"{where}.name")
        parser_raw = entry.get("parser")
        if parser_raw is None:
            extra = [k for k in ("evidence", "typo_rate", "threads") if k in entry]
            if extra:
                v.fail(f"{where}.{extra[0]}", "needs a 'parser' (free-text answers)", extra[0])
            return AnswerForm(fname)
        parser: ParserName = (
            "lm"
            if v.choice(parser_raw, ("grounded", "lm"), f"{where}.parser") == "lm"
            else "grounded"
        )
        evidence: EvidenceMode = (
            "top"
            if v.choice(entry.get("evidence", "soft"), ("soft", "top"), f"{where}.evidence")
            == "top"
            else "soft"
        )
        return AnswerForm(
            fname,
            parser,
            evidence,
            v.probability(entry.get("typo_rate", 0.12), f"{where}.typo_rate"),
            v.integer(entry.get("threads", 1), f"{where}.threads", minimum=1),
        )

    return _parse_entries(
        v, raw, path, known, "answer form", "answer_forms", form, lambda f: f.name
    )


def _no_duplicates(v: _Validator, path: str, names: Sequence[str]) -> None:
    for i, n in enumerate(names):
        if names.index(n) != i:
            v.fail(f"{path}[{i}]", "duplicate name", n)
