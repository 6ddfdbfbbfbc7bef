"""The language-model stage: each candidate's label scored as a continuation of a prompt."""

from __future__ import annotations

import math
from functools import lru_cache

from dialogue.model.prompts import render
from dialogue.model.seam import LanguageModel, chatml
from dialogue.parsing._asked import (
    MAX_ANSWER_CHARS,
    NONE_LABEL,
    UNCLEAR_LABEL,
    AskConfirm,
    Asked,
    AskFeatures,
    AskLocation,
    CandidateValue,
    Kind,
    ParseContext,
    ParseError,
)
from dialogue.parsing._output import _log_softmax, candidates


def candidate_label(asked: Asked, value: CandidateValue) -> str:
    """The text of a candidate as the model writes it."""
    if value is None:
        return UNCLEAR_LABEL
    if isinstance(asked, AskFeatures):
        ordered = [f for f in asked.features if f in value]
        return ", ".join(_display(f) for f in ordered) if ordered else NONE_LABEL
    if isinstance(asked, AskConfirm):
        return str(value)
    return dict(asked.locations)[str(value)]


def _display(name: str) -> str:
    return name.replace("_", " ")


def _clean_for_prompt(text: str) -> str:
    t = text[:MAX_ANSWER_CHARS].replace("<|", "< |").replace("|>", "| >")
    return " ".join(t.split())


_PREFIX_TEMPLATES: dict[Kind, str] = {
    "features": "parse_features.j2",
    "confirm": "parse_confirm.j2",
    "location": "parse_location.j2",
}
END_OF_TURN = "<|im_end|>"


@lru_cache(maxsize=8)
def _prefix_messages(kind: Kind) -> tuple[tuple[str, str], ...]:
    """The fixed instructions and few-shot turns for one question kind, from its template."""
    text = render(_PREFIX_TEMPLATES[kind])
    messages: list[tuple[str, str]] = []
    role, lines = "", list[str]()
    for line in text.splitlines():
        if line in ("[system]", "[user]", "[assistant]"):
            if role:
                messages.append((role, "\n".join(lines).strip()))
            role, lines = line[1:-1], []
        else:
            lines.append(line)
    if role:
        messages.append((role, "\n".join(lines).strip()))
    return tuple(messages)


def prompt_parts(answer: str, asked: Asked, context: ParseContext) -> tuple[str, str]:
    """(prefix, prompt) for the model: the cached instructions, then this answer's turn."""
    messages = _prefix_messages(asked.kind)
    prefix = chatml(messages, add_generation_prompt=False)
    query = render(
        "parse_query.j2",
        kind=asked.kind,
        object_name=_clean_for_prompt(context.object_name),
        object_features=[(_display(k), v) for k, v in context.object_features],
        features=[_display(f) for f in asked.features] if isinstance(asked, AskFeatures) else [],
        question=_clean_for_prompt(asked.text) if isinstance(asked, AskConfirm) else "",
        locations=[label for _, label in asked.locations] if isinstance(asked, AskLocation) else [],
        answer=_clean_for_prompt(answer),
    ).strip()
    full = chatml((*messages, ("user", query)), add_generation_prompt=True)
    return prefix, full[len(prefix) :]


def lm_log_probs(
    model: LanguageModel, answer: str, asked: Asked, context: ParseContext
) -> tuple[float, ...]:
    """The model's normalised log-probability of each candidate's label (ended by end-of-turn)."""
    prefix, prompt = prompt_parts(answer, asked, context)
    labels = [candidate_label(asked, c) + END_OF_TURN for c in candidates(asked)]
    scores = model.score(prefix, prompt, labels)
    if len(scores) != len(labels) or not all(math.isfinite(s) for s in scores):
        raise ParseError(f"the model returned {len(scores)} scores for {len(labels)} candidates")
    return tuple(_log_softmax(scores))
