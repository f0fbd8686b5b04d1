"""The server's TM ingest plumbing made cheaper per packet: the archive writer's hand-over and
record writing, the WebSocket hub's batched fan-out, the 3D view's thinned feed, OS thread names
and the frozen start-up heap.

What a user relies on: the archive holds every message in order, byte-identical files to what
mcap's own writer makes, flush() still means "on disk now"; every live message reaches every
stream client in order, a housekeeping message with the JSON the encoder would have made; the
3D view still ends up showing the newest telemetry of every packet; the server's threads can be
told apart in ``top -H``. No timing assertions (speed is in ``groundops bench ingest``).
"""

from __future__ import annotations

import asyncio
import gc
import io
import json
import random
import sys
import threading
import time
from pathlib import Path

import pytest
from mcap.reader import SeekingReader
from mcap.writer import CompressionType, IndexType, Writer

from groundops import archive as A
from groundops._osthread import name_this_thread
from groundops._tm_json import TmMessage
from groundops.app import _STREAM_JSON, Hub, _Client, _ViewFeed

T0 = 1_700_000_000_000_000_000


# -- archive -----------------------------------------------------------------------------------
def _mcap_bytes(cls: type, seed: int) -> bytes:
    buf = io.BytesIO()
    w = cls(buf, chunk_size=4096, compression=CompressionType.ZSTD, index_types=IndexType.ALL)
    w.start(profile="", library="test")
    sid = w.register_schema(name="s", encoding="jsonschema", data=b"{}")
    chans = [w.register_channel(topic="/json", message_encoding="json", schema_id=sid),
             w.register_channel(topic="/raw", message_encoding="ccsds-space-packet",
                                schema_id=0)]
    rng = random.Random(seed)
    for i in range(3000):
        t = T0 + rng.randrange(10**9)          # log times out of order, as the ground's are
        w.add_message(chans[i % 2], log_time=t, publish_time=t - rng.randrange(10**6),
                      data=rng.randbytes(rng.randrange(0, 300)), sequence=i)
        if i % 701 == 0:
            w.flush()                          # the writer thread's time-bound chunk closes
    w.finish()
    return buf.getvalue()


@pytest.mark.parametrize("seed", [1, 2])
def test_the_fast_message_writer_writes_the_same_file_as_mcap(seed):
    fast = _mcap_bytes(A._FastMessageWriter, seed)
    assert fast == _mcap_bytes(Writer, seed)
    summary = SeekingReader(io.BytesIO(fast)).get_summary()
    assert summary is not None and summary.statistics.message_count == 3000


