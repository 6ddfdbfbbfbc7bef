"""A soup of LoRA adapters (`adapter_soup`): its merge is the weighted sum of its ingredients'
merges, computed here by hand, and ingredients that do not sum are refused with what differs."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest
import torch
from safetensors.torch import save_file

from dialogue._errors import ModelError
from dialogue.model._adapters import _read_adapter, merge_adapter
from dialogue.model.adapter_soup import Ingredient, main, parse_ingredient, write_soup

SCALE = 2.0
STEM = "base_model.model.model.layers.0"
SHAPES = {"self_attn.q_proj": (16, 16), "mlp.down_proj": (16, 32)}


def _adapter(folder: Path, seed: int, rank: int = 2, **manifest_fields: object) -> Path:
    """An adapter folder for the tiny module below, its A/B drawn from `seed`, in bfloat16 as
    the training loop writes them."""
    generator = torch.Generator().manual_seed(seed)
    tensors = {}
    for module, (out_features, in_features) in SHAPES.items():
        a = torch.randn(rank, in_features, generator=generator)
        b = torch.randn(out_features, rank, generator=generator)
        tensors[f"{STEM}.{module}.lora_A.weight"] = a.to(torch.bfloat16)
        tensors[f"{STEM}.{module}.lora_B.weight"] = b.to(torch.bfloat16)
    return _write(folder, tensors, rank=rank, seed=seed, **manifest_fields)


def _write(
    folder: Path, tensors: dict[str, torch.Tensor], rank: int = 2, seed: int = 0, **fields: object
) -> Path:
    """`tensors` saved as an adapter folder whose manifest matches the file."""
    folder.mkdir(parents=True)
    save_file(tensors, str(folder / "adapter.safetensors"))
    manifest = {
        "base_weights_sha256": "base",
        "prompt_sha256": "prompts",
        "hyperparameters": {"rank": rank, "alpha": SCALE * rank, "scale": SCALE},
        "command": f"clarify train-adapter --seed {seed}",
        "adapter_file": "adapter.safetensors",
        "adapter_sha256": hashlib.sha256((folder / "adapter.safetensors").read_bytes()).hexdigest(),
    } | fields
    (folder / "manifest.json").write_text(json.dumps(manifest))
    return folder


class _Named(torch.nn.Module):
    """A module holding the two linears at the paths an adapter's keys name."""

    def __init__(self) -> None:
        super().__init__()
        torch.manual_seed(0)
        layer = torch.nn.Module()
        layer.self_attn = torch.nn.Module()
        layer.self_attn.q_proj = torch.nn.Linear(16, 16, bias=False)
        layer.mlp = torch.nn.Module()
        layer.mlp.down_proj = torch.nn.Linear(32, 16, bias=False)
        self.model = torch.nn.Module()
        self.model.layers = torch.nn.ModuleList([layer])


