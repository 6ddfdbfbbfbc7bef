"""A user's own domains, end to end: `clarify serve --domains` serves them by file name, GET
/v1/domains lists them, a session names them, and the session keeps its domain when read back.
Inline domains keep theirs too. (The page's side of this is in test_page.py.)"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

import inference as inf
from tests.server_process import ServerProcess
from tests.test_docs import ENGINE, marked_block

pytestmark = pytest.mark.slow

DESK = json.loads(marked_block(ENGINE, "minimal domain"))


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    work = tmp_path_factory.mktemp("domains")
    folder = work / "mine"
    folder.mkdir()
    (folder / "desk.json").write_text(json.dumps(DESK))
    laundry = inf.domain_to_json(inf.load_domain("laundry"))
    (folder / "my-laundry.json").write_text(json.dumps(laundry))
    single = work / "office-desk.json"
    single.write_text(json.dumps({**DESK, "name": "office desk"}))
    proc = ServerProcess(
        work / "d.db", extra_args=("--domains", str(folder), "--domains", str(single))
    )
    proc.start()
    yield proc
    proc.stop()


def test_the_operators_domains_are_listed_beside_the_shipped_ones(served: ServerProcess) -> None:
    listed = httpx.get(f"{served.url}/v1/domains").json()
    assert listed == sorted([*inf.shipped_domain_names(), "desk", "my-laundry", "office-desk"])


def test_a_session_on_an_operators_domain_keeps_it(served: ServerProcess) -> None:
    r = httpx.post(f"{served.url}/v1/sessions", json={"domain": "office-desk"})
    assert r.status_code == 201, r.text
    session = r.json()["session"]
    assert session["domain"]["name"] == "office desk"
    again = httpx.get(f"{served.url}/v1/sessions/{session['id']}").json()
    assert again["domain"] == session["domain"]
    summary = next(
        s for s in httpx.get(f"{served.url}/v1/sessions").json() if s["id"] == session["id"]
    )
    assert summary["domain"] == "office desk"


def test_an_operators_domain_speaks_with_its_own_phrases(served: ServerProcess) -> None:
    r = httpx.post(f"{served.url}/v1/sessions", json={"domain": "my-laundry"})
    assert r.status_code == 201, r.text
    turn = r.json()
    locations = turn["session"]["domain"]["locations"]
    assert locations[0] == {"id": "whites", "label": "whites basket", "in": "in the whites basket"}
    proposal = turn["messages"][0]["text"]
    assert " in the " in proposal and " on the " not in proposal


def test_an_inline_domain_session_reads_back_its_own_domain(served: ServerProcess) -> None:
    r = httpx.post(f"{served.url}/v1/sessions", json={"domain": DESK})
    assert r.status_code == 201, r.text
    sid = r.json()["session"]["id"]
    again = httpx.get(f"{served.url}/v1/sessions/{sid}").json()
    assert again["domain"]["name"] == "desk"
    assert [loc["in"] for loc in again["domain"]["locations"]] == [
        "in the top drawer",
        "on the desk tray",
        "on the shelf",
    ]


def test_a_bad_inline_domain_gets_the_loaders_error(served: ServerProcess) -> None:
    bad = json.loads(json.dumps(DESK).replace('"pen": "drawer"', '"pencil": "drawer"'))
    r = httpx.post(f"{served.url}/v1/sessions", json={"domain": bad})
    assert r.status_code == 422
    assert r.json() == {
        "detail": "request body: at hypotheses.trees[0].tree.branches.pencil: unknown value "
        "'pencil' of 'kind'; values are ['pen', 'paper']",
        "code": "invalid_domain",
    }


def test_a_bad_domain_file_stops_the_start_naming_it(tmp_path: Path) -> None:
    bad = tmp_path / "shelf.json"
    bad.write_text(json.dumps({**DESK, "hypotheses": []}))
    proc = ServerProcess(tmp_path / "bad.db", extra_args=("--domains", str(bad)))
    with pytest.raises(RuntimeError) as raised:
        proc.start(timeout=60)
    message = f"domain file {str(bad)!r}: at hypotheses: must be an object, got an array []"
    assert message in str(raised.value)
