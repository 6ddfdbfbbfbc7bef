"""Start the real server as a subprocess on a free loopback port (for fault and load tests)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

from tests.paths import ROOT


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class ServerProcess:
    """`clarify serve` on a free loopback port. `database`: a SQLite file, or a SQLAlchemy URL
    (then `log` names the server's log file); `workers`: `--workers N`."""

    def __init__(
        self,
        database: Path | str,
        *,
        model: bool = False,
        port: int | None = None,
        env: dict[str, str] | None = None,
        workers: int = 1,
        log: Path | None = None,
        ready_path: str = "/ready",
        log_level: str = "warning",
        extra_args: tuple[str, ...] = (),
    ) -> None:
        self.database = database
        self.extra_args = extra_args
        self.model = model
        self.port = port or free_port()
        self.env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        self.workers = workers
        self.ready_path = ready_path
        self.log_level = log_level
        if isinstance(database, Path):
            self.url_of_database = f"sqlite:///{database}"
            self.log_path = log or database.with_suffix(".log")
        else:
            if log is None:
                raise ValueError("a server on a database URL needs a log path")
            self.url_of_database = database
            self.log_path = log
        self.proc: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self, timeout: float = 180.0) -> float:
        """Start and wait for /ready; returns the seconds it took."""
        args = [
            sys.executable,
            "-m",
            "dialogue.cli",
            "serve",
            "--port",
            str(self.port),
            "--database",
            self.url_of_database,
            "--log-level",
            self.log_level,
        ]
        if not self.model:
            args.append("--no-model")
        if self.workers > 1:
            args += ["--workers", str(self.workers)]
        args += self.extra_args
        started = time.perf_counter()
        log_path = self.log_path
        with log_path.open("ab") as log:
            self.proc = subprocess.Popen(
                args,
                cwd=ROOT,
                env=self.env,
                stdout=subprocess.DEVNULL,
                stderr=log,
                start_new_session=self.workers > 1,  # the workers die with it (kill)
            )
        deadline = started + timeout
        while time.perf_counter() < deadline:
            if self.proc.poll() is not None:
                err = log_path.read_text(errors="replace")
                raise RuntimeError(f"server exited with {self.proc.returncode}: {err[-2000:]}")
            try:
                if httpx.get(self.url + self.ready_path, timeout=1.0).status_code == 200:
                    return time.perf_counter() - started
            except httpx.HTTPError:
                pass
            time.sleep(0.02)
        self.kill()
        raise TimeoutError(f"server not ready within {timeout} s")

    def cpu_seconds(self) -> float:
        """User plus system CPU time the server process and its live children (the workers,
        the model process) have used so far (Linux /proc)."""
        if self.proc is None:
            return 0.0
        return sum(_cpu_seconds(pid) for pid in _tree(self.proc.pid))

    def kill(self) -> None:
        """SIGKILL: no shutdown hooks, no flushing (with workers: the whole process group)."""
        if self.proc is not None and self.proc.poll() is None:
            if self.workers > 1:
                os.killpg(self.proc.pid, signal.SIGKILL)
            else:
                self.proc.kill()
            self.proc.wait(timeout=10)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.kill()


def _tree(pid: int) -> list[int]:
    """`pid` and its descendants, alive now."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        try:
            for task in Path(f"/proc/{p}/task").iterdir():
                todo += [int(c) for c in (task / "children").read_text().split()]
        except (FileNotFoundError, ProcessLookupError):
            continue
    return out


def _cpu_seconds(pid: int) -> float:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except FileNotFoundError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
