"""The web page: index.html at /, its script and style under /static (mounted by the app)."""

from __future__ import annotations

from importlib import resources

from fastapi import APIRouter
from fastapi.responses import FileResponse

STATIC = resources.files("dialogue.service") / "static"

router = APIRouter(include_in_schema=False)


@router.get("/")
async def page() -> FileResponse:
    return FileResponse(str(STATIC / "index.html"))
