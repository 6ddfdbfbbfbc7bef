"""The phrasing corpus: structured questions over made-up domains, each with a natural wording.

    python -m dialogue.phrasing.training.corpus --rows 8 --seed 0

The domains are drawn as the parser's corpus draws them (`dialogue.parsing.training.corpus`:
its attribute concepts, value lists and location layouts, none of them an eval domain's), and
given objects named from their values ("small red mug"). Each row is one question of the four
kinds, the short prompt the service sends for it (`phrase_prompt`), and one wording
(`wordings.py`) that names the object and offers exactly its features, values or places:
every wording passes `validate`, the rules a model's wording must pass at run time, or the row
is not kept.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np

from dialogue.parsing.training.corpus import (
    SynthDomain,
    concepts,
    held_out_concept_pattern,
    make_domain,
    pick,
)
from dialogue.parsing.training.phrases import NOUNS
from dialogue.phrasing._prompt import phrase_prompt
from dialogue.phrasing._validation import validate
from dialogue.phrasing._wordings import wordings
from inference.domain import Domain, parse_domain
from inference.evidence import FeatureQuestion, Question
from inference.questions import candidate_questions

# How often each kind is drawn: the feature question is the hardest to word, the location one
# the easiest.
KIND_SHARES = (("feature", 0.38), ("hypothesis", 0.28), ("state", 0.24), ("location", 0.10))


def domain_data(rng: np.random.Generator, synth: SynthDomain, n_objects: int) -> dict[str, Any]:
    """A domain file's data for `synth`, with `n_objects` objects named from their values."""
    features = {c.name: list(values) for c, values in synth.features}
    objects: list[dict[str, Any]] = []
    names: set[str] = set()
    for _ in range(8 * n_objects):
        if len(objects) == n_objects:
            break
        values = {c.name: str(pick(rng, vs)) for c, vs in synth.features}
        shown = [values[c.name].replace("-", " ") for c, _ in synth.features][:2]
        noun = str(pick(rng, NOUNS))
        name = " ".join([*shown[: int(rng.integers(0, len(shown) + 1))], noun])
        if name not in names:
            names.add(name)
            objects.append({"name": name, "features": values})
    first, first_values = synth.features[0][0].name, synth.features[0][1]
    ids = [i for i, _, _ in synth.locations]
    branches = {v: ids[k % len(ids)] for k, v in enumerate(first_values)}
    return {
        "name": "synthetic",
        "features": features,
        "locations": [{"id": i, "label": label} for i, label, _ in synth.locations],
        "objects": objects,
        "hypotheses": {
            "trees": [
                {"name": "one", "tree": {"feature": first, "default": ids[0], "branches": branches}}
            ]
        },
    }


def _pick_question(rng: np.random.Generator, domain: Domain) -> Question:
    obj = domain.objects[int(rng.integers(len(domain.objects)))].name
    r, kind = rng.random(), "location"
    for name, share in KIND_SHARES:
        if r < share:
            kind = name
            break
        r -= share
    questions = candidate_questions(domain, obj, kinds=(kind,))
    question = questions[int(rng.integers(len(questions)))]
    if isinstance(question, FeatureQuestion) and len(question.features) > 1:
        # The dialogue also asks about fewer features once some are settled.
        r = rng.random()
        n = len(question.features)
        if r < 0.15:
            return FeatureQuestion(obj, (question.features[int(rng.integers(n))],))
        if r < 0.3 and n > 2:
            keep = sorted(int(i) for i in rng.choice(n, size=n - 1, replace=False))
            return FeatureQuestion(obj, tuple(question.features[i] for i in keep))
    return question


def sample_questions(n: int, rng: np.random.Generator) -> list[tuple[Question, Domain]]:
    """`n` questions, three to a made-up domain, each with its domain."""
    pool = list(concepts())
    banned = held_out_concept_pattern()
    out: list[tuple[Question, Domain]] = []
    attempts = 0
    while len(out) < n:
        attempts += 1
        if attempts > 20 * n + 100:
            raise RuntimeError(f"could not draw {n} questions clear of the held-out concepts")
        data = domain_data(rng, make_domain(rng, pool), int(rng.integers(3, 6)))
        if banned is not None and banned.search(json.dumps(data)):
            continue
        domain = parse_domain(data, source="<phrasing corpus>")
        out += [(_pick_question(rng, domain), domain) for _ in range(min(3, n - len(out)))]
    return out


def generate_phrasing_corpus(n: int, rng: np.random.Generator) -> list[dict[str, Any]]:
    """`n` rows of {kind, prefix, prompt, target}; every target passes `validate`."""
    rows: list[dict[str, Any]] = []
    while len(rows) < n:
        for question, domain in sample_questions(n - len(rows), rng):
            valid = [
                w for w in wordings(question, domain, rng) if not validate(w, question, domain)
            ]
            if not valid:
                continue
            prefix, prompt = phrase_prompt(question, domain)
            target = str(pick(rng, valid))
            rows.append(
                {"kind": question.kind, "prefix": prefix, "prompt": prompt, "target": target}
            )
    return rows


def corpus_hash(rows: Sequence[dict[str, Any]]) -> str:
    text = "\n".join(json.dumps(r, sort_keys=True) for r in rows)
    return hashlib.sha256(text.encode()).hexdigest()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--rows", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    for row in generate_phrasing_corpus(args.rows, np.random.default_rng(args.seed)):
        print(json.dumps({k: row[k] for k in ("kind", "target")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
