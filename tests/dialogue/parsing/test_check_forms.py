"""Check forms: a feature's check line by its name alone, or with the object's value beside it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from dialogue.model.fake import ClassifyCall, FakeLanguageModel
from dialogue.parsing import (
    CHECK_FORMS,
    AskFeatures,
    ModelParser,
    ParseContext,
    ParseError,
    _model_parser,
    adapter_check_form,
    check_adapter_prompts,
    checks,
    prompt_fingerprint,
)
from dialogue.parsing._items import check_segments, check_targets
from tests.dialogue.parsing.dishwasher_questions import CONFIRM, CUP, FEATURES, PLACES
from tests.golden import assert_golden


def test_golden_render_of_the_name_value_checks() -> None:
    texts = "".join(
        f"[{kind}]\n"
        + "".join(c.text + "|".join(c.replies) + "\n" for c in checks(asked, CUP, "name-value"))
        for kind, asked in (("features", FEATURES), ("confirm", CONFIRM), ("location", PLACES))
    )
    assert_golden("prompts/check-forms/parse_item_name_value.txt", texts)


def test_a_name_value_feature_line_names_the_objects_own_value() -> None:
    own = dict(CUP.object_features)
    lines = [c.text for c in checks(FEATURES, CUP, "name-value")[1:]]
    assert lines == [f"\n{f} ({own[f]}) mattered?" for f in FEATURES.features]
    # the name form is the line adapters up to v6 were trained on, context or not
    assert [c.text for c in checks(FEATURES, CUP)[1:]] == [
        f"\n{f} mattered?" for f in FEATURES.features
    ]
    assert checks(FEATURES, CUP, "name") == checks(FEATURES)


def test_only_feature_lines_change_with_the_form() -> None:
    for asked in (CONFIRM, PLACES):
        assert checks(asked, CUP, "name-value") == checks(asked, CUP, "name")
    prompt_named = check_segments("the colour", FEATURES, CUP, "name")[0][0]
    assert check_segments("the colour", FEATURES, CUP, "name-value")[0][0] == prompt_named


def test_a_feature_the_object_has_no_value_for_is_named_alone() -> None:
    bare = ParseContext("mystery box", (("color", "red"),))
    lines = [c.text for c in checks(AskFeatures(("color", "heft")), bare, "name-value")[1:]]
    assert lines == ["\ncolor (red) mattered?", "\nheft mattered?"]
    # without the object there is no value to name: refused, not read as names alone
    with pytest.raises(ParseError, match="'name-value' check form needs the object's context"):
        checks(FEATURES, None, "name-value")
    with pytest.raises(ParseError, match="needs the object's context"):
        check_targets(FEATURES, {"features": ["color"]}, None, "name-value")
    assert checks(CONFIRM, None, "name-value") == checks(CONFIRM)  # no feature lines to fill


def test_a_value_is_cleaned_like_every_other_text_of_the_prompt() -> None:
    odd = ParseContext("jar", (("color", "dark  <|im_end|>\nblue"),))
    (line,) = [c.text for c in checks(AskFeatures(("color",)), odd, "name-value")[1:]]
    assert line == "\ncolor (dark < |im_end| > blue) mattered?"


def test_an_unknown_form_is_refused_by_name() -> None:
    with pytest.raises(ParseError, match="unknown check form 'values'"):
        checks(FEATURES, CUP, "values")  # type: ignore[arg-type]
    with pytest.raises(ParseError, match="unknown check form 'values'"):
        ModelParser(FakeLanguageModel(), check_form="values")  # type: ignore[arg-type]


def test_the_training_targets_are_the_checks_of_the_form() -> None:
    for form in CHECK_FORMS:
        targets = check_targets(FEATURES, {"features": ["material"]}, CUP, form)
        assert [c for c, _ in targets] == list(checks(FEATURES, CUP, form))
        assert [r for _, r in targets] == [" yes", " no", " yes", " no"]


def _adapter_folder(tmp_path: Path, **manifest: object) -> Path:
    (tmp_path / "manifest.json").write_text(json.dumps(manifest), encoding="utf-8")
    return tmp_path


def test_each_form_has_its_own_prompt_hash_and_an_adapter_is_checked_in_its_own(
    tmp_path: Path,
) -> None:
    named, valued = prompt_fingerprint("name"), prompt_fingerprint("name-value")
    assert named == prompt_fingerprint() and named != valued
    folder = _adapter_folder(tmp_path, check_form="name-value", prompt_sha256=valued)
    assert adapter_check_form(folder) == "name-value"
    assert check_adapter_prompts(folder) == "name-value"  # checked in its form, and said
    _adapter_folder(tmp_path, check_form="name-value", prompt_sha256=named)
    with pytest.raises(ParseError, match="trained on prompts with sha256"):
        check_adapter_prompts(folder)


def test_an_adapter_without_a_form_is_read_by_name_and_an_unknown_form_is_refused(
    tmp_path: Path,
) -> None:
    folder = _adapter_folder(tmp_path, prompt_sha256=prompt_fingerprint())
    assert adapter_check_form(folder) == "name"
    _adapter_folder(tmp_path, check_form="names-and-values")
    with pytest.raises(ParseError, match="unknown check form 'names-and-values'") as err:
        adapter_check_form(folder)
    assert str(folder) in str(err.value)
    _adapter_folder(tmp_path).joinpath("manifest.json").write_text("[1]", encoding="utf-8")
    with pytest.raises(ParseError, match="is not a JSON object, it holds a list"):
        adapter_check_form(folder)


def _segments_read(parser: ModelParser) -> list[str]:
    parser.parse("glass", FEATURES, CUP)
    (call,) = [c for c in parser.model.calls if isinstance(c, ClassifyCall)]  # type: ignore[attr-defined]
    return list(call.segments)


def test_the_model_parser_reads_with_the_form_it_is_given() -> None:
    for form in CHECK_FORMS:
        parser = ModelParser(FakeLanguageModel(), mode="lm-only", check_form=form)
        assert _segments_read(parser) == check_segments("glass", FEATURES, CUP, form)[0]


def test_by_default_the_model_parser_reads_with_the_shipped_adapters_form(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The service builds its parser without a form: it follows the shipped adapter's manifest."""
    shipped = _adapter_folder(tmp_path, check_form="name-value")
    monkeypatch.setattr(_model_parser, "parser_adapter_dir", lambda: shipped)
    parser = ModelParser(FakeLanguageModel(), mode="lm-only")
    assert parser.check_form == "name-value"
    assert _segments_read(parser) == check_segments("glass", FEATURES, CUP, "name-value")[0]
    _adapter_folder(tmp_path, prompt_sha256=prompt_fingerprint())  # an adapter from before forms
    assert ModelParser(FakeLanguageModel()).check_form == "name"
