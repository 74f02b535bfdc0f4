"""The human partner's service of one run: the query broker, the web page's server, the answer log.

The trainer builds one :class:`HumanService` when the run config says ``partner.kind: human``; the server
starts at the first training cycle (so ``hme eval`` of such a run serves nothing) and stops with the
trainer. Files in the run directory: ``human_answers.jsonl`` (every answer a person gave) and, while a
query is open, nothing else: a query open when the process dies is simply never answered by a person.
While the run goes on, the service logs how many queries the person and the simulated partner answered,
at a cycle's start, at most once every :data:`COUNTS_EVERY_S` seconds and only when a count changed (the
epoch log line shows them too).
"""

from __future__ import annotations

import logging
import secrets
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hme.config.partner import PartnerConfig, is_loopback
from hme.partners.human.broker import QueryBroker

if TYPE_CHECKING:
    from hme.partners.human.server import PageServer

ANSWER_LOG = "human_answers.jsonl"
"""The answer log, in the run directory."""
COUNTS_EVERY_S = 60.0
"""Least seconds between two log lines of the answer counts."""


class HumanService:
    """Broker + page server of one run.

    Args:
        config: the run's ``partner`` section.
        run_dir: the run directory (the log goes there; None: no log, e.g. a trainer built by a test).
        logger: where the page's address (also printed on stderr) and the answer counts are logged.
        clock: monotonic clock of the broker and of the counts' log (tests pass a fake one).
    """

    def __init__(
        self,
        config: PartnerConfig,
        run_dir: Path | None,
        logger: logging.Logger,
        *,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = config
        self.logger = logger
        self.clock = clock
        self.broker = QueryBroker(
            config.wait_s,
            config.max_human_answers,
            None if run_dir is None else Path(run_dir) / ANSWER_LOG,
            clock=clock,
        )
        self._counts_logged: tuple[dict[str, int], float] | None = None
        self.token = None if is_loopback(config.host) else secrets.token_urlsafe(18)
        self.server: PageServer | None = None

    @property
    def url(self) -> str | None:
        """The page's address (with the token when the page is exposed), once the server runs."""
        return None if self.server is None else self.server.url

    def start(self) -> None:
        """Serve the page (once); a port in use or a missing ``human`` extra fails with one line."""
        if self.server is not None or self.broker.closed:
            return
        try:
            from hme.partners.human.server import PageServer
        except ImportError as exc:
            raise RuntimeError(
                f"--partner human needs the 'human' extra (pip install -e \".[human]\"): {exc}"
            ) from None
        self.server = PageServer(self.broker, self.config.host, self.config.port, self.token)
        self.server.start()
        message = f"human partner: open {self.server.url} to answer the agent's queries"
        self.logger.warning("%s", message)
        print(message, file=sys.stderr, flush=True)

    def begin_cycle(self, agent: Mapping[str, Any] | None = None) -> None:
        """Start serving if needed, renew the cycle's wait budget, show the agent's new knowledge, and log
        the answer counts when they changed (at most every :data:`COUNTS_EVERY_S` seconds)."""
        self.start()
        self.broker.begin_cycle(agent)
        self._log_counts()

    def _log_counts(self) -> None:
        counts, now = self.broker.counters(), self.clock()
        if self._counts_logged is None:  # the counts at the start (a resumed run's, from its checkpoint)
            self._counts_logged = counts, now
            return
        last, when = self._counts_logged
        if counts == last or now - when < COUNTS_EVERY_S:
            return
        self._counts_logged = counts, now
        self.logger.info(
            "human partner: %d queries answered by the person (cap %d), %d by the simulated partner in "
            "the person's place",
            counts["human_answers"],
            self.broker.max_human_answers,
            counts["fallback_answers"],
        )

    def close(self) -> None:
        """Close the queries and stop the server."""
        self.broker.close()
        if self.server is not None:
            self.server.stop()
            self.server = None


__all__ = ["ANSWER_LOG", "HumanService"]
