"""Fetch Manipulate on mujoco 4: scene, observation, predicates, rewards, determinism, errors, rendering."""

from __future__ import annotations

import itertools
import warnings

import gymnasium
import imageio.v3 as iio
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import hme  # noqa: F401  (registers the env ids)
from hme.envs.fetch_manipulate import FetchManipulateEnv
from hme.envs.fetch_scene import UNLIMITED_JOINTS
from hme.envs.render import write_png, write_video
from hme.semantics.layout import layout

ENV_ID = "hme/FetchManipulate-v0"


def reference_configuration(pos: np.ndarray) -> np.ndarray:
    """The configuration by its definition (docs/authors_code.md §1.5), one pair at a time."""
    n = len(pos)
    close = [
        1.0 if np.linalg.norm(pos[i] - pos[j]) < 0.09 else -1.0
        for i, j in itertools.combinations(range(n), 2)
    ]
    above = [
        1.0
        if np.linalg.norm(pos[i, :2] - pos[j, :2]) < 0.05 and 0.03 < pos[i, 2] - pos[j, 2] < 0.06
        else -1.0
        for i, j in itertools.permutations(range(n), 2)
    ]
    on_table = [1.0 if p[2] <= 0.426 else -1.0 for p in pos]
    return np.array(close + above + on_table, dtype=np.float32)


def place(env: FetchManipulateEnv, positions: np.ndarray) -> dict[str, np.ndarray]:
    """Put the block centres at ``positions`` (identity orientation) and return the fresh observation."""
    ids = env._ids
    for i, p in enumerate(positions):
        env.data.qpos[ids.block_qpos[i]] = [*p, 1.0, 0.0, 0.0, 0.0]
    mujoco.mj_forward(env.model, env.data)
    return env.set_goal(env.goal)


@pytest.fixture(scope="module")
def env5() -> FetchManipulateEnv:
    env = FetchManipulateEnv(n_blocks=5)
    yield env
    env.close()


# --- scene and registration ---------------------------------------------------------------------


@pytest.mark.parametrize("n_blocks", [2, 3, 4, 5])
def test_make_registers_every_block_count(n_blocks: int) -> None:
    env = gymnasium.make(ENV_ID, n_blocks=n_blocks)
    assert env.spec.max_episode_steps == 200
    obs, info = env.reset(seed=0)
    dim = n_blocks * (n_blocks - 1) // 2 + n_blocks * (n_blocks - 1) + n_blocks
    assert obs["observation"].shape == (10 + 15 * n_blocks,)
    assert obs["achieved_goal"].shape == obs["desired_goal"].shape == (dim,)
    assert all(v.dtype == np.float32 for v in obs.values())
    assert env.action_space.shape == (4,)
    unwrapped = env.unwrapped
    assert isinstance(unwrapped.model, mujoco.MjModel) and isinstance(unwrapped.data, mujoco.MjData)
    assert unwrapped.n_substeps == 20 and unwrapped.model.opt.timestep == 0.002
    assert info == {"is_success": False}
    env.close()


def test_default_is_five_blocks_and_35_predicates() -> None:
    env = gymnasium.make(ENV_ID)
    obs, _ = env.reset(seed=1)
    assert obs["observation"].shape == (85,) and obs["achieved_goal"].shape == (35,)


def test_scene_matches_the_authors_model(env5: FetchManipulateEnv) -> None:
    m = env5.model
    assert (m.nq, m.nv, m.nu, m.nmocap, m.neq, m.ngeom) == (50, 45, 2, 1, 1, 28)
    table = m.body("table0")
    np.testing.assert_allclose(table.pos, [1.3, 0.75, 0.2])
    np.testing.assert_allclose(m.geom_size[table.geomadr[0]], [0.25, 0.35, 0.2])
    for i in range(5):
        geom = m.geom(f"object{i}")
        np.testing.assert_allclose(geom.size, [0.025] * 3)
        assert m.body(f"object{i}").mass[0] == pytest.approx(2.0)
        assert geom.condim[0] == 3
        joint = m.joint(f"object{i}:joint")
        assert joint.type[0] == mujoco.mjtJoint.mjJNT_FREE
        np.testing.assert_allclose(m.dof_damping[joint.dofadr[0] : joint.dofadr[0] + 6], 0.01)
    np.testing.assert_allclose(m.actuator_gainprm[:, 0], 30000.0)
    np.testing.assert_allclose(m.actuator_ctrlrange, [[0.0, 0.2], [0.0, 0.2]])
    np.testing.assert_array_equal(m.eq_data[0, 3:10], [0, 0, 0, 1, 0, 0, 0])
    assert int(m.eq_type[0]) == mujoco.mjtEq.mjEQ_WELD
    for name in UNLIMITED_JOINTS:
        assert not m.joint(name).limited[0], name
    assert m.joint("robot0:r_gripper_finger_joint").limited[0]


