"""The REST service: the FastAPI app, its schemas, views, security and settings.

Only this package imports FastAPI. `create_app` is loaded on first use so that the HTTP client,
which shares `dialogue.service.schemas`, does not pull FastAPI in.
"""

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from dialogue.service.app import create_app, load_language

__all__ = ["create_app", "load_language"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from dialogue.service import app

        return getattr(app, name)
    raise AttributeError(f"module 'dialogue.service' has no attribute {name!r}")
