"""The language model in a child process, behind the same `LanguageModel` seam.

Why a process: the model's imports (torch, transformers) and loading run beside the service's
own start-up instead of after it; the model's Python-side work no longer takes the server's GIL
from structured turns; and a crash of the model cannot take the server down (the next call
restarts it). Calls are framed pickles over a socket pair; the child exits when its socket
closes, so a server killed with `kill -9` leaves no model process behind.

One model per machine, shared by several server processes (`clarify serve --workers N`): the
parent starts the child with `listen` (a Unix socket in a private directory, with a key that
every connection must prove), keeps it running (`supervise`: a child that dies is started
again) and hands the socket to its workers, which call it through `ModelClient`. The child
answers one call at a time, whoever sends it; the others wait in line.

    python -m dialogue.model.process --fd N [--threads 2] [--dtype auto] [--factory mod:fn]
                                     [--listen PATH]  (key in CLARIFY_MODEL_AUTHKEY)

is the child's command line; the parent starts it, nobody else needs to.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import importlib
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from multiprocessing import AuthenticationError
from multiprocessing.connection import Client, Connection, Listener
from pathlib import Path
from typing import Any

from dialogue._errors import ModelError, ModelUnavailableError
from dialogue.model._precision import DTYPES, check_dtype
from dialogue.model.seam import Generation, LanguageModel

logger = logging.getLogger(__name__)

CALLS = frozenset({"score", "classify", "prepare", "generate"})
AUTHKEY_ENV = "CLARIFY_MODEL_AUTHKEY"


class _RemoteModel:
    """The `LanguageModel` calls, each sent by name to a model process (`_call`): shared by
    the process's owner (`ModelProcess`) and the other workers' clients (`ModelClient`)."""

    def _call(self, method: str, *args: Any, **kwargs: Any) -> Any:
        raise NotImplementedError

    def score(self, prefix: str, prompt: str, continuations: Sequence[str]) -> list[float]:
        result: list[float] = self._call("score", prefix, prompt, list(continuations))
        return result

    def classify(
        self, prefix: str, segments: Sequence[str], choices: Sequence[Sequence[str]]
    ) -> list[list[float]]:
        rows: list[list[float]] = self._call(
            "classify", prefix, list(segments), [list(c) for c in choices]
        )
        return rows

    def prepare(self, prefix: str, text: str) -> None:
        self._call("prepare", prefix, text)

    def generate(
        self,
        prefix: str,
        prompt: str,
        *,
        max_new_tokens: int,
        time_budget_s: float,
        num_samples: int = 1,
        temperature: float = 0.7,
        seed: int = 0,
        stop: Sequence[str] = ("\n",),
        hints: Sequence[str] = (),
    ) -> list[Generation]:
        result: list[Generation] = self._call(
            "generate",
            prefix,
            prompt,
            max_new_tokens=max_new_tokens,
            time_budget_s=time_budget_s,
            num_samples=num_samples,
            temperature=temperature,
            seed=seed,
            stop=tuple(stop),
            hints=tuple(hints),
        )
        return result


class ModelProcess(_RemoteModel):
    """A `LanguageModel` whose calls run in a child process, one at a time.

    Construction starts the child and returns at once; the first call (or `wait_ready`) waits
    until it has loaded. `factory` ("module:function", called with no arguments in the child)
    replaces the real model, for tests.
    """

    def __init__(
        self,
        *,
        threads: int = 2,
        dtype: str = "auto",
        factory: str | None = None,
        ready_timeout_s: float = 300.0,
        call_timeout_s: float = 120.0,
        listen: str | None = None,
        authkey: bytes | None = None,
    ) -> None:
        if threads < 1:
            raise ModelError(f"threads must be at least 1, got {threads}")
        check_dtype(dtype)  # resolved in the child, where torch is imported
        if not ready_timeout_s > 0 or not call_timeout_s > 0:
            raise ModelError(
                f"timeouts must be positive, got {ready_timeout_s} and {call_timeout_s}"
            )
        self.name = "language model (starting)"
        self._args = ["--threads", str(threads), "--dtype", dtype]
        if factory is not None:
            self._args += ["--factory", factory]
        self._env = dict(os.environ)
        if listen is not None:
            if authkey is None:
                raise ModelError("a model process that listens needs an authkey")
            self._args += ["--listen", listen]
            self._env[AUTHKEY_ENV] = authkey.hex()
        self._closed = False
        self._ready_timeout_s = ready_timeout_s
        self._call_timeout_s = call_timeout_s
        self._lock = threading.Lock()
        self.restarts = 0
        self._spawn()

    # ---------------------------------------------------------------- life cycle

    @property
    def pid(self) -> int:
        return self._proc.pid

    def wait_ready(self, timeout_s: float | None = None) -> None:
        """Block until the child has loaded the model; ModelError says why it could not."""
        with self._lock:
            self._await_ready(self._ready_timeout_s if timeout_s is None else timeout_s)

    def close(self) -> None:
        """Stop the child: it exits when its socket closes; killed if it has not in 5 s."""
        with self._lock:
            self._closed = True
            self._stop()

    def supervise(self) -> None:
        """Start a watchdog thread that starts the child again whenever it exits, for a model
        that other processes call through `listen` (nobody here calls it to notice)."""
        threading.Thread(target=self._watch, daemon=True, name="model-watchdog").start()

    def _watch(self) -> None:
        while True:
            self._proc.wait()
            with self._lock:
                if self._closed:
                    return
                self._restart()
            try:
                self.wait_ready()
            except ModelError as exc:
                logger.error("the model process could not start again: %s", exc)
                time.sleep(1.0)  # and try again, but not in a tight loop

    def __enter__(self) -> ModelProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------- internals

    def _spawn(self) -> None:
        ours, theirs = socket.socketpair()
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "dialogue.model.process", "--fd", str(theirs.fileno())]
                + self._args,
                pass_fds=(theirs.fileno(),),
                stdin=subprocess.DEVNULL,
                env=self._env,
            )
        finally:
            theirs.close()
        self._conn = Connection(ours.detach())
        self._ready = False

    def _stop(self) -> None:
        self._conn.close()
        try:
            self._proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait(timeout=5)

    def _restart(self) -> None:
        if self._proc.poll() is None:
            self._proc.kill()
        self._stop()
        self.restarts += 1
        logger.warning("restarting the model process (restart %d)", self.restarts)
        self._spawn()

    def _await_ready(self, timeout_s: float) -> None:
        if self._ready:
            return
        try:
            if not self._conn.poll(timeout_s):
                raise ModelUnavailableError(f"the model process was not ready within {timeout_s} s")
            kind, payload = self._conn.recv()
        except (EOFError, OSError) as exc:
            code = self._proc.wait(timeout=5)
            raise ModelError(f"the model process exited with {code} while loading") from exc
        if kind != "ready":
            raise ModelError(f"the model process could not load the model: {payload}")
        self.name = str(payload)
        self._ready = True

    def _call(self, method: str, *args: Any, **kwargs: Any) -> Any:
        with self._lock:
            if self._proc.poll() is not None:
                self._restart()
            self._await_ready(self._ready_timeout_s)
            try:
                self._conn.send((method, args, kwargs))
                if not self._conn.poll(self._call_timeout_s):
                    self._restart()
                    raise ModelUnavailableError(
                        f"the model did not answer within {self._call_timeout_s} s; restarting it"
                    )
                kind, payload = self._conn.recv()
            except (EOFError, OSError) as exc:
                self._restart()
                raise ModelUnavailableError("the model process exited; restarting it") from exc
        if kind == "ok":
            return payload
        raise ModelError(str(payload))


class ModelClient(_RemoteModel):
    """A `LanguageModel` served by a model process that listens on a Unix socket (started by
    `clarify serve --workers N` for its workers). A call that finds the model gone (it is
    being restarted) or that gets no answer in `call_timeout_s` fails with
    ModelUnavailableError; a hung model is killed, and its supervisor starts it again."""

    def __init__(self, path: str, authkey: bytes, *, call_timeout_s: float = 120.0) -> None:
        if not call_timeout_s > 0:
            raise ModelError(f"call_timeout_s must be positive, got {call_timeout_s}")
        self.path = path
        self._authkey = authkey
        self._call_timeout_s = call_timeout_s
        self._conn: Connection | None = None
        self._model_pid: int | None = None
        self._lock = threading.Lock()
        self.name = "language model (connecting)"

    def wait_ready(self, timeout_s: float = 300.0) -> None:
        """Block until the model process accepts this client (it listens once loaded)."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                with self._lock:
                    self._connect()
                return
            except ModelUnavailableError:
                if time.monotonic() > deadline:
                    raise ModelUnavailableError(
                        f"the model process was not ready within {timeout_s} s"
                    ) from None
                time.sleep(0.05)

    def close(self) -> None:
        with self._lock:
            self._drop()

    def _connect(self) -> Connection:
        if self._conn is not None:
            return self._conn
        try:
            conn = Client(self.path, family="AF_UNIX", authkey=self._authkey)
            conn.send(("hello", (), {}))
            kind, payload = conn.recv()
        except (OSError, EOFError, AuthenticationError) as exc:
            raise ModelUnavailableError("the model process is starting; try again") from exc
        name, pid = payload
        self.name, self._model_pid, self._conn = str(name), int(pid), conn
        return conn

    def _drop(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def _call(self, method: str, *args: Any, **kwargs: Any) -> Any:
        with self._lock:
            conn = self._connect()
            try:
                conn.send((method, args, kwargs))
                if not conn.poll(self._call_timeout_s):
                    self._kill_hung_model()
                    raise ModelUnavailableError(
                        f"the model did not answer within {self._call_timeout_s} s; restarting it"
                    )
                kind, payload = conn.recv()
            except (EOFError, OSError) as exc:
                self._drop()
                raise ModelUnavailableError("the model process exited; restarting it") from exc
        if kind == "ok":
            return payload
        raise ModelError(str(payload))

    def _kill_hung_model(self) -> None:
        self._drop()
        if self._model_pid is not None:
            with contextlib.suppress(OSError):
                os.kill(self._model_pid, signal.SIGKILL)


# -------------------------------------------------------------------- the child


def _build(factory: str | None, threads: int, dtype: str) -> LanguageModel:
    if factory is None:
        from dialogue.model.torch_backend import load_serving_model

        return load_serving_model(threads=threads, dtype=dtype)  # type: ignore[arg-type]
    module_name, _, attr = factory.partition(":")
    built: LanguageModel = getattr(importlib.import_module(module_name), attr)()
    return built


def _serve(conn: Connection, model: LanguageModel, turn: threading.Lock | None = None) -> int:
    """Answer one connection's calls until it closes; `turn`: the model's one-at-a-time lock,
    shared with the other connections."""
    while True:
        try:
            method, args, kwargs = conn.recv()
        except (EOFError, OSError):
            return 0  # the server closed the socket or went away
        if method == "hello":
            reply: tuple[str, Any] = ("ok", (model.name, os.getpid()))
        elif method not in CALLS:
            reply = ("error", f"unknown call {method!r}")
        else:
            try:
                with turn or contextlib.nullcontext():
                    reply = ("ok", getattr(model, method)(*args, **kwargs))
            except Exception as exc:  # every failure goes back to the caller; the child goes on
                reply = ("error", f"{type(exc).__name__}: {exc}")
        if not _send(conn, reply):
            return 0


def _listen(path: str, authkey: bytes, model: LanguageModel, turn: threading.Lock) -> None:
    """Accept the workers' connections on `path`, one thread each (daemon threads: the process
    ends when its parent's socket closes, whoever is still connected)."""
    Path(path).unlink(missing_ok=True)  # left by a predecessor that was killed
    listener = Listener(path, family="AF_UNIX", authkey=authkey)

    def accept() -> None:
        while True:
            try:
                conn = listener.accept()
            except (OSError, EOFError, AuthenticationError):  # a wrong key, or it hung up
                continue
            threading.Thread(target=_serve, args=(conn, model, turn), daemon=True).start()

    threading.Thread(target=accept, daemon=True, name="model-listener").start()


def _send(conn: Connection, message: tuple[str, Any]) -> bool:
    """False when the server has gone away (nobody is left to answer)."""
    try:
        conn.send(message)
    except OSError:
        return False
    return True


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m dialogue.model.process")
    parser.add_argument("--fd", type=int, required=True)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--dtype", choices=DTYPES, default="auto")
    parser.add_argument("--factory", default=None)
    parser.add_argument("--listen", default=None)
    args = parser.parse_args(argv)
    # Ctrl-C in a terminal reaches the whole process group: the server shuts down and closes
    # the socket, which ends this process; it must not die first with a traceback.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    conn = Connection(args.fd)
    started = time.perf_counter()
    try:
        model = _build(args.factory, args.threads, args.dtype)
    except Exception as exc:
        _send(conn, ("failed", f"{type(exc).__name__}: {exc}"))
        return 1
    logger.info("model loaded in %.2f s", time.perf_counter() - started)
    gc.freeze()  # the model's objects live as long as this process: out of the collector's way
    turn = threading.Lock()
    if args.listen is not None:
        try:
            _listen(args.listen, bytes.fromhex(os.environ[AUTHKEY_ENV]), model, turn)
        except (OSError, KeyError, ValueError) as exc:
            _send(conn, ("failed", f"cannot listen on {args.listen!r}: {exc}"))
            return 1
    code = _serve(conn, model, turn) if _send(conn, ("ready", model.name)) else 0
    conn.close()
    # Skip interpreter teardown (torch's is slow); nothing is left to flush.
    os._exit(code)


if __name__ == "__main__":
    raise SystemExit(main())
