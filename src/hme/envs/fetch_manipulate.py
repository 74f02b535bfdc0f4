"""Fetch Manipulate: the paper's N-block world as a gymnasium goal env on the official MuJoCo bindings."""

from __future__ import annotations

from typing import Any

import gymnasium
import mujoco
import numpy as np
from gymnasium import spaces

from hme.envs import fetch_core as core
from hme.envs.fetch_scene import N_SUBSTEPS, STATE_SPEC, compile_scene
from hme.envs.render import OffscreenRenderer, check_render_mode, viewer_camera
from hme.semantics.layout import ON_TABLE_Z, Layout, check_n_blocks, check_on_table_z, layout

ObsDict = dict[str, np.ndarray]
RESET_OPTIONS = ("goal",)


def observation_space(n_blocks: int) -> spaces.Dict:
    """The goal-env observation space of one world with ``n_blocks`` blocks."""
    dim = layout(n_blocks).dim
    goal = spaces.Box(-1.0, 1.0, shape=(dim,), dtype=np.float32)
    return spaces.Dict(
        {
            "observation": spaces.Box(
                -np.inf, np.inf, shape=(core.observation_dim(n_blocks),), dtype=np.float32
            ),
            "achieved_goal": goal,
            "desired_goal": goal,
        }
    )


def action_space() -> spaces.Box:
    """Gripper displacement (x 0.05 m per axis) and finger command, each in [-1, 1]."""
    return spaces.Box(-1.0, 1.0, shape=(core.ACTION_DIM,), dtype=np.float32)


