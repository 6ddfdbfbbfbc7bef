"""Exact belief over an explicit list of trees: one log-weight per tree, vectorised."""

from __future__ import annotations

from collections.abc import Sequence
from functools import cached_property
from typing import Self

import numpy as np
import numpy.typing as npt

from .belief import Belief, FloatArray, entropy_of, log_normalize
from .compiled import CompiledTrees, IntArray
from .domain import Domain, DomainObject, ExplicitSpace
from .evidence import UserModel
from .latent import Latent, LocationOf, RelevantFeatures


class ExplicitBelief(Belief):
    def __init__(
        self,
        domain: Domain,
        user_model: UserModel,
        compiled: CompiledTrees | None = None,
        log_weights: FloatArray | None = None,
    ) -> None:
        super().__init__(domain, user_model)
        if not isinstance(domain.hypotheses, ExplicitSpace):
            raise TypeError("ExplicitBelief needs a domain with explicit trees")
        self.compiled = compiled or CompiledTrees(domain, domain.hypotheses.trees)
        self._log_weights = self.compiled.log_prior if log_weights is None else log_weights

    @cached_property
    def log_posterior(self) -> FloatArray:
        return log_normalize(self._log_weights)

    @cached_property
    def posterior_array(self) -> FloatArray:
        p = np.exp(self.log_posterior)
        return np.asarray(p / p.sum(), dtype=np.float64)

    def posterior(self) -> dict[str, float]:
        """Hypothesis name -> posterior probability."""
        return {
            t.name: float(p) for t, p in zip(self.compiled.trees, self.posterior_array, strict=True)
        }

    def _values(self, latent: Latent) -> IntArray:
        if isinstance(latent, LocationOf):
            return self.compiled.evaluate(latent.obj)[0]
        if isinstance(latent, RelevantFeatures):
            return self.compiled.evaluate(latent.obj)[1]
        inside = np.ones(len(self.compiled.trees), dtype=bool)
        for obj in latent.objs:
            inside &= (latent.location_mask >> self.compiled.evaluate(obj)[0]) & 1 == 1
        return inside.astype(np.int64)

    def _size(self, latent: Latent) -> int:
        if isinstance(latent, LocationOf):
            return len(self.domain.locations)
        if isinstance(latent, RelevantFeatures):
            return 1 << len(self.domain.features)
        return 2

    def predict(self, latent: Latent) -> FloatArray:
        return np.bincount(
            self._values(latent), weights=self.posterior_array, minlength=self._size(latent)
        ).astype(np.float64)

    def update(self, latent: Latent, loglik: FloatArray) -> Self:
        values = self._values(latent)
        return type(self)(
            self.domain,
            self.user_model,
            self.compiled,
            self._log_weights + np.asarray(loglik, dtype=np.float64)[values],
        )

    def entropy(self) -> float:
        return entropy_of(self.posterior_array)

    def log_hypothesis_count(self) -> float:
        return float(np.log(len(self.compiled.trees)))

    def predict_all_in(
        self, groups: Sequence[tuple[DomainObject, ...]], location_masks: Sequence[int]
    ) -> FloatArray:
        members = sorted({o for g in groups for o in g}, key=lambda o: o.features)
        if not members or not groups or any(not g for g in groups):
            return super().predict_all_in(groups, location_masks)
        column = {o: i for i, o in enumerate(members)}
        positions = [np.asarray([column[o] for o in g], dtype=np.int64) for g in groups]
        return self._all_in(members, positions, location_masks)

    def predict_all_in_rows(
        self, groups: Sequence[IntArray], location_masks: Sequence[int]
    ) -> FloatArray:
        if not groups or any(len(g) == 0 for g in groups):
            return super().predict_all_in_rows(groups, location_masks)
        every = self.compiled.domain_object_bits() if self.compiled.domain is self.domain else None
        if every is not None:
            return self._histogram(every, list(groups), location_masks)
        rows = np.concatenate(groups)
        unique, inverse = np.unique(rows, return_inverse=True)
        members = [self.domain.objects[i] for i in unique]
        cuts = np.cumsum([len(g) for g in groups])[:-1]
        return self._all_in(members, np.split(inverse, cuts), location_masks)

    def _all_in(
        self,
        members: Sequence[DomainObject],
        positions: Sequence[IntArray],
        location_masks: Sequence[int],
    ) -> FloatArray:
        """Every group x location set at once: the set of locations each tree uses for a group
        (a bitmask, OR-ed over its members) tested against each location set."""
        bits = np.stack([self.compiled.location_bits(o) for o in members])
        return self._histogram(bits, positions, location_masks)

    def _histogram(
        self,
        bits: npt.NDArray[np.integer],
        positions: Sequence[IntArray],
        location_masks: Sequence[int],
    ) -> FloatArray:
        starts = np.concatenate([[0], np.cumsum([len(p) for p in positions])[:-1]])
        used = np.bitwise_or.reduceat(bits[np.concatenate(positions)], starts, axis=0)  # (G, H)
        n_groups, n_locations = len(positions), len(self.domain.locations)
        if n_locations <= 10:
            # Few location sets: one weighted histogram of the used sets per group answers
            # every target set with one matrix product.
            n_sets = 1 << n_locations
            keys = (used.astype(np.int64) + (np.arange(n_groups) * n_sets)[:, None]).ravel()
            weights = np.broadcast_to(self.posterior_array, used.shape).ravel()
            hist = np.bincount(keys, weights=weights, minlength=n_groups * n_sets)
            sets = np.arange(n_sets)
            inside = np.asarray([(sets & ~m) == 0 for m in location_masks], dtype=np.float64)
            return np.asarray(hist.reshape(n_groups, n_sets) @ inside.T, dtype=np.float64)
        out = np.empty((n_groups, len(location_masks)))
        for j, m in enumerate(location_masks):
            out[:, j] = ((used & ~m) == 0) @ self.posterior_array
        return out

    def location_table(self, objs: Sequence[DomainObject]) -> FloatArray:
        if not objs:
            return super().location_table(objs)
        locations = np.stack([self.compiled.evaluate(o)[0] for o in objs], axis=1)  # (H, n)
        n_loc = len(self.domain.locations)
        keys = (locations + n_loc * np.arange(len(objs))[None, :]).ravel()
        weights = np.repeat(self.posterior_array, len(objs))
        table = np.bincount(keys, weights=weights, minlength=n_loc * len(objs))
        return np.asarray(table.reshape(len(objs), n_loc), dtype=np.float64)

    def top(self, n: int = 10) -> list[tuple[str, float]]:
        order = np.argsort(-self.posterior_array, kind="stable")[:n]
        return [(self.compiled.trees[i].name, float(self.posterior_array[i])) for i in order]
