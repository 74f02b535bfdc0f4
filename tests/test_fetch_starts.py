"""Training start distribution (held block, pre-built stack, block below the gripper, block between the open
fingers), its options and the lifting diagnostics.

Real MuJoCo worlds: starts are checked for physical consistency (no interpenetration, a held block stays in
the closed grip, a stack stands), the geometric grasp test against MuJoCo's finger contacts, and the
trainer's options end to end (validation, resume, evaluation from coplanar starts, the goal memory's
source, discoveries' ``start`` column).
"""

from __future__ import annotations

import itertools
from pathlib import Path

import mujoco
import numpy as np
import pytest

from fetch_settings import SMALL_FETCH, comparable_rows, run_whole_and_split
from hme.config.presets import resolve
from hme.config.run import ConfigError
from hme.envs.fetch_core import ACTION_SCALE
from hme.envs.fetch_manipulate import FetchManipulateEnv
from hme.envs.fetch_scene import BLOCK_REST_Z, GRIP_HEIGHT_LIMIT, grip_state
from hme.envs.fetch_starts import PAIR_SPACING, STACK_SPACING
from hme.envs.scripted import BESIDE_GAP, run_scripted_episode, stack_moves
from hme.envs.vector import FetchManipulateVectorEnv
from hme.fetch.diagnostics import (
    block_positions,
    finger_contacts,
    held_blocks,
    lifted,
    positives_by_class,
    tilted,
)
from hme.fetch.discoveries import read_discoveries
from hme.fetch.starts import (
    BELOW,
    COPLANAR,
    GRASP,
    HELD,
    PAIR_HELD,
    STACK,
    STACK_HELD,
    StartSampler,
    StartsConfig,
    build_blocks,
    build_targets,
)
from hme.goals.evaluation import CLASS_NAMES, classify_codes, evaluation_classes
from hme.semantics.configuration import pack_configurations, unpack_configurations
from hme.semantics.layout import layout
from hme.train.run_dir import read_metrics
from hme.train.runner import run


def _arranged(n_blocks: int, worlds: int, config: StartsConfig, seed: int = 0):
    env = FetchManipulateVectorEnv(worlds, n_blocks=n_blocks, num_threads=1)
    env.reset(seed=seed)
    sampler = StartSampler(config, n_blocks, np.random.default_rng(seed))
    rows = np.arange(worlds)
    draw, obs = sampler.start(env, rows)
    return env, draw, obs, sampler


def _deepest_penetration(env: FetchManipulateVectorEnv) -> float:
    """The most negative contact distance (m) over every world (0 without contacts)."""
    data = mujoco.MjData(env.model)
    worst = 0.0
    for k in range(env.num_envs):
        env.batch.get_data(k, data)
        mujoco.mj_forward(env.model, data)
        worst = min([worst, *(float(c.dist) for c in data.contact[: data.ncon])])
    return worst


def _held_through_closed_steps(env: FetchManipulateVectorEnv, rows: np.ndarray, held: np.ndarray):
    """10 steps with the fingers closed, block ``held[i]`` of world ``rows[i]`` within 1 cm of its grip
    after each and held at the end; returns the last observation."""
    closed = np.zeros((env.num_envs, 4))
    closed[:, 3] = -1.0
    for _ in range(10):
        obs, *_ = env.step(closed)
        grip = obs["observation"][rows, :3]
        block = obs["observation"][rows[:, None], 10 + 15 * held[:, None] + np.arange(3)]
        assert np.linalg.norm(block - grip, axis=1).max() < 0.01
    assert held_blocks(obs["observation"], env.n_blocks)[rows, held].all()
    return obs


@pytest.mark.parametrize("n_blocks", [2, 3, 5])
def test_held_starts_stay_in_the_closed_grip(n_blocks: int) -> None:
    env, draw, obs, _ = _arranged(n_blocks, 24, StartsConfig(held=1.0))
    assert (draw.kinds == HELD).all() and set(draw.held_blocks.tolist()) == set(range(n_blocks))
    assert _deepest_penetration(env) > -1e-3
    held = draw.held_blocks
    rows = np.arange(env.num_envs)
    closed = np.zeros((env.num_envs, 4))
    closed[:, 3] = -1.0
    for _ in range(10):
        obs, *_ = env.step(closed)
        grip = obs["observation"][:, :3]
        block = obs["observation"][rows[:, None], 10 + 15 * held[:, None] + np.arange(3)]
        assert np.linalg.norm(block - grip, axis=1).max() < 0.01
        assert (obs["achieved_goal"][rows, env.layout.on_table_index(0) + held] == -1).all()
    assert held_blocks(obs["observation"], n_blocks)[rows, held].all()
    assert _deepest_penetration(env) > -1e-3


@pytest.mark.parametrize("n_blocks", [2, 3, 5])
def test_stack_starts_stand_and_follow_the_height_shares(n_blocks: int) -> None:
    config = StartsConfig(stack=1.0, stack_of_two=0.5)
    env, draw, obs, sampler = _arranged(n_blocks, 64, config, seed=1)
    heights = (draw.orders >= 0).sum(axis=1)
    assert (draw.kinds == STACK).all() and heights.min() >= 2 and heights.max() <= n_blocks
    for row, height in zip(draw.orders, heights, strict=True):
        assert len(set(row[:height].tolist())) == height and (row[height:] == -1).all()
    if n_blocks == 2:
        assert (heights == 2).all()
    else:  # half two high (binomial, 64 draws: +-4 sd is 0.25), the rest spread over 3..N
        assert abs((heights == 2).mean() - 0.5) < 0.25 and (heights == n_blocks).any()
    assert sampler.metrics()["starts/stack"] == 64
    assert _deepest_penetration(env) > -1e-3
    first = obs["achieved_goal"].copy()
    lay = env.layout
    for k, (row, height) in enumerate(zip(draw.orders, heights, strict=True)):
        for lower, upper in itertools.pairwise(row[:height]):
            assert first[k, lay.above_index(int(upper), int(lower))] == 1
        assert first[k, lay.on_table_index(int(row[0]))] == 1
    still = np.zeros((env.num_envs, 4))
    for _ in range(10):
        obs, *_ = env.step(still)
    assert (obs["achieved_goal"] == first).all()  # every stack still stands


@pytest.mark.parametrize("n_blocks", [3, 5])
def test_stack_held_starts_hold_a_block_over_a_standing_stack(n_blocks: int) -> None:
    env, draw, obs, sampler = _arranged(n_blocks, 32, StartsConfig(stack_held=1.0, stack_of_two=0.5), seed=2)
    with_held = draw.kinds == STACK_HELD
    assert with_held.sum() + sampler.metrics()["starts/crowded"] == 32 and with_held.sum() >= 24
    assert (draw.kinds[~with_held] == HELD).all()
    rows = np.flatnonzero(with_held)
    orders, held = draw.orders[rows], draw.held_blocks[rows]
    heights = (orders >= 0).sum(axis=1)
    assert heights.min() >= 2 and heights.max() <= n_blocks - 1  # a block is left to hold
    assert not (orders == held[:, None]).any()
    if n_blocks == 5:
        assert (heights == 2).any() and (heights > 2).any()
    assert _deepest_penetration(env) > -1e-3
    lay = env.layout
    obs = _held_through_closed_steps(env, rows, held)
    achieved = obs["achieved_goal"][rows]
    for k, (row, height) in enumerate(zip(orders, heights, strict=True)):
        for lower, upper in itertools.pairwise(row[:height]):
            assert achieved[k, lay.above_index(int(upper), int(lower))] == 1  # the stack still stands
    assert _deepest_penetration(env) > -1e-3


