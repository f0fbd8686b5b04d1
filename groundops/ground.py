"""The ground segment core: the zenoh link, TM ingest, commanding, link status and the archive.

:class:`GroundSegment` runs without HTTP (benchmarks and tests use it directly); the FastAPI app in
:mod:`groundops.app` wraps it. zenoh callbacks only enqueue (TM is queued by zenoh and moved to
the inbox in batches by a pump thread); one ingest thread decodes, checks limits, archives and
notifies listeners, so a slow reader never slows ingest.
"""

from __future__ import annotations

import json
import logging
import queue
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from ._osthread import name_this_thread
from ._tm_json import TmMessage
from .archive import ArchiveWriter, pose_in_frame
from .audit import AUDIT_TOPIC, AuditTrail
from .authority import CommandAuthority
from .bus import Keys, open_session
from .commanding import Commander, CommandRecord
from .dictionary import Dictionary
from .errors import LinkError, PacketError
from .packets import TmPacket, VerificationReport, decode_tm
from .telemetry import Event, TelemetryStore

log = logging.getLogger("groundops.ground")

Listener = Callable[[dict[str, Any]], None]

#: TM samples zenoh holds for the ground (in Rust, no GIL) before its receive thread waits.
TM_CHANNEL = 65_536
#: Most TM packets the pump hands to the ingest thread at once.
TM_BATCH = 4096
#: GIL time slice of the ground's process [s] (CPython's default is 5 ms). The event loop and
#: the pump mostly wait on I/O and need the GIL back after every syscall; while the ingest
#: thread is busy each such wait lasts up to one slice (the convoy effect), one cause of the
#: WebSocket and HTTP lag seen under 2,000 TM packets/s (``groundops bench soak``).
GIL_SWITCH_INTERVAL_S = 0.001

# Archive topics (documented in docs/archive.md).
T_TM_RAW, T_TC_RAW = "/tm/raw", "/tc/raw"
T_PARAMS, T_COMMANDS, T_EVENTS = "/tm/parameters", "/commands", "/events"
T_ALARMS, T_TRUTH, T_POSE, T_LINK = "/alarms", "/truth", "/truth/pose", "/link"
T_AUTHORITY = "/authority"
PARAMS_SCHEMA = {
    "type": "object", "title": "groundops.TmPacket",
    "properties": {"packet": {"type": "string"}, "seq": {"type": "integer"},
                   "obt_ns": {"type": "integer"}, "ground_ns": {"type": "integer"},
                   "values": {"type": "object"}},
}


