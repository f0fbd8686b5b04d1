"""Shared fixtures: a whole rehearsal (sim process + ground server) on loopback ports."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import argon2
import httpx
import pytest

from groundops.bench import free_port

PASSWORD = "rehearsal-pass"
USERS = {"op": "operator", "op2": "operator", "fd1": "flight_director",
         "fd2": "flight_director", "cond": "conductor", "view": "viewer"}

pytest_plugins = ["groundops.proc.pytest_plugin"]


@dataclass
class Rehearsal:
    """A running rehearsal: sim subprocess + ground server thread."""

    base_url: str
    zenoh: str
    ground_zenoh: str
    archive_dir: Path
    sim: subprocess.Popen
    tokens: dict[str, str]
    app: object
    view: object
    procedures_dir: Path | None = None

    def client(self, user: str | None = None) -> httpx.Client:
        headers = {"Authorization": f"Bearer {self.tokens[user]}"} if user else {}
        return httpx.Client(base_url=self.base_url, headers=headers, timeout=15.0)

    def ground(self):
        return self.app.state.ground


def start_sim(zenoh: str, *args: str) -> subprocess.Popen:
    """The onboard sim as its own process, exactly as ``groundops run`` starts it."""
    return subprocess.Popen([sys.executable, "-m", "groundops", "sim", "--zenoh", zenoh,
                             "--parent-pid", str(os.getpid()), *args],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def wait_for(predicate, timeout: float, what: str, interval: float = 0.05):
    """Poll ``predicate`` until it returns something truthy; fail the test after ``timeout``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    pytest.fail(f"timed out after {timeout} s waiting for {what}")


@dataclass
class GroundServer:
    """A ground server on a loopback port, its users logged in."""

    base_url: str
    tokens: dict[str, str]
    app: object
    server: object
    thread: threading.Thread

    def client(self, user: str | None = None) -> httpx.Client:
        headers = {"Authorization": f"Bearer {self.tokens[user]}"} if user else {}
        return httpx.Client(base_url=self.base_url, headers=headers, timeout=15.0)

    def ground(self):
        return self.app.state.ground

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(10)


def serve_ground(tmp: Path, *, connect: list[str], listen: list[str] | None = None,
                 view=None, procedures_dir: Path | None = None,
                 token_ttl_s: float | None = None,
                 release_expiry_s: float | None = None) -> GroundServer:
    """Start a ground server (thread) with the test users, as ``groundops server`` would."""
    import uvicorn

    from groundops.app import ServerConfig, create_app
    from groundops.auth import Authenticator, TokenStore, UserStore
    from groundops.dictionary import load

    cheap = argon2.PasswordHasher(time_cost=1, memory_cost=8, parallelism=1)
    store = UserStore(tmp / "users.json", hasher=cheap)
    for name, role in USERS.items():
        store.add(name, role, PASSWORD, replace=True)
    http_port = free_port()
    authenticator = Authenticator(store, tokens=TokenStore(ttl_s=token_ttl_s)
                                  if token_ttl_s else None)
    config = ServerConfig(dictionary=load(), authenticator=authenticator, connect=connect,
                          listen=listen or [], archive_dir=tmp / "archive", view=view,
                          viser_url=view.url if view else None,
                          viser_port=view.port if view else None, procedures_dir=procedures_dir,
                          release_expiry_s=release_expiry_s)
    app = create_app(config)
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=http_port,
                                           log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    base = f"http://127.0.0.1:{http_port}"
    wait_for(lambda: server.started, 30, "the ground server to start")
    tokens = {}
    with httpx.Client(base_url=base, timeout=10) as c:
        for name in USERS:
            r = c.post("/api/login", json={"username": name, "password": PASSWORD})
            assert r.status_code == 200, r.text
            tokens[name] = r.json()["token"]
    return GroundServer(base, tokens, app, server, thread)


@pytest.fixture(scope="module")
def rehearsal(tmp_path_factory) -> Iterator[Rehearsal]:
    tmp = tmp_path_factory.mktemp("rehearsal")
    zenoh = f"tcp/127.0.0.1:{free_port()}"
    # The ground also listens, so a test's rogue peer can reach it (peers do not route).
    ground_zenoh = f"tcp/127.0.0.1:{free_port()}"
    sim = start_sim(zenoh, "--speed", "1")
    from groundops.view3d import LanderView

    view = LanderView(port=free_port()).start()
    # The library's procedures, copied so that tests can add their own next to them.
    import shutil

    from groundops.proc.api import procedures_dir

    procs = tmp / "procedures"
    shutil.copytree(procedures_dir(), procs, ignore=shutil.ignore_patterns("__pycache__"))
    gs = serve_ground(tmp, connect=[zenoh], listen=[ground_zenoh], view=view,
                      procedures_dir=procs)
    base, tokens, app, server, thread = gs.base_url, gs.tokens, gs.app, gs.server, gs.thread
    reh = Rehearsal(base, zenoh, ground_zenoh, tmp / "archive", sim, tokens, app, view, procs)
    wait_for(lambda: reh.ground().link_status == "AOS", 30, "AOS from the sim")
    try:
        yield reh
    finally:
        server.should_exit = True
        thread.join(10)
        view.stop()
        if reh.sim.poll() is None:
            reh.sim.send_signal(signal.SIGTERM)
            try:
                reh.sim.wait(5)
            except subprocess.TimeoutExpired:
                reh.sim.kill()
