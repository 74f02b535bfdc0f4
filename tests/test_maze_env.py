"""Point mazes: layouts and numbering (vs docs/mazes.md), collision, backends, gymnasium API."""

from __future__ import annotations

import cmath
import math

import gymnasium as gym
import networkx as nx
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import hme  # noqa: F401  (registers hme/PointMaze-v0)
from hme.envs.maze import (
    COLLISION_RADIUS,
    EVAL_SUCCESS_DISTANCE,
    RESTITUTION,
    TIMESTEP,
    TRAIN_SUCCESS_DISTANCE,
    NumpyPointBackend,
    PointMazeEnv,
    PointMazeVectorEnv,
    WallCollider,
    build_point_maze_model,
)
from hme.envs.maze_layouts import CELL_SIZE, MAZE_NAMES, NO_CELL, MazeLayout, get_layout

# Four Rooms cell numbers as drawn in docs/mazes.md §1.2 (y up; '#' = wall), top line = top border.
FOUR_ROOMS_FIGURE = """
  #  #  #  #  #  #  #  #  #
  # 35 36 37  # 38 39 40  #
  # 28 29 30 31 32 33 34  #
  # 22 23 24  # 25 26 27  #
  #  # 20  #  #  # 21  #  #
  # 14 15 16  # 17 18 19  #
  #  7  8  9 10 11 12 13  #
  #  1  2  3  #  4  5  6  #
  #  #  #  #  #  #  #  #  #
"""


# --- layouts -----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "cells"),
    [("corridor", 41), ("four-rooms", 40), ("bottleneck", 82), ("hard", 171), ("intermediate", 61)],
)
def test_cell_counts_and_connectivity(name: str, cells: int) -> None:
    layout = get_layout(name)
    assert layout.num_cells == cells
    assert layout.start_cell == 1 and layout.cells[1] == (0.0, 0.0)
    assert nx.is_connected(layout.cell_graph)  # mazes.md: every cell 4-connected to the start


def test_four_rooms_numbering_matches_reference_figure() -> None:
    layout = get_layout("four-rooms")
    figure = [line.split() for line in FOUR_ROOMS_FIGURE.strip().splitlines()]
    rows = len(figure)
    for r, tokens in enumerate(figure):
        y = (rows - 2 - r) * CELL_SIZE  # second line from the bottom is y = 0
        for c, token in enumerate(tokens):
            x = (c - 1) * CELL_SIZE
            expected = NO_CELL if token == "#" else int(token)
            assert layout.cell_of(np.array([x, y])) == expected, (token, x, y)
            if expected != NO_CELL:
                assert layout.cells[expected] == (x, y)


def test_four_rooms_first_room_and_doorways() -> None:
    graph = get_layout("four-rooms").cell_graph
    first_room = {1, 2, 3, 7, 8, 9, 14, 15, 16}
    doorways = set(nx.node_boundary(graph, first_room))
    assert doorways == {10, 20}
    assert set(graph[10]) - first_room == {11} and set(graph[20]) - first_room == {23}


def test_other_reference_spot_checks() -> None:
    # Bottleneck: the first room a p = 0 agent stays in (docs/mazes.md §5.1, claim 5) is 3 x 3, doorway 13.
    bottleneck = get_layout("bottleneck")
    room = {1, 2, 3, 10, 11, 12} | {int(bottleneck.cell_of(np.array([x, 8.0]))) for x in (0.0, 4.0, 8.0)}
    assert set(nx.node_boundary(bottleneck.cell_graph, room)) == {13}
    # The "farthest cell from the start" column of docs/mazes.md: steps from the start cell to the farthest.
    for name, steps in (("bottleneck", 19), ("hard", 31)):
        lengths = nx.single_source_shortest_path_length(get_layout(name).cell_graph, 1)
        assert max(lengths.values()) == steps
    assert len(get_layout("four-rooms").wall_segments(COLLISION_RADIUS)) == 48


