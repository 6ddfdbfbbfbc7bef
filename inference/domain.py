"""Domains: features, locations, objects and the hypothesis space, loaded from JSON files.

A domain is a frozen value. Validation happens once, here, and every error names the file, the
path inside it and what is wrong, so a person editing a domain file can fix it without reading code.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Mapping, Sequence
from importlib import resources
from itertools import combinations
from pathlib import Path
from typing import Any

from ._domain_checks import (
    MAX_NAME_CHARS,
    as_mapping,
    as_string,
    checked_text,
    only_keys,
    quoted,
    some_items,
)
from ._domain_types import (
    Domain,
    DomainObject,
    ExplicitSpace,
    Feature,
    HypothesisSpace,
    Leaf,
    Location,
    Node,
    PriorName,
    Split,
    Tree,
    TreeFamily,
    node_to_json,
)
from ._errors import DomainError

# Bounds that keep every engine array small: location sets are bitmasks in int64, a feature
# question has 2^features answers, and the family engine holds one row per leaf.
MAX_FEATURES = 6
MAX_VALUES = 100
MAX_LOCATIONS = 60
MAX_OBJECTS = 5_000
# 10^5 trees compile in about 2.5 s and hold about 100 MB; past that the family is the tool.
MAX_TREES = 100_000
# Checked before reading, so a huge file is refused at once (10^5 small trees take 16 MB).
MAX_DOMAIN_BYTES = 32 << 20
MAX_FAMILY_LEAVES = 2_000_000
# A belief's largest arrays: family leaves x locations, or explicit trees x objects, float64 each
# (2M cells = 16 MB an array); past this a session's memory and each turn's time grow too large.
MAX_BELIEF_CELLS = 2_000_000
# Names, ids, labels and values are short: they are shown, matched against answers and put
# into model prompts. A description may be longer.
MAX_DESCRIPTION_CHARS = 1_000


__all__ = [
    "Domain",
    "DomainObject",
    "ExplicitSpace",
    "Feature",
    "HypothesisSpace",
    "Leaf",
    "Location",
    "MAX_BELIEF_CELLS",
    "MAX_DESCRIPTION_CHARS",
    "MAX_DOMAIN_BYTES",
    "MAX_FAMILY_LEAVES",
    "MAX_FEATURES",
    "MAX_LOCATIONS",
    "MAX_NAME_CHARS",
    "MAX_OBJECTS",
    "MAX_TREES",
    "MAX_VALUES",
    "Node",
    "PriorName",
    "Split",
    "Tree",
    "TreeFamily",
    "domain_to_json",
    "load_domain",
    "node_to_json",
    "parse_domain",
    "parse_node",
    "parse_tree",
    "shipped_domain_names",
]

# ---------------------------------------------------------------- loading


def shipped_domain_names() -> list[str]:
    folder = resources.files("inference") / "domains"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".json"))


def load_domain(name_or_path: str | Path, extra_dirs: Sequence[Path] = ()) -> Domain:
    """Load a shipped domain by name, a domain from `extra_dirs` by name, or a file by path."""
    text_name = str(name_or_path)
    candidate = Path(text_name)
    if candidate.suffix == ".json" or candidate.exists():
        if not candidate.is_file():
            raise DomainError(text_name, "", "no such domain file")
        return _load_file(candidate)
    for folder in extra_dirs:
        path = Path(folder) / f"{text_name}.json"
        if path.is_file():
            return _load_file(path)
    shipped = resources.files("inference") / "domains" / f"{text_name}.json"
    if shipped.is_file():
        return parse_domain(
            _read_json(shipped.read_text(encoding="utf-8"), f"{text_name}.json"),
            source=f"{text_name}.json",
        )
    known = ", ".join(shipped_domain_names())
    raise DomainError(text_name, "", f"unknown domain; shipped domains are: {known}")


def _load_file(path: Path) -> Domain:
    try:
        size = path.stat().st_size
        if size > MAX_DOMAIN_BYTES:
            raise DomainError(
                str(path), "", f"file is {size} bytes, more than the limit {MAX_DOMAIN_BYTES}"
            )
        raw = path.read_bytes()
    except OSError as exc:
        raise DomainError(str(path), "", f"cannot read file: {exc}") from exc
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise DomainError(
            str(path), f"byte {exc.start}", f"not UTF-8 text ({exc.reason}); save it as UTF-8"
        ) from None
    return parse_domain(_read_json(text, str(path)), source=str(path))


def _read_json(text: str, source: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise DomainError(
            source, f"line {exc.lineno} column {exc.colno}", f"invalid JSON: {exc.msg}"
        ) from exc
    except RecursionError:
        # Raised inside the decoder, so there is no position; a domain nests a few levels.
        raise DomainError(source, "", "JSON nested too deeply to be a domain") from None


def parse_domain(data: Any, source: str = "<memory>") -> Domain:
    """Validate a decoded domain document and build the `Domain`."""
    top = as_mapping(data, source, "")
    only_keys(
        top,
        {
            "name",
            "description",
            "features",
            "locations",
            "location_groups",
            "layout",
            "objects",
            "hypotheses",
        },
        source,
        "",
    )
    name = as_string(top.get("name"), source, "name")
    description = top.get("description", "")
    if not isinstance(description, str):
        raise DomainError(source, "description", "must be a string")
    if description:
        checked_text(description, source, "description", MAX_DESCRIPTION_CHARS)
    features = _parse_features(top.get("features"), source)
    locations = _parse_locations(top.get("locations"), source)
    location_ids = {loc.id for loc in locations}
    groups = _parse_groups(top.get("location_groups", {}), location_ids, source)
    layout = _parse_layout(top.get("layout"), locations, source)
    raw_objects = top.get("objects")
    if not isinstance(raw_objects, list) or not 1 <= len(raw_objects) <= MAX_OBJECTS:
        raise DomainError(source, "objects", f"must be a list of 1 to {MAX_OBJECTS} objects")
    objects = tuple(
        _parse_object(o, features, source, f"objects[{i}]") for i, o in enumerate(raw_objects)
    )
    seen: set[str] = set()
    for i, obj in enumerate(objects):
        if obj.name in seen:
            raise DomainError(source, f"objects[{i}].name", f"duplicate object name {obj.name!r}")
        seen.add(obj.name)
    hypotheses = _parse_hypotheses(top.get("hypotheses"), features, location_ids, source)
    _check_size(hypotheses, features, len(locations), len(objects), source)
    return Domain(
        name, features, locations, objects, hypotheses, groups, description, source, layout
    )


def _parse_features(raw: Any, source: str) -> tuple[Feature, ...]:
    mapping = as_mapping(raw, source, "features")
    if not mapping:
        raise DomainError(source, "features", "must name at least one feature")
    if len(mapping) > MAX_FEATURES:
        raise DomainError(
            source, "features", f"at most {MAX_FEATURES} features, got {len(mapping)}"
        )
    features = []
    for fname, values in mapping.items():
        path = f"features.{fname[:MAX_NAME_CHARS]}"
        if not fname.strip():
            raise DomainError(source, path, "feature names must be non-empty")
        checked_text(fname, source, path, MAX_NAME_CHARS)
        if not isinstance(values, list) or not values:
            raise DomainError(source, path, "must be a non-empty list of value strings")
        if len(values) > MAX_VALUES:
            raise DomainError(source, path, f"at most {MAX_VALUES} values, got {len(values)}")
        clean = tuple(as_string(v, source, f"{path}[{i}]") for i, v in enumerate(values))
        if len(set(clean)) != len(clean):
            raise DomainError(source, path, f"duplicate values in {list(clean)}")
        features.append(Feature(fname, clean))
    return tuple(features)


def _parse_locations(raw: Any, source: str) -> tuple[Location, ...]:
    if not isinstance(raw, list) or not 2 <= len(raw) <= MAX_LOCATIONS:
        raise DomainError(source, "locations", f"must be a list of 2 to {MAX_LOCATIONS} locations")
    locations = []
    for i, item in enumerate(raw):
        path = f"locations[{i}]"
        entry = as_mapping(item, source, path)
        only_keys(entry, {"id", "label", "in"}, source, path)
        loc_id = as_string(entry.get("id"), source, f"{path}.id")
        label = as_string(entry.get("label", loc_id), source, f"{path}.label")
        raw_phrase = entry.get("in")
        in_phrase = (
            "" if raw_phrase is None else as_string(raw_phrase, source, f"{path}.in").strip()
        )
        if in_phrase:
            # The phrase is what the robot says; the label is what the page shows and what the
            # parser matches answers against: they must name the same place.
            missing = [w for w in _words(label) if w not in _words(in_phrase)]
            if missing:
                raise DomainError(
                    source,
                    f"{path}.in",
                    f"{quoted(in_phrase)} does not name the place: it lacks {missing} of the "
                    f"label {label!r}",
                )
        locations.append(Location(loc_id, label, in_phrase))
    ids = [loc.id for loc in locations]
    for i, loc_id in enumerate(ids):
        if ids.index(loc_id) != i:
            raise DomainError(source, f"locations[{i}].id", f"duplicate location id {loc_id!r}")
    return tuple(locations)


def _parse_groups(
    raw: Any, location_ids: set[str], source: str
) -> tuple[tuple[str, tuple[str, ...]], ...]:
    mapping = as_mapping(raw, source, "location_groups")
    groups = []
    for gname, members in mapping.items():
        path = f"location_groups.{gname[:MAX_NAME_CHARS]}"
        checked_text(gname, source, path, MAX_NAME_CHARS)
        if not isinstance(members, list) or not members:
            raise DomainError(source, path, "must be a non-empty list of location ids")
        for i, member in enumerate(members):
            if member not in location_ids:
                raise DomainError(source, f"{path}[{i}]", f"unknown location {quoted(member)}")
        groups.append((gname, tuple(members)))
    return tuple(groups)


def _parse_layout(
    raw: Any, locations: tuple[Location, ...], source: str
) -> tuple[tuple[str, ...], ...]:
    """Optional `{"rows": [[id, ...], ...]}` (top to bottom, each left to right) or
    `{"order": [id, ...]}` (top to bottom, one column); as rows."""
    if raw is None:
        return ()
    entry = as_mapping(raw, source, "layout")
    only_keys(entry, {"rows", "order"}, source, "layout")
    if len(entry) != 1:
        raise DomainError(source, "layout", "needs exactly one of 'rows' or 'order'")
    ids = [loc.id for loc in locations]
    if "order" in entry:
        order = entry["order"]
        if not isinstance(order, list) or len(order) < 2:
            raise DomainError(source, "layout.order", "must be a list of at least 2 location ids")
        rows_raw: list[Any] = [[item] for item in order]
        paths = [f"layout.order[{i}]" for i in range(len(order))]
    else:
        rows_raw = entry["rows"]
        if not isinstance(rows_raw, list) or not rows_raw:
            raise DomainError(source, "layout.rows", "must be a non-empty list of rows")
        paths = []
        for r, row in enumerate(rows_raw):
            if not isinstance(row, list) or not row:
                raise DomainError(
                    source, f"layout.rows[{r}]", "must be a non-empty list of location ids"
                )
            paths += [f"layout.rows[{r}][{c}]" for c in range(len(row))]
    seen: set[str] = set()
    flat = [item for row in rows_raw for item in row]
    for path, item in zip(paths, flat, strict=True):
        if item not in ids:
            raise DomainError(
                source, path, f"unknown location {quoted(item)}; locations are {some_items(ids)}"
            )
        if item in seen:
            raise DomainError(source, path, f"location {quoted(item)} appears twice in the layout")
        seen.add(item)
    return tuple(tuple(row) for row in rows_raw)


def _parse_object(raw: Any, features: tuple[Feature, ...], source: str, path: str) -> DomainObject:
    entry = as_mapping(raw, source, path)
    only_keys(entry, {"name", "features"}, source, path)
    name = as_string(entry.get("name"), source, f"{path}.name")
    values = as_mapping(entry.get("features"), source, f"{path}.features")
    known = {f.name for f in features}
    for key in values:
        if key not in known:
            raise DomainError(
                source,
                f"{path}.features.{key}",
                f"unknown feature {quoted(key)}; features are {sorted(known)}",
            )
    pairs = []
    for feature in features:
        if feature.name not in values:
            raise DomainError(source, f"{path}.features", f"missing feature {feature.name!r}")
        value = values[feature.name]
        if value not in feature.values:
            raise DomainError(
                source,
                f"{path}.features.{feature.name}",
                f"unknown value {quoted(value)}; values are {some_items(feature.values)}",
            )
        pairs.append((feature.name, value))
    return DomainObject(name, tuple(pairs))


def _parse_hypotheses(
    raw: Any, features: tuple[Feature, ...], location_ids: set[str], source: str
) -> HypothesisSpace:
    entry = as_mapping(raw, source, "hypotheses")
    if "family" in entry:
        only_keys(entry, {"family", "max_features", "prior"}, source, "hypotheses")
        if entry["family"] != "all-trees":
            raise DomainError(
                source,
                "hypotheses.family",
                f"unknown family {quoted(entry['family'])}; the one family is 'all-trees'",
            )
        k = entry.get("max_features", len(features))
        if not isinstance(k, int) or isinstance(k, bool) or not 1 <= k <= len(features):
            raise DomainError(
                source,
                "hypotheses.max_features",
                f"must be an integer from 1 to {len(features)}, got {quoted(k)}",
            )
        prior = entry.get("prior", "uniform")
        if prior not in ("uniform", "simpler-first"):
            raise DomainError(
                source,
                "hypotheses.prior",
                f"must be 'uniform' or 'simpler-first', got {quoted(prior)}",
            )
        return TreeFamily(k, prior)
    only_keys(entry, {"trees"}, source, "hypotheses")
    raw_trees = entry.get("trees")
    if not isinstance(raw_trees, list) or not raw_trees:
        raise DomainError(
            source, "hypotheses", "needs a non-empty 'trees' list or a 'family' entry"
        )
    if len(raw_trees) > MAX_TREES:
        # Checked before building anything: compiling is the slow part of a big file.
        raise DomainError(
            source,
            "hypotheses.trees",
            f"at most {MAX_TREES} trees, got {len(raw_trees)}; use the 'all-trees' family "
            "for larger spaces",
        )
    trees = []
    names: set[str] = set()
    feature_map = {f.name: f for f in features}
    for i, item in enumerate(raw_trees):
        path = f"hypotheses.trees[{i}]"
        tree_entry = as_mapping(item, source, path)
        only_keys(tree_entry, {"name", "tree", "prior"}, source, path)
        name = as_string(tree_entry.get("name"), source, f"{path}.name")
        if name in names:
            raise DomainError(source, f"{path}.name", f"duplicate tree name {name!r}")
        names.add(name)
        prior = tree_entry.get("prior", 1.0)
        if isinstance(prior, bool) or not isinstance(prior, int | float) or not prior > 0:
            raise DomainError(
                source, f"{path}.prior", f"must be a positive number, got {quoted(prior)}"
            )
        root = parse_node(
            tree_entry.get("tree"), feature_map, location_ids, source, f"{path}.tree", ()
        )
        trees.append(Tree(name, root, float(prior)))
    return ExplicitSpace(tuple(trees))


def parse_node(
    raw: Any,
    features: Mapping[str, Feature],
    location_ids: set[str],
    source: str,
    path: str,
    above: tuple[str, ...],
) -> Node:
    """Parse a tree node: a location id (leaf) or {"feature", "branches", "default"}."""
    if isinstance(raw, str):
        if raw not in location_ids:
            raise DomainError(
                source,
                path,
                f"unknown location {quoted(raw)}; locations are {sorted(location_ids)}",
            )
        return Leaf(raw)
    entry = as_mapping(raw, source, path)
    only_keys(entry, {"feature", "branches", "default"}, source, path)
    fname = entry.get("feature")
    if not isinstance(fname, str) or fname not in features:
        raise DomainError(
            source,
            f"{path}.feature",
            f"unknown feature {quoted(fname)}; features are {sorted(features)}",
        )
    if fname in above:
        raise DomainError(
            source, f"{path}.feature", f"feature {quoted(fname)} is already tested above this node"
        )
    if "default" not in entry:
        raise DomainError(source, path, "a split needs a 'default' node")
    branches_raw = as_mapping(entry.get("branches", {}), source, f"{path}.branches")
    branches = []
    for value, child in branches_raw.items():
        if value not in features[fname].values:
            raise DomainError(
                source,
                f"{path}.branches.{value}",
                f"unknown value {quoted(value)} of {quoted(fname)}; "
                f"values are {some_items(features[fname].values)}",
            )
        branches.append(
            (
                value,
                parse_node(
                    child,
                    features,
                    location_ids,
                    source,
                    f"{path}.branches.{value}",
                    (*above, fname),
                ),
            )
        )
    default = parse_node(
        entry["default"], features, location_ids, source, f"{path}.default", (*above, fname)
    )
    return Split(fname, tuple(branches), default)


def domain_to_json(domain: Domain) -> dict[str, Any]:
    """The inverse of `parse_domain` (for storing inline domains)."""
    hyp: dict[str, Any]
    if isinstance(domain.hypotheses, TreeFamily):
        hyp = {
            "family": "all-trees",
            "max_features": domain.hypotheses.max_features,
            "prior": domain.hypotheses.prior,
        }
    else:
        hyp = {
            "trees": [
                {"name": t.name, "tree": t.to_json(), "prior": t.prior}
                for t in domain.hypotheses.trees
            ]
        }
    return {
        "name": domain.name,
        "description": domain.description,
        "features": {f.name: list(f.values) for f in domain.features},
        "locations": [_location_to_json(loc) for loc in domain.locations],
        "location_groups": {g: list(m) for g, m in domain.location_groups},
        **({"layout": {"rows": [list(r) for r in domain.layout]}} if domain.layout else {}),
        "objects": [{"name": o.name, "features": o.as_dict()} for o in domain.objects],
        "hypotheses": hyp,
    }


def _location_to_json(loc: Location) -> dict[str, str]:
    out = {"id": loc.id, "label": loc.label}
    if loc.in_phrase:
        out["in"] = loc.in_phrase
    return out


def _words(text: str) -> list[str]:
    return "".join(ch if ch.isalnum() else " " for ch in text.lower()).split()


def _check_size(
    space: HypothesisSpace,
    features: tuple[Feature, ...],
    n_locations: int,
    n_objects: int,
    source: str,
) -> None:
    """Refuse a hypothesis space whose belief would not fit: too many trees or leaves."""
    if isinstance(space, TreeFamily):
        sizes = [len(f.values) for f in features]
        leaves = sum(
            math.prod(sizes[i] for i in subset)
            for k in range(1, space.max_features + 1)
            for subset in _combinations(len(sizes), k)
        )
        if leaves > MAX_FAMILY_LEAVES or leaves * n_locations > MAX_BELIEF_CELLS:
            raise DomainError(
                source,
                "hypotheses",
                f"the family has {leaves} leaves x {n_locations} locations; at most "
                f"{MAX_FAMILY_LEAVES} leaves and {MAX_BELIEF_CELLS} leaf-locations are allowed "
                "(lower max_features, or use fewer values)",
            )
        return
    n_trees = len(space.trees)
    if n_trees > MAX_TREES or n_trees * n_objects > MAX_BELIEF_CELLS:
        raise DomainError(
            source,
            "hypotheses.trees",
            f"{n_trees} trees x {n_objects} objects; at most {MAX_TREES} trees and "
            f"{MAX_BELIEF_CELLS} tree-objects are allowed",
        )


def _combinations(n: int, k: int) -> Iterator[tuple[int, ...]]:
    return combinations(range(n), k)


def parse_tree(
    domain: Domain, raw: Any, name: str = "true preference", source: str = "<tree>"
) -> Tree:
    """Parse one tree in the domain-file node form against `domain` (e.g. a `--true` tree)."""
    features = {f.name: f for f in domain.features}
    return Tree(name, parse_node(raw, features, set(domain.location_ids), source, "tree", ()))
