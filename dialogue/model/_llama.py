"""SmolLM2's forward pass in torch alone: the serving process never imports transformers.

Why: in a fresh process transformers' Llama modelling code took 2.7 s to import on a 2-core CPU
(it builds the import structure of every model package and pulls in `torch.distributed.tensor`,
`torch._dynamo` and `sympy`), more than half of the cold start. The converted weights are a plain
Llama, so the forward is short: the embedding, decoder layers of grouped-query attention with
rotary positions and a SiLU-gated MLP, each behind an RMSNorm, then the final norm and the head
tied to the embedding. transformers still converts the GGUF file (`weights.ensure_converted`)
and trains the adapters; `tests/dialogue/model/test_llama.py` checks this forward against its
own on the real weights.

The modules keep transformers' names (`model.layers.0.self_attn.q_proj`...), so a saved folder
reads in either, and a LoRA adapter's keys name the modules it merges into. What the forward
rounds where mirrors transformers: the norms in float32, the rotary tables cast to the weights'
dtype, attention by `scaled_dot_product_attention`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torch.nn import functional

from dialogue._errors import ModelError
from dialogue.model._kv_cache import KvCache

Device = torch.device | str | None
CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"


@dataclass(frozen=True, slots=True)
class LlamaShape:
    """The sizes a Llama's `config.json` gives, once they are known to describe one this forward
    runs exactly."""

    vocab_size: int
    hidden_size: int
    intermediate_size: int
    num_hidden_layers: int
    num_attention_heads: int
    num_key_value_heads: int
    head_dim: int
    rms_norm_eps: float
    rope_theta: float
    pad_token_id: int | None

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> LlamaShape:
        """Check the settings the forward does not implement, then read the sizes."""
        expected = {
            "model_type": "llama",
            "hidden_act": "silu",
            "attention_bias": False,
            "mlp_bias": False,
            "pretraining_tp": 1,
        }
        for key, value in expected.items():
            if config.get(key, value) != value:
                raise ModelError(f"config {key}={config.get(key)!r}: only {value!r} is supported")
        # Asked for, not assumed: transformers' Llama default is an untied head, which this
        # forward (the head is the embedding) would silently replace.
        if config.get("tie_word_embeddings") is not True:
            raise ModelError(
                f"config tie_word_embeddings={config.get('tie_word_embeddings')!r}: only a head "
                "tied to the embedding (true) is supported"
            )
        rope = config.get("rope_parameters") or {
            "rope_type": "default",
            "rope_theta": config.get("rope_theta", 10_000.0),
        }
        if not isinstance(rope, dict):
            raise ModelError(f"config rope_parameters={rope!r}: not an object")
        if rope.get("rope_type", "default") != "default":
            raise ModelError(
                f"config rope_type={rope.get('rope_type')!r}: only unscaled rotary positions "
                "('default') are supported"
            )
        if config.get("rope_scaling"):
            raise ModelError(
                f"config rope_scaling={config['rope_scaling']!r}: only unscaled rotary positions "
                "are supported"
            )
        required = (
            "vocab_size",
            "hidden_size",
            "intermediate_size",
            "num_hidden_layers",
            "num_attention_heads",
        )
        defaulted = ("num_key_value_heads", "head_dim")  # their defaults are below
        for key in (*required, *defaulted):
            value = config.get(key)
            if value is None and key in defaulted:
                continue
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ModelError(f"config {key}={value!r}: must be a positive integer")
        try:
            heads = int(config["num_attention_heads"])
            hidden = int(config["hidden_size"])
            shape = cls(
                vocab_size=int(config["vocab_size"]),
                hidden_size=hidden,
                intermediate_size=int(config["intermediate_size"]),
                num_hidden_layers=int(config["num_hidden_layers"]),
                num_attention_heads=heads,
                num_key_value_heads=int(config.get("num_key_value_heads", heads)),
                head_dim=int(config.get("head_dim") or hidden // heads),
                rms_norm_eps=float(config["rms_norm_eps"]),
                rope_theta=float(rope["rope_theta"]),
                pad_token_id=config.get("pad_token_id"),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelError(f"config is not a Llama's: {exc!r}") from exc
        if shape.num_attention_heads % shape.num_key_value_heads:
            raise ModelError(
                f"{shape.num_attention_heads} attention heads do not share "
                f"{shape.num_key_value_heads} key/value heads evenly"
            )
        return shape


@dataclass(frozen=True, slots=True)
class DecoderOutput:
    last_hidden_state: torch.Tensor


@dataclass(frozen=True, slots=True)
class LogitsOutput:
    logits: torch.Tensor


class RmsNorm(nn.Module):
    def __init__(self, size: int, eps: float, device: Device) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.ones(size, device=device))
        self.eps = eps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        wide = x.float()
        wide = wide * torch.rsqrt(wide.pow(2).mean(-1, keepdim=True) + self.eps)
        return self.weight * wide.to(x.dtype)


class Attention(nn.Module):
    def __init__(self, shape: LlamaShape, index: int, device: Device) -> None:
        super().__init__()
        self.index = index
        self.head_dim = shape.head_dim
        self.groups = shape.num_attention_heads // shape.num_key_value_heads
        width = shape.hidden_size
        queries = shape.num_attention_heads * shape.head_dim
        keys = shape.num_key_value_heads * shape.head_dim
        self.q_proj = nn.Linear(width, queries, bias=False, device=device)
        self.k_proj = nn.Linear(width, keys, bias=False, device=device)
        self.v_proj = nn.Linear(width, keys, bias=False, device=device)
        self.o_proj = nn.Linear(queries, width, bias=False, device=device)

    def forward(
        self,
        x: torch.Tensor,
        rotary: tuple[torch.Tensor, torch.Tensor],
        mask: torch.Tensor | None,
        cache: KvCache | None,
    ) -> torch.Tensor:
        batch, length, _ = x.shape
        split = (batch, length, -1, self.head_dim)
        q = self.q_proj(x).view(split).transpose(1, 2)
        k = self.k_proj(x).view(split).transpose(1, 2)
        v = self.v_proj(x).view(split).transpose(1, 2)
        cos, sin = rotary
        q, k = _rotate(q, cos, sin), _rotate(k, cos, sin)
        if cache is not None:
            k, v = cache.update(self.index, k, v)
        if self.groups > 1:
            k, v = _repeat_heads(k, self.groups), _repeat_heads(v, self.groups)
        # Causal on its own only when nothing is cached and nothing is padded: sdpa's causal
        # flag aligns the query with the first key, not the last.
        out = functional.scaled_dot_product_attention(
            q, k, v, attn_mask=mask, is_causal=mask is None and length > 1 and k.shape[2] == length
        )
        mixed: torch.Tensor = self.o_proj(out.transpose(1, 2).reshape(batch, length, -1))
        return mixed


class Mlp(nn.Module):
    def __init__(self, shape: LlamaShape, device: Device) -> None:
        super().__init__()
        wide, narrow = shape.intermediate_size, shape.hidden_size
        self.gate_proj = nn.Linear(narrow, wide, bias=False, device=device)
        self.up_proj = nn.Linear(narrow, wide, bias=False, device=device)
        self.down_proj = nn.Linear(wide, narrow, bias=False, device=device)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.down_proj(functional.silu(self.gate_proj(x)) * self.up_proj(x))
        return out


class DecoderLayer(nn.Module):
    def __init__(self, shape: LlamaShape, index: int, device: Device) -> None:
        super().__init__()
        self.self_attn = Attention(shape, index, device)
        self.mlp = Mlp(shape, device)
        self.input_layernorm = RmsNorm(shape.hidden_size, shape.rms_norm_eps, device)
        self.post_attention_layernorm = RmsNorm(shape.hidden_size, shape.rms_norm_eps, device)

    def forward(
        self,
        x: torch.Tensor,
        rotary: tuple[torch.Tensor, torch.Tensor],
        mask: torch.Tensor | None,
        cache: KvCache | None,
    ) -> torch.Tensor:
        x = x + self.self_attn(self.input_layernorm(x), rotary, mask, cache)
        out: torch.Tensor = x + self.mlp(self.post_attention_layernorm(x))
        return out


class Decoder(nn.Module):
    """The decoder stack: what `LlamaForCausalLM.model` is in transformers."""

    inv_freq: torch.Tensor

    def __init__(self, shape: LlamaShape, device: Device) -> None:
        super().__init__()
        self.shape = shape
        # Given its weight, the embedding skips initialising one: a normal_ initialisation on
        # the "meta" device that `read_llama` builds on imports torch._dynamo (0.9 s).
        table = torch.empty(shape.vocab_size, shape.hidden_size, device=device)
        self.embed_tokens = nn.Embedding(
            shape.vocab_size, shape.hidden_size, shape.pad_token_id, _weight=table
        )
        self.layers = nn.ModuleList(
            DecoderLayer(shape, i, device) for i in range(shape.num_hidden_layers)
        )
        self.norm = RmsNorm(shape.hidden_size, shape.rms_norm_eps, device)
        # Not a weight, so not read from the file: computed here, on the CPU, whatever `device`.
        self.register_buffer("inv_freq", inverse_frequencies(shape), persistent=False)

    def forward(
        self,
        input_ids: torch.Tensor,
        attention_mask: torch.Tensor | None = None,
        cache: KvCache | None = None,
    ) -> DecoderOutput:
        """`attention_mask` (batch, cached + new), 1 where a key is real: right padding only."""
        x = self.embed_tokens(input_ids)
        length = input_ids.shape[1]
        past = cache.seq_length() if cache is not None else 0
        positions = torch.arange(past, past + length, dtype=torch.float32)
        angles = positions[:, None] * self.inv_freq[None, :]
        table = torch.cat((angles, angles), dim=-1)
        rotary = (table.cos().to(x.dtype), table.sin().to(x.dtype))
        mask = _attention_mask(attention_mask, past, length)
        for layer in self.layers:
            x = layer(x, rotary, mask, cache)
        return DecoderOutput(self.norm(x))


class LlamaForCausalLM(nn.Module):
    """The decoder and its head, tied to the embedding."""

    def __init__(self, shape: LlamaShape, config: dict[str, Any], device: Device = None) -> None:
        super().__init__()
        self.config = config
        self.model = Decoder(shape, device)
        self.lm_head = nn.Linear(shape.hidden_size, shape.vocab_size, bias=False, device=device)
        self.lm_head.weight = self.model.embed_tokens.weight
        self.packed: bool = False  # see `pack_linears`

    def forward(self, input_ids: torch.Tensor) -> LogitsOutput:
        """Logits at every position of a batch with nothing cached (for checks and tests)."""
        return LogitsOutput(self.lm_head(self.model(input_ids).last_hidden_state))

    def save_pretrained(self, folder: str | Path) -> None:
        """`config.json` and `model.safetensors` in `folder`, in the layout transformers saves
        (the tied head left out), so either reads it."""
        from safetensors.torch import save_file

        if self.packed:
            raise ModelError("a model whose layers are packed has no plain weights to save")
        target = Path(folder)
        target.mkdir(parents=True, exist_ok=True)
        config = {**self.config, "dtype": str(self.lm_head.weight.dtype).removeprefix("torch.")}
        (target / CONFIG_FILE).write_text(json.dumps(config, indent=2) + "\n", encoding="utf-8")
        tensors = {
            name: tensor.detach().contiguous()
            for name, tensor in self.state_dict().items()
            if name != "lm_head.weight"
        }
        save_file(tensors, str(target / WEIGHTS_FILE), metadata={"format": "pt"})


def read_llama(folder: Path, dtype: torch.dtype) -> LlamaForCausalLM:
    """The model saved in `folder` (`config.json`, `model.safetensors`), in `dtype`, in
    evaluation mode. Every weight the model has must be in the file, and nothing else."""
    from safetensors.torch import load_file

    try:
        config = json.loads((folder / CONFIG_FILE).read_text(encoding="utf-8"))
        tensors = load_file(str(folder / WEIGHTS_FILE))
    except (OSError, ValueError) as exc:
        raise ModelError(f"could not read the model saved in {folder}: {exc}") from exc
    if not isinstance(config, dict):
        raise ModelError(f"{folder / CONFIG_FILE} holds {type(config).__name__}, not an object")
    # Built with no storage ("meta"), then given the file's tensors: nothing is initialised.
    # The device is passed to each module, not set for the block: under a device context the
    # factories run torch's Python references, which import torch._dynamo (0.9 s).
    model = LlamaForCausalLM(LlamaShape.from_config(config), config, device="meta")
    wanted = model.state_dict()
    expected = {name for name in wanted if name != "lm_head.weight"}
    missing, unexpected = expected - tensors.keys(), tensors.keys() - expected - {"lm_head.weight"}
    if missing or unexpected:
        raise ModelError(
            f"{folder / WEIGHTS_FILE}: missing {sorted(missing)[:3]}, unexpected "
            f"{sorted(unexpected)[:3]}"
        )
    head = tensors.pop("lm_head.weight", None)
    if head is not None and not torch.equal(head, tensors["model.embed_tokens.weight"]):
        raise ModelError(
            f"{folder / WEIGHTS_FILE}: lm_head.weight differs from the embedding, and only a "
            "tied head is supported"
        )
    for name, tensor in tensors.items():
        if tensor.shape != wanted[name].shape:
            raise ModelError(
                f"{folder / WEIGHTS_FILE}: {name} has shape {tuple(tensor.shape)}, the config "
                f"gives {tuple(wanted[name].shape)}"
            )
    cast = {name: tensor.to(dtype) for name, tensor in tensors.items()}
    model.load_state_dict(cast, strict=False, assign=True)
    model.lm_head.weight = model.model.embed_tokens.weight
    model.eval()
    return model


class PackedLinear(nn.Module):
    """A float32 linear layer whose weight oneDNN has reordered once into its blocked layout.

    Why: on the 2-core AVX2 EPYC, MKL's float32 products (what `nn.Linear` runs) over the 8-45
    rows of a reading reached 42-91 GFLOP/s and oneDNN's on a packed weight 67-140; a whole
    reading takes 20-25% less time (`docs/parsing.md`, "The forward pass"). The plain weight is
    dropped, so the
    model holds one copy: merge an adapter or save before packing, not after.
    """

    def __init__(self, linear: nn.Linear) -> None:
        super().__init__()
        if linear.bias is not None or linear.weight.dtype != torch.float32:
            raise ModelError(
                f"only float32 linear layers without a bias are packed, got "
                f"{str(linear.weight.dtype).removeprefix('torch.')} "
                f"{'with' if linear.bias is not None else 'without'} a bias"
            )
        self.in_features, self.out_features = linear.in_features, linear.out_features
        # The row count is a hint for the layout; any number of rows runs on it.
        self.blocked: torch.Tensor = torch.ops.mkldnn._reorder_linear_weight(
            linear.weight.detach(), 32
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = torch.ops.mkldnn._linear_pointwise(
            x, self.blocked, None, "none", [], ""
        )
        return out


def can_pack() -> bool:
    """Whether this torch has oneDNN's packed linear (a CPU build with mkldnn)."""
    mkldnn = torch.ops.mkldnn
    return (
        torch.backends.mkldnn.is_available()  # type: ignore[no-untyped-call]
        and hasattr(mkldnn, "_reorder_linear_weight")
        and hasattr(mkldnn, "_linear_pointwise")
    )


