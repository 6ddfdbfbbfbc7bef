"""The torch-only forward (`_llama`) and tokenizer (`_tokenizer`) against transformers' own, on
the real converted weights and a merged adapter: what serving computes is what transformers
computes, to float rounding."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from dialogue._errors import ModelError
from dialogue.model._adapters import merge_adapter, merged_copy, parser_adapter_dir
from dialogue.model._llama import LlamaShape, PackedLinear, can_pack, pack_linears, read_llama
from dialogue.model._loading import read_weights
from dialogue.model._tokenizer import read_tokenizer
from dialogue.model.seam import chatml
from dialogue.model.weights import ensure_converted
from tests.dialogue.model.llama_pair import cached_padded_batch, one_position_at_a_time

pytestmark = pytest.mark.model


FLOAT32 = torch.float32
TEXTS = [
    chatml([("system", "You read answers."), ("user", "Is the mug on the top rack?")], True),
    "The capital of France is",
    "  spaces, “quotes”, ünïcode and 😀 <|im_end|> markers",
]


@pytest.fixture(scope="module")
def converted() -> Path:
    torch.set_num_threads(1)
    return ensure_converted()


@pytest.fixture(scope="module")
def merged(converted: Path) -> Path:
    """The converted weights with the shipped parser adapter merged: the reader's copy."""
    return merged_copy(converted, parser_adapter_dir(), lambda f: read_weights(f, "float32"))


@pytest.fixture(scope="module")
def pair(merged: Path):
    """(ours, transformers') over the same saved folder, in float32."""
    from transformers import AutoModelForCausalLM

    theirs = AutoModelForCausalLM.from_pretrained(merged, local_files_only=True, dtype=FLOAT32)
    return read_llama(merged, FLOAT32), theirs.eval()


def test_the_tokenizer_is_transformers_fast_tokenizer(converted: Path):
    from transformers import PreTrainedTokenizerFast

    ours = read_tokenizer(converted)
    theirs = PreTrainedTokenizerFast.from_pretrained(converted, local_files_only=True)
    assert ours.pad_token_id == theirs.pad_token_id
    assert list(ours.all_special_ids) == list(theirs.all_special_ids)
    for text in [*TEXTS, "", "\n\n", "a"]:
        ids = ours.encode(text)
        assert ids == theirs(text, add_special_tokens=False)["input_ids"]
        assert ours.decode(ids) == theirs.decode(ids, skip_special_tokens=True)


def test_logits_match_transformers_with_nothing_cached(pair, converted: Path):
    ours, theirs = pair
    tokenizer = read_tokenizer(converted)
    with torch.inference_mode():
        for text in TEXTS:
            ids = torch.tensor([tokenizer.encode(text)])
            expected = theirs(input_ids=ids).logits
            got = ours(ids).logits
            assert got.shape == expected.shape
            assert (got - expected).abs().max().item() < 1e-3
            assert torch.equal(got.argmax(-1), expected.argmax(-1))


def test_a_cached_and_padded_batch_matches_transformers(pair, converted: Path):
    """The service's `score` path: a prefix run once, then rows of unequal length, right-padded,
    on top of its cache."""
    ours, theirs = pair
    tokenizer = read_tokenizer(converted)
    rows = [tokenizer.encode(t) for t in ["Yes", "No, it goes on the bottom rack", "unsure"]]
    got, expected, our_cache, their_cache = cached_padded_batch(
        ours, theirs, tokenizer.encode(TEXTS[0]), rows, pad=2
    )
    for b, row in enumerate(rows):
        # The padded positions are never read; the real ones must agree.
        assert (got[b, : len(row)] - expected[b, : len(row)]).abs().max().item() < 1e-4
    assert our_cache.seq_length() == their_cache.get_seq_length()


def test_one_token_at_a_time_matches_the_whole_pass(pair, converted: Path):
    ours, _ = pair
    ids = read_tokenizer(converted).encode(TEXTS[1])
    whole, stepped, cache = one_position_at_a_time(ours, ids)
    assert (stepped - whole).abs().max().item() < 1e-4
    cache.crop(2)
    assert cache.seq_length() == len(ids) - 2


