"""Every mutating endpoint and the live stream need a token, and each enforces its roles
(issue 9, "Command safety and access"; DESIGN §5: viewer reads, operator commands, flight director
releases and takes authority, conductor drives the sim).

The endpoints are enumerated from the server's own OpenAPI document, so a new mutating endpoint
that is not in ``EXPECTED`` fails the test until someone decides who may call it.
"""

from __future__ import annotations

import httpx
import pytest
import websockets.sync.client as ws_client
from websockets.exceptions import InvalidStatus, WebSocketException

from tests.conftest import PASSWORD, USERS

READ = {"viewer", "operator", "flight_director", "conductor"}
COMMAND = {"operator", "flight_director"}
#: Who may call each mutating endpoint (path template -> roles).
EXPECTED: dict[str, set[str]] = {
    "/api/logout": READ,
    "/api/archive/replay/seek": READ,
    "/api/archive/replay/end": READ,
    "/api/commands": COMMAND,
    "/api/commands/{command_id}/release": {"flight_director"},
    "/api/commands/{command_id}/retry": COMMAND,
    "/api/alarms/{alarm_id}/ack": COMMAND,
    "/api/alarms/{alarm_id}/shelve": COMMAND,
    "/api/alarms/{alarm_id}/unshelve": COMMAND,
    "/api/procedures/{name}/run": COMMAND,
    "/api/runs/{run_id}/answer": COMMAND,
    "/api/runs/{run_id}/{action}": COMMAND,
    "/api/authority/{action}": COMMAND,
    # planning computes and returns telecommands; it sends and changes nothing
    "/api/planner/{name}": READ,
    "/api/predescent/plan": READ,
    "/api/simctl": {"conductor"},
}
PUBLIC = {"/api/login"}
#: Path parameters that name nothing that exists (so an allowed caller changes nothing).
DUMMY = {"command_id": "999999", "alarm_id": "999999", "name": "no_such_thing",
         "run_id": "no-such-run", "action": "no_such_action"}
#: Bodies an allowed caller gets a quick 4xx for (an empty plan request would plan for real).
BODY = {"/api/predescent/plan": {"od": {"t_ns": 0}}}


def _mutating_paths(rehearsal) -> dict[str, str]:
    spec = httpx.get(f"{rehearsal.base_url}/openapi.json", timeout=10).json()
    return {p: m for p, ops in spec["paths"].items() for m in ops
            if m in ("post", "put", "patch", "delete")}


def _url(path: str) -> str:
    for k, v in DUMMY.items():
        path = path.replace("{" + k + "}", v)
    return path


def test_every_mutating_endpoint_is_in_the_role_table(rehearsal):
    found = set(_mutating_paths(rehearsal)) - PUBLIC
    assert found == set(EXPECTED), ("endpoints without a decided role set: "
                                    f"{sorted(found - set(EXPECTED))}; stale entries: "
                                    f"{sorted(set(EXPECTED) - found)}")


@pytest.mark.parametrize("token", [None, "not-a-token", "gop_" + "A" * 43])
def test_mutating_endpoints_refuse_requests_without_a_valid_token(rehearsal, token):
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    before = len(rehearsal.ground().commander.records)
    for path, method in _mutating_paths(rehearsal).items():
        if path in PUBLIC:
            continue
        r = httpx.request(method, f"{rehearsal.base_url}{_url(path)}", json={}, headers=headers,
                          timeout=10)
        assert r.status_code == 401, (path, r.status_code, r.text)
        assert r.json()["detail"], path
    assert len(rehearsal.ground().commander.records) == before


def test_each_role_gets_exactly_its_endpoints(rehearsal):
    by_role = {role: user for user, role in USERS.items()}
    before = len(rehearsal.ground().commander.records)
    for path, method in _mutating_paths(rehearsal).items():
        if path in PUBLIC:
            continue
        for role, user in by_role.items():
            token = rehearsal.tokens[user]
            if path == "/api/logout":      # a throwaway session: logout revokes the token
                token = httpx.post(f"{rehearsal.base_url}/api/login", timeout=10, json={
                    "username": user, "password": PASSWORD}).json()["token"]
            r = httpx.request(method, f"{rehearsal.base_url}{_url(path)}",
                              json=BODY.get(path, {}),
                              headers={"Authorization": f"Bearer {token}"}, timeout=30)
            if role in EXPECTED[path]:
                assert r.status_code not in (401, 403) and r.status_code < 500, \
                    (path, role, r.status_code, r.text)
            else:
                assert r.status_code == 403, (path, role, r.status_code, r.text)
                assert role in r.json()["detail"] or "role" in r.json()["detail"].lower(), \
                    (path, r.text)
    assert len(rehearsal.ground().commander.records) == before    # nothing was sent


def test_the_live_stream_needs_a_valid_token(rehearsal):
    base = rehearsal.base_url.replace("http", "ws") + "/api/stream"
    for url in (base, base + "?token=not-a-token"):
        with pytest.raises((InvalidStatus, WebSocketException, ConnectionError)):
            with ws_client.connect(url, open_timeout=10) as ws:
                ws.recv(timeout=5)
    with ws_client.connect(base + f"?token={rehearsal.tokens['view']}", open_timeout=10) as ws:
        assert '"snapshot"' in ws.recv(timeout=10)


def test_a_revoked_token_is_refused_everywhere(rehearsal):
    token = httpx.post(f"{rehearsal.base_url}/api/login", timeout=10, json={
        "username": "op", "password": PASSWORD}).json()["token"]
    h = {"Authorization": f"Bearer {token}"}
    assert httpx.get(f"{rehearsal.base_url}/api/parameters", headers=h).status_code == 200
    assert httpx.post(f"{rehearsal.base_url}/api/logout", headers=h).status_code == 204
    assert httpx.get(f"{rehearsal.base_url}/api/parameters", headers=h).status_code == 401
    r = httpx.post(f"{rehearsal.base_url}/api/commands", headers=h,
                   json={"name": "PING", "args": {}})
    assert r.status_code == 401
