"""benchmarks/cross_cpu_probe.py: every part its docstring lists is hashed, and two probes in one process
give the same hashes (a hash that changed between runs on one machine could not point at a layer)."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import cross_cpu_probe


def _documented_parts() -> list[str]:
    doc = cross_cpu_probe.__doc__ or ""
    items = re.findall(r"^- (.+?): ", doc, flags=re.MULTILINE)
    return [name for item in items for name in re.findall(r"``(\w+)``", item)]


def test_the_inputs_are_exact_grid_values() -> None:
    values = cross_cpu_probe.exact_uniform(np.random.default_rng(0), (1000,), -1.0, 1.0)
    assert values.min() >= -1.0 and values.max() < 1.0
    steps = (values + 1.0) / 2.0 * 2**20
    np.testing.assert_array_equal(steps, np.round(steps))


def test_every_documented_part_is_hashed_and_repeats_in_one_process() -> None:
    first = cross_cpu_probe.probe()
    assert list(first) == _documented_parts()
    assert all(re.fullmatch(r"[0-9a-f]{12}", value) for value in first.values())
    assert cross_cpu_probe.probe() == first
