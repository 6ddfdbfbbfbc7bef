"""No held-out eval answer, and no answer of the hand-written dev set, appears in the data the
parser's adapter and calibration were fit on."""

from __future__ import annotations

import json
import re

import numpy as np

from dialogue.parsing.training.synth import generate
from tests.paths import ROOT

EVAL_FILES = sorted(p.name for p in (ROOT / "evals" / "datasets").glob("*.jsonl"))
# The eval sets, then the dev set: no training draw may hold an answer of either.
HELD_OUT_FILES = [ROOT / "evals" / "datasets" / name for name in EVAL_FILES] + sorted(
    (ROOT / "evals" / "dev").glob("*.jsonl")
)


def test_every_eval_set_is_checked():
    assert {"handwritten.jsonl", "adversarial.jsonl", "hostile.jsonl", "unseen.jsonl"} <= set(
        EVAL_FILES
    )
    assert ROOT / "evals" / "dev" / "handwritten.jsonl" in HELD_OUT_FILES


def norm(text: str) -> str:
    return " ".join(text.casefold().split())


def test_no_eval_answer_is_in_the_training_data():
    # The documented fit: clarify train-parser (--n 300 --seed 7) (see the calibration's
    # provenance); larger draws of the same generator are checked too.
    training = {
        norm(row["answer"])
        for seed in (7, 0, 1)
        for row in generate(2000 if seed != 7 else 300, np.random.default_rng(seed))
    }
    for path in HELD_OUT_FILES:
        for line in path.read_text().splitlines():
            answer = norm(json.loads(line)["answer"])
            assert answer not in training, f"{path.name}: {answer!r} is also a training answer"


def test_the_calibration_records_its_provenance():
    data = json.loads((ROOT / "dialogue" / "adapters" / "parse_calibration.json").read_text())
    text = json.dumps(data)
    assert "seed" in text and "sha256" in text


def _file_of_each_held_out_answer() -> dict[str, str]:
    out = {}
    for path in HELD_OUT_FILES:
        for line in path.read_text().splitlines():
            out[norm(json.loads(line)["answer"])] = path.relative_to(ROOT / "evals").as_posix()
    return out


def test_no_eval_answer_is_in_the_fine_tuning_corpus():
    from dialogue.parsing.training.corpus import RECIPES, generate_corpus

    held_out = _file_of_each_held_out_answer()
    # The shipped adapter's draw (its manifest's rows and seed), another seed, and dev.
    rows = generate_corpus(*_shipped_draw("parser-lora"), recipe=_shipped_recipe())
    for recipe in sorted(RECIPES):  # another seed, by every recipe
        rows += generate_corpus(1500, np.random.default_rng(1), recipe=recipe)
    rows += generate_corpus(500, np.random.default_rng(0), dev=True)
    for row in rows:
        answer = norm(row["answer"])
        assert answer not in held_out, f"{held_out[answer]}: {answer!r} is also a corpus answer"


def test_no_recorded_draw_held_a_dev_answer(tmp_path):
    """Every draw now skips the dev set's answers, so the checks above cannot see one. These are
    the draws that shipped files and figures were made from, drawn again with the eval sets held
    out but not the dev set: they are still the recorded draws, and none holds a dev answer. Had
    one held it, skipping it would have changed the draw under the shipped adapter or figure."""
    from dialogue.parsing.training.corpus import corpus_hash, generate_corpus
    from dialogue.parsing.training.synth import held_out_answers, rows_hash

    evals_only = held_out_answers(dev_folder=tmp_path)
    adapters = ROOT / "dialogue" / "adapters"
    manifest = _manifest("parser-lora")
    calibration = json.loads((adapters / "parse_calibration_items.json").read_text())["provenance"]
    rows, rng = _shipped_draw("parser-lora")
    trained = generate_corpus(rows, rng, held_out=evals_only, recipe=_shipped_recipe())
    assert corpus_hash(trained) == manifest["corpus_sha256"]
    # The calibration's fit: fit_items --rows 600 --synth 600 --seed 2000.
    seed = int(calibration["seed"])
    fit_dev = generate_corpus(600, np.random.default_rng(seed), dev=True, held_out=evals_only)
    assert corpus_hash(fit_dev) == calibration["dev_sha256"]
    fit_synth = generate(600, np.random.default_rng(seed), evals_only)
    assert rows_hash(fit_synth) == calibration["synth_sha256"]
    # The generator dev answers behind the adapters' dev scores (--score-only --seed 0, 1, 2).
    scored = [
        generate_corpus(300, np.random.default_rng(1000 + s), dev=True, held_out=evals_only)
        for s in (0, 1, 2)
    ]
    assert corpus_hash(scored[0]) == manifest["dev_corpus"]["sha256"]
    # The few-shot stage's calibration (parse_calibration.json: --n 300 --seed 7).
    few_shot = generate(300, np.random.default_rng(7), evals_only)
    dev_file = ROOT / "evals" / "dev" / "handwritten.jsonl"
    dev_answers = {norm(json.loads(line)["answer"]) for line in dev_file.read_text().splitlines()}
    assert len(dev_answers) >= 200
    for draw in (trained, fit_dev, fit_synth, *scored, few_shot):
        for row in draw:
            assert norm(row["answer"]) not in dev_answers, f"{row['answer']!r} is a dev answer"


