"""Fetch Manipulate's per-world logic, written once as numpy functions over K worlds.

Every function takes ``(K, ...)`` arrays: the single env passes K = 1 views of its ``MjData``, the
vector env the live views of a ``mujoco.batch.Batch``. Both envs therefore share one action, one
observation and one reset code path and cannot drift apart.

Physics follows the authors' env (docs/authors_code.md §1.2–1.4): clip the action, set each finger
target to its qpos + ``a[3]``, move the mocap to the gripper pose + ``0.05 a[:3]`` with the fixed
rotation quaternion added as a delta, then 20 substeps. Observations are read after ``mj_step``, so
positions and orientations are one substep stale, exactly as in mujoco_py and gymnasium-robotics.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from hme.envs.fetch_scene import BLOCK_REST_Z, GRIPPER_ROTATION, N_SUBSTEPS, TIMESTEP, SceneIds
from hme.semantics.layout import (
    ON_TABLE_Z,
    configuration_dim,
    configurations_from_positions,
    incremental_reward,
)

ACTION_DIM = 4
ACTION_SCALE = 0.05
"""Mocap displacement (m) per unit of action per env step."""
OBJ_RANGE = 0.15
"""Blocks start within +-0.15 m (x and y) of the initial gripper position."""
MIN_BLOCK_SPACING = float(np.sqrt(2.0) * 0.05)
"""Smallest horizontal distance between two block centres at reset (~0.0707 m)."""
ENV_DT = N_SUBSTEPS * TIMESTEP
"""Seconds per env step (0.04); velocities in the observation are multiplied by it."""
BODY_DIM = 10
BLOCK_DIM = 15
REWARD_TYPES = ("incremental", "sparse")
_CANDIDATES_PER_DRAW = 32
_EPS4 = np.finfo(np.float64).eps * 4.0


def observation_dim(n_blocks: int) -> int:
    """10 body dims + 15 per block (docs/authors_code.md §1.3)."""
    return BODY_DIM + BLOCK_DIM * n_blocks


@dataclass(frozen=True)
class WorldArrays:
    """Live ``(K, ...)`` views of K worlds: state fields to write, derived fields to read."""

    qpos: np.ndarray
    qvel: np.ndarray
    ctrl: np.ndarray
    mocap_pos: np.ndarray
    mocap_quat: np.ndarray
    xpos: np.ndarray
    xquat: np.ndarray
    xmat: np.ndarray
    xaxis: np.ndarray
    xanchor: np.ndarray
    site_xpos: np.ndarray
    site_xmat: np.ndarray

    @classmethod
    def of_data(cls, data: mujoco.MjData) -> WorldArrays:
        """K = 1 views of one ``MjData`` (writes go straight into it)."""
        return cls(**{name: getattr(data, name)[None] for name in cls.__dataclass_fields__})

    @classmethod
    def of_batch(cls, batch: object) -> WorldArrays:
        """Views of every simulation of a ``mujoco.batch.Batch``."""
        return cls(**{name: batch.bind(name) for name in cls.__dataclass_fields__})  # type: ignore[attr-defined]


def check_actions(actions: object, num_worlds: int, *, batched: bool) -> np.ndarray:
    """Validate actions and clip them to [-1, 1]; returns a float64 ``(K, 4)`` array.

    Raises ``ValueError`` for a wrong shape or any NaN/inf: a non-finite action would otherwise
    turn into a silent motion after clipping.
    """
    expected = (num_worlds, ACTION_DIM) if batched else (ACTION_DIM,)
    try:
        array = np.asarray(actions, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"action must be a numeric array of shape {expected}, got {actions!r}") from err
    if array.shape != expected:
        raise ValueError(f"action must have shape {expected}, got shape {array.shape}")
    if not np.isfinite(array).all():
        bad = np.argwhere(~np.isfinite(array)).tolist()
        raise ValueError(f"action contains NaN or inf at {bad}: {array.tolist()}")
    return np.clip(array.reshape(num_worlds, ACTION_DIM), -1.0, 1.0)


def apply_actions(world: WorldArrays, ids: SceneIds, actions: np.ndarray) -> None:
    """Write clipped ``(K, 4)`` actions into the finger controls and the mocap pose."""
    world.ctrl[:] = world.qpos[:, ids.actuator_finger_qpos] + actions[:, 3:4]
    world.mocap_pos[:, ids.mocap] = world.xpos[:, ids.gripper_body] + ACTION_SCALE * actions[:, :3]
    world.mocap_quat[:, ids.mocap] = world.xquat[:, ids.gripper_body] + GRIPPER_ROTATION


def mat2euler(mat: np.ndarray) -> np.ndarray:
    """Euler angles of rotation matrices ``(..., 3, 3)``, the convention of gym's ``rotations.mat2euler``."""
    cy = np.sqrt(mat[..., 2, 2] ** 2 + mat[..., 1, 2] ** 2)
    regular = cy > _EPS4
    euler = np.empty(mat.shape[:-1], dtype=np.float64)
    euler[..., 2] = np.where(
        regular, -np.arctan2(mat[..., 0, 1], mat[..., 0, 0]), -np.arctan2(-mat[..., 1, 0], mat[..., 1, 1])
    )
    euler[..., 1] = -np.arctan2(-mat[..., 0, 2], cy)
    euler[..., 0] = np.where(regular, -np.arctan2(mat[..., 1, 2], mat[..., 2, 2]), 0.0)
    return euler


