"""No held-out eval answer appears in the data the parser's calibration was fit on."""

from __future__ import annotations

import json

import numpy as np

from dialogue.parsing.training.synth import generate
from tests.paths import ROOT

EVAL_FILES = sorted(p.name for p in (ROOT / "evals" / "datasets").glob("*.jsonl"))


def test_every_eval_set_is_checked():
    assert {"handwritten.jsonl", "adversarial.jsonl", "hostile.jsonl", "unseen.jsonl"} <= set(
        EVAL_FILES
    )


def norm(text: str) -> str:
    return " ".join(text.casefold().split())


def test_no_eval_answer_is_in_the_training_data():
    # The documented fit: clarify train-parser (--n 300 --seed 7) (see the calibration's
    # provenance); larger draws of the same generator are checked too.
    training = {
        norm(row["answer"])
        for seed in (7, 0, 1)
        for row in generate(2000 if seed != 7 else 300, np.random.default_rng(seed))
    }
    for name in EVAL_FILES:
        for line in (ROOT / "evals" / "datasets" / name).read_text().splitlines():
            answer = norm(json.loads(line)["answer"])
            assert answer not in training, f"{name}: {answer!r} is also a training answer"


def test_the_calibration_records_its_provenance():
    data = json.loads((ROOT / "dialogue" / "adapters" / "parse_calibration.json").read_text())
    text = json.dumps(data)
    assert "seed" in text and "sha256" in text
