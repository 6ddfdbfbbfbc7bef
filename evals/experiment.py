"""`clarify experiment`: asking versus not asking, measured over a grid of simulated people.

    python -m evals.experiment --config evals/quick-experiment.json --out runs/quick [--workers N]

The seed paper proposes comparing a robot that asks clarification questions with one that does
not, by task efficiency and error states, and reports no results. This runs that comparison with
simulated people over a grid

    grid x domain x person (noise) x answer form x policy x episode

and writes to the output folder:

- `results.json`: the config, every scenario (true preference, object order), per-cell
  aggregates with 95% confidence intervals, paired differences against `never`, per-step
  belief curves, and every episode step by step (object, placement, correction, question,
  answer text and parse, belief on the truth);
- `results.md`: the tables;
- `belief.png` (belief on the true preference over steps, by policy, one panel per domain, as
  the paper's Figures 6 and 8), `errors.png` (P(wrong placement) by step), `tradeoff.png`
  (corrections against questions per policy), all for the first grid's first person and answer
  form, and `answer-forms-<grid>.png` for every grid with several answer forms;
- `timing.json`: wall-clock time (kept out of `results.json`, which a seed fully determines).

Design choices (documented in evals/RESULTS.md):

- **True preferences.** An explicit domain ships 5-6 trees, too few to draw "many" true
  preferences from. Each episode's hypothesis space is therefore the domain's trees plus random
  trees over its features (seeded), `hypotheses.explicit_size` in all, and the truth is drawn
  uniformly from that space. Random trees always split at the root and split again below with
  `hypotheses.split_probability` per level, on a feature not used above, so different branches
  test different features (hierarchical preferences). On the tree family the truth is drawn from
  the family's own prior (a feature subset by prior, then each leaf's location uniformly) with
  probability `hypotheses.family_prior_share`, else as a random hierarchical tree.
- **Belief on the truth.** Explicit spaces: the posterior mass of every tree that places every
  possible object (the full feature-value pool) where the truth does. The family: the posterior
  of the feature subset the true tree uses (the exact tree's mass is a product over hundreds of
  never-observed leaves, ~0 by construction, and says nothing).
- **Pairing.** Episode i of a domain has the same truth, object order and person noise streams
  under every policy and answer form, so differences between policies are paired.
- **Held-out objects.** Every feature-value combination not among the episode's objects; the
  learned preference is the robot's `best_location` after the episode.
- **Candidate questions.** The robot asks right after the person handled an object. By default
  (`candidates: "after-feedback"`) it follows the product's loop (`dialogue/session.py`): never
  where that object goes or whether it is right where the person just left it, but feature and
  hypothesis questions about it and state questions about the other objects placed so far.
  `candidates: "all"` offers every candidate about the object (`inference.candidate_questions`).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import platform
import sys
import time
import zlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol, TypeVar, overload

import numpy as np

import inference as inf
from inference.belief import Belief, FloatArray
from inference.codec import answer_value_to_json, question_to_json
from inference.compiled import CompiledTrees, IntArray
from inference.domain import Domain, DomainObject, ExplicitSpace, Leaf, Node, Split, Tree
from inference.evidence import Answer, AnswerValue, Question, UserModel
from inference.explicit import ExplicitBelief
from inference.family import FamilyBelief, FamilyStructure
from inference.latent import LocationOf
from inference.policy import Moment, Policy
from inference.questions import QUESTION_KINDS, ScoredQuestion

from .answer_writer import write_answer

_Entry = TypeVar("_Entry")

__all__ = [
    "AnswerForm",
    "ConfigError",
    "ExperimentConfig",
    "GridSpec",
    "PersonSpec",
    "PolicySpec",
    "Scenario",
    "load_config",
    "main",
    "make_scenario",
    "parse_config",
    "run_experiment",
]

EPISODE_METRICS = (
    "corrections",
    "questions",
    "questions_feature",
    "questions_hypothesis",
    "questions_state",
    "questions_location",
    "errors",
    "final_wrong",
    "all_right_after",
    "final_truth_mass",
    "identified",
    "heldout_accuracy",
    "heldout_predictive",
    "effort",
)
RATE_METRICS = frozenset(
    {"final_truth_mass", "identified", "heldout_accuracy", "heldout_predictive"}
)
PAIRED_METRICS = (
    "corrections",
    "questions",
    "errors",
    "effort",
    "heldout_accuracy",
    "final_truth_mass",
)
Z95 = 1.959963984540054
# Seed-sequence streams: one per source of randomness, so asking a question (which draws an
# answer) never shifts the draws of the person's corrections.
STREAM_SCENARIO, STREAM_REACT, STREAM_ANSWER, STREAM_WRITER, STREAM_POLICY = range(5)


class ConfigError(ValueError):
    """An experiment config that does not validate; names the key and the bad value."""


# ---------------------------------------------------------------- the config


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


# ---------------------------------------------------------------- true preferences


def _stable_id(text: str) -> int:
    return zlib.crc32(text.encode("utf-8"))


def _rng(seed: int, *key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


def random_tree(
    domain: Domain, rng: np.random.Generator, max_depth: int, split_probability: float, name: str
) -> Tree:
    """A random tree over the domain's features: the root always splits, lower nodes split with
    `split_probability`, each split on a feature not tested above, with a random subset of the
    feature's values as branches and a default for the rest; leaves are uniform locations."""
    locations = domain.location_ids

    def leaf() -> Leaf:
        return Leaf(locations[int(rng.integers(len(locations)))])

    def node(used: tuple[str, ...], depth: int) -> Node:
        free = [f for f in domain.features if f.name not in used]
        if not free or depth >= max_depth or (depth > 0 and rng.random() >= split_probability):
            return leaf()
        feature = free[int(rng.integers(len(free)))]
        k = int(rng.integers(1, len(feature.values) + 1))
        chosen = sorted(rng.choice(len(feature.values), size=k, replace=False).tolist())
        below = (*used, feature.name)
        branches = tuple((feature.values[j], node(below, depth + 1)) for j in chosen)
        default = node(below, depth + 1) if k < len(feature.values) else leaf()
        return Split(feature.name, branches, default)

    return Tree(name, node((), 0))


