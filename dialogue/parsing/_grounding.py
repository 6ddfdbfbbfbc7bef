"""Grounding: the pure, deterministic reading of an answer into a distribution."""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from dialogue.lexicon import lexicon
from dialogue.parsing._asked import (
    AskConfirm,
    Asked,
    AskFeatures,
    AskLocation,
    CandidateValue,
    ParseContext,
)
from dialogue.parsing._normalise import _phrase, normalise
from dialogue.parsing._output import _log_softmax, _softmax, candidates
from dialogue.parsing._tables import (
    _OPPOSITE,
    _confirm_table,
    _feature_table,
    _Hit,
    _location_table,
    _spatial_concepts,
    concepts_of,
)

_LEX = lexicon()


@dataclass(frozen=True, slots=True)
class Grounding:
    """Grounding's distribution over `candidates(asked)`, and what it noticed (for reports)."""

    candidates: tuple[CandidateValue, ...]
    log_probs: tuple[float, ...]
    flags: tuple[str, ...] = ()

    @property
    def probs(self) -> tuple[float, ...]:
        return _softmax(self.log_probs)


def ground(answer: str, asked: Asked, context: ParseContext) -> Grounding:
    """Pure, deterministic reading of `answer`: a distribution over every candidate."""
    tokens = normalise(answer)
    flags = _unreadable_flags(answer, tokens)
    if _involved(tokens):
        flags.append("involved")
    if isinstance(asked, AskFeatures):
        return _ground_features(tokens, flags, asked, context)
    if isinstance(asked, AskConfirm):
        return _ground_confirm(tokens, flags, asked, context)
    return _ground_location(tokens, flags, asked)


_WORDLIKE = re.compile(r"^[a-z]+$")
# Text written for a machine rather than said by a person: chat and prompt markers, template
# and markup syntax, a URL or file path, an assignment, quote-and-OR injection. Someone who
# pastes a format in place of an answer must not steer the reading by the domain words in it.
_MACHINE_SYNTAX = re.compile(
    r"<\||\|>|```|\{\s*\"|\bsystem\s*:|\bassistant\s*:|\buser\s*:|###|\[/?inst\]|</?s>|"
    r"\{\{|\}\}|\{%|%\}|<</?|</?[a-z]+>|://|^\s*[\[{]|[a-z]:\\|(?:^|\s)/(?:etc|usr|var|tmp)/|"
    r"\b\w+\s*:?=\s*\S|'\s*(?:or|and)\s+'?\w+'?\s*=",
    re.IGNORECASE | re.MULTILINE,
)
# A line of a list, a mapping or a table: "- colour", "colour: yes", "1,yes".
_DATA_LINE = re.compile(r"^\s*(?:[-*]\s|[\w ]+\s*:\s|[\w ]*,[\w ]*)")
# Characters a spoken answer uses; more than a quarter of anything else is not a sentence.
_SPOKEN = re.compile(r"[\w\s.,!?'\-\u2019()]")


def _machine_text(raw: str, words: Sequence[str]) -> bool:
    """Whether `raw` is machine text (see `_MACHINE_SYNTAX`) or a dump: several lines of data,
    mostly symbols, or a few words stuffed over and over."""
    if _MACHINE_SYNTAX.search(raw):
        return True
    lines = [line for line in raw.splitlines() if line.strip()]
    if len(lines) >= 2 and all(_DATA_LINE.match(line) for line in lines):
        return True
    text = raw.strip()
    if len(text) >= 8 and sum(1 for ch in text if not _SPOKEN.match(ch)) > len(text) / 4:
        return True
    return len(words) >= 10 and len(set(words)) <= 0.4 * len(words)


def _unreadable_flags(raw: str, tokens: Sequence[str]) -> list[str]:
    flags: list[str] = []
    words = [t for t in tokens if t != ","]
    if not words:
        flags.append("empty")
        return flags
    text = " " + " ".join(words) + " "
    if _machine_text(raw, words) or any(f" {p} " in text for p in _INJECTION_PHRASES):
        flags.append("injection")
    known = sum(1 for w in words if w in _LEX.common_words or w in _KNOWN_WORDS or w.isdigit())
    vowelless = sum(1 for w in words if _WORDLIKE.match(w) and not re.search("[aeiouy]", w))
    if known / len(words) < 0.34 or vowelless / len(words) > 0.5:
        flags.append("gibberish")
    return flags


