"""Phrasing questions: templates, validation rules, and choosing among scripted model candidates.

No weights here: `FakeLanguageModel` scripts the generations, and a small local stub sets scores.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dialogue._errors import ModelError
from dialogue.model.fake import FakeLanguageModel, GenerateCall
from dialogue.model.prompts import render, template_names
from dialogue.model.seam import Generation
from dialogue.phrasing import (
    MAX_WORDS,
    Candidate,
    Failure,
    PhrasedQuestion,
    PhrasingError,
    choose,
    phrase_prompt,
    phrase_question,
    reask_text,
    template_text,
    validate,
)
from dialogue.phrasing._templates import possessive
from inference.domain import Domain, load_domain
from inference.evidence import (
    FeatureQuestion,
    HypothesisQuestion,
    LocationQuestion,
    Question,
    StateQuestion,
)
from inference.questions import candidate_questions
from tests.golden import assert_golden

DOMAINS = ("dishwasher", "pantry", "laundry")


@pytest.fixture(scope="module")
def dishwasher() -> Domain:
    return load_domain("dishwasher")


@pytest.fixture(scope="module")
def pantry() -> Domain:
    return load_domain("pantry")


@pytest.fixture(scope="module")
def laundry() -> Domain:
    return load_domain("laundry")


CUP = "yellow glass cup"
FEATURE_Q = FeatureQuestion(CUP, ("color", "material", "type"))
HYPOTHESIS_Q = HypothesisQuestion(
    CUP,
    (("material", "glass"),),
    ("Q1", "Q2"),
    "top rack",
    (CUP, "blue glass mug", "red glass cup"),
)
STATE_Q = StateQuestion(CUP, "Q1")
LOCATION_Q = LocationQuestion(CUP)


def rules(failures: Sequence[Failure]) -> set[str]:
    return {f.rule for f in failures}


def phrase_scripted(
    question: Question, domain: Domain, texts: Sequence[str]
) -> tuple[PhrasedQuestion, FakeLanguageModel]:
    fake = FakeLanguageModel(scripted=texts)
    # The fake's tokens are characters, so give it room for a whole sentence.
    result = phrase_question(question, domain, fake, num_candidates=len(texts), max_new_tokens=200)
    return result, fake


# ---------------------------------------------------------------- golden templates

GOLDEN_TEMPLATES = [
    (
        "dishwasher",
        FEATURE_Q,
        "Which mattered for where the yellow glass cup goes: its color, material or type?",
    ),
    (
        "dishwasher",
        FeatureQuestion(CUP, ("material", "type")),
        "Which mattered for where the yellow glass cup goes: its material or type?",
    ),
    (
        "dishwasher",
        FeatureQuestion(CUP, ("color",)),
        "Did the color of the yellow glass cup matter for where it goes?",
    ),
    ("dishwasher", HYPOTHESIS_Q, "Do glass items go on the top rack?"),
    (
        "dishwasher",
        HypothesisQuestion(
            "red ceramic bowl",
            (("color", "red"), ("type", "bowl")),
            ("Q4",),
            "bottom rack, right",
            ("red ceramic bowl",),
        ),
        "Do red bowls go on the right of the bottom rack?",
    ),
    (
        "dishwasher",
        HypothesisQuestion(CUP, (), ("Q2", "Q4"), "right side", ()),
        "Does everything go on the right side?",
    ),
    (
        "dishwasher",
        STATE_Q,
        "Is the yellow glass cup placed correctly on the left of the top rack?",
    ),
    ("dishwasher", LOCATION_Q, "Where should the yellow glass cup go?"),
    (
        "pantry",
        FeatureQuestion("small spice jar", ("category", "packaging", "size")),
        "Which mattered for where the small spice jar goes: its category, packaging or size?",
    ),
    (
        "pantry",
        HypothesisQuestion(
            "small spice jar",
            (("category", "spice"), ("packaging", "jar"), ("size", "small")),
            ("top", "middle"),
            "upper shelves",
            ("small spice jar",),
        ),
        "Do small spice jars go on the upper shelves?",
    ),
    (
        "pantry",
        StateQuestion("small can of beans", "door"),
        "Is the small can of beans placed correctly on the door rack?",
    ),
    ("pantry", LocationQuestion("large flour bag"), "Where should the large flour bag go?"),
    (
        "laundry",
        FeatureQuestion("black denim trousers", ("colour", "fabric", "garment")),
        "Which mattered for where the black denim trousers go: "
        "their colour, fabric, or kind of garment?",
    ),
    (
        "laundry",
        FeatureQuestion("pink silk dress", ("fabric",)),
        "Did the fabric of the pink silk dress matter for where it goes?",
    ),
    (
        "laundry",
        HypothesisQuestion(
            "pink silk dress",
            (("fabric", "silk"), ("garment", "dress")),
            ("delicates",),
            "delicates bag",
            ("pink silk dress",),
        ),
        "Do silk dresses go in the delicates bag?",
    ),
    (
        "laundry",
        HypothesisQuestion(
            "white cotton shirt",
            (("colour", "white"),),
            ("whites", "darks", "colours"),
            "machine wash",
            ("white cotton shirt", "white cotton towel"),
        ),
        "Do white items go in the machine wash?",
    ),
    (
        "laundry",
        StateQuestion("grey cotton socks", "darks"),
        "Are the grey cotton socks placed correctly in the darks basket?",
    ),
    ("laundry", LocationQuestion("red wool sweater"), "Where should the red wool sweater go?"),
]


@pytest.mark.parametrize(("domain_name", "question", "expected"), GOLDEN_TEMPLATES)
def test_template_text_golden(domain_name: str, question: Question, expected: str) -> None:
    assert template_text(question, load_domain(domain_name)) == expected


GOLDEN_REASKS = [
    (
        "dishwasher",
        FEATURE_Q,
        "Sorry, I didn't catch that. Which mattered for where the yellow glass cup goes: "
        "its color, material or type? You can name more than one.",
    ),
    (
        "dishwasher",
        FeatureQuestion(CUP, ("type",)),
        "Sorry, I didn't catch that. Did the type of the yellow glass cup matter for where it "
        "goes? Please say yes, no or not sure.",
    ),
    (
        "dishwasher",
        HYPOTHESIS_Q,
        "Sorry, I didn't catch that. Do glass items go on the top rack? "
        "Please say yes, no or not sure.",
    ),
    (
        "dishwasher",
        STATE_Q,
        "Sorry, I didn't catch that. Is the yellow glass cup placed correctly on the left of "
        "the top rack? Please say yes, no or not sure.",
    ),
    (
        "dishwasher",
        LOCATION_Q,
        "Sorry, I didn't catch that. Where should the yellow glass cup go? The places are: "
        "top rack left, top rack right, bottom rack left, or bottom rack right.",
    ),
    (
        "pantry",
        LocationQuestion("small spice jar"),
        "Sorry, I didn't catch that. Where should the small spice jar go? The places are: "
        "top shelf, middle shelf, bottom shelf, or door rack.",
    ),
]


@pytest.mark.parametrize(("domain_name", "question", "expected"), GOLDEN_REASKS)
def test_reask_text_golden(domain_name: str, question: Question, expected: str) -> None:
    assert reask_text(question, load_domain(domain_name)) == expected


@pytest.mark.parametrize(
    "question",
    [
        FeatureQuestion(CUP, ("shape",)),
        FeatureQuestion(CUP, ()),
        StateQuestion(CUP, "Q9"),
        HypothesisQuestion(CUP, (("material", "glass"),), ("Q9",), "nowhere", ()),
        HypothesisQuestion(CUP, (("weight", "heavy"),), ("Q1",), "top rack, left", ()),
    ],
)
def test_template_rejects_questions_that_do_not_fit_the_domain(
    question: Question, dishwasher: Domain
) -> None:
    with pytest.raises(PhrasingError):
        template_text(question, dishwasher)


def every_question(domain_name: str) -> list[Question]:
    domain = load_domain(domain_name)
    return [q for obj in domain.objects for q in candidate_questions(domain, obj.name)]


@pytest.mark.parametrize("domain_name", DOMAINS)
@pytest.mark.parametrize("kind", ["feature", "hypothesis", "state", "location"])
def test_every_template_passes_its_own_validation(domain_name: str, kind: str) -> None:
    """The fallback must always be a valid phrasing: every candidate question of every object."""
    domain = load_domain(domain_name)
    questions = [q for q in every_question(domain_name) if q.kind == kind]
    assert questions
    bad = {
        template_text(q, domain): validate(template_text(q, domain), q, domain) for q in questions
    }
    assert {text: f for text, f in bad.items() if f} == {}


@pytest.mark.parametrize("domain_name", DOMAINS)
def test_reask_text_starts_with_an_apology_and_holds_the_template(domain_name: str) -> None:
    domain = load_domain(domain_name)
    for question in every_question(domain_name):
        text = reask_text(question, domain)
        assert text.startswith("Sorry, I didn't catch that. ")
        assert template_text(question, domain) in text


# ---------------------------------------------------------------- validation: generic rules


@pytest.mark.parametrize(
    ("text", "rule"),
    [
        ("", "empty"),
        ("   ", "empty"),
        ("Which mattered for the yellow glass cup:\nits color, material or type?", "newline"),
        (
            "<|im_start|>Which mattered for the yellow glass cup: its color, material or type?",
            "markup",
        ),
        ("Which mattered for the yellow glass cup: its {{ color }}, material or type?", "markup"),
        (
            "Question: which mattered for the yellow glass cup: its color, material or type?",
            "markup",
        ),
        ("Which mattered for the yellow glass cup: its color, material or type.", "not_question"),
        ("The robot placed a yellow glass cup.", "not_question"),
        ("Which mattered? The yellow glass cup's color, material or type?", "several_questions"),
        ("Did the color, material or type of the cup, the color, material matter?", "repeated"),
        (
            "Which one of these things really mattered the most for where the yellow glass cup "
            "ends up going when you tidy up: its color, its material or its type?",
            "too_long",
        ),
    ],
)
def test_generic_rules(text: str, rule: str, dishwasher: Domain) -> None:
    assert rule in rules(validate(text, FEATURE_Q, dishwasher))


def test_too_long_counts_words(dishwasher: Domain) -> None:
    filler = " ".join(["really"] * (MAX_WORDS - 12))
    ok = f"Did its color, material or type {filler} matter for the yellow glass cup?"
    assert len(ok.split()) <= MAX_WORDS
    assert "too_long" not in rules(validate(ok, FEATURE_Q, dishwasher))
    assert "too_long" in rules(
        validate(ok.replace("Did", "Did really really"), FEATURE_Q, dishwasher)
    )


# ---------------------------------------------------------------- validation: by kind


@pytest.mark.parametrize(
    ("domain_name", "question", "text", "expected"),
    [
        # Valid rewordings, with synonyms (colour/color, kind/type, made of/material).
        (
            "dishwasher",
            FEATURE_Q,
            "Was it the colour, the material or the kind of the yellow glass cup that mattered?",
            set(),
        ),
        (
            "dishwasher",
            FEATURE_Q,
            "Did the cup's color, what it is made of or its type decide where it goes?",
            set(),
        ),
        (
            "dishwasher",
            FEATURE_Q,
            "Does the material of the yellow glass cup matter for where it goes?",
            {"feature_missing"},
        ),
        (
            "dishwasher",
            FeatureQuestion(CUP, ("color", "material")),
            "Which mattered for the yellow glass cup: its color, material or type?",
            {"feature_extra"},
        ),
        (
            "dishwasher",
            FEATURE_Q,
            "Which mattered for it: its color, material or type?",
            {"object_missing"},
        ),
        (
            "dishwasher",
            FEATURE_Q,
            "Which mattered for the red glass cup: its color, material or type?",
            {"value_extra"},
        ),
        (
            "dishwasher",
            FEATURE_Q,
            "Did its color, material or type put the yellow glass cup on the top rack?",
            {"location_extra"},
        ),
        (
            "pantry",
            FeatureQuestion("small spice jar", ("category", "packaging", "size")),
            "Was it the kind, the container or the size of the spice jar that mattered?",
            set(),
        ),
        (
            "pantry",
            FeatureQuestion("small spice jar", ("packaging", "size")),
            "Was it the type, the container or the size of the spice jar that mattered?",
            {"feature_extra"},
        ),
        (
            "laundry",
            FeatureQuestion("pink silk dress", ("colour", "fabric")),
            "Did the color or the material of the pink silk dress matter?",
            set(),
        ),
        (
            "laundry",
            FeatureQuestion("pink silk dress", ("colour", "fabric")),
            "Did the color or the kind of fabric of the pink silk dress matter?",
            set(),
        ),
        (
            "laundry",
            FeatureQuestion("pink silk dress", ("colour", "fabric")),
            "Did the colour, fabric or kind of clothing of the dress matter?",
            {"feature_extra"},
        ),
        (
            "laundry",
            FeatureQuestion("pink silk dress", ("colour",)),
            "Did the pink silk dress go in the colours basket because of its colour?",
            {"location_extra"},
        ),
    ],
)
def test_feature_question_rules(
    domain_name: str, question: Question, text: str, expected: set[str]
) -> None:
    assert rules(validate(text, question, load_domain(domain_name))) == expected


@pytest.mark.parametrize(
    ("domain_name", "question", "text", "expected"),
    [
        ("dishwasher", HYPOTHESIS_Q, "Should glass items go on the top rack?", set()),
        (
            "dishwasher",
            HYPOTHESIS_Q,
            "Do glass things like the red glass cup belong on the top rack?",
            set(),
        ),
        ("dishwasher", HYPOTHESIS_Q, "Should items go on the top rack?", {"value_missing"}),
        ("dishwasher", HYPOTHESIS_Q, "Should glass cups go on the top rack?", {"value_extra"}),
        (
            "dishwasher",
            HYPOTHESIS_Q,
            "Do glass and plastic items go on the top rack?",
            {"value_extra"},
        ),
        ("dishwasher", HYPOTHESIS_Q, "Do glass items go on the rack?", {"target_missing"}),
        (
            "dishwasher",
            HYPOTHESIS_Q,
            "Do glass items go on the top rack or the bottom rack?",
            {"location_extra"},
        ),
        (
            "dishwasher",
            HYPOTHESIS_Q,
            "Do glass items go on the top rack, left?",
            {"location_extra"},
        ),
        ("dishwasher", HYPOTHESIS_Q, "Don't glass items go on the top rack?", {"negated"}),
        ("dishwasher", HYPOTHESIS_Q, "Does glass items belong on the top rack?", {"agreement"}),
        (
            "dishwasher",
            HypothesisQuestion(CUP, (), ("Q1", "Q2"), "top rack", (CUP,)),
            "Do everything go on the top rack?",
            {"agreement"},
        ),
        ("dishwasher", HYPOTHESIS_Q, "Should glass items not go on the top rack?", {"negated"}),
        (
            "dishwasher",
            HypothesisQuestion(CUP, (("material", "glass"),), ("Q1",), "top rack, left", (CUP,)),
            "Do glass items belong on the left side of the top rack?",
            set(),
        ),
        (
            "pantry",
            HypothesisQuestion(
                "large flour bag",
                (("category", "baking"),),
                ("top", "middle"),
                "upper shelves",
                ("large flour bag",),
            ),
            "Should baking items be kept on the upper shelves?",
            set(),
        ),
        (
            "pantry",
            HypothesisQuestion(
                "large flour bag",
                (("category", "baking"),),
                ("top",),
                "top shelf",
                ("large flour bag",),
            ),
            "Should baking items go on the top or bottom shelf?",
            {"location_extra"},
        ),
        (
            "pantry",
            HypothesisQuestion(
                "small spice jar",
                (("category", "spice"), ("packaging", "jar")),
                ("door",),
                "door rack",
                ("small spice jar",),
            ),
            "Do spice jars belong on the door rack?",
            set(),
        ),
        (
            "laundry",
            HypothesisQuestion(
                "pink silk dress",
                (("fabric", "silk"), ("garment", "dress")),
                ("delicates",),
                "delicates bag",
                ("pink silk dress",),
            ),
            "Should silk dresses be washed in the delicates bag?",
            set(),
        ),
        (
            "laundry",
            HypothesisQuestion(
                "white cotton shirt",
                (("colour", "white"),),
                ("whites",),
                "whites basket",
                ("white cotton shirt",),
            ),
            "Do white items go in the whites basket?",
            set(),
        ),
        (
            "laundry",
            HypothesisQuestion(
                "white cotton shirt",
                (("colour", "white"),),
                ("whites",),
                "whites basket",
                ("white cotton shirt",),
            ),
            "Do white items go in the whites or darks basket?",
            {"location_extra"},
        ),
    ],
)
def test_hypothesis_question_rules(
    domain_name: str, question: Question, text: str, expected: set[str]
) -> None:
    assert rules(validate(text, question, load_domain(domain_name))) == expected


@pytest.mark.parametrize(
    ("domain_name", "question", "text", "expected"),
    [
        (
            "dishwasher",
            STATE_Q,
            "Is the top rack, left the right place for the yellow glass cup?",
            {"location_extra"},
        ),  # "right" reads as the other side: rejected, not risked
        ("dishwasher", STATE_Q, "Does the yellow glass cup belong on the top rack, left?", set()),
        ("dishwasher", STATE_Q, "Does the cup belong on the left of the top rack?", set()),
        (
            "dishwasher",
            STATE_Q,
            "Does the yellow glass cup belong on the top rack?",
            {"target_missing"},
        ),
        (
            "dishwasher",
            STATE_Q,
            "Does the yellow glass cup belong on the bottom rack, left?",
            {"target_missing", "location_extra"},
        ),
        ("dishwasher", STATE_Q, "Does it belong on the top rack, left?", {"object_missing"}),
        (
            "laundry",
            StateQuestion("grey cotton socks", "darks"),
            "Does the grey cotton socks belong in the darks basket?",
            {"agreement"},
        ),
        (
            "laundry",
            StateQuestion("red wool sweater", "colours"),
            "Does the red wool sweater please the colours basket?",
            {"verb_missing"},
        ),
        (
            "dishwasher",
            STATE_Q,
            "Isn't the yellow glass cup placed well on the top rack, left?",
            {"negated"},
        ),
        (
            "pantry",
            StateQuestion("small can of beans", "door"),
            "Did I put the can of beans in the right place, the door rack?",
            set(),
        ),
        (
            "pantry",
            FeatureQuestion("small can of beans", ("size", "packaging")),
            "Was it the small can of beans's size or packaging that decided where it goes?",
            {"possessive"},
        ),
        (
            "pantry",
            FeatureQuestion("small can of beans", ("size", "packaging")),
            "Was it the small can's size or packaging that decided where it goes?",
            set(),
        ),
        (
            "pantry",
            StateQuestion("small can of beans", "door"),
            "Did I put the beans on the door rack or the top shelf?",
            {"location_extra"},
        ),
        (
            "laundry",
            StateQuestion("grey cotton socks", "darks"),
            "Do the grey cotton socks belong in the darks basket?",
            set(),
        ),
        (
            "laundry",
            StateQuestion("grey cotton socks", "darks"),
            "Do the grey wool socks belong in the darks basket?",
            {"value_extra"},
        ),
    ],
)
def test_state_question_rules(
    domain_name: str, question: Question, text: str, expected: set[str]
) -> None:
    assert rules(validate(text, question, load_domain(domain_name))) == expected


@pytest.mark.parametrize(
    ("domain_name", "question", "text", "expected"),
    [
        ("dishwasher", LOCATION_Q, "Where would you like me to put the yellow glass cup?", set()),
        ("dishwasher", LOCATION_Q, "Where does the cup belong?", set()),
        (
            "dishwasher",
            LOCATION_Q,
            "Should the yellow glass cup go on the top rack?",
            {"location_extra"},
        ),
        ("dishwasher", LOCATION_Q, "Where should I put it?", {"object_missing"}),
        (
            "laundry",
            LocationQuestion("black wool socks"),
            "Where does the black wool socks go?",
            {"agreement"},
        ),
        (
            "laundry",
            LocationQuestion("white cotton shirt"),
            "Where can I get a beautiful white cotton shirt?",
            {"verb_missing"},
        ),
        (
            "pantry",
            LocationQuestion("medium bag of crisps"),
            "Where should the bag of crisps go?",
            set(),
        ),
        (
            "pantry",
            LocationQuestion("medium bag of crisps"),
            "Should the crisps go on the top shelf, middle shelf, bottom shelf or door rack?",
            set(),
        ),
        (
            "laundry",
            LocationQuestion("black wool socks"),
            "Where do the black wool socks go?",
            set(),
        ),
        (
            "laundry",
            LocationQuestion("black wool socks"),
            "Do the black socks go in the darks basket?",
            {"location_extra"},
        ),
    ],
)
def test_location_question_rules(
    domain_name: str, question: Question, text: str, expected: set[str]
) -> None:
    assert rules(validate(text, question, load_domain(domain_name))) == expected


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_naming_another_place_always_invalidates_a_place_question(data: st.DataObject) -> None:
    """Property: adding 'or <another place>' to a valid hypothesis or state question breaks it."""
    domain = load_domain(data.draw(st.sampled_from(DOMAINS)))
    obj = data.draw(st.sampled_from([o.name for o in domain.objects]))
    questions = [q for q in candidate_questions(domain, obj) if q.kind in ("hypothesis", "state")]
    question = data.draw(st.sampled_from(questions))
    if isinstance(question, HypothesisQuestion):
        wanted = set(question.locations)
    else:
        assert isinstance(question, StateQuestion)
        wanted = {question.location}
    others = [loc for loc in domain.locations if loc.id not in wanted]
    other = data.draw(st.sampled_from(others))
    text = template_text(question, domain)
    assert validate(text, question, domain) == ()
    assert "location_extra" in rules(
        validate(f"{text[:-1]} or the {other.label}?", question, domain)
    )


# ---------------------------------------------------------------- golden prompts

# Exact renders of each prompts/phrase_*.j2 with fixed inputs live in tests/golden/prompts/
# (regenerate with CLARIFY_REGEN_GOLDEN=1, see tests/golden/__init__.py).
GOLDEN_PROMPTS = [
    (
        "phrase_feature.j2",
        {
            "object": "blue mug",
            "choices": "color, type",
            "draft": "Which mattered for where the blue mug goes: its color or type?",
        },
    ),
    (
        "phrase_hypothesis.j2",
        {
            "object": "blue mug",
            "items": "blue items",
            "place": "top rack",
            "draft": "Do blue items go on the top rack?",
        },
    ),
    (
        "phrase_state.j2",
        {
            "object": "blue mug",
            "place": "top rack, left",
            "draft": "Is the blue mug placed correctly on the top rack, left?",
        },
    ),
    (
        "phrase_location.j2",
        {
            "object": "blue mug",
            "draft": "Where should the blue mug go?",
        },
    ),
]


@pytest.mark.parametrize(("name", "variables"), GOLDEN_PROMPTS)
def test_prompt_template_golden(name: str, variables: dict[str, str]) -> None:
    assert_golden(f"prompts/{name.removesuffix('.j2')}.txt", render(name, **variables))


def test_every_phrasing_template_has_a_golden_render() -> None:
    phrasing = {n for n in template_names() if n.startswith("phrase_")}
    assert phrasing == {name for name, _ in GOLDEN_PROMPTS}


def test_prompt_splits_into_a_cached_prefix_and_this_question(dishwasher: Domain) -> None:
    prefix, prompt = phrase_prompt(LOCATION_Q, dishwasher)
    assert prompt == (
        "<|im_start|>user\n"
        "Object: yellow glass cup\n"
        "Reword: Where should the yellow glass cup go?<|im_end|>\n"
        "<|im_start|>assistant\n"
    )
    assert prefix.startswith("<|im_start|>system\nYou reword a robot's question")
    # The prefix is the system turn alone: the adapter was trained on a short prompt without
    # few-shot examples, so there is no example to copy.
    assert prefix.endswith("Reply with one short question.<|im_end|>\n")
    assert prefix.count("<|im_start|>") == 1


# ---------------------------------------------------------------- the prompt


@pytest.mark.parametrize("domain_name", DOMAINS)
def test_prefix_depends_only_on_the_kind(domain_name: str, dishwasher: Domain) -> None:
    """One cached prefix per kind, whatever the domain or object."""
    domain = load_domain(domain_name)
    for question in every_question(domain_name):
        prefix, prompt = phrase_prompt(question, domain)
        reference = next(q for q in every_question("dishwasher") if q.kind == question.kind)
        assert prefix == phrase_prompt(reference, dishwasher)[0]
        assert question.object in prompt or isinstance(question, HypothesisQuestion)
        assert prompt.endswith("<|im_start|>assistant\n")


@pytest.mark.parametrize("kind", ["feature", "hypothesis", "state", "location"])
def test_the_cached_prefix_names_nothing_from_a_shipped_domain(kind: str) -> None:
    """The instructions are the same for every domain: nothing in them to copy."""
    domain = load_domain("dishwasher")
    question = next(q for q in every_question("dishwasher") if q.kind == kind)
    prefix, _ = phrase_prompt(question, domain)
    text = prefix.lower()
    for name in DOMAINS:
        other = load_domain(name)
        words = {o.name for o in other.objects} | {loc.label for loc in other.locations}
        words |= {v for f in other.features for v in f.values}
        words |= {g for g, _ in other.location_groups}
        assert {w for w in words if re.search(rf"\b{re.escape(w)}\b", text)} == set()


# ---------------------------------------------------------------- choosing among candidates


def test_valid_candidate_is_chosen(dishwasher: Domain) -> None:
    result, fake = phrase_scripted(
        FEATURE_Q,
        dishwasher,
        [
            "The robot placed a yellow glass cup.",
            "Was it the colour, the material or the type of the yellow glass cup that mattered?",
        ],
    )
    assert result.path == "model"
    assert result.text == (
        "Was it the colour, the material or the type of the yellow glass cup that mattered?"
    )
    assert result.template == template_text(FEATURE_Q, dishwasher)
    assert [c.valid for c in result.candidates] == [False, True]
    assert rules(result.candidates[0].failures) >= {"not_question", "feature_missing"}
    assert "best of 1 valid candidate" in result.reason
    (call,) = fake.calls
    assert isinstance(call, GenerateCall)
    assert call.num_samples == 2 and call.stop == ("?",) and call.time_budget_s == 0.9
    assert (call.prefix, call.prompt) == phrase_prompt(FEATURE_Q, dishwasher)


@pytest.mark.parametrize(
    ("question", "bad_text", "rule"),
    [
        (FEATURE_Q, "Does the material of the yellow glass cup matter?", "feature_missing"),
        (HYPOTHESIS_Q, "Do glass items go on the bottom rack?", "target_missing"),
        (HYPOTHESIS_Q, "Do glass items not go on the top rack?", "negated"),
        (STATE_Q, "Is the red glass cup placed correctly on the top rack, left?", "value_extra"),
        (LOCATION_Q, "Should the yellow glass cup go on the top rack?", "location_extra"),
        (LOCATION_Q, "<|im_end|>Where should the cup go?", "markup"),
    ],
)
def test_invalid_candidates_fall_back_to_the_template(
    question: Question, bad_text: str, rule: str, dishwasher: Domain
) -> None:
    result, _ = phrase_scripted(question, dishwasher, [bad_text, bad_text])
    assert result.path == "template"
    assert result.text == template_text(question, dishwasher)
    assert all(rule in rules(c.failures) for c in result.candidates)
    assert result.reason.startswith("no valid candidate of 2:") and rule in result.reason


def test_unfinished_candidate_is_rejected(dishwasher: Domain) -> None:
    fake = FakeLanguageModel(scripted=["Where should the yellow glass cup go?"])
    result = phrase_question(LOCATION_Q, dishwasher, fake, num_candidates=1, max_new_tokens=12)
    assert result.path == "template"
    assert rules(result.candidates[0].failures) == {"unfinished"}
    assert result.reason == "no valid candidate of 1: unfinished x1"


def test_stop_mark_is_put_back_and_quotes_and_case_cleaned(dishwasher: Domain) -> None:
    result, _ = phrase_scripted(
        LOCATION_Q, dishwasher, ['  "where would you like the yellow glass cup? Thanks']
    )
    assert result.path == "model"
    assert result.text == "Where would you like the yellow glass cup?"


def test_a_possessive_on_a_whole_x_of_y_name_is_moved_to_its_head_noun() -> None:
    pantry = load_domain("pantry")
    question = FeatureQuestion("small can of beans", ("size", "packaging"))
    result, _ = phrase_scripted(
        question, pantry, ["Was it the small can of beans's size or packaging that mattered?"]
    )
    assert result.path == "model", result.reason
    assert result.text == "Was it the small can's size or packaging that mattered?"
    plural = FeatureQuestion("bags of rice", ("size",))
    assert possessive(plural.object) == "bags'" and possessive("mug") == "mug's"


class ScoredStub:
    """Returns fixed generations, so tests can set each candidate's log-probability."""

    name = "stub"

    def __init__(
        self, generations: Sequence[Generation] = (), error: Exception | None = None
    ) -> None:
        self._generations = list(generations)
        self._error = error

    def score(self, prefix: str, prompt: str, continuations: Sequence[str]) -> list[float]:
        raise NotImplementedError

    def classify(
        self, prefix: str, segments: Sequence[str], choices: Sequence[Sequence[str]]
    ) -> list[list[float]]:
        raise NotImplementedError

    def prepare(self, prefix: str, text: str) -> None:
        raise NotImplementedError

    def generate(
        self,
        prefix: str,
        prompt: str,
        *,
        max_new_tokens: int,
        time_budget_s: float,
        num_samples: int = 1,
        temperature: float = 0.7,
        seed: int = 0,
        stop: Sequence[str] = ("\n",),
        hints: Sequence[str] = (),
    ) -> list[Generation]:
        if self._error is not None:
            raise self._error
        return self._generations[:num_samples]


