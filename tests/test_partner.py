"""The simulated social partner (Algorithm 2): reached nodes, stepping stones, frontier, beyond, state."""

from __future__ import annotations

import pickle
from collections import Counter

import networkx as nx
import numpy as np
import pytest

from hme.goals import GoalSpace, generate_goal_space
from hme.partners.protocol import SocialPartner
from hme.partners.simulated import SimulatedSocialPartner
from hme.semantics.configuration import Configuration, pack_configurations


def diamond() -> GoalSpace:
    """0 -> 1, 0 -> 2, 1 -> 3, 2 -> 3, 3 -> 4 (directed, integer cells)."""
    return GoalSpace.from_networkx(nx.DiGraph([(0, 1), (0, 2), (1, 3), (2, 3), (3, 4)]), name="diamond")


def draws(propose, times: int = 300) -> Counter:
    return Counter(propose() for _ in range(times))


def make(space: GoalSpace, seed: int = 0, **options) -> SimulatedSocialPartner:
    return SimulatedSocialPartner(space, np.random.default_rng(seed), **options)


def test_is_a_social_partner() -> None:
    assert isinstance(make(diamond()), SocialPartner)


def test_nothing_to_propose_before_anything_is_reached() -> None:
    for mode in ("stepping_stones", "all_reached"):
        partner = make(diamond(), frontier=mode)
        assert partner.propose_frontier() is None
        assert partner.propose_beyond(4) is None  # a node without successors
        assert partner.propose_beyond(99) is None  # not a node
        counters = partner.counters()
        assert counters["frontier_none"] == 1 and counters["beyond_none"] == 2
        assert counters["frontier_proposals"] == counters["beyond_proposals"] == 0


def test_frontier_is_a_reached_stepping_stone() -> None:
    partner = make(diamond())
    assert partner.observe(np.array([0, 1, 42])) == 2  # 42 is not a node: ignored
    assert partner.observe(np.array([1])) == 0
    assert partner.stepping_stones() == [0, 1]
    assert set(draws(partner.propose_frontier)) == {0, 1}
    partner.observe(np.array([2, 3]))
    # 0, 1, 2 have only reached successors now; 3 still leads to 4
    assert partner.stepping_stones() == [3]
    assert set(draws(partner.propose_frontier)) == {3}
    partner.observe(np.array([4]))
    assert partner.n_stepping_stones == 0 and partner.propose_frontier() is None


def test_all_reached_frontier_option() -> None:
    partner = make(diamond(), frontier="all_reached")
    partner.observe(np.array([0, 1, 2, 3, 4]))
    assert partner.n_stepping_stones == 0
    assert set(draws(partner.propose_frontier)) == {0, 1, 2, 3, 4}


def test_frontier_is_uniform() -> None:
    star = GoalSpace.from_networkx(nx.DiGraph([(i, 10 + i) for i in range(4)]), name="star")
    partner = make(star, seed=3)
    partner.observe(np.arange(4))
    counts = draws(partner.propose_frontier, 8000)
    assert set(counts) == {0, 1, 2, 3}
    assert all(1800 < counts[i] < 2200 for i in range(4))  # 2000 expected, sd ~39


def test_beyond_prefers_unknown_successors_then_consolidates() -> None:
    partner = make(diamond())
    partner.observe(np.array([0, 1]))
    assert set(draws(lambda: partner.propose_beyond(0))) == {2}  # the only unreached successor
    partner.observe(np.array([2]))
    consolidation = draws(lambda: partner.propose_beyond(0))
    assert set(consolidation) == {1, 2}
    counters = partner.counters()
    assert counters["beyond_proposals"] == 300 and counters["consolidation_proposals"] == 300
    assert partner.propose_beyond(4) is None
    assert "beyond_S2" not in counters  # no class counting on a cell graph


