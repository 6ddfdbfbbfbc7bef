"""Figures for docs/security.md: the worst inline domains within the limits (create, one
correction, memory per session, against a real server) and the worst parse time with the model
off (crafted near-identical vocabularies).

    python -m tests.dialogue.service.measure_hardening
"""

from __future__ import annotations

import random
import string
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

import inference as inf
from dialogue.parsing import AskFeatures, AskLocation, ParseContext
from dialogue.sessions.language import Language
from tests.server_process import ServerProcess


def family(n_features: int, n_values: int, n_locations: int) -> dict[str, Any]:
    features = {f"f{i}": [f"v{i}_{j}" for j in range(n_values)] for i in range(n_features)}
    objects = [
        {"name": f"thing {k}", "features": {f: v[k % n_values] for f, v in features.items()}}
        for k in range(8)
    ]
    return {
        "name": f"family-{n_features}x{n_values}x{n_locations}",
        "features": features,
        "locations": [{"id": f"L{i}", "label": f"spot {i}"} for i in range(n_locations)],
        "objects": objects,
        "hypotheses": {"family": "all-trees", "max_features": n_features},
    }


def explicit(n_trees: int, n_objects: int) -> dict[str, Any]:
    rng = random.Random(0)
    values = [f"v{j}" for j in range(10)]
    locations = [f"L{i}" for i in range(60)]
    trees = []
    for t in range(n_trees):
        branches = {v: rng.choice(locations) for v in values[:3]}
        trees.append(
            {"name": f"t{t}", "tree": {"feature": "f0", "branches": branches, "default": "L0"}}
        )
    return {
        "name": f"explicit-{n_trees}x{n_objects}",
        "features": {"f0": values, "f1": values},
        "locations": [{"id": loc, "label": f"spot {loc}"} for loc in locations],
        "objects": [
            {"name": f"o{k}", "features": {"f0": values[k % 10], "f1": values[k // 10 % 10]}}
            for k in range(n_objects)
        ],
        "hypotheses": {"trees": trees},
    }


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS")


def measure_domain(server: ServerProcess, domain: dict[str, Any]) -> str:
    inf.parse_domain(domain)  # within the limits
    assert server.proc is not None
    with httpx.Client(base_url=server.url, timeout=600) as c:
        before = rss_mb(server.proc.pid)
        creates, corrections = [], []
        for _ in range(3):
            start = time.perf_counter()
            r = c.post("/v1/sessions", json={"domain": domain, "policy": {"name": "never"}})
            creates.append(time.perf_counter() - start)
            assert r.status_code == 201, r.text[:300]
            s = r.json()["session"]
            other = next(
                x["id"] for x in s["domain"]["locations"] if x["id"] != s["proposal"]["location"]
            )
            body = {"kind": "correction", "object": s["proposal"]["object"], "location": other}
            start = time.perf_counter()
            r = c.post(f"/v1/sessions/{s['id']}/observations", json=body)
            corrections.append(time.perf_counter() - start)
            assert r.status_code == 200, r.text[:300]
        per_session = (rss_mb(server.proc.pid) - before) / 3
    return (
        f"{domain['name']:28s} create {max(creates):6.2f} s  correction {max(corrections):6.2f} s"
        f"  memory {per_session:6.1f} MB/session"
    )


def crafted_vocabulary(n: int, length: int, seed: int) -> list[str]:
    """`n` distinct words of `length` letters, all alike: at most two letters from one base word,
    and the same first letter, so every word is a fuzzy candidate for every other."""
    rng = random.Random(seed)
    base = list("a" + "".join(rng.choice(string.ascii_lowercase) for _ in range(length - 1)))
    words: set[str] = set()
    while len(words) < n:
        word = list(base)
        for i in rng.sample(range(1, length), 2):
            word[i] = rng.choice(string.ascii_lowercase)
        words.add("".join(word))
    return sorted(words)


def worst_parse_ms() -> list[str]:
    out = []
    language = Language(None)
    for word_len, words_per_value in [(60, 1), (9, 6), (5, 10)]:
        features = {}
        for i in range(6):
            vocab = crafted_vocabulary(100 * words_per_value, word_len, seed=i)
            features[f"f{i}"] = [
                " ".join(vocab[j * words_per_value : (j + 1) * words_per_value])[:60]
                for j in range(100)
            ]
        domain = inf.parse_domain(
            {
                "name": "crafted",
                "features": features,
                "locations": [{"id": f"L{i}", "label": f"spot {i}"} for i in range(60)],
                "objects": [{"name": "x", "features": {f: v[0] for f, v in features.items()}}],
                "hypotheses": {"family": "all-trees", "max_features": 1},
            }
        )
        obj = domain.objects[0]
        context = ParseContext.from_domain(domain, obj)
        rng = random.Random(7)
        cold, warm = 0.0, 0.0
        for trial in range(20):
            # 500 characters (the parser's cap) of near misses: every word one edit off
            words = []
            while sum(len(w) + 1 for w in words) < 500:
                w = rng.choice(features[f"f{rng.randrange(6)}"]).split()[0]
                k = rng.randrange(1, len(w))
                words.append(w[:k] + "q" + w[k + 1 :])
            answer = " ".join(words)[:500]
            asked = (
                AskFeatures(tuple(domain.feature_names))
                if trial % 2
                else AskLocation(tuple((loc.id, loc.label) for loc in domain.locations))
            )
            start = time.perf_counter()
            language.parse(answer, asked, context)
            took = time.perf_counter() - start
            # the first parse of each question kind builds (and caches) its phrase table
            if trial < 2:
                cold = max(cold, took)
            else:
                warm = max(warm, took)
        out.append(
            f"6 x 100 values of {words_per_value} near-identical {word_len}-letter words: "
            f"worst first parse {cold * 1e3:.1f} ms, worst later parse {warm * 1e3:.1f} ms"
        )
    return out


def main() -> None:
    for line in worst_parse_ms():
        print(line)
    with tempfile.TemporaryDirectory() as tmp:
        server = ServerProcess(Path(tmp) / "m.db")
        server.start(timeout=120)
        try:
            for domain in [
                family(6, 9, 2),  # the most leaves: 10^6 - 1 leaves x 2 locations
                family(6, 4, 60),  # the most locations: 5^6 - 1 leaves x 60 locations
                explicit(400, 5_000),  # 2M tree-objects
            ]:
                print(measure_domain(server, domain), flush=True)
        finally:
            server.stop()


if __name__ == "__main__":
    main()
