"""`LanguageModel` over SmolLM2-135M-Instruct in torch, on CPU.

The forward pass is `_llama`'s and the tokenizer `_tokenizer`'s: serving never imports
transformers, whose modelling code was most of the cold start (transformers converts the GGUF
file once, and trains the adapters).

Tokenisation (why boundaries stay stable): the prefix is tokenised alone, and each
prompt + continuation is tokenised as one string. A continuation's tokens are those after the
longest common prefix of tokenize(prompt) and tokenize(prompt + continuation); when the text at
the seam merges into one token, that token is scored as part of the continuation. The prefix
ends at a chat marker or newline in practice, so splitting it off changes no token.

The prefix's last token is not cached: it is fed again at the head of every request, so the
first continuation token always has a predecessor position whose hidden state we compute. In
`score` the same trick applies to the prompt: the prompt minus its last token extends the
prefix cache once, and each batch row starts with the prompt's last token.

`prepare` runs a question's text on the prefix before its answer arrives and keeps the keys and
values (a small LRU): a later `classify` on the same prefix reuses them up to the tokens its row
shares with the prepared one, and runs the rest. Attention is causal, so the reused positions
are the ones the whole row would compute, to float rounding; where the texts part (another
question, or an answer whose first characters merge with the text's last token) only the shared
tokens are reused, so a prepared call reads as an unprepared one whatever it was prepared for.
"""

from __future__ import annotations

import logging
import threading
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dialogue._errors import ModelError
from dialogue.model._adapters import (
    merge_adapter,
    merged_copy,
    parser_adapter_dir,
    phrasing_adapter_dir,
)
from dialogue.model._kv_cache import (
    KvCache,
    Layers,
    Lru,
    PrefixState,
    PreparedRow,
    cache_over,
)
from dialogue.model._loading import (
    collector_paused,
    read_weights,
    weights_dir_for,
)
from dialogue.model._lookup import greedy_lookup
from dialogue.model._precision import Dtype, Precision, resolve_dtype
from dialogue.model._tokenizer import Tokenizer, read_tokenizer
from dialogue.model.seam import Generation, StopReason, cut_at_stop, validate_generate_args
from dialogue.model.weights import ensure_converted

if TYPE_CHECKING:
    import os

    import torch

    from dialogue.model._llama import LlamaForCausalLM
    from dialogue.model.paired import PairedModel

logger = logging.getLogger(__name__)

# The adapter helpers live in `_adapters`; callers import them from here, with the loaders.
__all__ = [
    "TorchModel",
    "load_model",
    "load_serving_model",
    "merge_adapter",
    "parser_adapter_dir",
    "phrasing_adapter_dir",
    "segment_ids",
]

PREFIX_CACHE_SIZE = 8
# Questions waiting for their answers, one per person typing: each keeps ~3 MB of keys and values.
PREPARED_CACHE_SIZE = 16
# The prompt's forward pass runs before any time check, so its length is the budget for it:
# every prompt the service builds from a domain within its limits fits in far fewer tokens.
MAX_PROMPT_TOKENS = 2_048


