"""The layering rules, as tests: inference stays numpy-only; only the service imports FastAPI."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

from tests.paths import ROOT

HEAVY = ("torch", "transformers", "pydantic", "fastapi", "sqlalchemy", "jinja2", "dialogue")


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def test_importing_inference_loads_no_heavy_layer():
    code = (
        "import sys, inference, inference.simulate, inference.family\n"
        f"bad = [m for m in {HEAVY!r} if m in sys.modules]\n"
        "print(','.join(bad))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT
    )
    assert out.stdout.strip() == ""


@pytest.mark.parametrize("path", sorted((ROOT / "inference").rglob("*.py")), ids=lambda p: p.name)
def test_inference_imports_only_numpy_and_stdlib(path):
    allowed = set(sys.stdlib_module_names) | {"numpy", "scipy", "inference"}
    assert imported_modules(path) <= allowed


@pytest.mark.parametrize("path", sorted((ROOT / "dialogue").rglob("*.py")), ids=lambda p: p.name)
def test_only_the_service_imports_fastapi(path):
    if "service" in path.relative_to(ROOT / "dialogue").parts[:1]:
        return
    assert "fastapi" not in imported_modules(path) and "starlette" not in imported_modules(path)


def test_simulate_command_does_not_load_torch():
    code = (
        "import sys; from dialogue import cli; "
        "cli.main(['simulate', '--domain', 'dishwasher', '--true', 'by colour', "
        "'--out', sys.argv[1]]); print('torch' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(ROOT / ".pytest_cache" / "t.json")],
        capture_output=True,
        text=True,
        check=True,
        cwd=ROOT,
    )
    assert out.stdout.strip().splitlines()[-1] == "False"
