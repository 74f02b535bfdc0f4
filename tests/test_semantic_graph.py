"""SemanticGraph: GANGSTR's edge rules, EMA success rates and the path planner, on hand-built graphs."""

import itertools
import pickle

import numpy as np
import pytest

from hme.agent.semantic_graph import (
    EDGE_EMA_RATE,
    EDGE_PRIOR,
    MAX_PATH_NODES,
    SHORTEST_CUTOFF,
    SHORTEST_PATHS_K,
    SHORTEST_RATIO,
    SR_EPS,
    SemanticGraph,
    cap_path,
    edge_weight,
)


def _set_sr(graph: SemanticGraph, start, end, successes: int, failures: int) -> None:
    graph.update_edges(
        [start] * (successes + failures), [end] * (successes + failures), [1] * successes + [0] * failures
    )


def _sequential_sr(outcomes: list[int], prior: float = 0.5, rate: float = 0.01) -> float:
    sr = prior
    for outcome in outcomes:
        sr += rate * (outcome - sr)
    return sr


def _chain(n: int) -> SemanticGraph:
    graph = SemanticGraph()
    graph.add_nodes(range(n))
    graph.add_edges(range(n - 1), range(1, n))
    return graph


def test_table_4_defaults():
    assert (EDGE_PRIOR, EDGE_EMA_RATE, SHORTEST_PATHS_K, SHORTEST_RATIO, MAX_PATH_NODES) == (
        0.5,
        0.01,
        5,
        0.5,
        10,
    )
    assert SHORTEST_CUTOFF == 10


# ---------------------------------------------------------------------- EMA


def test_ema_values_after_known_updates():
    graph = SemanticGraph()
    graph.add_nodes(["a", "b", "c"])
    assert graph.update_edges(["a"], ["b"], [True]) == 1
    assert graph.edge_sr("a", "b") == pytest.approx(0.505, abs=1e-15)
    graph.update_edges(["a"], ["c"], [False])
    assert graph.edge_sr("a", "c") == pytest.approx(0.495, abs=1e-15)
    graph.update_edges(["a"], ["b"], [False])
    assert graph.edge_sr("a", "b") == pytest.approx(0.505 + 0.01 * (0 - 0.505), abs=1e-15)
    _, sr, n_updates = graph.edges()
    assert n_updates.tolist() == [2, 1]
    np.testing.assert_allclose(sr, [0.49995, 0.495], atol=1e-15)


def test_batched_ema_equals_the_sequential_rule():
    rng = np.random.default_rng(0)
    starts = rng.integers(0, 4, size=300)
    goals = rng.integers(0, 4, size=300)
    outcomes = rng.integers(0, 2, size=300)
    batched = SemanticGraph()
    batched.add_nodes(range(4))
    batched.update_edges(starts, goals, outcomes)
    one_by_one = SemanticGraph()
    one_by_one.add_nodes(range(4))
    for s, g, o in zip(starts, goals, outcomes, strict=True):
        one_by_one.update_edges([s], [g], [o])
    pairs, sr, n_updates = batched.edges()
    assert pairs == one_by_one.edges()[0]
    np.testing.assert_allclose(sr, one_by_one.edges()[1], rtol=0, atol=1e-13)
    np.testing.assert_array_equal(n_updates, one_by_one.edges()[2])
    for (s, g), value in zip(pairs, sr, strict=True):
        outcomes_of_edge = [
            int(o) for a, b, o in zip(starts, goals, outcomes, strict=True) if (a, b) == (s, g)
        ]
        assert value == pytest.approx(_sequential_sr(outcomes_of_edge), abs=1e-13)
    assert not any(s == g for s, g in pairs)  # self-loops skipped


