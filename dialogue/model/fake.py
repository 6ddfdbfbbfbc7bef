"""A deterministic `LanguageModel` for tests of the layers above the model seam (no torch).

>>> fake = FakeLanguageModel(preferences={" yes": -0.1}, scripted=["Put it away.\\nmore"])
>>> fake.score("", "Q?", [" yes", " no"])
[-0.1, -3.0]
>>> fake.generate("", "Q?", max_new_tokens=50, time_budget_s=1.0)[0].text
'Put it away.'
"""

from __future__ import annotations

import itertools
import math
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from dialogue._errors import ModelError
from dialogue.model.seam import Generation, cut_at_stop, validate_generate_args

__all__ = ["ClassifyCall", "FakeLanguageModel", "GenerateCall", "PrepareCall", "ScoreCall"]


@dataclass(frozen=True, slots=True)
class ScoreCall:
    prefix: str
    prompt: str
    continuations: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class ClassifyCall:
    prefix: str
    segments: tuple[str, ...]
    choices: tuple[tuple[str, ...], ...]


@dataclass(frozen=True, slots=True)
class PrepareCall:
    prefix: str
    text: str


@dataclass(frozen=True, slots=True)
class GenerateCall:
    prefix: str
    prompt: str
    max_new_tokens: int
    time_budget_s: float
    num_samples: int
    temperature: float
    seed: int
    stop: tuple[str, ...]
    hints: tuple[str, ...] = ()


class FakeLanguageModel:
    """Scores by a table of preferred continuations, else minus the length in characters.

    `classify` looks up segment + choice in the same table (else minus the choice's length) and
    normalises each row over its choices.

    `generate` returns the `scripted` texts in turn (cycling), or echoes the prompt when none are
    given. Its "tokens" are characters: `max_new_tokens` cuts the text to that many, and each
    costs a log-probability of -1. `prepare` changes nothing. Every call is recorded in
    `calls`.
    """

    def __init__(
        self,
        *,
        preferences: Mapping[str, float] | None = None,
        scripted: Sequence[str] = (),
        name: str = "fake",
    ) -> None:
        self.name = name
        self._preferences = dict(preferences or {})
        self._scripted = itertools.cycle(tuple(scripted)) if scripted else None
        self._lock = threading.Lock()
        self.calls: list[ScoreCall | ClassifyCall | PrepareCall | GenerateCall] = []

    def score(self, prefix: str, prompt: str, continuations: Sequence[str]) -> list[float]:
        with self._lock:
            self.calls.append(ScoreCall(prefix, prompt, tuple(continuations)))
        return [self._preferences.get(c, -float(len(c))) for c in continuations]

    def classify(
        self, prefix: str, segments: Sequence[str], choices: Sequence[Sequence[str]]
    ) -> list[list[float]]:
        if len(segments) != len(choices):
            raise ModelError(f"{len(segments)} segments but {len(choices)} choice lists")
        with self._lock:
            self.calls.append(
                ClassifyCall(prefix, tuple(segments), tuple(tuple(c) for c in choices))
            )
        rows: list[list[float]] = []
        for segment, options in zip(segments, choices, strict=True):
            if not options:
                continue
            raw = [self._preferences.get(segment + c, -float(len(c))) for c in options]
            top = max(raw)
            total = top + math.log(sum(math.exp(r - top) for r in raw))
            rows.append([r - total for r in raw])
        return rows

    def prepare(self, prefix: str, text: str) -> None:
        with self._lock:
            self.calls.append(PrepareCall(prefix, text))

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
        validate_generate_args(
            max_new_tokens=max_new_tokens,
            time_budget_s=time_budget_s,
            num_samples=num_samples,
            temperature=temperature,
        )
        with self._lock:
            self.calls.append(
                GenerateCall(
                    prefix,
                    prompt,
                    max_new_tokens,
                    time_budget_s,
                    num_samples,
                    temperature,
                    seed,
                    tuple(stop),
                    tuple(hints),
                )
            )
            raw = [self._next_text(prompt) for _ in range(num_samples)]
        return [_as_generation(text, max_new_tokens, tuple(stop)) for text in raw]

    def _next_text(self, prompt: str) -> str:
        return next(self._scripted) if self._scripted is not None else prompt


def _as_generation(raw: str, max_new_tokens: int, stop: tuple[str, ...]) -> Generation:
    window = raw[:max_new_tokens]
    cut = cut_at_stop(window, stop)
    if cut is not None:
        # Count the stop string's characters as generated, as a real model generates them.
        n = len(cut) + min(len(s) for s in stop if s and window.startswith(s, len(cut)))
        return Generation(cut, -float(n), n, "stop")
    if len(raw) > max_new_tokens:
        return Generation(window, -float(max_new_tokens), max_new_tokens, "max_tokens")
    return Generation(raw, -float(len(raw)), len(raw), "eos")
