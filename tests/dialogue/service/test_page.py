"""The web page's own behaviour in headless Chromium, against the real service without a model
(grounding-only parsing and template questions; the model's part is test_web_page.py's).

- the layout at a phone's width (390 px) and at a desktop's, with a screenshot of each in docs/;
- one send control: Send sends the typed text, or else the ticked options; "Not sure" sends the
  words "not sure";
- a message the service refuses is marked as not taken, never shown as sent;
- the operator's domains (`--domains DIR`) are listed and can be picked, a domain can be pasted
  or loaded from a file, the loader's error is shown, and a resumed session shows its own domain
  and the wording that was stored.
"""

from __future__ import annotations

import json
import shutil
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.dialogue.service.browser import (
    CHROMIUM,
    DESKTOP,
    PHONE,
    RecordedPage,
    ThreadServer,
    launch,
)
from tests.paths import ROOT
from tests.test_docs import ENGINE, marked_block

pytestmark = [pytest.mark.browser]

SCREENSHOTS = {"phone": ROOT / "docs" / "screenshot-phone.png", "desktop": DESKTOP}
PHONE_SHOT = ROOT / "docs" / "screenshot-phone.png"
DESKTOP_SHOT = ROOT / "docs" / "screenshot-desktop.png"

if shutil.which(CHROMIUM) is None:
    pytest.skip(f"{CHROMIUM} is not installed (make chromium)", allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api")

BOOKSHELF = {
    "name": "bookshelf",
    "description": "A living-room bookshelf, a magazine basket and a desk.",
    "features": {
        "kind": ["hardback", "paperback", "magazine"],
        "colour": ["black", "white", "red"],
        "topic": ["history", "poetry", "cooking"],
    },
    "locations": [
        {"id": "top", "label": "top shelf"},
        {"id": "second", "label": "second shelf"},
        {"id": "third", "label": "third shelf"},
        {"id": "basket", "label": "magazine basket"},
        {"id": "desk", "label": "desk", "in": "on the desk by the window"},
    ],
    "objects": [
        {
            "name": "white poetry paperback",
            "features": {"kind": "paperback", "colour": "white", "topic": "poetry"},
        },
        {
            "name": "black history hardback",
            "features": {"kind": "hardback", "colour": "black", "topic": "history"},
        },
        {
            "name": "red cooking magazine",
            "features": {"kind": "magazine", "colour": "red", "topic": "cooking"},
        },
    ],
    "hypotheses": {"family": "all-trees", "max_features": 2},
}


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    from dialogue.service.app import create_app
    from dialogue.service.settings import Settings
    from dialogue.sessions.language import Language

    work = tmp_path_factory.mktemp("page")
    (work / "domains").mkdir()
    (work / "domains" / "bookshelf.json").write_text(json.dumps(BOOKSHELF))
    settings = Settings(
        database_url=f"sqlite:///{work / 'clarify.db'}",
        load_model=False,
        domains=[work / "domains"],
    )
    with ThreadServer(create_app(settings, language=Language(None))) as server:
        server.wait_ready(30)
        yield server.url


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    with sync_api.sync_playwright() as playwright:
        chromium = launch(playwright)
        yield chromium
        chromium.close()


@pytest.fixture
def phone(browser: Any) -> Iterator[RecordedPage]:
    recorded = RecordedPage(browser, PHONE)
    yield recorded
    recorded.close()


@pytest.fixture
def desktop(browser: Any) -> Iterator[RecordedPage]:
    recorded = RecordedPage(browser, DESKTOP)
    yield recorded
    recorded.close()


def _get(url: str) -> Any:
    with urllib.request.urlopen(url, timeout=10) as response:
        return json.load(response)


def _session(page: Any) -> dict[str, Any]:
    session: dict[str, Any] = page.evaluate("() => window.Clarify.state.session")
    return session


def _idle(page: Any) -> None:
    page.wait_for_function(
        "() => document.getElementById('layout').getAttribute('aria-busy') === 'false'"
    )


def _start(page: Any, url: str, domain: str = "dishwasher") -> dict[str, Any]:
    page.goto(f"{url}/")
    page.wait_for_selector("body[data-ready=true]")
    page.get_by_test_id("domain-select").select_option(domain)
    page.get_by_test_id("new-session").click()
    page.wait_for_selector('.chip[data-role="proposed"]')
    return _session(page)


def _to_a_feature_question(page: Any, url: str) -> dict[str, Any]:
    """A dishwasher session where the robot asks which features mattered: correct its first
    proposal with the cell's button (a phone has no drag and drop)."""
    session = _start(page, url)
    proposed = session["proposal"]["location"]
    target = next(loc["id"] for loc in session["domain"]["locations"] if loc["id"] != proposed)
    page.get_by_test_id(f"move-{target}").click()
    page.get_by_test_id("feature-options").wait_for()
    _idle(page)
    session = _session(page)
    assert session["pending_question"]["kind"] == "feature"
    return session


def _outside(page: Any, width: int) -> list[str]:
    """The visible elements that reach past the viewport's width."""
    found: list[str] = page.evaluate(
        """width => [...document.querySelectorAll('body *')]
            .filter(n => n.getClientRects().length && getComputedStyle(n).visibility !== 'hidden')
            .filter(n => !n.closest('.visually-hidden'))
            .filter(n => { const r = n.getBoundingClientRect();
                           return r.width > 0 && (r.left < -0.5 || r.right > width + 0.5); })
            .map(n => n.tagName + (n.id ? '#' + n.id : '') + '.' + n.className)""",
        width,
    )
    return found


def _box(page: Any, selector: str) -> dict[str, float]:
    box: dict[str, float] = page.locator(selector).bounding_box()
    return box


def test_the_phone_layout_fits_390_px_in_one_column(service: str, phone: RecordedPage) -> None:
    p = phone.page
    _to_a_feature_question(p, service)
    assert _outside(p, PHONE["width"]) == []
    assert p.evaluate("() => document.documentElement.scrollWidth") <= PHONE["width"]
    # One column, in the order of use: the scene, the proposal, the chat, the belief.
    scene, proposal = _box(p, ".panel.scene"), _box(p, ".panel.proposal")
    chat, belief = _box(p, ".panel.chat"), _box(p, ".panel.belief")
    assert scene["x"] == proposal["x"] == chat["x"] == belief["x"]
    assert scene["y"] < proposal["y"] < chat["y"] < belief["y"]
    assert chat["width"] > PHONE["width"] - 40
    # The controls a person needs are on the page and large enough to tap.
    for test_id in ("chat-input", "chat-send", "option-none", "option-not-sure"):
        box = _box(p, f"[data-testid={test_id}]")
        assert box["height"] >= 30, (test_id, box)
    p.wait_for_timeout(500)  # the bar transitions
    p.screenshot(path=str(PHONE_SHOT), full_page=True)
    assert PHONE_SHOT.stat().st_size > 10_000
    assert phone.errors == [] and phone.dialogs == []


def test_the_desktop_layout_has_two_columns(service: str, desktop: RecordedPage) -> None:
    p = desktop.page
    _to_a_feature_question(p, service)
    assert p.evaluate("() => document.documentElement.scrollWidth") <= DESKTOP["width"]
    scene, chat = _box(p, ".panel.scene"), _box(p, ".panel.chat")
    assert chat["x"] > scene["x"] + scene["width"]
    assert _box(p, "body")["height"] <= DESKTOP["height"] + 1  # panels scroll, not the page
    p.wait_for_timeout(500)
    p.screenshot(path=str(DESKTOP_SHOT), full_page=True)
    assert DESKTOP_SHOT.stat().st_size > 10_000
    assert desktop.errors == [] and desktop.dialogs == []


def test_one_send_control_sends_the_ticked_options(service: str, desktop: RecordedPage) -> None:
    p = desktop.page
    session = _to_a_feature_question(p, service)
    assert p.get_by_role("button", name="Send", exact=True).count() == 1
    assert p.locator("#quick-replies button[type=submit]").count() == 0
    # Nothing typed and nothing ticked: nothing is sent, and the page says what to do.
    p.get_by_test_id("chat-send").click()
    assert "Tick what mattered" in (p.get_by_test_id("status").text_content() or "")
    assert _session(p)["event_count"] == session["event_count"]
    p.get_by_test_id("option-material").check()
    p.get_by_test_id("chat-send").click()
    p.wait_for_function("() => !window.Clarify.state.session.pending_question")
    events = _get(f"{service}/v1/sessions/{session['id']}/events")
    assert events[-2]["type"] == "answered"
    assert events[-2]["payload"]["structured"] == ["material"]
    person = p.get_by_test_id("msg-person").last.locator(".text").text_content()
    assert person == "The material."


def test_not_sure_sends_the_words_not_sure(service: str, desktop: RecordedPage) -> None:
    p = desktop.page
    session = _to_a_feature_question(p, service)
    before = session["event_count"]
    p.get_by_test_id("option-not-sure").click()
    p.wait_for_function(f"() => window.Clarify.state.session.event_count > {before}")
    _idle(p)
    events = _get(f"{service}/v1/sessions/{session['id']}/events")
    answered = [e for e in events if e["type"] == "answered"]
    assert [e["payload"]["text"] for e in answered] == ["not sure"]
    bubble = p.get_by_test_id("msg-person").last
    assert bubble.locator(".text").text_content() == "Not sure."
    assert bubble.get_attribute("data-refused") is None
    assert desktop.errors == []


def test_a_refused_message_is_marked_not_sent(service: str, phone: RecordedPage) -> None:
    p = phone.page
    before = _start(p, service)
    too_long = "put it on the top rack " * 100
    p.get_by_test_id("chat-input").fill(too_long)
    p.get_by_test_id("chat-send").click()
    refused = p.locator("[data-testid=msg-person][data-refused=true]")
    refused.wait_for()
    assert refused.count() == 1
    assert refused.locator(".text").text_content() == too_long.strip()
    note = refused.get_by_test_id("refused-note").text_content() or ""
    assert note.startswith("Not taken:") and "2000" in note
    assert p.locator("[data-testid=msg-person]:not([data-refused])").count() == 0
    assert p.get_by_test_id("chat-input").input_value() == too_long.strip()
    assert _session(p)["event_count"] == before["event_count"]
    # A refused structured answer is marked the same way: a correction to a made-up place.
    p.evaluate(
        """() => {
            const s = structuredClone(window.Clarify.state.session);
            s.domain.locations.push({id: "Q9", label: "the roof", in: "on the roof"});
            window.Clarify.applySession(s);
        }"""
    )
    p.get_by_test_id("move-Q9").click()
    p.locator("[data-testid=msg-person][data-refused=true]").nth(1).wait_for()
    last = p.get_by_test_id("msg-person").last
    assert last.locator(".text").text_content() == (
        f"No, put the {before['proposal']['object']} on the roof."
    )
    assert "Not taken:" in (last.get_by_test_id("refused-note").text_content() or "")
    assert [e for e in phone.errors if "status of 422" not in e] == []


def test_an_operators_domain_is_listed_picked_and_resumed(service: str, desktop: RecordedPage):
    assert "bookshelf" in _get(f"{service}/v1/domains")
    p = desktop.page
    session = _start(p, service, "bookshelf")
    assert p.get_by_test_id("session-domain").text_content() == "Domain: bookshelf"
    assert p.locator("#grid .cell").count() == 5
    first = p.locator("[data-testid=msg-robot][data-kind=proposal]").last.text_content() or ""
    obj = session["proposal"]["object"]
    p.get_by_test_id("move-desk").click()
    p.wait_for_function(f"() => window.Clarify.state.session.placements[{json.dumps(obj)}]")
    _idle(p)
    assert (
        p.locator("[data-testid=msg-robot][data-kind=ack] .text").last.text_content()
        == f"Got it: the {obj} goes on the desk by the window."
    )
    question = _session(p)["pending_question"]

    # Resumed in a new page: its own domain, and the robot's words as they were stored. The
    # stored proposal text is changed on the way in, so a page that rewords it would show.
    stored = "STORED: " + first.removeprefix("Robot")

    def events_with_a_marked_proposal(route: Any) -> None:
        response = route.fetch()
        events = response.json()
        for event in events:
            if event["type"] == "proposed":
                event["payload"]["text"] = stored
        route.fulfill(response=response, json=events)

    resumed = desktop.context.new_page()
    resumed.route("**/events", events_with_a_marked_proposal)
    resumed.goto(f"{service}/?session={session['id']}")
    resumed.wait_for_selector("body[data-ready=true]")
    assert resumed.get_by_test_id("session-domain").text_content() == "Domain: bookshelf"
    assert resumed.get_by_test_id("domain-select").input_value() == "bookshelf"
    proposals = resumed.locator("[data-testid=msg-robot][data-kind=proposal] .text")
    assert proposals.all_text_contents() == [stored]
    questions = resumed.locator("[data-testid=msg-robot][data-kind=question] .text")
    assert questions.all_text_contents() == ([question["text"]] if question else [])
    assert desktop.errors == []


def test_a_pasted_domain_opens_a_session_and_a_bad_one_shows_the_loaders_error(
    service: str, desktop: RecordedPage
) -> None:
    p = desktop.page
    p.goto(f"{service}/")
    p.wait_for_selector("body[data-ready=true]")
    assert p.get_by_test_id("own-domain").is_hidden()
    p.get_by_test_id("domain-select").select_option(":own")
    assert p.get_by_test_id("own-domain").is_visible()
    desk = marked_block(ENGINE, "minimal domain")

    # Not JSON: the page says so before sending anything.
    p.get_by_test_id("own-domain-text").fill(desk.replace('"name": "desk",', '"name": desk,'))
    p.get_by_test_id("new-session").click()
    error = p.get_by_test_id("own-domain-error")
    assert (error.text_content() or "").startswith("That is not valid JSON:")

    # JSON, but not a valid domain: the loader's own error, with its path in the file.
    p.get_by_test_id("own-domain-text").fill(desk.replace('"pen": "drawer"', '"pencil": "drawer"'))
    p.get_by_test_id("new-session").click()
    p.wait_for_function(
        "() => document.getElementById('own-domain-error').textContent.includes('pencil')"
    )
    assert (error.text_content() or "") == (
        "The service refused this domain: request body: at "
        "hypotheses.trees[0].tree.branches.pencil: unknown value 'pencil' of 'kind'; "
        "values are ['pen', 'paper']"
    )
    assert p.evaluate("() => window.Clarify.state.session") is None

    p.get_by_test_id("own-domain-text").fill(desk)
    p.get_by_test_id("new-session").click()
    p.wait_for_selector('.chip[data-role="proposed"]')
    assert error.is_hidden()
    assert p.get_by_test_id("session-domain").text_content() == "Domain: desk"
    session = _session(p)
    assert [loc["id"] for loc in session["domain"]["locations"]] == ["drawer", "tray", "shelf"]

    # Resumed, the inline domain is the session's own, not the picker's first entry.
    p.goto(f"{service}/?session={session['id']}")
    p.wait_for_selector("body[data-ready=true]")
    assert p.get_by_test_id("session-domain").text_content() == "Domain: desk"
    assert p.locator("#grid .cell").count() == 3
    assert [e for e in desktop.errors if "status of 422" not in e] == []


def test_a_domain_file_can_be_loaded(service: str, desktop: RecordedPage, tmp_path: Path) -> None:
    file = tmp_path / "desk.json"
    file.write_text(marked_block(ENGINE, "minimal domain"), encoding="utf-8")
    p = desktop.page
    p.goto(f"{service}/")
    p.wait_for_selector("body[data-ready=true]")
    p.get_by_test_id("domain-select").select_option(":own")
    p.get_by_test_id("own-domain-file").set_input_files(str(file))
    p.wait_for_function("() => document.getElementById('own-domain-text').value.includes('desk')")
    assert json.loads(p.get_by_test_id("own-domain-text").input_value())["name"] == "desk"
    p.get_by_test_id("new-session").click()
    p.wait_for_selector('.chip[data-role="proposed"]')
    assert p.get_by_test_id("session-domain").text_content() == "Domain: desk"
    assert desktop.errors == []
