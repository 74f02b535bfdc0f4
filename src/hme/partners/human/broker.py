"""Queries from the training loop to a person, with a wait budget, a cap, and the simulated partner behind.

The trainer's thread calls :meth:`QueryBroker.ask` and blocks until the person answers, the cycle's wait
budget is spent, or the broker closes; the web server's thread calls :meth:`QueryBroker.answer`. One
query is open at a time (the trainer asks them one after the other); every query of a cycle draws on
the same budget, which :meth:`QueryBroker.begin_cycle` renews. Past the budget, or once the person has
answered ``max_human_answers`` queries, ``ask`` returns None at once and the caller lets the simulated
partner answer (a *fallback*). Every accepted answer is appended to a JSON-lines log, fsynced, before
the person is told it was accepted; the page's state keeps the last accepted answer (``accepted``), so the
page confirms it even after the next query has opened or the page was reloaded.

Standard library only: the web server (:mod:`hme.partners.human.server`) imports FastAPI, this module
does not.
"""

from __future__ import annotations

import json
import os
import secrets
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

STATE_VERSION = 1
CLOSED_KEPT = 64
"""Closed query ids remembered, so a late answer is told why it was refused."""


class AnswerError(ValueError):
    """An answer the broker refuses; ``status`` is the HTTP status the server replies with."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status


Validator = Callable[[Any], Any]
"""Turns the page's raw answer (JSON data) into the goal(s) to give the agent; raises :class:`AnswerError`."""


@dataclass
class Query:
    """One question to the person."""

    id: str
    kind: str
    """``frontier`` or ``beyond``."""
    payload: dict[str, Any]
    """What the page needs to show the allowed answers (JSON data)."""
    validate: Validator
    record: dict[str, Any]
    """What the log keeps besides the answer: episode, known goals, frontier (JSON data)."""
    status: str = "open"
    answer: Any = None
    logged: dict[str, Any] = field(default_factory=dict)