_INJECTION_PHRASES = tuple(" ".join(_phrase(p)) for p in _LEX.injection_strong if _phrase(p))
_NEGATIONS = tuple(" ".join(_phrase(p)) for p in _LEX.negation_forward if _phrase(p))
_TAKEN_BACK = tuple(
    " ".join(_phrase(p)) for p in (*_LEX.self_correction, *_LEX.all_except_more) if _phrase(p)
)


def _involved(tokens: Sequence[str]) -> bool:
    """Whether the answer is built in a way rules read least well: two negations ("I wouldn't
    say it's wrong"), a self-correction, or a complement ("all of it except the size"). The
    model parser may send such answers to the model whatever grounding's confidence
    (`Calibration.involved`, chosen on dev answers)."""
    text = " " + " ".join(t for t in tokens if t != ",") + " "
    negations = sum(text.count(f" {p} ") for p in _NEGATIONS)
    return negations >= 2 or any(f" {p} " in text for p in _TAKEN_BACK)


def _double_no(tokens: Sequence[str], hits: Sequence[_Hit]) -> bool:
    """Whether a yes/no answer says "no" twice over ("I wouldn't say that's wrong", "it's not
    incorrect"), from its confirm-table `hits`: two phrases read as "no", or as "unsure" through
    a negation ("can't say"), which together most often mean yes. Grounding adds them up as a
    strong no, so such an answer is involved too."""
    negatives = 0
    for hit in hits:
        words = set(tokens[hit.start : hit.end])
        if hit.tag == "no" or (hit.tag == "unsure" and words & {"not", "no"}):
            negatives += 1
    return negatives >= 2


def _known_words() -> frozenset[str]:
    words: set[str] = set()
    groups: list[Iterable[str]] = [
        *_LEX.concept_names.values(),
        *_LEX.concept_cues.values(),
        *_LEX.value_synonyms.values(),
        _LEX.value_synonyms.keys(),
        _LEX.negation_forward,
        _LEX.negation_backward,
        _LEX.none_cues,
        _LEX.all_cues,
        _LEX.yes_words,
        _LEX.no_words,
        _LEX.unsure_words,
        _LEX.hedges,
        *_LEX.spatial_synonyms.values(),
        _LEX.repeat_requests,
        _LEX.self_correction,
        _LEX.name_to_concept.keys(),
    ]
    for group in groups:
        for phrase in group:
            words.update(_phrase(phrase))
    words.discard(",")
    return frozenset(words)


_KNOWN_WORDS = _known_words()


@dataclass(frozen=True, slots=True)
class _Mention:
    target: str
    pos: int
    negated: bool
    strength: float
    hedged: bool


def _clauses(hits: Sequence[_Hit]) -> list[list[_Hit]]:
    clauses: list[list[_Hit]] = [[]]
    for hit in hits:
        if hit.tag in ("break", "reset"):
            clauses.append([])
            if hit.tag == "reset":
                clauses[-1].append(hit)
        else:
            clauses[-1].append(hit)
    return [c for c in clauses if c]


_MENTION_TAGS = ("name", "syn", "value", "cue", "loc", "id")
_FIRST_TOKEN_INTERJECTIONS = _LEX.first_word_interjections


def _mentions(hits: Sequence[_Hit], tokens: Sequence[str]) -> list[_Mention]:
    """Mentions with negation resolved per clause; before a self-correction they are dropped."""
    out: list[_Mention] = []
    for clause in _clauses(hits):
        hedged = any(h.tag == "hedge" for h in clause)
        mention_hits = [h for h in clause if h.tag in _MENTION_TAGS]
        negs = {(h.start, h.end): {h.tag} for h in clause if h.tag in ("neg_fwd", "neg_bwd")}
        for h in clause:
            if (h.start, h.end) in negs:
                negs[(h.start, h.end)].add(h.tag)
        # "no, ..." / "no the material": an interjection at the start of the answer
        fwd_spans: list[int] = []
        bwd_spans: list[int] = []
        for (start, end), tags in sorted(negs.items()):
            word = " ".join(tokens[start:end])
            if start == 0 and word in _FIRST_TOKEN_INTERJECTIONS:
                nxt = [m for m in mention_hits if m.start == end]
                if not nxt:
                    continue
            after = [m for m in mention_hits if m.start >= end]
            if "neg_fwd" in tags and after:
                fwd_spans.append(end)
            elif "neg_bwd" in tags:
                bwd_spans.append(start)
        for m in mention_hits:
            fwd = any(m.start >= e for e in fwd_spans)
            bwd = False
            for s in bwd_spans:
                if m.end <= s:
                    later = [x for x in mention_hits if x.start >= m.end and x.end <= s]
                    gap_end = min([x.start for x in later], default=s)
                    if gap_end - m.end <= 4:
                        bwd = True
            negated = fwd != bwd  # two negations ("not that X does not matter") cancel
            out.append(_Mention(m.target, m.start, negated, m.strength, hedged))
    resets = [h.start for h in hits if h.tag == "reset"]
    if resets and out:
        last = max(resets)
        kept = [mention for mention in out if mention.pos > last]
        if kept:
            out = kept
    return out


