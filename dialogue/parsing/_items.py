"""The fine-tuned model's reading: one yes/no check per feature, location or answer, scored at once.

The prompt is short and plain (no few-shot turns): the object, the question and the answer
(`prompts/parse_items.j2`), after a fixed one-line instruction (`prompts/parse_item_prefix.j2`)
that the model caches. The checks follow it as short lines (`prompts/parse_item.j2`), one per
feature or location plus a clarity check, and the model's reply to each is read at the check's
last token as a choice between " yes" and " no" (" unsure" too for a yes/no question). The
replies never enter the text, so a check sees the ones before it but not their answers, and one
`LanguageModel.classify` pass reads every check of an answer: the cost is one forward pass
over about a hundred tokens, whatever the number of features.

From the checks to the closed set (exact, no tuning):

- `c` = P(the answer answers the question), from the clarity check; P(unclear) = 1 - c.
- features: each offered feature f is said to matter with probability p_f, independently, so a
  subset S has P(S) = c * prod_{f in S} p_f * prod_{f not in S} (1 - p_f). These sum to c.
- confirm: P(v) = c * q_v, with q the confirm check's distribution over yes, no and unsure.
- location: each location l is picked with probability p_l, independently, conditioned on exactly
  one being picked: P(l) = c * odds_l / sum_m odds_m, with odds_l = p_l / (1 - p_l).

Working with any number of features and any names, it has no bias against long labels (every
reply is one token).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache, lru_cache
from pathlib import Path
from typing import Literal

from dialogue.model import MANIFEST_FILE
from dialogue.model.prompts import render
from dialogue.model.seam import LanguageModel
from dialogue.parsing._asked import (
    MAX_ANSWER_CHARS,
    AskConfirm,
    Asked,
    AskFeatures,
    AskLocation,
    ParseContext,
    ParseError,
)
from dialogue.parsing._output import candidates

YES, NO, UNSURE = " yes", " no", " unsure"
CONFIRM_REPLIES = (YES, NO, UNSURE)

# How a feature's check line names it. "name": "material mattered?", the form of the
# adapters up to v6. "name-value": "material (glass) mattered?", the object's value beside
# the name. An answer that describes the object ("it's glass") then shares a word with the
# line it bears on: adapters trained on names alone read the values of features they never saw
# as "none" (the object line, far from the check, was not enough). An adapter records its form
# in its manifest (`adapter_check_form`; `check_adapter_prompts` returns it), and is read in it.
CheckForm = Literal["name", "name-value"]
CHECK_FORMS: tuple[CheckForm, ...] = ("name", "name-value")


def known_check_form(form: object) -> CheckForm:
    """`form` as a check form, or `ParseError` naming it and the forms there are."""
    for known in CHECK_FORMS:  # the loop, not `in`, gives the type checker the literal
        if form == known:
            return known
    raise ParseError(f"unknown check form {form!r}; the forms are {CHECK_FORMS}")


@dataclass(frozen=True, slots=True)
class Check:
    """One check of an answer: its line (a segment after the prompt) and the replies allowed."""

    kind: str  # "clear", "feature", "confirm" or "location"
    subject: str  # the feature name or location id; "" for clear/confirm
    text: str
    replies: tuple[str, ...]


def _display(name: str) -> str:
    return name.replace("_", " ")


def _clean(text: str) -> str:
    t = text[:MAX_ANSWER_CHARS].replace("<|", "< |").replace("|>", "| >")
    return " ".join(t.split())


@cache
def item_prefix() -> str:
    """The fixed instruction every prompt starts with (cached by the model)."""
    return render("parse_item_prefix.j2")


def item_prompt(answer: str, asked: Asked, context: ParseContext) -> str:
    """The per-answer part: object, question and answer (the checks' lines follow it)."""
    return render(
        "parse_items.j2",
        kind=asked.kind,
        object_name=_clean(context.object_name),
        object_features=[(_display(k), _clean(v)) for k, v in context.object_features],
        features=[_display(f) for f in asked.features] if isinstance(asked, AskFeatures) else [],
        question=_clean(asked.text) if isinstance(asked, AskConfirm) else "",
        locations=[_clean(lb) for _, lb in asked.locations]
        if isinstance(asked, AskLocation)
        else [],
        answer=_clean(answer),
    ).rstrip("\n")


# Stands for the answer when the prompt is rendered before the answer is known: a character no
# template writes and `_clean` keeps.
_ANSWER_MARK = "\ue000"


def item_context(asked: Asked, context: ParseContext) -> str:
    """The head of every `item_prompt` for this question, whatever the answer: the object, the
    question, and the answer line up to the answer (what `LanguageModel.prepare` can run while
    the person is still answering)."""
    prompt = item_prompt(_ANSWER_MARK, asked, context)
    return prompt[: prompt.index(_ANSWER_MARK)]


def prepare_checks(model: LanguageModel, asked: Asked, context: ParseContext) -> None:
    """Let `model` run this question's part of the checks' prompt ahead of its answer."""
    model.prepare(item_prefix(), item_context(asked, context))


# Bounded: in the name-value form the key holds the object's values, which come with requests.
@lru_cache(maxsize=4096)
def _check_text(item: str, label: str, value: str = "") -> str:
    return "\n" + render("parse_item.j2", item=item, label=label, value=value).strip()


def checks(
    asked: Asked, context: ParseContext | None = None, form: CheckForm = "name"
) -> tuple[Check, ...]:
    """Every check of a question, the clarity check first. In the "name-value" form a feature's
    line also names the object's value of it (from `context`, which that form needs; none where
    the object has none)."""
    known_check_form(form)
    yes_no = (YES, NO)
    out = [Check("clear", "", _check_text("clear", ""), yes_no)]
    if isinstance(asked, AskFeatures):
        object_values: dict[str, str] = {}
        if form == "name-value":
            if context is None:
                # Name-only lines here would be read, or trained, as if the object had no values.
                raise ParseError("the 'name-value' check form needs the object's context")
            object_values = dict(context.object_features)
        for f in asked.features:
            value = _clean(object_values.get(f, ""))
            out.append(Check("feature", f, _check_text("feature", _display(f), value), yes_no))
    elif isinstance(asked, AskConfirm):
        out.append(Check("confirm", "", _check_text("confirm", ""), CONFIRM_REPLIES))
    else:
        for loc_id, label in asked.locations:
            out.append(Check("location", loc_id, _check_text("location", _clean(label)), yes_no))
    return tuple(out)


def check_log_probs(
    model: LanguageModel,
    answer: str,
    asked: Asked,
    context: ParseContext,
    form: CheckForm = "name",
) -> list[list[float]]:
    """For each check, the normalised log-probabilities of its replies (one `classify` call)."""
    segments, choices = check_segments(answer, asked, context, form)
    rows = model.classify(item_prefix(), segments, choices)
    replies = [c for c in choices if c]
    if len(rows) != len(replies) or any(
        len(row) != len(r) or not all(math.isfinite(x) for x in row)
        for row, r in zip(rows, replies, strict=False)
    ):
        raise ParseError(f"the model returned {len(rows)} rows for {len(replies)} checks")
    return [list(row) for row in rows]


def check_segments(
    answer: str, asked: Asked, context: ParseContext, form: CheckForm = "name"
) -> tuple[list[str], list[tuple[str, ...]]]:
    """The text after the prefix as `classify` segments: the prompt, then one line per check,
    with the replies to read after each line (none after the prompt)."""
    items = checks(asked, context, form)
    segments = [item_prompt(answer, asked, context), *(c.text for c in items)]
    choices: list[tuple[str, ...]] = [(), *(c.replies for c in items)]
    return segments, choices


def distribution(asked: Asked, replies: Sequence[Sequence[float]]) -> list[float]:
    """The closed-set distribution over `candidates(asked)` from the checks' log-probabilities
    (see the module docstring for the rule)."""
    clear = math.exp(replies[0][0])
    cands = candidates(asked)
    if isinstance(asked, AskFeatures):
        p = {f: math.exp(r[0]) for f, r in zip(asked.features, replies[1:], strict=True)}
        out = []
        for cand in cands:
            if cand is None:
                out.append(1.0 - clear)
                continue
            chosen = set(cand)
            prob = clear
            for f, pf in p.items():
                prob *= pf if f in chosen else 1.0 - pf
            out.append(prob)
        return out
    if isinstance(asked, AskConfirm):
        return [clear * math.exp(x) for x in replies[1]] + [1.0 - clear]
    # Odds from log-probabilities, kept finite where a check is (numerically) certain.
    odds = [math.exp(min(r[0] - r[1], 50.0)) for r in replies[1:]]
    total = sum(odds)
    return [clear * o / total for o in odds] + [1.0 - clear]


def item_log_probs(
    model: LanguageModel,
    answer: str,
    asked: Asked,
    context: ParseContext,
    form: CheckForm = "name",
) -> tuple[float, ...]:
    """The model's log-probability of every candidate of `asked`, floored away from -inf."""
    probs = distribution(asked, check_log_probs(model, answer, asked, context, form))
    return tuple(math.log(max(p, 1e-9)) for p in probs)


def check_targets(
    asked: Asked,
    expected: dict[str, object],
    context: ParseContext | None = None,
    form: CheckForm = "name",
) -> list[tuple[Check, str]]:
    """The reply each check (`checks(asked, context, form)`) should get for a labelled answer:
    the training targets.

    An unclear answer trains only its clarity check: whether a feature "mattered" in an answer
    that says nothing is not a question with an answer.
    """
    items = checks(asked, context, form)
    if expected.get("unclear"):
        return [(items[0], NO)]
    targets = [(items[0], YES)]
    for c in items[1:]:
        if c.kind == "feature":
            features = expected.get("features")
            if not isinstance(features, list):
                raise ParseError(f"a features answer needs 'features', got {expected!r}")
            targets.append((c, YES if c.subject in features else NO))
        elif c.kind == "confirm":
            targets.append((c, " " + str(expected["answer"])))
        else:
            targets.append((c, YES if c.subject == expected.get("location") else NO))
    return targets


# The prompts an adapter was trained on, as rendered for a fixed answer to one question of each
# kind: the manifest records their hash, so an adapter never reads prompts it was not trained on
# without a clear error (a template or the code that fills it changed since the training).
_PROBE_CONTEXT = ParseContext(
    "blue glass jar",
    (("colour", "blue"), ("material", "glass")),
    (("colour", ("blue", "red")), ("material", ("glass", "tin"))),
    (("top", "top shelf"), ("low", "bottom shelf")),
)
# Spacing and a chat marker, so that the cleaning of an answer is part of what is hashed.
_PROBE_ANSWER = "the  colour,\tnot the <|jar|>"
_PROBES: tuple[Asked, ...] = (
    AskFeatures(("colour", "material")),
    AskConfirm("Do glass items go on the top shelf?"),
    AskLocation((("top", "top shelf"), ("low", "bottom shelf"))),
)


def prompt_fingerprint(form: CheckForm = "name") -> str:
    """sha256 of the checks' prompts in `form` for a fixed answer to each probe question: what
    changes when the prefix, a template, or the code that fills them changes."""
    rendered = [item_prefix()]
    for asked in _PROBES:
        segments, choices = check_segments(_PROBE_ANSWER, asked, _PROBE_CONTEXT, form)
        rendered.append(json.dumps([segments, choices]))
    return hashlib.sha256("\n\0".join(rendered).encode("utf-8")).hexdigest()


def _adapter_manifest(adapter: Path) -> dict[str, object]:
    path = adapter / MANIFEST_FILE
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ParseError(f"could not read the adapter manifest {path}: {exc}") from exc
    if not isinstance(manifest, dict):
        raise ParseError(
            f"the adapter manifest {path} is not a JSON object, it holds a "
            f"{type(manifest).__name__}"
        )
    return manifest


def adapter_check_form(adapter: Path) -> CheckForm:
    """The check form the adapter in `adapter` was trained on (its manifest's `check_form`;
    "name" for adapters from before forms were recorded)."""
    return _check_form_of(adapter, _adapter_manifest(adapter))


def _check_form_of(adapter: Path, manifest: dict[str, object]) -> CheckForm:
    try:
        return known_check_form(manifest.get("check_form", "name"))
    except ParseError as exc:
        raise ParseError(f"the adapter in {adapter}: {exc}") from exc


def check_adapter_prompts(adapter: Path) -> CheckForm:
    """The check form of the adapter in `adapter`, once its prompts are known to be the ones the
    checks now render in that form: `ParseError` if it was trained on others. A manifest without
    `prompt_sha256` (an adapter from before it was recorded) is not checked."""
    manifest = _adapter_manifest(adapter)
    form = _check_form_of(adapter, manifest)
    recorded = manifest.get("prompt_sha256")
    now = prompt_fingerprint(form)
    if recorded is not None and recorded != now:
        raise ParseError(
            f"the adapter in {adapter} was trained on prompts with sha256 {recorded}, but the "
            f"checks' prompts now hash to {now}: retrain it (the command is in its manifest) or "
            "restore the prompts it was trained on"
        )
    return form
