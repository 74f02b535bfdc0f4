"""Point mazes (paper Appendix A.1): the batched simulator and the two Gymnasium envs on top of it.

The agent is mujoco-maze's point as HMEpp uses it (docs/mazes.md §1.3): an action
``a = (forward, turn)`` in ``[-1, 1]²`` turns the heading by ``turn_scale · a[1]`` rad (wrapped once by
2π) and then *teleports* the point ``a[0]`` units along the new heading; a physics step follows; then a
manual segment-vs-wall collision (radius 0.4, restitution 0.8) moves the point back out of any wall it
crossed. Walls are therefore not MuJoCo contacts even in the original, which is why a pure-numpy backend
reproduces them exactly.

Modules: ``maze_layouts`` (the layouts as data) <- ``maze_collision`` (the wall rule) <- ``maze_physics``
(the two backends) <- this one (``MazeConfig``, ``PointMazeSimulator``, ``PointMazeEnv``,
``PointMazeVectorEnv``). The names of the lower modules stay importable from here.

Backends (``backend=``, see ``hme.envs.maze_physics``):

- ``"numpy"`` (default): vectorised kinematics + the vectorised collision; no velocities.
- ``"mujoco"``: the point model plus one box per wall square, stepped with ``mj_step`` between the teleport
  and the same collision; it adds contact-induced velocities and the small drift they cause.

Velocity observations (``velocity_obs=``, dims 3-5 of the observation) — the choice that decides whether a
policy transfers between backends (docs/mazes.md §4: a numpy-trained policy fed MuJoCo's contact velocities
dropped from 40/40 to 1/40 cells):

- ``"zero"`` (default): always 0 on both backends, so observations are identical functions of the state.
- ``"delta"``: (position change, wrapped heading change) / dt over the last step, computed the same way on
  both backends (0 right after a reset).
- ``"physics"``: MuJoCo's joint velocities, as HMEpp observed them (``"mujoco"`` backend only): for runs
  that train and evaluate on MuJoCo.

Thresholds (docs/mazes.md §1.4; the paper's "δ = 1 cm" matches none of them): ``TRAIN_SUCCESS_DISTANCE``
0.9 for the HER/training reward and this env's ``reward``/``is_success``; *same cell* for the semantic graph
(``info["same_cell"]``); ``EVAL_SUCCESS_DISTANCE`` 1.99 from the final cell centre for evaluation.

Episodes never end by themselves (``terminated``/``truncated`` are always False): the protocol runs
20-step mini-episodes chained without reset, and a "reset" only teleports the point back to the start
cell centre, keeping heading and velocity (HMEpp ``reset_goal``). Only the first reset, or one given a
``seed``, re-initialises the heading (``U(±0.1)``) and, on MuJoCo, the velocity (``N(0, 0.1²)``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from hme.envs.maze_collision import COLLISION_RADIUS, MIN_MOVE, RESTITUTION, WallCollider
from hme.envs.maze_layouts import MAZE_NAMES, NO_CELL, MazeLayout, get_layout
from hme.envs.maze_physics import (
    BACKEND_CLASSES,
    MAZE_HEIGHT,
    POINT_MJCF,
    TIMESTEP,
    VELOCITY_LIMIT,
    MujocoPointBackend,
    NumpyPointBackend,
    build_point_maze_model,
    point_move,
    wrap_heading,
)
from hme.envs.seeding import per_env_seeds

__all__ = [
    "ACTION_DIM",
    "BACKENDS",
    "COLLISION_RADIUS",
    "EVAL_SUCCESS_DISTANCE",
    "GOAL_DIM",
    "GRAPH_SUCCESS",
    "INIT_HEADING_NOISE",
    "INIT_VELOCITY_STD",
    "MAZE_HEIGHT",
    "MIN_MOVE",
    "OBS_DIM",
    "POINT_MJCF",
    "RESTITUTION",
    "TIMESTEP",
    "TRAIN_SUCCESS_DISTANCE",
    "VELOCITY_LIMIT",
    "VELOCITY_OBS",
    "MazeConfig",
    "MujocoPointBackend",
    "NumpyPointBackend",
    "ObsDict",
    "PointMazeEnv",
    "PointMazeSimulator",
    "PointMazeVectorEnv",
    "WallCollider",
    "build_point_maze_model",
    "goal_distance",
    "point_move",
    "resolve_layout",
    "wrap_heading",
]

# --- constants (with where they come from) --------------------------------------------------------------

TRAIN_SUCCESS_DISTANCE = 0.9
"""HER/training reward: 1 if ‖achieved − goal‖ ≤ 0.9 (HMEpp her_modules/her.py ``compute_her_rewards``)."""

EVAL_SUCCESS_DISTANCE = 1.99
"""Evaluation score: 1 if the final position is within 1.99 of the final cell centre (HMEpp
``MazeEnv.compute_reward`` after commit 4ea37a1; the circle inscribed in the 4 × 4 cell)."""

GRAPH_SUCCESS = "same cell"
"""Semantic-graph success: the achieved cell equals the goal cell at the last step (HMEpp rollout.py)."""

INIT_HEADING_NOISE = 0.1
INIT_VELOCITY_STD = 0.1
"""``PointEnv.reset_model``: qpos += U(±0.1), qvel += N(0, 0.1²) (x, y are then teleported to the start)."""

BACKENDS: tuple[str, ...] = tuple(BACKEND_CLASSES)
VELOCITY_OBS: tuple[str, ...] = ("zero", "delta", "physics")
OBS_DIM, ACTION_DIM, GOAL_DIM = 6, 2, 2

ObsDict = dict[str, np.ndarray]
_INFO_KEYS = ("cell", "goal_cell", "same_cell", "is_success")


def goal_distance(achieved: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Euclidean distance over the last axis (any leading shape)."""
    d = np.asarray(achieved, dtype=float) - np.asarray(goal, dtype=float)
    return cast(np.ndarray, np.sqrt(np.sum(d * d, axis=-1)))


