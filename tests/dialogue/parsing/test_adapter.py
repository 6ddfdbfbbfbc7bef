"""The parser adapter: the committed one matches its manifest; a smoke training runs end to end."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from dialogue.model import ADAPTER_FILE, MANIFEST_FILE
from dialogue.parsing import (
    CHECK_FORMS,
    adapter_check_form,
    check_adapter_prompts,
    prompt_fingerprint,
)
from dialogue.parsing.training.adapter import main
from dialogue.parsing.training.corpus import corpus_hash, generate_corpus, manifest_recipe
from tests.paths import ROOT

SHIPPED = ROOT / "dialogue" / "adapters" / "parser-lora"


def _manifest(folder: Path) -> dict[str, object]:
    return json.loads((folder / MANIFEST_FILE).read_text(encoding="utf-8"))


def test_the_committed_adapter_matches_its_manifest() -> None:
    manifest = _manifest(SHIPPED)
    data = (SHIPPED / ADAPTER_FILE).read_bytes()
    assert hashlib.sha256(data).hexdigest() == manifest["adapter_sha256"]
    assert len(data) == manifest["adapter_bytes"] <= 25_000_000
    for key in ("base_weights_sha256", "seed", "steps", "hyperparameters", "command"):
        assert manifest.get(key) not in (None, "", {}), key
    curve = manifest["loss_curve"]
    assert isinstance(curve, list) and curve[-1][0] == manifest["steps"]
    assert "dev_score" in manifest


def test_the_committed_adapter_was_trained_on_the_prompts_the_checks_render() -> None:
    """A template, or the code that fills it, changed without a retraining fails here."""
    form = adapter_check_form(SHIPPED)
    assert _manifest(SHIPPED)["prompt_sha256"] == prompt_fingerprint(form)
    check_adapter_prompts(SHIPPED)  # raises on a mismatch


def test_the_manifest_corpus_hash_is_reproduced_by_the_generator() -> None:
    manifest = _manifest(SHIPPED)
    rows = generate_corpus(
        int(manifest["corpus_rows"]),
        np.random.default_rng(manifest["seed"]),
        recipe=manifest_recipe(manifest),
    )
    assert corpus_hash(rows) == manifest["corpus_sha256"]


@pytest.mark.model
def test_a_smoke_training_writes_an_adapter_that_loads(tmp_path: Path) -> None:
    from dialogue.model.torch_backend import load_model

    out = tmp_path / "lora"
    args = [
        "--rows",
        "6",
        "--steps",
        "2",
        "--batch",
        "4",
        "--rank",
        "4",
        "--alpha",
        "8",
        "--threads",
        "1",
        "--group-by-length",
    ]
    code = main([*args, "--work-dir", str(tmp_path / "work"), "--out", str(out), "--no-dev"])
    assert code == 0
    # Training flushes denormals while it runs; the process must get IEEE arithmetic back.
    tiny = np.array([2.0**-1060])
    assert (tiny * 0.5)[0] > 0.0
    manifest = _manifest(out)
    assert manifest["steps"] == 2 and len(manifest["loss_curve"]) == 1
    assert manifest["hyperparameters"]["batches"].startswith("grouped by length")
    assert manifest["prompt_sha256"] == prompt_fingerprint() and manifest["check_form"] == "name"
    data = (out / ADAPTER_FILE).read_bytes()
    assert hashlib.sha256(data).hexdigest() == manifest["adapter_sha256"]
    model = load_model(dtype="float32", adapter=out)
    assert model.name.endswith("+ lora")
    (row,) = model.classify("Check:", [" is it?"], [(" yes", " no")])
    assert np.isclose(sum(np.exp(row)), 1.0)


@pytest.mark.model
def test_a_smoke_training_in_the_name_value_form_records_it(tmp_path: Path) -> None:
    out = tmp_path / "lora"
    args = ["--rows", "6", "--steps", "1", "--batch", "4", "--rank", "4", "--alpha", "8"]
    args += ["--threads", "1", "--no-dev", "--check-form", "name-value"]
    assert main([*args, "--work-dir", str(tmp_path / "work"), "--out", str(out)]) == 0
    manifest = _manifest(out)
    assert manifest["check_form"] == "name-value"
    assert manifest["prompt_sha256"] == prompt_fingerprint("name-value") != prompt_fingerprint()
    assert check_adapter_prompts(out) == "name-value"


@pytest.mark.model
def test_a_checkpoint_resumes_only_the_run_that_wrote_it(tmp_path: Path, capsys) -> None:
    """A run killed midway resumes from its checkpoint; another run in the same work dir (here
    another learning rate, corpus recipe or check form) is refused rather than mixed into it."""
    work, out = tmp_path / "work", tmp_path / "lora"
    args = ["--rows", "6", "--steps", "2", "--batch", "4", "--rank", "4", "--alpha", "8"]
    args += ["--threads", "1", "--checkpoint-every", "1", "--keep-checkpoint", "--no-dev"]
    args += ["--work-dir", str(work), "--out", str(out)]
    assert main([*args, "--stop-after", "1"]) == 0
    assert (work / "checkpoint.pt").is_file()
    for other in (["--lr", "1e-3"], ["--corpus-recipe", "3"], ["--check-form", "name-value"]):
        with pytest.raises(ValueError, match="holds a checkpoint of another run"):
            main([*args, *other])
    capsys.readouterr()
    assert main(args) == 0
    assert "resumed at step 1" in capsys.readouterr().out
    assert _manifest(out)["steps"] == 2


def test_training_marks_sit_on_each_check_lines_last_token() -> None:
    """The loss is read where `classify` reads: the last token of each trained check's line."""
    from transformers import PreTrainedTokenizerFast

    from dialogue.model.lora import encoder
    from dialogue.model.weights import ensure_converted
    from dialogue.parsing.training.adapter import examples

    tokenizer = PreTrainedTokenizerFast.from_pretrained(ensure_converted(None))
    encode = encoder(tokenizer)

    rows = generate_corpus(40, np.random.default_rng(3))
    for form in CHECK_FORMS:
        for row, ex in zip(rows, examples(rows, encode, form), strict=True):
            assert ex.marks, row
            for position, options, target in ex.marks:
                assert tokenizer.decode([ex.ids[position]]).endswith("?")
                assert 0 <= target < len(options) and len(options) in (2, 3)
            if row["expected"].get("unclear"):
                assert len(ex.marks) == 1  # only the clarity check is trained
            text = tokenizer.decode(list(ex.ids))
            assert text.endswith("?") and row["answer"].split()[0] in text
            if row["question"]["kind"] == "features":
                feature = row["question"]["features"][0]
                value = row["object"]["features"][feature]
                line = f"\n{feature.replace('_', ' ')} ({value}) mattered?"
                assert (line in text) == (form == "name-value"), (form, line)


