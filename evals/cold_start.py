"""Cold start of the service with the real model: seconds from launch to the first structured
turn served, and to `/ready` (the model loaded too), and where they go.

    python -m evals.cold_start [--runs 3] [--no-model]

Each run launches `clarify serve` in a fresh process on a fresh database, using the converted
weights already cached on disk (the first run converts them if the cache is empty, so it is
reported and left out of the medians). It polls `/ready/database`, then sends a session and one
structured turn (which need no model), then polls `/ready`. Then one more fresh process times
the stages of loading the model in order: Python and the service's own imports, `import
torch`, the model backend's own imports, and reading the tokenizer and the two adapted copies of
the weights (and says whether transformers was imported: serving needs it only to convert).

`--no-model` launches the service without the model (`clarify serve --no-model`): the first
structured turn with nothing loading beside it, which is the service's own start-up alone.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Runs in a fresh interpreter so that nothing is imported yet; prints one JSON line.
STAGES = """
import json, sys, time
t0 = time.perf_counter()
import dialogue.service.app
t1 = time.perf_counter()
import torch
t2 = time.perf_counter()
from dialogue.model.torch_backend import load_serving_model
t3 = time.perf_counter()
load_serving_model()
t4 = time.perf_counter()
print(json.dumps({"service imports": t1 - t0, "import torch": t2 - t1,
                  "the backend's own imports": t3 - t2,
                  "tokenizer and the two adapted copies": t4 - t3,
                  "transformers imported": "transformers" in sys.modules}))
"""


def first_structured_turn(url: str) -> float:
    """Seconds to create a session and accept its first proposal (no model needed)."""
    import httpx

    started = time.perf_counter()
    body = {"domain": "dishwasher", "policy": {"name": "never"}}
    created = httpx.post(f"{url}/v1/sessions", json=body, timeout=30)
    created.raise_for_status()
    session = created.json()["session"]
    accept = {"kind": "acceptance", "object": session["proposal"]["object"]}
    httpx.post(
        f"{url}/v1/sessions/{session['id']}/observations", json=accept, timeout=30
    ).raise_for_status()
    return time.perf_counter() - started


def wait_ready(url: str, timeout: float) -> float:
    """Seconds until `/ready` answers 200 (the model has loaded)."""
    import httpx

    started = time.perf_counter()
    while time.perf_counter() - started < timeout:
        if httpx.get(f"{url}/ready", timeout=5).status_code == 200:
            return time.perf_counter() - started
        time.sleep(0.02)
    raise TimeoutError(f"/ready did not turn 200 within {timeout} s")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument(
        "--no-model",
        action="store_true",
        help="serve without the model: the service's own start-up alone",
    )
    args = parser.parse_args(argv)
    if args.runs < 1:
        parser.error(f"--runs must be at least 1, got {args.runs}")
    sys.path.insert(0, str(ROOT))
    from tests.server_process import ServerProcess

    structured, times = [], []
    for i in range(args.runs + 1):
        db = Path(tempfile.mkdtemp(prefix="clarify-cold-")) / "cold.db"
        server = ServerProcess(db, model=not args.no_model, ready_path="/ready/database")
        try:
            database = server.start(timeout=300)
            turn = database + first_structured_turn(server.url)
            ready = None if args.no_model else database + wait_ready(server.url, timeout=300)
        finally:
            server.stop()
        label = "warm-up (may convert)" if i == 0 else f"run {i}"
        loaded = "no model" if ready is None else f"/ready (model loaded) after {ready:.2f} s"
        print(
            f"{label}: database ready after {database:.2f} s, first structured turn served "
            f"after {turn:.2f} s, {loaded}",
            flush=True,
        )
        if i:
            structured.append(turn)
            if ready is not None:
                times.append(ready)
    if args.no_model:
        print(
            f"median of {len(structured)}, without the model: first structured turn "
            f"{statistics.median(structured):.2f} s (target <= 1 s)"
        )
        return 0
    print(
        f"median of {len(times)}: first structured turn {statistics.median(structured):.2f} s "
        f"(target <= 1 s), /ready {statistics.median(times):.2f} s (target <= 3 s)"
    )
    out = subprocess.run(
        [sys.executable, "-c", STAGES], cwd=ROOT, capture_output=True, text=True, check=True
    )
    stages = json.loads(out.stdout.strip().splitlines()[-1])
    imported = stages.pop("transformers imported")
    print("stages in one fresh process: " + ", ".join(f"{k} {v:.2f} s" for k, v in stages.items()))
    print(f"transformers imported: {imported}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