def _manifest(adapter: str) -> dict:
    return json.loads((ROOT / "dialogue" / "adapters" / adapter / "manifest.json").read_text())


def _shipped_draw(adapter: str) -> tuple[int, np.random.Generator]:
    """The corpus rows and the generator a shipped adapter was trained on, by its manifest."""
    manifest = _manifest(adapter)
    return int(manifest["corpus_rows"]), np.random.default_rng(int(manifest["seed"]))


def _shipped_recipe() -> int:
    """The corpus recipe of the shipped parser adapter."""
    from dialogue.parsing.training.corpus import manifest_recipe

    return manifest_recipe(_manifest("parser-lora"))


def _held_out_patterns() -> list[tuple[str, re.Pattern[str]]]:
    """Each word of the eval domains' feature concepts, as a whole-word pattern."""
    raw = json.loads((ROOT / "evals" / "datasets" / "unseen_concepts.json").read_text())
    terms = [
        term
        for key, features in raw.items()
        if not key.startswith("_")
        for name, words in features.items()
        for term in (name, *words)
    ]
    return [
        (
            t,
            re.compile(
                r"(?<![a-z0-9])"
                + r"[\s_-]+".join(map(re.escape, re.split(r"[\s_-]+", t)))
                + r"(?![a-z0-9])",
                re.IGNORECASE,
            ),
        )
        for t in terms
    ]


def test_no_held_out_concept_word_is_in_the_fine_tuning_corpus():
    from dialogue.parsing.training.corpus import RECIPES, generate_corpus

    patterns = _held_out_patterns()
    rows = generate_corpus(*_shipped_draw("parser-lora"), recipe=_shipped_recipe())
    for recipe in sorted(set(RECIPES) - {_shipped_recipe()}):  # another seed, the other recipes
        rows += generate_corpus(1500, np.random.default_rng(1), recipe=recipe)
    rows += generate_corpus(300, np.random.default_rng(0), dev=True)
    for row in rows:
        text = json.dumps(row)
        for term, pattern in patterns:
            assert not pattern.search(text), f"{term!r} is in a corpus row: {row['answer']!r}"


def test_no_held_out_concept_word_or_eval_domain_is_in_the_phrasing_corpus():
    """The phrasing adapter never saw the new domains its benchmark words questions for."""
    from dialogue.phrasing.training.corpus import generate_phrasing_corpus

    patterns = _held_out_patterns()
    rows = generate_phrasing_corpus(*_shipped_draw("phrasing-lora"))
    eval_objects = {
        obj["name"]
        for path in (ROOT / "evals" / "datasets" / "domains").glob("*.json")
        for obj in json.loads(path.read_text())["objects"]
    }
    assert eval_objects
    for row in rows:
        text = row["prompt"] + " " + row["target"]
        for term, pattern in patterns:
            assert not pattern.search(text), f"{term!r} is in a phrasing row: {row['target']!r}"
        # A value word may be an everyday noun ("screwdriver"); no eval object is an object here.
        asked_about = re.search(r"^Object: (.+)$", row["prompt"], re.MULTILINE)
        assert asked_about is None or asked_about.group(1) not in eval_objects, row["prompt"]


def test_dev_concepts_never_appear_in_training_rows():
    from dialogue.parsing.training.corpus import concepts, generate_corpus, is_dev_concept

    dev = {c.name for c in concepts() if is_dev_concept(c.name)}
    train = {c.name for c in concepts()} - dev
    assert 0.08 * len(concepts()) <= len(dev) <= 0.2 * len(concepts())
    for row in generate_corpus(1000, np.random.default_rng(3)):
        assert not dev & set(row["feature_values"]), row["feature_values"]
    for row in generate_corpus(200, np.random.default_rng(3), dev=True):
        assert not train & set(row["feature_values"]), row["feature_values"]
