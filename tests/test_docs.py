"""The documentation stays true: links resolve, the README stays short, examples load.

Links are checked the way GitHub renders them: a relative target resolves against the page's
folder, and a `#fragment` into a markdown page must name one of its headings by GitHub's slug
rule (lower case, punctuation dropped, spaces to hyphens, repeats numbered -1, -2, ...).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import pytest

import inference as inf
from tests.paths import ROOT

README_MAX_LINES = 250

FENCE = re.compile(r"^ {0,3}(`{3,}|~{3,})")
INLINE_CODE = re.compile(r"(`+)(?:(?!\1).)+?\1")
# [text](target) and ![alt](target), with an optional "title"; the text may hold one level of
# brackets (an image inside a link).
INLINE_LINK = re.compile(
    r"!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]"  # [text] or ![alt]
    r"\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)"  # (target "title")
)
REFERENCE_DEFINITION = re.compile(r"^ {0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s+.*)?$")
HEADING = re.compile(r"^ {0,3}(#{1,6})\s+(.*?)(?:\s+#+)?\s*$")
HTML_ANCHOR = re.compile(r"<a\s+(?:name|id)=\"([^\"]+)\"")
EXTERNAL = re.compile(r"^[a-z][a-z0-9+.-]*:", re.IGNORECASE)  # http:, https:, mailto:, ...


@dataclass(frozen=True)
class Link:
    page: Path
    line: int
    target: str


def documentation_pages() -> list[Path]:
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), ROOT / "evals/RESULTS.md"]
    return [p for p in pages if p.is_file()]


def prose_lines(text: str, keep_code: bool = False) -> list[tuple[int, str]]:
    """(line number, line) outside fenced code blocks; inline code spans blanked unless kept."""
    out: list[tuple[int, str]] = []
    fence: str | None = None
    for number, line in enumerate(text.splitlines(), start=1):
        match = FENCE.match(line)
        if fence is None and match:
            fence = match.group(1)
            continue
        if fence is not None:
            if match and match.group(1)[0] == fence[0] and len(match.group(1)) >= len(fence):
                fence = None
            continue
        out.append((number, line if keep_code else INLINE_CODE.sub("", line)))
    return out


def links_in(page: Path, text: str) -> list[Link]:
    links = []
    for number, line in prose_lines(text):
        targets = [m.group(1) for m in INLINE_LINK.finditer(line)]
        definition = REFERENCE_DEFINITION.match(line)
        if definition:
            targets.append(definition.group(1))
        links.extend(Link(page, number, t) for t in targets)
    return links


def github_slug(heading: str) -> str:
    """The anchor GitHub gives a heading: its rendered text, lower-cased, punctuation removed."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # links and images: their text
    text = re.sub(r"<[^>]+>", "", text)  # inline HTML
    text = text.replace("`", "").replace("*", "")  # code and emphasis markers
    text = text.strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)  # \w keeps letters, digits and underscores (unicode)
    return text.replace(" ", "-")


def anchors_of(text: str) -> set[str]:
    anchors: set[str] = set()
    counts: dict[str, int] = {}
    for _, line in prose_lines(text, keep_code=True):
        heading = HEADING.match(line)
        if heading:
            slug = github_slug(heading.group(2))
            n = counts.get(slug, 0)
            counts[slug] = n + 1
            anchors.add(slug if n == 0 else f"{slug}-{n}")
        anchors.update(HTML_ANCHOR.findall(line))
    return anchors


def broken(link: Link) -> str | None:
    """Why `link` does not resolve, or None when it does (external links are not checked)."""
    if EXTERNAL.match(link.target):
        return None
    path_part, _, fragment = link.target.partition("#")
    target = (link.page.parent / path_part).resolve() if path_part else link.page
    where = f"{link.page.relative_to(ROOT)}:{link.line}: {link.target!r}"
    if not target.exists():
        return f"{where}: no such file {target}"
    if fragment:
        if target.suffix != ".md":
            return f"{where}: a fragment into a file that is not markdown"
        if fragment not in anchors_of(target.read_text(encoding="utf-8")):
            return f"{where}: no heading with the anchor #{fragment} in {target.name}"
    return None


