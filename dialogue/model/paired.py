"""One `LanguageModel` over two copies of the weights, each fine-tuned for one task.

The parser's adapter (`dialogue/adapters/parser-lora`) is trained to read an answer's checks
(`classify`); the phrasing adapter (`dialogue/adapters/phrasing-lora`) to word a question
(`generate`, and `score` with it). Each stays with the task it was trained and measured on. The
service holds both behind this one seam, so the layers above ask for what they need and the
right copy answers.
"""

from __future__ import annotations

from collections.abc import Sequence

from dialogue.model.seam import Generation, LanguageModel


class PairedModel:
    """`score` and `generate` on `base` (the wording copy); `classify` and `prepare` on
    `reader`."""

    def __init__(self, base: LanguageModel, reader: LanguageModel) -> None:
        self.base = base
        self.reader = reader
        self.name = f"{base.name}; reading with {reader.name}"

    def score(self, prefix: str, prompt: str, continuations: Sequence[str]) -> list[float]:
        return self.base.score(prefix, prompt, continuations)

    def classify(
        self, prefix: str, segments: Sequence[str], choices: Sequence[Sequence[str]]
    ) -> list[list[float]]:
        return self.reader.classify(prefix, segments, choices)

    def prepare(self, prefix: str, text: str) -> None:
        self.reader.prepare(prefix, text)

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
        return self.base.generate(
            prefix,
            prompt,
            max_new_tokens=max_new_tokens,
            time_budget_s=time_budget_s,
            num_samples=num_samples,
            temperature=temperature,
            seed=seed,
            stop=stop,
            hints=hints,
        )
