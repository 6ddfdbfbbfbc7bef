"""schemathesis against the OpenAPI schema, in process: no 5xx, no response off the schema."""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings
from schemathesis.specs.openapi.checks import positive_data_acceptance

from dialogue.service.app import create_app
from dialogue.service.settings import Settings
from dialogue.sessions.language import Language

_DB = Path(tempfile.mkdtemp(prefix="clarify-fuzz-")) / "fuzz.db"
app = create_app(
    Settings(
        database_url=f"sqlite:///{_DB}",
        load_model=False,
        rate_limit_per_second=1e6,
        rate_limit_burst=10**6,
        allowed_hosts=["testserver"],  # the Host name schemathesis sends
    ),
    language=Language(None),
)
schema = schemathesis.openapi.from_asgi("/openapi.json", app)


@pytest.fixture(scope="module", autouse=True)
def lifespan():
    # Runs the app's lifespan (store, manager) once; schemathesis then calls the same app.
    with TestClient(app, base_url="http://127.0.0.1"):
        yield


@schema.parametrize()
@settings(
    max_examples=25,
    deadline=None,
    suppress_health_check=[
        HealthCheck.too_slow,
        HealthCheck.filter_too_much,
        HealthCheck.function_scoped_fixture,
    ],
)
def test_api_conforms_to_its_schema(case):
    # Inline domains and one-of answers are checked beyond what JSON Schema can say, so a
    # schema-valid body may still be refused with a 422; everything else is checked.
    case.call_and_validate(excluded_checks=[positive_data_acceptance])
