"""The training start distribution of the Fetch trainer (``trainer.starts``): coplanar, held, stacked, below,
grasp, stacked or paired with a block held.

The paper starts every episode with the blocks resting apart on the table (*coplanar*). A stack is then
reachable only by grasping and lifting a block first, which a 2-core budget almost never finds by chance
(docs/gangstr.md, "Training starts"). The same authors' DECSTR made stacking learnable by changing what is
collected: some training episodes start with a block already held in the closed gripper, some on a
pre-built stack. ``trainer.starts`` offers those start types, which exclude each other:

* ``held``: probability that a reset world holds one block (uniform) in its closed gripper;
* ``stack``: probability that it starts on a stack of ``2..max_height`` blocks (base first, on the table;
  a stack of two with probability ``stack_of_two``, else a height uniform over ``3..max_height``; the
  blocks uniform among the N, the base of a taller stack among those far enough from the gripper —
  if none is, the stack is built two high);
* ``below``: probability that one block (uniform) rests on the table directly below the gripper, so
  that reaching it is one straight descent (a stepping stone between coplanar starts, where the block must
  first be reached, and held ones, where it is already grasped). A block already within
  ``MIN_BLOCK_SPACING`` of the grip site's table position is the one moved there; when two are, the world
  starts coplanar and is counted in ``starts/crowded``;
* ``grasp``: probability that the gripper starts lowered to the table with its fingers open around one block
  (uniform), so that closing them grasps it (the step between a below start and a held one). A block
  already in the open fingers' footprint is the one moved between them; when two are, the world starts
  coplanar (``starts/crowded``). With ``grasp_heights`` the grip site starts at one of several heights
  above the block's centre (uniform), the fingers open over it: a descent, then a closing, away from a
  grasp (a reverse curriculum over the descent);
* ``stack_held``: probability that it starts on a pre-built stack of ``2..min(max_height, N - 1)`` blocks
  (heights drawn as for ``stack``) with one more block (uniform among the rest) held in the closed
  gripper, so that putting it on top is a carry and a release (DECSTR draws its held block and its stack
  independently, so at 3 blocks a quarter of its stacks of two come with the third block held). Needs
  three blocks or more; the base is drawn among the blocks far enough from the gripper for the held block
  to clear the stack — if none is, the world starts as a held one and is counted in ``starts/crowded``;
  With ``stack_held_under`` a share of them has the stack, two high, right below the held block
  instead (its base moved under the grip site, the held block 1 cm above its top): opening the fingers
  puts it on the stack. The held block's centre is then 5.97 cm above the top block's, inside ``above``'s
  3–6 cm, so the start is already perceived as the taller stack (where another block lies under the grip
  site, the world starts as a held one, ``starts/crowded``). ``stack_held_under_gap`` raises the gripper
  of those starts so that the held block's bottom is that gap above the stack's top: from 1 cm on the
  start is not the taller stack yet, and opening the fingers drops the block onto it;
* ``pair_held``: probability that it starts with two blocks side by side on the table (a pyramid's base:
  5.5 cm apart along x, close) and one more block (uniform among the rest) held in the closed gripper, so
  that a pyramid is a carry and a release onto both. Needs three blocks or more; the base is drawn among
  the blocks with room beside them on the table, the other block of the pair uniform among the rest — if
  no block has room, the world starts as a held one and is counted in ``starts/crowded``;
* coplanar otherwise (``1 - held - stack - below - grasp - stack_held - pair_held``).

With ``build_goals`` a share of the stack_held and pair_held starts pursues what one release builds from
them (:func:`build_targets`: the held block put on the stack, or on the pair) instead of a goal drawn from
the goal memory; with ``stack_build_goals`` a share of the stack starts pursues the stack one block taller
(the free block nearest the stack's top put on it: a grasp, a lift, a carry and a release).

Evaluation always starts coplanar. With every probability 0 (the default) nothing is
drawn, so every run keeps its rows. ``goals_from`` says whether configurations reached in episodes of a
non-coplanar start become known goals (and stepping stones the partner sees) or only those of coplanar
starts.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal, TypedDict

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from hme.envs.fetch_core import BLOCK_DIM, BODY_DIM
from hme.envs.fetch_scene import BLOCK_HALF_SIZE, GRASP_HEIGHT_LIMIT, GRIP_HEIGHT_LIMIT, check_grasp_height
from hme.envs.fetch_starts import grip_height_over_stack
from hme.semantics.layout import configurations_from_positions

if TYPE_CHECKING:
    from hme.envs.fetch_manipulate import ObsDict
    from hme.envs.vector import FetchManipulateVectorEnv

UNDER_GAP_LIMIT = round(GRIP_HEIGHT_LIMIT - grip_height_over_stack(0.0), 6)
"""Largest gap under a held block over a stack (the gripper as high as a start may put it)."""

COPLANAR, HELD, STACK, BELOW, GRASP, STACK_HELD, PAIR_HELD = 0, 1, 2, 3, 4, 5, 6
START_NAMES: dict[int, str] = {
    COPLANAR: "coplanar",
    HELD: "held",
    STACK: "stack",
    BELOW: "below",
    GRASP: "grasp",
    STACK_HELD: "stack_held",
    PAIR_HELD: "pair_held",
}
"""Start type ids (int8 in the runner and the rollout batches) and their names in metrics and files."""


class StartsConfig(BaseModel):
    """``trainer.starts``: how training episodes start (evaluation always starts coplanar)."""

    model_config = ConfigDict(extra="forbid")

    held: float = Field(
        0.0, ge=0.0, le=1.0, description="Probability of a start with one block in the closed gripper."
    )
    stack: float = Field(0.0, ge=0.0, le=1.0, description="Probability of a start on a pre-built stack.")
    below: float = Field(
        0.0, ge=0.0, le=1.0, description="Probability of a start with one block right below the gripper."
    )
    grasp: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="Probability of a start with the gripper lowered, fingers open, around one block.",
    )
    stack_held: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="Probability of a start on a pre-built stack with one more block in the closed gripper "
        "(three blocks or more).",
    )
    pair_held: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="Probability of a start with two blocks side by side on the table and one more in the "
        "closed gripper (three blocks or more).",
    )
    stack_held_under: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="Share of stack_held starts whose stack (two high) stands right below the held block "
        "(opening the fingers puts it on the stack; the start is already perceived as the taller stack).",
    )
    stack_held_under_gap: float | None = Field(
        None,
        ge=0.0,
        le=UNDER_GAP_LIMIT,
        description="Gap (m) between the held block's bottom and the stack's top in the starts of "
        "stack_held_under, the gripper raised to make it (None: as the initial pose leaves it, about 1 cm, "
        "perceived as the taller stack; from 0.01 on it is not).",
    )
    build_goals: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="Share of stack_held and pair_held starts whose episode pursues the configuration one "
        "release builds from them (the held block put on the stack, or on the pair) instead of a goal drawn "
        "from the goal memory (0: every goal is drawn from the memory, the paper's).",
    )
    stack_build_goals: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="Share of stack starts whose episode pursues the stack one block taller (the free block "
        "nearest the stack's top put on it) instead of a goal drawn from the goal memory (0: the paper's).",
    )
    build_goals_known: bool = Field(
        False,
        description="Pursue a build goal only when its configuration is already in the goal memory "
        "(reached, or given by a partner); otherwise the episode's goal is drawn from the memory as without "
        "build goals (False: every drawn build goal is pursued).",
    )
    build_goals_direct: bool = Field(
        False,
        description="Pursue a build goal in one direct rollout from its start instead of along a path the "
        "planner draws on the semantic graph (False: planned, as every goal).",
    )
    grasp_heights: list[float] = Field(
        default_factory=lambda: [0.0],
        min_length=1,
        description="Heights (m) of the grip site above the block's centre at a grasp start, one drawn "
        f"uniformly per start; each in [0, {GRASP_HEIGHT_LIMIT}] (0: the fingers around the block).",
    )
    stack_of_two: float = Field(
        0.7, ge=0.0, le=1.0, description="Share of stacks of two among pre-built stacks (DECSTR: 0.7)."
    )
    max_height: int | None = Field(
        None, ge=2, le=5, description="Tallest pre-built stack (None: every block, N)."
    )
    goals_from: Literal["all", "coplanar"] = Field(
        "all",
        description="'all': configurations reached from any start become known goals; 'coplanar': only "
        "those of episodes that started coplanar (and the partner's goals, as the paper).",
    )

    @field_validator("grasp_heights")
    @classmethod
    def _check_grasp_heights(cls, heights: list[float]) -> list[float]:
        return [check_grasp_height(height) for height in heights]

    @model_validator(mode="after")
    def _check_probabilities(self) -> StartsConfig:
        drawn = self.drawn_shares()
        total = sum(drawn.values())
        if total > 1.0 + 1e-12:
            names = " + ".join(f"starts.{START_NAMES[kind]}" for kind in drawn)
            values = " + ".join(str(share) for share in drawn.values())
            raise ValueError(
                f"{names} = {values} = {total} exceeds 1 (the start types exclude each other; coplanar "
                "takes the rest)"
            )
        if self.stack_held_under_gap is not None and self.stack_held_under * self.stack_held == 0.0:
            raise ValueError(
                f"starts.stack_held_under_gap={self.stack_held_under_gap} sets the gap of starts that are "
                f"never drawn: starts.stack_held={self.stack_held}, starts.stack_held_under="
                f"{self.stack_held_under} (both must be above 0)"
            )
        if self.build_goals > 0.0 and self.stack_held + self.pair_held == 0.0:
            raise ValueError(
                f"starts.build_goals={self.build_goals} sets the goals of starts that are never drawn: "
                f"starts.stack_held={self.stack_held}, starts.pair_held={self.pair_held} (one must be "
                "above 0)"
            )
        if self.stack_build_goals > 0.0 and self.stack == 0.0:
            raise ValueError(
                f"starts.stack_build_goals={self.stack_build_goals} sets the goals of starts that are never "
                f"drawn: starts.stack={self.stack} (must be above 0)"
            )
        for name in ("build_goals_known", "build_goals_direct"):
            if getattr(self, name) and not self.builds:
                raise ValueError(
                    f"starts.{name}=True applies to build goals that are never drawn: "
                    f"starts.build_goals={self.build_goals}, starts.stack_build_goals="
                    f"{self.stack_build_goals} (one must be above 0)"
                )
        return self

    @property
    def builds(self) -> bool:
        """Whether some starts get a build goal (only then is its uniform drawn)."""
        return self.build_goals > 0.0 or self.stack_build_goals > 0.0

    @property
    def enabled(self) -> bool:
        """Whether any training start is not coplanar (only then is the start RNG drawn from)."""
        return any(share > 0.0 for share in self.drawn_shares().values())

    def drawn_shares(self) -> dict[int, float]:
        """The probability of each start type but coplanar, in the order of their ids."""
        return {
            HELD: self.held,
            STACK: self.stack,
            BELOW: self.below,
            GRASP: self.grasp,
            STACK_HELD: self.stack_held,
            PAIR_HELD: self.pair_held,
        }

    def shares(self) -> dict[int, float]:
        """The probability of each start type (coplanar takes the rest)."""
        drawn = self.drawn_shares()
        rest = 1.0
        for share in drawn.values():
            rest -= share
        return {COPLANAR: rest, **drawn}

    def height_limit(self, n_blocks: int) -> int:
        """The tallest stack built with ``n_blocks`` blocks."""
        return n_blocks if self.max_height is None else self.max_height

    def check_blocks(self, n_blocks: int) -> None:
        """Refuse a ``max_height`` above the number of blocks, and stacks with a held block at two."""
        if self.max_height is not None and self.max_height > n_blocks:
            raise ValueError(
                f"starts.max_height={self.max_height} exceeds n_blocks={n_blocks}: a stack holds at most "
                "every block"
            )
        for name, share in (("stack_held", self.stack_held), ("pair_held", self.pair_held)):
            if share > 0.0 and n_blocks < 3:
                raise ValueError(
                    f"starts.{name}={share} needs n_blocks >= 3 (two blocks and a held one), got "
                    f"n_blocks={n_blocks}"
                )
        if self.stack_build_goals > 0.0 and min(self.stack_heights(n_blocks)) >= n_blocks:
            raise ValueError(
                f"starts.stack_build_goals={self.stack_build_goals} needs stacks shorter than every block "
                f"(a free block to put on top); with n_blocks={n_blocks} every stack uses them all "
                f"(heights {sorted(self.stack_heights(n_blocks))})"
            )

    def stack_heights(self, n_blocks: int) -> set[int]:
        """The heights a stack start can have with ``n_blocks`` blocks."""
        limit = self.height_limit(n_blocks)
        heights = {2} if self.stack_of_two > 0.0 or limit == 2 else set()
        if self.stack_of_two < 1.0:
            heights.update(range(3, limit + 1))
        return heights or {2}


class StartSamplerState(TypedDict, total=False):
    """The sampler's checkpoint state: its generator's state, the start counts, ``lowered``, ``crowded``
    (absent from checkpoints written before below starts existed), ``build_goals`` (absent before build
    goals existed) and ``build_goals_withheld`` (absent before ``build_goals_known`` existed)."""

    rng: Mapping[str, Any]
    counts: np.ndarray
    lowered: int
    crowded: int
    build_goals: int
    build_goals_withheld: int


@dataclass(frozen=True)
class StartDraw:
    """What :meth:`StartSampler.draw` chose for the worlds it was given (aligned with them)."""

    kinds: np.ndarray
    """(n,) int8 start type of each world."""
    held_blocks: np.ndarray
    """(n,) the block each held, stack_held or pair_held start holds (-1 elsewhere)."""
    grip_blocks: np.ndarray
    """(n,) the block each below start puts under the gripper, or each grasp start between the fingers (-1
    elsewhere)."""
    orders: np.ndarray
    """(n, N) the blocks of each stack or stack_held start, base first, -1 padded (all -1 elsewhere)."""
    grip_heights: np.ndarray
    """(n,) the grip site's height above the block's centre at each grasp start (0 elsewhere)."""
    pairs: np.ndarray
    """(n, 2) the blocks of each pair_held start's pair, the one that stays first (-1 elsewhere)."""
    pair_sides: np.ndarray
    """(n,) the side (+1 or -1 along x) of the first block where the second goes (0 elsewhere)."""
    under_grip: np.ndarray
    """(n,) bool: stack_held starts whose stack is built right below the held block."""
    build_goal: np.ndarray
    """(n,) bool: stack_held and pair_held starts whose episode pursues what one release builds from them,
    and stack starts whose episode pursues their stack one block taller (:func:`build_targets`)."""


