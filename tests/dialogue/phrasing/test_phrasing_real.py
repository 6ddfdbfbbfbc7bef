"""Phrasing with the real SmolLM2 weights: whichever path wins, the result must validate."""

from __future__ import annotations

import pytest

from dialogue.model.torch_backend import (
    TorchModel,
    load_model,
    phrasing_adapter_dir,
)
from dialogue.phrasing import phrase_question, template_text, validate
from inference.domain import load_domain
from inference.questions import candidate_questions

pytestmark = pytest.mark.model


@pytest.fixture(scope="module")
def model() -> TorchModel:
    """The wording model the service runs: the base weights with the phrasing adapter."""
    return load_model(adapter=phrasing_adapter_dir())


# One question of each kind, spread over the three domains.
CASES = [
    ("dishwasher", "yellow glass cup", "feature"),
    ("pantry", "small spice jar", "hypothesis"),
    ("laundry", "pink silk dress", "state"),
    ("dishwasher", "black metal pot", "location"),
    ("laundry", "black denim trousers", "feature"),
    ("pantry", "large bottle of juice", "location"),
]


@pytest.mark.parametrize(("domain_name", "obj", "kind"), CASES)
def test_phrased_question_validates(
    model: TorchModel, domain_name: str, obj: str, kind: str
) -> None:
    domain = load_domain(domain_name)
    question = next(q for q in candidate_questions(domain, obj) if q.kind == kind)
    # A generous budget: the machine running the tests may be busy; timing is evals' business.
    result = phrase_question(question, domain, model, time_budget_s=5.0)
    assert validate(result.text, question, domain) == ()
    assert result.template == template_text(question, domain)
    if result.path == "model":
        assert result.text in [c.text for c in result.candidates if c.valid]
    else:
        assert result.text == result.template
        assert result.reason
    assert len(result.candidates) == 1  # one greedy candidate, as the service asks


def test_the_phrasing_adapter_words_most_questions_itself(model: TorchModel) -> None:
    """Fine-tuned on made-up domains, it words questions of the shipped ones validly: the model's
    wording, not the template, is what most of these show."""
    shown = []
    for domain_name, obj, kind in CASES:
        domain = load_domain(domain_name)
        question = next(q for q in candidate_questions(domain, obj) if q.kind == kind)
        result = phrase_question(question, domain, model, time_budget_s=5.0)
        shown.append(result.path)
    assert shown.count("model") >= 5, shown
