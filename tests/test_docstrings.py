"""Every public docstring's ``Examples:`` block runs and prints what it says."""

import doctest
import importlib
import pkgutil

import pytest

import torchrl_dsc

MODULES = sorted(
    m.name
    for m in pkgutil.walk_packages(torchrl_dsc.__path__, prefix="torchrl_dsc.")
    if not m.name.endswith("__main__")
)


@pytest.mark.parametrize("name", MODULES)
def test_examples_run(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE, verbose=False)
    assert result.failed == 0, f"{result.failed} doctest example(s) failed in {name}"
