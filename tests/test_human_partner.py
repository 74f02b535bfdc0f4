"""The human partner without a browser: the choices it offers are the simulated partner's, the broker's
wait budget, cap and fallback, the page's API refusals (4xx with a reason), the config and the CLI."""

from __future__ import annotations

import importlib
import json
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from hme.agent.semantic_graph import SemanticGraph
from hme.cli import COMMAND_MODULES, app
from hme.config.presets import resolve
from hme.config.run import ConfigError, to_json_dict
from hme.envs.maze_layouts import get_layout
from hme.goals.spaces import load_goal_space
from hme.partners.human.broker import AnswerError, QueryBroker
from hme.partners.maze import MazeSocialPartner
from hme.partners.registry import partner_problem
from hme.partners.simulated import SimulatedSocialPartner
from hme.train.run_dir import read_metrics, write_json
from hme.train.runner import resume_config, run


def _maze_partner(seed: int) -> tuple[MazeSocialPartner, Any]:
    """A Four Rooms partner that has watched an agent know a random part of the maze."""
    layout = get_layout("four-rooms")
    rng = np.random.default_rng(seed)
    graph = SemanticGraph()
    cells = layout.cell_graph
    known = {layout.start_cell}
    for _ in range(12):
        cell = int(rng.choice(sorted(known)))
        step = int(rng.choice(sorted(cells.neighbors(cell))))
        graph.add_nodes([cell, step])
        graph.add_edges([cell], [step])
        known.add(step)
    partner = MazeSocialPartner.for_layout(layout, np.random.default_rng(seed + 100), chain_length=4)
    partner.observe_graph(graph)
    return partner, layout


@pytest.mark.parametrize("seed", range(4))
def test_the_maze_choices_are_what_the_simulated_partner_draws_from(seed: int) -> None:
    partner, layout = _maze_partner(seed)
    kind, options = partner.frontier_choices(layout.start_cell)
    assert kind in ("frontier", "terminal") and options
    for _ in range(30):
        assert partner.propose_frontier(layout.start_cell) in options
    assert set(options) <= set(partner.stepping_stones()) or kind == "terminal"
    for frontier in options:
        for _ in range(10):
            chain = partner.propose_beyond_chain(frontier)
            if chain:
                assert partner.beyond_chain_problem(frontier, chain) is None
                assert set(chain) <= set(partner.beyond_allowed(frontier))


def test_chains_the_simulated_partner_could_not_walk_are_refused() -> None:
    partner, layout = _maze_partner(0)
    graph = layout.cell_graph
    frontier = partner.frontier_choices(layout.start_cell)[1][0]
    allowed = set(partner.beyond_allowed(frontier))
    first = next(c for c in graph.neighbors(frontier) if c in allowed)
    far = next(c for c in layout.cell_ids.tolist() if c not in graph.neighbors(frontier) and c != frontier)
    assert "not next to" in partner.beyond_chain_problem(frontier, [far])
    assert "in the chain already" in partner.beyond_chain_problem(frontier, [first, frontier])
    assert "1 to 4 cells" in partner.beyond_chain_problem(frontier, [])
    assert "not a cell" in partner.beyond_chain_problem(frontier, [9999])
    walk = partner.propose_beyond_chain(frontier)
    if len(walk) > 1:
        assert "can go on" in partner.beyond_chain_problem(frontier, walk[:1])
    edged = [c for c in graph.neighbors(frontier) if c not in allowed and c != frontier]
    if edged:
        assert "agent edge" in partner.beyond_chain_problem(frontier, [edged[0]])


def test_the_fetch_choices_are_what_the_simulated_partner_draws_from() -> None:
    space = load_goal_space("minimal", 2)
    partner = SimulatedSocialPartner(space, np.random.default_rng(0))
    root = space.node(0)
    partner.observe([root])
    assert set(partner.frontier_choices()) == {partner.propose_frontier() for _ in range(20)}
    kind, options = partner.beyond_choices(root)
    assert kind == "beyond" and {partner.propose_beyond(root) for _ in range(40)} == set(options)
    partner.observe(options)
    kind, options = partner.beyond_choices(root)
    assert kind == "consolidation" and set(options) == set(space.successors(root))
    before = partner.counters()["beyond_proposals"]
    partner.record_proposal("beyond", options[0])
    assert partner.counters()["beyond_proposals"] == before + 1


# ---------------------------------------------------------------------------------------------- broker