class TorchModel:
    """SmolLM2 behind the `LanguageModel` protocol; one call at a time (a lock guards the model)."""

    def __init__(self, model: LlamaForCausalLM, tokenizer: Tokenizer, *, name: str) -> None:
        self.name = name
        self._model = model
        self._tokenizer = tokenizer
        self._lock = threading.Lock()
        self._prefixes: Lru[str, PrefixState] = Lru(PREFIX_CACHE_SIZE)
        self._prepared: Lru[tuple[str, str], PreparedRow] = Lru(PREPARED_CACHE_SIZE)
        self._pad_id = int(tokenizer.pad_token_id if tokenizer.pad_token_id is not None else 0)
        # The named special tokens (<|im_start|>, <|im_end|>, <|endoftext|>) end a generated turn.
        self._end_ids = frozenset(int(i) for i in tokenizer.all_special_ids)

    @property
    def module(self) -> LlamaForCausalLM:
        """The underlying torch module (for tests and benchmarks)."""
        return self._model

    @property
    def tokenizer(self) -> Tokenizer:
        """The underlying tokenizer (for tests and benchmarks)."""
        return self._tokenizer

    def encode(self, text: str) -> list[int]:
        """Token ids of `text`, with no special tokens added (ChatML markers are parsed)."""
        return self._tokenizer.encode(text)

    def score(self, prefix: str, prompt: str, continuations: Sequence[str]) -> list[float]:
        """Two passes: the prompt once (batch 1) on the cached prefix, then every continuation in
        one right-padded batch on top of that, with the head only at the scored positions."""
        import torch

        if not continuations:
            return []
        with self._lock, torch.inference_mode():
            state = self._prefix_state(prefix)
            prompt_ids = _within_budget(self.encode(prompt))
            encoded = [self.encode(prompt + c) for c in continuations]
            seams = [common_prefix_len([prompt_ids, ids]) for ids in encoded]
            # The prompt tokens every row shares; its last token heads each row (see module doc).
            shared = [*state.last_token, *prompt_ids[: min(seams)]]
            if not shared:
                raise ModelError("prefix and prompt are both empty: nothing to condition on")
            rows = [[shared[-1], *ids[min(seams) :]] for ids in encoded]
            starts = [1 + seam - min(seams) for seam in seams]
            cache, _ = self._run_on_prefix(state, shared[:-1])
            cache.repeat_batch(len(rows))
            cached_len = state.cached_len + len(shared) - 1
            return self._score_rows(cache, cached_len, rows, starts)

    def classify(
        self, prefix: str, segments: Sequence[str], choices: Sequence[Sequence[str]]
    ) -> list[list[float]]:
        """One forward pass (batch 1) over the segments on the cached prefix, with the head only
        at each marked segment's last token and only over its choices."""
        import torch

        with self._lock, torch.inference_mode():
            state = self._prefix_state(prefix)
            ids, marks = segment_ids(self.encode, segments, choices)
            _within_budget(ids)
            choice_ids = [self._single_tokens(c) for c in choices if c]
            row = [*state.last_token, *ids]
            if not marks:
                return []
            reads = [len(state.last_token) + m for m in marks]
            # Every read position is run: its hidden state is what the head reads.
            start, cache = self._resume(prefix, state, row, reads[0])
            out = self._model.model(input_ids=torch.tensor([row[start:]]), cache=cache)
            hidden = out.last_hidden_state[0, [r - start for r in reads]]
            # Only the choices' rows of the 49k-way head: they are normalised over the choices
            # alone, so the other logits are never needed (and reading the whole head's weights
            # cost a parse 20 ms on a 2-core CPU).
            head = self._model.lm_head
            rows: list[list[float]] = []
            for state_at, picked in zip(hidden, choice_ids, strict=True):
                logit = torch.nn.functional.linear(state_at, head.weight[picked]).float()
                rows.append([float(x) for x in torch.log_softmax(logit, dim=-1)])
            return rows

    def prepare(self, prefix: str, text: str) -> None:
        """Run `text` on the cached prefix and keep its keys and values for a later `classify`
        whose first segment starts with it (see the module doc)."""
        import torch

        with self._lock, torch.inference_mode():
            key = (prefix, text)
            if self._prepared.get(key) is not None:
                return
            state = self._prefix_state(prefix)
            row = [*state.last_token, *_within_budget(self.encode(text))]
            if not row:
                return
            cache, _ = self._run_on_prefix(state, row)
            self._prepared.put(key, PreparedRow(cache.layers, tuple(row)))

    def forget_prepared(self) -> None:
        """Drop every prepared question (a later `classify` runs its whole row): for measuring
        what preparing saves."""
        with self._lock:
            self._prepared.clear()

    def _resume(
        self, prefix: str, state: PrefixState, row: list[int], first_read: int
    ) -> tuple[int, KvCache]:
        """Where to start running `row` on `prefix`, and the cache to run it on: past the
        longest head it shares with a prepared row (at most up to `first_read`), else from its
        start on the prefix's cache."""
        best: tuple[tuple[str, str], PreparedRow] | None = None
        reuse = 0
        for key, prepared in self._prepared.items():
            if key[0] != prefix:
                continue
            shared = min(common_prefix_len([prepared.row, row]), first_read)
            if shared > reuse:
                best, reuse = (key, prepared), shared
        if best is None:
            return 0, cache_over(state.layers, state.cached_len)
        self._prepared.get(best[0])  # the most recent now
        return reuse, cache_over(best[1].layers, state.cached_len + reuse)

    def _single_tokens(self, choices: Sequence[str]) -> list[int]:
        picked: list[int] = []
        for choice in choices:
            ids = self.encode(choice)
            if len(ids) != 1:
                raise ModelError(f"a choice must be one token, {choice!r} is {len(ids)}")
            picked.append(ids[0])
        return picked

    def _score_rows(
        self, cache: KvCache, cached_len: int, rows: list[list[int]], starts: list[int]
    ) -> list[float]:
        import torch

        width = max(len(row) for row in rows)
        input_ids = torch.full((len(rows), width), self._pad_id, dtype=torch.long)
        mask = torch.zeros((len(rows), cached_len + width), dtype=torch.long)
        mask[:, :cached_len] = 1
        batch_idx: list[int] = []
        pos_idx: list[int] = []
        targets: list[int] = []
        for b, (row, start) in enumerate(zip(rows, starts, strict=True)):
            input_ids[b, : len(row)] = torch.tensor(row)
            mask[b, cached_len : cached_len + len(row)] = 1
            batch_idx += [b] * (len(row) - start)
            pos_idx += range(start - 1, len(row) - 1)
            targets += row[start:]
        if not targets:
            return [0.0] * len(rows)
        out = self._model.model(input_ids=input_ids, attention_mask=mask, cache=cache)
        # The 49k-way head only where a continuation token is predicted, never over the prompt.
        hidden = out.last_hidden_state[torch.tensor(batch_idx), torch.tensor(pos_idx)]
        log_probs = torch.log_softmax(self._model.lm_head(hidden).float(), dim=-1)
        picked = log_probs.gather(1, torch.tensor(targets).unsqueeze(1)).squeeze(1)
        totals = torch.zeros(len(rows), dtype=torch.float64)
        totals.index_add_(0, torch.tensor(batch_idx), picked.double())
        return [float(t) for t in totals]

    def _run_on_prefix(
        self, state: PrefixState, ids: list[int]
    ) -> tuple[KvCache, torch.Tensor | None]:
        """Run `ids` (batch 1) on a new copy of the prefix cache: (cache, last hidden state).

        The cache is empty when both are; the hidden state is None when `ids` is empty.
        """
        import torch

        cache = cache_over(state.layers, state.cached_len)
        if not ids:
            return cache, None
        out = self._model.model(input_ids=torch.tensor([ids]), cache=cache)
        return cache, out.last_hidden_state[:, -1]

    def generate(
        self,
        prefix: str,
        prompt: str,
        *,
        max_new_tokens: int,
        time_budget_s: float,
        num_samples: int = 1,
        temperature: float = 0.7,
        seed: int = 0,
        stop: Sequence[str] = ("\n",),
        hints: Sequence[str] = (),
    ) -> list[Generation]:
        """Sample in one batch; the time budget runs from the call (lock wait included).

        The prompt forward always runs, so every sample has at least one token; after that a
        decode step starts only if the last step's duration still fits in the budget. One sample
        at temperature 0 is decoded greedily with prompt lookup (`_lookup`): the same tokens as
        step-by-step greedy decoding, in fewer forward passes.
        """
        import torch

        validate_generate_args(
            max_new_tokens=max_new_tokens,
            time_budget_s=time_budget_s,
            num_samples=num_samples,
            temperature=temperature,
        )
        deadline = time.perf_counter() + time_budget_s
        with self._lock, torch.inference_mode():
            state = self._prefix_state(prefix)
            ids = [*state.last_token, *_within_budget(self.encode(prompt))]
            if not ids:
                raise ModelError("prefix and prompt are both empty: nothing to condition on")
            cache, last_hidden = self._run_on_prefix(state, ids)
            decoder = _Decoder(self, num_samples, max_new_tokens, tuple(stop))
            if num_samples == 1 and temperature == 0:
                # One greedy sample: prompt lookup gives the same tokens in fewer passes.
                def forward(new: list[int]) -> Any:
                    out = self._model.model(input_ids=torch.tensor([new]), cache=cache)
                    return self._model.lm_head(out.last_hidden_state[0])

                finished = greedy_lookup(
                    forward,
                    cache.crop,
                    self._model.lm_head(last_hidden)[0],
                    [tok for hint in hints for tok in self.encode(hint)] + ids,
                    lambda token, lp: bool(decoder.advance([token], [lp])),
                    deadline,
                )
                if not finished:
                    decoder.finish_all("time")
                return decoder.results()
            logits = self._model.lm_head(last_hidden).expand(num_samples, -1)
            cache.repeat_batch(num_samples)
            generator = torch.Generator().manual_seed(seed)
            step_s = 0.0
            while True:
                log_probs = torch.log_softmax(logits.float(), dim=-1)
                if temperature == 0:
                    chosen = log_probs.argmax(dim=-1)
                else:
                    probs = torch.softmax(logits.float() / temperature, dim=-1)
                    chosen = torch.multinomial(probs, 1, generator=generator).squeeze(1)
                picked = log_probs.gather(1, chosen.unsqueeze(1)).squeeze(1)
                keep = decoder.advance(chosen.tolist(), picked.tolist())
                if not keep:
                    break
                if time.perf_counter() + step_s > deadline:
                    decoder.finish_all("time")
                    break
                started = time.perf_counter()
                if len(keep) < len(chosen):
                    cache.select_batch(torch.tensor(keep))
                out = self._model.model(input_ids=chosen[keep].unsqueeze(1), cache=cache)
                logits = self._model.lm_head(out.last_hidden_state[:, -1])
                step_s = time.perf_counter() - started
            return decoder.results()

    @property
    def end_ids(self) -> frozenset[int]:
        """Token ids that end a generated turn."""
        return self._end_ids

    def decode(self, ids: Sequence[int]) -> str:
        """Text of token ids, special tokens dropped."""
        return str(self._tokenizer.decode(list(ids), skip_special_tokens=True))

    def _prefix_state(self, prefix: str) -> PrefixState:
        """The prefix's cached state, computed on first use; a small LRU keyed by its text."""
        state = self._prefixes.get(prefix)
        if state is not None:
            return state
        ids = self.encode(prefix)
        layers: Layers = ()
        if len(ids) > 1:
            cache, _ = self._run_on_prefix(PrefixState((), 0, ()), ids[:-1])
            layers = cache.layers
        state = PrefixState(layers, max(len(ids) - 1, 0), tuple(ids[-1:]))
        self._prefixes.put(prefix, state)
        return state


