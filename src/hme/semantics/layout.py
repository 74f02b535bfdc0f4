"""The canonical layout of a semantic configuration, and the predicates that fill it.

A configuration of N blocks is a vector in {-1, +1}^D with D = N(N-1)/2 + N(N-1) + N:

* ``close(i, j)`` for every unordered pair, in ``itertools.combinations`` order;
* ``above(i, j)`` ("i is above j") for every ordered pair, in ``itertools.permutations`` order;
* ``on_table(i)`` for every block.

This is the layout of the authors' 5-block environment (35-D); every module of ``hme`` uses it.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from functools import cache

import numpy as np

MIN_BLOCKS = 2
MAX_BLOCKS = 5

CLOSE_THRESHOLD = 0.09
"""3-D centre distance below which two blocks are ``close`` (authors' PREDICATE_THRESHOLD)."""
ABOVE_XY_THRESHOLD = 0.05
"""Horizontal centre distance below which a block can be ``above`` another."""
ABOVE_Z_RANGE = (0.03, 0.06)
"""Open interval of z_i - z_j for ``above(i, j)``."""
ON_TABLE_Z = 0.426
"""A block whose centre is at most this high rests on the table (table top 0.40, half-size 0.025)."""
ON_TABLE_Z_RANGE = (ON_TABLE_Z, 0.465)
"""Closed interval of the ``on_table`` thresholds a world may perceive with: from the authors' value to 1 cm
below a block stacked on a resting one (0.475), whose ``on_table`` must stay false."""


def check_on_table_z(on_table_z: float) -> float:
    """Return ``on_table_z`` as a float, or raise ``ValueError`` if it is outside :data:`ON_TABLE_Z_RANGE`."""
    low, high = ON_TABLE_Z_RANGE
    if isinstance(on_table_z, bool) or not isinstance(on_table_z, int | float | np.floating):
        raise ValueError(f"on_table_z must be a number in [{low}, {high}] (m), got {on_table_z!r}")
    if not low <= float(on_table_z) <= high:
        raise ValueError(
            f"on_table_z must be in [{low}, {high}] (m): above a resting block's centre (0.425) and below a "
            f"stacked one's (0.475); got {on_table_z}"
        )
    return float(on_table_z)


def check_n_blocks(n_blocks: int) -> int:
    """Return ``n_blocks`` as an int, or raise ``ValueError`` if it is not in 2..5."""
    if isinstance(n_blocks, bool) or not isinstance(n_blocks, int | np.integer):
        raise ValueError(f"n_blocks must be an integer in {MIN_BLOCKS}..{MAX_BLOCKS}, got {n_blocks!r}")
    if not MIN_BLOCKS <= int(n_blocks) <= MAX_BLOCKS:
        raise ValueError(f"n_blocks must be in {MIN_BLOCKS}..{MAX_BLOCKS}, got {n_blocks}")
    return int(n_blocks)


@dataclass(frozen=True)
class Layout:
    """Index tables of the configuration vector for ``n_blocks`` blocks."""

    n_blocks: int
    close_pairs: tuple[tuple[int, int], ...]
    above_pairs: tuple[tuple[int, int], ...]

    @property
    def n_close(self) -> int:
        return len(self.close_pairs)

    @property
    def n_above(self) -> int:
        return len(self.above_pairs)

    @property
    def dim(self) -> int:
        """Length D of the configuration vector."""
        return self.n_close + self.n_above + self.n_blocks

    @property
    def close_slice(self) -> slice:
        return slice(0, self.n_close)

    @property
    def above_slice(self) -> slice:
        return slice(self.n_close, self.n_close + self.n_above)

    @property
    def on_table_slice(self) -> slice:
        return slice(self.n_close + self.n_above, self.dim)

    def close_index(self, i: int, j: int) -> int:
        """Index of ``close(i, j)`` (order of i, j does not matter)."""
        a, b = (i, j) if i < j else (j, i)
        return self.close_pairs.index((a, b))

    def above_index(self, i: int, j: int) -> int:
        """Index of ``above(i, j)``: block i above block j."""
        return self.n_close + self.above_pairs.index((i, j))

    def on_table_index(self, i: int) -> int:
        return self.n_close + self.n_above + i

    @property
    def object_masks(self) -> np.ndarray:
        """Boolean (N, D) array: entry [i, d] is true when predicate d involves block i.

        Each block owns (N-1) close, 2(N-1) above and one on_table entries: the per-object
        slices of the "incremental" reward and of multi-criteria HER.
        """
        return _object_masks(self.n_blocks)

    @property
    def close_pair_array(self) -> np.ndarray:
        """(n_close, 2) int array of the close pairs."""
        return np.asarray(self.close_pairs, dtype=np.int64).reshape(-1, 2)

    @property
    def above_pair_array(self) -> np.ndarray:
        """(n_above, 2) int array of the ordered (upper, lower) pairs."""
        return np.asarray(self.above_pairs, dtype=np.int64).reshape(-1, 2)


@cache
def layout(n_blocks: int) -> Layout:
    """The configuration layout for ``n_blocks`` blocks (cached)."""
    n = check_n_blocks(n_blocks)
    return Layout(
        n_blocks=n,
        close_pairs=tuple(itertools.combinations(range(n), 2)),
        above_pairs=tuple(itertools.permutations(range(n), 2)),
    )


def configuration_dim(n_blocks: int) -> int:
    """D = N(N-1)/2 + N(N-1) + N."""
    return layout(n_blocks).dim


@cache
def _object_masks(n_blocks: int) -> np.ndarray:
    lay = layout(n_blocks)
    masks = np.zeros((n_blocks, lay.dim), dtype=bool)
    for k, (i, j) in enumerate(lay.close_pairs):
        masks[i, k] = masks[j, k] = True
    for k, (i, j) in enumerate(lay.above_pairs):
        masks[i, lay.n_close + k] = masks[j, lay.n_close + k] = True
    for i in range(n_blocks):
        masks[i, lay.on_table_index(i)] = True
    masks.setflags(write=False)
    return masks


def configurations_from_positions(positions: np.ndarray, on_table_z: float = ON_TABLE_Z) -> np.ndarray:
    """Semantic configurations of block centre positions, vectorised over any batch.

    Args:
        positions: array of shape (..., N, 3), world coordinates of the N block centres.
        on_table_z: highest centre (m) of a block that is ``on_table`` (the authors' 0.426 by default; a
            trainer option may raise it, :func:`check_on_table_z` gives the range).

    Returns:
        int8 array of shape (..., D) with entries in {-1, +1}.
    """
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim < 2 or positions.shape[-1] != 3:
        raise ValueError(f"positions must have shape (..., N, 3), got {positions.shape}")
    lay = layout(positions.shape[-2])
    cp = lay.close_pair_array
    ap = lay.above_pair_array
    dist = np.linalg.norm(positions[..., cp[:, 0], :] - positions[..., cp[:, 1], :], axis=-1)
    close = dist < CLOSE_THRESHOLD
    upper = positions[..., ap[:, 0], :]
    lower = positions[..., ap[:, 1], :]
    xy = np.linalg.norm(upper[..., :2] - lower[..., :2], axis=-1)
    dz = upper[..., 2] - lower[..., 2]
    above = (xy < ABOVE_XY_THRESHOLD) & (dz > ABOVE_Z_RANGE[0]) & (dz < ABOVE_Z_RANGE[1])
    on_table = positions[..., 2] <= on_table_z
    truth = np.concatenate([close, above, on_table], axis=-1)
    return np.where(truth, np.int8(1), np.int8(-1))


def incremental_reward(achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
    """Per-object reward: the number of blocks whose predicates all match the goal (0..N).

    Vectorised over leading dimensions; float32 result of shape ``achieved.shape[:-1]``.
    """
    achieved = np.asarray(achieved)
    desired = np.asarray(desired)
    if achieved.shape[-1] != desired.shape[-1]:
        raise ValueError(f"achieved and desired differ in length: {achieved.shape} vs {desired.shape}")
    n = n_blocks_from_dim(achieved.shape[-1])
    masks = _object_masks(n)
    mismatch = achieved != desired  # (..., D)
    # block i is satisfied when none of its predicates mismatch
    wrong = (mismatch[..., None, :] & masks).any(axis=-1)  # (..., N)
    result: np.ndarray = (~wrong).sum(axis=-1).astype(np.float32)
    return result


def n_blocks_from_dim(dim: int) -> int:
    """Inverse of :func:`configuration_dim`; raises ``ValueError`` for a length no N in 2..5 gives."""
    for n in range(MIN_BLOCKS, MAX_BLOCKS + 1):
        if configuration_dim(n) == dim:
            return n
    valid = {configuration_dim(n): n for n in range(MIN_BLOCKS, MAX_BLOCKS + 1)}
    raise ValueError(f"a configuration has length in {sorted(valid)} (for N = 2..5 blocks), got {dim}")
