"""One question of each kind about the dishwasher's yellow glass cup, for the checks' tests."""

from __future__ import annotations

from dialogue.parsing import AskConfirm, AskFeatures, AskLocation, ParseContext
from inference.domain import load_domain

DISH = load_domain("dishwasher")
CUP = ParseContext.from_domain(DISH, DISH.object("yellow glass cup"))
FEATURES = AskFeatures(("color", "material", "type"))
PLACES = AskLocation(tuple((loc.id, loc.label) for loc in DISH.locations))
CONFIRM = AskConfirm("Do glass items go on the top rack?")
