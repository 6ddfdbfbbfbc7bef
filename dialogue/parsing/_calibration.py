"""Calibration: the coefficients that combine grounding with the model, and the combination."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from typing import Any

from dialogue.parsing._asked import Asked, Kind, ParseError
from dialogue.parsing._output import _log_softmax, candidates

Coefficients = tuple[float, float, float, float]


@dataclass(frozen=True, slots=True)
class Calibration:
    """Coefficients of the combination, per question kind: (w_ground, w_lm, b_unclear, b_none).

    score(c) = w_ground * log P_ground(c) + w_lm * log P_lm(c) + b_unclear [c unclear]
               + b_none [c is the empty feature set]

    The model is consulted only when grounding found no evidence or its top candidate has
    probability below `gate`, and, when `involved` is set, on every answer grounding flags as
    involved (double negations, self-corrections, complements).

    `routes` holds coefficients of their own for answers that grounding reads less well than
    most, by the grounding flag that marks them (`ROUTES`, first match wins): "involved"
    answers, answers in which grounding found no evidence, and feature answers to a question
    whose features the lexicon does not know ("unfamiliar": grounding has only the domain's
    exact names and values to go on). A route or kind it does not list uses the kind's
    coefficients above.
    """

    features: Coefficients = (1.0, 0.3, 0.0, 0.0)
    confirm: Coefficients = (1.0, 0.3, 0.0, 0.0)
    location: Coefficients = (1.0, 0.3, 0.0, 0.0)
    gate: float = 0.8
    provenance: tuple[tuple[str, str], ...] = ()
    involved: bool = False
    routes: tuple[tuple[str, Kind, Coefficients], ...] = ()

    def for_kind(self, kind: Kind) -> Coefficients:
        return {"features": self.features, "confirm": self.confirm, "location": self.location}[kind]

    def for_answer(self, kind: Kind, flags: Sequence[str]) -> Coefficients:
        """The coefficients for one answer: its route's, where the calibration has them."""
        route = route_of(flags)
        for name, k, coefficients in self.routes:
            if name == route and k == kind:
                return coefficients
        return self.for_kind(kind)

    def to_json(self) -> dict[str, Any]:
        routes: dict[str, dict[str, list[float]]] = {}
        for name, kind, coefficients in self.routes:
            routes.setdefault(name, {})[kind] = list(coefficients)
        return {
            "features": list(self.features),
            "confirm": list(self.confirm),
            "location": list(self.location),
            "gate": self.gate,
            "involved": self.involved,
            "routes": routes,
            "provenance": dict(self.provenance),
        }


# Grounding flags with coefficients of their own, most specific first. With no evidence,
# grounding's distribution is its prior for an answer it cannot read, not a reading.
ROUTES = ("involved", "no-evidence", "unfamiliar")


def route_of(flags: Sequence[str]) -> str:
    """The route of an answer by grounding's flags: the first of `ROUTES` it has, else ""."""
    return next((r for r in ROUTES if r in flags), "")


CALIBRATION_FILE = "parse_calibration.json"


def load_calibration(data: Mapping[str, Any] | None = None) -> Calibration:
    """The shipped coefficients (dialogue/adapters/parse_calibration.json), or from `data`."""
    if data is None:
        path = resources.files("dialogue") / "adapters" / CALIBRATION_FILE
        if not path.is_file():
            return Calibration()
        data = json.loads(path.read_text(encoding="utf-8"))
    values = {k: _coefficients(k, data.get(k)) for k in ("features", "confirm", "location")}
    raw_routes = data.get("routes", {})
    if not isinstance(raw_routes, dict):
        raise ParseError(f"calibration 'routes' must be an object, got {raw_routes!r}")
    routes: list[tuple[str, Kind, Coefficients]] = []
    for name, per_kind in raw_routes.items():
        if name not in ROUTES or not isinstance(per_kind, dict):
            raise ParseError(
                f"calibration route {name!r} must be one of {ROUTES} and map kinds to "
                f"coefficients, got {per_kind!r}"
            )
        for kind, raw in per_kind.items():
            if kind not in ("features", "confirm", "location"):
                raise ParseError(f"calibration route {name!r} names an unknown kind {kind!r}")
            routes.append((name, kind, _coefficients(f"routes.{name}.{kind}", raw)))
    gate = data.get("gate", 0.8)
    if not isinstance(gate, int | float) or not 0 <= gate <= 1:
        raise ParseError(f"calibration 'gate' must be a number in [0, 1], got {gate!r}")
    involved = data.get("involved", False)
    if not isinstance(involved, bool):
        raise ParseError(f"calibration 'involved' must be true or false, got {involved!r}")
    prov = data.get("provenance", {})
    provenance = tuple((str(k), str(v)) for k, v in prov.items()) if isinstance(prov, dict) else ()
    return Calibration(
        values["features"],
        values["confirm"],
        values["location"],
        float(gate),
        provenance,
        involved,
        tuple(routes),
    )


def _coefficients(name: str, raw: object) -> Coefficients:
    if (
        not isinstance(raw, list)
        or len(raw) != 4
        or not all(isinstance(x, int | float) and math.isfinite(x) for x in raw)
    ):
        raise ParseError(f"calibration {name!r} must be a list of 4 finite numbers, got {raw!r}")
    a, b, c, d = (float(x) for x in raw)
    return (a, b, c, d)


def combine(
    asked: Asked,
    grounding: Sequence[float],
    lm: Sequence[float] | None,
    coefficients: Coefficients,
) -> list[float]:
    """The calibrated combination, as normalised log-probabilities over `candidates(asked)`."""
    w_g, w_lm, b_unclear, b_none = coefficients
    cands = candidates(asked)
    logits = []
    for i, c in enumerate(cands):
        x = w_g * grounding[i]
        if lm is not None:
            x += w_lm * lm[i]
        if c is None:
            x += b_unclear
        elif c == ():
            x += b_none
        logits.append(x)
    return _log_softmax(logits)
