"""The examples in the docstrings of every module of the imported spacempc (editable or plainly
installed), as ``pytest --doctest-modules`` would run them."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import spacempc

# solver/core is a template copied next to each problem's generated kernels (see codegen)
_SKIP = ("spacempc.solver.core", "spacempc.__main__")


def _has_examples(name: str) -> bool:
    try:
        mod = importlib.import_module(name)
    except ImportError:  # an optional dependency is missing: let the test say so
        return True
    return any(t.examples for t in doctest.DocTestFinder(exclude_empty=True).find(mod, name))


def _modules() -> list[str]:
    names = ["spacempc"]
    for info in pkgutil.walk_packages(spacempc.__path__, prefix="spacempc."):
        if not info.name.startswith(_SKIP):
            names.append(info.name)
    return sorted(n for n in names if _has_examples(n))


@pytest.mark.parametrize("name", _modules())
def test_docstring_examples(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # an example that writes files writes them here
    mod = importlib.import_module(name)
    finder = doctest.DocTestFinder(exclude_empty=True)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    tests = [t for t in finder.find(mod, name) if t.examples]
    if not tests:
        pytest.skip("no examples")
    for t in tests:
        runner.run(t)
    result = runner.summarize(verbose=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples failed in {name}"
