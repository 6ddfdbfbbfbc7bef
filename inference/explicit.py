"""Exact belief over an explicit list of trees: one log-weight per tree, vectorised."""

from __future__ import annotations

from collections.abc import Sequence
from functools import cached_property
from typing import Self

import numpy as np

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
        if not members or not groups:
            return super().predict_all_in(groups, location_masks)
        column = {o: i for i, o in enumerate(members)}
        # The set of locations a tree uses for a group is one of 2^L bitmasks, so a weighted
        # histogram of those bitmasks per group answers every location set at once.
        bits = np.left_shift(1, np.stack([self.compiled.evaluate(o)[0] for o in members]))
        n_sets = 1 << len(self.domain.locations)
        used = np.zeros((len(groups), bits.shape[1]), dtype=np.int64)
        for j, group in enumerate(groups):
            for o in group:
                used[j] |= bits[column[o]]
        keys = (used + (np.arange(len(groups)) * n_sets)[:, None]).ravel()
        weights = np.broadcast_to(self.posterior_array, used.shape).ravel()
        hist = np.bincount(keys, weights=weights, minlength=len(groups) * n_sets)
        hist = hist.reshape(len(groups), n_sets)
        sets = np.arange(n_sets)
        inside = np.asarray([(sets & ~m) == 0 for m in location_masks], dtype=np.float64)
        return np.asarray(hist @ inside.T, dtype=np.float64)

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
