"""Preallocated FIFO ring buffer of fixed-horizon rollouts.

A rollout of horizon T is stored as T+1 observations and T+1 achieved goals (step 0 is the state before
the first action), one desired goal, and T actions. Observations and actions are float32; achieved goals
use a configurable dtype (int8 configurations for Fetch, float32 positions for mazes). For 5 blocks, 10^6
transitions take about 0.4 GB instead of the authors' 2.6 GB per worker (float64, two buffers).

Memory is checked before allocating: a buffer that does not fit in the available memory raises
:class:`MemoryError` naming both sizes.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np


class RolloutArrays(NamedTuple):
    """The filled part of a replay buffer, rollouts in slot order (views, do not write)."""

    obs: np.ndarray
    """(R, T+1, obs_dim) float32."""
    achieved: np.ndarray
    """(R, T+1, achieved_dim) achieved goals."""
    goal: np.ndarray
    """(R, goal_dim) desired goal of each rollout (same dtype as ``achieved``)."""
    action: np.ndarray
    """(R, T, action_dim) float32."""


def available_memory_bytes() -> int | None:
    """``MemAvailable`` from /proc/meminfo in bytes, or None where it cannot be read."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


class RolloutReplay:
    """Ring buffer of rollouts; the oldest rollouts are overwritten first.

    Args:
        capacity_transitions: transitions to hold; rounded down to ``capacity_transitions // horizon``
            whole rollouts (at least one).
        horizon: steps T per rollout.
        obs_dim, achieved_dim, action_dim: widths of the stored vectors.
        goal_dim: width of the desired goal (defaults to ``achieved_dim``).
        achieved_dtype: dtype of achieved and desired goals (``np.int8`` for configurations).
        check_memory: refuse to allocate more than the available memory.
    """

    def __init__(
        self,
        capacity_transitions: int,
        horizon: int,
        obs_dim: int,
        achieved_dim: int,
        action_dim: int,
        goal_dim: int | None = None,
        achieved_dtype: np.typing.DTypeLike = np.int8,
        check_memory: bool = True,
    ) -> None:
        goal_dim = achieved_dim if goal_dim is None else goal_dim
        for name, value in [
            ("capacity_transitions", capacity_transitions),
            ("horizon", horizon),
            ("obs_dim", obs_dim),
            ("achieved_dim", achieved_dim),
            ("action_dim", action_dim),
            ("goal_dim", goal_dim),
        ]:
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if capacity_transitions < horizon:
            raise ValueError(
                f"capacity_transitions ({capacity_transitions}) must hold at least one rollout "
                f"of {horizon} steps"
            )
        self.horizon = int(horizon)
        self.obs_dim = int(obs_dim)
        self.achieved_dim = int(achieved_dim)
        self.goal_dim = int(goal_dim)
        self.action_dim = int(action_dim)
        self.achieved_dtype = np.dtype(achieved_dtype)
        self.capacity = int(capacity_transitions) // self.horizon
        need = self.nbytes
        if check_memory:
            available = available_memory_bytes()
            if available is not None and need > available:
                raise MemoryError(
                    f"replay of {self.capacity} rollouts x {self.horizon} steps needs {need / 2**30:.2f} GiB "
                    f"but only {available / 2**30:.2f} GiB of memory is available; lower capacity_transitions"
                )
        self._obs = np.zeros((self.capacity, self.horizon + 1, self.obs_dim), dtype=np.float32)
        self._achieved = np.zeros(
            (self.capacity, self.horizon + 1, self.achieved_dim), dtype=self.achieved_dtype
        )
        self._goal = np.zeros((self.capacity, self.goal_dim), dtype=self.achieved_dtype)
        self._action = np.zeros((self.capacity, self.horizon, self.action_dim), dtype=np.float32)
        self._next = 0  # slot of the next write
        self._size = 0
        self._stored = 0  # rollouts ever stored

    # -------------------------------------------------------------------------------------- sizes
    @staticmethod
    def estimate_nbytes(
        capacity_transitions: int,
        horizon: int,
        obs_dim: int,
        achieved_dim: int,
        action_dim: int,
        goal_dim: int | None = None,
        achieved_dtype: np.typing.DTypeLike = np.int8,
    ) -> int:
        """Bytes the arrays of such a buffer take, without allocating it."""
        goal_dim = achieved_dim if goal_dim is None else goal_dim
        rollouts = capacity_transitions // horizon
        item = np.dtype(achieved_dtype).itemsize
        per_rollout = (
            (horizon + 1) * obs_dim * 4
            + (horizon + 1) * achieved_dim * item
            + goal_dim * item
            + horizon * action_dim * 4
        )
        return rollouts * per_rollout

    @property
    def nbytes(self) -> int:
        """Bytes of the preallocated arrays."""
        return self.estimate_nbytes(
            self.capacity * self.horizon,
            self.horizon,
            self.obs_dim,
            self.achieved_dim,
            self.action_dim,
            self.goal_dim,
            self.achieved_dtype,
        )

    @property
    def size(self) -> int:
        """Rollouts currently held."""
        return self._size

    @property
    def n_transitions(self) -> int:
        """Transitions currently held."""
        return self._size * self.horizon

    @property
    def rollouts_stored(self) -> int:
        """Rollouts ever stored (including overwritten ones)."""
        return self._stored

    def __len__(self) -> int:
        return self._size

    # -------------------------------------------------------------------------------------- write
    def store(self, obs: np.ndarray, achieved: np.ndarray, goal: np.ndarray, action: np.ndarray) -> None:
        """Store B rollouts at once.

        Args:
            obs: (B, T+1, obs_dim) observations, step 0 before the first action.
            achieved: (B, T+1, achieved_dim) achieved goals.
            goal: (B, goal_dim) desired goal of each rollout.
            action: (B, T, action_dim) actions.
        """
        obs = np.asarray(obs)
        achieved = np.asarray(achieved)
        goal = np.asarray(goal)
        action = np.asarray(action)
        T = self.horizon
        if obs.ndim != 3:
            raise ValueError(f"obs must have shape (B, {T + 1}, {self.obs_dim}), got {obs.shape}")
        b = obs.shape[0]
        expected = {
            "obs": (obs, (b, T + 1, self.obs_dim)),
            "achieved": (achieved, (b, T + 1, self.achieved_dim)),
            "goal": (goal, (b, self.goal_dim)),
            "action": (action, (b, T, self.action_dim)),
        }
        for name, (array, shape) in expected.items():
            if array.shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {array.shape}")
        if not (np.isfinite(obs).all() and np.isfinite(action).all()):
            raise ValueError("store received NaN or infinite observations or actions")
        achieved_cast = self._cast_goal("achieved", achieved)
        goal_cast = self._cast_goal("goal", goal)
        if b == 0:
            return
        if b > self.capacity:  # only the newest rollouts survive
            skip = b - self.capacity
            self._stored += skip
            self._next = (self._next + skip) % self.capacity
            obs, achieved_cast, goal_cast, action = (
                obs[skip:],
                achieved_cast[skip:],
                goal_cast[skip:],
                action[skip:],
            )
            b = self.capacity
        slots = (self._next + np.arange(b)) % self.capacity
        self._obs[slots] = obs
        self._achieved[slots] = achieved_cast
        self._goal[slots] = goal_cast
        self._action[slots] = action
        self._next = int((self._next + b) % self.capacity)
        self._size = min(self._size + b, self.capacity)
        self._stored += b

    def _cast_goal(self, name: str, array: np.ndarray) -> np.ndarray:
        cast = array.astype(self.achieved_dtype, copy=False)
        if np.issubdtype(self.achieved_dtype, np.integer):
            if not np.array_equal(cast, array):
                raise ValueError(f"{name} holds values that {self.achieved_dtype} cannot represent exactly")
        elif not np.isfinite(cast).all():
            raise ValueError(f"{name} holds NaN or infinite values")
        return cast

    # --------------------------------------------------------------------------------------- read
    def arrays(self) -> RolloutArrays:
        """Views of the filled slots (slot order, not age order)."""
        n = self._size
        return RolloutArrays(self._obs[:n], self._achieved[:n], self._goal[:n], self._action[:n])

    def newest_slots(self, count: int) -> np.ndarray:
        """Slot indices of the ``count`` most recently stored rollouts, oldest first."""
        if not 0 <= count <= self._size:
            raise ValueError(f"count must be in 0..{self._size}, got {count}")
        return (self._next - count + np.arange(count)) % self.capacity

    # --------------------------------------------------------------------------------- checkpoint
    def state_dict(self) -> dict[str, Any]:
        """Exact contents (only the filled slots) and write position."""
        n = self._size
        return {
            "shape": (
                self.capacity,
                self.horizon,
                self.obs_dim,
                self.achieved_dim,
                self.goal_dim,
                self.action_dim,
            ),
            "achieved_dtype": self.achieved_dtype.str,
            "next": self._next,
            "size": n,
            "stored": self._stored,
            "obs": self._obs[:n].copy(),
            "achieved": self._achieved[:n].copy(),
            "goal": self._goal[:n].copy(),
            "action": self._action[:n].copy(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict` taken from a buffer of the same shape."""
        shape = (self.capacity, self.horizon, self.obs_dim, self.achieved_dim, self.goal_dim, self.action_dim)
        if tuple(state["shape"]) != shape or np.dtype(state["achieved_dtype"]) != self.achieved_dtype:
            raise ValueError(
                f"replay state of shape {tuple(state['shape'])} / {state['achieved_dtype']} does not match "
                f"this buffer's {shape} / {self.achieved_dtype.str} "
                "(capacity, horizon, obs, achieved, goal, action)"
            )
        n = int(state["size"])
        if not 0 <= n <= self.capacity:
            raise ValueError(f"replay state holds {n} rollouts, capacity is {self.capacity}")
        stale = slice(n, max(n, self._size))  # slots this buffer filled that the state leaves empty
        for array, key in [
            (self._obs, "obs"),
            (self._achieved, "achieved"),
            (self._goal, "goal"),
            (self._action, "action"),
        ]:
            array[:n] = state[key]
            array[stale] = 0
        self._size = n
        self._next = int(state["next"])
        self._stored = int(state["stored"])