@pytest.mark.parametrize("n_blocks", [3, 5])
def test_pair_held_starts_hold_a_block_over_a_pyramid_base(n_blocks: int) -> None:
    env, draw, obs, sampler = _arranged(n_blocks, 32, StartsConfig(pair_held=1.0), seed=3)
    paired = draw.kinds == PAIR_HELD
    assert paired.sum() + sampler.metrics()["starts/crowded"] == 32 and paired.sum() >= 24
    assert (draw.kinds[~paired] == HELD).all() and (draw.pairs[~paired] == -1).all()
    rows = np.flatnonzero(paired)
    pairs, held = draw.pairs[rows], draw.held_blocks[rows]
    assert (pairs[:, 0] != pairs[:, 1]).all() and not (pairs == held[:, None]).any()
    assert pytest.approx(0.05 + BESIDE_GAP) == PAIR_SPACING  # the scripted expert's pyramid base
    first = obs["observation"]
    base = block_positions(first, n_blocks)[rows[:, None], pairs]  # (n, 2, 3)
    offset = base[:, 1] - base[:, 0]
    assert np.allclose(np.abs(offset[:, 0]), PAIR_SPACING, atol=1e-6) and np.abs(offset[:, 1:]).max() < 1e-6
    assert ((base[..., 0] > 1.05 + 0.025) & (base[..., 0] < 1.55 - 0.025)).all()  # wholly on the table
    assert _deepest_penetration(env) > -1e-3
    lay = env.layout
    obs = _held_through_closed_steps(env, rows, held)
    resting = block_positions(obs["observation"], n_blocks)[rows[:, None], pairs]
    assert np.abs(resting - base).max() < 1e-3  # the pair rests where it was put
    achieved = obs["achieved_goal"][rows]
    for k, (a, b) in enumerate(pairs):
        assert achieved[k, lay.close_index(int(a), int(b))] == 1
        assert achieved[k, lay.on_table_index(int(a))] == 1 and achieved[k, lay.on_table_index(int(b))] == 1
    assert _deepest_penetration(env) > -1e-3


@pytest.mark.parametrize(("config", "built"), [({"pair_held": 1.0}, "P3"), ({"stack_held": 1.0}, "S3")])
def test_a_carry_and_a_release_from_a_start_with_a_block_held_builds_the_taller_class(
    config: dict[str, float], built: str
) -> None:
    """3 blocks: moving the held block over the pair's middle (the stack's top), lowering it to 4 mm above
    resting and opening the fingers builds a pyramid (a stack of three) in every world."""
    worlds = 16
    env, draw, obs, _ = _arranged(3, worlds, StartsConfig(**config), seed=4)
    assert (draw.kinds != HELD).all()  # none crowded in these resets
    rows = np.arange(worlds)
    positions = block_positions(obs["observation"], 3)
    if built == "P3":
        target = positions[rows[:, None], draw.pairs].mean(axis=1)
    else:
        target = positions[rows, draw.orders[:, 1]]
    target[:, 2] += 0.05 + 0.004  # one block above the pair (the stack's top), 4 mm up
    hover = target + np.array([0.0, 0.0, 0.03])
    raised = target + np.array([0.0, 0.0, 0.08])
    for goal, fingers, steps in ((hover, -1.0, 15), (target, -1.0, 10), (target, 1.0, 5), (raised, 1.0, 8)):
        for _ in range(steps):
            action = np.zeros((worlds, 4))
            action[:, :3] = np.clip((goal - obs["observation"][:, :3]) / ACTION_SCALE, -1.0, 1.0)
            action[:, 3] = fingers
            obs, *_ = env.step(action)
    for _ in range(10):
        obs, *_ = env.step(np.zeros((worlds, 4)))
    classes = classify_codes(pack_configurations(obs["achieved_goal"], check=False), 3)
    assert (classes == CLASS_NAMES.index(built)).all()


def test_pairs_are_refused_unless_two_blocks_and_a_side_are_given() -> None:
    env = FetchManipulateVectorEnv(1, n_blocks=3, num_threads=1)
    env.reset(seed=0)
    empty, no_stack = np.zeros(0, dtype=np.int64), np.zeros((0, 3), np.int64)
    with pytest.raises(ValueError, match=r"pair_rows \[0\] need pairs and pair_sides"):
        env.arrange_starts(empty, empty, empty, no_stack, pair_rows=[0], pairs=[[0, 1]])
    with pytest.raises(ValueError, match=r"two different blocks in 0\.\.2, got \[\[1, 1\]\]"):
        env.arrange_starts(empty, empty, empty, no_stack, pair_rows=[0], pairs=[[1, 1]], pair_sides=[1.0])
    with pytest.raises(ValueError, match=r"sides must be \+1 or -1, got \[0\.0\]"):
        env.arrange_starts(empty, empty, empty, no_stack, pair_rows=[0], pairs=[[0, 1]], pair_sides=[0.0])
    world, ids = env._world, env._ids
    grip = world.site_xpos[0, ids.grip_site, :2]
    for block, (dx, dy) in enumerate([(0.16, 0.0), (-0.12, 0.2), (-0.12, -0.2)]):
        world.qpos[0, ids.block_qpos[block, :2]] = grip + np.array([dx, dy])
    # block 0's centre lies 5 cm from the table's far edge: room only on the side towards the gripper
    assert env.pair_sides(np.array([0]))[0].tolist() == [-1.0, -1.0, -1.0]
    world.qpos[0, ids.block_qpos[1, :2]] = grip + np.array([0.16 - 0.06, 0.0])  # and now a block lies there
    assert env.pair_sides(np.array([0]))[0, 0] == 0.0


def test_pair_held_starts_take_a_base_with_room_and_start_held_where_none_has() -> None:
    sampler = StartSampler(StartsConfig(pair_held=1.0), 4, np.random.default_rng(0))
    sides = np.zeros((40, 4))
    sides[:20, 2] = -1.0  # only block 2 has room, on its -x side, in the first 20 worlds
    draw = sampler.draw(np.ones((40, 4), dtype=bool), sides=sides)
    assert (draw.kinds[:20] == PAIR_HELD).all() and (draw.pairs[:20, 0] == 2).all()
    assert (draw.pair_sides[:20] == -1.0).all() and (draw.kinds[20:] == HELD).all()
    assert sampler.metrics()["starts/crowded"] == 20 and sampler.metrics()["starts/pair_held"] == 20


