"""Liveness, readiness and metrics, for load balancers, orchestrators and Prometheus (no key
needed; not under /v1, so the guard's limits never apply).

- `/health`: the process is up;
- `/ready`: 200 when the database and the model are both ready; the body reports each;
- `/ready/database`: 200 as soon as the database is, which is all structured turns need (free
  text gets 503 with Retry-After until the model has loaded), for a pool of robot frontends;
- `/ready/model`: 200 once the model has loaded (or none is configured);
- `/metrics`: the Prometheus text format (see metrics.py).
"""

from __future__ import annotations

from typing import Any, Literal

import anyio
from fastapi import APIRouter, Request, Response
from fastapi.responses import JSONResponse

from dialogue.service import schemas
from dialogue.service.deps import ManagerDep
from dialogue.service.metrics import exposition

router = APIRouter(tags=["ops"])

NOT_READY: dict[int | str, dict[str, Any]] = {
    503: {"model": schemas.ReadyOut, "description": "not ready (see Retry-After)"}
}


@router.get("/health", response_model=schemas.HealthOut)
async def health() -> dict[str, str]:
    return {"status": "ok"}


def model_state(request: Request) -> str:
    """ "off" (no model configured), "ready", "failed" (see the log) or "loading"."""
    state = request.app.state
    if state.manager.language is not None:
        return "ready" if state.manager.language.model is not None else "off"
    return "failed" if state.load_error is not None else "loading"


async def _readiness(request: Request, manager: ManagerDep, need: tuple[str, ...]) -> Any:
    database = await anyio.to_thread.run_sync(manager.store.ping)
    model = model_state(request)
    body = {"database": database, "model": model in ("ready", "off"), "model_state": model}
    if all(body[part] for part in need):
        return body
    return JSONResponse(body, status_code=503, headers={"Retry-After": "1"})


@router.get("/ready", response_model=schemas.ReadyOut, responses=NOT_READY)
async def ready(request: Request, manager: ManagerDep) -> Any:
    return await _readiness(request, manager, ("database", "model"))


@router.get("/ready/{component}", response_model=schemas.ReadyOut, responses=NOT_READY)
async def ready_component(
    component: Literal["database", "model"], request: Request, manager: ManagerDep
) -> Any:
    return await _readiness(request, manager, (component,))


@router.get("/metrics", include_in_schema=False)
async def metrics() -> Response:
    body, content_type = exposition()
    return Response(body, media_type=content_type)
