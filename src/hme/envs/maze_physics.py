"""The point agent's step on two backends behind one interface (``PointBackend``): numpy and MuJoCo.

The agent is mujoco-maze's point as HMEpp uses it (docs/mazes.md §1.3): turn the heading, *teleport*
forward along it, (MuJoCo only) one physics step, then the wall collision of ``hme.envs.maze_collision``.

- ``NumpyPointBackend``: vectorised kinematics + the vectorised collision; no velocities. Several times
  faster per env step than MuJoCo once batched (``benchmarks/results/maze_env.md``).
- ``MujocoPointBackend``: the point model (``data/point_maze.xml``) plus one box per wall square, built with
  ``mujoco.MjSpec``, one ``MjData`` per env, stepped with ``mj_step`` (dt 0.02, RK4) between the teleport
  and the same collision. What it adds: contact-induced velocities (the point's sphere and arrow touch
  walls that the 0.4 collision radius allows) and the small position/heading drift they cause (one-step
  |Δxy| mean ≈ 2e-3 vs numpy).
"""

from __future__ import annotations

from collections.abc import Callable
from importlib import resources
from typing import Any, Protocol

import numpy as np

from hme.envs.maze_collision import WallCollider
from hme.envs.maze_layouts import MazeLayout

VELOCITY_LIMIT = 10.0
"""mujoco-maze ``PointEnv.VELOCITY_LIMITS``: qvel is clipped to ±10 before each MuJoCo step."""

TIMESTEP = 0.02
"""point.xml ``<option timestep>``; also the dt of ``velocity_obs="delta"``."""

MAZE_HEIGHT = 0.5
"""mujoco-maze ``maze_height``: wall boxes are ``MAZE_HEIGHT / 2 · cell_size`` half-high."""

POINT_MJCF: str = (resources.files("hme.envs") / "data" / "point_maze.xml").read_text(encoding="utf-8")
"""The point model without walls: HMEpp env/assets/point.xml, textures dropped (``data/point_maze.xml``)."""

__all__ = [
    "BACKEND_CLASSES",
    "MAZE_HEIGHT",
    "POINT_MJCF",
    "TIMESTEP",
    "VELOCITY_LIMIT",
    "MujocoPointBackend",
    "NumpyPointBackend",
    "PointBackend",
    "build_point_maze_model",
    "point_move",
    "wrap_heading",
]


class PointBackend(Protocol):
    """What the simulator needs of a backend: the (num_envs, 3) state and its two transitions."""

    name: str
    qpos: np.ndarray  # (num_envs, 3): x, y, heading
    qvel: np.ndarray  # (num_envs, 3): joint velocities (always 0 on numpy)

    def teleport(self, mask: np.ndarray, heading: np.ndarray | None, qvel: np.ndarray | None) -> None:
        """Put the masked envs at the start cell centre; optionally set their heading / velocity."""

    def step(self, forward: np.ndarray, turn: np.ndarray, cells: np.ndarray) -> None:
        """One env step for every env (``cells``: current cell ids)."""


def wrap_heading(theta: np.ndarray) -> np.ndarray:
    """Wrap once by 2π into [-π, π] as ``PointEnv.step`` does (enough for turns of at most π)."""
    return np.where(theta < -np.pi, theta + 2 * np.pi, np.where(theta > np.pi, theta - 2 * np.pi, theta))


