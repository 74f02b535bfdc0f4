"""The maze social partner (docs/mazes.md §2.3) on hand-built agent graphs."""

from __future__ import annotations

import numpy as np
import pytest

from hme.agent.semantic_graph import SemanticGraph
from hme.envs.maze_layouts import MazeLayout, get_layout
from hme.partners.maze import MazeSocialPartner, maze_goal_space
from hme.partners.protocol import SocialPartner

LINE = MazeLayout(name="line", grid=("#######", "#R....#", "#######"))  # cells 1-2-3-4-5 in a row


def agent_graph(nodes: list[int], edges: list[tuple[int, int]]) -> SemanticGraph:
    graph = SemanticGraph()
    graph.add_nodes(nodes)
    graph.add_edges([u for u, _ in edges], [v for _, v in edges])
    return graph


def partner_for(layout: MazeLayout, graph: SemanticGraph, seed: int = 0) -> MazeSocialPartner:
    partner = MazeSocialPartner.for_layout(layout, np.random.default_rng(seed))
    partner.observe_graph(graph)
    return partner


def test_implements_the_social_partner_protocol() -> None:
    assert isinstance(MazeSocialPartner.for_layout(LINE, np.random.default_rng(0)), SocialPartner)


def test_goal_space_is_the_cell_graph() -> None:
    space = maze_goal_space(get_layout("four-rooms"))
    assert space.n_nodes == 40 and space.kind == "integer" and not space.directed
    assert sorted(space.successors(1)) == [2, 7]  # cell 1's 4-neighbours (docs/mazes.md §1.2 numbering)
    assert sorted(space.successors(10)) == [9, 11]  # the doorway between the two bottom rooms


def test_stepping_stones_are_defined_on_agent_edges() -> None:
    # 1 <-> 2 known; 2 has no edge to its oracle neighbour 3: 2 is the only stepping stone.
    partner = partner_for(LINE, agent_graph([1, 2], [(1, 2), (2, 1)]))
    assert partner.stepping_stones() == [2]
    assert {partner.propose_frontier(1) for _ in range(20)} == {2}
    # a node is a stepping stone while an edge to a neighbour is missing, even if that neighbour is known
    partner = partner_for(LINE, agent_graph([1, 2, 3], [(1, 2), (2, 1), (2, 3), (3, 2)]))
    assert partner.stepping_stones() == [3]


def test_frontier_is_drawn_among_stones_reachable_from_the_current_node() -> None:
    # 1 -> 2 known; 4 and 5 are nodes that no edge from 1 reaches (an unintended discovery elsewhere).
    partner = partner_for(LINE, agent_graph([1, 2, 4, 5], [(1, 2)]))
    assert partner.stepping_stones() == [2, 4, 5]  # 1's only oracle neighbour, 2, has an edge from it
    assert partner.stepping_stones(current=1) == [2]
    assert {partner.propose_frontier(1) for _ in range(50)} == {2}
    assert {partner.propose_frontier(4) for _ in range(50)} == {4}
    assert partner.propose_frontier(3) is None  # 3 is not an agent node: nothing is reachable from it
    assert partner.counters()["frontier_none"] == 1


def test_beyond_chain_walks_unknown_cells_and_checks_edges_from_the_frontier() -> None:
    partner = partner_for(LINE, agent_graph([1, 2], [(1, 2), (2, 1)]))
    assert partner.propose_beyond_chain(2) == [3, 4, 5]  # 1 is excluded: the agent has the edge 2 -> 1
    assert partner.propose_beyond_chain(2, length=2) == [3, 4]
    # HMEpp's quirk: cells are tested against edges *from the frontier*, so a known edge 3 -> 4 does not stop
    # the chain at 4.
    partner = partner_for(LINE, agent_graph([1, 2, 3, 4], [(1, 2), (2, 1), (3, 4)]))
    assert partner.propose_beyond_chain(2) == [3, 4, 5]
    assert partner.propose_beyond(3) == 2  # one step from 3: its neighbours without an edge from 3
    # a frontier with edges to all its neighbours has no chain
    partner = partner_for(LINE, agent_graph([1, 2], [(1, 2)]))
    assert partner.propose_beyond_chain(1) == []


def test_beyond_chain_is_a_random_walk_without_repeats_on_a_2d_maze() -> None:
    layout = get_layout("four-rooms")
    partner = partner_for(layout, agent_graph([1], []), seed=3)
    space = maze_goal_space(layout)
    for _ in range(30):
        chain = partner.propose_beyond_chain(1)
        assert 1 <= len(chain) <= 10 and len(set(chain)) == len(chain) and 1 not in chain
        for a, b in zip([1, *chain], chain, strict=False):
            assert b in space.successors(a)


def test_terminal_nodes_are_the_leaves_of_the_safest_tree_from_the_start() -> None:
    graph = agent_graph([1, 2, 3, 5], [(1, 2), (2, 3), (1, 5)])
    partner = partner_for(LINE, graph)
    assert partner.terminal_nodes() == [3, 5]


def test_partner_stops_once_every_cell_is_known() -> None:
    cells = list(range(1, 6))
    edges = [(a, b) for a in cells for b in cells if abs(a - b) == 1]
    partner = partner_for(LINE, agent_graph(cells[:-1], edges[:-2]))
    assert not partner.finished and partner.propose_frontier(1) is not None
    partner = partner_for(LINE, agent_graph(cells, edges))
    assert partner.finished
    assert partner.propose_frontier(1) is None


def test_state_dict_round_trip_continues_identically() -> None:
    layout = get_layout("four-rooms")
    graph = agent_graph([1, 2, 3, 7, 8], [(1, 2), (2, 3), (1, 7), (7, 8), (2, 1)])
    partner = partner_for(layout, graph, seed=5)
    partner.propose_frontier(1)
    state = partner.state_dict()
    expected = [(partner.propose_frontier(1), tuple(partner.propose_beyond_chain(8))) for _ in range(10)]
    restored = MazeSocialPartner.for_layout(layout, np.random.default_rng(99))
    restored.load_state_dict(state)
    assert [
        (restored.propose_frontier(1), tuple(restored.propose_beyond_chain(8))) for _ in range(10)
    ] == expected
    assert restored.terminal_nodes() == partner.terminal_nodes()
    other = MazeSocialPartner.for_layout(LINE, np.random.default_rng(0))
    with pytest.raises(ValueError, match="not 'maze-line'"):
        other.load_state_dict(state)


def test_bad_input_is_rejected() -> None:
    partner = MazeSocialPartner.for_layout(LINE, np.random.default_rng(0))
    with pytest.raises(ValueError, match="not a cell"):
        partner.propose_beyond_chain(9)
    with pytest.raises(ValueError, match="chain_length"):
        MazeSocialPartner.for_layout(LINE, np.random.default_rng(0), chain_length=0)
    with pytest.raises(TypeError, match="Generator"):
        MazeSocialPartner(maze_goal_space(LINE), rng=0)  # type: ignore[arg-type]
