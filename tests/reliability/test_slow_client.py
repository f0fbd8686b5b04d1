"""Faults (issue 9): a WebSocket client that cannot keep up is decimated or dropped, without
slowing ingest or archive, and without costing other clients their data.

The real server (``groundops server`` subprocess, archive on) takes 2,000 TM packets/s over
zenoh. Connected to ``/api/stream`` at the same time: a normal client reading as fast as it can,
a slow one (5 ms per message, i.e. at most 200 of the 2,000 messages/s, until the flow ends;
then it catches up, like a console tab brought back to the front), and a stalled one that never
reads after the snapshot. The server's policy (``groundops/app.py``): a client's queue is bounded;
when full, the oldest TM of a packet that has a newer one queued is dropped and counted
(heartbeats report it); events, alarms and commands are never dropped, and a client so far behind
that only those are queued is closed with code 1013 and a reason.

No timed assertions: "does not slow ingest" is asserted as every packet received (sequence
counts) and archived while the slow clients were connected; the ingest lag is printed.
"""

from __future__ import annotations

import json

import pytest

from groundops._bench_soak import ServerProcess, last_hk_seq, run_soak, soak_figures

pytestmark = pytest.mark.timeout(240)

RATE = 2000.0
SECONDS = 10.0
EVENT_EVERY = 100   # 20 onboard events/s among the housekeeping


def _print(result, label: str) -> None:
    print()
    for fig in soak_figures(result):
        if fig["figure"].startswith(("ws_", "ingest_", "tm_")):
            fig = {k: v for k, v in fig.items() if k not in ("machine", "note", "bench")}
            print(f"{label}:", json.dumps(fig))


def _onboard_event_ids(result) -> set[int]:
    return {int(e["id"]) for e in result.events_on_ground if e["name"] == "SUN_ACQUIRED"}


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = ServerProcess(tmp_path_factory.mktemp("slow-client")).start()
    try:
        yield srv
    finally:
        srv.stop()


@pytest.fixture(scope="module")
def slow(server):
    # The slow client offers no compression and has a small receive buffer, so that the kernel
    # does not hide its slowness by buffering megabytes for it (browsers compress; the queue
    # policy is the same either way, this only makes it show within seconds).
    return run_soak(SECONDS, RATE, event_every=EVENT_EVERY, poll_hz=2.0, server=server,
                    slow_clients={"slow": {"read_delay_s": 0.005, "rcvbuf": 4096,
                                           "compress": False},
                                  "stalled": {"read_nothing": True}})


def test_ingest_and_archive_keep_pace_with_slow_clients(slow, capsys):
    """With a slow and a stalled client connected, every packet is received and archived."""
    with capsys.disabled():
        _print(slow, "slow-client")
    assert slow.sent == int(RATE * SECONDS)
    assert slow.received == slow.sent
    assert slow.link_end["tm_gaps"] == 0 and slow.lost == 0
    assert slow.archive["tm_raw"] == slow.sent
    assert slow.archive["seq_breaks"] == 0


def test_slow_client_is_decimated_or_dropped(slow):
    """The slow client got far fewer TM messages than were sent and was told so, or was closed
    with a clear code and reason."""
    c = slow.clients["slow"]
    assert c.error is None, c.error
    if c.close_code is not None:
        assert c.close_code == 1013 and "too slow" in (c.close_reason or "")
        return
    hk_sent = slow.sent - slow.publisher["events"]
    assert c.by_type.get("tm", 0) < hk_sent / 2
    assert c.max_dropped > 0, "heartbeats did not tell the client it was decimated"
    # It caught up once it read at full speed: the newest packet is never the one dropped.
    assert c.last_tm_seq == last_hk_seq(slow.sent, EVENT_EVERY)


def test_slow_client_still_gets_every_event(slow):
    """Decimation drops only telemetry: the slow client has every onboard event."""
    c = slow.clients["slow"]
    if c.close_code is not None:
        pytest.skip(f"the slow client was closed ({c.close_code} {c.close_reason})")
    assert _onboard_event_ids(slow) <= set(c.event_ids)
    assert len(_onboard_event_ids(slow)) == slow.publisher["events"]


def test_normal_client_gets_live_data_and_every_event(slow):
    """The client that keeps up is unaffected by the others: live TM to the newest packet and
    every event, in order, none missing."""
    c = slow.clients["normal"]
    assert c.error is None and c.close_code is None, (c.error, c.close_code, c.close_reason)
    assert c.last_tm_seq == last_hk_seq(slow.sent, EVENT_EVERY)
    assert c.by_type.get("tm", 0) > slow.clients["slow"].by_type.get("tm", 0)
    assert _onboard_event_ids(slow) <= set(c.event_ids)
    ids = c.event_ids
    assert ids == sorted(ids) and ids == list(range(ids[0], ids[-1] + 1))


def test_stalled_client_holds_bounded_memory(slow):
    """A client that reads nothing costs the server a bounded queue, not growing memory."""
    assert slow.clients["stalled"].messages == 0
    assert slow.rss_end_mb - slow.rss_warm_mb < 50.0, (slow.rss_warm_mb, slow.rss_end_mb)
    failed = [r for r in slow.requests if r[2] != 200]
    assert not failed and slow.requests


@pytest.fixture(scope="module")
def flood(server, slow):
    # Only events (2,000/s for 10 s): a client reading 10 per second falls more than the queue
    # (2,000) and the socket buffers (about 12,000 such messages on Linux loopback) behind on
    # messages that are never dropped.
    return run_soak(10.0, 2000.0, event_every=1, poll_hz=2.0, server=server,
                    slow_clients={"slow": {"read_delay_s": 0.1, "rcvbuf": 4096,
                                           "compress": False}})


def test_client_behind_on_events_is_closed_with_a_reason(flood, capsys):
    """A client too far behind on events is closed (1013, with a reason) rather than silently
    losing events; the normal client and the ground have them all."""
    with capsys.disabled():
        _print(flood, "event-flood")
    c = flood.clients["slow"]
    assert c.close_code == 1013, (c.close_code, c.close_reason, c.error, c.messages)
    assert "too slow" in c.close_reason and "reconnect" in c.close_reason
    ids = c.event_ids
    assert ids == list(range(ids[0], ids[-1] + 1)), "events were dropped before the close"
    normal = flood.clients["normal"]
    assert normal.close_code is None and normal.error is None
    assert normal.by_type.get("event", 0) >= flood.sent
    assert flood.received == flood.sent and flood.lost == 0
    assert flood.archive["tm_raw"] == flood.sent and flood.archive["seq_breaks"] == 0
