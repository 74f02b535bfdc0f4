"""GoalMemory: known goals, visits, internalization bookkeeping, sampling, state round trip."""

import pickle

import numpy as np
import pytest

from hme.agent.goal_memory import GoalMemory


def _goals(values: list[int], dim: int = 4) -> np.ndarray:
    """Goal arrays whose every entry is the goal's value, so a goal is recognisable from its row."""
    return np.repeat(np.asarray(values, dtype=np.int8)[:, None], dim, axis=1)


def test_add_reached_appends_new_keys_in_order_and_counts_every_visit():
    memory = GoalMemory(goal_dim=4)
    new = memory.add_reached([10, 20, 10, 30], _goals([1, 2, 1, 3]))
    assert new.tolist() == [True, True, False, True]
    assert memory.keys == [10, 20, 30]
    assert len(memory) == 3
    np.testing.assert_array_equal(memory.goals, _goals([1, 2, 3]))
    assert memory.visits.tolist() == [2, 1, 1]
    new = memory.add_reached(np.array([30, 40]), _goals([3, 4]))
    assert new.tolist() == [False, True]
    assert memory.visits.tolist() == [2, 1, 2, 1]
    assert memory.reached.all() and memory.n_reached == 4
    assert memory.n_told == 0 and memory.n_internalized == 0


def test_membership_and_indices():
    memory = GoalMemory(goal_dim=4)
    memory.add_reached([b"a", b"b"], _goals([1, 2]))
    assert b"a" in memory and b"z" not in memory
    assert memory.indices_of([b"b", b"z", b"a"]).tolist() == [1, -1, 0]
    assert memory.contains([b"z", b"b"]).tolist() == [False, True]


def test_numpy_integer_keys_become_python_ints():
    memory = GoalMemory(goal_dim=4)
    memory.add_reached(np.array([7, 8], dtype=np.int64), _goals([1, 2]))
    assert all(type(key) is int for key in memory.keys)
    assert 7 in memory and np.int64(8) in memory


def test_views_are_read_only():
    memory = GoalMemory(goal_dim=4)
    memory.add_reached([1], _goals([1]))
    with pytest.raises(ValueError):
        memory.goals[0, 0] = 5
    with pytest.raises(ValueError):
        memory.visits[0] = 5


def test_internalization_bookkeeping():
    memory = GoalMemory(goal_dim=4)
    memory.add_reached(["frontier"], _goals([1]))
    new = memory.internalize(["frontier", "beyond", "beyond"], _goals([1, 2, 2]))
    assert new.tolist() == [False, True, False]
    assert memory.keys == ["frontier", "beyond"]
    assert memory.told.tolist() == [True, True]
    assert memory.internalized.tolist() == [False, True]  # the frontier was already known
    assert memory.reached.tolist() == [True, False]
    assert memory.visits.tolist() == [1, 0]  # being told is not a visit
    assert (memory.n_reached, memory.n_told, memory.n_internalized) == (1, 2, 1)
    # the agent later reaches the beyond goal: it stays internalized and now also counts as reached
    memory.add_reached(["beyond"], _goals([2]))
    assert memory.reached.tolist() == [True, True]
    assert memory.internalized.tolist() == [False, True]
    assert memory.visits.tolist() == [1, 1]


def test_internalized_goals_are_sampled_like_reached_ones():
    memory = GoalMemory(goal_dim=4)
    memory.internalize(["told"], _goals([9]))
    batch = memory.sample(3, np.random.default_rng(0))
    assert batch.keys == ["told"] * 3
    np.testing.assert_array_equal(batch.goals, _goals([9, 9, 9]))


def test_sample_is_uniform_and_deterministic():
    memory = GoalMemory(goal_dim=4)
    memory.add_reached(list(range(5)), _goals([0, 1, 2, 3, 4]))
    memory.add_reached([0] * 50, _goals([0] * 50))  # visits must not bias uniform sampling
    batch = memory.sample(50_000, np.random.default_rng(123))
    frequencies = np.bincount(batch.indices, minlength=5) / 50_000
    np.testing.assert_allclose(frequencies, 0.2, atol=0.01)
    np.testing.assert_array_equal(batch.goals[:, 0], batch.indices)  # goals match their indices
    assert batch.keys == batch.indices.tolist()
    again = memory.sample(50_000, np.random.default_rng(123))
    np.testing.assert_array_equal(batch.indices, again.indices)
    other = memory.sample(50_000, np.random.default_rng(124))
    assert not np.array_equal(batch.indices, other.indices)


def test_sample_without_replacement():
    memory = GoalMemory(goal_dim=4)
    memory.add_reached(list(range(5)), _goals([0, 1, 2, 3, 4]))
    batch = memory.sample(5, np.random.default_rng(0), replace=False)
    assert sorted(batch.indices.tolist()) == [0, 1, 2, 3, 4]
    with pytest.raises(ValueError, match="cannot draw 6 distinct goals from 5"):
        memory.sample(6, np.random.default_rng(0), replace=False)


def test_sample_from_empty_memory_fails_clearly():
    with pytest.raises(ValueError, match="empty goal memory"):
        GoalMemory(goal_dim=4).sample(1, np.random.default_rng(0))


