"""Non-coplanar start states of Fetch Manipulate: a block held in the closed gripper, a pre-built stack, a
pre-built pair, a block right below the gripper, a block between the open fingers of the lowered gripper.

These arrange worlds that were just reset (blocks resting flat at their sampled positions, the gripper at
its initial pose) and draw no random numbers: the caller says which block is held and which blocks form a
stack, in which order (:mod:`hme.fetch.starts` draws that). The arrangements rest where physics
keeps them:

* **held**: the block's centre is put at the grip site, unrotated and at rest, with both fingers closed on
  its faces (:data:`HELD_FINGER_QPOS`, the opening the fingers settle at when they squeeze a 5 cm block);
  with the fingers kept closed it stays in the grip (docs/gangstr.md, "Training starts");
* **stack**: the listed blocks are put on top of the first one, flat, centred, each
  :data:`STACK_SPACING` above the one below, at rest (the first keeps its sampled table position);
* **pair**: the second block is put flat on the table beside the first, :data:`PAIR_SPACING` from it along
  world x (the side :func:`pair_sides` gives), at rest: close, and a block lowered onto both rests on both
  (a pyramid's base, as the scripted expert builds it);
* **below**: the block rests flat on the table with its centre right below the grip site, at rest, the
  fingers as reset (closed: a grasp is then one opening, a descent of about 11 cm and a closing). No other
  block may lie within ``MIN_BLOCK_SPACING`` of that spot (:func:`blocks_under_grip`), which the caller
  checks;
* **grasp**: the robot is one of the scene's lowered states (:func:`hme.envs.fetch_scene.grip_state`:
  the gripper lowered straight down from its initial pose until the grip site is at a resting block's
  centre height, or a given height above it, fingers fully open) and the block rests flat on the table
  centred under the grip site, at rest: at height 0 it is between the fingers and closing them grasps it.
  No other block may lie in the open fingers' footprint (:func:`blocks_in_open_fingers`), which the caller
  checks; the environment swaps the robot's state in
  (:meth:`hme.envs.vector.FetchManipulateVectorEnv.arrange_starts`);
* **held over a stack**: a stack of two built right below the held block (its base moved under the grip
  site first, :func:`move_under_grip`); with the robot as reset the held block hangs about 1 cm above the
  stack's top, and a given gap puts the gripper at :func:`grip_height_over_stack` instead (the robot of
  :func:`hme.envs.fetch_scene.grip_state`, swapped in before the block is held).

A stack of three or more blocks reaches the height of the fingers, so its base should be away from the
gripper (:func:`stack_base_clear`); taking it is the caller's choice.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hme.envs.fetch_core import MIN_BLOCK_SPACING, WorldArrays
from hme.envs.fetch_scene import BLOCK_HALF_SIZE, BLOCK_REST_Z, TABLE_HALF_SIZE, TABLE_POS, SceneIds

HELD_FINGER_QPOS = 0.0244
"""Finger joint position (m) at which each finger touches a 5 cm block centred in the grip."""
STACK_SPACING = 2.0 * BLOCK_HALF_SIZE
"""Vertical distance between the centres of two stacked blocks (a block's side)."""
PAIR_SPACING = 2.0 * BLOCK_HALF_SIZE + 0.005
"""Distance between the centres of a pre-built pair along world x (5.5 cm: close, and 5 mm apart, so that
the fingers closing along y on a block put on both stay clear of them)."""
GRIPPER_CLEARANCE_XY = 0.10
"""Horizontal distance from the grip site beyond which a stack of three to five blocks clears the gripper
(measured: 5.5 cm for three, 9.5 cm for four or five, the worst direction of 16)."""
OPEN_FINGERS_FOOTPRINT = np.array([0.066, 0.092])
"""Half-extents (m, world x and y) of the region around the grip site where a resting block's centre
puts it in contact with the fully open, lowered fingers: each finger pad spans 3.85 cm either side of the
grip site in x and 5.1-6.5 cm from it in y, plus a block's half side and 2 mm."""


def grip_height_over_stack(gap: float) -> float:
    """The grip site's height (m) above a resting block's centre at which a held block's bottom is ``gap``
    m above the top of a stack of two (a held block's centre is at the grip site)."""
    return STACK_SPACING + 2.0 * BLOCK_HALF_SIZE + gap


def _one_block_per_world(
    ids: SceneIds, rows: np.ndarray, blocks: np.ndarray, what: str
) -> tuple[np.ndarray, np.ndarray]:
    """``rows`` and ``blocks`` as int64 arrays of one shape, the blocks in 0..N-1 (else a ValueError)."""
    rows, blocks = np.asarray(rows, dtype=np.int64), np.asarray(blocks, dtype=np.int64)
    if rows.shape != blocks.shape:
        raise ValueError(f"rows and blocks must have the same shape, got {rows.shape} and {blocks.shape}")
    if blocks.size and (blocks.min() < 0 or blocks.max() >= ids.n_blocks):
        raise ValueError(f"{what} must be in 0..{ids.n_blocks - 1}, got {blocks.tolist()}")
    return rows, blocks


def hold_blocks(world: WorldArrays, ids: SceneIds, rows: np.ndarray, blocks: np.ndarray) -> None:
    """Put block ``blocks[i]`` of world ``rows[i]`` in that world's closed gripper (at rest)."""
    rows, blocks = _one_block_per_world(ids, rows, blocks, "held blocks")
    qpos = ids.block_qpos[blocks]  # (n, 7)
    world.qpos[rows[:, None], qpos[:, :3]] = world.site_xpos[rows, ids.grip_site]
    world.qpos[rows[:, None], qpos[:, 3:]] = np.array([1.0, 0.0, 0.0, 0.0])
    world.qvel[rows[:, None], ids.block_dof[blocks]] = 0.0
    world.qpos[rows[:, None], ids.finger_qpos[None, :]] = HELD_FINGER_QPOS


def stack_blocks(world: WorldArrays, ids: SceneIds, rows: np.ndarray, order: np.ndarray) -> None:
    """Stack the blocks of ``order[i]`` (base first; -1 pads shorter stacks) in world ``rows[i]``."""
    rows, order = np.asarray(rows, dtype=np.int64), np.asarray(order, dtype=np.int64)
    if order.ndim != 2 or order.shape[0] != rows.shape[0] or order.shape[1] > ids.n_blocks:
        raise ValueError(f"order must have shape ({rows.shape[0]}, <= {ids.n_blocks}), got {order.shape}")
    base = order[:, 0]
    if (base < 0).any() or (order >= ids.n_blocks).any():
        raise ValueError(
            f"stack orders must list blocks 0..{ids.n_blocks - 1} base first, got {order.tolist()}"
        )
    base_xy = world.qpos[rows[:, None], ids.block_qpos[base][:, :2]]  # (n, 2)
    for level in range(1, order.shape[1]):  # at most N - 1 levels, each vectorised over worlds
        on = order[:, level] >= 0
        if not on.any():
            continue
        r, blocks = rows[on], order[on, level]
        qpos = ids.block_qpos[blocks]
        world.qpos[r[:, None], qpos[:, :2]] = base_xy[on]
        world.qpos[r, qpos[:, 2]] = BLOCK_REST_Z + level * STACK_SPACING
        world.qpos[r[:, None], qpos[:, 3:]] = np.array([1.0, 0.0, 0.0, 0.0])
        world.qvel[r[:, None], ids.block_dof[blocks]] = 0.0


def pair_blocks(
    world: WorldArrays, ids: SceneIds, rows: np.ndarray, pairs: np.ndarray, sides: np.ndarray
) -> None:
    """Put block ``pairs[i, 1]`` of world ``rows[i]`` on the table beside block ``pairs[i, 0]``, on the side
    ``sides[i]`` (+1 or -1 along world x), :data:`PAIR_SPACING` from it, at rest."""
    rows, pairs = np.asarray(rows, dtype=np.int64), np.asarray(pairs, dtype=np.int64)
    sides = np.asarray(sides, dtype=np.float64)
    if pairs.shape != (rows.size, 2) or sides.shape != rows.shape:
        raise ValueError(
            f"pairs must have shape ({rows.size}, 2) and sides ({rows.size},), got {pairs.shape} and "
            f"{sides.shape}"
        )
    if pairs.size and (pairs.min() < 0 or pairs.max() >= ids.n_blocks or (pairs[:, 0] == pairs[:, 1]).any()):
        raise ValueError(f"pairs must be two different blocks in 0..{ids.n_blocks - 1}, got {pairs.tolist()}")
    if not np.isin(sides, (-1.0, 1.0)).all():
        raise ValueError(f"sides must be +1 or -1, got {sides.tolist()}")
    base_xy = world.qpos[rows[:, None], ids.block_qpos[pairs[:, 0]][:, :2]]
    qpos = ids.block_qpos[pairs[:, 1]]
    world.qpos[rows[:, None], qpos[:, :2]] = base_xy + np.stack([sides * PAIR_SPACING, 0.0 * sides], axis=1)
    world.qpos[rows, qpos[:, 2]] = BLOCK_REST_Z
    world.qpos[rows[:, None], qpos[:, 3:]] = np.array([1.0, 0.0, 0.0, 0.0])
    world.qvel[rows[:, None], ids.block_dof[pairs[:, 1]]] = 0.0


def pair_sides(world: WorldArrays, ids: SceneIds, rows: np.ndarray) -> np.ndarray:
    """(n, N) the side (+1 or -1 along world x) where a block put beside each block of worlds ``rows`` would
    go, 0 where neither side will do. A side will do when the spot lies wholly on the table and no other
    block's centre is within ``MIN_BLOCK_SPACING`` of it; the side away from the grip site comes first."""
    rows = np.asarray(rows, dtype=np.int64)
    xy = world.qpos[rows[:, None, None], ids.block_qpos[None, :, :2]]  # (n, N, 2)
    grip_x = world.site_xpos[rows, ids.grip_site][:, None, 0]
    away = np.where(xy[..., 0] >= grip_x, 1.0, -1.0)
    sides = np.stack([away, -away], axis=-1)  # (n, N, 2): preferred side first
    spots = np.repeat(xy[:, :, None, :], 2, axis=2)
    spots[..., 0] += sides * PAIR_SPACING
    room = np.asarray(TABLE_HALF_SIZE[:2]) - BLOCK_HALF_SIZE
    on_table = (np.abs(spots - np.asarray(TABLE_POS[:2])) <= room).all(axis=-1)
    gaps = np.linalg.norm(spots[:, :, :, None, :] - xy[:, None, None, :, :], axis=-1)  # (n, N, 2, N)
    others = ~np.eye(ids.n_blocks, dtype=bool)[None, :, None, :]
    free = ~((gaps < MIN_BLOCK_SPACING) & others).any(axis=-1)
    fits = on_table & free
    result: np.ndarray = np.where(fits[..., 0], sides[..., 0], np.where(fits[..., 1], sides[..., 1], 0.0))
    return result


def move_under_grip(world: WorldArrays, ids: SceneIds, rows: np.ndarray, blocks: np.ndarray) -> None:
    """Move block ``blocks[i]`` of world ``rows[i]`` flat onto the table right below that world's grip site,
    at rest, without looking for other blocks there (the caller moves or has checked them: the base of a
    stack built under a held block)."""
    rows, blocks = _one_block_per_world(ids, rows, blocks, "blocks moved under the grip site")
    qpos = ids.block_qpos[blocks]
    world.qpos[rows[:, None], qpos[:, :2]] = world.site_xpos[rows, ids.grip_site][:, :2]
    world.qpos[rows, qpos[:, 2]] = BLOCK_REST_Z
    world.qpos[rows[:, None], qpos[:, 3:]] = np.array([1.0, 0.0, 0.0, 0.0])
    world.qvel[rows[:, None], ids.block_dof[blocks]] = 0.0


def place_below(world: WorldArrays, ids: SceneIds, rows: np.ndarray, blocks: np.ndarray) -> None:
    """Put block ``blocks[i]`` of world ``rows[i]`` on the table right below that world's grip site."""
    where = f"within {MIN_BLOCK_SPACING:.4f} m of the grip site's table position"
    _centre_under_grip(world, ids, rows, blocks, blocks_under_grip, where)


def place_between_fingers(world: WorldArrays, ids: SceneIds, rows: np.ndarray, blocks: np.ndarray) -> None:
    """Put block ``blocks[i]`` of world ``rows[i]`` on the table centred between that world's open fingers
    (the gripper already lowered: the robot of a lowered state)."""
    where = f"in the open fingers' footprint (+-{OPEN_FINGERS_FOOTPRINT.tolist()} m around the grip site)"
    _centre_under_grip(world, ids, rows, blocks, blocks_in_open_fingers, where)


def _centre_under_grip(
    world: WorldArrays,
    ids: SceneIds,
    rows: np.ndarray,
    blocks: np.ndarray,
    occupied: Callable[[WorldArrays, SceneIds, np.ndarray], np.ndarray],
    where: str,
) -> None:
    """Block ``blocks[i]`` of world ``rows[i]`` resting flat on the table at its grip site's xy, at rest;
    a ValueError naming the worlds where ``occupied`` says another block is in the way (``where`` it is)."""
    rows, blocks = _one_block_per_world(ids, rows, blocks, "blocks put under the grip site")
    others = occupied(world, ids, rows)
    others[np.arange(rows.size), blocks] = False
    if others.any():
        raise ValueError(f"worlds {rows[others.any(axis=1)].tolist()} have another block {where}")
    move_under_grip(world, ids, rows, blocks)


def _offsets_from_grip_xy(world: WorldArrays, ids: SceneIds, rows: np.ndarray) -> np.ndarray:
    """(n, N, 2) horizontal offset of each block of worlds ``rows`` from that world's grip site."""
    grip = world.site_xpos[rows, ids.grip_site][:, None, :2]
    xy = world.qpos[np.asarray(rows)[:, None, None], ids.block_qpos[None, :, :2]]
    result: np.ndarray = xy - grip
    return result


def _distances_from_grip_xy(world: WorldArrays, ids: SceneIds, rows: np.ndarray) -> np.ndarray:
    """(n, N) horizontal distance of each block of worlds ``rows`` from that world's grip site."""
    result: np.ndarray = np.linalg.norm(_offsets_from_grip_xy(world, ids, rows), axis=-1)
    return result


def blocks_under_grip(world: WorldArrays, ids: SceneIds, rows: np.ndarray) -> np.ndarray:
    """(n, N) whether each block of worlds ``rows`` lies (horizontally) within ``MIN_BLOCK_SPACING`` of the
    grip site, where a block put below the gripper would touch it."""
    result: np.ndarray = _distances_from_grip_xy(world, ids, rows) < MIN_BLOCK_SPACING
    return result


def blocks_in_open_fingers(world: WorldArrays, ids: SceneIds, rows: np.ndarray) -> np.ndarray:
    """(n, N) whether each block of worlds ``rows`` lies in the footprint of the open fingers lowered at
    the grip site's xy (:data:`OPEN_FINGERS_FOOTPRINT`), where it would touch them."""
    offsets = np.abs(_offsets_from_grip_xy(world, ids, rows))
    result: np.ndarray = (offsets < OPEN_FINGERS_FOOTPRINT).all(axis=-1)
    return result


def stack_base_clear(world: WorldArrays, ids: SceneIds, rows: np.ndarray) -> np.ndarray:
    """(n, N) whether each block of worlds ``rows`` rests far enough from the grip site to carry a stack
    of three or more under the fingers' height."""
    result: np.ndarray = _distances_from_grip_xy(world, ids, rows) > GRIPPER_CLEARANCE_XY
    return result


__all__ = [
    "GRIPPER_CLEARANCE_XY",
    "HELD_FINGER_QPOS",
    "OPEN_FINGERS_FOOTPRINT",
    "PAIR_SPACING",
    "STACK_SPACING",
    "blocks_in_open_fingers",
    "blocks_under_grip",
    "grip_height_over_stack",
    "hold_blocks",
    "move_under_grip",
    "pair_blocks",
    "pair_sides",
    "place_below",
    "place_between_fingers",
    "stack_base_clear",
    "stack_blocks",
]