def pack_linears(model: LlamaForCausalLM) -> int:
    """Replace the decoder's float32 linear layers by `PackedLinear`s, in place; returns how many.

    The head stays as it is: tied to the embedding, and read a few rows at a time by `classify`.
    Nothing is packed where this torch cannot (`can_pack`) or the weights are not float32.
    """
    if not can_pack() or model.model.embed_tokens.weight.dtype != torch.float32:
        return 0
    packed = 0
    for block in [m for m in model.model.modules() if isinstance(m, Attention | Mlp)]:
        for name, child in list(block.named_children()):
            if type(child) is nn.Linear:  # not an int8 layer of `quantize=True`
                setattr(block, name, PackedLinear(child))
                packed += 1
    model.packed = model.packed or packed > 0
    return packed


def inverse_frequencies(shape: LlamaShape) -> torch.Tensor:
    """The rotary frequencies, in float32 (as transformers computes them)."""
    steps = torch.arange(0, shape.head_dim, 2, dtype=torch.float32) / shape.head_dim
    return 1.0 / (shape.rope_theta**steps)


def _rotate(x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    half = x.shape[-1] // 2
    turned = torch.cat((-x[..., half:], x[..., :half]), dim=-1)
    return x * cos + turned * sin


def _repeat_heads(x: torch.Tensor, times: int) -> torch.Tensor:
    """Each key/value head repeated for the query heads that share it (grouped-query attention)."""
    batch, heads, length, width = x.shape
    wide = x[:, :, None].expand(batch, heads, times, length, width)
    return wide.reshape(batch, heads * times, length, width)


def _attention_mask(
    attention_mask: torch.Tensor | None, past: int, length: int
) -> torch.Tensor | None:
    """Where each new position may look (batch or 1, 1, new, cached + new): causally, and at real
    keys only. None where the causal flag (or a single new position) says it all."""
    if attention_mask is None and (past == 0 or length == 1):
        return None
    keys = torch.arange(past + length)
    allowed = keys[None, :] <= (past + torch.arange(length))[:, None]
    if attention_mask is not None:
        if attention_mask.shape[1] != past + length:
            raise ModelError(
                f"attention mask covers {attention_mask.shape[1]} positions, not {past + length}"
            )
        # A left-padded row's first positions would see no key at all, and attention over no
        # key is NaN.
        if not bool(attention_mask[:, 0].all()):
            raise ModelError("attention mask: a row starts padded, and only right padding works")
        allowed = allowed[None] & attention_mask.bool()[:, None, :]
    else:
        allowed = allowed[None]
    return allowed[:, None]