def test_best_valid_candidate_by_log_prob_per_token(dishwasher: Domain) -> None:
    generations = [
        Generation("Where does the yellow glass cup belong", -6.0, 8, "stop"),  # -0.75/token
        Generation("Where should the yellow glass cup go", -4.0, 8, "stop"),  # -0.5/token
        Generation("Where should I put the yellow glass cup, please", -3.0, 10, "stop"),  # -0.3
        Generation("Where should it go", -0.5, 5, "stop"),  # best score, but invalid
    ]
    result = phrase_question(LOCATION_Q, dishwasher, ScoredStub(generations), num_candidates=4)
    assert result.path == "model"
    assert result.text == "Where should I put the yellow glass cup, please?"
    assert [c.valid for c in result.candidates] == [True, True, True, False]
    assert result.candidates[2].score == pytest.approx(-0.3)
    assert "best of 3 valid candidates (of 4)" in result.reason


def test_ties_keep_the_first_candidate() -> None:
    first = Candidate("A?", -1.0, 2, "stop", ())
    second = Candidate("B?", -2.0, 4, "stop", ())
    assert choose(LOCATION_Q, "T?", (first, second)).text == "A?"


def test_model_error_falls_back_to_the_template(dishwasher: Domain) -> None:
    result = phrase_question(STATE_Q, dishwasher, ScoredStub(error=ModelError("out of memory")))
    assert result.path == "template"
    assert result.text == template_text(STATE_Q, dishwasher)
    assert result.reason == "model error: out of memory"
    assert result.candidates == ()


