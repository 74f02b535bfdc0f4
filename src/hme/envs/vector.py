"""K Fetch Manipulate worlds stepped together on ``mujoco.batch.Batch``'s thread pool.

The vector env shares every line of per-world logic with :class:`FetchManipulateEnv` through
:mod:`hme.envs.fetch_core` (actions, observations and configurations are computed in one call over
the ``(K, ...)`` views the batch binds), and ``mujoco.batch`` results are bit-identical to stepping
one ``MjData`` per world, so world k equals a single env reset with seed ``seed + k`` and fed the same
actions (a test checks it).

Autoreset is disabled (``metadata["autoreset_mode"] = AutoresetMode.DISABLED``): the caller resets
chosen worlds with ``reset(options={"reset_mask": mask, "goals": goals})`` and changes goals with
:meth:`FetchManipulateVectorEnv.set_goals`, so the training loop decides rollout and episode lengths.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import mujoco
import mujoco.batch
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from hme.envs import fetch_core as core
from hme.envs import fetch_starts
from hme.envs.fetch_manipulate import ObsDict, action_space, observation_space
from hme.envs.fetch_scene import N_SUBSTEPS, compile_scene, grip_state
from hme.envs.render import OffscreenRenderer, check_render_mode, viewer_camera
from hme.envs.seeding import per_env_seeds
from hme.semantics.layout import ON_TABLE_Z, Layout, check_n_blocks, check_on_table_z, layout

RESET_OPTIONS = ("reset_mask", "goals")


def available_cpus() -> int:
    """CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