def _weights(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {
        name: m.weight.detach().clone()
        for name, m in module.named_modules()
        if isinstance(m, torch.nn.Linear)
    }


def _delta(folder: Path, module: str) -> torch.Tensor:
    """scale * B @ A of one module, by hand from the file."""
    from safetensors.torch import load_file

    t = load_file(str(folder / "adapter.safetensors"))
    key = f"{STEM}.{module}"
    return SCALE * t[f"{key}.lora_B.weight"].float() @ t[f"{key}.lora_A.weight"].float()


def test_a_soup_merges_to_the_weighted_sum_of_its_ingredients(tmp_path: Path):
    one = _adapter(tmp_path / "one", seed=1)
    two = _adapter(tmp_path / "two", seed=2, rank=3)
    soup = tmp_path / "soup"
    manifest = write_soup(soup, [Ingredient(0.25, one), Ingredient(0.75, two)], "cmd")
    assert manifest["hyperparameters"]["rank"] == 5
    assert manifest["hyperparameters"]["scale"] == SCALE
    assert manifest["hyperparameters"]["alpha"] == SCALE * 5
    assert [p["rank"] for p in manifest["soup"]] == [2, 3]
    assert [p["weight"] for p in manifest["soup"]] == [0.25, 0.75]
    assert _read_adapter(soup).scale == SCALE  # the file matches the manifest it wrote
    base = _Named()
    before = _weights(base)
    merge_adapter(base, soup)
    after = _weights(base)
    for module in SHAPES:
        name = f"model.layers.0.{module}"
        expected = before[name] + 0.25 * _delta(one, module) + 0.75 * _delta(two, module)
        assert torch.allclose(after[name], expected, atol=1e-5), module
        assert not torch.allclose(after[name], before[name] + _delta(one, module), atol=1e-3)


def test_a_soup_of_one_adapter_with_itself_merges_as_the_adapter(tmp_path: Path):
    one = _adapter(tmp_path / "one", seed=1)
    write_soup(tmp_path / "soup", [Ingredient(0.5, one), Ingredient(0.5, one)], "cmd")
    alone, souped = _Named(), _Named()
    merge_adapter(alone, one)
    merge_adapter(souped, tmp_path / "soup")
    for name, weight in _weights(alone).items():
        assert torch.allclose(_weights(souped)[name], weight, atol=1e-6), name


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("base_weights_sha256", "other", "base_weights_sha256 differ: .*'base'.*'other'"),
        ("prompt_sha256", "other", "prompt_sha256 differ"),
        ("check_form", "name-value", "check_form differ: .*'name'.*'name-value'"),
        ("hyperparameters", {"rank": 2, "alpha": 2.0, "scale": 1.0}, "scales differ"),
    ],
)
def test_ingredients_that_differ_are_refused(tmp_path: Path, field, value, message):
    one = _adapter(tmp_path / "one", seed=1)
    two = _adapter(tmp_path / "two", seed=2, **{field: value})
    with pytest.raises(ModelError, match=message):
        write_soup(tmp_path / "soup", [Ingredient(0.5, one), Ingredient(0.5, two)], "cmd")
    assert not (tmp_path / "soup").exists()


def test_a_missing_check_form_is_the_name_form(tmp_path: Path):
    one = _adapter(tmp_path / "one", seed=1)
    two = _adapter(tmp_path / "two", seed=2, check_form="name")
    manifest = write_soup(tmp_path / "soup", [Ingredient(0.5, one), Ingredient(0.5, two)], "c")
    assert "check_form" not in manifest  # as the first's: read as "name"


def _reshaped(folder: Path, key: str, shape: tuple[int, int]) -> Path:
    """The seed-2 adapter with the matrix `key` of another shape."""
    from safetensors.torch import load_file

    _adapter(folder.with_name(folder.name + "-source"), seed=2)
    tensors = load_file(str(folder.with_name(folder.name + "-source") / "adapter.safetensors"))
    tensors[key] = torch.ones(shape, dtype=torch.bfloat16)
    return _write(folder, tensors)


@pytest.mark.parametrize(
    ("key", "shape", "message"),
    [
        # q_proj's A over 17 inputs: it cannot stack on the first's 16.
        ("self_attn.q_proj.lora_A.weight", (2, 17), "A matrices' shapes do not stack"),
        # q_proj's B with 15 outputs: it cannot sit beside the first's 16.
        ("self_attn.q_proj.lora_B.weight", (15, 2), "B matrices' shapes do not stack"),
        # an A of rank 3 beside its B of rank 2: the columns would pair with the wrong rows.
        ("self_attn.q_proj.lora_A.weight", (3, 16), "its matrices disagree on the rank"),
    ],
)
def test_ingredients_whose_shapes_do_not_sum_are_refused(tmp_path: Path, key, shape, message):
    one = _adapter(tmp_path / "one", seed=1)
    two = _reshaped(tmp_path / "two", f"{STEM}.{key}", shape)
    with pytest.raises(ModelError, match=message):
        write_soup(tmp_path / "soup", [Ingredient(0.5, one), Ingredient(0.5, two)], "cmd")


