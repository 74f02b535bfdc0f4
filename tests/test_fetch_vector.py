"""The batched Fetch Manipulate env: make_vec, equality with single envs, mujoco.batch, resets, errors."""

from __future__ import annotations

import gymnasium
import mujoco
import mujoco.batch
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import hme  # noqa: F401  (registers the env ids)
from hme.envs.fetch_core import ACTION_SCALE, GRIPPER_ROTATION
from hme.envs.fetch_manipulate import FetchManipulateEnv
from hme.envs.fetch_scene import STATE_SPEC, compile_scene
from hme.envs.vector import FetchManipulateVectorEnv


def test_make_vec_uses_the_batched_env() -> None:
    env = gymnasium.make_vec(
        "hme/FetchManipulate-v0",
        num_envs=4,
        vectorization_mode="vector_entry_point",
        n_blocks=3,
        num_threads=2,
    )
    assert isinstance(env, FetchManipulateVectorEnv)
    assert env.metadata["autoreset_mode"] is AutoresetMode.DISABLED
    assert env.num_threads == 2 and env.batch.nthread == 2 and env.max_episode_steps == 200
    obs, info = env.reset(seed=0)
    assert obs["observation"].shape == (4, 55) and obs["achieved_goal"].shape == (4, 12)
    assert env.observation_space.contains(obs)
    assert env.single_action_space.shape == (4,) and env.action_space.shape == (4, 4)
    obs, rewards, terminations, truncations, info = env.step(env.action_space.sample())
    assert rewards.shape == (4,) and rewards.dtype == np.float32
    assert terminations.shape == truncations.shape == info["is_success"].shape == (4,)
    env.close()


def test_vector_env_equals_single_envs_bit_for_bit() -> None:
    """Same seeds, actions, partial resets and goal changes: identical observations and rewards."""
    k, n = 3, 3
    vec = FetchManipulateVectorEnv(k, n_blocks=n, num_threads=2)
    singles = [FetchManipulateEnv(n_blocks=n) for _ in range(k)]
    rng = np.random.default_rng(0)
    vec_obs, _ = vec.reset(seed=40)
    single_obs = [env.reset(seed=40 + i)[0] for i, env in enumerate(singles)]

    def check(vec_obs: dict, single_obs: list[dict]) -> None:
        for key, batched in vec_obs.items():
            np.testing.assert_array_equal(batched, np.stack([o[key] for o in single_obs]), err_msg=key)

    check(vec_obs, single_obs)
    for t in range(30):
        actions = rng.uniform(-1.3, 1.3, (k, 4)).astype(np.float32)  # some out of range: both clip
        vec_obs, rewards, _, _, info = vec.step(actions)
        steps = [env.step(actions[i]) for i, env in enumerate(singles)]
        check(vec_obs, [s[0] for s in steps])
        np.testing.assert_array_equal(rewards, [s[1] for s in steps])
        np.testing.assert_array_equal(info["is_success"], [s[4]["is_success"] for s in steps])
        if t == 10:  # reset world 1 only, with a goal
            goal = rng.choice([-1.0, 1.0], size=12)
            vec_obs, _ = vec.reset(
                seed=[5, 6, 7], options={"reset_mask": np.array([False, True, False]), "goals": goal[None]}
            )
            single_obs = [steps[0][0], singles[1].reset(seed=6, options={"goal": goal})[0], steps[2][0]]
            check(vec_obs, single_obs)
        if t == 20:  # new goals everywhere, no reset
            goals = rng.choice([-1.0, 1.0], size=(k, 12))
            vec_obs = vec.set_goals(goals)
            check(vec_obs, [env.set_goal(goals[i]) for i, env in enumerate(singles)])


def test_thread_count_does_not_change_results() -> None:
    actions = np.random.default_rng(1).uniform(-1, 1, (20, 6, 4))
    finals = []
    for threads in (1, 2):
        env = FetchManipulateVectorEnv(6, n_blocks=2, num_threads=threads)
        env.reset(seed=3)
        for a in actions:
            env.step(a)
        finals.append(np.array(env.batch.state))
    np.testing.assert_array_equal(finals[0], finals[1])


