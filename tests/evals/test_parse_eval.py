"""`clarify eval parse` on a tiny temporary dataset: files written, exit codes, input errors."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from evals import parse_eval
from evals.baselines import SubstringParser
from inference.domain import load_domain

CUP = {
    "name": "yellow glass cup",
    "features": {"color": "yellow", "material": "glass", "type": "cup"},
}
CASES = [
    {
        "id": "t1",
        "domain": "dishwasher",
        "object": CUP,
        "question": {"kind": "features", "features": ["color", "material", "type"]},
        "answer": "not the colour, it's what it's made of",
        "expected": {"features": ["material"]},
    },
    {
        "id": "t2",
        "domain": "dishwasher",
        "object": CUP,
        "question": {"kind": "confirm", "text": "Do glass items go on the top rack?"},
        "answer": "yep",
        "expected": {"answer": "yes"},
    },
    {
        "id": "t3",
        "domain": "dishwasher",
        "object": CUP,
        "question": {
            "kind": "location",
            "locations": {"Q1": "top rack, left", "Q2": "top rack, right"},
        },
        "answer": "top right",
        "expected": {"location": "Q2"},
    },
    {
        "id": "t4",
        "domain": "unknown-domain",
        "object": CUP,
        "question": {"kind": "features", "features": ["color", "material"]},
        "answer": "can you repeat that?",
        "expected": {"unclear": True},
    },
]


def _write(tmp_path: Path, rows: list[dict[str, Any]]) -> Path:
    path = tmp_path / "cases.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in rows), encoding="utf-8")
    return path


def test_grounded_eval_writes_report_errors_and_picture(tmp_path: Path) -> None:
    data = _write(tmp_path, CASES)
    out = tmp_path / "out"
    code = parse_eval.main(
        [
            "--dataset",
            str(data),
            "--out",
            str(out),
            "--parser",
            "grounded",
            "--fail-under",
            "0.9",
            "--no-progress",
        ]
    )
    assert code == 0
    report = json.loads((out / "report.json").read_text())
    assert report["n"] == 4 and report["accuracy"] == 1.0
    assert set(report["accuracy_by_kind"]) == {"features", "confirm", "location"}
    assert report["accuracy_by_domain"]["unknown-domain"] == 1.0
    assert report["per_feature"]["material"]["f1"] == 1.0
    assert {"p50", "p95"} <= set(report["latency_ms"])
    assert report["confusion"]["features:material"] == {"features:material": 1}
    assert (out / "errors.jsonl").read_text() == ""
    assert (out / "confusion.png").read_bytes()[:4] == b"\x89PNG"


def test_fail_under_exits_non_zero_and_errors_are_listed(tmp_path: Path) -> None:
    data = _write(tmp_path, CASES)
    out = tmp_path / "out"
    code = parse_eval.main(
        ["--dataset", str(data), "--out", str(out), "--fail-under", "0.99", "--no-progress"],
        parser=SubstringParser(),
    )
    assert code == 1
    errors = [json.loads(line) for line in (out / "errors.jsonl").read_text().splitlines()]
    assert {e["id"] for e in errors} >= {"t1"}
    assert all("expected" in e and "parsed" in e for e in errors)


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("{not json", "invalid JSON"),
        (json.dumps({**CASES[0], "expected": {"features": ["shape"]}}), "were not offered"),
        (json.dumps({**CASES[1], "expected": {"answer": "maybe"}}), "expected.answer"),
        (json.dumps({k: v for k, v in CASES[0].items() if k != "answer"}), "answer"),
        (json.dumps({**CASES[2], "question": {"kind": "location"}}), "locations"),
    ],
)
def test_bad_lines_name_the_file_and_line(tmp_path: Path, capsys, line: str, message: str) -> None:
    path = tmp_path / "bad.jsonl"
    path.write_text(json.dumps(CASES[0]) + "\n" + line + "\n", encoding="utf-8")
    code = parse_eval.main(
        [
            "--dataset",
            str(path),
            "--out",
            str(tmp_path / "o"),
            "--parser",
            "grounded",
            "--no-progress",
        ]
    )
    assert code == 2
    err = capsys.readouterr().err
    assert f"{path}:2:" in err and message in err


def test_unknown_domain_falls_back_to_the_objects_values(tmp_path: Path) -> None:
    cases = parse_eval.load_cases(_write(tmp_path, CASES))
    assert cases[3].context.feature_values == (
        ("color", ("yellow",)),
        ("material", ("glass",)),
        ("type", ("cup",)),
    )
    dish = load_domain("dishwasher")
    assert cases[0].context.values_of("material") == dish.feature("material").values


def test_report_has_accuracy_by_category_and_the_outcomes_changed_against_grounding(
    tmp_path: Path,
) -> None:
    rows = [{**case, "category": "plain" if i < 2 else "hard"} for i, case in enumerate(CASES)]
    out = tmp_path / "out"
    code = parse_eval.main(
        ["--dataset", str(_write(tmp_path, rows)), "--out", str(out), "--no-progress"],
        parser=SubstringParser(),
    )
    assert code == 0
    report = json.loads((out / "report.json").read_text())
    assert set(report["accuracy_by_category"]) == {"plain", "hard"}
    against = report["against_grounding"]
    # grounding reads all four; the substring baseline misses t1, so it breaks at least that one
    assert against["grounded_correct"] == 4
    assert against["broken"] >= 1 and against["fixed"] == 0
    assert against["changed"] >= against["broken"]
    errors = {json.loads(line)["id"] for line in (out / "errors.jsonl").read_text().splitlines()}
    assert against["broken"] == len(errors)


def test_the_model_parsers_read_their_adapter_in_its_check_form(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`--parser lm` and `lm-only` read an adapter with the check form its manifest records (the
    model is a fake here: what is checked is the form the parser is built with)."""
    from dialogue.model import FakeLanguageModel, torch_backend
    from dialogue.parsing import ModelParser, prompt_fingerprint

    monkeypatch.setattr(torch_backend, "load_model", lambda **_: FakeLanguageModel())
    manifest = {"check_form": "name-value", "prompt_sha256": prompt_fingerprint("name-value")}
    (tmp_path / "manifest.json").write_text(json.dumps(manifest), encoding="utf-8")
    for name in ("lm", "lm-only"):
        parser = parse_eval.make_parser(name, adapter=tmp_path)
        assert isinstance(parser, ModelParser) and parser.check_form == "name-value"
