"""A weighted sum of LoRA adapters trained from the same base, as one adapter (a "weight soup").

Merged, an adapter adds `s * B @ A` to each weight it touches (`merge_adapter`). Adapters that
share the scale `s` sum exactly as one adapter of their ranks added up:

    s * sum_i w_i B_i A_i  =  s * [w_1 B_1, ..., w_n B_n] @ [A_1; ...; A_n]

so the soup stacks the A matrices and scales each B by its weight. Nothing is approximated: the
soup is written in float32 (the ingredients' bfloat16 values widen exactly) and its merge is the
weighted sum of the ingredients' merges up to float rounding. Served merged, a soup costs
nothing at inference; only its file grows with the summed rank. The ingredients must share the
base weights, the scale, the prompts they were trained on (`prompt_sha256`) and the check form,
and touch the same modules with the same shapes.

    python -m dialogue.model.adapter_soup --out runs/soup 0.5:dialogue/adapters/parser-lora \
        0.5:runs/parser-lora-v14
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dialogue._errors import ModelError
from dialogue.model._adapters import ADAPTER_FILE, MANIFEST_FILE, _read_adapter

# What every ingredient must agree on, read from its manifest. A parser adapter from before check
# forms were recorded has no "check_form" and was trained on the "name" form
# (`_items.adapter_check_form`); the phrasing adapter has none, so all of its soups agree.
SHARED_FIELDS = ("base_weights_sha256", "prompt_sha256", "check_form")
FIELD_DEFAULTS = {"check_form": "name"}


@dataclass(frozen=True, slots=True)
class Ingredient:
    """One adapter folder and the weight its merged delta enters the soup with."""

    weight: float
    folder: Path


def parse_ingredient(text: str) -> Ingredient:
    """`WEIGHT:FOLDER` as an ingredient, or `ModelError` naming what is wrong with it."""
    weight_text, sep, folder = text.partition(":")
    if not sep or not folder:
        raise ModelError(f"ingredient {text!r}: write it as WEIGHT:FOLDER, such as 0.5:runs/a")
    try:
        weight = float(weight_text)
    except ValueError:
        raise ModelError(f"ingredient {text!r}: weight {weight_text!r} is not a number") from None
    if not math.isfinite(weight) or weight == 0.0:
        raise ModelError(f"ingredient {text!r}: weight {weight} must be finite and not zero")
    return Ingredient(weight, Path(folder))


def soup_tensors(parts: Sequence[tuple[float, dict[str, Any]]]) -> dict[str, Any]:
    """The soup's LoRA tensors (float32) from (weight, tensors) pairs: A stacked, B scaled and
    placed side by side, module by module. `ModelError` if the ingredients do not touch the
    same modules with the same shapes."""
    import torch

    if len(parts) < 2:
        raise ModelError(f"a soup needs at least two ingredients, not {len(parts)}")
    keys = sorted(parts[0][1])
    for i, (_, tensors) in enumerate(parts[1:], start=2):
        if sorted(tensors) != keys:
            missing = sorted(set(keys) ^ set(tensors))
            raise ModelError(f"ingredient {i} touches other modules than the first: {missing[:3]}")
    soup: dict[str, Any] = {}
    for key in keys:
        shapes = [tuple(tensors[key].shape) for _, tensors in parts]
        if key.endswith(".lora_A.weight"):
            if len({shape[1:] for shape in shapes}) != 1:
                raise ModelError(f"{key}: the ingredients' A matrices have shapes {shapes}")
            soup[key] = torch.cat([t[key].float() for _, t in parts], dim=0).contiguous()
        elif key.endswith(".lora_B.weight"):
            if len({shape[:1] for shape in shapes}) != 1:
                raise ModelError(f"{key}: the ingredients' B matrices have shapes {shapes}")
            soup[key] = torch.cat([w * t[key].float() for w, t in parts], dim=1).contiguous()
        else:
            raise ModelError(f"{key}: not a LoRA A or B matrix")
    return soup


def write_soup(out: Path, ingredients: Sequence[Ingredient], command: str) -> dict[str, Any]:
    """Write the soup of `ingredients` to `out` (its adapter file and manifest); returns the
    manifest. Each ingredient's file must match its manifest."""
    from safetensors.torch import load as load_tensors
    from safetensors.torch import save_file

    manifests, parts, scales = [], [], set()
    for ingredient in ingredients:
        _, data, scale, _ = _read_adapter(ingredient.folder)
        manifests.append(json.loads((ingredient.folder / MANIFEST_FILE).read_text("utf-8")))
        parts.append((ingredient.weight, load_tensors(data)))
        scales.add(scale)
    if len(scales) != 1:
        raise ModelError(f"the ingredients' LoRA scales differ: {sorted(scales)}")
    for field in SHARED_FIELDS:
        values = [m.get(field, FIELD_DEFAULTS.get(field)) for m in manifests]
        if len(set(values)) != 1:
            raise ModelError(f"the ingredients' {field} differ: {values}")
    tensors = soup_tensors(parts)
    out.mkdir(parents=True, exist_ok=True)
    path = out / ADAPTER_FILE
    save_file(tensors, str(path))
    data = path.read_bytes()
    scale = scales.pop()
    first = manifests[0]
    rank = sum(int(m["hyperparameters"]["rank"]) for m in manifests)
    manifest: dict[str, Any] = {
        field: first[field] for field in SHARED_FIELDS if first.get(field) is not None
    }
    manifest |= {
        "hyperparameters": dict(
            first["hyperparameters"], rank=rank, alpha=scale * rank, dtype="float32"
        ),
        "soup": [
            {
                "weight": ingredient.weight,
                "folder": str(ingredient.folder),
                "adapter_sha256": m["adapter_sha256"],
                "command": m.get("command"),
            }
            for ingredient, m in zip(ingredients, manifests, strict=True)
        ],
        "command": command,
        "adapter_file": ADAPTER_FILE,
        "adapter_sha256": hashlib.sha256(data).hexdigest(),
        "adapter_bytes": len(data),
    }
    (out / MANIFEST_FILE).write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
    return manifest


def main(argv: list[str] | None = None) -> int:
    args_given = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(prog="python -m dialogue.model.adapter_soup", description=__doc__)
    ap.add_argument("--out", type=Path, required=True, help="the soup's adapter folder")
    ap.add_argument("ingredients", nargs="+", help="WEIGHT:FOLDER, two or more")
    args = ap.parse_args(args_given)
    try:
        ingredients = [parse_ingredient(text) for text in args.ingredients]
        manifest = write_soup(
            args.out, ingredients, "python -m dialogue.model.adapter_soup " + " ".join(args_given)
        )
    except ModelError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(
        f"{args.out}: rank {manifest['hyperparameters']['rank']}, "
        f"{manifest['adapter_bytes']:,} bytes, sha256 {manifest['adapter_sha256'][:12]}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
