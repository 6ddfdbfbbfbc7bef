"""The web page in headless Chromium, against the real service with the real model.

The service runs in a background thread (uvicorn on a free port of 127.0.0.1, a temporary SQLite
file); the page is driven with Playwright: drag the proposed object to another cell, answer the
question the robot asks by typing, and check that the belief chart moved after each. The test
saves `docs/screenshot.png`. The page's parts that need no model (the phone layout, own domains,
refused messages, the send control) are tested in test_page.py.

Chromium is Debian's (/usr/bin/chromium, `make chromium`); Playwright's own browsers are never
downloaded.
"""

from __future__ import annotations

import json
import shutil
import urllib.request
from collections.abc import Iterator
from typing import Any

import pytest

from tests.dialogue.service.browser import CHROMIUM, RecordedPage, ThreadServer, launch
from tests.paths import ROOT

pytestmark = [pytest.mark.browser, pytest.mark.model, pytest.mark.slow]

SCREENSHOT = ROOT / "docs" / "screenshot.png"
READY_TIMEOUT_S = 300.0  # the first run ever also converts the GGUF weights (~20 s)
STEP_TIMEOUT_MS = 120_000  # one reply may phrase a question with the model on a slow CPU
BARS = "rect.bar-fill"

if shutil.which(CHROMIUM) is None:
    pytest.skip(f"{CHROMIUM} is not installed (make chromium)", allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api")


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    from dialogue.service.app import create_app
    from dialogue.service.settings import Settings

    database = tmp_path_factory.mktemp("web") / "clarify.db"
    settings = Settings(database_url=f"sqlite:///{database}", load_model=True)
    with ThreadServer(create_app(settings)) as server:
        server.wait_ready(READY_TIMEOUT_S)
        yield server.url


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    with sync_api.sync_playwright() as playwright:
        chromium = launch(playwright)
        yield chromium
        chromium.close()


@pytest.fixture
def page(browser: Any) -> Iterator[RecordedPage]:
    recorded = RecordedPage(browser, timeout_ms=STEP_TIMEOUT_MS)
    yield recorded
    recorded.close()


def _probabilities(page: Any) -> dict[str, float]:
    bars = page.locator(BARS)
    return {
        bar.get_attribute("data-label"): float(bar.get_attribute("data-probability"))
        for bar in bars.all()
    }


def _changed(before: dict[str, float], after: dict[str, float]) -> bool:
    return before.keys() == after.keys() and any(abs(before[k] - after[k]) > 1e-6 for k in before)


def _session(page: Any) -> dict[str, Any]:
    session: dict[str, Any] = page.evaluate("() => window.Clarify.state.session")
    return session


def _start(page: Any, url: str, domain: str = "dishwasher") -> dict[str, Any]:
    page.goto(f"{url}/")
    page.wait_for_selector("body[data-ready=true]")
    page.get_by_test_id("domain-select").select_option(domain)
    page.get_by_test_id("new-session").click()
    page.wait_for_selector('.chip[data-role="proposed"][draggable="true"]')
    page.wait_for_selector(f"{BARS}[data-probability]")
    return _session(page)


def _answer_text(question: dict[str, Any]) -> str:
    """A free-text answer of the kind the question asks for."""
    options = question["options"]
    if "features" in options:
        features = options["features"]
        return f"the {'material' if 'material' in features else features[0]}"
    if "locations" in options:
        return str(next(iter(options["locations"].values())))
    return "yes"


def test_drag_answer_and_chart(service: str, page: RecordedPage) -> None:
    p = page.page
    session = _start(p, service)
    assert p.locator("#grid .cell").count() == len(session["domain"]["locations"]) == 4
    proposal = session["proposal"]
    obj, proposed = proposal["object"], proposal["location"]
    chip = p.get_by_test_id(f"chip-{obj}")
    assert chip.get_attribute("draggable") == "true"
    assert p.get_by_test_id(f"cell-{proposed}").get_by_test_id(f"chip-{obj}").count() == 1
    before = _probabilities(p)
    assert before and abs(sum(before.values()) - 1) < 1e-6

    target = next(loc["id"] for loc in session["domain"]["locations"] if loc["id"] != proposed)
    p.drag_and_drop(f'[data-testid="chip-{obj}"]', f'[data-testid="cell-{target}"]')

    # The default policy asks why after a correction; the question shows in the chat.
    question_msg = p.locator("[data-testid=msg-robot][data-kind=question]").last
    question_msg.wait_for()
    session = _session(p)
    assert session["placements"][obj] == target
    assert p.get_by_test_id(f"cell-{target}").get_by_test_id(f"chip-{obj}").count() == 1
    question = session["pending_question"]
    assert question is not None
    assert question_msg.locator(".text").text_content() == question["text"]
    after_drag = _probabilities(p)
    assert _changed(before, after_drag), (before, after_drag)
    assert p.get_by_test_id("quick-replies").locator("button").count() >= 1

    # Answer by typing, as a person would.
    robot_before = p.locator("[data-testid=msg-robot]").count()
    p.get_by_test_id("chat-input").fill(_answer_text(question))
    p.get_by_test_id("chat-send").click()
    p.wait_for_function(
        "n => document.querySelectorAll('[data-testid=msg-robot]').length > n"
        " && document.getElementById('layout').getAttribute('aria-busy') === 'false'",
        arg=robot_before,
    )
    session = _session(p)
    kinds = p.locator("[data-testid=msg-robot]").evaluate_all(
        "nodes => nodes.map(n => n.dataset.kind)"
    )
    assert "reask" not in kinds[robot_before:], "the typed answer was not understood"
    after_answer = _probabilities(p)
    assert _changed(after_drag, after_answer), (after_drag, after_answer)
    title = p.get_by_test_id("belief-title").text_content() or ""
    assert f"{session['belief']['normalized_entropy']:.2f}" in title

    p.wait_for_timeout(600)  # let the bar transitions finish before the picture
    SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
    p.screenshot(path=str(SCREENSHOT), full_page=True)
    assert SCREENSHOT.stat().st_size > 10_000
    assert page.errors == []
    assert page.dialogs == []


MARKUP = '<img src=x onerror=alert(1)><script>alert("x")</script>'


def test_server_text_renders_as_text(service: str, page: RecordedPage) -> None:
    """Markup in a question, an object name or a bar label shows as characters, never runs."""
    p = page.page
    _start(p, service)
    p.evaluate(
        """markup => {
            const session = structuredClone(window.Clarify.state.session);
            session.pending_question = {
                id: 999999, kind: "feature", text: markup, object: markup, structured: {},
                options: {features: [markup]},
            };
            session.belief.bars = [{label: markup, probability: 1}];
            window.Clarify.addRobotMessage({kind: "info", text: markup});
            window.Clarify.applySession(session);
        }""",
        MARKUP,
    )
    log = p.get_by_test_id("chat-log")
    texts = log.locator(".text").all_text_contents()
    assert texts.count(MARKUP) == 2  # the info message and the question
    assert p.locator("#chat-log img, #chat-log script, #quick-replies img").count() == 0
    assert p.locator("#quick-replies label", has_text=MARKUP).count() == 1
    assert p.locator(f"{BARS}[data-label]").get_attribute("data-label") == MARKUP
    assert p.locator("#belief-chart text.bar-label").text_content() == MARKUP
    assert p.locator("main img, main script").count() == 0
    p.wait_for_timeout(200)
    assert page.dialogs == []
    assert page.errors == []


def test_a_refused_message_is_shown_and_kept(service: str, page: RecordedPage) -> None:
    """Text the service refuses (here: over the length limit, 422) is not lost."""
    p = page.page
    before = _start(p, service)
    too_long = "put it on the top rack " * 100
    p.get_by_test_id("chat-input").fill(too_long)
    p.get_by_test_id("chat-input").press("Enter")
    p.wait_for_selector("#status:not([hidden])")
    assert "Could not do that" in (p.locator("#status").text_content() or "")
    assert "2000" in (p.locator("#status").text_content() or "")
    assert p.get_by_test_id("chat-input").input_value() == too_long.strip()
    assert _session(p)["event_count"] == before["event_count"]
    assert page.dialogs == []
    assert [e for e in page.errors if "status of 422" not in e] == []


def test_domains_listed(service: str, page: RecordedPage) -> None:
    """The picker lists what GET /v1/domains lists."""
    with urllib.request.urlopen(f"{service}/v1/domains", timeout=10) as response:
        listed = json.load(response)
    p = page.page
    p.goto(f"{service}/")
    p.wait_for_selector("body[data-ready=true]")
    options = p.get_by_test_id("domain-select").locator("option").all_text_contents()
    assert options == [*listed, "your own domain\u2026"]
    assert page.errors == []
