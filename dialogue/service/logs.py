"""The server's logs: one JSON object a line, each with the id of the request it belongs to.

The request id is the one `RequestIdMiddleware` puts in the `X-Request-ID` response header; it
lives in a context variable, which the worker threads of a request inherit, so a line logged
anywhere while a request runs carries it. `log_config` is the logging setup `clarify serve`
hands to uvicorn (which applies it in every worker process).
"""

from __future__ import annotations

import json
import logging
import time
from contextvars import ContextVar
from typing import Any

request_id: ContextVar[str | None] = ContextVar("clarify_request_id", default=None)

# One line per request, written by the metrics middleware (in place of uvicorn's access log).
access_log = logging.getLogger("clarify.access")

# Attributes of every LogRecord: whatever else a record carries came in `extra=`.
_STANDARD = frozenset(vars(logging.LogRecord("", 0, "", 0, "", None, None))) | {
    "message",
    "asctime",
    "request_id",
    "color_message",
}


class RequestIdFilter(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        record.request_id = request_id.get()
        return True


class JsonFormatter(logging.Formatter):
    """{"time", "level", "logger", "pid", "message", "request_id", ...extra fields,
    "exception"}."""

    def format(self, record: logging.LogRecord) -> str:
        line: dict[str, Any] = {
            "time": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created))
            + f".{int(record.msecs):03d}Z",
            "level": record.levelname.lower(),
            "logger": record.name,
            "pid": record.process,  # which worker, under --workers
            "message": record.getMessage(),
        }
        rid = getattr(record, "request_id", None) or request_id.get()
        if rid is not None:
            line["request_id"] = rid
        for key, value in vars(record).items():
            if key not in _STANDARD and not key.startswith("_"):
                line[key] = value if isinstance(value, int | float | str | bool) else str(value)
        if record.exc_info:
            line["exception"] = self.formatException(record.exc_info)
        return json.dumps(line, ensure_ascii=False)


def log_config(fmt: str, level: str) -> dict[str, Any]:
    """A `logging.config.dictConfig` for uvicorn and Clarify's loggers; `fmt` "json" or
    "text". uvicorn's own access log is off: `clarify.access` writes one line per request."""
    level = level.upper()
    formatter: dict[str, Any]
    if fmt == "json":
        formatter = {"()": "dialogue.service.logs.JsonFormatter"}
    else:
        formatter = {"format": "%(asctime)s %(levelname)s %(name)s [%(request_id)s] %(message)s"}
    handler = {
        "class": "logging.StreamHandler",
        "formatter": "default",
        "filters": ["request_id"],
        "stream": "ext://sys.stderr",
    }
    return {
        "version": 1,
        "disable_existing_loggers": False,
        "filters": {"request_id": {"()": "dialogue.service.logs.RequestIdFilter"}},
        "formatters": {"default": formatter},
        "handlers": {"default": handler},
        "loggers": {
            "uvicorn": {"handlers": ["default"], "level": level, "propagate": False},
            "uvicorn.error": {"level": level},
            "uvicorn.access": {"handlers": [], "level": "WARNING", "propagate": False},
            "clarify": {"handlers": ["default"], "level": level, "propagate": False},
            "dialogue": {"handlers": ["default"], "level": level, "propagate": False},
        },
    }
