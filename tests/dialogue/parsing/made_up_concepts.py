"""Small made-up concepts for the tests of the training data's loaders (value words, natural
answers): two training concepts and one dev concept."""

from __future__ import annotations

from dialogue.parsing.training.domains import Concept

FLOW = Concept("flow", ("how it flows",), ("thick", "thin", "set-solid"))
SHADE = Concept("shade", ("the shade",), ("pale", "dark"))
# A dev concept (`is_dev_concept`): held out of training, so its words may not be taught.
WETNESS = Concept("wetness", ("how wet it is", "the moisture"), ("wet", "dry"))
KNOWN = [FLOW, SHADE, WETNESS]
