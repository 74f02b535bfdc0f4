"""The ``partner`` section of a run config: who answers the agent's queries, and how long to wait.

Light on purpose (pydantic only): :mod:`hme.config.run` imports it for every run, and the web
service (FastAPI, uvicorn) is imported only when a run has a human partner.
"""

from __future__ import annotations

import ipaddress
import socket
import typing
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")
"""Hosts served without a token (reachable from this machine only)."""


SIMULATED = "simulated"
"""The hand-coded partner of the run's domain."""
HUMAN = "human"
"""A person, through a web page served by the run."""
PartnerKind = Literal["simulated", "human"]
"""The partner kinds a run may name (a new kind adds its name here and registers its factory with
:func:`hme.partners.registry.register_partner`)."""
PARTNER_KINDS: tuple[str, ...] = typing.get_args(PartnerKind)


class PartnerConfig(BaseModel):
    """Who answers the agent's queries (``partner``): the simulated partner or a person, through a page."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: PartnerKind = Field(
        "simulated",
        description="'simulated': the hand-coded partner; 'human': a person answers through a web page "
        "(docs/human_partner.md), the simulated partner answering what the person does not.",
    )
    host: str = Field("127.0.0.1", min_length=1, description="Address the page is served on.")
    port: int = Field(8765, ge=0, le=65535, description="Port of the page (0: any free port).")
    wait_s: float = Field(
        60.0,
        ge=0.0,
        allow_inf_nan=False,
        description="Seconds a cycle's queries may wait for the person, in all.",
    )
    max_human_answers: int = Field(
        500,
        ge=0,
        description="Most queries a person answers in a run; later ones go to the simulated partner.",
    )

    @property
    def serves_page(self) -> bool:
        """Whether the run serves a web page for this partner (then ``host``, ``port`` apply)."""
        return self.kind == HUMAN


def is_loopback(host: str) -> bool:
    """Whether ``host`` is reachable from this machine only (then the page needs no token)."""
    if host in LOOPBACK_HOSTS:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def bind_problem(host: str, port: int) -> str | None:
    """Why the page cannot be served on ``host:port`` (one line), or None when it can."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((host, port))
        except OSError as exc:
            why = exc.strerror or exc
            return (
                f"cannot serve the human partner page on {host}:{port} ({why}); pass another --port or --host"
            )
        except (OverflowError, UnicodeError) as exc:
            return f"cannot serve the human partner page on {host!r}:{port} ({exc})"
    return None


__all__ = [
    "HUMAN",
    "LOOPBACK_HOSTS",
    "PARTNER_KINDS",
    "SIMULATED",
    "PartnerConfig",
    "bind_problem",
    "is_loopback",
]
