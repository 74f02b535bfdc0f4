"""Reached stably: the last ``window`` achieved goals of a rollout are identical."""

import numpy as np
import pytest

from hme.agent.stability import MAZE_STABILITY_WINDOW, STABILITY_WINDOW, reached_stably

T = 40  # rollout length: T steps, T + 1 achieved goals


def _rollouts(change_at: list[int | None], dim: int = 35) -> np.ndarray:
    """Configurations (B, T+1, D): all -1, and from entry ``change_at[b]`` on one predicate flips to +1."""
    achieved = -np.ones((len(change_at), T + 1, dim), dtype=np.int8)
    for b, t in enumerate(change_at):
        if t is not None:
            achieved[b, t:, b % dim] = 1
    return achieved


def test_default_window_is_ten_entries():
    assert STABILITY_WINDOW == 10
    assert MAZE_STABILITY_WINDOW == 2


def test_stable_and_unstable_rollouts_of_one_batch():
    # None: never changes; T-5: changes inside the window; T+1-10 = first entry of the window (stable);
    # T+1-9: inside; T: at the very last step; 3: only at the start.
    change_at = [None, T - 5, T + 1 - STABILITY_WINDOW, T + 2 - STABILITY_WINDOW, T, 3]
    stable = reached_stably(_rollouts(change_at))
    assert stable.dtype == bool and stable.shape == (6,)
    assert stable.tolist() == [True, False, True, False, False, True]


def test_a_change_in_the_first_ten_steps_does_not_matter():
    """The authors' AgentGraph looked at the first 10 entries (a bug); only the end of a rollout counts."""
    achieved = _rollouts([5])
    assert reached_stably(achieved)[0]
    # and a rollout that only moves at the end is not stable, although its first 10 entries agree
    assert not reached_stably(_rollouts([T - 1]))[0]


def test_a_configuration_that_leaves_and_comes_back_is_unstable():
    achieved = -np.ones((1, T + 1, 5), dtype=np.int8)
    achieved[0, T - 3, 2] = 1  # a transient flip inside the window, back to the final value afterwards
    assert not reached_stably(achieved)[0]


def test_integer_keys_per_step_and_maze_window():
    cells = np.array(
        [
            [0, 0, 1, 1, 2, 2],  # last two equal: stable for the maze rule
            [0, 1, 1, 1, 1, 2],  # moved at the last step
            [3, 3, 3, 3, 3, 3],
        ]
    )
    assert reached_stably(cells, window=MAZE_STABILITY_WINDOW).tolist() == [True, False, True]
    assert reached_stably(cells, window=4).tolist() == [False, False, True]


def test_float_goals_compared_exactly():
    positions = np.zeros((2, 12, 2), dtype=np.float32)
    positions[1, -1, 0] = 1e-6
    assert reached_stably(positions).tolist() == [True, False]


def test_window_one_is_always_stable():
    assert reached_stably(np.arange(6).reshape(2, 3), window=1).tolist() == [True, True]


@pytest.mark.parametrize(
    ("achieved", "window", "message"),
    [
        (np.zeros((3,)), 10, "shape"),
        (np.zeros((2, 3, 4, 5)), 10, "shape"),
        (np.zeros((2, 9, 35)), 10, "fewer than the stability window 10"),
        (np.zeros((2, 20)), 0, "window must be a positive integer"),
        (np.zeros((2, 20)), 2.5, "window must be a positive integer"),
    ],
)
def test_bad_input(achieved, window, message):
    with pytest.raises(ValueError, match=message):
        reached_stably(achieved, window=window)


def test_package_re_exports_the_public_api():
    import hme.agent

    for name in hme.agent.__all__:
        assert getattr(hme.agent, name) is not None
    assert hme.agent.reached_stably is reached_stably
    with pytest.raises(AttributeError, match="no attribute 'missing'"):
        hme.agent.missing  # noqa: B018
