"""The torch-only forward (`_llama`) against transformers' on a tiny random Llama, and what it
refuses to read: no GGUF file needed, so these run where the real weights are absent."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file

from dialogue._errors import ModelError
from dialogue.model._kv_cache import KvCache, cache_over
from dialogue.model._llama import LlamaShape, PackedLinear, read_llama
from tests.dialogue.model.llama_pair import cached_padded_batch, one_position_at_a_time

TINY = {
    "vocab_size": 97,
    "hidden_size": 32,
    "intermediate_size": 64,
    "num_hidden_layers": 2,
    "num_attention_heads": 4,
    "num_key_value_heads": 2,  # grouped-query attention, as in SmolLM2
    "rms_norm_eps": 1e-5,
    "rope_theta": 10_000.0,
    "tie_word_embeddings": True,
    "pad_token_id": 2,
}


@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny random Llama saved by transformers (config.json, model.safetensors)."""
    from transformers import LlamaConfig, LlamaForCausalLM

    torch.manual_seed(0)
    model = LlamaForCausalLM(LlamaConfig(**TINY))
    with torch.no_grad():  # norms away from 1, so that a missed norm weight shows
        for name, param in model.named_parameters():
            if "norm" in name:
                param.uniform_(0.5, 1.5)
    folder = tmp_path_factory.mktemp("tiny")
    model.save_pretrained(folder)
    return folder


@pytest.fixture(scope="module")
def pair(saved: Path):
    from transformers import AutoModelForCausalLM

    theirs = AutoModelForCausalLM.from_pretrained(saved, local_files_only=True, dtype=torch.float32)
    return read_llama(saved, torch.float32), theirs.eval()


def test_logits_match_transformers(pair):
    ours, theirs = pair
    ids = torch.randint(0, TINY["vocab_size"], (3, 11), generator=torch.Generator().manual_seed(1))
    with torch.inference_mode():
        expected = theirs(input_ids=ids).logits
        got = ours(ids).logits
    assert got.shape == expected.shape == (3, 11, TINY["vocab_size"])
    assert (got - expected).abs().max().item() < 1e-5


def test_a_cached_and_right_padded_batch_matches_transformers(pair):
    ours, theirs = pair
    rows = [[4, 9, 12], [70], [3, 3, 50, 51, 52]]
    got, expected, our_cache, their_cache = cached_padded_batch(
        ours, theirs, [5, 17, 33, 8, 61], rows, pad=TINY["pad_token_id"]
    )
    for b, row in enumerate(rows):
        assert (got[b, : len(row)] - expected[b, : len(row)]).abs().max().item() < 1e-5
    assert our_cache.seq_length() == their_cache.get_seq_length() == 5 + 5


def test_one_position_at_a_time_is_the_whole_pass(pair):
    ours, _ = pair
    whole, stepped, _ = one_position_at_a_time(ours, [7, 1, 88, 40, 2, 19])
    assert (stepped - whole).abs().max().item() < 1e-5


def test_a_left_padded_row_is_refused(pair):
    ours, _ = pair
    mask = torch.tensor([[0, 1, 1]])
    with pytest.raises(ModelError, match="right padding"):
        ours.model(input_ids=torch.tensor([[2, 5, 6]]), attention_mask=mask)


def test_the_head_is_the_embedding(pair):
    ours, _ = pair
    assert ours.lm_head.weight is ours.model.embed_tokens.weight


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"tie_word_embeddings": False}, "tie_word_embeddings=False"),
        ({"tie_word_embeddings": None}, "tie_word_embeddings=None"),
        ({"hidden_act": "gelu"}, "hidden_act='gelu'"),
        ({"num_key_value_heads": 0}, "num_key_value_heads=0"),
        ({"num_attention_heads": 0}, "num_attention_heads=0"),
        ({"hidden_size": "32"}, "hidden_size='32'"),
        ({"num_key_value_heads": 3}, "4 attention heads do not share 3"),
        ({"rope_parameters": "default"}, "rope_parameters='default'"),
        ({"rope_parameters": {"rope_type": "yarn", "rope_theta": 1.0}}, "rope_type='yarn'"),
        ({"rope_scaling": {"factor": 2.0}}, "rope_scaling=\\{'factor': 2.0\\}"),
    ],
)
def test_a_config_the_forward_does_not_implement_is_refused(change: dict, message: str):
    config = {"model_type": "llama", **TINY, **change}
    with pytest.raises(ModelError, match=message):
        LlamaShape.from_config(config)


