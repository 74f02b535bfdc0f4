"""A scripted expert that builds stacks and pyramids in Fetch Manipulate from observations alone.

It proves the world can do what the paper's goals ask, and seeds demos and tests. A plan is a list
of moves ``(block, kind, ref_a, ref_b)``: put ``block`` ON ``ref_a``, BESIDE ``ref_a`` on the table
(along x, so the fingers, which close along y, stay clear of it), or as a BRIDGE on top of ``ref_a``
and ``ref_b``. Each move runs a small state machine: approach above the block at a safe height,
descend with the fingers slightly open, close, lift, carry, lower the block onto its target, open,
retreat. All K worlds run their own machines in arrays, one vectorised :meth:`ScriptedExpert.act`
per step; a failed grasp (the block leaves the gripper) restarts the move.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import TYPE_CHECKING

import numpy as np

from hme.envs.fetch_core import ACTION_SCALE, BLOCK_DIM, BODY_DIM
from hme.envs.fetch_scene import BLOCK_HALF_SIZE, BLOCK_REST_Z, TABLE_HALF_SIZE, TABLE_POS
from hme.semantics.layout import check_n_blocks, layout

if TYPE_CHECKING:
    from hme.envs.fetch_manipulate import FetchManipulateEnv


class MoveKind(IntEnum):
    ON = 0
    BESIDE = 1
    BRIDGE = 2
    CLEAR = 3


class Phase(IntEnum):
    APPROACH = 0
    DESCEND = 1
    CLOSE = 2
    LIFT = 3
    CARRY = 4
    LOWER = 5
    RELEASE = 6
    RETREAT = 7
    DONE = 8


BLOCK_EDGE = 2 * BLOCK_HALF_SIZE
BESIDE_GAP = 0.005
"""Gap between a block placed BESIDE another and that block (0.055 m between centres: ``close``)."""
FINGER_OPEN = 0.028
"""Finger opening to approach and release: ~4 mm clearance to the block and ~3 mm to a neighbour at the
closest start spacing (0.0707 m) along the finger axis."""
PALM_REACH = np.array([0.065, 0.088])
"""Horizontal distances (x, y) from the grip within which a block two high would touch the palm while
grasping at table height; structures are therefore built on a CLEAR spot this far from other blocks."""
CLEAR_SEARCH = 0.18
"""Half-width of the square around the initial gripper position searched for a CLEAR spot."""
SAFE_CLEARANCE = 0.09
"""Travel height above the highest other block centre."""
PHASE_TIMEOUT = {
    Phase.APPROACH: 50,
    Phase.DESCEND: 20,
    Phase.CLOSE: 6,
    Phase.LIFT: 30,
    Phase.CARRY: 50,
    Phase.LOWER: 35,
    Phase.RELEASE: 5,
    Phase.RETREAT: 15,
}
"""Steps after which a phase moves on (CLOSE and RELEASE always last exactly this long)."""
_TIMEOUTS = np.array([PHASE_TIMEOUT.get(Phase(p), 1 << 30) for p in range(len(Phase))])
_TABLE_X = (TABLE_POS[0] - TABLE_HALF_SIZE[0] + 0.04, TABLE_POS[0] + TABLE_HALF_SIZE[0] - 0.04)

Move = tuple[int, int, int, int]


def stack_moves(order: Sequence[int]) -> list[Move]:
    """Moves that clear a spot for ``order[0]``, then stack ``order[1]`` on it, ``order[2]`` on that..."""
    if len(order) < 2 or len(set(order)) != len(order):
        raise ValueError(f"a stack needs at least 2 distinct blocks, got {list(order)}")
    ons = [(int(top), int(MoveKind.ON), int(base), -1) for base, top in itertools.pairwise(order)]
    return [(int(order[0]), int(MoveKind.CLEAR), -1, -1), *ons]


def pyramid_moves(base_a: int, base_b: int, top: int) -> list[Move]:
    """Moves that clear a spot for ``base_a``, put ``base_b`` beside it and ``top`` on both."""
    if len({base_a, base_b, top}) != 3:
        raise ValueError(f"a pyramid needs 3 distinct blocks, got {(base_a, base_b, top)}")
    return [
        (int(base_a), int(MoveKind.CLEAR), -1, -1),
        (int(base_b), int(MoveKind.BESIDE), int(base_a), -1),
        (int(top), int(MoveKind.BRIDGE), int(base_a), int(base_b)),
    ]


TASKS: dict[str, list[Move]] = {
    "stack2": stack_moves([0, 1]),
    "stack3": stack_moves([0, 1, 2]),
    "stack4": stack_moves([0, 1, 2, 3]),
    "stack5": stack_moves([0, 1, 2, 3, 4]),
    "pyramid3": pyramid_moves(0, 1, 2),
    "pyramid3_stack2": [*pyramid_moves(0, 1, 2), *stack_moves([3, 4])],
}
"""Named plans (block indices 0..4); a task needs as many blocks as it names."""


def task_moves(task: str, n_blocks: int) -> list[Move]:
    """The moves of a named task, checked against the number of blocks."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; expected one of {sorted(TASKS)}")
    moves = TASKS[task]
    needed = 1 + max(max(m[0], m[2], m[3]) for m in moves)
    if needed > check_n_blocks(n_blocks):
        raise ValueError(f"task {task!r} needs {needed} blocks, got n_blocks={n_blocks}")
    return moves