def test_ingredients_over_other_modules_are_refused(tmp_path: Path):
    one = _adapter(tmp_path / "one", seed=1)
    other = _write(
        tmp_path / "other", {f"{STEM}.self_attn.q_proj.lora_A.weight": torch.ones(2, 16)}
    )
    with pytest.raises(ModelError, match=f"{other} touches other modules than {one}"):
        write_soup(tmp_path / "soup", [Ingredient(0.5, one), Ingredient(0.5, other)], "cmd")


def test_a_matrix_that_is_not_lora_is_refused(tmp_path: Path):
    odd = _write(tmp_path / "odd", {f"{STEM}.self_attn.q_proj.weight": torch.ones(16, 16)})
    with pytest.raises(ModelError, match="is not a LoRA A or B matrix"):
        write_soup(tmp_path / "soup", [Ingredient(0.5, odd), Ingredient(0.5, odd)], "cmd")


def test_an_output_folder_that_would_overwrite_is_refused(tmp_path: Path):
    one = _adapter(tmp_path / "one", seed=1)
    two = _adapter(tmp_path / "two", seed=2)
    shipped = (one / "adapter.safetensors").read_bytes()
    with pytest.raises(ModelError, match=f"--out {one} is the ingredient {one}"):
        write_soup(one, [Ingredient(0.5, one), Ingredient(0.5, two)], "cmd")
    assert (one / "adapter.safetensors").read_bytes() == shipped
    used = tmp_path / "used"
    used.mkdir()
    (used / "notes.txt").write_text("kept")
    with pytest.raises(ModelError, match=f"--out {used} exists and is not an empty folder"):
        write_soup(used, [Ingredient(0.5, one), Ingredient(0.5, two)], "cmd")
    assert sorted(p.name for p in used.iterdir()) == ["notes.txt"]
    (tmp_path / "empty").mkdir()
    write_soup(tmp_path / "empty", [Ingredient(0.5, one), Ingredient(0.5, two)], "cmd")
    assert (tmp_path / "empty" / "adapter.safetensors").is_file()


def test_an_ingredient_whose_file_does_not_match_its_manifest_is_refused(tmp_path: Path):
    one = _adapter(tmp_path / "one", seed=1)
    two = _adapter(tmp_path / "two", seed=2)
    save_file({"x.lora_A.weight": torch.ones(1, 1)}, str(two / "adapter.safetensors"))
    with pytest.raises(ModelError, match="its manifest records"):
        write_soup(tmp_path / "soup", [Ingredient(0.5, one), Ingredient(0.5, two)], "cmd")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("runs/a", "write it as WEIGHT:FOLDER"),
        ("0.5:", "write it as WEIGHT:FOLDER"),
        ("half:runs/a", "weight 'half' is not a number"),
        ("0:runs/a", "weight 0.0 must be finite and not zero"),
        ("nan:runs/a", "weight nan must be finite"),
        ("inf:runs/a", "weight inf must be finite"),
    ],
)
def test_a_bad_ingredient_is_named(text, message):
    with pytest.raises(ModelError, match=message):
        parse_ingredient(text)


def test_the_command_writes_a_soup_and_names_a_bad_ingredient(tmp_path: Path, capsys):
    one = _adapter(tmp_path / "one", seed=1)
    two = _adapter(tmp_path / "two", seed=2)
    out = tmp_path / "soup"
    assert main(["--out", str(out), f"0.5:{one}", f"0.5:{two}"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["command"].endswith(f"--out {out} 0.5:{one} 0.5:{two}")
    assert "rank 4" in capsys.readouterr().out
    assert main(["--out", str(tmp_path / "x"), f"0.5:{one}"]) == 2
    assert "at least two ingredients, not 1" in capsys.readouterr().err
    assert main(["--out", str(tmp_path / "x"), f"half:{one}", f"0.5:{two}"]) == 2
    assert "weight 'half'" in capsys.readouterr().err
