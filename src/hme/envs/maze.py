"""Point mazes (paper Appendix A.1): the mujoco-maze point agent on two backends behind one interface.

The agent is mujoco-maze's point as HMEpp uses it (docs/mazes.md §1.3): an action
``a = (forward, turn)`` in ``[-1, 1]²`` turns the heading by ``turn_scale · a[1]`` rad (wrapped once by
2π) and then *teleports* the point ``a[0]`` units along the new heading; a physics step follows; then a
manual segment-vs-wall collision (radius 0.4, restitution 0.8) moves the point back out of any wall it
crossed. Walls are therefore not MuJoCo contacts even in the original, which is why a pure-numpy backend
reproduces them exactly.

Backends (``backend=``):

- ``"numpy"`` (default): vectorised kinematics + the vectorised collision; no velocities. Several times faster
  per env step than MuJoCo once batched (``benchmarks/results/maze_env.md``).
- ``"mujoco"``: the point model plus one box per wall square, built in code with ``mujoco.MjSpec``, one
  ``MjData`` per env, stepped with ``mj_step`` (dt 0.02, RK4) between the teleport and the same collision.
  What it adds: contact-induced velocities (the point's sphere and arrow touch walls that the 0.4 collision
  radius allows) and the small position/heading drift they cause (one-step |Δxy| mean ≈ 2e-3 vs numpy).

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
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from hme.envs.maze_layouts import MAZE_NAMES, NO_CELL, MazeLayout, get_layout
from hme.envs.seeding import per_env_seeds

# --- constants (with where they come from) --------------------------------------------------------------

TRAIN_SUCCESS_DISTANCE = 0.9
"""HER/training reward: 1 if ‖achieved − goal‖ ≤ 0.9 (HMEpp her_modules/her.py ``compute_her_rewards``)."""

EVAL_SUCCESS_DISTANCE = 1.99
"""Evaluation score: 1 if the final position is within 1.99 of the final cell centre (HMEpp
``MazeEnv.compute_reward`` after commit 4ea37a1; the circle inscribed in the 4 × 4 cell)."""

GRAPH_SUCCESS = "same cell"
"""Semantic-graph success: the achieved cell equals the goal cell at the last step (HMEpp rollout.py)."""

COLLISION_RADIUS = 0.4
"""mujoco-maze ``PointEnv.RADIUS``: collision segments are pushed this far out of the wall squares."""

RESTITUTION = 0.8
"""mujoco-maze ``MazeEnv`` ``restitution_coef``: fraction of the reflected overshoot kept after a hit."""

VELOCITY_LIMIT = 10.0
"""mujoco-maze ``PointEnv.VELOCITY_LIMITS``: qvel is clipped to ±10 before each MuJoCo step."""

TIMESTEP = 0.02
"""point.xml ``<option timestep>``; also the dt of ``velocity_obs="delta"``."""

MAZE_HEIGHT = 0.5
"""mujoco-maze ``maze_height``: wall boxes are ``MAZE_HEIGHT / 2 · cell_size`` half-high."""

INIT_HEADING_NOISE = 0.1
INIT_VELOCITY_STD = 0.1
"""``PointEnv.reset_model``: qpos += U(±0.1), qvel += N(0, 0.1²) (x, y are then teleported to the start)."""

MIN_MOVE = 1e-8
"""mujoco-maze ``CollisionDetector.detect``: moves no longer than this never collide."""

BACKENDS: tuple[str, ...] = ("numpy", "mujoco")
VELOCITY_OBS: tuple[str, ...] = ("zero", "delta", "physics")
OBS_DIM, ACTION_DIM, GOAL_DIM = 6, 2, 2

ObsDict = dict[str, np.ndarray]
_INFO_KEYS = ("cell", "goal_cell", "same_cell", "is_success")


def wrap_heading(theta: np.ndarray) -> np.ndarray:
    """Wrap once by 2π into [-π, π] as ``PointEnv.step`` does (enough for turns of at most π)."""
    return np.where(theta < -np.pi, theta + 2 * np.pi, np.where(theta > np.pi, theta - 2 * np.pi, theta))


def goal_distance(achieved: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Euclidean distance over the last axis (any leading shape)."""
    d = np.asarray(achieved, dtype=float) - np.asarray(goal, dtype=float)
    return np.sqrt(np.sum(d * d, axis=-1))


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