def test_setup_puts_the_grip_where_gym_fetch_has_it(env5: FetchManipulateEnv) -> None:
    env5.reset(seed=0)
    np.testing.assert_allclose(env5.data.site_xpos[env5._ids.grip_site], [1.3419, 0.7491, 0.5347], atol=5e-4)
    np.testing.assert_allclose(env5.initial_gripper_xpos, [1.3419, 0.7491, 0.5347], atol=5e-4)


def test_unlimited_torso_stays_put(env5: FetchManipulateEnv) -> None:
    """Limited (mujoco >= 3 default), the torso would creep ~1.3 cm per 100 steps from below its range."""
    env5.reset(seed=0)
    torso = env5.model.joint("robot0:torso_lift_joint").qposadr[0]
    for _ in range(100):
        env5.step(np.zeros(4, dtype=np.float32))
    assert abs(env5.data.qpos[torso]) < 1e-3


# --- reset ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(6))
def test_reset_places_blocks_coplanar_apart_around_the_gripper(env5: FetchManipulateEnv, seed: int) -> None:
    obs, _ = env5.reset(seed=seed)
    pos = obs["observation"][10:].reshape(5, 15)[:, :3].astype(np.float64)
    np.testing.assert_allclose(pos[:, 2], 0.425, atol=1e-6)
    assert np.all(np.abs(pos[:, :2] - env5.initial_gripper_xpos[:2]) <= 0.15 + 1e-6)
    gaps = [np.linalg.norm(pos[i, :2] - pos[j, :2]) for i, j in itertools.combinations(range(5), 2)]
    assert min(gaps) >= np.sqrt(2) * 0.05 - 1e-6
    lay = layout(5)
    assert (obs["achieved_goal"][lay.above_slice] == -1).all()
    assert (obs["achieved_goal"][lay.on_table_slice] == 1).all()
    np.testing.assert_array_equal(obs["desired_goal"], -np.ones(35))


def test_reset_goal_option_and_set_goal(env5: FetchManipulateEnv) -> None:
    goal = np.where(np.arange(35) % 3 == 0, 1.0, -1.0)
    obs, _ = env5.reset(seed=3, options={"goal": goal})
    np.testing.assert_array_equal(obs["desired_goal"], goal)
    assert obs["desired_goal"].dtype == np.float32
    obs = env5.set_goal(obs["achieved_goal"])
    np.testing.assert_array_equal(obs["desired_goal"], obs["achieved_goal"])
    _, reward, terminated, truncated, info = env5.step(np.zeros(4, dtype=np.float32))
    assert info["is_success"] and reward == 5.0 and not terminated and not truncated


# --- observation layout ---------------------------------------------------------------------------


def test_observation_layout_matches_mujoco_quantities(env5: FetchManipulateEnv) -> None:
    env5.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(15):
        obs, *_ = env5.step(rng.uniform(-1, 1, 4).astype(np.float32))
    m, d, ids = env5.model, env5.data, env5._ids
    o = obs["observation"].astype(np.float64)
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jacp, None, ids.grip_site)
    grip_vel = jacp @ d.qvel * 0.04
    np.testing.assert_allclose(o[:3], d.site_xpos[ids.grip_site], atol=1e-6)
    np.testing.assert_allclose(o[3:5], d.qpos[ids.finger_qpos], atol=1e-7)
    np.testing.assert_allclose(o[5:8], grip_vel, atol=1e-7)
    np.testing.assert_allclose(o[8:10], d.qvel[ids.finger_dof] * 0.04, atol=1e-7)
    for i, site in enumerate(ids.block_sites):
        block = o[10 + 15 * i : 25 + 15 * i]
        mujoco.mj_jacSite(m, d, jacp, jacr, site)
        mat = d.site_xmat[site].reshape(3, 3)
        np.testing.assert_allclose(block[0:3], d.site_xpos[site], atol=1e-6)
        # gym's mat2euler on a non-degenerate rotation: the block's roll, pitch, yaw
        expected_euler = [
            -np.arctan2(mat[1, 2], mat[2, 2]),
            -np.arctan2(-mat[0, 2], np.hypot(mat[2, 2], mat[1, 2])),
            -np.arctan2(mat[0, 1], mat[0, 0]),
        ]
        np.testing.assert_allclose(block[3:6], expected_euler, atol=1e-6)
        np.testing.assert_allclose(block[6:9], jacr @ d.qvel * 0.04, atol=1e-7)
        np.testing.assert_allclose(block[9:12], jacp @ d.qvel * 0.04 - grip_vel, atol=1e-7)
        np.testing.assert_allclose(block[12:15], d.site_xpos[site] - d.site_xpos[ids.grip_site], atol=1e-6)


