"""The one boundary where errors become HTTP: the lower layers raise plain exception types.

- `ERROR_MAP` gives each expected error type its status and code (first match wins, so a
  subclass comes before its base);
- every other exception, a bare `ValueError` from our own code included, is a bug: logged with a
  request id, answered 500 with that id in the body; every response carries `X-Request-ID`.
"""

from __future__ import annotations

import json
import logging
import uuid
from typing import Any

from fastapi import FastAPI, Request, Response
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.routing import APIRoute
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

import inference as inf
from dialogue._errors import ModelUnavailableError
from dialogue.service import logs
from dialogue.service.deps import Replay
from dialogue.sessions.session import (
    ConflictError,
    NotFoundError,
    SessionError,
    UnavailableError,
)
from dialogue.store.sql import (
    DuplicateRequest,
    RejectedValueError,
    SequenceConflict,
    SessionGone,
    StoreError,
)

log = logging.getLogger("clarify.service")

REQUEST_ID_HEADER = "X-Request-ID"

# (type, status, code, headers): the first entry the exception is an instance of applies.
ERROR_MAP: tuple[tuple[type[Exception], int, str, dict[str, str]], ...] = (
    # Another process kept writing to the session through all of the server's own retries:
    # nothing of this request was applied, and sending it again is safe.
    (SequenceConflict, 409, "sequence_conflict", {"Retry-After": "1"}),
    (SessionGone, 404, "not_found", {}),
    (RejectedValueError, 422, "invalid_value", {}),
    (StoreError, 503, "store_unavailable", {"Retry-After": "1"}),
    (ModelUnavailableError, 503, "model_unavailable", {"Retry-After": "5"}),
    (NotFoundError, 404, "not_found", {}),
    (ConflictError, 409, "conflict", {}),
    (UnavailableError, 503, "unavailable", {"Retry-After": "2"}),
    (SessionError, 422, "invalid_request", {}),
    (inf.DomainError, 422, "invalid_domain", {}),
    (inf.EvidenceError, 422, "invalid_evidence", {}),
    (inf.QuestionError, 422, "invalid_question", {}),
)


MAX_DETAIL_CHARS = 500


def error_body(detail: str, code: str, request_id: str | None = None) -> dict[str, Any]:
    """The one error shape; the detail is cut short (it may quote what the client sent)."""
    if len(detail) > MAX_DETAIL_CHARS:
        detail = detail[: MAX_DETAIL_CHARS - 3] + "..."
    body: dict[str, Any] = {"detail": detail, "code": code}
    if request_id is not None:
        body["request_id"] = request_id
    return body


async def mapped_error(request: Request, exc: Exception) -> Response:
    for exc_type, status, code, headers in ERROR_MAP:
        if isinstance(exc, exc_type):
            return JSONResponse(error_body(str(exc), code), status_code=status, headers=headers)
    raise exc  # not an expected error: the request-id middleware answers 500


async def validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
    """Validation errors in the same {"detail": text} shape as every other error, worded as
    what to fix: a body that is not JSON, or not sent as JSON, is said so, not reported as
    pydantic's "Input should be a valid dictionary"."""
    content_type = request.headers.get("content-type")
    parts = [_validation_detail(error, exc.body, content_type) for error in exc.errors()]
    return JSONResponse(error_body("; ".join(parts) or "invalid request", "invalid_request"), 422)


# pydantic's error types for "the body is not an object" (a model, or a dict of values)
_NOT_AN_OBJECT = frozenset({"model_attributes_type", "model_type", "dict_type"})
_JSON_TYPES = {list: "an array", str: "a string", int: "a number", float: "a number"}


def _validation_detail(error: Any, body: Any, content_type: str | None) -> str:
    loc = tuple(error.get("loc", ()))
    kind = error.get("type")
    if kind == "json_invalid":
        return _invalid_json(body, loc[1] if len(loc) > 1 else None, error.get("ctx", {}))
    if loc == ("body",):
        if kind == "missing":
            return "request body is empty: send a JSON object"
        if kind in _NOT_AN_OBJECT:
            given = error.get("input")
            if isinstance(given, bytes | bytearray) or not _is_json(content_type):
                sent = f"it was {content_type}" if content_type else "the request had none"
                return f"send Content-Type: application/json ({sent})"
            what = "null" if given is None else _JSON_TYPES.get(type(given), type(given).__name__)
            return f"request body must be a JSON object, got {what}"
    where = ".".join(str(x) for x in loc if x != "body")
    msg = str(error.get("msg", "invalid"))
    return f"{where}: {msg}" if where else msg


