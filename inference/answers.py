"""The user model as matrices: how each observation or answer depends on a latent quantity.

`noise_matrix(q)[a, t]` is P(answer a | latent value t); an observation becomes a log-likelihood
vector over t. Keeping this in one place means the explicit and the family engine, the expected
information gain and the simulator all agree on the same answer model.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import numpy.typing as npt

from ._errors import EvidenceError, QuestionError
from ._index import domain_index
from .domain import Domain, DomainObject
from .evidence import (
    Acceptance,
    Answer,
    AnswerValue,
    Correction,
    Evidence,
    FeatureQuestion,
    HypothesisQuestion,
    LocationQuestion,
    Question,
    StateQuestion,
    UserModel,
)
from .latent import AllIn, Latent, LocationOf, RelevantFeatures

FloatArray = npt.NDArray[np.float64]


def resolve_object(domain: Domain, name: str) -> DomainObject:
    found = domain_index(domain).object(name) if isinstance(name, str) else None
    if found is None:
        known = ", ".join(repr(o.name) for o in domain.objects)
        raise EvidenceError(f"unknown object {name!r}; the domain's objects are {known}")
    return found


def check_object(domain: Domain, obj: DomainObject) -> None:
    """A hand-built object must give one known value for every feature, in domain order."""
    pairs = obj.features
    if not isinstance(pairs, tuple) or not all(
        isinstance(p, tuple) and len(p) == 2 and all(isinstance(x, str) for x in p) for p in pairs
    ):
        raise EvidenceError(
            f"object {obj.name!r}: features must be (name, value) string pairs, got {pairs!r}"
        )
    names = tuple(name for name, _ in pairs)
    if names != domain.feature_names:
        raise EvidenceError(
            f"object {obj.name!r} has features {list(names)}; the domain's features are "
            f"{list(domain.feature_names)}, in that order"
        )
    for feature, (name, value) in zip(domain.features, obj.features, strict=True):
        if value not in feature.values:
            raise EvidenceError(
                f"object {obj.name!r} has unknown value {value!r} for feature {name!r}; "
                f"values are {list(feature.values)}"
            )


def location_index(domain: Domain, location_id: str) -> int:
    ids = domain.location_ids
    if location_id not in ids:
        raise EvidenceError(f"unknown location {location_id!r}; locations are {list(ids)}")
    return ids.index(location_id)


def feature_mask(domain: Domain, features: frozenset[str] | tuple[str, ...]) -> int:
    names = domain.feature_names
    mask = 0
    for name in features:
        if name not in names:
            raise QuestionError(f"unknown feature {name!r}; features are {list(names)}")
        mask |= 1 << names.index(name)
    return mask


def mask_features(domain: Domain, mask: int) -> frozenset[str]:
    return frozenset(n for i, n in enumerate(domain.feature_names) if mask >> i & 1)


def location_mask(domain: Domain, locations: tuple[str, ...]) -> int:
    mask = 0
    for loc in locations:
        mask |= 1 << location_index(domain, loc)
    return mask


# ---------------------------------------------------------------- questions


def question_latent(domain: Domain, question: Question) -> Latent:
    obj = resolve_object(domain, question.object)
    if isinstance(question, FeatureQuestion):
        if not question.features:
            raise QuestionError("a feature question must offer at least one feature")
        feature_mask(domain, question.features)
        return RelevantFeatures(obj)
    if isinstance(question, HypothesisQuestion):
        if not question.covers or not question.locations:
            raise QuestionError("a hypothesis question needs covered objects and locations")
        objs = tuple(resolve_object(domain, name) for name in question.covers)
        return AllIn(objs, location_mask(domain, question.locations))
    if isinstance(question, StateQuestion):
        location_index(domain, question.location)
    return LocationOf(obj)


def answer_values(domain: Domain, question: Question) -> tuple[AnswerValue, ...]:
    """The answers a person can give (besides 'unsure' or an unclear reply)."""
    if isinstance(question, FeatureQuestion):
        offered = tuple(n for n in domain.feature_names if n in question.features)
        return tuple(
            frozenset(n for i, n in enumerate(offered) if m >> i & 1)
            for m in range(1 << len(offered))
        )
    if isinstance(question, LocationQuestion):
        return domain.location_ids
    return ("yes", "no")


def noise_matrix(domain: Domain, question: Question, model: UserModel) -> FloatArray:
    """P(answer | latent value), rows in `answer_values` order (read-only, cached)."""
    return _noise(_noise_key(domain, question), model)


def answer_channel(
    domain: Domain, question: Question, model: UserModel
) -> tuple[FloatArray, FloatArray]:
    """The noise matrix with columns normalised ('paper' rows are not a distribution) and the
    entropy of each column: what information gain needs (cached)."""
    return _channel(_noise_key(domain, question), model)


@lru_cache(maxsize=1024)
def _channel(key: tuple[object, ...], model: UserModel) -> tuple[FloatArray, FloatArray]:
    noise = _noise(key, model)
    noise = noise / noise.sum(axis=0, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        column_h = -np.where(noise > 0, noise * np.log(noise), 0.0).sum(axis=0)
    noise.setflags(write=False)
    column_h.setflags(write=False)
    return noise, column_h


def _noise_key(domain: Domain, question: Question) -> tuple[object, ...]:
    key: tuple[object, ...]
    if isinstance(question, FeatureQuestion):
        key = ("feature", feature_mask(domain, question.features), len(domain.features))
    elif isinstance(question, StateQuestion):
        key = ("state", location_index(domain, question.location), len(domain.locations))
    elif isinstance(question, LocationQuestion):
        key = ("location", len(domain.locations))
    else:
        key = ("hypothesis",)
    return key


@lru_cache(maxsize=1024)
def _noise(key: tuple[object, ...], model: UserModel) -> FloatArray:
    eps = model.epsilon
    kind = key[0]
    if kind == "feature":
        offered, n_features = int(key[1]), int(key[2])  # type: ignore[call-overload]
        answers = [m for m in range(1 << n_features) if m & ~offered == 0]
        true_sets = np.arange(1 << n_features) & offered
        other = (
            (1 - model.alpha)
            if model.feature_likelihood == "paper"
            else (1 - model.alpha) / (len(answers) - 1)
            if len(answers) > 1
            else 0.0
        )
        matrix = np.where(np.asarray(answers)[:, None] == true_sets[None, :], model.alpha, other)
    elif kind == "state":
        loc, n_locations = int(key[1]), int(key[2])  # type: ignore[call-overload]
        hit = np.arange(n_locations) == loc
        matrix = np.stack([np.where(hit, 1 - eps, eps), np.where(hit, eps, 1 - eps)])
    elif kind == "location":
        n_locations = int(key[1])  # type: ignore[call-overload]
        matrix = np.full((n_locations, n_locations), eps / (n_locations - 1))
        np.fill_diagonal(matrix, 1 - eps)
    else:
        # columns: the statement is false, true
        matrix = np.asarray([[eps, 1 - eps], [1 - eps, eps]])
    matrix = np.asarray(matrix, dtype=np.float64)
    matrix.setflags(write=False)
    return matrix


def answer_likelihood(domain: Domain, answer: Answer, model: UserModel) -> FloatArray | None:
    """Likelihood over the question's latent values, or None when the answer carries nothing."""
    question = answer.question
    matrix = noise_matrix(domain, question, model)
    values = answer_values(domain, question)
    index = {v: i for i, v in enumerate(values)}

    def row(value: AnswerValue | None) -> FloatArray | None:
        if value is None or value == "unsure":
            return None
        if isinstance(value, frozenset) and isinstance(question, FeatureQuestion):
            value = frozenset(value)
        if value not in index:
            if isinstance(question, LocationQuestion):
                location_index(domain, str(value))
            raise EvidenceError(f"answer {value!r} does not fit question {question!r}")
        return np.asarray(matrix[index[value]], dtype=np.float64)

    if not answer.soft:
        return row(answer.value)
    # Uninformative mass behaves as if the person answered at random.
    total = np.zeros(matrix.shape[1])
    for value, p in answer.soft:
        r = row(value)
        total += p * (matrix.mean(axis=0) if r is None else r)
    if np.ptp(total) <= 1e-15 * float(np.max(total)):
        return None
    return total


def evidence_loglik(
    domain: Domain, evidence: Evidence, model: UserModel
) -> tuple[Latent, FloatArray] | None:
    """Translate one observation into (latent quantity, log-likelihood over its values)."""
    n = len(domain.locations)
    if isinstance(evidence, Correction):
        obj = resolve_object(domain, evidence.object)
        r = location_index(domain, evidence.robot)
        h = location_index(domain, evidence.human)
        # Bradley-Terry on whole states: the other objects' rewards cancel.
        diff = np.zeros(n)
        diff[h] += 1.0
        diff[r] -= 1.0
        return LocationOf(obj), -np.logaddexp(0.0, -model.beta * diff)
    if isinstance(evidence, Acceptance):
        obj = resolve_object(domain, evidence.object)
        r = location_index(domain, evidence.location)
        kept = np.zeros(n)
        kept[r] = model.beta
        return LocationOf(obj), kept - math.log(math.exp(model.beta) + n - 1)
    if not isinstance(evidence, Answer):
        raise EvidenceError(f"not an observation: {evidence!r}")
    latent = question_latent(domain, evidence.question)
    lik = answer_likelihood(domain, evidence, model)
    if lik is None:
        return None
    return latent, np.log(lik)
