"""Which precision "auto" picks: bfloat16 only where this CPU multiplies it fast."""

from __future__ import annotations

from pathlib import Path

import pytest

from dialogue._errors import ModelError
from dialogue.model import _precision
from dialogue.model._precision import check_dtype, fast_bfloat16, resolve_dtype

CPUINFO = Path("/proc/cpuinfo")


def _x86_flags() -> set[str] | None:
    if not CPUINFO.is_file():
        return None
    for line in CPUINFO.read_text().splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return None


def test_auto_is_bfloat16_exactly_where_it_is_fast(monkeypatch):
    monkeypatch.setattr(_precision, "fast_bfloat16", lambda: True)
    assert resolve_dtype("auto") == "bfloat16"
    monkeypatch.setattr(_precision, "fast_bfloat16", lambda: False)
    assert resolve_dtype("auto") == "float32"


@pytest.mark.parametrize("dtype", ["bfloat16", "float32"])
def test_a_named_precision_is_kept_on_any_cpu(monkeypatch, dtype):
    for fast in (True, False):
        monkeypatch.setattr(_precision, "fast_bfloat16", lambda fast=fast: fast)
        assert resolve_dtype(dtype) == dtype


@pytest.mark.parametrize("bad", ["float16", "bf16", "", "AUTO"])
def test_a_bad_dtype_is_named(bad):
    with pytest.raises(ModelError, match=f"got {bad!r}"):
        check_dtype(bad)
    with pytest.raises(ModelError, match=f"got {bad!r}"):
        resolve_dtype(bad)


@pytest.mark.parametrize("quantize", [False, True])
def test_a_load_names_a_bad_dtype_before_reading_anything(quantize):
    from dialogue.model.torch_backend import load_model

    with pytest.raises(ModelError, match="got 'float8'"):
        load_model(dtype="float8", quantize=quantize)  # type: ignore[arg-type]


def test_the_cpu_test_agrees_with_the_cpu_flags():
    """torch takes its fast bfloat16 path on x86 CPUs with the AVX-512 core set (BW, VL, DQ);
    an AVX2-only CPU (where bfloat16 measured 4 times slower than float32) must read as slow."""
    flags = _x86_flags()
    if flags is None or "avx2" not in flags:
        pytest.skip("not an x86 Linux CPU")
    avx512_core = {"avx512bw", "avx512vl", "avx512dq"} <= flags
    assert fast_bfloat16() is avx512_core


def test_the_service_setting_refuses_a_bad_dtype():
    from pydantic import ValidationError

    from dialogue.service.settings import Settings

    assert Settings().model_dtype == "auto"
    with pytest.raises(ValidationError, match="model_dtype"):
        Settings(model_dtype="float16")