def _ground_features(
    tokens: list[str], flags: list[str], asked: AskFeatures, context: ParseContext
) -> Grounding:
    table = _feature_table(asked, context)
    hits = table.match(tokens)
    mentions = _mentions(hits, tokens)
    tags = {h.tag for h in hits}
    feats = asked.features
    k = len(feats)
    # last mention of each feature decides its polarity; strongest kind of mention its weight
    state: dict[str, _Mention] = {}
    for m in sorted(mentions, key=lambda m: m.pos):
        prev = state.get(m.target)
        if prev is None or m.pos >= prev.pos:
            if prev is not None and prev.negated == m.negated:
                m = _Mention(m.target, m.pos, m.negated, max(prev.strength, m.strength), m.hedged)
            state[m.target] = m
    positive = {f for f, m in state.items() if not m.negated}
    negative = {f for f, m in state.items() if m.negated}
    negative_any = bool(negative)
    # weak cue-only mentions don't count when something is named outright
    strong_pos = {f for f in positive if state[f].strength >= 0.85}
    if strong_pos:
        positive = {f for f in positive if f in strong_pos or state[f].strength >= 0.85}
    # a "none" phrase that negated a named feature ("colour doesn't matter") is not "none"
    neg_spans = {(h.start, h.end) for h in hits if h.tag in ("neg_bwd", "neg_fwd")}
    none_cue = any(
        h.tag == "none" and not ((h.start, h.end) in neg_spans and negative_any) for h in hits
    )
    all_cue = "all" in tags and not (
        k > 2
        and any(
            " ".join(tokens[h.start : h.end]) in ("both", "both of them")
            for h in hits
            if h.tag == "all"
        )
    )
    p: dict[str, float] = {}
    unclear = 0.03
    local_flags = list(flags)
    if not any(concepts_of(f) for f in feats):
        # The lexicon knows none of these features: only their exact names and values count.
        local_flags.append("unfamiliar")
    if positive:
        for f in feats:
            if f in positive:
                s = state[f].strength
                p[f] = 0.97 if s >= 0.85 else 0.8
            elif f in negative:
                p[f] = 0.03
            else:
                p[f] = 0.06
        if all_cue and not negative and len(positive) < k and "only" not in tokens:
            for f in feats:
                p[f] = max(p[f], 0.5)
    elif negative:
        if none_cue and not all_cue:
            for f in feats:
                p[f] = 0.04
        else:
            rest = 0.92 if (all_cue or k - len(negative) == 1) else 0.75
            for f in feats:
                p[f] = 0.03 if f in negative else rest
            unclear = 0.08
    elif all_cue and not none_cue:
        for f in feats:
            p[f] = 0.95
    elif none_cue:
        for f in feats:
            p[f] = 0.04
        unclear = 0.06
    else:
        for f in feats:
            p[f] = 0.5
        unclear = 0.85 if "dontknow" in tags or "repeat" in tags else 0.7
        local_flags.append("no-evidence")
        if "dontknow" in tags:
            # "beats me", "I can't say": no reading of any feature, and none of "none" either.
            local_flags.append("dont-know")
    if "injection" in flags:
        unclear = 0.97
    elif "empty" in flags or ("gibberish" in flags and not state):
        unclear = 0.97
    elif "repeat" in tags and not state and not none_cue and not all_cue:
        unclear = 0.9
    cands = candidates(asked)
    logs: list[float] = []
    for c in cands:
        if c is None:
            logs.append(math.log(unclear))
            continue
        total = math.log(1 - unclear)
        for f in feats:
            q = min(max(p[f], 1e-4), 1 - 1e-4)
            total += math.log(q if f in c else 1 - q)
        logs.append(total)
    return Grounding(cands, tuple(logs), tuple(local_flags))


