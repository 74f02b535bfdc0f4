"""The ``partner`` section of a run config: who answers the agent's queries, and how long to wait.

Light on purpose (pydantic only): :mod:`hme.experiments.config` imports it for every run, and the web
service (FastAPI, uvicorn) is imported only when a run has a human partner.
"""

from __future__ import annotations

import importlib.util
import ipaddress
import math
import socket
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")
"""Hosts served without a token (reachable from this machine only)."""


class PartnerConfig(BaseModel):
    """Who answers the agent's queries (``partner``): the simulated partner or a person, through a page."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: Literal["simulated", "human"] = Field(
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


def is_loopback(host: str) -> bool:
    """Whether ``host`` is reachable from this machine only (then the page needs no token)."""
    if host in LOOPBACK_HOSTS:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def never_queries(kind: str, trainer: Any) -> str | None:
    """Why a run of trainer ``kind`` with section ``trainer`` never asks its partner, or None if it may."""
    if kind == "maze":
        if trainer.query_probability == 0:
            return "trainer.query_probability is 0"
        return None
    if kind == "fetch":
        queries = trainer.queries
        if queries.mode == "active" and math.isinf(queries.beta):
            return "trainer.queries.beta is inf"
        if queries.mode == "fixed" and queries.fixed_probability == 0:
            return "trainer.queries.fixed_probability is 0"
        return None
    return f"trainer kind {kind!r} has no human partner"


def human_partner_problem(config: Any) -> str | None:
    """A one-line reason why ``config`` (a RunConfig) cannot have a human partner now, or None.

    Checks that the preset asks its partner at all, that the ``human`` extra is installed and that the
    page's address can be bound (the server itself starts with the first training cycle)."""
    if config.partner.kind != "human":
        return None
    reason = never_queries(config.kind, config.trainer)
    if reason is not None:
        return (
            f"--partner human needs a preset that asks its partner; {config.preset!r} never does "
            f"({reason}); pick e.g. maze-four-rooms-p10 or hme-50"
        )
    missing = [name for name in ("fastapi", "uvicorn") if importlib.util.find_spec(name) is None]
    if missing:
        return f'--partner human needs {" and ".join(missing)}: pip install -e ".[human]"'
    return bind_problem(config.partner.host, config.partner.port)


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
    "LOOPBACK_HOSTS",
    "PartnerConfig",
    "bind_problem",
    "human_partner_problem",
    "is_loopback",
    "never_queries",
]
