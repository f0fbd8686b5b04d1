"""Procedures on the server: the library, runs against the live ground segment, their controls
and as-run logs, and command authority (``/api/procedures``, ``/api/runs``, ``/api/authority``;
docs/api.md).

A run executes in its own thread with a :class:`~groundops.proc.api.GroundBackend`; it holds
the vehicle's command authority while it runs (one procedure per vehicle at a time). Every
change of a run's state, step or line goes to the live stream as ``{"type": "procedure", ...}``
(at most 10 per second per run), every as-run entry to the archive.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from fastapi import APIRouter, Depends, HTTPException, Query, Request
from fastapi.responses import HTMLResponse, PlainTextResponse
from pydantic import BaseModel, Field

from .auth import Authenticator, User, role_allows
from .authority import AuthorityDenied
from .proc._backends import GroundBackend
from .proc._library import discover, load
from .proc._runner import ProcedureRun
from .proc.errors import ProcedureError, ProcedureLoadError

PUSH_MIN_S = 0.1


def _load_by_name(name: str, directory: Path | None) -> Any:
    """A procedure of the library by name, never by path: ``load`` takes ``x.py`` as a file
    relative to the server's working directory and imports it (runs its code)."""
    if not name or not all(c.isascii() and (c.isalnum() or c in "_-") for c in name):
        raise ProcedureLoadError(f"{name!r} is not a procedure name (letters, digits, '_', '-'); "
                                 "GET /api/procedures lists them")
    return load(name, directory)


class RunRequest(BaseModel):
    """``POST /api/procedures/{name}/run`` body."""

    params: dict[str, Any] = Field(default_factory=dict, description="main() keyword arguments")


class AnswerRequest(BaseModel):
    """``POST /api/runs/{id}/answer`` body."""

    answer: str


class AuthorityRequest(BaseModel):
    """``POST /api/authority/{action}`` body (``user`` for hand_over and consent)."""

    user: str | None = None


class ProcedureManager:
    """The runs of one server.

    Args:
        ground: The live ground segment.
        directory: Procedure folder (None: the repository's ``procedures/``).
        publish: Hands a live message to the stream (any thread).
    """

    def __init__(self, ground: Any, directory: Path | None,
                 publish: Callable[[dict[str, Any]], None]) -> None:
        self.ground = ground
        self.directory = directory
        self.publish = publish
        self.runs: dict[str, ProcedureRun] = {}
        self._lock = threading.Lock()
        self._last_push: dict[str, float] = {}

    def start(self, name: str, params: dict[str, Any], user: str) -> ProcedureRun:
        """Load and start a run.

        Raises:
            ProcedureLoadError: No such procedure or it does not load.
            ProcedureError: Bad parameters.
            AuthorityDenied: Another procedure runs, or someone else holds authority.
        """
        proc = _load_by_name(name, self.directory)
        with self._lock:
            busy = [r for r in self.runs.values() if not r.done]
            if busy:
                raise AuthorityDenied(f"procedure run {busy[0].id} is still {busy[0].state}; "
                                      "one procedure commands the vehicle at a time")
            h = self.ground.authority.holder
            if h is not None and h.user != user:
                raise AuthorityDenied(f"{h.user} holds command authority; ask them to hand it "
                                      f"over to {user} first")
            run = ProcedureRun(proc, GroundBackend(self.ground), params=params, user=user,
                               policy=None, trace_lines=True)
            self.runs[run.id] = run
        run.add_listener(self._on_change)
        run.start()
        return run

    def get(self, run_id: str) -> ProcedureRun:
        """A run. Raises HTTPException 404."""
        run = self.runs.get(run_id)
        if run is None:
            raise HTTPException(404, f"no run {run_id!r}; GET /api/runs lists them")
        return run

    def _on_change(self, run: ProcedureRun) -> None:
        now = time.monotonic()
        last = self._last_push.get(run.id, 0.0)
        if run.done or now - last >= PUSH_MIN_S or run.state in ("failed", "waiting", "paused"):
            self._last_push[run.id] = now
            self.publish({"type": "procedure", **run.snapshot()})