def test_custom_prior_and_rate_and_weights():
    graph = SemanticGraph(prior=0.2, ema_rate=0.5)
    graph.add_nodes([0, 1])
    graph.update_edges([0, 0], [1, 1], [1, 1])
    assert graph.edge_sr(0, 1) == pytest.approx(_sequential_sr([1, 1], prior=0.2, rate=0.5))
    assert graph.nx_graph[0][1]["weight"] == pytest.approx(-np.log(0.8))
    assert edge_weight(1.0) == pytest.approx(-np.log1p(-SR_EPS))
    assert edge_weight(0.0) == pytest.approx(-np.log(SR_EPS))


# ---------------------------------------------------------------------- edge rules


def test_rule_goal_known_and_reached_updates_start_to_goal():
    graph = SemanticGraph()
    graph.add_nodes(["s", "g"])
    update = graph.update_from_rollouts(["s"], ["g"], ["g"], [True])
    assert update == (0, 1, 1)
    assert graph.edges()[0] == [("s", "g")]
    assert graph.edge_sr("s", "g") == pytest.approx(0.505)


def test_rule_goal_known_not_reached_fails_the_goal_edge_and_adds_an_unintended_edge():
    graph = SemanticGraph()
    graph.add_nodes(["s", "g"])
    graph.update_from_rollouts(["s"], ["g"], ["e"], [False])
    assert graph.nodes == ["s", "g", "e"]
    assert graph.edges()[0] == [("s", "g"), ("s", "e")]
    assert graph.edge_sr("s", "g") == pytest.approx(0.495)
    assert graph.edge_sr("s", "e") == 0.5 and graph.edges()[2].tolist() == [1, 0]  # prior, no update


def test_rule_unknown_goal_reached_for_the_first_time_gets_an_edge():
    graph = SemanticGraph()
    graph.update_from_rollouts(["s"], ["new"], ["new"], [True])
    assert graph.nodes == ["s", "new"]
    assert graph.edge_sr("s", "new") == pytest.approx(0.505)


def test_rule_unknown_goal_not_reached():
    graph = SemanticGraph()
    graph.update_from_rollouts(["s"], ["unknown"], ["e"], [False])
    assert "unknown" not in graph
    assert graph.edges()[0] == [("s", "e")]
    assert graph.edge_sr("s", "e") == 0.5


def test_rule_no_edge_when_nothing_moved_or_goal_is_the_start():
    graph = SemanticGraph()
    graph.add_nodes(["g"])
    graph.update_from_rollouts(["s", "g"], ["g", "g"], ["s", "g"], [False, True])
    assert graph.edges()[0] == [
        ("s", "g")
    ]  # only the failed goal edge; start == end adds nothing, no self-loop
    assert graph.edge_sr("s", "g") == pytest.approx(0.495)


def test_rule_existing_unintended_edge_is_left_unchanged():
    graph = SemanticGraph()
    graph.add_nodes(["s", "e", "g"])
    _set_sr(graph, "s", "e", successes=10, failures=0)
    before = graph.edge_sr("s", "e")
    graph.update_from_rollouts(["s"], ["g"], ["e"], [False])
    assert graph.edge_sr("s", "e") == before


def test_unstable_rollouts_are_ignored_and_goal_edges_can_be_disallowed():
    graph = SemanticGraph()
    graph.add_nodes(["s", "g"])
    update = graph.update_from_rollouts(
        ["s", "s", "x"],
        ["g", "g", "g"],
        ["g", "e", "y"],
        [True, False, False],
        stable=[True, True, False],
        allow_goal_edge=[False, False, True],  # e.g. failed beyond rollouts of the maze protocol
    )
    assert update == (1, 1, 0)
    assert "x" not in graph and "y" not in graph
    assert graph.edges()[0] == [("s", "e")]  # the first rollout reached g but may not make a goal edge


def test_a_goal_reached_anywhere_in_the_batch_counts_as_known():
    graph = SemanticGraph()
    graph.update_from_rollouts(["a", "b"], ["c", "c"], ["a", "c"], [False, True])
    # rollout 0 targeted c, which rollout 1 reached: a -> c gets a failed update
    assert graph.edge_sr("a", "c") == pytest.approx(0.495)
    assert graph.edge_sr("b", "c") == pytest.approx(0.505)


