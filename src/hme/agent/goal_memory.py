"""The agent's memory of known goals: what it reached stably, and what a social partner told it.

Known goals are the agent's individual goal space (paper §3.1, G_known): configurations it reached stably
(:func:`hme.agent.stability.reached_stably`) and, with internalization (paper §3.3), frontier and beyond
goals a social partner proposed, even when they were not reached. Goals are identified by a hashable key
chosen by the caller (a packed configuration for Fetch, a cell id for mazes), never by ``str(ndarray)``;
the goal arrays are stored once in a growing array, in insertion order, so batches of goals are plain index
gathers.
"""

from __future__ import annotations

from collections.abc import Hashable, Sequence
from typing import Any, NamedTuple, TypeVar

import numpy as np

STATE_VERSION = 1


#: A goal key type (the keys of a memory, the nodes of a semantic graph).
KeyT = TypeVar("KeyT", bound=Hashable)


class GoalBatch(NamedTuple):
    """Goals drawn from a :class:`GoalMemory`: their indices (insertion order), keys and goal arrays."""

    indices: np.ndarray
    keys: list[Hashable]
    goals: np.ndarray


def integer_key(key: Hashable) -> int:
    """An integer goal key (a node of an integer space, e.g. a maze cell id) as an int.

    Raises:
        TypeError: ``key`` is not an integer (a configuration or a generic key).
    """
    if not isinstance(key, int | np.integer):
        raise TypeError(f"expected an integer goal key, got {type(key).__name__}: {key!r}")
    return int(key)


def as_key_list(keys: Sequence[KeyT] | np.ndarray, name: str = "keys") -> list[KeyT]:
    """Turn a 1-D array or sequence of hashable keys into a list of Python objects (numpy ints become ints).

    Raises:
        ValueError: ``keys`` is a numpy array that is not 1-D.
        TypeError: a key is not hashable.
    """
    if isinstance(keys, np.ndarray):
        if keys.ndim != 1:
            raise ValueError(f"{name} must be a 1-D array of keys, got shape {keys.shape}")
        listed: list[KeyT] = keys.tolist()
        return listed
    out = list(keys)
    for key in out:
        if not isinstance(key, Hashable) or isinstance(key, np.ndarray):
            raise TypeError(f"{name} must hold hashable keys, got {type(key).__name__}: {key!r}")
    return out