class _Decoder:
    """Per-sample bookkeeping for `generate`: tokens, log-probs, and which samples are done."""

    def __init__(
        self, model: TorchModel, n: int, max_new_tokens: int, stop: tuple[str, ...]
    ) -> None:
        self._decode = model.decode
        self._end_ids = model.end_ids
        self._max = max_new_tokens
        self._stop = stop
        self._tokens: list[list[int]] = [[] for _ in range(n)]
        self._log_prob = [0.0] * n
        self._done: dict[int, Generation] = {}
        self._active = list(range(n))

    def advance(self, chosen: list[int], log_probs: list[float]) -> list[int]:
        """Record one token per active sample; return the batch rows that continue."""
        keep: list[int] = []
        still: list[int] = []
        rows = zip(self._active, chosen, log_probs, strict=True)
        for row, (sample, token, lp) in enumerate(rows):
            self._tokens[sample].append(token)
            self._log_prob[sample] += lp
            if token in self._end_ids:
                self._finish(sample, "eos", self._decode(self._tokens[sample][:-1]))
                continue
            text = self._decode(self._tokens[sample])
            cut = cut_at_stop(text, self._stop)
            if cut is not None:
                self._finish(sample, "stop", cut)
            elif len(self._tokens[sample]) >= self._max:
                self._finish(sample, "max_tokens", text)
            else:
                keep.append(row)
                still.append(sample)
        self._active = still
        return keep

    def finish_all(self, reason: StopReason) -> None:
        for sample in self._active:
            self._finish(sample, reason, self._decode(self._tokens[sample]))
        self._active = []

    def _finish(self, sample: int, reason: StopReason, text: str) -> None:
        tokens = self._tokens[sample]
        self._done[sample] = Generation(text, self._log_prob[sample], len(tokens), reason)

    def results(self) -> list[Generation]:
        return [self._done[i] for i in range(len(self._tokens))]


