"""benchmarks/probe_building.py: the goals it probes, on real physics. Each start type's goal is its class
with the right block on top; the held block of a held-over start and the free block of a stack start are
the ones the goal moves; bad arguments are refused."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import probe_building
from hme.envs.vector import FetchManipulateVectorEnv
from hme.goals.evaluation import CLASS_NAMES, classify_codes
from hme.semantics.configuration import pack_configurations
from hme.semantics.layout import ON_TABLE_Z


@pytest.fixture
def env() -> Iterator[FetchManipulateVectorEnv]:
    vector = FetchManipulateVectorEnv(8, n_blocks=3, num_threads=1, on_table_z=ON_TABLE_Z)
    yield vector
    vector.close()


@pytest.mark.parametrize("start", ["stack_held", "pair_held", "stack"])
def test_each_start_types_goal_is_its_class_with_the_moved_block_on_top(
    env: FetchManipulateVectorEnv, start: str
) -> None:
    placed, goals, moved, target = probe_building.held_over_goals(env, start, 3, ON_TABLE_Z)
    class_name = probe_building.BUILDS[start][0]
    assert placed.any() and (moved[placed] >= 0).all()
    classes = classify_codes(pack_configurations(goals[placed], check=False), 3)
    assert (classes == CLASS_NAMES.index(class_name)).all()
    lay = env.layout
    for k in np.flatnonzero(placed):
        others = [b for b in range(3) if b != moved[k]]
        assert any(goals[k, lay.above_index(int(moved[k]), b)] == 1 for b in others)
        assert target[k, 2] > ON_TABLE_Z + 0.04  # a block's height above resting: on the others


def test_a_stack_starts_moved_block_is_the_free_one_and_not_held(env: FetchManipulateVectorEnv) -> None:
    placed, goals, moved, _ = probe_building.held_over_goals(env, "stack", 4, ON_TABLE_Z)
    obs = env.set_goals(goals)
    achieved = obs["achieved_goal"]
    lay = env.layout
    for k in np.flatnonzero(placed):
        assert achieved[k, lay.on_table_index(int(moved[k]))] == 1  # on the table at the start
        assert all(achieved[k, lay.above_index(int(moved[k]), b)] == -1 for b in range(3) if b != moved[k])


def test_planned_lengths_count_the_stepping_stones_of_the_training_planner() -> None:
    """With no edge the planner makes one direct attempt (1 sub-goal); with the graph's only route going
    through a stepping stone, every path has 2 (the stone, then the goal)."""
    from hme.agent.semantic_graph import SemanticGraph
    from hme.fetch.episodes import PlannerSettings

    configs = -np.ones((3, 9), dtype=np.int8)  # three 3-block configurations: start, stone, goal
    configs[1, 0] = 1
    configs[2, [0, 1]] = 1
    start, stone, goal = pack_configurations(configs, check=False).tolist()
    settings = PlannerSettings("graph", 0.5, 5, 10)
    empty = SemanticGraph()
    assert probe_building.planned_lengths(empty, settings, configs[:1], configs[2:], 8, 0) == {1: 1.0}
    graph = SemanticGraph()
    graph.update_from_rollouts([start, stone], [stone, goal], [stone, goal], [True, True])
    assert probe_building.planned_lengths(graph, settings, configs[:1], configs[2:], 8, 0) == {2: 1.0}
    direct = PlannerSettings("direct", 0.5, 5, 10)
    assert probe_building.planned_lengths(graph, direct, configs[:1], configs[2:], 8, 0) == {1: 1.0}


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--rollouts", "0"], "--rollouts must be at least 1, got 0"),
        (["--paths", "-1"], "--paths must be 0 (none) or more, got -1"),
        (["--under-gap", "0.02"], "--under-gap 0.02 needs --under"),
        (["--released", "3"], "--released 3 needs --under"),
    ],
)
def test_bad_arguments_are_refused(argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        probe_building.main(["some_run", *argv])
    assert message in capsys.readouterr().err
