"""Benchmarks: ``groundops bench NAME`` prints one JSON object per figure.

- ``tm``: TM packets/s and parameter samples/s that the ground decodes, limit-checks and archives,
  fed over real zenoh on loopback by a separate publisher process; with the count of lost packets.
- ``tc``: command latency from submission to ``accepted`` and to ``completed``, p50 and p99, against
  a real sim process at real-time speed.
- ``archive``: messages/s the MCAP writer sustains.
- ``sim``: simulated seconds per wall second of the onboard sim at unthrottled speed.
- ``ingest``: CPU time per TM packet of the server's ingest path, by thread (in one process, no
  network; :mod:`groundops._bench_ingest`).
- ``descent``: real-time factor of a full unthrottled descent (``pdi`` scenario to touchdown)
  with all flight software and the TM/TC services, and the time to build the checkpoint.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import platform
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any


def free_port() -> int:
    """A free TCP port on 127.0.0.1."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _figure(bench: str, figure: str, value: float, unit: str, **context: Any) -> dict[str, Any]:
    return {"bench": bench, "figure": figure, "value": value, "unit": unit,
            "machine": f"{platform.machine()} {os.cpu_count()} cpu", **context}


def _percentile(values: list[float], p: float) -> float:
    s = sorted(values)
    k = (len(s) - 1) * p / 100
    lo, hi = math.floor(k), math.ceil(k)
    return s[lo] + (s[hi] - s[lo]) * (k - lo)


def _tm_publisher(endpoint: str, rate: float, seconds: float, ready: Any) -> None:
    """Child process: publish real HK/event packets from a Simulation at ``rate`` packets/s."""
    import zenoh

    from onboard_sim.simulation import Simulation

    from .bus import Keys, open_session

    packets: list[bytes] = []
    sim = Simulation(send_tm=packets.append)
    while len(packets) < 20_000:
        sim.step_cycles(10)
    session = open_session(connect=[endpoint])
    pub = session.declare_publisher(Keys().tm, congestion_control=zenoh.CongestionControl.BLOCK,
                                    reliability=zenoh.Reliability.RELIABLE)
    time.sleep(1.0)
    ready.set()
    n = int(rate * seconds)
    t0 = time.perf_counter()
    for i in range(n):
        src = packets[i % len(packets)]
        # Re-stamp the sequence count so the ground's gap counter sees one continuous stream.
        raw = bytearray(src)
        raw[2] = (raw[2] & 0xC0) | ((i >> 8) & 0x3F)
        raw[3] = i & 0xFF
        pub.put(_recrc(bytes(raw)))
        if (i & 63) == 0:
            lag = i / rate - (time.perf_counter() - t0)
            if lag > 0:
                time.sleep(lag)
    time.sleep(0.5)
    session.close()


def _recrc(raw: bytes) -> bytes:
    from fastcrc import crc16  # spacepackets' own CRC (CRC-16/CCITT-FALSE = IBM-3740)

    return raw[:-2] + crc16.ibm_3740(raw[:-2]).to_bytes(2, "big")


def bench_tm(seconds: float = 10.0, rate: float = 6000.0) -> Iterator[dict[str, Any]]:
    """Ground TM ingest throughput over zenoh with archive, and lost packets."""
    from .dictionary import load
    from .ground import GroundSegment

    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    with tempfile.TemporaryDirectory() as tmp:
        ground = GroundSegment(load(), listen=[endpoint], archive_dir=Path(tmp)).start()
        ctx = mp.get_context("spawn")
        ready = ctx.Event()
        proc = ctx.Process(target=_tm_publisher, args=(endpoint, rate, seconds, ready))
        proc.start()
        ready.wait(60)
        start_count, start_samples = ground.ingested, ground.samples_ingested
        t0 = time.perf_counter()
        proc.join()
        # Done when every packet is decoded and every archive record is written to the file.
        while ground._inbox.qsize() > 0:
            time.sleep(0.01)
        assert ground.archive is not None
        ground.archive.flush(timeout=120)
        elapsed = time.perf_counter() - t0
        received = ground.ingested - start_count
        samples = ground.samples_ingested - start_samples
        link = ground.store.link_totals()
        archived = ground.archive.stats.written
        ground.stop()
    sent = int(rate * seconds)
    yield _figure("tm", "tm_packets_per_s", received / elapsed, "packets/s", offered_rate=rate,
                  seconds=round(elapsed, 2), received=received, sent=sent)
    yield _figure("tm", "parameter_samples_per_s", samples / elapsed, "samples/s",
                  samples=samples, archived_records=archived)
    yield _figure("tm", "tm_lost", sent - received + link["tm_lost"], "packets",
                  gaps=link["tm_gaps"], bad=link["tm_bad_packets"])