def all_links() -> list[Link]:
    return [
        link
        for page in documentation_pages()
        for link in links_in(page, page.read_text(encoding="utf-8"))
    ]


# ---------------------------------------------------------------- the checker itself


def test_slug_follows_github_rules():
    assert github_slug("The engine API") == "the-engine-api"
    assert github_slug("The `all-trees` family") == "the-all-trees-family"
    assert github_slug("Free-text answers: what parse errors cost") == (
        "free-text-answers-what-parse-errors-cost"
    )
    assert github_slug("Results: does asking pay? (simulated people)") == (
        "results-does-asking-pay-simulated-people"
    )
    assert github_slug("A — B, *c* and [d](x.md)") == "a--b-c-and-d"
    assert github_slug("max_features") == "max_features"


def test_repeated_headings_are_numbered_and_code_blocks_are_not_headings():
    text = "# Setup\n\n## Setup\n\n```sh\n# not a heading\n```\n\n### Setup\n"
    assert anchors_of(text) == {"setup", "setup-1", "setup-2"}


def test_the_checker_finds_links_and_reports_broken_ones():
    page = ROOT / "docs" / "engine.md"  # links below resolve as if written on this page
    text = (
        "See [the parser](parsing.md#parsing), ![a plot](experiment-belief.png),\n"
        "[gone](no-such-page.md), [bad anchor](parsing.md#no-such-heading),\n"
        "[external](https://example.org/x.md), `[in code](nowhere.md)` and [here](#top).\n"
        "```\n[in a fence](nowhere.md)\n```\n"
        "[ref]: ../README.md#the-engine-api\n"
        "[same page](#exactness), [png with anchor](experiment-belief.png#x)\n"
    )
    links = links_in(page, text)
    assert [link.target for link in links] == [
        "parsing.md#parsing",
        "experiment-belief.png",
        "no-such-page.md",
        "parsing.md#no-such-heading",
        "https://example.org/x.md",
        "#top",
        "../README.md#the-engine-api",
        "#exactness",
        "experiment-belief.png#x",
    ]
    problems = [broken(link) for link in links]
    assert [p is not None for p in problems] == [
        False,
        False,
        True,
        True,
        False,
        True,
        False,
        False,
        True,
    ]


# ---------------------------------------------------------------- the pages


def test_the_pages_have_links_to_check():
    pages = {p.relative_to(ROOT).as_posix() for p in documentation_pages()}
    for expected in ("README.md", "docs/engine.md", "docs/parsing.md", "docs/operations.md"):
        assert expected in pages
    assert {"docs/architecture.md", "docs/api.md", "evals/RESULTS.md"} <= pages
    links = all_links()
    assert len(links) >= 40, f"only {len(links)} links found; is the link pattern broken?"
    assert sum("#" in link.target for link in links) >= 10
    assert any(link.target.endswith(".png") for link in links)


@pytest.mark.parametrize(
    "page", documentation_pages(), ids=lambda p: p.relative_to(ROOT).as_posix()
)
def test_every_relative_link_resolves(page):
    links = links_in(page, page.read_text(encoding="utf-8"))
    problems = [p for p in map(broken, links) if p is not None]
    assert not problems, "\n".join(problems)


def test_every_page_is_reachable_from_the_readme():
    seen: set[Path] = set()
    todo = [ROOT / "README.md"]
    while todo:
        page = todo.pop()
        if page in seen:
            continue
        seen.add(page)
        for link in links_in(page, page.read_text(encoding="utf-8")):
            path_part = link.target.partition("#")[0]
            if EXTERNAL.match(link.target) or not path_part.endswith(".md"):
                continue
            target = (page.parent / path_part).resolve()
            if target.is_file():
                todo.append(target)
    unreachable = [p.relative_to(ROOT).as_posix() for p in documentation_pages() if p not in seen]
    assert not unreachable, f"no link leads from README.md to {unreachable}"


