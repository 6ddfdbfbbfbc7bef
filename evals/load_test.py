"""Load test of the service on loopback: capacity, latency, and behaviour at twice capacity.

    python -m evals.load_test [--url URL] [--seconds 10] [--concurrency 16] [--chat] [--overload]
                              [--database sqlite|postgresql] [--workers N]

Without --url it starts `clarify serve` itself (structured runs with --no-model; --chat loads
the real model) and also reports the server's CPU time per turn (every worker and the model
process; with --database postgresql, a throwaway cluster started as the tests start one, whose
own CPU per turn is reported beside it). `--workers N` runs N server processes on the port.
Structured turns are observations that accept the robot's proposal (policy `never`), each
client on its own session so that sessions do not queue behind each other's locks; chat turns
post free text that the model must read.

Capacity is measured closed-loop: `concurrency` clients, each sending its next turn when the
last is answered. With --overload it then offers twice that capacity open-loop (arrivals on a
fixed schedule, whether or not earlier ones were answered, as real robots would send them) and
counts the answers by status while probing /health.

The client is aiohttp: on these 2 shared cores httpx's client spent 1.4-2.5 ms of CPU per
request, more than the server spends on a turn, so it measured itself as much as the server.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import aiohttp

import inference as inf

# Chat turns say yes or correct the proposal; grounding reads some alone, the others need the
# model (with policy `never`, no question is asked: each turn is one reading).
CHAT_TEXTS = (
    "yes, that's the right spot",
    "yep that's fine",
    "I reckon that works",
    "on the right I guess",
    "hmm, fair enough",
    "no, put it in the darks basket",
)


def many_objects_domain(n: int) -> dict[str, object]:
    """The laundry domain with its first `n` feature-value combinations as objects (inline)."""
    domain = inf.load_domain("laundry")
    data = inf.domain_to_json(domain)
    data["name"] = "laundry-many"
    data["objects"] = [
        {"name": o.name, "features": o.as_dict()} for o in list(domain.all_objects())[:n]
    ]
    return data


@dataclass
class Tally:
    """What one phase saw: latencies of answered turns, statuses, /health probes."""

    latencies: list[float] = field(default_factory=list)
    statuses: Counter[int] = field(default_factory=Counter)
    no_retry_after: int = 0
    health: list[float | None] = field(default_factory=list)  # probe latency, None if it failed
    elapsed: float = 0.0

    def record(self, status: int, headers: Any, seconds: float) -> None:
        self.statuses[status] += 1
        if status == 200:
            self.latencies.append(seconds)
        elif status >= 500 and "Retry-After" not in headers:
            self.no_retry_after += 1

    def summary(self) -> dict[str, Any]:
        lat = sorted(self.latencies)
        probes = [h for h in self.health if h is not None]
        return {
            "turns_per_s": len(lat) / self.elapsed if self.elapsed else 0.0,
            "p50_ms": statistics.median(lat) * 1e3 if lat else float("nan"),
            "p95_ms": lat[int(0.95 * (len(lat) - 1))] * 1e3 if lat else float("nan"),
            "ok": len(lat),
            "statuses": dict(sorted(self.statuses.items())),
            "5xx_without_retry_after": self.no_retry_after,
            "health_ok": len(probes),
            "health_probes": len(self.health),
            "health_max_ms": max(probes) * 1e3 if probes else float("nan"),
        }


class Driver:
    """Sessions and turns over one aiohttp client session."""

    def __init__(self, client: aiohttp.ClientSession, chat: bool) -> None:
        self.client = client
        self.chat = chat
        self.domain = many_objects_domain(40)
        self.sent = 0

    async def _create(self) -> tuple[int, Any, bytes]:
        body = {"domain": self.domain, "policy": {"name": "never"}}
        async with self.client.post("/v1/sessions", json=body) as r:
            return r.status, r.headers, await r.read()

    async def first_session(self) -> dict[str, Any]:
        status, _, payload = await self._create()
        if status != 201:
            raise RuntimeError(f"creating a session gave {status}: {payload[:200]!r}")
        return dict(json.loads(payload)["session"])

    async def next_session(self, tally: Tally) -> dict[str, Any] | None:
        """A fresh session when one is used up; None if the server would not create one now."""
        status, headers, payload = await self._create()
        if status == 201:
            return dict(json.loads(payload)["session"])
        tally.record(status, headers, 0.0)
        return None

    async def turn(self, session: dict[str, Any], tally: Tally) -> dict[str, Any]:
        """One turn on `session`; returns the session as it is afterwards."""
        proposal = session.get("proposal")
        if not isinstance(proposal, dict):
            return await self.next_session(tally) or session
        sid = session["id"]
        if self.chat:
            text = CHAT_TEXTS[self.sent % len(CHAT_TEXTS)]
            self.sent += 1
            path, body = f"/v1/sessions/{sid}/messages", {"text": text}
        else:
            path = f"/v1/sessions/{sid}/observations"
            body = {"kind": "acceptance", "object": proposal["object"]}
        start = time.perf_counter()
        async with self.client.post(path, json=body) as r:
            payload = await r.read()
            tally.record(r.status, r.headers, time.perf_counter() - start)
        return dict(json.loads(payload)["session"]) if r.status == 200 else session

    async def probe_health(self, tally: Tally, until: float) -> None:
        while time.perf_counter() < until:
            start = time.perf_counter()
            try:
                timeout = aiohttp.ClientTimeout(total=5.0)
                async with self.client.get("/health", timeout=timeout) as r:
                    await r.read()
                    tally.health.append(time.perf_counter() - start if r.status == 200 else None)
            except (aiohttp.ClientError, TimeoutError):
                tally.health.append(None)
            await asyncio.sleep(0.2)


async def closed_loop(url: str, seconds: float, concurrency: int, chat: bool) -> dict[str, Any]:
    """`concurrency` clients, each sending its next turn as soon as the last is answered."""
    tally = Tally()
    connector = aiohttp.TCPConnector(limit=concurrency + 4)
    async with aiohttp.ClientSession(url, connector=connector) as client:
        driver = Driver(client, chat)
        sessions = await asyncio.gather(*(driver.first_session() for _ in range(concurrency)))
        deadline = time.perf_counter() + seconds

        async def worker(session: dict[str, Any]) -> None:
            while time.perf_counter() < deadline:
                session = await driver.turn(session, tally)

        started = time.perf_counter()
        probe = asyncio.create_task(driver.probe_health(tally, deadline))
        await asyncio.gather(*(worker(s) for s in sessions))
        tally.elapsed = time.perf_counter() - started
        await probe
    return tally.summary()


async def open_loop(
    url: str, seconds: float, rate: float, chat: bool, max_outstanding: int = 1024
) -> dict[str, Any]:
    """Arrivals at `rate` per second on a fixed schedule, each on an idle session, answered or
    not; an arrival that finds `max_outstanding` requests unanswered is counted as not sent."""
    tally = Tally()
    connector = aiohttp.TCPConnector(limit=max_outstanding)
    timeout = aiohttp.ClientTimeout(total=60.0)
    async with aiohttp.ClientSession(url, connector=connector, timeout=timeout) as client:
        driver = Driver(client, chat)
        pool = max(16, min(max_outstanding, int(rate)))
        idle: list[dict[str, Any]] = []
        for start in range(0, pool, 32):
            batch = [driver.first_session() for _ in range(min(32, pool - start))]
            idle.extend(await asyncio.gather(*batch))
        outstanding: set[asyncio.Task[None]] = set()
        not_sent = 0

        async def one(session: dict[str, Any]) -> None:
            try:
                idle.append(await driver.turn(session, tally))
            except (aiohttp.ClientError, TimeoutError):
                tally.statuses[0] += 1
                idle.append(session)

        started = time.perf_counter()
        deadline = started + seconds
        probe = asyncio.create_task(driver.probe_health(tally, deadline))
        k = 0
        while (now := time.perf_counter()) < deadline:
            due = started + k / rate
            if due > now:
                await asyncio.sleep(due - now)
            k += 1
            if len(outstanding) >= max_outstanding or not idle:
                not_sent += 1
                continue
            task = asyncio.create_task(one(idle.pop()))
            outstanding.add(task)
            task.add_done_callback(outstanding.discard)
        await asyncio.gather(*outstanding)
        tally.elapsed = time.perf_counter() - started
        await probe
    summary = tally.summary()
    summary["offered_per_s"] = k / seconds
    summary["not_sent"] = not_sent
    return summary


def readings(database: Path) -> dict[str, int]:
    """How the chat turns in the server's log were read: by the model, by grounding because it
    was sure, or by grounding standing in for the model (busy past the budget, or spent)."""
    import sqlite3

    counts: Counter[str] = Counter()
    with sqlite3.connect(database) as db:
        for (payload,) in db.execute("SELECT payload FROM events"):
            read = json.loads(payload).get("act", {}).get("read")
            if read is None:
                continue
            reason = read["reason"]
            if read["by"] == "model":
                counts["model"] += 1
            elif "busy" in reason:
                counts["grounding (model busy past the budget)"] += 1
            elif "budget" in reason:
                counts["grounding (budget spent)"] += 1
            else:
                counts["grounding (sure)"] += 1
    return dict(counts)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--url", default=None)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--concurrency", type=int, default=16)
    parser.add_argument("--chat", action="store_true", help="chat turns read by the model")
    parser.add_argument(
        "--overload", action="store_true", help="then offer twice the measured capacity"
    )
    parser.add_argument(
        "--turn-budget", type=float, default=None, help="the server's CLARIFY_TURN_BUDGET_S"
    )
    parser.add_argument("--database", choices=["sqlite", "postgresql"], default="sqlite")
    parser.add_argument("--workers", type=int, default=1, help="server processes on the port")
    parser.add_argument(
        "--rate-limit-scope",
        choices=["auto", "database", "process"],
        default="auto",
        help="where the server counts its (here very high) rate limit; auto: the database "
        "on PostgreSQL",
    )
    args = parser.parse_args(argv)
    with contextlib.ExitStack() as stack:
        return _run(args, stack)


def _run(args: argparse.Namespace, stack: contextlib.ExitStack) -> int:
    server = None
    database = None
    url = args.url
    if url is None:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
        from tests.server_process import ServerProcess

        folder = Path(tempfile.mkdtemp(prefix="clarify-load-"))
        env = {
            "CLARIFY_RATE_LIMIT_PER_SECOND": "100000",
            "CLARIFY_RATE_LIMIT_BURST": "100000",
            "CLARIFY_RATE_LIMIT_SCOPE": args.rate_limit_scope,
        }
        if args.turn_budget is not None:
            env["CLARIFY_TURN_BUDGET_S"] = str(args.turn_budget)
        if args.database == "postgresql":
            from tests import postgres as pg

            database = pg.new_database(stack.enter_context(pg.cluster()))
            server = ServerProcess(
                database, model=args.chat, env=env, workers=args.workers, log=folder / "s.log"
            )
        else:
            server = ServerProcess(
                folder / "load.db", model=args.chat, env=env, workers=args.workers
            )
        print(f"server ready in {server.start(timeout=180):.1f} s", flush=True)
        url = server.url
    try:
        kind = "chat (model)" if args.chat else "structured"
        cpu_before = server.cpu_seconds() if server is not None else 0.0
        db_before = _postgres_cpu(database)
        result = asyncio.run(closed_loop(url, args.seconds, args.concurrency, args.chat))
        print(
            f"{kind}, {args.concurrency} clients, {args.database}, {args.workers} "
            f"process(es): {result['turns_per_s']:.1f} turns/s, "
            f"p50 {result['p50_ms']:.1f} ms, p95 {result['p95_ms']:.1f} ms, "
            f"statuses {result['statuses']}",
            flush=True,
        )
        if server is not None and result["ok"]:
            # The server's own CPU per turn, which the load generator on these cores cannot
            # inflate (it includes the sessions the clients create).
            used = server.cpu_seconds() - cpu_before
            line = f"server CPU: {used / result['ok'] * 1e3:.2f} ms per turn"
            if database is not None:
                db_used = _postgres_cpu(database) - db_before
                line += f", PostgreSQL CPU: {db_used / result['ok'] * 1e3:.2f} ms per turn"
            print(line, flush=True)
        if server is not None and args.chat and isinstance(server.database, Path):
            print(f"read by: {readings(server.database)}", flush=True)
        if args.overload:
            rate = 2 * float(result["turns_per_s"])
            over = asyncio.run(open_loop(url, args.seconds, rate, args.chat))
            print(
                f"at 2x capacity ({over['offered_per_s']:.0f}/s offered open-loop): "
                f"{over['turns_per_s']:.1f} turns/s served (p50 {over['p50_ms']:.1f} ms, "
                f"p95 {over['p95_ms']:.1f} ms), statuses {over['statuses']}, "
                f"not sent {over['not_sent']}, "
                f"5xx without Retry-After {over['5xx_without_retry_after']}, "
                f"/health {over['health_ok']}/{over['health_probes']} ok "
                f"(slowest {over['health_max_ms']:.0f} ms)"
            )
    finally:
        if server is not None:
            server.stop()
    return 0


def _postgres_cpu(url: str | None) -> float:
    """CPU seconds used so far by the PostgreSQL cluster behind `url` (its postmaster and
    backends, read from /proc), 0.0 without one."""
    if url is None:
        return 0.0
    import psycopg

    from tests.server_process import _cpu_seconds, _tree

    with psycopg.connect(url.replace("postgresql+psycopg", "postgresql")) as conn:
        row = conn.execute("SELECT setting FROM pg_settings WHERE name='data_directory'").fetchone()
    assert row is not None
    try:
        postmaster = int((Path(row[0]) / "postmaster.pid").read_text().split()[0])
    except PermissionError:  # the cluster runs as another user: read it as that user
        out = subprocess.run(
            ["runuser", "-u", "postgres", "--", "head", "-1", f"{row[0]}/postmaster.pid"],
            capture_output=True,
            text=True,
            check=True,
        )
        postmaster = int(out.stdout.split()[0])
    return sum(_cpu_seconds(pid) for pid in _tree(postmaster))


if __name__ == "__main__":
    raise SystemExit(main())
