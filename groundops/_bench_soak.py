"""``groundops bench soak``: the real ground server under a sustained TM load (issue 9, Load).

Pieces, each its own process or thread so that none steals the server's CPU time slices inside
one interpreter:

- the **ground server**: ``groundops server`` as a subprocess (FastAPI, WebSocket hub, 3D view
  listener, MCAP archive on), zenoh peer listening on ``tcp/127.0.0.1:PORT``, scouting off;
- a **publisher** process standing in for the vehicle: real housekeeping packets from a
  :class:`~onboard_sim.simulation.Simulation`, with an ST[05] event every ``event_every``
  packets, all re-stamped with one continuous 14-bit sequence count (APID 66), published at
  ``rate`` packets/s with ``CongestionControl.BLOCK`` (a sample is never dropped by zenoh);
- WebSocket **stream clients** on ``/api/stream`` (one that reads everything by default; tests
  add slow ones);
- an **HTTP poller** doing a few ``GET`` requests per second and timing each;
- an **RSS sampler** reading the server process's resident memory once a second.

Figures (one JSON object per line): packets sent, received by the ground (its per-APID sequence
accounting, ``GET /api/link``), lost (sent − received, and the ground's own gap count), archived
(raw TM messages counted in the MCAP file after the server closed it, with sequence continuity
checked), how far the ground's count fell behind the publisher's schedule (``ingest_lag_max``),
RSS growth from the end of the warm-up to the end of the flow, the server's CPU time per packet
by thread (``server_cpu_per_packet``), API latency p50/p99/max overall,
per minute window and per path (requests while TM flows), and WebSocket messages received (with
their latency from ground reception and what the server dropped for them).

Run: ``python -c "from groundops._bench_soak import bench_soak; import json;
[print(json.dumps(f)) for f in bench_soak(600)]"`` (``groundops bench soak`` once wired in).
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import math
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from array import array
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .bench import _figure, _percentile, _recrc, free_port

USER, PASSWORD = "soak", "soak-bench-password"
#: What the poller asks for, round robin (cheap reads an operator's console makes all the time).
POLL_PATHS = ("/api/parameters/q_BI_w", "/api/events?limit=50", "/api/health", "/api/link",
              "/api/parameters/altitude_m", "/api/alarms")
APID = 66


# -- the vehicle stand-in ------------------------------------------------------------------------
def _publisher(endpoint: str, rate: float, seconds: float, event_every: int, ready: Any,
               go: Any, result: Any) -> None:
    """Child process: publish ``rate`` TM packets/s for ``seconds``; put a summary on ``result``.

    Every ``event_every``-th packet (0: none) is an ST[05] SUN_ACQUIRED event, the rest are the
    sim's housekeeping packets. Pacing is checked every 16 packets, so bursts are at most 16
    packets (8 ms at 2,000/s) long.
    """
    import zenoh

    from onboard_sim.simulation import Simulation

    from .bus import Keys, open_session
    from .dictionary import load
    from .packets import encode_event

    pool: list[bytes] = []

    def keep(raw: bytes) -> None:
        # Byte 7 is the PUS service type of a TM secondary header; 3 = housekeeping.
        if len(raw) > 7 and raw[7] == 3:
            pool.append(raw)

    sim = Simulation(send_tm=keep)
    while len(pool) < 1500:
        sim.step_cycles(10)
    event = encode_event(load().events["SUN_ACQUIRED"], {}, apid=APID, seq_count=0,
                         obt_ns=sim.obt_ns)
    keys = Keys()
    session = open_session(connect=[endpoint])
    token = session.liveliness().declare_token(keys.alive("onboard_sim"))
    pub = session.declare_publisher(keys.tm, congestion_control=zenoh.CongestionControl.BLOCK,
                                    reliability=zenoh.Reliability.RELIABLE)
    # Ready only once the ground's subscriber is matched: a put before that would go nowhere.
    deadline = time.monotonic() + 120
    while not pub.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.2)
    ready.set()
    go.wait(300)
    n = int(rate * seconds)
    events = 0
    behind_max = 0.0
    t0 = time.perf_counter()
    first_ns = time.time_ns()
    for i in range(n):
        if event_every and i % event_every == event_every - 1:
            src = event
            events += 1
        else:
            src = pool[i % len(pool)]
        raw = bytearray(src)
        raw[2] = (raw[2] & 0xC0) | ((i >> 8) & 0x3F)   # one continuous 14-bit sequence count
        raw[3] = i & 0xFF
        pub.put(_recrc(bytes(raw)))
        if (i & 15) == 15:
            ahead = (i + 1) / rate - (time.perf_counter() - t0)
            if ahead > 0:
                time.sleep(ahead)
            else:
                behind_max = max(behind_max, -ahead)
    elapsed = time.perf_counter() - t0
    last_ns = time.time_ns()
    time.sleep(0.5)
    result.put({"sent": n, "events": events, "elapsed_s": elapsed, "first_ns": first_ns,
                "last_ns": last_ns, "behind_max_s": behind_max})
    token.undeclare()
    session.close()


def last_hk_seq(sent: int, event_every: int) -> int | None:
    """Sequence count of the last housekeeping packet of a run of ``sent`` packets (None: none)."""
    i = sent - 1
    while i >= 0 and event_every and i % event_every == event_every - 1:
        i -= 1
    return i & 0x3FFF if i >= 0 else None


# -- the server ----------------------------------------------------------------------------------
def _die_with_parent() -> None:
    # Linux: the server gets SIGKILL if this process dies (a killed test must not leave it).
    with contextlib.suppress(Exception):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


@dataclass
class ServerProcess:
    """``groundops server`` in a subprocess with its own users file and archive directory."""

    workdir: Path
    zenoh: str = ""
    http_port: int = 0
    proc: subprocess.Popen | None = None
    token: str = ""
    exit_code: int | None = None
    #: How to start groundops (a diagnostic can wrap it): argv before ``server ...``.
    launcher: list[str] = field(default_factory=lambda: [sys.executable, "-m", "groundops"])

    @property
    def base_url(self) -> str:
        """``http://127.0.0.1:PORT``."""
        return f"http://127.0.0.1:{self.http_port}"

    @property
    def archive_dir(self) -> Path:
        """The server's archive directory."""
        return self.workdir / "archive"

    @property
    def pid(self) -> int:
        """Process id of the server."""
        assert self.proc is not None
        return self.proc.pid

    def start(self, timeout_s: float = 90.0) -> ServerProcess:
        """Start the server, wait until it answers, and log in the viewer user."""
        import argon2
        import httpx

        from .auth import UserStore

        users = self.workdir / "users.json"
        store = UserStore(users, hasher=argon2.PasswordHasher(time_cost=1, memory_cost=8,
                                                              parallelism=1))
        store.add(USER, "viewer", PASSWORD)
        self.zenoh = self.zenoh or f"tcp/127.0.0.1:{free_port()}"
        self.http_port = free_port()
        log = open(self.workdir / "server.log", "wb")  # noqa: SIM115 - closed with the process
        self.proc = subprocess.Popen(
            [*self.launcher, "server", "--zenoh", self.zenoh,
             "--zenoh-mode", "listen", "--http-port", str(self.http_port),
             "--viser-port", str(free_port()), "--archive", str(self.archive_dir),
             "--users", str(users)],
            stdout=log, stderr=subprocess.STDOUT, preexec_fn=_die_with_parent)
        log.close()
        deadline = time.monotonic() + timeout_s
        with httpx.Client(base_url=self.base_url, timeout=5.0) as c:
            while True:
                if self.proc.poll() is not None:
                    raise RuntimeError(f"groundops server exited with {self.proc.returncode}: "
                                       f"{self.log_tail()}")
                with contextlib.suppress(httpx.HTTPError):
                    if c.get("/api/health").status_code == 200:
                        break
                if time.monotonic() > deadline:
                    raise RuntimeError(f"groundops server did not answer within {timeout_s} s: "
                                       f"{self.log_tail()}")
                time.sleep(0.1)
            r = c.post("/api/login", json={"username": USER, "password": PASSWORD})
            r.raise_for_status()
            self.token = r.json()["token"]
        return self

    def log_tail(self, n: int = 2000) -> str:
        """The end of the server's output (for error messages)."""
        p = self.workdir / "server.log"
        return p.read_bytes()[-n:].decode(errors="replace") if p.exists() else ""

    def get(self, path: str) -> Any:
        """One authenticated GET, JSON answer."""
        import httpx

        r = httpx.get(self.base_url + path, headers={"Authorization": f"Bearer {self.token}"},
                      timeout=10.0)
        r.raise_for_status()
        return r.json()

    def stop(self, timeout_s: float = 120.0) -> int | None:
        """SIGINT (uvicorn's graceful shutdown: the archive file is finished), then wait."""
        if self.proc is None or self.proc.poll() is not None:
            return self.proc.returncode if self.proc else None
        self.proc.send_signal(signal.SIGINT)
        try:
            self.exit_code = self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.exit_code = self.proc.wait(10)
        return self.exit_code

    def kill(self) -> None:
        """Last resort (a failed run): SIGKILL the server."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)


# -- clients -------------------------------------------------------------------------------------
class StreamClient(threading.Thread):
    """A WebSocket client of ``/api/stream`` counting what it receives.

    Args:
        url: ``ws://127.0.0.1:PORT/api/stream?token=...``.
        read_delay_s: Pause after each message [s]: 0 reads as fast as it can; a slow console
            uses e.g. 0.02 (50 messages/s).
            Once :attr:`fast` is set (the soak sets it when the flow ends) it reads at full speed,
            as a console tab brought back to the front does.
        read_nothing: Never read after the handshake (a client whose socket stops draining).
        max_queue: Frames the websockets library buffers before it stops reading the socket.
        rcvbuf: ``SO_RCVBUF`` of the client socket [bytes] (None: the kernel's autotuning); a small
            one keeps the kernel from buffering thousands of messages for a slow reader.
        compress: Offer permessage-deflate (browsers do); without it each message takes more
            of the socket buffers, so a slow reader falls behind sooner.
    """

    def __init__(self, url: str, *, read_delay_s: float = 0.0, read_nothing: bool = False,
                 max_queue: int = 16, rcvbuf: int | None = None, compress: bool = True,
                 name: str = "stream") -> None:
        super().__init__(name=f"soak-{name}", daemon=True)
        self.url, self.read_delay_s, self.read_nothing = url, read_delay_s, read_nothing
        self.max_queue, self.rcvbuf, self.compress = max_queue, rcvbuf, compress
        self.stop_event = threading.Event()
        self.fast = threading.Event()
        self.connected = threading.Event()
        self.messages = 0
        self.by_type: dict[str, int] = {}
        self.event_ids: list[int] = []
        self.tm_latency_ms = array("d")   # ground reception -> this client, per TM message
        self.max_dropped = 0
        self.heartbeats = 0
        self.last_tm_seq: int | None = None
        self.last_data_t = time.monotonic()   # when the last message other than a heartbeat came
        self.close_code: int | None = None
        self.close_reason: str | None = None
        self.error: str | None = None

    def run(self) -> None:  # noqa: D102 - thread body
        import websockets.sync.client as ws_client
        from websockets.exceptions import ConnectionClosed

        sock = None
        if self.rcvbuf is not None:
            import socket
            from urllib.parse import urlsplit

            u = urlsplit(self.url)
            sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.rcvbuf)
            sock.connect((u.hostname, u.port))
        try:
            with ws_client.connect(self.url, sock=sock, max_size=None, max_queue=self.max_queue,
                                   compression="deflate" if self.compress else None,
                                   open_timeout=20, close_timeout=2) as ws:
                snapshot = json.loads(ws.recv(timeout=20))
                if snapshot.get("type") != "snapshot":
                    self.error = f"first message is {snapshot.get('type')!r}, not a snapshot"
                self.connected.set()
                if self.read_nothing:
                    self.stop_event.wait()
                    return
                while not self.stop_event.is_set():
                    try:
                        text = ws.recv(timeout=0.5)
                    except TimeoutError:
                        continue
                    self._count(text)
                    if self.read_delay_s and not self.fast.is_set():
                        time.sleep(self.read_delay_s)
        except ConnectionClosed as exc:
            rcvd = exc.rcvd
            self.close_code = rcvd.code if rcvd is not None else None
            self.close_reason = rcvd.reason if rcvd is not None else None
        except Exception as exc:  # noqa: BLE001 - reported to the caller
            self.error = f"{type(exc).__name__}: {exc}"
        finally:
            self.connected.set()

    def _count(self, text: str | bytes) -> None:
        now = time.time_ns()
        msg = json.loads(text)
        kind = msg.get("type", "?")
        self.messages += 1
        self.by_type[kind] = self.by_type.get(kind, 0) + 1
        if kind == "tm":
            self.tm_latency_ms.append((now - msg["ground_ns"]) / 1e6)
            self.last_tm_seq = int(msg["seq"])
        elif kind == "event":
            self.event_ids.append(int(msg["id"]))
        if kind != "heartbeat":
            self.last_data_t = time.monotonic()
        if kind == "heartbeat":
            self.heartbeats += 1
            self.max_dropped = max(self.max_dropped, int(msg.get("dropped", 0)))

    def stop(self) -> None:
        """Ask the thread to close its connection and end."""
        self.stop_event.set()


class Poller(threading.Thread):
    """GETs ``POLL_PATHS`` round robin at ``rate_hz``; records (start time, path, status, ms)."""

    def __init__(self, base_url: str, token: str, rate_hz: float = 5.0) -> None:
        super().__init__(name="soak-poller", daemon=True)
        self.base_url, self.token, self.period_s = base_url, token, 1.0 / rate_hz
        self.stop_event = threading.Event()
        self.samples: list[tuple[float, str, int, float]] = []
        self.link_samples: list[tuple[float, int]] = []   # (monotonic s, ground's TM count)

    def run(self) -> None:  # noqa: D102 - thread body
        import httpx

        with httpx.Client(base_url=self.base_url, timeout=30.0,
                          headers={"Authorization": f"Bearer {self.token}"}) as c:
            i = 0
            next_t = time.monotonic()
            while not self.stop_event.is_set():
                path = POLL_PATHS[i % len(POLL_PATHS)]
                i += 1
                t0 = time.monotonic()
                try:
                    r = c.get(path)
                    status = r.status_code
                except httpx.HTTPError:
                    status = 0   # no answer at all: counted as a failed request
                self.samples.append((t0, path, status, (time.monotonic() - t0) * 1000.0))
                if path == "/api/link" and status == 200:
                    # The count was read somewhere inside the request: take its middle.
                    t_mid = (t0 + time.monotonic()) / 2
                    self.link_samples.append((t_mid, int(r.json()["tm_packets"])))
                next_t += self.period_s
                self.stop_event.wait(max(0.0, next_t - time.monotonic()))


class RssSampler(threading.Thread):
    """Resident set size of process ``pid`` once per ``period_s``: (monotonic s, MB) samples."""

    def __init__(self, pid: int, period_s: float = 1.0) -> None:
        super().__init__(name="soak-rss", daemon=True)
        import psutil

        self.proc, self.period_s = psutil.Process(pid), period_s
        self.stop_event = threading.Event()
        self.samples: list[tuple[float, float]] = []

    def run(self) -> None:  # noqa: D102 - thread body
        import psutil

        while not self.stop_event.is_set():
            with contextlib.suppress(psutil.Error):
                self.samples.append((time.monotonic(), self.proc.memory_info().rss / 2**20))
            self.stop_event.wait(self.period_s)

    def at(self, t: float) -> float:
        """The first sample at or after monotonic time ``t`` (MB)."""
        return next((mb for ts, mb in self.samples if ts >= t), self.samples[-1][1])


#: OS thread names (``/proc/PID/task/TID/comm``) of the server's own threads, named by
#: groundops._osthread; zenoh's Rust threads carry these prefixes.
_NAMED_THREADS = ("ground-ingest", "ground-tm-pump", "ground-timeouts", "archive-writer")
_ZENOH_PREFIXES = ("rx-", "tx-", "net-", "acc-", "app-", "zenoh")


def thread_cpu_s(pid: int) -> dict[str, float]:
    """CPU time (user + system) of process ``pid`` so far by thread group [s].

    Groups: ``event_loop`` (the main thread: uvicorn's event loop, WebSocket frames, HTTP),
    the named ground threads (:data:`_NAMED_THREADS`), ``zenoh`` (its Rust threads: they run
    without the GIL) and ``other_python`` (the 3D view's threads, thread-pool workers).
    """
    import psutil

    out: dict[str, float] = {}
    with contextlib.suppress(psutil.Error):
        for t in psutil.Process(pid).threads():
            try:
                comm = Path(f"/proc/{pid}/task/{t.id}/comm").read_text().strip()
            except OSError:
                continue    # the thread ended meanwhile
            if t.id == pid:
                group = "event_loop"
            elif comm in _NAMED_THREADS:
                group = comm
            elif comm.startswith(_ZENOH_PREFIXES):
                group = "zenoh"
            else:
                group = "other_python"
            out[group] = out.get(group, 0.0) + t.user_time + t.system_time
    return out


# -- the archive ---------------------------------------------------------------------------------
def count_archive(directory: Path, start_ns: int | None = None) -> dict[str, int]:
    """Raw TM packets in the session files of ``directory``, and breaks in their sequence count.

    Args:
        directory: The archive directory.
        start_ns: Only messages logged at or after this time [ns since the Unix epoch].

    Returns:
        ``{"tm_raw", "seq_breaks", "events", "files"}``: raw TM messages, places where a packet's
        14-bit sequence count is not the previous one plus one (APID 66), event messages, files.
    """
    from .archive import iter_messages, session_files

    files = session_files(directory)
    n = breaks = events = 0
    last: int | None = None
    for m in iter_messages(files, topics=["/tm/raw", "/events"], start_ns=start_ns):
        if m.topic == "/events":
            events += 1
            continue
        n += 1
        d = m.data
        if ((d[0] & 0x07) << 8 | d[1]) != APID:
            continue
        seq = (d[2] & 0x3F) << 8 | d[3]
        if last is not None and seq != (last + 1) & 0x3FFF:
            breaks += 1
        last = seq
    return {"tm_raw": n, "seq_breaks": breaks, "events": events, "files": len(files)}


# -- one run -------------------------------------------------------------------------------------
@dataclass
class SoakResult:
    """Everything one soak run measured (see :func:`run_soak`)."""

    rate: float
    seconds: float
    warmup_s: float
    publisher: dict[str, Any]
    link_end: dict[str, Any]
    archive: dict[str, int]
    rss_mb: list[tuple[float, float]]
    rss_warm_mb: float
    rss_end_mb: float
    requests: list[tuple[float, str, int, float]]   # (seconds since flow start, path, status, ms)
    clients: dict[str, StreamClient]
    events_on_ground: list[dict[str, Any]]          # the server's event list at the end
    server_exit: int | None
    drain_s: float
    flow_start: float = 0.0
    #: (seconds since flow start, packets the ground is behind the publisher's schedule / rate)
    ingest_lag_s: list[tuple[float, float]] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def sent(self) -> int:
        """TM packets the publisher sent."""
        return int(self.publisher["sent"])

    @property
    def received(self) -> int:
        """TM packets the ground accounted (sequence counts, all APIDs)."""
        return int(self.link_end["tm_packets"])

    @property
    def lost(self) -> int:
        """Packets sent but not received, plus packets the ground saw missing by sequence."""
        return self.sent - self.received + int(self.link_end["tm_lost"])


def run_soak(seconds: float, rate: float, *, event_every: int = 200, warmup_s: float | None = None,
             poll_hz: float = 5.0, slow_clients: dict[str, dict[str, Any]] | None = None,
             workdir: Path | None = None, progress: Any = None,
             launcher: list[str] | None = None,
             server: ServerProcess | None = None) -> SoakResult:
    """Run one soak and return what was measured.

    Args:
        seconds: How long TM flows [s].
        rate: TM packets per second.
        event_every: One ST[05] event every this many packets (0: none).
        warmup_s: RSS growth is measured from this long after the flow starts [s]; default
            ``min(30, max(5, seconds / 6))``.
        poll_hz: HTTP GETs per second.
        slow_clients: Extra stream clients by name, each the keyword arguments of
            :class:`StreamClient` (e.g. ``{"slow": {"read_delay_s": 0.02}}``); a client
            ``"normal"`` reading as fast as it can is always there.
        workdir: Directory for the users file, archive and server log (default: a temporary one,
            removed afterwards).
        launcher: argv that starts groundops (default ``python -m groundops``).
        server: A started server to use (tests running several soaks); it is left running, and
            the archive is counted in its live file from this run's start on.
        progress: Optional callable ``progress(text)`` for a line of progress now and then.
    """
    if warmup_s is None:
        warmup_s = min(30.0, max(5.0, seconds / 6.0))
    with contextlib.ExitStack() as stack:
        if workdir is None:
            workdir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="soak-")))
        own_server = server is None
        if server is None:
            server = ServerProcess(Path(workdir), zenoh=f"tcp/127.0.0.1:{free_port()}")
            if launcher:
                server.launcher = list(launcher)
            stack.callback(server.kill)
        ctx = mp.get_context("spawn")
        ready, go, result_q = ctx.Event(), ctx.Event(), ctx.Queue()
        # The publisher builds its packet pool while the server starts (zenoh retries connecting).
        pub = ctx.Process(target=_publisher, name="soak-publisher", daemon=True,
                          args=(server.zenoh, rate, seconds, event_every, ready, go, result_q))
        pub.start()
        stack.callback(lambda: pub.is_alive() and pub.terminate())
        t_begin = time.monotonic()
        if own_server:
            server.start()
        t_server = time.monotonic()
        ws_url = f"ws://127.0.0.1:{server.http_port}/api/stream?token={server.token}"
        clients = {"normal": StreamClient(ws_url, name="normal")}
        for name, kw in (slow_clients or {}).items():
            clients[name] = StreamClient(ws_url, name=name, **kw)
        for c in clients.values():
            c.start()
        for c in clients.values():
            c.connected.wait(30)
        deadline = time.monotonic() + 120
        while not ready.wait(0.5):
            if not pub.is_alive() or time.monotonic() > deadline:
                raise RuntimeError(f"the TM publisher did not get ready (exit code "
                                   f"{pub.exitcode}); server log: {server.log_tail()}")
        rss = RssSampler(server.pid)
        poller = Poller(server.base_url, server.token, poll_hz)
        link0 = server.get("/api/link")
        rss.start()
        cpu0 = thread_cpu_s(server.pid)
        poller.start()
        flow_start = time.monotonic()
        flow_start_ns = time.time_ns()
        go.set()
        t_report = flow_start
        while pub.is_alive() and time.monotonic() - flow_start < seconds + 120:
            time.sleep(0.5)
            if progress is not None and time.monotonic() - t_report >= 30:
                t_report = time.monotonic()
                progress(f"{t_report - flow_start:.0f} s: link {server.get('/api/link')}, "
                         f"rss {rss.samples[-1][1]:.1f} MB")
        flow_end = time.monotonic()
        publisher = result_q.get(timeout=30)
        pub.join(10)
        # The publisher's first packet, on this process's monotonic clock.
        first = flow_start + (publisher["first_ns"] - flow_start_ns) / 1e9
        # Drain: the ground has accounted every packet (or stops making progress).
        t_drain = time.monotonic()
        link = server.get("/api/link")
        target = link0["tm_packets"] + publisher["sent"]
        last_progress, last_n = time.monotonic(), link["tm_packets"]
        while link["tm_packets"] < target and time.monotonic() - last_progress < 10:
            time.sleep(0.2)
            link = server.get("/api/link")
            if link["tm_packets"] != last_n:
                last_progress, last_n = time.monotonic(), link["tm_packets"]
        drain_s = time.monotonic() - t_drain
        cpu1 = thread_cpu_s(server.pid)   # flow and drain: every packet of the run is in
        # Slow readers catch up now. The newest packet is never dropped from a stream, so a
        # reading client has caught up when it has that one, when its stream was closed, or when
        # nothing but heartbeats came for 2 s.
        for c in clients.values():
            c.fast.set()
        last_hk = last_hk_seq(publisher["sent"], event_every)

        def behind(c: StreamClient) -> bool:
            return (c.is_alive() and not c.read_nothing
                    and not (last_hk is not None and c.last_tm_seq == last_hk)
                    and time.monotonic() - c.last_data_t < 2.0)

        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and any(behind(c) for c in clients.values()):
            time.sleep(0.1)
        time.sleep(0.5)
        poller.stop_event.set()
        rss.stop_event.set()
        poller.join(30)
        rss.join(5)
        events = server.get("/api/events?limit=2000")
        for c in clients.values():
            c.stop()
        for c in clients.values():
            c.join(15)
        link_end = {k: v - link0.get(k, 0) if k in ("tm_packets", "tm_lost", "tm_gaps",
                                                   "tm_bad_packets") else v
                    for k, v in link.items()}
        t_stop = time.monotonic()
        if own_server:
            exit_code = server.stop()
            t_count = time.monotonic()
            archive = count_archive(server.archive_dir)
        else:
            # The live file: wait until the writer has put this run's packets in closed chunks.
            exit_code = None
            t_count = time.monotonic()
            archive = count_archive(server.archive_dir, flow_start_ns)
            deadline = time.monotonic() + 60
            while archive["tm_raw"] < publisher["sent"] and time.monotonic() < deadline:
                time.sleep(0.5)
                archive = count_archive(server.archive_dir, flow_start_ns)
        t_done = time.monotonic()
        return SoakResult(
            rate=rate, seconds=seconds, warmup_s=warmup_s, publisher=publisher,
            link_end=link_end, archive=archive, rss_mb=rss.samples,
            rss_warm_mb=rss.at(flow_start + warmup_s), rss_end_mb=rss.at(flow_end),
            requests=[(t - flow_start, p, s, ms) for t, p, s, ms in poller.samples],
            clients=clients, events_on_ground=events,
            server_exit=exit_code, drain_s=drain_s, flow_start=flow_start,
            ingest_lag_s=[(t - first, (min(publisher["sent"], rate * (t - first))
                                       - (n - link0["tm_packets"])) / rate)
                          for t, n in poller.link_samples if first <= t <= flow_end],
            extra={"flow_wall_s": flow_end - flow_start,
                   "server_cpu_s": {k: v - cpu0.get(k, 0.0) for k, v in cpu1.items()},
                   "phases_s": {
                "server_start": round(t_server - t_begin, 2),
                "until_flow": round(flow_start - t_server, 2),
                "flow": round(flow_end - flow_start, 2),
                "drain_and_catch_up": round(t_stop - flow_end, 2),
                "server_stop": round(t_count - t_stop, 2),
                "archive_count": round(t_done - t_count, 2)}})


def _latency_figures(requests: list[tuple[float, str, int, float]], flow_s: float,
                     **ctx: Any) -> Iterator[dict[str, Any]]:
    # Latency while TM flows (the drain afterwards is not under load); failures at any time.
    failed = sum(1 for r in requests if r[2] != 200)
    requests = [r for r in requests if 0.0 <= r[0] <= flow_s]
    last_window = max(0, math.ceil(flow_s / 60.0 - 0.05) - 1)   # a last second joins minute 1
    ms = [r[3] for r in requests if r[2] == 200]
    for p in (50, 99):
        yield _figure("soak", f"api_latency_p{p}", round(_percentile(ms, p), 2) if ms else None,
                      "ms", requests=len(requests), failed=failed, **ctx)
    yield _figure("soak", "api_latency_max", round(max(ms), 2) if ms else None, "ms",
                  requests=len(requests), **ctx)
    windows: dict[int, list[float]] = {}
    for t, _p, status, lat in requests:
        if status == 200:
            windows.setdefault(min(int(t // 60), last_window), []).append(lat)
    yield _figure("soak", "api_latency_p99_per_minute",
                  [round(_percentile(v, 99), 2) for _k, v in sorted(windows.items())], "ms",
                  p50=[round(_percentile(v, 50), 2) for _k, v in sorted(windows.items())],
                  max=[round(max(v), 2) for _k, v in sorted(windows.items())], **ctx)
    by_path: dict[str, list[float]] = {}
    for _t, path, status, lat in requests:
        if status == 200:
            by_path.setdefault(path, []).append(lat)
    yield _figure("soak", "api_latency_p99_by_path",
                  {k: round(_percentile(v, 99), 2) for k, v in sorted(by_path.items())}, "ms",
                  **ctx)


def soak_figures(r: SoakResult) -> Iterator[dict[str, Any]]:
    """The figures of one run, ``groundops.bench`` style."""
    ctx = {"rate": r.rate, "seconds": r.seconds,
           "note": "2-core machine shared with other jobs; figures are under that load"}
    pub = r.publisher
    yield _figure("soak", "tm_sent", r.sent, "packets", achieved_rate=round(
        r.sent / pub["elapsed_s"], 1), publisher_behind_max_s=round(pub["behind_max_s"], 3),
        events_sent=pub["events"], **ctx)
    yield _figure("soak", "tm_received", r.received, "packets", drain_s=round(r.drain_s, 2),
                  phases_s=r.extra.get("phases_s"), **ctx)
    lag = [x for _t, x in r.ingest_lag_s]
    yield _figure("soak", "ingest_lag_max", round(max(lag), 3) if lag else None, "s",
                  samples=len(lag), note_lag="ground TM count vs the publisher's schedule, "
                  "sampled with GET /api/link", **ctx)
    yield _figure("soak", "tm_lost", r.lost, "packets", gaps=r.link_end["tm_gaps"],
                  ground_counted_lost=r.link_end["tm_lost"],
                  bad=r.link_end["tm_bad_packets"], **ctx)
    yield _figure("soak", "tm_archived", r.archive["tm_raw"], "packets",
                  seq_breaks=r.archive["seq_breaks"], files=r.archive["files"],
                  server_exit_code=r.server_exit, **ctx)
    peak = max(mb for t, mb in r.rss_mb if t >= r.flow_start + r.warmup_s) if r.rss_mb else None
    yield _figure("soak", "server_rss_growth", round(r.rss_end_mb - r.rss_warm_mb, 1), "MB",
                  rss_after_warmup_mb=round(r.rss_warm_mb, 1), rss_end_mb=round(r.rss_end_mb, 1),
                  rss_peak_mb=round(peak, 1) if peak else None, warmup_s=r.warmup_s, **ctx)
    cpu = r.extra.get("server_cpu_s") or {}
    if cpu and r.received:
        gil = sum(v for k, v in cpu.items() if k != "zenoh")
        yield _figure("soak", "server_cpu_per_packet", round(gil / r.received * 1e6, 1),
                      "us/packet", by_thread_us={k: round(v / r.received * 1e6, 1) for k, v in
                                                 sorted(cpu.items(), key=lambda kv: -kv[1])},
                      zenoh_us=round(cpu.get("zenoh", 0.0) / r.received * 1e6, 1),
                      note_cpu="CPU time of the server's Python threads (they share the GIL) "
                      "from flow start to drained, per packet received; zenoh's Rust threads "
                      "apart; HTTP polling and the WebSocket client's frames included", **ctx)
    yield from _latency_figures(r.requests, r.extra["flow_wall_s"], **ctx)
    for name, c in r.clients.items():
        lat = list(c.tm_latency_ms)
        yield _figure("soak", f"ws_messages_{name}", c.messages, "messages",
                      by_type=dict(sorted(c.by_type.items())), dropped_by_server=c.max_dropped,
                      tm_latency_p50_ms=round(_percentile(lat, 50), 2) if lat else None,
                      tm_latency_p99_ms=round(_percentile(lat, 99), 2) if lat else None,
                      close_code=c.close_code, error=c.error, **ctx)


def bench_soak(seconds: float = 600.0, rate: float = 2000.0) -> Iterator[dict[str, Any]]:
    """``groundops bench soak``: the real server at ``rate`` TM packets/s for ``seconds``.

    Yields:
        Figures (see the module docstring), one dict per JSON line.
    """
    def progress(text: str) -> None:
        print(f"[soak] {text}", file=sys.stderr, flush=True)

    yield from soak_figures(run_soak(seconds, rate, progress=progress))


if __name__ == "__main__":  # pragma: no cover - manual run
    for fig in bench_soak(float(sys.argv[1]) if len(sys.argv) > 1 else 600.0):
        print(json.dumps(fig))