def grip_velocity(world: WorldArrays, ids: SceneIds) -> np.ndarray:
    """World linear velocity ``(K, 3)`` of the grip site: its point Jacobian times qvel.

    The Jacobian is built from the joint axes and anchors along the grip site's chain (a slide moves
    the point along its axis, a hinge by ``axis x (p - anchor)``), which is what ``mj_jacSite`` gives;
    like mujoco_py's ``get_site_xvelp`` it pairs the (stale) kinematics with the current qvel.
    """
    axis = world.xaxis[:, ids.grip_chain_joints]
    point = world.site_xpos[:, ids.grip_site]
    lever = np.cross(axis, point[:, None, :] - world.xanchor[:, ids.grip_chain_joints])
    columns = np.where(ids.grip_chain_hinge[None, :, None], lever, axis)
    result: np.ndarray = (columns * world.qvel[:, ids.grip_chain_dof, None]).sum(axis=1)
    return result


def block_positions(world: WorldArrays, ids: SceneIds) -> np.ndarray:
    """Block centre positions ``(K, N, 3)`` (float64)."""
    return world.site_xpos[:, ids.block_sites]


def observe(world: WorldArrays, ids: SceneIds) -> np.ndarray:
    """The authors' observation ``(K, 10 + 15 N)`` in float32 (docs/authors_code.md §1.3).

    Body: grip position, finger positions (right, left), grip velocity * dt, finger velocities * dt.
    Block i at ``10 + 15 i``: position, euler angles, angular velocity * dt, linear velocity * dt
    relative to the gripper's, position relative to the gripper.
    """
    k = world.qpos.shape[0]
    grip_pos = world.site_xpos[:, ids.grip_site]
    grip_velp = grip_velocity(world, ids) * ENV_DT
    pos = block_positions(world, ids)
    euler = mat2euler(world.site_xmat[:, ids.block_sites].reshape(k, ids.n_blocks, 3, 3))
    rot = world.xmat[:, ids.block_bodies].reshape(k, ids.n_blocks, 3, 3)
    omega_local = world.qvel[:, ids.block_dof[:, 3:]]
    velr = (rot * omega_local[:, :, None, :]).sum(axis=-1) * ENV_DT
    velp = world.qvel[:, ids.block_dof[:, :3]] * ENV_DT - grip_velp[:, None, :]
    body = np.concatenate(
        [grip_pos, world.qpos[:, ids.finger_qpos], grip_velp, world.qvel[:, ids.finger_dof] * ENV_DT], axis=1
    )
    blocks = np.concatenate([pos, euler, velr, velp, pos - grip_pos[:, None, :]], axis=2)
    return np.concatenate([body, blocks.reshape(k, -1)], axis=1).astype(np.float32)


def achieved_configurations(world: WorldArrays, ids: SceneIds, on_table_z: float = ON_TABLE_Z) -> np.ndarray:
    """Semantic configurations ``(K, D)`` of the blocks, float32 in {-1, +1} (``on_table`` up to
    ``on_table_z``)."""
    return configurations_from_positions(block_positions(world, ids), on_table_z).astype(np.float32)