def _copy(saved: Path, tmp_path: Path, config: dict | None = None, tensors: dict | None = None):
    folder = tmp_path / "copy"
    folder.mkdir()
    original = json.loads((saved / "config.json").read_text())
    (folder / "config.json").write_text(json.dumps({**original, **(config or {})}))
    save_file(tensors or load_file(saved / "model.safetensors"), folder / "model.safetensors")
    return folder


def test_an_untied_head_in_the_file_is_refused(saved: Path, tmp_path: Path):
    tensors = load_file(saved / "model.safetensors")
    tensors["lm_head.weight"] = torch.randn_like(tensors["model.embed_tokens.weight"])
    with pytest.raises(ModelError, match="lm_head.weight differs from the embedding"):
        read_llama(_copy(saved, tmp_path, tensors=tensors), torch.float32)


def test_a_weight_of_the_wrong_shape_is_named(saved: Path, tmp_path: Path):
    folder = _copy(saved, tmp_path, config={"intermediate_size": 65})
    with pytest.raises(ModelError, match=r"mlp\.\w+_proj\.weight has shape"):
        read_llama(folder, torch.float32)


def test_a_missing_weight_is_named(saved: Path, tmp_path: Path):
    tensors = load_file(saved / "model.safetensors")
    del tensors["model.norm.weight"]
    with pytest.raises(ModelError, match="missing \\['model.norm.weight'\\]"):
        read_llama(_copy(saved, tmp_path, tensors=tensors), torch.float32)


def test_a_bfloat16_layer_is_not_packed_and_says_why():
    layer = torch.nn.Linear(8, 8, bias=False).to(torch.bfloat16)
    with pytest.raises(ModelError, match="got bfloat16 without a bias"):
        PackedLinear(layer)


def _cache(length: int, batch: int = 2) -> KvCache:
    keys = torch.arange(batch * length, dtype=torch.float32).reshape(batch, 1, length, 1)
    return KvCache([(keys, keys.clone())])


def test_crop_drops_the_last_positions_and_refuses_more_than_it_has():
    cache = _cache(5)
    cache.crop(2)
    assert cache.seq_length() == 3
    assert cache.layers[0][0][0, 0, :, 0].tolist() == [0.0, 1.0, 2.0]
    for bad in (-1, 4):
        with pytest.raises(ValueError, match=f"cannot drop {bad} of 3"):
            cache.crop(bad)
    cache.crop(3)
    assert cache.seq_length() == 0


def test_repeat_and_select_batch_rows():
    cache = _cache(2)
    cache.repeat_batch(2)
    assert cache.layers[0][0][:, 0, 0, 0].tolist() == [0.0, 0.0, 2.0, 2.0]
    cache.select_batch(torch.tensor([3, 0]))
    assert cache.layers[0][0][:, 0, 0, 0].tolist() == [2.0, 0.0]
    with pytest.raises(ValueError, match="repeat the batch 0 times"):
        cache.repeat_batch(0)


def test_a_cache_over_more_positions_than_stored_is_refused():
    layers = _cache(4).layers
    assert cache_over(layers, 3).seq_length() == 3
    assert cache_over(layers, 0).seq_length() == 0
    with pytest.raises(ValueError, match="over 5 of 4 positions"):
        cache_over(layers, 5)
