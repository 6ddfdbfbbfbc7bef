"""Golden files: expected renders kept as files under tests/golden/, compared byte for byte.

After a deliberate change to a template (prompts/*.j2) or to what is passed to it, regenerate
the files and review their diff before committing it:

    CLARIFY_REGEN_GOLDEN=1 python -m pytest tests/dialogue/parsing tests/dialogue/phrasing -k golden

With CLARIFY_REGEN_GOLDEN=1 each golden test writes its file instead of failing; without it a
render that differs from its file by a single byte fails, showing the diff.
"""

from __future__ import annotations

import difflib
import os
from pathlib import Path

GOLDEN = Path(__file__).parent
REGENERATE = os.environ.get("CLARIFY_REGEN_GOLDEN") == "1"


def golden_path(name: str) -> Path:
    return GOLDEN / name


def assert_golden(name: str, text: str) -> None:
    """`text`, encoded as UTF-8, is byte for byte the file tests/golden/<name>."""
    path = golden_path(name)
    data = text.encode("utf-8")
    if REGENERATE:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    assert path.is_file(), f"no golden file {path}: write it with CLARIFY_REGEN_GOLDEN=1"
    expected = path.read_bytes()
    if data != expected:
        diff = "".join(
            difflib.unified_diff(
                expected.decode("utf-8", "replace").splitlines(keepends=True),
                text.splitlines(keepends=True),
                fromfile=f"tests/golden/{name}",
                tofile="rendered",
            )
        )
        raise AssertionError(f"the render differs from tests/golden/{name}:\n{diff or data!r}")