def compute_reward(achieved: np.ndarray, desired: np.ndarray, reward_type: str) -> np.ndarray:
    """Vectorised goal reward: per-object count 0..N ("incremental") or exact match in {0, 1} ("sparse")."""
    if reward_type == "incremental":
        return incremental_reward(achieved, desired)
    if reward_type == "sparse":
        achieved, desired = np.asarray(achieved), np.asarray(desired)
        if achieved.shape[-1] != desired.shape[-1]:
            raise ValueError(f"achieved and desired differ in length: {achieved.shape} vs {desired.shape}")
        result: np.ndarray = (achieved == desired).all(axis=-1).astype(np.float32)
        return result
    raise ValueError(f"reward_type must be one of {REWARD_TYPES}, got {reward_type!r}")


def check_reward_type(reward_type: object) -> str:
    if reward_type not in REWARD_TYPES:
        raise ValueError(f"reward_type must be one of {REWARD_TYPES}, got {reward_type!r}")
    return str(reward_type)


def check_goals(goals: object, n_blocks: int, leading: tuple[int, ...]) -> np.ndarray:
    """Validate goal configurations of shape ``leading + (D,)`` with entries in {-1, +1}; float32 copy."""
    expected = (*leading, configuration_dim(n_blocks))
    try:
        array = np.asarray(goals, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"goal must be a numeric array of shape {expected}, got {goals!r}") from err
    if array.shape != expected:
        raise ValueError(
            f"goal must have shape {expected} (a {n_blocks}-block configuration), got shape {array.shape}"
        )
    bad = ~np.isin(array, (-1.0, 1.0))
    if bad.any():
        raise ValueError(
            f"goal entries must be -1 or +1, got {array[bad][:5].tolist()} at {np.argwhere(bad)[:5].tolist()}"
        )
    return array.astype(np.float32)


def default_goals(n_blocks: int, num_worlds: int) -> np.ndarray:
    """The authors' goal when none is given: every predicate false (``-1``)."""
    return -np.ones((num_worlds, configuration_dim(n_blocks)), dtype=np.float32)


def sample_block_xy(rngs: Sequence[np.random.Generator], n_blocks: int, center_xy: np.ndarray) -> np.ndarray:
    """Start positions ``(K, N, 2)``: uniform within ``OBJ_RANGE`` of ``center_xy``, pairwise >= 0.0707 m.

    Candidates are accepted in order, each kept if it is far enough from the blocks placed so far:
    the authors' rejection loop. World k's candidates come from ``rngs[k]`` alone (one draw of a
    chunk per world; the acceptance runs over all worlds at once), so world k's blocks depend only
    on its own seed, whichever batch it is reset in.
    """
    k = len(rngs)
    placed = np.zeros((k, n_blocks, 2))
    count = np.zeros(k, dtype=np.int64)
    slots = np.arange(n_blocks)
    pending = np.arange(k)
    while pending.size:
        cands = (
            np.stack(
                [
                    rngs[w].uniform(-OBJ_RANGE, OBJ_RANGE, size=(_CANDIDATES_PER_DRAW, 2))
                    for w in pending.tolist()
                ]
            )
            + np.asarray(center_xy)[:2]
        )
        for m in range(_CANDIDATES_PER_DRAW):
            cand = cands[:, m]
            dist = np.linalg.norm(placed[pending] - cand[:, None, :], axis=-1)
            clash = ((dist < MIN_BLOCK_SPACING) & (slots[None] < count[pending, None])).any(axis=1)
            accept = ~clash & (count[pending] < n_blocks)
            rows = pending[accept]
            placed[rows, count[rows]] = cand[accept]
            count[rows] += 1
        pending = pending[count[pending] < n_blocks]
    return placed


def place_blocks(world: WorldArrays, ids: SceneIds, rows: np.ndarray, xy: np.ndarray) -> None:
    """Put the blocks of worlds ``rows`` at ``xy`` (``(len(rows), N, 2)``) resting flat, at rest."""
    pose = np.zeros((len(rows), ids.n_blocks, 7))
    pose[..., :2] = xy
    pose[..., 2] = BLOCK_REST_Z
    pose[..., 3] = 1.0
    world.qpos[rows[:, None, None], ids.block_qpos[None]] = pose
    world.qvel[rows[:, None, None], ids.block_dof[None]] = 0.0