def prior_tree(domain: Domain, rng: np.random.Generator, name: str) -> Tree:
    """A tree drawn from the tree family's prior: a subset, then each leaf's location uniformly."""
    s = FamilyStructure(domain)
    p = np.exp(s.log_prior_subsets)
    subset = s.subsets[int(rng.choice(len(s.subsets), p=p / p.sum()))]
    features = [domain.features[f] for f in subset]
    locations = domain.location_ids

    def node(depth: int) -> Node:
        if depth == len(features):
            return Leaf(locations[int(rng.integers(len(locations)))])
        branches = tuple((value, node(depth + 1)) for value in features[depth].values)
        return Split(features[depth].name, branches, branches[0][1])

    return Tree(name, node(0))


def tree_depth(node: Node) -> int:
    if isinstance(node, Leaf):
        return 0
    return 1 + max(tree_depth(c) for c in (*(c for _, c in node.branches), node.default))


@dataclass(frozen=True, slots=True)
class Scenario:
    """One episode's world: the domain (its objects), the truth, the order, the held-out pool."""

    domain: Domain
    truth: Tree
    source: Literal["domain", "random", "family-prior"]
    order: tuple[str, ...]
    heldout: tuple[DomainObject, ...]
    truth_features: frozenset[str]
    hierarchical: bool
    # explicit spaces: which trees place every object as the truth does; the family: the index
    # of the truth's feature subset (-1 when the family cannot represent it).
    equivalent: tuple[bool, ...] = ()
    subset_index: int = -1
    # Shared by every policy's belief of this episode: compiled trees (and their per-object
    # cache) or the family's structure, and the held-out objects' locations under each tree.
    compiled: CompiledTrees | None = field(default=None, compare=False, repr=False)
    structure: FamilyStructure | None = field(default=None, compare=False, repr=False)
    heldout_locations: IntArray | None = field(default=None, compare=False, repr=False)

    def initial_belief(self, user_model: UserModel) -> Belief:
        if self.compiled is not None:
            return ExplicitBelief(self.domain, user_model, self.compiled)
        return FamilyBelief(self.domain, user_model, self.structure)

    def heldout_table(self, belief: Belief) -> FloatArray:
        """P(location | object) for every held-out object, rows in `heldout` order."""
        if isinstance(belief, ExplicitBelief) and self.heldout_locations is not None:
            n_locations = len(self.domain.locations)
            onehot = self.heldout_locations[:, :, None] == np.arange(n_locations)
            return np.asarray(
                np.einsum("otl,t->ol", onehot, belief.posterior_array), dtype=np.float64
            )
        return location_table(belief, self.heldout)

    def truth_mass(self, belief: Belief) -> float:
        if isinstance(belief, ExplicitBelief):
            mask = np.asarray(self.equivalent, dtype=bool)
            return float(belief.posterior_array[mask].sum())
        if isinstance(belief, FamilyBelief):
            if self.subset_index < 0:
                return 0.0
            return float(belief.subset_posterior_array[self.subset_index])
        raise TypeError(f"unknown belief type {type(belief).__name__}")

    def identified(self, belief: Belief) -> bool:
        """Whether the most probable hypothesis (explicit) or subset (family) is the truth's."""
        if isinstance(belief, ExplicitBelief):
            return bool(self.equivalent[int(np.argmax(belief.posterior_array))])
        if isinstance(belief, FamilyBelief):
            return int(np.argmax(belief.subset_posterior_array)) == self.subset_index
        raise TypeError(f"unknown belief type {type(belief).__name__}")

    def to_json(self, episode: int) -> dict[str, Any]:
        hyp = self.domain.hypotheses
        return {
            "episode": episode,
            "truth": {
                "name": self.truth.name,
                "source": self.source,
                "hierarchical": self.hierarchical,
                "depth": tree_depth(self.truth.root),
                "features": sorted(self.truth_features),
                "tree": self.truth.to_json(),
            },
            "hypotheses": len(hyp.trees) if isinstance(hyp, ExplicitSpace) else "all-trees",
            "equivalent_hypotheses": sum(self.equivalent) if self.equivalent else None,
            "objects": list(self.order),
            "heldout_objects": len(self.heldout),
        }


def make_scenario(
    base: Domain,
    spec: HypothesisSpec,
    seed: int,
    episode: int,
    objects_per_episode: int | None = None,
) -> Scenario:
    """The world of episode `episode` of `base`: the same for every policy and answer form."""
    rng = _rng(seed, STREAM_SCENARIO, _stable_id(base.name), episode, objects_per_episode or 0)
    pool = list(base.all_objects())
    if objects_per_episode is None:
        objects = list(base.objects)
    else:
        if objects_per_episode > len(pool):
            raise ConfigError(
                f"objects_per_episode {objects_per_episode} exceeds the {len(pool)} distinct "
                f"objects of domain {base.name!r}"
            )
        picks = rng.choice(len(pool), size=objects_per_episode, replace=False)
        objects = [pool[int(i)] for i in sorted(picks.tolist())]
    order = tuple(objects[int(i)].name for i in rng.permutation(len(objects)))
    seen = {o.features for o in objects}
    heldout = tuple(o for o in pool if o.features not in seen)
    if isinstance(base.hypotheses, ExplicitSpace):
        shipped = base.hypotheses.trees
        n_random = max(0, spec.explicit_size - len(shipped))
        randoms = tuple(
            random_tree(base, rng, spec.max_depth, spec.split_probability, f"random-{i:03d}")
            for i in range(n_random)
        )
        trees = tuple(Tree(t.name, t.root) for t in shipped) + randoms  # uniform prior
        pick = int(rng.integers(len(trees)))
        truth = trees[pick]
        source: Literal["domain", "random", "family-prior"] = (
            "domain" if pick < len(shipped) else "random"
        )
        domain = Domain(
            base.name,
            base.features,
            base.locations,
            tuple(objects),
            ExplicitSpace(trees),
            base.location_groups,
            base.description,
            base.source,
        )
        built = CompiledTrees(domain, trees)
        equal = np.ones(len(trees), dtype=bool)
        for obj in pool:
            locs = built.evaluate(obj)[0]
            equal &= locs == locs[pick]
        equivalent = tuple(bool(x) for x in equal)
        subset_index = -1
        compiled: CompiledTrees | None = built
        structure = None
        heldout_locations: IntArray | None = (
            np.stack([built.evaluate(o)[0] for o in heldout])
            if heldout
            else np.zeros((0, len(trees)), dtype=np.int64)
        )
    else:
        if rng.random() < spec.family_prior_share:
            truth, source = prior_tree(base, rng, "family-prior"), "family-prior"
        else:
            truth = random_tree(base, rng, spec.max_depth, spec.split_probability, "random")
            source = "random"
        domain = Domain(
            base.name,
            base.features,
            base.locations,
            tuple(objects),
            base.hypotheses,
            base.location_groups,
            base.description,
            base.source,
        )
        equivalent = ()
        used = frozenset().union(*(truth.relevant_features(o) for o in pool))
        structure = FamilyStructure(domain)
        compiled = None
        heldout_locations = None
        names = domain.feature_names
        subsets = [frozenset(names[f] for f in s) for s in structure.subsets]
        subset_index = subsets.index(used) if used in subsets else -1
    per_object = {truth.relevant_features(o) for o in pool}
    used_all = frozenset().union(*per_object)
    return Scenario(
        domain,
        truth,
        source,
        order,
        heldout,
        used_all,
        len(per_object) > 1,
        equivalent,
        subset_index,
        compiled,
        structure,
        heldout_locations,
    )