def segment_ids(
    encode: Callable[[str], list[int]],
    segments: Sequence[str],
    choices: Sequence[Sequence[str]],
) -> tuple[list[int], list[int]]:
    """The ids of the segments (each tokenised alone) and the index of each marked segment's
    last token: `classify` reads its choices there, and training puts its targets there."""
    if len(segments) != len(choices):
        raise ModelError(f"{len(segments)} segments but {len(choices)} choice lists")
    ids: list[int] = []
    marks: list[int] = []
    for index, (segment, options) in enumerate(zip(segments, choices, strict=True)):
        piece = encode(segment)
        if not piece:
            raise ModelError(f"segment {index} is empty: {segment!r}")
        ids += piece
        if options:
            marks.append(len(ids) - 1)
    return ids, marks


def common_prefix_len(rows: Sequence[Sequence[int]]) -> int:
    """How many leading tokens all `rows` share (0 for no rows)."""
    if not rows:
        return 0
    shortest = min(len(row) for row in rows)
    first = rows[0]
    for n in range(shortest):
        if any(row[n] != first[n] for row in rows):
            return n
    return shortest


def load_model(
    *,
    cache_dir: str | os.PathLike[str] | None = None,
    threads: int = 2,
    dtype: Dtype = "auto",
    quantize: bool = False,
    adapter: str | os.PathLike[str] | None = None,
) -> TorchModel:
    """Load SmolLM2-135M-Instruct from the conversion cache (converting the GGUF file once).

    `adapter` is a folder holding a LoRA adapter and its manifest (`dialogue/adapters/
    parser-lora`, see `parser_adapter_dir`): its low-rank updates are merged into the weights at
    load, so a call costs what it costs without one. The service holds two merged copies, one
    per adapter (`load_serving_model`).

    `dtype` "auto" is bfloat16 on a CPU with fast bfloat16 products and float32 elsewhere
    (`dialogue.model._precision`).

    `quantize` applies int8 dynamic quantisation to the decoder's linear layers (float32 only;
    "auto" then means float32). It is not the default: on our ranking checks it moved scores by
    up to 10 nats and reordered candidates, where bfloat16 stayed within 0.3 of float32 with
    the same rankings.
    """
    precision = _check_load_arguments(threads, dtype)
    if quantize:
        if dtype == "bfloat16":
            raise ModelError(f"quantize=True needs dtype='float32', got {dtype!r}")
        precision = "float32"  # int8 layers replace float32 ones
    with collector_paused():
        model = _load(cache_dir, threads, precision, quantize)
        if adapter is not None:
            merge_adapter(model.module, Path(adapter))
            model.name += " + " + Path(adapter).name
        from dialogue.model._llama import pack_linears

        pack_linears(model.module)  # once merged: packing drops the plain weights
        return model