def procedures_router(auth: Authenticator, ground_of: Callable[[Request], Any],
                      manager_of: Callable[[Request], ProcedureManager]) -> APIRouter:
    """The routes (the app includes them)."""
    r = APIRouter()
    reader = Depends(auth.dependency("read"))
    operator = Depends(auth.dependency("command"))

    def _fd(user: User) -> bool:
        return role_allows(user.role, "authority")

    @r.get("/api/procedures", tags=["procedures"])
    def list_procedures(request: Request, _u: User = reader) -> list[dict[str, Any]]:
        """Every procedure of the library (header and parameters)."""
        try:
            return [p.summary() for p in discover(manager_of(request).directory)]
        except ProcedureLoadError as exc:
            raise HTTPException(500, str(exc)) from exc

    @r.get("/api/procedures/{name}", tags=["procedures"])
    def get_procedure(name: str, request: Request, _u: User = reader) -> dict[str, Any]:
        """One procedure with its source."""
        try:
            p = _load_by_name(name, manager_of(request).directory)
        except ProcedureLoadError as exc:
            raise HTTPException(404, str(exc)) from exc
        return {**p.summary(), "source": p.source}

    @r.post("/api/procedures/{name}/run", status_code=201, tags=["procedures"])
    def run_procedure(name: str, body: RunRequest, request: Request,
                      user: User = operator) -> dict[str, Any]:
        """Start a run (it takes command authority while it runs)."""
        m = manager_of(request)
        try:
            run = m.start(name, body.params, user.name)
        except ProcedureLoadError as exc:
            raise HTTPException(404, str(exc)) from exc
        except AuthorityDenied as exc:
            raise HTTPException(409, str(exc)) from exc
        except ProcedureError as exc:
            raise HTTPException(422, str(exc)) from exc
        return run.snapshot()

    @r.get("/api/runs", tags=["procedures"])
    def list_runs(request: Request, _u: User = reader) -> list[dict[str, Any]]:
        """Runs of this session, newest first."""
        return [x.snapshot() for x in reversed(list(manager_of(request).runs.values()))]

    @r.get("/api/runs/{run_id}", tags=["procedures"])
    def get_run(run_id: str, request: Request, _u: User = reader) -> dict[str, Any]:
        """A run's state, step, line, prompt and failure."""
        return manager_of(request).get(run_id).snapshot()

    @r.post("/api/runs/{run_id}/answer", tags=["procedures"])
    def answer_run(run_id: str, body: AnswerRequest, request: Request,
                   user: User = operator) -> dict[str, Any]:
        """Answer the run's pending prompt."""
        run = manager_of(request).get(run_id)
        try:
            run.answer(body.answer)
        except ProcedureError as exc:
            raise HTTPException(409, str(exc)) from exc
        run._log("operator", f"answered by {user.name}")
        return run.snapshot()

    @r.post("/api/runs/{run_id}/{action}", tags=["procedures"])
    def control_run(run_id: str, action: str, request: Request,
                    user: User = operator) -> dict[str, Any]:
        """``pause``, ``resume``, ``step`` (to the next step marker), ``retry``, ``skip``,
        ``abort``: by the user who started the run or a flight director."""
        run = manager_of(request).get(run_id)
        if user.name != run.user and not _fd(user):
            raise HTTPException(403, f"run {run_id} belongs to {run.user}; only they or a "
                                     "flight director can control it")
        actions = {"pause": run.pause, "resume": run.resume, "step": run.step_over,
                   "retry": run.retry, "skip": run.skip, "abort": run.abort}
        if action not in actions:
            raise HTTPException(404, f"unknown action {action!r}; use "
                                     f"{', '.join(actions)}")
        if run.done:
            raise HTTPException(409, f"run {run_id} has ended ({run.state})")
        try:
            actions[action]()
        except ProcedureError as exc:
            raise HTTPException(409, str(exc)) from exc
        return run.snapshot()

    @r.get("/api/runs/{run_id}/source", tags=["procedures"])
    def run_source(run_id: str, request: Request, file: str = Query(...),
                   _u: User = reader) -> dict[str, Any]:
        """The source of a procedure file the run has loaded: its own, or one it runs through
        ``call`` (``file`` as in the run's ``file`` and ``files``: the procedure name)."""
        run = manager_of(request).get(run_id)
        try:
            p = run.source_of(file)
        except ProcedureError as exc:
            raise HTTPException(404, str(exc)) from exc
        return {"file": file, "name": p.name, "title": p.title, "kind": p.kind,
                "source": p.source}

    @r.get("/api/runs/{run_id}/asrun", tags=["procedures"], response_model=None)
    def run_asrun(run_id: str, request: Request, format: str = Query("json"),  # noqa: A002
                  _u: User = reader) -> Any:
        """The as-run log: ``json`` (entries), ``md`` or ``html``."""
        run = manager_of(request).get(run_id)
        if format == "json":
            return [e.as_dict() for e in run.asrun.entries]
        if format == "md":
            return PlainTextResponse(run.export("md"), media_type="text/markdown")
        if format == "html":
            return HTMLResponse(run.export("html"))
        raise HTTPException(422, f"unknown format {format!r}; use json, md or html")

    # -- command authority ---------------------------------------------------------------------
    @r.get("/api/authority", tags=["commands"])
    def get_authority(request: Request, _u: User = reader) -> dict[str, Any]:
        """Who holds command authority."""
        return ground_of(request).authority.state()

    @r.post("/api/authority/{action}", tags=["commands"])
    def change_authority(action: str, body: AuthorityRequest, request: Request,
                         user: User = operator) -> dict[str, Any]:
        """``take`` (flight director), ``hand_over`` {user}, ``release``, ``consent`` {user}."""
        a = ground_of(request).authority
        try:
            if action == "take":
                a.take(user.name, is_flight_director=_fd(user))
            elif action == "hand_over":
                if not body.user:
                    raise HTTPException(422, "hand_over needs {\"user\": NAME}")
                a.hand_over(user.name, body.user, is_flight_director=_fd(user))
            elif action == "release":
                a.release(user.name, is_flight_director=_fd(user))
            elif action == "consent":
                if not body.user:
                    raise HTTPException(422, "consent needs {\"user\": NAME}")
                a.consent(user.name, body.user)
            else:
                raise HTTPException(404, f"unknown action {action!r}; use take, hand_over, "
                                         "release or consent")
        except AuthorityDenied as exc:
            raise HTTPException(409, str(exc)) from exc
        return a.state()

    return r
