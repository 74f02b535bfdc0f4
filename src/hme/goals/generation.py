"""Generators of the social partner's goal spaces (paper A.2; docs/authors_code.md §2.2, §11.2).

* **oracle**: a simplified 3-D grid world. Blocks start far apart on the floor; a move takes a top
  block (nothing above it) and drops it on one of 4 x 36 cells; it falls until it lands on the floor
  or on blocks whose footprint overlaps it by more than half its area (an overlap in (0, 0.5] is
  unstable and the move is skipped). A breadth-first search over grid states records each state
  whose configuration is new *up to a relabelling of the blocks* and links it to its parent: a tree
  of configuration classes. Relabelling every tree node and edge by all N! permutations gives the
  graph (undirected). Classes are told apart by the exact canonical form (lexicographic minimum over
  the relabellings): 13 086 nodes / 16 000 edges for 5 blocks.
* **oracle-wl**: the same search, but classes told apart by the Weisfeiler-Lehman hash that the
  authors used (networkx 2.x ``weisfeiler_lehman_graph_hash`` of the predicate multigraph, re-implemented
  here because networkx >= 3 refuses multigraphs and changed the directed hash). WL merges 4
  non-isomorphic classes, which reproduces the paper's 12 666 nodes / 15 520 edges.
* **minimal**: for every order of the blocks, the path coplanar -> stack of 2 -> ... -> stack of N,
  built bottom-up, edges directed towards the larger stack: 321 nodes / 320 edges for 5 blocks.

Each generator returns sorted node codes and an edge array of node indices; the order of the search
(top blocks in the order they were last placed, cells x-major) follows the authors' simulator.
Grid coordinates are integers in tenths of a cell, so every overlap and distance test is exact.
"""

from __future__ import annotations

import itertools
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass
from hashlib import blake2b

import numpy as np

from hme.semantics.configuration import (
    Configuration,
    block_permutations,
    canonical_codes,
    pack_configurations,
    relabel_configurations,
    unpack_configurations,
)
from hme.semantics.layout import check_n_blocks, layout

# Grid world, in tenths of the authors' units: a block is 9 x 9 wide and one level (10) high.
BLOCK_WIDTH = 9
LEVEL_HEIGHT = 10
CELL_X = np.arange(0, 20, 5, dtype=np.int64)  # authors: arange(0, 2, 0.5)
CELL_Z = np.arange(0, 180, 5, dtype=np.int64)  # authors: arange(0, 18, 0.5)
START_Z = (0, 35, 70, 105, 140, 175)  # authors' "remote places" (0, 0), (0, 3.5), ... (x = 0)
STABLE_AREA = 50  # overlap area (hundredths) above which a dropped block rests on the blocks below
CLOSE_DIST2 = 296  # (1 + 1.4**2) * 100: squared distance below which two blocks are close
ABOVE_DIST2 = 190  # 1.9 * 100: squared distance below which a block one level up is above


@dataclass(frozen=True)
class GeneratedSpace:
    """Raw output of a generator: sorted node codes, edges as node-index pairs, and the search tree."""

    n_blocks: int
    codes: np.ndarray  # (V,) int64, sorted
    edges: np.ndarray  # (E, 2) int64 node indices; undirected edges once with u < v; sorted rows
    directed: bool
    tree_codes: np.ndarray  # (R,) int64: one representative configuration per class (oracle), else all nodes
    tree_edges: np.ndarray  # (R - 1, 2) int64 indices into tree_codes (parent, child)


# ----------------------------------------------------------------------------------------------------
# Grid world
# ----------------------------------------------------------------------------------------------------


def _cells() -> tuple[np.ndarray, np.ndarray]:
    cx, cz = np.meshgrid(CELL_X, CELL_Z, indexing="ij")  # x-major, like itertools.product
    return cx.ravel(), cz.ravel()


