"""Cutting and restoring the zenoh link between ground and vehicle (issue 9, "Faults").

The ground reaches the sim through a loopback TCP proxy the test can cut. What an operator relies
on: no telecommand is lost silently or executed twice. A command sent while the link is down is
refused (503, nothing recorded or sent); a command whose reports stop is marked ``timeout`` and
the ground never re-sends it by itself; an explicit operator retry sends the very same packet,
which the vehicle executes if it never got it, and rejects as a duplicate (ST[01] code
DUPLICATE) if it did. Telemetry lost in the cut shows as counted gaps.
"""

from __future__ import annotations

import time

import pytest

from groundops.bench import free_port
from tests.conftest import serve_ground, start_sim, wait_for
from tests.reliability._tcp_proxy import TcpProxy

pytestmark = pytest.mark.timeout(240)


@pytest.fixture(scope="module")
def linked(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("link")
    sim_port = free_port()
    sim = start_sim(f"tcp/127.0.0.1:{sim_port}", "--speed", "1")
    proxy = TcpProxy(free_port(), sim_port)
    gs = serve_ground(tmp, connect=[proxy.endpoint])
    try:
        wait_for(lambda: gs.ground().link_status == "AOS", 30, "AOS through the proxy")
        yield gs, proxy, sim
    finally:
        gs.stop()
        proxy.close()
        sim.kill()
        sim.wait(5)


def _accepted_count(gs) -> int | None:
    with gs.client("view") as c:
        return c.get("/api/parameters/tc_accepted_count").json()["value"]


def _fresh_accepted_count(gs) -> int:
    """tc_accepted_count from a SYSTEM packet received after this call."""
    with gs.client("view") as c:
        t0 = time.time_ns()

        def fresh():
            p = c.get("/api/parameters/tc_accepted_count").json()
            return p if p["value"] is not None and (p.get("ground_ns") or 0) > t0 else None
        return wait_for(fresh, 10, "a fresh SYSTEM packet")["value"]


def _tc_copies(gs, raw_hex: str) -> int:
    """How many times this TC packet went on the bus (the archive's raw TC channel)."""
    from groundops.archive import iter_messages

    time.sleep(1.5)                 # the archive's chunks close within about a second
    return sum(m.data.hex() == raw_hex for m in
               iter_messages([gs.ground().archive.path], topics=["/tc/raw"]))


def _record(gs, cid):
    with gs.client("view") as c:
        return c.get(f"/api/commands/{cid}").json()


def _reconnect(gs, proxy):
    proxy.restore()
    wait_for(lambda: gs.ground().link_status == "AOS", 30, "AOS after the link is restored",
             interval=0.05)


def test_command_during_los_is_refused_and_not_recorded(linked):
    gs, proxy, _ = linked
    with gs.client("op") as op:
        n_before = len(op.get("/api/commands/history").json())
        proxy.cut()
        wait_for(lambda: gs.ground().link_status == "LOS", 5, "LOS after the cut")
        r = op.post("/api/commands", json={"name": "PING", "args": {}})
        assert r.status_code == 503
        assert "LOS" in r.json()["detail"] and "not sent" in r.json()["detail"]
        assert len(op.get("/api/commands/history").json()) == n_before
    _reconnect(gs, proxy)


def test_tm_lost_in_a_cut_is_counted_as_gaps(linked):
    gs, proxy, _ = linked
    with gs.client("view") as c:
        before = c.get("/api/link").json()
        proxy.cut()
        wait_for(lambda: gs.ground().link_status == "LOS", 5, "LOS after the cut")
        time.sleep(2.0)               # housekeeping at ≥ 1 Hz goes on board, unheard
        _reconnect(gs, proxy)
        wait_for(lambda: c.get("/api/link").json()["tm_packets"] > before["tm_packets"] + 5, 10,
                 "telemetry after the cut")
        after = c.get("/api/link").json()
    assert after["tm_gaps"] > before["tm_gaps"]
    assert after["tm_lost"] >= before["tm_lost"] + 2      # at least 2 s of 1 Hz SYSTEM packets


def test_lost_acknowledgement_then_operator_retry_is_not_executed_twice(linked):
    """The telecommand reaches the vehicle but every report is lost: the ground marks it timed
    out and does nothing more; after the link returns the vehicle has executed it once; the
    operator's retry is rejected on board as a duplicate and executes nothing."""
    gs, proxy, _ = linked
    count0 = _fresh_accepted_count(gs)
    with gs.client("op") as op:
        proxy.uplink_only()
        cid = op.post("/api/commands", json={"name": "PING", "args": {}}).json()["id"]
        time.sleep(0.5)                # the packet is through; its reports are dropped
        proxy.cut()
        rec = wait_for(lambda: (r := _record(gs, cid))["state"] == "timeout" and r, 15,
                       "the command to time out")
        assert [s["status"] for s in rec["stages"] if s["stage"] == "accepted"] == ["timeout"]
        _reconnect(gs, proxy)
        assert _fresh_accepted_count(gs) == count0 + 1          # executed once, on board
        assert _record(gs, cid)["state"] == "timeout"
        # the ground did not re-send by itself: one copy of the packet on the TC channel
        assert _tc_copies(gs, rec["raw_hex"]) == 1
        r = op.post(f"/api/commands/{cid}/retry")
        assert r.status_code == 200, r.text
        rec = wait_for(lambda: (x := _record(gs, cid))["state"] == "failed" and x, 10,
                       "the retry's acceptance report")
    assert _tc_copies(gs, rec["raw_hex"]) == 2                  # the first attempt and the retry
    acc = [s for s in rec["stages"] if s["stage"] == "accepted"][0]
    assert acc["code"] == 0x0106 and "not executed again" in acc["message"]
    assert rec["retries"] == 1 and any(s["stage"] == "retry" for s in rec["stages"])
    time.sleep(1.2)
    assert _fresh_accepted_count(gs) == count0 + 1


def test_lost_uplink_then_operator_retry_executes_once(linked):
    """The telecommand is lost on the way up (the link dies before LOS is noticed): timeout,
    nothing executed; the retry executes it once and completes."""
    gs, proxy, _ = linked
    count0 = _fresh_accepted_count(gs)
    with gs.client("op") as op:
        proxy.blackhole()
        # the link is dead but not yet noticed (the zenoh lease has not expired): the packet
        # leaves the ground and is lost
        r = op.post("/api/commands", json={"name": "PING", "args": {}})
        assert r.status_code == 201, r.text
        cid = r.json()["id"]
        wait_for(lambda: _record(gs, cid)["state"] == "timeout", 15, "the command to time out")
        proxy.cut()
        _reconnect(gs, proxy)
        assert _fresh_accepted_count(gs) == count0             # never reached the vehicle
        assert op.post(f"/api/commands/{cid}/retry").status_code == 200
        rec = wait_for(lambda: (x := _record(gs, cid))["state"] == "completed" and x, 15,
                       "the retried command to complete")
    assert rec["retries"] == 1
    assert _fresh_accepted_count(gs) == count0 + 1


def test_retry_is_only_for_timed_out_commands(linked):
    gs, _, _ = linked
    with gs.client("op") as op:
        cid = op.post("/api/commands", json={"name": "PING", "args": {}}).json()["id"]
        wait_for(lambda: _record(gs, cid)["state"] == "completed", 10, "PING to complete")
        r = op.post(f"/api/commands/{cid}/retry")
        assert r.status_code == 409 and "only a command that was sent and timed out" in \
            r.json()["detail"]
        assert op.post("/api/commands/999999/retry").status_code == 404
    with gs.client("view") as v:
        assert v.post(f"/api/commands/{cid}/retry").status_code == 403
