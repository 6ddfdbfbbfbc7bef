"""The shipped LoRA adapters' folders, and merging an adapter into loaded weights."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dialogue._errors import ModelError
from dialogue.model._loading import saved_once

logger = logging.getLogger(__name__)

# An adapter's folder: the LoRA weights and the manifest that records how they were made.
ADAPTER_FILE = "adapter.safetensors"
MANIFEST_FILE = "manifest.json"


def parser_adapter_dir() -> Path:
    """The shipped parser adapter's folder (`dialogue/adapters/parser-lora`)."""
    return Path(__file__).resolve().parents[1] / "adapters" / "parser-lora"


def phrasing_adapter_dir() -> Path:
    """The shipped phrasing adapter's folder (`dialogue/adapters/phrasing-lora`)."""
    return Path(__file__).resolve().parents[1] / "adapters" / "phrasing-lora"


@dataclass(frozen=True, slots=True)
class AdapterFile:
    """An adapter folder as read and checked: its file, the file's bytes and sha256, the LoRA
    scale, and the manifest they were checked against."""

    path: Path
    data: bytes
    scale: float
    sha256: str
    manifest: dict[str, Any]


def _read_adapter(directory: Path) -> AdapterFile:
    """The adapter in `directory`, once its file matches the sha256 its manifest records."""
    import hashlib
    import json

    manifest_path = directory / MANIFEST_FILE
    try:
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
        path = directory / str(manifest["adapter_file"])
        data = path.read_bytes()
        scale = float(manifest["hyperparameters"]["scale"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ModelError(f"could not read the adapter in {directory}: {exc}") from exc
    digest = hashlib.sha256(data).hexdigest()
    if digest != manifest.get("adapter_sha256"):
        raise ModelError(
            f"adapter {path} has sha256 {digest}, its manifest records "
            f"{manifest.get('adapter_sha256')!r}"
        )
    return AdapterFile(path, data, scale, digest, manifest)


def merged_copy(weights_dir: Path, adapter: Path, load: Callable[[Path], Any]) -> Path:
    """A saved copy of the weights in `weights_dir` with `adapter` merged, beside them in
    `merged/<adapter sha256>`, written once, atomically, the first time it is asked for.

    The service loads its two merged models from these copies instead of copying the weights
    in memory and merging both adapters at every start. The name is the adapter file's own
    hash, checked against its manifest on every call, so a changed adapter never meets a stale
    merge; `weights_dir` is itself named by the base weights' hash (`weights.ensure_converted`).
    `load` reads a model from a folder (`_loading.read_weights` with the caller's dtype).
    """
    digest = _read_adapter(adapter).sha256

    def build() -> Any:
        model = load(weights_dir)
        merge_adapter(model, adapter)
        return model

    target = saved_once(weights_dir / "merged" / digest, build)
    target.touch()  # its last use, which decides what `_prune_merges` keeps
    _prune_merges(target.parent, keep=KEPT_MERGES)
    logger.info("weights with %s merged: %s", adapter.name, target)
    return target


# Saved merges kept: the service's two adapters, and two more for the adapters of a previous
# version or another checkout sharing the cache. Each is a full copy of the weights (270 MB).
KEPT_MERGES = 4


def _prune_merges(folder: Path, keep: int) -> None:
    """Delete all but the `keep` most recently used saved merges in `folder`. A process that
    still reads a deleted one keeps its open, memory-mapped file."""
    import shutil

    merges = [p for p in folder.iterdir() if p.is_dir() and not p.name.startswith(".")]
    merges.sort(key=lambda p: p.stat().st_mtime, reverse=True)
    for stale in merges[keep:]:
        shutil.rmtree(stale, ignore_errors=True)
        logger.info("removed the saved merge %s (not used lately)", stale)


def merge_adapter(module: Any, directory: Path) -> None:
    """Merge a LoRA adapter into `module` in place: W += (alpha / r) * B @ A per module.

    The adapter file must match the sha256 its manifest records. The sum is formed in float32 and
    rounded once to the weight's dtype (the same as merging in float32, then casting).
    """
    import torch
    from safetensors.torch import load as load_tensors

    adapter = _read_adapter(directory)
    path, data, scale = adapter.path, adapter.data, adapter.scale
    if getattr(module, "packed", False):
        raise ModelError(
            f"cannot merge {path} into a model whose layers are packed (no plain weights to add "
            "to): merge before `pack_linears`"
        )
    tensors = load_tensors(data)
    modules = dict(module.named_modules())
    merged = 0
    with torch.no_grad():
        for key, a in tensors.items():
            if not key.endswith(".lora_A.weight"):
                continue
            stem = key[: -len(".lora_A.weight")]
            b = tensors.get(stem + ".lora_B.weight")
            name = stem.removeprefix("base_model.model.")
            module = modules.get(name)
            if b is None or module is None or not hasattr(module, "weight"):
                raise ModelError(f"adapter {path}: {key!r} fits no module of the model")
            weight = module.weight
            delta = scale * (b.float() @ a.float())
            if delta.shape != weight.shape:
                raise ModelError(
                    f"adapter {path}: {key!r} has shape {tuple(delta.shape)}, the module "
                    f"{tuple(weight.shape)}"
                )
            # New storage, not a write into the old: the loaded weights are memory-mapped from
            # the cache file, and writing into them page by page took 1.7 s, against 0.25 s.
            weight.data = (weight.float() + delta).to(weight.dtype)
            merged += 1
    if merged == 0:
        raise ModelError(f"adapter {path} holds no LoRA weights")
    logger.info("merged %d LoRA modules from %s", merged, path)
