"""The prompt and the model stage: sample candidates, validate them, keep the best."""

from __future__ import annotations

import re
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Literal

from dialogue._errors import DialogueError
from dialogue.model.prompts import render
from dialogue.model.seam import Generation, LanguageModel, StopReason, chatml
from dialogue.phrasing._templates import (
    PhrasingError,
    _items_phrase,
    _location_label,
    feature_display,
    possessive,
    template_text,
)
from dialogue.phrasing._validation import Failure, validate
from dialogue.phrasing._wordings import wordings
from inference.domain import Domain
from inference.evidence import (
    FeatureQuestion,
    HypothesisQuestion,
    Question,
    StateQuestion,
)

PhrasingPath = Literal["model", "template"]

MAX_NEW_TOKENS = 30
# Stopping at the question mark ends a candidate where the question ends, before the small model
# can ramble on; the mark is put back (see `_clean`).
STOP = ("?",)


@dataclass(frozen=True, slots=True)
class Candidate:
    """One sampled phrasing: its cleaned text, the model's score and the rules it breaks."""

    text: str
    log_prob: float
    n_tokens: int
    stopped: StopReason
    failures: tuple[Failure, ...]

    @property
    def valid(self) -> bool:
        return not self.failures

    @property
    def score(self) -> float:
        """Mean log-probability per generated token (longer texts are not penalised)."""
        return self.log_prob / max(self.n_tokens, 1)


@dataclass(frozen=True, slots=True)
class PhrasedQuestion:
    """The wording to show for `question`, which path produced it and why."""

    question: Question
    text: str
    path: PhrasingPath
    reason: str
    template: str
    candidates: tuple[Candidate, ...] = ()
    elapsed_s: float = field(default=0.0, compare=False)


# ---------------------------------------------------------------- the prompt


_ROLE_LINE = re.compile(r"^<<(system|user|assistant)>>$", re.MULTILINE)


def phrase_prompt(question: Question, domain: Domain) -> tuple[str, str]:
    """The (prefix, prompt) pair for `question`: the kind's instructions, then this question's
    turn.

    The prefix depends only on the question's kind, so the model keeps one cached prefix per kind.
    """
    messages = _messages(render(f"phrase_{question.kind}.j2", **_prompt_vars(question, domain)))
    if len(messages) < 2 or messages[-1][0] != "user":
        raise PhrasingError(f"prompt phrase_{question.kind}.j2 must end with a user turn")
    prefix = chatml(messages[:-1], add_generation_prompt=False)
    full = chatml(messages, add_generation_prompt=True)
    return prefix, full[len(prefix) :]


def _messages(rendered: str) -> list[tuple[str, str]]:
    """Split a rendered prompt at its `<<role>>` lines into (role, content) messages."""
    parts = _ROLE_LINE.split(rendered)
    if parts[0].strip():
        raise PhrasingError("a phrasing prompt must start with a <<role>> line")
    return [(role, content.strip()) for role, content in zip(parts[1::2], parts[2::2], strict=True)]


def _prompt_vars(question: Question, domain: Domain) -> dict[str, object]:
    variables: dict[str, object] = {
        "object": question.object,
        "draft": template_text(question, domain),
    }
    if isinstance(question, FeatureQuestion):
        variables["choices"] = ", ".join(feature_display(f) for f in question.features)
    elif isinstance(question, HypothesisQuestion):
        variables["items"] = (
            _items_phrase(question.condition, domain) if question.condition else "everything"
        )
        variables["place"] = question.target
    elif isinstance(question, StateQuestion):
        variables["place"] = _location_label(question.location, domain)
    return variables


# ---------------------------------------------------------------- phrasing with the model