class StartSampler:
    """Draws start types, held blocks and stacks from its own generator (checkpointed by the trainer).

    Every call draws the same amount per world whatever comes out (one uniform for the type, N for the
    held block, one for the height of a stack or of a grasp start's grip, N for the stack's blocks, and
    one more uniform for the build goal where ``build_goals`` or ``stack_build_goals`` is above 0), so the
    stream's position depends only on how many worlds were reset.
    """

    def __init__(self, config: StartsConfig, n_blocks: int, rng: np.random.Generator) -> None:
        config.check_blocks(n_blocks)
        self.config = config
        self.n_blocks = n_blocks
        self.rng = rng
        self.counts = np.zeros(len(START_NAMES), dtype=np.int64)
        self.lowered = 0
        """Taller stacks built two high because no block was clear of the gripper."""
        self.crowded = 0
        """Below and grasp starts made coplanar because two blocks lay where the moved one would go, and
        stack_held (pair_held) starts made held ones because no block was clear of the gripper (had room
        beside it)."""
        self.build_goals = 0
        """Starts drawn with a build goal (their episode pursues it unless it is social, or withheld)."""
        self.build_goals_withheld = 0
        """Build goals not pursued because the goal memory did not hold them (``build_goals_known``)."""

    def pursued_build_goals(self, building: np.ndarray, known: np.ndarray) -> np.ndarray:
        """Which of the starting episodes drawn with a build goal (``building``) pursue it: all of them, or
        with ``build_goals_known`` those whose goal the memory holds (``known``); counts the others."""
        if not self.config.build_goals_known:
            return building
        pursued: np.ndarray = np.logical_and(building, known)
        self.build_goals_withheld += int(building.sum() - pursued.sum())
        return pursued

    def draw(
        self,
        clear: np.ndarray,
        under: np.ndarray | None = None,
        in_fingers: np.ndarray | None = None,
        sides: np.ndarray | None = None,
    ) -> StartDraw:
        """Start types for the worlds whose blocks' clearance from the gripper is ``clear`` ((n, N) bool,
        :meth:`hme.envs.vector.FetchManipulateVectorEnv.blocks_clear_of_gripper`), whose blocks lying
        under the grip site are ``under`` ((n, N) bool, ``blocks_under_gripper``; None: none is), whose
        blocks in the open fingers' footprint are ``in_fingers`` (``blocks_in_open_fingers``; None: none)
        and where a block put beside each would go, ``sides`` ((n, N) in {-1, 0, 1}, ``pair_sides``; None:
        beside none)."""
        n: int
        blocks: int
        n, blocks = clear.shape
        under = self._mask(under, clear.shape, "under")
        in_fingers = self._mask(in_fingers, clear.shape, "in_fingers")
        sides = np.zeros(clear.shape) if sides is None else np.asarray(sides, dtype=np.float64)
        if sides.shape != clear.shape:
            raise ValueError(f"sides must have the shape of clear {clear.shape}, got {sides.shape}")
        c = self.config
        u = self.rng.random(n)
        held_keys = self.rng.random((n, blocks))
        height_u = self.rng.random(n)
        order_keys = self.rng.random((n, blocks))
        # the first type whose cumulative share exceeds u; u above them all: coplanar
        drawn = c.drawn_shares()
        ids = np.array([*drawn, COPLANAR], dtype=np.int8)
        kinds = ids[np.searchsorted(np.cumsum(list(drawn.values())), u, side="right")]
        held_blocks = np.where(np.isin(kinds, (HELD, STACK_HELD, PAIR_HELD)), held_keys.argmax(axis=1), -1)
        # a below (grasp) start moves the block already under the gripper (between the fingers) if there
        # is one, else a random one (the same keys); two there: coplanar
        occupied = np.where((kinds == GRASP)[:, None], in_fingers, under)
        crowded = ((kinds == BELOW) | (kinds == GRASP)) & (occupied.sum(axis=1) > 1)
        kinds[crowded] = COPLANAR
        grip_keys = np.where(occupied, 1.0 + held_keys, held_keys)
        grip_blocks = np.where((kinds == BELOW) | (kinds == GRASP), grip_keys.argmax(axis=1), -1)
        # a stack_held start's own place in its share of the type uniform says whether its stack stands
        # right under the held block (stack_held_under); no new number is drawn
        cumulative = np.cumsum(list(drawn.values()))
        low = cumulative[list(drawn).index(STACK_HELD)] - c.stack_held
        beneath = (kinds == STACK_HELD) & ((u - low) < c.stack_held_under * c.stack_held)
        # a stack beside a held block leaves that block out and needs its base clear of the gripper (a held
        # block hangs to the height of a stack of two); a pair needs room beside its base; else: held
        any_clear = clear.any(axis=1)
        roomy = sides != 0.0
        unstacked = ((kinds == STACK_HELD) & ~beneath & ~any_clear) | (
            (kinds == PAIR_HELD) & ~roomy.any(axis=1)
        )
        kinds[unstacked] = HELD
        with_held = kinds == STACK_HELD
        limit = np.where(with_held, min(c.height_limit(blocks), blocks - 1), c.height_limit(blocks))
        # two high with probability stack_of_two, else uniform over 3..limit (the rest of the same uniform)
        rescaled = (height_u - c.stack_of_two) / max(1.0 - c.stack_of_two, 1e-12)
        taller = np.minimum(3 + (rescaled * np.maximum(limit - 2, 0)).astype(np.int64), limit)
        height = np.where((height_u < c.stack_of_two) | (limit == 2), 2, taller)
        # a taller stack's base is a random block clear of the gripper; none clear: built two high
        lowered = (kinds == STACK) & (height > 2) & ~any_clear
        height = np.where(lowered | beneath, 2, height)
        # a pair's base: a random block with room beside it
        paired = kinds == PAIR_HELD
        needed = np.where(
            paired[:, None], roomy, clear & ((height[:, None] > 2) | (with_held & ~beneath)[:, None])
        )
        base = np.where(needed, 1.0 + order_keys, order_keys).argmax(axis=1)
        rest_keys = order_keys.copy()
        rest_keys[np.arange(n), base] = -1.0  # the base is not drawn again
        rest = np.argsort(-rest_keys, axis=1, kind="stable")[:, : blocks - 1]
        orders = np.concatenate([base[:, None], rest], axis=1)
        orders = np.where(np.arange(blocks)[None] < height[:, None], orders, -1)
        # a pair: the base and the first of the rest by the stack keys, beside it on the side it has room
        pairs = np.where(paired[:, None], orders[:, :2], -1)
        pair_sides = np.where(paired, sides[np.arange(n), base], 0.0)
        orders[(kinds != STACK) & ~with_held] = -1
        # the held block of a stack_held (pair_held) start: the first of the others by the held keys
        placed = np.concatenate([orders, pairs], axis=1)
        in_place = np.zeros((n, blocks), dtype=bool)
        in_place[np.nonzero(placed >= 0)[0], placed[placed >= 0]] = True
        free_keys = np.where(in_place, -1.0, held_keys)
        held_blocks = np.where(with_held | paired, free_keys.argmax(axis=1), held_blocks)
        # a stack built under the held block moves every block it uses; another block there: a held start
        moved = in_place.copy()
        moved[np.arange(n), np.maximum(held_blocks, 0)] |= held_blocks >= 0
        blocked = beneath & (under & ~moved).any(axis=1)
        kinds[blocked] = HELD
        orders[blocked] = -1
        beneath &= ~blocked
        # a grasp start's grip height: uniform over the configured ones (the stack height's uniform, unused)
        levels = np.asarray(c.grasp_heights)
        level = np.minimum((height_u * levels.size).astype(np.int64), levels.size - 1)
        grip_heights = np.where(kinds == GRASP, levels[level], 0.0)
        # the build goal: a uniform of its own, drawn only where an option is on (the stream is as before
        # with them off); the held-over starts that fell back to held ones, and stacks of every block, have
        # nothing to build
        build_goal = np.zeros(n, dtype=bool)
        if c.builds:
            build_u = self.rng.random(n)
            taller = (kinds == STACK) & (height < blocks)
            build_goal = (np.isin(kinds, (STACK_HELD, PAIR_HELD)) & (build_u < c.build_goals)) | (
                taller & (build_u < c.stack_build_goals)
            )
        self.counts += np.bincount(kinds, minlength=self.counts.size)
        self.lowered += int(lowered.sum())
        self.crowded += int(crowded.sum()) + int(unstacked.sum()) + int(blocked.sum())
        self.build_goals += int(build_goal.sum())
        return StartDraw(
            kinds, held_blocks, grip_blocks, orders, grip_heights, pairs, pair_sides, beneath, build_goal
        )

    def start(self, env: FetchManipulateVectorEnv, rows: np.ndarray) -> tuple[StartDraw, ObsDict]:
        """Draw the start types of the just-reset worlds ``rows`` of ``env`` and arrange them; returns the
        draw and the observation."""
        clear, under = env.blocks_clear_of_gripper(rows), env.blocks_under_gripper(rows)
        sides = env.pair_sides(rows) if self.config.pair_held > 0.0 else None
        draw = self.draw(clear, under, env.blocks_in_open_fingers(rows), sides)
        with_held, paired = draw.kinds == STACK_HELD, draw.kinds == PAIR_HELD
        held, stack = (draw.kinds == HELD) | with_held | paired, (draw.kinds == STACK) | with_held
        below, grasp = draw.kinds == BELOW, draw.kinds == GRASP
        obs = env.arrange_starts(
            rows[held],
            draw.held_blocks[held],
            rows[stack],
            draw.orders[stack],
            below_rows=rows[below],
            below_blocks=draw.grip_blocks[below],
            grasp_rows=rows[grasp],
            grasp_blocks=draw.grip_blocks[grasp],
            grasp_heights=draw.grip_heights[grasp],
            pair_rows=rows[paired],
            pairs=draw.pairs[paired],
            pair_sides=draw.pair_sides[paired],
            under_rows=rows[draw.under_grip],
            under_gap=self.config.stack_held_under_gap,
        )
        return draw, obs

    @staticmethod
    def _mask(mask: np.ndarray | None, shape: tuple[int, ...], name: str) -> np.ndarray:
        """``mask`` as a bool array of ``shape`` (all False for None)."""
        result = np.zeros(shape, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        if result.shape != shape:
            raise ValueError(f"{name} must have the shape of clear {shape}, got {result.shape}")
        return result

    def metrics(self) -> dict[str, float]:
        """``starts/<type>``: training starts of each type so far (``starts/lowered``: taller stacks built
        two high; ``starts/below``, ``starts/grasp``, ``starts/stack_held``, ``starts/pair_held`` and
        ``starts/crowded`` — below or grasp starts made coplanar, stack_held or pair_held ones made held —
        only where those starts are drawn)."""
        drawn = {
            BELOW: self.config.below > 0.0,
            GRASP: self.config.grasp > 0.0,
            STACK_HELD: self.config.stack_held > 0.0,
            PAIR_HELD: self.config.pair_held > 0.0,
        }
        names = {k: v for k, v in START_NAMES.items() if drawn.get(k, True)}
        out: dict[str, float] = {f"starts/{name}": int(self.counts[i]) for i, name in names.items()}
        out["starts/lowered"] = self.lowered
        if any(drawn.values()):
            out["starts/crowded"] = self.crowded
        if self.config.builds:
            out["starts/build_goals"] = self.build_goals
        if self.config.build_goals_known:
            out["starts/build_goals_withheld"] = self.build_goals_withheld
        return out

    def state_dict(self) -> StartSamplerState:
        return {
            "rng": self.rng.bit_generator.state,
            "counts": self.counts.copy(),
            "lowered": self.lowered,
            "crowded": self.crowded,
            "build_goals": self.build_goals,
            "build_goals_withheld": self.build_goals_withheld,
        }

    def load_state_dict(self, state: StartSamplerState) -> None:
        self.rng.bit_generator.state = state["rng"]
        counts = np.array(state["counts"], dtype=np.int64)
        self.counts = np.zeros(len(START_NAMES), dtype=np.int64)
        self.counts[: counts.size] = counts  # older checkpoints count fewer start types
        self.lowered = int(state["lowered"])
        self.crowded = int(state.get("crowded", 0))
        self.build_goals = int(state.get("build_goals", 0))
        self.build_goals_withheld = int(state.get("build_goals_withheld", 0))


def _centres(observation: np.ndarray, n_blocks: int) -> np.ndarray:
    """(n, N, 3) block centres of the observations ``observation`` ((n, O))."""
    columns = BODY_DIM + BLOCK_DIM * np.arange(n_blocks)[:, None] + np.arange(3)
    return np.asarray(observation, dtype=np.float64)[:, columns]


def build_blocks(draw: StartDraw, observation: np.ndarray, n_blocks: int) -> np.ndarray:
    """(n,) the block one build puts on top from each start: the held block of a stack_held (pair_held)
    start, the free block nearest (along the table) the top of a stack start's stack, -1 elsewhere (and for
    stacks of every block)."""
    positions = _centres(observation, n_blocks)
    rows = np.arange(observation.shape[0])
    top = draw.orders[rows, np.maximum((draw.orders >= 0).sum(axis=1) - 1, 0)]
    in_stack = np.zeros((rows.size, n_blocks), dtype=bool)
    in_stack[np.nonzero(draw.orders >= 0)[0], draw.orders[draw.orders >= 0]] = True
    along = np.linalg.norm(positions[..., :2] - positions[rows, np.maximum(top, 0), None, :2], axis=-1)
    nearest = np.where(in_stack, np.inf, along).argmin(axis=1)
    stacked = (draw.kinds == STACK) & ~in_stack.all(axis=1)
    return np.where(
        np.isin(draw.kinds, (STACK_HELD, PAIR_HELD)), draw.held_blocks, np.where(stacked, nearest, -1)
    )


def build_positions(draw: StartDraw, observation: np.ndarray, n_blocks: int) -> np.ndarray:
    """(n, N, 3) block centres with the block of :func:`build_blocks` put on top of its start's stack (on
    a pair_held start's pair, at the pair's middle), the other blocks where ``observation`` ((n, O), the
    arranged starts) has them; other starts: their blocks as they are."""
    positions = _centres(observation, n_blocks)
    rows = np.arange(observation.shape[0])
    top = draw.orders[rows, np.maximum((draw.orders >= 0).sum(axis=1) - 1, 0)]
    under = np.where(
        (draw.kinds == PAIR_HELD)[:, None],
        positions[rows[:, None], np.maximum(draw.pairs, 0)].mean(axis=1),
        positions[rows, np.maximum(top, 0)],
    )
    moved = build_blocks(draw, observation, n_blocks)
    builds = moved >= 0
    positions[rows[builds], moved[builds]] = under[builds] + np.array([0.0, 0.0, 2.0 * BLOCK_HALF_SIZE])
    return positions


def build_targets(draw: StartDraw, observation: np.ndarray, n_blocks: int, on_table_z: float) -> np.ndarray:
    """(n, D) int8: the configurations of :func:`build_positions`, perceived with ``on_table_z``: what one
    release builds from each stack_held (pair_held) start (the build goal, ``build_goals``), and one grasp,
    carry and release from each stack start (``stack_build_goals``)."""
    return configurations_from_positions(build_positions(draw, observation, n_blocks), on_table_z)


__all__ = [
    "BELOW",
    "COPLANAR",
    "GRASP",
    "HELD",
    "PAIR_HELD",
    "STACK",
    "STACK_HELD",
    "START_NAMES",
    "StartDraw",
    "StartSampler",
    "StartsConfig",
    "build_blocks",
    "build_positions",
    "build_targets",
]
