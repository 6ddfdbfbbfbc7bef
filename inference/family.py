"""Exact belief over the `all-trees` family, without enumerating its trees.

A tree of the family is a non-empty feature subset S (|S| <= K) plus a location for each
combination of S's values (a "leaf"). Given S the leaves are independent a priori, and evidence
about one object touches one leaf per subset, so the evidence factorises per leaf: the posterior
is P(S | D) times independent per-leaf location posteriors.

Answers to hypothesis questions ("do all glass items go on the top rack?") couple several leaves.
Their likelihood a * [all in G] + b * (1 - [all in G]) is kept exactly as a mixture of
*components*: each component restricts some leaves to a location set, and the components of one
subset partition the hypothesis space (the false branch is split into the disjoint events "the
first leaf outside G is leaf i"), so posteriors and entropies stay exact and cheap.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import cached_property
from itertools import combinations
from typing import Self

import numpy as np

from .belief import Belief, FloatArray, entropy_of, log_normalize
from .compiled import IntArray
from .domain import Domain, DomainObject, Leaf, Node, Split, TreeFamily
from .evidence import UserModel
from .latent import AllIn, Latent, LocationOf, RelevantFeatures

# (log weight, ((global leaf index, allowed-location bitmask), ...) sorted by leaf)
Component = tuple[float, tuple[tuple[int, int], ...]]
_UNRESTRICTED: tuple[Component, ...] = ((0.0, ()),)
MAX_COMPONENTS = 20_000


class FamilyStructure:
    """Subsets, leaf offsets and priors of a domain's tree family (built once per domain)."""

    def __init__(self, domain: Domain) -> None:
        family = domain.hypotheses
        if not isinstance(family, TreeFamily):
            raise TypeError("FamilyStructure needs a domain with an 'all-trees' family")
        self.domain = domain
        n_features = len(domain.features)
        self.n_locations = len(domain.locations)
        self.subsets: tuple[tuple[int, ...], ...] = tuple(
            s for k in range(1, family.max_features + 1) for s in combinations(range(n_features), k)
        )
        self.masks: IntArray = np.asarray(
            [sum(1 << f for f in s) for s in self.subsets], dtype=np.int64
        )
        sizes = [math.prod(len(domain.features[f].values) for f in s) for s in self.subsets]
        self.n_leaves: IntArray = np.asarray(sizes, dtype=np.int64)
        self.offsets: IntArray = np.concatenate([[0], np.cumsum(self.n_leaves)]).astype(np.int64)
        self.total_leaves = int(self.offsets[-1])
        self.segment: IntArray = np.repeat(np.arange(len(self.subsets)), self.n_leaves)
        log_l = math.log(self.n_locations)
        # log of the number of trees with subset S: each leaf picks one of L locations.
        self.log_tree_counts = self.n_leaves.astype(np.float64) * log_l
        if family.prior == "uniform":
            log_prior = self.log_tree_counts.copy()
        else:
            # Simpler first: P(|S| = k) proportional to 2^-k, uniform among subsets of a size.
            ks = np.asarray([len(s) for s in self.subsets], dtype=np.float64)
            per_size = np.asarray([math.comb(n_features, int(k)) for k in ks], dtype=np.float64)
            log_prior = -ks * math.log(2.0) - np.log(per_size)
        self.log_prior_subsets: FloatArray = log_prior - np.logaddexp.reduce(log_prior)
        self._value_index = [{v: j for j, v in enumerate(f.values)} for f in domain.features]
        self._leaf_cache: dict[tuple[tuple[str, str], ...], IntArray] = {}

    def leaves_of(self, obj: DomainObject) -> IntArray:
        """The global leaf index of `obj` under every subset."""
        cached = self._leaf_cache.get(obj.features)
        if cached is not None:
            return cached
        values = [self._value_index[i][v] for i, (_, v) in enumerate(obj.features)]
        leaves = np.empty(len(self.subsets), dtype=np.int64)
        for k, subset in enumerate(self.subsets):
            index = 0
            for f in subset:
                index = index * len(self.domain.features[f].values) + values[f]
            leaves[k] = self.offsets[k] + index
        if len(self._leaf_cache) > 65536:
            self._leaf_cache.clear()
        self._leaf_cache[obj.features] = leaves
        return leaves

    def log_hypothesis_count(self) -> float:
        return float(np.logaddexp.reduce(self.log_tree_counts))


