"""Liveness and readiness, for load balancers and orchestrators (no key needed)."""

from __future__ import annotations

from typing import Any

import anyio
from fastapi import APIRouter
from fastapi.responses import JSONResponse

from dialogue.service import schemas
from dialogue.service.deps import ManagerDep

router = APIRouter(tags=["ops"])


@router.get("/health", response_model=schemas.HealthOut)
async def health() -> dict[str, str]:
    return {"status": "ok"}


@router.get("/ready", response_model=schemas.ReadyOut, responses={503: {"model": schemas.ReadyOut}})
async def ready(manager: ManagerDep) -> Any:
    database = await anyio.to_thread.run_sync(manager.store.ping)
    body = {"model": manager.language is not None, "database": database}
    if body["model"] and database:
        return body
    return JSONResponse(body, status_code=503, headers={"Retry-After": "1"})