def load_serving_model(
    *,
    cache_dir: str | os.PathLike[str] | None = None,
    threads: int = 2,
    dtype: Dtype = "auto",
    adapter: str | os.PathLike[str] | None = None,
    phrasing_adapter: str | os.PathLike[str] | None = None,
) -> PairedModel:
    """What the service runs: one copy of the weights with the phrasing adapter
    (`phrasing_adapter`, the shipped one by default) merged for wording questions, and one with
    the parser adapter (`adapter`, the shipped one by default) merged for reading answers.

    Each copy is read from a saved merge (`merged_copy`, made the first time an adapter is
    used), so a start reads two weight files and merges nothing.
    """
    from dialogue.model._llama import pack_linears
    from dialogue.model.paired import PairedModel

    directory = Path(adapter) if adapter is not None else parser_adapter_dir()
    wording = Path(phrasing_adapter) if phrasing_adapter is not None else phrasing_adapter_dir()
    precision = _check_load_arguments(threads, dtype)
    with collector_paused():
        tokenizer, weights_dir = _open_cache(cache_dir, threads, precision)

        def read(folder: Path) -> LlamaForCausalLM:
            return read_weights(folder, precision)

        def serve(adapter_dir: Path) -> TorchModel:
            module = read(merged_copy(weights_dir, adapter_dir, read))
            pack_linears(module)
            return TorchModel(module, tokenizer, name=f"{name} + {adapter_dir.name}")

        name = _model_name(precision)
        return PairedModel(serve(wording), serve(directory))