def _parse_choice(name: str, value: str, allowed: tuple[str, ...]) -> str:
    if value not in allowed:
        raise ValueError(f"unknown {name} {value!r}; expected one of {', '.join(allowed)}")
    return value


def resolve_layout(maze: str | MazeLayout) -> MazeLayout:
    """A layout from its name (one of ``MAZE_NAMES``) or an already-built ``MazeLayout``."""
    if isinstance(maze, MazeLayout):
        return maze
    if not isinstance(maze, str):
        raise TypeError(
            f"maze must be a name ({', '.join(MAZE_NAMES)}) or a MazeLayout, got {type(maze).__name__}"
        )
    return get_layout(maze)


# --- the batched simulator both envs share ----------------------------------------------------------------


@dataclass(frozen=True)
class MazeConfig:
    """Validated settings shared by the single and the vector env (see the module docstring)."""

    layout: MazeLayout
    backend: str = "numpy"
    turn_scale: float = 1.0
    velocity_obs: str = "zero"
    success_distance: float = TRAIN_SUCCESS_DISTANCE

    @classmethod
    def create(
        cls,
        maze: str | MazeLayout,
        backend: str,
        turn_scale: float,
        velocity_obs: str,
        success_distance: float,
    ) -> MazeConfig:
        """Check every argument and name the allowed values in the error."""
        layout = resolve_layout(maze)
        _parse_choice("backend", backend, BACKENDS)
        _parse_choice("velocity_obs", velocity_obs, VELOCITY_OBS)
        if velocity_obs == "physics" and backend != "mujoco":
            raise ValueError(
                "velocity_obs='physics' needs backend='mujoco' (numpy has no physics velocities); "
                "use velocity_obs='zero' or 'delta'"
            )
        if not (np.isfinite(turn_scale) and turn_scale > 0):
            raise ValueError(
                f"turn_scale must be a positive number (1.0 = HMEpp, 0.25 = point.xml ctrlrange), "
                f"got {turn_scale!r}"
            )
        if not (np.isfinite(success_distance) and success_distance > 0):
            raise ValueError(f"success_distance must be a positive number, got {success_distance!r}")
        return cls(layout, backend, float(turn_scale), velocity_obs, float(success_distance))


