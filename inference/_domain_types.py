"""The domain's values: features, locations, objects, trees and the hypothesis space.

Frozen dataclasses, built and validated by `inference.domain` (which re-exports them).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

PriorName = Literal["uniform", "simpler-first"]


@dataclass(frozen=True, slots=True)
class Feature:
    name: str
    values: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class Location:
    """A place: its id (what answers and trees name), its label (what is shown), and the phrase
    that says an object is there ("in the whites basket"); an empty phrase means the domain file
    gave none and the wording picks one from the label."""

    id: str
    label: str
    in_phrase: str = ""


@dataclass(frozen=True, slots=True)
class DomainObject:
    """An object to place, with one value for every feature of its domain (in domain order)."""

    name: str
    features: tuple[tuple[str, str], ...]

    def value(self, feature: str) -> str:
        for name, value in self.features:
            if name == feature:
                return value
        raise KeyError(feature)

    def as_dict(self) -> dict[str, str]:
        return dict(self.features)


@dataclass(frozen=True, slots=True)
class Leaf:
    location: str


@dataclass(frozen=True, slots=True)
class Split:
    feature: str
    branches: tuple[tuple[str, Node], ...]
    default: Node

    def child(self, value: str) -> Node:
        for branch_value, node in self.branches:
            if branch_value == value:
                return node
        return self.default


Node = Leaf | Split


@dataclass(frozen=True, slots=True)
class Tree:
    """One reward hypothesis: a decision tree from object features to a location."""

    name: str
    root: Node
    prior: float = 1.0

    def location_of(self, obj: DomainObject) -> str:
        return self.path(obj)[1]

    def relevant_features(self, obj: DomainObject) -> frozenset[str]:
        return self.path(obj)[0]

    def path(self, obj: DomainObject) -> tuple[frozenset[str], str]:
        """The features tested on the way to `obj`'s leaf, and the leaf's location."""
        tested: set[str] = set()
        node = self.root
        while isinstance(node, Split):
            tested.add(node.feature)
            node = node.child(obj.value(node.feature))
        return frozenset(tested), node.location

    def to_json(self) -> Any:
        return node_to_json(self.root)


@dataclass(frozen=True, slots=True)
class ExplicitSpace:
    trees: tuple[Tree, ...]


@dataclass(frozen=True, slots=True)
class TreeFamily:
    """Every tree that splits on all features of a non-empty subset of at most `max_features`."""

    max_features: int
    prior: PriorName = "uniform"


HypothesisSpace = ExplicitSpace | TreeFamily


@dataclass(frozen=True, slots=True)
class Domain:
    name: str
    features: tuple[Feature, ...]
    locations: tuple[Location, ...]
    objects: tuple[DomainObject, ...]
    hypotheses: HypothesisSpace
    location_groups: tuple[tuple[str, tuple[str, ...]], ...] = ()
    description: str = ""
    source: str = field(default="<memory>", compare=False)
    # Where the locations sit, for relative words ("one lower", "the other side"): rows from top
    # to bottom, each from left to right; locations outside it (a door rack) have no position.
    layout: tuple[tuple[str, ...], ...] = ()
    # Derived once: the engine asks for these in its inner loops.
    feature_names: tuple[str, ...] = field(init=False, repr=False, compare=False)
    location_ids: tuple[str, ...] = field(init=False, repr=False, compare=False)
    object_names: tuple[str, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "feature_names", tuple(f.name for f in self.features))
        object.__setattr__(self, "location_ids", tuple(loc.id for loc in self.locations))
        object.__setattr__(self, "object_names", tuple(o.name for o in self.objects))

    def feature(self, name: str) -> Feature:
        for feature in self.features:
            if feature.name == name:
                return feature
        raise KeyError(name)

    def location(self, location_id: str) -> Location:
        for loc in self.locations:
            if loc.id == location_id:
                return loc
        raise KeyError(location_id)

    def object(self, name: str) -> DomainObject:
        try:
            return self.objects[self.object_names.index(name)]
        except ValueError:
            raise KeyError(name) from None

    def position(self, location_id: str) -> tuple[int, int] | None:
        """(row, column) of a location in the layout, or None when the layout leaves it out."""
        for row, ids in enumerate(self.layout):
            if location_id in ids:
                return row, ids.index(location_id)
        return None

    def at_position(self, row: int, column: int) -> str | None:
        """The location at (row, column) of the layout, or None when there is none."""
        if 0 <= row < len(self.layout) and 0 <= column < len(self.layout[row]):
            return self.layout[row][column]
        return None

    def make_object(self, name: str, features: Mapping[str, str]) -> DomainObject:
        """Validate and build an object of this domain (for objects not in the domain file)."""
        from .domain import _parse_object  # the loader validates; it imports these types

        return _parse_object(
            {"name": name, "features": dict(features)}, self.features, self.source, "object"
        )

    def all_objects(self) -> Iterator[DomainObject]:
        """Every combination of feature values, named by its values: the held-out pool."""
        from itertools import product

        for values in product(*(f.values for f in self.features)):
            pairs = tuple(zip(self.feature_names, values, strict=True))
            yield DomainObject(" ".join(values), pairs)

    def with_hypotheses(self, hypotheses: HypothesisSpace) -> Domain:
        return Domain(
            self.name,
            self.features,
            self.locations,
            self.objects,
            hypotheses,
            self.location_groups,
            self.description,
            self.source,
            self.layout,
        )


def node_to_json(node: Node) -> Any:
    if isinstance(node, Leaf):
        return node.location
    return {
        "feature": node.feature,
        "branches": {v: node_to_json(c) for v, c in node.branches},
        "default": node_to_json(node.default),
    }