def _one_of(options: list[int]) -> Any:
    def validate(raw: Any) -> int:
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise AnswerError(400, f"an answer is an integer, got {raw!r}")
        if raw not in options:
            raise AnswerError(422, f"{raw} is not one of {options}")
        return raw

    return validate


class Asker(threading.Thread):
    """``broker.ask`` in a thread (the trainer's side)."""

    def __init__(self, broker: QueryBroker, options: list[int]) -> None:
        super().__init__(daemon=True)
        self.broker, self.options = broker, options
        self.answer: Any = "pending"

    def run(self) -> None:
        self.answer = self.broker.ask(
            "frontier", {"options": self.options}, _one_of(self.options), {"episode": 7}
        )

    def open_id(self) -> str:
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            query = self.broker.snapshot()["query"]
            if query is not None:
                return query["id"]
            time.sleep(0.01)
        raise AssertionError("no query opened")


def test_the_wait_budget_is_per_cycle_and_then_the_simulated_partner_answers() -> None:
    broker = QueryBroker(0.3, 10, None)
    broker.begin_cycle()
    started = time.monotonic()
    assert broker.ask("frontier", {}, _one_of([1]), {}) is None  # nobody answers: fallback
    assert 0.25 < time.monotonic() - started < 2
    assert broker.ask("frontier", {}, _one_of([1]), {}) is None  # the cycle's budget is spent: at once
    assert time.monotonic() - started < 2
    assert broker.counters() == {"human_answers": 0, "fallback_answers": 2}
    broker.begin_cycle()
    asker = Asker(broker, [1, 2])
    asker.start()
    broker.answer(asker.open_id(), 2)
    asker.join(5)
    assert asker.answer == 2 and broker.counters() == {"human_answers": 1, "fallback_answers": 2}


def test_past_the_cap_the_simulated_partner_answers_at_once(tmp_path: Path) -> None:
    broker = QueryBroker(30, 1, tmp_path / "answers.jsonl")
    broker.begin_cycle()
    asker = Asker(broker, [3])
    asker.start()
    assert broker.answer(asker.open_id(), 3)["proposed"] == 3
    asker.join(5)
    started = time.monotonic()
    assert broker.ask("frontier", {}, _one_of([3]), {}) is None and time.monotonic() - started < 1
    assert broker.capped and broker.counters() == {"human_answers": 1, "fallback_answers": 1}
    (line,) = (tmp_path / "answers.jsonl").read_text().splitlines()
    assert json.loads(line)["proposed"] == 3 and json.loads(line)["episode"] == 7


# ------------------------------------------------------------------------------------------------- API


@pytest.fixture
def client_and_broker(tmp_path: Path) -> Any:
    pytest.importorskip("fastapi")
    from fastapi.testclient import TestClient

    from hme.partners.human.server import create_app

    broker = QueryBroker(30, 5, tmp_path / "answers.jsonl")
    broker.begin_cycle()
    with TestClient(create_app(broker)) as client:
        yield client, broker
    broker.close()


def test_bad_answers_get_a_4xx_with_a_reason_and_the_query_stays_open(client_and_broker: Any) -> None:
    client, broker = client_and_broker
    asker = Asker(broker, [4, 5])
    asker.start()
    query = asker.open_id()
    refusals = [
        (client.post("/api/answer", content=b"{not json"), 400, "not JSON"),
        (client.post("/api/answer", json=[1, 2]), 400, "exactly the keys"),
        (client.post("/api/answer", json={"query": query}), 400, "exactly the keys"),
        (client.post("/api/answer", json={"query": 3, "answer": 4}), 400, "id of a query"),
        (client.post("/api/answer", json={"query": query, "answer": "four"}), 400, "integer"),
        (client.post("/api/answer", json={"query": query, "answer": 6}), 422, "not one of"),
        (client.post("/api/answer", json={"query": "nope-1", "answer": 4}), 409, "no open query"),
    ]
    for response, status, reason in refusals:
        assert response.status_code == status and reason in response.json()["detail"]
    assert broker.snapshot()["query"]["id"] == query and asker.is_alive()  # nothing lost
    accepted = client.post("/api/answer", json={"query": query, "answer": 5})
    assert accepted.status_code == 200 and accepted.json()["proposed"] == 5
    asker.join(5)
    assert asker.answer == 5
    again = client.post("/api/answer", json={"query": query, "answer": 5})
    assert again.status_code == 409 and "closed: it was answered" in again.json()["detail"]