def phrase_question(
    question: Question,
    domain: Domain,
    model: LanguageModel,
    *,
    rng_seed: int = 0,
    num_candidates: int = 1,
    time_budget_s: float = 0.9,
    temperature: float = 0.0,
    max_new_tokens: int = MAX_NEW_TOKENS,
) -> PhrasedQuestion:
    """Phrase `question` with `model` when a sampled candidate validates, else by template.

    Samples `num_candidates` continuations in one batch within `time_budget_s` (0 candidates
    means the template). The default is one greedy candidate: the fine-tuned model's wording
    nearly always validates, and one greedy sample decodes with prompt lookup, in fewer passes,
    with the usual wordings of the question's kind as hints (`_wordings`). A model failure (any
    `DialogueError` from `generate`) falls back to the template rather than ending the dialogue;
    a question that does not fit `domain` raises `PhrasingError`.
    """
    started = time.perf_counter()
    if num_candidates < 0:
        raise PhrasingError(f"num_candidates must be at least 0, got {num_candidates}")
    if not time_budget_s > 0:
        raise PhrasingError(f"time_budget_s must be positive, got {time_budget_s}")
    template = template_text(question, domain)
    if num_candidates == 0:
        return PhrasedQuestion(
            question,
            template,
            "template",
            "no candidates were asked for",
            template,
            (),
            time.perf_counter() - started,
        )
    prefix, prompt = phrase_prompt(question, domain)
    try:
        generations = model.generate(
            prefix,
            prompt,
            max_new_tokens=max_new_tokens,
            time_budget_s=time_budget_s,
            num_samples=num_candidates,
            temperature=temperature,
            seed=rng_seed,
            stop=STOP,
            hints=tuple(wordings(question, domain)),
        )
    except DialogueError as exc:
        return PhrasedQuestion(
            question,
            template,
            "template",
            f"model error: {exc}",
            template,
            (),
            time.perf_counter() - started,
        )
    candidates = tuple(_candidate(g, question, domain) for g in generations)
    return choose(question, template, candidates, time.perf_counter() - started)


def choose(
    question: Question, template: str, candidates: tuple[Candidate, ...], elapsed_s: float = 0.0
) -> PhrasedQuestion:
    """The best valid candidate by log-likelihood per token (the first on ties), else template."""
    valid = [c for c in candidates if c.valid]
    if valid:
        best = max(valid, key=lambda c: c.score)  # max keeps the first of equal scores
        reason = (
            f"best of {len(valid)} valid candidate{'s' if len(valid) != 1 else ''} "
            f"(of {len(candidates)}) by log-probability per token"
        )
        return PhrasedQuestion(
            question, best.text, "model", reason, template, candidates, elapsed_s
        )
    counts = Counter(f.rule for c in candidates for f in c.failures)
    summary = ", ".join(f"{rule} x{n}" for rule, n in sorted(counts.items()))
    reason = f"no valid candidate of {len(candidates)}: {summary or 'none generated'}"
    return PhrasedQuestion(question, template, "template", reason, template, candidates, elapsed_s)


def _candidate(generation: Generation, question: Question, domain: Domain) -> Candidate:
    text = _mend_possessive(_clean(generation), question)
    if generation.stopped in ("max_tokens", "time") and not text.endswith("?"):
        # Cut off mid-sentence: its other failures would only restate that.
        failures: tuple[Failure, ...] = (
            Failure("unfinished", f"generation ended by {generation.stopped}"),
        )
    else:
        failures = validate(text, question, domain)
    return Candidate(text, generation.log_prob, generation.n_tokens, generation.stopped, failures)


def _mend_possessive(text: str, question: Question) -> str:
    """The model, like its training frames once did, puts the possessive on the whole name ("the
    bottle of antibiotics's strength"); English puts it on the head noun ("the bottle's")."""
    name = getattr(question, "object", "")
    if " of " not in name:
        return text
    return re.sub(re.escape(name) + r"'s(?![a-z])", possessive(name), text, flags=re.IGNORECASE)


_QUOTES = "\"'`\u201c\u201d\u2018\u2019"


def _clean(generation: Generation) -> str:
    """The candidate's text: surrounding space and quotes dropped, the stop '?' put back."""
    text = generation.text.strip().strip(_QUOTES).strip()
    if generation.stopped == "stop":
        text += "?"
    if text[:1].islower():
        text = text[0].upper() + text[1:]
    return text
