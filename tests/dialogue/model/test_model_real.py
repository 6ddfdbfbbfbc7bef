"""The model seam over the real SmolLM2 weights, offline.

The conversion cache is the real one (weights.cache_root(): $CLARIFY_CACHE_DIR or
~/.cache/clarify), so only the first run ever pays the ~20 s GGUF conversion.
"""

from __future__ import annotations

import math
import socket
import time
from typing import Any

import pytest

from dialogue._errors import ModelError
from dialogue.model import resolve_dtype
from dialogue.model.seam import Generation, chatml
from dialogue.model.torch_backend import TorchModel, common_prefix_len, load_model

pytestmark = pytest.mark.model

PREFIX = chatml([("system", "You answer questions about geography in one word.")], False)
QUESTION = "<|im_start|>user\nWhat is the capital of France?<|im_end|>\n<|im_start|>assistant\n"

CASES = [
    # (prefix, prompt, continuations): chat form, plain text, an empty prefix, a token seam
    # that merges ("The cap" + "ital"), an empty continuation, and an empty prompt.
    (PREFIX, QUESTION, ["Paris", "Lyon", "The capital of France is Paris.", ""]),
    ("", "The capital of France is", [" Paris", " a banana"]),
    ("Geography quiz.\n", "The cap", ["ital of France is Paris", "ybara"]),
    (PREFIX, "", ["<|im_start|>user\nHi", "Hello"]),
]


@pytest.fixture(scope="module")
def offline():
    """No network for the whole module: HF offline mode, and sockets refuse to connect."""

    def refuse(*args, **kwargs):
        raise OSError("network access attempted during a model test")

    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("HF_HUB_OFFLINE", "1")
        patch.setenv("TRANSFORMERS_OFFLINE", "1")
        import huggingface_hub.constants

        patch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)
        patch.setattr(socket.socket, "connect", refuse)
        yield


# One thread: on a shared 2-core machine, two OpenMP threads per process run 5-10x slower.
THREADS = 1


@pytest.fixture(scope="module")
def fp32(offline) -> TorchModel:
    started = time.perf_counter()
    model = load_model(dtype="float32", threads=THREADS)
    print(f"\nfloat32 load (converting on first run): {time.perf_counter() - started:.2f} s")
    return model


@pytest.fixture(scope="module")
def default(offline) -> TorchModel:
    return load_model(threads=THREADS)


def reference_scores(model: TorchModel, prefix, prompt, continuations) -> list[float]:
    """Brute force: one uncached forward per continuation, the full head at every position."""
    import torch

    out = []
    prompt_ids = model.encode(prompt)
    for continuation in continuations:
        ids = model.encode(prompt + continuation)
        seam = 0
        while seam < min(len(ids), len(prompt_ids)) and ids[seam] == prompt_ids[seam]:
            seam += 1
        full = model.encode(prefix) + ids
        start = len(full) - len(ids) + seam
        with torch.inference_mode():
            logits = model.module(input_ids=torch.tensor([full])).logits[0].float()
        log_probs = torch.log_softmax(logits, dim=-1)
        out.append(sum(float(log_probs[i - 1, full[i]]) for i in range(start, len(full))))
    return out


@pytest.mark.parametrize(("prefix", "prompt", "continuations"), CASES)
def test_cached_batched_scores_equal_uncached_ones(fp32, prefix, prompt, continuations):
    expected = reference_scores(fp32, prefix, prompt, continuations)
    first = fp32.score(prefix, prompt, continuations)
    again = fp32.score(prefix, prompt, continuations)  # the prefix is cached by now
    assert first == pytest.approx(expected, abs=1e-4)
    assert again == pytest.approx(expected, abs=1e-4)


CLASSIFY_CASES = [
    # (prefix, segments, choices): the answer read after each marked segment; an empty prefix.
    (
        "Answer each question with yes or no.\n",
        ["Paris is in France.", "\nIs that true?", "\nIs Paris in Spain?"],
        [(), (" yes", " no"), (" yes", " no")],
    ),
    (
        "",
        ["The sky is", " blue", "\nTrue, false or unsure?"],
        [(), (), (" true", " false", " unsure")],
    ),
]


