"""Telecommanding on the ground: validation, release of critical commands, verification stages.

A command goes ``queued -> [awaiting_release -> released ->] sent -> accepted -> started ->
completed``; any onboard stage may instead fail (with the onboard ST[01] code), and a stage whose
window passes is marked ``timeout``. Onboard reports are matched to commands by request id
(APID + sequence count). Nothing leaves the ground before the dictionary has validated it.
"""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

from ._interlocks import (
    InterlockError,
    Lookup,
    evaluate,
    interlocks_for,
    resolve_override,
    store_lookup,
)
from .dictionary import CommandDef, Dictionary
from .errors import ArgumentError, CommandStateError
from .packets import VerificationReport, encode_tc

#: How long each onboard stage may take after the previous one, in ground seconds.
DEFAULT_WINDOWS_S = {"awaiting_release": 600.0, "accepted": 5.0, "started": 10.0,
                     "completed": 30.0}
"""Stage windows, s: a held critical command expires when no flight director releases it
within ``awaiting_release``; the onboard stages time out after their windows."""
ONBOARD_STAGES = ("accepted", "started", "completed")


@dataclass
class Stage:
    """One verification stage of a command."""

    stage: str
    status: str            # ok | failed | timeout | pending
    ground_ns: int
    obt_ns: int | None = None
    code: int | None = None
    message: str | None = None


@dataclass
class CommandRecord:
    """A command as the ground knows it: who sent what, and every stage with its time."""

    id: int
    name: str
    args: dict[str, Any]
    user: str
    criticality: str
    criticality_reason: str | None
    apid: int
    seq_count: int | None = None
    stages: list[Stage] = field(default_factory=list)
    state: str = "queued"
    released_by: str | None = None
    raw_hex: str | None = None
    interlock_override: dict[str, Any] | None = None
    """Override asked for: ``{"by": user, "names": [...] | "all"}`` (None: none)."""
    interlocks: list[dict[str, Any]] = field(default_factory=list)
    """Interlocks checked at transmission: ``{"name", "status": ok | overridden |
    not_checked, ...}``; an overridden one carries ``by`` and its ``violations``."""
    retries: int = 0
    """Operator retries of the same packet after a timeout."""

    @property
    def done(self) -> bool:
        """True once completed, failed or timed out."""
        return self.state in ("completed", "failed", "timeout")

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return asdict(self)


