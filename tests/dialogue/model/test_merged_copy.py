"""Saved merges of an adapter into the weights (`merged_copy`), on a tiny Llama built here."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file
from transformers import AutoModelForCausalLM, LlamaConfig, LlamaForCausalLM

from dialogue._errors import ModelError
from dialogue.model._adapters import merge_adapter, merged_copy

SCALE = 2.0
RANK = 2


@pytest.fixture
def tiny(tmp_path: Path) -> Path:
    config = LlamaConfig(
        vocab_size=64,
        hidden_size=16,
        intermediate_size=32,
        num_hidden_layers=1,
        num_attention_heads=2,
        num_key_value_heads=2,
        tie_word_embeddings=True,
    )
    torch.manual_seed(0)
    folder = tmp_path / "weights"
    LlamaForCausalLM(config).save_pretrained(folder)
    return folder


def _adapter(folder: Path, seed: int) -> Path:
    """A LoRA adapter for the tiny model's q_proj and down_proj, with its manifest."""
    generator = torch.Generator().manual_seed(seed)
    shapes = {"self_attn.q_proj": (16, 16), "mlp.down_proj": (16, 32)}
    tensors = {}
    for module, (out_features, in_features) in shapes.items():
        stem = f"base_model.model.model.layers.0.{module}"
        tensors[f"{stem}.lora_A.weight"] = torch.randn(RANK, in_features, generator=generator)
        tensors[f"{stem}.lora_B.weight"] = torch.randn(out_features, RANK, generator=generator)
    folder.mkdir(parents=True)
    save_file(tensors, str(folder / "adapter.safetensors"))
    digest = hashlib.sha256((folder / "adapter.safetensors").read_bytes()).hexdigest()
    manifest = {
        "adapter_file": "adapter.safetensors",
        "adapter_sha256": digest,
        "hyperparameters": {"scale": SCALE},
    }
    (folder / "manifest.json").write_text(json.dumps(manifest))
    return folder


def _read(folder: Path) -> torch.nn.Module:
    return AutoModelForCausalLM.from_pretrained(folder, local_files_only=True).eval()


def test_a_saved_merge_is_the_in_memory_merge_and_is_made_once(tiny: Path, tmp_path: Path):
    adapter = _adapter(tmp_path / "lora", seed=1)
    loads: list[Path] = []

    def counting(folder: Path) -> torch.nn.Module:
        loads.append(folder)
        return _read(folder)

    saved = merged_copy(tiny, adapter, counting)
    assert loads == [tiny] and saved.parent == tiny / "merged"
    in_memory = _read(tiny)
    merge_adapter(in_memory, adapter)
    from_disk = _read(saved)
    for (name, a), (_, b) in zip(
        in_memory.state_dict().items(), from_disk.state_dict().items(), strict=True
    ):
        assert torch.equal(a, b), name
    # By hand for one module: W + scale * B @ A.
    base = _read(tiny).model.layers[0].self_attn.q_proj.weight
    lora = load_file(str(adapter / "adapter.safetensors"))
    stem = "base_model.model.model.layers.0.self_attn.q_proj"
    expected = base + SCALE * lora[f"{stem}.lora_B.weight"] @ lora[f"{stem}.lora_A.weight"]
    assert torch.allclose(from_disk.model.layers[0].self_attn.q_proj.weight, expected, atol=1e-6)
    # Asked again: the saved copy, with nothing loaded or merged.
    assert merged_copy(tiny, adapter, counting) == saved and loads == [tiny]


def test_each_adapter_has_its_own_saved_merge(tiny: Path, tmp_path: Path):
    first = merged_copy(tiny, _adapter(tmp_path / "one", seed=1), _read)
    second = merged_copy(tiny, _adapter(tmp_path / "two", seed=2), _read)
    assert first != second
    a = _read(first).model.layers[0].mlp.down_proj.weight
    b = _read(second).model.layers[0].mlp.down_proj.weight
    assert not torch.equal(a, b)


def test_an_adapter_that_does_not_match_its_manifest_is_refused(tiny: Path, tmp_path: Path):
    adapter = _adapter(tmp_path / "lora", seed=1)
    merged_copy(tiny, adapter, _read)
    tensors = {"base_model.model.model.layers.0.self_attn.q_proj.lora_A.weight": torch.ones(2, 16)}
    save_file(tensors, str(adapter / "adapter.safetensors"))  # changed after its manifest
    with pytest.raises(ModelError, match="its manifest records"):
        merged_copy(tiny, adapter, _read)


def test_only_the_most_recently_used_merges_are_kept(tiny: Path, tmp_path: Path):
    import os

    from dialogue.model import _adapters

    keep = _adapters.KEPT_MERGES
    adapters = [_adapter(tmp_path / f"lora{i}", seed=i) for i in range(keep + 1)]
    saved = []
    for i, adapter in enumerate(adapters[:keep]):
        saved.append(merged_copy(tiny, adapter, _read))
        os.utime(saved[-1], (1_000_000 + i, 1_000_000 + i))  # used one after another
    loads: list[Path] = []

    def counting(folder: Path) -> torch.nn.Module:
        loads.append(folder)
        return _read(folder)

    # Using the first again reads its saved copy and makes it the most recently used ...
    assert merged_copy(tiny, adapters[0], counting) == saved[0] and loads == []
    # ... so one more merge removes the second, now the least recently used.
    merged_copy(tiny, adapters[keep], counting)
    kept = {p.name for p in (tiny / "merged").iterdir()}
    assert len(kept) == keep and saved[0].name in kept and saved[1].name not in kept