def test_no_candidates_asked_for_uses_the_template(dishwasher: Domain) -> None:
    fake = FakeLanguageModel(scripted=["Where should the yellow glass cup go?"])
    result = phrase_question(LOCATION_Q, dishwasher, fake, num_candidates=0)
    assert (result.path, result.reason) == ("template", "no candidates were asked for")
    assert fake.calls == []


@pytest.mark.parametrize("kwargs", [{"num_candidates": -1}, {"time_budget_s": 0.0}])
def test_bad_arguments_raise(kwargs: dict[str, float], dishwasher: Domain) -> None:
    with pytest.raises(PhrasingError):
        phrase_question(LOCATION_Q, dishwasher, FakeLanguageModel(), **kwargs)  # type: ignore[arg-type]


def test_seed_and_budget_reach_the_model(dishwasher: Domain) -> None:
    fake = FakeLanguageModel(scripted=["Where should the yellow glass cup go?"])
    phrase_question(LOCATION_Q, dishwasher, fake, rng_seed=7, time_budget_s=0.5)
    (call,) = fake.calls
    assert isinstance(call, GenerateCall)
    # One greedy candidate by default, with the kind's usual wordings as decoding hints.
    assert (call.seed, call.time_budget_s, call.num_samples, call.temperature) == (7, 0.5, 1, 0.0)
    assert "Where should I put the yellow glass cup?" in call.hints


@pytest.mark.parametrize("domain_name", DOMAINS)
def test_template_echo_is_accepted_for_every_kind(domain_name: str) -> None:
    """A model that echoes the draft produces a valid phrasing, for each kind in each domain."""
    domain = load_domain(domain_name)
    obj = domain.objects[0].name
    for kind in ("feature", "hypothesis", "state", "location"):
        question = next(q for q in candidate_questions(domain, obj) if q.kind == kind)
        result, _ = phrase_scripted(question, domain, [template_text(question, domain)])
        assert (result.path, result.text) == ("model", template_text(question, domain))
