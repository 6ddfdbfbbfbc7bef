"""The shipped LoRA adapters' folders, and merging an adapter into loaded weights."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from dialogue._errors import ModelError

logger = logging.getLogger(__name__)


def parser_adapter_dir() -> Path:
    """The shipped parser adapter's folder (`dialogue/adapters/parser-lora`)."""
    return Path(__file__).resolve().parents[1] / "adapters" / "parser-lora"


def phrasing_adapter_dir() -> Path:
    """The shipped phrasing adapter's folder (`dialogue/adapters/phrasing-lora`)."""
    return Path(__file__).resolve().parents[1] / "adapters" / "phrasing-lora"


def merge_adapter(hf_model: Any, directory: Path) -> None:
    """Merge a LoRA adapter into `hf_model` in place: W += (alpha / r) * B @ A per module.

    The adapter file must match the sha256 its manifest records. The sum is formed in float32 and
    rounded once to the weight's dtype (the same as merging in float32, then casting).
    """
    import hashlib
    import json

    import torch
    from safetensors.torch import load_file

    manifest_path = directory / "manifest.json"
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
    tensors = load_file(str(path))
    modules = dict(hf_model.named_modules())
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
