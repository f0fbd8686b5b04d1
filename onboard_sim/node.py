"""The onboard sim as a zenoh node: the vehicle on the bus, paced against the wall clock.

One thread owns the :class:`~onboard_sim.simulation.Simulation`. zenoh callbacks only enqueue
(telecommands, sim-control requests); the owner thread drains that queue between scheduler runs,
so acceptance of a telecommand happens within a millisecond or so of its arrival, and execution at
the next flight-software cycle.

Pacing is separate from physics: ``speed`` is simulation seconds per wall second (``inf`` for
unthrottled), and pause / single step freeze or advance simulation time without changing it.
"""

from __future__ import annotations

import json
import logging
import math
import os
import queue
import threading
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import zenoh

from groundops.bus import Keys, open_session
from groundops.dictionary import Dictionary

from .errors import OnboardSimError
from .simulation import Simulation

log = logging.getLogger("onboard_sim.node")

#: At unthrottled speed, simulation time run between two looks at the inbox.
MAX_SPEED_CHUNK_NS = 50_000_000
#: When the vehicle cannot keep up with the asked speed, it drops the backlog beyond this.
MAX_BACKLOG_NS = 1_000_000_000


@dataclass
class _Request:
    body: dict[str, Any]
    done: threading.Event = field(default_factory=threading.Event)
    reply: dict[str, Any] | None = None


