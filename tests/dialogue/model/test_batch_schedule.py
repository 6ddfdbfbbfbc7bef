"""The LoRA loop's batches: the shuffled order as it always was, and the length-grouped one."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from dialogue.model.lora import LENGTH_WINDOW_BATCHES, batch_schedule


def _lengths(n: int, seed: int = 3) -> list[int]:
    return [int(x) for x in np.random.default_rng(seed).integers(40, 160, size=n)]


def _padding(lengths: list[int], batches: list[list[int]]) -> float:
    padded = sum(max(lengths[i] for i in b) * len(b) for b in batches)
    return 1 - sum(lengths[i] for b in batches for i in b) / padded


def test_the_shuffled_schedule_is_the_seeded_order_wrapping_round_the_end() -> None:
    """What every shipped adapter was trained with: `batch` at a time of one permutation
    drawn from `seed + 1`, carrying on past the end of the data into its start."""
    lengths = _lengths(10)
    order = [int(i) for i in np.random.default_rng(8).permutation(10)]
    batch_at = batch_schedule(lengths, 4, 7, by_length=False)
    assert batch_at(0) == order[0:4]
    assert batch_at(1) == order[4:8]
    assert batch_at(2) == order[8:10] + order[0:2]


def test_grouping_by_length_trains_each_example_once_an_epoch() -> None:
    lengths = _lengths(1000)
    batch_at = batch_schedule(lengths, 16, 0, by_length=True)
    window = 16 * LENGTH_WINDOW_BATCHES
    # 1000 examples: seven full windows of 8 batches, and a last window of 104 = 6 full + 8.
    steps = 7 * LENGTH_WINDOW_BATCHES + 7
    epoch = [batch_at(s) for s in range(steps)]
    seen = Counter(i for b in epoch for i in b)
    assert sorted(seen) == list(range(1000)) and set(seen.values()) == {1}
    assert sorted(len(b) for b in epoch) == [8] + [16] * (steps - 1)
    assert 1000 % window == 104
    # The next epoch repeats the same batches in the same order.
    assert [batch_at(s + steps) for s in range(steps)] == epoch


def test_grouped_batches_pad_less_and_stay_seeded() -> None:
    lengths = _lengths(1024)
    shuffled = batch_schedule(lengths, 16, 0, by_length=False)
    grouped = batch_schedule(lengths, 16, 0, by_length=True)
    plain = [shuffled(s) for s in range(64)]
    sorted_ = [grouped(s) for s in range(64)]
    assert _padding(lengths, sorted_) < _padding(lengths, plain) / 3
    # Each batch comes from one window sorted by length: its members are a run of that window.
    for b in sorted_:
        assert [lengths[i] for i in b] == sorted(lengths[i] for i in b)
    again = batch_schedule(lengths, 16, 0, by_length=True)
    assert [again(s) for s in range(64)] == sorted_
    other = batch_schedule(lengths, 16, 1, by_length=True)
    assert [other(s) for s in range(64)] != sorted_


def test_the_batches_are_not_in_length_order_across_the_epoch() -> None:
    """The epoch's batches are shuffled again, so the loop does not meet the short examples
    first and the long ones last."""
    lengths = list(range(512))
    grouped = batch_schedule(lengths, 8, 0, by_length=True)
    longest = [max(lengths[i] for i in grouped(s)) for s in range(64)]
    assert longest != sorted(longest)


@pytest.mark.parametrize(
    ("lengths", "batch", "message"),
    [([], 4, "no training examples"), ([5, 6], 0, "batch must be at least 1, not 0")],
)
def test_a_bad_schedule_is_refused_by_name(lengths: list[int], batch: int, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        batch_schedule(lengths, batch, 0, by_length=True)
