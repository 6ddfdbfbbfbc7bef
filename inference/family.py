"""Exact belief over the `all-trees` family, without enumerating its trees.

A tree of the family is a non-empty feature subset S (|S| <= K) plus a location for each
combination of S's values (a "leaf"). Given S the leaves are independent a priori, and evidence
about one object touches one leaf per subset, so the evidence factorises per leaf: the posterior
is P(S | D) times independent per-leaf location posteriors.

Answers to hypothesis questions ("do all glass items go on the top rack?") couple several leaves.
They are kept exactly as a mixture of disjoint components per subset (`_mixture`), within a stated
budget per subset. `absorbable` tells the question ranking which answers fit it. An answer that
does not fit is still absorbed: the least probable components are dropped first, and the belief
carries a computed upper bound on the posterior mass dropped (`dropped_mass_bound`), which bounds
the total-variation distance to the exact posterior. While nothing was dropped the bound is 0 and
the belief is exact.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from itertools import combinations
from typing import Any, Self

import numpy as np
import numpy.typing as npt

from . import _mixture as mix
from ._index import domain_index
from ._mixture import Block, BlockEvidence, BlockStats
from .answers import location_mask
from .belief import Belief, FloatArray, entropy_of, log_normalize
from .compiled import IntArray
from .domain import Domain, DomainObject, Leaf, Node, Split, TreeFamily
from .evidence import HypothesisQuestion, Question, UserModel
from .latent import AllIn, Latent, LocationOf, RelevantFeatures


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

    @cached_property
    def object_leaves(self) -> IntArray:
        """(domain objects, subsets) global leaf indices."""
        return self.leaves_of_many(self.domain.objects)

    def leaves_of_many(self, objs: Sequence[DomainObject]) -> IntArray:
        """(objects, subsets) global leaf indices."""
        if not objs:
            return np.zeros((0, len(self.subsets)), dtype=np.int64)
        return np.stack([self.leaves_of(o) for o in objs])

    def log_hypothesis_count(self) -> float:
        return float(np.logaddexp.reduce(self.log_tree_counts))


@dataclass(frozen=True, slots=True)
class Reusable:
    """Per-block results of a previous belief, and the leaves whose likelihood changed since."""

    changed_leaves: IntArray
    cached: dict[str, tuple[Any, ...]]


class FamilyBelief(Belief):
    def __init__(
        self,
        domain: Domain,
        user_model: UserModel,
        structure: FamilyStructure | None = None,
        leaf_loglik: FloatArray | None = None,
        subset_loglik: FloatArray | None = None,
        blocks: tuple[Block, ...] | None = None,
        ghosts: tuple[Block, ...] | None = None,
        absorb_memo: dict[tuple[tuple[str, ...], tuple[str, ...]], bool] | None = None,
        reusable: Reusable | None = None,
    ) -> None:
        super().__init__(domain, user_model)
        self.structure = structure or FamilyStructure(domain)
        s = self.structure
        self.leaf_loglik = (
            np.zeros((s.total_leaves, s.n_locations)) if leaf_loglik is None else leaf_loglik
        )
        self.subset_loglik = np.zeros(len(s.subsets)) if subset_loglik is None else subset_loglik
        self.blocks = blocks or (mix.unrestricted(s.n_locations),) * len(s.subsets)
        # Per subset, components dropped to stay within the budget. They still take every
        # per-leaf likelihood exactly, and each hypothesis answer's largest likelihood as an upper
        # bound, so their mass bounds the posterior mass dropped (`dropped_mass_bound`).
        self.ghosts = ghosts
        # Whether an answer fits depends on the blocks alone, which only hypothesis answers
        # change: beliefs that share their blocks share this memo.
        self._absorb_memo = {} if absorb_memo is None else absorb_memo
        # A correction changes one leaf per subset: the previous belief's per-block results
        # stand for every block that does not touch those leaves.
        self._reusable = reusable
        self.coupled = any(b.restricted for b in self.blocks)

    # -- derived quantities, computed once per belief

    @cached_property
    def _leaf_log_norm(self) -> FloatArray:
        top = self.leaf_loglik.max(axis=1)
        total = np.log(np.exp(self.leaf_loglik - top[:, None]).sum(axis=1))
        return np.asarray(top + total, dtype=np.float64)

    @cached_property
    def leaf_probabilities(self) -> FloatArray:
        """Per-leaf location posterior given the subset, ignoring coupled answers."""
        p = np.exp(self.leaf_loglik - self._leaf_log_norm[:, None])
        return np.asarray(p / p.sum(axis=1, keepdims=True), dtype=np.float64)

    def _kept(self, k: int, name: str) -> Any:
        """The previous belief's result `name` for block k, if this belief's changes leave it."""
        reusable = self._reusable
        if reusable is None or name not in reusable.cached:
            return None
        if np.isin(reusable.changed_leaves, self.blocks[k].touched).any():
            return None
        return reusable.cached[name][k]

    @cached_property
    def _evidence(self) -> tuple[BlockEvidence | None, ...]:
        p = self.leaf_probabilities
        return tuple(
            None if not b.restricted else self._kept(k, "_evidence") or mix.block_evidence(b, p)
            for k, b in enumerate(self.blocks)
        )

    @cached_property
    def _stats(self) -> tuple[BlockStats | None, ...]:
        p = self.leaf_probabilities
        return tuple(
            None if ev is None else self._kept(k, "_stats") or mix.block_stats(b, ev, p)
            for k, (b, ev) in enumerate(zip(self.blocks, self._evidence, strict=True))
        )

    @cached_property
    def marginal_leaf_probabilities(self) -> FloatArray:
        """Per-leaf location posterior given the subset, coupled answers included."""
        if not self.coupled:
            return self.leaf_probabilities
        out = self.leaf_probabilities.copy()
        for block, stats in zip(self.blocks, self._stats, strict=True):
            if stats is not None:
                out[block.touched] = stats.marginals
        return out

    @cached_property
    def _log_base(self) -> FloatArray:
        """log P(per-leaf and feature evidence, subset k), before any hypothesis answer."""
        s = self.structure
        log_l = math.log(s.n_locations)
        leaf_evidence = np.bincount(
            s.segment, weights=self._leaf_log_norm - log_l, minlength=len(s.subsets)
        )
        return np.asarray(s.log_prior_subsets + self.subset_loglik + leaf_evidence, np.float64)

    @cached_property
    def _log_joint(self) -> FloatArray:
        """log P(evidence, subset k) for every subset, over the components kept."""
        mixes = np.asarray([self._block_log_mix(k) for k in range(len(self.blocks))])
        return np.asarray(self._log_base + mixes, dtype=np.float64)

    @cached_property
    def log_subset_posterior(self) -> FloatArray:
        return log_normalize(self._log_joint)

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

    @cached_property
    def _log_dropped(self) -> float:
        """log of an upper bound on P(evidence, hypotheses dropped)."""
        if self.ghosts is None:
            return -math.inf
        p = self.leaf_probabilities
        parts = [
            float(self._log_base[k]) + float(np.logaddexp.reduce(mix.log_evidence(g, p)[0]))
            for k, g in enumerate(self.ghosts)
            if g.size
        ]
        return float(np.logaddexp.reduce(np.asarray(parts))) if parts else -math.inf

    def dropped_mass_bound(self) -> float:
        if self._log_dropped == -math.inf:
            return 0.0
        kept = float(np.logaddexp.reduce(self._log_joint))
        return float(1.0 / (1.0 + math.exp(min(700.0, kept - self._log_dropped))))

    def mixture_size(self) -> int:
        """Components kept over all subsets (one per unrestricted subset)."""
        return sum(b.size for b in self.blocks)

    # -- the engine interface

    def _leaf_distribution(self, k: int, leaf: int) -> FloatArray:
        """Location posterior of one leaf given subset k, coupled answers included."""
        return np.asarray(self.marginal_leaf_probabilities[leaf], dtype=np.float64)

    def predict(self, latent: Latent) -> FloatArray:
        s = self.structure
        post = self.subset_posterior_array
        if isinstance(latent, RelevantFeatures):
            return np.bincount(
                s.masks, weights=post, minlength=1 << len(self.domain.features)
            ).astype(np.float64)
        if isinstance(latent, LocationOf):
            leaves = s.leaves_of(latent.obj)
            return np.asarray(post @ self.marginal_leaf_probabilities[leaves], dtype=np.float64)
        p_true = float(self.predict_all_in([latent.objs], [latent.location_mask])[0, 0])
        return np.asarray([1.0 - p_true, p_true])

    def location_table(self, objs: Sequence[DomainObject]) -> FloatArray:
        if not objs:
            return super().location_table(objs)
        leaves = self.structure.leaves_of_many(objs)  # (n, S)
        return np.asarray(
            np.einsum(
                "s,nsl->nl", self.subset_posterior_array, self.marginal_leaf_probabilities[leaves]
            ),
            dtype=np.float64,
        )

    def _group_leaves(self, parts: Sequence[IntArray]) -> tuple[IntArray, IntArray, IntArray]:
        """Distinct (group, subset, leaf) triples, sorted by group then subset.

        parts[i]: the (members, subsets) leaves of group i's members."""
        s = self.structure
        n_s = len(s.subsets)
        group_of = np.repeat(np.arange(len(parts)), [p.shape[0] for p in parts])
        leaves = np.concatenate(parts) if parts else np.zeros((0, n_s), dtype=np.int64)
        rows = (group_of[:, None] * n_s + np.arange(n_s)[None, :]).ravel()
        keys = np.unique(rows * s.total_leaves + leaves.ravel())
        row, leaf = np.divmod(keys, s.total_leaves)
        return row // n_s, row % n_s, leaf

    def predict_all_in(
        self, groups: Sequence[tuple[DomainObject, ...]], location_masks: Sequence[int]
    ) -> FloatArray:
        s = self.structure
        return self._all_in([s.leaves_of_many(g) for g in groups], location_masks)

    def predict_all_in_rows(
        self, groups: Sequence[IntArray], location_masks: Sequence[int]
    ) -> FloatArray:
        leaves = self.structure.object_leaves
        return self._all_in([leaves[g] for g in groups], location_masks)

    def _all_in(self, parts: Sequence[IntArray], location_masks: Sequence[int]) -> FloatArray:
        s = self.structure
        n_s, n_g = len(s.subsets), len(parts)
        if n_g == 0 or not location_masks:
            return np.zeros((n_g, len(location_masks)))
        group, subset, leaf = self._group_leaves(parts)
        locs = np.arange(s.n_locations)
        masks = np.asarray([(m >> locs) & 1 for m in location_masks], dtype=np.float64)
        p_in = self.leaf_probabilities @ masks.T  # (leaves, masks)
        touched = np.zeros(s.total_leaves, dtype=bool)
        for block in self.blocks:
            touched[block.touched] = True
        free = ~touched[leaf]
        with np.errstate(divide="ignore"):
            log_in = np.log(p_in[leaf[free]])
        row = (group * n_s + subset)[free]
        finite = np.zeros((n_g * n_s, len(location_masks)))
        impossible = np.zeros_like(finite)
        np.add.at(finite, row, np.where(np.isfinite(log_in), log_in, 0.0))
        np.add.at(impossible, row, (~np.isfinite(log_in)).astype(np.float64))
        per_subset = np.where(impossible > 0, 0.0, np.exp(finite)).reshape(n_g, n_s, -1)
        for k, (block, ev) in enumerate(zip(self.blocks, self._evidence, strict=True)):
            if ev is None:
                continue
            in_k = ~free & (subset == k)
            selection = np.zeros((n_g, block.touched.shape[0]))
            selection[group[in_k], np.searchsorted(block.touched, leaf[in_k])] = 1.0
            for j, m in enumerate(location_masks):
                per_subset[:, k, j] *= mix.block_all_in(
                    block, ev, self.leaf_probabilities, selection, m
                )
        return np.asarray(
            np.einsum("k,gkm->gm", self.subset_posterior_array, per_subset), dtype=np.float64
        )

    def _distinct_leaves(self, objs: Sequence[DomainObject]) -> list[IntArray]:
        leaves = self.structure.leaves_of_many(objs)
        return [np.unique(leaves[:, k]) for k in range(leaves.shape[1])]

    def absorbable(self, questions: Sequence[Question]) -> npt.NDArray[np.bool_]:
        out = np.ones(len(questions), dtype=bool)
        index = domain_index(self.domain)
        all_mask = (1 << self.structure.n_locations) - 1
        memo = self._absorb_memo
        for i, q in enumerate(questions):
            if not isinstance(q, HypothesisQuestion):
                continue
            if not self.coupled and 1 + len(q.covers) <= mix.capacity(len(q.covers)):
                continue  # one component per subset, at most one leaf per covered object
            key = (q.covers, q.locations)
            if key not in memo:
                try:
                    rows = index.rows(q.covers)
                except KeyError:
                    continue  # scoring it raises the engine's error naming the object
                inside = location_mask(self.domain, q.locations) & all_mask
                leaves = np.sort(self.structure.object_leaves[rows], axis=0)
                distinct = np.ones(leaves.shape, dtype=bool)
                distinct[1:] = leaves[1:] != leaves[:-1]
                memo[key] = all(
                    mix.fits(block, leaves[distinct[:, k], k], inside, all_mask)
                    for k, block in enumerate(self.blocks)
                )
            out[i] = memo[key]
        return out

    def can_absorb(self, latent: AllIn) -> bool:
        """Whether an answer about `latent` stays exact within the budget (see `_mixture`)."""
        all_mask = (1 << self.structure.n_locations) - 1
        inside = latent.location_mask & all_mask
        if not self.coupled and 1 + len(latent.objs) <= mix.capacity(len(latent.objs)):
            return True  # one component per subset, at most one leaf per covered object
        return all(
            mix.fits(block, leaves, inside, all_mask)
            for block, leaves in zip(self.blocks, self._distinct_leaves(latent.objs), strict=True)
        )

    def update(self, latent: Latent, loglik: FloatArray) -> Self:
        s = self.structure
        loglik = np.asarray(loglik, dtype=np.float64)
        if isinstance(latent, RelevantFeatures):
            return self._replace(
                subset_loglik=self.subset_loglik + loglik[s.masks],
                reusable=self._reusable_after(np.zeros(0, dtype=np.int64)),
            )
        if isinstance(latent, LocationOf):
            leaves = s.leaves_of(latent.obj)
            leaf_loglik = self.leaf_loglik.copy()
            leaf_loglik[leaves] += loglik
            return self._replace(leaf_loglik=leaf_loglik, reusable=self._reusable_after(leaves))
        return self._split(latent, loglik)

    def _reusable_after(self, changed_leaves: IntArray) -> Reusable | None:
        cached: dict[str, tuple[Any, ...]] = {
            n: self.__dict__[n] for n in ("_evidence", "_stats") if n in self.__dict__
        }
        return Reusable(changed_leaves, cached) if cached and self.coupled else None

    def _split(self, latent: AllIn, loglik: FloatArray) -> Self:
        """Every subset's block after the answer. Past the budget the least probable components
        are dropped first, into the ghosts; ghosts take the answer's largest likelihood."""
        log_false, log_true = float(loglik[0]), float(loglik[1])
        all_mask = (1 << self.structure.n_locations) - 1
        inside = latent.location_mask & all_mask
        p = self.leaf_probabilities
        blocks, ghosts = [], []
        empty = mix.empty(self.structure.n_locations)
        for k, (block, leaves) in enumerate(
            zip(self.blocks, self._distinct_leaves(latent.objs), strict=True)
        ):
            ghost = empty if self.ghosts is None else self.ghosts[k]
            if ghost.size:
                bound = mix.ghost_factor(ghost, leaves, inside, all_mask, log_true, log_false)
                ghost = mix.Block(ghost.touched, ghost.masks, ghost.logw + bound)
            if mix.fits(block, leaves, inside, all_mask):
                blocks.append(mix.split(block, leaves, inside, all_mask, log_true, log_false))
                ghosts.append(ghost)
                continue
            cap = mix.capacity(np.union1d(block.touched, leaves).shape[0])
            # Keep the components most probable after the answer (their children partition them).
            after = self._component_log_evidence(k) + mix.log_answer_factor(
                block, p, leaves, inside, all_mask, log_true, log_false
            )
            order = np.argsort(-after, kind="stable")
            counts = mix.split_counts(block, leaves, inside, all_mask)[order]
            n_keep = max(1, int(np.searchsorted(np.cumsum(counts), cap, side="right")))
            gone = mix.keep(block, order[n_keep:])
            gone = mix.Block(
                gone.touched,
                gone.masks,
                gone.logw + mix.ghost_factor(gone, leaves, inside, all_mask, log_true, log_false),
            )
            new = mix.split(
                mix.keep(block, order[:n_keep]), leaves, inside, all_mask, log_true, log_false
            )
            if new.size > cap:  # one component alone split past the cap
                new_order = np.argsort(-mix.log_evidence(new, p)[0], kind="stable")
                gone = mix.merge_into(gone, mix.keep(new, new_order[cap:]), 2 * cap, all_mask, p)
                new = mix.keep(new, np.sort(new_order[:cap]))
            blocks.append(new)
            ghosts.append(mix.merge_into(ghost, gone, 2 * mix.MAX_COMPONENTS, all_mask, p))
        dropped = any(g.size for g in ghosts)
        return self._replace(blocks=tuple(blocks), ghosts=tuple(ghosts) if dropped else None)

    def _block_log_mix(self, k: int) -> float:
        ev = self._evidence[k]
        return float(self.blocks[k].logw[0]) if ev is None else ev.log_mix

    def _component_log_evidence(self, k: int) -> FloatArray:
        ev = self._evidence[k]
        return self.blocks[k].logw.copy() if ev is None else ev.component_log_evidence

    def _replace(self, **changes: object) -> Self:
        fields: dict[str, object] = {
            "leaf_loglik": self.leaf_loglik,
            "subset_loglik": self.subset_loglik,
            "blocks": self.blocks,
            "ghosts": self.ghosts,
        }
        fields.update(changes)
        if "blocks" not in changes:
            fields["absorb_memo"] = self._absorb_memo
        return type(self)(self.domain, self.user_model, self.structure, **fields)  # type: ignore[arg-type]

    def entropy(self) -> float:
        s = self.structure
        p = self.leaf_probabilities
        with np.errstate(divide="ignore", invalid="ignore"):
            leaf_h = -np.where(p > 0, p * np.log(p), 0.0).sum(axis=1)
        per_subset = np.bincount(s.segment, weights=leaf_h, minlength=len(s.subsets))
        for k, stats in enumerate(self._stats):
            if stats is not None:
                per_subset[k] += stats.entropy
        post = self.subset_posterior_array
        return entropy_of(post) + float(post @ per_subset)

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