@pytest.mark.parametrize(("n_blocks", "gap"), [(3, None), (5, None), (3, 0.02), (5, 0.04)])
def test_a_stack_under_the_held_block_takes_it_when_the_fingers_open(
    n_blocks: int, gap: float | None
) -> None:
    config = StartsConfig(stack_held=1.0, stack_held_under=1.0, stack_of_two=0.0, stack_held_under_gap=gap)
    env, draw, obs, sampler = _arranged(n_blocks, 24, config, seed=5)
    under = draw.kinds == STACK_HELD
    assert (draw.under_grip == under).all() and under.sum() + sampler.metrics()["starts/crowded"] == 24
    assert under.sum() >= (24 if n_blocks == 3 else 8) and (draw.kinds[~under] == HELD).all()
    rows = np.flatnonzero(under)
    orders, held = draw.orders[rows], draw.held_blocks[rows]
    assert ((orders >= 0).sum(axis=1) == 2).all()  # two high whatever stack_of_two says
    first = obs["observation"]
    base = block_positions(first, n_blocks)[rows, orders[:, 0]]
    assert np.abs(base[:, :2] - first[rows, :2]).max() < 1e-6  # right below the grip site
    positions = block_positions(first, n_blocks)
    rise = positions[rows, held, 2] - positions[rows, orders[:, 1], 2]
    assert np.abs(rise - (0.0597 if gap is None else STACK_SPACING + gap)).max() < 5e-4
    assert np.abs(positions[rows, held, :2] - base[:, :2]).max() < 1e-3
    if n_blocks == 3:  # 5.97 cm above the top block: perceived as the stack of three already; a gap: not
        at_start = classify_codes(pack_configurations(obs["achieved_goal"][rows], check=False), 3)
        assert ((at_start == CLASS_NAMES.index("S3")) == (gap is None)).all()
    assert _deepest_penetration(env) > -1e-3
    obs = _held_through_closed_steps(env, rows, held)
    assert _deepest_penetration(env) > -1e-3
    opened = np.zeros((env.num_envs, 4))
    opened[:, 3] = 1.0
    for _ in range(10):
        obs, *_ = env.step(opened)
    if n_blocks == 3:  # the other blocks are all in the stack: the class is the stack of three
        classes = classify_codes(pack_configurations(obs["achieved_goal"][rows], check=False), 3)
        assert (classes == CLASS_NAMES.index("S3")).all()
    lay = env.layout
    achieved = obs["achieved_goal"][rows]
    for k, (lower, upper) in enumerate(orders[:, :2]):
        assert achieved[k, lay.above_index(int(upper), int(lower))] == 1
        assert achieved[k, lay.above_index(int(held[k]), int(upper))] == 1  # the released block is on top


def test_one_opening_step_over_a_gap_drops_the_held_block_onto_the_stack() -> None:
    """The state a random step reaches from a raised start: the block falls 2 cm onto the stack and the
    fingers closing again catch it there (docs/gangstr.md, "Random steps")."""
    config = StartsConfig(stack_held=1.0, stack_held_under=1.0, stack_of_two=0.0, stack_held_under_gap=0.02)
    env, draw, obs, _ = _arranged(3, 24, config, seed=5)
    rows = np.flatnonzero(draw.kinds == STACK_HELD)
    assert rows.size == 24
    for step in range(15):
        action = np.zeros((env.num_envs, 4))
        action[:, 3] = 1.0 if step == 0 else -1.0
        obs, *_ = env.step(action)
    classes = classify_codes(pack_configurations(obs["achieved_goal"][rows], check=False), 3)
    assert (classes == CLASS_NAMES.index("S3")).all()
    assert held_blocks(obs["observation"], 3)[rows, draw.held_blocks[rows]].all()


def test_the_share_of_stacks_under_the_held_block_follows_stack_held_under() -> None:
    config = StartsConfig(stack_held=0.5, stack_held_under=0.4, held=0.2)
    sampler = StartSampler(config, 3, np.random.default_rng(6))
    draw = sampler.draw(np.ones((4000, 3), dtype=bool))
    with_held = draw.kinds == STACK_HELD
    assert abs(with_held.mean() - 0.5) < 0.04 and not draw.under_grip[~with_held].any()
    assert abs(draw.under_grip[with_held].mean() - 0.4) < 0.05  # +-4 sd of 2000 draws
    plain = StartSampler(StartsConfig(stack_held=0.5, held=0.2), 3, np.random.default_rng(6))
    assert (plain.draw(np.ones((4000, 3), dtype=bool)).kinds == draw.kinds).all()  # no number drawn
    gapped = StartsConfig(stack_held=0.5, stack_held_under=0.4, held=0.2, stack_held_under_gap=0.03)
    again = StartSampler(gapped, 3, np.random.default_rng(6)).draw(np.ones((4000, 3), dtype=bool))
    assert (again.kinds == draw.kinds).all() and (again.under_grip == draw.under_grip).all()


def test_build_goals_are_drawn_after_the_rest_for_held_over_starts_only() -> None:
    """A share build_goals of the stack_held and pair_held starts gets a build goal; the start types,
    blocks and stacks are those drawn without the option, which draws nothing at 0."""
    config = {"stack_held": 0.3, "pair_held": 0.3, "held": 0.2}
    clear, sides = np.ones((4000, 3), dtype=bool), np.ones((4000, 3))
    plain = StartSampler(StartsConfig(**config), 3, np.random.default_rng(7))
    first = plain.draw(clear, sides=sides)
    building = StartSampler(StartsConfig(**config, build_goals=0.4), 3, np.random.default_rng(7))
    draw = building.draw(clear, sides=sides)
    for name in ("kinds", "held_blocks", "orders", "pairs", "under_grip"):
        assert (getattr(draw, name) == getattr(first, name)).all(), name
    held_over = np.isin(draw.kinds, (STACK_HELD, PAIR_HELD))
    assert not first.build_goal.any() and not draw.build_goal[~held_over].any()
    assert abs(draw.build_goal[held_over].mean() - 0.4) < 0.05  # +-4 sd of 2400 draws
    assert building.metrics()["starts/build_goals"] == draw.build_goal.sum()
    assert "starts/build_goals" not in plain.metrics()
    again = StartSampler(StartsConfig(**config), 3, np.random.default_rng(7))
    again.draw(clear, sides=sides)
    assert again.rng.bit_generator.state == plain.rng.bit_generator.state
    assert building.rng.bit_generator.state != plain.rng.bit_generator.state  # one more uniform per world


@pytest.mark.parametrize(("config", "built"), [({"pair_held": 1.0}, "P3"), ({"stack_held": 1.0}, "S3")])
def test_build_targets_put_the_held_block_on_the_stack_or_the_pair(
    config: dict[str, float], built: str
) -> None:
    env, draw, obs, _ = _arranged(3, 16, StartsConfig(**config), seed=4)
    targets = build_targets(draw, obs["observation"], 3, env.on_table_z)
    classes = classify_codes(pack_configurations(targets, check=False), 3)
    over = draw.kinds != HELD
    assert over.any() and (classes[over] == CLASS_NAMES.index(built)).all()
    assert (targets[~over] == obs["achieved_goal"][~over]).all()  # nothing to build: as it is
    lay = env.layout
    for k in np.flatnonzero(over):
        below = draw.pairs[k] if built == "P3" else draw.orders[k, 1:2]
        for block in below:
            assert targets[k, lay.above_index(int(draw.held_blocks[k]), int(block))] == 1


def test_the_build_target_of_a_raised_start_is_what_opening_the_fingers_builds() -> None:
    config = StartsConfig(stack_held=1.0, stack_held_under=1.0, stack_held_under_gap=0.02, build_goals=1.0)
    env, draw, obs, _ = _arranged(3, 24, config, seed=5)
    assert (draw.kinds == STACK_HELD).all() and draw.build_goal.all()
    targets = build_targets(draw, obs["observation"], 3, env.on_table_z)
    assert not (targets == obs["achieved_goal"]).all(axis=1).any()  # not built yet
    opened = np.zeros((env.num_envs, 4))
    opened[:, 3] = 1.0
    for _ in range(10):
        obs, *_ = env.step(opened)
    assert (targets == obs["achieved_goal"]).all()


