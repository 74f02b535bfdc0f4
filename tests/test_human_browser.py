"""A person teaches a tiny run through the page, in headless Chromium: the goals clicked are the goals the
trainer receives, and the answer log holds them."""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any

import pytest

from hme.config.presets import resolve
from hme.train.run_dir import read_metrics
from human_browser import RunThread, browser, free_port, port_open, wait_for  # noqa: F401

pytest.importorskip("fastapi")


class Recorder:
    """Records what the human partner's methods return to the trainer, with the human-answer count after
    each call, and the partner itself (to close its service at the end)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, cls: type, names: tuple[str, ...]) -> None:
        self.calls: list[tuple[str, Any, int]] = []
        self.partners: list[Any] = []
        for name in (*names, "begin_cycle"):
            monkeypatch.setattr(cls, name, self._wrap(getattr(cls, name), name))

    def _wrap(self, original: Any, name: str) -> Any:
        def recording(partner: Any, *args: Any, **kwargs: Any) -> Any:
            if partner not in self.partners:
                self.partners.append(partner)
            result = original(partner, *args, **kwargs)
            if name != "begin_cycle":
                self.calls.append((name, result, partner.service.broker.human_answers))
            return result

        return recording

    def human(self, count: int) -> tuple[str, Any]:
        """The call whose answer was the ``count``-th human answer."""
        found = [(name, result) for name, result, answers in self.calls if answers == count]
        return found[0] if found else ("", None)

    def close(self) -> None:
        for partner in self.partners:
            partner.service.close()


def _body(driver: Any, key: str) -> str:
    from selenium.webdriver.common.by import By

    return driver.find_element(By.TAG_NAME, "body").get_attribute(f"data-{key}") or ""


def test_a_person_teaches_the_maze_agent_through_the_page(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    browser: Any,  # noqa: F811
) -> None:
    from selenium.webdriver.common.by import By

    from hme.partners.human.maze import HumanMazePartner

    recorder = Recorder(monkeypatch, HumanMazePartner, ("propose_frontier", "propose_beyond_chain"))
    port = free_port()
    overrides = [
        "partner.kind=human",
        f"partner.port={port}",
        "partner.wait_s=30",
        "trainer.chains=1",
        "trainer.beyond_chain_length=2",
        "trainer.updates_per_cycle=1",
    ]
    config = resolve("maze-four-rooms-p100", "tiny", overrides, seed=0, epochs=1)
    runner = RunThread(config, tmp_path / "run")
    runner.start()
    try:
        wait_for(lambda: port_open(port) or runner.error, 60, "the page to be served")
        browser.get(f"http://127.0.0.1:{port}/")
        answered: list[tuple[str, Any]] = []
        last = ""
        while not answered or answered[-1][0] != "propose_beyond_chain":
            assert len(answered) < 12, f"no beyond query after {len(answered)} frontier answers"
            query = wait_for(lambda last=last: (q := _body(browser, "query")) != last and q, 40, "a query")
            last = query
            if _body(browser, "kind") == "frontier":
                options = browser.find_elements(By.CSS_SELECTOR, "rect.cell.option")
                at = [o for o in options if o.get_attribute("data-cell") == _body(browser, "at")]
                pick = (at or options)[0]
                cell = int(pick.get_attribute("data-cell"))
                pick.click()
                answered.append(("propose_frontier", cell))
            else:
                chain: list[int] = []
                while not browser.find_element(By.ID, "send").is_enabled():
                    option = browser.find_elements(By.CSS_SELECTOR, "rect.cell.option")[0]
                    chain.append(int(option.get_attribute("data-cell")))
                    option.click()
                browser.find_element(By.ID, "send").click()
                answered.append(("propose_beyond_chain", chain))
            count = len(answered)
            wait_for(lambda count=count: recorder.human(count)[0], 30, "the trainer to get the goal")
            assert recorder.human(count) == answered[-1]  # exactly the goals clicked
            wait_for(lambda query=query: _body(browser, "accepted") == query, 10, "the page's confirmation")
        log = (tmp_path / "run" / "human_answers.jsonl").read_text().splitlines()
        lines = [json.loads(line) for line in log]
        assert [line["proposed"] for line in lines] == [goal for _, goal in answered]
        first = lines[0]
        assert first["kind"] == "frontier" and first["proposed"] in first["choices"]
        assert {"time", "episode", "known", "frontier"} <= set(first)
        assert browser.find_element(By.ID, "error").text == ""
        wait_for(lambda: _body(browser, "query") not in ("", last), 40, "the next query")
        browser.execute_script("submit(99999)")  # what a page that offered a wrong cell would send
        error = wait_for(lambda: browser.find_element(By.ID, "error").text, 10, "the refusal on the page")
        assert error.startswith("Refused (4") and "99999" in error
        assert recorder.partners[0].service.broker.snapshot()["query"] is not None  # still open
    finally:
        recorder.close()  # the rest of the run: the simulated partner
        runner.join(60)
    assert runner.error is None and runner.result is not None
    row = read_metrics(tmp_path / "run" / "metrics.csv")[-1]
    assert row["human_answers"] == len(answered) and row["fallback_answers"] >= 0


def test_a_person_teaches_the_fetch_agent_through_the_page(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    browser: Any,  # noqa: F811
) -> None:
    from selenium.webdriver.common.by import By

    from fetch_settings import SMALL_FETCH
    from hme.partners.human.fetch import HumanFetchPartner

    recorder = Recorder(monkeypatch, HumanFetchPartner, ("propose_frontier", "propose_beyond"))
    port = free_port()
    overrides = [*SMALL_FETCH, "partner.kind=human", f"partner.port={port}", "partner.wait_s=30"]
    config = resolve("hme-fixed-100", "tiny", overrides, seed=0, epochs=1)
    runner = RunThread(config, tmp_path / "run")
    runner.start()
    answered: list[tuple[str, int]] = []
    try:
        wait_for(lambda: port_open(port) or runner.error, 60, "the page to be served")
        browser.get(f"http://127.0.0.1:{port}/")
        last = ""
        while not answered or answered[-1][0] != "propose_beyond":
            assert len(answered) < 12, f"no beyond query after {len(answered)} frontier answers"
            query = wait_for(lambda last=last: (q := _body(browser, "query")) != last and q, 40, "a query")
            last = query
            kind = _body(browser, "kind")
            options = browser.find_elements(By.CSS_SELECTOR, "button.config.option")
            assert options and all(o.find_elements(By.CSS_SELECTOR, "svg.blocks rect.block") for o in options)
            if kind == "beyond":
                assert browser.find_elements(By.CSS_SELECTOR, ".config.where svg.blocks")  # where it is
            code = int(options[-1].get_attribute("data-code"))
            options[-1].click()
            answered.append(("propose_frontier" if kind == "frontier" else "propose_beyond", code))
            count = len(answered)
            wait_for(lambda count=count: recorder.human(count)[0], 30, "the trainer to get the goal")
            name, node = recorder.human(count)
            assert (name, node.code) == answered[-1]  # exactly the configuration clicked
            wait_for(lambda query=query: _body(browser, "accepted") == query, 10, "the page's confirmation")
        lines = [
            json.loads(line) for line in (tmp_path / "run" / "human_answers.jsonl").read_text().splitlines()
        ]
        assert [(line["kind"], line["proposed"]) for line in lines] == [
            ("frontier" if name == "propose_frontier" else "beyond", code) for name, code in answered
        ]
        assert all(line["proposed"] in line["choices"] for line in lines)
        assert browser.find_element(By.ID, "error").text == ""
    finally:
        recorder.close()
        runner.join(60)
    assert runner.error is None and runner.result is not None
    row = read_metrics(tmp_path / "run" / "metrics.csv")[-1]
    assert row["human_answers"] == len(answered)


def _asking(broker: Any, kind: str, payload: dict[str, Any], agent: dict[str, Any]) -> threading.Thread:
    """``broker.ask`` in a thread, as the trainer asks, with a query that accepts any answer."""
    thread = threading.Thread(
        target=broker.ask, args=(kind, payload, lambda raw: raw, {}, agent), daemon=True
    )
    thread.start()
    wait_for(lambda: broker.snapshot()["query"], 10, f"the {kind} query to open")
    return thread


def _text(driver: Any, element: str) -> str:
    from selenium.webdriver.common.by import By

    found = driver.find_element(By.ID, element)
    return found.text if found.is_displayed() else ""


def test_the_page_says_why_known_cells_are_offered_and_confirms_each_answer(
    browser: Any,  # noqa: F811
) -> None:
    """A maze beyond query whose next cells the agent knows: the page says why they are offered, and once
    the run accepts the chain it says so, also while the next query is open."""
    from selenium.webdriver.common.by import By

    from hme.envs.maze_layouts import get_layout
    from hme.partners.human.broker import QueryBroker
    from hme.partners.human.maze import maze_world
    from hme.partners.human.server import PageServer

    layout = get_layout("four-rooms")
    assert layout.start_cell == 1 and sorted(layout.cell_graph.neighbors(1)) == [2, 7]
    assert sorted(layout.cell_graph.neighbors(2)) == [1, 3, 8]
    broker = QueryBroker(30, 10, None)
    broker.set_world(maze_world(layout, 2))
    broker.begin_cycle()
    agent = {"episode": 3, "known": [1, 2, 7, 8], "visits": [[1, 5], [2, 3], [7, 2], [8, 1]], "chains": [1]}
    allowed = [cell for cell in layout.cell_ids.tolist() if cell != 1]  # no agent edge from cell 1
    server = PageServer(broker, "127.0.0.1", free_port(), None)
    server.start()
    try:
        beyond = {"at": 1, "frontier": 1, "allowed": allowed, "options": [2, 7], "length": 2}
        asker = _asking(broker, "beyond", beyond, agent)
        browser.get(server.url)
        why = wait_for(lambda: _text(browser, "why"), 20, "the reason on the page")
        assert why.startswith("Every cell you can click next (2 and 7) is already known to the agent: ")
        assert "reached in one go from the frontier, cell 1" in why and "consolidation goals" in why
        browser.find_element(By.CSS_SELECTOR, 'rect.cell.option[data-cell="2"]').click()
        changed = lambda: "" if (text := _text(browser, "why")).startswith("Every") else text  # noqa: E731
        why = wait_for(changed, 10, "the reason for the next cells")
        assert why.startswith("Cell 8 is already known to the agent (coloured) and still offered: ")
        assert _text(browser, "accepted") == ""  # nothing accepted yet
        browser.find_element(By.CSS_SELECTOR, 'rect.cell.option[data-cell="3"]').click()
        assert _text(browser, "why") == ""  # the chain is complete: nothing more to choose
        first = broker.snapshot()["query"]["id"]
        browser.find_element(By.ID, "send").click()
        asker.join(10)
        accepted = wait_for(lambda: _text(browser, "accepted"), 10, "the confirmation")
        assert accepted == f"✓ Accepted by the run: the beyond chain 2 → 3 (query {first})."
        asker = _asking(broker, "frontier", {"at": 1, "options": [1, 2], "frontier_kind": "frontier"}, agent)
        second = broker.snapshot()["query"]["id"]
        wait_for(lambda: _body(browser, "query") == second, 10, "the next query on the page")
        assert _text(browser, "accepted") == accepted and _text(browser, "why") == ""  # still confirmed
        browser.find_element(By.CSS_SELECTOR, 'rect.cell.option[data-cell="2"]').click()
        asker.join(10)
        wait_for(lambda: _body(browser, "accepted") == second, 10, "the second confirmation")
        confirmed = _text(browser, "accepted")
        assert confirmed == f"✓ Accepted by the run: cell 2 as the frontier goal (query {second})."
    finally:
        broker.close()
        server.stop()


def test_the_page_says_when_every_successor_is_reached_and_confirms_the_configuration(
    browser: Any,  # noqa: F811
) -> None:
    """A Fetch beyond query whose successors are all reached: the page calls them consolidation goals and
    confirms the accepted one by its caption; a beyond query with unreached successors gives no reason."""
    from selenium.webdriver.common.by import By

    from hme.goals.spaces import load_goal_space
    from hme.partners.human.broker import QueryBroker
    from hme.partners.human.fetch import describe_configuration
    from hme.partners.human.server import PageServer

    space = load_goal_space("minimal", 2)
    root = space.node(0)
    successors = list(space.successors(root))
    assert [node.describe() for node in successors] == ["1 on 0", "0 on 1"]
    broker = QueryBroker(30, 10, None)
    broker.set_world({"kind": "fetch", "n_blocks": 2, "goal_space": "minimal"})
    broker.begin_cycle()
    known = [describe_configuration(node, 4) for node in [root, *successors]]
    agent = {"episode": 9, "n_known": 3, "known": known}
    server = PageServer(broker, "127.0.0.1", free_port(), None)
    server.start()
    try:
        payload = {
            "options": [describe_configuration(node) for node in successors],
            "at_configuration": describe_configuration(root),
            "consolidation": True,
        }
        asker = _asking(broker, "beyond", payload, agent)
        query = broker.snapshot()["query"]["id"]
        browser.get(server.url)
        why = wait_for(lambda: _text(browser, "why"), 20, "the reason on the page")
        assert why.startswith("Every configuration one step from where the agent is (in the partner's goal")
        assert "consolidation goals" in why
        title = browser.find_element(By.ID, "choices-title").text
        assert title == "Every configuration one step from here is already reached: choose one to consolidate"
        option = f'button.config.option[data-code="{successors[0].code}"]'
        browser.find_element(By.CSS_SELECTOR, option).click()
        asker.join(10)
        accepted = wait_for(lambda: _text(browser, "accepted"), 10, "the confirmation")
        assert accepted == f"✓ Accepted by the run: “1 on 0” as the beyond goal (query {query})."
        asker = _asking(broker, "beyond", {**payload, "consolidation": False}, agent)
        wait_for(lambda: _body(browser, "query") == broker.snapshot()["query"]["id"], 10, "the next query")
        assert _text(browser, "why") == "" and _text(browser, "accepted") == accepted
        assert browser.find_element(By.ID, "choices-title").text.endswith("not reached yet)")
    finally:
        broker.close()
        server.stop()
        asker.join(10)
