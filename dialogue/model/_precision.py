"""Which precision the model runs in on this CPU.

bfloat16 halves the bytes to read and, on a CPU with bfloat16 matrix instructions (AVX-512 or
AMX on x86), runs a parse in about 70 ms. On a CPU without them (AVX2 only: many AMD EPYC and
older Intel parts) torch falls back to a scalar bfloat16 product: measured on a 2-core AVX2
EPYC, one 60-token forward took 1.33 s in bfloat16 autocast against 0.33 s in float32, and a
training step 331 s against 10 s. So `"auto"`, the default, is bfloat16 only where torch's
oneDNN backend says bfloat16 is fast here, and float32 elsewhere.
"""

from __future__ import annotations

from functools import cache
from typing import Literal

from dialogue._errors import ModelError

Precision = Literal["bfloat16", "float32"]
Dtype = Literal["auto", "bfloat16", "float32"]
DTYPES: tuple[Dtype, ...] = ("auto", "bfloat16", "float32")


@cache
def fast_bfloat16() -> bool:
    """Whether this CPU multiplies bfloat16 matrices at speed (torch's own test for taking its
    oneDNN bfloat16 path). A torch without the test counts as no: float32 is never slow."""
    import torch

    check = getattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", None)
    if check is None:
        return False
    try:
        return bool(check())
    except RuntimeError:
        return False


def check_dtype(dtype: str) -> Dtype:
    """`dtype`, once it is known to be one of `DTYPES` (a check that needs no torch)."""
    if dtype not in DTYPES:
        raise ModelError(f"dtype must be 'auto', 'bfloat16' or 'float32', got {dtype!r}")
    return dtype  # type: ignore[return-value]


def resolve_dtype(dtype: str) -> Precision:
    """The precision `dtype` names: `"auto"` is bfloat16 where it is fast here, else float32."""
    if check_dtype(dtype) == "auto":
        return "bfloat16" if fast_bfloat16() else "float32"
    return dtype  # type: ignore[return-value]