def test_mujoco_batch_is_bit_identical_to_a_plain_loop() -> None:
    """mujoco.batch.Batch stepping (2 threads) == one MjData per world with mj_step(nstep=20)."""
    scene = compile_scene(5)
    model, k = scene.model, 4
    batch = mujoco.batch.Batch(model, k, 2)
    batch.state[:] = scene.initial_state
    xpos = batch.bind("xpos")  # bound before the first call: derived fields fill in after each call
    datas = [mujoco.MjData(model) for _ in range(k)]
    for d in datas:
        mujoco.mj_setState(model, d, scene.initial_state, STATE_SPEC)
    rng = np.random.default_rng(0)
    body = scene.ids.gripper_body
    for _ in range(15):
        actions = rng.uniform(-1, 1, (k, 4))
        mocap = scene.initial_grip_pos + ACTION_SCALE * actions[:, :3]
        batch.mocap_pos[:, 0] = mocap
        batch.mocap_quat[:, 0] = GRIPPER_ROTATION
        batch.ctrl[:] = actions[:, 3:4] * 0.1 + 0.1
        for i, d in enumerate(datas):
            d.mocap_pos[0] = mocap[i]
            d.mocap_quat[0] = GRIPPER_ROTATION
            d.ctrl[:] = actions[i, 3] * 0.1 + 0.1
        batch.step(nstep=20)
        for d in datas:
            mujoco.mj_step(model, d, nstep=20)
        rows = np.empty_like(batch.state)
        for i, d in enumerate(datas):
            mujoco.mj_getState(model, d, rows[i], STATE_SPEC)
        np.testing.assert_array_equal(batch.state, rows)
        np.testing.assert_array_equal(xpos[:, body], [d.xpos[body] for d in datas])


def test_partial_reset_touches_only_masked_worlds() -> None:
    env = FetchManipulateVectorEnv(3, n_blocks=2, num_threads=1, max_episode_steps=4)
    env.reset(seed=0, options={"goals": np.ones((3, 5))})
    for _ in range(4):
        obs, _, _, truncations, _ = env.step(np.ones((3, 4)))
    np.testing.assert_array_equal(truncations, [True, True, True])
    before = np.array(env.batch.state)
    mask = np.array([True, False, False])
    goals = -np.ones((1, 5))
    goals[0, 0] = 1.0
    obs, _ = env.reset(seed=9, options={"reset_mask": mask, "goals": goals})
    after = np.array(env.batch.state)
    np.testing.assert_array_equal(after[1:], before[1:])
    assert not np.array_equal(after[0], before[0])
    np.testing.assert_array_equal(env.goals, [goals[0], np.ones(5), np.ones(5)])
    np.testing.assert_array_equal(env.elapsed_steps, [0, 4, 4])
    single, _ = FetchManipulateEnv(n_blocks=2).reset(seed=9)  # world 0 reseeded with seed + 0
    np.testing.assert_array_equal(obs["observation"][0], single["observation"])
    _, _, _, truncations, _ = env.step(np.zeros((3, 4)))
    np.testing.assert_array_equal(truncations, [False, True, True])
    obs = env.set_goals(np.ones((2, 5)), mask=np.array([False, True, True]))
    np.testing.assert_array_equal(obs["desired_goal"], [goals[0], np.ones(5), np.ones(5)])


def test_vector_errors() -> None:
    env = FetchManipulateVectorEnv(2, n_blocks=2, num_threads=1)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2, 4\)"):
        env.step(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step(np.array([[0.0, 0.0, 0.0, 0.0], [np.nan, 0.0, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="reset_mask"):
        env.reset(options={"reset_mask": np.array([1, 0])})
    with pytest.raises(ValueError, match="reset option"):
        env.reset(options={"goal": np.ones(5)})
    with pytest.raises(ValueError, match="2 ints"):
        env.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match="goals must have shape"):
        env.set_goals(np.ones((3, 5)))
    with pytest.raises(ValueError, match="-1 or"):
        env.set_goals(np.zeros((2, 5)))
    with pytest.raises(ValueError, match="num_envs"):
        FetchManipulateVectorEnv(0, n_blocks=2)
    with pytest.raises(ValueError, match="num_threads"):
        FetchManipulateVectorEnv(2, n_blocks=2, num_threads=0)
    with pytest.raises(ValueError, match="n_blocks"):
        FetchManipulateVectorEnv(2, n_blocks=6)
    with pytest.raises(ValueError, match="threads"):
        FetchManipulateVectorEnv(2, n_blocks=2, threads=2)
