"""Text normalisation: lower-case tokens with contractions expanded, and typo distance."""

from __future__ import annotations

import re
import unicodedata
from difflib import SequenceMatcher
from functools import lru_cache

from rapidfuzz.distance import OSA

from dialogue.parsing._asked import MAX_ANSWER_CHARS

_CONTRACTIONS = (
    (r"\bcan'?t\b", "can not"),
    (r"\bwon'?t\b", "will not"),
    (r"\bshan'?t\b", "shall not"),
    (r"\bain'?t\b", "is not"),
    (r"n't\b", " not"),
    (r"\b(do|does|did|is|was|are|were|has|have|had|would|should|could|must)nt\b", r"\1 not"),
    (r"\bdont\b", "do not"),
    (r"\bim\b", "i am"),
    (
        r"(^|, |because |since |as |cause |think |guess |say |suppose |probably |maybe |but |and |"
        r"so |just |coz |cos |cuz )its\b",
        r"\1it is",
    ),
    (r"\bit's\b", "it is"),
    (r"\bthat'?s\b", "that is"),
    (r"\bwhat'?s\b", "what is"),
    (r"\bthere'?s\b", "there is"),
    (r"\bthey'?re\b", "they are"),
    (r"\byou'?re\b", "you are"),
    (r"'re\b", " are"),
    (r"'m\b", " am"),
    (r"'ve\b", " have"),
    (r"'ll\b", " will"),
    (r"'d\b", " would"),
    (r"'s\b", ""),
    (r"\bidk\b", "i do not know"),
    (r"\bdunno\b", "do not know"),
    (r"\bcuz\b|\bcos\b|\bcoz\b|\bbc\b|\bb/c\b", "because"),
    (r"\bcolou?r'?s\b", "colour"),
)
_COMPILED = tuple((re.compile(p), r) for p, r in _CONTRACTIONS)
_BREAK_CHARS = re.compile(r"[,.;:!?()\[\]\u2014\u2013]|\s-\s|\.\.\.")
_DROP_CHARS = re.compile(r"[^a-z0-9, ]+")


def normalise(text: str) -> list[str]:
    """Lower-case word tokens, contractions expanded; punctuation that ends a clause becomes ','."""
    t = unicodedata.normalize("NFKC", text[:MAX_ANSWER_CHARS]).lower()
    t = t.replace("\u2019", "'").replace("\u2018", "'").replace("`", "'")
    t = "".join(c for c in unicodedata.normalize("NFKD", t) if not unicodedata.combining(c))
    for pattern, repl in _COMPILED:
        t = pattern.sub(repl, t)
    t = _BREAK_CHARS.sub(" , ", t)
    t = t.replace("-", " ").replace("/", " ").replace("&", " and ").replace("+", " and ")
    t = t.replace("'", "")
    t = _DROP_CHARS.sub(" ", t)
    tokens = t.split()
    # collapse runs of clause marks
    out: list[str] = []
    for tok in tokens:
        if tok == "," and (not out or out[-1] == ","):
            continue
        out.append(tok)
    while out and out[-1] == ",":
        out.pop()
    return out


@lru_cache(maxsize=16_384)  # phrase tables are rebuilt per object from the same domain strings
def _phrase(text: str) -> tuple[str, ...]:
    return tuple(normalise(text))


def _osa(a: str, b: str) -> int:
    """Optimal string alignment distance (edits plus adjacent transpositions), in C."""
    return int(OSA.distance(a, b))


def _close(token: str, word: str) -> bool:
    """Is `token` a plausible typo of `word`?"""
    if token == word:
        return True
    lt, lw = len(token), len(word)
    if abs(lt - lw) > 2 or lw < 3 or lt < 3:
        return False
    if lw == 3 or lt == 3:
        return sorted(token) == sorted(word) and _osa(token, word) == 1
    if token[0] != word[0] and not (token[:2] == word[1::-1]):
        return False
    limit = 1 if lw <= 5 else 2
    if _osa(token, word) > limit:
        return False
    return SequenceMatcher(None, token, word).ratio() >= 0.75


def _variants(word: str) -> tuple[str, ...]:
    """The word and its plural and "-ish" forms, in a fixed order: phrase tables add them in
    this order, and the typo correction breaks ties by the order words were added, so a set
    here (ordered by the process's string hashing) made grounding differ between processes."""
    out = [word, word + "s", word + "es", word + "ish"]
    if word.endswith("y"):
        out.append(word[:-1] + "ies")
    if word.endswith("s") and len(word) > 3:
        out.append(word[:-1])
    return tuple(dict.fromkeys(out))