class Commander:
    """Validates, holds, sends and tracks telecommands for one vehicle.

    Args:
        dictionary: The spacecraft dictionary.
        send: Puts one TC packet on the bus (bytes).
        notify: Called with a record every time one of its stages changes (any thread).
        describe_code: Failure code -> text (from the dictionary).
        clock_ns: Ground clock (Unix ns).
        seq_start: First TC sequence count (None: from the wall clock).
    """

    def __init__(self, dictionary: Dictionary, send: Callable[[bytes], None],
                 notify: Callable[[CommandRecord], None], *,
                 windows_s: dict[str, float] | None = None,
                 clock_ns: Callable[[], int] = time.time_ns,
                 seq_start: int | None = None) -> None:
        self.dictionary = dictionary
        self._send = send
        self._notify = notify
        self.windows_s = dict(DEFAULT_WINDOWS_S, **(windows_s or {}))
        self._clock = clock_ns
        self._lock = threading.RLock()
        self._ids = itertools.count(1)
        self.records: dict[int, CommandRecord] = {}
        self._by_request: dict[tuple[int, int], int] = {}
        # Start the sequence count away from 0 so a restarted ground segment does not collide
        # with counts the vehicle remembers as executed (its duplicate window).
        self._seq = ((time.time_ns() // 1_000_000) if seq_start is None else seq_start) & 0x3FFF
        self.interlock_lookup: Lookup | None = None
        """Latest telemetry for the transmission interlocks (see :meth:`attach_telemetry`);
        None: interlocks are not evaluated (records say ``not_checked``)."""

    def attach_telemetry(self, store: Any) -> None:
        """Evaluate transmission interlocks against ``store`` (a
        :class:`groundops.telemetry.TelemetryStore` on the same clock as this commander)."""
        self.interlock_lookup = store_lookup(store)

    # -- submit / release ---------------------------------------------------------------------
    def submit(self, name: str, args: dict[str, Any], *, user: str, mode: str | None,
               override_interlocks: bool | list[str] | None = None) -> CommandRecord:
        """Validate a command against the dictionary and the current mode, then send or hold it.

        A normal command is checked against its transmission interlocks now; a critical one when
        it is released (the moment it goes out).

        Args:
            name: Command name.
            args: Engineering argument values by name.
            user: Who sends it.
            mode: Current vehicle mode (None: unknown).
            override_interlocks: True (all) or names of interlocks to override when violated;
                the caller has checked the user's ``override_interlock`` right.

        Raises:
            ArgumentError: unknown command, bad argument, not allowed in ``mode``, or an override
                name that is not an interlock of the command.
            InterlockError: a normal command's interlock is violated and not overridden.
        """
        cmd = self.dictionary.commands.get(name)
        if cmd is None:
            raise ArgumentError(None, "command", f"unknown command '{name}'; GET /api/commands "
                                "lists the catalogue")
        if not isinstance(args, dict):
            raise ArgumentError(None, "type", "args must be an object of argument values")
        cmd.encode_args(args)                       # type and range checks
        self.dictionary.check_command_in_mode(cmd, args, mode)
        names = resolve_override(interlocks_for(self.dictionary, cmd, args), override_interlocks,
                                 name)
        override = None if not override_interlocks else {
            "by": user, "names": "all" if override_interlocks is True else sorted(names)}
        with self._lock:
            checked = [] if cmd.is_critical else self._check_interlocks(cmd, args, override)
            now = self._clock()
            rec = CommandRecord(next(self._ids), name, dict(args), user, cmd.criticality,
                                cmd.criticality_reason, cmd.apid, interlock_override=override,
                                interlocks=checked)
            rec.stages.append(Stage("queued", "ok", now))
            self.records[rec.id] = rec
            if cmd.is_critical:
                rec.stages.append(Stage("awaiting_release", "pending", now,
                                        message=cmd.criticality_reason))
                rec.state = "awaiting_release"
                self._notify(rec)
                return rec
            self._transmit(rec)
        return rec

    def release(self, command_id: int, *, user: str,
                override_interlocks: bool | list[str] | None = None) -> CommandRecord:
        """Release a held critical command (by a flight director other than the sender).

        Its transmission interlocks are checked now; a violated one refuses the release and the
        command stays held (until it expires), unless the sender's or this override covers it.

        Raises:
            KeyError: no such command.
            CommandStateError: not awaiting release, or the releaser is the sender.
            ArgumentError: an override name that is not an interlock of the command.
            InterlockError: an interlock is violated and not overridden.
        """
        with self._lock:
            rec = self.records[command_id]
            if rec.state != "awaiting_release":
                raise CommandStateError(f"command {command_id} is {rec.state}, not awaiting "
                                        "release")
            if user == rec.user:
                raise CommandStateError(f"{user} sent command {command_id}; a different flight "
                                        "director must release it")
            cmd = self.dictionary.commands[rec.name]
            override = rec.interlock_override
            if override_interlocks:
                names = resolve_override(interlocks_for(self.dictionary, cmd, rec.args),
                                         override_interlocks, rec.name)
                mine = {"by": user, "names": "all" if override_interlocks is True
                        else sorted(names)}
                override = mine if override is None else {
                    "by": f"{override['by']}, {user}",
                    "names": "all" if "all" in (override["names"], mine["names"])
                    else sorted({*override["names"], *mine["names"]})}
            rec.interlocks = self._check_interlocks(cmd, rec.args, override,
                                                    command_id=command_id)
            rec.interlock_override = override
            now = self._clock()
            rec.stages[-1].status = "ok"
            rec.stages.append(Stage("released", "ok", now, message=f"released by {user}"))
            rec.released_by = user
            self._transmit(rec)
            return rec

    def retry(self, command_id: int, *, user: str) -> CommandRecord:
        """Send a timed-out command again, as the same packet (same sequence count).

        The ground never re-sends by itself: a command whose reports stopped (a cut link) is
        marked ``timeout`` and stays so until an operator retries it. The retry puts the very
        packet of the first attempt on the bus, so a vehicle that did execute it (only its
        reports were lost) rejects it as a duplicate instead of executing it twice; the record
        then says so.

        Raises:
            KeyError: no such command.
            CommandStateError: not timed out after being sent.
        """
        with self._lock:
            rec = self.records[command_id]
            if rec.state != "timeout" or rec.raw_hex is None:
                raise CommandStateError(
                    f"command {command_id} is {rec.state}; only a command that was sent and "
                    "timed out can be retried (send a new one otherwise)")
            now = self._clock()
            rec.retries += 1
            # Keep the first attempt's stages; the retry's onboard stages follow them.
            for s in rec.stages:
                if s.stage in ONBOARD_STAGES and s.status in ("timeout", "pending"):
                    s.stage = f"{s.stage} (attempt {rec.retries})"
            rec.stages.append(Stage("retry", "ok", now, message=f"retried by {user}"))
            rec.state = "sent"
            for stage in ONBOARD_STAGES:
                rec.stages.append(Stage(stage, "pending", now))
            self._send(bytes.fromhex(rec.raw_hex))
            self._notify(rec)
            return rec

    def _check_interlocks(self, cmd: CommandDef, args: dict[str, Any],
                          override: dict[str, Any] | None, *,
                          command_id: int | None = None) -> list[dict[str, Any]]:
        """Evaluate the interlocks of ``cmd`` now; the record's ``interlocks`` entries.

        Raises:
            InterlockError: a violated interlock the override does not cover.
        """
        if self.interlock_lookup is None:
            return [{"name": i.name, "status": "not_checked"}
                    for i in interlocks_for(self.dictionary, cmd, args)]
        applying, violations = evaluate(self.dictionary, cmd, args, self.interlock_lookup,
                                        self._clock())
        covered = set() if override is None else (
            {i.name for i in applying} if override["names"] == "all" else set(override["names"]))
        refused = [v for v in violations if v.interlock not in covered]
        if refused:
            raise InterlockError(cmd.name, refused, command_id=command_id)
        out = []
        for il in applying:
            mine = [v.as_dict() for v in violations if v.interlock == il.name]
            out.append({"name": il.name, "status": "overridden", "by": override["by"],
                        "violations": mine} if mine and override else
                       {"name": il.name, "status": "ok"})
        return out

    def _transmit(self, rec: CommandRecord) -> None:
        cmd = self.dictionary.commands[rec.name]
        seq = self._seq
        self._seq = (self._seq + 1) & 0x3FFF
        raw = encode_tc(cmd, rec.args, seq_count=seq)
        rec.seq_count, rec.raw_hex = seq, raw.hex()
        self._by_request[(rec.apid, seq)] = rec.id
        now = self._clock()
        rec.stages.append(Stage("sent", "ok", now))
        rec.state = "sent"
        for stage in ONBOARD_STAGES:
            rec.stages.append(Stage(stage, "pending", now))
        self._send(raw)
        self._notify(rec)

    # -- verification -------------------------------------------------------------------------
    def on_report(self, report: VerificationReport, *, obt_ns: int, ground_ns: int) -> None:
        """Apply an ST[01] report to the command it answers (unknown request ids are ignored)."""
        with self._lock:
            rid = self._by_request.get((report.tc_apid, report.tc_seq_count))
            if rid is None or report.stage not in ONBOARD_STAGES:
                return
            rec = self.records[rid]
            stage = next(s for s in rec.stages if s.stage == report.stage)
            late = stage.status == "timeout"
            stage.status = "ok" if report.success else "failed"
            stage.ground_ns, stage.obt_ns, stage.code = ground_ns, obt_ns, report.code
            if not report.success:
                fc = self.dictionary.codes_by_value.get(report.code or -1)
                stage.message = (f"{fc.name}: {fc.description}" if fc
                                 else f"onboard code {report.code}")
                if report.text:
                    stage.message += f" Onboard: {report.text}"
                if rec.retries and fc is not None and fc.name == "DUPLICATE":
                    stage.message += (" The vehicle had received an earlier attempt of this "
                                      "packet (only its reports were lost); it was not "
                                      "executed again.")
            if late:
                stage.message = (stage.message + "; " if stage.message else "") + \
                    "arrived after the stage window"
            elif not rec.done:
                if report.success:
                    rec.state = report.stage
                else:
                    rec.state = "failed"
                    for s in rec.stages:
                        if s.status == "pending":
                            s.status, s.message = "failed", f"not reached: {report.stage} failed"
            self._notify(rec)

    def check_timeouts(self) -> None:
        """Mark stages whose window has passed as timed out."""
        now = self._clock()
        with self._lock:
            for rec in self.records.values():
                if rec.state == "awaiting_release":
                    held = rec.stages[-1]
                    window = self.windows_s["awaiting_release"]
                    if now - held.ground_ns > window * 1e9:
                        held.status, held.ground_ns = "timeout", now
                        held.message = (f"not released within {window:g} s: the command "
                                        "expired; send it again if it is still wanted")
                        rec.state = "timeout"
                        self._notify(rec)
                    continue
                if rec.state not in ("sent", "accepted", "started"):
                    continue
                prev = max(s.ground_ns for s in rec.stages if s.status == "ok")
                pending = next(s for s in rec.stages if s.status == "pending")
                if now - prev > self.windows_s[pending.stage] * 1e9:
                    pending.status, pending.ground_ns = "timeout", now
                    pending.message = (f"no {pending.stage} report within "
                                       f"{self.windows_s[pending.stage]:g} s")
                    rec.state = "timeout"
                    for s in rec.stages:
                        if s.status == "pending":
                            s.status = "timeout"
                    self._notify(rec)

    # -- queries ------------------------------------------------------------------------------
    def get(self, command_id: int) -> CommandRecord:
        """One command. Raises KeyError."""
        with self._lock:
            return self.records[command_id]

    def history(self, limit: int = 100) -> list[dict[str, Any]]:
        """Commands, newest first."""
        with self._lock:
            recs = sorted(self.records.values(), key=lambda r: -r.id)[:limit]
            return [r.as_dict() for r in recs]