# ---------------------------------------------------------------- one episode


class _LazyRanking(Sequence[ScoredQuestion]):
    """The ranked candidate questions, computed only when a policy looks at them."""

    def __init__(self, belief: Belief, questions: Sequence[Question]) -> None:
        self._belief = belief
        self._questions = questions
        self._ranked: list[ScoredQuestion] | None = None

    @property
    def ranked(self) -> list[ScoredQuestion]:
        if self._ranked is None:
            self._ranked = inf.rank_questions(self._belief, self._questions)
        return self._ranked

    @property
    def computed(self) -> bool:
        return self._ranked is not None

    @overload
    def __getitem__(self, index: int) -> ScoredQuestion: ...

    @overload
    def __getitem__(self, index: slice) -> Sequence[ScoredQuestion]: ...

    def __getitem__(self, index: int | slice) -> ScoredQuestion | Sequence[ScoredQuestion]:
        return self.ranked[index]

    def __len__(self) -> int:
        return len(self.ranked)


class _Reader(Protocol):
    """Turns a person's intended answer into the evidence the robot receives."""

    def __call__(
        self, domain: Domain, question: Question, intended: Answer, rng: np.random.Generator
    ) -> tuple[Answer, dict[str, Any]]: ...


def structured_reader(
    domain: Domain, question: Question, intended: Answer, rng: np.random.Generator
) -> tuple[Answer, dict[str, Any]]:
    return intended, {}


def make_text_reader(form: AnswerForm) -> _Reader:
    """Free text: the answer writer phrases the intended answer, the project's parser reads it."""
    from dialogue.parsing import (
        AnswerParser,
        GroundedParser,
        LMParser,
        ParseContext,
        asked_for,
        to_answer,
    )

    parser: AnswerParser
    if form.parser == "lm":
        from dialogue.model.transformers_backend import load_model

        parser = LMParser(load_model(threads=form.threads))
    else:
        parser = GroundedParser()

    def read(
        domain: Domain, question: Question, intended: Answer, rng: np.random.Generator
    ) -> tuple[Answer, dict[str, Any]]:
        written = write_answer(domain, question, intended.value, rng, typo_rate=form.typo_rate)
        obj = domain.object(question.object)
        asked = asked_for(question, domain, question_text(domain, question))
        parsed = parser.parse(written.text, asked, ParseContext.from_domain(domain, obj))
        soft = to_answer(parsed, question)
        answer = soft if form.evidence == "soft" else Answer(question, soft.value)
        log = {
            "text": written.text,
            "style": written.style,
            "parsed": answer_value_to_json(soft.value),
            "parse_ok": _same_reading(intended.value, soft.value),
            "soft": [[answer_value_to_json(val), round(p, 5)] for val, p in soft.soft],
        }
        return answer, log

    return read


def candidate_set(
    domain: Domain,
    name: str,
    order: Sequence[str],
    kinds: Sequence[str],
    rule: CandidateRule,
    placements: Mapping[str, str],
) -> list[Question]:
    """The questions the robot may ask right after the person handled `name`.

    'all': every candidate of `kinds` about `name` (`inference.candidate_questions`).
    'after-feedback': the product's rule, `inference.follow_up_questions` (which the service's
    sessions and the simulator use too).
    """
    if rule == "all":
        return inf.candidate_questions(domain, name, order, kinds)
    return inf.follow_up_questions(domain, name, order, placements, kinds)


def location_table(belief: Belief, objects: Sequence[DomainObject]) -> FloatArray:
    """P(location | object) for many objects, rows in `objects` order.

    Equal to `belief.predict(LocationOf(obj))` row by row. For a tree-family belief coupled by
    hypothesis answers, per-object prediction recomputes every leaf's mixture for every subset;
    here each (subset, leaf) distribution is computed once and shared by the objects in it.
    """
    if not isinstance(belief, FamilyBelief) or not belief.coupled or not objects:
        return (
            np.stack([belief.predict(LocationOf(o)) for o in objects])
            if objects
            else (np.zeros((0, len(belief.domain.locations))))
        )
    s = belief.structure
    post = belief.subset_posterior_array
    cache: dict[tuple[int, int], FloatArray] = {}
    rows = []
    for obj in objects:
        total = np.zeros(s.n_locations)
        for k, leaf in enumerate(s.leaves_of(obj)):
            key = (k, int(leaf))
            if key not in cache:
                cache[key] = belief._leaf_distribution(k, int(leaf))
            total += post[k] * cache[key]
        rows.append(total)
    return np.stack(rows)


def question_text(domain: Domain, question: Question) -> str:
    """The yes/no question as the person hears it ('' for the other kinds: the parser needs no
    wording for them). Hypothesis targets may be location groups ('top rack'), not just ids."""
    labels = {loc.id: loc.label for loc in domain.locations}
    if isinstance(question, inf.StateQuestion):
        return f"Is the {question.object} in the right place at the {labels[question.location]}?"
    if isinstance(question, inf.HypothesisQuestion):
        condition = " ".join(value for _, value in question.condition)
        target = labels.get(question.target, question.target)
        return f"Do {condition} items go to the {target}?"
    return ""