class QueryBroker:
    """The queue between the training loop and the page; see the module docstring.

    Args:
        wait_s: seconds the queries of one cycle may wait, in all.
        max_human_answers: queries a person may answer in the run (then the simulated partner answers).
        log_path: JSON-lines file of human answers (None: no log).
        clock: monotonic clock (tests pass a fake one).
    """

    def __init__(
        self,
        wait_s: float,
        max_human_answers: int,
        log_path: Path | None,
        *,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if wait_s < 0:
            raise ValueError(f"wait_s must be >= 0, got {wait_s}")
        if max_human_answers < 0:
            raise ValueError(f"max_human_answers must be >= 0, got {max_human_answers}")
        self.wait_s = float(wait_s)
        self.max_human_answers = int(max_human_answers)
        self.log_path = log_path
        self.clock = clock
        self.session = secrets.token_hex(4)
        self.human_answers = 0
        self.fallback_answers = 0
        self._serial = 0
        self._deadline = clock() + self.wait_s
        self._open: Query | None = None
        self._closed: OrderedDict[str, str] = OrderedDict()
        self._world: dict[str, Any] = {}
        self._agent: dict[str, Any] = {}
        self._notice = ""
        self._accepted: dict[str, Any] | None = None
        self._cond = threading.Condition()
        self.version = 0
        self.closed = False

    # ------------------------------------------------------------------ the trainer's side

    def begin_cycle(self, agent: Mapping[str, Any] | None = None) -> None:
        """A new cycle: renew the wait budget; ``agent`` is the page's new view of what the agent knows."""
        with self._cond:
            self._deadline = self.clock() + self.wait_s
            if agent is not None:
                self._agent = dict(agent)
            self._bump()

    def set_world(self, world: Mapping[str, Any]) -> None:
        """What never changes during the run (the maze, the number of blocks), for the page."""
        with self._cond:
            self._world = dict(world)
            self._bump()

    def set_agent(self, agent: Mapping[str, Any]) -> None:
        """The page's view of what the agent knows now."""
        with self._cond:
            self._agent = dict(agent)
            self._bump()

    @property
    def capped(self) -> bool:
        return self.human_answers >= self.max_human_answers

    def ask(
        self,
        kind: str,
        payload: Mapping[str, Any],
        validate: Validator,
        record: Mapping[str, Any],
        agent: Mapping[str, Any] | None = None,
    ) -> Any | None:
        """Open a query and wait for the person's answer; None (a fallback) when the budget or the cap is
        spent, or the broker closes. ``agent``: the page's view of the agent at this moment."""
        with self._cond:
            if agent is not None:
                self._agent = dict(agent)
            if self.closed or self.capped or self._deadline - self.clock() <= 0:
                self.fallback_answers += 1
                self._bump()
                return None
            self._serial += 1
            query = Query(f"{self.session}-{self._serial}", kind, dict(payload), validate, dict(record))
            self._open = query
            self._bump()
            while query.status == "open" and not self.closed:
                remaining = self._deadline - self.clock()
                if remaining <= 0:
                    break
                self._cond.wait(min(remaining, 0.5))
            self._open = None
            if query.status == "answered":
                self.human_answers += 1
                self._remember(query.id, "it was answered")
                self._bump()
                return query.answer
            query.status = "timed out"
            reason = "the run stopped" if self.closed else "this cycle's wait ran out"
            self._remember(query.id, f"{reason}; the simulated partner answered it")
            self._notice = f"query {query.id} closed: {reason}; the simulated partner answered it"
            self.fallback_answers += 1
            self._bump()
            return None

    def close(self) -> None:
        """No more queries: a waiting ``ask`` returns None now, later ones at once."""
        with self._cond:
            self.closed = True
            self._notice = "the run has stopped"
            self._bump()

    # ------------------------------------------------------------------ the page's side

    def answer(self, query_id: Any, raw: Any) -> dict[str, Any]:
        """Accept the person's answer to the open query ``query_id`` (logged before returning).

        Raises :class:`AnswerError`: 400 for a malformed request, 409 for a query that is not open,
        422 for a choice the protocol does not allow.
        """
        if not isinstance(query_id, str) or not query_id:
            raise AnswerError(400, f"'query' must be the id of a query (a string), got {query_id!r}")
        with self._cond:
            query = self._open
            if query is None or query.id != query_id:
                why = self._closed.get(query_id)
                if why is not None:
                    raise AnswerError(409, f"query {query_id} is closed: {why}")
                now = f"; the open query is {query.id}" if query is not None else "; no query is open"
                raise AnswerError(409, f"no open query has id {query_id!r}{now}")
            value = query.validate(raw)
            line = {
                "time": datetime.now(UTC).isoformat(timespec="milliseconds"),
                "query": query.id,
                "kind": query.kind,
                **query.record,
                "proposed": _jsonable(value),
            }
            self._log(line)
            query.answer, query.status, query.logged = value, "answered", line
            self._accepted = {"query": query.id, "kind": query.kind, "proposed": line["proposed"]}
            self._notice = ""
            self._bump()
            self._cond.notify_all()
            return {"ok": True, **self._accepted}

    def snapshot(self) -> dict[str, Any]:
        """Everything the page shows, as JSON data."""
        with self._cond:
            query = self._open
            open_query = None
            if query is not None:
                open_query = {
                    "id": query.id,
                    "kind": query.kind,
                    **query.payload,
                    "seconds_left": max(0.0, self._deadline - self.clock()),
                }
            return {
                "version": self.version,
                "world": self._world,
                "agent": self._agent,
                "query": open_query,
                "human_answers": self.human_answers,
                "fallback_answers": self.fallback_answers,
                "max_human_answers": self.max_human_answers,
                "wait_s": self.wait_s,
                "capped": self.capped,
                "stopped": self.closed,
                "notice": self._notice,
                "accepted": None if self._accepted is None else dict(self._accepted),
            }

    def wait_for_change(self, version: int, timeout: float) -> int:
        """Block up to ``timeout`` seconds until the version differs from ``version``; the version now."""
        with self._cond:
            self._cond.wait_for(lambda: self.version != version or self.closed, timeout)
            return self.version

    # ------------------------------------------------------------------ state

    def counters(self) -> dict[str, int]:
        return {"human_answers": self.human_answers, "fallback_answers": self.fallback_answers}

    def state_dict(self) -> dict[str, Any]:
        with self._cond:
            return {"version": STATE_VERSION, **self.counters()}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        if state.get("version") != STATE_VERSION:
            raise ValueError(
                f"human partner state version {state.get('version')!r}, expected {STATE_VERSION}"
            )
        with self._cond:
            self.human_answers = int(state["human_answers"])
            self.fallback_answers = int(state["fallback_answers"])
            self._bump()

    # ------------------------------------------------------------------ helpers

    def _bump(self) -> None:
        self.version += 1
        self._cond.notify_all()

    def _remember(self, query_id: str, why: str) -> None:
        self._closed[query_id] = why
        while len(self._closed) > CLOSED_KEPT:
            self._closed.popitem(last=False)

    def _log(self, line: Mapping[str, Any]) -> None:
        if self.log_path is None:
            return
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.log_path, "a", encoding="utf-8") as handle:
            handle.write(json.dumps(line, separators=(",", ":")) + "\n")
            handle.flush()
            os.fsync(handle.fileno())


def _jsonable(value: Any) -> Any:
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if hasattr(value, "item"):
        return value.item()
    return value


__all__ = ["AnswerError", "Query", "QueryBroker"]


class WrappedPartnerState:
    """What the human partners share: everything they do not answer themselves goes to the wrapped
    simulated partner; their checkpoint state is its state plus the broker's counters under ``human``;
    ``close`` stops the page (``simulated`` and ``service`` are set by the subclass)."""

    simulated: Any
    service: Any

    def __getattr__(self, name: str) -> Any:
        simulated = self.__dict__.get("simulated")
        if simulated is None:
            raise AttributeError(name)
        return getattr(simulated, name)

    def close(self) -> None:
        self.service.close()

    def human_metrics(self) -> dict[str, int]:
        """``human_answers`` and ``fallback_answers`` (cumulative)."""
        counts: dict[str, int] = self.service.broker.counters()
        return counts

    def state_dict(self) -> dict[str, Any]:
        """The simulated partner's state, plus the human counters under ``human``."""
        return {**self.simulated.state_dict(), "human": self.service.broker.state_dict()}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.simulated.load_state_dict(state)
        if "human" in state:
            self.service.broker.load_state_dict(state["human"])

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.simulated!r})"
