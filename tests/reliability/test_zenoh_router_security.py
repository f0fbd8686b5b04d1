"""Multi-host zenoh security in router mode, on loopback (issue 9, "Secure defaults").

``groundops router --zenoh-config FILE.json5`` runs a router with the user's zenoh 1.x access
control, user/password authentication and TLS, merged with the loopback-safe defaults. What a
deployment relies on, checked with eclipse-zenoh 1.10 (the installed version):

* access control by user name: a client the ACL denies ``put`` on ``groundops/*/tc`` cannot
  command the vehicle (its TC never reaches the vehicle's subscriber, while its later TM does),
  an allowed client can; clients without (or with wrong) credentials are refused at connect;
* TLS: a router on ``tls/127.0.0.1:PORT`` with an openssl-made certificate carries data for
  clients that trust the CA; a client without the CA, with another CA, or speaking plain TCP
  cannot connect;
* mutual TLS with access control by certificate common name (the router-to-router case);
* the router refuses endpoints that would leave the machine unencrypted or without
  ``--allow-remote``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from groundops.bench import free_port
from groundops.cli import main, router_config
from groundops.dictionary import load
from groundops.packets import encode_tc
from tests.conftest import wait_for
from tests.reliability.test_bind_tls import make_pki

pytestmark = pytest.mark.timeout(120)
TC, TM = "groundops/lander/tc", "groundops/lander/tm"


# -- helpers ---------------------------------------------------------------------------------------
class Router:
    """``groundops router`` as its own process (stopped by its handle only)."""

    def __init__(self, tmp: Path, config_json5: str, listen: str) -> None:
        self.config = tmp / f"router-{free_port()}.json5"
        self.config.write_text(config_json5)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "groundops", "router", "--zenoh-config", str(self.config),
             "--listen", listen], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self.banner = self.proc.stdout.readline()
        assert self.banner.startswith("zenoh router listening on"), (
            self.banner + self.proc.stdout.read() if self.proc.poll() is not None else "")
        # Keep draining the pipe so zenoh's log lines never block the router.
        threading.Thread(target=self.proc.stdout.read, daemon=True).start()

    def stop(self) -> None:
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)


def client_config(endpoint: str, **transport: Any) -> zenoh.Config:
    """A client session of the router (multicast off) with extra ``transport`` settings."""
    conf: dict[str, Any] = {"mode": "client", "connect": {"endpoints": [endpoint]},
                            "scouting": {"multicast": {"enabled": False}}}
    if transport:
        conf["transport"] = transport
    return zenoh.Config.from_json5(json.dumps(conf))


class Sessions:
    """Opens zenoh sessions and closes every one of them at the end."""

    def __init__(self) -> None:
        self.open: list[zenoh.Session] = []

    def __call__(self, conf: zenoh.Config) -> zenoh.Session:
        s = zenoh.open(conf)
        self.open.append(s)
        return s

    def close(self) -> None:
        for s in reversed(self.open):
            s.close()


@pytest.fixture
def sessions() -> Iterator[Sessions]:
    zenoh.init_log_from_env_or("error")
    s = Sessions()
    try:
        yield s
    finally:
        s.close()


@pytest.fixture(scope="module")
def pki(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("zpki")
    out = make_pki(d, "localhost")
    for cn in ("ground.groundops", "viewer.groundops"):
        p = make_pki(d, cn)
        out[f"{cn}:cert"], out[f"{cn}:key"] = p["cert"], p["key"]
    return out


def _ping_packet() -> bytes:
    d = load()
    return encode_tc(d.commands["PING"], {}, seq_count=7)


def _receiver(s: zenoh.Session) -> list[tuple[str, bytes]]:
    got: list[tuple[str, bytes]] = []
    s.declare_subscriber("groundops/lander/*",
                         lambda smp: got.append((str(smp.key_expr), smp.payload.to_bytes())))
    return got


def _wait_routed(sub: zenoh.Session, pubs: list[zenoh.Session]) -> None:
    # The router must have propagated the subscription before a put can be routed to it.
    wait_for(lambda: all(p.info.routers_zid() for p in pubs) and sub.info.routers_zid(), 10,
             "the clients to join the router")


# -- (a) access control by user name ---------------------------------------------------------------
ACL_ROUTER = """{
  // groundops router: user/password authentication, and consoles may not command.
  transport: { auth: { usrpwd: { user: "router", password: "router-pw",
                                 dictionary_file: "CREDS" } } },
  access_control: {
    enabled: true,
    default_permission: "allow",
    rules: [ { id: "no_tc", messages: ["put", "delete"], flows: ["ingress"],
               permission: "deny", key_exprs: ["groundops/*/tc"] } ],
    subjects: [ { id: "consoles", usernames: ["console"] } ],
    policies: [ { rules: ["no_tc"], subjects: ["consoles"] } ],
  },
}
"""


def test_acl_denies_tc_from_a_console_user_and_allows_the_ground(tmp_path, sessions) -> None:
    creds = tmp_path / "credentials.txt"
    creds.write_text("ground:ground-pw\nsim:sim-pw\nconsole:console-pw\n")
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    router = Router(tmp_path, ACL_ROUTER.replace("CREDS", str(creds)), ep)
    try:
        assert "access control on, user/password required" in router.banner

        def user(name: str, pw: str) -> zenoh.Config:
            return client_config(ep, auth={"usrpwd": {"user": name, "password": pw}})
        vehicle = sessions(user("sim", "sim-pw"))
        got = _receiver(vehicle)
        ground = sessions(user("ground", "ground-pw"))
        console = sessions(user("console", "console-pw"))
        _wait_routed(vehicle, [ground, console])
        tc = _ping_packet()
        # The console's TC, then its TM on the same session: reliable and in order, so when its
        # TM has arrived its TC would have arrived first had the router forwarded it.
        console.put(TC, b"console:" + tc)
        console.put(TM, b"console-tm")
        wait_for(lambda: (TM, b"console-tm") in got, 10, "the console's TM")
        ground.put(TC, tc)
        wait_for(lambda: (TC, tc) in got, 10, "the ground's TC")
        assert (TC, b"console:" + tc) not in got
        assert [k for k, _ in got].count(TC) == 1
        # No credentials, or a wrong password: no session at all.
        for bad in (client_config(ep), user("console", "guess")):
            with pytest.raises(zenoh.ZError):
                sessions(bad)
    finally:
        router.stop()


IFACE_ROUTER = """{
  // Nothing that arrives on the loopback interface may command (a listen-only router).
  access_control: {
    enabled: true, default_permission: "allow",
    rules: [ { id: "no_tc", messages: ["put"], flows: ["ingress"], permission: "deny",
               key_exprs: ["groundops/*/tc"] } ],
    subjects: [ { id: "local", interfaces: ["lo"] } ],
    policies: [ { rules: ["no_tc"], subjects: ["local"] } ],
  },
}
"""


def test_acl_by_network_interface(tmp_path, sessions) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = Router(tmp_path, IFACE_ROUTER, ep)
    try:
        vehicle = sessions(client_config(ep))
        got = _receiver(vehicle)
        pub = sessions(client_config(ep))
        _wait_routed(vehicle, [pub])
        pub.put(TC, _ping_packet())
        pub.put(TM, b"tm")
        wait_for(lambda: (TM, b"tm") in got, 10, "the TM")
        assert [k for k, _ in got] == [TM]
    finally:
        router.stop()


# -- (b) TLS ---------------------------------------------------------------------------------------
TLS_ROUTER = """{
  transport: { link: { tls: { listen_certificate: "CERT", listen_private_key: "KEY" } } },
}
"""


def test_tls_router_carries_data_only_for_clients_that_trust_its_ca(pki, tmp_path,
                                                                   sessions) -> None:
    port = free_port()
    router = Router(tmp_path, TLS_ROUTER.replace("CERT", str(pki["cert"]))
                    .replace("KEY", str(pki["key"])), f"tls/127.0.0.1:{port}")
    try:
        trusted = {"link": {"tls": {"root_ca_certificate": str(pki["ca"])}}}
        # Name check on: the certificate is for localhost (and 127.0.0.1).
        sub = sessions(client_config(f"tls/localhost:{port}", **trusted))
        got = _receiver(sub)
        pub = sessions(client_config(f"tls/127.0.0.1:{port}", **trusted))
        _wait_routed(sub, [pub])
        tc = _ping_packet()
        pub.put(TC, tc)
        wait_for(lambda: (TC, tc) in got, 10, "the TC over TLS")
        # Without the CA (public web roots only), with another CA, or in clear text: refused.
        for conf in (client_config(f"tls/localhost:{port}"),
                     client_config(f"tls/localhost:{port}", link={"tls": {
                         "root_ca_certificate": str(pki["other_ca"])}}),
                     client_config(f"tcp/127.0.0.1:{port}")):
            with pytest.raises(zenoh.ZError):
                sessions(conf)
    finally:
        router.stop()


MTLS_ROUTER = """{
  transport: { link: { tls: { listen_certificate: "CERT", listen_private_key: "KEY",
                              root_ca_certificate: "CA", enable_mtls: true } } },
  access_control: {
    enabled: true, default_permission: "allow",
    rules: [ { id: "no_tc", messages: ["put"], flows: ["ingress"], permission: "deny",
               key_exprs: ["groundops/*/tc"] } ],
    subjects: [ { id: "viewer host", cert_common_names: ["viewer.groundops"] } ],
    policies: [ { rules: ["no_tc"], subjects: ["viewer host"] } ],
  },
}
"""


def test_mutual_tls_with_access_control_by_certificate_name(pki, tmp_path, sessions) -> None:
    port = free_port()
    cfg = (MTLS_ROUTER.replace("CERT", str(pki["cert"])).replace("KEY", str(pki["key"]))
           .replace("CA", str(pki["ca"])))
    router = Router(tmp_path, cfg, f"tls/127.0.0.1:{port}")
    ep = f"tls/localhost:{port}"
    try:
        def host(cn: str) -> zenoh.Config:
            return client_config(ep, link={"tls": {
                "root_ca_certificate": str(pki["ca"]), "enable_mtls": True,
                "connect_certificate": str(pki[f"{cn}:cert"]),
                "connect_private_key": str(pki[f"{cn}:key"])}})
        vehicle = sessions(host("ground.groundops"))
        got = _receiver(vehicle)
        ground = sessions(host("ground.groundops"))
        viewer = sessions(host("viewer.groundops"))
        _wait_routed(vehicle, [ground, viewer])
        tc = _ping_packet()
        viewer.put(TC, b"viewer:" + tc)
        viewer.put(TM, b"viewer-tm")
        wait_for(lambda: (TM, b"viewer-tm") in got, 10, "the viewer host's TM")
        ground.put(TC, tc)
        wait_for(lambda: (TC, tc) in got, 10, "the ground host's TC")
        assert (TC, b"viewer:" + tc) not in got
        # A client with no certificate of its own is refused by the mTLS router.
        with pytest.raises(zenoh.ZError):
            sessions(client_config(ep, link={"tls": {"root_ca_certificate": str(pki["ca"])}}))
    finally:
        router.stop()


# -- merged defaults and refusals ------------------------------------------------------------------
def test_config_file_is_merged_with_the_loopback_safe_defaults(tmp_path, capsys) -> None:
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "peer", scouting: { multicast: { enabled: true } },\n'
                 '  access_control: { enabled: true, default_permission: "allow" } }')
    conf, listen, connect = router_config(zenoh_config=f, listen=None, connect=None)
    # No endpoint in the file: ours (loopback), not zenoh's default tcp/[::]:7447.
    assert listen == ["tcp/127.0.0.1:7447"] and connect == []
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert conf.get_json("mode") == '"router"'
    assert conf.get_json("scouting/multicast/enabled") == "false"
    assert "multicast scouting in the config file turned off" in capsys.readouterr().err
    assert conf.get_json("transport/link/tx/lease") == "2000"        # LOS within 3 s
    assert conf.get_json("access_control/enabled") == "true"         # the user's part kept
    f.write_text('{ listen: { endpoints: ["tcp/127.0.0.1:17001"] },'
                 '  transport: { link: { tx: { lease: 4000 } } } }')
    conf, listen, _ = router_config(zenoh_config=f, listen=None, connect=None)
    assert listen == ["tcp/127.0.0.1:17001"]
    assert conf.get_json("transport/link/tx/lease") == "4000"        # the file wins
    _, listen, _ = router_config(zenoh_config=f, listen=["tcp/127.0.0.1:17002"], connect=None)
    assert listen == ["tcp/127.0.0.1:17002"]                         # the flag wins


@pytest.mark.parametrize("extra, text", [
    (["--listen", "tcp/0.0.0.0:7447"], "--allow-remote"),
    (["--listen", "tcp/192.0.2.1:7447", "--allow-remote"], "clear text"),
    (["--connect", "tcp/192.0.2.1:7447", "--allow-remote"], "clear text"),
    (["--listen", "tls/127.0.0.1:7447"], "needs a certificate"),
    (["--zenoh-config", "MISSING"], "No such file"),
    (["--zenoh-config", "BROKEN"], "unknown field"),
])
def test_router_refuses_unsafe_endpoints_and_bad_files(extra, text, tmp_path, capsys) -> None:
    broken = tmp_path / "broken.json5"
    broken.write_text('{ listen: { endpointz: [] } }')
    argv = ["router", *[{"MISSING": str(tmp_path / "none.json5"), "BROKEN": str(broken)}.get(a, a)
                        for a in extra]]
    assert main(argv) == 2                                     # nothing opened
    err = capsys.readouterr().err
    assert err.startswith("groundops: ") and text in err, err