class GroundSegment:
    """Everything the ground does for one vehicle, minus HTTP.

    Args:
        dictionary: The spacecraft dictionary.
        vehicle: Vehicle id of the key space.
        connect: zenoh endpoints to connect to.
        listen: zenoh endpoints to listen on.
        zenoh_mode: ``peer``, or ``client`` of a ``groundops router``.
        archive_dir: Directory of the MCAP archive (one file per session), or None for none.
        clock_ns: Ground clock (Unix ns); a lockstep rehearsal passes the onboard clock.
        seq_start: First TC sequence count (None: from the wall clock, so a restarted ground
            does not collide with the vehicle's duplicate window).
    """

    def __init__(self, dictionary: Dictionary, *, vehicle: str = "lander",
                 connect: list[str] | None = None, listen: list[str] | None = None,
                 zenoh_mode: str = "peer", archive_dir: Path | None = None,
                 clock_ns: Callable[[], int] = time.time_ns,
                 seq_start: int | None = None,
                 command_windows_s: dict[str, float] | None = None) -> None:
        self.dictionary = dictionary
        self.keys = Keys(vehicle)
        self.vehicle = vehicle
        self.connect, self.listen = connect or [], listen or []
        self.zenoh_mode = zenoh_mode
        self.archive_dir = archive_dir
        self.archive: ArchiveWriter | None = None
        self._clock = clock_ns
        self.store = TelemetryStore(dictionary)
        self.commander = Commander(dictionary, self._send_tc, self._on_command_change,
                                   clock_ns=clock_ns, seq_start=seq_start,
                                   windows_s=command_windows_s)
        # Transmission interlocks judge the latest telemetry (every mode: local rehearsals too).
        self.commander.attach_telemetry(self.store)
        self.link_status = "LOS"
        self.link_since_ns = clock_ns()
        self._local_send: Callable[[bytes], None] | None = None
        self._local_simctl: Callable[[dict[str, Any]], dict[str, Any]] | None = None
        self._alive: set[str] = set()
        self._listeners: list[Listener] = []
        self._inbox: queue.Queue[tuple[str, Any, int]] = queue.Queue()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._pump: threading.Thread | None = None
        self._session: zenoh.Session | None = None
        self._tc_pub: zenoh.Publisher | None = None
        self.last_truth: dict[str, Any] | None = None
        self.ingested = 0
        self.samples_ingested = 0
        self.last_obt_ns: int | None = None
        """Newest onboard time seen in TM (Unix ns)."""
        self.authority = CommandAuthority(clock_ns)
        self.authority.add_listener(self._on_authority)
        self.audit = AuditTrail(self._on_audit, clock_ns)

    # -- life cycle ---------------------------------------------------------------------------
    def start(self) -> GroundSegment:
        """Open the archive and the zenoh session; start the ingest and timeout threads."""
        if self.archive_dir is not None:
            self.archive = ArchiveWriter(Path(self.archive_dir)).start()
        try:
            self._session = open_session(listen=self.listen, connect=self.connect,
                                         mode=self.zenoh_mode)
        except Exception as exc:  # noqa: BLE001 - zenoh raises ZError
            raise LinkError(f"cannot open the zenoh session ({exc}); check --zenoh") from exc
        s = self._session
        self._tc_pub = s.declare_publisher(
            self.keys.tc, congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE, priority=zenoh.Priority.INTERACTIVE_HIGH)
        # TM is queued by zenoh itself and moved to the inbox in batches by a pump thread: a
        # Python callback would take the GIL on zenoh's receive thread once per packet.
        tm_sub = s.declare_subscriber(self.keys.tm, zenoh.handlers.FifoChannel(TM_CHANNEL))
        s.declare_subscriber(self.keys.truth, lambda smp: self._inbox.put(
            ("truth", smp.payload.to_bytes(), time.time_ns())))
        s.liveliness().declare_subscriber(self.keys.alive_all, lambda smp: self._inbox.put(
            ("alive", (str(smp.key_expr), smp.kind == zenoh.SampleKind.PUT), time.time_ns())),
            history=True)
        if sys.getswitchinterval() > GIL_SWITCH_INTERVAL_S:
            sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
        self._pump = threading.Thread(target=self._tm_pump, args=(tm_sub,), name="ground-tm-pump",
                                      daemon=True)
        self._pump.start()
        for target, name in ((self._ingest_loop, "ingest"), (self._timeout_loop, "timeouts")):
            t = threading.Thread(target=target, name=f"ground-{name}", daemon=True)
            t.start()
            self._threads.append(t)
        self._ground_event("GROUND_START", "info", f"ground segment up for {self.vehicle}")
        return self

    def start_local(self, send_tc: Callable[[bytes], None],
                    simctl: Callable[[dict[str, Any]], dict[str, Any]]) -> GroundSegment:
        """Run without zenoh or threads, wired to an in-process vehicle (lockstep rehearsals):
        TC packets go to ``send_tc``, sim control to ``simctl``; the caller feeds TM and truth
        with :meth:`ingest` and calls ``commander.check_timeouts()`` as its clock advances.
        The link is AOS from the start."""
        if self.archive_dir is not None:
            self.archive = ArchiveWriter(Path(self.archive_dir)).start()
        self._local_send, self._local_simctl = send_tc, simctl
        self._ingest_alive(self.keys.alive("onboard_sim"), True, self._clock())
        return self

    def ingest(self, kind: str, item: Any, ground_ns: int) -> None:
        """Process one received sample synchronously: ``"tm"`` (packet bytes), ``"truth"``
        (JSON bytes or a dict) or ``"alive"`` ((key, present))."""
        if kind == "tm":
            self._ingest_tm(item, ground_ns)
        elif kind == "truth":
            self._ingest_truth(item, ground_ns)
        elif kind == "alive":
            self._ingest_alive(*item, ground_ns)

    def stop(self) -> None:
        """Stop threads, close zenoh, finish the archive file."""
        self._stop.set()
        # Closing the session ends the TM pump once zenoh's queue is empty; what it received is
        # in the inbox before the stop marker, so ingest still processes and archives it.
        if self._session is not None:
            self._session.close()
            self._session = None
        if self._pump is not None:
            self._pump.join(timeout=3.0)
        self._inbox.put(("stop", None, 0))
        for t in self._threads:
            t.join(timeout=3.0)
        if self.archive is not None:
            self.archive.stop()

    def add_listener(self, fn: Listener) -> None:
        """Call ``fn(message)`` for every live message (tm, event, alarm, command, link, truth).

        ``fn`` runs on the ingest thread and must only hand the message over (never block).
        """
        self._listeners.append(fn)

    def _emit(self, msg: dict[str, Any]) -> None:
        for fn in self._listeners:
            try:
                fn(msg)
            except Exception:  # noqa: BLE001 - a broken listener must not stop ingest
                log.exception("listener failed")

    # -- outgoing -----------------------------------------------------------------------------
    def _send_tc(self, raw: bytes) -> None:
        if self._tc_pub is None and self._local_send is None:
            raise LinkError("the ground segment is not started")
        now = self._clock()
        if self.archive:
            self.archive.write_raw(T_TC_RAW, raw, now)
        if self._local_send is not None:
            self._local_send(raw)
        else:
            assert self._tc_pub is not None
            self._tc_pub.put(raw)

    def _check_link(self) -> None:
        # In LOS a command would go nowhere: refuse it rather than lose it silently.
        if self._local_send is None and self.link_status != "AOS":
            raise LinkError("no link to the vehicle (LOS since "
                            f"{self.link_since_ns / 1e9:.1f} s Unix): the command was not sent; "
                            "send it again after AOS")

    def send_command(self, name: str, args: dict[str, Any], *, user: str) -> CommandRecord:
        """Validate and send (or hold, if critical) a command.

        Raises:
            ArgumentError: Bad command or arguments.
            LinkError: No link to the vehicle (LOS): nothing was sent or recorded.
        """
        self._check_link()
        return self.commander.submit(name, args, user=user, mode=self.store.mode)

    def retry_command(self, command_id: int, *, user: str) -> CommandRecord:
        """Re-send a timed-out command as the same packet (:meth:`Commander.retry`).

        Raises:
            KeyError, CommandStateError: See :meth:`Commander.retry`.
            LinkError: No link to the vehicle.
        """
        self._check_link()
        return self.commander.retry(command_id, user=user)

    def simctl(self, body: dict[str, Any], *, timeout_s: float = 10.0) -> dict[str, Any]:
        """Send a sim-control request to the sim's queryable and return its JSON reply."""
        if self._local_simctl is not None:
            return self._local_simctl(body)
        if self._session is None:
            raise LinkError("the ground segment is not started")
        replies = self._session.get(self.keys.simctl, payload=json.dumps(body).encode(),
                                    timeout=timeout_s)
        for reply in replies:
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
            return {"ok": False, "message": reply.err.payload.to_string()}
        return {"ok": False, "message": "the onboard sim did not answer (is it running?)"}

    def _on_audit(self, rec: Any) -> None:
        if self.archive:
            self.archive.write_json(AUDIT_TOPIC, rec.as_dict(), rec.ground_ns,
                                    schema_name="groundops.Audit")

    def _on_authority(self, state: dict[str, Any]) -> None:
        if self.archive:
            self.archive.write_json(T_AUTHORITY, state, state["ground_ns"],
                                    schema_name="groundops.Authority")
        self._emit({"type": "authority", **state})

    def _on_command_change(self, rec: CommandRecord) -> None:
        d = rec.as_dict()
        if self.archive:
            self.archive.write_json(T_COMMANDS, d, self._clock(), schema_name="groundops.Command")
        self._emit({"type": "command", **d})

    # -- incoming -----------------------------------------------------------------------------
    def _tm_pump(self, sub: Any) -> None:
        """Move TM samples from zenoh's queue to the inbox, many per GIL acquisition.

        Each packet is stamped with its ground reception time as it leaves zenoh's queue (within
        a GIL time slice of its arrival while the pump keeps up).
        """
        name_this_thread("ground-tm-pump")
        while True:
            batch: list[tuple[bytes, int]] = []
            try:
                smp = sub.recv()   # blocks in Rust with the GIL released
                batch.append((smp.payload.to_bytes(), time.time_ns()))
                while len(batch) < TM_BATCH and (smp := sub.try_recv()) is not None:
                    batch.append((smp.payload.to_bytes(), time.time_ns()))
            except zenoh.ZError:   # the session is closed and its queue empty
                if batch:
                    self._inbox.put(("tm_batch", batch, batch[0][1]))
                if not self._stop.is_set():
                    log.error("TM reception stopped: the zenoh session closed; restart the "
                              "server")
                return
            except Exception:  # noqa: BLE001 - keep receiving whatever one sample did
                log.exception("reading a TM sample from zenoh failed")
            if batch:
                self._inbox.put(("tm_batch", batch, batch[0][1]))

    def _ingest_loop(self) -> None:
        name_this_thread("ground-ingest")
        while True:
            kind, item, ground_ns = self._inbox.get()
            if kind == "stop":
                return
            if kind == "tm_batch":
                for raw, t_ns in item:
                    try:
                        self._ingest_tm(raw, t_ns)
                    except Exception:  # noqa: BLE001 - one bad packet must never stop ingest
                        log.exception("ingest of a TM packet failed")
                continue
            try:
                self.ingest(kind, item, ground_ns)
            except Exception:  # noqa: BLE001 - one bad sample must never stop ingest
                log.exception("ingest of a %s sample failed", kind)

    def _ingest_tm(self, raw: bytes, ground_ns: int) -> None:
        self.ingested += 1
        if self.archive:
            self.archive.write_raw(T_TM_RAW, raw, ground_ns)
        try:
            pkt = decode_tm(raw, self.dictionary)
        except PacketError as exc:
            apid = ((raw[0] & 0x07) << 8 | raw[1]) if len(raw) >= 2 else None
            self.store.count_bad_packet(apid)
            self._ground_event("TM_BAD_PACKET", "low", f"TM packet rejected ({exc.reason}): {exc}")
            return
        if pkt.obt_ns is not None and (self.last_obt_ns is None or pkt.obt_ns > self.last_obt_ns):
            self.last_obt_ns = pkt.obt_ns
        lost = self.store.count_packet(pkt.apid, pkt.seq_count, ground_ns)
        if lost:
            self._ground_event("TM_GAP", "low", f"{lost} TM packet(s) missing before sequence "
                               f"count {pkt.seq_count} (APID {pkt.apid:#x})")
        if pkt.service == 1:
            assert isinstance(pkt.content, VerificationReport)
            self.commander.on_report(pkt.content, obt_ns=pkt.obt_ns, ground_ns=ground_ns)
        elif pkt.service == 3:
            self._ingest_hk(pkt, ground_ns)
        elif pkt.service == 5:
            ev_def, args = pkt.content
            ev = self.store.add_onboard_event(ev_def, args, pkt.obt_ns, ground_ns)
            self._publish_event(ev)
        elif pkt.service == 17:
            self._ground_event("PING_REPLY", "info", "ping reply TM[17,2] received",
                               obt_ns=pkt.obt_ns)

    def _ingest_hk(self, pkt: TmPacket, ground_ns: int) -> None:
        assert pkt.packet is not None
        # Stored, limit-checked and put in JSON for the stream and the archive in one pass over
        # the values (each float formatted once); the hub streams msg.stream_text as is.
        values, alarms, texts = self.store.update_packet_json(
            pkt.packet, pkt.content, pkt.obt_ns, ground_ns, pkt.seq_count)
        self.samples_ingested += len(values)
        msg = TmMessage(type="tm", packet=pkt.packet, seq=pkt.seq_count, obt_ns=pkt.obt_ns,
                        ground_ns=ground_ns, params=values)
        if texts is not None:
            msg.stream_text = texts[0]
        if self.archive:
            if texts is not None:
                self.archive.write_json_encoded(
                    T_PARAMS, texts[1], ground_ns, schema_name="groundops.TmPacket",
                    schema=PARAMS_SCHEMA, publish_time_ns=pkt.obt_ns)
            else:
                self.archive.write_json(T_PARAMS, {
                    "packet": pkt.packet, "seq": pkt.seq_count, "obt_ns": pkt.obt_ns,
                    "ground_ns": ground_ns, "values": {k: v["value"] for k, v in values.items()}},
                    ground_ns, schema_name="groundops.TmPacket", schema=PARAMS_SCHEMA,
                    publish_time_ns=pkt.obt_ns)
        self._emit(msg)
        if alarms:
            self._publish_alarms(alarms, ground_ns)

    def _publish_alarms(self, alarms: list[Any], ground_ns: int) -> None:
        for alarm in alarms:
            d = alarm.as_dict()
            if self.archive:
                self.archive.write_json(T_ALARMS, d, ground_ns, schema_name="groundops.Alarm")
            self._emit({"type": "alarm", **d})

    def _ingest_truth(self, raw: bytes | dict[str, Any], ground_ns: int) -> None:
        truth = raw if isinstance(raw, dict) else json.loads(raw)
        self.last_truth = truth
        if self.archive:
            self.archive.write_json(T_TRUTH, truth, ground_ns, schema_name="groundops.Truth")
            t_ns = int(truth.get("obt_ns", ground_ns))
            self.archive.write_json(T_POSE, pose_in_frame(truth["q_BI"], truth["r_BM_I_m"], t_ns,
                                                          "moon_inertial"),
                                    ground_ns, schema_name="foxglove.PoseInFrame")
        self._emit({"type": "truth", **truth})

    def _ingest_alive(self, key: str, present: bool, ground_ns: int) -> None:
        node = key.rsplit("/", 1)[-1]
        (self._alive.add if present else self._alive.discard)(node)
        status = "AOS" if "onboard_sim" in self._alive else "LOS"
        if status != self.link_status:
            self.link_status, self.link_since_ns = status, ground_ns
            sev = "info" if status == "AOS" else "high"
            self._ground_event(f"LINK_{status}", sev, "acquisition of signal: the vehicle is on "
                               "the bus" if status == "AOS" else
                               "loss of signal: the vehicle left the bus")
            link = self.link()
            if self.archive:
                self.archive.write_json(T_LINK, link, ground_ns, schema_name="groundops.Link")
            self._emit({"type": "link", **link})
            alarm = self.store.condition_alarm(
                "link", status == "LOS", severity="critical", value=status,
                limit="AOS: the vehicle on the bus", now_ns=ground_ns)
            if alarm is not None:
                self._publish_alarms([alarm], ground_ns)

    def link(self) -> dict[str, Any]:
        """Link status and TM statistics."""
        return {"status": self.link_status, "since_ns": self.link_since_ns,
                **self.store.link_totals()}

    def _ground_event(self, name: str, severity: str, message: str, *,
                      obt_ns: int | None = None) -> None:
        ev = self.store.add_event(name, severity, obt_ns=obt_ns, ground_ns=self._clock(),
                                  source="ground", message=message)
        self._publish_event(ev)

    def _publish_event(self, ev: Event) -> None:
        d = ev.as_dict()
        if self.archive:
            self.archive.write_json(T_EVENTS, d, ev.ground_ns, schema_name="groundops.Event")
        self._emit({"type": "event", **d})

    def _timeout_loop(self) -> None:
        name_this_thread("ground-timeouts")
        while not self._stop.wait(0.1):
            self.commander.check_timeouts()

    # -- history ------------------------------------------------------------------------------
    def parameter_history(self, name: str, *, start_ns: int | None = None,
                          end_ns: int | None = None, limit: int = 10_000) -> list[dict[str, Any]]:
        """Samples of one parameter from the archive (every session file in the directory).

        Raises:
            KeyError: unknown parameter.
        """
        from .archive import iter_messages, session_files

        pdef = self.dictionary.parameters[name]
        if self.archive_dir is None:
            return []
        out: list[dict[str, Any]] = []
        for msg in iter_messages(session_files(Path(self.archive_dir)), topics=[T_PARAMS],
                                 start_ns=start_ns, end_ns=end_ns):
            d = msg.json()
            if d.get("packet") != pdef.packet:
                continue
            out.append({"obt_ns": d["obt_ns"], "ground_ns": d["ground_ns"],
                        "value": d["values"].get(name)})
        return out[-limit:]