def grid_configurations(level: np.ndarray, x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Configurations (..., D) of grid states given as (..., N) integer level / x / z arrays."""
    n_blocks = level.shape[-1]
    lay = layout(n_blocks)
    dl = LEVEL_HEIGHT * (level[..., :, None] - level[..., None, :])
    dist2 = dl**2 + (x[..., :, None] - x[..., None, :]) ** 2 + (z[..., :, None] - z[..., None, :]) ** 2
    close = dist2 < CLOSE_DIST2
    above = (level[..., :, None] - 1 == level[..., None, :]) & (dist2 < ABOVE_DIST2)
    cp, ap = lay.close_pair_array, lay.above_pair_array
    truth = np.concatenate(
        [close[..., cp[:, 0], cp[:, 1]], above[..., ap[:, 0], ap[:, 1]], level == 0], axis=-1
    )
    return np.where(truth, np.int8(1), np.int8(-1))


def _children(
    level: np.ndarray, x: np.ndarray, z: np.ndarray, order: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """All stable one-move successors of one grid state, in the authors' order.

    Returns (moved block, landing level, x, z) for each child, each of shape (C,).
    """
    n_blocks = level.shape[0]
    cx, cz = _cells()
    dist2 = (
        (LEVEL_HEIGHT * (level[:, None] - level[None, :])) ** 2
        + (x[:, None] - x[None, :]) ** 2
        + (z[:, None] - z[None, :]) ** 2
    )
    covered = ((level[:, None] - 1 == level[None, :]) & (dist2 < ABOVE_DIST2)).any(axis=0)  # something above
    tops = order[~covered[order]]  # top blocks, in insertion order
    # overlap area of the dropped footprint with every other block: (tops, cells, blocks)
    ox = np.maximum(0, BLOCK_WIDTH - np.abs(cx[:, None] - x[None, :]))
    oz = np.maximum(0, BLOCK_WIDTH - np.abs(cz[:, None] - z[None, :]))
    area = np.broadcast_to(ox * oz, (tops.size, cx.size, n_blocks)).copy()
    area[np.arange(tops.size), :, tops] = 0  # the moved block was removed first
    per_level = area @ (level[:, None] == np.arange(n_blocks)[None, :]).astype(np.int64)  # (tops, cells, lvl)
    touched = per_level > 0
    any_touch = touched.any(axis=-1)
    highest = n_blocks - 1 - np.argmax(touched[..., ::-1], axis=-1)
    support = np.take_along_axis(per_level, highest[..., None], axis=-1)[..., 0]
    stable = ~any_touch | (support > STABLE_AREA)
    landing = np.where(any_touch, highest + 1, 0)
    moved = np.broadcast_to(tops[:, None], stable.shape)
    cells_x = np.broadcast_to(cx[None, :], stable.shape)
    cells_z = np.broadcast_to(cz[None, :], stable.shape)
    return moved[stable], landing[stable], cells_x[stable], cells_z[stable]


# ----------------------------------------------------------------------------------------------------
# Class keys
# ----------------------------------------------------------------------------------------------------


def _hash_label(label: str) -> str:
    return blake2b(label.encode("ascii"), digest_size=16).hexdigest()


def wl_hash(configuration: np.ndarray) -> str:
    """The authors' class key: networkx 2.x ``weisfeiler_lehman_graph_hash`` (3 iterations, degree labels)
    of the predicate multigraph (``above(a, b)``: edge a->b; ``close(a, b)``: edges a->b and b->a;
    blocks without any true predicate left out).
    """
    config = Configuration.from_array(configuration)
    degree: Counter[int] = Counter()
    successors: dict[int, set[int]] = {}
    for a, b in config.close_relations():
        degree[a] += 2
        degree[b] += 2
        successors.setdefault(a, set()).add(b)
        successors.setdefault(b, set()).add(a)
    for a, b in config.above_relations():
        degree[a] += 1
        degree[b] += 1
        successors.setdefault(a, set()).add(b)
        successors.setdefault(b, set())
    labels = {node: str(degree[node]) for node in successors}
    histogram: list[tuple[str, int]] = []
    for _ in range(3):
        labels = {
            node: _hash_label(labels[node] + "".join(sorted(labels[s] for s in successors[node])))
            for node in labels
        }
        histogram.extend(sorted(Counter(labels.values()).items()))
    return _hash_label(str(tuple(histogram)))


class _ClassKeys:
    """Maps configuration codes to integer class keys (exact canonical form, or WL hash classes)."""

    def __init__(self, n_blocks: int, dedup: str) -> None:
        if dedup not in ("exact", "wl"):
            raise ValueError(f"dedup must be 'exact' or 'wl', got {dedup!r}")
        self.n_blocks = n_blocks
        self.dedup = dedup
        self._key_of_code: dict[int, int] = {}
        self._wl_ids: dict[str, int] = {}

    def __call__(self, codes: np.ndarray) -> np.ndarray:
        unique = np.unique(codes)
        fresh = np.array([c for c in unique.tolist() if c not in self._key_of_code], dtype=np.int64)
        if fresh.size:
            configs = unpack_configurations(fresh, self.n_blocks)
            if self.dedup == "exact":
                keys = canonical_codes(configs).tolist()
            else:
                keys = [self._wl_ids.setdefault(wl_hash(c), len(self._wl_ids)) for c in configs]
            self._key_of_code.update(zip(fresh.tolist(), keys, strict=True))
        lookup = np.array([self._key_of_code[c] for c in unique.tolist()], dtype=np.int64)
        return lookup[np.searchsorted(unique, codes)]


# ----------------------------------------------------------------------------------------------------
# Generators
# ----------------------------------------------------------------------------------------------------


def class_tree(n_blocks: int, dedup: str = "exact") -> tuple[np.ndarray, np.ndarray]:
    """Breadth-first search of the grid world over configuration classes.

    Returns the representative codes (R,) in discovery order and the tree edges (R - 1, 2).
    """
    n_blocks = check_n_blocks(n_blocks)
    keys = _ClassKeys(n_blocks, dedup)
    level = np.zeros(n_blocks, dtype=np.int64)
    x = np.zeros(n_blocks, dtype=np.int64)
    z = np.array(START_Z[:n_blocks], dtype=np.int64)
    order = np.arange(n_blocks)
    start_code = int(pack_configurations(grid_configurations(level, x, z), check=False))
    if start_code != Configuration.coplanar(n_blocks).code:
        raise AssertionError("the grid world does not start coplanar")
    seen = {int(keys(np.array([start_code]))[0])}
    representatives = [start_code]
    tree_edges: list[tuple[int, int]] = []
    queue = deque([(0, level, x, z, order)])
    while queue:
        parent, level, x, z, order = queue.popleft()
        moved, new_level, new_x, new_z = _children(level, x, z, order)
        count = moved.size
        rows = np.arange(count)
        child_level = np.broadcast_to(level, (count, n_blocks)).copy()
        child_x = np.broadcast_to(x, (count, n_blocks)).copy()
        child_z = np.broadcast_to(z, (count, n_blocks)).copy()
        child_level[rows, moved], child_x[rows, moved], child_z[rows, moved] = new_level, new_x, new_z
        codes = pack_configurations(grid_configurations(child_level, child_x, child_z), check=False)
        child_keys = keys(codes)
        _, first = np.unique(child_keys, return_index=True)
        for i in np.sort(first).tolist():
            key = int(child_keys[i])
            if key in seen:
                continue
            seen.add(key)
            node = len(representatives)
            representatives.append(int(codes[i]))
            tree_edges.append((parent, node))
            child_order = np.append(order[order != moved[i]], moved[i])  # re-added block goes last
            queue.append((node, child_level[i], child_x[i], child_z[i], child_order))
    return np.array(representatives, dtype=np.int64), np.array(tree_edges, dtype=np.int64).reshape(-1, 2)


def _index_edges(codes: np.ndarray, edge_codes: np.ndarray, directed: bool) -> np.ndarray:
    """Unique edges as index pairs into the sorted ``codes`` (undirected: u < v), rows sorted."""
    edges = np.searchsorted(codes, edge_codes)
    if not directed:
        edges = np.sort(edges, axis=1)
    return np.unique(edges, axis=0).reshape(-1, 2)


def generate_oracle(n_blocks: int, dedup: str = "exact") -> GeneratedSpace:
    """The oracle goal space: the class tree relabelled by every block permutation (undirected)."""
    tree_codes, tree_edges = class_tree(n_blocks, dedup)
    perms = block_permutations(n_blocks)
    relabelled = pack_configurations(
        relabel_configurations(unpack_configurations(tree_codes, n_blocks), perms), check=False
    )  # (R, P)
    codes = np.unique(relabelled)
    edge_codes = np.stack([relabelled[tree_edges[:, 0]], relabelled[tree_edges[:, 1]]], axis=-1).reshape(
        -1, 2
    )
    edges = _index_edges(codes, edge_codes, directed=False)
    return GeneratedSpace(n_blocks, codes, edges, False, tree_codes, tree_edges)


def generate_minimal(n_blocks: int) -> GeneratedSpace:
    """The minimal goal space: coplanar -> stack of 2 -> ... -> stack of N for every block order."""
    n_blocks = check_n_blocks(n_blocks)
    paths = []
    for stack in itertools.permutations(range(n_blocks)):  # stack[0] is the base
        above = [(stack[j + 1], stack[j]) for j in range(n_blocks - 1)]
        paths.append([Configuration.from_relations(n_blocks, above[:k]).code for k in range(n_blocks)])
    path_codes = np.array(paths, dtype=np.int64)  # (N!, N)
    codes = np.unique(path_codes)
    edge_codes = np.stack([path_codes[:, :-1], path_codes[:, 1:]], axis=-1).reshape(-1, 2)
    edges = _index_edges(codes, edge_codes, directed=True)
    return GeneratedSpace(n_blocks, codes, edges, True, codes, edges)


GENERATORS: dict[str, Callable[[int], GeneratedSpace]] = {
    "oracle": lambda n: generate_oracle(n, "exact"),
    "oracle-wl": lambda n: generate_oracle(n, "wl"),
    "minimal": generate_minimal,
}
"""Goal-space name -> generator for N blocks."""

GENERATOR_VERSION = 1
"""Bumped whenever a generator's output changes, so that stale cache files are regenerated."""