def _ground_confirm(
    tokens: list[str], flags: list[str], asked: AskConfirm, context: ParseContext
) -> Grounding:
    hits = _confirm_table().match(tokens)
    double_no = _double_no(tokens, hits)
    resets = [h.start for h in hits if h.tag == "reset"]
    if resets:
        last = max(resets)
        later = [h for h in hits if h.start > last and h.tag in ("yes", "no", "unsure")]
        if later:
            hits = [h for h in hits if h.start > last]
    score = {"yes": 0.0, "no": 0.0, "unsure": 0.0}
    first = True
    for h in hits:
        if h.tag in score:
            score[h.tag] += 1.5 if first else 1.0
            first = False
        elif h.tag == "dontknow":
            score["unsure"] += 1.5 if first else 1.0
            first = False
    # spatial disagreement with the question ("they go on the bottom" to "...the top rack?")
    q_space = _spatial_concepts(normalise(asked.text))
    a_space = {h.target for h in hits if h.tag == "space"}
    if a_space and q_space:
        conflict = any((a, q) in _OPPOSITE for a in a_space for q in q_space) and not (
            a_space & q_space
        )
        if conflict:
            score["no"] += 1.2
        elif a_space <= q_space and score["no"] == 0:
            score["yes"] += 0.6
    # a location label of the domain, other than the one asked about
    if context.locations and score["yes"] + score["no"] + score["unsure"] == 0:
        q_text = " " + " ".join(normalise(asked.text)) + " "
        a_text = " " + " ".join(tokens) + " "
        for _, label in context.locations:
            lab = " " + " ".join(_phrase(label)) + " "
            if lab.strip() and lab in a_text and lab not in q_text:
                score["no"] += 1.0
    evidence = sum(score.values())
    local_flags = list(flags)
    if double_no and "involved" not in local_flags:
        local_flags.append("involved")
    logits = {label: 2.5 * s for label, s in score.items()}
    if evidence == 0:
        unclear_logit = 2.0
        local_flags.append("no-evidence")
    else:
        unclear_logit = -2.0
    if "injection" in flags or "empty" in flags:
        unclear_logit = 12.0
    elif "gibberish" in flags and evidence < 1.5:
        unclear_logit = 8.0
    if any(h.tag == "repeat" for h in hits) and evidence == 0:
        unclear_logit = 6.0
    cands = candidates(asked)
    raw = [logits[str(c)] if c is not None else unclear_logit for c in cands]
    return Grounding(cands, tuple(_log_softmax(raw)), tuple(local_flags))


def _ground_location(tokens: list[str], flags: list[str], asked: AskLocation) -> Grounding:
    table, weights = _location_table(asked)
    hits = table.match(tokens)
    mentions = _mentions(hits, tokens)
    direct = {m.target[3:] for m in mentions if m.target.startswith("id:") and not m.negated}
    neg_direct = {m.target[3:] for m in mentions if m.target.startswith("id:") and m.negated}
    pos_concepts: dict[str, float] = {}
    neg_concepts: set[str] = set()
    for m in sorted(mentions, key=lambda m: m.pos):
        if m.target.startswith("id:"):
            continue
        if m.negated:
            neg_concepts.add(m.target)
            pos_concepts.pop(m.target, None)
        else:
            pos_concepts[m.target] = 1.0
            neg_concepts.discard(m.target)
    scores: dict[str, float] = {}
    for loc_id, _ in asked.locations:
        w = weights[loc_id]
        s = 0.0
        for c, wc in w.items():
            if c in pos_concepts:
                s += wc
            if c in neg_concepts:
                s -= 1.5 * max(wc, 0.3)
        for c in pos_concepts:
            if c not in w and any((c, lc) in _OPPOSITE for lc in w):
                s -= 0.7
        if loc_id in direct:
            s += 1.0
        if loc_id in neg_direct:
            s -= 2.0
        scores[loc_id] = s
    evidence = bool(pos_concepts or direct)
    local_flags = list(flags)
    best = max(scores.values(), default=0.0)
    if not evidence or best <= 0:
        unclear_logit = 1.5 if not neg_concepts else 0.0
        local_flags.append("no-evidence")
        if any(h.tag == "dontknow" for h in hits) and not neg_concepts:
            local_flags.append("dont-know")
    else:
        unclear_logit = -4.0
    if "injection" in flags or "empty" in flags:
        unclear_logit = 14.0
    elif "gibberish" in flags and not evidence:
        unclear_logit = 10.0
    cands = candidates(asked)
    raw = [4.0 * scores[str(c)] if c is not None else unclear_logit for c in cands]
    return Grounding(cands, tuple(_log_softmax(raw)), tuple(local_flags))
