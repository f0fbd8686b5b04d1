"""``groundops bench console``: the web console under 1,000 TM packets/s.

A publisher process (standing in for the onboard sim: real housekeeping packets from a
:class:`~onboard_sim.simulation.Simulation`, re-stamped with one continuous sequence count)
sends TM over zenoh on loopback to a real ground server (FastAPI, WebSocket hub, archive). The
console page runs in headless Chromium on the Telemetry view. With ``window.__bench`` set, the page
records for every TM message the time it arrived and the time its values were written into the
visible DOM (the telemetry table's animation-frame flush), keyed by packet and sequence count;
a ``requestAnimationFrame`` loop records frame times.

Figures: latency from the packet leaving the publisher (``time.time_ns()`` just before
``put``) to its values drawn in the page, p50 and p99 (goal p99 ≤ 100 ms), the same to its
arrival in the page, and the page's frame rate (mean, worst one-second window, longest frame).
Packets whose rows are scrolled out of view are not "drawn" (the table brings those up to date
once a second) and are not counted. Browser and Python read the same system clock; the
offset between ``performance.timeOrigin + performance.now()`` and ``time.time_ns()`` is
measured and removed (its uncertainty, half a round trip, is reported).
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from .bench import _figure, _percentile, _recrc, free_port

CHROMIUM = "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]
USER, PASSWORD = "bench", "bench-console-pass"


def _publisher(endpoint: str, rate: float, seconds: float, ready: Any, go: Any,
               out_path: str) -> None:
    """Child process: publish real HK packets at ``rate`` packets/s; write the send times."""
    import zenoh

    from onboard_sim.simulation import Simulation

    from .bus import Keys, open_session

    pool: list[bytes] = []

    def keep(raw: bytes) -> None:
        # Byte 7 is the PUS service type of a TM secondary header; 3 = housekeeping.
        if len(raw) > 7 and raw[7] == 3:
            pool.append(raw)

    sim = Simulation(send_tm=keep)
    while len(pool) < 4000:
        sim.step_cycles(10)
    session = open_session(connect=[endpoint])
    pub = session.declare_publisher(Keys().tm, congestion_control=zenoh.CongestionControl.BLOCK,
                                    reliability=zenoh.Reliability.RELIABLE)
    time.sleep(1.0)
    ready.set()
    go.wait(120)
    n = int(rate * seconds)
    sent: list[int] = []
    t0 = time.perf_counter()
    for i in range(n):
        raw = bytearray(pool[i % len(pool)])
        raw[2] = (raw[2] & 0xC0) | ((i >> 8) & 0x3F)   # one continuous 14-bit sequence count
        raw[3] = i & 0xFF
        pkt = _recrc(bytes(raw))
        # Pace every packet (not bursts): a burst would be queued latency of our own making.
        ahead = i / rate - (time.perf_counter() - t0)
        if ahead > 0.0005:
            time.sleep(ahead)
        sent.append(time.time_ns())
        pub.put(pkt)
    time.sleep(0.5)
    session.close()
    Path(out_path).write_text(json.dumps(sent))


def _metrics(cdp: Any) -> dict[str, float]:
    """Renderer main-thread counters (Chrome DevTools Performance domain), seconds."""
    return {m["name"]: m["value"] for m in cdp.send("Performance.getMetrics")["metrics"]}


_PAGE_PROBE = """() => {
  const b = window.__bench = { draws: [], recvs: [], frames: [], received: 0, busy_ms: 0, messages: 0 };
  const loop = (t) => { b.frames.push(t); requestAnimationFrame(loop); };
  requestAnimationFrame(loop);
  // Time spent handling stream messages (parse, model, bus) on the page's main thread.
  const ws = window.groundops.stream.ws;
  const orig = ws.onmessage;
  ws.onmessage = (ev) => { const t = performance.now(); orig(ev); b.busy_ms += performance.now() - t; b.messages += 1; };
  return true;
}"""


def _clock_offset_ms(page: Any) -> tuple[float, float]:
    """(page epoch ms − Python epoch ms, half round trip ms), best of 20 probes."""
    best: tuple[float, float] | None = None
    for _ in range(20):
        a = time.time_ns() / 1e6
        p = page.evaluate("() => performance.timeOrigin + performance.now()")
        b = time.time_ns() / 1e6
        cand = (p - (a + b) / 2, (b - a) / 2)
        if best is None or cand[1] < best[1]:
            best = cand
    assert best is not None
    return best


def bench_console(rate: float = 1000.0, seconds: float = 10.0, *, warmup_s: float = 2.0,
                  view: str = "telemetry",
                  trace: str | None = None) -> Iterator[dict[str, Any]]:
    """Console latency (packet sent → value drawn) and frame rate at ``rate`` TM packets/s.

    Args:
        rate: TM packets per second.
        seconds: How long the publisher sends.
        warmup_s: Packets sent in the first ``warmup_s`` seconds are not counted.
        view: Console view shown (``telemetry`` draws packets; another view, e.g. ``replay``,
            measures the stream into the page without drawing: a diagnostic).
        trace: Path for a Chrome performance trace of the run (a diagnostic; it slows the page).

    Yields:
        Figures (``groundops.bench`` style dicts).
    """
    import argon2
    import uvicorn
    from playwright.sync_api import sync_playwright

    from ._console_api import ensure_console_routes
    from .app import ServerConfig, create_app
    from .auth import Authenticator, UserStore
    from .dictionary import load

    if not Path(CHROMIUM).exists():
        raise RuntimeError("bench console needs Debian's chromium at /usr/bin/chromium "
                           "(apt-get install chromium)")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    http_port = free_port()
    with tempfile.TemporaryDirectory() as tmp:
        store = UserStore(Path(tmp) / "users.json", hasher=argon2.PasswordHasher(
            time_cost=1, memory_cost=8, parallelism=1))
        store.add(USER, "operator", PASSWORD)
        auth = Authenticator(store)
        app = create_app(ServerConfig(dictionary=load(), authenticator=auth, listen=[endpoint],
                                      archive_dir=Path(tmp) / "archive"))
        ensure_console_routes(app, auth)
        server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=http_port,
                                               log_level="warning"))
        thread = threading.Thread(target=server.run, daemon=True)
        thread.start()
        ctx = mp.get_context("spawn")
        ready, go = ctx.Event(), ctx.Event()
        out = os.path.join(tmp, "sent.json")
        proc = ctx.Process(target=_publisher, args=(endpoint, rate, seconds, ready, go, out))
        try:
            deadline = time.monotonic() + 30
            while not server.started:
                if time.monotonic() > deadline:
                    raise RuntimeError("the ground server did not start within 30 s")
                time.sleep(0.05)
            proc.start()
            with sync_playwright() as pw:
                browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
                page = browser.new_page(viewport={"width": 1600, "height": 1000})
                page.goto(f"http://127.0.0.1:{http_port}/#{view}")
                page.fill("#login-user", USER)
                page.fill("#login-pass", PASSWORD)
                page.click("#login-submit")
                page.wait_for_selector('#param-table tr[data-param="q_BI_w"]', state="attached",
                                       timeout=30_000)
                page.wait_for_function("() => window.groundops.stream.state === 'open'",
                                       timeout=30_000)
                if not ready.wait(120):
                    raise RuntimeError("the TM publisher did not get ready within 120 s")
                page.evaluate(_PAGE_PROBE)
                offset_ms, offset_err_ms = _clock_offset_ms(page)
                if trace:
                    browser.start_tracing(page=page, path=trace, screenshots=False)
                cdp = page.context.new_cdp_session(page)
                cdp.send("Performance.enable")
                m0 = _metrics(cdp)
                w0 = time.monotonic()
                go.set()
                proc.join(seconds + 120)
                m1 = _metrics(cdp)
                wall = time.monotonic() - w0
                if trace:
                    browser.stop_tracing()
                page.wait_for_timeout(1500)   # the last packets reach the page and a frame
                data = page.evaluate("() => ({draws: window.__bench.draws, recvs: window.__bench.recvs, frames: "
                                     "window.__bench.frames, received: window.__bench.received,"
                                     " origin: performance.timeOrigin, busy_ms: window.__bench.busy_ms,"
                                     " messages: window.__bench.messages})")
                browser.close()
            sent = json.loads(Path(out).read_text())
        finally:
            if proc.is_alive():
                proc.terminate()
            server.should_exit = True
            thread.join(10)

    n = len(sent)
    t_start_ms = sent[0] / 1e6 + warmup_s * 1000.0
    t_end_ms = sent[-1] / 1e6
    # Sequence counts are 14 bit: match each record to the latest send with that count before
    # it (a run sends fewer than 16,384 packets per 16 s, so there is no ambiguity).
    by_seq: dict[int, list[int]] = {}
    for i, t in enumerate(sent):
        by_seq.setdefault(i & 0x3FFF, []).append(t)

    def send_time(seq: int, t_recv_py: float) -> int | None:
        t = max((c for c in by_seq.get(int(seq), ()) if c / 1e6 <= t_recv_py + 5), default=None)
        return None if t is None or t / 1e6 < t_start_ms else t

    draw_lat: list[float] = []
    recv_lat: list[float] = []
    ground_lat: list[float] = []
    packets: set[str] = set()
    per_s: dict[int, list[float]] = {}
    for pk, seq, t_recv, t_draw, _tg in data["draws"]:
        t_send = send_time(seq, t_recv - offset_ms)
        if t_send is None:
            continue
        draw_lat.append(t_draw - offset_ms - t_send / 1e6)
        per_s.setdefault(int((t_send / 1e6 - t_start_ms) // 1000), []).append(draw_lat[-1])
        packets.add(str(pk))
    for seq, t_recv, t_ground in data["recvs"]:
        t_send = send_time(seq, t_recv - offset_ms)
        if t_send is None:
            continue
        recv_lat.append(t_recv - offset_ms - t_send / 1e6)
        ground_lat.append(t_ground - t_send / 1e6)   # ground reception stamp: Python's clock
    # frames in the measured window (page monotonic ms → Python epoch ms)
    frames = [data["origin"] + f - offset_ms for f in data["frames"]]
    frames = [f for f in frames if t_start_ms <= f <= t_end_ms]
    span_s = (frames[-1] - frames[0]) / 1000 if len(frames) > 1 else 0.0
    fps = (len(frames) - 1) / span_s if span_s > 0 else 0.0
    worst_window = min((sum(1 for f in frames if w <= f < w + 1000)
                        for w in frames if w + 1000 <= frames[-1]), default=0) if frames else 0
    gaps = [b - a for a, b in zip(frames, frames[1:])]
    ctx_common = {"rate": rate, "seconds": seconds, "sent": n, "received_by_page":
                  data["received"], "drawn_measured": len(draw_lat),
                  "packets_measured": sorted(packets), "clock_offset_ms": round(offset_ms, 3),
                  "clock_uncertainty_ms": round(offset_err_ms, 3)}
    for p in (50, 99):
        yield _figure("console", f"tm_to_draw_p{p}",
                      round(_percentile(draw_lat, p), 2) if draw_lat else None, "ms",
                      **ctx_common)
    for p in (50, 99):
        yield _figure("console", f"tm_to_page_p{p}", round(_percentile(recv_lat, p), 2), "ms",
                      rate=rate, samples=len(recv_lat))
    # A median that grows second by second means a stage cannot keep up with the rate.
    yield _figure("console", "tm_to_draw_p50_by_second",
                  [round(_percentile(v, 50), 1) for _k, v in sorted(per_s.items())], "ms",
                  rate=rate)
    yield _figure("console", "tm_to_ground_p99", round(_percentile(ground_lat, 99), 2), "ms",
                  rate=rate, p50=round(_percentile(ground_lat, 50), 2))
    yield _figure("console", "frame_rate_mean", round(fps, 1), "frames/s", rate=rate,
                  frames=len(frames))
    per_msg = data["busy_ms"] / data["messages"] if data["messages"] else None
    yield _figure("console", "page_ms_per_message", round(per_msg, 4) if per_msg else None,
                  "ms", rate=rate, messages=data["messages"],
                  main_thread_share=round(data["busy_ms"] / (seconds * 1000), 3))
    yield _figure("console", "frame_rate_worst_1s", worst_window, "frames/s", rate=rate)
    # Where the page's main thread went while the packets flowed (share of wall time).
    share = {k: round((m1.get(k, 0.0) - m0.get(k, 0.0)) / wall, 3)
             for k in ("TaskDuration", "ScriptDuration", "LayoutDuration", "RecalcStyleDuration")}
    yield _figure("console", "main_thread_busy", share["TaskDuration"], "share of wall time",
                  rate=rate, script=share["ScriptDuration"], layout=share["LayoutDuration"],
                  style=share["RecalcStyleDuration"], wall_s=round(wall, 2))
    yield _figure("console", "longest_frame_ms", round(max(gaps), 1) if gaps else None, "ms",
                  rate=rate, frame_p99_ms=round(_percentile(gaps, 99), 1) if gaps else None)


if __name__ == "__main__":  # pragma: no cover - manual run
    for fig in bench_console():
        print(json.dumps(fig))
