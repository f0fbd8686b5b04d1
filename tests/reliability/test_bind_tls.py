"""Secure defaults of the HTTP server (issue 9): loopback by default; anything else needs an
explicit ``--allow-remote`` and TLS; ``--tls-cert``/``--tls-key`` serve HTTPS.

The refusal logic is tested through :func:`groundops.cli.check_bind` and the CLI's exit status
(nothing binds a non-loopback address in these tests); HTTPS is served for real on 127.0.0.1
with a CA and certificate made by ``/usr/bin/openssl`` for the test.
"""

from __future__ import annotations

import os
import shutil
import signal
import ssl
import subprocess
import sys
from pathlib import Path

import argon2
import httpx
import pytest

from groundops.auth import UserStore
from groundops.bench import free_port
from groundops.cli import BindRefused, check_bind, is_loopback, main
from tests.conftest import wait_for

pytestmark = pytest.mark.timeout(120)
OPENSSL = shutil.which("openssl") or "/usr/bin/openssl"


def make_pki(d: Path, name: str = "localhost") -> dict[str, Path]:
    """A test CA and a certificate signed by it (SAN localhost and 127.0.0.1, server and client
    use), plus an unrelated CA: ``{ca, ca_key, cert, key, other_ca}`` PEM paths in ``d``."""
    if not Path(OPENSSL).exists():
        pytest.skip("openssl is not installed")
    d.mkdir(parents=True, exist_ok=True)

    def run(*args: str) -> None:
        subprocess.run([OPENSSL, *args], check=True, capture_output=True, cwd=d)

    ext = d / f"{name}.ext"
    ext.write_text(f"subjectAltName=DNS:{name},DNS:localhost,IP:127.0.0.1\n"
                   "basicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\n"
                   "extendedKeyUsage=serverAuth,clientAuth\n")
    if not (d / "ca.pem").exists():
        run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca-key.pem", "-out",
            "ca.pem", "-days", "2", "-subj", "/CN=groundops test CA")
        run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "other-key.pem", "-out",
            "other-ca.pem", "-days", "2", "-subj", "/CN=some other CA")
    run("req", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{name}-key.pem", "-out",
        f"{name}.csr", "-subj", f"/CN={name}")
    run("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca-key.pem",
        "-CAcreateserial", "-out", f"{name}.pem", "-days", "2", "-extfile", ext.name)
    return {"ca": d / "ca.pem", "ca_key": d / "ca-key.pem", "cert": d / f"{name}.pem",
            "key": d / f"{name}-key.pem", "other_ca": d / "other-ca.pem"}


@pytest.fixture(scope="module")
def pki(tmp_path_factory) -> dict[str, Path]:
    return make_pki(tmp_path_factory.mktemp("pki"))


# -- the refusal logic (no socket is opened) -------------------------------------------------------
@pytest.mark.parametrize("host", ["127.0.0.1", "127.0.0.2", "::1", "[::1]", "localhost"])
def test_loopback_needs_no_flag(host) -> None:
    assert is_loopback(host)
    check_bind(host, allow_remote=False, tls_cert=None, tls_key=None)


@pytest.mark.parametrize("host", ["0.0.0.0", "::", "192.0.2.10", "ops.example.org"])
def test_non_loopback_without_allow_remote_is_refused(host) -> None:
    assert not is_loopback(host)
    with pytest.raises(BindRefused) as err:
        check_bind(host, allow_remote=False, tls_cert=None, tls_key=None)
    msg = str(err.value)
    assert f"--bind {host}" in msg and "--allow-remote" in msg
    assert "--tls-cert FILE --tls-key FILE" in msg and "127.0.0.1" in msg


def test_allow_remote_still_needs_tls(pki) -> None:
    with pytest.raises(BindRefused, match="needs TLS: add --tls-cert FILE --tls-key FILE"):
        check_bind("0.0.0.0", allow_remote=True, tls_cert=None, tls_key=None)
    # With both flags and a valid pair the check passes (the test binds nothing remote).
    check_bind("0.0.0.0", allow_remote=True, tls_cert=pki["cert"], tls_key=pki["key"])