@pytest.mark.parametrize("name", MAZE_NAMES)
def test_cell_graph_is_four_neighbour_grid(name: str) -> None:
    layout = get_layout(name)
    graph = layout.cell_graph
    assert set(graph.nodes) == set(range(1, layout.num_cells + 1))
    rc = layout.cell_rowcol
    manhattan = np.abs(rc[:, None, :] - rc[None, :, :]).sum(-1)
    expected = {(i + 1, j + 1) for i, j in zip(*np.nonzero(np.triu(manhattan == 1)), strict=True)}
    assert {tuple(sorted(e)) for e in graph.edges} == expected
    assert nx.is_frozen(graph)
    # ids follow row-major order, by y then x
    xy = layout.centres
    assert np.all(np.lexsort((xy[:, 0], xy[:, 1])) == np.arange(layout.num_cells))
    assert np.array_equal(layout.cell_of(xy), layout.cell_ids)


def test_cell_of_boundaries_and_shapes() -> None:
    layout = get_layout("four-rooms")
    pts = np.array([[1.99, 0.0], [2.0, 0.0], [-2.0, 0.0], [-2.01, 0.0], [1e9, 0.0], [np.nan, 0.0]])
    assert layout.cell_of(pts).tolist() == [1, 2, 1, NO_CELL, NO_CELL, NO_CELL]  # ties round up (HMEpp)
    assert layout.cell_of(np.zeros((3, 4, 2))).shape == (3, 4)
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 2\)"):
        layout.cell_of(np.zeros(3))


def test_layout_validation_and_names() -> None:
    with pytest.raises(
        ValueError, match="expected one of corridor, four-rooms, bottleneck, hard, intermediate"
    ):
        get_layout("five-rooms")
    with pytest.raises(ValueError, match="exactly one start"):
        MazeLayout("x", ("###", "#.#", "###"))
    with pytest.raises(ValueError, match="border"):
        MazeLayout("x", ("#R#", "#.#", "###"))
    with pytest.raises(ValueError, match=r"cell ids must be integers in 1\.\.40"):
        get_layout("four-rooms").centre_of(np.array([0]))


def test_draw_returns_collections() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    layout = get_layout("four-rooms")
    fig, ax = plt.subplots()
    out = layout.draw(ax, values=np.linspace(0, 1, layout.num_cells))
    assert len(out["labels"]) == 40 and len(out["cells"].get_paths()) == 40
    assert len(out["walls"].get_paths()) == 81 - 40
    # viridis: dark at 0, light at 1, so cell numbers are white on the dark cells and black on the light ones
    colours = [label.get_color() for label in out["labels"]]
    assert colours[0] == "white" and colours[-1] == "black"
    unvalued = layout.draw(ax)["labels"]
    assert {label.get_color() for label in unvalued} == {"black"}
    with pytest.raises(ValueError, match=r"shape \(40,\)"):
        layout.draw(ax, values=np.zeros(3))
    plt.close(fig)


# --- a scalar reference of mujoco-maze's collision (complex numbers, one segment at a time) ------------


def _reference_detect(segments: np.ndarray, old: complex, new: complex) -> tuple[complex, complex] | None:
    """Nearest crossing of old -> new with any segment, and new's reflection across it (or None)."""
    if abs(new - old) <= 1e-8:
        return None

    def cross(u: complex, w: complex) -> float:
        return (u.conjugate() * w).imag

    best = None
    for (x1, y1), (x2, y2) in segments:
        p1, p2 = complex(x1, y1), complex(x2, y2)
        v1, v2 = p2 - p1, new - old
        if cross(v1, old - p1) * cross(v1, new - p1) > 0 or cross(v2, p1 - old) * cross(v2, p2 - old) > 0:
            continue
        point = old + cross(v1, p2 - old) / cross(v1, v2) * v2
        projection = p1 + v1 * ((new - p1).conjugate() * v1).real / abs(v1) ** 2
        if best is None or abs(point - old) < abs(best[0] - old):
            best = (point, 2 * projection - new)
    return best


