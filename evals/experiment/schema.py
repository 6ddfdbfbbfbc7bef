"""The config file as pydantic models; every error names the key and the bad value.

Each field carries its own check (`_Invalid` says why a value is bad and where below the field),
so the message reads the same whether pydantic or the grid resolution finds the problem:
`<file>: <key path>: <what is wrong>, got <value>`. Grids may set their own domains, episodes,
people, policies, answer forms, objects per episode, question kinds and candidate rule; what a
grid leaves out comes from the top level (and its errors name the top-level key). A grid names
people, policies and answer forms defined at the top level, or gives them inline.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, ClassVar, TypeVar

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    PlainValidator,
    ValidationError,
    model_validator,
)

import inference as inf
from inference.evidence import UserModel
from inference.questions import QUESTION_KINDS

from .config import (
    CANDIDATE_RULES,
    AnswerForm,
    CandidateRule,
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

_T = TypeVar("_T")


class _Invalid(ValueError):
    """A bad value: what is wrong, the value, and where it sits below the field that checks it
    ('.key' or '[index]')."""

    def __init__(self, message: str, value: Any, at: str = "") -> None:
        super().__init__(message)
        self.message = message
        self.value = value
        self.at = at


def _message(source: str, path: str, message: str, value: Any) -> ConfigError:
    return ConfigError(f"{source}: {path.lstrip('.') or '<top>'}: {message}, got {value!r}")


def _config_error(exc: ValidationError, source: str, prefix: str = "") -> ConfigError:
    """The first error pydantic found, in the config's own words and key path."""
    first = exc.errors()[0]
    path = prefix + "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in first["loc"])
    error = first.get("ctx", {}).get("error")
    if isinstance(error, _Invalid):
        return _message(source, path + error.at, error.message, error.value)
    # Every field checks its own values, so pydantic's own checks are a fallback only.
    return _message(source, path, first["msg"], first.get("input"))


# ---- checks of one value: each returns the value as the spec stores it, or raises _Invalid


def _string(raw: Any) -> str:
    if not isinstance(raw, str) or not raw.strip():
        raise _Invalid("must be a non-empty string", raw)
    return raw


def _text(raw: Any) -> str:
    if not isinstance(raw, str):
        raise _Invalid("must be a string", raw)
    return raw


def _integer(minimum: int) -> Callable[[Any], int]:
    def check(raw: Any) -> int:
        if isinstance(raw, bool) or not isinstance(raw, int) or raw < minimum:
            raise _Invalid(f"must be an integer >= {minimum}", raw)
        return int(raw)

    return check


def _number(
    low: float, high: float = math.inf, open_low: bool = False, open_high: str = ""
) -> Callable[[Any], float]:
    """A finite number in [low, high] (or (low, high] with open_low); `open_high`, when given,
    is the message for a value equal to `high`, which it then excludes too."""

    def check(raw: Any) -> float:
        ok = isinstance(raw, int | float) and not isinstance(raw, bool) and math.isfinite(raw)
        if ok:
            ok = (raw > low if open_low else raw >= low) and raw <= high
        if not ok:
            bound = f"> {low}" if open_low else f">= {low}"
            if high != math.inf:
                bound += f" and <= {high}"
            raise _Invalid(f"must be a number {bound}", raw)
        if open_high and raw >= high:
            raise _Invalid(open_high, float(raw))
        return float(raw)

    return check


def _optional(check: Callable[[Any], _T]) -> Callable[[Any], _T | None]:
    return lambda raw: None if raw is None else check(raw)


def _choice(options: Sequence[str]) -> Callable[[Any], str]:
    def check(raw: Any) -> str:
        if raw not in options:
            raise _Invalid(f"must be one of {list(options)}", raw)
        return str(raw)

    return check


def _list(raw: Any) -> list[Any]:
    if not isinstance(raw, list):
        raise _Invalid("must be a list", raw)
    return list(raw)


def _names(options: Callable[[], Sequence[str]], noun: str) -> Callable[[Any], tuple[str, ...]]:
    """A non-empty list of distinct names, each one of `options()`."""

    def check(raw: Any) -> tuple[str, ...]:
        items = _list(raw)
        if not items:
            raise _Invalid(f"must name at least one {noun}", items)
        allowed = options()
        for i, item in enumerate(items):
            if item not in allowed:
                raise _Invalid(f"must be one of {list(allowed)}", item, f"[{i}]")
        if len(set(items)) != len(items):
            raise _Invalid(f"must not repeat a {noun.split()[-1]}", items)
        return tuple(str(item) for item in items)

    return check