class PointMazeSimulator:
    """A batch of point agents in one maze with goals: the state and transition behind both envs."""

    def __init__(self, config: MazeConfig, num_envs: int) -> None:
        if not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        self.config, self.layout, self.num_envs = config, config.layout, int(num_envs)
        collider = WallCollider(self.layout)
        self.backend = BACKEND_CLASSES[config.backend](self.layout, self.num_envs, collider)
        self.goals = np.zeros((self.num_envs, GOAL_DIM))
        self.goal_cells = np.full(self.num_envs, self.layout.start_cell, dtype=np.int64)
        self.cells = np.full(self.num_envs, self.layout.start_cell, dtype=np.int64)
        self._obs_velocity = np.zeros((self.num_envs, 3))
        self._all = np.ones(self.num_envs, dtype=bool)
        self._all_valid = np.ones(self.num_envs, dtype=bool)
        self._all_valid.setflags(write=False)
        self._success: np.ndarray | None = None

    # inputs -----------------------------------------------------------------------------------------
    def env_mask(self, mask: Any) -> np.ndarray:
        """``None`` → all envs; otherwise a (num_envs,) bool array."""
        if mask is None:
            return self._all
        arr: np.ndarray = np.asarray(mask)
        if arr.shape != (self.num_envs,) or arr.dtype != bool:
            raise ValueError(
                f"reset_mask/mask must be a bool array of shape ({self.num_envs},), "
                f"got dtype {arr.dtype} shape {arr.shape}"
            )
        return arr

    def _rows_for(self, values: Any, mask: np.ndarray, tail: tuple[int, ...], what: str) -> np.ndarray:
        """Accept values for every env (num_envs, ...) or only for the masked ones (mask.sum(), ...)."""
        arr: np.ndarray = np.asarray(values)
        n_masked = int(mask.sum())
        if arr.shape == (self.num_envs, *tail):
            selected: np.ndarray = arr[mask]
            return selected
        if arr.shape == (n_masked, *tail):
            return arr
        raise ValueError(
            f"{what} must have shape ({self.num_envs}, {', '.join(map(str, tail))}) or "
            f"({n_masked}, {', '.join(map(str, tail))}) for the selected envs, got {arr.shape}"
        )

    # goals ------------------------------------------------------------------------------------------
    def set_goals(
        self,
        mask: np.ndarray,
        goals: Any = None,
        goal_cells: Any = None,
        rngs: Sequence[np.random.Generator] | None = None,
    ) -> None:
        """Set the masked envs' goals from positions, from cell ids (their centres), or at random cells
        (one draw from each masked env's generator in ``rngs``, indexed by env)."""
        if goals is not None and goal_cells is not None:
            raise ValueError("give either goals (positions) or goal_cells (cell ids), not both")
        if goals is not None:
            xy = self._rows_for(goals, mask, (GOAL_DIM,), "goals").astype(float)
            if not np.all(np.isfinite(xy)):
                raise ValueError(f"goals must be finite positions, got {xy!r}")
        else:
            if goal_cells is None:
                if rngs is None:
                    raise ValueError("random goals need the envs' generators")
                top = self.layout.num_cells + 1
                goal_cells = np.array(
                    [rngs[int(b)].integers(1, top) for b in np.flatnonzero(mask)], dtype=np.int64
                )
            cells = self._rows_for(goal_cells, mask, (), "goal_cells")
            xy = self.layout.centre_of(cells)
        self.goals[mask] = xy
        self.goal_cells[mask] = self.layout.cell_of(xy)
        self._success = None

    # state ------------------------------------------------------------------------------------------
    def teleport_to_start(self, mask: np.ndarray, rngs: Sequence[np.random.Generator] | None) -> None:
        """Move the masked envs to the start cell centre. With ``rngs`` (first or seeded reset: one
        generator per env) also draw each a fresh heading U(±0.1) and velocity N(0, 0.1²) (used by MuJoCo
        only, drawn on both backends so that a seed gives the same headings whatever the backend)."""
        heading = qvel = None
        if rngs is not None:
            rows = np.flatnonzero(mask).tolist()
            heading = np.array([rngs[b].uniform(-INIT_HEADING_NOISE, INIT_HEADING_NOISE) for b in rows])
            qvel = np.array([rngs[b].normal(0.0, INIT_VELOCITY_STD, size=3) for b in rows]).reshape(-1, 3)
        self.backend.teleport(mask, heading, qvel)
        self._obs_velocity[mask] = 0.0
        self.cells[mask] = self.layout.start_cell
        self._success = None

    def step(self, actions: Any) -> None:
        """Advance every env by one step with ``actions`` of shape (num_envs, 2), clipped to [-1, 1]."""
        a = np.asarray(actions, dtype=float)
        if a.shape != (self.num_envs, ACTION_DIM):
            raise ValueError(f"actions must have shape ({self.num_envs}, {ACTION_DIM}), got {a.shape}")
        a = np.minimum(np.maximum(a, -1.0), 1.0)
        before = self.backend.qpos if self.config.velocity_obs == "delta" else None
        self.backend.step(a[:, 0], a[:, 1] * self.config.turn_scale, self.cells)
        qpos = self.backend.qpos
        if before is not None:
            self._obs_velocity = (
                np.concatenate(
                    [qpos[:, :2] - before[:, :2], wrap_heading(qpos[:, 2:3] - before[:, 2:3])], axis=1
                )
                / TIMESTEP
            )
        elif self.config.velocity_obs == "physics":
            self._obs_velocity = self.backend.qvel
        self.cells = self.layout.cell_of(qpos[:, :2])
        self._success = None

    # outputs ----------------------------------------------------------------------------------------
    @property
    def positions(self) -> np.ndarray:
        """(num_envs, 2) current positions (a copy)."""
        return self.backend.qpos[:, :2].copy()

    def observation(self) -> ObsDict:
        """The goal-env observation dict, arrays with a leading num_envs axis (fresh copies)."""
        qpos = self.backend.qpos
        return {
            "observation": np.concatenate([qpos, self._obs_velocity], axis=1),
            "achieved_goal": qpos[:, :2].copy(),
            "desired_goal": self.goals.copy(),
        }

    def reward(self, achieved: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """1.0 where ‖achieved − goal‖ ≤ success_distance, else 0.0, over any leading shape."""
        return (goal_distance(achieved, goal) <= self.config.success_distance).astype(np.float64)

    def success(self) -> np.ndarray:
        """(num_envs,) bool: within success_distance of the goal now (cached until the state changes)."""
        if self._success is None:
            self._success = (
                goal_distance(self.backend.qpos[:, :2], self.goals) <= self.config.success_distance
            )
        return self._success

    def info(self) -> dict[str, np.ndarray]:
        """Per-env ``cell`` (current cell id), ``goal_cell``, ``same_cell`` (graph success) and
        ``is_success`` (within success_distance of the goal)."""
        info = {
            "cell": self.cells.copy(),
            "goal_cell": self.goal_cells.copy(),
            "same_cell": (self.cells == self.goal_cells) & (self.cells != NO_CELL),
            "is_success": self.success().copy(),
        }
        # gymnasium's vector-info convention: "_key" marks the envs that key is valid for (all of them)
        return info | {f"_{key}": self._all_valid for key in _INFO_KEYS}


def _observation_space(layout: MazeLayout) -> spaces.Dict:
    xmin, xmax, ymin, ymax = layout.extent
    lo_xy, hi_xy = np.array([xmin, ymin]), np.array([xmax, ymax])
    # heading and velocities are unbounded: MuJoCo's contact drift can carry the heading past ±π and
    # push velocities past the ±12 that mujoco-maze declares.
    lo = np.concatenate([lo_xy, np.full(4, -np.inf)])
    hi = np.concatenate([hi_xy, np.full(4, np.inf)])
    return spaces.Dict(
        {
            "observation": spaces.Box(lo, hi, dtype=np.float64),
            "achieved_goal": spaces.Box(lo_xy, hi_xy, dtype=np.float64),
            "desired_goal": spaces.Box(lo_xy, hi_xy, dtype=np.float64),
        }
    )


_ACTION_SPACE = spaces.Box(-1.0, 1.0, shape=(ACTION_DIM,), dtype=np.float32)


# --- gymnasium envs ---------------------------------------------------------------------------------------


class PointMazeEnv(gym.Env):
    """One point agent in a maze, as a Gymnasium goal env (``hme/PointMaze-v0``).

    Args:
        maze: ``corridor``, ``four-rooms``, ``bottleneck``, ``hard``, ``intermediate`` (or a ``MazeLayout``).
        backend: ``numpy`` (default, exact walls, no physics) or ``mujoco`` (official bindings).
        turn_scale: rad per unit of ``a[1]``; 1.0 reproduces HMEpp (the actor's tanh output is not
            rescaled), 0.25 applies point.xml's declared ctrlrange.
        velocity_obs: ``zero`` (default), ``delta`` or ``physics`` (mujoco only); see the module docstring.
        success_distance: threshold of ``reward``/``is_success`` (default 0.9, the training threshold).

    Action Space: ``Box(-1, 1, (2,))`` = (forward step in units, turn in units of ``turn_scale`` rad);
    values outside are clipped. (The paper says 3-D; the code's action is 2-D.)

    Observation Space: Dict with ``observation`` = [x, y, heading, vx, vy, ω] (6,), ``achieved_goal`` =
    (x, y), ``desired_goal`` = the goal (x, y), all float64.

    Rewards: ``compute_reward(achieved_goal, desired_goal, info)`` = 1.0 within ``success_distance``, else
    0.0; vectorised over leading axes; equal to the step reward.

    Starting State: the start cell centre (0, 0). ``reset`` teleports there keeping the heading (HMEpp
    ``reset_goal``); the first reset and any seeded reset draw the heading from U(±0.1).
    ``options``: ``{"goal": (x, y)}`` or ``{"goal_cell": id}``; neither → a uniformly random cell centre.

    Episode End: never (``terminated = truncated = False``); the caller runs fixed-length mini-episodes.

    Info: ``cell`` (current cell id, 0 = none), ``goal_cell``, ``same_cell`` (graph success), ``is_success``.

    Version History: v0 — first version (HMEpp's point maze on mujoco 4 / numpy).
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 (gymnasium convention)

    def __init__(
        self,
        maze: str | MazeLayout = "four-rooms",
        backend: str = "numpy",
        *,
        turn_scale: float = 1.0,
        velocity_obs: str = "zero",
        success_distance: float = TRAIN_SUCCESS_DISTANCE,
    ) -> None:
        self.config = MazeConfig.create(maze, backend, turn_scale, velocity_obs, success_distance)
        self.layout = self.config.layout
        self._sim = PointMazeSimulator(self.config, 1)
        self.observation_space = _observation_space(self.layout)
        self.action_space = _ACTION_SPACE
        self._initialised = False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[ObsDict, dict[str, Any]]:
        """Teleport to the start cell and set the goal (see the class docstring)."""
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"goal", "goal_cell"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; expected 'goal' or 'goal_cell'")
        sim = self._sim
        full = seed is not None or not self._initialised
        sim.teleport_to_start(sim.env_mask(None), [self.np_random] if full else None)
        self._initialised = True
        goal = options.get("goal")
        cell = options.get("goal_cell")
        sim.set_goals(
            sim.env_mask(None),
            goals=None if goal is None else np.asarray(goal, float)[None],
            goal_cells=None if cell is None else np.asarray([cell]),
            rngs=[self.np_random],
        )
        return self._obs(), self._info()

    def step(self, action: Any) -> tuple[ObsDict, float, bool, bool, dict[str, Any]]:
        """One env step; see the class docstring."""
        a = np.asarray(action, dtype=float)
        if a.shape != (ACTION_DIM,):
            raise ValueError(f"action must have shape ({ACTION_DIM},), got {a.shape}")
        if not self._initialised:
            raise gym.error.ResetNeeded("call reset() before step()")
        self._sim.step(a[None])
        obs = self._obs()
        reward = float(self.compute_reward(obs["achieved_goal"], obs["desired_goal"], None))
        return obs, reward, False, False, self._info()

    def set_goal(self, goal: Any = None, *, goal_cell: int | None = None) -> ObsDict:
        """Change the goal without moving the point (chaining mini-episodes); returns the observation."""
        if (goal is None) == (goal_cell is None):
            raise ValueError("give exactly one of goal (x, y) or goal_cell (cell id)")
        self._sim.set_goals(
            self._sim.env_mask(None),
            goals=None if goal is None else np.asarray(goal, float)[None],
            goal_cells=None if goal_cell is None else np.asarray([goal_cell]),
        )
        return self._obs()

    def compute_reward(
        self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any = None
    ) -> np.ndarray:
        """1.0 within ``success_distance`` of the goal, else 0.0; any leading shape (HER relabelling)."""
        return self._sim.reward(achieved_goal, desired_goal)

    def _obs(self) -> ObsDict:
        return {k: v[0] for k, v in self._sim.observation().items()}

    def _info(self) -> dict[str, Any]:
        info = self._sim.info()
        return {  # the single env reports plain Python values
            "cell": int(info["cell"][0]),
            "goal_cell": int(info["goal_cell"][0]),
            "same_cell": bool(info["same_cell"][0]),
            "is_success": bool(info["is_success"][0]),
        }


class PointMazeVectorEnv(VectorEnv):
    """``num_envs`` point agents in one maze, batched (``gym.make_vec("hme/PointMaze-v0", n)``).

    Same arguments and semantics as ``PointMazeEnv``, plus ``num_envs``. Autoreset is DISABLED: nothing
    resets unless you ask. The trainer's loop:

    - ``reset(seed=s)`` once: all envs at the start cell, headings drawn, random goals.
    - ``reset(options={"reset_mask": m, "goals": g})`` (or ``"goal_cells": c``): teleport the envs where
      ``m`` is True back to the start cell keeping heading/velocity, and give them goals. ``g`` is
      (num_envs, 2) or (m.sum(), 2); ``c`` is (num_envs,) or (m.sum(),); without either they get random
      cell centres. Unmasked envs are untouched (their rows are returned unchanged).
    - ``set_goals(g, mask=None)`` / ``set_goal_cells(c, mask=None)``: new goals without moving
      (the next mini-episode of a chain); both return the observation dict.

    ``step(actions (num_envs, 2))`` returns ``(obs, reward, terminated, truncated, info)``: ``obs`` a dict of
    float64 arrays ``observation`` (B, 6), ``achieved_goal`` (B, 2), ``desired_goal`` (B, 2); ``reward``
    (B,) float64 in {0, 1} at ``success_distance``; ``terminated``/``truncated`` (B,) all False; ``info``
    with (B,) arrays ``cell``, ``goal_cell``, ``same_cell``, ``is_success``. The maze (cells, centres,
    ``cell_of``, ``cell_graph``) is ``env.layout``.
    """

    metadata: dict[str, Any] = {"render_modes": [], "autoreset_mode": AutoresetMode.DISABLED}  # noqa: RUF012

    def __init__(
        self,
        num_envs: int = 1,
        maze: str | MazeLayout = "four-rooms",
        backend: str = "numpy",
        *,
        turn_scale: float = 1.0,
        velocity_obs: str = "zero",
        success_distance: float = TRAIN_SUCCESS_DISTANCE,
    ) -> None:
        self.config = MazeConfig.create(maze, backend, turn_scale, velocity_obs, success_distance)
        self.layout = self.config.layout
        self._sim = PointMazeSimulator(self.config, num_envs)
        self.num_envs = self._sim.num_envs
        self.single_observation_space = _observation_space(self.layout)
        self.single_action_space = _ACTION_SPACE
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._terminated = np.zeros(self.num_envs, dtype=bool)
        self._rngs = [seeding.np_random(None)[0] for _ in range(self.num_envs)]
        self._initialised = False

    def reset(
        self, *, seed: int | Sequence[int] | np.ndarray | None = None, options: dict[str, Any] | None = None
    ) -> tuple[ObsDict, dict[str, Any]]:
        """Teleport the masked envs to the start cell and set their goals (see the class docstring).

        ``seed`` is an int (env k gets ``seed + k``, as ``SyncVectorEnv`` and the Fetch vector env do, so
        env k behaves as a ``PointMazeEnv`` reset with ``seed + k``) or one seed per env; only the masked
        envs are reseeded, and a seeded reset re-initialises their headings.
        """
        seeds = self._seeds(seed)
        options = dict(options or {})
        unknown = set(options) - {"reset_mask", "goals", "goal_cells"}
        if unknown:
            raise ValueError(
                f"unknown reset options {sorted(unknown)}; expected 'reset_mask', 'goals', 'goal_cells'"
            )
        sim = self._sim
        mask = sim.env_mask(options.get("reset_mask"))
        if not self._initialised and not mask.all():
            raise ValueError("the first reset must reset every env (omit reset_mask or pass all True)")
        if seeds is not None:
            for b in np.flatnonzero(mask):
                self._rngs[b] = seeding.np_random(seeds[b])[0]
        full = seeds is not None or not self._initialised
        sim.teleport_to_start(mask, self._rngs if full else None)
        self._initialised = True
        sim.set_goals(mask, goals=options.get("goals"), goal_cells=options.get("goal_cells"), rngs=self._rngs)
        return sim.observation(), sim.info()

    def step(self, actions: Any) -> tuple[ObsDict, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """One step of every env; see the class docstring for what comes back."""
        if not self._initialised:
            raise gym.error.ResetNeeded("call reset() before step()")
        sim = self._sim
        sim.step(actions)
        reward = sim.success().astype(np.float64)  # = compute_reward(achieved_goal, desired_goal)
        return sim.observation(), reward, self._terminated.copy(), self._terminated.copy(), sim.info()

    def set_goals(self, goals: Any, mask: Any = None) -> ObsDict:
        """New goal positions for the envs in ``mask`` (default all), without moving them.

        ``goals`` is (num_envs, 2) or one row per selected env; returns the observation dict."""
        mask = self._sim.env_mask(mask)
        self._sim.set_goals(mask, goals=goals)
        return self._sim.observation()

    def set_goal_cells(self, goal_cells: Any, mask: Any = None) -> ObsDict:
        """New goals at the centres of cell ids ``goal_cells`` for the envs in ``mask``, without moving them.

        ``goal_cells`` is (num_envs,) or one id per selected env; returns the observation dict."""
        mask = self._sim.env_mask(mask)
        self._sim.set_goals(mask, goal_cells=goal_cells)
        return self._sim.observation()

    def compute_reward(
        self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any = None
    ) -> np.ndarray:
        """1.0 within ``success_distance`` of the goal, else 0.0; any leading shape (HER relabelling)."""
        return self._sim.reward(achieved_goal, desired_goal)

    @property
    def positions(self) -> np.ndarray:
        """(num_envs, 2) current positions (a copy)."""
        return self._sim.positions

    def _seeds(self, seed: int | Sequence[int] | np.ndarray | None) -> list[int] | None:
        return per_env_seeds(seed, self.num_envs)

    @property
    def cells(self) -> np.ndarray:
        """(num_envs,) current cell ids (a copy)."""
        return self._sim.cells.copy()

    @property
    def goals(self) -> np.ndarray:
        """(num_envs, 2) current goals (a copy)."""
        return self._sim.goals.copy()
