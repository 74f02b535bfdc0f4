"""Evaluation classes (paper Table 1, A.3): counts, definitions, disjointness, classification, sampling."""

from __future__ import annotations

import numpy as np
import pytest

from hme.goals import (
    CLASS_NAMES,
    GLOBAL_SCORE_CLASSES,
    class_counts,
    class_of,
    classify,
    count_by_class,
    evaluation_classes,
    global_score_classes,
    sample_goals,
)
from hme.semantics.configuration import Configuration, pack_configurations, valid_configurations

EXPECTED_COUNTS = {
    2: {"C1": 1, "S2": 2},
    3: {"C1": 3, "C2": 3, "C3": 1, "S2": 6, "S3": 6, "P3": 3},
    4: {"C1": 6, "C2": 15, "C3": 20, "S2": 12, "S3": 24, "S2&S2": 12, "P3": 12, "S4": 24},
    5: {
        "C1": 10,
        "C2": 45,
        "C3": 120,
        "S2": 20,
        "S3": 60,
        "S2&S2": 60,
        "S2&S3": 120,
        "P3": 30,
        "P3&S2": 60,
        "S4": 120,
        "S5": 120,
    },
}


def shape_of(config: Configuration) -> str | None:
    """An independent reading of a configuration's class from its relations (None if it has none)."""
    above = config.above_relations()
    close = {frozenset(p) for p in config.close_relations()}
    if not config.is_valid():
        return None
    if not above:
        return f"C{len(close)}" if 1 <= len(close) <= 3 else None
    supports: dict[int, list[int]] = {}
    for upper, lower in above:
        supports.setdefault(upper, []).append(lower)
    carried = {lower for _, lower in above}
    parts, used_close = [], set()
    for top in sorted(set(supports) - carried):  # blocks nothing rests on
        below = supports[top]
        if len(below) == 2 and all(b not in supports for b in below):  # a pyramid of 3
            base = frozenset(below)
            if base not in close or any(sum(b == lower for _, lower in above) != 1 for b in below):
                return None
            parts.append("P3")
            used_close |= {frozenset((top, below[0])), frozenset((top, below[1])), base}
            continue
        height, block = 1, top
        while block in supports:
            if len(supports[block]) != 1:
                return None
            lower = supports[block][0]
            if sum(lower == b for _, b in above) != 1:
                return None
            used_close.add(frozenset((block, lower)))
            block, height = lower, height + 1
        parts.append(f"S{height}")
    if close != used_close:
        return None
    return "&".join(sorted(parts, key=lambda p: (p[0] != "P", p)))


@pytest.mark.parametrize("n_blocks", [2, 3, 4, 5])
def test_counts(n_blocks: int) -> None:
    assert class_counts(n_blocks) == EXPECTED_COUNTS[n_blocks]
    classes = evaluation_classes(n_blocks)
    assert list(classes) == [name for name in CLASS_NAMES if name in EXPECTED_COUNTS[n_blocks]]
    assert {name: rows.shape[0] for name, rows in classes.items()} == EXPECTED_COUNTS[n_blocks]


def test_five_blocks_total_and_global_score_classes() -> None:
    assert sum(class_counts(5).values()) == 765
    assert GLOBAL_SCORE_CLASSES == ("C1", "C2", "S2", "S3", "S2&S2", "S2&S3", "P3", "P3&S2", "S4", "S5")
    assert global_score_classes(5) == GLOBAL_SCORE_CLASSES
    assert global_score_classes(3) == ("C1", "C2", "S2", "S3", "P3")


@pytest.mark.parametrize("n_blocks", [2, 3, 4, 5])
def test_members_satisfy_their_definition(n_blocks: int) -> None:
    for name, rows in evaluation_classes(n_blocks).items():
        assert rows.dtype == np.int8 and set(np.unique(rows).tolist()) <= {-1, 1}
        assert not rows.flags.writeable
        codes = pack_configurations(rows)
        assert np.all(np.diff(codes) > 0), f"{name}: rows not in strict lexicographic order"
        assert valid_configurations(rows, resting=True).all(), f"{name}: on_table inconsistent"
        shapes = {shape_of(Configuration.from_array(r)) for r in rows}
        assert shapes == {name}, f"{name} members read as {shapes}"


@pytest.mark.parametrize("n_blocks", [3, 4, 5])
def test_classes_are_disjoint_and_classified(n_blocks: int) -> None:
    classes = evaluation_classes(n_blocks)
    every = np.concatenate(list(classes.values()))
    assert np.unique(pack_configurations(every)).size == every.shape[0]
    for name, rows in classes.items():
        assert (classify(rows) == CLASS_NAMES.index(name)).all()
        assert class_of(rows[0]) == name
        assert class_of(Configuration.from_array(rows[-1])) == name
    assert count_by_class(every) == class_counts(n_blocks)


def test_non_members_are_unclassified() -> None:
    outside = [
        Configuration.coplanar(5),
        Configuration.from_relations(5, close=[(0, 1), (1, 2), (2, 3), (3, 4)]),  # 4 close pairs
        Configuration.from_relations(
            5, above=[(1, 0), (2, 1)], close=[(0, 2)]
        ),  # a stack with an extra close
        Configuration.from_relations(5, above=[(1, 0)], close=[(3, 4)]),  # a stack and a close pair
        Configuration.from_relations(5, above=[(2, 0), (2, 1)]),  # a pyramid whose base is apart
        Configuration.from_relations(5, above=[(1, 0)], held=[3]),  # a block in the air
    ]
    assert [class_of(c) for c in outside] == [None] * len(outside)
    ids = classify(np.stack([c.to_array() for c in outside]))
    assert ids.tolist() == [-1] * len(outside)


def test_sampling_is_uniform_deterministic_and_in_class() -> None:
    goals = sample_goals(5, 20, np.random.default_rng(0))
    assert list(goals) == list(EXPECTED_COUNTS[5])
    for name, rows in goals.items():
        assert rows.shape == (20, 35) and rows.dtype == np.int8
        assert (classify(rows) == CLASS_NAMES.index(name)).all()
    again = sample_goals(5, 20, np.random.default_rng(0))
    assert all(np.array_equal(goals[k], again[k]) for k in goals)
    many = sample_goals(5, 20_000, np.random.default_rng(1), classes=["C1"])["C1"]
    _, counts = np.unique(pack_configurations(many), return_counts=True)
    assert counts.size == 10 and counts.min() > 1800 and counts.max() < 2200  # 2000 expected, sd ~42
    distinct = sample_goals(5, 10, np.random.default_rng(2), classes=["C1"], replace=False)["C1"]
    assert np.unique(pack_configurations(distinct)).size == 10


def test_sampling_errors() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="no class"):
        sample_goals(3, 1, rng, classes=["S5"])
    with pytest.raises(ValueError, match="distinct"):
        sample_goals(5, 11, rng, classes=["C1"], replace=False)
    with pytest.raises(TypeError, match="Generator"):
        sample_goals(5, 1, np.random.RandomState(0))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="k must be"):
        sample_goals(5, -1, rng)
    with pytest.raises(ValueError, match=r"2\.\.5"):
        evaluation_classes(6)
