"""The configuration type: a compact, hashable semantic configuration of N blocks.

A configuration is the ±1 vector of :mod:`hme.semantics.layout` (close pairs, above pairs, on_table).
:class:`Configuration` stores it as one integer (bit d is set when predicate d is true, the first
predicate being the most significant bit), so integer order equals lexicographic order of the ±1
vectors (-1 < +1). The module-level functions do the same conversions on whole int8 batches: packing
to integer codes, relabelling by block permutations, canonical forms and validity checks.

Relabelling by a permutation ``p`` (a sequence of the N block ids) renames block ``k`` to ``p[k]``:
``above(a, b)`` becomes ``above(p[a], p[b])``, ``on_table(k)`` becomes ``on_table(p[k])``.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import cache

import numpy as np
import numpy.typing as npt

from hme.semantics.layout import check_n_blocks, layout, n_blocks_from_dim

CANONICAL_CHUNK = 4096
"""Configurations relabelled at once by :func:`canonical_codes` (bounds memory to ~20 MB for 5 blocks)."""


# ----------------------------------------------------------------------------------------------------
# Batch helpers on int8 arrays
# ----------------------------------------------------------------------------------------------------


def as_configuration_array(values: object, n_blocks: int | None = None) -> np.ndarray:
    """Check ``values`` is a (..., D) array of ±1 and return it as int8.

    Raises ``ValueError`` for a length no N in 2..5 gives (or not the one of ``n_blocks``), or for entries
    other than -1 and +1; ``TypeError`` for non-numeric input.
    """
    array = np.asarray(values)
    if array.dtype == bool or not (
        np.issubdtype(array.dtype, np.integer) or np.issubdtype(array.dtype, np.floating)
    ):
        raise TypeError(f"a configuration holds numbers -1/+1, got an array of dtype {array.dtype}")
    if array.ndim == 0:
        raise ValueError(f"a configuration is a vector of length D, got the scalar {array!r}")
    dim = array.shape[-1]
    if n_blocks is not None:
        expected = layout(n_blocks).dim
        if dim != expected:
            raise ValueError(f"a configuration of {n_blocks} blocks has length {expected}, got {dim}")
    else:
        n_blocks_from_dim(dim)
    bad = (array != 1) & (array != -1)
    if bad.any():
        position = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(
            f"configuration entries must be -1 or +1, got {array[position]!r} at index {position}"
        )
    return array.astype(np.int8, copy=False)


@cache
def _bit_weights(dim: int) -> np.ndarray:
    weights = np.left_shift(np.int64(1), np.arange(dim - 1, -1, -1, dtype=np.int64))
    weights.setflags(write=False)
    return weights


def pack_configurations(configurations: np.ndarray, *, check: bool = True) -> np.ndarray:
    """Integer codes (int64, shape ``configurations.shape[:-1]``) of a batch of ±1 configurations.

    The first predicate is the most significant bit, so codes sort like the ±1 vectors. ``check=False``
    skips the ±1 check on hot paths whose input is known to be valid.
    """
    array = as_configuration_array(configurations) if check else np.asarray(configurations)
    bits = (array > 0).astype(np.int64)
    result: np.ndarray = bits @ _bit_weights(array.shape[-1])
    return result


def unpack_configurations(codes: np.ndarray | Sequence[int] | int, n_blocks: int) -> np.ndarray:
    """Inverse of :func:`pack_configurations`: int8 ±1 array of shape ``codes.shape + (D,)``."""
    dim = layout(n_blocks).dim
    codes = np.asarray(codes, dtype=np.int64)
    if codes.size and (codes.min() < 0 or codes.max() >= (1 << dim)):
        raise ValueError(f"configuration codes of {n_blocks} blocks lie in [0, 2**{dim}), got {codes}")
    shifts = np.arange(dim - 1, -1, -1, dtype=np.int64)
    bits = (codes[..., None] >> shifts) & 1
    return (2 * bits - 1).astype(np.int8)


@cache
def block_permutations(n_blocks: int) -> np.ndarray:
    """All N! permutations of the blocks, (N!, N) int64, in ``itertools.permutations`` order."""
    perms = np.array(list(itertools.permutations(range(check_n_blocks(n_blocks)))), dtype=np.int64)
    perms.setflags(write=False)
    return perms


def _check_permutations(permutations: object, n_blocks: int) -> np.ndarray:
    perms = np.asarray(permutations)
    if perms.ndim == 1:
        perms = perms[None]
    if perms.ndim != 2 or perms.shape[1] != n_blocks or not np.issubdtype(perms.dtype, np.integer):
        raise ValueError(
            f"a permutation of {n_blocks} blocks is a sequence of {n_blocks} ints, got {permutations!r}"
        )
    if not (np.sort(perms, axis=1) == np.arange(n_blocks)).all():
        raise ValueError(f"not a permutation of the blocks 0..{n_blocks - 1}: {permutations!r}")
    return perms.astype(np.int64)


def relabelling_indices(n_blocks: int, permutations: object) -> np.ndarray:
    """Gather indices (P, D): ``config[..., g[p]]`` is ``config`` with block k renamed ``perm_p[k]``."""
    perms = _check_permutations(permutations, n_blocks)
    lay = layout(n_blocks)
    close = lay.close_pair_array
    above = lay.above_pair_array
    # index tables: close_at[a, b] and above_at[a, b] give the predicate index of a pair
    close_at = np.zeros((n_blocks, n_blocks), dtype=np.int64)
    close_at[close[:, 0], close[:, 1]] = np.arange(lay.n_close)
    close_at[close[:, 1], close[:, 0]] = np.arange(lay.n_close)
    above_at = np.zeros((n_blocks, n_blocks), dtype=np.int64)
    above_at[above[:, 0], above[:, 1]] = lay.n_close + np.arange(lay.n_above)
    destination = np.concatenate(
        [
            close_at[perms[:, close[:, 0]], perms[:, close[:, 1]]],
            above_at[perms[:, above[:, 0]], perms[:, above[:, 1]]],
            lay.n_close + lay.n_above + perms,
        ],
        axis=1,
    )  # destination[p, d]: where predicate d lands under permutation p
    return np.argsort(destination, axis=1)


@cache
def _all_relabelling_indices(n_blocks: int) -> np.ndarray:
    gather = relabelling_indices(n_blocks, block_permutations(n_blocks))
    gather.setflags(write=False)
    return gather


def relabel_configurations(configurations: np.ndarray, permutations: npt.ArrayLike) -> np.ndarray:
    """Relabel a batch (..., D) by each of P permutations: result (..., P, D), int8.

    A single permutation (shape (N,)) gives a result of the input's shape.
    """
    array = as_configuration_array(configurations)
    n_blocks = n_blocks_from_dim(array.shape[-1])
    single = np.ndim(permutations) == 1
    gather = relabelling_indices(n_blocks, permutations)
    result = array[..., gather]
    return result[..., 0, :] if single else result


def canonical_codes(configurations: np.ndarray) -> np.ndarray:
    """Exact canonical form of each configuration: the smallest code over all N! relabellings.

    Two configurations have the same canonical code iff one is a relabelling of the other. Equivalent
    to the lexicographic minimum of the relabelled ±1 vectors.
    """
    array = as_configuration_array(configurations)
    n_blocks = n_blocks_from_dim(array.shape[-1])
    gather = _all_relabelling_indices(n_blocks)
    weights = _bit_weights(array.shape[-1])
    flat = array.reshape(-1, array.shape[-1]) > 0
    out = np.empty(flat.shape[0], dtype=np.int64)
    for start in range(0, flat.shape[0], CANONICAL_CHUNK):
        chunk = flat[start : start + CANONICAL_CHUNK]
        out[start : start + CANONICAL_CHUNK] = (chunk[:, gather].astype(np.int64) @ weights).min(axis=1)
    return out.reshape(array.shape[:-1])


def _predicate_tensors(array: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Boolean close (..., N, N) (symmetric), above (..., N, N) ([i, j]: i above j), on_table (..., N)."""
    n_blocks = n_blocks_from_dim(array.shape[-1])
    lay = layout(n_blocks)
    truth = array > 0
    close = np.zeros((*array.shape[:-1], n_blocks, n_blocks), dtype=bool)
    cp = lay.close_pair_array
    close[..., cp[:, 0], cp[:, 1]] = truth[..., lay.close_slice]
    close[..., cp[:, 1], cp[:, 0]] = truth[..., lay.close_slice]
    above = np.zeros_like(close)
    ap = lay.above_pair_array
    above[..., ap[:, 0], ap[:, 1]] = truth[..., lay.above_slice]
    return close, above, truth[..., lay.on_table_slice]


