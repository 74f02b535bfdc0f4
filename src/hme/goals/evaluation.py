"""Evaluation classes of the paper (Table 1, A.3): the goals on which success rates are measured.

Every class is enumerated exactly, for any number of blocks that can hold it. All unspecified
predicates are false and on_table is consistent (a block is on the table unless it is above another):

* ``C1``, ``C2``, ``C3``: coplanar, exactly 1 / 2 / 3 close pairs (any pairs), no stacking;
* ``S2`` ... ``S5``: one stack of 2..5 blocks (close and above only between consecutive blocks);
* ``S2&S2``, ``S2&S3``: two disjoint stacks;
* ``P3``: a pyramid of 3 (two close base blocks, a top block above and close to both);
* ``P3&S2``: a pyramid of 3 and a stack of 2.

For 5 blocks the counts are 10, 45, 120, 20, 60, 60, 120, 30, 60, 120, 120 (765). The paper's global
success rate averages the 10 classes of :data:`GLOBAL_SCORE_CLASSES` (C3 is logged apart).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterator, Sequence
from functools import cache

import numpy as np

from hme.semantics.configuration import Configuration, as_configuration_array, pack_configurations
from hme.semantics.layout import check_n_blocks, n_blocks_from_dim

CLASS_NAMES: tuple[str, ...] = ("C1", "C2", "C3", "S2", "S3", "S2&S2", "S2&S3", "P3", "P3&S2", "S4", "S5")
"""All class names, in the authors' order (``INSTRUCTIONS``); a class id is an index into this tuple."""

GLOBAL_SCORE_CLASSES: tuple[str, ...] = tuple(name for name in CLASS_NAMES if name != "C3")
"""The 10 classes averaged into the paper's global success rate."""

Relations = tuple[tuple[tuple[int, int], ...], tuple[tuple[int, int], ...]]
"""(above pairs, extra close pairs) of one class member."""


def _stack(blocks: Sequence[int]) -> list[tuple[int, int]]:
    """Above pairs of a stack listed top first: blocks[0] on blocks[1] on ..."""
    return [(blocks[j], blocks[j + 1]) for j in range(len(blocks) - 1)]


def _close_members(n_blocks: int, k: int) -> Iterator[Relations]:
    for pairs in itertools.combinations(itertools.combinations(range(n_blocks), 2), k):
        yield (), tuple(pairs)


def _stack_members(*sizes: int) -> Callable[[int], Iterator[Relations]]:
    """Members with disjoint stacks of the given sizes (each stack an ordered tuple of blocks)."""

    def members(n_blocks: int) -> Iterator[Relations]:
        for blocks in itertools.permutations(range(n_blocks), sum(sizes)):
            above: list[tuple[int, int]] = []
            start = 0
            for size in sizes:
                above += _stack(blocks[start : start + size])
                start += size
            yield tuple(above), ()

    return members


def _pyramid(top: int, base: tuple[int, int]) -> Relations:
    return ((top, base[0]), (top, base[1])), (base,)


def _pyramid_members(n_blocks: int) -> Iterator[Relations]:
    for top in range(n_blocks):
        others = [b for b in range(n_blocks) if b != top]
        for base in itertools.combinations(others, 2):
            yield _pyramid(top, base)


def _pyramid_and_stack_members(n_blocks: int) -> Iterator[Relations]:
    for upper, lower in itertools.permutations(range(n_blocks), 2):
        rest = [b for b in range(n_blocks) if b not in (upper, lower)]
        for top in rest:
            others = [b for b in rest if b != top]
            for base in itertools.combinations(others, 2):
                above, close = _pyramid(top, base)
                yield ((upper, lower), *above), close


_CLASS_DEFINITIONS: dict[str, tuple[int, Callable[[int], Iterator[Relations]]]] = {
    # name: (fewest blocks needed, member generator); duplicates (two stacks swapped) are removed later
    "C1": (2, lambda n: _close_members(n, 1)),
    "C2": (3, lambda n: _close_members(n, 2)),
    "C3": (3, lambda n: _close_members(n, 3)),
    "S2": (2, _stack_members(2)),
    "S3": (3, _stack_members(3)),
    "S2&S2": (4, _stack_members(2, 2)),
    "S2&S3": (5, _stack_members(2, 3)),
    "P3": (3, _pyramid_members),
    "P3&S2": (5, _pyramid_and_stack_members),
    "S4": (4, _stack_members(4)),
    "S5": (5, _stack_members(5)),
}


@cache
def _classes(n_blocks: int) -> dict[str, np.ndarray]:
    classes: dict[str, np.ndarray] = {}
    for name in CLASS_NAMES:
        needed, members = _CLASS_DEFINITIONS[name]
        if n_blocks < needed:
            continue
        codes = {
            Configuration.from_relations(n_blocks, above, close).code for above, close in members(n_blocks)
        }
        rows = np.unique(np.array([Configuration(n_blocks, c).to_array() for c in codes]), axis=0)
        rows.setflags(write=False)
        classes[name] = rows
    return classes