def test_tls_files_are_checked_before_anything_listens(pki, tmp_path) -> None:
    with pytest.raises(BindRefused, match="--tls-cert was given without --tls-key"):
        check_bind("127.0.0.1", allow_remote=False, tls_cert=pki["cert"], tls_key=None)
    with pytest.raises(BindRefused, match="--tls-key was given without --tls-cert"):
        check_bind("127.0.0.1", allow_remote=False, tls_cert=None, tls_key=pki["key"])
    with pytest.raises(BindRefused, match="no such file"):
        check_bind("127.0.0.1", allow_remote=False, tls_cert=tmp_path / "nope.pem",
                   tls_key=pki["key"])
    # The other CA's key does not belong to this certificate.
    with pytest.raises(BindRefused, match="matching private key"):
        check_bind("127.0.0.1", allow_remote=False, tls_cert=pki["cert"],
                   tls_key=pki["cert"].parent / "other-key.pem")


@pytest.mark.parametrize("argv, text", [
    (["server", "--bind", "0.0.0.0"], "--allow-remote"),
    (["server", "--bind", "192.0.2.10", "--allow-remote"], "needs TLS"),
    (["run", "--bind", "::", "--allow-remote"], "needs TLS"),
    (["run", "--bind", "10.1.2.3"], "--allow-remote"),
])
def test_cli_exits_non_zero_with_the_flags_to_add(argv, text, capsys, tmp_path) -> None:
    # check_bind runs first: no sim, no 3D view, no socket (the call returns at once).
    code = main([*argv, "--users", str(tmp_path / "users.json"), "--archive",
                 str(tmp_path / "archive")])
    assert code == 2
    err = capsys.readouterr().err
    assert err.startswith("groundops: ") and text in err
    assert not (tmp_path / "users.json").exists() and not (tmp_path / "archive").exists()


# -- HTTPS for real, on loopback ------------------------------------------------------------------
def test_server_serves_https_with_the_given_certificate(pki, tmp_path) -> None:
    cheap = argon2.PasswordHasher(time_cost=1, memory_cost=8, parallelism=1)
    users = tmp_path / "users.json"
    UserStore(users, hasher=cheap).add("fd1", "flight_director", "tls-test-pass")
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "groundops", "server", "--bind", "127.0.0.1", "--http-port",
         str(port), "--viser-port", str(free_port()), "--zenoh", f"tcp/127.0.0.1:{free_port()}",
         "--tls-cert", str(pki["cert"]), "--tls-key", str(pki["key"]), "--users", str(users),
         "--archive", str(tmp_path / "archive")],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        lines = []
        for _ in range(40):              # the 3D view prints its own banner first
            lines.append(proc.stdout.readline())
            if lines[-1].startswith("ground server:") or not lines[-1]:
                break
        assert lines[-1].startswith(f"ground server: https://127.0.0.1:{port}/"), lines
        url = f"https://127.0.0.1:{port}"
        trust = ssl.create_default_context(cafile=pki["ca"])

        def healthy():
            try:
                return httpx.get(f"{url}/api/health", verify=trust, timeout=2.0)
            except httpx.TransportError:
                return None
        r = wait_for(healthy, 30, "the HTTPS server")
        assert r.status_code == 200 and r.json()["status"] == "ok"
        # A login (password and token) crosses only the encrypted channel.
        with httpx.Client(base_url=url, verify=trust, timeout=5.0) as c:
            tok = c.post("/api/login", json={"username": "fd1", "password": "tls-test-pass"})
            assert tok.status_code == 200
            me = c.get("/api/me", headers={"Authorization": f"Bearer {tok.json()['token']}"})
            assert me.json()["user"] == "fd1" and "override_interlock" in me.json()["actions"]
        # Plain HTTP to the TLS port gets no answer; a client trusting another CA refuses.
        with pytest.raises(httpx.TransportError):
            httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=5.0)
        other = ssl.create_default_context(cafile=pki["other_ca"])
        with pytest.raises(httpx.ConnectError, match="CERTIFICATE_VERIFY_FAILED"):
            httpx.get(f"{url}/api/health", verify=other, timeout=5.0)
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
