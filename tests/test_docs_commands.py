"""The shell commands in the docs run as written, against a live server: the README's REST
examples in order, and the inline-domain command in docs/engine.md.

The `sh` block of "The REST API by example" is run by bash with `set -e -o pipefail` and curl
made to fail on any HTTP error (`--fail-with-body`), so a 409 because a question is pending, a
422 or a 404 fails the test with the server's answer. The server is `clarify serve --no-model`
(grounding-only parsing) on a free port; the block's `localhost:8000` is pointed at it. The
robot's replies quoted in the block's comments must be what it said.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.paths import ROOT
from tests.server_process import ServerProcess
from tests.test_docs import ENGINE, marked_block

pytestmark = pytest.mark.slow

README = ROOT / "README.md"

for tool in ("bash", "curl", "jq"):
    if shutil.which(tool) is None:
        pytest.skip(f"{tool} is not installed", allow_module_level=True)


def readme_rest_block() -> str:
    text = README.read_text(encoding="utf-8")
    section = text[text.index("## The REST API by example") :]
    found = re.search(r"```sh\n(.*?)\n```", section, re.DOTALL)
    assert found, "the README's REST section has no sh block"
    return found.group(1)


def quoted_replies(block: str) -> list[str]:
    """The lines the block's comments quote as the robot's replies ('#   Got it: ...'; a
    comment in parentheses describes a reply instead of quoting it)."""
    return [m.group(1) for m in re.finditer(r"^#   ([^(].*)$", block, re.MULTILINE)]


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    proc = ServerProcess(tmp_path_factory.mktemp("readme") / "readme.db")
    proc.start()
    yield proc
    proc.stop()


def test_the_block_uses_jq_for_the_id_and_starts_a_session():
    block = readme_rest_block()
    assert "SID=$(curl" in block and "| jq -r .session.id)" in block
    assert "SID=..." not in block
    assert block.count("localhost:8000") >= 10
    assert len(quoted_replies(block)) >= 2


def run_block(block: str, port: int, cwd: Path) -> str:
    """Run `block` in bash in `cwd`, pointed at the server on `port`; its stdout."""
    script = cwd / "block.sh"
    script.write_text(
        "set -e -o pipefail\n"
        'curl() { command curl --fail-with-body --max-time 30 "$@"; }\n'
        + block.replace("localhost:8000", f"localhost:{port}")
        + "\n",
        encoding="utf-8",
    )
    run = subprocess.run(
        ["bash", str(script)], capture_output=True, text=True, timeout=120, cwd=cwd
    )
    assert run.returncode == 0, f"stdout:\n{run.stdout}\nstderr:\n{run.stderr}"
    return run.stdout


def test_the_readme_examples_run_in_order(server: ServerProcess, tmp_path: Path) -> None:
    block = readme_rest_block()
    out = run_block(block, server.port, tmp_path)
    said = out.splitlines()
    for reply in quoted_replies(block):
        assert reply in said, f"the README quotes {reply!r}; the robot said:\n{out}"
    assert '"status":"ok"' in out


def test_the_inline_domain_command_in_the_engine_doc_runs(
    server: ServerProcess, tmp_path: Path
) -> None:
    (tmp_path / "desk.json").write_text(marked_block(ENGINE, "minimal domain"), encoding="utf-8")
    block = marked_block(ENGINE, "inline domain")
    out = run_block(block, server.port, tmp_path)
    quoted = quoted_replies(block)
    assert quoted and out.splitlines() == quoted