def test_stack_build_goals_share_the_build_uniform_and_leave_the_rest_of_the_draw_as_it_was() -> None:
    """A share stack_build_goals of the stack starts gets a build goal, from the same uniform as the held-over
    starts' (one per world, drawn once either option is on); types, blocks and stacks are as without it."""
    config = {"stack_held": 0.3, "stack": 0.3, "held": 0.2, "stack_of_two": 1.0}  # a free block each
    clear = np.ones((4000, 3), dtype=bool)
    plain = StartSampler(StartsConfig(**config), 3, np.random.default_rng(8)).draw(clear)
    held_over = StartSampler(StartsConfig(**config, build_goals=0.4), 3, np.random.default_rng(8))
    both = StartSampler(
        StartsConfig(**config, build_goals=0.4, stack_build_goals=0.6), 3, np.random.default_rng(8)
    )
    first, draw = held_over.draw(clear), both.draw(clear)
    for name in ("kinds", "held_blocks", "orders", "under_grip"):
        assert (getattr(draw, name) == getattr(plain, name)).all(), name
    assert held_over.rng.bit_generator.state == both.rng.bit_generator.state  # the same one uniform
    stacks = draw.kinds == STACK
    assert (draw.build_goal[~stacks] == first.build_goal[~stacks]).all()
    assert abs(draw.build_goal[stacks].mean() - 0.6) < 0.05  # +-4 sd of 1200 draws
    assert both.metrics()["starts/build_goals"] == draw.build_goal.sum()


def test_the_build_target_of_a_stack_start_puts_the_free_block_on_its_stack() -> None:
    """3 blocks, stacks of two: the target is a stack of three, the free block on the stack's top."""
    config = StartsConfig(stack=1.0, stack_of_two=1.0, stack_build_goals=1.0)
    env, draw, obs, _ = _arranged(3, 16, config, seed=6)
    assert (draw.kinds == STACK).all() and draw.build_goal.all()
    moved = build_blocks(draw, obs["observation"], 3)
    assert ((moved >= 0) & (moved != draw.orders[:, 0]) & (moved != draw.orders[:, 1])).all()
    targets = build_targets(draw, obs["observation"], 3, env.on_table_z)
    assert (classify_codes(pack_configurations(targets, check=False), 3) == CLASS_NAMES.index("S3")).all()
    lay = env.layout
    for k in range(16):
        assert targets[k, lay.above_index(int(moved[k]), int(draw.orders[k, 1]))] == 1
    env.close()


def test_a_stack_of_every_block_has_no_build_target() -> None:
    draw = StartSampler(
        StartsConfig(stack=1.0, stack_of_two=0.5, stack_build_goals=1.0), 3, np.random.default_rng(2)
    ).draw(np.ones((400, 3), dtype=bool))
    full = (draw.orders >= 0).all(axis=1)
    assert full.any() and (~full).any()
    assert not draw.build_goal[full].any() and draw.build_goal[~full].all()
    observation = np.zeros((400, 64))
    assert (build_blocks(draw, observation, 3)[full] == -1).all()


@pytest.mark.parametrize(
    ("config", "builds"),
    [
        ({"stack_held": 0.5, "pair_held": 0.5, "build_goals": 0.5}, {STACK_HELD: "S3", PAIR_HELD: "P3"}),
        ({"stack": 1.0, "stack_of_two": 1.0, "stack_build_goals": 0.5}, {STACK: "S3"}),
    ],
)
def test_episodes_with_a_build_goal_pursue_it_and_the_others_draw_from_the_memory(
    config: dict[str, float], builds: dict[int, str]
) -> None:
    from hme.agent.goal_memory import GoalMemory
    from hme.agent.semantic_graph import SemanticGraph
    from hme.fetch.episodes import EpisodeRunner, PlannerSettings, Profile

    known = -np.ones((1, layout(3).dim), dtype=np.int8)
    known[0, 0] = 1  # one pair close, nothing above: C1
    memory = GoalMemory(known.shape[1])
    memory.add_reached(pack_configurations(known).tolist(), known)
    env = FetchManipulateVectorEnv(32, n_blocks=3, num_threads=1)
    sampler = StartSampler(StartsConfig(**config), 3, np.random.default_rng(3))
    runner = EpisodeRunner(env, 2, 2, PlannerSettings("direct", 0.0, 5, 10), "always", starts=sampler)
    still = lambda obs, achieved, goal: np.zeros((obs.shape[0], 4), dtype=np.float32)  # noqa: E731
    batches: list = []
    runner.collect(1, still, memory, SemanticGraph(), np.random.default_rng(0), batches.append, Profile())
    _, goals, _ = batches[0].codes()
    built = classify_codes(goals, 3)
    kinds = batches[0].start
    from_memory = goals == pack_configurations(known)[0]
    pursued = from_memory.copy()
    for kind, name in builds.items():
        pursued |= (kinds == kind) & (built == CLASS_NAMES.index(name))
    assert pursued.all()
    assert (~from_memory).sum() == sampler.metrics()["starts/build_goals"] > 0 and from_memory.any()
    env.close()


def _first_rollout_goals(config: StartsConfig, known: np.ndarray, graph=None):
    """One rollout of 32 reset 3-block worlds with ``known`` in the goal memory (and, given ``graph``, the
    graph planner on it; else direct goals): (K,) goals of that rollout, (K,) start types, the sampler and
    (K,) start configurations (packed)."""
    from hme.agent.goal_memory import GoalMemory
    from hme.agent.semantic_graph import SemanticGraph
    from hme.fetch.episodes import EpisodeRunner, PlannerSettings, Profile

    memory = GoalMemory(known.shape[1])
    memory.add_reached(pack_configurations(known).tolist(), known)
    env = FetchManipulateVectorEnv(32, n_blocks=3, num_threads=1)
    sampler = StartSampler(config, 3, np.random.default_rng(3))
    planner = PlannerSettings("direct" if graph is None else "graph", 0.5, 5, 10)
    runner = EpisodeRunner(env, 2, 2, planner, "always", starts=sampler)
    still = lambda obs, achieved, goal: np.zeros((obs.shape[0], 4), dtype=np.float32)  # noqa: E731
    batches: list = []
    graph = SemanticGraph() if graph is None else graph
    runner.collect(1, still, memory, graph, np.random.default_rng(0), batches.append, Profile())
    env.close()
    starts, goals, _ = batches[0].codes()
    return goals, batches[0].start, sampler, starts


def test_build_goals_known_pursues_only_the_build_goals_the_memory_holds() -> None:
    """With build_goals_known a build goal the memory lacks is withheld (the episode draws from the memory
    as the others do); once the memory holds it, it is pursued as without the option."""
    c1 = -np.ones((1, layout(3).dim), dtype=np.int8)
    c1[0, 0] = 1  # one pair close, nothing above: C1
    plain = StartsConfig(stack_held=0.5, pair_held=0.5, build_goals=0.5)
    known_only = StartsConfig(stack_held=0.5, pair_held=0.5, build_goals=0.5, build_goals_known=True)
    goals, _, sampler, _ = _first_rollout_goals(plain, c1)
    built = goals != pack_configurations(c1)[0]
    assert built.sum() == sampler.build_goals > 0
    assert "starts/build_goals_withheld" not in sampler.metrics()

    goals_known, _, withholding, _ = _first_rollout_goals(known_only, c1)
    assert (goals_known == pack_configurations(c1)[0]).all()  # every build goal withheld
    assert withholding.metrics()["starts/build_goals_withheld"] == withholding.build_goals == built.sum()

    targets = unpack_configurations(np.unique(goals[built]), 3)  # the same draws, their goals now known
    memory_rows = np.concatenate([c1, targets])
    goals_all_known, _, pursuing, _ = _first_rollout_goals(known_only, memory_rows)
    assert (goals_all_known[built] == goals[built]).all()
    assert pursuing.metrics()["starts/build_goals_withheld"] == 0
    state = withholding.state_dict()
    pursuing.load_state_dict(state)
    assert pursuing.build_goals_withheld == built.sum()


