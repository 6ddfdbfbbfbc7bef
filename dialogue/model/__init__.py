"""The language-model seam: the `LanguageModel` protocol, chat formatting, and its backends.

Everything above this package talks to a model through `LanguageModel` (score continuations,
generate text). The backends live in their own modules, imported where they are used, so that
importing this package never loads torch:

- `dialogue.model.transformers_backend`: SmolLM2 in this process, via transformers;
- `dialogue.model.process`: the same model in a child process behind a socket;
- `dialogue.model.weights`: finding the GGUF weights and the converted-copy cache;
- `dialogue.model.fake`: a deterministic test double (`FakeLanguageModel`);
- `dialogue.model.prompts`: the Jinja prompt renderer.
"""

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
    "CHAT_ROLES",
    "FakeLanguageModel",
    "GenerateCall",
    "Generation",
    "LanguageModel",
    "ScoreCall",
    "StopReason",
    "chatml",
    "cut_at_stop",
    "validate_generate_args",
]
