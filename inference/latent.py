"""Latent quantities of a hypothesis that evidence and questions depend on.

Every observation the engine handles is a likelihood over one of these, so each belief engine
needs just two operations per kind: the predictive distribution of the quantity and an update
by a likelihood vector over its values.
"""

from __future__ import annotations

from dataclasses import dataclass

from .domain import DomainObject


@dataclass(frozen=True, slots=True)
class LocationOf:
    """Where the hypothesis puts `obj`; values are location indices in domain order."""

    obj: DomainObject


@dataclass(frozen=True, slots=True)
class RelevantFeatures:
    """The features tested on `obj`'s path; values are bitmasks over domain features."""

    obj: DomainObject


@dataclass(frozen=True, slots=True)
class AllIn:
    """Whether every one of `objs` goes to a location in `location_mask`; values: 0 no, 1 yes."""

    objs: tuple[DomainObject, ...]
    location_mask: int


Latent = LocationOf | RelevantFeatures | AllIn
