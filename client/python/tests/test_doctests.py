"""The docstring examples of every module of the ``sideslip`` package, run
with :mod:`doctest` against the package that ``import sideslip`` finds: the
source tree after an editable install, site-packages after a plain one."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import sideslip

MODULES = ["sideslip"] + sorted(
    info.name for info in pkgutil.walk_packages(sideslip.__path__, "sideslip.")
)


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples_pass(name: str) -> None:
    module = importlib.import_module(name)
    result = doctest.testmod(module, verbose=False, report=True)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples in {name} failed"


def test_the_package_has_examples() -> None:
    attempted = 0
    for name in MODULES:
        finder = doctest.DocTestFinder()
        attempted += sum(len(t.examples) for t in finder.find(importlib.import_module(name)))
    assert attempted >= 10, f"only {attempted} docstring examples found in {MODULES}"
