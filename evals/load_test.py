"""Load test of the service on loopback: throughput and latency, and behaviour past capacity.

    python -m evals.load_test [--url URL] [--seconds 10] [--concurrency 16] [--chat]

Without --url it starts `clarify serve` itself (structured runs with --no-model; --chat loads
the real model). Structured turns are observations that accept the robot's proposal (policy
`never`), each on its own session so sessions do not queue behind each other's locks; chat turns
post free text that the model must read. With --overload it then offers twice the measured
capacity and counts the answers by status, checking /health all the while.
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import httpx

import inference as inf


def many_objects_domain(n: int) -> dict[str, object]:
    """The laundry domain with its first `n` feature-value combinations as objects (inline)."""
    domain = inf.load_domain("laundry")
    data = inf.domain_to_json(domain)
    data["name"] = "laundry-many"
    data["objects"] = [
        {"name": o.name, "features": o.as_dict()} for o in list(domain.all_objects())[:n]
    ]
    return data


async def _session(client: httpx.AsyncClient, policy: str) -> dict[str, object]:
    r = await client.post(
        "/v1/sessions", json={"domain": many_objects_domain(40), "policy": {"name": policy}}
    )
    r.raise_for_status()
    return dict(r.json()["session"])


async def run_load(
    url: str, seconds: float, concurrency: int, chat: bool, rate: float | None = None
) -> dict[str, object]:
    limits = httpx.Limits(max_connections=concurrency * 2, max_keepalive_connections=concurrency)
    async with httpx.AsyncClient(base_url=url, timeout=30.0, limits=limits) as client:
        sessions = [await _session(client, "never") for _ in range(concurrency)]
        latencies: list[float] = []
        statuses: Counter[int] = Counter()
        retry_after_missing = 0
        deadline = time.perf_counter() + seconds
        interval = concurrency / rate if rate else 0.0

        async def worker(i: int) -> None:
            nonlocal retry_after_missing
            session = sessions[i]
            next_at = time.perf_counter()
            while time.perf_counter() < deadline:
                if interval:
                    await asyncio.sleep(max(0.0, next_at - time.perf_counter()))
                    next_at += interval
                proposal = session.get("proposal")
                if not isinstance(proposal, dict):
                    session = sessions[i] = await _session(client, "never")
                    continue
                sid = session["id"]
                start = time.perf_counter()
                if chat:
                    r = await client.post(
                        f"/v1/sessions/{sid}/messages", json={"text": "yes, that's the right spot"}
                    )
                else:
                    r = await client.post(
                        f"/v1/sessions/{sid}/observations",
                        json={"kind": "acceptance", "object": proposal["object"]},
                    )
                statuses[r.status_code] += 1
                if r.status_code == 200:
                    latencies.append(time.perf_counter() - start)
                    session = sessions[i] = dict(r.json()["session"])
                elif r.status_code >= 500 and "retry-after" not in r.headers:
                    retry_after_missing += 1

        async def health_probe() -> list[int]:
            codes = []
            while time.perf_counter() < deadline:
                try:
                    codes.append((await client.get("/health", timeout=5.0)).status_code)
                except httpx.HTTPError:
                    codes.append(0)
                await asyncio.sleep(0.2)
            return codes

        started = time.perf_counter()
        probe = asyncio.create_task(health_probe())
        await asyncio.gather(*(worker(i) for i in range(concurrency)))
        health = await probe
        elapsed = time.perf_counter() - started
    lat = sorted(latencies)
    return {
        "turns_per_s": len(lat) / elapsed,
        "p50_ms": statistics.median(lat) * 1e3 if lat else float("nan"),
        "p95_ms": lat[int(0.95 * (len(lat) - 1))] * 1e3 if lat else float("nan"),
        "ok": len(lat),
        "statuses": dict(statuses),
        "5xx_without_retry_after": retry_after_missing,
        "health_ok": sum(c == 200 for c in health),
        "health_probes": len(health),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--url", default=None)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--concurrency", type=int, default=16)
    parser.add_argument("--chat", action="store_true", help="chat turns read by the model")
    parser.add_argument(
        "--overload", action="store_true", help="then offer twice the measured capacity"
    )
    args = parser.parse_args(argv)
    server = None
    url = args.url
    if url is None:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
        from tests.server_process import ServerProcess

        db = Path(tempfile.mkdtemp(prefix="clarify-load-")) / "load.db"
        server = ServerProcess(
            db,
            model=args.chat,
            env={"CLARIFY_RATE_LIMIT_PER_SECOND": "100000", "CLARIFY_RATE_LIMIT_BURST": "100000"},
        )
        print(f"server ready in {server.start(timeout=180):.1f} s", flush=True)
        url = server.url
    try:
        kind = "chat (model)" if args.chat else "structured"
        result = asyncio.run(run_load(url, args.seconds, args.concurrency, args.chat))
        print(
            f"{kind}: {result['turns_per_s']:.1f} turns/s, p50 {result['p50_ms']:.1f} ms, "
            f"p95 {result['p95_ms']:.1f} ms, statuses {result['statuses']}"
        )
        if args.overload:
            capacity = float(result["turns_per_s"])  # type: ignore[arg-type]
            over = asyncio.run(
                run_load(url, args.seconds, args.concurrency * 8, args.chat, rate=2 * capacity)
            )
            print(
                f"at 2x capacity ({2 * capacity:.0f}/s offered): "
                f"{over['turns_per_s']:.1f} turns/s served, statuses {over['statuses']}, "
                f"5xx without Retry-After {over['5xx_without_retry_after']}, "
                f"/health {over['health_ok']}/{over['health_probes']} ok"
            )
    finally:
        if server is not None:
            server.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
