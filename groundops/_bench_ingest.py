"""``groundops bench ingest``: CPU time the ground server spends per TM packet, by thread.

In one process, without network: the soak's packet mix (the sim's housekeeping packets with an
ST[05] event every 200th, one continuous sequence count) is fed to a
:class:`~groundops.ground.GroundSegment` with the MCAP archive on, whose listeners are the
server's (a :class:`~groundops.app.Hub` on its own event-loop thread with one client that drains
its queue as the ``/api/stream`` endpoint does, minus the socket, and optionally the 3D view).
The feed comes in bursts of 16 packets at ``rate`` packets/s, as the soak's publisher sends them,
so the hub and the archive see the batches they see in the server.

CPU time is read per thread (``pthread_getcpuclockid``), so other jobs on the machine change the
figures little (they do not count wall time). What a packet costs outside these threads (the zenoh
pump, the WebSocket frame and its compression, HTTP) is in ``groundops bench soak``'s
``server_cpu_per_packet`` figure instead.

Figures (one JSON object per line): ``decode_tm_us`` (the hot-path decoder) and
``decode_tm_reference_us`` (the spacepackets decoder it must agree with), then
``ingest_cpu_per_packet`` (µs of CPU per packet, all threads, with the per-thread split),
``gc_pauses`` (collections and their longest pause during the feed).
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from .bench import _figure, _recrc

#: One ST[05] event every this many packets, as in the soak.
EVENT_EVERY = 200
APID = 66
BURST = 16


def soak_packets(count: int, *, event_every: int = EVENT_EVERY, pool_size: int = 1500
                 ) -> list[bytes]:
    """The soak's TM stream: ``count`` packets with one continuous 14-bit sequence count.

    Args:
        count: Packets to return.
        event_every: Every this many packets one is an ST[05] SUN_ACQUIRED event (0: none).
        pool_size: Distinct housekeeping packets taken from the sim (then repeated).
    """
    from onboard_sim.simulation import Simulation

    from .dictionary import load
    from .packets import encode_event

    pool: list[bytes] = []

    def keep(raw: bytes) -> None:
        if len(raw) > 7 and raw[7] == 3:     # byte 7: PUS service type; 3 = housekeeping
            pool.append(raw)

    sim = Simulation(send_tm=keep)
    while len(pool) < pool_size:
        sim.step_cycles(10)
    event = encode_event(load().events["SUN_ACQUIRED"], {}, apid=APID, seq_count=0,
                         obt_ns=sim.obt_ns)
    out = []
    for i in range(count):
        src = event if event_every and i % event_every == event_every - 1 else pool[i % len(pool)]
        raw = bytearray(src)
        raw[2] = (raw[2] & 0xC0) | ((i >> 8) & 0x3F)
        raw[3] = i & 0xFF
        out.append(_recrc(bytes(raw)))
    return out


def _thread_cpu_s(t: threading.Thread) -> float:
    """CPU time of another thread of this process [s] (Linux, macOS)."""
    assert t.ident is not None
    return time.clock_gettime(time.pthread_getcpuclockid(t.ident))


def _decode_us(fn: Any, packets: list[bytes], dictionary: Any, repeat: int = 3) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.thread_time()
        for raw in packets:
            fn(raw, dictionary)
        best = min(best, time.thread_time() - t0)
    return best / len(packets) * 1e6


class _GcWatch:
    """Counts collections per generation and their pauses (``gc.callbacks``)."""

    def __init__(self) -> None:
        self.pauses: dict[int, list[float]] = {0: [], 1: [], 2: []}
        self._t0 = 0.0

    def __call__(self, phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
        else:
            self.pauses[info["generation"]].append((time.perf_counter() - self._t0) * 1e3)

    def summary(self) -> dict[str, Any]:
        return {f"gen{g}": {"n": len(v), "max_ms": round(max(v), 2) if v else 0.0,
                            "total_ms": round(sum(v), 1)} for g, v in self.pauses.items()}


def bench_ingest(count: int = 20_000, *, rate: float = 2000.0, view: bool = True
                 ) -> Iterator[dict[str, Any]]:
    """Per-packet CPU of the server's TM path (see the module docstring).

    Args:
        count: Packets fed.
        rate: Feed rate [packets/s] (bursts of 16); 0 feeds as fast as ingest goes.
        view: Also feed a started 3D view (:class:`~groundops.view3d.LanderView`), as the server
            does.

    Yields:
        Figures, one dict per JSON line.
    """
    from . import app as app_module
    from . import packets as pk
    from .app import Hub, _Client
    from .dictionary import load
    from .ground import GroundSegment

    d = load()
    stream = soak_packets(count)
    ctx = {"packets": count, "mix": f"sim housekeeping + 1 event per {EVENT_EVERY}"}
    # -- the decoder alone ----------------------------------------------------------------------
    sample = stream[: min(count, 6000)]
    yield _figure("ingest", "decode_tm_us", round(_decode_us(pk.decode_tm, sample, d), 2),
                  "us/packet", **ctx)
    ref = getattr(pk, "_decode_tm_reference", None)
    if ref is not None:
        yield _figure("ingest", "decode_tm_reference_us", round(_decode_us(ref, sample, d), 2),
                      "us/packet", note="spacepackets-based decoder (the behaviour reference)",
                      **ctx)

    # -- the pipeline -----------------------------------------------------------------------------
    with contextlib.ExitStack() as stack:
        tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="bench-ingest-")))
        ground = GroundSegment(d, archive_dir=tmp / "archive", clock_ns=time.time_ns)
        ground.start_local(lambda raw: None, lambda body: {"ok": False, "message": "bench"})
        stack.callback(ground.stop)
        loop = asyncio.new_event_loop()
        loop_thread = threading.Thread(target=loop.run_forever, name="bench-loop", daemon=True)
        loop_thread.start()
        stack.callback(loop_thread.join, 5)
        stack.callback(loop.call_soon_threadsafe, loop.stop)
        hub = Hub(loop)
        client = _Client()
        got = {"tm": 0, "frames": 0, "bytes": 0}
        expected_tm = sum(1 for raw in stream if raw[7] == 3)

        async def drain() -> None:
            # What /api/stream?batch=true does with its queue, minus the socket.
            from .app import STREAM_BATCH

            while True:
                if not client.queue:
                    client.ready.clear()
                    with contextlib.suppress(TimeoutError):
                        async with asyncio.timeout(1.0):
                            await client.ready.wait()
                    continue
                texts = [client.pop() for _ in range(min(len(client.queue), STREAM_BATCH))]
                frame = '{"type":"batch","messages":[' + ",".join(texts) + "]}"
                got["frames"] += 1
                got["bytes"] += len(frame)
                got["tm"] += sum(1 for t in texts if t.startswith('{"type":"tm"'))

        asyncio.run_coroutine_threadsafe(_add_client(hub, client), loop).result(5)
        drain_future = asyncio.run_coroutine_threadsafe(drain(), loop)
        ground.add_listener(hub.publish_threadsafe)
        lander_view = None
        if view:
            from .bench import free_port
            from .view3d import LanderView, view_listener

            lander_view = LanderView(port=free_port()).start()
            stack.callback(lander_view.stop)
            listener = view_listener(lander_view)
            feed_cls = getattr(app_module, "_ViewFeed", None)   # the server's wrapping, if any
            ground.add_listener(feed_cls(listener, loop) if feed_cls else listener)
        ground.ingest("alive", ("groundops/lander/alive/onboard_sim", True), time.time_ns())
        archive = ground.archive
        assert archive is not None
        writer = archive._thread
        assert writer is not None
        pusher = getattr(lander_view, "_pusher", None) if lander_view else None
        freeze = getattr(app_module, "_freeze_startup_heap", None)   # as the server's start-up
        if freeze is not None:
            freeze()
        watch = _GcWatch()
        ingest_cpu = [0.0]

        def feed() -> None:
            t_cpu = time.thread_time()
            t0 = time.perf_counter()
            for i in range(0, count, BURST):
                now = time.time_ns()
                for raw in stream[i:i + BURST]:
                    ground._ingest_tm(raw, now)
                if rate:
                    ahead = (i + BURST) / rate - (time.perf_counter() - t0)
                    if ahead > 0:
                        time.sleep(ahead)
            ingest_cpu[0] = time.thread_time() - t_cpu

        feeder = threading.Thread(target=feed, name="bench-ingest", daemon=True)
        threads = {"archive_writer": writer, "event_loop": loop_thread}
        if pusher is not None:
            threads["view_pusher"] = pusher
        cpu0 = {k: _thread_cpu_s(t) for k, t in threads.items()}
        proc0 = time.process_time()
        main0 = time.thread_time()
        gc.callbacks.append(watch)
        t_wall = time.perf_counter()
        try:
            feeder.start()
            feeder.join()
            deadline = time.monotonic() + 120
            while (got["tm"] + client.dropped < expected_tm and time.monotonic() < deadline):
                time.sleep(0.01)
            archive.flush(timeout=120)
        finally:
            gc.callbacks.remove(watch)
        wall = time.perf_counter() - t_wall
        cpu = {k: _thread_cpu_s(t) - cpu0[k] for k, t in threads.items()}
        cpu["ingest"] = ingest_cpu[0]
        total = time.process_time() - proc0 - (time.thread_time() - main0)
        cpu["other"] = max(0.0, total - sum(cpu.values()))
        drain_future.cancel()
        per = {k: round(v / count * 1e6, 1) for k, v in sorted(cpu.items(), key=lambda kv: -kv[1])}
        yield _figure("ingest", "ingest_cpu_per_packet", round(total / count * 1e6, 1),
                      "us/packet", by_thread_us=per, rate=rate, view=view,
                      wall_s=round(wall, 2), ws_tm_messages=got["tm"], ws_dropped=client.dropped,
                      ws_frames=got["frames"],
                      archived=archive.stats.written, **ctx)
        yield _figure("ingest", "gc_pauses", watch.summary(), "collections",
                      frozen=gc.get_freeze_count(), tracked=len(gc.get_objects()), **ctx)


async def _add_client(hub: Any, client: Any) -> None:
    hub.clients.add(client)
