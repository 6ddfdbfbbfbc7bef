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


@dataclass(frozen=True, slots=True)
class Calibration:
    """Coefficients of the combination, per question kind: (w_ground, w_lm, b_unclear, b_none).

    score(c) = w_ground * log P_ground(c) + w_lm * log P_lm(c) + b_unclear [c unclear]
               + b_none [c is the empty feature set]

    The model is consulted only when grounding found no evidence or its top candidate has
    probability below `gate`, and, when `involved` is set, on every answer grounding flags as
    involved (double negations, self-corrections, complements).
    """

    features: tuple[float, float, float, float] = (1.0, 0.3, 0.0, 0.0)
    confirm: tuple[float, float, float, float] = (1.0, 0.3, 0.0, 0.0)
    location: tuple[float, float, float, float] = (1.0, 0.3, 0.0, 0.0)
    gate: float = 0.8
    provenance: tuple[tuple[str, str], ...] = ()
    involved: bool = False

    def for_kind(self, kind: Kind) -> tuple[float, float, float, float]:
        return {"features": self.features, "confirm": self.confirm, "location": self.location}[kind]

    def to_json(self) -> dict[str, Any]:
        return {
            "features": list(self.features),
            "confirm": list(self.confirm),
            "location": list(self.location),
            "gate": self.gate,
            "involved": self.involved,
            "provenance": dict(self.provenance),
        }


CALIBRATION_FILE = "parse_calibration.json"


def load_calibration(data: Mapping[str, Any] | None = None) -> Calibration:
    """The shipped coefficients (dialogue/adapters/parse_calibration.json), or from `data`."""
    if data is None:
        path = resources.files("dialogue") / "adapters" / CALIBRATION_FILE
        if not path.is_file():
            return Calibration()
        data = json.loads(path.read_text(encoding="utf-8"))
    values: dict[str, tuple[float, float, float, float]] = {}
    for kind in ("features", "confirm", "location"):
        raw = data.get(kind)
        if (
            not isinstance(raw, list)
            or len(raw) != 4
            or not all(isinstance(x, int | float) and math.isfinite(x) for x in raw)
        ):
            raise ParseError(
                f"calibration {kind!r} must be a list of 4 finite numbers, got {raw!r}"
            )
        a, b, c, d = (float(x) for x in raw)
        values[kind] = (a, b, c, d)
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
    )


def combine(
    asked: Asked,
    grounding: Sequence[float],
    lm: Sequence[float] | None,
    coefficients: tuple[float, float, float, float],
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