def test_batched_rollouts_equal_rollout_by_rollout_when_goals_are_known():
    rng = np.random.default_rng(3)
    n_nodes, n_rollouts = 8, 400
    starts = rng.integers(0, n_nodes, size=n_rollouts)
    goals = rng.integers(0, n_nodes, size=n_rollouts)
    success = rng.random(n_rollouts) < 0.6
    ends = np.where(success, goals, rng.integers(0, n_nodes, size=n_rollouts))
    stable = rng.random(n_rollouts) < 0.9
    batched, one_by_one = SemanticGraph(), SemanticGraph()
    for graph in (batched, one_by_one):
        graph.add_nodes(range(n_nodes))
    batched.update_from_rollouts(starts, goals, ends, success, stable=stable)
    for i in range(n_rollouts):
        one_by_one.update_from_rollouts(
            starts[i : i + 1], goals[i : i + 1], ends[i : i + 1], success[i : i + 1], stable=stable[i : i + 1]
        )
    pairs_a, sr_a, count_a = batched.edges()
    pairs_b, sr_b, count_b = one_by_one.edges()
    order_b = {pair: i for i, pair in enumerate(pairs_b)}
    assert set(pairs_a) == set(pairs_b)
    index = [order_b[pair] for pair in pairs_a]
    np.testing.assert_allclose(sr_a, sr_b[index], atol=1e-13, rtol=0)
    np.testing.assert_array_equal(count_a, count_b[index])


def test_update_errors():
    graph = SemanticGraph()
    graph.add_nodes([0, 1])
    with pytest.raises(ValueError, match="5 is not a node"):
        graph.update_edges([0], [5], [True])
    with pytest.raises(ValueError, match="successes has 2 entries, expected 1"):
        graph.update_edges([0], [1], [True, False])
    with pytest.raises(ValueError, match="booleans or 0/1"):
        graph.update_edges([0], [1], [0.5])
    with pytest.raises(ValueError, match="one entry per rollout"):
        graph.update_from_rollouts([0, 1], [1], [1, 0], [True, True])
    with pytest.raises(ValueError, match="stable has 1 entries, expected 2"):
        graph.update_from_rollouts([0, 1], [1, 0], [1, 0], [True, True], stable=[True])
    with pytest.raises(ValueError, match="prior"):
        SemanticGraph(prior=1.5)
    with pytest.raises(KeyError, match="no edge"):
        graph.edge_sr(1, 0)


# ---------------------------------------------------------------------- planning


def _safe_detour_graph() -> SemanticGraph:
    """0 -> 3 directly (SR ~0.07) or 0 -> 1 -> 2 -> 3 (SR ~0.93 each)."""
    graph = SemanticGraph()
    graph.add_nodes([0, 1, 2, 3])
    for a, b in [(0, 1), (1, 2), (2, 3)]:
        _set_sr(graph, a, b, successes=200, failures=0)
    _set_sr(graph, 0, 3, successes=0, failures=200)
    return graph


def test_safest_versus_shortest():
    graph = _safe_detour_graph()
    assert graph.edge_sr(0, 3) == pytest.approx(0.5 * 0.99**200)
    assert graph.safest_path(0, 3) == [0, 1, 2, 3]
    assert graph.shortest_paths(0, 3) == [[0, 3], [0, 1, 2, 3]]
    assert graph.shortest_paths(0, 3, k=1) == [[0, 3]]
    assert graph.safest_paths_from(0) == {0: [0], 1: [0, 1], 2: [0, 1, 2], 3: [0, 1, 2, 3]}


