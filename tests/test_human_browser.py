"""A person teaches a tiny run through the page, in headless Chromium: the goals clicked are the goals the
trainer receives, and the answer log holds them."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from hme.experiments.presets import resolve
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

    from hme.human.maze import HumanMazePartner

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
    from hme.human.fetch import HumanFetchPartner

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
