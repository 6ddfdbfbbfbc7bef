"""The converted model's tokenizer, read with the `tokenizers` library alone (no transformers).

It gives what transformers' fast tokenizer gives for the same folder (`tests/dialogue/model/
test_llama.py` checks): the ids of a text with no special tokens added (ChatML markers in the text
are parsed as their tokens), text from ids with the special tokens dropped, the padding id, and
the ids of the named special tokens, which end a generated turn.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dialogue._errors import ModelError

TOKENIZER_FILE = "tokenizer.json"
TOKENIZER_CONFIG_FILE = "tokenizer_config.json"
# The tokens transformers names in `all_special_ids`, in its order (SmolLM2 sets the first
# three and the pad).
NAMED_SPECIAL_TOKENS = (
    "bos_token",
    "eos_token",
    "unk_token",
    "sep_token",
    "pad_token",
    "cls_token",
    "mask_token",
)
EXTRA_SPECIAL_TOKENS = ("additional_special_tokens", "extra_special_tokens")


@dataclass(frozen=True)
class Tokenizer:
    backend: Any  # a `tokenizers.Tokenizer`
    pad_token_id: int | None
    all_special_ids: tuple[int, ...]

    def encode(self, text: str) -> list[int]:
        return list(self.backend.encode(text, add_special_tokens=False).ids)

    def decode(self, ids: list[int], *, skip_special_tokens: bool = True) -> str:
        return str(self.backend.decode(ids, skip_special_tokens=skip_special_tokens))


def read_tokenizer(folder: Path) -> Tokenizer:
    """The tokenizer saved in `folder` (`tokenizer.json` and `tokenizer_config.json`)."""
    from tokenizers import Tokenizer as Backend

    try:
        backend = Backend.from_file(str(folder / TOKENIZER_FILE))
        config = json.loads((folder / TOKENIZER_CONFIG_FILE).read_text(encoding="utf-8"))
    except Exception as exc:  # tokenizers raises a bare Exception for a file it cannot parse
        raise ModelError(f"could not load the tokenizer from {folder}: {exc}") from exc
    if not isinstance(config, dict):
        raise ModelError(f"{folder / TOKENIZER_CONFIG_FILE} holds no object")

    def id_of(token: object, name: str) -> int:
        text = token.get("content") if isinstance(token, dict) else token
        found = backend.token_to_id(text) if isinstance(text, str) else None
        if found is None:
            raise ModelError(f"{folder / TOKENIZER_CONFIG_FILE}: {name} {token!r} is no token")
        return int(found)

    named = {name: id_of(config[name], name) for name in NAMED_SPECIAL_TOKENS if config.get(name)}
    extra: list[object] = []
    for key in EXTRA_SPECIAL_TOKENS:
        listed = config.get(key) or []
        if isinstance(listed, dict):  # {name: token}
            listed = list(listed.values())
        if not isinstance(listed, list):
            raise ModelError(f"{folder / TOKENIZER_CONFIG_FILE}: {key} {listed!r} is no list")
        extra += listed
    special: list[int] = []
    for token_id in [*named.values(), *(id_of(t, "additional special token") for t in extra)]:
        if token_id not in special:
            special.append(token_id)
    return Tokenizer(backend, named.get("pad_token"), tuple(special))