def _same_reading(intended: AnswerValue | None, parsed: AnswerValue | None) -> bool:
    """A parse is right when it reads the intended value; 'unsure' and unclear both say nothing."""
    blank = (None, "unsure")
    if intended in blank or parsed in blank:
        return intended in blank and parsed in blank
    return intended == parsed


def run_one(
    scenario: Scenario,
    person_spec: PersonSpec,
    policy_spec: PolicySpec,
    reader: _Reader,
    config: ExperimentConfig,
    episode: int,
    question_kinds: Sequence[str] = QUESTION_KINDS,
    candidates: CandidateRule = "after-feedback",
) -> dict[str, Any]:
    """One pass over the scenario's objects; returns the episode's record (steps and metrics)."""
    domain, truth = scenario.domain, scenario.truth
    person = person_spec.person(truth)
    policy = policy_spec.policy()
    pid = _stable_id(person_spec.name)
    did = _stable_id(domain.name)
    react_rng = _rng(config.seed, STREAM_REACT, did, episode, pid)
    answer_rng = _rng(config.seed, STREAM_ANSWER, did, episode, pid)
    writer_rng = _rng(config.seed, STREAM_WRITER, did, episode, pid)
    policy_rng = _rng(config.seed, STREAM_POLICY, did, episode, pid)
    belief = scenario.initial_belief(config.user_model)
    prior_mass = scenario.truth_mass(belief)
    steps: list[dict[str, Any]] = []
    placements: dict[str, str] = {}
    counts = dict.fromkeys(QUESTION_KINDS, 0)
    corrections = errors = final_wrong = last_wrong = parse_errors = dropped = 0
    effort = 0.0
    for t, name in enumerate(scenario.order, 1):
        obj = domain.object(name)
        wanted = truth.location_of(obj)
        robot = belief.best_location(obj)
        reaction = person.react(domain, obj, robot, react_rng)
        belief = belief.observe(reaction)
        corrected = isinstance(reaction, inf.Correction)
        moment: Moment = "correction" if corrected else "acceptance"
        final = reaction.human if isinstance(reaction, inf.Correction) else robot
        if corrected:
            corrections += 1
            effort += config.effort.correction
        if robot != wanted:
            errors += 1
            last_wrong = t
        if final != wanted:
            final_wrong += 1
        placements[name] = final
        ranked = _LazyRanking(
            belief,
            candidate_set(domain, name, scenario.order, question_kinds, candidates, placements),
        )
        question = policy.choose(belief, ranked, moment, policy_rng)
        step: dict[str, Any] = {
            "object": name,
            "wanted": wanted,
            "robot": robot,
            "final": final,
            "corrected": corrected,
        }
        if question is not None:
            gain = next((s.gain for s in ranked if s.question == question), None)
            intended = person.answer(domain, question, answer_rng)
            answer, log = reader(domain, question, intended, writer_rng)
            try:
                belief = belief.observe(answer)
            except OverflowError:
                # The family engine keeps coupled answers as an exact mixture with a size cap;
                # past it the robot has to drop the answer. Counted, never silent.
                dropped += 1
                log = {**log, "dropped": True}
            counts[question.kind] += 1
            effort += config.effort.answer_cost(question.kind)
            if log and not log["parse_ok"]:
                parse_errors += 1
            step["question"] = question_to_json(question)
            step["gain"] = None if gain is None else round(gain, 6)
            step["answer"] = {
                "intended": answer_value_to_json(intended.value),
                "truthful": answer_value_to_json(person.truthful_value(domain, question)),
                **log,
            }
        step["entropy"] = round(belief.normalized_entropy(), 6)
        step["truth_mass"] = round(scenario.truth_mass(belief), 6)
        steps.append(step)
    correct = 0
    predictive = 0.0
    ids = domain.location_ids
    table = scenario.heldout_table(belief)
    for obj, p in zip(scenario.heldout, table, strict=True):
        index = ids.index(truth.location_of(obj))
        # Belief.best_location's rule: the first location within 1e-12 of the best.
        correct += int(np.flatnonzero(p >= p.max() - 1e-12)[0]) == index
        predictive += float(p[index])
    n_heldout = max(len(scenario.heldout), 1)
    questions = sum(counts.values())
    metrics: dict[str, Any] = {
        "corrections": corrections,
        "questions": questions,
        **{f"questions_{k}": counts[k] for k in QUESTION_KINDS},
        "errors": errors,
        "final_wrong": final_wrong,
        "all_right_after": last_wrong,
        "final_truth_mass": round(scenario.truth_mass(belief), 6),
        "identified": int(scenario.identified(belief)),
        "heldout_accuracy": round(correct / n_heldout, 6),
        "heldout_predictive": round(predictive / n_heldout, 6),
        "effort": round(effort, 6),
        "parse_errors": parse_errors,
        "dropped_answers": dropped,
    }
    return {
        "episode": episode,
        "prior_truth_mass": round(prior_mass, 6),
        "steps": steps,
        "metrics": metrics,
    }


# ---------------------------------------------------------------- the grid


@dataclass(frozen=True, slots=True)
class _Task:
    grid: int
    domain: str
    person: int
    form: int


def _run_task(config: ExperimentConfig, task: _Task) -> tuple[_Task, list[dict[str, Any]], float]:
    start = time.perf_counter()
    grid = config.grids[task.grid]
    person = grid.people[task.person]
    form = grid.answer_forms[task.form]
    reader: _Reader = make_text_reader(form) if form.free_text else structured_reader
    base = inf.load_domain(task.domain)
    records = []
    for episode in range(grid.episodes):
        scenario = make_scenario(
            base, config.hypotheses, config.seed, episode, grid.objects_per_episode
        )
        for policy in grid.policies:
            record = run_one(
                scenario,
                person,
                policy,
                reader,
                config,
                episode,
                grid.question_kinds,
                grid.candidates,
            )
            records.append(
                {
                    "grid": grid.name,
                    "domain": task.domain,
                    "person": person.name,
                    "answer_form": form.name,
                    "policy": policy.label,
                    **record,
                }
            )
    return task, records, time.perf_counter() - start


