"""The canonical configuration layout and the vectorised predicates."""

import itertools

import numpy as np
import pytest

from hme.semantics.layout import (
    configuration_dim,
    configurations_from_positions,
    incremental_reward,
    layout,
    n_blocks_from_dim,
)


@pytest.mark.parametrize(("n", "dim"), [(2, 5), (3, 12), (4, 22), (5, 35)])
def test_dimension(n, dim):
    assert configuration_dim(n) == dim
    assert n_blocks_from_dim(dim) == n


def test_five_block_indices_match_the_authors_layout():
    lay = layout(5)
    assert lay.close_pairs[:4] == ((0, 1), (0, 2), (0, 3), (0, 4))
    assert lay.close_index(4, 3) == 9
    assert lay.above_index(0, 1) == 10
    assert lay.above_index(1, 0) == 14
    assert lay.above_index(4, 3) == 29
    assert lay.on_table_index(0) == 30
    # each block owns 4 close, 8 above and 1 on_table entries
    assert (lay.object_masks.sum(axis=1) == 13).all()


@pytest.mark.parametrize("bad", [1, 6, 2.0, "3", True])
def test_bad_block_counts_are_named(bad):
    with pytest.raises(ValueError, match="n_blocks"):
        layout(bad)


def test_predicates_on_a_stack_and_at_thresholds():
    table_z = 0.425
    pos = np.array(
        [
            [1.30, 0.75, table_z],
            [1.30, 0.75, table_z + 0.05],  # on block 0
            [1.30 + 0.0899, 0.75, table_z],  # just close to 0
            [1.60, 0.90, table_z],
            [1.60 + 0.0501, 0.90, table_z + 0.05],  # horizontally just too far to be above 3
        ]
    )
    cfg = configurations_from_positions(pos)
    lay = layout(5)
    assert cfg.dtype == np.int8 and cfg.shape == (35,)
    assert cfg[lay.above_index(1, 0)] == 1 and cfg[lay.above_index(0, 1)] == -1
    assert cfg[lay.close_index(0, 1)] == 1
    assert cfg[lay.close_index(0, 2)] == 1
    assert cfg[lay.above_index(4, 3)] == -1
    assert cfg[lay.on_table_index(1)] == -1 and cfg[lay.on_table_index(0)] == 1


def test_predicates_match_the_definition_on_random_batches():
    rng = np.random.default_rng(0)
    pos = rng.uniform([1.2, 0.6, 0.42], [1.4, 0.9, 0.55], size=(64, 4, 3))
    cfg = configurations_from_positions(pos)
    lay = layout(4)
    for b in range(64):
        p = pos[b]
        expected = [np.linalg.norm(p[i] - p[j]) < 0.09 for i, j in itertools.combinations(range(4), 2)]
        expected += [
            np.linalg.norm(p[i, :2] - p[j, :2]) < 0.05 and 0.03 < p[i, 2] - p[j, 2] < 0.06
            for i, j in itertools.permutations(range(4), 2)
        ]
        expected += [p[i, 2] <= 0.426 for i in range(4)]
        assert (cfg[b] == np.where(expected, 1, -1)).all()
    assert cfg.shape == (64, lay.dim)


def test_incremental_reward_counts_satisfied_blocks():
    lay = layout(3)
    goal = -np.ones(lay.dim, dtype=np.int8)
    achieved = goal.copy()
    assert incremental_reward(achieved, goal) == 3
    achieved[lay.close_index(0, 1)] = 1  # breaks blocks 0 and 1
    assert incremental_reward(achieved, goal) == 1
    batch = np.stack([goal, achieved])
    np.testing.assert_array_equal(incremental_reward(batch, goal), [3, 1])
    with pytest.raises(ValueError):
        incremental_reward(goal[:-1], goal)