def _non_empty_list(noun: str) -> Callable[[Any], list[Any]]:
    def check(raw: Any) -> list[Any]:
        items = _list(raw)
        if not items:
            raise _Invalid(f"must hold at least one {noun}", items)
        return items

    return check


def _no_duplicates(names: Sequence[str]) -> None:
    for i, n in enumerate(names):
        if names.index(n) != i:
            raise _Invalid("duplicate name", n, at=f"[{i}]")


_Probability = Annotated[float, PlainValidator(_number(0.0, 1.0))]
_NonNegative = Annotated[float, PlainValidator(_number(0.0))]
_Name = Annotated[str, PlainValidator(_string)]
_Domains = Annotated[tuple[str, ...], PlainValidator(_names(inf.shipped_domain_names, "domain"))]
_Kinds = Annotated[tuple[str, ...], PlainValidator(_names(lambda: QUESTION_KINDS, "question kind"))]
_Candidates = Annotated[str, PlainValidator(_choice(CANDIDATE_RULES))]
_Count = Annotated[int, PlainValidator(_integer(1))]
_ObjectsPerEpisode = Annotated[int | None, PlainValidator(_optional(_integer(1)))]
_RawEntries = Annotated[tuple[Any, ...], PlainValidator(lambda raw: tuple(_list(raw)))]


def _required(default: Any = None) -> Any:
    """A field whose absence the field's own check reports (a missing name is not a name)."""
    return Field(default, validate_default=True)


# ---- the sections