def test_the_state_confirms_the_accepted_answer_until_the_next_one(client_and_broker: Any) -> None:
    """The page's confirmation comes from the run: the state keeps the last accepted answer, also once the
    next query is open, and a refused answer leaves it as it was."""
    client, broker = client_and_broker
    assert client.get("/api/state").json()["accepted"] is None
    first = Asker(broker, [4, 5])
    first.start()
    query = first.open_id()
    assert client.post("/api/answer", json={"query": query, "answer": 6}).status_code == 422
    assert client.get("/api/state").json()["accepted"] is None  # a refusal confirms nothing
    accepted = client.post("/api/answer", json={"query": query, "answer": 5})
    assert accepted.json() == {"ok": True, "query": query, "kind": "frontier", "proposed": 5}
    first.join(5)
    second = Asker(broker, [7])
    second.start()
    state = client.get("/api/state").json()
    assert state["query"]["id"] == second.open_id() != query
    assert state["accepted"] == {"query": query, "kind": "frontier", "proposed": 5}
    client.post("/api/answer", json={"query": second.open_id(), "answer": 7})
    second.join(5)
    assert client.get("/api/state").json()["accepted"]["proposed"] == 7


def test_the_service_logs_the_answer_counts_when_they_change(caplog: pytest.LogCaptureFixture) -> None:
    """At a cycle's start, at most once a minute and only after a change: how many queries the person and
    the simulated partner answered (the console shows the run's log)."""
    pytest.importorskip("fastapi")
    import logging

    from hme.config.partner import PartnerConfig
    from hme.partners.human.service import COUNTS_EVERY_S, HumanService

    now = [100.0]
    config = PartnerConfig(kind="human", port=0, wait_s=0, max_human_answers=3)
    service = HumanService(config, None, logging.getLogger("test-human-counts"), clock=lambda: now[0])
    lines = lambda: [r.getMessage() for r in caplog.records if "queries answered" in r.getMessage()]  # noqa: E731
    caplog.set_level(logging.INFO, logger="test-human-counts")
    try:
        service.begin_cycle()
        assert service.broker.ask("frontier", {}, _one_of([1]), {}) is None  # no wait: a fallback
        service.begin_cycle()
        now[0] += COUNTS_EVERY_S - 1
        service.begin_cycle()
        assert lines() == []  # changed, but not a minute since the start
        now[0] += 1
        service.begin_cycle()
        assert lines() == [
            "human partner: 0 queries answered by the person (cap 3), 1 by the simulated partner in the "
            "person's place"
        ]
        now[0] += 10 * COUNTS_EVERY_S
        service.begin_cycle()
        assert len(lines()) == 1  # nothing changed since
    finally:
        service.close()


def test_an_answer_after_the_wait_ran_out_is_refused(client_and_broker: Any) -> None:
    client, broker = client_and_broker
    broker.wait_s = 0.3
    broker.begin_cycle()
    asker = Asker(broker, [4])
    asker.start()
    query = asker.open_id()
    asker.join(5)
    assert asker.answer is None  # the simulated partner answered
    late = client.post("/api/answer", json={"query": query, "answer": 4})
    assert late.status_code == 409 and "wait ran out" in late.json()["detail"]
    assert broker.counters()["fallback_answers"] == 1


def test_the_page_its_state_and_its_events(client_and_broker: Any) -> None:
    client, broker = client_and_broker
    page = client.get("/")
    assert page.status_code == 200 and "static/app.js" in page.text
    for asset in ("app.js", "style.css"):
        assert client.get(f"/static/{asset}").status_code == 200
    broker.set_world({"kind": "maze"})
    assert client.get("/api/state").json()["world"] == {"kind": "maze"}
    broker.close()  # the stream ends after the stopped state
    body = client.get("/api/events").text
    state = json.loads(body.split("data: ", 1)[1].split("\n", 1)[0])
    assert state["stopped"] is True and state["world"] == {"kind": "maze"}


def test_an_exposed_page_needs_its_token() -> None:
    pytest.importorskip("fastapi")
    from fastapi.testclient import TestClient

    from hme.partners.human.server import create_app

    with TestClient(create_app(QueryBroker(1, 1, None), token="s3cret")) as client:
        assert client.get("/").status_code == 403
        assert client.get("/api/state").status_code == 403
        assert client.get("/api/state?token=wrong").status_code == 403
        assert client.post("/api/answer", json={"query": "a", "answer": 1}).status_code == 403
        assert client.get("/?token=s3cret").status_code == 200
        assert client.get("/api/state", headers={"X-HME-Token": "s3cret"}).status_code == 200


