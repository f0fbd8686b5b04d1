"""A lockstep rehearsal: the onboard :class:`~onboard_sim.simulation.Simulation` and a
:class:`~groundops.ground.GroundSegment` in one process, without zenoh or threads, advancing
together in simulation time.

Every TC packet the ground sends goes straight into the simulation's TC service; every TM packet
the simulation emits is ingested by the ground at once. Ground time is onboard time (no light
time, no wall clock), so a run is reproducible bit for bit and as fast as the machine: what
procedure tests, validation campaigns and Monte Carlo reruns use. The ground logic (commanding
stages, telemetry store, limits, archive) is the rehearsal's own.

Pacing: :attr:`LockstepRehearsal.speed` (default ``math.inf``: as fast as the machine) paces
:meth:`~LockstepRehearsal.advance_cycles` to at most ``speed`` onboard seconds per wall second,
counted from a pacing anchor (the first paced call after the speed was set), so an operator at
``groundops proc run --speed 1`` sees the vehicle at its real pace. Only simulation steps are
paced: while nothing steps the sim (a procedure waiting on a prompt) onboard time stands still.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

from .dictionary import Dictionary
from .dictionary import load as load_dictionary
from .ground import GroundSegment

TRUTH_PERIOD_NS = 1_000_000_000
"""Truth sample period of a lockstep rehearsal, ns (1 Hz: the archive's evidence)."""
SEQ_START = 0x100
"""First TC sequence count (fixed, so runs repeat bit for bit)."""
PACE_SLACK_S = 0.5
"""A paced rehearsal this far behind its pace (wall s) re-anchors instead of catching up."""


class LockstepRehearsal:
    """Sim and ground in lockstep.

    Args:
        scenario: Scenario name.
        seed: Seed of the run.
        archive_dir: MCAP archive directory (one file), or None.
        dictionary: Spacecraft dictionary (default: the packaged one).
        vehicle: Vehicle id.
        spacecraft: Start from this ``onboard_sim`` spacecraft instead of the scenario (a
            Monte Carlo run rerun as a rehearsal).
    """

    def __init__(self, scenario: str = "lunar-orbit", seed: int = 0, *,
                 archive_dir: Path | None = None, dictionary: Dictionary | None = None,
                 vehicle: str = "lander", spacecraft: Any = None) -> None:
        from onboard_sim.simulation import Simulation

        d = dictionary or load_dictionary()
        self.ground: GroundSegment | None = None
        self._early: list[tuple[str, Any, int]] = []   # what the sim emits while it boots
        self.sim = Simulation(scenario, seed, dictionary=d, send_tm=self._on_tm,
                              send_truth=self._on_truth, truth_period_ns=TRUTH_PERIOD_NS,
                              spacecraft=spacecraft)
        self.ground = GroundSegment(d, vehicle=vehicle, archive_dir=archive_dir,
                                    clock_ns=self.clock_ns, seq_start=SEQ_START)
        self.ground.start_local(self.sim.submit_tc, self.simctl)
        for kind, item, t in self._early:
            self.ground.ingest(kind, item, t)
        self._early.clear()
        self._closed = False
        self.speed: float = math.inf
        """Onboard seconds per wall second at most (``math.inf``: unpaced)."""
        self._pace_anchor: tuple[float, int, float] | None = None   # (speed, obt_ns, monotonic s)

    # -- clocks and stepping -------------------------------------------------------------------
    def clock_ns(self) -> int:
        """Ground clock = onboard time (Unix ns)."""
        sim = getattr(self, "sim", None)
        return sim.obt_ns if sim is not None else 0

    def advance(self, seconds: float) -> None:
        """Run ``seconds`` of simulation (rounded up to whole FSW cycles)."""
        cyc = self.sim.spacecraft.fsw_period_ns
        n = max(1, -(-int(round(seconds * 1e9)) // cyc))
        self.advance_cycles(n)

    def advance_cycles(self, count: int = 1) -> None:
        """Run ``count`` flight-software cycles, then let the ground check its timeouts."""
        self.sim.step_cycles(count)
        self.ground.commander.check_timeouts()
        if self.speed != math.inf:
            self._pace()

    def _pace(self) -> None:
        """Sleep until onboard time since the anchor is at most ``speed`` × wall time since it.

        A new anchor is taken when ``speed`` changed, and when the sim fell more than
        :data:`PACE_SLACK_S` behind (it stood still during a prompt, or the machine is slower
        than ``speed``): it then goes on at ``speed`` instead of racing to catch up."""
        obt, now = self.sim.obt_ns, time.monotonic()
        a = self._pace_anchor
        if a is None or a[0] != self.speed:
            self._pace_anchor = (self.speed, obt, now)
            return
        ahead_s = a[2] + (obt - a[1]) / 1e9 / self.speed - now
        if ahead_s > 0:
            time.sleep(ahead_s)
        elif ahead_s < -PACE_SLACK_S:
            self._pace_anchor = (self.speed, obt, now)

    def _on_tm(self, raw: bytes) -> None:
        self._deliver("tm", raw)

    def _on_truth(self, truth: dict[str, Any]) -> None:
        self._deliver("truth", truth)

    def _deliver(self, kind: str, item: Any) -> None:
        sim = getattr(self, "sim", None)
        t = sim.obt_ns if sim is not None else 0
        if self.ground is None:
            self._early.append((kind, item, t))
        else:
            self.ground.ingest(kind, item, t)

    # -- sim control (the node's requests, minus pacing) ----------------------------------------
    def simctl(self, body: dict[str, Any]) -> dict[str, Any]:
        """Sim-control requests: reset, step, fault, status; speed, pause and resume are
        accepted and have no effect (lockstep runs as fast as the machine)."""
        op = body.get("op")
        sim = self.sim
        try:
            if op == "reset":
                sim.reset(str(body.get("scenario", sim.scenario)), int(body.get("seed", sim.seed)))
                msg = f"reset to {sim.scenario} with seed {sim.seed}"
            elif op == "step":
                count = int(body.get("count", 1))
                if not 1 <= count <= 100_000:
                    raise ValueError("count must be 1..100000 flight-software cycles")
                self.advance_cycles(count)
                msg = f"stepped {count} cycle(s)"
            elif op == "fault":
                params = body.get("params") or {}
                if not isinstance(params, dict):
                    raise ValueError("params must be an object")
                sim.spacecraft.inject_fault(str(body.get("fault")), **params)
                msg = f"fault {body.get('fault')} {params}"
            elif op in ("speed", "pause", "resume", "status"):
                msg = f"{op} (lockstep: no pacing)"
            else:
                raise ValueError(f"unknown op {op!r}; use reset, speed, pause, resume, step, "
                                 "fault or status")
        except Exception as exc:  # noqa: BLE001 - same contract as the node: a reply, not a raise
            return {"ok": False, "message": str(exc), "state": self.state()}
        return {"ok": True, "message": msg, "state": self.state()}

    def state(self) -> dict[str, Any]:
        """Sim state (as the node reports it)."""
        from dataclasses import asdict

        st = asdict(self.sim.status())
        st.update(speed="lockstep", paused=False,
                  known_faults=list(getattr(self.sim.spacecraft, "known_faults", ())))
        return st

    def close(self) -> None:
        """Finish the archive file."""
        if not self._closed:
            self._closed = True
            assert self.ground is not None
            self.ground.stop()

    def __enter__(self) -> LockstepRehearsal:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
