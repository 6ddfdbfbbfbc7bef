"""A fake model whose every call blocks until the test releases it: "busy" and "slow" made exact,
so tests of queues, slots and budgets never depend on the machine's speed."""

from __future__ import annotations

import threading
from typing import Any

from dialogue.model.fake import FakeLanguageModel


class HeldModel(FakeLanguageModel):
    """Each call waits until `release` is set (at most 30 s); `entered` tells a call waits."""

    def __init__(self) -> None:
        super().__init__()
        self.entered = threading.Event()
        self.release = threading.Event()

    def _hold(self) -> None:
        self.entered.set()
        if not self.release.wait(timeout=30):
            raise TimeoutError("the test never released the model")

    def score(self, prefix: str, prompt: str, continuations: Any) -> list[float]:
        self._hold()
        return super().score(prefix, prompt, continuations)

    def classify(self, prefix: str, segments: Any, choices: Any) -> list[list[float]]:
        self._hold()
        return super().classify(prefix, segments, choices)

    def generate(self, prefix: str, prompt: str, **kwargs: Any) -> Any:
        self._hold()
        return super().generate(prefix, prompt, **kwargs)