def _reference_step(
    segments: np.ndarray, x: float, y: float, heading: float, forward: float, turn: float
) -> tuple[float, float, float]:
    heading += turn
    if heading < -math.pi:
        heading += 2 * math.pi
    elif heading > math.pi:
        heading -= 2 * math.pi
    old = complex(x, y)
    new = old + forward * cmath.exp(1j * heading)
    hit = _reference_detect(segments, old, new)
    if hit is not None:
        point, reflection = hit
        bounced = point + RESTITUTION * (reflection - point)
        new = old if _reference_detect(segments, old, bounced) is not None else bounced
    return new.real, new.imag, heading


@pytest.mark.parametrize(("name", "steps"), [("four-rooms", 600), ("hard", 200)])
def test_numpy_vector_env_matches_scalar_reference(name: str, steps: int) -> None:
    env = PointMazeVectorEnv(6, maze=name)
    env.reset(seed=3)
    segments = env.layout.wall_segments(COLLISION_RADIUS)
    state = [tuple(row) for row in env._sim.backend.qpos]
    rng = np.random.default_rng(0)
    for _ in range(steps):
        actions = rng.uniform(-1.2, 1.2, size=(6, 2))  # outside [-1, 1] too: the env clips
        obs, *_ = env.step(actions)
        clipped = np.clip(actions, -1, 1)
        state = [_reference_step(segments, *s, *a) for s, a in zip(state, clipped, strict=True)]
        np.testing.assert_allclose(obs["observation"][:, :3], np.array(state), rtol=0, atol=1e-9)


def test_vector_env_equals_single_envs() -> None:
    """Env k of a vector env reset with seed s behaves as a single env reset with seed s + k."""
    singles = [PointMazeEnv(maze="corridor") for _ in range(3)]
    vector = PointMazeVectorEnv(3, maze="corridor")
    first = [env.reset(seed=7 + k)[0] for k, env in enumerate(singles)]
    obs, _ = vector.reset(seed=7)
    for k in range(3):
        for key in obs:
            np.testing.assert_array_equal(first[k][key], obs[key][k])
    rng = np.random.default_rng(1)
    for t in range(300):
        actions = rng.uniform(-1, 1, size=(3, 2))
        if t == 150:  # a masked reset with random goals keeps them in step too
            mask = np.array([True, False, True])
            vector.reset(options={"reset_mask": mask})
            for k in np.flatnonzero(mask):
                singles[k].reset()
        obs, reward, _, _, info = vector.step(actions)
        for k, env in enumerate(singles):
            o, r, _, _, i = env.step(actions[k])
            for key in o:
                np.testing.assert_array_equal(o[key], obs[key][k])
            assert (
                r == reward[k] and i["cell"] == info["cell"][k] and i["is_success"] == info["is_success"][k]
            )


def test_collider_crossings_far_moves_use_all_segments() -> None:
    """A long move (beyond the candidate reach) must still see every wall it crosses."""
    layout = get_layout("four-rooms")
    collider = WallCollider(layout)
    old = np.array([[0.0, 0.0]])
    new = np.array([[30.0, 0.0]])  # through the wall between cells 3 and 4
    segment, t = collider.crossings(old, new)
    assert segment[0] >= 0 and 0 < t[0] < 1
    assert np.isclose(t[0] * 30.0, 12.0 - CELL_SIZE / 2 - COLLISION_RADIUS)  # wall square at x = 12
    assert layout.cell_of(collider.resolve(old, new))[0] != NO_CELL


@pytest.mark.parametrize("name", ["four-rooms", "intermediate"])
def test_clear_boxes_contain_no_wall_crossing(name: str) -> None:
    """Moves inside a cell's clear box are skipped by the collider, so the reference must see no crossing."""
    collider = WallCollider(get_layout(name))
    segments = collider.segments
    rng = np.random.default_rng(0)
    for xmin, ymin, xmax, ymax in collider._clear_boxes[1:]:
        assert xmin < xmax and ymin < ymax
        ends = rng.uniform([xmin, ymin], [xmax, ymax], size=(8, 2, 2))
        for (x0, y0), (x1, y1) in ends:
            assert _reference_detect(segments, complex(x0, y0), complex(x1, y1)) is None


