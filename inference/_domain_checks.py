"""Checks of decoded JSON values for the domain loader: each names the file and the path of a
bad value, and quotes it short (a value may be a whole document)."""

from __future__ import annotations

import unicodedata
from collections.abc import Mapping, Sequence
from typing import Any

from ._errors import DomainError

MAX_NAME_CHARS = 60


def as_mapping(raw: Any, source: str, path: str) -> dict[str, Any]:
    if not isinstance(raw, dict):
        raise DomainError(source, path, f"must be an object, got {json_kind(raw)}")
    for key in raw:
        if not isinstance(key, str):
            raise DomainError(source, path, f"keys must be strings, got {quoted(key)}")
    return raw


def json_kind(raw: Any) -> str:
    """What a decoded JSON value is, in JSON's words (a missing key reads as null)."""
    if raw is None:
        return "nothing (the key is missing or null)"
    if isinstance(raw, bool):
        return f"{str(raw).lower()}"
    kinds = {list: "an array", str: "a string", int: "a number", float: "a number"}
    return kinds.get(type(raw), type(raw).__name__) + f" {quoted(raw)}"


def as_string(raw: Any, source: str, path: str) -> str:
    if not isinstance(raw, str) or not raw.strip():
        raise DomainError(source, path, f"must be a non-empty string, got {json_kind(raw)}")
    return checked_text(raw, source, path, MAX_NAME_CHARS)


def checked_text(raw: str, source: str, path: str, limit: int) -> str:
    """Short, printable text: no control characters or lone surrogates (they cannot be stored
    or encoded), and no chat-template markers (the text goes into model prompts)."""
    if len(raw) > limit:
        raise DomainError(source, path, f"at most {limit} characters, got {len(raw)}")
    for ch in raw:
        if unicodedata.category(ch) in ("Cc", "Cs") and ch not in "\t\n":
            raise DomainError(source, path, f"must not contain the character U+{ord(ch):04X}")
    if "<|" in raw or "|>" in raw:
        raise DomainError(source, path, "must not contain '<|' or '|>'")
    return raw


def quoted(raw: Any, limit: int = 40) -> str:
    """A value quoted in an error message, cut short (it may be a whole document)."""
    text = repr(raw)
    return text if len(text) <= limit else text[:limit] + "..."


def some_items(items: Sequence[str], limit: int = 10) -> str:
    """A list quoted in an error message, its first `limit` items."""
    shown = ", ".join(repr(x) for x in items[:limit])
    return f"[{shown}{', ...' if len(items) > limit else ''}]"


def only_keys(entry: Mapping[str, Any], allowed: set[str], source: str, path: str) -> None:
    for key in entry:
        if key not in allowed:
            raise DomainError(
                source,
                f"{path}.{key}" if path else key,
                f"unknown key {quoted(key)}; expected one of {sorted(allowed)}",
            )
