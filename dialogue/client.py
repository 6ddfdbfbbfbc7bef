"""A small typed HTTP client for robot frontends (httpx).

with ClarifyClient("http://127.0.0.1:8000") as api:
    turn = api.create_session("dishwasher")
    sid = turn.session.id
    turn = api.correct(sid, turn.session.proposal.object, "Q2")
    if turn.session.pending_question:
        turn = api.answer(sid, text="the material")
"""

from __future__ import annotations

import uuid
from collections.abc import Mapping
from types import TracebackType
from typing import Any, TypeVar

import httpx
from pydantic import BaseModel, TypeAdapter

from dialogue._errors import DialogueError
from dialogue.service import schemas

M = TypeVar("M", bound=BaseModel)


class ClarifyAPIError(DialogueError):
    """The service answered with an error status."""

    def __init__(self, status: int, detail: str, retry_after: str | None = None) -> None:
        super().__init__(f"HTTP {status}: {detail}")
        self.status = status
        self.detail = detail
        self.retry_after = retry_after


class ClarifyClient:
    def __init__(
        self,
        base_url: str,
        *,
        api_key: str | None = None,
        timeout: float = 60.0,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        headers = {"Authorization": f"Bearer {api_key}"} if api_key else {}
        self._http = httpx.Client(
            base_url=base_url, headers=headers, timeout=timeout, transport=transport
        )

    def __enter__(self) -> ClarifyClient:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    # ------------------------------------------------------------------ sessions

    def create_session(
        self,
        domain: str | Mapping[str, Any],
        *,
        policy: str = "eig",
        cost: float | None = None,
        objects: list[str] | None = None,
    ) -> schemas.TurnOut:
        body: dict[str, Any] = {"domain": domain, "policy": {"name": policy}}
        if cost is not None:
            body["policy"]["cost"] = cost
        if objects is not None:
            body["objects"] = objects
        return self._send("POST", "/v1/sessions", schemas.TurnOut, body, idempotent=True)

    def session(self, session_id: str) -> schemas.SessionOut:
        return self._send("GET", f"/v1/sessions/{session_id}", schemas.SessionOut)

    def sessions(self) -> list[schemas.SessionSummaryOut]:
        return self._send_list("/v1/sessions", schemas.SessionSummaryOut)

    def delete(self, session_id: str) -> None:
        self._request("DELETE", f"/v1/sessions/{session_id}")

    # ------------------------------------------------------------------ the loop

    def say(self, session_id: str, text: str) -> schemas.TurnOut:
        return self._send(
            "POST",
            f"/v1/sessions/{session_id}/messages",
            schemas.TurnOut,
            {"text": text},
            idempotent=True,
        )

    def accept(self, session_id: str, obj: str) -> schemas.TurnOut:
        return self._observe(session_id, {"kind": "acceptance", "object": obj})

    def correct(self, session_id: str, obj: str, location: str) -> schemas.TurnOut:
        return self._observe(
            session_id, {"kind": "correction", "object": obj, "location": location}
        )

    def observe_state(self, session_id: str, placements: Mapping[str, str]) -> schemas.TurnOut:
        return self._observe(session_id, {"kind": "state", "placements": dict(placements)})

    def answer(
        self,
        session_id: str,
        *,
        features: list[str] | None = None,
        answer: str | None = None,
        location: str | None = None,
        text: str | None = None,
    ) -> schemas.TurnOut:
        body = {
            k: v
            for k, v in {
                "features": features,
                "answer": answer,
                "location": location,
                "text": text,
            }.items()
            if v is not None
        }
        return self._send(
            "POST", f"/v1/sessions/{session_id}/answers", schemas.TurnOut, body, idempotent=True
        )

    def proposal(self, session_id: str) -> schemas.ProposalDetailOut:
        return self._send("GET", f"/v1/sessions/{session_id}/proposal", schemas.ProposalDetailOut)

    def questions(self, session_id: str) -> list[schemas.RankedQuestionOut]:
        return self._send_list(f"/v1/sessions/{session_id}/questions", schemas.RankedQuestionOut)

    def belief(self, session_id: str) -> schemas.BeliefOut:
        return self._send("GET", f"/v1/sessions/{session_id}/belief", schemas.BeliefOut)

    def events(self, session_id: str) -> list[schemas.EventOut]:
        return self._send_list(f"/v1/sessions/{session_id}/events", schemas.EventOut)

    # ------------------------------------------------------------------ plumbing

    def _observe(self, session_id: str, body: dict[str, Any]) -> schemas.TurnOut:
        return self._send(
            "POST",
            f"/v1/sessions/{session_id}/observations",
            schemas.TurnOut,
            body,
            idempotent=True,
        )

    def _send(
        self, method: str, path: str, model: type[M], body: Any = None, idempotent: bool = False
    ) -> M:
        return model.model_validate(self._request(method, path, body, idempotent).json())

    def _send_list(self, path: str, model: type[M]) -> list[M]:
        return TypeAdapter(list[model]).validate_python(  # type: ignore[valid-type]
            self._request("GET", path).json()
        )

    def _request(
        self, method: str, path: str, body: Any = None, idempotent: bool = False
    ) -> httpx.Response:
        # One key per logical request: a retry after a dropped connection is applied once.
        headers = {"Idempotency-Key": uuid.uuid4().hex} if idempotent else {}
        try:
            response = self._http.request(method, path, json=body, headers=headers)
        except httpx.HTTPError as exc:
            raise ClarifyAPIError(0, f"cannot reach the service: {exc}") from exc
        if response.status_code >= 400:
            try:
                detail = str(response.json().get("detail", response.text))
            except ValueError:
                detail = response.text
            raise ClarifyAPIError(response.status_code, detail, response.headers.get("Retry-After"))
        return response