class _Section(BaseModel):
    """A JSON object with only the keys its model names."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    @model_validator(mode="before")
    @classmethod
    def _an_object_with_known_keys(cls, raw: Any) -> Any:
        if not isinstance(raw, dict) or not all(isinstance(k, str) for k in raw):
            raise _Invalid("must be an object", raw)
        allowed = set(cls.model_fields)
        for key in raw:
            if key not in allowed:
                raise _Invalid(f"unknown key; expected one of {sorted(allowed)}", key, f".{key}")
        cls.check_keys(raw)
        return raw

    @classmethod
    def check_keys(cls, raw: dict[str, Any]) -> None:
        """Rules on which keys go together, checked before any value."""


class _UserModelSection(_Section):
    beta: Annotated[float, PlainValidator(_number(0.0))] = 2.0
    alpha: Annotated[
        float,
        PlainValidator(_number(0.0, 1.0, True, "must lie strictly between 0 and 1")),
    ] = 0.8
    epsilon: Annotated[
        float,
        PlainValidator(_number(0.0, 0.5, True, "must lie strictly between 0 and 0.5")),
    ] = 0.1
    feature_likelihood: Annotated[str, PlainValidator(_choice(("normalized", "paper")))] = (
        "normalized"
    )

    def spec(self) -> UserModel:
        paper = self.feature_likelihood == "paper"
        return UserModel(self.beta, self.alpha, self.epsilon, "paper" if paper else "normalized")


class _HypothesesSection(_Section):
    explicit_size: Annotated[int, PlainValidator(_integer(2))] = 100
    family_prior_share: _Probability = 0.5
    max_depth: Annotated[int, PlainValidator(_integer(1))] = 3
    split_probability: _Probability = 0.5

    def spec(self) -> HypothesisSpec:
        return HypothesisSpec(
            self.explicit_size, self.family_prior_share, self.max_depth, self.split_probability
        )


def _answer_costs(raw: Any) -> tuple[tuple[str, float], ...]:
    """One cost for every kind, or a cost per kind (all of them)."""
    if not isinstance(raw, dict):
        cost = _number(0.0)(raw)
        return tuple((k, cost) for k in QUESTION_KINDS)
    for key in raw:
        if key not in QUESTION_KINDS:
            allowed = sorted(QUESTION_KINDS)
            raise _Invalid(f"unknown key; expected one of {allowed}", key, f".{key}")
    if any(k not in raw for k in QUESTION_KINDS):
        raise _Invalid(f"must give a cost for every kind {list(QUESTION_KINDS)}", raw)
    costs = []
    for k in QUESTION_KINDS:
        try:
            costs.append((k, _number(0.0)(raw[k])))
        except _Invalid as exc:
            raise _Invalid(exc.message, exc.value, f".{k}") from None
    return tuple(costs)


class _EffortSection(_Section):
    correction: _NonNegative = 1.0
    answer: Annotated[tuple[tuple[str, float], ...], PlainValidator(_answer_costs)] = _required(0.5)

    def spec(self) -> EffortSpec:
        return EffortSpec(self.correction, self.answer)


class _PersonSection(_Section):
    name: _Name = _required()
    correction_beta: Annotated[float | None, PlainValidator(_optional(_number(0.0)))] = None
    skip_correction: _Probability = 0.0
    wrong_answer: _Probability = 0.0
    dont_know: _Probability = 0.0

    def spec(self) -> PersonSpec:
        return PersonSpec(
            self.name, self.correction_beta, self.skip_correction, self.wrong_answer, self.dont_know
        )


class _PolicySection(_Section):
    name: Annotated[str, PlainValidator(_choice(inf.POLICY_NAMES))] = _required()
    threshold: _Probability = 0.55
    cost: _NonNegative = 0.1

    @classmethod
    def check_keys(cls, raw: dict[str, Any]) -> None:
        kind = raw.get("name")
        if kind not in inf.POLICY_NAMES:
            return  # the name's own check reports it
        if "threshold" in raw and kind != "entropy":
            raise _Invalid("only the 'entropy' policy takes a threshold", kind, ".threshold")
        if "cost" in raw and kind != "eig":
            raise _Invalid("only the 'eig' policy takes a cost", kind, ".cost")

    def spec(self) -> PolicySpec:
        return PolicySpec(self.name, self.threshold, self.cost)


class _AnswerFormSection(_Section):
    FREE_TEXT_KEYS: ClassVar[tuple[str, ...]] = ("evidence", "typo_rate", "threads")

    name: _Name = _required()
    parser: Annotated[str | None, PlainValidator(_optional(_choice(("grounded", "lm"))))] = None
    evidence: Annotated[str, PlainValidator(_choice(("soft", "top")))] = "soft"
    typo_rate: _Probability = 0.12
    threads: _Count = 1

    @classmethod
    def check_keys(cls, raw: dict[str, Any]) -> None:
        if raw.get("parser") is None:
            extra = [k for k in cls.FREE_TEXT_KEYS if k in raw]
            if extra:
                raise _Invalid("needs a 'parser' (free-text answers)", extra[0], f".{extra[0]}")

    def spec(self) -> AnswerForm:
        if self.parser is None:
            return AnswerForm(self.name)
        parser: ParserName = "lm" if self.parser == "lm" else "grounded"
        evidence: EvidenceMode = "top" if self.evidence == "top" else "soft"
        return AnswerForm(self.name, parser, evidence, self.typo_rate, self.threads)


def _unique_entries(name_of: Callable[[Any], str]) -> Callable[[tuple[_T, ...]], tuple[_T, ...]]:
    def check(entries: tuple[_T, ...]) -> tuple[_T, ...]:
        _no_duplicates([name_of(e) for e in entries])
        return entries

    return check


# Top-level lists: non-empty, every entry inline, no two with the same name.
_People = Annotated[
    tuple[_PersonSection, ...],
    BeforeValidator(_non_empty_list("person")),
    AfterValidator(_unique_entries(lambda p: p.name)),
]
_Policies = Annotated[
    tuple[_PolicySection, ...],
    BeforeValidator(_non_empty_list("policy")),
    AfterValidator(_unique_entries(lambda p: p.spec().label)),
]
_AnswerForms = Annotated[
    tuple[_AnswerFormSection, ...],
    BeforeValidator(_non_empty_list("answer form")),
    AfterValidator(_unique_entries(lambda f: f.name)),
]


class _GridSection(_Section):
    """One grid; a key it leaves out takes the top level's value."""

    # an explicit null is no name; only a grid that leaves the key out is named grid<i>
    name: Annotated[str | None, PlainValidator(_string)] = None
    question_kinds: _Kinds = QUESTION_KINDS
    candidates: _Candidates = "after-feedback"
    domains: _Domains = ()
    episodes: _Count = 1
    people: _RawEntries = ()
    policies: _RawEntries = ()
    answer_forms: _RawEntries = ()
    objects_per_episode: _ObjectsPerEpisode = None


