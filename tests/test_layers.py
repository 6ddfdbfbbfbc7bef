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


EVALS_ONLY = ("evals", "matplotlib", "tqdm", "aiohttp")


def imports_with_scope(path: Path) -> list[tuple[str, bool]]:
    """Every absolute import in `path`, with whether it sits at module level (not in a function)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    found: list[tuple[str, bool]] = []

    def visit(node: ast.AST, top: bool) -> None:
        for child in ast.iter_child_nodes(node):
            inner = top and not isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef)
            if isinstance(child, ast.Import):
                found.extend((a.name.split(".")[0], top) for a in child.names)
            elif isinstance(child, ast.ImportFrom) and child.module and child.level == 0:
                found.append((child.module.split(".")[0], top))
            visit(child, inner)

    visit(tree, True)
    return found


@pytest.mark.parametrize("path", sorted((ROOT / "dialogue").rglob("*.py")), ids=str)
def test_dialogue_never_imports_evals_except_the_cli_lazily(path):
    for name, top in imports_with_scope(path):
        if name not in EVALS_ONLY:
            continue
        # The CLI entry point may dispatch to an evals command, inside that command only.
        assert path == ROOT / "dialogue" / "cli.py" and name == "evals" and not top, (
            f"{path.relative_to(ROOT)} imports {name}"
        )


def test_the_layer_rules_see_the_lazy_imports_they_police():
    # A guard for the guard: the CLI's lazy dispatch to evals is found, and found as lazy.
    found = imports_with_scope(ROOT / "dialogue" / "cli.py")
    assert ("evals", False) in found
    assert ("evals", True) not in found


def test_serving_imports_no_evaluation_package():
    code = (
        "import sys, dialogue.service.app, dialogue.cli, dialogue.client\n"
        f"print(','.join(m for m in {EVALS_ONLY!r} if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT
    )
    assert out.stdout.strip() == ""
