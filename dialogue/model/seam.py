"""The language-model seam: what the layers above may ask of a model, and pure prompt formatting.

Nothing here imports torch; the real implementation lives in `model_transformers` and the test
double in `testing`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

from dialogue._errors import ModelError

StopReason = Literal["eos", "stop", "max_tokens", "time"]

# SmolLM2-Instruct's chat template inserts this system turn when the first message is not one.
SMOLLM2_DEFAULT_SYSTEM = "You are a helpful AI assistant named SmolLM, trained by Hugging Face"
CHAT_ROLES = frozenset({"system", "user", "assistant"})
_CHAT_MARKERS = ("<|im_start|>", "<|im_end|>")


@dataclass(frozen=True, slots=True)
class Generation:
    """One sampled continuation.

    `log_prob` is the sum of the model's (untempered) log-probabilities of the `n_tokens` tokens
    it generated, including the token that ended it (EOS or the one completing a stop string);
    `text` excludes that EOS token and everything from the stop string on.
    """

    text: str
    log_prob: float
    n_tokens: int
    stopped: StopReason


class LanguageModel(Protocol):
    """What the dialogue layer needs from a language model.

    `prefix` is the fixed part of a prompt (instructions, few-shot examples): implementations may
    cache its state across calls. `prompt` is the per-request part that follows it.
    """

    name: str

    def score(self, prefix: str, prompt: str, continuations: Sequence[str]) -> list[float]:
        """For each continuation, the sum of its tokens' log-probabilities given prefix + prompt."""
        ...

    def classify(
        self, prefix: str, segments: Sequence[str], choices: Sequence[Sequence[str]]
    ) -> list[list[float]]:
        """Read prefix + all segments in one pass. After each segment whose `choices` are not
        empty, the log-probabilities of those choices (one token each) as the next token,
        normalised over them: one row per such segment, in order.

        Each segment is tokenised on its own, so where a choice is read is fixed by the text.
        """
        ...

    def prepare(self, prefix: str, text: str) -> None:
        """Work ahead of a `classify` call whose first segment will start with `text` (the
        question, before its answer arrives). It changes no result, only how long the later
        call takes: a backend may keep the keys and values of prefix + text, or do nothing."""
        ...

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
        """Sample `num_samples` continuations of prefix + prompt (greedy when temperature == 0).

        `hints` are texts the continuation is likely to copy from (a question's usual
        wordings): a backend may draw guesses from them to decode in fewer passes, and must
        check every guess, so they never change what is generated.
        """
        ...


def chatml(messages: Sequence[tuple[str, str]], add_generation_prompt: bool = True) -> str:
    """Format (role, content) pairs exactly as SmolLM2-Instruct's chat template does.

    Like the template, a default system turn is added when the first message is not a system one.
    Content holding the ChatML markers is refused: it would let user text forge turns.
    """
    parts: list[str] = []
    for index, (role, content) in enumerate(messages):
        if role not in CHAT_ROLES:
            roles = sorted(CHAT_ROLES)
            raise ModelError(f"chat message {index}: role must be one of {roles}, got {role!r}")
        for marker in _CHAT_MARKERS:
            if marker in content:
                raise ModelError(f"chat message {index}: content must not contain {marker!r}")
        if index == 0 and role != "system":
            parts.append(f"<|im_start|>system\n{SMOLLM2_DEFAULT_SYSTEM}<|im_end|>\n")
        parts.append(f"<|im_start|>{role}\n{content}<|im_end|>\n")
    if add_generation_prompt:
        parts.append("<|im_start|>assistant\n")
    return "".join(parts)


def validate_generate_args(
    *, max_new_tokens: int, time_budget_s: float, num_samples: int, temperature: float
) -> None:
    """Shared argument checks for every `LanguageModel.generate` implementation."""
    if max_new_tokens < 1:
        raise ModelError(f"max_new_tokens must be at least 1, got {max_new_tokens}")
    if not time_budget_s > 0:
        raise ModelError(f"time_budget_s must be positive, got {time_budget_s}")
    if num_samples < 1:
        raise ModelError(f"num_samples must be at least 1, got {num_samples}")
    if not temperature >= 0:
        raise ModelError(f"temperature must be non-negative, got {temperature}")


def cut_at_stop(text: str, stop: Sequence[str]) -> str | None:
    """The text before the earliest stop string, or None when no stop string occurs."""
    cuts = [i for i in (text.find(s) for s in stop if s) if i >= 0]
    return text[: min(cuts)] if cuts else None