def bench_tc(count: int = 200) -> Iterator[dict[str, Any]]:
    """Latency of PING from HTTP POST to ``accepted`` and ``completed``, sim at real time."""
    import threading

    import argon2
    import uvicorn

    from .app import ServerConfig, create_app
    from .auth import Authenticator, UserStore
    from .client import GroundClient
    from .dictionary import load

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    http_port = free_port()
    sim = subprocess.Popen([sys.executable, "-m", "groundops", "sim", "--zenoh", endpoint,
                            "--speed", "1", "--parent-pid", str(os.getpid())],
                           stdout=subprocess.DEVNULL)
    with tempfile.TemporaryDirectory() as tmp:
        store = UserStore(Path(tmp) / "users.json", hasher=argon2.PasswordHasher(
            time_cost=1, memory_cost=8, parallelism=1))
        store.add("bench", "operator", "bench-password")
        app = create_app(ServerConfig(dictionary=load(), authenticator=Authenticator(store),
                                      connect=[endpoint], archive_dir=Path(tmp) / "archive"))
        server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=http_port,
                                               log_level="warning"))
        thread = threading.Thread(target=server.run, daemon=True)
        thread.start()
        acc: list[float] = []
        comp: list[float] = []
        try:
            while not server.started:
                time.sleep(0.05)
            deadline = time.time() + 30
            while app.state.ground.link_status != "AOS" and time.time() < deadline:
                time.sleep(0.1)
            time.sleep(1.0)
            with GroundClient(f"http://127.0.0.1:{http_port}", "bench", "bench-password") as c:
                for _ in range(count):
                    t_post = time.time_ns()
                    h = c.send("PING", wait=False)
                    h.await_complete(10)
                    st_acc, st_comp = h.stage("accepted"), h.stage("completed")
                    if st_acc and st_acc["status"] == "ok":
                        acc.append((st_acc["ground_ns"] - t_post) / 1e6)
                    if st_comp and st_comp["status"] == "ok":
                        comp.append((st_comp["ground_ns"] - t_post) / 1e6)
        finally:
            server.should_exit = True
            thread.join(10)
            sim.terminate()
            sim.wait(5)
    for name, vals in (("accepted", acc), ("completed", comp)):
        for p in (50, 99):
            yield _figure("tc", f"post_to_{name}_p{p}", round(_percentile(vals, p), 3), "ms",
                          samples=len(vals), of=count, speed=1)


class _Clocks:
    """Wall and process CPU time of a timed block, s.

    On a shared machine the wall time includes waiting for a core; the process CPU time does not,
    so ``sim_s / cpu_s`` is what a free core would give (both are reported).
    """

    def __enter__(self) -> "_Clocks":
        self._w0, self._c0 = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.wall_s = time.perf_counter() - self._w0
        self.cpu_s = time.process_time() - self._c0

    def context(self, sim_s: float) -> dict[str, float]:
        """Figure context: wall and CPU seconds and the real-time factor against CPU time."""
        return {"wall_s": round(self.wall_s, 2), "cpu_s": round(self.cpu_s, 2),
                "real_time_factor_cpu": round(sim_s / self.cpu_s, 1)}


def _sim_rtf(sim: Any, seconds: float) -> tuple[float, _Clocks]:
    end_ns = sim.time_ns + int(seconds * 1e9)
    with _Clocks() as clocks:
        while sim.time_ns < end_ns:
            sim.step_cycles(10)
    return seconds / clocks.wall_s, clocks


def bench_sim(seconds: float | None = None) -> Iterator[dict[str, Any]]:
    """Real-time factor of the unthrottled sim (full flight software, TM generated).

    Two runs: one orbit of ``lunar-orbit`` in Normal mode, and a DOI-like Delta-V sequence
    (configure, arm, slew, settle, 20 m/s main-engine burn, reverse slew) planned on board time.
    ``seconds`` shortens the Normal-mode run (default: one orbital period).
    """
    from groundops.dictionary import load
    from groundops.packets import encode_tc
    from onboard_sim.simulation import Simulation

    d = load()
    n = [0]
    sim = Simulation(dictionary=d, send_tm=lambda _p: n.__setitem__(0, n[0] + 1))
    truth = sim.spacecraft.truth()
    r = math.sqrt(sum(x * x for x in truth["r_BM_I_m"]))
    period_s = 2 * math.pi * math.sqrt(r**3 / 4.9028e12)
    run_s = seconds or period_s
    rtf, clocks = _sim_rtf(sim, run_s)
    yield _figure("sim", "real_time_factor_normal_orbit", round(rtf, 1), "sim s / wall s",
                  sim_seconds=round(run_s, 1), **clocks.context(run_s), tm_packets=n[0])

    sim = Simulation(dictionary=d, send_tm=lambda _p: None)
    sim.step_cycles(10)
    v = sim.spacecraft.truth()["v_BM_I_mps"]
    vn = math.sqrt(sum(x * x for x in v))
    retro = [-x / vn for x in v]
    cfg = {"engine": "MAIN", "dv_mps": 20.0, "dir_x": retro[0], "dir_y": retro[1],
           "dir_z": retro[2], "end_mode": "DV", "max_duration_s": 60.0, "settle_s": 30.0,
           "attitude_ref": "INERTIAL"}
    sim.submit_tc(encode_tc(d.commands["DV_CONFIGURE"], cfg, seq_count=1))
    sim.step_cycles(2)
    # Ignition 10 min ahead leaves room for the forward slew and settling, as the planner does.
    start_s = (sim.obt_ns + 600_000_000_000) / 1e9
    sim.submit_tc(encode_tc(d.commands["DV_START"], {"start_obt_s": start_s}, seq_count=2))
    rtf, clocks = _sim_rtf(sim, 1200.0)
    state = sim.housekeeping_values().get("dvs_state")
    yield _figure("sim", "real_time_factor_doi_sequence", round(rtf, 1), "sim s / wall s",
                  sim_seconds=1200.0, **clocks.context(1200.0), final_sequencer_state=state)


