"""The scripted expert builds stacks and pyramids in the real physics; plans; the ``hme render`` command."""

from __future__ import annotations

import imageio.v3 as iio
import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from hme.cli import env_commands
from hme.envs.fetch_manipulate import FetchManipulateEnv
from hme.envs.scripted import (
    MoveKind,
    Phase,
    ScriptedExpert,
    expected_relations,
    pad_plans,
    pyramid_moves,
    run_scripted_episode,
    stack_moves,
    structure_built,
    task_moves,
)
from hme.envs.vector import FetchManipulateVectorEnv
from hme.semantics.layout import layout

TASKS = ("stack2", "stack3", "pyramid3")


def render_app() -> typer.Typer:
    """``hme render`` alone on an app (a callback keeps Typer from treating it as the only command)."""
    local = typer.Typer()
    local.callback()(lambda: None)
    local.command("render")(env_commands.render)
    return local


def test_expert_builds_stacks_and_a_pyramid_with_five_blocks() -> None:
    """2-stack, 3-stack and 3-pyramid, each in its own world, stable for 10 more steps."""
    plans = [task_moves(task, 5) for task in TASKS]
    env = FetchManipulateVectorEnv(len(TASKS), n_blocks=5, num_threads=2)
    obs, _ = env.reset(seed=11)
    expert = ScriptedExpert(5, pad_plans(plans), num_envs=len(TASKS), center_xy=env.initial_gripper_xpos[:2])
    carried_fingers = []
    for _ in range(400):
        obs, *_ = env.step(expert.act(obs["observation"]))
        carrying = expert.phase == Phase.CARRY
        carried_fingers.extend(obs["observation"][carrying, 3:5].ravel())
        if expert.done.all():
            break
    assert expert.done.all(), f"unfinished: phases {expert.phase}, moves {expert.move}"
    built = obs["achieved_goal"].copy()
    for _ in range(10):
        obs, *_ = env.step(np.zeros((len(TASKS), 4), dtype=np.float32))
        np.testing.assert_array_equal(obs["achieved_goal"], built)  # stable
    for k, plan in enumerate(plans):
        assert structure_built(built[k], plan, 5), TASKS[k]

    lay = layout(5)
    stack2, stack3, pyramid = built
    assert stack2[lay.above_index(1, 0)] == 1 and stack2[lay.close_index(0, 1)] == 1
    assert stack2[lay.on_table_index(1)] == -1 and (stack2[lay.above_slice] == 1).sum() == 1
    assert stack3[lay.above_index(1, 0)] == stack3[lay.above_index(2, 1)] == 1
    assert stack3[lay.close_index(0, 1)] == stack3[lay.close_index(1, 2)] == 1
    assert stack3[lay.close_index(0, 2)] == -1  # ~0.1 apart: a stack is only close between neighbours
    assert pyramid[lay.above_index(2, 0)] == pyramid[lay.above_index(2, 1)] == 1
    assert (
        pyramid[lay.close_index(0, 1)]
        == pyramid[lay.close_index(0, 2)]
        == pyramid[lay.close_index(1, 2)]
        == 1
    )
    assert list(pyramid[lay.on_table_slice][:3]) == [1, 1, -1]
    # the fingers close on a 5 cm block at the authors' _grasp value (0.0240)
    np.testing.assert_allclose(np.median(carried_fingers), 0.024, atol=0.001)


def test_run_scripted_episode_single_env_stack() -> None:
    env = FetchManipulateEnv(n_blocks=2)
    frames = []
    episode = run_scripted_episode(
        env, stack_moves([1, 0]), seed=4, on_step=lambda e: frames.append(e.data.time)
    )
    assert episode.finished and episode.built and episode.stable
    assert len(frames) == episode.steps + 1 + 10  # after the reset, every step and every hold step
    lay = layout(2)
    assert episode.configuration[lay.above_index(0, 1)] == 1


def test_expected_relations_and_structure_check() -> None:
    lay = layout(3)
    above, on_table = expected_relations(pyramid_moves(0, 1, 2), 3)
    assert [lay.above_pairs[i] for i in np.flatnonzero(above > 0)] == [(2, 0), (2, 1)]
    np.testing.assert_array_equal(on_table, [1, 1, -1])
    config = -np.ones(lay.dim)
    config[lay.on_table_slice] = on_table
    config[lay.above_slice] = above
    assert structure_built(config, pyramid_moves(0, 1, 2), 3)
    config[lay.above_index(0, 1)] = 1
    assert not structure_built(config, pyramid_moves(0, 1, 2), 3)
    assert stack_moves([2, 0, 1])[0] == (2, MoveKind.CLEAR, -1, -1)
    assert stack_moves([2, 0, 1])[1:] == [(0, MoveKind.ON, 2, -1), (1, MoveKind.ON, 0, -1)]


def test_plan_errors() -> None:
    with pytest.raises(ValueError, match="unknown task"):
        task_moves("tower", 5)
    with pytest.raises(ValueError, match="needs 5 blocks"):
        task_moves("stack5", 3)
    with pytest.raises(ValueError, match="distinct"):
        stack_moves([1, 1])
    with pytest.raises(ValueError, match=r"outside 0\.\.1"):
        ScriptedExpert(2, [(0, MoveKind.ON, 2, -1)])
    with pytest.raises(ValueError, match="padding"):
        ScriptedExpert(2, [[(-1, 0, 0, -1), (0, MoveKind.ON, 1, -1)]])
    with pytest.raises(ValueError, match="observation must be"):
        ScriptedExpert(2, stack_moves([0, 1])).act(np.zeros(55))


def test_hme_render_writes_a_video(tmp_path) -> None:
    out = tmp_path / "stack.mp4"
    app = render_app()
    result = CliRunner().invoke(
        app,
        ["render", "--out", str(out), "--n-blocks", "2", "--task", "stack2", "--size", "48", "--seed", "1"],
    )
    assert result.exit_code == 0, result.output
    assert f"wrote {out}" in result.output and ": built in" in result.output
    frames = iio.imread(out, index=None)
    assert frames.shape[1:] == (48, 48, 3) and frames.shape[0] > 20
    bad = CliRunner().invoke(
        app, ["render", "--out", str(tmp_path / "x.gif"), "--task", "stack5", "--n-blocks", "2"]
    )
    assert bad.exit_code != 0 and "needs 5 blocks" in bad.output