# --- both backends ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(("backend", "steps"), [("numpy", 2000), ("mujoco", 800)])
@pytest.mark.parametrize("name", ["four-rooms", "hard"])
def test_point_never_enters_walls(backend: str, name: str, steps: int) -> None:
    """The point stays outside every wall square dilated by the collision radius (so never in a wall)."""
    env = PointMazeVectorEnv(16, maze=name, backend=backend)
    env.reset(seed=0)
    walls = env.layout.wall_centres
    rng = np.random.default_rng(2)
    min_gap = np.inf
    for t in range(steps):
        env.step(rng.uniform(-1, 1, size=(16, 2)))
        if t % 50 == 49:  # occasional teleports back to the start, as the protocol does
            env.reset(options={"reset_mask": rng.random(16) < 0.3})
        linf = np.abs(env.positions[:, None, :] - walls[None]).max(-1)  # (B, W)
        min_gap = min(min_gap, linf.min() - (CELL_SIZE / 2 + COLLISION_RADIUS))
        assert np.all(env.cells != NO_CELL)
    assert min_gap >= -1e-9


def test_mujoco_model_is_point_xml_plus_wall_boxes() -> None:
    import mujoco

    layout = get_layout("four-rooms")
    model = build_point_maze_model(layout)
    assert (model.nq, model.nv, model.nu, model.ngeom) == (3, 3, 2, 44)  # docs/mazes.md §4
    assert model.opt.timestep == TIMESTEP and model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    wall = model.geom(f"block_{layout.wall_rowcol[0][0]}_{layout.wall_rowcol[0][1]}")
    assert np.allclose(wall.size, [2, 2, 1]) and wall.contype == 1 and wall.conaffinity == 1
    assert model.geom("pointbody").conaffinity == 0


def test_numpy_and_mujoco_agree_one_step_and_per_episode() -> None:
    """One-step and end-of-episode agreement, with loose bounds around what was measured (docs/mazes.md)."""
    mj = PointMazeVectorEnv(8, maze="four-rooms", backend="mujoco")
    mj.reset(seed=0)
    reference = NumpyPointBackend(mj.layout, 8, WallCollider(mj.layout))
    rng = np.random.default_rng(0)
    errors, cell_changes = [], 0
    for _ in range(1500):
        a = rng.uniform(-1, 1, size=(8, 2))
        reference.qpos = mj._sim.backend.qpos.copy()  # re-synchronise each step
        cells = mj.cells
        mj.step(a)
        reference.step(a[:, 0], a[:, 1], cells)
        errors.append(np.linalg.norm(reference.qpos[:, :2] - mj.positions, axis=1))
        cell_changes += int(np.sum(mj.layout.cell_of(reference.qpos[:, :2]) != mj.cells))
    err = np.concatenate(errors)
    assert 1e-4 < err.mean() < 0.05  # measured 0.013: contact drift exists, but is small
    assert np.quantile(err, 0.99) < 0.3  # measured 0.11
    assert cell_changes / err.size < 0.01  # measured 0.0014
    # End cells of 20-step random episodes from cell 1: close distributions (measured TV 0.016).
    end = {}
    for backend in ("numpy", "mujoco"):
        env = PointMazeVectorEnv(1000, maze="four-rooms", backend=backend)
        env.reset(seed=1)
        actions = np.random.default_rng(5).uniform(-1, 1, size=(20, 1000, 2))
        for a in actions:
            env.step(a)
        end[backend] = np.bincount(env.cells, minlength=41) / 1000
    assert 0.5 * np.abs(end["numpy"] - end["mujoco"]).sum() < 0.1


