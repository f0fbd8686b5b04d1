"""The ground server: FastAPI over a :class:`~groundops.ground.GroundSegment` (DESIGN §5).

The lifespan owns the ground segment (zenoh session, ingest thread, archive writer). Live data
reaches browsers through ``WS /api/stream``: the ingest thread hands each message to the event loop
with ``call_soon_threadsafe`` (in batches); every client has a bounded queue, and a client that
cannot keep up loses its oldest telemetry (never events, alarms or commands) without slowing
ingest; one so far behind that only events, alarms and commands are queued is closed with code
1013 and a reason, and reconnects to a fresh snapshot. The API
contract is in ``docs/api.md``; OpenAPI is at ``/docs``.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import json
import logging
import threading
import time
from collections import deque
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fastapi import Depends, FastAPI, HTTPException, Query, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, Field
from starlette.concurrency import run_in_threadpool

from ._console_api import console_router
from ._procedures_api import ProcedureManager, procedures_router
from ._interlocks import InterlockError
from .auth import Authenticator, User, login_router, role_allows, roles_allowed
from .authority import AuthorityDenied
from .dictionary import Dictionary
from .errors import ArgumentError, CommandStateError, LinkError
from .ground import GroundSegment

log = logging.getLogger("groundops.app")

CLIENT_QUEUE = 2000
HEARTBEAT_S = 1.0
STREAM_BATCH = 256
"""Most messages in one ``batch`` frame of the live stream."""
FANOUT_PERIOD_S = 0.01
"""Shortest time between two hand-overs of live messages to the event loop [s]. A message
after a quiet spell goes at once; under a flood (2,000 TM packets/s) they go in batches of about
20, so the ingest thread wakes the loop (a syscall and a GIL hand-over) 100 times a second at
most instead of once per packet."""
VIEW_FEED_PERIOD_S = 0.025
"""The 3D view is fed at most one message per housekeeping packet kind in this time [s] (40 Hz,
twice its 20 Hz frame rate); the newest message of a window is handed over at its end, so the
view still always shows the latest telemetry. ORBIT (its flown track) is never thinned."""
_VIEW_UNTHINNED = frozenset({"ORBIT"})
# Live messages are trees the ground builds: no circular check (a third of the encoding time).
_STREAM_JSON = json.JSONEncoder(separators=(",", ":"), ensure_ascii=False, check_circular=False)


_HEAP_FROZEN = False


def _freeze_startup_heap() -> None:
    """Move everything alive after start-up out of the cyclic GC's sight (``gc.freeze``).

    The server's start-up heap (FastAPI, pydantic, numpy, the 3D view's scene, the dictionary:
    some 10^5 objects) never becomes garbage, yet every full collection walked all of it: a
    pause of tens of milliseconds with the GIL held, which every request and the ingest thread
    waited for. Frozen, a full collection walks only what was allocated since. Once per
    process (a test process creating many apps would otherwise pin each one's cycles).
    """
    global _HEAP_FROZEN
    if _HEAP_FROZEN:
        return
    _HEAP_FROZEN = True
    gc.collect()
    gc.freeze()


def web_dir() -> Path:
    """The console's static files: ``web/`` of a source checkout, or the installed copy."""
    here = Path(__file__).resolve().parent
    for candidate in (here.parent / "web", here / "_web"):
        if (candidate / "index.html").is_file():
            return candidate
    raise FileNotFoundError("the web console files are missing; reinstall groundops")


@dataclass
class ServerConfig:
    """What the server needs to start."""

    dictionary: Dictionary
    authenticator: Authenticator
    vehicle: str = "lander"
    connect: list[str] = field(default_factory=list)
    listen: list[str] = field(default_factory=list)
    zenoh_mode: str = "peer"
    archive_dir: Path | None = None
    viser_url: str | None = None
    viser_port: int | None = None
    view: Any = None  # groundops.view3d.LanderView, fed from telemetry when given
    procedures_dir: Path | None = None  # None: the repository's procedures/
    release_expiry_s: float | None = None  # None: DEFAULT_WINDOWS_S["awaiting_release"] (600 s)


class _Client:
    """One WebSocket client's bounded queue of serialised messages (at most CLIENT_QUEUE).

    When it is full, the oldest TM packet that has a newer one of the same packet queued is
    dropped (so the latest of every packet is kept), counted in ``dropped``, which heartbeats
    report. Events, alarms, commands and link changes are never dropped: a client so far behind
    that the queue holds nothing else is closed (1013, try again later), and the console
    reconnects to a fresh snapshot.
    """

    def __init__(self) -> None:
        self.queue: deque[tuple[str | None, str]] = deque()   # (TM packet name or None, JSON)
        self._tm_queued: dict[str, int] = {}                   # queued TM messages per packet
        self.ready = asyncio.Event()
        self.dropped = 0
        self.overflow = False

    def offer(self, packet: str | None, text: str) -> None:
        q, counts = self.queue, self._tm_queued
        if len(q) >= CLIENT_QUEUE:
            victim = next((i for i, (p, _t) in enumerate(q) if p is not None and counts[p] > 1),
                          None)
            if victim is None:   # every queued packet is the latest of its kind: oldest TM
                victim = next((i for i, (p, _t) in enumerate(q) if p is not None), None)
            if victim is None:
                self.overflow = True
                self.ready.set()
                return
            counts[q[victim][0]] -= 1
            del q[victim]
            self.dropped += 1
        q.append((packet, text))
        if packet is not None:
            counts[packet] = counts.get(packet, 0) + 1
        self.ready.set()

    def pop(self) -> str:
        """The oldest queued message (JSON text)."""
        packet, text = self.queue.popleft()
        if packet is not None:
            self._tm_queued[packet] -= 1
        return text


class Hub:
    """Fan-out of live messages from the ingest thread to WebSocket clients.

    Messages are handed over in batches: one ``call_soon_threadsafe`` (a syscall that also gives
    up the GIL) per batch, at most one batch per :data:`FANOUT_PERIOD_S`, and each message is
    serialised once for all clients (a housekeeping message arrives serialised:
    :class:`~groundops._tm_json.TmMessage`).
    """

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop = loop
        self.clients: set[_Client] = set()
        self._pending: list[dict[str, Any]] = []
        self._scheduled = False          # a hand-over to the loop is on its way
        self._last_fanout = -1e9         # loop.time() of the last fan-out
        self._lock = threading.Lock()

    def publish_threadsafe(self, msg: dict[str, Any]) -> None:
        """Called on the ingest thread: hand over to the loop and return at once."""
        if msg.get("type") == "truth":
            return  # truth is for the 3D view and the archive, not the console
        with self._lock:
            self._pending.append(msg)
            if self._scheduled:
                return   # a fan-out is already on its way and will take this one too
            self._scheduled = True
        try:
            self.loop.call_soon_threadsafe(self._schedule)
        except RuntimeError:   # the loop is closed (server shutdown): nobody to stream to
            pass

    def _schedule(self) -> None:
        delay = self._last_fanout + FANOUT_PERIOD_S - self.loop.time()
        if delay > 0:
            self.loop.call_later(delay, self._fanout)
        else:
            self._fanout()

    def _fanout(self) -> None:
        self._last_fanout = self.loop.time()
        with self._lock:
            batch, self._pending = self._pending, []
            self._scheduled = False
        if not self.clients:
            return
        for msg in batch:
            text = getattr(msg, "stream_text", None)
            if text is None:
                try:
                    text = _STREAM_JSON.encode(msg)
                except (TypeError, ValueError, RecursionError):
                    log.exception("live message of type %r is not JSON; not streamed",
                                  msg.get("type"))
                    continue
            packet = str(msg.get("packet")) if msg.get("type") == "tm" else None
            for c in self.clients:
                if not c.overflow:
                    c.offer(packet, text)


class _ViewFeed:
    """Feeds a ground listener (the 3D view's) housekeeping at most once per packet kind per
    :data:`VIEW_FEED_PERIOD_S`; every other message at once.

    Called on the ingest thread; a message held back is the newest of its kind and reaches the
    listener from the event loop at the end of its window. The view draws 20 frames a second
    and keeps only the newest input, so at 2,000 packets/s this saves the ingest thread a view
    update (and the view's pusher a wake-up) for nearly every packet.
    """

    def __init__(self, listener: Any, loop: asyncio.AbstractEventLoop,
                 period_s: float = VIEW_FEED_PERIOD_S) -> None:
        self._listener, self._loop, self._period = listener, loop, period_s
        self._lock = threading.Lock()
        self._next_ok: dict[str, float] = {}     # packet -> monotonic time it may go again
        self._held: dict[str, dict[str, Any]] = {}
        self._flush_due = False

    def __call__(self, msg: dict[str, Any]) -> None:
        packet = msg.get("packet") if msg.get("type") == "tm" else None
        if isinstance(packet, str) and packet not in _VIEW_UNTHINNED:
            now = time.monotonic()
            with self._lock:
                due = self._next_ok.get(packet, 0.0)
                if now < due:
                    self._held[packet] = msg
                    if self._flush_due:
                        return
                    self._flush_due = True
                else:
                    self._next_ok[packet] = now + self._period
                    self._held.pop(packet, None)
                    due = None
            if due is not None:
                try:
                    self._loop.call_soon_threadsafe(self._loop.call_later, due - now,
                                                    self._flush)
                except RuntimeError:   # loop closed at shutdown
                    pass
                return
        self._listener(msg)

    def _flush(self) -> None:
        """Event loop: hand over the held messages whose window is over; re-arm for the rest."""
        now = time.monotonic()
        with self._lock:
            ready = [m for p, m in self._held.items() if now >= self._next_ok.get(p, 0.0)]
            for m in ready:
                p = m["packet"]
                del self._held[p]
                self._next_ok[p] = now + self._period
            later = min((self._next_ok[p] for p in self._held), default=None)
            self._flush_due = later is not None
        for m in ready:
            try:
                self._listener(m)
            except Exception:  # noqa: BLE001 - as GroundSegment._emit: never break the loop
                log.exception("3D view listener failed")
        if later is not None:
            self._loop.call_later(max(0.0, later - now), self._flush)


class _AuditMutations:
    """ASGI middleware: who did what, when, from where, for every request that can change
    something (not GET, HEAD, OPTIONS), recorded as the response starts (before the client can
    see it, so a read of the audit trail right after a request finds it).

    Plain ASGI rather than ``@app.middleware("http")``: Starlette's BaseHTTPMiddleware wraps
    every request, GETs included, in a task and a memory stream, which was about a third of the
    server's CPU time for a simple GET under load.
    """

    def __init__(self, app: Any) -> None:
        self.app = app

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] != "http" or scope["method"] in ("GET", "HEAD", "OPTIONS"):
            await self.app(scope, receive, send)
            return

        async def send_audited(message: dict[str, Any]) -> None:
            if message["type"] == "http.response.start":
                g = getattr(scope["app"].state, "ground", None)
                if g is not None:
                    request = Request(scope)
                    state = scope.get("state", {})
                    user = state.get("user")
                    g.audit.record(user=user.name if user is not None else None,
                                   client=request.client.host if request.client else None,
                                   method=request.method, path=request.url.path,
                                   status=message["status"], **state.get("audit", {}))
            await send(message)

        await self.app(scope, receive, send_audited)


