"""A weighted sum of LoRA adapters trained from the same base, as one adapter (a "weight soup").

Merged, an adapter adds its delta `s * B @ A` to each weight it touches (`merge_adapter`).
Adapters that share the scale `s` sum exactly as one adapter of their ranks added up:

    s * sum_i w_i B_i A_i  =  s * [w_1 B_1, ..., w_n B_n] @ [A_1; ...; A_n]

so the soup stacks the A matrices and scales each B by its weight, and merging it gives the base
weights plus the weighted sum of the ingredients' deltas (an average when the weights sum to 1).
Nothing is approximated: the soup is written in float32 (the ingredients' bfloat16 values widen
exactly), so its merge is that sum up to float rounding. Merged, a soup costs nothing at
inference; only its file grows, with the summed rank. The ingredients must share the base
weights, the scale, the prompts they were trained on (`prompt_sha256`) and the check form, and
touch the same modules with the same shapes.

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


def soup_tensors(
    parts: Sequence[tuple[float, dict[str, Any]]], names: Sequence[str]
) -> tuple[dict[str, Any], tuple[int, ...]]:
    """The soup's LoRA tensors (float32) from (weight, tensors) pairs, and each ingredient's rank
    (read from its tensors): A stacked, B scaled and placed side by side, module by module.
    `ModelError`, naming the ingredient by its name in `names`, if the ingredients do not touch
    the same modules, if a matrix is neither A nor B, or if the shapes do not sum."""
    import torch

    if len(parts) < 2:
        raise ModelError(f"a soup needs at least two ingredients, not {len(parts)}")
    label = list(names)
    keys = sorted(parts[0][1])
    for name, (_, tensors) in zip(label[1:], parts[1:], strict=True):
        if sorted(tensors) != keys:
            only_first = sorted(set(keys) - set(tensors))[:3]
            only_this = sorted(set(tensors) - set(keys))[:3]
            raise ModelError(
                f"{name} touches other modules than {label[0]}: {label[0]} alone has "
                f"{only_first}, {name} alone has {only_this}"
            )
    for key in keys:
        if not key.endswith((".lora_A.weight", ".lora_B.weight")):
            raise ModelError(f"{label[0]}: {key!r} is not a LoRA A or B matrix")
    ranks = tuple(_rank(name, tensors) for name, (_, tensors) in zip(label, parts, strict=True))
    soup: dict[str, Any] = {}
    for key in keys:
        shapes = {name: tuple(t[key].shape) for name, (_, t) in zip(label, parts, strict=True)}
        if key.endswith(".lora_A.weight"):
            if len({shape[1:] for shape in shapes.values()}) != 1:
                raise ModelError(f"{key}: the A matrices' shapes do not stack: {shapes}")
            soup[key] = torch.cat([t[key].float() for _, t in parts], dim=0).contiguous()
        else:
            if len({shape[:1] for shape in shapes.values()}) != 1:
                raise ModelError(f"{key}: the B matrices' shapes do not stack: {shapes}")
            soup[key] = torch.cat([w * t[key].float() for w, t in parts], dim=1).contiguous()
    return soup, ranks


def _rank(name: str, tensors: dict[str, Any]) -> int:
    """The rank of one adapter: the rows of every A and the columns of every B, which must all be
    the same (else the soup would pair one ingredient's B columns with another's A rows)."""
    ranks = {
        key: int(t.shape[0] if key.endswith(".lora_A.weight") else t.shape[1])
        for key, t in tensors.items()
    }
    if len(set(ranks.values())) != 1:
        low, high = min(ranks, key=ranks.__getitem__), max(ranks, key=ranks.__getitem__)
        raise ModelError(
            f"{name}: its matrices disagree on the rank ({low!r} has {ranks[low]}, "
            f"{high!r} has {ranks[high]})"
        )
    return next(iter(ranks.values()))


def write_soup(out: Path, ingredients: Sequence[Ingredient], command: str) -> dict[str, Any]:
    """Write the soup of `ingredients` to `out`, a new or empty folder (its adapter file and
    manifest); returns the manifest. Each ingredient's file must match its manifest."""
    from safetensors.torch import load as load_tensors
    from safetensors.torch import save_file

    _check_out(out, ingredients)
    names = [str(ingredient.folder) for ingredient in ingredients]
    manifests, parts, scales = [], [], {}
    for ingredient, name in zip(ingredients, names, strict=True):
        adapter = _read_adapter(ingredient.folder)
        manifests.append(adapter.manifest)
        parts.append((ingredient.weight, load_tensors(adapter.data)))
        scales[name] = adapter.scale
    if len(set(scales.values())) != 1:
        raise ModelError(f"the ingredients' LoRA scales differ: {scales}")
    for field in SHARED_FIELDS:
        values = {
            name: m.get(field, FIELD_DEFAULTS.get(field))
            for name, m in zip(names, manifests, strict=True)
        }
        if len(set(values.values())) != 1:
            raise ModelError(f"the ingredients' {field} differ: {values}")
    tensors, ranks = soup_tensors(parts, names)
    out.mkdir(parents=True, exist_ok=True)
    path = out / ADAPTER_FILE
    save_file(tensors, str(path))
    data = path.read_bytes()
    scale = scales[names[0]]
    first = manifests[0]
    rank = sum(ranks)
    manifest: dict[str, Any] = {
        field: first[field] for field in SHARED_FIELDS if first.get(field) is not None
    }
    manifest |= {
        # Only what the soup has of its own: the training settings are each ingredient's, in
        # its command below. The file is float32, whatever precision the ingredients trained in.
        "hyperparameters": {
            "rank": rank,
            "alpha": scale * rank,
            "scale": scale,
            "target_modules": first["hyperparameters"].get("target_modules"),
            "storage_dtype": "float32",
        },
        "soup": [
            {
                "weight": ingredient.weight,
                "folder": str(ingredient.folder),
                "rank": ingredient_rank,
                "adapter_sha256": m["adapter_sha256"],
                "command": m.get("command"),
            }
            for ingredient, m, ingredient_rank in zip(ingredients, manifests, ranks, strict=True)
        ],
        "command": command,
        "adapter_file": ADAPTER_FILE,
        "adapter_sha256": hashlib.sha256(data).hexdigest(),
        "adapter_bytes": len(data),
    }
    (out / MANIFEST_FILE).write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
    return manifest


def _check_out(out: Path, ingredients: Sequence[Ingredient]) -> None:
    """Refuse an output folder that would overwrite anything: one of the ingredients (the shipped
    adapter among them), or any folder with files in it."""
    target = out.resolve()
    for ingredient in ingredients:
        if ingredient.folder.resolve() == target:
            raise ModelError(
                f"--out {out} is the ingredient {ingredient.folder}: choose a new folder"
            )
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ModelError(f"--out {out} exists and is not an empty folder: choose a new folder")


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