class FetchManipulateEnv(gymnasium.Env[ObsDict, np.ndarray]):
    """A Fetch arm facing N coloured blocks on a table; goals are semantic configurations.

    Description:
        The authors' Fetch Manipulate (docs/authors_code.md §1; paper §4.1) on mujoco 4 and gymnasium 1.
        The agent moves the gripper and opens/closes the fingers; a goal is a configuration of the
        ``close``, ``above`` and ``on_table`` predicates (layout in :mod:`hme.semantics.layout`).

    Action Space:
        ``Box(-1, 1, (4,))``: mocap displacement ``0.05 * a[:3]`` m per env step and finger target
        offset ``a[3]`` (added to each finger's position). Actions are clipped to [-1, 1]; a wrong
        shape or a NaN/inf entry raises ``ValueError``.

    Observation Space:
        ``Dict(observation, achieved_goal, desired_goal)``, float32. ``observation`` has 10 body dims
        (grip position, finger positions, grip velocity * dt, finger velocities * dt) and 15 per block
        at ``10 + 15 i``: position, euler, angular velocity * dt, velocity * dt relative to the
        gripper, position relative to the gripper. The goals are configurations in {-1, +1}^D.

    Rewards:
        ``"incremental"`` (default): the number of blocks whose predicates all match the goal (0..N);
        ``"sparse"``: 1 on an exact match, else 0. ``compute_reward`` is vectorised.

    Starting State:
        The robot after the authors' setup (grip site at about (1.342, 0.749, 0.535)); blocks resting
        flat and still on the table, uniform within 0.15 m of the gripper's xy, at least 0.0707 m
        apart, fully determined by the seed. No block is above another.

    Episode End:
        Never terminates; ``max_episode_steps=200`` at registration truncates, as the authors did.

    Arguments:
        ``n_blocks`` (2..5, default 5), ``reward_type``, ``render_mode`` (None or "rgb_array"),
        ``width``/``height`` of rendered frames (default 480), ``on_table_z`` (the highest block centre that
        is ``on_table``; default the authors' 0.426 m, docs/gangstr.md "Perceived on_table").

    Version History:
        v0: first version; dynamics of the authors' mujoco_py 2.1 runs (see docs/fetch_manipulate.md).
    """

    # gymnasium declares ``metadata`` an instance variable
    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 25}  # noqa: RUF012

    def __init__(
        self,
        n_blocks: int = 5,
        reward_type: str = "incremental",
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
        on_table_z: float = ON_TABLE_Z,
        **unknown: Any,
    ) -> None:
        if unknown:
            raise ValueError(
                f"unknown keyword argument(s) {sorted(unknown)} for FetchManipulateEnv; "
                "expected n_blocks, reward_type, render_mode, width, height, on_table_z"
            )
        self.n_blocks = check_n_blocks(n_blocks)
        self.on_table_z = check_on_table_z(on_table_z)
        self.reward_type = core.check_reward_type(reward_type)
        self.render_mode = check_render_mode(render_mode)
        self.layout: Layout = layout(self.n_blocks)
        scene = compile_scene(self.n_blocks)
        self.model: mujoco.MjModel = scene.model
        self.data = mujoco.MjData(self.model)
        self.n_substeps = N_SUBSTEPS
        self.initial_gripper_xpos = scene.initial_grip_pos
        self._ids = scene.ids
        self._initial_state = scene.initial_state
        self._world = core.WorldArrays.of_data(self.data)
        # gymnasium types spaces.Dict as a space of dicts of spaces, not of the arrays it samples
        self.observation_space = observation_space(self.n_blocks)  # type: ignore[assignment]
        self.action_space = action_space()
        self._goal = core.default_goals(self.n_blocks, 1)[0]
        self._frame_size = (width, height)
        self._renderer: OffscreenRenderer | None = None
        self.camera = viewer_camera(self.initial_gripper_xpos)
        """The camera ``render`` uses: the authors' viewer, looking at the initial gripper position."""
        self._load_initial_state()
        mujoco.mj_forward(self.model, self.data)

    # gymnasium API ------------------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[ObsDict, dict[str, Any]]:
        """Start an episode; ``options={"goal": configuration}`` sets the desired goal (else all -1)."""
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = sorted(set(options) - set(RESET_OPTIONS))
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; expected {list(RESET_OPTIONS)}")
        goal = options.get("goal")
        self._goal = (
            core.default_goals(self.n_blocks, 1)[0]
            if goal is None
            else core.check_goals(goal, self.n_blocks, ())
        )
        self._load_initial_state()
        xy = core.sample_block_xy([self.np_random], self.n_blocks, self.initial_gripper_xpos)
        core.place_blocks(self._world, self._ids, np.zeros(1, dtype=np.int64), xy)
        mujoco.mj_forward(self.model, self.data)
        obs = self._observation()
        return obs, self._info(obs)

    def step(self, action: np.ndarray) -> tuple[ObsDict, float, bool, bool, dict[str, Any]]:
        actions = core.check_actions(action, 1, batched=False)
        core.apply_actions(self._world, self._ids, actions)
        mujoco.mj_step(self.model, self.data, nstep=self.n_substeps)
        obs = self._observation()
        reward = float(self.compute_reward(obs["achieved_goal"], obs["desired_goal"], None))
        return obs, reward, False, False, self._info(obs)

    def render(self) -> np.ndarray | None:
        """An RGB frame from :attr:`camera` when ``render_mode="rgb_array"``, else None."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array'")
            return None
        if self._renderer is None:
            self._renderer = OffscreenRenderer(self.model, *self._frame_size)
        return self._renderer.render(self.data, self.camera)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        super().close()

    # goal-env API -------------------------------------------------------------------------------

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: object) -> np.ndarray:
        """Reward of ``achieved_goal`` against ``desired_goal`` for any leading batch shape (float32)."""
        return core.compute_reward(achieved_goal, desired_goal, self.reward_type)

    def set_goal(self, goal: np.ndarray) -> ObsDict:
        """Change the desired goal without a reset (to chain sub-goals); returns the new observation."""
        self._goal = core.check_goals(goal, self.n_blocks, ())
        return self._observation()

    @property
    def goal(self) -> np.ndarray:
        """A copy of the current desired goal."""
        result: np.ndarray = self._goal.copy()
        return result

    # internals ----------------------------------------------------------------------------------

    def _load_initial_state(self) -> None:
        mujoco.mj_setState(self.model, self.data, self._initial_state, STATE_SPEC)

    def _observation(self) -> ObsDict:
        return {
            "observation": core.observe(self._world, self._ids)[0],
            "achieved_goal": core.achieved_configurations(self._world, self._ids, self.on_table_z)[0],
            "desired_goal": self._goal.copy(),
        }

    @staticmethod
    def _info(obs: ObsDict) -> dict[str, Any]:
        return {"is_success": bool(np.array_equal(obs["achieved_goal"], obs["desired_goal"]))}