class SimNode:
    """The onboard simulation joined to zenoh.

    Args:
        vehicle: Vehicle id of the key space.
        listen: zenoh endpoints to listen on.
        connect: zenoh endpoints to connect to.
        zenoh_mode: ``peer`` or ``client`` (of a router).
        scenario: Scenario to start with.
        seed: Seed of the run.
        speed: Simulation seconds per wall second; ``math.inf`` for unthrottled.
        dictionary: The spacecraft dictionary (default: the packaged one).
    """

    def __init__(self, *, vehicle: str = "lander", listen: list[str] | None = None,
                 connect: list[str] | None = None, zenoh_mode: str = "peer",
                 scenario: str = "lunar-orbit", seed: int = 0,
                 speed: float = 1.0, dictionary: Dictionary | None = None) -> None:
        self.keys = Keys(vehicle)
        self.listen, self.connect = listen or [], connect or []
        self.zenoh_mode = zenoh_mode
        self._inbox: queue.Queue[tuple[str, Any]] = queue.Queue()
        self._stop = threading.Event()
        self._tm_pub: zenoh.Publisher | None = None
        self._truth_pub: zenoh.Publisher | None = None
        self.tm_sent = 0
        self.overruns = 0
        self.sim = Simulation(scenario, seed, dictionary=dictionary, send_tm=self._publish_tm,
                              send_truth=self._publish_truth)
        self.speed = speed
        self.paused = False
        self._anchor(time.monotonic())

    # -- pacing -------------------------------------------------------------------------------
    def _anchor(self, now: float) -> None:
        self._wall0, self._sim0 = now, self.sim.time_ns

    def _target_ns(self, now: float) -> int:
        if self.paused:
            return self.sim.time_ns
        if math.isinf(self.speed):
            return self.sim.time_ns + MAX_SPEED_CHUNK_NS
        target = self._sim0 + int((now - self._wall0) * self.speed * 1e9)
        if target - self.sim.time_ns > MAX_BACKLOG_NS:
            # The vehicle cannot run this fast here: slip the anchor rather than run away.
            self.overruns += 1
            self._anchor(now)
            self._sim0 = target = self.sim.time_ns + MAX_BACKLOG_NS
        return target

    def _wait_s(self, now: float) -> float:
        if self.paused:
            return 0.2
        if math.isinf(self.speed):
            return 0.0
        due = self._wall0 + (self.sim.scheduler.next_due_ns - self._sim0) / (self.speed * 1e9)
        return min(0.2, max(0.0, due - now))

    # -- bus ----------------------------------------------------------------------------------
    def _publish_tm(self, packet: bytes) -> None:
        if self._tm_pub is not None:
            self._tm_pub.put(packet)
            self.tm_sent += 1

    def _publish_truth(self, truth: dict) -> None:
        if self._truth_pub is not None:
            self._truth_pub.put(json.dumps(truth, separators=(",", ":")).encode())

    def _on_tc(self, sample: zenoh.Sample) -> None:
        self._inbox.put(("tc", sample.payload.to_bytes()))

    def _serve_simctl(self, queryable: zenoh.Queryable) -> None:
        # Channel mode on its own thread: replies are sent here, never inside a zenoh callback.
        while not self._stop.is_set():
            try:
                query = queryable.recv()
            except Exception:  # noqa: BLE001 - the queryable is closed on shutdown
                return
            with query:
                try:
                    body = json.loads(query.payload.to_bytes() if query.payload else b"{}")
                    if not isinstance(body, dict):
                        raise ValueError("the request must be a JSON object")
                except ValueError as exc:
                    reply = {"ok": False, "message": f"bad sim-control request: {exc}"}
                else:
                    req = _Request(body)
                    self._inbox.put(("ctl", req))
                    if not req.done.wait(10.0):
                        reply = {"ok": False, "message": "the sim did not answer within 10 s"}
                    else:
                        reply = req.reply or {"ok": False, "message": "no reply"}
                query.reply(query.key_expr, json.dumps(reply).encode())

    # -- sim control --------------------------------------------------------------------------
    def control(self, body: dict[str, Any]) -> dict[str, Any]:
        """Apply one sim-control request (runs on the owner thread). Returns the JSON reply."""
        op = body.get("op")
        try:
            if op == "reset":
                self.sim.reset(str(body.get("scenario", self.sim.scenario)),
                               int(body.get("seed", self.sim.seed)))
                self._anchor(time.monotonic())
                msg = f"reset to {self.sim.scenario} with seed {self.sim.seed}"
            elif op == "speed":
                factor = body.get("factor")
                speed = math.inf if factor == "max" else float(factor)
                if not (speed > 0):
                    raise ValueError("speed must be a positive number or 'max'")
                self.speed = speed
                self._anchor(time.monotonic())
                msg = f"speed {'max' if math.isinf(speed) else speed}"
            elif op == "pause":
                self.paused = True
                msg = "paused"
            elif op == "resume":
                self.paused = False
                self._anchor(time.monotonic())
                msg = "running"
            elif op == "step":
                count = int(body.get("count", 1))
                if not 1 <= count <= 100_000:
                    raise ValueError("count must be 1..100000 flight-software cycles")
                self.sim.step_cycles(count)
                self._anchor(time.monotonic())
                msg = f"stepped {count} cycle(s)"
            elif op == "fault":
                fault = str(body.get("fault"))
                params = body.get("params") or {}
                if not isinstance(params, dict):
                    raise ValueError("params must be an object")
                self.sim.spacecraft.inject_fault(fault, **params)
                msg = f"fault {fault} {params}"
            elif op == "status":
                msg = "status"
            else:
                raise ValueError(f"unknown op {op!r}; use reset, speed, pause, resume, step, "
                                 "fault or status")
        except (OnboardSimError, ValueError, TypeError, KeyError, OverflowError) as exc:
            return {"ok": False, "message": str(exc), "state": self.state()}
        return {"ok": True, "message": msg, "state": self.state()}

    def state(self) -> dict[str, Any]:
        """Sim state for sim-control replies."""
        st = asdict(self.sim.status())
        st.update(speed="max" if math.isinf(self.speed) else self.speed, paused=self.paused,
                  tm_sent=self.tm_sent, overruns=self.overruns,
                  known_faults=list(getattr(self.sim.spacecraft, "known_faults", ())))
        return st

    # -- main loop ----------------------------------------------------------------------------
    def stop(self) -> None:
        """Ask :meth:`run` to return."""
        self._stop.set()
        self._inbox.put(("wake", None))

    def run(self, *, parent_pid: int | None = None) -> None:
        """Join zenoh and run until :meth:`stop` (or the parent process disappears)."""
        session = open_session(listen=self.listen, connect=self.connect, mode=self.zenoh_mode)
        try:
            self._tm_pub = session.declare_publisher(
                self.keys.tm, congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE, priority=zenoh.Priority.DATA_HIGH)
            self._truth_pub = session.declare_publisher(
                self.keys.truth, congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE)
            session.declare_subscriber(self.keys.tc, self._on_tc)
            queryable = session.declare_queryable(self.keys.simctl)
            threading.Thread(target=self._serve_simctl, args=(queryable,), daemon=True,
                             name="simctl").start()
            token = session.liveliness().declare_token(self.keys.alive("onboard_sim"))
            log.info("onboard sim up: %s, seed %d", self.sim.scenario, self.sim.seed)
            self._anchor(time.monotonic())
            self._loop(parent_pid)
            token.undeclare()
        finally:
            self._tm_pub = self._truth_pub = None
            session.close()

    def _loop(self, parent_pid: int | None) -> None:
        last_parent_check = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            self.sim.advance_to(self._target_ns(now))
            if parent_pid is not None and now - last_parent_check > 0.5:
                last_parent_check = now
                if os.getppid() != parent_pid:
                    log.warning("parent process %d is gone; stopping", parent_pid)
                    return
            try:
                kind, item = self._inbox.get(timeout=self._wait_s(time.monotonic()))
            except queue.Empty:
                continue
            while True:
                if kind == "tc":
                    # Bring the vehicle to "now" so acceptance is stamped when the packet arrived.
                    self.sim.advance_to(self._target_ns(time.monotonic()))
                    self.sim.submit_tc(item)
                elif kind == "ctl":
                    item.reply = self.control(item.body)
                    item.done.set()
                try:
                    kind, item = self._inbox.get_nowait()
                except queue.Empty:
                    break
