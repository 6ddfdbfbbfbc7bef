"""Greedy decoding with prompt lookup: the guesses, and that it decodes as greedy decoding does."""

from __future__ import annotations

import pytest

from dialogue.model._lookup import MAX_DRAFT, draft_tokens


def test_the_draft_follows_the_latest_earlier_occurrence_of_the_longest_tail() -> None:
    # ... 7 8 9 | 5 6 ... 7 8 9 → after the trigram 7 8 9 came 5 6
    assert draft_tokens([1, 7, 8, 9, 5, 6, 2, 7, 8, 9]) == [5, 6, 2, 7, 8, 9]
    # The latest occurrence wins among equal n-grams.
    assert draft_tokens([4, 1, 4, 2, 4]) == [2, 4]
    # No earlier occurrence of any tail: no guess.
    assert draft_tokens([1, 2, 3]) == []
    assert draft_tokens([]) == [] and draft_tokens([5]) == []
    assert len(draft_tokens([3] + list(range(40)) + [3])) == MAX_DRAFT


@pytest.mark.model
def test_lookup_decodes_what_step_by_step_greedy_decoding_does() -> None:
    """In float32 the many-token passes round as the one-token ones do: the same tokens."""
    import torch

    from dialogue.model.torch_backend import load_model, phrasing_adapter_dir
    from dialogue.phrasing import phrase_prompt
    from dialogue.phrasing._wordings import wordings
    from inference.domain import load_domain
    from inference.questions import candidate_questions

    model = load_model(dtype="float32", adapter=phrasing_adapter_dir())
    domain = load_domain("pantry")
    questions = candidate_questions(domain, domain.objects[0].name)[:4]
    for question in questions:
        prefix, prompt = phrase_prompt(question, domain)
        for hints in ((), tuple(wordings(question, domain))):
            (fast,) = model.generate(
                prefix,
                prompt,
                max_new_tokens=30,
                time_budget_s=30.0,
                temperature=0.0,
                stop=("?",),
                hints=hints,
            )
            ids = model.encode(prefix) + model.encode(prompt)
            slow: list[int] = []
            with torch.inference_mode():
                for _ in range(fast.n_tokens):
                    logits = model.module(input_ids=torch.tensor([ids + slow])).logits[0, -1]
                    slow.append(int(logits.argmax()))
            assert model.decode(slow).startswith(fast.text), (fast.text, model.decode(slow))
            assert fast.stopped == "stop"