def reference_classify(model: TorchModel, prefix, segments, choices) -> list[list[float]]:
    """Brute force: the whole text uncached, the full head, then the choices renormalised."""
    import torch

    ids = model.encode(prefix)
    rows = []
    for segment, options in zip(segments, choices, strict=True):
        ids += model.encode(segment)
        if options:
            with torch.inference_mode():
                logits = model.module(input_ids=torch.tensor([ids])).logits[0, -1].float()
            picked = torch.tensor([model.encode(c)[0] for c in options])
            rows.append(torch.log_softmax(logits[picked], dim=-1).tolist())
    return rows


@pytest.mark.parametrize(("prefix", "segments", "choices"), CLASSIFY_CASES)
def test_classify_reads_each_mark_as_a_full_uncached_pass_does(fp32, prefix, segments, choices):
    expected = reference_classify(fp32, prefix, segments, choices)
    for _ in range(2):  # the second call runs on the cached prefix
        got = fp32.classify(prefix, segments, choices)
        assert len(got) == len(expected)
        for row, want in zip(got, expected, strict=True):
            assert row == pytest.approx(want, abs=1e-4)
            assert sum(math.exp(x) for x in row) == pytest.approx(1.0)


PREPARED_PREFIX = "Read the answer, then answer each check with yes or no.\n"
HEAD = 'Object: red mug\nQuestion: Which of these mattered: colour, size?\nAnswer: "'
CHECKS = ["\ncolour mattered?", "\nsize mattered?", "\nAnswers the question?"]
YES_NO = [(" yes", " no")] * 3


def _tokens_run(model: TorchModel, call: Any) -> tuple[Any, list[int]]:
    """`call()`'s result, and how many tokens each forward pass of the decoder ran."""
    lengths: list[int] = []

    def count(module: Any, args: Any, kwargs: Any) -> None:
        lengths.append(int(kwargs["input_ids"].shape[1]))

    handle = model.module.model.register_forward_pre_hook(count, with_kwargs=True)
    try:
        return call(), lengths
    finally:
        handle.remove()


@pytest.mark.parametrize(
    ("answer", "prepared"),
    [
        ("the colour", HEAD),  # the whole head is reused
        ("'colour', mostly", HEAD),  # the answer's quote merges into the head's last token
        ("the colour", 'Object: blue plate\nQuestion: Where should it go?\nAnswer: "'),
        ("the colour", HEAD + "the colour"),  # prepared past the first read: stops before it
    ],
)
def test_a_prepared_question_reads_as_an_unprepared_one(fp32, answer, prepared):
    segments = [HEAD + answer + '"', *CHECKS]
    choices = [(), *YES_NO]
    expected = reference_classify(fp32, PREPARED_PREFIX, segments, choices)
    fp32.forget_prepared()  # nothing prepared by the cases before
    fp32.classify(PREPARED_PREFIX, segments, choices)  # the prefix is cached by now
    _, unprepared = _tokens_run(fp32, lambda: fp32.classify(PREPARED_PREFIX, segments, choices))
    fp32.prepare(PREPARED_PREFIX, prepared)
    got, run = _tokens_run(fp32, lambda: fp32.classify(PREPARED_PREFIX, segments, choices))
    for row, want in zip(got, expected, strict=True):
        assert row == pytest.approx(want, abs=1e-4)
    last = fp32.encode(PREPARED_PREFIX)[-1:]
    row_ids = last + [i for segment in segments for i in fp32.encode(segment)]
    shared = common_prefix_len([row_ids, last + fp32.encode(prepared)])
    # The first check's last token is read: it is always run.
    first_read = len(last + fp32.encode(segments[0]) + fp32.encode(segments[1])) - 1
    assert unprepared == [len(row_ids)]
    assert run == [len(row_ids) - min(shared, first_read)]
    assert run[0] < unprepared[0]


def test_prepared_questions_are_kept_in_a_small_lru(fp32, monkeypatch):
    from dialogue.model._kv_cache import Lru

    monkeypatch.setattr(fp32, "_prepared", Lru(2))
    heads = [HEAD.replace("red", colour) for colour in ("green", "grey", "pink")]
    for head in heads:
        fp32.prepare(PREPARED_PREFIX, head)
    assert [text for _, text in fp32._prepared.keys()] == heads[1:]
    # prepared again: the most recent, nothing run
    _, run = _tokens_run(fp32, lambda: fp32.prepare(PREPARED_PREFIX, heads[1]))
    assert run == []
    assert [text for _, text in fp32._prepared.keys()] == [heads[2], heads[1]]
    fp32.prepare(PREPARED_PREFIX, "")  # the prefix alone
    assert len(fp32._prepared) == 2


