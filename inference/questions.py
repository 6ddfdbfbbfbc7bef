"""Candidate questions and acquisition functions.

An acquisition function has one signature, `(belief, questions) -> scores`, and scores every
candidate at once: the engines compute the predictive distributions for a whole batch in a few
array operations, which is what keeps a turn under a millisecond on the tree family.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from itertools import combinations

import numpy as np

from ._errors import QuestionError
from ._index import domain_index
from .answers import answer_channel, location_mask, question_latent, resolve_object
from .belief import Belief, FloatArray, binary_entropy, entropy_of
from .domain import Domain
from .evidence import (
    FeatureQuestion,
    HypothesisQuestion,
    LocationQuestion,
    Question,
    StateQuestion,
)
from .latent import LocationOf

Acquisition = Callable[[Belief, Sequence[Question]], FloatArray]
QUESTION_KINDS = ("feature", "hypothesis", "state", "location")


@dataclass(frozen=True, slots=True)
class ScoredQuestion:
    question: Question
    gain: float


def _check_kinds(kinds: Sequence[str]) -> None:
    for kind in kinds:
        if kind not in QUESTION_KINDS:
            raise QuestionError(f"unknown question kind {kind!r}; kinds are {QUESTION_KINDS}")


def candidate_questions(
    domain: Domain,
    obj: str,
    scene: Sequence[str] | None = None,
    kinds: Sequence[str] = QUESTION_KINDS,
) -> list[Question]:
    """Every question of the requested kinds about `obj`, for a scene of object names.

    Hypothesis statements are conjunctions of `obj`'s own feature values, sent to a location or a
    location group, about the scene objects they cover. Statements that cover the same objects
    and locations are the same question to the belief; only the simplest wording is kept.
    """
    _check_kinds(kinds)
    names = tuple(scene) if scene is not None else domain.object_names
    # A domain is immutable, so the candidates for one (object, scene, kinds) never change.
    key = (obj, names, tuple(kinds))
    cache = domain_index(domain).candidates
    found = cache.get(key)
    if found is None:
        found = cache.put(key, tuple(_candidates(domain, obj, names, kinds)))
    return list(found)


def _candidates(
    domain: Domain, obj: str, names: tuple[str, ...], kinds: Sequence[str]
) -> list[Question]:
    target = resolve_object(domain, obj)
    known = domain_index(domain).row_of
    for name in names:
        if not isinstance(name, str) or name not in known:
            resolve_object(domain, name)  # raises, naming the object
    if target.name not in names:
        names = (*names, target.name)
    index = domain_index(domain).scene(names)
    out: list[Question] = []
    if "feature" in kinds:
        out.append(FeatureQuestion(obj, domain.feature_names))
    if "location" in kinds:
        out.append(LocationQuestion(obj))
    if "state" in kinds:
        out.extend(StateQuestion(obj, loc) for loc in domain.location_ids)
    if "hypothesis" in kinds:
        full = (1 << len(domain.locations)) - 1
        targets: list[tuple[tuple[str, ...], str]] = [
            ((loc.id,), loc.label) for loc in domain.locations
        ]
        targets += [(members, group) for group, members in domain.location_groups]
        target_masks = [location_mask(domain, locations) for locations, _ in targets]
        seen: set[tuple[tuple[str, ...], int]] = set()
        for size in range(1, len(target.features) + 1):
            for condition in combinations(target.features, size):
                covers = index.covers(condition)
                for (locations, label), mask in zip(targets, target_masks, strict=True):
                    key = (covers, mask)
                    if mask == full or key in seen:
                        continue
                    seen.add(key)
                    out.append(HypothesisQuestion(obj, condition, tuple(locations), label, covers))
    return out


def follow_up_questions(
    domain: Domain,
    obj: str,
    scene: Sequence[str],
    placed: Mapping[str, str],
    kinds: Sequence[str] = QUESTION_KINDS,
) -> list[Question]:
    """The candidates of `kinds` right after the person accepted or moved `obj`.

    Asking where `obj` goes, or whether it is right where the person just left it, would ask
    what they just showed, so no location question is among them and the state questions are
    about the objects placed before instead ("is the blue mug placed correctly?").

    A hypothesis question must not read as if the robot ignored what the person did: it names
    a target holding the location `obj` was just left at ("do red items go on the bottom
    rack?", not "...on the top rack?" right after a red bowl went to the bottom rack), and its
    answer is not settled by the placements already (some object it covers is still to place,
    and none is placed outside its target).
    """
    _check_kinds(kinds)
    own = [k for k in kinds if k in ("feature", "hypothesis")]
    questions = candidate_questions(domain, obj, scene, kinds=own) if own else []
    if obj in placed:
        questions = [q for q in questions if _open_after(q, placed)]
    if "state" in kinds:
        questions += [StateQuestion(other, loc) for other, loc in placed.items() if other != obj]
    return questions


def _open_after(question: Question, placed: Mapping[str, str]) -> bool:
    """Whether a question is still open, and consistent with, the placements shown."""
    if not isinstance(question, HypothesisQuestion):
        return True
    shown = [placed[name] for name in question.covers if name in placed]
    return len(shown) < len(question.covers) and all(loc in question.locations for loc in shown)


def expected_information_gain(belief: Belief, questions: Sequence[Question]) -> FloatArray:
    """I(hypothesis; answer) in nats for each question (Lindley 1956; MacKay 1992).

    I = H(answer) - E_theta H(answer | theta). Answers depend on the hypothesis only through a
    latent quantity t, so both terms need just the predictive distribution of t.
    """
    domain, model = belief.domain, belief.user_model
    gains = np.zeros(len(questions))
    # Every object a state or location question is about, predicted in one table.
    placed = (q.object for q in questions if isinstance(q, StateQuestion | LocationQuestion))
    about = list(dict.fromkeys(placed))
    if len(about) > 1:
        table_rows = belief.location_table([belief.object(name) for name in about])
        location_cache = {name: table_rows[r] for r, name in enumerate(about)}
    else:
        location_cache = {name: belief.predict(LocationOf(belief.object(name))) for name in about}
    binary: list[tuple[int, float]] = []
    hypothesis: list[tuple[int, HypothesisQuestion]] = []
    for i, q in enumerate(questions):
        if isinstance(q, HypothesisQuestion):
            hypothesis.append((i, q))
            continue
        if isinstance(q, StateQuestion | LocationQuestion):
            p_t = location_cache[q.object]
        else:
            p_t = belief.predict(question_latent(domain, q))
        if isinstance(q, StateQuestion):
            if q.location not in domain.location_ids:
                raise QuestionError(
                    f"state question about {q.object!r} names unknown location {q.location!r}; "
                    f"locations are {list(domain.location_ids)}"
                )
            binary.append((i, float(p_t[domain.location_ids.index(q.location)])))
            continue
        noise, column_h = answer_channel(domain, q, model)
        gains[i] = entropy_of(noise @ p_t) - float(p_t @ column_h)
    if hypothesis:
        mask_of = {
            locs: location_mask(domain, locs) for locs in {q.locations for _, q in hypothesis}
        }
        # Candidates of one condition share one `covers` tuple: group them by identity, since
        # hashing a tuple of hundreds of names per question costs more than the arithmetic.
        slot: dict[int, int] = {}
        groups: list[tuple[str, ...]] = []
        group_of = []
        for _, q in hypothesis:
            r = slot.get(id(q.covers))
            if r is None:
                r = slot[id(q.covers)] = len(groups)
                groups.append(q.covers)
            group_of.append(r)
        masks = sorted(set(mask_of.values()))
        index = domain_index(domain)
        rows = []
        for g in groups:
            try:
                rows.append(index.rows(g))
            except KeyError:
                for name in g:
                    resolve_object(domain, name)  # raises, naming the object
                raise
        table = belief.predict_all_in_rows(rows, masks)
        mask_col = {m: c for c, m in enumerate(masks)}
        for (i, q), r in zip(hypothesis, group_of, strict=True):
            binary.append((i, float(table[r, mask_col[mask_of[q.locations]]])))
    if binary:
        idx = np.asarray([i for i, _ in binary])
        p_true = np.clip(np.asarray([p for _, p in binary]), 0.0, 1.0)
        eps = model.epsilon
        p_yes = (1 - eps) * p_true + eps * (1 - p_true)
        gains[idx] = binary_entropy(p_yes) - binary_entropy(np.asarray([eps]))[0]
    return np.maximum(gains, 0.0)


def rank_questions(
    belief: Belief,
    questions: Sequence[Question],
    acquisition: Acquisition = expected_information_gain,
) -> list[ScoredQuestion]:
    """Questions by decreasing score; ties keep the candidate order (feature questions first).

    Questions whose answer the engine could not absorb exactly within its budget are left out.
    """
    fits = belief.absorbable(questions)
    if not fits.all():
        questions = [q for q, ok in zip(questions, fits, strict=True) if ok]
    scores = acquisition(belief, questions)
    order = np.argsort(-scores, kind="stable")
    return [ScoredQuestion(questions[i], float(scores[i])) for i in order]
