"""/metrics (Prometheus text) and the JSON log lines, in one process."""

from __future__ import annotations

import json
import logging
import re

from fastapi.testclient import TestClient

from dialogue.service import logs
from dialogue.service.app import create_app
from dialogue.service.settings import Settings

LOCAL = "http://127.0.0.1"


def _value(page: str, name: str, **labels: str) -> float:
    """One sample of the page; 0 if absent (prometheus-client sorts labels by name)."""
    inner = ",".join(f'{k}="{v}"' for k, v in sorted(labels.items()))
    pattern = re.escape(f"{name}{{{inner}}}" if labels else name) + r" (\S+)$"
    found = re.search("^" + pattern, page, re.M)
    return float(found.group(1)) if found else 0.0


def test_metrics_count_requests_by_route_template_turns_and_shed_requests(tmp_path):
    app = create_app(
        Settings(database_url=f"sqlite:///{tmp_path / 'm.db'}"), model_loader=lambda a, s: None
    )
    with TestClient(app, base_url=LOCAL) as client:
        before = client.get("/metrics").text
        session = client.post(
            "/v1/sessions", json={"domain": "dishwasher", "policy": {"name": "never"}}
        )
        sid = session.json()["session"]["id"]
        obj = session.json()["session"]["proposal"]["object"]
        r = client.post(
            f"/v1/sessions/{sid}/observations", json={"kind": "acceptance", "object": obj}
        )
        assert r.status_code == 200
        assert client.get(f"/v1/sessions/{'0' * 32}").status_code == 404
        # the model is still loading: free text is shed with 503
        assert client.post(f"/v1/sessions/{sid}/messages", json={"text": "hi"}).status_code == 503
        page = client.get("/metrics")
    assert page.headers["content-type"].startswith("text/plain")
    text = page.text
    assert sid not in text  # routes are templates, never ids

    def grew(name: str, **labels: str) -> float:
        return _value(text, name, **labels) - _value(before, name, **labels)

    route = "/v1/sessions/{session_id}/observations"
    assert grew("clarify_requests_total", route=route, method="POST", status="200") == 1
    assert (
        grew(
            "clarify_requests_total", route="/v1/sessions/{session_id}", method="GET", status="404"
        )
        == 1
    )
    assert grew("clarify_request_seconds_count", route=route, method="POST", status="200") == 1
    assert grew("clarify_turns_total", kind="structured") == 1
    assert grew("clarify_shed_total", code="unavailable") == 1
    assert "clarify_sequence_conflict_retries_total" in text
    assert "clarify_model_queue_depth" in text


def test_a_json_log_line_carries_the_request_id_and_extra_fields():
    token = logs.request_id.set("abc123")
    try:
        record = logging.LogRecord(
            "clarify.access", logging.INFO, "f.py", 1, "GET %s", ("/x",), None
        )
        record.status = 200
        line = json.loads(logs.JsonFormatter().format(record))
    finally:
        logs.request_id.reset(token)
    assert line["request_id"] == "abc123" and line["message"] == "GET /x"
    assert line["status"] == 200 and line["level"] == "info" and line["logger"] == "clarify.access"
    assert line["time"].endswith("Z") and isinstance(line["pid"], int)
