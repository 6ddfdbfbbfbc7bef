"""`clarify serve --workers N`: N server processes on one port, one model process for all of
them, /metrics summed over the workers, JSON logs naming the request and the worker."""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import httpx
import pytest

from tests.server_process import ServerProcess, _tree

pytestmark = pytest.mark.slow

FAKE = {
    "CLARIFY_MODEL_FACTORY": "dialogue.model.fake:FakeLanguageModel",
    "CLARIFY_RATE_LIMIT_PER_SECOND": "100000",
    "CLARIFY_RATE_LIMIT_BURST": "100000",
    "CLARIFY_LOG_FORMAT": "json",
    # every message is read by the model, however slow the shared machine is
    "CLARIFY_TURN_BUDGET_S": "30",
}


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except FileNotFoundError:
        return ""


def test_two_workers_share_one_model_and_one_metrics_page(tmp_path):
    server = ServerProcess(tmp_path / "w.db", model=True, env=FAKE, workers=2, log_level="info")
    server.start(timeout=120)
    try:
        assert server.proc is not None
        commands = [_cmdline(p) for p in _tree(server.proc.pid)[1:]]
        models = [c for c in commands if "dialogue.model.process" in c]
        workers = [c for c in commands if "multiprocessing" in c and "spawn" in c]
        assert len(models) == 1 and "--listen" in models[0], commands
        assert len(workers) == 2, commands
        # /ready answers once one worker is up: wait until both have answered something
        deadline = time.monotonic() + 60
        while len(_access_pids(server)) < 2 and time.monotonic() < deadline:
            httpx.get(f"{server.url}/ready", timeout=10)
        texts = 0
        ids: list[str] = []
        for _ in range(40):  # a new connection each time: the workers take turns accepting
            created = httpx.post(
                f"{server.url}/v1/sessions", json={"domain": "dishwasher"}, timeout=30
            )
            assert created.status_code == 201, created.text
            ids.append(created.headers["X-Request-ID"])
            sid = created.json()["session"]["id"]
            # grounding cannot decide this alone: the (shared, fake) model reads it
            r = httpx.post(
                f"{server.url}/v1/sessions/{sid}/messages",
                json={"text": "the thing my aunt mentioned last week"},
                timeout=30,
            )
            assert r.status_code == 200, r.text
            texts += 1
        page = httpx.get(f"{server.url}/metrics", timeout=10).text
        model_reads = re.search(r'^clarify_parse_path_total\{path="model"\} (\S+)$', page, re.M)
        assert model_reads is not None and float(model_reads.group(1)) == texts
        created_lines = re.search(
            r'^clarify_requests_total\{method="POST",route="/v1/sessions",status="201"\} (\S+)$',
            page,
            re.M,
        )
        assert created_lines is not None and float(created_lines.group(1)) == 40
        assert "clarify_model_call_seconds_bucket" in page
    finally:
        server.stop()
    assert len(_access_pids(server, "/v1/sessions/{session_id}/messages")) == 2  # both served
    assert len(set(ids)) == 40


def _access_pids(server: ServerProcess, route: str | None = None) -> set[int]:
    """The worker pids in the server's access log lines (of `route`, if given)."""
    lines = [json.loads(x) for x in server.log_path.read_text().splitlines() if x.startswith("{")]
    return {
        x["pid"]
        for x in lines
        if x["logger"] == "clarify.access" and (route is None or x["route"] == route)
    }


def test_the_json_access_log_names_each_request_by_its_id_and_route(tmp_path):
    env = {**FAKE, "CLARIFY_LOAD_MODEL": "false"}
    server = ServerProcess(tmp_path / "l.db", env=env, log_level="info")
    server.start(timeout=120)
    try:
        created = httpx.post(f"{server.url}/v1/sessions", json={"domain": "dishwasher"})
        sid = created.json()["session"]["id"]
        r = httpx.get(f"{server.url}/v1/sessions/{sid}/belief")
        missing = httpx.get(f"{server.url}/v1/sessions/{'0' * 32}")
    finally:
        server.stop()
    lines = [json.loads(x) for x in server.log_path.read_text().splitlines() if x.startswith("{")]
    access = {x["request_id"]: x for x in lines if x["logger"] == "clarify.access"}
    belief = access[r.headers["X-Request-ID"]]
    assert belief["route"] == "/v1/sessions/{session_id}/belief" and belief["status"] == 200
    assert belief["level"] == "info" and belief["ms"] > 0 and sid in belief["message"]
    assert access[missing.headers["X-Request-ID"]]["status"] == 404
    assert access[created.headers["X-Request-ID"]]["status"] == 201


def test_kill_9_of_the_supervisor_leaves_no_worker_and_no_model_behind(tmp_path):
    server = ServerProcess(tmp_path / "k.db", model=True, env=FAKE, workers=2)
    server.start(timeout=120)
    assert server.proc is not None
    children = _tree(server.proc.pid)[1:]
    commands = [_cmdline(p) for p in children]
    # two workers, the model process (and multiprocessing's resource tracker)
    assert sum("dialogue.model.process" in c or "spawn_main" in c for c in commands) == 3
    server.proc.kill()  # the supervisor alone, SIGKILL: none of its shutdown code runs
    server.proc.wait(timeout=10)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and any(_alive(p) for p in children):
        time.sleep(0.1)
    assert [p for p in children if _alive(p)] == []


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state not in ("Z", "X")
