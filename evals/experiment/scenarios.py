"""One episode's world: the true preference, the object order, the held-out objects; the
seeded random streams every episode draws from."""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from inference.belief import Belief, FloatArray
from inference.compiled import CompiledTrees, IntArray
from inference.domain import Domain, DomainObject, ExplicitSpace, Leaf, Node, Split, Tree
from inference.evidence import UserModel
from inference.explicit import ExplicitBelief
from inference.family import FamilyBelief, FamilyStructure

from .config import ConfigError, HypothesisSpec

# Seed-sequence streams: one per source of randomness, so asking a question (which draws an
# answer) never shifts the draws of the person's corrections.
STREAM_SCENARIO, STREAM_REACT, STREAM_ANSWER, STREAM_WRITER, STREAM_POLICY = range(5)


def stable_id(text: str) -> int:
    return zlib.crc32(text.encode("utf-8"))


def rng_of(seed: int, *key: int) -> np.random.Generator:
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
    rng = rng_of(seed, STREAM_SCENARIO, stable_id(base.name), episode, objects_per_episode or 0)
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


def location_table(belief: Belief, objects: Sequence[DomainObject]) -> FloatArray:
    """P(location | object) for many objects, rows in `objects` order: the engine's own
    vectorised table (equal to `belief.predict(LocationOf(obj))` row by row)."""
    return belief.location_table(list(objects))


def scenario_key(domain: str, objects_per_episode: int | None) -> str:
    return domain if objects_per_episode is None else f"{domain}/{objects_per_episode}-objects"