def test_beyond_in_undirected_space_uses_neighbours() -> None:
    path = GoalSpace.from_networkx(nx.path_graph(["a", "b", "c"]), name="corridor")
    partner = make(path)
    partner.observe(["b"])
    assert set(draws(lambda: partner.propose_beyond("b"))) == {"a", "c"}
    partner.observe(["a", "c"])
    assert set(draws(lambda: partner.propose_beyond("a"))) == {"b"}  # consolidation
    assert partner.is_reached("a") and not partner.is_reached("z")


def test_fetch_partner_on_the_minimal_space() -> None:
    space = generate_goal_space("minimal", 5)
    partner = make(space, seed=1)
    coplanar = Configuration.coplanar(5)
    partner.observe(coplanar.to_array())
    assert partner.propose_frontier() == coplanar
    beyond = partner.propose_beyond(coplanar.to_array())
    assert isinstance(beyond, Configuration) and len(beyond.above_relations()) == 1
    counters = partner.counters()
    assert counters["frontier_other"] == 1 and counters["beyond_S2"] == 1
    assert counters["reached_nodes"] == 1 and counters["stepping_stones"] == 1
    with pytest.raises(ValueError, match="one configuration"):
        partner.propose_beyond(space.vectors()[:2])


def test_observe_many_matches_a_reference() -> None:
    space = generate_goal_space("oracle", 4)
    rng = np.random.default_rng(7)
    nodes = space.vectors()[rng.integers(space.n_nodes, size=700)]
    noise = rng.choice(np.array([-1, 1], dtype=np.int8), size=(300, nodes.shape[1]))
    batch = np.concatenate([nodes, noise])[rng.permutation(1000)]
    partner = make(space)
    for chunk in np.array_split(batch, 7):
        partner.observe(chunk)
    graph = space.to_networkx()
    reached = {Configuration.from_array(r) for r in batch} & set(graph)
    stones = {c for c in reached if any(n not in reached for n in graph.neighbors(c))}
    assert set(partner.reached_nodes()) == reached
    assert set(partner.stepping_stones()) == stones
    assert partner.counters()["stepping_stones"] == len(stones)
    for frontier in draws(partner.propose_frontier, 100):
        assert frontier in stones


def test_state_round_trip_is_exact() -> None:
    space = generate_goal_space("minimal", 4)
    original = make(space, seed=11)
    original.observe(space.vectors()[:20])
    for _ in range(5):
        original.propose_frontier()
    state = pickle.loads(pickle.dumps(original.state_dict()))
    restored = make(space, seed=999)
    restored.load_state_dict(state)
    assert restored.counters() == original.counters()
    coplanar = Configuration.coplanar(4)
    for _ in range(50):
        assert restored.propose_frontier() == original.propose_frontier()
        assert restored.propose_beyond(coplanar) == original.propose_beyond(coplanar)
    original.observe(space.vectors())
    restored.observe(space.vectors())
    assert restored.counters() == original.counters()
    # the saved state is a snapshot, untouched by later activity
    again = make(space, seed=5)
    again.load_state_dict(state)
    assert again.counters()["reached_nodes"] == len(np.unique(pack_configurations(space.vectors()[:20])))


def test_state_mismatches_raise() -> None:
    state = make(diamond()).state_dict()
    with pytest.raises(ValueError, match="goal space"):
        make(generate_goal_space("minimal", 3)).load_state_dict(state)
    with pytest.raises(ValueError, match="frontier"):
        make(diamond(), frontier="all_reached").load_state_dict(state)
    other_rng = SimulatedSocialPartner(diamond(), np.random.Generator(np.random.MT19937(0)))
    with pytest.raises(ValueError, match="generator"):
        other_rng.load_state_dict(state)


def test_bad_arguments() -> None:
    with pytest.raises(TypeError, match="Generator"):
        SimulatedSocialPartner(diamond(), np.random.RandomState(0))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="frontier must be"):
        make(diamond(), frontier="sparse")
    with pytest.raises(ValueError, match="count_classes"):
        make(diamond(), count_classes=True)
    with pytest.raises(TypeError, match="GoalSpace"):
        SimulatedSocialPartner(nx.DiGraph(), np.random.default_rng(0))  # type: ignore[arg-type]
