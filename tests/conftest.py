"""Suite-wide collection order: the tests marked ``slow`` run first (``slow(first=True)`` before them).

The suite runs on every core (``-n auto`` in pyproject.toml, pytest-xdist), handing tests to workers in
collection order. Starting the longest ones first keeps one of them from being left alone at the end while
the other workers idle; everything else keeps its order.
"""

from __future__ import annotations

import pytest


def _rank(item: pytest.Item) -> int:
    marker = item.get_closest_marker("slow")
    if marker is None:
        return 2
    return 0 if marker.kwargs.get("first", False) else 1


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Move the items marked ``slow`` to the front, stably."""
    items.sort(key=_rank)