def test_build_goals_direct_skips_the_planners_stepping_stones() -> None:
    """Where the graph routes a start to its build goal through a stepping stone, the planned episode's
    first rollout pursues the stone; with build_goals_direct it pursues the build goal itself, and the
    episodes drawn from the memory are planned as before."""
    from hme.agent.semantic_graph import SemanticGraph

    c1 = -np.ones((1, layout(3).dim), dtype=np.int8)
    c1[0, 0] = 1
    config = {"stack": 1.0, "stack_of_two": 1.0, "stack_build_goals": 0.5}
    goals, _, sampler, starts = _first_rollout_goals(StartsConfig(**config), c1)
    built = goals != pack_configurations(c1)[0]
    assert built.sum() == sampler.build_goals > 0
    stone = int(pack_configurations(c1)[0])
    graph = SemanticGraph()
    for start, goal in zip(starts[built].tolist(), goals[built].tolist(), strict=True):
        graph.update_from_rollouts([start, stone], [stone, goal], [stone, goal], [True, True])
    planned, *_ = _first_rollout_goals(StartsConfig(**config), c1, graph)
    assert (planned[built] == stone).all()  # the stone first
    direct, *_ = _first_rollout_goals(StartsConfig(**config, build_goals_direct=True), c1, graph)
    assert (direct[built] == goals[built]).all()
    assert (direct[~built] == planned[~built]).all()


def test_stack_held_starts_with_no_block_clear_of_the_gripper_start_held() -> None:
    sampler = StartSampler(StartsConfig(stack_held=1.0), 3, np.random.default_rng(0))
    draw = sampler.draw(np.zeros((20, 3), dtype=bool))
    assert (draw.kinds == HELD).all() and (draw.orders == -1).all() and (draw.held_blocks >= 0).all()
    assert sampler.metrics()["starts/crowded"] == 20 and sampler.metrics()["starts/stack_held"] == 0


def _centred_start(n_blocks: int, kind: int, config: StartsConfig, least: int):
    """24 worlds arranged with ``config``: every one of type ``kind`` but the crowded ones (at least
    ``least``), its block centred under the grip site, resting, touching nothing it should not, held by
    nothing; returns the env, the first observation, the rows of type ``kind``, their blocks and positions."""
    env, draw, obs, sampler = _arranged(n_blocks, 24, config)
    placed = draw.kinds == kind
    crowded = sampler.metrics()["starts/crowded"]
    assert placed.sum() + crowded == 24 and placed.sum() >= least and (draw.kinds[~placed] == COPLANAR).all()
    rows = np.flatnonzero(placed)
    block = draw.grip_blocks[rows]
    first = obs["observation"]
    positions = block_positions(first, n_blocks)[rows, block]
    assert np.abs(positions[:, :2] - first[rows, :2]).max() < 1e-6  # centred under the grip site
    assert (obs["achieved_goal"][rows, env.layout.on_table_index(0) + block] == 1).all()
    assert _deepest_penetration(env) > -1e-3 and not held_blocks(first, n_blocks).any()
    return env, first, rows, block, positions


def _still_then_lifted_by(env, rows, block, positions, script: list[list[float]]) -> np.ndarray:
    """10 still steps leave the blocks within 1 mm, touching nothing; then ``script`` (one action for every
    world per step) lifts and holds each world's block. Returns the observation after the still steps."""
    n_blocks = env.n_blocks
    still = np.zeros((env.num_envs, 4))
    for _ in range(10):
        obs, *_ = env.step(still)
    rested = obs["observation"]
    resting = block_positions(rested, n_blocks)[rows, block]
    assert np.abs(resting - positions).max() < 1e-3 and _deepest_penetration(env) > -1e-3
    trajectory = [rested]
    for action in script:
        obs, *_ = env.step(np.tile(action, (env.num_envs, 1)))
        trajectory.append(obs["observation"])
    assert lifted(np.stack(trajectory, axis=1)[rows], n_blocks).all()
    assert held_blocks(obs["observation"], n_blocks)[rows, block].all()
    return rested


@pytest.mark.parametrize("n_blocks", [2, 3, 5])
def test_below_starts_rest_under_the_gripper_one_descent_from_a_grasp(n_blocks: int) -> None:
    env, first, rows, block, positions = _centred_start(n_blocks, BELOW, StartsConfig(below=1.0), 18)
    assert np.abs(positions[:, 2] - positions[0, 2]).max() < 1e-6 and positions[0, 2] < first[0, 2] - 0.1
    # open while descending, close, raise: a grasp and a lift in 11 steps, with no horizontal move
    script = [[0.0, 0.0, -1.0, 1.0]] * 3 + [[0.0, 0.0, 0.0, -1.0]] * 4 + [[0.0, 0.0, 1.0, -1.0]] * 4
    _still_then_lifted_by(env, rows, block, positions, script)


def test_a_below_start_moves_the_block_already_under_the_gripper_and_skips_crowded_worlds() -> None:
    sampler = StartSampler(StartsConfig(below=1.0), 3, np.random.default_rng(0))
    under = np.array([[False, False, False], [False, True, False], [True, False, True]])
    draw = sampler.draw(np.ones((3, 3), dtype=bool), under)
    assert draw.kinds.tolist() == [BELOW, BELOW, COPLANAR] and draw.grip_blocks.tolist()[1:] == [1, -1]
    assert sampler.metrics()["starts/crowded"] == 1 and sampler.metrics()["starts/coplanar"] == 1
    env = FetchManipulateVectorEnv(1, n_blocks=2, num_threads=1)
    env.reset(seed=0)
    world, ids = env._world, env._ids
    world.qpos[0, ids.block_qpos[1, :2]] = world.site_xpos[0, ids.grip_site, :2] + [0.03, 0.0]
    with pytest.raises(ValueError, match=r"another block within 0\.0707 m"):
        env.arrange_starts(*([np.zeros(0, dtype=np.int64)] * 3), np.zeros((0, 2), np.int64), [0], [0])


@pytest.mark.parametrize("n_blocks", [2, 3, 5])
def test_grasp_starts_put_a_block_between_the_open_fingers_one_closing_from_a_grasp(n_blocks: int) -> None:
    # two blocks in the footprint (about 0.13 x 0.18 m of the 0.3 x 0.3 m start square): measured 3-25 %
    env, first, rows, block, positions = _centred_start(n_blocks, GRASP, StartsConfig(grasp=1.0), 12)
    assert np.abs(positions[:, 2] - first[rows, 2]).max() < 1e-3  # the grip site at the block's centre
    assert first[rows, 3:5].min() > 0.049  # fingers fully open
    # close, raise: a grasp and a lift in 7 steps
    script = [[0.0, 0.0, 0.0, -1.0]] * 3 + [[0.0, 0.0, 1.0, -1.0]] * 4
    rested = _still_then_lifted_by(env, rows, block, positions, script)
    assert rested[rows, 3:5].min() > 0.049  # still open after the still steps: nothing held the block


