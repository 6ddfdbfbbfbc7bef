"""Shared fixtures: small domains that can be enumerated tree by tree."""

from __future__ import annotations

from typing import Any

import pytest

from inference import Domain, parse_domain


def small_domain_json(
    n_values: tuple[int, ...] = (2, 2, 2),
    n_locations: int = 2,
    max_features: int | None = None,
    prior: str = "uniform",
    explicit: list[dict[str, Any]] | None = None,
) -> dict[str, Any]:
    features = {f"f{i}": [f"v{i}{j}" for j in range(n)] for i, n in enumerate(n_values)}
    locations = [{"id": f"L{k}", "label": f"place {k}"} for k in range(n_locations)]
    objects = []
    from itertools import product

    for values in product(*features.values()):
        objects.append(
            {"name": " ".join(values), "features": dict(zip(features, values, strict=True))}
        )
    hypotheses: dict[str, Any]
    if explicit is not None:
        hypotheses = {"trees": explicit}
    else:
        hypotheses = {
            "family": "all-trees",
            "max_features": max_features or len(n_values),
            "prior": prior,
        }
    return {
        "name": "small",
        "features": features,
        "locations": locations,
        "location_groups": {"first two": ["L0", "L1"]} if n_locations > 2 else {},
        "objects": objects,
        "hypotheses": hypotheses,
    }


def small_domain(**kwargs: Any) -> Domain:
    return parse_domain(small_domain_json(**kwargs), source="small.json")


@pytest.fixture
def two_tree_domain() -> Domain:
    """Two trees that disagree on one object: hand-computable posteriors."""
    return parse_domain(
        {
            "name": "two",
            "features": {"color": ["red", "blue"], "material": ["glass", "metal"]},
            "locations": [
                {"id": "A", "label": "left"},
                {"id": "B", "label": "right"},
                {"id": "C", "label": "middle"},
                {"id": "D", "label": "back"},
            ],
            "objects": [
                {"name": "red glass", "features": {"color": "red", "material": "glass"}},
                {"name": "blue glass", "features": {"color": "blue", "material": "glass"}},
            ],
            "hypotheses": {
                "trees": [
                    {
                        "name": "by colour",
                        "tree": {"feature": "color", "branches": {"red": "A"}, "default": "B"},
                    },
                    {
                        "name": "by material",
                        "tree": {"feature": "material", "branches": {"glass": "B"}, "default": "A"},
                    },
                ]
            },
        },
        source="two.json",
    )