class GoalMemory:
    """Known goals with visit counts, in insertion order, with O(1) membership by key.

    Args:
        goal_dim: length D of a goal array (35 for 5 blocks, 2 for maze cell centres).
        dtype: dtype of the stored goals (int8 configurations, float32 cell centres).
        initial_capacity: rows allocated up front; the array doubles when full.

    Bookkeeping per goal (arrays aligned with insertion order):

    * ``visits``: how many times a rollout ended stably in it (:meth:`add_reached`); internalization does not
      count as a visit, so a goal that was told but never reached has 0 visits.
    * ``reached``: it was reached stably at least once.
    * ``told``: a social partner proposed it (:meth:`internalize`).
    * ``internalized``: it *entered* the memory through internalization (told before it was ever reached).
      This is the ``internalized_goals`` metric.
    """

    def __init__(self, goal_dim: int, dtype: np.dtype | type = np.int8, initial_capacity: int = 1024) -> None:
        if isinstance(goal_dim, bool) or not isinstance(goal_dim, int | np.integer) or goal_dim < 1:
            raise ValueError(f"goal_dim must be a positive integer, got {goal_dim!r}")
        if (
            isinstance(initial_capacity, bool)
            or not isinstance(initial_capacity, int)
            or initial_capacity < 1
        ):
            raise ValueError(f"initial_capacity must be a positive integer, got {initial_capacity!r}")
        self.goal_dim = int(goal_dim)
        self.dtype = np.dtype(dtype)
        self._keys: list[Hashable] = []
        self._index: dict[Hashable, int] = {}
        self._goals = np.zeros((initial_capacity, self.goal_dim), dtype=self.dtype)
        self._visits = np.zeros(initial_capacity, dtype=np.int64)
        self._reached = np.zeros(initial_capacity, dtype=bool)
        self._told = np.zeros(initial_capacity, dtype=bool)
        self._internalized = np.zeros(initial_capacity, dtype=bool)

    # ------------------------------------------------------------------ queries

    def __len__(self) -> int:
        return len(self._keys)

    def __contains__(self, key: object) -> bool:
        return key in self._index

    @property
    def keys(self) -> list[Hashable]:
        """Known keys in insertion order (a copy)."""
        return list(self._keys)

    @property
    def goals(self) -> np.ndarray:
        """Known goals, shape ``(len, goal_dim)``, in insertion order (a read-only view)."""
        return self._readonly(self._goals)

    @property
    def visits(self) -> np.ndarray:
        """Visit counts, aligned with :attr:`goals` (a read-only view)."""
        return self._readonly(self._visits)

    @property
    def reached(self) -> np.ndarray:
        """Whether each goal was reached stably at least once (a read-only view)."""
        return self._readonly(self._reached)

    @property
    def told(self) -> np.ndarray:
        """Whether each goal was proposed by a social partner (a read-only view)."""
        return self._readonly(self._told)

    @property
    def internalized(self) -> np.ndarray:
        """Whether each goal entered the memory through internalization (a read-only view)."""
        return self._readonly(self._internalized)

    @property
    def n_reached(self) -> int:
        """Number of distinct goals reached stably at least once."""
        return int(self._reached[: len(self)].sum())

    @property
    def n_told(self) -> int:
        """Number of distinct goals a social partner proposed."""
        return int(self._told[: len(self)].sum())

    @property
    def n_internalized(self) -> int:
        """Number of goals that entered the memory through internalization."""
        return int(self._internalized[: len(self)].sum())

    def indices_of(self, keys: Sequence[Hashable] | np.ndarray) -> np.ndarray:
        """Insertion indices of ``keys``, -1 for unknown keys, shape ``(len(keys),)``."""
        index = self._index
        return np.array([index.get(k, -1) for k in as_key_list(keys)], dtype=np.int64)

    def contains(self, keys: Sequence[Hashable] | np.ndarray) -> np.ndarray:
        """Boolean membership of each key, shape ``(len(keys),)``."""
        return self.indices_of(keys) >= 0

    def first_reaches(self, keys: Sequence[Hashable] | np.ndarray) -> np.ndarray:
        """Boolean ``(B,)``: True at the first occurrence of each key not reached stably yet (unknown, or
        only internalized). Called before :meth:`add_reached` with the same keys, it says which goals that
        call reaches for the first time (its own return value leaves out internalized goals)."""
        key_list = as_key_list(keys)
        position = self.indices_of(key_list)
        reached = self._reached
        first = np.zeros(len(key_list), dtype=bool)
        seen: set[Hashable] = set()
        for i, (key, index) in enumerate(zip(key_list, position.tolist(), strict=True)):
            if key not in seen and (index < 0 or not reached[index]):
                first[i] = True
            seen.add(key)
        return first

    def batch(self, indices: np.ndarray | Sequence[int]) -> GoalBatch:
        """The goals at insertion ``indices``."""
        indices = np.asarray(indices, dtype=np.int64).reshape(-1)
        n = len(self)
        if indices.size and (indices.min() < 0 or indices.max() >= n):
            raise ValueError(f"goal indices must be in 0..{n - 1}, got {indices.min()}..{indices.max()}")
        return GoalBatch(indices, [self._keys[i] for i in indices.tolist()], self._goals[indices].copy())

    def sample(self, n: int, rng: np.random.Generator, replace: bool = True) -> GoalBatch:
        """Draw ``n`` known goals uniformly (with replacement by default, as the authors' ``sample_goals``).

        Raises:
            ValueError: the memory is empty, ``n`` is negative, or ``replace=False`` with ``n > len``.
        """
        self._check_count(n, "n")
        if len(self) == 0:
            raise ValueError("cannot sample from an empty goal memory: no goal is known yet")
        if not replace and n > len(self):
            raise ValueError(f"cannot draw {n} distinct goals from {len(self)} known goals")
        return self.batch(rng.choice(len(self), size=n, replace=replace))

    def sample_other_than(
        self, starts: Sequence[Hashable] | np.ndarray, rng: np.random.Generator
    ) -> GoalBatch:
        """One known goal per start, drawn uniformly among the known goals that differ from that start.

        A goal equal to its start is already satisfied: pursuing it teaches nothing (GANGSTR departure
        ``skip_satisfied_goals``, docs/gangstr.md). A start that is the only known goal gets itself. One
        uniform draw per start, in order, whatever the starts are (the RNG advances the same)."""
        position = self.indices_of(starts)
        n = len(self)
        if n == 0:
            raise ValueError("cannot sample from an empty goal memory: no goal is known yet")
        excluded = (position >= 0) & (n > 1)  # a known start is skipped, unless it is the only goal
        index = np.floor(rng.random(position.size) * np.where(excluded, n - 1, n)).astype(np.int64)
        index += excluded & (index >= position)
        return self.batch(index)

    def least_visited(self, n: int, rng: np.random.Generator | None = None) -> GoalBatch:
        """The ``n`` least visited known goals (novelty, Go-Explore), fewest visits first.

        Ties are broken by insertion order, or uniformly at random when ``rng`` is given. Returns fewer than
        ``n`` goals when fewer are known.
        """
        self._check_count(n, "n")
        count = len(self)
        visits = self._visits[:count]
        order = np.arange(count) if rng is None else rng.permutation(count)
        ranked = order[np.argsort(visits[order], kind="stable")]
        return self.batch(ranked[:n])

    # ------------------------------------------------------------------ updates

    def add_reached(self, keys: Sequence[Hashable] | np.ndarray, goals: np.ndarray) -> np.ndarray:
        """Record goals reached stably: new keys are appended, and every occurrence counts one visit.

        Args:
            keys: one key per reached goal, shape ``(B,)``; repeats are allowed (each counts a visit).
            goals: the goal arrays, shape ``(B, goal_dim)``.

        Returns:
            Boolean ``(B,)``: True at the first occurrence of each key that was not known before.
        """
        _, indices, new = self._insert(keys, goals, "add_reached")
        np.add.at(self._visits, indices, 1)
        self._reached[indices] = True
        return new

    def internalize(self, keys: Sequence[Hashable] | np.ndarray, goals: np.ndarray) -> np.ndarray:
        """Record goals told by a social partner (paper §3.3): known from now on, reached or not.

        A goal that was not known before is marked ``internalized``; every told goal is marked ``told``. No
        visit is counted.

        Returns:
            Boolean ``(B,)``: True at the first occurrence of each key that was not known before.
        """
        _, indices, new = self._insert(keys, goals, "internalize")
        self._told[indices] = True
        self._internalized[indices[new]] = True
        return new

    def _insert(
        self, keys: Sequence[Hashable] | np.ndarray, goals: np.ndarray, caller: str
    ) -> tuple[list[Hashable], np.ndarray, np.ndarray]:
        """Append unknown keys (first occurrence wins) and return (keys, indices, is_new_first_occurrence)."""
        key_list = as_key_list(keys)
        goals = np.asarray(goals)
        if goals.ndim != 2 or goals.shape != (len(key_list), self.goal_dim):
            raise ValueError(
                f"{caller}: goals must have shape ({len(key_list)}, {self.goal_dim}) to match the keys, "
                f"got {goals.shape}"
            )
        index = self._index
        indices = np.empty(len(key_list), dtype=np.int64)
        new = np.zeros(len(key_list), dtype=bool)
        start = len(self._keys)
        for i, key in enumerate(key_list):
            position = index.get(key)
            if position is None:
                position = index[key] = len(self._keys)
                self._keys.append(key)
                new[i] = True
            indices[i] = position
        added = len(self._keys) - start
        if added:
            self._reserve(len(self._keys))
            self._goals[start : start + added] = goals[new].astype(self.dtype, copy=False)
        return key_list, indices, new

    def _reserve(self, size: int) -> None:
        capacity = self._goals.shape[0]
        if size <= capacity:
            return
        new_capacity = max(size, 2 * capacity)
        for name in ("_goals", "_visits", "_reached", "_told", "_internalized"):
            old = getattr(self, name)
            grown = np.zeros((new_capacity, *old.shape[1:]), dtype=old.dtype)
            grown[:capacity] = old
            setattr(self, name, grown)

    # ------------------------------------------------------------------ state

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to restore this memory exactly (keys must be picklable)."""
        n = len(self)
        return {
            "version": STATE_VERSION,
            "goal_dim": self.goal_dim,
            "dtype": self.dtype.str,
            "keys": list(self._keys),
            "goals": self._goals[:n].copy(),
            "visits": self._visits[:n].copy(),
            "reached": self._reached[:n].copy(),
            "told": self._told[:n].copy(),
            "internalized": self._internalized[:n].copy(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict`; the goal dimension and dtype must match this memory's."""
        if state.get("version") != STATE_VERSION:
            raise ValueError(f"goal memory state version {state.get('version')!r}, expected {STATE_VERSION}")
        if state["goal_dim"] != self.goal_dim or np.dtype(state["dtype"]) != self.dtype:
            raise ValueError(
                f"goal memory state has goal_dim={state['goal_dim']}, dtype={np.dtype(state['dtype'])}; "
                f"this memory has goal_dim={self.goal_dim}, dtype={self.dtype}"
            )
        keys = list(state["keys"])
        n = len(keys)
        if len(set(keys)) != n:
            raise ValueError("goal memory state holds duplicate keys")
        columns = {
            name: np.asarray(state[name]) for name in ("goals", "visits", "reached", "told", "internalized")
        }
        for name, column in columns.items():
            if column.shape[0] != n:
                raise ValueError(f"goal memory state: '{name}' has {column.shape[0]} rows, expected {n}")
        self._keys = keys
        self._index = {key: i for i, key in enumerate(keys)}
        capacity = max(n, self._goals.shape[0], 1)
        self._goals = np.zeros((capacity, self.goal_dim), dtype=self.dtype)
        self._visits = np.zeros(capacity, dtype=np.int64)
        self._reached = np.zeros(capacity, dtype=bool)
        self._told = np.zeros(capacity, dtype=bool)
        self._internalized = np.zeros(capacity, dtype=bool)
        self._goals[:n] = columns["goals"]
        self._visits[:n] = columns["visits"]
        self._reached[:n] = columns["reached"]
        self._told[:n] = columns["told"]
        self._internalized[:n] = columns["internalized"]

    # ------------------------------------------------------------------ helpers

    def _readonly(self, column: np.ndarray) -> np.ndarray:
        view = column[: len(self)].view()
        view.flags.writeable = False
        return view

    @staticmethod
    def _check_count(n: int, name: str) -> None:
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
            raise ValueError(f"{name} must be a non-negative integer, got {n!r}")
