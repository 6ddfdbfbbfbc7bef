"""How big the hand-written lexicon is: its phrases (every string in `dialogue/lexicon.toml`) by
section, and its lines. The parser work tracks this figure: where the model reads what a rule
used to read, the rule goes, so the count should only fall.

    python -m evals.lexicon_size
"""

from __future__ import annotations

import argparse
import tomllib
from pathlib import Path
from typing import Any

LEXICON = Path(__file__).resolve().parents[1] / "dialogue" / "lexicon.toml"


def phrase_count(value: Any) -> int:
    """The strings under `value`, at any depth."""
    if isinstance(value, str):
        return 1
    if isinstance(value, list):
        return sum(phrase_count(v) for v in value)
    if isinstance(value, dict):
        return sum(phrase_count(v) for v in value.values())
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m evals.lexicon_size", description=__doc__)
    ap.add_argument("path", nargs="?", type=Path, default=LEXICON)
    args = ap.parse_args(argv)
    text = args.path.read_text(encoding="utf-8")
    data = tomllib.loads(text)
    print(f"{args.path.name}: {phrase_count(data)} phrases, {len(text.splitlines())} lines")
    for section, value in data.items():
        print(f"  {section:<16} {phrase_count(value):>5}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