CONSTRAINTS: dict[str, str] = {
    "mutual_above": "i above j and j above i both hold",
    "above_without_close": "i above j holds without close(i, j)",
    "on_table_while_above": "a block is on the table while above another block",
    "off_table_unsupported": "a resting block is off the table without being above any block",
}
"""Names and meanings of the semantic constraints checked by :func:`constraint_violations`."""


def constraint_violations(configurations: np.ndarray, *, resting: bool = True) -> dict[str, np.ndarray]:
    """For each constraint of :data:`CONSTRAINTS`, a bool array (shape (...,)) of the violating rows.

    ``resting`` selects the resting rule (on_table(i) false exactly when i is above some block);
    otherwise a block may be held in the air (neither on the table nor above a block).
    """
    array = as_configuration_array(configurations)
    close, above, on_table = _predicate_tensors(array)
    supported = above.any(axis=-1)
    violations = {
        "mutual_above": (above & np.swapaxes(above, -1, -2)).any(axis=(-1, -2)),
        "above_without_close": (above & ~close).any(axis=(-1, -2)),
        "on_table_while_above": (on_table & supported).any(axis=-1),
        "off_table_unsupported": (~on_table & ~supported).any(axis=-1),
    }
    if not resting:
        violations["off_table_unsupported"] = np.zeros_like(violations["mutual_above"])
    return violations


