"""Telemetry processing: current values, limit checking, alarms, events and TM sequence gaps.

:class:`TelemetryStore` is fed decoded packets (:class:`groundops.packets.TmPacket`) by the ingest
thread and answers the server's reads. It is guarded by one lock: writes come from the ingest
thread, reads from the HTTP handlers.
"""

from __future__ import annotations

import itertools
import math
import threading
from collections import deque
from dataclasses import asdict, dataclass, field
from typing import Any

from . import _tm_json
from .dictionary import Dictionary, EventDef, ParameterDef

#: A parameter not refreshed for this many of its packet's intervals is shown stale.
STALE_INTERVALS = 3.0
EVENT_MEMORY = 2000
CLEARED_ALARM_MEMORY = 1000
"""Cleared alarms kept for the history list (the oldest go first); open ones are always kept."""


@dataclass
class ParameterValue:
    """Current value of one parameter."""

    name: str
    packet: str
    unit: str | None
    type: str
    description: str
    value: Any = None
    raw: Any = None
    obt_ns: int | None = None
    ground_ns: int | None = None
    limit: str | None = None

    def as_dict(self, now_ns: int, interval_ms: int) -> dict[str, Any]:
        """JSON-ready, with staleness against ``now_ns`` (ground time)."""
        d = asdict(self)
        d["value"] = _json_number(self.value)
        d["raw"] = _json_number(self.raw)
        d["stale"] = (self.ground_ns is None
                      or now_ns - self.ground_ns > STALE_INTERVALS * interval_ms * 1_000_000)
        return d


def _json_number(v: Any) -> Any:
    # JSON has no NaN: a missing measurement (e.g. no Sun) is null.
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


@dataclass
class Alarm:
    """A limit alarm on one parameter; latched until acknowledged (ISA-18.2 style)."""

    id: int
    parameter: str
    severity: str
    value: Any
    limit: str
    raised_ns: int
    state: str = "active"          # active | acknowledged | cleared
    in_limits: bool = False        # back within limits (but maybe not acknowledged yet)
    acknowledged_by: str | None = None
    acknowledged_ns: int | None = None
    updated_ns: int = 0

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        d = asdict(self)
        d["value"] = _json_number(self.value)
        return d


@dataclass
class Event:
    """An onboard (ST[05]) or ground event."""

    id: int
    name: str
    severity: str
    obt_ns: int | None
    ground_ns: int
    source: str
    message: str
    args: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        d = asdict(self)
        d["args"] = {k: _json_number(v) for k, v in self.args.items()}
        return d


@dataclass
class LinkStats:
    """TM reception statistics of one APID."""

    packets: int = 0
    gaps: int = 0
    lost: int = 0
    restarts: int = 0
    bad_packets: int = 0
    last_seq: int | None = None
    last_ground_ns: int | None = None


def _limit_text(pdef: ParameterDef, mode: str | None, severity: str) -> str:
    lim = pdef.limits_for(mode)
    lo, hi = lim.ranges.get(severity, (None, None)) if lim else (None, None)
    return f"{severity} range [{'-inf' if lo is None else lo}, {'+inf' if hi is None else hi}]"


