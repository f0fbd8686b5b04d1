"""One vehicle in simulation time: spacecraft, onboard TC/TM services and the scheduler.

:class:`Simulation` is everything of the onboard side except the bus and the wall clock, so it
runs the same way in a rehearsal (paced by :mod:`onboard_sim.node`), in a test and in a Monte Carlo
run. Same scenario, seed and telecommands at the same simulation times give the same packets, bit
for bit.

Telecommand handling follows the OBC's split: acceptance checks run as soon as a packet arrives
(CRC, length, APID, service/subtype, arguments, mode), execution runs at the next flight-software
cycle. Every stage is answered with an ST[01] report; a packet that fails any check changes nothing.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from groundops.dictionary import Dictionary
from groundops.dictionary import load as load_dictionary
from groundops.packets import (
    ST1_ACCEPT_FAIL,
    ST1_ACCEPT_OK,
    ST1_COMPLETE_FAIL,
    ST1_COMPLETE_OK,
    ST1_START_OK,
    ReceivedTc,
    TcRejected,
    decode_tc,
    encode_event,
    encode_tm,
    encode_verification,
)

from .errors import CommandRejected
from .scheduler import Scheduler
from .spacecraft import Spacecraft

log = logging.getLogger("onboard_sim.simulation")

#: How many executed (APID, sequence count) pairs are remembered for duplicate rejection.
DUPLICATE_WINDOW = 4096
TRUTH_PERIOD_NS = 100_000_000


def _unavailable(field_def: Any) -> Any:
    if field_def.type == "enum":
        return next(iter(field_def.enum))
    if field_def.type == "bool":
        return False
    return float("nan") if field_def.type.startswith("f") else 0


def _event_arg(field_def: Any, value: Any) -> Any:
    if value is None:
        return _unavailable(field_def)
    if field_def.type == "enum" and value not in field_def.enum:
        return "OTHER" if "OTHER" in field_def.enum else next(iter(field_def.enum))
    return value


@dataclass
class OnboardCounters:
    """Counters reported in the SYSTEM housekeeping packet."""

    tc_accepted: int = 0
    tc_rejected: int = 0


@dataclass
class _PendingTc:
    tc: ReceivedTc
    accepted_ns: int


@dataclass
class SimStatus:
    """What sim control reports about the simulation."""

    scenario: str
    seed: int
    time_ns: int
    obt_ns: int
    mode: str
    faults: dict[str, Any] = field(default_factory=dict)


class Simulation:
    """Spacecraft + TC/TM services + scheduler for one vehicle.

    Args:
        scenario: Scenario name (see :mod:`onboard_sim.scenarios`).
        seed: Seed of every random draw of the run.
        dictionary: The spacecraft dictionary (default: the packaged one).
        send_tm: Called with every TM packet (bytes) in generation order.
        send_truth: Called with the truth dict every ``truth_period_ns`` of simulation time, or
            None.
        truth_period_ns: Truth sample period, ns (default 100 ms).
        spacecraft: Start from this spacecraft (e.g. a dispersed Monte Carlo copy) instead of
            building ``scenario`` with ``seed``; a later :meth:`reset` builds afresh.
    """

    def __init__(self, scenario: str = "lunar-orbit", seed: int = 0, *,
                 dictionary: Dictionary | None = None,
                 send_tm: Callable[[bytes], None] | None = None,
                 send_truth: Callable[[dict], None] | None = None,
                 truth_period_ns: int = TRUTH_PERIOD_NS,
                 spacecraft: Spacecraft | None = None) -> None:
        self.dictionary = dictionary or load_dictionary()
        self.send_tm = send_tm or (lambda _pkt: None)
        self.send_truth = send_truth
        self.truth_period_ns = int(truth_period_ns)
        self._given_spacecraft = spacecraft
        self.apid = next(iter(self.dictionary.apids.values()))
        self._unavailable = {p.name: _unavailable(p) for p in self.dictionary.parameters.values()}
        self.reset(scenario, seed)

    # -- life cycle --------------------------------------------------------------------------
    def reset(self, scenario: str, seed: int) -> None:
        """Start the scenario afresh: new vehicle, clock at 0, counters at 0, BOOT event."""
        self.scenario, self.seed = scenario, int(seed)
        given, self._given_spacecraft = self._given_spacecraft, None
        if given is not None:
            self.spacecraft = given
            self.scenario, self.seed = given.scenario, given.seed
        else:
            self.spacecraft = Spacecraft(scenario, self.seed, epoch_ns=self.dictionary.epoch_ns)
        self.scheduler = Scheduler()
        self.counters = OnboardCounters()
        self._seq = 0
        self._msg_counters: dict[int, int] = {}
        self._pending: deque[_PendingTc] = deque()
        self._running: dict[str, ReceivedTc] = {}
        """Started multi-cycle telecommands awaiting their completion event, by event name."""
        self._executed: deque[tuple[int, int]] = deque(maxlen=DUPLICATE_WINDOW)
        self._executed_set: set[tuple[int, int]] = set()
        self._tm_cache: dict[str, Any] = {}
        self._tm_cache_key: tuple[int, int] | None = None
        sc = self.spacecraft
        # A checkpoint scenario (pdi, terminal) starts with the clock already running.
        self.scheduler.time_ns = sc.time_ns
        # Physics is no task of its own: the steps due since the vehicle's clock run in one
        # compiled burst when something reads or changes the truth (the FSW cycle, a truth
        # sample, the end of advance_to), see _physics_to. The order at a shared instant stays
        # FSW before physics, as Spacecraft.advance does: a run in the Simulation and the same
        # run through the facade are the same trajectory, bit for bit.
        self.scheduler.add("fsw", sc.fsw_period_ns, self._fsw_cycle)
        self.hk_tasks = {}
        for pk in self.dictionary.packets.values():
            self.hk_tasks[pk.name] = self.scheduler.add(
                f"hk:{pk.name}", pk.interval_ms * 1_000_000,
                lambda _t, name=pk.name: self._send_hk(name))
        if self.send_truth is not None:
            self.scheduler.add("truth", self.truth_period_ns, self._send_truth)
        self._event("BOOT", {})

    @property
    def time_ns(self) -> int:
        """Simulation time since scenario start (ns)."""
        return self.scheduler.time_ns

    @property
    def obt_ns(self) -> int:
        """Onboard time (Unix-epoch ns): scenario epoch + simulation time."""
        return self.spacecraft.epoch_ns + self.scheduler.time_ns

    def advance_to(self, t_ns: int) -> None:
        """Run the vehicle up to simulation time ``t_ns``.

        Afterwards every task and physics step due at or before ``t_ns`` has run, so the truth
        vehicle reads the end of the physics step that started at or before ``t_ns`` (up to one
        physics period ahead of the clock). A fault injected now acts from the next physics
        step on; a telecommand submitted now executes at the next FSW cycle.
        """
        self.scheduler.run_until(t_ns)
        self._physics_to(t_ns, inclusive=True)

    def _physics_to(self, t_ns: int, *, inclusive: bool) -> None:
        """Take the physics steps due before ``t_ns`` (or at it too) in one compiled burst.

        Step k starts at the vehicle's clock plus k physics periods. Between two FSW cycles
        nothing but the truth task and sim control looks at the truth vehicle, so stepping late
        and in bursts gives the same states as a per-step task (``Vehicle.step_many`` equals
        single steps bit for bit).
        """
        veh = self.spacecraft.vehicle
        dt_ns = self.spacecraft.physics_period_ns
        lag_ns = t_ns - veh.time_ns
        n = lag_ns // dt_ns + 1 if inclusive else -(-lag_ns // dt_ns)
        if n > 0:
            veh.step_many(n, dt_ns)

    def step_cycles(self, count: int = 1) -> None:
        """Run ``count`` flight-software cycles."""
        self.advance_to(self.time_ns + count * self.spacecraft.fsw_period_ns)

    def status(self) -> SimStatus:
        """Scenario, seed, clocks, mode and active faults."""
        faults = getattr(self.spacecraft, "active_faults", {})
        return SimStatus(self.scenario, self.seed, self.time_ns, self.obt_ns,
                         self.spacecraft.mode, dict(faults() if callable(faults) else faults))

    # -- packets out --------------------------------------------------------------------------
    def _next_seq(self) -> int:
        seq = self._seq
        self._seq = (self._seq + 1) & 0x3FFF
        return seq

    def _next_msg_counter(self, service: int) -> int:
        n = self._msg_counters.get(service, 0)
        self._msg_counters[service] = (n + 1) & 0xFFFF
        return n

    def _emit_tm(self, service: int, subtype: int, source_data: bytes) -> None:
        self.send_tm(encode_tm(apid=self.apid, service=service, subtype=subtype,
                               seq_count=self._next_seq(), obt_ns=self.obt_ns,
                               source_data=source_data,
                               message_counter=self._next_msg_counter(service)))

    def _verify(self, subtype: int, tc: ReceivedTc, code_name: str | None = None,
                text: str = "") -> None:
        code = self.dictionary.code(code_name) if code_name else None
        self.send_tm(encode_verification(apid=self.apid, subtype=subtype, tc=tc,
                                         seq_count=self._next_seq(), obt_ns=self.obt_ns,
                                         code=code, message_counter=self._next_msg_counter(1),
                                         text=text))

    def _event(self, name: str, args: dict[str, Any]) -> None:
        ev = self.dictionary.events[name]
        # Missing arguments go out as "unavailable", labels the dictionary does not know as OTHER.
        args = {f.name: _event_arg(f, args.get(f.name)) for f in ev.args}
        self.send_tm(encode_event(ev, args, apid=self.apid, seq_count=self._next_seq(),
                                  obt_ns=self.obt_ns, message_counter=self._next_msg_counter(5)))

    def _send_hk(self, name: str) -> None:
        pk = self.dictionary.packets[name]
        self._emit_tm(3, 25, pk.encode(self._hk_snapshot()))

    def housekeeping_values(self) -> dict[str, Any]:
        """Every housekeeping parameter's engineering value, by name (FSW view, not truth).

        A parameter the flight software does not (yet) provide goes out as "unavailable": NaN for
        floats, 0 / False / the first enumeration label otherwise, so a packet is never lost.
        """
        return dict(self._hk_snapshot())

    def _hk_snapshot(self) -> dict[str, Any]:
        """:meth:`housekeeping_values`, shared (do not modify) by the packets of one instant."""
        # Packets due at the same instant share one FSW snapshot (it changes only per cycle).
        key = (self.scheduler.time_ns, self.spacecraft.fsw.cycles)
        if self._tm_cache_key != key:
            values: dict[str, Any] = dict(self._unavailable)
            values.update(self.spacecraft.telemetry())
            self._tm_cache = values
            self._tm_cache_key = key
        values = self._tm_cache
        # The counters move with telecommands, not with the FSW cycle: read them every time.
        values["tc_accepted_count"] = self.counters.tc_accepted & 0xFFFF
        values["tc_rejected_count"] = self.counters.tc_rejected & 0xFFFF
        return values

    def _send_truth(self, t_ns: int) -> None:
        assert self.send_truth is not None
        # The sample at t reads the truth after the physics step starting at t (FSW, physics,
        # then the samples at a shared instant).
        self._physics_to(t_ns, inclusive=True)
        truth = self.spacecraft.truth()
        truth["obt_ns"] = self.obt_ns
        self.send_truth(truth)

    # -- telecommands -------------------------------------------------------------------------
    def submit_tc(self, raw: bytes) -> None:
        """A TC packet arrives now: acceptance checks and report; execution at the next cycle."""
        try:
            tc = decode_tc(raw, self.dictionary)
            key = (tc.apid, tc.seq_count)
            if key in self._executed_set or any(
                    (p.tc.apid, p.tc.seq_count) == key for p in self._pending):
                raise TcRejected("DUPLICATE", f"sequence count {tc.seq_count} was already "
                                 "received", tc)
            assert tc.command is not None and tc.args is not None
            cmd = tc.command
            mode = self.spacecraft.mode
            if cmd.allowed_modes and mode not in cmd.allowed_modes:
                raise TcRejected("NOT_ALLOWED_IN_MODE", f"{cmd.name} not allowed in {mode}", tc)
            if cmd.name == "SET_MODE" and not self.dictionary.transition_allowed(
                    mode, tc.args["mode"]):
                raise TcRejected("INVALID_TRANSITION", f"{mode} -> {tc.args['mode']}", tc)
        except TcRejected as rej:
            self._reject(rej)
            return
        self.counters.tc_accepted += 1
        self._remember(key)
        self._verify(ST1_ACCEPT_OK, tc)
        self._pending.append(_PendingTc(tc, self.time_ns))

    def _remember(self, key: tuple[int, int]) -> None:
        if len(self._executed) == self._executed.maxlen:
            self._executed_set.discard(self._executed[0])
        self._executed.append(key)
        self._executed_set.add(key)

    def _reject(self, rej: TcRejected) -> None:
        self.counters.tc_rejected += 1
        if rej.tc is not None:
            self._verify(ST1_ACCEPT_FAIL, rej.tc, rej.code_name, rej.message)
        self._event("TC_REJECTED", {"service": (rej.tc.service or 0) if rej.tc else 0,
                                    "subtype": (rej.tc.subtype or 0) if rej.tc else 0,
                                    "code": self.dictionary.code(rej.code_name)})

    def _fsw_cycle(self, t_ns: int) -> None:
        # The sensors are read at t: every physics step that starts before t, none at t.
        self._physics_to(t_ns, inclusive=False)
        while self._pending:
            self._execute(self._pending.popleft().tc)
        for name, args in self.spacecraft.step_fsw():
            self._onboard_event(name, args)

    def _onboard_event(self, name: str, args: dict[str, Any]) -> None:
        tc = self._running.pop(name, None)
        if tc is not None:
            if args.get("aborted"):
                self._fail_execution(tc, "EXECUTION_ERROR", f"{name} aborted onboard")
            else:
                self._verify(ST1_COMPLETE_OK, tc)
        if name == "MODE_CHANGE":
            args = {"from_mode": args["from_mode"], "to_mode": args["to_mode"],
                    "cause": "AUTONOMOUS" if args.get("autonomous") else "COMMANDED"}
        if name in self.dictionary.events:
            self._event(name, args)

    def _execute(self, tc: ReceivedTc) -> None:
        assert tc.command is not None and tc.args is not None
        self._verify(ST1_START_OK, tc)
        try:
            self._run_command(tc.command.name, tc.args)
        except CommandRejected as exc:
            name = self.dictionary.codes_by_value.get(exc.code)
            self._fail_execution(tc, name.name if name else "EXECUTION_ERROR", exc.message)
            return
        except Exception as exc:  # noqa: BLE001 - a flight-software fault must not stop the vehicle
            log.exception("execution of %s failed", tc.command.name)
            self._fail_execution(tc, "EXECUTION_ERROR", f"flight software error: {exc}")
            return
        done_by = self.spacecraft.completed_by_event.get(tc.command.name)
        if done_by is not None:
            self._running[done_by] = tc     # completion when the flight software reports it
            return
        self._verify(ST1_COMPLETE_OK, tc)

    def _fail_execution(self, tc: ReceivedTc, code_name: str, text: str = "") -> None:
        self._verify(ST1_COMPLETE_FAIL, tc, code_name, text)
        self._event("TC_REJECTED", {"service": tc.service or 0, "subtype": tc.subtype or 0,
                                    "code": self.dictionary.code(code_name)})

    def _run_command(self, name: str, args: dict[str, Any]) -> None:
        sc = self.spacecraft
        if name == "PING":
            self._emit_tm(17, 2, b"")
        elif name == "SET_HK_INTERVAL":
            self.hk_tasks[args["sid"]].period_ns = int(args["interval_ms"]) * 1_000_000
        elif name in ("ENABLE_HK", "DISABLE_HK"):
            self.hk_tasks[args["sid"]].enabled = name == "ENABLE_HK"
        elif name == "DV_START" and int(round(args["start_obt_s"] * 1e9)) <= self.obt_ns:
            raise CommandRejected(self.dictionary.code("PRECONDITION"),
                                  "the ignition time is in the past")
        elif name in sc.gnc_commands:
            sc.execute_command(name, args)
        else:  # pragma: no cover - the dictionary and this table are kept in step by a test
            raise CommandRejected(self.dictionary.code("EXECUTION_ERROR"),
                                  f"{name} has no onboard implementation")