def valid_configurations(configurations: np.ndarray, *, resting: bool = True) -> np.ndarray:
    """Bool array (...,): which configurations satisfy every semantic constraint."""
    violations = constraint_violations(configurations, resting=resting)
    result: np.ndarray = ~np.logical_or.reduce(list(violations.values()))
    return result


def resting_on_table(configurations: np.ndarray) -> np.ndarray:
    """Copy of ``configurations`` with on_table rebuilt from the above predicates (resting rule)."""
    array = as_configuration_array(configurations).copy()
    _, above, _ = _predicate_tensors(array)
    lay = layout(n_blocks_from_dim(array.shape[-1]))
    array[..., lay.on_table_slice] = np.where(above.any(axis=-1), np.int8(-1), np.int8(1))
    return array


# ----------------------------------------------------------------------------------------------------
# The scalar type
# ----------------------------------------------------------------------------------------------------


@dataclass(frozen=True, order=True, slots=True)
class Configuration:
    """One semantic configuration of ``n_blocks`` blocks, stored as its integer code.

    Hashable and ordered (by ``n_blocks``, then lexicographically by the ±1 vector). Build it with
    :meth:`from_array`, :meth:`from_relations` or :meth:`coplanar`; get the vector with :meth:`to_array`.
    """

    n_blocks: int
    code: int

    def __post_init__(self) -> None:
        n_blocks = check_n_blocks(self.n_blocks)
        if isinstance(self.code, bool) or not isinstance(self.code, int | np.integer):
            raise TypeError(f"a configuration code is an int, got {self.code!r}")
        dim = layout(n_blocks).dim
        if not 0 <= int(self.code) < (1 << dim):
            raise ValueError(
                f"a configuration code of {n_blocks} blocks lies in [0, 2**{dim}), got {self.code}"
            )
        object.__setattr__(self, "n_blocks", n_blocks)
        object.__setattr__(self, "code", int(self.code))

    # construction ------------------------------------------------------------------------------

    @classmethod
    def from_array(cls, values: object, n_blocks: int | None = None) -> Configuration:
        """From a ±1 vector of length D (the number of blocks is read off D unless given)."""
        array = as_configuration_array(values, n_blocks)
        if array.ndim != 1:
            raise ValueError(
                f"one configuration is a vector, got shape {array.shape}; use pack_configurations"
            )
        return cls(n_blocks_from_dim(array.shape[0]), int(pack_configurations(array, check=False)))

    @classmethod
    def from_relations(
        cls,
        n_blocks: int,
        above: Iterable[tuple[int, int]] = (),
        close: Iterable[tuple[int, int]] = (),
        held: Iterable[int] = (),
    ) -> Configuration:
        """A configuration from its true relations: ``above`` pairs (i, j) mean i on j (and imply close),
        ``close`` pairs add proximity, ``held`` blocks are in the air. Every block that is neither above
        a block nor held is on the table, so the result satisfies the semantic constraints.
        """
        lay = layout(n_blocks)
        vector = -np.ones(lay.dim, dtype=np.int8)
        vector[lay.on_table_slice] = 1

        def block(i: object) -> int:
            if isinstance(i, bool) or not isinstance(i, int | np.integer) or not 0 <= int(i) < lay.n_blocks:
                raise ValueError(f"block ids lie in 0..{lay.n_blocks - 1}, got {i!r}")
            return int(i)

        def pair(p: object) -> tuple[int, int]:
            if not isinstance(p, tuple | list) or len(p) != 2:
                raise ValueError(f"a relation is a pair of block ids, got {p!r}")
            a, b = block(p[0]), block(p[1])
            if a == b:
                raise ValueError(f"a relation links two different blocks, got {p!r}")
            return a, b

        for a, b in map(pair, above):
            vector[lay.above_index(a, b)] = 1
            vector[lay.close_index(a, b)] = 1
            vector[lay.on_table_index(a)] = -1
        for a, b in map(pair, close):
            vector[lay.close_index(a, b)] = 1
        for i in map(block, held):
            vector[lay.on_table_index(i)] = -1
        return cls.from_array(vector)

    @classmethod
    def coplanar(cls, n_blocks: int) -> Configuration:
        """All blocks on the table, far apart: the start of every episode and the root of the goal spaces."""
        return cls.from_relations(n_blocks)

    # views -------------------------------------------------------------------------------------

    @property
    def dim(self) -> int:
        return layout(self.n_blocks).dim

    def to_array(self) -> np.ndarray:
        """The ±1 vector, int8 of shape (D,)."""
        return unpack_configurations(self.code, self.n_blocks)

    def above_relations(self) -> list[tuple[int, int]]:
        """Pairs (i, j) with i above j, in layout order."""
        lay = layout(self.n_blocks)
        truth = self.to_array()[lay.above_slice] > 0
        return [pair for pair, true in zip(lay.above_pairs, truth, strict=True) if true]

    def close_relations(self) -> list[tuple[int, int]]:
        """Unordered pairs (i, j), i < j, that are close, in layout order."""
        lay = layout(self.n_blocks)
        truth = self.to_array()[lay.close_slice] > 0
        return [pair for pair, true in zip(lay.close_pairs, truth, strict=True) if true]

    def on_table(self) -> list[bool]:
        lay = layout(self.n_blocks)
        return [bool(v > 0) for v in self.to_array()[lay.on_table_slice]]

    def relabel(self, permutation: Sequence[int]) -> Configuration:
        """The same configuration with block k renamed ``permutation[k]``."""
        relabelled = self.to_array()[relabelling_indices(self.n_blocks, permutation)[0]]
        return Configuration(self.n_blocks, int(pack_configurations(relabelled, check=False)))

    def canonical(self) -> Configuration:
        """The smallest relabelling of this configuration (its exact canonical form)."""
        return Configuration(self.n_blocks, int(canonical_codes(self.to_array())))

    # checks ------------------------------------------------------------------------------------

    def violations(self, *, resting: bool = True) -> list[str]:
        """Names of the constraints of :data:`CONSTRAINTS` this configuration breaks."""
        found = constraint_violations(self.to_array(), resting=resting)
        return [name for name, hit in found.items() if bool(hit)]

    def is_valid(self, *, resting: bool = True) -> bool:
        return not self.violations(resting=resting)

    def validate(self, *, resting: bool = True) -> Configuration:
        """Return ``self`` if valid, else raise ``ValueError`` naming the broken constraints."""
        broken = self.violations(resting=resting)
        if broken:
            reasons = "; ".join(f"{name}: {CONSTRAINTS[name]}" for name in broken)
            raise ValueError(f"invalid configuration ({self.describe()}): {reasons}")
        return self

    def describe(self) -> str:
        """Human-readable text, e.g. ``"1 on 0, 2 on 1; 3 close 4"``; ``"coplanar"`` when nothing holds.

        Groups, separated by ``"; "``: stacking (``i on j``), proximity without stacking (``i close j``),
        blocks in the air, and blocks marked on the table while above another (an invalid state).
        """
        above = self.above_relations()
        stacked = {frozenset(p) for p in above}
        close = [p for p in self.close_relations() if frozenset(p) not in stacked]
        on_table = self.on_table()
        supported = {a for a, _ in above}
        in_air = [i for i in range(self.n_blocks) if not on_table[i] and i not in supported]
        contradictory = [i for i in range(self.n_blocks) if on_table[i] and i in supported]
        groups = [
            ", ".join(f"{a} on {b}" for a, b in above),
            ", ".join(f"{a} close {b}" for a, b in close),
            ", ".join(f"{i} in the air" for i in in_air),
            ", ".join(f"{i} also on the table" for i in contradictory),
        ]
        text = "; ".join(group for group in groups if group)
        return text or "coplanar"

    def __str__(self) -> str:
        return self.describe()


def configurations_from_codes(codes: Iterable[int], n_blocks: int) -> list[Configuration]:
    """:class:`Configuration` objects for many codes."""
    return [Configuration(n_blocks, int(code)) for code in codes]


__all__ = [
    "CONSTRAINTS",
    "Configuration",
    "as_configuration_array",
    "block_permutations",
    "canonical_codes",
    "configurations_from_codes",
    "constraint_violations",
    "pack_configurations",
    "relabel_configurations",
    "relabelling_indices",
    "resting_on_table",
    "unpack_configurations",
    "valid_configurations",
]