class TelemetryStore:
    """Current values, alarms, events and sequence statistics of one vehicle."""

    def __init__(self, dictionary: Dictionary) -> None:
        self.dictionary = dictionary
        self.lock = threading.Lock()
        self.values: dict[str, ParameterValue] = {
            p.name: ParameterValue(p.name, p.packet, p.unit, p.type, p.description)
            for p in dictionary.parameters.values()}
        self.alarms: dict[int, Alarm] = {}
        self._active_alarm: dict[str, int] = {}
        self._cleared_ids: deque[int] = deque()
        self._alarm_ids = itertools.count(1)
        self.events: deque[Event] = deque(maxlen=EVENT_MEMORY)
        self._event_ids = itertools.count(1)
        self.link: dict[int, LinkStats] = {}
        self.mode: str | None = None
        # Per parameter, what update_packet needs (one lookup per value on the hot path):
        # (current value, definition, whether any limits can apply).
        self._entries: dict[str, tuple[ParameterValue, ParameterDef, bool]] = {
            name: (self.values[name], p, p.limits is not None or bool(p.mode_limits))
            for name, p in dictionary.parameters.items()}
        # The same plus the parameter's JSON keys (None: not ASCII, the encoders do it).
        self._json_entries: dict[str, tuple[ParameterValue, ParameterDef, bool, str | None,
                                            str | None]] = {
            name: (*e, *(_tm_json.keys_of(name) or (None, None)))
            for name, e in self._entries.items()}

    # -- sequence counts ---------------------------------------------------------------------
    def count_packet(self, apid: int, seq: int, ground_ns: int) -> int:
        """Account one TM packet; returns how many packets were lost just before it."""
        with self.lock:
            st = self.link.get(apid)
            if st is None:
                st = self.link[apid] = LinkStats()
            lost = 0
            if st.last_seq is not None:
                expected = (st.last_seq + 1) & 0x3FFF
                if seq != expected:
                    if seq == 0:
                        st.restarts += 1      # the vehicle rebooted (counts restart at 0)
                    else:
                        lost = (seq - expected) & 0x3FFF
                        st.gaps += 1
                        st.lost += lost
            st.packets += 1
            st.last_seq = seq
            st.last_ground_ns = ground_ns
            return lost

    def count_bad_packet(self, apid: int | None) -> None:
        """Account a packet that failed decoding."""
        with self.lock:
            self.link.setdefault(apid if apid is not None else -1, LinkStats()).bad_packets += 1

    def link_totals(self) -> dict[str, Any]:
        """Totals over every APID."""
        with self.lock:
            stats = list(self.link.values())
            last = [s.last_ground_ns for s in stats if s.last_ground_ns]
            return {"tm_packets": sum(s.packets for s in stats),
                    "tm_gaps": sum(s.gaps for s in stats),
                    "tm_lost": sum(s.lost for s in stats),
                    "tm_restarts": sum(s.restarts for s in stats),
                    "tm_bad_packets": sum(s.bad_packets for s in stats),
                    "last_tm_ground_ns": max(last) if last else None}

    # -- parameters --------------------------------------------------------------------------
    def update_packet(self, packet: str, params: dict[str, tuple[Any, Any]], obt_ns: int,
                      ground_ns: int) -> tuple[dict[str, dict[str, Any]], list[Alarm]]:
        """Store one housekeeping packet's values; check limits.

        Returns:
            ``({name: {"value", "limit"}}, alarms changed by this packet)``.
        """
        out: dict[str, dict[str, Any]] = {}
        changed: list[Alarm] = []
        entries = self._entries
        isfinite = math.isfinite
        with self.lock:
            if "gnc_mode" in params:
                self.mode = params["gnc_mode"][1]
            mode = self.mode
            for name, (raw, eng) in params.items():
                pv, pdef, limited = entries[name]
                state = None
                if limited:
                    limits = pdef.limits_for(mode)
                    if limits is not None and isinstance(eng, (int, float)) and not isinstance(
                            eng, bool):
                        state = limits.check(eng)
                pv.raw, pv.value, pv.limit = raw, eng, state
                pv.obt_ns, pv.ground_ns = obt_ns, ground_ns
                # JSON has no NaN: a missing measurement (e.g. no Sun) is null (_json_number).
                out[name] = {"value": None if isinstance(eng, float) and not isfinite(eng)
                             else eng, "limit": state}
                if state is not None:
                    alarm = self._update_alarm(pdef, mode, state, eng, ground_ns)
                    if alarm is not None:
                        changed.append(alarm)
        return out, changed

    def update_packet_json(
            self, packet: str, params: dict[str, tuple[Any, Any]], obt_ns: int, ground_ns: int,
            seq: int) -> tuple[dict[str, dict[str, Any]], list[Alarm], tuple[str, bytes] | None]:
        """:meth:`update_packet`, plus the packet's live-stream and archive JSON (the ingest hot
        path: one pass over the values, each float formatted once).

        Returns:
            ``(values, alarms, texts)``: ``values`` and ``alarms`` as :meth:`update_packet`;
            ``texts`` is ``(stream, archive)``, byte for byte what the stream's encoder makes of
            ``{"type": "tm", "packet", "seq", "obt_ns", "ground_ns", "params": values}`` (str)
            and the archive's of ``{"packet", "seq", "obt_ns", "ground_ns", "values": {name:
            value}}`` (UTF-8 bytes), or None when a value is not one it formats itself (then
            encode those dicts). See :mod:`groundops._tm_json`.
        """
        out: dict[str, dict[str, Any]] = {}
        changed: list[Alarm] = []
        entries = self._json_entries
        frepr, irepr, esc = _tm_json.float_repr, _tm_json.int_repr, _tm_json.encode_ascii
        limit_json = _tm_json.LIMIT_JSON
        stream: list[str] = []
        archive: list[str] = []
        exact = True            # every piece is what the encoders would write
        with self.lock:
            if "gnc_mode" in params:
                self.mode = params["gnc_mode"][1]
            mode = self.mode
            for name, (raw, eng) in params.items():
                pv, pdef, limited, ks, ka = entries[name]
                if limited:
                    state = None
                    limits = pdef.limits_for(mode)
                    if limits is not None and isinstance(eng, (int, float)) and not isinstance(
                            eng, bool):
                        state = limits.check(eng)
                    lt = limit_json.get(state)
                else:
                    state, lt = None, "null"
                pv.raw, pv.value, pv.limit = raw, eng, state
                pv.obt_ns, pv.ground_ns = obt_ns, ground_ns
                t = type(eng)
                if t is float:
                    if eng - eng == 0.0:
                        val, vt = eng, frepr(eng)
                    else:           # JSON has no NaN: a missing measurement is null
                        val, vt = None, "null"
                elif t is int:
                    val, vt = eng, irepr(eng)
                elif t is bool:
                    val, vt = eng, ("true" if eng else "false")
                elif t is str and eng.isascii():
                    val, vt = eng, esc(eng)
                elif eng is None:
                    val, vt = None, "null"
                else:               # anything else: the encoders' business
                    val, vt, exact = _json_number(eng), "", False
                out[name] = {"value": val, "limit": state}
                if exact:
                    if ks is None or lt is None:
                        exact = False
                    else:
                        stream.append(f"{ks}{vt},\"limit\":{lt}}}")
                        archive.append(ka + vt)
                if state is not None:
                    alarm = self._update_alarm(pdef, mode, state, eng, ground_ns)
                    if alarm is not None:
                        changed.append(alarm)
        texts = _tm_json.assemble(packet, seq, obt_ns, ground_ns, stream, archive) if exact \
            else None
        return out, changed, texts

    def _update_alarm(self, pdef: ParameterDef, mode: str | None, state: str, value: Any,
                      now_ns: int) -> Alarm | None:
        aid = self._active_alarm.get(pdef.name)
        alarm = self.alarms.get(aid) if aid is not None else None
        if state == "ok":
            if alarm is None or alarm.in_limits:
                return None
            alarm.in_limits, alarm.value, alarm.updated_ns = True, value, now_ns
            if alarm.state == "acknowledged":
                self._clear(alarm)
            return alarm
        if alarm is None:
            alarm = Alarm(next(self._alarm_ids), pdef.name, state, value,
                          _limit_text(pdef, mode, state), now_ns, updated_ns=now_ns)
            self.alarms[alarm.id] = alarm
            self._active_alarm[pdef.name] = alarm.id
            return alarm
        escalated = state == "critical" and alarm.severity == "warning"
        back = alarm.in_limits
        alarm.value, alarm.in_limits = value, False
        if escalated or back:
            if escalated:
                alarm.severity, alarm.limit = state, _limit_text(pdef, mode, state)
                if alarm.state == "acknowledged":
                    alarm.state = "active"  # a worse violation needs a new acknowledgement
            alarm.updated_ns = now_ns
            return alarm
        return None

    def condition_alarm(self, name: str, active: bool, *, severity: str, value: Any,
                        limit: str, now_ns: int) -> Alarm | None:
        """Raise or return-to-normal a ground alarm that is not a parameter's limit (the link).

        Latched like a limit alarm: back to normal it stays listed until acknowledged.

        Args:
            name: What the alarm is about (shown where a parameter name would be).
            active: The condition holds now.
            severity: ``warning`` or ``critical``.
            value: What was seen (e.g. ``"LOS"``).
            limit: What is expected, in words.
            now_ns: Ground time, Unix ns.

        Returns:
            The alarm if it changed, else None.
        """
        with self.lock:
            aid = self._active_alarm.get(name)
            alarm = self.alarms.get(aid) if aid is not None else None
            if not active:
                if alarm is None or alarm.in_limits:
                    return None
                alarm.in_limits, alarm.updated_ns = True, now_ns
                if alarm.state == "acknowledged":
                    self._clear(alarm)
                return alarm
            if alarm is None:
                alarm = Alarm(next(self._alarm_ids), name, severity, value, limit, now_ns,
                              updated_ns=now_ns)
                self.alarms[alarm.id] = alarm
                self._active_alarm[name] = alarm.id
                return alarm
            if alarm.in_limits:
                alarm.in_limits, alarm.value, alarm.updated_ns = False, value, now_ns
                if alarm.state == "acknowledged":
                    alarm.state = "active"
                return alarm
            return None

    def acknowledge(self, alarm_id: int, user: str, now_ns: int) -> Alarm:
        """Acknowledge an alarm; it clears when its parameter is back in limits.

        Raises:
            KeyError: no such alarm.
        """
        with self.lock:
            alarm = self.alarms[alarm_id]
            if alarm.state == "active":
                alarm.state, alarm.acknowledged_by, alarm.acknowledged_ns = \
                    "acknowledged", user, now_ns
                if alarm.in_limits:
                    self._clear(alarm)
                alarm.updated_ns = now_ns
            return alarm

    def _clear(self, alarm: Alarm) -> None:
        """Acknowledged and back in limits: cleared; the history keeps the newest
        :data:`CLEARED_ALARM_MEMORY` cleared alarms (caller holds the lock)."""
        alarm.state = "cleared"
        if self._active_alarm.get(alarm.parameter) == alarm.id:
            del self._active_alarm[alarm.parameter]
        self._cleared_ids.append(alarm.id)
        while len(self._cleared_ids) > CLEARED_ALARM_MEMORY:
            self.alarms.pop(self._cleared_ids.popleft(), None)

    def alarm_list(self, *, include_cleared: bool = False) -> list[dict[str, Any]]:
        """Alarms, newest first."""
        with self.lock:
            return [a.as_dict() for a in sorted(self.alarms.values(), key=lambda a: -a.id)
                    if include_cleared or a.state != "cleared"]

    def parameter_list(self, now_ns: int) -> list[dict[str, Any]]:
        """Every parameter's current value."""
        with self.lock:
            return [self._param_dict(pv, now_ns) for pv in self.values.values()]

    def parameter(self, name: str, now_ns: int) -> dict[str, Any]:
        """One parameter's current value. Raises KeyError."""
        with self.lock:
            return self._param_dict(self.values[name], now_ns)

    def _param_dict(self, pv: ParameterValue, now_ns: int) -> dict[str, Any]:
        return pv.as_dict(now_ns, self.dictionary.packets[pv.packet].interval_ms)

    # -- events ------------------------------------------------------------------------------
    def add_event(self, name: str, severity: str, *, obt_ns: int | None, ground_ns: int,
                  source: str, message: str, args: dict[str, Any] | None = None) -> Event:
        """Record an event; returns it."""
        with self.lock:
            ev = Event(next(self._event_ids), name, severity, obt_ns, ground_ns, source, message,
                       dict(args or {}))
            self.events.append(ev)
            return ev

    def add_onboard_event(self, ev: EventDef, args: dict[str, Any], obt_ns: int,
                          ground_ns: int) -> Event:
        """Record a decoded ST[05] event with a readable message."""
        detail = ", ".join(f"{k}={_fmt(v)}" for k, v in args.items())
        message = f"{ev.description.rstrip('.')}" + (f" ({detail})" if detail else "")
        return self.add_event(ev.name, ev.severity, obt_ns=obt_ns, ground_ns=ground_ns,
                              source="onboard", message=message, args=args)

    def event_list(self, limit: int = 200) -> list[dict[str, Any]]:
        """Events, newest first."""
        with self.lock:
            return [e.as_dict() for e in list(self.events)[::-1][:limit]]


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.3g}"
    if isinstance(v, int) and not isinstance(v, bool) and v > 255:
        return f"{v:#06x}"
    return str(v)
