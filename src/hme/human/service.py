"""The human partner's service of one run: the query broker, the web page's server, the answer log.

The trainer builds one :class:`HumanService` when the run config says ``partner.kind: human``; the server
starts at the first training cycle (so ``hme eval`` of such a run serves nothing) and stops with the
trainer. Files in the run directory: ``human_answers.jsonl`` (every answer a person gave) and, while a
query is open, nothing else: a query open when the process dies is simply never answered by a person.
"""

from __future__ import annotations

import logging
import secrets
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hme.human.broker import QueryBroker
from hme.human.config import PartnerConfig, is_loopback

if TYPE_CHECKING:
    from hme.human.server import PageServer

ANSWER_LOG = "human_answers.jsonl"
"""The answer log, in the run directory."""


class HumanService:
    """Broker + page server of one run.

    Args:
        config: the run's ``partner`` section.
        run_dir: the run directory (the log goes there; None: no log, e.g. a trainer built by a test).
        logger: where the page's address is announced (also printed on stderr).
    """

    def __init__(self, config: PartnerConfig, run_dir: Path | None, logger: logging.Logger) -> None:
        self.config = config
        self.logger = logger
        self.broker = QueryBroker(
            config.wait_s, config.max_human_answers, None if run_dir is None else Path(run_dir) / ANSWER_LOG
        )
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
            from hme.human.server import PageServer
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
        """Start serving if needed, renew the cycle's wait budget and show the agent's new knowledge."""
        self.start()
        self.broker.begin_cycle(agent)

    def close(self) -> None:
        """Close the queries and stop the server."""
        self.broker.close()
        if self.server is not None:
            self.server.stop()
            self.server = None


__all__ = ["ANSWER_LOG", "HumanService"]