def _load(
    cache_dir: str | os.PathLike[str] | None, threads: int, dtype: Precision, quantize: bool
) -> TorchModel:
    import torch

    tokenizer, weights_dir = _open_cache(cache_dir, threads, dtype)
    model = read_weights(weights_dir, dtype)
    if quantize:
        with warnings.catch_warnings():
            # torch.ao's eager quantisation still works in this torch; its successor is torchao.
            warnings.filterwarnings(
                "ignore", "torch.ao.quantization is deprecated", DeprecationWarning
            )
            warnings.filterwarnings("ignore", "torch.quantize_per_tensor", UserWarning)
            from torch.ao.quantization import quantize_dynamic

            # The decoder layers only: the tied 49k-way head loses the most from int8.
            model.model.layers = quantize_dynamic(  # type: ignore[no-untyped-call]
                model.model.layers, {torch.nn.Linear}, dtype=torch.qint8
            )
    name = _model_name("int8" if quantize else dtype)
    logger.info("loaded %s from %s", name, weights_dir)
    return TorchModel(model, tokenizer, name=name)


def _check_load_arguments(threads: int, dtype: str) -> Precision:
    """The precision to load in, once the arguments are known to be good."""
    if threads < 1:
        raise ModelError(f"threads must be at least 1, got {threads}")
    return resolve_dtype(dtype)


def _open_cache(
    cache_dir: str | os.PathLike[str] | None, threads: int, dtype: Precision
) -> tuple[Tokenizer, Path]:
    """What every load starts with: torch's threads set, the weights converted (once), the
    tokenizer, and the folder of the weights in `dtype`."""
    import torch

    torch.set_num_threads(threads)
    converted = ensure_converted(cache_dir)
    return read_tokenizer(converted), weights_dir_for(converted, dtype)


def _model_name(precision: str) -> str:
    return f"SmolLM2-135M-Instruct ({precision})"


def _within_budget(ids: list[int]) -> list[int]:
    if len(ids) > MAX_PROMPT_TOKENS:
        raise ModelError(f"a prompt of {len(ids)} tokens is over the budget of {MAX_PROMPT_TOKENS}")
    return ids