def test_direct_edge_trivial_path_and_unreachable_goals():
    graph = SemanticGraph()
    graph.add_nodes(["a", "b", "island"])
    graph.add_edges(["a"], ["b"])
    rng = np.random.default_rng(0)
    assert graph.safest_path("a", "b") == ["a", "b"]
    assert graph.shortest_paths("a", "b") == [["a", "b"]]
    assert graph.safest_path("a", "a") == ["a"] and graph.shortest_paths("a", "a") == [["a"]]
    # edges are directed: b -> a does not exist
    for start, goal in [("b", "a"), ("a", "island"), ("a", "not-a-node"), ("not-a-node", "a")]:
        assert graph.safest_path(start, goal) is None
        assert graph.shortest_paths(start, goal) == []
        assert graph.sample_path(start, goal, rng, shortest_ratio=0.0) is None
        assert graph.sample_path(start, goal, rng, shortest_ratio=1.0) is None
    assert graph.reachable_from("a") == {"a", "b"} and graph.reachable_from("island") == {"island"}
    assert graph.successors("a") == ["b"] and graph.successors("nope") == []


def test_k_shortest_paths_on_a_grid():
    """3 x 3 grid with edges right and up: 6 monotone paths of 5 nodes from corner to corner."""
    graph = SemanticGraph()
    cells = [(x, y) for y in range(3) for x in range(3)]
    graph.add_nodes(cells)
    graph.add_edges([(x, y) for x, y in cells if x < 2], [(x + 1, y) for x, y in cells if x < 2])
    graph.add_edges([(x, y) for x, y in cells if y < 2], [(x, y + 1) for x, y in cells if y < 2])
    paths = graph.shortest_paths((0, 0), (2, 2), k=5)
    assert len(paths) == 5 and len({tuple(p) for p in paths}) == 5
    for path in paths:
        assert len(path) == 5 and path[0] == (0, 0) and path[-1] == (2, 2)
        assert all(graph.has_edge(a, b) for a, b in itertools.pairwise(path))
    assert len(graph.shortest_paths((0, 0), (2, 2), k=50)) == 6


def test_cap_at_ten_nodes_and_shortest_cutoff():
    graph = _chain(12)  # 0 -> 1 -> ... -> 11: the only path has 12 nodes
    rng = np.random.default_rng(0)
    assert graph.safest_path(0, 11) == list(range(12))
    capped = graph.sample_path(0, 11, rng, shortest_ratio=0.0)
    assert capped == [0, *range(3, 12)] and len(capped) == MAX_PATH_NODES  # start + the last 9 nodes
    # GANGSTR's k-shortest search keeps paths of fewer than 10 nodes: none here, so no path (direct attempt)
    assert graph.shortest_paths(0, 11) == []
    assert graph.sample_path(0, 11, rng, shortest_ratio=1.0) is None
    assert graph.shortest_paths(0, 11, cutoff=None) == [list(range(12))]
    assert graph.sample_path(0, 11, rng, shortest_ratio=1.0, cutoff=None) == capped
    assert graph.shortest_paths(0, 8) == [list(range(9))]  # 9 nodes: kept
    assert graph.shortest_paths(0, 9) == []  # 10 nodes: cut off
    assert graph.sample_path(0, 11, rng, shortest_ratio=0.0, max_nodes=100) == list(range(12))


def test_cap_path():
    assert cap_path([1, 2, 3], 10) == [1, 2, 3]
    assert cap_path(list(range(6)), 3) == [0, 4, 5]
    with pytest.raises(ValueError, match="at least 2"):
        cap_path([1, 2], 1)


def test_sample_path_ratio_statistics_and_uniform_choice_among_shortest():
    graph = _safe_detour_graph()
    safest = (0, 1, 2, 3)
    for ratio in (0.5, 0.2):
        rng = np.random.default_rng(42)
        draws = [tuple(graph.sample_path(0, 3, rng, shortest_ratio=ratio)) for _ in range(4000)]
        counts = {path: draws.count(path) for path in set(draws)}
        assert set(counts) == {safest, (0, 3)}
        # the safest path also is the second of the 2 shortest paths, chosen with probability ratio / 2
        expected_direct = ratio / 2
        assert counts[(0, 3)] / 4000 == pytest.approx(expected_direct, abs=0.025)
    rng_a, rng_b = np.random.default_rng(7), np.random.default_rng(7)
    assert [graph.sample_path(0, 3, rng_a) for _ in range(50)] == [
        graph.sample_path(0, 3, rng_b) for _ in range(50)
    ]