def bench_descent(seed: int = 0) -> Iterator[dict[str, Any]]:
    """Real-time factor of a whole descent: the ``pdi`` scenario in a :class:`Simulation` (every
    flight-software task, 10 Hz descent TM and housekeeping encoded), unthrottled, from 2 s
    before PDI to touchdown (mode LANDED); and how long the checkpoint takes to build (the
    pre-descent sequence flown from S4, braking profile planned)."""
    from onboard_sim.simulation import Simulation

    n = [0]
    t0 = time.perf_counter()
    sim = Simulation("pdi", seed, send_tm=lambda _p: n.__setitem__(0, n[0] + 1))
    build = time.perf_counter() - t0
    yield _figure("descent", "pdi_checkpoint_build_s", round(build, 2), "s",
                  sim_seconds=round(sim.time_ns / 1e9, 1))
    start_ns = sim.time_ns
    limit_ns = start_ns + 2000 * 10**9
    with _Clocks() as clocks:
        while sim.spacecraft.mode != "LANDED" and sim.time_ns < limit_ns:
            sim.step_cycles(10)
    sim_s = (sim.time_ns - start_ns) / 1e9
    td = sim.spacecraft.truth().get("touchdown") or {}
    yield _figure("descent", "real_time_factor_descent", round(sim_s / clocks.wall_s, 1),
                  "sim s / wall s", sim_seconds=round(sim_s, 1), **clocks.context(sim_s),
                  tm_packets=n[0],
                  landed=sim.spacecraft.mode == "LANDED",
                  touchdown_v_vertical_mps=td.get("v_vertical_mps"),
                  miss_m=td.get("miss_m"))
    # The same descent without the TM/TC services: physics and flight software alone (what a
    # batch run pays).
    from onboard_sim.spacecraft import Spacecraft

    sc = Spacecraft("pdi", seed)
    start_ns = sc.time_ns
    step = 10 * sc.fsw_period_ns
    with _Clocks() as clocks:
        while sc.mode != "LANDED" and sc.time_ns < start_ns + 2000 * 10**9:
            sc.advance(step)
    sim_s = (sc.time_ns - start_ns) / 1e9
    yield _figure("descent", "real_time_factor_descent_without_tm",
                  round(sim_s / clocks.wall_s, 1), "sim s / wall s", sim_seconds=round(sim_s, 1),
                  **clocks.context(sim_s), landed=sc.mode == "LANDED")


def run(name: str, *, seconds: float | None = None, count: int = 200) -> Iterator[dict[str, Any]]:
    """Run benchmark ``name``."""
    if name == "tm":
        yield from bench_tm(seconds or 10.0)
    elif name == "tc":
        yield from bench_tc(count)
    elif name == "descent":
        yield from bench_descent()
    elif name == "console":
        from ._bench_console import bench_console

        yield from bench_console(seconds=seconds or 10.0)
    elif name in ("cameras", "vision"):
        from ._bench_cameras import bench_cameras

        yield from bench_cameras()
    elif name == "montecarlo":
        from .montecarlo._cli import bench_montecarlo

        yield from bench_montecarlo(count if count != 200 else None)
    elif name == "fuzz":
        from ._bench_fuzz import bench_fuzz

        yield from bench_fuzz(None if count == 200 else count)
    elif name == "ingest":
        from ._bench_ingest import bench_ingest

        yield from bench_ingest(20_000 if count == 200 else count)
    elif name == "soak":
        from ._bench_soak import bench_soak

        yield from bench_soak(seconds or 600.0)
    elif name == "sim":
        yield from bench_sim(seconds)
    elif name == "archive":
        from .archive import bench_archive_figures

        yield from bench_archive_figures(max(count, 1) * 500)
    else:
        raise ValueError(f"unknown benchmark {name!r}")