# --- predicates -----------------------------------------------------------------------------------

BASE = np.array([1.30, 0.75, 0.425])
FAR = [np.array([1.1, 0.5, 0.425]), np.array([1.5, 1.0, 0.425]), np.array([1.1, 1.0, 0.425])]


@pytest.mark.parametrize(
    ("offset", "close", "above", "on_table_upper"),
    [
        ((0.0899, 0.0, 0.0), True, False, True),  # close just inside 0.09
        ((0.0901, 0.0, 0.0), False, False, True),  # close just outside
        ((0.0499, 0.0, 0.045), True, True, False),  # above: xy just inside 0.05
        ((0.0501, 0.0, 0.045), True, False, False),  # above: xy just outside
        ((0.0, 0.0, 0.0301), True, True, False),  # above: dz just over 0.03
        ((0.0, 0.0, 0.0299), True, False, False),  # dz just under 0.03 (still above the table limit)
        ((0.0, 0.0, 0.0599), True, True, False),  # dz just under 0.06
        ((0.0, 0.0, 0.0601), True, False, False),  # dz just over 0.06
        ((0.06, 0.0, 0.00099), True, False, True),  # z = 0.42599: still on the table
        ((0.06, 0.0, 0.0011), True, False, False),  # z = 0.4261: off the table
        ((0.03, 0.03, 0.05), True, True, False),  # diagonal: xy 0.0424 < 0.05, 3-D distance 0.0656
    ],
)
def test_predicates_on_hand_placed_blocks(
    env5: FetchManipulateEnv, offset: tuple, close: bool, above: bool, on_table_upper: bool
) -> None:
    env5.reset(seed=0)
    upper = BASE + np.asarray(offset)
    positions = np.array([BASE, upper, *FAR])
    obs = place(env5, positions)
    config = obs["achieved_goal"]
    np.testing.assert_array_equal(config, reference_configuration(positions))
    lay = layout(5)
    assert config[lay.close_index(0, 1)] == (1 if close else -1)
    assert config[lay.above_index(1, 0)] == (1 if above else -1)
    assert config[lay.above_index(0, 1)] == -1
    assert config[lay.on_table_index(1)] == (1 if on_table_upper else -1)
    assert config[lay.on_table_index(0)] == 1


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_predicates_on_random_states(env5: FetchManipulateEnv, seed: int) -> None:
    obs, _ = env5.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for t in range(60):
        action = rng.uniform(-1, 1, 4).astype(np.float32)
        action[2] = -abs(action[2]) if t % 20 < 10 else abs(action[2])  # sweep down into the blocks, then up
        obs, *_ = env5.step(action)
        positions = env5.data.site_xpos[env5._ids.block_sites]
        np.testing.assert_array_equal(obs["achieved_goal"], reference_configuration(positions))


# --- rewards --------------------------------------------------------------------------------------


def test_compute_reward_is_vectorised_and_per_object() -> None:
    env = FetchManipulateEnv(n_blocks=3)
    lay = layout(3)
    rng = np.random.default_rng(0)
    achieved = rng.choice([-1.0, 1.0], size=(7, 4, lay.dim)).astype(np.float32)
    desired = achieved.copy()
    desired[0, 0, lay.close_index(0, 1)] *= -1  # blocks 0 and 1 wrong, block 2 right
    desired[0, 1, lay.on_table_index(2)] *= -1  # block 2 wrong
    batch = env.compute_reward(achieved, desired, None)
    assert batch.shape == (7, 4) and batch.dtype == np.float32
    assert batch[0, 0] == 1.0 and batch[0, 1] == 2.0 and batch[1, 0] == 3.0
    for index in np.ndindex(7, 4):
        assert env.compute_reward(achieved[index], desired[index], None) == batch[index]
    sparse = FetchManipulateEnv(n_blocks=3, reward_type="sparse")
    np.testing.assert_array_equal(
        sparse.compute_reward(achieved, desired, None), (batch == 3).astype(np.float32)
    )


def test_step_reward_equals_compute_reward(env5: FetchManipulateEnv) -> None:
    goal = np.ones(35)
    obs, _ = env5.reset(seed=5, options={"goal": goal})
    rng = np.random.default_rng(1)
    for _ in range(10):
        obs, reward, _, _, info = env5.step(rng.uniform(-1, 1, 4).astype(np.float32))
        assert reward == env5.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
        assert info["is_success"] == bool((obs["achieved_goal"] == obs["desired_goal"]).all())


