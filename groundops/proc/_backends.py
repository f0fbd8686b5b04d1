"""Where a procedure's commands go and its telemetry comes from.

* :class:`LockstepBackend`: a :class:`groundops.lockstep.LockstepRehearsal` in the same process;
  waits step the simulation, so runs are deterministic and as fast as the machine (tests,
  validation campaigns).
* :class:`GroundBackend`: the server's live :class:`groundops.ground.GroundSegment`; waits poll
  in wall time while onboard time advances at the sim's pace.

Both expose the same methods (the runner's only view of the world).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

ASRUN_TOPIC = "/procedures/asrun"
"""Archive topic of as-run entries (schema ``groundops.AsRun``)."""


class _GroundCommon:
    """What both backends read from a GroundSegment."""

    ground: Any

    def value(self, name: str) -> Any:
        """Current engineering value (None before the first sample).

        Raises:
            KeyError: Not a parameter of the dictionary (message names the fix).
        """
        g = self.ground
        if name not in g.dictionary.parameters:
            raise KeyError(f"no telemetry parameter {name!r}; GET /api/parameters lists them")
        pv = g.store.values.get(name)
        return None if pv is None else pv.value

    def truth(self) -> dict[str, Any] | None:
        """The latest truth sample from the sim (flight dynamics' stand-in), or None."""
        return self.ground.last_truth

    def send(self, name: str, args: dict[str, Any], *, user: str) -> dict[str, Any]:
        """Submit a command (raises ArgumentError when the ground refuses it)."""
        return self.ground.send_command(name, args, user=user).as_dict()

    def command(self, command_id: int) -> dict[str, Any]:
        """The command's record."""
        return self.ground.commander.get(command_id).as_dict()

    def release(self, command_id: int, *, user: str) -> dict[str, Any]:
        """Release a held critical command."""
        return self.ground.commander.release(command_id, user=user).as_dict()

    def event_cursor(self) -> int:
        """Id of the newest event (0 before any)."""
        ev = self.ground.store.events
        return ev[-1].id if ev else 0

    def events_after(self, cursor: int) -> list[dict[str, Any]]:
        """Events with an id above ``cursor``, oldest first."""
        store = self.ground.store
        with store.lock:
            return [e.as_dict() for e in store.events if e.id > cursor]

    def simctl(self, body: dict[str, Any]) -> dict[str, Any]:
        """A sim-control request."""
        return self.ground.simctl(body)

    def record_asrun(self, entry: Any) -> None:
        """Archive one as-run entry."""
        arch = self.ground.archive
        if arch is not None:
            arch.write_json(ASRUN_TOPIC, entry.as_dict(), entry.ground_ns,
                            schema_name="groundops.AsRun")

    def take_authority(self, run_id: str, user: str) -> None:
        """Hold command authority for the run (see groundops.authority)."""
        auth = getattr(self.ground, "authority", None)
        if auth is not None:
            auth.take_for_procedure(run_id, user)

    def release_authority(self, run_id: str) -> None:
        """Give command authority back."""
        auth = getattr(self.ground, "authority", None)
        if auth is not None:
            auth.release_procedure(run_id)


class LockstepBackend(_GroundCommon):
    """Procedures against a lockstep rehearsal (deterministic).

    Args:
        rehearsal: The sim and ground in lockstep.
        poll_cycles: FSW cycles between predicate evaluations while waiting.
    """

    def __init__(self, rehearsal: Any, poll_cycles: int = 1) -> None:
        self.rehearsal = rehearsal
        self.ground = rehearsal.ground
        self.poll_cycles = int(poll_cycles)

    def obt_ns(self) -> int | None:
        """Onboard time now."""
        return self.rehearsal.sim.obt_ns

    def ground_ns(self) -> int:
        """Ground time (= onboard time in lockstep)."""
        return self.rehearsal.sim.obt_ns

    def wait_until(self, cond: Callable[[], bool], timeout_s: float,
                   checkpoint: Callable[[], None]) -> bool:
        """Step the sim until ``cond()`` or ``timeout_s`` onboard seconds have passed."""
        sim = self.rehearsal.sim
        end = sim.obt_ns + int(round(timeout_s * 1e9))
        while True:
            checkpoint()
            if cond():
                return True
            if sim.obt_ns >= end:
                return False
            self.rehearsal.advance_cycles(self.poll_cycles)


class GroundBackend(_GroundCommon):
    """Procedures against the live ground segment of a server.

    Args:
        ground: The server's ground segment.
        poll_s: Wall seconds between predicate evaluations while waiting.
    """

    def __init__(self, ground: Any, poll_s: float = 0.05) -> None:
        self.ground = ground
        self.poll_s = float(poll_s)

    def obt_ns(self) -> int | None:
        """Latest onboard time seen in telemetry, or None."""
        return getattr(self.ground, "last_obt_ns", None)

    def ground_ns(self) -> int:
        """Wall clock."""
        return time.time_ns()

    def wait_until(self, cond: Callable[[], bool], timeout_s: float,
                   checkpoint: Callable[[], None]) -> bool:
        """Poll ``cond()`` until true or ``timeout_s`` onboard seconds have passed (counted on
        the telemetry's onboard time; while no telemetry arrives, onboard time does not pass
        and the wait goes on: the operator can abort)."""
        t0 = self.obt_ns()
        w0 = time.monotonic()
        while True:
            checkpoint()
            if cond():
                return True
            now = self.obt_ns()
            if t0 is None:
                t0 = now
                if now is None and time.monotonic() - w0 > timeout_s:
                    return False     # no telemetry at all: fall back to wall time
            elif now is not None and now - t0 >= timeout_s * 1e9:
                return False
            time.sleep(self.poll_s)
