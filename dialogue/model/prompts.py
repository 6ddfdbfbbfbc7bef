"""Prompt templates: Jinja files shipped in the `prompts` package, rendered strictly.

Undefined variables raise instead of rendering as empty text, so a template and its caller cannot
drift apart silently.
"""

from __future__ import annotations

from functools import cache
from importlib import resources
from typing import Any

import jinja2


@cache
def _environment() -> jinja2.Environment:
    return jinja2.Environment(
        loader=jinja2.FunctionLoader(_load_source),
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
        autoescape=False,  # prompts are plain text for the model, never HTML
    )


def _load_source(name: str) -> str:
    path = resources.files("prompts") / name
    if not path.is_file():
        raise jinja2.TemplateNotFound(name)
    return path.read_text(encoding="utf-8")


def render(name: str, **variables: Any) -> str:
    """Render the template `prompts/<name>` with `variables`; missing variables raise."""
    return _environment().get_template(name).render(**variables)


def template_names() -> list[str]:
    return sorted(p.name for p in resources.files("prompts").iterdir() if p.name.endswith(".j2"))
