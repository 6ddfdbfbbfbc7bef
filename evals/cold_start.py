"""Cold start of the service with the real model: seconds from launch to `/ready`, and where
they go.

    python -m evals.cold_start [--runs 3]

Each run launches `clarify serve` in a fresh process on a fresh database, using the converted
weights already cached on disk (the first run converts them if the cache is empty, so it is
reported and left out of the median). Then one more fresh process times the stages of loading
the model in order: Python and the service's own imports, `import torch`, transformers' Llama
modelling code, and reading tokenizer and weights.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Runs in a fresh interpreter so that nothing is imported yet; prints one JSON line.
STAGES = """
import json, time
t0 = time.perf_counter()
import dialogue.service.app
t1 = time.perf_counter()
import torch
t2 = time.perf_counter()
import transformers.models.llama.modeling_llama
from transformers import AutoModelForCausalLM, PreTrainedTokenizerFast
t3 = time.perf_counter()
from dialogue.model.transformers_backend import load_model
load_model()
t4 = time.perf_counter()
print(json.dumps({"service imports": t1 - t0, "import torch": t2 - t1,
                  "transformers Llama modelling": t3 - t2, "tokenizer and weights": t4 - t3}))
"""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=3)
    args = parser.parse_args(argv)
    if args.runs < 1:
        parser.error(f"--runs must be at least 1, got {args.runs}")
    sys.path.insert(0, str(ROOT))
    from tests.server_process import ServerProcess

    times = []
    for i in range(args.runs + 1):
        db = Path(tempfile.mkdtemp(prefix="clarify-cold-")) / "cold.db"
        server = ServerProcess(db, model=True)
        try:
            seconds = server.start(timeout=300)
        finally:
            server.stop()
        label = "warm-up (may convert)" if i == 0 else f"run {i}"
        print(f"{label}: /ready after {seconds:.2f} s", flush=True)
        if i:
            times.append(seconds)
    print(f"median of {len(times)}: {statistics.median(times):.2f} s (target <= 3 s)")
    out = subprocess.run(
        [sys.executable, "-c", STAGES], cwd=ROOT, capture_output=True, text=True, check=True
    )
    stages = json.loads(out.stdout.strip().splitlines()[-1])
    print("stages in one fresh process: " + ", ".join(f"{k} {v:.2f} s" for k, v in stages.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
