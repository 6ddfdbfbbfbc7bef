"""The belief over reward hypotheses: the part common to both engines.

A belief is immutable: `observe` returns a new belief, so a session can keep every intermediate
belief, replay a log, or try an answer hypothetically (which is what information gain needs).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterable, Sequence
from typing import Self

import numpy as np
import numpy.typing as npt

from .answers import check_object, evidence_loglik, resolve_object
from .domain import Domain, DomainObject
from .evidence import Evidence, Question, UserModel
from .latent import AllIn, Latent, LocationOf

FloatArray = npt.NDArray[np.float64]


class Belief(ABC):
    """Posterior over the domain's hypothesis space, exact and in log space."""

    def __init__(self, domain: Domain, user_model: UserModel) -> None:
        self.domain = domain
        self.user_model = user_model

    # -- what each engine provides

    @abstractmethod
    def predict(self, latent: Latent) -> FloatArray:
        """Posterior predictive distribution of a latent quantity."""

    @abstractmethod
    def update(self, latent: Latent, loglik: FloatArray) -> Self:
        """The belief after multiplying in a likelihood over the latent's values."""

    @abstractmethod
    def entropy(self) -> float:
        """Entropy of the posterior over hypotheses, in nats."""

    @abstractmethod
    def log_hypothesis_count(self) -> float:
        """Natural log of the number of hypotheses."""

    def predict_all_in(
        self, groups: Sequence[tuple[DomainObject, ...]], location_masks: Sequence[int]
    ) -> FloatArray:
        """P(all objects of group i go to location set j), shape (groups, masks).

        Engines override this with a vectorised version; question ranking calls it once a turn.
        """
        return np.asarray(
            [[self.predict(AllIn(g, m))[1] for m in location_masks] for g in groups],
            dtype=np.float64,
        ).reshape(len(groups), len(location_masks))

    def predict_all_in_rows(
        self, groups: Sequence[npt.NDArray[np.int64]], location_masks: Sequence[int]
    ) -> FloatArray:
        """`predict_all_in` for groups given as row indices into `domain.objects`."""
        objs = self.domain.objects
        return self.predict_all_in([tuple(objs[int(i)] for i in g) for g in groups], location_masks)

    def location_table(self, objs: Sequence[DomainObject]) -> FloatArray:
        """P(best location) for many objects at once, shape (objects, locations)."""
        if not objs:
            return np.zeros((0, len(self.domain.locations)))
        return np.stack([self.predict(LocationOf(o)) for o in objs])

    def location_distributions(
        self, objs: Sequence[DomainObject] | None = None
    ) -> dict[str, dict[str, float]]:
        """Object name -> predictive location distribution, for `objs` (default: every object
        of the domain), computed in one `location_table` call."""
        chosen = self.domain.objects if objs is None else objs
        table = self.location_table(chosen)
        ids = self.domain.location_ids
        return {
            o.name: dict(zip(ids, row.tolist(), strict=True))
            for o, row in zip(chosen, table, strict=True)
        }

    def absorbable(self, questions: Sequence[Question]) -> npt.NDArray[np.bool_]:
        """Whether the engine absorbs an answer to each question exactly, within its budget.

        The question ranking offers only these. An answer to another question is still absorbed,
        approximately, with the error reported by `dropped_mass_bound`.
        """
        return np.ones(len(questions), dtype=bool)

    def dropped_mass_bound(self) -> float:
        """Upper bound on the posterior mass this belief dropped to stay within its budget.

        It bounds the total-variation distance to the exact posterior, so every predictive
        probability is off by at most this much. 0.0 means the belief is exact.
        """
        return 0.0

    # -- the public surface built on those

    def observe(self, evidence: Evidence) -> Self:
        """The belief after one correction, acceptance or answer."""
        translated = evidence_loglik(self.domain, evidence, self.user_model)
        if translated is None:
            return self
        return self.update(*translated)

    def observe_all(self, evidence: Iterable[Evidence]) -> Self:
        belief = self
        for item in evidence:
            belief = belief.observe(item)
        return belief

    def object(self, obj: str | DomainObject) -> DomainObject:
        """The domain object named `obj`, or `obj` itself once checked against the domain."""
        if not isinstance(obj, DomainObject):
            return resolve_object(self.domain, obj)
        check_object(self.domain, obj)
        return obj

    def location_distribution(self, obj: str | DomainObject) -> dict[str, float]:
        """P(the best location for `obj` is l), for every location l."""
        p = self.predict(LocationOf(self.object(obj)))
        return dict(zip(self.domain.location_ids, (float(x) for x in p), strict=True))

    def best_location(self, obj: str | DomainObject) -> str:
        """Location of highest expected reward; ties go to the first in domain order."""
        p = self.predict(LocationOf(self.object(obj)))
        # Rounding noise must not break an exact tie in favour of a later location.
        best = int(np.flatnonzero(p >= p.max() - 1e-12)[0])
        return self.domain.location_ids[best]

    def normalized_entropy(self) -> float:
        log_n = self.log_hypothesis_count()
        return 0.0 if log_n <= 0 else min(1.0, max(0.0, self.entropy() / log_n))


def entropy_of(p: FloatArray) -> float:
    """Shannon entropy in nats of a probability vector (0 log 0 = 0)."""
    nz = p[p > 0]
    return float(-(nz * np.log(nz)).sum())


def log_normalize(logw: FloatArray) -> FloatArray:
    """Log-probabilities from unnormalised log-weights, stable for very negative values."""
    # max-shift then one exp/sum pass: np.logaddexp.reduce is a slow sequential reduction.
    top = float(np.max(logw))
    if not np.isfinite(top):
        raise ValueError("every hypothesis has zero probability")
    return np.asarray(logw - (top + np.log(np.exp(logw - top).sum())), dtype=np.float64)


def binary_entropy(p: FloatArray) -> FloatArray:
    q = np.clip(p, 0.0, 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        h = -(np.where(q > 0, q * np.log(q), 0.0) + np.where(q < 1, (1 - q) * np.log1p(-q), 0.0))
    return np.asarray(h, dtype=np.float64)
