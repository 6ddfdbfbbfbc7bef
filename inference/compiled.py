"""Explicit trees compiled into flat node arrays, so all hypotheses are evaluated at once.

Walking 10^5 trees one by one in Python costs tens of milliseconds per object; walking the flat
arrays takes one numpy gather per tree level instead.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from .domain import Domain, DomainObject, Leaf, Node, Tree

IntArray = npt.NDArray[np.int64]


class CompiledTrees:
    """Node tables for a tuple of trees over one domain, with a per-object result cache."""

    def __init__(self, domain: Domain, trees: tuple[Tree, ...]) -> None:
        self.domain = domain
        self.trees = trees
        self._feature_index = {f.name: i for i, f in enumerate(domain.features)}
        self._value_index = [{v: j for j, v in enumerate(f.values)} for f in domain.features]
        self._location_index = {loc.id: i for i, loc in enumerate(domain.locations)}
        width = max(len(f.values) for f in domain.features)
        # Leaves are not nodes: a child entry c < 0 is the leaf at location -c - 1. Most nodes of
        # a tree are leaves, so this keeps compilation of 10^5 trees to a few seconds.
        features: list[int] = []
        children: list[list[int]] = []
        depth = 0

        def add(node: Node, level: int) -> int:
            nonlocal depth
            if isinstance(node, Leaf):
                return -self._location_index[node.location] - 1
            depth = max(depth, level + 1)
            index = len(features)
            f = self._feature_index[node.feature]
            features.append(f)
            children.append([])
            default = add(node.default, level + 1)
            row = [default] * width
            for value, child in node.branches:
                row[self._value_index[f][value]] = add(child, level + 1)
            children[index] = row
            return index

        roots = [add(tree.root, 0) for tree in trees]
        self.node_feature: IntArray = np.asarray(features or [0], dtype=np.int64)
        self.node_children: IntArray = np.asarray(
            children or [[-1] * width], dtype=np.int64
        ).reshape(-1, width)
        self.roots: IntArray = np.asarray(roots, dtype=np.int64)
        self.depth = depth
        self.log_prior = np.log(np.asarray([t.prior for t in trees], dtype=np.float64))
        self.log_prior -= np.logaddexp.reduce(self.log_prior)
        self._cache: dict[tuple[tuple[str, str], ...], tuple[IntArray, IntArray]] = {}
        self._bits: dict[tuple[tuple[str, str], ...], npt.NDArray[np.integer]] = {}
        n_locations = len(domain.locations)
        self.bits_dtype = np.dtype(np.uint8 if n_locations <= 8 else np.int64)
        self._all_bits: npt.NDArray[np.integer] | None = None

    def domain_object_bits(self) -> npt.NDArray[np.integer] | None:
        """`location_bits` of every domain object, (objects, trees), when that fits 32 MB."""
        if self._all_bits is None:
            n_objects, n_trees = len(self.domain.objects), len(self.trees)
            if n_objects * n_trees * self.bits_dtype.itemsize > 32 << 20:
                return None
            self._all_bits = np.stack([self.location_bits(o) for o in self.domain.objects])
        return self._all_bits

    def location_bits(self, obj: DomainObject) -> npt.NDArray[np.integer]:
        """1 << (location index of `obj`) under every tree, in the narrowest integer type."""
        cached = self._bits.get(obj.features)
        if cached is None:
            cached = np.left_shift(1, self.evaluate(obj)[0]).astype(self.bits_dtype)
            if len(self._bits) > 4096:
                self._bits.clear()
            self._bits[obj.features] = cached
        return cached

    def evaluate(self, obj: DomainObject) -> tuple[IntArray, IntArray]:
        """Location index and relevant-feature bitmask of `obj` under every tree."""
        cached = self._cache.get(obj.features)
        if cached is not None:
            return cached
        values = np.asarray(
            [self._value_index[i][v] for i, (_, v) in enumerate(obj.features)], dtype=np.int64
        )
        node = self.roots.copy()
        mask = np.zeros_like(node)
        for _ in range(self.depth):
            inner = node >= 0
            safe = np.where(inner, node, 0)
            feature = self.node_feature[safe]
            mask |= np.where(inner, np.left_shift(1, feature), 0)
            node = np.where(inner, self.node_children[safe, values[feature]], node)
        result = (-node - 1, mask)
        if len(self._cache) > 4096:
            self._cache.clear()
        self._cache[obj.features] = result
        return result