def _plan_array(moves: Sequence[Move] | np.ndarray, num_envs: int, n_blocks: int) -> np.ndarray:
    plans = np.asarray(moves, dtype=np.int64)
    if plans.ndim == 2:
        plans = np.broadcast_to(plans, (num_envs, *plans.shape))
    if plans.ndim != 3 or plans.shape[0] != num_envs or plans.shape[2] != 4 or plans.shape[1] == 0:
        raise ValueError(f"moves must be (M, 4) or ({num_envs}, M, 4) with M >= 1, got shape {plans.shape}")
    real = plans[..., 0] >= 0
    if (np.diff(real.astype(np.int8), axis=1) > 0).any() or not real[:, 0].all():
        raise ValueError("padding moves (block -1) may only follow a world's real moves")
    used = plans[real]
    if not np.isin(used[:, 1], [k.value for k in MoveKind]).all():
        raise ValueError(f"move kinds must be in {[k.name for k in MoveKind]}, got {np.unique(used[:, 1])}")
    needs_ref = used[:, 1] != MoveKind.CLEAR
    if used[:, 0].min() < 0 or used[needs_ref, 2].min(initial=0) < 0 or used[:, [0, 2, 3]].max() >= n_blocks:
        raise ValueError(f"moves name blocks outside 0..{n_blocks - 1}: {plans.tolist()}")
    if (used[used[:, 1] == MoveKind.BRIDGE, 3] < 0).any():
        raise ValueError("a BRIDGE move needs two reference blocks")
    return np.ascontiguousarray(plans)


def pad_plans(plans: Sequence[Sequence[Move]]) -> np.ndarray:
    """Stack plans of different lengths into ``(K, M, 4)``, padding with ``-1`` rows (no move)."""
    longest = max(len(p) for p in plans)
    out = -np.ones((len(plans), longest, 4), dtype=np.int64)
    for k, plan in enumerate(plans):
        out[k, : len(plan)] = plan
    return out