def point_move(qpos: np.ndarray, forward: np.ndarray, turn: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``PointEnv.step``'s kinematics for a batch: the new heading (turn, wrapped once) and the position
    ``forward`` units along it, before physics and walls. Returns ``(heading (B,), xy (B, 2))``."""
    heading = wrap_heading(qpos[:, 2] + turn)
    xy = np.empty((len(qpos), 2))
    np.multiply(np.cos(heading), forward, out=xy[:, 0])
    np.multiply(np.sin(heading), forward, out=xy[:, 1])
    xy += qpos[:, :2]
    return heading, xy


class NumpyPointBackend:
    """Batched point kinematics without physics: exact walls, no velocities (docs/mazes.md §4)."""

    name = "numpy"

    def __init__(self, layout: MazeLayout, num_envs: int, collider: WallCollider) -> None:
        self.layout, self.num_envs, self.collider = layout, num_envs, collider
        self.qpos = np.zeros((num_envs, 3))  # x, y, heading
        self.qvel = np.zeros((num_envs, 3))  # always 0: there is no dynamics to produce velocities

    def teleport(self, mask: np.ndarray, heading: np.ndarray | None, qvel: np.ndarray | None) -> None:
        """Put the masked envs at the start cell centre; optionally set their heading / velocity."""
        self.qpos[mask, :2] = 0.0
        if heading is not None:
            self.qpos[mask, 2] = heading

    def step(self, forward: np.ndarray, turn: np.ndarray, cells: np.ndarray) -> None:
        """One env step for every env (``cells``: current cell ids): turn, teleport forward, collide."""
        heading, new = point_move(self.qpos, forward, turn)
        old = self.qpos[:, :2]
        qpos = np.empty_like(self.qpos)
        qpos[:, :2] = self.collider.resolve(old, new, cells)
        qpos[:, 2] = heading
        self.qpos = qpos


def build_point_maze_model(layout: MazeLayout) -> Any:
    """The MuJoCo model of a maze: ``POINT_MJCF`` plus one wall box per ``#`` square (via ``MjSpec``).

    Boxes are centred at ``(x, y, h)`` with half-sizes ``(s/2, s/2, h)``, ``h = MAZE_HEIGHT / 2 · s``,
    ``contype = conaffinity = 1``, the other attributes from the default class, as ``MazeEnv.__init__``.
    """
    import mujoco

    spec = mujoco.MjSpec.from_string(POINT_MJCF)
    half = layout.cell_size / 2
    height = MAZE_HEIGHT / 2 * layout.cell_size
    for (i, j), (x, y) in zip(layout.wall_rowcol, layout.wall_centres, strict=True):
        spec.worldbody.add_geom(
            name=f"block_{i}_{j}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=[x, y, height],
            size=[half, half, height],
            contype=1,
            conaffinity=1,
            rgba=[0.4, 0.4, 0.4, 1.0],
        )
    return spec.compile()


class MujocoPointBackend:
    """One ``MjData`` per env on a shared ``MjModel`` (the fidelity path: loops over worlds in Python)."""

    name = "mujoco"

    def __init__(self, layout: MazeLayout, num_envs: int, collider: WallCollider) -> None:
        import mujoco

        self._mujoco = mujoco
        self.layout, self.num_envs, self.collider = layout, num_envs, collider
        self.model = build_point_maze_model(layout)
        self.datas = [mujoco.MjData(self.model) for _ in range(num_envs)]
        self.qpos = np.zeros((num_envs, 3))
        self.qvel = np.zeros((num_envs, 3))

    def teleport(self, mask: np.ndarray, heading: np.ndarray | None, qvel: np.ndarray | None) -> None:
        """Put the masked envs at the start cell centre (HMEpp ``set_xy``); a full reset also sets
        heading and velocity on freshly reset ``MjData``."""
        self.qpos[mask, :2] = 0.0
        if heading is not None:
            self.qpos[mask, 2] = heading
        if qvel is not None:
            self.qvel[mask] = qvel
        for b in np.flatnonzero(mask):
            data = self.datas[b]
            if heading is not None:
                self._mujoco.mj_resetData(self.model, data)
            data.qpos[:] = self.qpos[b]
            data.qvel[:] = self.qvel[b]

    def step(self, forward: np.ndarray, turn: np.ndarray, cells: np.ndarray) -> None:
        """``PointEnv.step`` (teleport, clip qvel, ``mj_step``) per world, then the batched collision."""
        heading, xy = point_move(self.qpos, forward, turn)
        old = self.qpos[:, :2].copy()
        target = np.concatenate([xy, heading[:, None]], axis=1)
        qvel = np.clip(self.qvel, -VELOCITY_LIMIT, VELOCITY_LIMIT)
        mj_step, model = self._mujoco.mj_step, self.model
        stepped_q, stepped_v = np.empty_like(target), np.empty_like(qvel)
        for b, data in enumerate(self.datas):
            data.qpos[:] = target[b]
            data.qvel[:] = qvel[b]
            mj_step(model, data)
            stepped_q[b] = data.qpos
            stepped_v[b] = data.qvel
        resolved = self.collider.resolve(old, stepped_q[:, :2], cells)
        for row in np.flatnonzero(np.any(resolved != stepped_q[:, :2], axis=1)):
            self.datas[row].qpos[:2] = resolved[row]
        stepped_q[:, :2] = resolved
        self.qpos, self.qvel = stepped_q, stepped_v


BACKEND_CLASSES: dict[str, Callable[[MazeLayout, int, WallCollider], PointBackend]] = {
    "numpy": NumpyPointBackend,
    "mujoco": MujocoPointBackend,
}
"""Backend name (the envs' ``backend=``) -> backend class."""