def test_the_service_prints_a_tokened_url_for_another_host() -> None:
    from hme.config.partner import PartnerConfig
    from hme.partners.human.service import HumanService

    exposed = HumanService(PartnerConfig(kind="human", host="0.0.0.0", port=0), None, _logger())
    local = HumanService(PartnerConfig(kind="human", port=0), None, _logger())
    assert exposed.token and local.token is None
    pytest.importorskip("fastapi")
    exposed.start()
    try:
        assert exposed.url is not None and exposed.url.endswith(f"/?token={exposed.token}")
    finally:
        exposed.close()


def _logger() -> Any:
    import logging

    return logging.getLogger("test-human")


# --------------------------------------------------------------------------------------- config and CLI


def test_partner_kind_is_recorded_and_kept_on_resume(tmp_path: Path) -> None:
    config = resolve("maze-four-rooms-p10", "tiny", ["partner.kind=human", "partner.port=0"])
    assert to_json_dict(config)["partner"]["kind"] == "human"
    write_json(tmp_path / "config.json", to_json_dict(config))
    assert resume_config(tmp_path).partner.kind == "human"
    assert resume_config(tmp_path, overrides=["partner.port=9001"]).partner.port == 9001
    assert resolve("maze-four-rooms-p10", "tiny").partner.kind == "simulated"


def test_presets_that_never_ask_are_refused() -> None:
    for preset in ("maze-four-rooms-p0", "individual"):
        problem = partner_problem(resolve(preset, "tiny", ["partner.kind=human"]))
        assert problem is not None and "never does" in problem
    assert partner_problem(resolve("hme-50", "tiny", ["partner.kind=human", "partner.port=0"])) is None
    with pytest.raises(ConfigError, match="never does"):
        run(resolve("maze-four-rooms-p0", "tiny", ["partner.kind=human"]), Path("unused"), progress=False)


def test_cli_refusals() -> None:
    for module in COMMAND_MODULES:
        importlib.import_module(module)
    runner = CliRunner()
    never = runner.invoke(
        app, ["train", "--preset", "maze-four-rooms-p0", "--scale", "tiny", "--partner", "human"]
    )
    assert never.exit_code == 2 and "never does" in never.output
    sweep = runner.invoke(
        app,
        [
            "sweep",
            "--presets",
            "maze-four-rooms-p10",
            "--seeds",
            "1",
            "--out",
            "x",
            "--set",
            "partner.kind=human",
        ],
    )
    assert sweep.exit_code == 2 and "hme sweep runs without a person" in sweep.output
    port = runner.invoke(
        app, ["train", "--preset", "maze-four-rooms-p10", "--scale", "tiny", "--port", "9000"]
    )
    assert port.exit_code == 2 and "--partner human" in port.output
    bad = runner.invoke(app, ["train", "--preset", "maze-four-rooms-p10", "--partner", "robot"])
    assert bad.exit_code == 2 and "one of simulated, human" in bad.output and "robot" in bad.output


def test_a_run_past_the_cap_is_answered_by_the_simulated_partner(tmp_path: Path) -> None:
    pytest.importorskip("fastapi")
    overrides = [
        "partner.kind=human",
        "partner.port=0",
        "partner.max_human_answers=0",
        "partner.wait_s=20",
        "trainer.updates_per_cycle=1",
        "trainer.cycles_per_epoch=2",
    ]
    started = time.monotonic()
    run(resolve("maze-four-rooms-p100", "tiny", overrides, epochs=1), tmp_path / "run", progress=False)
    assert time.monotonic() - started < 40  # no wait: the cap is spent from the start
    row = read_metrics(tmp_path / "run" / "metrics.csv")[-1]
    assert row["human_answers"] == 0 and row["fallback_answers"] > 0
    assert row["partner/frontier_proposals"] + row["partner/terminal_proposals"] > 0
    assert not (tmp_path / "run" / "human_answers.jsonl").exists()
    log = (tmp_path / "run" / "log.txt").read_text().splitlines()
    epoch_line = [line for line in log if " epoch=1 " in line]
    assert epoch_line and f"human_answers=0 fallback_answers={int(row['fallback_answers'])}" in epoch_line[0]
    first, added = [line for line in log if "progress fields" in line]  # epoch 0's, then training's
    assert "progress fields: " in first and "human_answers" not in first
    legend = added.split("progress fields added: ", 1)[1]
    assert "human_answers: --partner human: queries the person answered so far" in legend
    assert "social_fraction: share of the episodes so far that were social" in legend
    assert "fallback_answers: --partner human: queries the simulated partner answered" in legend


