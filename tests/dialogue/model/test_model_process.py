"""The model in a child process: same answers as in-process, errors come back, crashes restart,
and the child never outlives its server."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from dialogue._errors import ModelError, ModelUnavailableError
from dialogue.model.fake import FakeLanguageModel
from dialogue.model.process import ModelProcess
from dialogue.service.app import create_app
from dialogue.service.settings import Settings
from dialogue.sessions.language import Language

FAKE = "dialogue.model.fake:FakeLanguageModel"
SLEEPY = "tests.dialogue.model.test_model_process:SleepyModel"


class SleepyModel(FakeLanguageModel):
    """Answers `score` and `classify` only after 30 s: stands for a model that hangs."""

    def score(self, prefix, prompt, continuations):  # type: ignore[no-untyped-def]
        time.sleep(30)
        return super().score(prefix, prompt, continuations)

    def classify(self, prefix, segments, choices):  # type: ignore[no-untyped-def]
        time.sleep(30)
        return super().classify(prefix, segments, choices)


def _gone(pid: int, within_s: float) -> bool:
    """The process has exited (a zombie not yet reaped by its parent counts as exited)."""
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except FileNotFoundError:
            return True
        if state in ("Z", "X"):
            return True
        time.sleep(0.05)
    return False


@pytest.fixture
def fake_process():
    with ModelProcess(factory=FAKE) as process:
        process.wait_ready(timeout_s=60)
        yield process


def test_answers_are_the_in_process_model_s(fake_process):
    local = FakeLanguageModel()
    assert fake_process.name == local.name
    args = ("prefix ", "prompt", ["a", "bb", ""])
    assert fake_process.score(*args) == local.score(*args)
    kwargs = {"max_new_tokens": 5, "time_budget_s": 1.0, "num_samples": 2, "seed": 3}
    assert fake_process.generate("p", "hello world", **kwargs) == local.generate(
        "p", "hello world", **kwargs
    )
    # `prepare` is a call the child answers (an unknown one comes back as a ModelError)
    assert fake_process.prepare("p", "Object: cup\nAnswer: ") is None


def test_an_error_in_the_child_comes_back_and_the_child_goes_on(fake_process):
    with pytest.raises(ModelError, match="max_new_tokens must be at least 1, got 0"):
        fake_process.generate("", "x", max_new_tokens=0, time_budget_s=1.0)
    assert fake_process.score("", "x", ["y"]) == [-1.0]
    assert fake_process.restarts == 0


def test_a_killed_child_is_noticed_and_replaced_before_the_next_call(fake_process):
    first = fake_process.pid
    os.kill(first, signal.SIGKILL)
    assert _gone(first, 10)
    assert fake_process.score("", "x", ["yz"]) == [-2.0]
    assert fake_process.restarts == 1 and fake_process.pid != first


def test_a_child_killed_during_a_call_fails_that_call_only():
    with ModelProcess(factory=SLEEPY) as process:
        process.wait_ready(timeout_s=60)
        victim = process.pid
        failures: list[BaseException] = []

        def call() -> None:
            try:
                process.score("", "x", ["y"])
            except BaseException as exc:  # checked below
                failures.append(exc)

        caller = threading.Thread(target=call)
        caller.start()
        time.sleep(0.5)  # the call is in the child, asleep
        os.kill(victim, signal.SIGKILL)
        caller.join(timeout=30)
        assert len(failures) == 1
        assert isinstance(failures[0], ModelUnavailableError)
        assert "exited" in str(failures[0])
        assert process.restarts == 1 and process.pid != victim
        process.wait_ready(timeout_s=60)


def test_a_hung_model_times_out_and_is_replaced():
    with ModelProcess(factory=SLEEPY, call_timeout_s=0.5) as process:
        process.wait_ready(timeout_s=60)
        hung = process.pid
        started = time.monotonic()
        with pytest.raises(ModelUnavailableError, match="did not answer within 0.5 s"):
            process.score("", "x", ["y"])
        assert time.monotonic() - started < 10
        assert _gone(hung, 10)
        assert process.restarts == 1


def test_a_model_that_cannot_load_says_why():
    with ModelProcess(factory="dialogue.no_such_module:thing") as process:
        with pytest.raises(ModelError, match="could not load the model: ModuleNotFoundError"):
            process.wait_ready(timeout_s=60)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"threads": 0}, "threads must be at least 1, got 0"),
        ({"dtype": "float8"}, "dtype must be 'auto', 'bfloat16' or 'float32', got 'float8'"),
        ({"call_timeout_s": 0}, "timeouts must be positive"),
    ],
)
def test_bad_settings_are_named(kwargs, message):
    with pytest.raises(ModelError, match=message):
        ModelProcess(factory=FAKE, **kwargs)


def test_the_child_does_not_outlive_a_killed_server(tmp_path):
    """The parent is SIGKILLed (no shutdown code runs): the child sees its socket close."""
    script = textwrap.dedent(
        f"""
        import sys, time
        from dialogue.model.process import ModelProcess
        process = ModelProcess(factory={FAKE!r})
        process.wait_ready(timeout_s=60)
        print(process.pid, flush=True)
        time.sleep(600)
        """
    )
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert parent.stdout is not None
        child = int(parent.stdout.readline())
        assert not _gone(child, 0.1)
    finally:
        parent.kill()
        parent.wait(timeout=10)
        if parent.stdout is not None:
            parent.stdout.close()
    assert _gone(child, 10)


def test_the_service_answers_503_while_a_hung_model_is_replaced(tmp_path):
    process = ModelProcess(factory=SLEEPY, call_timeout_s=0.5)
    process.wait_ready(timeout_s=60)
    config = Settings(database_url=f"sqlite:///{tmp_path / 'p.db'}", load_model=False)
    app = create_app(config, language=Language(process, phrase_with_model=False))
    try:
        with TestClient(app, base_url="http://127.0.0.1") as client:
            created = client.post("/v1/sessions", json={"domain": "dishwasher"})
            sid = created.json()["session"]["id"]
            # Plain words grounding cannot decide alone, so the parser asks the (hung) model.
            r = client.post(
                f"/v1/sessions/{sid}/messages",
                json={"text": "the thing my aunt mentioned last week"},
            )
            assert r.status_code == 503
            assert r.headers["Retry-After"] == "5"
            assert "restarting" in r.json()["detail"]
            events = client.get(f"/v1/sessions/{sid}/events").json()
            assert [e["type"] for e in events] == ["created", "proposed"]
            # Structured turns never wait for the model; it has been replaced meanwhile.
            proposal = client.get(f"/v1/sessions/{sid}/proposal").json()
            r = client.post(
                f"/v1/sessions/{sid}/observations",
                json={"kind": "acceptance", "object": proposal["object"]},
            )
            assert r.status_code == 200
            assert process.restarts == 1
    finally:
        process.close()


# ---------------------------------------------------------------- one model for many workers


@pytest.fixture
def shared(tmp_path):
    """A model process listening on a socket, kept running by its supervisor."""
    key = os.urandom(32)
    path = str(tmp_path / "model.sock")
    with ModelProcess(factory=FAKE, listen=path, authkey=key) as process:
        process.wait_ready(timeout_s=60)
        process.supervise()
        yield process, path, key


def test_many_clients_share_one_model_process(shared):
    from dialogue.model.process import ModelClient

    process, path, key = shared
    clients = [ModelClient(path, key) for _ in range(3)]
    local = FakeLanguageModel()
    try:
        for client in clients:
            client.wait_ready(timeout_s=30)
        assert {c.name for c in clients} == {local.name}
        answers: list[list[float]] = []
        threads = [
            threading.Thread(target=lambda c=c: answers.append(c.score("p", "q", ["ab", "c"])))
            for c in clients
            for _ in range(5)
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=30)
        assert answers == [local.score("p", "q", ["ab", "c"])] * 15
        kwargs = {"max_new_tokens": 4, "time_budget_s": 1.0, "seed": 2}
        assert clients[0].generate("p", "hi", **kwargs) == local.generate("p", "hi", **kwargs)
        with pytest.raises(ModelError, match="max_new_tokens must be at least 1"):
            clients[1].generate("", "x", max_new_tokens=0, time_budget_s=1.0)
    finally:
        for client in clients:
            client.close()


def test_a_client_without_the_key_is_refused(shared):
    from dialogue.model.process import ModelClient

    _, path, _ = shared
    intruder = ModelClient(path, b"not the key")
    with pytest.raises(ModelUnavailableError):
        intruder.wait_ready(timeout_s=0.5)


def test_a_killed_shared_model_is_started_again_by_its_supervisor(shared):
    from dialogue.model.process import ModelClient

    process, path, key = shared
    client = ModelClient(path, key)
    client.wait_ready(timeout_s=30)
    first = process.pid
    os.kill(first, signal.SIGKILL)
    assert _gone(first, 10)
    with pytest.raises(ModelUnavailableError):
        client.score("", "x", ["y"])  # the call that met the dead model fails, alone
    client.wait_ready(timeout_s=60)
    assert client.score("", "x", ["yz"]) == [-2.0]
    assert process.restarts == 1 and process.pid != first
    client.close()


def test_a_hung_shared_model_is_killed_by_the_client_and_replaced(tmp_path):
    from dialogue.model.process import ModelClient

    key = os.urandom(32)
    path = str(tmp_path / "m.sock")
    with ModelProcess(factory=SLEEPY, listen=path, authkey=key) as process:
        process.wait_ready(timeout_s=60)
        process.supervise()
        hung = process.pid
        client = ModelClient(path, key, call_timeout_s=0.5)
        client.wait_ready(timeout_s=30)
        with pytest.raises(ModelUnavailableError, match="did not answer within 0.5 s"):
            client.score("", "x", ["y"])
        assert _gone(hung, 10)
        client.wait_ready(timeout_s=60)
        assert process.pid != hung
        client.close()
