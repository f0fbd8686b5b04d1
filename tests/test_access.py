"""Access control on the live server: the audit trail of mutating requests, cross-origin
requests refused (no CORS grant, WebSocket origin checked), tokens required."""

from __future__ import annotations

import httpx
import pytest
import websockets.sync.client as ws_client
from websockets.exceptions import InvalidStatus, WebSocketException


def test_audit_trail_records_who_did_what_from_where(rehearsal):
    with rehearsal.client("op") as op, rehearsal.client("cond") as cond:
        assert op.post("/api/commands", json={"name": "PING", "args": {}}).status_code == 201
        assert op.post("/api/commands", json={"name": "NOPE", "args": {}}).status_code == 422
        assert cond.post("/api/simctl", json={"op": "status"}).status_code == 200
    with httpx.Client(base_url=rehearsal.base_url) as anon:
        assert anon.post("/api/commands", json={"name": "PING", "args": {}}).status_code == 401
    with rehearsal.client("fd1") as fd:
        recs = fd.get("/api/audit?path_prefix=/api/commands").json()
        ping = next(r for r in recs if r["detail"].get("command") == "PING" and r["user"] == "op")
        assert ping["status"] == 201 and ping["client"] == "127.0.0.1" and ping["method"] == "POST"
        assert any(r["detail"].get("command") == "NOPE" and r["status"] == 422 for r in recs)
        assert any(r["user"] is None and r["status"] == 401 for r in recs)   # unauthenticated
        sim = fd.get("/api/audit?user=cond").json()
        assert sim and sim[0]["detail"]["simctl"] == {"op": "status"}
    with rehearsal.client("op") as op:
        assert op.get("/api/audit").status_code == 403       # flight directors only


def test_no_cross_origin_grant_and_websocket_origin_checked(rehearsal):
    with httpx.Client(base_url=rehearsal.base_url) as c:
        r = c.options("/api/commands", headers={"Origin": "http://evil.example",
                                                "Access-Control-Request-Method": "POST"})
        assert "access-control-allow-origin" not in {k.lower() for k in r.headers}
    token = rehearsal.tokens["view"]
    url = rehearsal.base_url.replace("http", "ws") + f"/api/stream?token={token}"
    with pytest.raises((InvalidStatus, WebSocketException, ConnectionError)):
        with ws_client.connect(url, open_timeout=10,
                               additional_headers={"Origin": "http://evil.example"}) as ws:
            ws.recv(timeout=5)
    # the console's own origin is fine
    host = rehearsal.base_url.split("://", 1)[1]
    with ws_client.connect(url, open_timeout=10, additional_headers={"Origin": f"http://{host}"}
                           ) as ws:
        assert '"snapshot"' in ws.recv(timeout=10)