class CommandRequest(BaseModel):
    """``POST /api/commands`` body."""

    name: str = Field(description="Command name from GET /api/commands")
    args: dict[str, Any] = Field(default_factory=dict, description="Argument values by name")
    override_interlocks: bool | list[str] | None = Field(
        default=None, description="Flight directors: transmit although these transmission "
        "interlocks (names, or true for all) are violated; recorded and audited")


class ReleaseRequest(BaseModel):
    """``POST /api/commands/{id}/release`` body (optional)."""

    override_interlocks: bool | list[str] | None = Field(
        default=None, description="Transmit although these interlocks (names, or true for all) "
        "are violated; recorded and audited")


class PlanRequest(BaseModel):
    """``POST /api/planner/{name}`` body."""

    od: dict[str, Any] | None = Field(
        default=None, description="OD state {t_ns, r_I_m [3], v_I_mps [3]}; omitted: the latest "
        "truth from the sim plus a draw of the paper's OD errors")
    od_seed: int = Field(default=0, description="Seed of the OD error draw (when od is omitted)")
    options: dict[str, Any] = Field(default_factory=dict, description="Planner options")


class SimctlRequest(BaseModel):
    """``POST /api/simctl`` body: ``op`` plus the op's fields (see docs/api.md)."""

    model_config = {"extra": "allow"}
    op: str


