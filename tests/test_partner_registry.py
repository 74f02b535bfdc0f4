"""The partner registry: ``partner.kind`` picks the partner a trainer talks to, through one call."""

from __future__ import annotations

import logging
from collections.abc import Hashable, Mapping
from typing import Any

import numpy as np
import pytest

from hme.config.partner import PartnerConfig
from hme.envs.maze_layouts import get_layout
from hme.goals import load_goal_space
from hme.partners.maze import MazeSocialPartner
from hme.partners.protocol import PartnerHooks, SocialPartner
from hme.partners.registry import PartnerSetup, build_partner, register_partner
from hme.partners.simulated import SimulatedSocialPartner


def _setup(kind: str, world: object | None = None) -> PartnerSetup:
    config = PartnerConfig.model_construct(**{**PartnerConfig(port=0).model_dump(), "kind": kind})
    return PartnerSetup(config, None, logging.getLogger("test"), lambda: {"episode": 0}, world)


def _fetch_partner() -> SimulatedSocialPartner:
    return SimulatedSocialPartner(load_goal_space("minimal", 2), np.random.default_rng(0))


def test_the_simulated_kind_is_the_domains_own_partner_with_no_op_hooks() -> None:
    simulated = _fetch_partner()
    partner = build_partner("fetch", simulated, _setup("simulated"))
    assert partner is simulated and isinstance(partner, SocialPartner)
    partner.begin_cycle(False)
    partner.close()
    assert partner.human_metrics() == {}


def test_a_person_wraps_the_simulated_partner_in_each_domain() -> None:
    from hme.partners.human.fetch import HumanFetchPartner
    from hme.partners.human.maze import HumanMazePartner

    fetch = build_partner("fetch", _fetch_partner(), _setup("human"))
    layout = get_layout("four-rooms")
    maze_simulated = MazeSocialPartner.for_layout(layout, np.random.default_rng(0))
    maze = build_partner("maze", maze_simulated, _setup("human", layout))
    try:
        assert isinstance(fetch, HumanFetchPartner) and isinstance(maze, HumanMazePartner)
        assert maze.n_known == maze_simulated.n_known  # what it does not answer, the simulated one does
        assert fetch.human_metrics() == {"human_answers": 0, "fallback_answers": 0}
    finally:
        fetch.close()
        maze.close()
    with pytest.raises(TypeError, match="MazeLayout"):
        build_partner("maze", maze_simulated, _setup("human"))


def test_unknown_domains_and_bad_registrations_are_refused() -> None:
    with pytest.raises(ValueError, match="no 'human' partner for 'boxes' runs; it exists for: fetch, maze"):
        build_partner("boxes", _fetch_partner(), _setup("human"))
    with pytest.raises(ValueError, match="other than 'simulated'"):
        register_partner("simulated", "fetch", lambda simulated, setup: simulated)
    with pytest.raises(TypeError, match="callable"):
        register_partner("llm", "fetch", "not a factory")  # type: ignore[arg-type]


class _Echo(PartnerHooks):
    """A partner of a new kind: it proposes what the simulated one would, and counts its calls."""

    def __init__(self, simulated: SimulatedSocialPartner, setup: PartnerSetup) -> None:
        self.simulated, self.setup, self.cycles = simulated, setup, 0

    def observe(self, configurations: Any) -> int:
        return self.simulated.observe(configurations)

    def propose_frontier(self) -> Hashable | None:
        return self.simulated.propose_frontier()

    def propose_beyond(self, configuration: Any) -> Hashable | None:
        return self.simulated.propose_beyond(configuration)

    def counters(self) -> dict[str, int]:
        return {**self.simulated.counters(), "cycles": self.cycles}

    def state_dict(self) -> dict[str, Any]:
        return self.simulated.state_dict()

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.simulated.load_state_dict(state)

    def begin_cycle(self, show: bool = True) -> None:
        self.cycles += 1


def test_a_registered_kind_is_built_from_its_name() -> None:
    register_partner("echo", "fetch", _Echo)
    partner = build_partner("fetch", _fetch_partner(), _setup("echo"))
    assert isinstance(partner, _Echo) and partner.setup.knowledge() == {"episode": 0}
    partner.begin_cycle()
    assert partner.counters()["cycles"] == 1
    register_partner("half", "fetch", lambda simulated, setup: object())  # type: ignore[arg-type,return-value]
    with pytest.raises(TypeError, match="does not implement SocialPartner"):
        build_partner("fetch", _fetch_partner(), _setup("half"))
