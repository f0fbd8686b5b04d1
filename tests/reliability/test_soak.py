"""Load (issue 9): the real ground server soaked at 2,000 TM packets/s for 60 s.

The CI form of ``groundops bench soak`` (10 minutes there). ``groundops server`` runs as its own
process with its archive on; a publisher process sends real housekeeping packets (and an ST[05]
event every 200) over zenoh on loopback; a WebSocket client follows ``/api/stream`` and a poller
makes five GET requests a second. API latency is measured and printed, not asserted (no timed
assertions in tests: the figure belongs to the benchmark); what is asserted is what an operator
relies on: nothing lost, everything archived, memory bounded, every request answered.
"""

from __future__ import annotations

import pytest

from groundops._bench_soak import last_hk_seq, run_soak, soak_figures

pytestmark = pytest.mark.timeout(240)

RATE = 2000.0        # TM packets/s (issue 9)
SECONDS = 60.0
EVENT_EVERY = 200     # one ST[05] event every 200 packets (10 events/s)
RSS_GROWTH_MB = 50.0  # issue 9: resident memory growth under 50 MB


@pytest.fixture(scope="module")
def soak(tmp_path_factory):
    return run_soak(SECONDS, RATE, event_every=EVENT_EVERY, workdir=tmp_path_factory.mktemp("soak"))


def test_soak_report(soak, capsys):
    """Print the figures (p99 latency and the rest) into the test output for the record."""
    import json

    with capsys.disabled():
        print()
        for fig in soak_figures(soak):
            fig = {k: v for k, v in fig.items() if k not in ("machine", "note", "bench")}
            print("soak:", json.dumps(fig))
    assert soak.sent == int(RATE * SECONDS)


def test_no_packet_lost_by_sequence_count(soak):
    """Every packet sent is accounted by the ground, and its sequence counts show no gap."""
    assert soak.received == soak.sent, (soak.link_end, soak.publisher)
    assert soak.link_end["tm_gaps"] == 0
    assert soak.link_end["tm_lost"] == 0
    assert soak.link_end["tm_bad_packets"] == 0
    assert soak.lost == 0


def test_every_packet_archived(soak):
    """The MCAP file the server closed holds every raw TM packet, in sequence order."""
    assert soak.server_exit is not None, "the server had to be killed: the file is unfinished"
    assert soak.archive["tm_raw"] == soak.sent
    assert soak.archive["seq_breaks"] == 0
    assert soak.archive["files"] == 1


def test_resident_memory_growth_bounded(soak):
    """Server RSS from the end of the warm-up to the end of the flow grows < 50 MB."""
    growth = soak.rss_end_mb - soak.rss_warm_mb
    assert len(soak.rss_mb) >= SECONDS / 2, "too few RSS samples to judge"
    assert growth < RSS_GROWTH_MB, (soak.rss_warm_mb, soak.rss_end_mb)


def test_every_api_request_answered(soak):
    """Every GET during the soak answered 200 (several per second, all through the run)."""
    assert len(soak.requests) >= SECONDS * 2, "the poller made too few requests"
    failed = [(round(t, 1), p, s) for t, p, s, _ms in soak.requests if s != 200]
    assert not failed
    # Requests were spread over the whole flow, not bunched at the start.
    assert max(t for t, *_ in soak.requests) >= SECONDS * 0.9


def test_stream_client_followed_the_flow(soak):
    """The WebSocket client got live TM up to the newest packet and every event."""
    c = soak.clients["normal"]
    assert c.error is None and c.close_code is None, (c.error, c.close_code, c.close_reason)
    assert c.by_type.get("tm", 0) > 0
    # The newest packet is never dropped from a stream, whatever the client's pace.
    assert c.last_tm_seq == last_hk_seq(soak.sent, EVENT_EVERY)
    onboard = soak.publisher["events"]
    assert c.by_type.get("event", 0) >= onboard
    ids = sorted(c.event_ids)
    assert ids == list(range(ids[0], ids[-1] + 1)), "an event was dropped from the stream"
