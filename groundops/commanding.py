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

from .dictionary import Dictionary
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

    # -- submit / release ---------------------------------------------------------------------
    def submit(self, name: str, args: dict[str, Any], *, user: str,
               mode: str | None) -> CommandRecord:
        """Validate a command against the dictionary and the current mode, then send or hold it.

        Raises:
            ArgumentError: unknown command, bad argument, or not allowed in ``mode``.
        """
        cmd = self.dictionary.commands.get(name)
        if cmd is None:
            raise ArgumentError(None, "command", f"unknown command '{name}'; GET /api/commands "
                                "lists the catalogue")
        if not isinstance(args, dict):
            raise ArgumentError(None, "type", "args must be an object of argument values")
        cmd.encode_args(args)                       # type and range checks
        self.dictionary.check_command_in_mode(cmd, args, mode)
        now = self._clock()
        with self._lock:
            rec = CommandRecord(next(self._ids), name, dict(args), user, cmd.criticality,
                                cmd.criticality_reason, cmd.apid)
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

    def release(self, command_id: int, *, user: str) -> CommandRecord:
        """Release a held critical command (by a flight director other than the sender).

        Raises:
            KeyError: no such command.
            CommandStateError: not awaiting release, or the releaser is the sender.
        """
        with self._lock:
            rec = self.records[command_id]
            if rec.state != "awaiting_release":
                raise CommandStateError(f"command {command_id} is {rec.state}, not awaiting "
                                        "release")
            if user == rec.user:
                raise CommandStateError(f"{user} sent command {command_id}; a different flight "
                                        "director must release it")
            now = self._clock()
            rec.stages[-1].status = "ok"
            rec.stages.append(Stage("released", "ok", now, message=f"released by {user}"))
            rec.released_by = user
            self._transmit(rec)
            return rec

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