@pytest.mark.filterwarnings("ignore:.*Box observation space m.*infinity")  # heading/velocities are unbounded
@pytest.mark.parametrize("backend", ["numpy", "mujoco"])
def test_check_env_and_make(backend: str) -> None:
    check_env(PointMazeEnv(maze="bottleneck", backend=backend), skip_render_check=True)
    env = gym.make("hme/PointMaze-v0", maze="intermediate", backend=backend)
    obs, info = env.reset(seed=0, options={"goal": (4.0, 4.0)})
    assert obs["observation"].shape == (6,) and info["goal_cell"] == env.unwrapped.layout.cell_of((4.0, 4.0))
    vec = gym.make_vec(
        "hme/PointMaze-v0", num_envs=5, vectorization_mode="vector_entry_point", maze="hard", backend=backend
    )
    assert isinstance(vec, PointMazeVectorEnv) and vec.num_envs == 5 and vec.config.backend == backend
    obs, _ = vec.reset(seed=0)
    assert obs["observation"].shape == (5, 6) and vec.observation_space.contains(obs)


@pytest.mark.parametrize("backend", ["numpy", "mujoco"])
def test_determinism(backend: str) -> None:
    def rollout(seed: int) -> np.ndarray:
        env = PointMazeVectorEnv(4, maze="four-rooms", backend=backend)
        obs, _ = env.reset(seed=seed)
        trace = [obs["observation"], obs["desired_goal"]]
        rng = np.random.default_rng(0)
        for _ in range(100):
            trace.append(env.step(rng.uniform(-1, 1, size=(4, 2)))[0]["observation"])
        return np.concatenate(trace, axis=1)

    np.testing.assert_array_equal(rollout(11), rollout(11))
    assert not np.array_equal(rollout(11), rollout(12))


def test_reset_mask_goals_and_rewards() -> None:
    env = PointMazeVectorEnv(4, maze="four-rooms")
    obs, info = env.reset(seed=0, options={"goal_cells": np.array([1, 2, 3, 4])})
    assert np.array_equal(info["goal_cell"], [1, 2, 3, 4]) and np.all(info["is_success"][:1])
    for _ in range(10):
        obs, reward, terminated, truncated, info = env.step(np.tile([0.8, 0.3], (4, 1)))
    assert not terminated.any() and not truncated.any()
    np.testing.assert_array_equal(reward, env.compute_reward(obs["achieved_goal"], obs["desired_goal"]))
    np.testing.assert_array_equal(reward.astype(bool), info["is_success"])
    np.testing.assert_array_equal(info["same_cell"], info["cell"] == info["goal_cell"])
    before = obs["observation"].copy()
    mask = np.array([True, False, True, False])
    obs, info = env.reset(options={"reset_mask": mask, "goals": np.array([[4.0, 0.0], [8.0, 0.0]])})
    after = obs["observation"]
    assert np.all(after[mask, :2] == 0.0) and np.array_equal(after[mask, 2], before[mask, 2])  # heading kept
    assert np.array_equal(after[~mask], before[~mask]) and np.array_equal(info["cell"][mask], [1, 1])
    assert np.array_equal(obs["desired_goal"][mask], [[4.0, 0.0], [8.0, 0.0]])
    obs = env.set_goal_cells(np.array([40, 39, 38, 37]))
    assert np.array_equal(obs["desired_goal"], env.layout.centre_of(np.array([40, 39, 38, 37])))
    assert np.array_equal(obs["observation"], after)  # set_goals never moves the point
    obs = env.set_goals(np.array([[1.0, 2.0]]), mask=np.array([False, True, False, False]))
    assert np.array_equal(obs["desired_goal"][1], [1.0, 2.0]) and env.goals[0].tolist() == [24.0, 24.0]
    # compute_reward is vectorised over any leading shape (HER relabelling)
    ag, g = np.zeros((3, 5, 2)), np.full((3, 5, 2), TRAIN_SUCCESS_DISTANCE / np.sqrt(2))
    assert env.compute_reward(ag, g).shape == (3, 5) and np.all(env.compute_reward(ag, g) == 1.0)
    assert TRAIN_SUCCESS_DISTANCE < EVAL_SUCCESS_DISTANCE < CELL_SIZE / 2