def test_least_visited():
    memory = GoalMemory(goal_dim=4)
    memory.add_reached([0, 1, 2, 3, 0, 0, 2], _goals([0, 1, 2, 3, 0, 0, 2]))  # visits 3, 1, 2, 1
    assert memory.least_visited(2).keys == [1, 3]  # tie broken by insertion order
    assert memory.least_visited(3).keys == [1, 3, 2]
    assert memory.least_visited(10).keys == [1, 3, 2, 0]
    memory.internalize([4], _goals([4]))  # told, never visited: the most novel
    assert memory.least_visited(1).keys == [4]
    # with an rng, ties are broken at random: both orders of the tied pair appear
    firsts = {memory.least_visited(3, np.random.default_rng(seed)).keys[1] for seed in range(20)}
    assert firsts == {1, 3}


def test_growth_beyond_initial_capacity_keeps_everything():
    memory = GoalMemory(goal_dim=3, initial_capacity=2)
    keys = list(range(100))
    goals = np.stack([np.full(3, k % 100, dtype=np.int8) for k in keys])
    memory.add_reached(keys[:7], goals[:7])
    memory.internalize(keys[7:], goals[7:])
    assert len(memory) == 100
    np.testing.assert_array_equal(memory.goals, goals)
    assert memory.visits.tolist() == [1] * 7 + [0] * 93
    assert memory.n_internalized == 93


def test_state_round_trip_is_exact():
    rng = np.random.default_rng(5)
    memory = GoalMemory(goal_dim=6, initial_capacity=4)
    for _ in range(5):
        keys = rng.integers(0, 30, size=8)
        memory.add_reached(keys, np.repeat(keys[:, None], 6, axis=1).astype(np.int8))
        told = rng.integers(20, 40, size=2)
        memory.internalize(told, np.repeat(told[:, None], 6, axis=1).astype(np.int8))
    state = pickle.loads(pickle.dumps(memory.state_dict()))
    restored = GoalMemory(goal_dim=6)
    restored.load_state_dict(state)
    assert restored.keys == memory.keys
    for name in ("goals", "visits", "reached", "told", "internalized"):
        np.testing.assert_array_equal(getattr(restored, name), getattr(memory, name))
        assert getattr(restored, name).dtype == getattr(memory, name).dtype
    # both continue identically
    for target in (memory, restored):
        target.add_reached([99, 3], np.full((2, 6), 1, dtype=np.int8))
    np.testing.assert_array_equal(restored.visits, memory.visits)
    a = memory.sample(20, np.random.default_rng(1))
    b = restored.sample(20, np.random.default_rng(1))
    assert a.keys == b.keys
    np.testing.assert_array_equal(a.goals, b.goals)


def test_load_state_with_other_shape_fails():
    memory = GoalMemory(goal_dim=4)
    memory.add_reached([1], _goals([1]))
    with pytest.raises(ValueError, match="goal_dim=4"):
        GoalMemory(goal_dim=5).load_state_dict(memory.state_dict())
    with pytest.raises(ValueError, match="dtype"):
        GoalMemory(goal_dim=4, dtype=np.float32).load_state_dict(memory.state_dict())


@pytest.mark.parametrize(
    ("keys", "goals", "error", "message"),
    [
        ([1, 2], np.zeros((3, 4)), ValueError, r"goals must have shape \(2, 4\)"),
        ([1], np.zeros((1, 5)), ValueError, r"goals must have shape \(1, 4\)"),
        (np.zeros((2, 2), dtype=int), np.zeros((2, 4)), ValueError, "1-D array of keys"),
        ([[1, 2]], np.zeros((1, 4)), TypeError, "hashable"),
    ],
)
def test_bad_input(keys, goals, error, message):
    with pytest.raises(error, match=message):
        GoalMemory(goal_dim=4).add_reached(keys, goals)


def test_bad_construction_and_counts():
    with pytest.raises(ValueError, match="goal_dim"):
        GoalMemory(goal_dim=0)
    memory = GoalMemory(goal_dim=4)
    memory.add_reached([1], _goals([1]))
    with pytest.raises(ValueError, match="non-negative"):
        memory.sample(-1, np.random.default_rng(0))
    with pytest.raises(ValueError, match="goal indices"):
        memory.batch([3])


def test_sample_other_than_never_returns_the_start_when_another_goal_is_known():
    memory = GoalMemory(2, np.int8)
    memory.add_reached([10, 20, 30], np.array([[1, 1], [1, -1], [-1, 1]], dtype=np.int8))
    rng = np.random.default_rng(0)
    starts = [10, 20, 30, 99] * 500
    keys = np.array(memory.sample_other_than(starts, rng).keys).reshape(500, 4)
    for column, start in enumerate([10, 20, 30]):
        drawn = keys[:, column]
        assert start not in drawn
        others = sorted({10, 20, 30} - {start})
        counts = [int((drawn == k).sum()) for k in others]
        assert min(counts) > 200  # uniform over the two others (500 draws)
    assert set(keys[:, 3].tolist()) == {10, 20, 30}  # an unknown start: any known goal
    again = memory.sample_other_than(starts, np.random.default_rng(0)).keys
    assert again == keys.reshape(-1).tolist()


def test_sample_other_than_with_only_the_start_known_gives_the_start():
    memory = GoalMemory(2, np.int8)
    memory.add_reached([10], np.array([[1, 1]], dtype=np.int8))
    assert memory.sample_other_than([10, 10], np.random.default_rng(0)).keys == [10, 10]
    with pytest.raises(ValueError, match="empty goal memory"):
        GoalMemory(2, np.int8).sample_other_than([10], np.random.default_rng(0))