def test_messages_from_many_threads_are_archived_in_order_and_flush_means_written(tmp_path):
    w = A.ArchiveWriter(tmp_path, max_latency_s=5.0).start()
    try:
        def produce(k: int) -> None:
            for i in range(500):
                w.write_json(f"/t{k}", {"k": k, "i": i}, T0 + i, schema_name="test.Counter")
                w.write_json_encoded(f"/e{k}", json.dumps({"k": k, "i": i}).encode(), T0 + i,
                                     schema_name="test.Counter")
        threads = [threading.Thread(target=produce, args=(k,)) for k in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        # Far from the 5 s time bound: only flush() can have put these in the file.
        assert w.flush(timeout=30)
        assert w.stats.written == w.stats.flushed == 4000 and w.stats.queue_depth == 0
        by_topic: dict[str, list[int]] = {}
        for m in A.iter_messages([w.path]):
            by_topic.setdefault(m.topic, []).append(m.json()["i"])
        assert by_topic == {f"/{p}{k}": list(range(500)) for p in "te" for k in range(4)}
    finally:
        w.stop()
    assert A.check(w.path).status == "ok"


def test_an_idle_writer_wakes_for_a_single_message(tmp_path):
    """After a quiet spell the writer sleeps until the next message; that message still reaches
    the file by the time bound (checked by polling the live file, not by timing)."""
    w = A.ArchiveWriter(tmp_path, max_latency_s=0.1).start()
    try:
        w.write_raw("/tm/raw", b"first", T0)
        assert w.flush(timeout=30)
        time.sleep(0.3)                  # idle: nothing queued, nothing unflushed
        w.write_raw("/tm/raw", b"second", T0 + 1)
        deadline = time.monotonic() + 20
        seen: list[bytes] = []
        while len(seen) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
            seen = [m.data for m in A.iter_messages([w.path])]
        assert seen == [b"first", b"second"]
    finally:
        w.stop()
    assert w.stats.dropped == 0


def test_write_json_encoded_rejects_what_write_json_rejects(tmp_path):
    w = A.ArchiveWriter(tmp_path)
    try:
        with pytest.raises(ValueError, match="schema_name"):
            w.write_json_encoded("/x", b"{}", T0, schema_name="")
        with pytest.raises(ValueError, match="outside"):
            w.write_json_encoded("/x", b"{}", -1, schema_name="s")
    finally:
        w.stop()


# -- hub -----------------------------------------------------------------------------------------
def _run_loop() -> tuple[asyncio.AbstractEventLoop, threading.Thread]:
    loop = asyncio.new_event_loop()
    t = threading.Thread(target=loop.run_forever, daemon=True)
    t.start()
    return loop, t


def _stop_loop(loop: asyncio.AbstractEventLoop, t: threading.Thread) -> None:
    loop.call_soon_threadsafe(loop.stop)
    t.join(5)
    loop.close()


def _wait_for(pred, timeout: float = 20.0) -> bool:
    deadline = time.monotonic() + timeout
    while not pred() and time.monotonic() < deadline:
        time.sleep(0.01)
    return pred()


def test_the_hub_delivers_every_message_in_order_with_the_prebuilt_json():
    loop, t = _run_loop()
    try:
        hub = Hub(loop)
        clients = [_Client(), _Client()]
        asyncio.run_coroutine_threadsafe(_add(hub, clients), loop).result(5)
        sent = []
        for i in range(300):
            if i % 3:
                msg = {"type": "event", "id": i, "message": "ü"}
            else:
                msg = TmMessage(type="tm", packet="GNC", seq=i, obt_ns=i, ground_ns=i,
                                params={})
                msg.stream_text = _STREAM_JSON.encode(msg)
            sent.append(_STREAM_JSON.encode(msg))
            hub.publish_threadsafe(msg)
            if i % 50 == 0:
                time.sleep(0.02)         # quiet spells: a new batch starts each time
        hub.publish_threadsafe({"type": "truth", "obt_ns": 1})   # not for the console
        assert _wait_for(lambda: all(len(c.queue) == len(sent) for c in clients))
        time.sleep(0.05)
        for c in clients:
            got = [c.pop() for _ in range(len(c.queue))]
            assert got == sent
    finally:
        _stop_loop(loop, t)


def test_the_hub_streams_a_tm_message_as_its_stream_text():
    loop, t = _run_loop()
    try:
        hub = Hub(loop)
        c = _Client()
        asyncio.run_coroutine_threadsafe(_add(hub, [c]), loop).result(5)
        msg = TmMessage(type="tm", packet="GNC", seq=1, obt_ns=2, ground_ns=3, params={})
        msg.stream_text = '{"made":"by the ingest thread"}'
        hub.publish_threadsafe(msg)
        assert _wait_for(lambda: len(c.queue) == 1)
        assert c.pop() == '{"made":"by the ingest thread"}'
    finally:
        _stop_loop(loop, t)


async def _add(hub: Hub, clients: list[_Client]) -> None:
    hub.clients.update(clients)


# -- 3D view feed --------------------------------------------------------------------------------
def test_the_view_feed_thins_a_flood_but_always_ends_on_the_newest_message():
    loop, t = _run_loop()
    try:
        got: list[dict] = []
        lock = threading.Lock()

        def listener(msg: dict) -> None:
            with lock:
                got.append(msg)

        feed = _ViewFeed(listener, loop, period_s=0.05)
        for i in range(400):           # a flood: far faster than one per 50 ms
            feed({"type": "tm", "packet": "GNC", "seq": i})
            feed({"type": "tm", "packet": "DESCENT", "seq": i})
            feed({"type": "tm", "packet": "ORBIT", "seq": i})
        feed({"type": "link", "status": "AOS"})
        assert _wait_for(lambda: any(m.get("packet") == "GNC" and m["seq"] == 399 for m in got)
                         and any(m.get("packet") == "DESCENT" and m["seq"] == 399 for m in got))
        time.sleep(0.2)
        with lock:
            gnc = [m["seq"] for m in got if m.get("packet") == "GNC"]
            orbit = [m["seq"] for m in got if m.get("packet") == "ORBIT"]
            links = [m for m in got if m.get("type") == "link"]
        assert gnc == sorted(gnc) and gnc[-1] == 399 and len(gnc) < 400
        assert orbit == list(range(400))          # the flown track: never thinned
        assert links == [{"type": "link", "status": "AOS"}]
    finally:
        _stop_loop(loop, t)


def test_the_view_feed_passes_slow_telemetry_unchanged():
    loop, t = _run_loop()
    try:
        got: list[dict] = []
        feed = _ViewFeed(got.append, loop, period_s=0.01)
        for i in range(5):
            feed({"type": "tm", "packet": "GNC", "seq": i})
            time.sleep(0.03)             # slower than one per period: nothing held back
        assert [m["seq"] for m in got] == list(range(5))
    finally:
        _stop_loop(loop, t)


# -- threads and heap ----------------------------------------------------------------------------
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="OS thread names: Linux only")
def test_a_named_thread_shows_its_name_to_the_os():
    seen: dict[str, str] = {}

    def body() -> None:
        name_this_thread("ground-ingest-and-more")          # longer than the kernel's 15
        seen["comm"] = Path(f"/proc/self/task/{threading.get_native_id()}/comm").read_text()

    th = threading.Thread(target=body)
    th.start()
    th.join()
    assert seen["comm"].strip() == "ground-ingest-a"


def test_the_app_freezes_the_start_up_heap_once(monkeypatch):
    from groundops import app as app_module

    calls: list[str] = []
    monkeypatch.setattr(app_module, "_HEAP_FROZEN", False)
    monkeypatch.setattr(gc, "freeze", lambda: calls.append("freeze"))
    monkeypatch.setattr(gc, "collect", lambda *a: calls.append("collect") or 0)
    app_module._freeze_startup_heap()
    app_module._freeze_startup_heap()
    assert calls == ["collect", "freeze"]