class _ExperimentFile(_Section):
    name: _Name = "experiment"
    description: Annotated[str, PlainValidator(_text)] = ""
    seed: Annotated[int, PlainValidator(_integer(0))] = 0
    episodes: _Count = 200
    domains: _Domains = Field(default_factory=inf.shipped_domain_names, validate_default=True)
    objects_per_episode: _ObjectsPerEpisode = None
    hypotheses: _HypothesesSection = _required({})
    user_model: _UserModelSection = _required({})
    people: _People = _required([{"name": "exact"}])
    policies: _Policies = Field(
        default_factory=lambda: [{"name": n} for n in inf.POLICY_NAMES], validate_default=True
    )
    question_kinds: _Kinds = QUESTION_KINDS
    candidates: _Candidates = "after-feedback"
    answer_forms: _AnswerForms = _required([{"name": "structured"}])
    effort: _EffortSection = _required({})
    grids: Annotated[tuple[_GridSection, ...], BeforeValidator(_non_empty_list("grid"))] = (
        _required([{"name": "main"}])
    )


def _grid_entries(
    raw: Sequence[Any],
    path: str,
    parse: Callable[[Any], _T],
    name_of: Callable[[_T], str],
    known: Mapping[str, _T],
    noun: str,
    top_key: str,
    source: str,
) -> tuple[_T, ...]:
    """A grid's own list: names of top-level entries, or inline ones; no two with one name."""
    if not raw:
        raise _message(source, path, f"must hold at least one {noun}", list(raw))
    out: list[_T] = []
    for i, item in enumerate(raw):
        where = f"{path}[{i}]"
        if isinstance(item, str):
            if item not in known:
                what = noun.split()[-1]
                raise _message(
                    source, where, f"names no {what} defined in '{top_key}' ({sorted(known)})", item
                )
            out.append(known[item])
            continue
        try:
            out.append(parse(item))
        except ValidationError as exc:
            raise _config_error(exc, source, where) from None
    try:
        _no_duplicates([name_of(e) for e in out])
    except _Invalid as exc:
        raise _message(source, path + exc.at, exc.message, exc.value) from None
    return tuple(out)


def _grid(top: _ExperimentFile, grid: _GridSection, i: int, source: str) -> GridSpec:
    path = f"grids[{i}]"
    own = grid.model_fields_set

    def value(key: str) -> Any:
        return getattr(grid if key in own else top, key)

    def entries(
        key: str,
        known: Mapping[str, _T],
        parse: Callable[[Any], _T],
        name_of: Callable[[_T], str],
        noun: str,
    ) -> tuple[_T, ...]:
        if key not in own:
            return tuple(known.values())
        raw = getattr(grid, key)
        return _grid_entries(raw, f"{path}.{key}", parse, name_of, known, noun, key, source)

    people = {p.name: p.spec() for p in top.people}
    policies = {s.label: s for s in (p.spec() for p in top.policies)}
    forms = {f.name: f.spec() for f in top.answer_forms}
    candidates: CandidateRule = "all" if value("candidates") == "all" else "after-feedback"
    return GridSpec(
        grid.name if grid.name is not None else f"grid{i}",
        value("domains"),
        value("episodes"),
        entries(
            "people",
            people,
            lambda raw: _PersonSection.model_validate(raw).spec(),
            lambda p: p.name,
            "person",
        ),
        entries(
            "policies",
            policies,
            lambda raw: _PolicySection.model_validate(raw).spec(),
            lambda p: p.label,
            "policy",
        ),
        entries(
            "answer_forms",
            forms,
            lambda raw: _AnswerFormSection.model_validate(raw).spec(),
            lambda f: f.name,
            "answer form",
        ),
        value("objects_per_episode"),
        value("question_kinds"),
        candidates,
    )


def parse_config(data: Any, source: str = "<memory>") -> ExperimentConfig:
    """Validate a decoded config; every error names the key and the bad value."""
    try:
        top = _ExperimentFile.model_validate(data)
    except ValidationError as exc:
        raise _config_error(exc, source) from None
    grids = [_grid(top, g, i, source) for i, g in enumerate(top.grids)]
    names = [g.name for g in grids]
    for i, name in enumerate(names):
        if names.index(name) != i:
            raise _message(source, f"grids[{i}].name", "duplicate grid name", name)
    return ExperimentConfig(
        top.name,
        top.description,
        top.seed,
        top.user_model.spec(),
        top.hypotheses.spec(),
        top.effort.spec(),
        tuple(grids),
        source,
    )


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