def test_bfloat16_stays_near_float32(merged: Path, pair, converted: Path):
    ours, _ = pair
    half = read_llama(merged, torch.bfloat16)
    assert half.model.embed_tokens.weight.dtype == torch.bfloat16
    assert half.lm_head.weight is half.model.embed_tokens.weight
    ids = torch.tensor([read_tokenizer(converted).encode(TEXTS[0])])
    with torch.inference_mode():
        wide = torch.log_softmax(ours(ids).logits[0, -1], -1)
        narrow = torch.log_softmax(half(ids).logits[0, -1].float(), -1)
    top = wide.topk(5).indices
    assert (wide[top] - narrow[top]).abs().max().item() < 0.5


def test_a_saved_copy_reads_back_the_same_in_transformers(pair, tmp_path: Path, converted: Path):
    from transformers import AutoModelForCausalLM

    ours, _ = pair
    ours.save_pretrained(tmp_path)
    again = AutoModelForCausalLM.from_pretrained(tmp_path, local_files_only=True, dtype=FLOAT32)
    ids = torch.tensor([read_tokenizer(converted).encode(TEXTS[1])])
    with torch.inference_mode():
        assert torch.equal(again(input_ids=ids).logits.argmax(-1), ours(ids).logits.argmax(-1))
    for name, tensor in read_llama(tmp_path, torch.float32).state_dict().items():
        assert torch.equal(tensor, ours.state_dict()[name]), name


def test_a_folder_missing_a_weight_is_refused_by_name(pair, tmp_path: Path):
    from safetensors.torch import load_file, save_file

    ours, _ = pair
    ours.save_pretrained(tmp_path)
    tensors = load_file(str(tmp_path / "model.safetensors"))
    del tensors["model.layers.3.mlp.up_proj.weight"]
    save_file(tensors, str(tmp_path / "model.safetensors"))
    with pytest.raises(ModelError, match=r"missing \['model.layers.3.mlp.up_proj.weight'\]"):
        read_llama(tmp_path, torch.float32)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"hidden_act": "gelu"}, "hidden_act='gelu'"),
        ({"rope_parameters": {"rope_type": "linear", "rope_theta": 1.0}}, "rotary"),
        ({"num_key_value_heads": 4}, "9 attention heads do not share 4"),
        ({"tie_word_embeddings": False}, "tie_word_embeddings=False"),
    ],
)
def test_a_config_this_forward_does_not_run_is_refused(converted: Path, change, message):
    config = json.loads((converted / "config.json").read_text(encoding="utf-8"))
    assert LlamaShape.from_config(config).num_hidden_layers == 30
    with pytest.raises(ModelError, match=message):
        LlamaShape.from_config({**config, **change})


def test_serving_reads_the_model_without_importing_transformers(converted: Path):
    """What the service's model process loads (both adapted copies), in a fresh interpreter:
    transformers' modelling code was most of the cold start, and it must not come back."""
    import subprocess
    import sys

    script = (
        "import sys\n"
        "from dialogue.model.torch_backend import load_serving_model\n"
        "model = load_serving_model(threads=1)\n"
        "assert model.classify('', ['Is it?', ' yes'], [(), (' yes', ' no')])\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('transformers', 'peft')))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, check=True, timeout=300
    )
    assert out.stdout.strip().splitlines()[-1] == "[]"


@pytest.mark.skipif(not can_pack(), reason="this torch has no oneDNN packed linear")
def test_packed_layers_read_as_the_plain_ones(pair, merged: Path, converted: Path, tmp_path: Path):
    ours, _ = pair
    packed = read_llama(merged, FLOAT32)
    assert pack_linears(packed) == 7 * 30
    assert pack_linears(packed) == 0  # nothing left to pack
    assert sum(isinstance(m, PackedLinear) for m in packed.modules()) == 210
    tokenizer = read_tokenizer(converted)
    with torch.inference_mode():
        for text in TEXTS:
            ids = torch.tensor([tokenizer.encode(text)])
            plain, fast = ours(ids).logits, packed(ids).logits
            assert (plain - fast).abs().max().item() < 1e-3
            assert torch.equal(plain.argmax(-1), fast.argmax(-1))
    # The plain weights are gone: saving or merging now would lose or miss them, so both refuse.
    with pytest.raises(ModelError, match="packed"):
        packed.save_pretrained(tmp_path)
    with pytest.raises(ModelError, match="layers are packed"):
        merge_adapter(packed, parser_adapter_dir())


def test_bfloat16_layers_are_not_packed(merged: Path):
    half = read_llama(merged, torch.bfloat16)
    assert pack_linears(half) == 0
    assert not half.packed