class FetchManipulateVectorEnv(VectorEnv):
    """``num_envs`` Fetch Manipulate worlds with batched observations, rewards and configurations.

    Args:
        num_envs: number of worlds K.
        n_blocks, reward_type, render_mode, width, height, on_table_z: as for ``FetchManipulateEnv``.
        num_threads: threads of the batch's pool (default: every CPU this process may use).
        max_episode_steps: steps after a world's reset at which its ``truncations`` entry turns True
            (``make_vec`` passes the registered 200); None never truncates. Nothing resets on its own.
    """

    # gymnasium declares ``metadata`` an instance variable
    metadata: dict[str, Any] = {  # noqa: RUF012
        "render_modes": ["rgb_array"],
        "render_fps": 25,
        "autoreset_mode": AutoresetMode.DISABLED,
    }

    def __init__(
        self,
        num_envs: int,
        n_blocks: int = 5,
        reward_type: str = "incremental",
        render_mode: str | None = None,
        num_threads: int | None = None,
        max_episode_steps: int | None = None,
        width: int = 480,
        height: int = 480,
        on_table_z: float = ON_TABLE_Z,
        **unknown: Any,
    ) -> None:
        if unknown:
            raise ValueError(
                f"unknown keyword argument(s) {sorted(unknown)} for FetchManipulateVectorEnv; "
                "expected num_envs, n_blocks, reward_type, render_mode, num_threads, max_episode_steps, "
                "width, height, on_table_z"
            )
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if num_threads is None:
            num_threads = available_cpus()
        if isinstance(num_threads, bool) or not isinstance(num_threads, int | np.integer) or num_threads < 1:
            raise ValueError(f"num_threads must be a positive integer or None, got {num_threads!r}")
        if max_episode_steps is not None and (
            isinstance(max_episode_steps, bool)
            or not isinstance(max_episode_steps, int)
            or max_episode_steps < 1
        ):
            raise ValueError(
                f"max_episode_steps must be a positive integer or None, got {max_episode_steps!r}"
            )

        self.num_envs = int(num_envs)
        self.n_blocks = check_n_blocks(n_blocks)
        self.on_table_z = check_on_table_z(on_table_z)
        self.reward_type = core.check_reward_type(reward_type)
        self.render_mode = check_render_mode(render_mode)
        self.max_episode_steps = max_episode_steps
        self.layout: Layout = layout(self.n_blocks)
        scene = compile_scene(self.n_blocks)
        self.model: mujoco.MjModel = scene.model
        self.n_substeps = N_SUBSTEPS
        self.num_threads = int(num_threads)
        self.batch = mujoco.batch.Batch(self.model, self.num_envs, self.num_threads)
        self.initial_gripper_xpos = scene.initial_grip_pos
        self._ids = scene.ids
        self._initial_state = scene.initial_state
        self._world = core.WorldArrays.of_batch(self.batch)

        self.single_observation_space = observation_space(self.n_blocks)
        self.single_action_space = action_space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

        self._rngs: list[np.random.Generator] = [seeding.np_random()[0] for _ in range(self.num_envs)]
        self._goals = core.default_goals(self.n_blocks, self.num_envs)
        self._elapsed = np.zeros(self.num_envs, dtype=np.int64)
        self._frame_size = (width, height)
        self._renderer: OffscreenRenderer | None = None
        self._render_data: mujoco.MjData | None = None
        self.camera = viewer_camera(self.initial_gripper_xpos)
        self.batch.state[:] = self._initial_state
        self.batch.forward()

    # gymnasium API ------------------------------------------------------------------------------

    def reset(
        self, *, seed: int | Sequence[int] | np.ndarray | None = None, options: dict[str, Any] | None = None
    ) -> tuple[ObsDict, dict[str, Any]]:
        """Reset the worlds in ``options["reset_mask"]`` (default: all).

        ``seed`` is an int (world k gets ``seed + k``, as ``SyncVectorEnv`` does) or one seed per world;
        only reset worlds are reseeded. ``options["goals"]`` gives their goals, either ``(K, D)`` (rows
        of other worlds are ignored) or one row per reset world; by default their goal is all -1.
        """
        options = dict(options or {})
        unknown = sorted(set(options) - set(RESET_OPTIONS))
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; expected {list(RESET_OPTIONS)}")
        mask = self._mask(options.get("reset_mask"), "reset_mask")
        rows = np.flatnonzero(mask)
        seeds = self._seeds(seed)
        if seed is not None and not isinstance(seed, Sequence | np.ndarray):
            super().reset(seed=int(seed))
        if seeds is not None:
            for k in rows:
                self._rngs[k] = seeding.np_random(seeds[k])[0]

        goals = options.get("goals")
        if goals is None:
            self._goals[rows] = core.default_goals(self.n_blocks, len(rows))
        else:
            self._goals[rows] = self._goal_rows(goals, rows, "goals")

        if rows.size:
            self.batch.state[rows] = self._initial_state
            xy = core.sample_block_xy([self._rngs[k] for k in rows], self.n_blocks, self.initial_gripper_xpos)
            core.place_blocks(self._world, self._ids, rows, xy)
            self.batch.forward(rows)
        self._elapsed[rows] = 0
        obs = self._observation()
        return obs, self._infos(obs)

    def step(self, actions: np.ndarray) -> tuple[ObsDict, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        clipped = core.check_actions(actions, self.num_envs, batched=True)
        core.apply_actions(self._world, self._ids, clipped)
        self.batch.step(nstep=self.n_substeps)
        self._elapsed += 1
        obs = self._observation()
        rewards = self.compute_reward(obs["achieved_goal"], obs["desired_goal"], None)
        terminations = np.zeros(self.num_envs, dtype=bool)
        if self.max_episode_steps is None:
            truncations = np.zeros(self.num_envs, dtype=bool)
        else:
            truncations = self._elapsed >= self.max_episode_steps
        return obs, rewards, terminations, truncations, self._infos(obs)

    def render(self) -> tuple[np.ndarray, ...] | None:
        """One RGB frame per world (a Python loop over worlds: rendering is never a hot path)."""
        if self.render_mode is None:
            return None
        if self._renderer is None:
            self._renderer = OffscreenRenderer(self.model, *self._frame_size)
            self._render_data = mujoco.MjData(self.model)
        frames = []
        for k in range(self.num_envs):
            self.batch.get_data(k, self._render_data)
            mujoco.mj_forward(self.model, self._render_data)
            frames.append(self._renderer.render(self._render_data, self.camera))
        return tuple(frames)

    def close_extras(self, **kwargs: Any) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # goal-env API -------------------------------------------------------------------------------

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: object) -> np.ndarray:
        """Reward for any leading batch shape (float32), as ``FetchManipulateEnv.compute_reward``."""
        return core.compute_reward(achieved_goal, desired_goal, self.reward_type)

    def set_goals(self, goals: np.ndarray, mask: np.ndarray | None = None) -> ObsDict:
        """Change the goals of the worlds in ``mask`` (default: all) without a reset; returns the observation.

        ``goals`` is ``(K, D)`` or one row per selected world.
        """
        rows = np.flatnonzero(self._mask(mask, "mask"))
        self._goals[rows] = self._goal_rows(goals, rows, "goals")
        return self._observation()

    def arrange_starts(
        self,
        held_rows: np.ndarray,
        held_blocks: np.ndarray,
        stack_rows: np.ndarray,
        stack_orders: np.ndarray,
        below_rows: np.ndarray | None = None,
        below_blocks: np.ndarray | None = None,
        grasp_rows: np.ndarray | None = None,
        grasp_blocks: np.ndarray | None = None,
        grasp_heights: np.ndarray | None = None,
        pair_rows: np.ndarray | None = None,
        pairs: np.ndarray | None = None,
        pair_sides: np.ndarray | None = None,
        under_rows: np.ndarray | None = None,
        under_gap: float | None = None,
    ) -> ObsDict:
        """Turn just-reset worlds into non-coplanar starts (:mod:`hme.envs.fetch_starts`): world
        ``held_rows[i]`` holds block ``held_blocks[i]`` in its closed gripper, world ``stack_rows[i]`` stacks
        the blocks of ``stack_orders[i]`` (base first, -1 padding), world ``below_rows[i]`` has block
        ``below_blocks[i]`` right below its gripper, world ``grasp_rows[i]`` has its gripper lowered around
        block ``grasp_blocks[i]`` with the fingers open (or above it, the grip site ``grasp_heights[i]`` m
        above the block's centre; None: all at 0), world ``pair_rows[i]`` has block ``pairs[i, 1]`` beside
        block ``pairs[i, 0]`` on the side ``pair_sides[i]`` (:meth:`pair_sides`), and the stacks of the worlds
        of ``stack_rows`` also in ``under_rows`` are built right below the grip site (their base moved there
        first; with ``under_gap`` the gripper is first moved so that the held block's bottom is that many m
        above the stack's top, :func:`hme.envs.fetch_starts.grip_height_over_stack`); returns the
        observation."""
        held_rows = np.asarray(held_rows, dtype=np.int64)
        stack_rows = np.asarray(stack_rows, dtype=np.int64)
        below_rows, below_blocks = self._rows_with_blocks(below_rows, below_blocks, "below")
        grasp_rows, grasp_blocks = self._rows_with_blocks(grasp_rows, grasp_blocks, "grasp")
        under_rows = np.zeros(0, dtype=np.int64) if under_rows is None else np.asarray(under_rows, np.int64)
        if under_rows.size:
            under = np.isin(stack_rows, under_rows)
            if under.sum() != np.unique(under_rows).size:
                raise ValueError(f"under_rows {under_rows.tolist()} must be stack rows")
            bases = np.asarray(stack_orders, dtype=np.int64)[under, 0]
            if under_gap is not None:
                over = np.sort(stack_rows[under])
                height = fetch_starts.grip_height_over_stack(under_gap)
                self._move_gripper(over, np.full(over.size, height))
            fetch_starts.move_under_grip(self._world, self._ids, stack_rows[under], bases)
        if held_rows.size:
            fetch_starts.hold_blocks(self._world, self._ids, held_rows, held_blocks)
        if stack_rows.size:
            fetch_starts.stack_blocks(self._world, self._ids, stack_rows, stack_orders)
        pair_rows = (
            np.zeros(0, dtype=np.int64) if pair_rows is None else np.asarray(pair_rows, dtype=np.int64)
        )
        if pair_rows.size:
            if pairs is None or pair_sides is None:
                raise ValueError(f"pair_rows {pair_rows.tolist()} need pairs and pair_sides (one per world)")
            fetch_starts.pair_blocks(self._world, self._ids, pair_rows, pairs, pair_sides)
        if below_rows.size:
            fetch_starts.place_below(self._world, self._ids, below_rows, below_blocks)
        if grasp_rows.size:
            heights = np.zeros(grasp_rows.size) if grasp_heights is None else np.asarray(grasp_heights, float)
            if heights.shape != grasp_rows.shape:
                raise ValueError(
                    f"grasp_heights {heights.tolist()} must give one height per grasp row "
                    f"{grasp_rows.tolist()}"
                )
            self._move_gripper(grasp_rows, heights)
            fetch_starts.place_between_fingers(self._world, self._ids, grasp_rows, grasp_blocks)
        # sorted, as mujoco.batch wants
        rows = np.unique(np.concatenate([held_rows, stack_rows, below_rows, grasp_rows, pair_rows]))
        if rows.size:
            self.batch.forward(rows)
        return self._observation()

    def blocks_clear_of_gripper(self, rows: np.ndarray) -> np.ndarray:
        """(n, N) whether each block of worlds ``rows`` may be the base of a stack of three or more."""
        return fetch_starts.stack_base_clear(self._world, self._ids, np.asarray(rows, dtype=np.int64))

    def pair_sides(self, rows: np.ndarray) -> np.ndarray:
        """(n, N) the side (+1, -1 along x; 0: none) where a block put beside each block of worlds ``rows``
        would go (:func:`hme.envs.fetch_starts.pair_sides`)."""
        return fetch_starts.pair_sides(self._world, self._ids, np.asarray(rows, dtype=np.int64))

    def blocks_under_gripper(self, rows: np.ndarray) -> np.ndarray:
        """(n, N) whether each block of worlds ``rows`` lies where a block put below the gripper would be."""
        return fetch_starts.blocks_under_grip(self._world, self._ids, np.asarray(rows, dtype=np.int64))

    def blocks_in_open_fingers(self, rows: np.ndarray) -> np.ndarray:
        """(n, N) whether each block of worlds ``rows`` lies where the lowered open fingers would touch it."""
        return fetch_starts.blocks_in_open_fingers(self._world, self._ids, np.asarray(rows, dtype=np.int64))

    @property
    def goals(self) -> np.ndarray:
        """A copy of the current goals, ``(K, D)``."""
        return self._goals.copy()

    @property
    def elapsed_steps(self) -> np.ndarray:
        """Steps since each world's last reset, ``(K,)``."""
        return self._elapsed.copy()

    # internals ----------------------------------------------------------------------------------

    @staticmethod
    def _rows_with_blocks(
        rows: np.ndarray | None, blocks: np.ndarray | None, start: str
    ) -> tuple[np.ndarray, np.ndarray]:
        """``rows`` and ``blocks`` as int64 arrays (empty for None); rows without blocks are a ValueError."""
        rows = np.zeros(0, dtype=np.int64) if rows is None else np.asarray(rows, dtype=np.int64)
        if blocks is None:
            if rows.size:
                raise ValueError(f"{start}_rows {rows.tolist()} need {start}_blocks (one block per world)")
            blocks = np.zeros(0, dtype=np.int64)
        return rows, np.asarray(blocks, dtype=np.int64)

    def _move_gripper(self, rows: np.ndarray, heights: np.ndarray) -> None:
        """Give worlds ``rows`` (sorted) the scene's robot with its grip site at ``heights`` (one per row)
        above a resting block's centre (:func:`hme.envs.fetch_scene.grip_state`), keeping their blocks'
        poses."""
        block_qpos = self._ids.block_qpos.reshape(-1)
        kept = self._world.qpos[rows[:, None], block_qpos[None]].copy()
        for height in np.unique(heights):  # a few configured heights, each state computed once
            self.batch.state[rows[heights == height]] = grip_state(self.n_blocks, float(height))
        self._world.qpos[rows[:, None], block_qpos[None]] = kept
        self._world.qvel[rows[:, None], self._ids.block_dof.reshape(-1)[None]] = 0.0
        self.batch.forward(rows)  # the grip site where the moved robot puts it

    def _mask(self, mask: object, name: str) -> np.ndarray:
        if mask is None:
            return np.ones(self.num_envs, dtype=bool)
        array = np.asarray(mask)
        if array.shape != (self.num_envs,) or array.dtype != np.bool_:
            raise ValueError(
                f"{name} must be a boolean array of shape ({self.num_envs},), got {array.dtype} {array.shape}"
            )
        return array

    def _seeds(self, seed: int | Sequence[int] | np.ndarray | None) -> list[int] | None:
        return per_env_seeds(seed, self.num_envs)

    def _goal_rows(self, goals: object, rows: np.ndarray, name: str) -> np.ndarray:
        array = np.asarray(goals)
        if array.ndim == 2 and array.shape[0] == self.num_envs:
            result: np.ndarray = core.check_goals(array, self.n_blocks, (self.num_envs,))[rows]
            return result
        if array.ndim == 2 and array.shape[0] == len(rows):
            return core.check_goals(array, self.n_blocks, (len(rows),))
        raise ValueError(
            f"{name} must have shape ({self.num_envs}, {self.layout.dim}) or "
            f"({len(rows)}, {self.layout.dim}) (one row per selected world), got {array.shape}"
        )

    def _observation(self) -> ObsDict:
        return {
            "observation": core.observe(self._world, self._ids),
            "achieved_goal": core.achieved_configurations(self._world, self._ids, self.on_table_z),
            "desired_goal": self._goals.copy(),
        }

    @staticmethod
    def _infos(obs: ObsDict) -> dict[str, Any]:
        success = (obs["achieved_goal"] == obs["desired_goal"]).all(axis=1)
        return {"is_success": success, "_is_success": np.ones_like(success)}
