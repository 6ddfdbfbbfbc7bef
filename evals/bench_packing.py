"""What oneDNN's packed linear layers save a reading, packed and plain taking turns.

    python -m evals.bench_packing [--sets unseen handwritten adversarial hostile] [--threads 2]

Two copies of the shipped parser's model are loaded in float32, one with its decoder's linear
layers packed (`_llama.pack_linears`, what `load_model` does) and one left plain. For each eval
set, every answer the shipped parser reads with the model is read by both, each with its
question prepared first as the service does (untimed), in alternating order so that a drift in
the machine's speed falls on both alike. Prints, per set, the p50 and p95 of each, and how many
readings are the same.
"""

from __future__ import annotations

import argparse

from dialogue.model._llama import can_pack
from dialogue.model.torch_backend import TorchModel, load_model, parser_adapter_dir
from dialogue.parsing import ModelParser, ParsedAnswer, ground
from dialogue.parsing.cases import load_cases
from evals.bench_prepare import DATASETS, SETS, timed_parse
from evals.parse_eval import percentile


def plain_copy(threads: int) -> TorchModel:
    """The parser's model as `load_model` reads it, with its linear layers left as `nn.Linear`s."""
    from dialogue.model._adapters import merged_copy
    from dialogue.model._loading import read_weights
    from dialogue.model.torch_backend import _open_cache

    tokenizer, weights = _open_cache(None, threads, "float32")
    folder = merged_copy(weights, parser_adapter_dir(), lambda f: read_weights(f, "float32"))
    return TorchModel(read_weights(folder, "float32"), tokenizer, name="plain")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m evals.bench_packing", description=__doc__)
    ap.add_argument("--sets", nargs="+", choices=SETS, default=list(SETS))
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    if not can_pack():
        print("this torch has no oneDNN packed linear: nothing to compare")
        return 1
    packed = load_model(adapter=parser_adapter_dir(), threads=args.threads, dtype="float32")
    parsers = {"packed": ModelParser(packed), "plain": ModelParser(plain_copy(args.threads))}
    print(f"{packed.name}, packed against plain, {args.threads} threads")
    for name in args.sets:
        cases = load_cases(DATASETS / f"{name}.jsonl", [DATASETS / "domains"])
        judge = parsers["packed"]
        asked = [c for c in cases if judge.needs_model(ground(c.answer, c.asked, c.context))]
        times: dict[str, list[float]] = {"packed": [], "plain": []}
        same = 0
        for index, case in enumerate(asked):
            readings: list[ParsedAnswer] = []
            order = ("packed", "plain") if index % 2 == 0 else ("plain", "packed")
            for which in order:
                parsers[which].prepare(case.asked, case.context)
                ms, parsed = timed_parse(parsers[which], case)
                times[which].append(ms)
                readings.append(parsed)
            same += int(readings[0].value == readings[1].value)
        if not asked:
            print(f"{name}: no answer asks the model")
            continue
        figures = "; ".join(
            f"{which} p50 {percentile(ms, 0.5):.1f} ms, p95 {percentile(ms, 0.95):.1f} ms"
            for which, ms in times.items()
        )
        print(
            f"{name}: {len(asked)} answers read by the model; {figures}; the same reading "
            f"{same}/{len(asked)}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