# --- wall collision (shared by both backends) -------------------------------------------------------------


class WallCollider:
    """mujoco-maze's manual collision, vectorised over a batch of moves.

    For a move ``old → new`` that crosses collision segments, the nearest crossing ``p`` (first segment
    on ties) is taken and the point goes to ``p + restitution · (reflect(new) − p)``, the reflection being
    across that segment's line; if the move ``old → that position`` crosses a segment again, the point
    stays at ``old``. Crossing tests count touching (``≤ 0``), as ``Line._intersect`` does.

    Speed, with the result unchanged: a move with both ends strictly inside its cell's *clear box* (a box
    around the cell that no segment enters) crosses nothing and is not tested at all. Any other move of
    length ≤ ``reach`` from a point in cell ``c`` can only cross the few segments within ``reach`` of
    ``c``'s square (at most 8 in the built-in mazes, against up to 284 in all), so it is tested against
    its cell's candidate list, padded with a far-away segment that never crosses. Longer moves (MuJoCo
    drift beyond ``reach``) and points outside every cell are tested against all segments. Candidates keep
    the global segment order, so ties resolve exactly as with the full list.
    """

    def __init__(
        self,
        layout: MazeLayout,
        radius: float = COLLISION_RADIUS,
        restitution: float = RESTITUTION,
        reach: float = 2.0,
    ) -> None:
        self.layout = layout
        self.segments = layout.wall_segments(radius)
        self.restitution, self.reach = float(restitution), float(reach)
        never = np.array([[[1e9, 1e9], [1e9 + 1.0, 1e9]]])  # crossed by no move inside the maze
        seg = np.concatenate([self.segments, never])  # (K + 1, 2, 2); index K = padding
        p1, p2 = seg[:, 0], seg[:, 1]
        v1 = p2 - p1
        # per segment: p1x, p1y, p2x, p2y, v1x, v1y
        self._params = np.concatenate([p1, p2, v1], axis=1)  # (K + 1, 6)
        self._p1, self._v1, self._v1_sq = p1, v1, np.sum(v1**2, axis=1)
        lo, hi = seg.min(axis=1), seg.max(axis=1)
        reach_box = layout.cell_size / 2 + self.reach
        lists = [[]]  # NO_CELL row: unused (full test)
        for c in layout.centres:
            near = np.all((hi[:-1] >= c - reach_box) & (lo[:-1] <= c + reach_box), axis=1)
            lists.append(np.flatnonzero(near))
        width = max(1, max(len(ids) for ids in lists))
        table = np.full((layout.num_cells + 1, width), len(seg) - 1, dtype=np.int64)
        for c, ids in enumerate(lists):
            table[c, : len(ids)] = ids
        # gathered per move as one (B, 6, width) block: p1x, p1y, p2x, p2y, v1x, v1y
        self._candidate_params = np.ascontiguousarray(np.swapaxes(self._params[table], 1, 2))
        self._all_params = self._params[:-1].T[None]  # (1, 6, K)
        self._candidates = table
        self._clear_boxes = self._clear_boxes_per_cell(lo[:-1], hi[:-1])

    def _clear_boxes_per_cell(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """(N + 1, 4) boxes ``(xmin, ymin, xmax, ymax)`` around each cell with no segment inside them.

        A move with both ends strictly inside its cell's box crosses nothing (the box is convex), so it
        needs no segment test. Each box starts as the cell square grown by ``reach`` and is cut back to
        every segment that still enters it, nearest first (segment lines are at least ``s/2 - radius``
        from a cell centre, so the centre stays inside). Row ``NO_CELL`` is empty: always tested.
        """
        boxes = np.empty((self.layout.num_cells + 1, 4))
        boxes[NO_CELL] = (np.inf, np.inf, -np.inf, -np.inf)
        grow = self.layout.cell_size / 2 + self.reach
        for cell, centre in enumerate(self.layout.centres, start=1):
            box_lo, box_hi = centre - grow, centre + grow
            axis = np.where(lo[:, 0] == hi[:, 0], 0, 1)  # the coordinate each segment's line fixes
            offset = np.abs(lo[np.arange(len(lo)), axis] - centre[axis])
            for k in np.argsort(offset, kind="stable"):
                a, other = axis[k], 1 - axis[k]
                line = lo[k, a]
                if not (box_lo[a] < line < box_hi[a]):
                    continue
                if max(lo[k, other], box_lo[other]) >= min(hi[k, other], box_hi[other]):
                    continue  # the segment misses the box (or only touches its boundary)
                if line > centre[a]:
                    box_hi[a] = line
                else:
                    box_lo[a] = line
            boxes[cell] = (*box_lo, *box_hi)
        return boxes

    def _needs_test(self, old: np.ndarray, new: np.ndarray, old_cells: np.ndarray) -> np.ndarray:
        """Rows whose move is not inside its cell's clear box (the only ones that can cross a segment)."""
        box = self._clear_boxes[old_cells]
        lo, hi = box[:, :2], box[:, 2:]
        inside = (old > lo) & (old < hi) & (new > lo) & (new < hi)
        return np.flatnonzero(~inside.all(axis=1))

    @staticmethod
    def _nearest(old: np.ndarray, new: np.ndarray, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Index (into the last axis of ``params``, (B or 1, 6, M)) and ``t`` of the nearest crossing."""
        p1x, p1y, p2x, p2y, v1x, v1y = (params[:, i] for i in range(6))
        ax, ay = old[:, 0:1], old[:, 1:2]
        bx, by = new[:, 0:1], new[:, 1:2]
        v2x, v2y = bx - ax, by - ay
        c_old = v1x * (ay - p1y) - v1y * (ax - p1x)  # cross(v1, old - p1)
        c_new = v1x * (by - p1y) - v1y * (bx - p1x)  # cross(v1, new - p1)
        d_p1 = v2x * (p1y - ay) - v2y * (p1x - ax)  # cross(v2, p1 - old)
        d_p2 = v2x * (p2y - ay) - v2y * (p2x - ax)  # cross(v2, p2 - old)
        denom = c_old - c_new  # = cross(v2, v1); 0 for parallel moves
        hit = (c_old * c_new <= 0.0) & (d_p1 * d_p2 <= 0.0) & (denom != 0.0)
        hit &= (v2x * v2x + v2y * v2y) > MIN_MOVE**2
        t = np.divide(c_old, denom, out=np.full(hit.shape, np.inf), where=hit)
        nearest = np.argmin(t, axis=1)  # first index on ties, as the reference's strict <
        return nearest, t[np.arange(len(t)), nearest]

    def crossings(
        self, old: np.ndarray, new: np.ndarray, old_cells: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """For moves ``(B, 2) → (B, 2)``: the nearest crossed segment and where along the move.

        Returns ``(segment, t)``: ``segment`` (B,) int index into ``segments``, -1 where nothing is
        crossed; ``t`` (B,), the crossing point being ``old + t · (new − old)`` (inf where none).
        ``old_cells`` (the cell ids of ``old``) saves a ``cell_of`` when the caller has them.
        """
        if old_cells is None:
            old_cells = self.layout.cell_of(old)
        segment = np.full(len(old), -1, dtype=np.int64)
        t = np.full(len(old), np.inf)
        rows = self._needs_test(old, new, old_cells)
        if rows.size == 0:
            return segment, t
        o, n, cells = old[rows], new[rows], old_cells[rows]
        nearest, t_rows = self._nearest(o, n, self._candidate_params[cells])
        seg_rows = self._candidates[cells, nearest]
        d = n - o
        far = np.flatnonzero((d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] > self.reach**2) | (cells == NO_CELL))
        if far.size:
            seg_rows[far], t_rows[far] = self._nearest(o[far], n[far], self._all_params)
        seg_rows[t_rows == np.inf] = -1
        segment[rows], t[rows] = seg_rows, t_rows
        return segment, t

    def resolve(self, old: np.ndarray, new: np.ndarray, old_cells: np.ndarray | None = None) -> np.ndarray:
        """Positions (B, 2) after the collision rule for moves ``old → new`` (rows without a hit: ``new``)."""
        if old_cells is None:
            old_cells = self.layout.cell_of(old)
        segment, t = self.crossings(old, new, old_cells)
        rows = np.flatnonzero(segment >= 0)
        if rows.size == 0:
            return new
        out = new.copy()
        o, n, k = old[rows], new[rows], segment[rows]
        point = o + t[rows, None] * (n - o)
        p1, v1 = self._p1[k], self._v1[k]
        projection = p1 + v1 * (np.sum((n - p1) * v1, axis=1) / self._v1_sq[k])[:, None]
        reflection = 2.0 * projection - n
        bounced = point + self.restitution * (reflection - point)
        again, _ = self.crossings(o, bounced, old_cells[rows])
        out[rows] = np.where((again >= 0)[:, None], o, bounced)
        return out


# --- backends ---------------------------------------------------------------------------------------------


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


POINT_MJCF = """
<mujoco model="point_maze">
  <compiler inertiafromgeom="true" angle="degree" coordinate="local"/>
  <option timestep="0.02" integrator="RK4"/>
  <default>
    <joint limited="false" armature="0" damping="0"/>
    <geom condim="3" conaffinity="0" margin="0" friction="1.0 0.5 0.5" rgba="0.8 0.6 0.4 1" density="100"/>
  </default>
  <worldbody>
    <light directional="true" cutoff="100" exponent="1" diffuse="1 1 1" specular=".1 .1 .1" pos="0 0 1.3"
           dir="-0 0 -1.3"/>
    <geom name="floor" pos="0 0 0" size="40 40 40" type="plane" conaffinity="1" rgba="0.8 0.9 0.8 1"
          condim="3"/>
    <body name="torso" pos="0 0 0">
      <geom name="pointbody" type="sphere" size="0.5" pos="0 0 0.5" rgba="0.8 0.4 0.1 1"
            solimp="0.9 0.99 0.001"/>
      <geom name="pointarrow" type="box" size="0.5 0.1 0.1" pos="0.6 0 0.5" rgba="0.8 0.4 0.1 1"
            solimp="0.9 0.99 0.001"/>
      <joint name="ballx" type="slide" axis="1 0 0" pos="0 0 0"/>
      <joint name="bally" type="slide" axis="0 1 0" pos="0 0 0"/>
      <joint name="rot" type="hinge" axis="0 0 1" pos="0 0 0" limited="false"/>
    </body>
    <site name="goal_site0" pos="1.0 0.0 0.0" rgba="0.7 0.1 0.1 1" size="0.4"/>
  </worldbody>
  <actuator>
    <motor joint="ballx" ctrlrange="-1 1" ctrllimited="true"/>
    <motor joint="rot" ctrlrange="-0.25 0.25" ctrllimited="true"/>
  </actuator>
</mujoco>
"""
"""HMEpp env/assets/point.xml (textures dropped: they do not affect physics). The actuators are the
original's "dummy actuators for providing ranges": ctrl is never written."""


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
        for b in np.flatnonzero(np.any(resolved != stepped_q[:, :2], axis=1)):
            self.datas[b].qpos[:2] = resolved[b]
        stepped_q[:, :2] = resolved
        self.qpos, self.qvel = stepped_q, stepped_v


_BACKEND_CLASSES = {"numpy": NumpyPointBackend, "mujoco": MujocoPointBackend}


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
        self.backend = _BACKEND_CLASSES[config.backend](self.layout, self.num_envs, collider)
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
        arr = np.asarray(mask)
        if arr.shape != (self.num_envs,) or arr.dtype != bool:
            raise ValueError(
                f"reset_mask/mask must be a bool array of shape ({self.num_envs},), "
                f"got dtype {arr.dtype} shape {arr.shape}"
            )
        return arr

    def _rows_for(self, values: Any, mask: np.ndarray, tail: tuple[int, ...], what: str) -> np.ndarray:
        """Accept values for every env (num_envs, ...) or only for the masked ones (mask.sum(), ...)."""
        arr = np.asarray(values)
        n_masked = int(mask.sum())
        if arr.shape == (self.num_envs, *tail):
            return arr[mask]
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
                    [rngs[b].integers(1, top) for b in np.flatnonzero(mask)], dtype=np.int64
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
            rows = np.flatnonzero(mask)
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
    ) -> tuple[ObsDict, dict]:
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

    def step(self, action: Any) -> tuple[ObsDict, float, bool, bool, dict]:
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
    ) -> tuple[ObsDict, dict]:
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

    def step(self, actions: Any) -> tuple[ObsDict, np.ndarray, np.ndarray, np.ndarray, dict]:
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
