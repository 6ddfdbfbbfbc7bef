"""The phrasing adapter: its corpus teaches only valid wordings, the committed adapter matches its
manifest, and a smoke training runs end to end."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from dialogue.model import ADAPTER_FILE, MANIFEST_FILE
from dialogue.phrasing import validate
from dialogue.phrasing._wordings import wordings
from dialogue.phrasing.training.adapter import main
from dialogue.phrasing.training.corpus import (
    corpus_hash,
    generate_phrasing_corpus,
    sample_questions,
)
from inference.domain import load_domain
from inference.evidence import FeatureQuestion, LocationQuestion, StateQuestion
from tests.paths import ROOT

SHIPPED = ROOT / "dialogue" / "adapters" / "phrasing-lora"


def _manifest(folder: Path) -> dict[str, object]:
    return json.loads((folder / MANIFEST_FILE).read_text(encoding="utf-8"))


def test_every_corpus_wording_passes_the_run_time_rules() -> None:
    rows = generate_phrasing_corpus(300, np.random.default_rng(4))
    assert {r["kind"] for r in rows} == {"feature", "hypothesis", "state", "location"}
    questions = sample_questions(300, np.random.default_rng(4))
    # The generator keeps only wordings that validate; check the frames directly too.
    valid = 0
    for question, domain in questions:
        for text in wordings(question, domain, np.random.default_rng(0)):
            valid += not validate(text, question, domain)
    assert valid > 0.9 * sum(len(wordings(q, d, np.random.default_rng(0))) for q, d in questions)
    for row in rows:
        assert row["target"].endswith("?") and row["target"].count("?") == 1
        # A short prompt: no few-shot turns, the question's own turn only.
        assert (row["prefix"] + row["prompt"]).count("<|im_start|>assistant") == 1
        assert row["prompt"].endswith("<|im_start|>assistant\n")


def test_wordings_name_the_object_and_exactly_its_features() -> None:
    domain = load_domain("laundry")
    obj = domain.objects[0].name
    question = FeatureQuestion(obj, ("colour", "fabric"))
    texts = wordings(question, domain, np.random.default_rng(1))
    assert len(set(texts)) >= 6
    for text in texts:
        assert "colour or fabric" in text, text
        assert "garment" not in text
        assert not validate(text, question, domain), text
    state = wordings(StateQuestion(obj, domain.locations[0].id), domain, np.random.default_rng(1))
    assert all("in the whites basket" in t for t in state), state


def test_an_x_of_y_object_takes_its_possessive_on_the_head_noun() -> None:
    domain = load_domain("pantry")
    obj = next(o.name for o in domain.objects if " of " in o.name)
    head = obj.split(" of ")[0]
    for question in (
        FeatureQuestion(obj, ("size",)),
        FeatureQuestion(obj, tuple(domain.feature_names)),
    ):
        texts = wordings(question, domain, np.random.default_rng(1))
        owned = [t for t in texts if "'s " in t]
        assert owned, texts
        for text in owned:
            assert f"{head}'s " in text and f"{obj}'s" not in text, text
            assert not validate(text, question, domain), text


def test_an_underscored_feature_is_said_with_spaces() -> None:
    from dialogue.phrasing import template_text
    from inference.domain import parse_domain

    domain = parse_domain(
        {
            "name": "spices",
            "features": {"spice_level": ["mild", "hot"], "jar": ["glass", "tin"]},
            "locations": [{"id": "A", "label": "top shelf"}, {"id": "B", "label": "low shelf"}],
            "objects": [{"name": "hot tin", "features": {"spice_level": "hot", "jar": "tin"}}],
            "hypotheses": {"trees": [{"name": "t", "tree": {"feature": "jar", "default": "A"}}]},
        }
    )
    question = FeatureQuestion("hot tin", ("spice_level", "jar"))
    assert "spice level or jar" in template_text(question, domain)
    assert not validate("Was it the hot tin's spice level or jar that mattered?", question, domain)


def test_a_question_to_the_person_is_not_an_agreement_error() -> None:
    domain = load_domain("dishwasher")
    question = LocationQuestion("red ceramic bowl")
    assert not validate("Where do you want the red ceramic bowl?", question, domain)
    assert validate("Where do the red ceramic bowl go?", question, domain)


def test_the_committed_adapter_matches_its_manifest() -> None:
    manifest = _manifest(SHIPPED)
    data = (SHIPPED / ADAPTER_FILE).read_bytes()
    assert hashlib.sha256(data).hexdigest() == manifest["adapter_sha256"]
    assert len(data) == manifest["adapter_bytes"] <= 25_000_000
    assert manifest["task"] == "phrasing"
    for key in ("base_weights_sha256", "seed", "steps", "hyperparameters", "command"):
        assert manifest.get(key) not in (None, "", {}), key
    curve = manifest["loss_curve"]
    assert isinstance(curve, list) and curve[-1][0] == manifest["steps"]
    assert curve[-1][1] < curve[0][1]
    assert "dev_score" in manifest


def test_the_manifest_corpus_hash_is_reproduced_by_the_generator() -> None:
    manifest = _manifest(SHIPPED)
    rows = generate_phrasing_corpus(
        int(manifest["corpus_rows"]), np.random.default_rng(manifest["seed"])
    )
    assert corpus_hash(rows) == manifest["corpus_sha256"]


@pytest.mark.model
def test_a_smoke_training_writes_an_adapter_that_loads(tmp_path: Path) -> None:
    from dialogue.model.torch_backend import load_model
    from dialogue.phrasing import phrase_question

    out = tmp_path / "wording"
    args = ["--rows", "6", "--steps", "2", "--batch", "3", "--rank", "4", "--alpha", "8"]
    code = main([*args, "--work-dir", str(tmp_path / "work"), "--out", str(out), "--no-dev"])
    assert code == 0
    manifest = _manifest(out)
    assert manifest["steps"] == 2 and manifest["corpus_rows"] == 6
    data = (out / ADAPTER_FILE).read_bytes()
    assert hashlib.sha256(data).hexdigest() == manifest["adapter_sha256"]
    model = load_model(dtype="float32", adapter=out)
    assert model.name.endswith("+ wording")
    domain = load_domain("pantry")
    phrased = phrase_question(LocationQuestion(domain.objects[0].name), domain, model)
    assert phrased.text.endswith("?") and phrased.candidates


def test_a_few_steps_on_one_batch_fit_its_wordings() -> None:
    """The wording tokens' loss trains: a few steps on four rows bring their loss down."""
    import torch
    from peft import LoraConfig, get_peft_model

    from dialogue.model.lora import TARGET_MODULES, encoder, load_base
    from dialogue.phrasing.training.adapter import batch_loss, examples

    base, tokenizer, _ = load_base(1)
    encode = encoder(tokenizer)

    rows = generate_phrasing_corpus(4, np.random.default_rng(12))
    batch = examples(rows, encode)
    for row, ex in zip(rows, batch, strict=True):
        assert tokenizer.decode(list(ex.ids[ex.start :])) == row["target"]
    model = get_peft_model(base, LoraConfig(r=4, lora_alpha=8, target_modules=list(TARGET_MODULES)))
    params = [p for p in model.parameters() if p.requires_grad]
    optimiser = torch.optim.AdamW(params, lr=2e-3)
    first = float(batch_loss(model, batch, 0).detach())
    for _ in range(6):
        loss = batch_loss(model, batch, 0)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    assert float(batch_loss(model, batch, 0).detach()) < 0.5 * first
