"""The examples in the engine's docstrings run and print what they say."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import inference

MODULES = sorted(m.name for m in pkgutil.walk_packages(inference.__path__, "inference."))


def test_the_engine_has_docstring_examples():
    found = 0
    for name in MODULES:
        found += len(doctest.DocTestFinder().find(importlib.import_module(name)))
    assert found > 0


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples_run(name):
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
    assert result.failed == 0