@pytest.mark.parametrize(("n_blocks", "height", "descent"), [(2, 0.05, 2), (3, 0.1, 3)])
def test_grasp_starts_above_the_block_hold_the_open_fingers_over_it_one_descent_from_a_grasp(
    n_blocks: int, height: float, descent: int
) -> None:
    config = StartsConfig(grasp=1.0, grasp_heights=[height])
    env, first, rows, block, positions = _centred_start(n_blocks, GRASP, config, 12)
    assert np.abs(first[rows, 2] - positions[:, 2] - height).max() < 1e-3  # the grip site that far above
    assert first[rows, 3:5].min() > 0.049  # fingers fully open
    # go down with the fingers open, close, raise: no horizontal move
    script = [[0.0, 0.0, -1.0, 1.0]] * descent + [[0.0, 0.0, 0.0, -1.0]] * 3 + [[0.0, 0.0, 1.0, -1.0]] * 4
    rested = _still_then_lifted_by(env, rows, block, positions, script)
    # the gripper stays over the block while still (measured: it sinks 1.7 mm as the arm settles)
    assert np.abs(rested[rows, 2] - first[rows, 2]).max() < 3e-3


def test_grasp_heights_are_drawn_uniformly_from_the_stack_heights_uniform_and_checked() -> None:
    heights = [0.0, 0.04, 0.08]
    sampler = StartSampler(
        StartsConfig(held=0.2, grasp=0.5, grasp_heights=heights), 3, np.random.default_rng(1)
    )
    single = StartSampler(StartsConfig(held=0.2, grasp=0.5), 3, np.random.default_rng(1))
    draw, one = sampler.draw(np.ones((3000, 3), dtype=bool)), single.draw(np.ones((3000, 3), dtype=bool))
    grasp = draw.kinds == GRASP
    assert (draw.kinds == one.kinds).all() and (draw.grip_blocks == one.grip_blocks).all()
    assert (draw.grip_heights[~grasp] == 0).all() and (one.grip_heights == 0).all()
    shares = np.array([(draw.grip_heights[grasp] == h).mean() for h in heights])
    assert np.allclose(shares, 1 / 3, atol=0.05)  # +-4 sd of about 1 500 draws
    assert sampler.rng.bit_generator.state == single.rng.bit_generator.state  # nothing more drawn
    env = FetchManipulateVectorEnv(2, n_blocks=2, num_threads=1)
    env.reset(seed=0)
    empty = np.zeros(0, dtype=np.int64)
    with pytest.raises(
        ValueError, match=r"grasp_heights \[0\.05\] must give one height per grasp row \[0, 1\]"
    ):
        env.arrange_starts(
            empty,
            empty,
            empty,
            np.zeros((0, 2), np.int64),
            grasp_rows=[0, 1],
            grasp_blocks=[0, 0],
            grasp_heights=[0.05],
        )


def test_a_grasp_start_moves_the_block_already_between_the_fingers_and_skips_crowded_worlds() -> None:
    sampler = StartSampler(StartsConfig(grasp=1.0), 3, np.random.default_rng(0))
    in_fingers = np.array([[False, False, False], [False, False, True], [True, True, False]])
    under = np.zeros((3, 3), dtype=bool)  # what a below start would look at does not count here
    draw = sampler.draw(np.ones((3, 3), dtype=bool), under, in_fingers)
    assert draw.kinds.tolist() == [GRASP, GRASP, COPLANAR] and draw.grip_blocks.tolist()[1:] == [2, -1]
    assert sampler.metrics()["starts/crowded"] == 1 and sampler.metrics()["starts/grasp"] == 2
    env = FetchManipulateVectorEnv(1, n_blocks=2, num_threads=1)
    env.reset(seed=0)
    world, ids = env._world, env._ids
    # beside the open fingers (y) but not within a block's spacing of the grip site: refused all the same
    world.qpos[0, ids.block_qpos[1, :2]] = world.site_xpos[0, ids.grip_site, :2] + [0.0, 0.08]
    empty = np.zeros(0, dtype=np.int64)
    with pytest.raises(ValueError, match=r"worlds \[0\] have another block in the open fingers' footprint"):
        env.arrange_starts(empty, empty, empty, np.zeros((0, 2), np.int64), grasp_rows=[0], grasp_blocks=[0])
    with pytest.raises(ValueError, match=r"grasp_rows \[0\] need grasp_blocks"):
        env.arrange_starts(empty, empty, empty, np.zeros((0, 2), np.int64), grasp_rows=[0])
    # just outside the footprint, the lowered open fingers do not touch it
    world.qpos[0, ids.block_qpos[1, :2]] = world.site_xpos[0, ids.grip_site, :2] + [0.0, 0.093]
    env.arrange_starts(empty, empty, empty, np.zeros((0, 2), np.int64), grasp_rows=[0], grasp_blocks=[0])
    assert _deepest_penetration(env) > -1e-3


def test_the_start_types_follow_their_probabilities_and_draw_a_fixed_amount() -> None:
    config = StartsConfig(held=0.3, stack=0.2, below=0.1, grasp=0.15, stack_held=0.1, pair_held=0.05)
    sampler = StartSampler(config, 3, np.random.default_rng(5))
    kinds = sampler.draw(np.ones((4000, 3), dtype=bool), sides=np.ones((4000, 3))).kinds
    shares = np.bincount(kinds, minlength=7) / kinds.size
    assert np.allclose(shares, [0.1, 0.3, 0.2, 0.1, 0.15, 0.1, 0.05], atol=0.03)  # +-4 sd of 4000 draws
    one = StartSampler(config, 3, np.random.default_rng(5))
    other = StartSampler(StartsConfig(held=0.9, stack=0.1), 3, np.random.default_rng(5))
    one.draw(np.ones((7, 3), dtype=bool))
    other.draw(np.zeros((7, 3), dtype=bool))
    assert one.rng.bit_generator.state == other.rng.bit_generator.state  # same draws, other outcomes


def test_stacks_too_close_to_the_gripper_are_built_two_high() -> None:
    sampler = StartSampler(StartsConfig(stack=1.0, stack_of_two=0.0), 3, np.random.default_rng(0))
    draw = sampler.draw(np.zeros((20, 3), dtype=bool))  # no block clear of the gripper
    assert ((draw.orders >= 0).sum(axis=1) == 2).all() and sampler.metrics()["starts/lowered"] == 20