def expected_relations(moves: Sequence[Move], n_blocks: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``above`` ``(n_above,)`` and ``on_table`` ``(N,)`` entries (in {-1, +1}) a finished plan produces.

    Every other block stays on the table and nothing else is above anything.
    """
    lay = layout(n_blocks)
    above = -np.ones(lay.n_above, dtype=np.float32)
    on_table = np.ones(n_blocks, dtype=np.float32)
    for block, kind, ref_a, ref_b in moves:
        refs = {MoveKind.ON: [ref_a], MoveKind.BRIDGE: [ref_a, ref_b]}.get(MoveKind(kind), [])
        for ref in refs:
            above[lay.above_index(block, ref) - lay.n_close] = 1.0
        if refs:
            on_table[block] = -1.0
    return above, on_table


def structure_built(configurations: np.ndarray, moves: Sequence[Move], n_blocks: int) -> np.ndarray:
    """Whether each configuration ``(..., D)`` holds exactly the plan's ``above`` and ``on_table`` entries."""
    lay = layout(n_blocks)
    above, on_table = expected_relations(moves, n_blocks)
    configurations = np.asarray(configurations)
    built: np.ndarray = (configurations[..., lay.above_slice] == above).all(axis=-1) & (
        configurations[..., lay.on_table_slice] == on_table
    ).all(axis=-1)
    return built


class ScriptedExpert:
    """Pick-and-place controller for K worlds, driven only by the observation vectors.

    Args:
        n_blocks: blocks in the scene.
        moves: a plan ``(M, 4)`` shared by all worlds, or one per world ``(K, M, 4)`` (see
            :func:`pad_plans` for plans of different lengths).
        num_envs: K (1 for a single env, whose observations may then be 1-D).
        gain: fraction of the position error commanded per step (1 = the whole error, capped at 5 cm).
        center_xy: centre of the table area searched for CLEAR spots (default: the initial gripper xy).
    """

    def __init__(
        self,
        n_blocks: int,
        moves: Sequence[Move] | np.ndarray,
        num_envs: int = 1,
        gain: float = 1.0,
        center_xy: Sequence[float] | np.ndarray = (1.3419, 0.7491),
    ) -> None:
        self.n_blocks = check_n_blocks(n_blocks)
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        self.num_envs = num_envs
        self.plans = _plan_array(moves, num_envs, self.n_blocks)
        self.n_moves = (self.plans[..., 0] >= 0).sum(axis=1)
        self.gain = float(gain)
        self._obs_dim = BODY_DIM + BLOCK_DIM * self.n_blocks
        grid = np.linspace(-CLEAR_SEARCH, CLEAR_SEARCH, 9)
        self._clear_candidates = np.stack(np.meshgrid(grid, grid, indexing="ij"), axis=-1).reshape(
            -1, 2
        ) + np.asarray(center_xy, dtype=np.float64)
        self.reset()

    def reset(self) -> None:
        """Start every world's plan from its first move."""
        k = self.num_envs
        self.phase = np.full(k, Phase.APPROACH, dtype=np.int64)
        self.move = np.zeros(k, dtype=np.int64)
        self.timer = np.zeros(k, dtype=np.int64)
        self.beside_dir = np.ones(k)
        self.clear_spot = np.zeros((k, 2))
        self._fresh = np.ones(k, dtype=bool)

    @property
    def done(self) -> np.ndarray:
        """``(K,)``: the world finished its plan (the expert now holds still)."""
        result: np.ndarray = self.phase == Phase.DONE
        return result

    def act(self, observation: np.ndarray) -> np.ndarray:
        """Actions ``(K, 4)`` (or ``(4,)`` for a 1-D observation) for the current observations."""
        obs = np.asarray(observation, dtype=np.float64)
        single = obs.ndim == 1
        obs = obs.reshape(-1, obs.shape[-1])
        if obs.shape != (self.num_envs, self._obs_dim):
            raise ValueError(
                f"observation must be ({self.num_envs}, {self._obs_dim}), got {np.shape(observation)}"
            )
        grip = obs[:, :3]
        fingers = obs[:, 3:5].mean(axis=1)
        blocks = obs[:, BODY_DIM:].reshape(self.num_envs, self.n_blocks, BLOCK_DIM)[..., :3]

        self._advance(grip, *self._geometry(blocks))
        fresh = self._fresh  # worlds (re)starting a move choose its free spots from this observation
        block, ref = self._current_moves()[:, [0, 2]].T
        self.beside_dir = np.where(fresh, self._free_side(blocks, block, ref), self.beside_dir)
        self.clear_spot = np.where(fresh[:, None], self._clearest_spot(blocks, block), self.clear_spot)
        self._fresh = np.zeros(self.num_envs, dtype=bool)
        held, target, safe_z, hover_z = self._geometry(blocks)

        phase = self.phase
        goal = grip.copy()  # where the grip site should go
        finger = np.full(self.num_envs, -1.0)  # -1 squeezes; an opening target is set below

        approach = phase == Phase.APPROACH
        # rise before travelling: never sweep sideways below the approach height
        low = grip[:, 2] < hover_z - 0.02
        travel_xy = np.where(low[:, None], grip[:, :2], held[:, :2])
        goal[approach] = np.column_stack([travel_xy[approach], hover_z[approach]])
        descend = phase == Phase.DESCEND
        goal[descend] = held[descend]
        lift = phase == Phase.LIFT
        goal[lift, 2] = safe_z[lift]
        carry = phase == Phase.CARRY
        goal[carry] = np.column_stack([grip[carry, :2] + target[carry, :2] - held[carry, :2], safe_z[carry]])
        lower = phase == Phase.LOWER
        goal[lower] = grip[lower] + (target[lower] + [0.0, 0.0, 0.003]) - held[lower]
        retreat = phase == Phase.RETREAT
        goal[retreat, 2] = hover_z[retreat]  # above the block just placed, too

        opening = approach | descend | (phase == Phase.RELEASE) | retreat
        finger[opening] = np.clip(FINGER_OPEN - fingers[opening], -1.0, 1.0)
        actions = np.zeros((self.num_envs, 4))
        actions[:, :3] = np.clip(self.gain * (goal - grip) / ACTION_SCALE, -1.0, 1.0)
        actions[:, 3] = finger
        actions[phase == Phase.DONE] = 0.0
        actions = actions.astype(np.float32)
        return actions[0] if single else actions

    # internals ----------------------------------------------------------------------------------

    def _current_moves(self) -> np.ndarray:
        """``(K, 4)``: each world's current move (its last one once done)."""
        result: np.ndarray = self.plans[np.arange(self.num_envs), np.minimum(self.move, self.n_moves - 1)]
        return result

    def _geometry(self, blocks: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Held block position, its target, the travel height and the approach height of the current moves."""
        move = self._current_moves()
        block, kind, ref_a = move[:, 0], move[:, 1], move[:, 2]
        ref_b = np.where(move[:, 3] >= 0, move[:, 3], ref_a)
        held = blocks[np.arange(self.num_envs), block]
        target = self._place_target(blocks, kind, ref_a, ref_b)
        others = np.where(np.arange(self.n_blocks)[None] == block[:, None], -np.inf, blocks[..., 2])
        safe_z = np.maximum(others.max(axis=1), target[:, 2] - BLOCK_EDGE) + SAFE_CLEARANCE
        hover_z = np.maximum(safe_z, held[:, 2] + 0.07)
        return held, target, safe_z, hover_z

    def _place_target(
        self, blocks: np.ndarray, kind: np.ndarray, ref_a: np.ndarray, ref_b: np.ndarray
    ) -> np.ndarray:
        rows = np.arange(self.num_envs)
        pa, pb = blocks[rows, ref_a], blocks[rows, ref_b]
        on = pa + np.array([0.0, 0.0, BLOCK_EDGE])
        bridge = np.column_stack([(pa[:, :2] + pb[:, :2]) / 2, np.maximum(pa[:, 2], pb[:, 2]) + BLOCK_EDGE])
        beside = np.column_stack(
            [
                pa[:, 0] + self.beside_dir * (BLOCK_EDGE + BESIDE_GAP),
                pa[:, 1],
                np.full(self.num_envs, BLOCK_REST_Z),
            ]
        )
        clear = np.column_stack([self.clear_spot, np.full(self.num_envs, BLOCK_REST_Z)])
        kind = kind[:, None]
        return np.select(
            [kind == MoveKind.ON, kind == MoveKind.BRIDGE, kind == MoveKind.BESIDE],
            [on, bridge, beside],
            default=clear,
        )

    def _clearest_spot(self, blocks: np.ndarray, block: np.ndarray) -> np.ndarray:
        """``(K, 2)``: the candidate table spot farthest (in palm-reach units) from every other block."""
        offsets = (
            self._clear_candidates[None, :, None, :] - blocks[:, None, :, :2]
        ) / PALM_REACH  # (K, C, N, 2)
        dist = np.linalg.norm(offsets, axis=-1)
        dist = np.where((np.arange(self.n_blocks)[None] == block[:, None])[:, None, :], np.inf, dist)
        result: np.ndarray = self._clear_candidates[np.argmax(dist.min(axis=2), axis=1)]
        return result

    def _free_side(self, blocks: np.ndarray, block: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """+1 or -1: the x side of ``ref`` farthest from the other blocks (and on the table)."""
        rows = np.arange(self.num_envs)
        sides = np.array([1.0, -1.0])
        spots = blocks[rows, ref, None, :2] + sides[None, :, None] * [
            BLOCK_EDGE + BESIDE_GAP,
            0.0,
        ]  # (K, 2, 2)
        dist = np.linalg.norm(spots[:, :, None, :] - blocks[:, None, :, :2], axis=-1)  # (K, 2, N)
        ignore = (np.arange(self.n_blocks)[None] == block[:, None]) | (
            np.arange(self.n_blocks)[None] == ref[:, None]
        )
        dist = np.where(ignore[:, None, :], np.inf, dist).min(axis=2)
        on_table = (spots[..., 0] > _TABLE_X[0]) & (spots[..., 0] < _TABLE_X[1])
        score = np.where(on_table, dist, -1.0)
        result: np.ndarray = sides[np.argmax(score, axis=1)]
        return result

    def _advance(
        self, grip: np.ndarray, held: np.ndarray, target: np.ndarray, safe_z: np.ndarray, hover_z: np.ndarray
    ) -> None:
        """Move each world's state machine on, from the current observation."""
        phase, self.timer = self.phase, self.timer + 1
        xy_to_block = np.linalg.norm(grip[:, :2] - held[:, :2], axis=1)
        in_hand = np.linalg.norm(grip - held, axis=1) < 0.02
        timed_out = self.timer >= _TIMEOUTS[phase]
        ready = {
            Phase.APPROACH: (xy_to_block < 0.003) & (np.abs(grip[:, 2] - hover_z) < 0.02),
            Phase.DESCEND: np.abs(grip[:, 2] - held[:, 2]) < 0.004,
            Phase.CLOSE: np.zeros_like(timed_out),
            Phase.LIFT: in_hand & (grip[:, 2] > safe_z - 0.01),
            Phase.CARRY: in_hand & (np.linalg.norm(held[:, :2] - target[:, :2], axis=1) < 0.004),
            Phase.LOWER: np.linalg.norm(held - target, axis=1) < 0.005,
            Phase.RELEASE: np.zeros_like(timed_out),
            Phase.RETREAT: grip[:, 2] > hover_z - 0.01,
        }
        advance = np.zeros_like(timed_out)
        for p, cond in ready.items():
            advance |= (phase == p) & (cond | timed_out)
        dropped = np.isin(phase, (Phase.LIFT, Phase.CARRY)) & ~in_hand & (self.timer > 3)
        new_phase = np.where(advance, phase + 1, phase)
        finished_move = advance & (phase == Phase.RETREAT)
        self.move = self.move + finished_move
        next_phase = np.where(self.move >= self.n_moves, Phase.DONE, Phase.APPROACH)
        new_phase = np.where(finished_move, next_phase, new_phase)
        new_phase = np.where(dropped, Phase.APPROACH, new_phase)
        self.timer = np.where(advance | dropped, 0, self.timer)
        self._fresh = self._fresh | finished_move | dropped
        self.phase = np.where(phase == Phase.DONE, Phase.DONE, new_phase)


@dataclass(frozen=True)
class ScriptedEpisode:
    """Outcome of :func:`run_scripted_episode`."""

    steps: int
    """Env steps until the plan finished (or ``max_steps``), hold steps excluded."""
    finished: bool
    built: bool
    """The final configuration holds exactly the plan's ``above``/``on_table`` entries."""
    stable: bool
    """The configuration did not change during the hold steps."""
    configuration: np.ndarray


def run_scripted_episode(
    env: FetchManipulateEnv,
    moves: Sequence[Move],
    *,
    seed: int | None = None,
    max_steps: int = 600,
    hold_steps: int = 10,
    on_step: Callable[[FetchManipulateEnv], None] | None = None,
) -> ScriptedEpisode:
    """Reset ``env``, run the expert on ``moves`` until done, then hold still for ``hold_steps`` steps.

    ``on_step(env)`` runs after the reset and after every step (e.g. to render frames).
    """
    obs, _ = env.reset(seed=seed)
    expert = ScriptedExpert(env.n_blocks, moves, num_envs=1, center_xy=env.initial_gripper_xpos[:2])
    if on_step is not None:
        on_step(env)
    steps = 0
    while not expert.done[0] and steps < max_steps:
        obs, *_ = env.step(expert.act(obs["observation"]))
        steps += 1
        if on_step is not None:
            on_step(env)
    built_config = obs["achieved_goal"].copy()
    stable = True
    for _ in range(hold_steps):
        obs, *_ = env.step(np.zeros(4, dtype=np.float32))
        stable &= bool(np.array_equal(obs["achieved_goal"], built_config))
        if on_step is not None:
            on_step(env)
    return ScriptedEpisode(
        steps=steps,
        finished=bool(expert.done[0]),
        built=bool(structure_built(obs["achieved_goal"], moves, env.n_blocks)),
        stable=stable,
        configuration=obs["achieved_goal"],
    )