class FamilyBelief(Belief):
    def __init__(
        self,
        domain: Domain,
        user_model: UserModel,
        structure: FamilyStructure | None = None,
        leaf_loglik: FloatArray | None = None,
        subset_loglik: FloatArray | None = None,
        components: tuple[tuple[Component, ...], ...] | None = None,
    ) -> None:
        super().__init__(domain, user_model)
        self.structure = structure or FamilyStructure(domain)
        s = self.structure
        self.leaf_loglik = (
            np.zeros((s.total_leaves, s.n_locations)) if leaf_loglik is None else leaf_loglik
        )
        self.subset_loglik = np.zeros(len(s.subsets)) if subset_loglik is None else subset_loglik
        self.components = components or (_UNRESTRICTED,) * len(s.subsets)
        self.coupled = any(c != _UNRESTRICTED for c in self.components)

    # -- derived quantities, computed once per belief

    @cached_property
    def _leaf_log_norm(self) -> FloatArray:
        return np.asarray(np.logaddexp.reduce(self.leaf_loglik, axis=1), dtype=np.float64)

    @cached_property
    def leaf_probabilities(self) -> FloatArray:
        """Per-leaf location posterior given the subset, ignoring coupled answers."""
        p = np.exp(self.leaf_loglik - self._leaf_log_norm[:, None])
        return np.asarray(p / p.sum(axis=1, keepdims=True), dtype=np.float64)

    def _restricted_mass(self, leaf: int, mask: int) -> float:
        row = self.leaf_probabilities[leaf]
        return float(sum(row[i] for i in range(len(row)) if mask >> i & 1))

    @cached_property
    def _component_log_evidence(self) -> tuple[FloatArray, ...]:
        """Per subset, the log evidence of each component relative to the unrestricted model."""
        out = []
        for comps in self.components:
            values = []
            for logw, restrictions in comps:
                total = logw
                for leaf, mask in restrictions:
                    mass = self._restricted_mass(leaf, mask)
                    total += math.log(mass) if mass > 0 else -math.inf
                values.append(total)
            out.append(np.asarray(values, dtype=np.float64))
        return tuple(out)

    @cached_property
    def _responsibilities(self) -> tuple[FloatArray, ...]:
        out = []
        for values in self._component_log_evidence:
            r = np.exp(values - np.logaddexp.reduce(values))
            out.append(r / r.sum())
        return tuple(out)

    @cached_property
    def log_subset_posterior(self) -> FloatArray:
        s = self.structure
        log_l = math.log(s.n_locations)
        leaf_evidence = np.bincount(
            s.segment, weights=self._leaf_log_norm - log_l, minlength=len(s.subsets)
        )
        mix = np.asarray([np.logaddexp.reduce(v) for v in self._component_log_evidence])
        logw = s.log_prior_subsets + self.subset_loglik + leaf_evidence + mix
        return log_normalize(logw)

    @cached_property
    def subset_posterior_array(self) -> FloatArray:
        p = np.exp(self.log_subset_posterior)
        return np.asarray(p / p.sum(), dtype=np.float64)

    def subset_posterior(self) -> dict[str, float]:
        """Relevant-feature subset (names joined by '+') -> posterior probability."""
        names = self.domain.feature_names
        return {
            "+".join(names[f] for f in subset): float(p)
            for subset, p in zip(self.structure.subsets, self.subset_posterior_array, strict=True)
        }

    # -- the engine interface

    def _leaf_distribution(self, k: int, leaf: int) -> FloatArray:
        """Location posterior of one leaf given subset k, coupled answers included."""
        base = self.leaf_probabilities[leaf]
        comps = self.components[k]
        if comps == _UNRESTRICTED:
            return np.asarray(base, dtype=np.float64)
        out = np.zeros_like(base)
        for r, (_, restrictions) in zip(self._responsibilities[k], comps, strict=True):
            mask = dict(restrictions).get(leaf)
            if mask is None:
                out += r * base
            else:
                allowed = (mask >> np.arange(len(base))) & 1 == 1
                row = np.where(allowed, base, 0.0)
                total = row.sum()
                if total > 0:
                    out += r * row / total
        return np.asarray(out, dtype=np.float64)

    def predict(self, latent: Latent) -> FloatArray:
        s = self.structure
        post = self.subset_posterior_array
        if isinstance(latent, RelevantFeatures):
            return np.bincount(
                s.masks, weights=post, minlength=1 << len(self.domain.features)
            ).astype(np.float64)
        if isinstance(latent, LocationOf):
            leaves = s.leaves_of(latent.obj)
            if not self.coupled:
                return np.asarray(post @ self.leaf_probabilities[leaves], dtype=np.float64)
            rows = np.stack(
                [self._leaf_distribution(k, int(leaf)) for k, leaf in enumerate(leaves)]
            )
            return np.asarray(post @ rows, dtype=np.float64)
        p_true = float(self.predict_all_in([latent.objs], [latent.location_mask])[0, 0])
        return np.asarray([1.0 - p_true, p_true])

    def location_table(self, objs: Sequence[DomainObject]) -> FloatArray:
        if self.coupled or not objs:
            return super().location_table(objs)
        leaves = np.stack([self.structure.leaves_of(o) for o in objs])  # (n, S)
        return np.asarray(
            np.einsum("s,nsl->nl", self.subset_posterior_array, self.leaf_probabilities[leaves]),
            dtype=np.float64,
        )

    def _p_all_in_subset(self, k: int, leaves: Sequence[int], mask: int) -> float:
        """P(every leaf in `leaves` takes a location in `mask` | subset k)."""
        locs = np.arange(self.structure.n_locations)
        in_g = (mask >> locs) & 1 == 1
        total = 0.0
        for r, (_, restrictions) in zip(self._responsibilities[k], self.components[k], strict=True):
            allowed = dict(restrictions)
            prob = r
            for leaf in leaves:
                row = self.leaf_probabilities[leaf]
                m = allowed.get(leaf)
                if m is not None:
                    row = np.where((m >> locs) & 1 == 1, row, 0.0)
                    denom = row.sum()
                    row = row / denom if denom > 0 else row
                prob *= float(row[in_g].sum())
            total += prob
        return total

    def predict_all_in(
        self, groups: Sequence[tuple[DomainObject, ...]], location_masks: Sequence[int]
    ) -> FloatArray:
        s = self.structure
        post = self.subset_posterior_array
        if self.coupled:
            out = np.zeros((len(groups), len(location_masks)))
            for i, group in enumerate(groups):
                leaf_sets = self._distinct_leaves(group)
                for j, mask in enumerate(location_masks):
                    out[i, j] = sum(
                        post[k] * self._p_all_in_subset(k, leaf_sets[k], mask)
                        for k in range(len(s.subsets))
                    )
            return out
        locs = np.arange(s.n_locations)
        masks = np.asarray([(m >> locs) & 1 for m in location_masks], dtype=np.float64)
        with np.errstate(divide="ignore"):
            log_in = np.log(self.leaf_probabilities @ masks.T)  # (leaves, masks)
        # selection[i*S + k, leaf] = 1 when a member of group i falls in that leaf under k
        n_s = len(s.subsets)
        selection = np.zeros((len(groups) * n_s, s.total_leaves))
        for i, group in enumerate(groups):
            for obj in group:
                selection[i * n_s + np.arange(n_s), s.leaves_of(obj)] = 1.0
        finite = np.where(np.isfinite(log_in), log_in, 0.0)
        impossible = (selection @ (~np.isfinite(log_in)).astype(np.float64)) > 0
        log_all = np.where(impossible, -np.inf, selection @ finite)
        per_subset = np.exp(log_all).reshape(len(groups), n_s, len(location_masks))
        return np.asarray(np.einsum("k,gkm->gm", post, per_subset), dtype=np.float64)

    def _distinct_leaves(self, objs: Sequence[DomainObject]) -> list[list[int]]:
        s = self.structure
        per_subset: list[set[int]] = [set() for _ in s.subsets]
        for obj in objs:
            for k, leaf in enumerate(s.leaves_of(obj)):
                per_subset[k].add(int(leaf))
        return [sorted(x) for x in per_subset]

    def update(self, latent: Latent, loglik: FloatArray) -> Self:
        s = self.structure
        loglik = np.asarray(loglik, dtype=np.float64)
        if isinstance(latent, RelevantFeatures):
            return self._replace(subset_loglik=self.subset_loglik + loglik[s.masks])
        if isinstance(latent, LocationOf):
            leaf_loglik = self.leaf_loglik.copy()
            leaf_loglik[s.leaves_of(latent.obj)] += loglik
            return self._replace(leaf_loglik=leaf_loglik)
        return self._replace(components=self._split_components(latent, loglik))

    def _split_components(
        self, latent: AllIn, loglik: FloatArray
    ) -> tuple[tuple[Component, ...], ...]:
        log_false, log_true = float(loglik[0]), float(loglik[1])
        all_mask = (1 << self.structure.n_locations) - 1
        inside, outside = latent.location_mask & all_mask, all_mask & ~latent.location_mask
        out = []
        for comps, leaves in zip(self.components, self._distinct_leaves(latent.objs), strict=True):
            merged: dict[tuple[tuple[int, int], ...], float] = {}
            for logw, restrictions in comps:
                # true branch: every leaf inside; false branch i: leaves before i inside, i out.
                branches = [(log_true, [(leaf, inside) for leaf in leaves])]
                branches += [
                    (log_false, [(leaf, inside) for leaf in leaves[:i]] + [(leaves[i], outside)])
                    for i in range(len(leaves))
                ]
                for log_lik, extra in branches:
                    combined = dict(restrictions)
                    for leaf, mask in extra:
                        combined[leaf] = combined.get(leaf, all_mask) & mask
                    if any(m == 0 for m in combined.values()):
                        continue  # an empty location set: this part has probability zero
                    key = tuple(sorted(combined.items()))
                    value = logw + log_lik
                    merged[key] = (
                        float(np.logaddexp(merged[key], value)) if key in merged else value
                    )
            if len(merged) > MAX_COMPONENTS:
                raise OverflowError(f"more than {MAX_COMPONENTS} mixture components in one subset")
            out.append(tuple((w, key) for key, w in merged.items()))
        return tuple(out)

    def _replace(self, **changes: object) -> Self:
        fields: dict[str, object] = {
            "leaf_loglik": self.leaf_loglik,
            "subset_loglik": self.subset_loglik,
            "components": self.components,
        }
        fields.update(changes)
        return type(self)(self.domain, self.user_model, self.structure, **fields)  # type: ignore[arg-type]

    def entropy(self) -> float:
        s = self.structure
        p = self.leaf_probabilities
        with np.errstate(divide="ignore", invalid="ignore"):
            leaf_h = -np.where(p > 0, p * np.log(p), 0.0).sum(axis=1)
        per_subset = np.bincount(s.segment, weights=leaf_h, minlength=len(s.subsets))
        post = self.subset_posterior_array
        total = entropy_of(post)
        for k, comps in enumerate(self.components):
            h = float(per_subset[k])
            if comps != _UNRESTRICTED:
                r = self._responsibilities[k]
                h = entropy_of(r)
                for rc, (_, restrictions) in zip(r, comps, strict=True):
                    hc = float(per_subset[k])
                    for leaf, mask in restrictions:
                        row = np.where((mask >> np.arange(s.n_locations)) & 1 == 1, p[leaf], 0.0)
                        if row.sum() > 0:
                            hc += entropy_of(row / row.sum()) - float(leaf_h[leaf])
                    h += float(rc) * hc
            total += float(post[k]) * h
        return total

    def log_hypothesis_count(self) -> float:
        return self.structure.log_hypothesis_count()

    def leaf_posterior(self, obj: str | DomainObject) -> dict[str, dict[str, float]]:
        """Per subset: the location posterior of `obj`'s leaf under that subset."""
        o = self.object(obj)
        names = self.domain.feature_names
        out = {}
        for k, (subset, leaf) in enumerate(
            zip(self.structure.subsets, self.structure.leaves_of(o), strict=True)
        ):
            dist = self._leaf_distribution(k, int(leaf))
            out["+".join(names[f] for f in subset)] = dict(
                zip(self.domain.location_ids, (float(x) for x in dist), strict=True)
            )
        return out


