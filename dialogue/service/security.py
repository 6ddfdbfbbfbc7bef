"""API keys and rate limits, free of any web framework.

Keys are configured as SHA-256 hashes (`clarify hash-key` prints one), never in the clear, and a
presented key is compared against every configured hash in constant time.
"""

from __future__ import annotations

import hashlib
import hmac
import ipaddress
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass

from dialogue._errors import DialogueError


class ConfigurationError(DialogueError):
    """Settings that would make the service unsafe or unusable."""


@dataclass(frozen=True, slots=True)
class Principal:
    name: str
    admin: bool


def hash_key(key: str) -> str:
    return hashlib.sha256(key.encode("utf-8")).hexdigest()


def _parse_entries(entries: Iterable[str], admin: bool) -> list[tuple[str, bytes, bool]]:
    out = []
    for entry in entries:
        name, sep, digest = entry.partition("=")
        if not sep:
            raise ConfigurationError(f"API key entry {entry[:12]!r}... must be NAME=SHA256HEX")
        digest = digest.strip().lower()
        if len(digest) != 64 or any(c not in "0123456789abcdef" for c in digest):
            raise ConfigurationError(
                f"API key {name!r}: the hash must be 64 hex digits (run `clarify hash-key KEY`)"
            )
        out.append((name.strip(), bytes.fromhex(digest), admin))
    return out


class KeyRing:
    def __init__(self, keys: Iterable[str] = (), admin_keys: Iterable[str] = ()) -> None:
        self._entries = _parse_entries(keys, False) + _parse_entries(admin_keys, True)
        names = [n for n, _, _ in self._entries]
        if len(set(names)) != len(names):
            raise ConfigurationError(f"API key names must be unique, got {names}")

    @property
    def enabled(self) -> bool:
        return bool(self._entries)

    def authenticate(self, presented: str | None) -> Principal | None:
        if not presented:
            return None
        digest = hashlib.sha256(presented.encode("utf-8")).digest()
        found: Principal | None = None
        for name, expected, admin in self._entries:
            # no early exit: the time taken does not depend on which key matched
            if hmac.compare_digest(digest, expected):
                found = Principal(name, admin)
        return found


def check_bind(host: str, keys: KeyRing) -> None:
    """Refuse to serve beyond loopback without keys."""
    if keys.enabled or is_loopback(host):
        return
    raise ConfigurationError(
        f"refusing to listen on {host!r} without API keys: set "
        "CLARIFY_API_KEYS, or bind to 127.0.0.1 for local use"
    )


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class RateLimiter:
    """A token bucket per client: `rate` requests a second on average, bursts of `burst`."""

    def __init__(self, rate: float, burst: int, max_clients: int = 10_000) -> None:
        if rate <= 0 or burst < 1:
            raise ConfigurationError(
                f"rate limit needs rate > 0 and burst >= 1, got {rate}, {burst}"
            )
        self.rate = rate
        self.burst = burst
        self._buckets: dict[str, tuple[float, float]] = {}
        self._max_clients = max_clients
        self._lock = threading.Lock()

    def wait(self, client: str, now: float | None = None) -> float:
        """The seconds until `client` could go ahead (0.0: now), taking nothing."""
        t = time.monotonic() if now is None else now
        with self._lock:
            entry = self._buckets.get(client)
        if entry is None:
            return 0.0
        tokens = min(float(self.burst), entry[0] + (t - entry[1]) * self.rate)
        return 0.0 if tokens >= 1.0 else (1.0 - tokens) / self.rate

    def acquire(self, client: str, now: float | None = None) -> float:
        """0.0 when the request may go ahead, else the seconds to wait before retrying."""
        t = time.monotonic() if now is None else now
        with self._lock:
            tokens, last = self._buckets.get(client, (float(self.burst), t))
            tokens = min(float(self.burst), tokens + (t - last) * self.rate)
            if tokens >= 1.0:
                self._buckets[client] = (tokens - 1.0, t)
                wait = 0.0
            else:
                self._buckets[client] = (tokens, t)
                wait = (1.0 - tokens) / self.rate
            if len(self._buckets) > self._max_clients:
                self._buckets.pop(next(iter(self._buckets)))
        return wait
