"""The domains a session can name."""

from __future__ import annotations

from fastapi import APIRouter

import inference as inf

router = APIRouter(prefix="/v1", tags=["sessions"])


@router.get("/domains")
async def domains() -> list[str]:
    return inf.shipped_domain_names()