def _answer_in_thread(broker: QueryBroker, call: Any) -> tuple[threading.Thread, dict[str, Any]]:
    out: dict[str, Any] = {}
    thread = threading.Thread(target=lambda: out.update(result=call()), daemon=True)
    thread.start()
    deadline = time.monotonic() + 10
    while broker.snapshot()["query"] is None:
        assert time.monotonic() < deadline, "no query opened"
        time.sleep(0.01)
    return thread, out


def _refused(broker: QueryBroker, answer: Any) -> tuple[int, str]:
    try:
        broker.answer(broker.snapshot()["query"]["id"], answer)
    except AnswerError as exc:
        return exc.status, str(exc)
    raise AssertionError(f"{answer!r} was accepted")


def test_the_maze_wrapper_checks_answers_and_hands_the_goals_over() -> None:
    from hme.config.partner import PartnerConfig
    from hme.partners.human.maze import HumanMazePartner
    from hme.partners.human.service import HumanService

    simulated, layout = _maze_partner(1)
    service = HumanService(PartnerConfig(kind="human", port=0), None, _logger())
    partner = HumanMazePartner(simulated, layout, service, lambda: {"episode": 3, "known": [1]})
    service.broker.begin_cycle()
    _, options = simulated.frontier_choices(layout.start_cell)
    thread, out = _answer_in_thread(service.broker, lambda: partner.propose_frontier(layout.start_cell))
    assert _refused(service.broker, True)[0] == 400
    assert _refused(service.broker, 9999)[0] == 422
    service.broker.answer(service.broker.snapshot()["query"]["id"], options[-1])
    thread.join(5)
    assert out["result"] == options[-1]
    chain = simulated.propose_beyond_chain(options[-1])
    thread, out = _answer_in_thread(service.broker, lambda: partner.propose_beyond_chain(options[-1]))
    assert _refused(service.broker, chain[0])[0] == 400  # a chain is a list
    assert _refused(service.broker, [9999])[0] == 422
    assert _refused(service.broker, [options[-1]])[0] == 422
    service.broker.answer(service.broker.snapshot()["query"]["id"], chain)
    thread.join(5)
    assert out["result"] == chain and partner.human_metrics() == {"human_answers": 2, "fallback_answers": 0}
    assert partner.state_dict()["human"]["human_answers"] == 2 and "known" in partner.state_dict()


def test_the_fetch_wrapper_checks_answers_and_hands_the_goals_over() -> None:
    from hme.agent.goal_memory import GoalMemory
    from hme.config.partner import PartnerConfig
    from hme.partners.human.fetch import HumanFetchPartner, fetch_knowledge
    from hme.partners.human.service import HumanService

    space = load_goal_space("minimal", 2)
    simulated = SimulatedSocialPartner(space, np.random.default_rng(0))
    root = space.node(0)
    simulated.observe([root])
    memory = GoalMemory(root.dim, np.int8)
    memory.add_reached([root.code], root.to_array()[None])

    service = HumanService(PartnerConfig(kind="human", port=0), None, _logger())
    partner = HumanFetchPartner(simulated, service, lambda: fetch_knowledge(memory, 2, 5))
    service.broker.begin_cycle()
    thread, out = _answer_in_thread(service.broker, partner.propose_frontier)
    query = service.broker.snapshot()["query"]
    assert [option["code"] for option in query["options"]] == [root.code]
    assert _refused(service.broker, "coplanar")[0] == 400
    assert _refused(service.broker, root.code + 1)[0] == 422
    service.broker.answer(query["id"], root.code)
    thread.join(5)
    assert out["result"] == root
    _, options = simulated.beyond_choices(root)
    thread, out = _answer_in_thread(service.broker, lambda: partner.propose_beyond(root.to_array()))
    query = service.broker.snapshot()["query"]
    assert query["at_configuration"]["code"] == root.code and len(query["options"]) == len(options)
    assert _refused(service.broker, root.code)[0] == 422  # the frontier itself is not beyond it
    service.broker.answer(query["id"], options[-1].code)
    thread.join(5)
    assert out["result"] == options[-1] and simulated.counters()["beyond_proposals"] == 1
