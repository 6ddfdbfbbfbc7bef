"""Reading the converted weights: a bfloat16 copy made once, and a model from a saved folder, with
the cyclic collector paused while the objects of a load arrive."""

from __future__ import annotations

import contextlib
import gc
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dialogue._errors import ModelError
from dialogue.model._precision import Precision

if TYPE_CHECKING:
    from dialogue.model._llama import LlamaForCausalLM


def saved_once(target: Path, build: Callable[[], Any]) -> Path:
    """`target`, a saved model folder: built by `build` and written atomically (a staging folder
    renamed into place) the first time it is asked for, read as it is after that. Two processes
    that race both build it; the first rename wins and the other's copy is dropped."""
    if (target / "model.safetensors").is_file():
        return target
    model = build()
    target.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{target.name}-", dir=target.parent))
    try:
        model.save_pretrained(staging)
        try:
            staging.rename(target)
        except OSError:
            if not (target / "model.safetensors").is_file():
                raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return target


def _bfloat16_copy(directory: Path) -> Path:
    """A bfloat16 copy of the converted weights beside them (half the bytes to read at start-up),
    written once, the first time bfloat16 is asked for."""
    return saved_once(directory / "bfloat16", lambda: read_weights(directory, "bfloat16"))


@contextlib.contextmanager
def collector_paused() -> Iterator[None]:
    """Importing torch and building the model allocate some 700,000 objects
    that live as long as the process; the cyclic collector would scan them again and again as
    they arrive (measured: 0.6 s of a 4 s load). It is paused meanwhile, then restored."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def weights_dir_for(directory: Path, dtype: Precision) -> Path:
    """The folder of the converted weights in `dtype` (a bfloat16 copy is made once)."""
    try:
        return _bfloat16_copy(directory) if dtype == "bfloat16" else directory
    except (OSError, ValueError) as exc:
        raise ModelError(f"could not make a bfloat16 copy in {directory}: {exc}") from exc


def read_weights(folder: Path, dtype: Precision) -> LlamaForCausalLM:
    """The model saved in `folder`, in evaluation mode, run by torch alone (`_llama`)."""
    import torch

    from dialogue.model._llama import read_llama

    return read_llama(folder, getattr(torch, dtype))