def test_a_few_steps_on_one_batch_fit_it() -> None:
    """The marks' loss trains the replies: a few steps on four answers bring their loss down."""
    import torch
    from peft import LoraConfig, get_peft_model

    from dialogue.model.lora import TARGET_MODULES, encoder, load_base
    from dialogue.parsing.training.adapter import batch_loss, examples

    base, tokenizer, _ = load_base(1)
    encode = encoder(tokenizer)

    batch = examples(generate_corpus(4, np.random.default_rng(11)), encode)
    config = LoraConfig(r=4, lora_alpha=8, target_modules=list(TARGET_MODULES))
    model = get_peft_model(base, config)
    params = [p for p in model.parameters() if p.requires_grad]
    optimiser = torch.optim.AdamW(params, lr=2e-3)
    first = float(batch_loss(model, batch, 0).detach())
    for _ in range(6):
        loss = batch_loss(model, batch, 0)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    assert float(batch_loss(model, batch, 0).detach()) < 0.5 * first


def test_the_model_parsers_calibration_was_fit_for_the_committed_adapter() -> None:
    from dialogue.parsing import load_items_calibration

    calibration = load_items_calibration()
    provenance = dict(calibration.provenance)
    assert provenance["adapter_sha256"] == _manifest(SHIPPED)["adapter_sha256"]
    assert "dev=True" in provenance["dev"]  # fit on the held-out dev concepts, not an eval set
    assert calibration.features[1] > 0  # the model's reading carries weight
