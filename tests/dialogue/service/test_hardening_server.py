"""Regression tests for the hardening findings (issue 15) that need a real server: slow and
stalled clients, oversized headers, memory under junk requests, forwarded addresses.

Each prints the figure it measures (run with -s to see them; docs/security.md quotes them).
"""

from __future__ import annotations

import os
import socket
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from dialogue.service.security import hash_key
from tests.server_process import ServerProcess

# Each test waits out a real timeout or starts a server: kept out of `make fast`.
pytestmark = pytest.mark.slow

KEYS = {"alice": "alice-secret-key", "bob": "bob-secret-key"}
BODY_TIMEOUT_S = 3.0
HEADER_TIMEOUT_S = 2.0


def _env(**extra: str) -> dict[str, str]:
    return {
        "CLARIFY_API_KEYS": ",".join(f"{n}={hash_key(k)}" for n, k in KEYS.items()),
        "CLARIFY_BODY_TIMEOUT_S": str(BODY_TIMEOUT_S),
        "CLARIFY_HEADER_TIMEOUT_S": str(HEADER_TIMEOUT_S),
        "CLARIFY_RATE_LIMIT_PER_SECOND": "100000",
        "CLARIFY_RATE_LIMIT_BURST": "100000",
        **extra,
    }


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    proc = ServerProcess(tmp_path_factory.mktemp("hardening") / "h.db", env=_env())
    proc.start(timeout=120)
    try:
        yield proc
    finally:
        proc.stop()


def _key(name: str) -> dict[str, str]:
    return {"X-API-Key": KEYS[name]}


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS")


def _open(server: ServerProcess) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", server.port), timeout=30)
    return sock


def _head(server: ServerProcess, method: str, path: str, headers: dict[str, str]) -> bytes:
    lines = [f"{method} {path} HTTP/1.1", f"Host: 127.0.0.1:{server.port}"]
    lines += [f"{k}: {v}" for k, v in headers.items()]
    return ("\r\n".join(lines) + "\r\n\r\n").encode()


def _status(sock: socket.socket) -> int | None:
    """The status of the response on `sock`, or None if the server closed it without one."""
    data = b""
    while b"\r\n" not in data:
        chunk = sock.recv(4096)
        if not chunk:
            return None
        data += chunk
    return int(data.split(b" ", 2)[1])


def test_64_stalled_bodies_from_one_key_do_not_stall_another_key(server):
    stalled = []
    head = {"X-API-Key": KEYS["alice"], "Content-Type": "application/json"}
    head["Content-Length"] = "1000"
    for _ in range(64):
        sock = _open(server)
        sock.sendall(_head(server, "POST", "/v1/sessions", head) + b"{")
        stalled.append(sock)
    time.sleep(0.3)  # every stalled body is now being read by the server
    try:
        with httpx.Client(base_url=server.url, timeout=30) as c:
            latencies = []
            for _ in range(5):
                start = time.perf_counter()
                r = c.post("/v1/sessions", json={"domain": "dishwasher"}, headers=_key("bob"))
                latencies.append(time.perf_counter() - start)
                assert r.status_code == 201, r.text
            # the stalling key itself is not locked out either: a stalled upload holds no slot
            assert c.get("/v1/sessions", headers=_key("alice")).status_code == 200
        print(f"\nbob's create during 64 stalled bodies: max {max(latencies) * 1e3:.1f} ms")
        # and the stalled ones are cut off after the body timeout
        start = time.perf_counter()
        assert _status(stalled[0]) == 408
        waited = time.perf_counter() - start
        assert waited < BODY_TIMEOUT_S + 2
    finally:
        for sock in stalled:
            sock.close()


def test_a_client_that_trickles_its_headers_is_cut_off(server):
    sock = _open(server)
    try:
        sock.sendall(b"GET /health HTTP/1.1\r\nHost: 127.0.0.1\r\n")  # never finishes
        start = time.perf_counter()
        sock.settimeout(HEADER_TIMEOUT_S + 10)
        assert sock.recv(4096) == b""  # closed by the server
        assert time.perf_counter() - start < HEADER_TIMEOUT_S + 2
    finally:
        sock.close()
    idle = _open(server)  # a connection that sends nothing at all
    try:
        idle.settimeout(HEADER_TIMEOUT_S + 10)
        assert idle.recv(4096) == b""
    finally:
        idle.close()


@pytest.mark.parametrize("shape", ["one big header", "many headers"])
def test_oversized_headers_are_refused_at_once(server, shape):
    if shape == "one big header":
        headers = {"X-Junk": "a" * 100_000}
    else:
        headers = {f"X-Junk-{i}": "a" for i in range(20_000)}
    sock = _open(server)
    try:
        start = time.perf_counter()
        try:
            sock.sendall(_head(server, "GET", "/v1/sessions", {**_key("bob"), **headers}))
        except (BrokenPipeError, ConnectionResetError):
            pass  # the server stopped reading: also a refusal
        status = _status(sock)
        took = time.perf_counter() - start
        assert status in (400, 431, None)  # h11 (400) or the app (431), or cut off
        assert took < 2.0
        health = httpx.get(f"{server.url}/health", timeout=5)
        assert health.status_code == 200
    finally:
        sock.close()


def test_memory_stays_flat_under_3000_junk_requests(server):
    assert server.proc is not None
    with httpx.Client(base_url=server.url, timeout=30, headers=_key("bob")) as c:

        def junk(n: int) -> None:
            for _ in range(n):
                bad = os.urandom(4_000).hex()  # an 8 KB id
                body = {"kind": "acceptance", "object": "x"}
                assert c.post(f"/v1/sessions/{bad}/observations", json=body).status_code == 404
                assert c.delete(f"/v1/sessions/{uuid.uuid4().hex}").status_code == 404

        junk(200)  # warm-up: the allocator's pools, the first-use caches
        before = _rss_mb(server.proc.pid)
        junk(1_500)  # 3,000 requests
        after = _rss_mb(server.proc.pid)
    print(f"\nRSS before {before:.1f} MB, after 3,000 junk requests {after:.1f} MB")
    assert after - before < 10


def test_forwarded_addresses_are_not_believed_by_default(tmp_path):
    env = _env(CLARIFY_AUTH_FAILURE_BURST="5", CLARIFY_AUTH_FAILURES_PER_SECOND="0.01")
    proc = ServerProcess(tmp_path / "x.db", env=env)
    proc.start(timeout=120)
    try:
        with httpx.Client(base_url=proc.url, timeout=10) as c:
            codes = [
                c.get(
                    "/v1/sessions",
                    headers={"X-API-Key": f"guess-{i}", "X-Forwarded-For": f"10.0.0.{i}"},
                ).status_code
                for i in range(8)
            ]
    finally:
        proc.stop()
    # every guess counts against the real address, whatever X-Forwarded-For claims
    assert codes == [401] * 5 + [429] * 3