@pytest.mark.parametrize(
    ("option", "message"),
    [
        (
            ["trainer.starts.held=0.7", "trainer.starts.stack=0.5"],
            r"0\.7 \+ 0\.5 \+ 0\.0 \+ 0\.0 \+ 0\.0 \+ 0\.0 = 1\.2 exceeds",
        ),
        (
            ["trainer.starts.held=0.5", "trainer.starts.below=0.6"],
            r"0\.5 \+ 0\.0 \+ 0\.6 \+ 0\.0 \+ 0\.0 \+ 0\.0 = 1\.1 exceeds",
        ),
        (
            ["trainer.starts.below=0.5", "trainer.starts.grasp=0.6"],
            r"starts\.pair_held = 0\.0 \+ 0\.0 \+ 0\.5 \+ 0\.6 \+ 0\.0 \+ 0\.0",
        ),
        (["trainer.starts.grasp=1.5"], r"grasp"),
        (["trainer.starts.below=2"], r"below"),
        (["trainer.starts.held=-0.1"], r"held"),
        (["trainer.starts.stack=1.5"], r"stack"),
        (["trainer.starts.max_height=3"], r"max_height=3 exceeds n_blocks=2"),
        (["trainer.starts.stack_held=0.2"], r"stack_held=0\.2 needs n_blocks >= 3 .*got n_blocks=2"),
        (["trainer.starts.pair_held=0.3"], r"pair_held=0\.3 needs n_blocks >= 3 .*got n_blocks=2"),
        (["trainer.starts.stack_held=1.2"], r"stack_held"),
        (["trainer.starts.goals_from=held"], r"goals_from"),
        (
            ["trainer.starts.stack_held_under_gap=0.02"],
            r"stack_held_under_gap=0\.02 sets the gap of starts that are never drawn: "
            r"starts\.stack_held=0\.0",
        ),
        (["trainer.starts.stack_held_under_gap=0.06"], r"stack_held_under_gap"),
        (
            ["trainer.starts.build_goals=0.5"],
            r"build_goals=0\.5 sets the goals of starts that are never drawn: starts\.stack_held=0\.0, "
            r"starts\.pair_held=0\.0",
        ),
        (["trainer.starts.build_goals=1.5"], r"build_goals"),
        (
            ["trainer.starts.build_goals_known=true"],
            r"build_goals_known=True applies to build goals that are never drawn: starts\.build_goals=0\.0, "
            r"starts\.stack_build_goals=0\.0",
        ),
        (["trainer.starts.build_goals_direct=true"], r"build_goals_direct=True applies to build goals that"),
        (
            ["trainer.starts.stack_build_goals=0.5"],
            r"stack_build_goals=0\.5 sets the goals of starts that are never drawn: starts\.stack=0\.0",
        ),
        (
            ["trainer.starts.stack=0.5", "trainer.starts.stack_build_goals=0.5"],
            r"stack_build_goals=0\.5 needs stacks shorter than every block .*n_blocks=2 .*heights \[2\]",
        ),
        (["trainer.starts.stack_build_goals=-0.5"], r"stack_build_goals"),
        (["trainer.starts.grasp_heights=[0.0,0.12]"], r"grasp height 0\.12 m is outside \[0, 0\.1\]"),
        (["trainer.starts.grasp_heights=[-0.01]"], r"grasp height -0\.01 m is outside"),
        (["trainer.starts.grasp_heights=[]"], r"grasp_heights"),
    ],
)
def test_bad_start_options_are_refused_naming_the_value(option: list[str], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        resolve("individual", "tiny", option)


@pytest.mark.parametrize(("seed", "order"), [(4, [1, 0]), (5, [0, 1])])
def test_the_grasp_test_agrees_with_finger_contacts_along_a_scripted_stack(
    seed: int, order: list[int]
) -> None:
    """Measured: 98-99 % of the steps of such episodes agree, and 98-100 % of those with a block raised."""
    env = FetchManipulateEnv(n_blocks=2)
    observations, truth = [], []

    def record(e: FetchManipulateEnv) -> None:
        observations.append(e._observation()["observation"])
        truth.append(finger_contacts(e.model, e.data, 2))

    episode = run_scripted_episode(env, stack_moves(order), seed=seed, on_step=record)
    assert episode.built
    observations_array, truth_array = np.array(observations), np.array(truth)
    judged = held_blocks(observations_array, 2)
    assert truth_array[:, order[1]].sum() >= 20  # the expert carried the top block for a while
    raised = block_positions(observations_array, 2)[..., 2] >= 0.445
    assert (judged == truth_array).mean() >= 0.95 and (judged[raised] == truth_array[raised]).mean() >= 0.95
    assert lifted(observations_array[None], 2)[0]
    resting = observations_array[:1]  # the reset: blocks on the table, nothing held
    assert not held_blocks(resting, 2).any() and not lifted(resting[None], 2)[0]


def test_the_grasp_test_agrees_with_finger_contacts_on_an_off_centre_grip() -> None:
    """Learnt policies grip a block with its centre below and across the grip site; both fingers touch it
    and the test must see the hold, closed on the table and lifted."""
    env = FetchManipulateVectorEnv(1, n_blocks=2, num_threads=1)
    none, no_stack = np.zeros(0, dtype=np.int64), np.zeros((0, 2), dtype=np.int64)
    for seed in range(50):  # a world whose other block is not where the fingers close
        env.reset(seed=seed)
        if not env.blocks_in_open_fingers(np.array([0]))[0, 1]:
            break
    env.arrange_starts(
        none,
        none,
        none,
        no_stack,
        grasp_rows=np.array([0]),
        grasp_blocks=np.array([0]),
        grasp_heights=np.array([0.015]),
    )
    world, ids = env._world, env._ids
    world.qpos[0, ids.block_qpos[0, 0]] += 0.02  # 2 cm across the finger pads
    env.batch.forward()
    for action in ([0.0, 0.0, 0.0, -1.0],) * 3 + ([0.0, 0.0, 1.0, -1.0],) * 3:
        obs, *_ = env.step(np.array([action], dtype=np.float32))
    observation = obs["observation"]
    offset = block_positions(observation, 2)[0, 0] - observation[0, :3]
    assert np.linalg.norm(offset) > 0.02 and abs(offset[0]) > 0.01  # off centre, across the pads
    assert block_positions(observation, 2)[0, 0, 2] >= BLOCK_REST_Z + 0.02  # lifted
    data = mujoco.MjData(env.model)
    env.batch.get_data(0, data)
    mujoco.mj_forward(env.model, data)
    assert finger_contacts(env.model, data, 2)[0]
    assert held_blocks(observation, 2)[0].tolist() == [True, False]
    assert lifted(observation[:, None], 2)[0]


def test_a_block_tilted_on_the_table_counts_as_a_flip_and_a_flat_one_does_not() -> None:
    env = FetchManipulateVectorEnv(2, n_blocks=2, num_threads=1)
    obs, _ = env.reset(seed=0)
    flat = (obs["observation"][:, None], obs["achieved_goal"][:, None])
    assert not tilted(*flat, 2).any()
    world, ids = env._world, env._ids
    angle = np.deg2rad(30.0)
    world.qpos[0, ids.block_qpos[0, 3:]] = [np.cos(angle / 2), np.sin(angle / 2), 0.0, 0.0]
    world.qpos[0, ids.block_qpos[0, 2]] += 0.01  # resting on an edge
    env.batch.forward()
    obs = env.set_goals(env.goals)
    assert obs["achieved_goal"][0, env.layout.on_table_index(0)] == -1
    assert tilted(obs["observation"][:, None], obs["achieved_goal"][:, None], 2).tolist() == [True, False]


def test_positives_are_counted_by_the_class_of_the_goal_they_reach() -> None:
    """A transition counts for its goal's class when it reaches the goal at its step, not if held before."""
    lay = layout(2)
    apart = -np.ones(lay.dim, dtype=np.float32)
    apart[lay.dim - 2 :] = 1.0  # both on the table, far apart
    lifted_alone = apart.copy()
    lifted_alone[lay.dim - 2] = -1.0  # block 0 off the table: no evaluation class
    classes = evaluation_classes(2)
    c1, s2 = classes["C1"][0].astype(np.float32), classes["S2"][0].astype(np.float32)
    achieved = np.stack([apart, apart, s2, apart, apart, apart])
    next_achieved = np.stack([s2, c1, s2, apart, lifted_alone, s2])
    goal = np.stack([s2, c1, s2, s2, lifted_alone, classes["S2"][1].astype(np.float32)])
    assert positives_by_class(achieved, next_achieved, goal, 2) == {
        "her/positives_per_batch/C1": 1.0,
        "her/positives_per_batch/S2": 1.0,
    }
    assert set(positives_by_class(achieved[:0], next_achieved[:0], goal[:0], 3)) == {
        f"her/positives_per_batch/{name}" for name in evaluation_classes(3)
    }


def _starts_config(epochs: int, *extra: str):
    starts = (
        "trainer.starts.held=0.3",
        "trainer.starts.stack=0.2",
        "trainer.starts.below=0.2",
        "trainer.starts.grasp=0.2",
        "trainer.starts.grasp_heights=[0.0,0.05]",
        "trainer.her.strategy=future",
        "trainer.replay.stratified=true",
    )
    return resolve("individual", "tiny", [*SMALL_FETCH, *starts, *extra], seed=2, epochs=epochs)


ONLY_HELD = tuple(
    f"trainer.starts.{kind}={share}"
    for kind, share in (("held", 1.0), ("stack", 0), ("below", 0), ("grasp", 0))
)
"""Overrides of :func:`_starts_config` that make every training start a held one."""


def test_a_run_with_starts_resumes_exactly_and_reports_by_start(tmp_path: Path) -> None:
    """The start RNG and counts and the replay's strata survive a checkpoint: 2 epochs == 1 + resume + 1."""
    whole, split = run_whole_and_split(_starts_config, tmp_path)
    rows = read_metrics(whole.paths.metrics)
    assert comparable_rows(read_metrics(split / "metrics.csv")) == comparable_rows(rows)
    assert (split / "discoveries.csv").read_text() == (whole.paths.root / "discoveries.csv").read_text()
    last = rows[-1]
    assert last["starts/held"] > 0 and last["starts/stack"] > 0 and last["starts/coplanar"] > 0
    assert last["starts/below"] > 0 and last["starts/grasp"] > 0 and "starts/crowded" in last
    ended = {
        name: sum(last[f"ended/{start}/{name}"] for start in ("coplanar", "held", "stack", "below", "grasp"))
        for name in ("C1", "S2", "other")
    }
    assert ended == {name: last[f"ended/{name}"] for name in ended}
    columns = (
        "lift_rate/held",
        "lift_rate/coplanar",
        "lift_rate/below",
        "lift_rate/grasp",
        "tilt_rate/stack",
        "train_rollouts/held/S2",
        "her/positives_per_batch/C1",
        "her/positives_per_batch/S2",
    )
    for column in columns:
        assert column in last
    by_class = last["her/positives_per_batch/C1"] + last["her/positives_per_batch/S2"]
    assert 0 <= by_class <= last["her/positives_per_batch"] + 1e-9
    starts = {d.start for d in read_discoveries(whole.paths.root)}
    assert starts <= {"coplanar", "held", "stack", "below", "grasp"} and starts - {"coplanar"}


def test_a_3_block_run_with_starts_over_a_stack_or_a_pair_counts_and_reports_them(tmp_path: Path) -> None:
    options = [*SMALL_FETCH, "trainer.n_blocks=3", "trainer.starts.stack_held=0.4", "trainer.starts.held=0.2"]
    options.append("trainer.starts.pair_held=0.3")
    result = run(resolve("individual", "tiny", options, seed=1, epochs=1), tmp_path / "run", progress=False)
    last = read_metrics(result.paths.metrics)[-1]
    assert last["starts/stack_held"] > 0 and last["starts/held"] > 0 and "starts/crowded" in last
    assert last["starts/pair_held"] > 0
    starts = ("coplanar", "held", "stack_held", "pair_held")
    assert sum(last[f"ended/{start}/other"] for start in starts) == last["ended/other"]
    for column in ("lift_rate/stack_held", "lift_rate/pair_held", "train_rollouts/pair_held/P3"):
        assert column in last
    assert not any(name.startswith(("ended/stack/", "ended/below/", "lift_rate/grasp")) for name in last)


def test_evaluation_starts_coplanar_whatever_the_training_starts(tmp_path: Path) -> None:
    """Epoch 0 (evaluation before training) is the same with and without non-coplanar training starts."""
    plain = run(resolve("individual", "tiny", SMALL_FETCH, seed=2, epochs=0), tmp_path / "a", progress=False)
    held = run(_starts_config(0, *ONLY_HELD), tmp_path / "b", progress=False)
    a, b = read_metrics(plain.paths.metrics), read_metrics(held.paths.metrics)
    assert comparable_rows(a) == comparable_rows(b) and a[0]["epoch"] == 0


def test_coplanar_only_goal_memory_ignores_what_other_starts_reach(tmp_path: Path) -> None:
    result = run(
        _starts_config(1, *ONLY_HELD, "trainer.starts.goals_from=coplanar"), tmp_path / "run", progress=False
    )
    last = read_metrics(result.paths.metrics)[-1]
    assert last["starts/held"] > 0 and last["starts/coplanar"] == 0
    assert last["known_goals"] == 0 and read_discoveries(result.paths.root) == []
    every = run(_starts_config(1, *ONLY_HELD), tmp_path / "every", progress=False)
    assert read_metrics(every.paths.metrics)[-1]["known_goals"] > 0
    assert {d.start for d in read_discoveries(every.paths.root)} == {"held"}


def test_discoveries_written_before_the_start_column_still_read(tmp_path: Path) -> None:
    path = tmp_path / "discoveries.csv"
    path.write_text("epoch,episode,env_step,configuration,class,source\n1,3,80,25,S2,warmup\n")
    (row,) = read_discoveries(path)
    assert row.start == "coplanar" and row.label == "S2" and row.env_step == 80


def test_default_runs_draw_no_start_and_count_everything_coplanar(tmp_path: Path) -> None:
    result = run(resolve("individual", "tiny", SMALL_FETCH, seed=2, epochs=1), tmp_path / "r", progress=False)
    last = read_metrics(result.paths.metrics)[-1]
    assert "starts/held" not in last and "starts/below" not in last and "ended/coplanar/S2" not in last
    assert "lift_rate/coplanar" in last and "lift_rate/held" not in last
    assert {d.start for d in read_discoveries(result.paths.root)} <= {"coplanar"}
    assert COPLANAR == 0


def test_a_start_state_saved_before_below_starts_existed_still_loads() -> None:
    sampler = StartSampler(StartsConfig(held=0.5), 2, np.random.default_rng(0))
    old = {"rng": np.random.default_rng(3).bit_generator.state, "counts": np.array([4, 5, 0]), "lowered": 0}
    sampler.load_state_dict(old)
    assert sampler.counts.tolist() == [4, 5, 0, 0, 0, 0, 0] and sampler.crowded == 0
    assert sampler.metrics() == {
        "starts/coplanar": 4,
        "starts/held": 5,
        "starts/stack": 0,
        "starts/lowered": 0,
    }


def test_a_grip_height_beyond_the_reach_of_a_start_is_refused_naming_it() -> None:
    for height in (-0.01, GRIP_HEIGHT_LIMIT + 0.01):
        expected = rf"grip height {height} m is outside \[0, {GRIP_HEIGHT_LIMIT}\]"
        with pytest.raises(ValueError, match=expected):
            grip_state(3, height)