__all__ = ["FamilyBelief", "FamilyStructure", "enumerate_family_trees"]


def enumerate_family_trees(domain: Domain, limit: int = 200_000) -> Domain:
    """The same family as an explicit list of trees, with the family's prior (small domains).

    This is the brute-force reference the marginalised engine is tested against.
    """
    from itertools import product

    from .domain import ExplicitSpace, Tree

    s = FamilyStructure(domain)
    total = float(np.exp(s.log_hypothesis_count()))
    if total > limit:
        raise ValueError(f"the family has {total:.3g} trees, more than the limit {limit}")
    locations = domain.location_ids
    trees = []
    for k, subset in enumerate(s.subsets):
        names = [domain.features[f].name for f in subset]
        value_lists = [domain.features[f].values for f in subset]
        combos = list(product(*value_lists))
        log_tree_prior = float(s.log_prior_subsets[k]) - len(combos) * math.log(len(locations))
        for assignment in product(locations, repeat=len(combos)):
            table = dict(zip(combos, assignment, strict=True))

            label = "+".join(names) + ":" + ",".join(assignment)
            root = _full_tree(names, value_lists, table, 0, ())
            trees.append(Tree(label, root, math.exp(log_tree_prior)))
    return domain.with_hypotheses(ExplicitSpace(tuple(trees)))


def _full_tree(
    names: list[str],
    value_lists: list[tuple[str, ...]],
    table: dict[tuple[str, ...], str],
    depth: int,
    prefix: tuple[str, ...],
) -> Node:
    """A tree that splits on every feature of `names` in order, leaves looked up in `table`."""
    if depth == len(names):
        return Leaf(table[prefix])
    branches = tuple(
        (v, _full_tree(names, value_lists, table, depth + 1, (*prefix, v)))
        for v in value_lists[depth]
    )
    return Split(names[depth], branches, branches[0][1])
