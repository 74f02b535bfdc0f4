"""The web page of the human partner: FastAPI routes, server-sent events, uvicorn in a background thread.

Routes (every one but the static files checks the token when the page is exposed beyond this machine):

* ``GET /``: the page (``hme/partners/human/static/index.html``; its scripts and styles under ``/static/``).
* ``GET /api/state``: everything the page shows (:meth:`hme.partners.human.broker.QueryBroker.snapshot`).
* ``GET /api/events``: the same, as server-sent events, one ``data:`` line per change.
* ``POST /api/answer``: ``{"query": id, "answer": ...}``; 200 when accepted (with ``query``, ``kind`` and
  ``proposed``, which the state then keeps as ``accepted``), else 400 (malformed), 403
  (bad token), 409 (the query is not open) or 422 (a choice the protocol does not allow), each with a
  ``detail`` that the page shows.

Needs the ``human`` extra (FastAPI, uvicorn); imported only by
:class:`hme.partners.human.service.HumanService`.
"""

from __future__ import annotations

import asyncio
import json
import secrets
import socket
import threading
import time
from collections.abc import AsyncIterator
from importlib import resources

import uvicorn
from fastapi import FastAPI, Request
from fastapi.responses import HTMLResponse, JSONResponse, Response, StreamingResponse
from fastapi.staticfiles import StaticFiles

from hme.partners.human.broker import AnswerError, QueryBroker

STATIC = resources.files("hme.partners.human") / "static"
HEARTBEAT_S = 10.0
"""Seconds between keep-alive comments of the event stream."""


def create_app(broker: QueryBroker, token: str | None = None) -> FastAPI:
    """The page's application over ``broker``; ``token``: required on every request but static files."""
    app = FastAPI(title="hme human partner", docs_url=None, redoc_url=None, openapi_url=None)
    app.mount("/static", StaticFiles(directory=str(STATIC)), name="static")

    def refused(request: Request) -> JSONResponse | None:
        if token is None:
            return None
        given = request.query_params.get("token") or request.headers.get("x-hme-token") or ""
        if secrets.compare_digest(given.encode(), token.encode()):
            return None
        return JSONResponse(
            {"detail": "missing or wrong token: open the address the run printed"}, status_code=403
        )

    @app.get("/", response_model=None)
    def page(request: Request) -> Response:
        denied = refused(request)
        if denied is not None:
            return HTMLResponse(f"<p>{bytes(denied.body).decode()}</p>", status_code=403)
        return HTMLResponse((STATIC / "index.html").read_text(encoding="utf-8"))

    @app.get("/api/state", response_model=None)
    def state(request: Request) -> Response:
        return refused(request) or JSONResponse(broker.snapshot())

    @app.get("/api/events", response_model=None)
    async def events(request: Request) -> Response:
        denied = refused(request)
        if denied is not None:
            return denied

        async def stream() -> AsyncIterator[str]:
            sent = -1
            last_beat = time.monotonic()
            while True:
                if await request.is_disconnected():
                    return
                if broker.version != sent:
                    snapshot = broker.snapshot()
                    sent = snapshot["version"]
                    yield f"data: {json.dumps(snapshot, separators=(',', ':'))}\n\n"
                    if snapshot["stopped"]:
                        return
                elif time.monotonic() - last_beat > HEARTBEAT_S:
                    last_beat = time.monotonic()
                    yield ": keep-alive\n\n"
                await asyncio.sleep(0.1)

        headers = {"Cache-Control": "no-cache", "X-Accel-Buffering": "no"}
        return StreamingResponse(stream(), media_type="text/event-stream", headers=headers)

    @app.post("/api/answer", response_model=None)
    async def answer(request: Request) -> Response:
        denied = refused(request)
        if denied is not None:
            return denied
        body = await request.body()
        try:
            data = json.loads(body)
        except (json.JSONDecodeError, UnicodeDecodeError):
            return JSONResponse({"detail": "the request body is not JSON"}, status_code=400)
        if not isinstance(data, dict) or set(data) != {"query", "answer"}:
            keys = sorted(data) if isinstance(data, dict) else type(data).__name__
            return JSONResponse(
                {"detail": f"send an object with exactly the keys 'query' and 'answer', got {keys}"},
                status_code=400,
            )
        try:
            result = await asyncio.to_thread(broker.answer, data["query"], data["answer"])
        except AnswerError as exc:
            return JSONResponse({"detail": str(exc)}, status_code=exc.status)
        return JSONResponse(result)

    return app


class PageServer:
    """uvicorn serving :func:`create_app` in a daemon thread, on a socket bound before it starts."""

    def __init__(self, broker: QueryBroker, host: str, port: int, token: str | None) -> None:
        self.broker, self.host, self.token = broker, host, token
        self.requested_port = port
        self.port: int | None = None
        self._server: uvicorn.Server | None = None
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        query = "" if self.token is None else f"?token={self.token}"
        return f"http://{host}:{self.port}/{query}"

    def start(self, timeout: float = 10.0) -> None:
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((self.host, self.requested_port))
        except OSError as exc:
            sock.close()
            raise RuntimeError(
                f"cannot serve the human partner page on {self.host}:{self.requested_port} ({exc.strerror}); "
                "pass another --port"
            ) from None
        self.port = int(sock.getsockname()[1])
        config = uvicorn.Config(
            create_app(self.broker, self.token),
            log_level="warning",
            lifespan="off",
            timeout_graceful_shutdown=2,
        )
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(
            target=self._server.run, kwargs={"sockets": [sock]}, name="hme-human-page", daemon=True
        )
        self._thread.start()
        deadline = time.monotonic() + timeout
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError(f"the human partner page did not start on {self.host}:{self.port}")
            time.sleep(0.02)

    def stop(self, timeout: float = 5.0) -> None:
        if self._server is not None:
            self._server.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout)
        self._server, self._thread = None, None


__all__ = ["PageServer", "create_app"]