def create_app(config: ServerConfig) -> FastAPI:
    """Build the FastAPI app for one vehicle."""
    auth = config.authenticator

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        ground = GroundSegment(config.dictionary, vehicle=config.vehicle, connect=config.connect,
                               listen=config.listen, zenoh_mode=config.zenoh_mode,
                               archive_dir=config.archive_dir,
                               command_windows_s=None if config.release_expiry_s is None else
                               {"awaiting_release": config.release_expiry_s})
        hub = Hub(asyncio.get_running_loop())
        ground.add_listener(hub.publish_threadsafe)
        if config.view is not None:
            from .view3d import view_listener

            ground.add_listener(_ViewFeed(view_listener(config.view), hub.loop))
        await run_in_threadpool(ground.start)
        app.state.ground, app.state.hub = ground, hub
        app.state.procedures = ProcedureManager(ground, config.procedures_dir,
                                                hub.publish_threadsafe)
        _freeze_startup_heap()
        try:
            yield
        finally:
            for run in app.state.procedures.runs.values():
                if not run.done:
                    run.abort()
            await run_in_threadpool(ground.stop)

    app = FastAPI(title="groundops", version="0.1.0", lifespan=lifespan,
                  description="Mission-operations ground segment for a lunar lander. "
                              "Contract: docs/api.md.")
    app.include_router(login_router(auth))
    reader = Depends(auth.dependency("read"))
    operator = Depends(auth.dependency("command"))
    releaser = Depends(auth.dependency("release"))
    conductor = Depends(auth.dependency("simctl"))

    def ground_of(request: Request) -> GroundSegment:
        return request.app.state.ground

    app.add_middleware(_AuditMutations)

    @app.get("/api/audit", tags=["session"])
    def audit(request: Request, user: str | None = None, path_prefix: str | None = None,
              since_ns: int | None = None, limit: int = Query(1000, ge=1, le=100_000),
              _u: User = Depends(auth.dependency("authority"))) -> list[dict[str, Any]]:
        """The audit trail (flight directors), newest first: who did what, when, from where."""
        return ground_of(request).audit.query(user=user, path_prefix=path_prefix,
                                              since_ns=since_ns, limit=limit)

    app.include_router(procedures_router(auth, ground_of,
                                         lambda request: request.app.state.procedures))
    app.include_router(console_router(auth, ground_of, view=config.view))

    @app.exception_handler(ArgumentError)
    async def _argument_error(_request: Request, exc: ArgumentError) -> JSONResponse:
        return JSONResponse(status_code=422, content={"detail": {
            "message": exc.message, "argument": exc.argument, "rule": exc.rule}})

    @app.exception_handler(InterlockError)
    async def _interlock_error(_request: Request, exc: InterlockError) -> JSONResponse:
        # Any route that ends up transmitting: a violated interlock is a conflict, not bad input.
        return JSONResponse(status_code=409, content={"detail": exc.as_dict()})

    from fastapi.exceptions import RequestValidationError

    @app.exception_handler(RequestValidationError)
    async def _validation_error(_request: Request, exc: RequestValidationError) -> JSONResponse:
        # FastAPI's own handler echoes the input, and fails (500) when that is not UTF-8 or
        # holds NaN/inf (strict JSON): send where and what only.
        return JSONResponse(status_code=422, content={"detail": [
            {"loc": [x if isinstance(x, (int, str)) else str(x) for x in e.get("loc", ())],
             "msg": str(e.get("msg", "invalid value")), "type": str(e.get("type", ""))}
            for e in exc.errors()]})

    @app.get("/api/health", tags=["session"])
    def health(request: Request) -> dict[str, Any]:
        """Server and link status (no login needed)."""
        g = ground_of(request)
        return {"status": "ok", "vehicle": g.vehicle,
                "link": {"status": g.link_status, "since_ns": g.link_since_ns},
                "archive": str(g.archive.path) if g.archive else None}

    @app.get("/api/config", tags=["session"])
    def get_config() -> dict[str, Any]:
        """What the console needs to set itself up (no login needed)."""
        d = config.dictionary
        return {"vehicle": config.vehicle, "viser_url": config.viser_url,
                "viser_port": config.viser_port, "modes": list(d.modes),
                "mode_parameter": "gnc_mode",
                "display": {"attitude": ["q_BI_w", "q_BI_x", "q_BI_y", "q_BI_z"],
                            "rates": ["rate_x_dps", "rate_y_dps", "rate_z_dps"]},
                "mode_graph": [{"from": t.from_mode, "to": t.to_mode, "kind": t.kind,
                                "trigger": t.trigger, "command": t.command or
                                ("SET_MODE" if t.kind == "commanded" else None)}
                               for t in d.mode_graph]}

    # -- commands -----------------------------------------------------------------------------
    @app.get("/api/commands", tags=["commands"])
    def list_commands(_u: User = reader) -> list[dict[str, Any]]:
        """The command catalogue from the dictionary."""
        return [{**c.describe(), "interlocks": [i.describe() for i in config.dictionary.interlocks
                                                 if c.name in i.commands]}
                for c in config.dictionary.commands.values()]

    def _override(value: bool | list[str] | None, user: User,
                  audit: dict[str, Any]) -> bool | list[str] | None:
        # The override privilege is checked here; the commander records and applies it.
        if not value:
            return None
        audit["override_interlocks"] = value
        if not role_allows(user.role, "override_interlock"):
            who = ", ".join(r.value for r in roles_allowed("override_interlock"))
            raise HTTPException(403, f"overriding transmission interlocks needs role {who}; "
                                     f"{user.name} is {user.role.value}: ask a flight director, "
                                     "or send the command once its interlocks hold")
        return value

    def _overridden(g: GroundSegment, rec: Any, user: User, audit: dict[str, Any]) -> None:
        names = [i["name"] for i in rec.interlocks if i["status"] == "overridden"]
        if not names:
            return
        audit["interlocks_overridden"] = names
        what = "; ".join(v["message"] for i in rec.interlocks if i["status"] == "overridden"
                         for v in i["violations"])
        log.warning("interlock(s) %s of %s #%d overridden by %s", names, rec.name, rec.id,
                    user.name)
        g._ground_event("INTERLOCK_OVERRIDE", "medium", f"{user.name} overrode interlock(s) "
                        f"{', '.join(names)} of {rec.name} #{rec.id}: {what}")

    @app.post("/api/commands", status_code=201, tags=["commands"])
    def send_command(body: CommandRequest, request: Request,
                     user: User = operator) -> dict[str, Any]:
        """Validate and send a command (critical ones wait for a flight director's release).
        While someone else holds command authority (a running procedure, or a user), 409
        unless the holder consented or the sender is a flight director."""
        g = ground_of(request)
        audit = request.scope.setdefault("state", {})["audit"] = {"command": body.name,
                                                                  "args": body.args}
        override = _override(body.override_interlocks, user, audit)
        try:
            g.authority.check_command(user.name, role_allows(user.role, "authority"))
        except AuthorityDenied as exc:
            raise HTTPException(409, str(exc)) from exc
        try:
            if override is None:
                rec = g.send_command(body.name, body.args, user=user.name)
            else:
                rec = g.commander.submit(body.name, body.args, user=user.name, mode=g.store.mode,
                                         override_interlocks=override)
        except LinkError as exc:
            raise HTTPException(503, str(exc)) from exc
        except InterlockError as exc:
            audit["interlocks_violated"] = exc.interlocks
            raise HTTPException(409, exc.as_dict()) from exc
        _overridden(g, rec, user, audit)
        log.info("command %s %s by %s -> #%d", body.name, body.args, user.name, rec.id)
        return rec.as_dict()

    @app.get("/api/commands/history", tags=["commands"])
    def command_history(request: Request, limit: int = Query(100, ge=1, le=10_000),
                        _u: User = reader) -> list[dict[str, Any]]:
        """Commands sent in this session, newest first."""
        return ground_of(request).commander.history(limit)

    @app.get("/api/commands/{command_id}", tags=["commands"])
    def get_command(command_id: int, request: Request, _u: User = reader) -> dict[str, Any]:
        """One command with every verification stage."""
        try:
            return ground_of(request).commander.get(command_id).as_dict()
        except KeyError:
            raise HTTPException(404, f"no command {command_id}; see GET /api/commands/history")

    @app.post("/api/commands/{command_id}/release", tags=["commands"])
    def release_command(command_id: int, request: Request, body: ReleaseRequest | None = None,
                        user: User = releaser) -> dict[str, Any]:
        """Release a held critical command (a flight director other than the sender). Its
        transmission interlocks are checked now: 409 (the command stays held) when one is
        violated, unless ``override_interlocks`` covers it."""
        g = ground_of(request)
        audit = request.scope.setdefault("state", {})["audit"] = {"release": command_id}
        override = _override(body.override_interlocks if body else None, user, audit)
        try:
            rec = g.commander.release(command_id, user=user.name, override_interlocks=override)
        except KeyError:
            raise HTTPException(404, f"no command {command_id}")
        except CommandStateError as exc:
            raise HTTPException(409, str(exc)) from exc
        except InterlockError as exc:
            audit["interlocks_violated"] = exc.interlocks
            raise HTTPException(409, exc.as_dict()) from exc
        _overridden(g, rec, user, audit)
        log.info("command #%d released by %s", command_id, user.name)
        return rec.as_dict()

    @app.post("/api/commands/{command_id}/retry", tags=["commands"])
    def retry_command(command_id: int, request: Request,
                      user: User = operator) -> dict[str, Any]:
        """Send a timed-out command again as the same packet (the vehicle rejects it as a
        duplicate if it had executed the first attempt). The ground never retries by itself."""
        g = ground_of(request)
        try:
            g.authority.check_command(user.name, role_allows(user.role, "authority"))
        except AuthorityDenied as exc:
            raise HTTPException(409, str(exc)) from exc
        try:
            rec = g.retry_command(command_id, user=user.name)
        except KeyError:
            raise HTTPException(404, f"no command {command_id}; see GET /api/commands/history")
        except CommandStateError as exc:
            raise HTTPException(409, str(exc)) from exc
        except LinkError as exc:
            raise HTTPException(503, str(exc)) from exc
        log.info("command #%d retried by %s", command_id, user.name)
        return rec.as_dict()

    # -- telemetry ----------------------------------------------------------------------------
    @app.get("/api/parameters", tags=["telemetry"])
    def parameters(request: Request, _u: User = reader) -> list[dict[str, Any]]:
        """Current value of every parameter, with limit state and staleness."""
        return ground_of(request).store.parameter_list(time.time_ns())

    @app.get("/api/parameters/{name}", tags=["telemetry"])
    def parameter(name: str, request: Request, _u: User = reader) -> dict[str, Any]:
        """Current value of one parameter."""
        try:
            return ground_of(request).store.parameter(name, time.time_ns())
        except KeyError:
            raise HTTPException(404, f"no parameter '{name}'; GET /api/parameters lists them")

    @app.get("/api/parameters/{name}/history", tags=["telemetry"])
    def parameter_history(name: str, request: Request, start_ns: int | None = None,
                          end_ns: int | None = None, limit: int = Query(10_000, ge=1,
                                                                        le=1_000_000),
                          _u: User = reader) -> dict[str, Any]:
        """Samples of one parameter from the archive, oldest first."""
        g = ground_of(request)
        try:
            samples = g.parameter_history(name, start_ns=start_ns, end_ns=end_ns, limit=limit)
        except KeyError:
            raise HTTPException(404, f"no parameter '{name}'; GET /api/parameters lists them")
        return {"name": name, "unit": config.dictionary.parameters[name].unit,
                "samples": samples}

    @app.get("/api/link", tags=["telemetry"])
    def link(request: Request, _u: User = reader) -> dict[str, Any]:
        """Link status (AOS/LOS from liveliness) and TM counts, gaps and losses."""
        return ground_of(request).link()

    @app.get("/api/events", tags=["telemetry"])
    def events(request: Request, limit: int = Query(200, ge=1, le=2000),
               _u: User = reader) -> list[dict[str, Any]]:
        """Onboard and ground events, newest first."""
        return ground_of(request).store.event_list(limit)

    @app.get("/api/alarms", tags=["telemetry"])
    def alarms(request: Request, include_cleared: bool = False,
               _u: User = reader) -> list[dict[str, Any]]:
        """Limit alarms, newest first."""
        return ground_of(request).store.alarm_list(include_cleared=include_cleared)

    @app.post("/api/alarms/{alarm_id}/ack", tags=["telemetry"])
    def ack_alarm(alarm_id: int, request: Request, user: User = operator) -> dict[str, Any]:
        """Acknowledge an alarm."""
        g = ground_of(request)
        try:
            alarm = g.store.acknowledge(alarm_id, user.name, time.time_ns())
        except KeyError:
            raise HTTPException(404, f"no alarm {alarm_id}")
        d = alarm.as_dict()
        g._emit({"type": "alarm", **d})
        return d

    # -- flight dynamics ----------------------------------------------------------------------
    @app.post("/api/planner/{name}", tags=["flight dynamics"])
    def plan_manoeuvre(name: str, body: PlanRequest, request: Request,
                       _u: User = reader) -> dict[str, Any]:
        """Plan POI, CRC or DOI from an OD state; returns the manoeuvre and its telecommands."""
        import numpy as np

        from .planner import OdState, PlannerError, od_from_truth, plan

        g = ground_of(request)
        try:
            if body.od is not None:
                od = OdState.from_dict(body.od)
            else:
                if g.last_truth is None:
                    raise HTTPException(409, "no truth from the sim yet to build an OD state; "
                                             "pass 'od' explicitly")
                od = od_from_truth(g.last_truth, np.random.default_rng(body.od_seed))
            man = plan(name, od, **body.options)
        except PlannerError as exc:
            raise HTTPException(422, str(exc)) from exc
        return {"od": od.as_dict(), "manoeuvre": man.as_dict(),
                "commands": [{"name": "DV_CONFIGURE", "args": man.to_dv_configure_args()},
                             {"name": "DV_START", "args": man.to_dv_start_args()}]}

    @app.post("/api/predescent/plan", tags=["flight dynamics"])
    def predescent_plan(body: PlanRequest, request: Request,
                        _u: User = reader) -> dict[str, Any]:
        """The pre-descent telecommands (OD load, braking profile, target, terrain, LLRF
        checkout, arm, enter) from an OD state; ``options``: ``mass_kg`` (default: the vehicle's),
        ``llrf`` (1 or 2), ``thr_failed_mask`` (default: the latest telemetry's declared RCT
        failures; the plan is built for the thrust they leave)."""
        import numpy as np

        from .braking import BrakingError
        from .planner import OdState, PlannerError, od_from_truth
        from .predescent import build_plan

        g = ground_of(request)
        truth = g.last_truth
        if body.od is None and truth is None:
            raise HTTPException(409, "no truth from the sim yet to build an OD state; pass 'od'")
        try:
            od = (OdState.from_dict(body.od) if body.od is not None
                  else od_from_truth(truth, np.random.default_rng(body.od_seed)))
            options = dict(body.options)
            mass = float(options.pop("mass_kg", truth["mass_kg"] if truth else 0.0))
            llrf = int(options.pop("llrf", 1))
            declared = g.store.values.get("thr_failed_mask")
            mask = int(options.pop("thr_failed_mask", (declared.value if declared is not None
                                                       else None) or 0))
            if options:
                raise PlannerError(f"unknown option(s) {', '.join(sorted(options))}; "
                                   "use mass_kg, llrf, thr_failed_mask")
            result = build_plan(od, mass_kg=mass, llrf=llrf, thr_failed_mask=mask)
        except (PlannerError, BrakingError, ValueError) as exc:
            raise HTTPException(422, str(exc)) from exc
        return result.as_dict()

    # -- sim control --------------------------------------------------------------------------
    @app.post("/api/simctl", tags=["simulation"])
    def simctl(body: SimctlRequest, request: Request, user: User = conductor) -> dict[str, Any]:
        """Test-conductor requests to the onboard sim (reset, speed, pause, step, fault)."""
        req = body.model_dump()
        request.scope.setdefault("state", {})["audit"] = {"simctl": req}
        log.info("simctl %s by %s", req, user.name)
        return ground_of(request).simctl(req)

    # -- live stream --------------------------------------------------------------------------
    @app.websocket("/api/stream")
    async def stream(ws: WebSocket, user: User = Depends(auth.dependency("read")),
                     batch: bool = False) -> None:
        # Only the console's own origin (a page elsewhere must not ride a user's token).
        origin = ws.headers.get("origin")
        if origin is not None and origin.split("://", 1)[-1] != ws.headers.get("host"):
            await ws.close(code=1008, reason="cross-origin WebSocket refused")
            return
        await ws.accept()
        g: GroundSegment = ws.app.state.ground
        hub: Hub = ws.app.state.hub
        client = _Client()
        now = time.time_ns()
        await ws.send_json({"type": "snapshot", "user": user.name,
                            "parameters": g.store.parameter_list(now),
                            "events": g.store.event_list(200), "alarms": g.store.alarm_list(),
                            "commands": g.commander.history(50), "link": g.link()})
        hub.clients.add(client)
        last_beat = time.monotonic()
        try:
            while not client.overflow:
                if not client.queue:
                    client.ready.clear()
                    # asyncio.timeout, not wait_for: no Task per wait (one wait per fan-out).
                    with contextlib.suppress(TimeoutError):
                        async with asyncio.timeout(HEARTBEAT_S):
                            await client.ready.wait()
                # Heartbeats also while busy, so a decimated client learns of it ('dropped').
                if not client.queue or time.monotonic() - last_beat >= HEARTBEAT_S:
                    last_beat = time.monotonic()
                    await ws.send_json({"type": "heartbeat", "ground_ns": time.time_ns(),
                                        "dropped": client.dropped, "link": g.link()})
                    continue
                if batch and len(client.queue) > 1:
                    # One frame for what is queued (``batch=true``, the console): a frame costs
                    # the server a send and the page a task, whatever its size.
                    texts = [client.pop() for _ in range(min(len(client.queue), STREAM_BATCH))]
                    await ws.send_text('{"type":"batch","messages":[' + ",".join(texts) + "]}")
                else:
                    await ws.send_text(client.pop())
            await ws.close(code=1013, reason=f"too slow: {CLIENT_QUEUE} events, alarms or "
                           "commands are waiting; reconnect for a fresh snapshot")
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            hub.clients.discard(client)

    with contextlib.suppress(FileNotFoundError):
        app.mount("/", StaticFiles(directory=web_dir(), html=True), name="web")
    return app
