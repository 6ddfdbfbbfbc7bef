"""The combination's routes (coefficients of their own for answers grounding reads less well),
the fit that chooses them, and the lexicon's intensifiers and English-only reply words."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dialogue.model.fake import FakeLanguageModel
from dialogue.parsing import AskConfirm, AskFeatures, ModelParser, ParseContext, ParseError, ground
from dialogue.parsing._calibration import Calibration, load_calibration, route_of
from dialogue.parsing._items import checks
from dialogue.parsing._output import make_parsed
from dialogue.parsing.training.fit import FitRow, fit_coefficients
from dialogue.parsing.training.fit_items import DevAnswer, Setting, cross_validated, fit_setting

MUG = ParseContext(
    "red ceramic mug",
    (("colour", "red"), ("material", "ceramic")),
    (("colour", ("red", "blue")), ("material", ("ceramic", "glass"))),
)
DRINK = ParseContext(
    "diet cola",
    (("fizziness", "sparkling"), ("sugar_level", "diet")),
    (("fizziness", ("sparkling", "still")), ("sugar_level", ("diet", "full"))),
)
INVOLVED = (0.1, 2.0, 0.0, 0.0)
UNFAMILIAR = (0.2, 1.5, 0.0, 0.0)
ROUTED = Calibration(
    features=(1.0, 0.5, 0.0, 0.0),
    gate=0.8,
    involved=True,
    routes=(("involved", "features", INVOLVED), ("unfamiliar", "features", UNFAMILIAR)),
)


def test_an_answer_takes_its_route_coefficients_and_falls_back_to_its_kind() -> None:
    assert ROUTED.for_answer("features", ("involved", "unfamiliar")) == INVOLVED
    assert ROUTED.for_answer("features", ("unfamiliar",)) == UNFAMILIAR
    assert ROUTED.for_answer("features", ()) == (1.0, 0.5, 0.0, 0.0)
    # No confirm coefficients for the route: the kind's own.
    assert ROUTED.for_answer("confirm", ("involved",)) == ROUTED.confirm
    assert route_of(("gibberish",)) == ""
    assert route_of(("no-evidence", "unfamiliar")) == "no-evidence"


def test_routes_round_trip_and_bad_ones_are_named() -> None:
    assert load_calibration(ROUTED.to_json()) == ROUTED
    data = ROUTED.to_json()
    with pytest.raises(ParseError, match="route 'sideways' must be one of"):
        load_calibration({**data, "routes": {"sideways": {"features": [1, 1, 0, 0]}}})
    with pytest.raises(ParseError, match="unknown kind 'colour'"):
        load_calibration({**data, "routes": {"involved": {"colour": [1, 1, 0, 0]}}})
    with pytest.raises(ParseError, match=r"'routes.involved.features' must be a list of 4"):
        load_calibration({**data, "routes": {"involved": {"features": [1, "x", 0, 0]}}})
    # A calibration written before routes existed still loads, with none.
    old = {k: v for k, v in data.items() if k != "routes"}
    assert load_calibration(old).routes == ()


def test_grounding_marks_features_the_lexicon_does_not_know() -> None:
    drink = AskFeatures(("fizziness", "sugar_level"))
    assert "unfamiliar" in ground("the fizziness", drink, DRINK).flags
    assert "unfamiliar" not in ground("the colour", AskFeatures(("colour", "material")), MUG).flags


def _model_saying(asked: AskFeatures, chosen: set[str]) -> FakeLanguageModel:
    """A fake model whose checks say the answer is clear and names exactly `chosen`."""
    prefs = {}
    for c in checks(asked):
        want = " yes" if c.kind == "clear" or c.subject in chosen else " no"
        for r in c.replies:
            prefs[c.text + r] = 0.0 if r == want else -5.0
    return FakeLanguageModel(preferences=prefs)


def test_the_model_parser_combines_an_involved_answer_with_its_route_coefficients() -> None:
    """Hand-computed: with the route's w_ground = 0.1 the model's reading wins over
    grounding's; with the kind's own coefficients it does not."""
    asked = AskFeatures(("colour", "material"))
    text = "everything except the material"
    g = ground(text, asked, MUG)
    assert route_of(g.flags) == "involved"
    assert g.candidates[int(np.argmax(g.probs))] == ("colour",)
    parser = ModelParser(_model_saying(asked, {"material"}), ROUTED)
    lm = parser.model_log_probs(text, asked, MUG)
    parsed = parser.parse(text, asked, MUG)
    logits = [0.1 * a + 2.0 * b for a, b in zip(g.log_probs, lm, strict=True)]
    top = max(logits)
    total = math.log(sum(math.exp(x - top) for x in logits)) + top
    expected = make_parsed(asked, [math.exp(x - total) for x in logits])  # floors, as parse does
    assert parsed == expected and parsed.value == ("material",)
    unrouted = Calibration(features=ROUTED.features, gate=0.8, involved=True)
    assert ModelParser(parser.model, unrouted).parse(text, asked, MUG).value != ("material",)


def _reference_fit(rows, steps, lr=0.05, l2=0.05):
    """The regression one row at a time, as it was written before it was stacked."""
    prior = np.array([1.0, 0.0, 0.0, 0.0])
    w = prior.copy()
    for _ in range(steps):
        grad = l2 * (w - prior)
        for row in rows:
            x = np.clip(np.array(row.design, dtype=float), -30.0, 30.0)
            z = x @ w
            p = np.exp(z - z.max())
            p /= p.sum()
            grad += (x.T @ p - x[row.target]) / len(rows)
        w -= lr * grad
    return w


def test_the_stacked_fit_equals_the_row_by_row_regression() -> None:
    rng = np.random.default_rng(3)
    rows = []
    for i in range(40):
        n = (3, 5, 9)[i % 3]  # rows of different sizes, as features/confirm/location have
        design = tuple(
            (float(-rng.exponential()), float(-rng.exponential()), float(j == n - 1), float(j == 0))
            for j in range(n)
        )
        rows.append(FitRow("features", design, int(rng.integers(n))))
    assert fit_coefficients(rows, steps=300) == pytest.approx(
        tuple(_reference_fit(rows, 300)), abs=1e-9
    )


def _dev_answer(text: str, asked, context, target: int, lm: tuple[float, ...]) -> DevAnswer:
    from dialogue.parsing import candidates
    from dialogue.parsing.training.fit import design_rows

    g = ground(text, asked, context)
    fit = FitRow(asked.kind, design_rows(g.log_probs, lm, candidates(asked)), target)
    return DevAnswer(g, fit, target)


def test_routes_get_their_own_coefficients_only_with_enough_answers() -> None:
    asked = AskFeatures(("colour", "material"))
    # candidates: (), (colour,), (material,), (colour, material), None
    sure = (math.log(0.01), math.log(0.96), math.log(0.01), math.log(0.01), math.log(0.01))
    involved = [
        _dev_answer("everything except the material", asked, MUG, 1, sure) for _ in range(25)
    ]
    plain = [_dev_answer("hmm, the shade of it", asked, MUG, 1, sure) for _ in range(5)]
    answers = involved + plain
    routed = fit_setting(answers, Setting(0.8, True, True), steps=50)
    assert ("involved", "features") in routed and ("", "features") in routed
    few = fit_setting(involved[:5] + plain, Setting(0.8, True, True), steps=50)
    assert ("involved", "features") not in few  # 5 < MIN_ROUTE_ROWS: fit with the rest
    assert 0.0 <= cross_validated(answers, Setting(0.8, True, True), steps=50) <= 1.0


@pytest.mark.parametrize("text", ["good question, no idea at all", "no clue at all, sorry"])
def test_at_all_stresses_and_is_no_all_cue(text: str) -> None:
    g = ground(text, AskFeatures(("colour", "material")), MUG)
    assert g.candidates[int(np.argmax(g.probs))] is None  # unclear, not both features


def test_after_all_ends_a_self_correction_without_adding_every_feature() -> None:
    g = ground(
        "the colour, no wait, the material after all", AskFeatures(("colour", "material")), MUG
    )
    assert g.candidates[int(np.argmax(g.probs))] == ("material",)


@pytest.mark.parametrize("text", ["oui", "ja", "si", "nein", "non"])
def test_a_reply_word_in_another_language_is_not_read_as_yes_or_no(text: str) -> None:
    """The labelling rule: an answer not in English is unclear, whatever it says."""
    g = ground(text, AskConfirm("Do red items go on the top shelf?"), MUG)
    assert g.candidates[int(np.argmax(g.probs))] is None


@pytest.mark.parametrize(
    ("text", "expected"),
    [("the stuff that matters is the colour", ("colour",)), ("what it's made of", ("material",))],
)
def test_stuff_is_a_filler_not_a_name_of_material(text: str, expected: tuple[str, ...]) -> None:
    g = ground(text, AskFeatures(("colour", "material")), MUG)
    assert g.candidates[int(np.argmax(g.probs))] == expected


@pytest.mark.parametrize(
    ("text", "involved"),
    [
        ("I wouldn't say that's wrong", True),
        ("it's not incorrect", True),
        ("I can't say it isn't", True),
        ("no", False),
        ("nope, it belongs on the bottom shelf", False),
        ("not sure, ask my sister", False),
    ],
)
def test_a_yes_no_answer_that_says_no_twice_is_involved(text: str, involved: bool) -> None:
    g = ground(text, AskConfirm("Do red items go on the top shelf?"), MUG)
    assert ("involved" in g.flags) is involved


def test_an_answer_without_evidence_takes_the_no_evidence_route() -> None:
    g = ground("it could shatter into bits", AskFeatures(("fizziness", "sugar_level")), DRINK)
    assert "no-evidence" in g.flags and "unfamiliar" in g.flags
    assert route_of(g.flags) == "no-evidence"


def test_grounding_is_the_same_in_every_process() -> None:
    """Typo correction breaks ties by the order a table's words were added; that order must not
    follow the process's string hashing (PYTHONHASHSEED), as it once did."""
    import os
    import subprocess
    import sys

    script = (
        "from dialogue.parsing import ground, AskLocation, AskFeatures, ParseContext\n"
        "places = AskLocation((('whites', 'whites basket'), ('darks', 'darks basket'),"
        " ('colours', 'colours basket'), ('delicates', 'delicates bag')))\n"
        "towel = ParseContext('pink towel', (('colour', 'pink'), ('fabric', 'polyester')),"
        " (('colour', ('pink', 'white')), ('fabric', ('polyester', 'wool'))))\n"
        "for text in ('darsk basket', 'the delicate bg', 'whits'):\n"
        "    print(ground(text, places, towel).log_probs)\n"
        "for text in ('the fabrik', 'pinkish colur'):\n"
        "    print(ground(text, AskFeatures(('colour', 'fabric')), towel).log_probs)\n"
    )
    outputs = {
        subprocess.run(
            [sys.executable, "-c", script],
            env={**os.environ, "PYTHONHASHSEED": str(seed)},
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        for seed in range(4)
    }
    assert len(outputs) == 1, outputs