def _run_task_star(
    args: tuple[ExperimentConfig, _Task],
) -> tuple[_Task, list[dict[str, Any]], float]:
    return _run_task(*args)


def tasks_of(config: ExperimentConfig) -> list[_Task]:
    return [
        _Task(g, d, p, f)
        for g, grid in enumerate(config.grids)
        for d in grid.domains
        for p in range(len(grid.people))
        for f in range(len(grid.answer_forms))
    ]


def run_experiment(
    config: ExperimentConfig,
    workers: int = 1,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run every cell of every grid; the result depends on the config (and its seed) only."""
    tasks = tasks_of(config)
    results: dict[_Task, list[dict[str, Any]]] = {}
    timings: dict[_Task, float] = {}

    def done(task: _Task, records: list[dict[str, Any]], seconds: float) -> None:
        results[task] = records
        timings[task] = seconds
        if progress is not None:
            grid = config.grids[task.grid]
            progress(
                f"[{len(results)}/{len(tasks)}] {grid.name} {task.domain} "
                f"{grid.people[task.person].name} {grid.answer_forms[task.form].name}: "
                f"{len(records)} episodes in {seconds:.1f} s"
            )

    if workers <= 1:
        for task in tasks:
            done(*_run_task(config, task))
    else:
        context = multiprocessing.get_context("spawn")
        with context.Pool(workers) as pool:
            for item in pool.imap_unordered(_run_task_star, [(config, t) for t in tasks]):
                done(*item)
    episodes = [r for t in tasks for r in results[t]]
    scenarios: dict[str, list[dict[str, Any]]] = {}
    for grid in config.grids:
        for name in grid.domains:
            base = inf.load_domain(name)
            listed = scenarios.setdefault(_scenario_key(name, grid.objects_per_episode), [])
            for episode in range(len(listed), grid.episodes):
                scenario = make_scenario(
                    base, config.hypotheses, config.seed, episode, grid.objects_per_episode
                )
                listed.append(scenario.to_json(episode))
    return {
        "cells": aggregate(config, episodes, scenarios),
        "scenarios": scenarios,
        "episodes": episodes,
        "task_seconds": {
            f"{config.grids[t.grid].name}/{t.domain}/{config.grids[t.grid].people[t.person].name}/"
            f"{config.grids[t.grid].answer_forms[t.form].name}": round(s, 2)
            for t, s in timings.items()
        },
    }


def _scenario_key(domain: str, objects_per_episode: int | None) -> str:
    return domain if objects_per_episode is None else f"{domain}/{objects_per_episode}-objects"


# ---------------------------------------------------------------- statistics


def mean_ci(
    values: Sequence[float], low: float = -math.inf, high: float = math.inf
) -> dict[str, float | None]:
    """Mean, sample standard deviation and the normal 95% interval mean +- 1.96 sd / sqrt(n),
    truncated to the metric's range [low, high] (a rate cannot exceed 1)."""
    x = np.asarray(values, dtype=np.float64)
    n = len(x)
    if n == 0:
        return {"mean": None, "sd": None, "lo": None, "hi": None, "n": 0}
    mean = float(x.mean())
    sd = float(x.std(ddof=1)) if n > 1 else 0.0
    half = Z95 * sd / math.sqrt(n)
    return {
        "mean": round(mean, 6),
        "sd": round(sd, 6),
        "lo": round(max(low, mean - half), 6),
        "hi": round(min(high, mean + half), 6),
        "n": n,
    }


def proportion_ci(successes: int, trials: int) -> dict[str, float | None]:
    """Wilson 95% interval for a pooled proportion (parse accuracy over all answers)."""
    if trials == 0:
        return {"mean": None, "lo": None, "hi": None, "n": 0}
    p = successes / trials
    z2 = Z95 * Z95
    centre = (p + z2 / (2 * trials)) / (1 + z2 / trials)
    half = Z95 * math.sqrt(p * (1 - p) / trials + z2 / (4 * trials * trials)) / (1 + z2 / trials)
    return {
        "mean": round(p, 6),
        "lo": round(max(0.0, centre - half), 6),
        "hi": round(min(1.0, centre + half), 6),
        "n": trials,
    }


def aggregate(
    config: ExperimentConfig,
    episodes: Sequence[dict[str, Any]],
    scenarios: Mapping[str, Sequence[dict[str, Any]]],
) -> list[dict[str, Any]]:
    """Per-cell means with intervals, belief curves, parse accuracy, paired differences."""
    by_cell: dict[tuple[str, str, str, str, str], list[dict[str, Any]]] = {}
    for record in episodes:
        key = (
            record["grid"],
            record["domain"],
            record["person"],
            record["answer_form"],
            record["policy"],
        )
        by_cell.setdefault(key, []).append(record)
    cells = []
    for grid in config.grids:
        for domain in grid.domains:
            skey = _scenario_key(domain, grid.objects_per_episode)
            truth_info = [s["truth"] for s in scenarios[skey][: grid.episodes]]
            for person in grid.people:
                for form in grid.answer_forms:
                    base_key = (grid.name, domain, person.name, form.name)
                    never = by_cell.get((*base_key, "never"))
                    for policy in grid.policies:
                        records = by_cell[(*base_key, policy.label)]
                        cell = _cell(base_key, policy.label, records, never, truth_info, form)
                        if len(grid.answer_forms) > 1:
                            # Same episodes, same policy, another answer form: paired.
                            cell["minus_form"] = {
                                other.name: _paired(
                                    records,
                                    by_cell[
                                        (grid.name, domain, person.name, other.name, policy.label)
                                    ],
                                )
                                for other in grid.answer_forms
                                if other.name != form.name
                            }
                        cells.append(cell)
    return cells


def _paired(
    records: Sequence[dict[str, Any]], base_records: Sequence[dict[str, Any]]
) -> dict[str, dict[str, float | None]]:
    """Mean [95% CI] of the per-episode difference `records - base_records` (same episodes)."""
    base = {r["episode"]: r for r in base_records}
    return {
        m: mean_ci(
            [
                float(r["metrics"][m]) - float(base[r["episode"]]["metrics"][m])
                for r in records
                if r["episode"] in base
            ]
        )
        for m in PAIRED_METRICS
    }


def _metric_ci(records: Sequence[dict[str, Any]], metric: str) -> dict[str, float | None]:
    values = [float(r["metrics"][metric]) for r in records]
    if metric in RATE_METRICS:
        return mean_ci(values, 0.0, 1.0)
    return mean_ci(values, 0.0)


def _cell(
    base_key: tuple[str, str, str, str],
    label: str,
    records: Sequence[dict[str, Any]],
    never: Sequence[dict[str, Any]] | None,
    truth_info: Sequence[dict[str, Any]],
    form: AnswerForm,
) -> dict[str, Any]:
    grid, domain, person, form_name = base_key
    metrics = {m: _metric_ci(records, m) for m in EPISODE_METRICS}
    n_steps = max(len(r["steps"]) for r in records)
    curve = []
    for t in range(n_steps + 1):
        values = [
            r["prior_truth_mass"] if t == 0 else r["steps"][t - 1]["truth_mass"]
            for r in records
            if t <= len(r["steps"])
        ]
        curve.append(mean_ci(values, 0.0, 1.0))
    wrong_curve = [
        mean_ci(
            [
                float(r["steps"][t]["robot"] != r["steps"][t]["wanted"])
                for r in records
                if t < len(r["steps"])
            ],
            0.0,
            1.0,
        )
        for t in range(n_steps)
    ]
    cell: dict[str, Any] = {
        "grid": grid,
        "domain": domain,
        "person": person,
        "answer_form": form_name,
        "policy": label,
        "episodes": len(records),
        "metrics": metrics,
        "truth_mass_by_step": curve,
        "wrong_placement_by_step": wrong_curve,
    }
    # Slices by the kind of true preference: hierarchical or flat, and where it came from.
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in records:
        info = truth_info[r["episode"]]
        groups.setdefault("hierarchical" if info["hierarchical"] else "flat", []).append(r)
        groups.setdefault(f"source:{info['source']}", []).append(r)
    cell["by_truth_kind"] = {
        kind: {
            "episodes": len(chosen),
            **{
                m: _metric_ci(chosen, m)
                for m in ("corrections", "questions", "heldout_accuracy", "final_truth_mass")
            },
        }
        for kind, chosen in sorted(groups.items())
    }
    if form.free_text:
        answers = sum(r["metrics"]["questions"] for r in records)
        wrong = sum(r["metrics"]["parse_errors"] for r in records)
        cell["parse_accuracy"] = proportion_ci(answers - wrong, answers)
    if never is not None and label != "never":
        paired = _paired(records, never)
        cell["minus_never"] = paired
        saved = paired["corrections"]["mean"]
        asked = metrics["questions"]["mean"]
        # The answer cost (in corrections) at which asking breaks even on effort.
        cell["break_even_answer_cost"] = (
            round(-saved / asked, 4) if saved is not None and asked else None
        )
    return cell


# ---------------------------------------------------------------- reports


def _fmt(stat: Mapping[str, Any], digits: int = 2, percent: bool = False) -> str:
    if not stat or not stat.get("n") or stat.get("mean") is None:
        return "-"
    if percent:
        return f"{stat['mean']:.1%} [{stat['lo']:.1%}, {stat['hi']:.1%}]"
    return f"{stat['mean']:.{digits}f} [{stat['lo']:.{digits}f}, {stat['hi']:.{digits}f}]"


UNSIMULATED = """\
## What this cannot measure

The paper's user-study metrics cannot be simulated: **task completion time** (how long a person
takes to correct, to read and answer a question, to notice a wrong placement) and **user
feedback** (whether questions annoy or reassure). "Effort" here is a configurable cost per
correction and per answer, not a measurement. A user study would need, per step, what
`results.json` logs for the simulation - the object, the robot's placement, the person's final
placement, whether it was a correction, the question and its expected information gain, the
answer (text, parse, probabilities) and the belief on the true preference - plus what only a
study has: timestamps of each placement, correction, question and answer; answer latency;
ratings (e.g. NASA-TLX, a usability scale) and free comments after the session; and the
participant's own statement of their preference, to score the learned one against.
"""


def summary_tables(
    cells: Sequence[dict[str, Any]], grid: GridSpec, person: str, form: str
) -> list[str]:
    """Policy x domain tables (corrections, questions, held-out accuracy) for one grid slice."""
    chosen = {
        (c["policy"], c["domain"]): c
        for c in cells
        if c["grid"] == grid.name and c["person"] == person and c["answer_form"] == form
    }
    lines: list[str] = []
    for title, metric, percent in (
        ("Corrections per episode", "corrections", False),
        ("Questions per episode", "questions", False),
        ("Accuracy on held-out objects", "heldout_accuracy", True),
    ):
        lines += [
            f"**{title}** (grid `{grid.name}`, person `{person}`, answers `{form}`)",
            "",
            "| policy | " + " | ".join(grid.domains) + " |",
            "|---|" + "---|" * len(grid.domains),
        ]
        for policy in grid.policies:
            row = [
                _fmt(chosen[(policy.label, d)]["metrics"][metric], percent=percent)
                for d in grid.domains
            ]
            lines.append(f"| {policy.label} | " + " | ".join(row) + " |")
        lines.append("")
    return lines


def _form_comparison(
    chosen: Sequence[dict[str, Any]], grid: GridSpec, form: AnswerForm
) -> list[str]:
    """Paired per-episode differences of this answer form against the grid's other forms."""
    others = [f.name for f in grid.answer_forms if f.name != form.name]
    header = ["domain", "policy"] + [
        f"{what} vs {o}" for o in others for what in ("d corr", "d truth", "d held-out")
    ]
    lines = [
        f"**`{form.name}` minus the other answer forms** (paired by episode)",
        "",
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
    ]
    for c in chosen:
        if c["policy"] == "never":
            continue
        row = [c["domain"], c["policy"]]
        for o in others:
            d = c["minus_form"][o]
            row += [
                _fmt(d["corrections"]),
                _fmt(d["final_truth_mass"]),
                _fmt(d["heldout_accuracy"], 3),
            ]
        lines.append("| " + " | ".join(row) + " |")
    return [*lines, ""]


def write_markdown(config: ExperimentConfig, cells: Sequence[dict[str, Any]], path: Path) -> None:
    lines = [
        f"# Experiment `{config.name}`",
        "",
        config.description or "",
        "",
        f"Seed {config.seed}. Each cell: mean [95% CI] over its episodes (normal interval, "
        "mean +- 1.96 sd/sqrt(n)). *corr*: corrections per episode; *q*: questions per episode; "
        "*err*: wrong placements before correction (error states); *right after*: the step "
        "after which every placement was right; *truth*: final posterior mass on the true "
        "preference (explicit spaces) or on its feature set (tree family); *held-out*: accuracy "
        "of the learned preference on objects never seen in the episode; *effort*: "
        f"{config.effort.correction:g} per correction + "
        + ", ".join(f"{c:g} per {k} answer" for k, c in config.effort.answer)
        + "; *d corr*: paired difference in corrections against `never`; *break-even*: the "
        "cost of one answer, in corrections, at which asking saves as much effort as it costs "
        "(corrections saved / questions asked).",
        "",
    ]
    for grid in config.grids:
        for person in grid.people:
            for form in grid.answer_forms:
                chosen = [
                    c
                    for c in cells
                    if c["grid"] == grid.name
                    and c["person"] == person.name
                    and c["answer_form"] == form.name
                ]
                lines += [
                    f"## Grid `{grid.name}`, person `{person.name}`, answers `{form.name}`",
                    "",
                    f"{grid.episodes} episodes per cell. Person: "
                    + ", ".join(f"{k} {v}" for k, v in person.to_json().items() if k != "name")
                    + f". Answers: {json.dumps(form.to_json())}. Objects per episode: "
                    + (
                        "the domain's own"
                        if grid.objects_per_episode is None
                        else f"{grid.objects_per_episode} drawn from the feature-value pool"
                    )
                    + f". Question kinds: {', '.join(grid.question_kinds)}"
                    + f" (candidates: {grid.candidates}).",
                    "",
                    *summary_tables(cells, grid, person.name, form.name),
                    "**All metrics**",
                    "",
                ]
                header = [
                    "domain",
                    "policy",
                    "corr",
                    "q",
                    "err",
                    "right after",
                    "truth",
                    "held-out",
                    "effort",
                    "d corr",
                    "break-even",
                ]
                if form.free_text:
                    header.append("parse acc")
                lines.append("| " + " | ".join(header) + " |")
                lines.append("|" + "---|" * len(header))
                for c in chosen:
                    m = c["metrics"]
                    row = [
                        c["domain"],
                        c["policy"],
                        _fmt(m["corrections"]),
                        _fmt(m["questions"]),
                        _fmt(m["errors"]),
                        _fmt(m["all_right_after"]),
                        _fmt(m["final_truth_mass"]),
                        _fmt(m["heldout_accuracy"], percent=True),
                        _fmt(m["effort"]),
                        _fmt(c.get("minus_never", {}).get("corrections", {})),
                        "-"
                        if c.get("break_even_answer_cost") is None
                        else f"{c['break_even_answer_cost']:.2f}",
                    ]
                    if form.free_text:
                        row.append(_fmt(c["parse_accuracy"], percent=True))
                    lines.append("| " + " | ".join(row) + " |")
                lines.append("")
                if form.free_text and len(grid.answer_forms) > 1:
                    lines += _form_comparison(chosen, grid, form)
    lines += [
        "## Questions by kind",
        "",
        "| grid | domain | person | answers | policy | feature | hypothesis | state | location |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for c in cells:
        m = c["metrics"]
        lines.append(
            f"| {c['grid']} | {c['domain']} | {c['person']} | {c['answer_form']} | "
            f"{c['policy']} | "
            + " | ".join(f"{m[f'questions_{k}']['mean']:.2f}" for k in QUESTION_KINDS)
            + " |"
        )
    lines += ["", UNSIMULATED]
    path.write_text("\n".join(lines).rstrip() + "\n", encoding="utf-8")


STYLES = ("-", "--", "-.", ":")


def write_plots(config: ExperimentConfig, cells: Sequence[dict[str, Any]], out: Path) -> list[str]:
    """belief.png and tradeoff.png for the first grid's first person and answer form."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid = config.grids[0]
    person, form = grid.people[0].name, grid.answer_forms[0].name
    chosen = [
        c
        for c in cells
        if c["grid"] == grid.name and c["person"] == person and c["answer_form"] == form
    ]
    domains = list(grid.domains)
    colours = plt.get_cmap("tab10")
    labels = [p.label for p in grid.policies]
    written = []

    fig, axes = plt.subplots(1, len(domains), figsize=(4.2 * len(domains), 3.6), squeeze=False)
    for ax, domain in zip(axes[0], domains, strict=True):
        for i, label in enumerate(labels):
            cell = next(c for c in chosen if c["domain"] == domain and c["policy"] == label)
            curve = cell["truth_mass_by_step"]
            steps = np.arange(len(curve))
            mean = np.asarray([s["mean"] for s in curve])
            ax.plot(steps, mean, label=label, color=colours(i % 10), lw=1.6, ls=STYLES[i % 4])
            ax.fill_between(
                steps,
                [s["lo"] for s in curve],
                [s["hi"] for s in curve],
                color=colours(i % 10),
                alpha=0.12,
                lw=0,
            )
        family = "all-trees" in domain
        ax.set_title(domain)
        ax.set_xlabel("objects placed")
        ax.set_ylabel("P(true feature set)" if family else "P(true preference)")
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7, loc="upper left")
    fig.suptitle(f"Belief on the true preference by policy ({person}, {form} answers)")
    fig.tight_layout()
    fig.savefig(out / "belief.png", dpi=120)
    plt.close(fig)
    written.append("belief.png")

    fig, axes = plt.subplots(1, len(domains), figsize=(4.2 * len(domains), 3.6), squeeze=False)
    for ax, domain in zip(axes[0], domains, strict=True):
        for i, label in enumerate(labels):
            cell = next(c for c in chosen if c["domain"] == domain and c["policy"] == label)
            q, corr = cell["metrics"]["questions"], cell["metrics"]["corrections"]
            ax.errorbar(
                q["mean"],
                corr["mean"],
                xerr=[[q["mean"] - q["lo"]], [q["hi"] - q["mean"]]],
                yerr=[[corr["mean"] - corr["lo"]], [corr["hi"] - corr["mean"]]],
                fmt="o",
                color=colours(i % 10),
                label=label,
                capsize=2,
            )
        ax.set_title(domain)
        ax.set_xlabel("questions per episode")
        ax.set_ylabel("corrections per episode")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.suptitle(f"Corrections against questions ({person}, {form} answers)")
    fig.tight_layout()
    fig.savefig(out / "tradeoff.png", dpi=120)
    plt.close(fig)
    written.append("tradeoff.png")

    fig, axes = plt.subplots(1, len(domains), figsize=(4.2 * len(domains), 3.6), squeeze=False)
    for ax, domain in zip(axes[0], domains, strict=True):
        for i, label in enumerate(labels):
            cell = next(c for c in chosen if c["domain"] == domain and c["policy"] == label)
            curve = cell["wrong_placement_by_step"]
            steps = np.arange(1, len(curve) + 1)
            ax.plot(
                steps,
                [s["mean"] for s in curve],
                label=label,
                color=colours(i % 10),
                lw=1.6,
                ls=STYLES[i % 4],
            )
        ax.set_title(domain)
        ax.set_xlabel("object number")
        ax.set_ylabel("P(robot's placement is wrong)")
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.suptitle(f"Error states by step ({person}, {form} answers)")
    fig.tight_layout()
    fig.savefig(out / "errors.png", dpi=120)
    plt.close(fig)
    written.append("errors.png")

    for grid_spec in config.grids:
        if len(grid_spec.answer_forms) < 2:
            continue
        name = f"answer-forms-{grid_spec.name}.png"
        doms = list(grid_spec.domains)
        fig, axes = plt.subplots(
            1,
            len(doms),
            figsize=(max(4.2, 1.2 * len(grid_spec.policies)) * len(doms), 3.6),
            squeeze=False,
        )
        person0 = grid_spec.people[0].name
        width = 0.8 / len(grid_spec.answer_forms)
        for ax, domain in zip(axes[0], doms, strict=True):
            for j, answer_form in enumerate(grid_spec.answer_forms):
                means, errs = [], []
                for policy in grid_spec.policies:
                    cell = next(
                        c
                        for c in cells
                        if c["grid"] == grid_spec.name
                        and c["domain"] == domain
                        and c["person"] == person0
                        and c["answer_form"] == answer_form.name
                        and c["policy"] == policy.label
                    )
                    stat = cell["metrics"]["final_truth_mass"]
                    means.append(stat["mean"])
                    errs.append([stat["mean"] - stat["lo"], stat["hi"] - stat["mean"]])
                x = (
                    np.arange(len(grid_spec.policies))
                    + (j - (len(grid_spec.answer_forms) - 1) / 2) * width
                )
                ax.bar(
                    x,
                    means,
                    width,
                    yerr=np.asarray(errs).T,
                    capsize=2,
                    label=answer_form.name,
                    color=colours(j % 10),
                )
            ax.set_xticks(np.arange(len(grid_spec.policies)))
            ax.set_xticklabels([p.label for p in grid_spec.policies], rotation=30, fontsize=7)
            ax.set_title(domain)
            ax.set_ylabel("final P(true preference)")
            ax.set_ylim(0, 1)
            ax.grid(alpha=0.3, axis="y")
        axes[0][0].legend(fontsize=7)
        fig.suptitle(f"Answer forms, grid {grid_spec.name} ({person0})")
        fig.tight_layout()
        fig.savefig(out / name, dpi=120)
        plt.close(fig)
        written.append(name)
    return written


def write_results(config: ExperimentConfig, result: Mapping[str, Any], out: Path) -> None:
    """results.json (episodes one per line), results.md and the plots."""
    out.mkdir(parents=True, exist_ok=True)
    head = {
        "experiment": config.name,
        "config": config.to_json(),
        "environment": {
            "python": platform.python_version(),
            "numpy": np.__version__,
        },
        "not_simulated": ["task completion time", "user feedback"],
        "cells": result["cells"],
        "scenarios": result["scenarios"],
    }
    text = json.dumps(head, indent=1, allow_nan=False)
    episodes = ",\n".join(
        json.dumps(e, separators=(",", ":"), allow_nan=False) for e in result["episodes"]
    )
    (out / "results.json").write_text(
        text[:-2] + ',\n "episodes": [\n' + episodes + "\n ]\n}\n", encoding="utf-8"
    )
    write_markdown(config, result["cells"], out / "results.md")
    write_plots(config, result["cells"], out)


# ---------------------------------------------------------------- command line


def build_arg_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="clarify experiment", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--config", type=Path, required=True, help="experiment config (JSON)")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument(
        "--workers", type=int, default=1, help="worker processes (results do not depend on it)"
    )
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_arg_parser().parse_args(argv)
    if args.workers < 1:
        print(
            f"clarify experiment: error: --workers must be >= 1, got {args.workers}",
            file=sys.stderr,
        )
        return 2
    try:
        config = load_config(args.config)
    except ConfigError as exc:
        print(f"clarify experiment: error: {exc}", file=sys.stderr)
        return 2
    start = time.perf_counter()

    def say(line: str) -> None:
        if not args.quiet:
            print(line, file=sys.stderr, flush=True)

    try:
        result = run_experiment(config, workers=args.workers, progress=say)
    except ConfigError as exc:
        print(f"clarify experiment: error: {exc}", file=sys.stderr)
        return 2
    run_seconds = time.perf_counter() - start
    write_results(config, result, args.out)
    total = time.perf_counter() - start
    timing = {
        "config": str(args.config),
        "workers": args.workers,
        "run_seconds": round(run_seconds, 2),
        "total_seconds": round(total, 2),
        "episodes": len(result["episodes"]),
        "task_seconds": result["task_seconds"],
    }
    (args.out / "timing.json").write_text(json.dumps(timing, indent=1) + "\n", encoding="utf-8")
    print(
        f"{len(result['episodes'])} episodes in {len(result['cells'])} cells, "
        f"{total:.1f} s; results in {args.out}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