def test_classify_refuses_a_choice_of_several_tokens_and_mismatched_lists(default):
    with pytest.raises(ModelError, match="one token"):
        default.classify("", ["Is it?"], [(" yes", " absolutely not")])
    with pytest.raises(ModelError, match="2 segments but 1 choice lists"):
        default.classify("", ["a", "b"], [()])
    with pytest.raises(ModelError, match="segment 1 is empty"):
        default.classify("", ["a", ""], [(), (" yes", " no")])


def test_reusing_a_prefix_does_not_mutate_its_cache(fp32):
    before = fp32.score(PREFIX, QUESTION, ["Paris"])
    fp32.score(PREFIX, QUESTION + "Long detour " * 10, ["a", "bb", "ccc"])
    fp32.generate(PREFIX, QUESTION, max_new_tokens=5, time_budget_s=10.0, num_samples=3)
    assert fp32.score(PREFIX, QUESTION, ["Paris"]) == pytest.approx(before, abs=1e-6)


def test_default_dtype_ranks_like_float32(fp32, default):
    for prefix, prompt, continuations in CASES:
        exact = fp32.score(prefix, prompt, continuations)
        fast = default.score(prefix, prompt, continuations)
        assert sorted(range(len(exact)), key=exact.__getitem__) == sorted(
            range(len(fast)), key=fast.__getitem__
        )
        assert fast == pytest.approx(exact, abs=0.5)


def test_sensible_continuation_scores_higher(default):
    paris, nonsense = default.score("", "The capital of France is", [" Paris", " purple sock"])
    assert paris > nonsense
    paris, lyon = default.score(PREFIX, QUESTION, ["Paris", "Banana"])
    assert paris > lyon


def test_empty_prefix_and_prompt_are_refused(default):
    with pytest.raises(ModelError, match="nothing to condition on"):
        default.score("", "", ["x"])
    with pytest.raises(ModelError, match="nothing to condition on"):
        default.generate("", "", max_new_tokens=3, time_budget_s=1.0)
    assert default.score("", "", []) == []


def test_generate_answers_and_respects_max_new_tokens(default):
    (answer,) = default.generate(
        PREFIX, QUESTION, max_new_tokens=20, time_budget_s=30.0, temperature=0
    )
    assert "Paris" in answer.text
    assert answer.stopped in ("eos", "stop")
    assert answer.log_prob < 0
    samples = default.generate(
        "", "Once upon a time", max_new_tokens=4, time_budget_s=30.0, num_samples=3, stop=()
    )
    assert len(samples) == 3
    assert all(s.n_tokens <= 4 for s in samples)
    assert all(s.stopped == "max_tokens" for s in samples if s.n_tokens == 4)


def test_generate_stops_at_the_time_budget(default):
    def timed(**kwargs: Any) -> tuple[list[Generation], float]:
        started = time.perf_counter()
        samples = default.generate("", "Here is a very long story.", stop=(), **kwargs)
        return samples, time.perf_counter() - started

    _, one_token_s = timed(max_new_tokens=1, time_budget_s=30.0)
    samples, elapsed = timed(max_new_tokens=500, time_budget_s=0.5)
    print(f"\n0.5 s budget: {elapsed:.2f} s, {samples[0].n_tokens} tokens; 1: {one_token_s:.2f} s")
    assert samples[0].stopped == "time"
    assert samples[0].n_tokens < 500
    # The prompt forward always runs and a step starts only if the last one still fits, so the
    # overrun is about one prompt forward plus one step; scaled by it for a loaded machine.
    assert elapsed < 0.5 + 2 * one_token_s + 0.25


def test_generate_is_deterministic_for_a_seed(default):
    def run(seed: int):
        return default.generate(
            "",
            "My favourite colour is",
            max_new_tokens=8,
            time_budget_s=30.0,
            num_samples=4,
            temperature=1.0,
            seed=seed,
            stop=(),
        )

    assert run(3) == run(3)
    assert len({s.text for seed in range(4) for s in run(seed)}) > 1


def test_samples_that_end_early_leave_the_batch_cleanly(default):
    samples = default.generate(
        PREFIX,
        QUESTION,
        max_new_tokens=12,
        time_budget_s=30.0,
        num_samples=6,
        temperature=1.5,
        seed=7,
        stop=(".", " "),
    )
    assert len({s.n_tokens for s in samples}) > 1  # they really did finish at different steps
    for sample in samples:
        assert 1 <= sample.n_tokens <= 12
        assert "." not in sample.text and " " not in sample.text
        assert sample.stopped in ("eos", "stop", "max_tokens")


