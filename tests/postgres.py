"""A throwaway PostgreSQL cluster for tests and load tests: a temporary directory, a Unix socket
only (no TCP), fsync off, stopped and removed afterwards. Needs the server binaries (initdb,
pg_ctl) on PATH; as root it runs them as the 'postgres' user (initdb refuses root)."""

from __future__ import annotations

import contextlib
import itertools
import os
import pwd
import shutil
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

from tests.server_process import free_port


class Unavailable(RuntimeError):
    """PostgreSQL cannot be started here (the reason says why); tests skip on it."""


_names = itertools.count()


@contextlib.contextmanager
def cluster(max_connections: int = 100) -> Iterator[str]:
    """Yields a SQLAlchemy URL template with `{db}` for the database name."""
    initdb, pg_ctl = shutil.which("initdb"), shutil.which("pg_ctl")
    if initdb is None or pg_ctl is None:
        raise Unavailable("the PostgreSQL server binaries (initdb, pg_ctl) are not installed")
    # Not under pytest's tmp_path: that is private to root, and initdb must not run as root.
    root = Path(tempfile.mkdtemp(prefix="clarify-pg-"))
    data, sock = root / "data", root / "sock"
    sock.mkdir()
    run_as: list[str] = []
    if os.geteuid() == 0:
        try:
            pwd.getpwnam("postgres")
        except KeyError:
            raise Unavailable("running as root and there is no 'postgres' user") from None
        run_as = ["runuser", "-u", "postgres", "--"]
        shutil.chown(root, "postgres")
        shutil.chown(sock, "postgres")
    port = free_port()

    def run(*args: str) -> None:
        subprocess.run([*run_as, *args], check=True, capture_output=True, timeout=120)

    run(initdb, "-D", str(data), "-A", "trust", "-U", "clarify", "--no-sync")
    options = (
        f"-k {sock} -c listen_addresses='' -p {port} -c fsync=off "
        f"-c max_connections={max_connections}"
    )
    run(pg_ctl, "-D", str(data), "-o", options, "-l", str(root / "log"), "-w", "start")
    try:
        yield f"postgresql+psycopg://clarify@/{{db}}?host={sock}&port={port}"
    finally:
        run(pg_ctl, "-D", str(data), "-m", "immediate", "stop")
        shutil.rmtree(root, ignore_errors=True)


def new_database(template: str) -> str:
    """A fresh, empty database in the cluster; its SQLAlchemy URL."""
    import psycopg

    name = f"t{os.getpid()}_{next(_names)}"
    admin = template.format(db="postgres").replace("postgresql+psycopg", "postgresql")
    with psycopg.connect(admin, autocommit=True) as conn:
        conn.execute(f"CREATE DATABASE {name}")
    return template.format(db=name)
