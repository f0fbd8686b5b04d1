"""Server support for the web console (``web/``): alarm shelving, dictionary metadata with limits,
plot history with limit states and extreme-preserving decimation, and archive replay
(``/api/console/*``, ``/api/alarms/{id}/shelve``, ``/api/archive/*``; docs/api.md).

Replay reads the MCAP session files of the server's archive directory and answers in the live
stream's own message shapes (``{"type": "tm" | "event" | "alarm" | "command" | "link" |
"authority" | "asrun", ...}``), so the page feeds archived messages through the same code as live
ones. Archived TM carries engineering values only; the limit state of each value is recomputed
here from the dictionary with the mode in force at that packet (the latest ``gnc_mode`` before
it), exactly as :class:`~groundops.telemetry.TelemetryStore` does live.

Shelving (ISA-18.2 "shelve"): an operator or flight director hides an alarm for a number of
minutes. The shelved set is a small object attached to the ground segment (``ground.shelved``),
every change goes to the live stream and the archive (topic ``/alarms``, with the ``shelved*``
fields), and ``GET /api/console/alarms`` leaves shelved alarms out unless asked.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

from fastapi import APIRouter, Depends, HTTPException, Query, Request
from pydantic import BaseModel, Field

from .archive import ArchiveError, iter_messages, session_files
from .auth import Authenticator, User
from .dictionary import Dictionary, ParameterDef

#: Archive topics (docs/archive.md) -> live stream message type.
REPLAY_TOPICS: dict[str, str] = {
    "/tm/parameters": "tm", "/events": "event", "/alarms": "alarm", "/commands": "command",
    "/link": "link", "/authority": "authority", "/procedures/asrun": "asrun", "/truth": "truth",
}
#: Topics a replay window returns when the request names none (truth only on request: it is
#: for the 3D view, which the seek endpoint feeds).
DEFAULT_REPLAY_TOPICS = ("/tm/parameters", "/events", "/alarms", "/commands", "/link",
                         "/authority", "/procedures/asrun")
REPLAY_LIMIT_DEFAULT = 5_000
REPLAY_LIMIT_MAX = 50_000
#: How far back a seek looks for the latest packet of each kind (a 1 Hz packet not seen for
#: this long is shown as never received: it is stale anyway).
TM_LOOKBACK_S = 120.0
#: How far back a seek looks for events, alarms, commands, link and authority records.
LOG_LOOKBACK_S = 6 * 3600.0
TRUTH_WINDOW_S = 5.0
#: A parameter not refreshed for this many packet intervals is stale (as telemetry.py).
STALE_INTERVALS = 3.0
SHELVE_MAX_MIN = 24 * 60.0
HISTORY_POINTS_DEFAULT = 4_000
HISTORY_POINTS_MAX = 200_000
EVENT_KEEP = 200
COMMAND_KEEP = 50
ASRUN_KEEP = 500
LIMIT_RANK = {None: 0, "ok": 0, "warning": 1, "critical": 2}
_T_ALARMS = "/alarms"


# -- limits -----------------------------------------------------------------------------------
def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def limit_state(pdef: ParameterDef, mode: str | None, value: Any) -> str | None:
    """Limit state of one engineering value, as the live store computes it.

    Args:
        pdef: The parameter.
        mode: GNC mode in force (per-mode limit sets), or None for the default set.
        value: Engineering value.

    Returns:
        ``"ok"``, ``"warning"``, ``"critical"``, or None when the parameter has no limits or
        the value is not a number.
    """
    lim = pdef.limits_for(mode)
    if lim is None or not _is_number(value):
        return None
    return lim.check(value)


def _ranges(lim: Any) -> dict[str, list[float | None]] | None:
    if lim is None:
        return None
    return {sev: [lo, hi] for sev, (lo, hi) in lim.ranges.items()}


# -- decimation -------------------------------------------------------------------------------
def decimate_minmax(samples: Sequence[Sequence[Any]], buckets: int, *, t_index: int = 0,
                    v_index: int = 2, limit_index: int = 3) -> list[Sequence[Any]]:
    """Thin a time series without hiding an extreme or a limit violation.

    The time span is cut into ``buckets`` equal intervals; of each interval's samples only the
    first, the last, the minimum, the maximum and the first sample of the worst limit state are
    kept (at most five, in time order). So the plotted envelope is exactly the envelope of the
    full series, and a bucket that held any violation still holds a sample with that violation
    (Open MCT #3704: min/max alone can lose a violation when per-mode limits change).

    Args:
        samples: Rows in time order; ``row[t_index]`` time (any unit), ``row[v_index]`` value
            (number or None: a gap), ``row[limit_index]`` limit state (None, "ok", "warning",
            "critical").
        buckets: Intervals, ≥ 1.
        t_index: Column of the time.
        v_index: Column of the value.
        limit_index: Column of the limit state.

    Returns:
        The kept rows (the same objects), in time order; ``samples`` itself when it already has
        at most ``5 * buckets`` rows.
    """
    n = len(samples)
    if buckets < 1:
        raise ValueError("buckets must be at least 1")
    if n <= 5 * buckets:
        return list(samples)
    t0, t1 = float(samples[0][t_index]), float(samples[-1][t_index])
    span = t1 - t0
    keep: list[int] = []
    b_cur = -1
    first = last = imin = imax = iworst = -1
    vmin = vmax = 0.0
    worst = -1

    def close() -> None:
        if first >= 0:
            keep.extend(sorted({i for i in (first, imin, imax, iworst, last) if i >= 0}))

    for i, row in enumerate(samples):
        b = 0 if span <= 0 else min(buckets - 1, int((float(row[t_index]) - t0) / span * buckets))
        if b != b_cur:
            close()
            b_cur, first, imin, imax, iworst, worst = b, i, -1, -1, i, -1
        last = i
        v = row[v_index]
        if _is_number(v) and not (isinstance(v, float) and math.isnan(v)):
            if imin < 0 or v < vmin:
                imin, vmin = i, v
            if imax < 0 or v > vmax:
                imax, vmax = i, v
        rank = LIMIT_RANK.get(row[limit_index], 0)
        if rank > worst:
            worst, iworst = rank, i
    close()
    return [samples[i] for i in keep]


# -- shelving ---------------------------------------------------------------------------------
class ShelvedAlarms:
    """Alarms shelved until a ground time (thread-safe); attached to a ground as ``.shelved``."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._items: dict[int, dict[str, Any]] = {}

    def shelve(self, alarm_id: int, user: str, until_ns: int, reason: str | None,
               now_ns: int) -> dict[str, Any]:
        """Shelve (or re-shelve) one alarm; returns its shelve record."""
        rec = {"shelved_by": user, "shelved_ns": now_ns, "shelved_until_ns": until_ns,
               "shelve_reason": reason}
        with self._lock:
            self._items[alarm_id] = rec
        return dict(rec)

    def unshelve(self, alarm_id: int) -> dict[str, Any] | None:
        """Take one alarm off the shelf; returns the record it had, or None."""
        with self._lock:
            return self._items.pop(alarm_id, None)

    def active(self, now_ns: int) -> dict[int, dict[str, Any]]:
        """Alarm id -> shelve record of the alarms still shelved at ``now_ns``."""
        with self._lock:
            for aid in [a for a, r in self._items.items() if r["shelved_until_ns"] <= now_ns]:
                del self._items[aid]
            return {a: dict(r) for a, r in self._items.items()}


_SHELF_LOCK = threading.Lock()


def shelf_of(ground: Any) -> ShelvedAlarms:
    """The ground's shelved set (created on first use)."""
    with _SHELF_LOCK:
        shelf = getattr(ground, "shelved", None)
        if not isinstance(shelf, ShelvedAlarms):
            shelf = ShelvedAlarms()
            ground.shelved = shelf
        return shelf


def _with_shelf(alarm: dict[str, Any], rec: dict[str, Any] | None) -> dict[str, Any]:
    d = dict(alarm)
    d["shelved"] = rec is not None
    for k in ("shelved_by", "shelved_ns", "shelved_until_ns", "shelve_reason"):
        d[k] = rec.get(k) if rec else None
    return d


# -- archive reading --------------------------------------------------------------------------
def archive_files(directory: Path | None, current: Path | None = None) -> list[dict[str, Any]]:
    """The session files of an archive directory with their time span.

    Args:
        directory: The archive directory (None: no archive).
        current: The file this server is writing (marked ``current``).

    Returns:
        ``[{"name", "size_bytes", "start_ns", "end_ns", "current"}]``, oldest first; times are
        ground reception times (MCAP log time, Unix ns) of the first and last readable message.
    """
    if directory is None:
        return []
    from .archive import _open_archive  # the cached incremental reader (chunk index only)

    out = []
    for p in session_files(Path(directory)):
        start = end = None
        try:
            entries, _info = _open_archive(p).snapshot()
            good = [e for e in entries if e.corrupt is None]
            if good:
                start, end = min(e.start_ns for e in good), max(e.end_ns for e in good)
        except (OSError, ArchiveError, ValueError):
            pass
        try:
            size = p.stat().st_size
        except OSError:
            continue
        out.append({"name": p.name, "size_bytes": size, "start_ns": start, "end_ns": end,
                    "current": current is not None and Path(current).resolve() == p.resolve()})
    return out


def _resolve_file(directory: Path | None, name: str) -> Path:
    """An archive session file by name (never a path: nothing outside the archive is read)."""
    if directory is None:
        raise HTTPException(404, "this server keeps no archive (start it with --archive DIR)")
    for p in session_files(Path(directory)):
        if p.name == name:
            return p
    raise HTTPException(404, f"no recording {name!r} in the archive; GET /api/archive/files "
                             "lists them")


class _ModeTracker:
    """Follows ``gnc_mode`` through archived TM to pick each packet's limit set."""

    def __init__(self, dictionary: Dictionary, mode: str | None = None) -> None:
        self.d = dictionary
        self.mode = mode
        pdef = dictionary.parameters.get("gnc_mode")
        self.packet = pdef.packet if pdef is not None else None

    def tm_message(self, rec: dict[str, Any]) -> dict[str, Any]:
        """An archived ``groundops.TmPacket`` as the live ``tm`` message, with limit states."""
        values = rec.get("values") or {}
        if "gnc_mode" in values:
            self.mode = values["gnc_mode"]
        params = {}
        for name, v in values.items():
            pdef = self.d.parameters.get(name)
            params[name] = {"value": v,
                            "limit": limit_state(pdef, self.mode, v) if pdef else None}
        return {"type": "tm", "packet": rec.get("packet"), "seq": rec.get("seq"),
                "obt_ns": rec.get("obt_ns"), "ground_ns": rec.get("ground_ns"),
                "params": params}


def _mode_before(files: Sequence[Path], t_ns: int, dictionary: Dictionary) -> str | None:
    """The GNC mode of the latest archived packet before ``t_ns`` (30 s look-back)."""
    mode = None
    pkt = dictionary.parameters["gnc_mode"].packet if "gnc_mode" in dictionary.parameters else None
    if pkt is None:
        return None
    for m in iter_messages(files, topics=["/tm/parameters"], start_ns=max(0, t_ns - 30 * 10**9),
                           end_ns=t_ns):
        d = m.json()
        if d.get("packet") == pkt and "gnc_mode" in d.get("values", {}):
            mode = d["values"]["gnc_mode"]
    return mode


def _to_message(topic: str, d: dict[str, Any], tracker: _ModeTracker) -> dict[str, Any]:
    kind = REPLAY_TOPICS[topic]
    msg = tracker.tm_message(d) if kind == "tm" else {"type": kind, **d}
    return msg


def replay_window(files: Sequence[Path], dictionary: Dictionary, *, start_ns: int, end_ns: int,
                  topics: Iterable[str] = DEFAULT_REPLAY_TOPICS,
                  limit: int = REPLAY_LIMIT_DEFAULT) -> dict[str, Any]:
    """Archived messages in ``[start_ns, end_ns)`` (ground time) as live stream messages.

    Args:
        files: Archive files.
        dictionary: For limit states of archived TM.
        start_ns: Inclusive start, Unix ns (MCAP log time).
        end_ns: Exclusive end.
        topics: Archive topics (keys of :data:`REPLAY_TOPICS`).
        limit: At most this many messages.

    Returns:
        ``{"messages": [msg + {"t_ns"}], "truncated": bool, "next_ns": int | None}``. When
        truncated, ask again from ``next_ns``: no message is lost or repeated (messages that
        share the cut's time all go to the next page).
    """
    topic_list = [t for t in topics if t in REPLAY_TOPICS]
    tracker = _ModeTracker(dictionary, _mode_before(files, start_ns, dictionary)
                           if "/tm/parameters" in topic_list else None)
    out: list[dict[str, Any]] = []
    next_ns: int | None = None
    for m in iter_messages(files, topics=topic_list, start_ns=start_ns, end_ns=end_ns):
        if len(out) >= limit:
            next_ns = m.log_time_ns
            break
        try:
            d = m.json()
        except ValueError:
            continue
        if not isinstance(d, dict):
            continue
        msg = _to_message(m.topic, d, tracker)
        msg["t_ns"] = m.log_time_ns
        out.append(msg)
    if next_ns is not None:
        kept = [x for x in out if x["t_ns"] < next_ns]
        if kept:
            out = kept
        else:  # every message of the page has the same time: move past it
            next_ns += 1
    return {"messages": out, "truncated": next_ns is not None, "next_ns": next_ns}


def state_at(files: Sequence[Path], dictionary: Dictionary, t_ns: int, *,
             tm_lookback_s: float = TM_LOOKBACK_S,
             log_lookback_s: float = LOG_LOOKBACK_S) -> dict[str, Any]:
    """What the console showed at ground time ``t_ns``, from the archive.

    Args:
        files: Archive files.
        dictionary: The spacecraft dictionary (parameter list, limits).
        t_ns: Ground time, Unix ns.
        tm_lookback_s: Look-back for the latest packet of each kind, s.
        log_lookback_s: Look-back for events, alarms, commands, link and authority, s.

    Returns:
        A ``snapshot`` message like the stream's first one (``parameters``, ``events``,
        ``alarms``, ``commands``, ``link``) plus ``authority``, ``asrun`` and ``obt_ns`` (onboard
        time of the newest packet).
    """
    end = t_ns + 1
    events: deque[dict[str, Any]] = deque(maxlen=EVENT_KEEP)
    asrun: deque[dict[str, Any]] = deque(maxlen=ASRUN_KEEP)
    alarms: dict[Any, dict[str, Any]] = {}
    commands: dict[Any, dict[str, Any]] = {}
    link: dict[str, Any] | None = None
    authority: dict[str, Any] | None = None
    log_topics = ["/events", "/alarms", "/commands", "/link", "/authority", "/procedures/asrun"]
    for m in iter_messages(files, topics=log_topics,
                           start_ns=max(0, t_ns - int(log_lookback_s * 1e9)), end_ns=end):
        try:
            d = m.json()
        except ValueError:
            continue
        if not isinstance(d, dict):
            continue
        if m.topic == "/events":
            events.append(d)
        elif m.topic == "/alarms":
            alarms[d.get("id")] = d
        elif m.topic == "/commands":
            commands[d.get("id")] = d
        elif m.topic == "/link":
            link = d
        elif m.topic == "/authority":
            authority = d
        else:
            asrun.append(d)
    latest: dict[str, dict[str, Any]] = {}
    tracker = _ModeTracker(dictionary)
    obt_ns = None
    for m in iter_messages(files, topics=["/tm/parameters"],
                           start_ns=max(0, t_ns - int(tm_lookback_s * 1e9)), end_ns=end):
        d = m.json()
        msg = tracker.tm_message(d)
        latest[str(d.get("packet"))] = msg
        if d.get("obt_ns") is not None and (obt_ns is None or d["obt_ns"] > obt_ns):
            obt_ns = d["obt_ns"]
    params = []
    for pk in dictionary.packets.values():
        msg = latest.get(pk.name)
        stale_ns = STALE_INTERVALS * pk.interval_ms * 1_000_000
        for p in pk.parameters:
            pv = msg["params"].get(p.name) if msg else None
            g = msg["ground_ns"] if msg and pv is not None else None
            params.append({"name": p.name, "packet": pk.name, "unit": p.unit, "type": p.type,
                           "description": p.description,
                           "value": pv["value"] if pv else None,
                           "obt_ns": msg["obt_ns"] if pv else None, "ground_ns": g,
                           "limit": pv["limit"] if pv else None,
                           "stale": g is None or t_ns - g > stale_ns})
    return {"type": "snapshot", "replay": True, "t_ns": t_ns, "obt_ns": obt_ns,
            "parameters": params,
            "events": list(reversed(events)),
            "alarms": sorted((a for a in alarms.values() if a.get("state") != "cleared"),
                             key=lambda a: -int(a.get("id") or 0)),
            "commands": sorted(commands.values(),
                               key=lambda c: -int(c.get("id") or 0))[:COMMAND_KEEP],
            "link": link or {"status": None, "since_ns": None},
            "authority": authority or {"holder": None},
            "asrun": list(asrun)}


def truth_near(files: Sequence[Path], t_ns: int,
               window_s: float = TRUTH_WINDOW_S) -> dict[str, Any] | None:
    """The archived sim truth nearest ``t_ns`` (within ``window_s``), or None."""
    best: tuple[int, dict[str, Any]] | None = None
    w = int(window_s * 1e9)
    for m in iter_messages(files, topics=["/truth"], start_ns=max(0, t_ns - w), end_ns=t_ns + w):
        dt = abs(m.log_time_ns - t_ns)
        if best is None or dt < best[0]:
            best = (dt, m.json())
        elif m.log_time_ns > t_ns:
            break
    return best[1] if best else None


def push_truth_to_view(view: Any, truth: dict[str, Any]) -> str | None:
    """Show archived truth in the 3D view: ``update_truth`` (and ``set_time``, the display clock)
    when the view has them, else the attitude alone. Returns the method used, or None (no
    view)."""
    if view is None or not truth:
        return None
    fn = getattr(view, "update_truth", None)
    if callable(fn):
        fn(truth)
        # The display clock follows the replay (trims the flown track when going back).
        set_time = getattr(view, "set_time", None)
        if callable(set_time) and isinstance(truth.get("obt_ns"), int):
            set_time(truth["obt_ns"])
        return "update_truth"
    q = truth.get("q_BI")
    if q is None or not callable(getattr(view, "update_attitude", None)):
        return None
    kwargs: dict[str, Any] = {}
    if truth.get("obt_ns") is not None:
        kwargs["obt_s"] = truth["obt_ns"] / 1e9
    if truth.get("sun_I") is not None:
        kwargs["sun_I"] = truth["sun_I"]
    if truth.get("mode") is not None:
        kwargs["mode"] = truth["mode"]
    w = truth.get("omega_BI_B_rps")
    if w is not None and len(w) == 3:
        kwargs["rates_dps"] = [math.degrees(x) for x in w]
    view.update_attitude(q, **kwargs)
    return "update_attitude"


def parameter_series(files: Sequence[Path], dictionary: Dictionary, names: Sequence[str], *,
                     start_ns: int | None, end_ns: int | None, obt_start_ns: int | None = None,
                     obt_end_ns: int | None = None,
                     max_points: int = HISTORY_POINTS_DEFAULT) -> dict[str, Any]:
    """Archived samples of several parameters with their limit states, thinned per series by
    :func:`decimate_minmax` to at most ``max_points``.

    Args:
        files: Archive files.
        dictionary: Parameters, packets and limits.
        names: Parameter names.
        start_ns: Ground-time window start (inclusive), or None.
        end_ns: Ground-time window end (exclusive), or None.
        obt_start_ns: Keep samples with onboard time at or after this, or None.
        obt_end_ns: Keep samples with onboard time before this, or None.
        max_points: Rows per series at most.

    Returns:
        ``{"series": {name: {"unit", "packet", "count", "samples": [[obt_ns, ground_ns, value,
        limit], ...]}}}`` (``count``: samples before thinning).
    """
    pdefs = {n: dictionary.parameters[n] for n in names}
    packets = {p.packet for p in pdefs.values()}
    tracker = _ModeTracker(dictionary, _mode_before(files, start_ns, dictionary)
                           if start_ns is not None else None)
    if tracker.packet is not None:
        packets.add(tracker.packet)
    rows: dict[str, list[list[Any]]] = {n: [] for n in names}
    for m in iter_messages(files, topics=["/tm/parameters"], start_ns=start_ns, end_ns=end_ns):
        d = m.json()
        if d.get("packet") not in packets:
            continue
        msg = tracker.tm_message(d)
        o = d.get("obt_ns")
        if o is None or (obt_start_ns is not None and o < obt_start_ns) \
                or (obt_end_ns is not None and o >= obt_end_ns):
            continue
        for n in names:
            pv = msg["params"].get(n)
            if pv is not None:
                rows[n].append([o, d.get("ground_ns"), pv["value"], pv["limit"]])
    buckets = max(1, max_points // 5)
    return {"series": {n: {"unit": pdefs[n].unit, "packet": pdefs[n].packet,
                           "count": len(r), "samples": decimate_minmax(r, buckets)}
                       for n, r in rows.items()}}


# -- routes -----------------------------------------------------------------------------------
class ShelveRequest(BaseModel):
    """``POST /api/alarms/{id}/shelve`` body."""

    minutes: float = Field(gt=0, le=SHELVE_MAX_MIN, description="How long, minutes (≤ 24 h)")
    reason: str | None = Field(default=None, max_length=200, description="Why (as-run note)")


class SeekRequest(BaseModel):
    """``POST /api/archive/replay/seek`` body."""

    file: str = Field(description="Recording name from GET /api/archive/files")
    t_ns: int = Field(description="Replay time: ground time, Unix ns")
    state: bool = Field(default=True, description="Also return the console state at t_ns")


def _scenarios() -> list[str]:
    try:
        from onboard_sim.scenarios import scenario_names

        return list(scenario_names())
    except Exception:  # noqa: BLE001 - a ground without the sim package still serves the page
        return ["lunar-orbit", "capture", "parking", "descent-orbit", "pre-descent", "pdi",
                "terminal"]


def console_router(auth: Authenticator, ground_of: Callable[[Request], Any],
                   view: Any = None) -> APIRouter:
    """The console's routes.

    Args:
        auth: The server's authenticator.
        ground_of: The request's :class:`~groundops.ground.GroundSegment`.
        view: The 3D view (``groundops.view3d.LanderView``) that replay seeks move, or None.
    """
    r = APIRouter()
    reader = Depends(auth.dependency("read"))
    operator = Depends(auth.dependency("command"))

    def _files(request: Request) -> tuple[Any, list[Path]]:
        g = ground_of(request)
        d = g.archive_dir
        return g, (session_files(Path(d)) if d is not None else [])

    @r.get("/api/console/meta", tags=["console"])
    def meta(request: Request, _u: User = reader) -> dict[str, Any]:
        """Dictionary facts the console draws with: units, enumerations, limit sets (default
        and per mode), packets and their intervals, scenarios."""
        d: Dictionary = ground_of(request).dictionary
        params = {}
        for p in d.parameters.values():
            params[p.name] = {
                "packet": p.packet, "unit": p.unit, "type": p.type,
                "description": p.description,
                "enum": list(p.enum) if p.enum else None,
                "limits": _ranges(p.limits),
                "mode_limits": {m: _ranges(lim) for m, lim in p.mode_limits.items()}}
        return {"parameters": params,
                "packets": {pk.name: {"interval_ms": pk.interval_ms,
                                      "description": pk.description,
                                      "parameters": [p.name for p in pk.parameters]}
                            for pk in d.packets.values()},
                "enumerations": {k: list(v) for k, v in d.enumerations.items()},
                "modes": list(d.modes), "mode_descriptions": dict(d.mode_descriptions),
                "scenarios": _scenarios()}

    # -- alarms ----------------------------------------------------------------------------------
    def _now(g: Any) -> int:
        # The ground's own clock: wall time live, onboard time in a lockstep rehearsal.
        clock = getattr(g, "_clock", None)
        return int(clock()) if callable(clock) else time.time_ns()

    @r.get("/api/console/alarms", tags=["console"])
    def console_alarms(request: Request, include_cleared: bool = False,
                       include_shelved: bool = False, _u: User = reader) -> list[dict[str, Any]]:
        """Alarms, newest first, with their shelve state; shelved ones only when asked."""
        g = ground_of(request)
        shelved = shelf_of(g).active(_now(g))
        out = []
        for a in g.store.alarm_list(include_cleared=include_cleared):
            rec = shelved.get(a["id"])
            if rec is not None and not include_shelved:
                continue
            out.append(_with_shelf(a, rec))
        return out

    def _alarm(g: Any, alarm_id: int) -> dict[str, Any]:
        with g.store.lock:
            alarm = g.store.alarms.get(alarm_id)
            d = alarm.as_dict() if alarm is not None else None
        if d is None:
            raise HTTPException(404, f"no alarm {alarm_id}; GET /api/console/alarms lists them")
        return d

    def _announce(g: Any, d: dict[str, Any]) -> None:
        now = _now(g)
        if getattr(g, "archive", None) is not None:
            g.archive.write_json(_T_ALARMS, d, now, schema_name="groundops.Alarm")
        g._emit({"type": "alarm", **d})

    @r.post("/api/alarms/{alarm_id}/shelve", tags=["telemetry"])
    def shelve_alarm(alarm_id: int, body: ShelveRequest, request: Request,
                     user: User = operator) -> dict[str, Any]:
        """Shelve an alarm for ``minutes`` (operator or flight director): it leaves the active
        list and the alarm count until the time is up or someone unshelves it."""
        g = ground_of(request)
        a = _alarm(g, alarm_id)
        if a["state"] == "cleared":
            raise HTTPException(409, f"alarm {alarm_id} is cleared; there is nothing to shelve")
        now = _now(g)
        rec = shelf_of(g).shelve(alarm_id, user.name, now + int(body.minutes * 60e9),
                                 body.reason, now)
        d = _with_shelf(a, rec)
        _announce(g, d)
        return d

    @r.post("/api/alarms/{alarm_id}/unshelve", tags=["telemetry"])
    def unshelve_alarm(alarm_id: int, request: Request, user: User = operator) -> dict[str, Any]:
        """Put a shelved alarm back in the active list."""
        g = ground_of(request)
        a = _alarm(g, alarm_id)
        if shelf_of(g).unshelve(alarm_id) is None:
            raise HTTPException(409, f"alarm {alarm_id} is not shelved")
        d = _with_shelf(a, None)
        d["unshelved_by"] = user.name
        _announce(g, d)
        return d

    # -- history for plots -----------------------------------------------------------------------
    @r.get("/api/console/history", tags=["console"])
    def history(request: Request, names: str = Query(description="Comma-separated names"),
                start_ns: int | None = None, end_ns: int | None = None,
                obt_start_ns: int | None = None, obt_end_ns: int | None = None,
                max_points: int = Query(HISTORY_POINTS_DEFAULT, ge=10, le=HISTORY_POINTS_MAX),
                _u: User = reader) -> dict[str, Any]:
        """Archived samples of several parameters with limit states, thinned so that no
        extreme and no limit violation is lost (``decimate_minmax``)."""
        g, files = _files(request)
        wanted = [n for n in (x.strip() for x in names.split(",")) if n]
        unknown = [n for n in wanted if n not in g.dictionary.parameters]
        if unknown or not wanted:
            raise HTTPException(404, f"no parameter {', '.join(unknown) or '(none given)'}; "
                                     "GET /api/parameters lists them")
        if start_ns is not None and end_ns is not None and end_ns < start_ns:
            raise HTTPException(422, "end_ns is before start_ns")
        return parameter_series(files, g.dictionary, wanted, start_ns=start_ns, end_ns=end_ns,
                                obt_start_ns=obt_start_ns, obt_end_ns=obt_end_ns,
                                max_points=max_points)

    # -- replay ----------------------------------------------------------------------------------
    @r.get("/api/archive/files", tags=["archive"])
    def files(request: Request, _u: User = reader) -> list[dict[str, Any]]:
        """Recordings (session files) in the server's archive, oldest first, with time spans."""
        g = ground_of(request)
        cur = g.archive.path if getattr(g, "archive", None) is not None else None
        return archive_files(g.archive_dir, cur)

    @r.get("/api/archive/replay", tags=["archive"])
    def replay(request: Request, file: str, start_ns: int, end_ns: int,  # noqa: A002
               topics: str | None = None,
               limit: int = Query(REPLAY_LIMIT_DEFAULT, ge=1, le=REPLAY_LIMIT_MAX),
               _u: User = reader) -> dict[str, Any]:
        """Archived messages of one recording in ``[start_ns, end_ns)`` (ground time), decoded
        into live stream messages; at most ``limit`` (continue from ``next_ns``)."""
        g = ground_of(request)
        path = _resolve_file(g.archive_dir, file)
        if end_ns < start_ns:
            raise HTTPException(422, "end_ns is before start_ns")
        wanted = DEFAULT_REPLAY_TOPICS if not topics else \
            tuple(t for t in (x.strip() for x in topics.split(",")) if t)
        bad = [t for t in wanted if t not in REPLAY_TOPICS]
        if bad:
            raise HTTPException(422, f"unknown topic(s) {', '.join(bad)}; use "
                                     f"{', '.join(REPLAY_TOPICS)}")
        out = replay_window([path], g.dictionary, start_ns=start_ns, end_ns=end_ns,
                            topics=wanted, limit=limit)
        return {"file": file, "start_ns": start_ns, "end_ns": end_ns, **out}

    @r.post("/api/archive/replay/seek", tags=["archive"])
    def seek(body: SeekRequest, request: Request, _u: User = reader) -> dict[str, Any]:
        """Move the replay to ``t_ns``: the console state then (``snapshot``), and the archived
        truth nearest ``t_ns``, which is also shown in the 3D view."""
        g = ground_of(request)
        path = _resolve_file(g.archive_dir, body.file)
        truth = truth_near([path], body.t_ns)
        used, err = None, None
        hold = getattr(view, "hold_live", None)
        if callable(hold):
            hold()      # live telemetry would overwrite the replayed state in the 3D view
        if truth is not None:
            try:
                used = push_truth_to_view(view, truth)
            except Exception as exc:  # noqa: BLE001 - the 3D view must never break a replay
                err = f"{type(exc).__name__}: {exc}"
        out: dict[str, Any] = {"file": body.file, "t_ns": body.t_ns, "truth": truth,
                               "view": used, "view_error": err}
        if body.state:
            out["snapshot"] = state_at([path], g.dictionary, body.t_ns)
        return out

    @r.post("/api/archive/replay/end", tags=["archive"])
    def end_replay(_u: User = reader) -> dict[str, Any]:
        """The replay ended: the 3D view draws live telemetry again (seeks hold it, and the
        hold lapses 10 minutes after the last seek)."""
        release = getattr(view, "release_live", None)
        if callable(release):
            release()
        return {"live": True}

    return r


def ensure_console_routes(app: Any, auth: Authenticator, view: Any = None) -> bool:
    """Serve the console routes on an app built by :func:`groundops.app.create_app` that does
    not include them yet (benchmarks and tests before the app wires :func:`console_router`).

    The routes go in before the static files mount at ``/`` (which would otherwise answer
    them), which is where ``app.include_router`` in ``create_app`` puts them.

    Returns:
        True if routes were added, False if the app already serves them.
    """
    from starlette.routing import Mount

    routes = app.router.routes
    if any(getattr(r, "path", None) == "/api/console/meta" for r in routes):
        return False
    router = console_router(auth, lambda request: request.app.state.ground, view=view)
    idx = next((i for i, r in enumerate(routes) if isinstance(r, Mount)), len(routes))
    routes[idx:idx] = router.routes
    return True

