"""The domains a session can name."""

from __future__ import annotations

from fastapi import APIRouter

from dialogue.service.deps import ManagerDep

router = APIRouter(prefix="/v1", tags=["sessions"])


@router.get("/domains")
async def domains(manager: ManagerDep) -> list[str]:
    """The names a session may be created with: the shipped domains and the operator's."""
    return sorted(manager.domains)