def test_concurrent_calls_are_serialised(default):
    from concurrent.futures import ThreadPoolExecutor

    problems = [case for case in CASES for _ in range(2)]
    expected = [default.score(*case) for case in problems]
    with ThreadPoolExecutor(max_workers=4) as pool:
        got = list(pool.map(lambda case: default.score(*case), problems))
    assert got == [pytest.approx(e, abs=1e-6) for e in expected]


def test_greedy_samples_agree(default):
    samples = default.generate(
        PREFIX, QUESTION, max_new_tokens=8, time_budget_s=30.0, num_samples=3, temperature=0
    )
    assert len({s.text for s in samples}) == 1


def test_stop_strings_cut_the_text(default):
    (sample,) = default.generate(
        "", "1, 2, 3, 4,", max_new_tokens=30, time_budget_s=30.0, temperature=0, stop=(",",)
    )
    assert sample.stopped == "stop"
    assert "," not in sample.text


@pytest.mark.parametrize(
    "messages",
    [
        [("user", "Where do the mugs go?")],
        [("system", "Be brief."), ("user", "Hi"), ("assistant", "Hello"), ("user", "Bye")],
        [("user", "Multi\nline\n\ncontent")],
    ],
)
@pytest.mark.parametrize("add_generation_prompt", [True, False])
def test_chatml_matches_the_tokenizer_template(offline, messages, add_generation_prompt):
    from transformers import PreTrainedTokenizerFast

    from dialogue.model.weights import ensure_converted

    # transformers' tokenizer, for its chat template: serving reads the tokens without it.
    template = PreTrainedTokenizerFast.from_pretrained(ensure_converted(), local_files_only=True)
    expected = template.apply_chat_template(
        [{"role": r, "content": c} for r, c in messages],
        tokenize=False,
        add_generation_prompt=add_generation_prompt,
    )
    assert chatml(messages, add_generation_prompt) == expected


def test_loading_from_the_conversion_cache_works(offline, default):
    started = time.perf_counter()
    again = load_model(threads=THREADS)
    print(f"\nload from the conversion cache: {time.perf_counter() - started:.2f} s")
    assert again.score("", "The capital of France is", [" Paris"]) == pytest.approx(
        default.score("", "The capital of France is", [" Paris"]), abs=1e-6
    )


def test_the_model_in_its_own_process_answers_as_in_this_one():
    """The service runs the model in a child process: same weights, same numbers."""
    from dialogue.model.process import ModelProcess
    from dialogue.model.torch_backend import parser_adapter_dir, phrasing_adapter_dir

    reader = load_model(threads=THREADS, adapter=parser_adapter_dir())
    words = load_model(threads=THREADS, adapter=phrasing_adapter_dir())
    # The weights are the same to the bit (the child reads the saved merge, this process merges
    # at load), but float32 products on an AVX2 CPU differ in the last bits with the arrays'
    # alignment in memory (measured: up to 1.6e-5 nats).
    close = 1e-6 if resolve_dtype("auto") == "bfloat16" else 1e-4
    with ModelProcess(threads=THREADS) as process:
        process.wait_ready(timeout_s=300)
        # The service's pair: the phrasing adapter's copy words, the parser's copy reads.
        assert process.name == f"{words.name}; reading with {reader.name}"
        for prefix, prompt, continuations in CASES:
            assert process.score(prefix, prompt, continuations) == pytest.approx(
                words.score(prefix, prompt, continuations), abs=close
            )
        for prefix, segments, choices in CLASSIFY_CASES:
            assert process.classify(prefix, segments, choices) == [
                pytest.approx(row, abs=close) for row in reader.classify(prefix, segments, choices)
            ]
        kwargs = {"max_new_tokens": 8, "time_budget_s": 30.0, "num_samples": 2, "seed": 5}
        ours = words.generate(PREFIX, QUESTION, **kwargs)
        theirs = process.generate(PREFIX, QUESTION, **kwargs)
        assert [g.text for g in theirs] == [g.text for g in ours]
        assert [g.log_prob for g in theirs] == pytest.approx([g.log_prob for g in ours], abs=close)