def _is_json(content_type: str | None) -> bool:
    media = (content_type or "").split(";")[0].strip().lower()
    return media == "application/json" or media.endswith("+json")


def _invalid_json(body: Any, position: Any, ctx: Any) -> str:
    """Where the JSON stopped parsing, as line and column (1-based, as editors count)."""
    reason = ctx.get("error") if isinstance(ctx, dict) else None
    why = f": {str(reason)[0].lower()}{str(reason)[1:]}" if reason else ""
    if isinstance(body, bytes | bytearray):
        body = body.decode("utf-8", errors="replace")
    if not isinstance(body, str) or not isinstance(position, int):
        return f"request body is not valid JSON{why}"
    line = body.count("\n", 0, position) + 1
    column = position - body.rfind("\n", 0, position)
    return f"request body is not valid JSON (line {line}, column {column}){why}"


async def http_error(request: Request, exc: StarletteHTTPException) -> Response:
    """Starlette's own errors (unknown path, wrong method); a 405 names every method of the
    path in Allow, not just one route's."""
    if exc.status_code != 405:
        return JSONResponse(
            error_body(str(exc.detail), _HTTP_CODES.get(exc.status_code, "http_error")),
            status_code=exc.status_code,
            headers=getattr(exc, "headers", None),
        )
    methods: set[str] = set()
    for route in request.app.routes:
        if isinstance(route, APIRoute) and route.path_regex.match(request.url.path):
            methods |= route.methods or set()
    return JSONResponse(
        error_body("Method Not Allowed", "method_not_allowed"),
        status_code=405,
        headers={"Allow": ", ".join(sorted(methods))},
    )


_HTTP_CODES = {400: "bad_request", 404: "not_found", 413: "body_too_large"}


async def duplicate_request(request: Request, exc: DuplicateRequest) -> Response:
    """The same Idempotency-Key was applied by another process first: its stored response
    again (same body), 422 (another body), or 409 when the record cannot be read now."""
    stored = exc.stored
    if stored is None:
        return JSONResponse(
            error_body("a request with this Idempotency-Key is still in flight", "conflict"),
            status_code=409,
            headers={"Retry-After": "1"},
        )
    if stored.request_hash != exc.request_hash:
        return JSONResponse(
            error_body(
                "this Idempotency-Key was used with a different request body", "invalid_request"
            ),
            status_code=422,
        )
    return await replay_response(request, Replay(stored.status, stored.body))


async def replay_response(request: Request, exc: Replay) -> Response:
    return Response(
        exc.body,
        status_code=exc.status,
        media_type="application/json",
        headers={"Idempotent-Replayed": "true"},
    )


def install_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(DuplicateRequest, duplicate_request)  # type: ignore[arg-type]
    for exc_type, *_ in ERROR_MAP:
        app.add_exception_handler(exc_type, mapped_error)
    app.add_exception_handler(Replay, replay_response)  # type: ignore[arg-type]
    app.add_exception_handler(RequestValidationError, validation_error)  # type: ignore[arg-type]
    app.add_exception_handler(StarletteHTTPException, http_error)  # type: ignore[arg-type]


class RequestIdMiddleware:
    """Gives each request an id (in `request.state.request_id` and the X-Request-ID response
    header) and turns any exception no handler mapped into a logged 500 carrying that id."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        request_id = uuid.uuid4().hex
        scope.setdefault("state", {})["request_id"] = request_id
        token = logs.request_id.set(request_id)  # every log line of this request names it
        started = False

        async def send_with_id(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
                headers = [*message.get("headers", []), (b"x-request-id", request_id.encode())]
                message = {**message, "headers": headers}
            await send(message)

        try:
            await self.app(scope, receive, send_with_id)
        except Exception:
            log.exception(
                "request %s: %s %s failed", request_id, scope.get("method"), scope.get("path")
            )
            if started:  # the response is half sent: nothing sane to add, close the connection
                raise
            body = error_body("internal server error", "internal", request_id)
            await send_json(send_with_id, 500, body)
        finally:
            logs.request_id.reset(token)


async def send_json(
    send: Send, status: int, body: dict[str, Any], headers: dict[str, str] | None = None
) -> None:
    """A JSON response straight from ASGI middleware (no Response object there)."""
    payload = json.dumps(body).encode()
    raw = [(b"content-type", b"application/json"), (b"content-length", str(len(payload)).encode())]
    raw += [(k.lower().encode(), v.encode()) for k, v in (headers or {}).items()]
    await send({"type": "http.response.start", "status": status, "headers": raw})
    await send({"type": "http.response.body", "body": payload})
