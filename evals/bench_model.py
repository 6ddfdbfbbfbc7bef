"""Time the model seam on this machine, and check each dtype option scores like float32.

    python -m evals.bench_model [--runs 7] [--threads 2] [--skip-cold]

Prints medians over `--runs` runs: cold GGUF conversion (once, into a temporary cache), load
from the conversion cache, a forward over a ~74-token prompt, prefix-cached scoring of 8
candidates of ~8 tokens, and one generation step; then how far each option's scores are from
float32's and whether it ranks the candidates the same way.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from collections.abc import Callable
from typing import Any

from dialogue.model import weights
from dialogue.model.seam import chatml
from dialogue.model.torch_backend import TorchModel, load_model

OPTIONS: dict[str, dict[str, Any]] = {
    "float32": {"dtype": "float32"},
    "bfloat16": {"dtype": "bfloat16"},
    "float32+int8": {"dtype": "float32", "quantize": True},
}

PREFIX = chatml(
    [
        ("system", "You help put household things away. Answer with the place only."),
        ("user", "Where do clean mugs go?"),
        ("assistant", "In the cupboard above the kettle."),
    ],
    add_generation_prompt=False,
)
PROMPT = (
    "<|im_start|>user\nThe person moved the blue glass bowl from the dishwasher's top rack to "
    "the shelf right next to the fridge, and then said that glass things never go in the bottom "
    "drawer because they might break there. Earlier they put the small glass jug on that same "
    "shelf. Where do glass bowls go, and why?<|im_end|>\n<|im_start|>assistant\n"
)
CANDIDATES = [
    "On the shelf next to the fridge.",
    "In the bottom drawer by the oven.",
    "In the cupboard above the kettle.",
    "On the top rack of the dishwasher.",
    "In the sink until they are washed.",
    "Back in the dishwasher's bottom rack.",
    "On the open shelf beside the fridge.",
    "In the pantry with the glass jars.",
]
# Ranking problems for the dtype check: (prefix, prompt, candidates).
RANKING = [
    (PREFIX, PROMPT, CANDIDATES),
    ("", "The capital of France is", [" Paris", " Lyon", " Berlin", " a banana", " purple"]),
    (
        PREFIX,
        "<|im_start|>user\nWhere do forks go?<|im_end|>\n<|im_start|>assistant\n",
        ["In the cutlery drawer.", "In the fridge.", "On the bookshelf.", "Under the bed."],
    ),
    ("", "Water boils at 100 degrees", [" Celsius", " Fahrenheit", " Kelvin", " of love"]),
]


def median_s(fn: Callable[[], object], runs: int) -> float:
    fn()  # warm-up: first calls allocate and pick kernels
    times = []
    for _ in range(runs):
        started = time.perf_counter()
        fn()
        times.append(time.perf_counter() - started)
    return statistics.median(times)


def cold_conversion_s() -> float:
    with tempfile.TemporaryDirectory() as scratch:
        started = time.perf_counter()
        weights.ensure_converted(scratch)
        return time.perf_counter() - started


def timings(model: TorchModel, runs: int) -> dict[str, float]:
    import torch

    from dialogue.model._kv_cache import KvCache

    module = model.module
    ids = torch.tensor([model.encode(PROMPT)])

    def forward() -> Any:
        with torch.inference_mode():
            cache = KvCache()
            out = module.model(input_ids=ids, cache=cache)
            module.lm_head(out.last_hidden_state[:, -1])
            return cache

    cache = forward()

    def step() -> None:
        with torch.inference_mode():
            out = module.model(input_ids=ids[:, -1:], cache=cache)
            module.lm_head(out.last_hidden_state[:, -1])
        cache.crop(1)  # back to the prompt, so every step sees the same length

    model.score(PREFIX, PROMPT, CANDIDATES)  # the prefix is cached from here on
    return {
        "forward_ms": 1000 * median_s(forward, runs),
        "score_8x8_ms": 1000 * median_s(lambda: model.score(PREFIX, PROMPT, CANDIDATES), runs),
        "step_ms": 1000 * median_s(step, runs),
    }


def agreement(model: TorchModel, exact: list[list[float]]) -> tuple[float, bool]:
    """The largest score difference from float32, and whether every ranking is the same."""
    worst, same = 0.0, True
    for (prefix, prompt, candidates), reference in zip(RANKING, exact, strict=True):
        scores = model.score(prefix, prompt, candidates)
        worst = max(worst, *(abs(a - b) for a, b in zip(scores, reference, strict=True)))
        same &= ranks(scores) == ranks(reference)
    return worst, same


def ranks(scores: list[float]) -> list[int]:
    return sorted(range(len(scores)), key=lambda i: -scores[i])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--skip-cold", action="store_true", help="skip the ~20 s conversion")
    args = parser.parse_args()

    tokens = len(load_model(dtype="float32").encode(PROMPT))
    print(
        f"prompt: {tokens} tokens; 8 candidates of ~8 tokens; median of {args.runs} runs; "
        f"{args.threads} threads; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs"
    )
    if not args.skip_cold:
        print(f"cold GGUF conversion: {cold_conversion_s():.1f} s")
    exact: list[list[float]] = []
    for label, options in OPTIONS.items():
        started = time.perf_counter()
        model = load_model(threads=args.threads, **options)
        load_s = time.perf_counter() - started
        if not exact:
            exact = [model.score(*problem) for problem in RANKING]
        row = timings(model, args.runs)
        worst, same = agreement(model, exact)
        print(
            f"{label:>13}: load {load_s:5.2f} s | forward {row['forward_ms']:6.1f} ms | "
            f"score 8x8 {row['score_8x8_ms']:6.1f} ms | step {row['step_ms']:5.1f} ms | "
            f"max |score - fp32| {worst:.3f} | same rankings: {same}"
        )


if __name__ == "__main__":
    main()
