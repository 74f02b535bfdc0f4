"""The perceived ``on_table`` threshold (``trainer.perceived_on_table_z``): what the agent's worlds call on
the table, while evaluation judges with the authors' 0.426 m."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fetch_settings import SMALL_FETCH
from hme.agent.semantic_graph import SemanticGraph
from hme.config.presets import resolve
from hme.config.run import ConfigError
from hme.envs.fetch_scene import BLOCK_REST_Z
from hme.envs.vector import FetchManipulateVectorEnv
from hme.fetch.episodes import Profile
from hme.fetch.evaluation import EvalSettings, Evaluator
from hme.semantics.configuration import pack_configurations
from hme.semantics.layout import ON_TABLE_Z, check_on_table_z, configurations_from_positions, layout
from hme.train.run_dir import read_metrics
from hme.train.runner import run

RAISED = 0.01
"""A block 1 cm above rest (centre 0.435 m): off the table for the authors' threshold, on it for 0.445."""
PERCEIVED = BLOCK_REST_Z + 0.02


def _positions(z0: float) -> np.ndarray:
    """Two blocks 20 cm apart, block 0 at height ``z0``."""
    return np.array([[1.3, 0.6, z0], [1.3, 0.8, BLOCK_REST_Z]])


def test_threshold_decides_on_table_and_a_stacked_block_stays_off() -> None:
    lay = layout(2)
    raised = _positions(BLOCK_REST_Z + RAISED)
    assert configurations_from_positions(raised)[lay.on_table_slice].tolist() == [-1, 1]
    assert configurations_from_positions(raised, PERCEIVED)[lay.on_table_slice].tolist() == [1, 1]
    stacked = np.array([[1.3, 0.8, BLOCK_REST_Z + 0.05], [1.3, 0.8, BLOCK_REST_Z]])
    for threshold in (ON_TABLE_Z, PERCEIVED, 0.465):
        config = configurations_from_positions(stacked, threshold)
        assert config[lay.on_table_slice].tolist() == [-1, 1]
        assert config[lay.above_slice].tolist() == [1, -1]
    assert np.array_equal(
        configurations_from_positions(raised, ON_TABLE_Z), configurations_from_positions(raised)
    )


@pytest.mark.parametrize("bad", [0.42, 0.425, 0.47, "high", True])
def test_thresholds_outside_the_range_are_refused(bad: Any) -> None:
    named = repr(bad) if isinstance(bad, str | bool) else str(bad)
    with pytest.raises(ValueError, match=f"on_table_z must be .*got {named}"):
        check_on_table_z(bad)
    with pytest.raises(ValueError, match=f"on_table_z must be .*got {named}"):
        FetchManipulateVectorEnv(1, n_blocks=2, num_threads=1, on_table_z=bad)
    with pytest.raises(ConfigError, match="perceived_on_table_z"):
        resolve("individual", "tiny", [f"trainer.perceived_on_table_z={bad}"])


class ShimmedEnv(FetchManipulateVectorEnv):
    """Block 0 held 1 cm above rest after every step (as if on a 1 cm shim), so its centre is at 0.435 m."""

    def step(self, actions: np.ndarray) -> Any:
        super().step(actions)
        ids = self._ids
        self._world.qpos[:, ids.block_qpos[0, 2]] = BLOCK_REST_Z + RAISED
        self._world.qvel[:, ids.block_dof[0]] = 0.0
        self.batch.forward()
        obs = self._observation()
        rewards = self.compute_reward(obs["achieved_goal"], obs["desired_goal"], None)
        none = np.zeros(self.num_envs, dtype=bool)
        return obs, rewards, none, none, self._infos(obs)


def _still(obs: np.ndarray, achieved: np.ndarray, goal: np.ndarray) -> np.ndarray:
    return np.zeros((obs.shape[0], 4), dtype=np.float32)


def test_the_world_perceives_with_its_threshold() -> None:
    authors = ShimmedEnv(3, n_blocks=2, num_threads=1)
    perceiving = ShimmedEnv(3, n_blocks=2, num_threads=1, on_table_z=PERCEIVED)
    try:
        lay = layout(2)
        for env in (authors, perceiving):
            env.reset(seed=5)
        seen = [env.step(np.zeros((3, 4)))[0] for env in (authors, perceiving)]
        assert np.array_equal(seen[0]["observation"], seen[1]["observation"])
        assert (seen[0]["achieved_goal"][:, lay.on_table_index(0)] == -1).all()
        assert (seen[1]["achieved_goal"][:, lay.on_table_index(0)] == 1).all()
    finally:
        authors.close()
        perceiving.close()


@pytest.mark.parametrize("protocol", ["planner", "direct"])
def test_evaluation_judges_with_the_authors_threshold(protocol: str) -> None:
    """The agent perceives block 0 (1 cm up) on the table, so it has reached the goal 'both on the table,
    apart'; judged with 0.426 it has not. Without a judge threshold success is the perceived one."""
    lay = layout(2)
    goal = -np.ones((4, lay.dim), dtype=np.int8)
    goal[:, lay.on_table_slice] = 1  # far apart (the resets put them at least 7 cm apart, rarely close)

    def make(k: int) -> FetchManipulateVectorEnv:
        return ShimmedEnv(k, n_blocks=2, num_threads=1, on_table_z=PERCEIVED)

    results = {}
    for judge in (None, ON_TABLE_Z):
        evaluator = Evaluator(2, EvalSettings(protocol, 1, 5, 5, 3, 2, 256, 0, judge), make)
        try:
            success, starts, final = evaluator.pursue(
                goal, _still, SemanticGraph(), np.random.default_rng(0), Profile()
            )
        finally:
            evaluator.close()
        results[judge] = (success, starts, final)
    perceived, judged = results[None], results[ON_TABLE_Z]
    apart = perceived[1] == pack_configurations(goal, check=False)  # starts with the blocks apart
    assert apart.sum() >= 2
    assert perceived[0][apart].all()
    assert not judged[0].any()
    off = goal.copy()
    off[:, lay.on_table_index(0)] = -1
    assert (judged[2][apart] == pack_configurations(off, check=False)[apart]).all()


def test_trainer_perceives_with_the_option_and_evaluates_with_the_authors(tmp_path: Path) -> None:
    from hme.api import load_run

    for name, extra, perceives, judges in (
        ("set", [f"trainer.perceived_on_table_z={PERCEIVED}"], PERCEIVED, ON_TABLE_Z),
        ("default", [], ON_TABLE_Z, None),
    ):
        config = resolve("individual", "tiny", [*SMALL_FETCH, *extra], seed=3, epochs=1)
        result = run(config, tmp_path / name, progress=False)
        assert result.finished
        assert [row["epoch"] for row in read_metrics(result.paths.metrics)] == [0, 1]
        with load_run(tmp_path / name) as loaded:
            trainer: Any = loaded.trainer
            assert trainer.env.on_table_z == perceives
            assert trainer.evaluator.env(2).on_table_z == perceives
            assert trainer.evaluator.settings.judge_on_table_z == judges