def evaluation_classes(n_blocks: int) -> dict[str, np.ndarray]:
    """Class name -> int8 array (count, D) of all its configurations, rows in lexicographic order.

    Classes that cannot exist with ``n_blocks`` blocks are absent. The arrays are read-only.
    """
    return dict(_classes(check_n_blocks(n_blocks)))


def class_names(n_blocks: int) -> tuple[str, ...]:
    """The classes that exist for ``n_blocks`` blocks, in :data:`CLASS_NAMES` order."""
    return tuple(_classes(check_n_blocks(n_blocks)))


def global_score_classes(n_blocks: int) -> tuple[str, ...]:
    """The classes of the global score that exist for ``n_blocks`` blocks."""
    return tuple(name for name in class_names(n_blocks) if name in GLOBAL_SCORE_CLASSES)


def class_counts(n_blocks: int) -> dict[str, int]:
    """Number of configurations of each existing class."""
    return {name: int(rows.shape[0]) for name, rows in _classes(check_n_blocks(n_blocks)).items()}


@cache
def _lookup_table(n_blocks: int) -> tuple[np.ndarray, np.ndarray]:
    """Sorted codes of all class members and their class ids (classes are disjoint)."""
    codes, ids = [], []
    for name, rows in _classes(n_blocks).items():
        codes.append(pack_configurations(rows, check=False))
        ids.append(np.full(rows.shape[0], CLASS_NAMES.index(name), dtype=np.int16))
    all_codes, all_ids = np.concatenate(codes), np.concatenate(ids)
    order = np.argsort(all_codes)
    return all_codes[order], all_ids[order]


def classify_codes(codes: np.ndarray, n_blocks: int) -> np.ndarray:
    """Class ids (int16, -1 for no class) of configuration codes; vectorised."""
    table_codes, table_ids = _lookup_table(check_n_blocks(n_blocks))
    codes = np.asarray(codes, dtype=np.int64)
    position = np.clip(np.searchsorted(table_codes, codes), 0, table_codes.size - 1)
    return np.where(table_codes[position] == codes, table_ids[position], np.int16(-1)).astype(np.int16)


def classify(configurations: np.ndarray) -> np.ndarray:
    """Class ids of a batch (..., D) of ±1 configurations: index into :data:`CLASS_NAMES`, -1 for none."""
    array = as_configuration_array(configurations)
    return classify_codes(pack_configurations(array, check=False), n_blocks_from_dim(array.shape[-1]))


def class_of(configuration: Configuration | np.ndarray) -> str | None:
    """Class name of one configuration, or None when it belongs to no evaluation class."""
    if isinstance(configuration, Configuration):
        class_id = int(classify_codes(np.array([configuration.code]), configuration.n_blocks)[0])
    else:
        class_id = int(classify(np.asarray(configuration)[None])[0])
    return None if class_id < 0 else CLASS_NAMES[class_id]


def count_by_class(configurations: np.ndarray) -> dict[str, int]:
    """How many rows of a (k, D) batch fall in each existing class (classes with no row give 0)."""
    array = as_configuration_array(configurations)
    n_blocks = n_blocks_from_dim(array.shape[-1])
    ids = classify(array.reshape(-1, array.shape[-1]))
    counts = np.bincount(ids[ids >= 0], minlength=len(CLASS_NAMES))
    return {name: int(counts[CLASS_NAMES.index(name)]) for name in class_names(n_blocks)}


def sample_goals(
    n_blocks: int,
    k: int,
    rng: np.random.Generator,
    classes: Sequence[str] | None = None,
    *,
    replace: bool = True,
) -> dict[str, np.ndarray]:
    """Draw ``k`` goals uniformly from each class: name -> int8 array (k, D).

    The paper draws 20 goals per class at each evaluation, each uniformly (so with replacement: C1
    has only 10 members). ``replace=False`` draws distinct goals and needs ``k`` <= the class size.
    Classes are drawn in the order given (default: all existing classes, :data:`CLASS_NAMES` order).
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 0:
        raise ValueError(f"k must be a non-negative int, got {k!r}")
    available = _classes(check_n_blocks(n_blocks))
    names = tuple(available) if classes is None else tuple(classes)
    unknown = [name for name in names if name not in available]
    if unknown:
        raise ValueError(f"no class {unknown} for {n_blocks} blocks; the classes are {list(available)}")
    goals = {}
    for name in names:
        rows = available[name]
        if not replace and k > rows.shape[0]:
            raise ValueError(f"cannot draw {k} distinct goals from class {name} of {rows.shape[0]}")
        chosen = rng.choice(rows.shape[0], size=k, replace=replace)
        goals[name] = rows[chosen].copy()
    return goals


def describe_classes(n_blocks: int) -> dict[str, str]:
    """One example description per class (its first member), for logs and docs."""
    classes = _classes(check_n_blocks(n_blocks))
    return {name: Configuration.from_array(rows[0]).describe() for name, rows in classes.items()}


__all__ = [
    "CLASS_NAMES",
    "GLOBAL_SCORE_CLASSES",
    "class_counts",
    "class_names",
    "class_of",
    "classify",
    "classify_codes",
    "count_by_class",
    "describe_classes",
    "evaluation_classes",
    "global_score_classes",
    "sample_goals",
]