def test_single_env_reset_keeps_heading_unless_seeded() -> None:
    env = PointMazeEnv()
    obs, _ = env.reset(seed=1)
    first_heading = obs["observation"][2]
    assert abs(first_heading) <= 0.1
    for _ in range(5):
        obs, *_ = env.step(np.array([0.5, 0.7]))
    heading = obs["observation"][2]
    obs, info = env.reset(options={"goal_cell": 5})
    assert obs["observation"][2] == heading and np.array_equal(obs["achieved_goal"], [0.0, 0.0])
    assert info["cell"] == 1 and info["goal_cell"] == 5
    obs = env.set_goal(goal=(3.0, 1.0))
    assert np.array_equal(obs["desired_goal"], [3.0, 1.0])
    assert env.reset(seed=1)[0]["observation"][2] == first_heading


def test_velocity_observations_and_turn_scale() -> None:
    actions = np.tile([0.5, 1.0], (3, 1))
    zero = PointMazeVectorEnv(3)
    zero.reset(seed=0)
    assert np.all(zero.step(actions)[0]["observation"][:, 3:] == 0.0)
    delta = PointMazeVectorEnv(3, velocity_obs="delta", turn_scale=0.25)
    o0, _ = delta.reset(seed=0)
    o1 = delta.step(actions)[0]
    np.testing.assert_allclose(
        o1["observation"][:, 3:5] * TIMESTEP, o1["achieved_goal"] - o0["achieved_goal"]
    )
    np.testing.assert_allclose(o1["observation"][:, 5] * TIMESTEP, 0.25)
    physics = PointMazeVectorEnv(3, backend="mujoco", velocity_obs="physics")
    physics.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(50):
        obs = physics.step(rng.uniform(-1, 1, size=(3, 2)))[0]
    assert np.any(obs["observation"][:, 3:] != 0.0)


def test_errors_name_the_allowed_values() -> None:
    with pytest.raises(ValueError, match="unknown maze 'maze9'; expected one of corridor, four-rooms"):
        PointMazeEnv(maze="maze9")
    with pytest.raises(ValueError, match="unknown backend 'mjx'; expected one of numpy, mujoco"):
        gym.make("hme/PointMaze-v0", backend="mjx")
    with pytest.raises(ValueError, match="unknown velocity_obs 'raw'; expected one of zero, delta, physics"):
        PointMazeVectorEnv(2, velocity_obs="raw")
    with pytest.raises(ValueError, match="needs backend='mujoco'"):
        PointMazeEnv(velocity_obs="physics")
    with pytest.raises(ValueError, match="turn_scale must be a positive number"):
        PointMazeEnv(turn_scale=0.0)
    with pytest.raises(ValueError, match="num_envs must be a positive integer"):
        PointMazeVectorEnv(0)
    env = PointMazeVectorEnv(3)
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="first reset must reset every env"):
        env.reset(options={"reset_mask": np.array([True, False, False])})
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions must have shape \(3, 2\), got \(2,\)"):
        env.step(np.zeros(2))
    with pytest.raises(ValueError, match=r"bool array of shape \(3,\)"):
        env.reset(options={"reset_mask": np.array([1, 0, 1])})
    with pytest.raises(ValueError, match=r"goals must have shape \(3, 2\) or \(1, 2\)"):
        env.reset(options={"reset_mask": np.array([True, False, False]), "goals": np.zeros((2, 2))})
    with pytest.raises(ValueError, match=r"either goals .* or goal_cells"):
        env.reset(options={"goals": np.zeros((3, 2)), "goal_cells": np.ones(3, dtype=int)})
    with pytest.raises(ValueError, match="unknown reset options \\['goal'\\]"):
        env.reset(options={"goal": (0.0, 0.0)})
    with pytest.raises(ValueError, match=r"cell ids must be integers in 1\.\.40"):
        env.set_goal_cells(np.array([0, 1, 41]))
    with pytest.raises(ValueError, match="give exactly one of goal"):
        PointMazeEnv().set_goal()