def test_readme_is_short():
    lines = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    assert 50 <= len(lines) <= README_MAX_LINES, f"README.md has {len(lines)} lines"


def test_readme_opens_with_the_two_commands():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    first_block = text[: text.index("```", text.index("```") + 3)]
    assert "make run" in first_block and "make test" in first_block
    assert ".venv/bin/" in text


# ---------------------------------------------------------------- the examples in docs/engine.md


def marked_block(page: Path, marker: str) -> str:
    """The fenced block right after `<!-- test: marker -->` on `page`."""
    text = page.read_text(encoding="utf-8")
    found = re.search(
        rf"<!-- test: {re.escape(marker)} -->\n```[a-z]*\n(.*?)\n```", text, re.DOTALL
    )
    assert found, f"{page.name} has no fenced block marked 'test: {marker}'"
    return found.group(1)


ENGINE = ROOT / "docs" / "engine.md"


def test_the_minimal_domain_in_the_docs_loads_and_learns():
    domain = inf.parse_domain(json.loads(marked_block(ENGINE, "minimal domain")), "desk.json")
    assert domain.name == "desk"
    assert domain.feature_names == ("kind", "colour")
    assert domain.location_ids == ("drawer", "tray", "shelf")
    assert [loc.in_phrase for loc in domain.locations] == ["", "on the desk tray", ""]
    assert dict(domain.location_groups) == {"on the desk": ("tray", "shelf")}
    assert domain.object_names == ("blue pen", "red paper")
    assert isinstance(domain.hypotheses, inf.ExplicitSpace)
    by_kind, by_colour = domain.hypotheses.trees
    assert (by_kind.name, by_kind.prior, by_colour.prior) == ("by kind", 1.0, 2.0)
    assert by_kind.location_of(domain.object("blue pen")) == "drawer"
    assert by_colour.location_of(domain.object("blue pen")) == "shelf"
    assert by_colour.location_of(domain.object("red paper")) == "drawer"

    belief = inf.initial_belief(domain)
    assert belief.posterior()["by colour"] == pytest.approx(2 / 3)
    moved = belief.observe(inf.Correction("blue pen", robot="shelf", human="drawer"))
    assert moved.posterior()["by kind"] > 0.75
    assert inf.parse_domain(inf.domain_to_json(domain)) == domain


def test_the_family_variant_in_the_docs_loads():
    data = json.loads(marked_block(ENGINE, "minimal domain"))
    data["hypotheses"] = json.loads(marked_block(ENGINE, "family hypotheses"))
    domain = inf.parse_domain(data, "desk.json")
    assert domain.hypotheses == inf.TreeFamily(2, "simpler-first")
    subsets = inf.initial_belief(domain).subset_posterior()
    assert len(subsets) == 3 and sum(subsets.values()) == pytest.approx(1.0)


def test_the_domain_error_in_the_docs_is_the_real_message():
    text = marked_block(ENGINE, "minimal domain")
    assert text.count('"pen": "drawer"') == 1
    misspelt = json.loads(text.replace('"pen": "drawer"', '"pencil": "drawer"'))
    with pytest.raises(inf.DomainError) as raised:
        inf.parse_domain(misspelt, "desk.json")
    assert str(raised.value) == marked_block(ENGINE, "domain error").strip()


def test_the_engine_api_in_the_readme_runs():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text[text.index("## The engine API") :]
    code = re.search(r"```python\n(.*?)\n```", section, re.DOTALL)
    assert code, "the README's engine API section has no python block"
    names: dict[str, object] = {}
    exec(compile(code.group(1), "README.md", "exec"), names)
    question, belief = names["question"], names["belief"]
    assert isinstance(question, inf.FeatureQuestion)
    assert question.features == ("color", "material", "type")
    assert isinstance(belief, inf.ExplicitBelief)
    assert belief.best_location("red glass cup") == "Q1"
    assert sum(belief.posterior().values()) == pytest.approx(1.0)
