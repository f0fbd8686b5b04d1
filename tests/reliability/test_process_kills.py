"""SIGKILL of the sim mid-descent and of the ground server (issue 9, "Faults").

* The sim dies in Braking: within 3 s the ground raises a critical ``link`` alarm (LOS), keeps
  serving its API and the archive's history, and returns to AOS by itself when a sim comes back
  on the same endpoint; the alarm then returns to normal and clears once acknowledged.
* The ground server (``groundops server``, its own process) dies: ``groundops archive check
  --recover`` recovers its file losing at most about the last second (the archive closes a chunk
  at most 0.5 s after its oldest message); a restarted server opens a new file and still serves
  the history recorded before the kill.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import argon2
import httpx
import pytest

from groundops.bench import free_port
from tests.conftest import PASSWORD, serve_ground, start_sim, wait_for

pytestmark = pytest.mark.timeout(300)


def _param(c: httpx.Client, name: str):
    return c.get(f"/api/parameters/{name}").json()


def test_sim_killed_mid_descent_los_alarm_within_3_s_and_aos_when_it_returns(tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    sim = start_sim(ep, "--scenario", "pdi", "--speed", "1")
    gs = serve_ground(tmp_path, connect=[ep])
    try:
        with gs.client("view") as v, gs.client("op") as op:
            wait_for(lambda: gs.ground().link_status == "AOS", 60, "AOS (pdi takes ~10 s)")
            wait_for(lambda: _param(v, "descent_phase")["value"] == "BRAKING", 30,
                     "the descent to start")
            kill_ns = time.time_ns()
            sim.send_signal(signal.SIGKILL)
            sim.wait(5)

            def link_alarm():
                return next((a for a in v.get("/api/alarms").json()
                             if a["parameter"] == "link" and not a["in_limits"]), None)
            alarm = wait_for(link_alarm, 5, "the LOS alarm")
            assert alarm["severity"] == "critical" and alarm["value"] == "LOS"
            print(f"LOS alarm {(alarm['raised_ns'] - kill_ns) / 1e9:.2f} s after SIGKILL")
            assert alarm["raised_ns"] - kill_ns < 3e9
            # the server keeps serving: live values, events, the archive's history
            assert v.get("/api/health").json()["link"]["status"] == "LOS"
            assert _param(v, "descent_phase")["value"] == "BRAKING"
            assert any(e["name"] == "LINK_LOS" for e in v.get("/api/events").json())
            time.sleep(1.5)   # the archive's last chunk closes
            hist = v.get("/api/parameters/descent_phase/history").json()["samples"]
            assert [s["value"] for s in hist][-1] == "BRAKING"
            # a sim on the same endpoint: AOS again without any action on the ground
            sim = start_sim(ep, "--speed", "1")
            wait_for(lambda: gs.ground().link_status == "AOS", 30, "AOS after the sim returns")
            back = wait_for(lambda: next((a for a in v.get("/api/alarms").json()
                                          if a["id"] == alarm["id"] and a["in_limits"]), None),
                            5, "the link alarm back to normal")
            assert back["state"] == "active"      # latched until acknowledged
            assert op.post(f"/api/alarms/{alarm['id']}/ack").status_code == 200
            assert all(a["id"] != alarm["id"] for a in v.get("/api/alarms").json())
    finally:
        gs.stop()
        sim.kill()
        sim.wait(5)


def _server(tmp: Path, ep: str, port: int) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "groundops", "server", "--zenoh", ep, "--http-port", str(port),
         "--viser-port", str(free_port()), "--archive", str(tmp / "archive"),
         "--users", str(tmp / "users.json")],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def _login(base: str) -> httpx.Client:
    def up():
        try:
            return httpx.get(f"{base}/api/health", timeout=2).status_code == 200
        except httpx.HTTPError:
            return False
    wait_for(up, 60, "the server to answer")
    r = httpx.post(f"{base}/api/login", json={"username": "op", "password": PASSWORD})
    assert r.status_code == 200, r.text
    return httpx.Client(base_url=base, timeout=15,
                        headers={"Authorization": f"Bearer {r.json()['token']}"})


def test_server_killed_archive_recovers_and_a_restarted_server_serves_the_old_history(tmp_path):
    from groundops.archive import iter_messages, session_files
    from groundops.auth import UserStore

    UserStore(tmp_path / "users.json",
              hasher=argon2.PasswordHasher(time_cost=1, memory_cost=8, parallelism=1)
              ).add("op", "operator", PASSWORD)
    ep = f"tcp/127.0.0.1:{free_port()}"
    sim = start_sim(ep, "--speed", "1")
    port = free_port()
    server = _server(tmp_path, ep, port)
    base = f"http://127.0.0.1:{port}"
    try:
        with _login(base) as c:
            wait_for(lambda: c.get("/api/health").json()["link"]["status"] == "AOS", 30, "AOS")
            cid = c.post("/api/commands", json={"name": "PING", "args": {}}).json()["id"]
            wait_for(lambda: c.get(f"/api/commands/{cid}").json()["state"] == "completed", 10,
                     "PING to complete")
            time.sleep(3.0)
            last_tm_ns = c.get("/api/link").json()["last_tm_ground_ns"]
            kill_ns = time.time_ns()
            os.kill(server.pid, signal.SIGKILL)
            server.wait(5)
        files = session_files(tmp_path / "archive")
        assert len(files) == 1
        killed = files[0]
        bad = subprocess.run([sys.executable, "-m", "groundops", "archive", "check",
                              str(killed), "--json"], capture_output=True, text=True, timeout=60)
        assert bad.returncode != 0          # no footer: the check says so and how to recover
        fixed = subprocess.run([sys.executable, "-m", "groundops", "archive", "check",
                                str(killed), "--recover", "--json"], capture_output=True,
                               text=True, timeout=60)
        assert fixed.returncode == 0, fixed.stdout + fixed.stderr
        recovered = session_files(tmp_path / "archive")[0]
        assert recovered.name.endswith(".recovered.mcap")
        tm = [m.log_time_ns for m in iter_messages([recovered], topics=["/tm/raw"])]
        tc = list(iter_messages([recovered], topics=["/tc/raw"]))
        lost_s = (kill_ns - tm[-1]) / 1e9
        print(f"last archived TM {lost_s:.2f} s before SIGKILL "
              f"(last TM received {(kill_ns - last_tm_ns) / 1e9:.2f} s before)")
        assert lost_s <= 1.0 + 0.2            # 0.5 s chunk latency + 1 Hz packet spacing slack
        assert len(tc) == 1                   # the PING
        report = json.loads(fixed.stdout)
        assert report.get("recovered_status", "ok") == "ok"
        # restart: a new session file; the history before the kill is still served
        server = _server(tmp_path, ep, port)
        with _login(base) as c:
            wait_for(lambda: c.get("/api/health").json()["link"]["status"] == "AOS", 30, "AOS")
            time.sleep(1.5)
            hist = c.get(f"/api/parameters/tc_accepted_count/history?end_ns={kill_ns}").json()
            assert hist["samples"] and hist["samples"][-1]["value"] >= 1
            assert len(session_files(tmp_path / "archive")) == 2
    finally:
        if server.poll() is None:
            server.send_signal(signal.SIGTERM)
            try:
                server.wait(10)
            except subprocess.TimeoutExpired:
                server.kill()
        sim.kill()
        sim.wait(5)
