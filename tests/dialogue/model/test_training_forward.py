"""The training loops' forward pass (a shared prefix, rows run in groups of like length) gives
the hidden states, and the gradients, of one right-padded pass over the same batch."""

from __future__ import annotations

import copy
from typing import Any

import pytest

from dialogue.model.torch_backend import common_prefix_len
from dialogue.model.training_forward import (
    hidden_states_at,
    padded_hidden_states_at,
    plan_forward,
)


@pytest.fixture(scope="module")
def base() -> tuple[Any, Any]:
    from dialogue.model.lora import load_base

    model, tokenizer, _ = load_base(1)
    return model, tokenizer


def _rows(tokenizer: Any) -> list[list[int]]:
    """Four rows of different lengths that start with the same instruction line."""
    from dialogue.model.lora import encoder

    encode = encoder(tokenizer)
    prefix = encode("Read what a person answered, then answer each check with yes or no.\n")
    answers = (
        'Answer: "the colour"\ncolour mattered?',
        'Answer: "mostly the size, not the colour at all"\nsize mattered?',
        'Answer: "no"\nYes, no or unsure?',
        'Answer: "whichever one is heavier, I think, or maybe the shape"\nweight mattered?',
    )
    return [prefix + encode(a) for a in answers]


def _reads(rows: list[list[int]], *, one_in_the_prefix: bool) -> list[list[int]]:
    positions = [[len(row) - 1, len(row) - 4] for row in rows]
    positions[2] = []  # a row nothing is read from is not run
    if one_in_the_prefix:
        positions[3] = [5, len(rows[3]) - 1]  # the shared part must stop before position 5
    return positions


@pytest.mark.parametrize("groups", [1, 2, 4])
@pytest.mark.parametrize("one_in_the_prefix", [False, True])
def test_hidden_states_are_those_of_one_padded_pass(
    base: tuple[Any, Any], groups: int, one_in_the_prefix: bool
) -> None:
    import torch

    model, tokenizer = base
    rows = _rows(tokenizer)
    assert common_prefix_len(rows) > 15  # the instruction line is shared, and run once
    positions = _reads(rows, one_in_the_prefix=one_in_the_prefix)
    with torch.inference_mode():
        got = hidden_states_at(model.model, rows, positions, 0, groups=groups)
        want = padded_hidden_states_at(model.model, rows, positions, 0)
    assert got.shape == want.shape == (6, model.config.hidden_size)
    torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-4)


def test_gradients_are_those_of_one_padded_pass(base: tuple[Any, Any]) -> None:
    """The prefix's keys and values are shared by the rows: their gradient is the sum over the
    rows, as in the padded pass. Random A and B matrices, so every LoRA weight has a gradient."""
    import torch
    from peft import LoraConfig, get_peft_model

    from dialogue.model.lora import TARGET_MODULES

    model, tokenizer = base
    config = LoraConfig(
        r=4, lora_alpha=8, target_modules=list(TARGET_MODULES), init_lora_weights=False
    )
    torch.manual_seed(0)
    peft_model = get_peft_model(copy.deepcopy(model), config)
    decoder = peft_model.base_model.model.model
    params = {n: p for n, p in peft_model.named_parameters() if p.requires_grad}
    rows = _rows(tokenizer)
    positions = _reads(rows, one_in_the_prefix=False)

    def gradients(hidden: Any) -> dict[str, Any]:
        peft_model.zero_grad()
        (hidden.pow(2).mean() + hidden[:, :7].sum()).backward()
        return {n: p.grad.clone() for n, p in params.items()}

    got = gradients(hidden_states_at(decoder, rows, positions, 0))
    want = gradients(padded_hidden_states_at(decoder, rows, positions, 0))
    assert len(want) == 30 * 7 * 2  # A and B of every projection of every layer
    scale = max(float(g.abs().max()) for g in want.values())
    assert scale > 0
    for name, grad in want.items():
        torch.testing.assert_close(got[name], grad, rtol=1e-3, atol=1e-5 * scale, msg=name)


def test_bad_reads_are_refused_by_name() -> None:
    rows = [[1, 2, 3], [1, 2, 3]]
    with pytest.raises(ValueError, match="row 1 has 3 tokens: position 3 is outside it"):
        hidden_states_at(None, rows, [[0], [3]], 0)
    with pytest.raises(ValueError, match="row 0 has 3 tokens: position -1 is outside it"):
        hidden_states_at(None, rows, [[-1], [0]], 0)
    with pytest.raises(ValueError, match="no positions to read"):
        hidden_states_at(None, rows, [[], []], 0)
    with pytest.raises(ValueError, match="groups must be at least 1, not 0"):
        hidden_states_at(None, rows, [[0], [0]], 0, groups=0)
    with pytest.raises(ValueError, match="2 rows but positions for 1"):
        hidden_states_at(None, rows, [[0]], 0)


def test_the_plan_shares_the_prefix_up_to_the_first_read_and_groups_rows_by_length() -> None:
    rows = [[1, 2, 3, 4, 5, 6], [1, 2, 3, 9], [1, 2, 3, 4, 7, 8, 9, 9], [1, 2, 8]]
    plan = plan_forward(rows, [[5], [3], [6, 7], []], groups=2)
    assert plan.shared == 3  # [1, 2, 3]: row 3 is read nowhere, so it is not run
    assert plan.groups == ((1, 0), (2,))  # shortest first, split as evenly as they go
    assert plan.token_passes(rows) == 3 + 2 * (6 - 3) + 1 * (8 - 3)
    early = plan_forward(rows, [[5], [1], [6], []], groups=1)
    assert early.shared == 1 and early.groups == ((1, 0, 2),)
    assert early.token_passes(rows) == 1 + 3 * 7


def test_common_prefix_len() -> None:
    assert common_prefix_len([[1, 2, 3], [1, 2, 4], [1, 2, 3, 5]]) == 2
    assert common_prefix_len([[1, 2], [1, 2, 3]]) == 2
    assert common_prefix_len([[4, 2], [1, 2]]) == 0
    assert common_prefix_len([[7, 8, 9]]) == 3
    assert common_prefix_len([]) == 0