def test_sample_path_uses_only_the_k_shortest():
    """A fan of 7 two-hop routes and one direct edge: the shortest branch picks among the k = 5 shortest."""
    graph = SemanticGraph()
    graph.add_nodes(["s", "t", *range(7)])
    graph.add_edges(["s"] * 7 + list(range(7)), list(range(7)) + ["t"] * 7)
    graph.add_edges(["s"], ["t"])
    shortest = graph.shortest_paths("s", "t", k=5)
    assert shortest[0] == ["s", "t"] and len(shortest) == 5
    rng = np.random.default_rng(1)
    draws = [tuple(graph.sample_path("s", "t", rng, shortest_ratio=1.0)) for _ in range(5000)]
    counts = {path: draws.count(path) for path in set(draws)}
    assert set(counts) == {tuple(p) for p in shortest}
    np.testing.assert_allclose(np.array(list(counts.values())) / 5000, 0.2, atol=0.025)


def test_caches_follow_edge_updates():
    graph = _safe_detour_graph()
    assert graph.safest_paths_from(0)[3] == [0, 1, 2, 3]  # fills the single-source cache
    assert graph.shortest_paths(0, 2) == [[0, 1, 2]]
    _set_sr(graph, 1, 2, successes=0, failures=600)  # the detour becomes unsafe
    assert graph.safest_path(0, 3) == [0, 3]
    graph.add_nodes([9])
    graph.add_edges([0], [9])
    graph.add_edges([9], [2])
    assert graph.shortest_paths(0, 2) == [[0, 1, 2], [0, 9, 2]]
    assert graph.safest_path(0, 2) == [0, 9, 2]


def test_sampling_nodes_and_counts():
    graph = _chain(4)
    assert (graph.n_nodes, graph.n_edges, len(graph)) == (4, 3, 4)
    assert graph.mean_edge_sr() == 0.5
    nodes = graph.sample_nodes(4000, np.random.default_rng(0))
    np.testing.assert_allclose(np.bincount(nodes) / 4000, 0.25, atol=0.03)
    with pytest.raises(ValueError, match="empty semantic graph"):
        SemanticGraph().sample_nodes(1, np.random.default_rng(0))
    assert np.isnan(SemanticGraph().mean_edge_sr())


# ---------------------------------------------------------------------- state


def _random_graph(seed: int) -> SemanticGraph:
    rng = np.random.default_rng(seed)
    graph = SemanticGraph()
    for _ in range(20):
        starts = rng.integers(0, 30, size=24)
        goals = rng.integers(0, 30, size=24)
        success = rng.random(24) < 0.5
        ends = np.where(success, goals, rng.integers(0, 30, size=24))
        graph.update_from_rollouts(starts, goals, ends, success, stable=rng.random(24) < 0.9)
    return graph


