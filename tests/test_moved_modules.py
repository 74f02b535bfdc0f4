"""The module paths of the last release still import, for one release, as the modules at their new
paths (one module object, not a copy), with a DeprecationWarning naming the new path."""

from __future__ import annotations

import importlib
import sys

import pytest

import hme  # noqa: F401  (installs the finder)
from hme.moved import MOVED


@pytest.mark.parametrize(("old", "new"), sorted(MOVED.items()))
def test_an_old_path_warns_and_is_the_new_module(old: str, new: str) -> None:
    for name in [name for name in sys.modules if name == old or name.startswith(old + ".")]:
        del sys.modules[name]
    with pytest.warns(DeprecationWarning, match=f"{old} moved to {new}"):
        module = importlib.import_module(old)
    assert module is importlib.import_module(new)


def test_old_paths_do_not_shadow_real_modules() -> None:
    for old, new in MOVED.items():
        assert importlib.util.find_spec(new) is not None, f"{new} (the new home of {old}) does not exist"
    for name in MOVED:
        parent = name.rpartition(".")[0]
        if parent in MOVED:  # an old package's modules live under its new name
            continue
        spec = importlib.machinery.PathFinder.find_spec(name, importlib.import_module(parent).__path__)
        assert spec is None, f"{name} is a real module again; drop it from hme.moved.MOVED"
