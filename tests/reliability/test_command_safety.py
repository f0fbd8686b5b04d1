"""Command safety on the live server, short forms (issue 9, "Command safety and access"):
critical commands held for a flight director other than the sender, with a configurable release
expiry; one command-authority holder, taken and handed over, visible to everyone; tokens that
expire; logins rate-limited; all of it in the queryable audit trail (also in the archive)."""

from __future__ import annotations

import time

import httpx
import pytest

from groundops.bench import free_port
from tests.conftest import PASSWORD, serve_ground, start_sim, wait_for

pytestmark = pytest.mark.timeout(180)
EXPIRY_S = 2.0


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("safety")
    ep = f"tcp/127.0.0.1:{free_port()}"
    sim = start_sim(ep, "--speed", "1")
    gs = serve_ground(tmp, connect=[ep], release_expiry_s=EXPIRY_S)
    try:
        wait_for(lambda: gs.ground().link_status == "AOS", 30, "AOS")
        yield gs
    finally:
        gs.stop()
        sim.kill()
        sim.wait(5)


def _state(c, cid):
    return c.get(f"/api/commands/{cid}").json()


CRITICAL = {"name": "SET_FDIR", "args": {"check": "RATE_SAFE", "enabled": True}}


def test_a_held_critical_command_expires_unreleased_and_cannot_be_released_after(server):
    with server.client("fd1") as fd1, server.client("fd2") as fd2, server.client("op") as op:
        rec = fd1.post("/api/commands", json=CRITICAL).json()
        assert rec["state"] == "awaiting_release" and rec["criticality_reason"]
        assert fd1.post(f"/api/commands/{rec['id']}/release").status_code == 409   # the sender
        assert op.post(f"/api/commands/{rec['id']}/release").status_code == 403    # no right
        done = wait_for(lambda: (s := _state(fd2, rec["id"]))["state"] == "timeout" and s,
                        EXPIRY_S + 5, "the release to expire")
        held = next(s for s in done["stages"] if s["stage"] == "awaiting_release")
        assert held["status"] == "timeout" and "not released within 2 s" in held["message"]
        assert done["seq_count"] is None                  # nothing left the ground
        r = fd2.post(f"/api/commands/{rec['id']}/release")
        assert r.status_code == 409 and "timeout" in r.json()["detail"]
        # the audit trail has the hold, both refused releases and the late one
        trail = fd1.get(f"/api/audit?path_prefix=/api/commands/{rec['id']}/release").json()
        assert sorted((a["user"], a["status"]) for a in trail) == [
            ("fd1", 409), ("fd2", 409), ("op", 403)]


def test_a_released_critical_command_names_its_releaser(server):
    with server.client("fd1") as fd1, server.client("fd2") as fd2:
        cid = fd1.post("/api/commands", json=CRITICAL).json()["id"]
        assert fd2.post(f"/api/commands/{cid}/release").status_code == 200
        done = wait_for(lambda: (s := _state(fd1, cid))["state"] == "completed" and s, 15,
                        "the released command to complete")
        assert done["released_by"] == "fd2" and done["user"] == "fd1"


def test_command_authority_one_holder_taken_handed_over_and_shown_to_everyone(server):
    with server.client("fd1") as fd1, server.client("op") as op, \
            server.client("op2") as op2, server.client("view") as view:
        assert op.post("/api/authority/take", json={}).status_code == 409   # operators cannot
        assert fd1.post("/api/authority/take", json={}).status_code == 200
        assert view.get("/api/authority").json()["holder"]["user"] == "fd1"
        r = op.post("/api/commands", json={"name": "PING", "args": {}})
        assert r.status_code == 409 and "fd1" in r.json()["detail"]
        assert fd1.post("/api/authority/hand_over", json={"user": "op"}).status_code == 200
        assert view.get("/api/authority").json()["holder"]["user"] == "op"
        assert op.post("/api/commands", json={"name": "PING", "args": {}}).status_code == 201
        assert op2.post("/api/commands", json={"name": "PING", "args": {}}).status_code == 409
        assert op.post("/api/authority/release", json={}).status_code == 200
        assert view.get("/api/authority").json()["holder"] is None
        assert op2.post("/api/commands", json={"name": "PING", "args": {}}).status_code == 201
        kinds = [a["path"] for a in fd1.get("/api/audit?path_prefix=/api/authority").json()]
        assert {"/api/authority/take", "/api/authority/hand_over",
                "/api/authority/release"} <= set(kinds)


def test_logins_are_rate_limited_even_with_the_right_password(server):
    url = f"{server.base_url}/api/login"
    codes = [httpx.post(url, json={"username": "op2", "password": "wrong-" + str(i)},
                        timeout=10).status_code for i in range(5)]
    assert codes == [401] * 5
    r = httpx.post(url, json={"username": "op2", "password": PASSWORD}, timeout=10)
    assert r.status_code == 429 and r.json()["detail"]
    assert "retry-after" in {k.lower() for k in r.headers}
    # another user from the same address is not locked out by op2's failures
    assert httpx.post(url, json={"username": "view", "password": PASSWORD},
                      timeout=10).status_code == 200


def test_tokens_expire(tmp_path):
    gs = serve_ground(tmp_path, connect=[], token_ttl_s=2.0)     # no sim needed
    try:
        with gs.client("view") as v:
            assert v.get("/api/parameters").status_code == 200
            time.sleep(2.5)
            r = v.get("/api/parameters")
            assert r.status_code == 401 and r.json()["detail"]
    finally:
        gs.stop()