def test_state_round_trip_is_exact():
    graph = _random_graph(0)
    restored = SemanticGraph(prior=0.3, ema_rate=0.2)  # hyper-parameters come from the state
    restored.load_state_dict(pickle.loads(pickle.dumps(graph.state_dict())))
    assert (restored.prior, restored.ema_rate, restored.sr_eps) == (graph.prior, graph.ema_rate, graph.sr_eps)
    assert restored.nodes == graph.nodes
    pairs, sr, n_updates = graph.edges()
    assert restored.edges()[0] == pairs
    np.testing.assert_array_equal(restored.edges()[1], sr)
    np.testing.assert_array_equal(restored.edges()[2], n_updates)
    # same adjacency order, so networkx breaks ties the same way
    assert [list(restored.nx_graph.successors(n)) for n in graph.nodes] == [
        list(graph.nx_graph.successors(n)) for n in graph.nodes
    ]
    assert [list(restored.nx_graph.predecessors(n)) for n in graph.nodes] == [
        list(graph.nx_graph.predecessors(n)) for n in graph.nodes
    ]
    for start in graph.nodes[:10]:
        for goal in graph.nodes:
            assert restored.safest_path(start, goal) == graph.safest_path(start, goal)
            assert restored.shortest_paths(start, goal) == graph.shortest_paths(start, goal)
    rng_a, rng_b = np.random.default_rng(3), np.random.default_rng(3)
    paths_a = [graph.sample_path(s, g, rng_a) for s in graph.nodes[:5] for g in graph.nodes]
    paths_b = [restored.sample_path(s, g, rng_b) for s in graph.nodes[:5] for g in graph.nodes]
    assert paths_a == paths_b
    # both continue identically
    for target in (graph, restored):
        target.update_from_rollouts([0, 1, 2], [3, 4, 5], [3, 7, 5], [True, False, True])
    np.testing.assert_array_equal(restored.edges()[1], graph.edges()[1])


def test_load_state_rejects_corrupt_states():
    state = _random_graph(1).state_dict()
    bad = dict(state, edge_dst=state["edge_dst"][:-1])
    with pytest.raises(ValueError, match="one length"):
        SemanticGraph().load_state_dict(bad)
    bad = dict(state, edge_src=np.full_like(state["edge_src"], 10_000))
    with pytest.raises(ValueError, match="out of range"):
        SemanticGraph().load_state_dict(bad)
    with pytest.raises(ValueError, match="version"):
        SemanticGraph().load_state_dict(dict(state, version=99))


def test_safest_paths_are_optimal_against_networkx():
    """The scipy Dijkstra finds paths as safe as networkx's Dijkstra on the same -log SR weights."""
    import networkx as nx

    graph = _random_graph(4)
    for start in graph.nodes[:8]:
        from_start = graph.safest_paths_from(start)
        tree = graph.safest_predecessors(start)
        assert set(tree) == set(from_start) - {start}
        for goal in graph.nodes:
            path = graph.safest_path(start, goal)
            try:
                expected = nx.dijkstra_path_length(graph.nx_graph, start, goal, weight="weight")
            except nx.NetworkXNoPath:
                assert path is None and goal not in from_start
                continue
            assert path == from_start[goal] and path[0] == start and path[-1] == goal
            cost = sum(graph.nx_graph[a][b]["weight"] for a, b in itertools.pairwise(path))
            assert cost == pytest.approx(expected, rel=1e-12, abs=1e-12)
            if len(path) > 1:
                assert tree[goal] == path[-2]


def test_plan_sub_goals_drops_the_start_and_falls_back_to_a_direct_attempt():
    graph = _chain(12)
    graph.add_nodes(["island"])
    rng = np.random.default_rng(0)
    assert graph.plan_sub_goals(0, 3, safest_only=True) == [1, 2, 3]
    assert graph.plan_sub_goals(0, 11, safest_only=True) == list(range(3, 12))  # capped: start + last 9
    assert graph.plan_sub_goals(0, 11, safest_only=True, max_nodes=100) == list(range(1, 12))
    assert graph.plan_sub_goals(0, 11, rng, shortest_ratio=1.0) == [11]  # beyond the k-shortest cutoff
    assert graph.plan_sub_goals(0, "island", rng) == ["island"]
    assert graph.plan_sub_goals(0, "unknown", rng) == ["unknown"]
    assert graph.plan_sub_goals(4, 4, rng) == [4]
    assert graph.plan_sub_goals(0, 2, rng) == [1, 2]
    with pytest.raises(ValueError, match="needs an rng"):
        graph.plan_sub_goals(0, 2)
