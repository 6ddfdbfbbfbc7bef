"""The language-model seam: the `LanguageModel` protocol, chat formatting, and its backends.

Everything above this package talks to a model through `LanguageModel` (score continuations,
generate text). The backends live in their own modules, imported where they are used, so that
importing this package never loads torch:

- `dialogue.model.torch_backend`: SmolLM2 in this process, in torch (transformers only converts
  the GGUF file, once);
- `dialogue.model.process`: the same model in a child process behind a socket;
- `dialogue.model.weights`: finding the GGUF weights and the converted-copy cache;
- `dialogue.model.fake`: a deterministic test double (`FakeLanguageModel`);
- `dialogue.model.prompts`: the Jinja prompt renderer.

`Dtype` ("auto", "bfloat16", "float32") and `resolve_dtype` say which precision a load
runs in: "auto" is bfloat16 only on a CPU whose bfloat16 products are fast.
"""

from dialogue.model._adapters import ADAPTER_FILE, MANIFEST_FILE, parser_adapter_dir
from dialogue.model._precision import DTYPES, Dtype, fast_bfloat16, resolve_dtype
from dialogue.model.fake import FakeLanguageModel, GenerateCall, ScoreCall
from dialogue.model.seam import (
    CHAT_ROLES,
    Generation,
    LanguageModel,
    StopReason,
    chatml,
    cut_at_stop,
    validate_generate_args,
)

__all__ = [
    "ADAPTER_FILE",
    "MANIFEST_FILE",
    "CHAT_ROLES",
    "DTYPES",
    "Dtype",
    "FakeLanguageModel",
    "GenerateCall",
    "Generation",
    "LanguageModel",
    "ScoreCall",
    "StopReason",
    "chatml",
    "cut_at_stop",
    "fast_bfloat16",
    "parser_adapter_dir",
    "resolve_dtype",
    "validate_generate_args",
]