# --- determinism ----------------------------------------------------------------------------------


def test_same_seed_and_actions_give_identical_trajectories() -> None:
    actions = np.random.default_rng(2).uniform(-1, 1, (40, 4)).astype(np.float32)

    def rollout(seed: int) -> list[np.ndarray]:
        env = FetchManipulateEnv(n_blocks=4)
        obs, _ = env.reset(seed=seed)
        out = [obs["observation"]]
        for action in actions:
            obs, *_ = env.step(action)
            out.append(obs["observation"])
        return out

    first, second, other = rollout(7), rollout(7), rollout(8)
    assert all(np.array_equal(a, b) for a, b in zip(first, second, strict=True))
    assert not np.array_equal(first[0], other[0])


def test_check_env_passes() -> None:
    env = FetchManipulateEnv(n_blocks=2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any checker warning fails the test ...
        # ... but the unbounded observation Box, which gymnasium-robotics' Fetch envs share
        warnings.filterwarnings("ignore", message=".*observation space (minimum|maximum) value is .*infinity")
        check_env(env, skip_render_check=True)


# --- errors ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("n_blocks", [0, 1, 6, 2.5, "3", True])
def test_bad_n_blocks(n_blocks: object) -> None:
    with pytest.raises(ValueError, match="n_blocks"):
        gymnasium.make(ENV_ID, n_blocks=n_blocks)


def test_bad_constructor_arguments() -> None:
    with pytest.raises(ValueError, match="reward_type"):
        FetchManipulateEnv(n_blocks=2, reward_type="dense")
    with pytest.raises(ValueError, match="render_mode"):
        FetchManipulateEnv(n_blocks=2, render_mode="human")
    with pytest.raises(ValueError, match="num_blocks"):
        gymnasium.make(ENV_ID, num_blocks=3)


@pytest.mark.parametrize(
    ("action", "message"),
    [
        (np.zeros(3), r"shape \(4,\)"),
        (np.zeros((1, 4)), r"shape \(4,\)"),
        (np.array([0.0, np.nan, 0.0, 0.0]), "NaN or inf"),
        (np.array([0.0, 0.0, np.inf, 0.0]), "NaN or inf"),
        ("left", "numeric"),
    ],
)
def test_bad_actions(action: object, message: str) -> None:
    env = FetchManipulateEnv(n_blocks=2)
    env.reset(seed=0)
    before = env.data.qpos.copy()
    with pytest.raises(ValueError, match=message):
        env.step(action)
    np.testing.assert_array_equal(env.data.qpos, before)


def test_bad_goals() -> None:
    env = FetchManipulateEnv(n_blocks=2)
    with pytest.raises(ValueError, match=r"shape \(5,\)"):
        env.reset(seed=0, options={"goal": np.ones(35)})
    with pytest.raises(ValueError, match="-1 or"):
        env.set_goal(np.array([1.0, 0.0, 1.0, -1.0, 1.0]))
    with pytest.raises(ValueError, match="-1 or"):
        env.set_goal(np.array([1.0, np.nan, 1.0, -1.0, 1.0]))
    with pytest.raises(ValueError, match="reset option"):
        env.reset(seed=0, options={"goals": np.ones(5)})


# --- rendering ------------------------------------------------------------------------------------


def test_render_frames_and_videos(tmp_path) -> None:
    env = FetchManipulateEnv(n_blocks=3, render_mode="rgb_array", width=96, height=64)
    env.reset(seed=0)
    first = env.render()
    env.step(np.array([1.0, 0.0, -1.0, 1.0], dtype=np.float32))
    second = env.render()
    env.close()
    assert first.shape == (64, 96, 3) and first.dtype == np.uint8
    assert first.std() > 10 and not np.array_equal(first, second)  # a scene, and the arm moved
    with pytest.warns(UserWarning, match="render_mode=None"):
        assert FetchManipulateEnv(n_blocks=2).render() is None
    mp4 = write_video(tmp_path / "clip.mp4", [first, second, first], fps=10)
    gif = write_video(tmp_path / "clip.gif", [first, second], fps=10)
    png = write_png(tmp_path / "frame.png", first)
    assert iio.imread(mp4).shape == (3, 64, 96, 3)
    assert iio.imread(gif, index=None).shape[0] == 2
    np.testing.assert_array_equal(iio.imread(png), first)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.gif", "clip.mp4", "frame.png"]
    with pytest.raises(ValueError, match=r"\.mp4"):
        write_video(tmp_path / "clip.avi", [first])
