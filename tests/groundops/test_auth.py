"""Tests for groundops.auth: users file, hashing, tokens, rate limiting, roles, FastAPI glue."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import argon2
import pytest
from fastapi import Depends, FastAPI, WebSocket
from fastapi.testclient import TestClient
from starlette.testclient import WebSocketDenialResponse

from groundops.auth import (
    ACTIONS,
    Authenticator,
    InvalidRole,
    InvalidUserName,
    LoginFailed,
    LoginRateLimited,
    LoginRateLimiter,
    Role,
    TokenStore,
    UnknownUser,
    User,
    UserExists,
    UsersFileError,
    UserStore,
    WeakPassword,
    can_release,
    default_users_path,
    ensure_default_users,
    initial_passwords_path,
    login_router,
    role_allows,
)
from groundops.errors import AuthError, GroundopsError

REPO = Path(__file__).resolve().parents[2]
PASSWORD = "correct horse battery"


def cheap_hasher() -> argon2.PasswordHasher:
    """Argon2id with minimal cost: same code path, milliseconds instead of tens of them."""
    return argon2.PasswordHasher(time_cost=1, memory_cost=8, parallelism=1)


class FakeClock:
    """Settable clock, seconds."""

    def __init__(self, t: float = 1000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def store(tmp_path: Path) -> UserStore:
    return UserStore(tmp_path / "cfg" / "users.json", hasher=cheap_hasher())


# -- users file -------------------------------------------------------------------------------


def test_password_is_never_stored_only_its_argon2id_hash(store: UserStore) -> None:
    store.add("jane", Role.OPERATOR, PASSWORD)
    raw = store.path.read_bytes()
    assert PASSWORD.encode() not in raw
    doc = json.loads(raw)
    assert doc["version"] == 1
    (entry,) = doc["users"]
    assert entry["name"] == "jane" and entry["role"] == "operator"
    assert entry["password_hash"].startswith("$argon2id$")
    assert PASSWORD not in entry["password_hash"]
    assert set(entry) == {"name", "role", "password_hash"}


def test_verify_accepts_right_password_and_rejects_wrong_or_unknown(store: UserStore) -> None:
    store.add("jane", "flight_director", PASSWORD)
    assert store.verify("jane", PASSWORD) == User("jane", Role.FLIGHT_DIRECTOR)
    assert store.verify("jane", PASSWORD + "x") is None
    assert store.verify("jane", "") is None
    assert store.verify("john", PASSWORD) is None
    assert store.verify("NOT A NAME", PASSWORD) is None


def test_users_file_is_mode_0600_and_no_temp_file_is_left(store: UserStore) -> None:
    store.add("jane", Role.VIEWER, PASSWORD)
    store.add("john", Role.OPERATOR, PASSWORD)
    assert stat.S_IMODE(store.path.stat().st_mode) == 0o600
    leftovers = [p.name for p in store.path.parent.iterdir() if p.name.endswith(".tmp")]
    assert leftovers == []
    assert [u.name for u in store.users()] == ["jane", "john"]


def test_corrupt_users_file_raises_error_naming_the_file(tmp_path: Path) -> None:
    path = tmp_path / "users.json"
    path.write_text('{"version": 1, "users": [')
    s = UserStore(path, hasher=cheap_hasher())
    with pytest.raises(UsersFileError) as ei:
        s.users()
    assert ei.value.path == path
    assert str(path) in str(ei.value)
    assert "--users" in str(ei.value)  # tells the user what to do
    assert isinstance(ei.value, AuthError) and isinstance(ei.value, GroundopsError)
    # A corrupt file is never overwritten by first-run set-up, and adding refuses too.
    with pytest.raises(UsersFileError):
        ensure_default_users(s)
    with pytest.raises(UsersFileError):
        s.add("jane", Role.OPERATOR, PASSWORD)
    assert path.read_text() == '{"version": 1, "users": ['


@pytest.mark.parametrize(
    "doc",
    [
        [],
        {"version": 2, "users": []},
        {"version": 1, "users": [{"name": "jane", "role": "operator", "password": "plain-text!"}]},
        {"version": 1, "users": [{"name": "jane", "role": "boss", "password_hash": "$argon2id$x"}]},
        {"version": 1, "users": [{"name": "jane", "role": "viewer", "password_hash": "md5:abc"}]},
    ],
    ids=["not-object", "version", "plain-password", "bad-role", "not-argon2id"],
)
def test_users_file_with_wrong_layout_is_rejected(tmp_path: Path, doc: object) -> None:
    path = tmp_path / "users.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(UsersFileError, match=str(path)):
        UserStore(path, hasher=cheap_hasher()).users()


def test_add_validates_name_role_and_password(store: UserStore) -> None:
    for bad in ["j", "Jane", "1jane", "jane doe", "a" * 33, "jane/x"]:
        with pytest.raises(InvalidUserName):
            store.add(bad, Role.OPERATOR, PASSWORD)
    store.add("ab", Role.OPERATOR, PASSWORD)  # shortest valid name
    store.add("a" + "b" * 31, Role.OPERATOR, PASSWORD)  # longest valid name (32)
    with pytest.raises(InvalidRole) as ei:
        store.add("jane", "admin", PASSWORD)
    assert "flight_director" in str(ei.value)  # lists the valid roles
    with pytest.raises(WeakPassword) as ew:
        store.add("jane", Role.OPERATOR, "7chars!")
    assert ew.value.min_length == 8 and ew.value.length == 7
    store.add("jane", Role.OPERATOR, "8chars!!")
    assert store.get("jane") == User("jane", Role.OPERATOR)


def test_add_existing_needs_replace_which_changes_role_and_password(store: UserStore) -> None:
    store.add("jane", Role.OPERATOR, PASSWORD)
    with pytest.raises(UserExists) as ei:
        store.add("jane", Role.VIEWER, "another password")
    assert "--replace" in str(ei.value)
    assert store.verify("jane", PASSWORD) == User("jane", Role.OPERATOR)
    store.add("jane", Role.VIEWER, "another password", replace=True)
    assert store.verify("jane", PASSWORD) is None
    assert store.verify("jane", "another password") == User("jane", Role.VIEWER)
    assert len(store.users()) == 1


def test_remove_user(store: UserStore) -> None:
    store.add("jane", Role.OPERATOR, PASSWORD)
    store.add("john", Role.VIEWER, PASSWORD)
    store.remove("jane")
    assert store.users() == [User("john", Role.VIEWER)]
    with pytest.raises(UnknownUser) as ei:
        store.remove("jane")
    assert "john" in str(ei.value)  # says which users exist


def test_missing_file_means_no_users(store: UserStore) -> None:
    assert not store.exists()
    assert store.users() == []
    assert store.verify("jane", PASSWORD) is None


def test_change_by_another_process_is_seen(store: UserStore) -> None:
    store.add("jane", Role.OPERATOR, PASSWORD)
    assert store.get("jane") is not None
    other = UserStore(store.path, hasher=cheap_hasher())  # e.g. `groundops users` CLI
    other.add("john", Role.VIEWER, PASSWORD)
    other.remove("jane")
    assert store.users() == [User("john", Role.VIEWER)]


def test_verify_rehashes_when_hasher_parameters_change(store: UserStore) -> None:
    store.add("jane", Role.OPERATOR, PASSWORD)
    stronger = argon2.PasswordHasher(time_cost=2, memory_cost=16, parallelism=1)
    s2 = UserStore(store.path, hasher=stronger)
    assert s2.verify("jane", PASSWORD) == User("jane", Role.OPERATOR)
    new_hash = json.loads(store.path.read_text())["users"][0]["password_hash"]
    assert not stronger.check_needs_rehash(new_hash)
    assert "t=2" in new_hash and "m=16" in new_hash
    assert store.verify("jane", PASSWORD) is not None


def test_default_users_path_is_under_user_config_dir(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    if sys.platform != "linux":
        pytest.skip("XDG_CONFIG_HOME is the Linux convention")
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path))
    assert default_users_path() == tmp_path / "groundops" / "users.json"


def test_ensure_default_users_creates_one_user_per_role_once(store: UserStore) -> None:
    created = ensure_default_users(store)
    assert created is not None
    assert store.users() == [
        User("operator", Role.OPERATOR),
        User("flight", Role.FLIGHT_DIRECTOR),
        User("conductor", Role.CONDUCTOR),
        User("viewer", Role.VIEWER),
    ]
    raw = store.path.read_bytes()
    pw_file = initial_passwords_path(store.path)
    assert pw_file == store.path.parent / "initial-passwords.txt"
    assert stat.S_IMODE(pw_file.stat().st_mode) == 0o600
    text = pw_file.read_text()
    for name, password in created.items():
        assert len(password) == 12  # token_urlsafe(9): 9 bytes -> 12 characters
        assert store.verify(name, password) is not None
        assert password.encode() not in raw
        assert password in text
    assert len(set(created.values())) == 4
    assert ensure_default_users(store) is None  # second run: untouched
    assert store.path.read_bytes() == raw


def test_ensure_default_users_does_nothing_when_users_exist(store: UserStore) -> None:
    store.add("jane", Role.OPERATOR, PASSWORD)
    assert ensure_default_users(store) is None
    assert store.users() == [User("jane", Role.OPERATOR)]
    assert not initial_passwords_path(store.path).exists()


# -- tokens and rate limiting -----------------------------------------------------------------


def test_token_resolves_until_ttl_then_expires() -> None:
    clock = FakeClock(1000.0)
    tokens = TokenStore(ttl_s=60.0, clock=clock, wall_clock=lambda: 1.7e9)
    jane = User("jane", Role.OPERATOR)
    token, expires_at = tokens.issue(jane)
    assert expires_at == pytest.approx(1.7e9 + 60.0, abs=1e-6)
    assert len(token) >= 40  # >= 256 random bits, URL-safe
    assert tokens.resolve(token) == jane
    clock.t += 59.999
    assert tokens.resolve(token) == jane
    clock.t += 0.001
    assert tokens.resolve(token) is None
    assert tokens.resolve("gop_not-a-token") is None
    assert tokens.resolve("") is None


def test_revoked_token_no_longer_resolves() -> None:
    tokens = TokenStore(clock=FakeClock())
    jane = User("jane", Role.OPERATOR)
    t1, _ = tokens.issue(jane)
    t2, _ = tokens.issue(jane)
    assert t1 != t2
    tokens.revoke(t1)
    assert tokens.resolve(t1) is None and tokens.resolve(t2) == jane
    tokens.revoke("unknown")  # no error
    assert tokens.revoke_user("jane") == 1
    assert tokens.resolve(t2) is None


def test_rate_limiter_sliding_window() -> None:
    clock = FakeClock(0.0)
    rl = LoginRateLimiter(max_failures=5, window_s=60.0, clock=clock)
    for i in range(5):
        assert rl.check("jane|127.0.0.1") == 0.0
        rl.record_failure("jane|127.0.0.1")
        clock.t += 1.0
    # Failures at t = 0..4 s; now t = 5 s: the first leaves the window at t = 60 s.
    assert rl.check("jane|127.0.0.1") == pytest.approx(55.0)
    assert rl.check("john|127.0.0.1") == 0.0  # other keys unaffected
    clock.t = 59.999
    assert rl.check("jane|127.0.0.1") == pytest.approx(0.001, abs=1e-9)
    clock.t = 60.0
    assert rl.check("jane|127.0.0.1") == 0.0
    rl.record_failure("jane|127.0.0.1")  # 5 in window again (t = 1, 2, 3, 4, 60)
    assert rl.check("jane|127.0.0.1") == pytest.approx(1.0)
    rl.record_success("jane|127.0.0.1")
    assert rl.check("jane|127.0.0.1") == 0.0


def test_authenticator_login_rate_limited_even_with_right_password(store: UserStore) -> None:
    store.add("jane", Role.OPERATOR, PASSWORD)
    clock = FakeClock(0.0)
    auth = Authenticator(
        store,
        TokenStore(clock=clock),
        LoginRateLimiter(max_failures=3, window_s=30.0, clock=clock),
    )
    for _ in range(3):
        with pytest.raises(LoginFailed):
            auth.login("jane", "wrong password", "10.0.0.1")
    with pytest.raises(LoginRateLimited) as ei:
        auth.login("jane", PASSWORD, "10.0.0.1")
    assert ei.value.retry_after_s == pytest.approx(30.0)
    # Another client is not locked out by this one's failures.
    token, _, user = auth.login("jane", PASSWORD, "10.0.0.2")
    assert user == User("jane", Role.OPERATOR) and auth.user_for_token(token) == user
    clock.t = 30.0
    token, _, _ = auth.login("jane", PASSWORD, "10.0.0.1")
    assert auth.user_for_token(token) == user


# -- roles ------------------------------------------------------------------------------------

EXPECTED_RIGHTS = {
    #                  read   command release authority simctl admin  override_interlock
    Role.VIEWER: (True, False, False, False, False, False, False),
    Role.OPERATOR: (True, True, False, False, False, False, False),
    Role.FLIGHT_DIRECTOR: (True, True, True, True, False, True, True),
    Role.CONDUCTOR: (True, False, False, False, True, False, False),
}


def test_role_table() -> None:
    actions = ("read", "command", "release", "authority", "simctl", "admin",
               "override_interlock")
    assert set(actions) == set(ACTIONS)
    for role, rights in EXPECTED_RIGHTS.items():
        assert tuple(role_allows(role, a) for a in actions) == rights, role
    assert not role_allows(Role.VIEWER, "command")
    assert not role_allows(Role.OPERATOR, "release")
    assert role_allows(Role.FLIGHT_DIRECTOR, "release")
    assert role_allows(Role.CONDUCTOR, "simctl")
    assert not role_allows(Role.VIEWER, "simctl")
    with pytest.raises(ValueError):
        role_allows(Role.OPERATOR, "comand")


def test_critical_release_needs_another_flight_director() -> None:
    fd = User("flight", Role.FLIGHT_DIRECTOR)
    assert can_release(fd, "operator")
    assert not can_release(fd, "flight")  # not one's own command
    assert not can_release(User("operator", Role.OPERATOR), "jane")


# -- FastAPI glue -----------------------------------------------------------------------------


@pytest.fixture
def app_env(store: UserStore) -> tuple[TestClient, Authenticator, FakeClock, dict[str, int]]:
    for name, role in [("viewer", Role.VIEWER), ("oper", Role.OPERATOR),
                       ("flight", Role.FLIGHT_DIRECTOR), ("cond", Role.CONDUCTOR)]:
        store.add(name, role, PASSWORD)
    clock = FakeClock(0.0)
    auth = Authenticator(store, TokenStore(ttl_s=3600.0, clock=clock),
                         LoginRateLimiter(max_failures=3, window_s=60.0, clock=clock))
    app = FastAPI()
    app.include_router(login_router(auth))
    sent = {"count": 0}

    @app.get("/api/parameters")
    def parameters(user: User = Depends(auth.dependency("read"))) -> dict[str, str]:
        return {"user": user.name}

    @app.post("/api/commands")
    def command(user: User = Depends(auth.dependency("command"))) -> dict[str, str]:
        sent["count"] += 1
        return {"user": user.name}

    @app.post("/api/simctl")
    def simctl(user: User = Depends(auth.dependency("simctl"))) -> dict[str, str]:
        return {"user": user.name}

    @app.websocket("/api/stream")
    async def stream(ws: WebSocket, user: User = Depends(auth.dependency("read"))) -> None:
        await ws.accept()
        await ws.send_json({"user": user.name})
        await ws.close()

    return TestClient(app), auth, clock, sent


def _login(client: TestClient, name: str) -> dict[str, str]:
    r = client.post("/api/login", json={"username": name, "password": PASSWORD})
    assert r.status_code == 200, r.text
    return {"Authorization": f"Bearer {r.json()['token']}"}


def test_http_no_token_bad_token_wrong_role_right_role(app_env) -> None:  # noqa: ANN001
    client, _, _, sent = app_env
    r = client.post("/api/commands")
    assert r.status_code == 401
    assert r.headers["www-authenticate"].startswith("Bearer")
    assert "POST /api/login" in r.json()["detail"]
    r = client.post("/api/commands", headers={"Authorization": "Bearer gop_forged"})
    assert r.status_code == 401 and r.headers["www-authenticate"].startswith("Bearer")
    r = client.post("/api/commands", headers={"Authorization": "Basic dXNlcjpwYXNz"})
    assert r.status_code == 401
    r = client.post("/api/commands", headers=_login(client, "viewer"))
    assert r.status_code == 403
    assert "viewer" in r.json()["detail"] and "operator" in r.json()["detail"]
    assert sent["count"] == 0  # refused requests changed nothing
    r = client.post("/api/commands", headers=_login(client, "oper"))
    assert r.status_code == 200 and r.json() == {"user": "oper"}
    r = client.post("/api/commands", headers=_login(client, "flight"))
    assert r.status_code == 200  # a flight director may also command
    assert sent["count"] == 2
    assert client.post("/api/simctl", headers=_login(client, "oper")).status_code == 403
    assert client.post("/api/simctl", headers=_login(client, "cond")).status_code == 200
    assert client.get("/api/parameters", headers=_login(client, "cond")).status_code == 200
    assert client.get("/api/parameters").status_code == 401


def test_http_expired_token_and_logout(app_env) -> None:  # noqa: ANN001
    client, _, clock, _ = app_env
    h = _login(client, "oper")
    assert client.get("/api/me", headers=h).json() == {
        "user": "oper", "role": "operator", "actions": ["read", "command"],
    }
    clock.t += 3600.0
    r = client.get("/api/parameters", headers=h)
    assert r.status_code == 401 and "expired" in r.json()["detail"]
    h = _login(client, "oper")
    assert client.post("/api/logout", headers=h).status_code == 204
    assert client.get("/api/parameters", headers=h).status_code == 401


def test_removed_or_demoted_user_loses_session(app_env) -> None:  # noqa: ANN001
    client, auth, _, _ = app_env
    h_oper = _login(client, "oper")
    h_flight = _login(client, "flight")
    other = UserStore(auth.store.path, hasher=cheap_hasher())  # the CLI, another process
    other.remove("oper")
    other.add("flight", Role.VIEWER, PASSWORD, replace=True)
    assert client.get("/api/parameters", headers=h_oper).status_code == 401
    assert client.get("/api/parameters", headers=h_flight).status_code == 401
    assert client.get("/api/parameters", headers=_login(client, "flight")).status_code == 200


def test_http_login_errors(app_env) -> None:  # noqa: ANN001
    client, _, clock, _ = app_env
    bad = {"username": "oper", "password": "wrong password"}
    for _ in range(3):
        r = client.post("/api/login", json=bad)
        assert r.status_code == 401
        assert r.json()["detail"] == "wrong user name or password; check both and try again"
    r = client.post("/api/login", json={"username": "oper", "password": PASSWORD})
    assert r.status_code == 429
    assert r.headers["retry-after"] == "60"
    r = client.post("/api/login", json={"username": "nobody", "password": PASSWORD})
    assert r.status_code == 401  # same answer as a wrong password
    clock.t += 60.0
    r = client.post("/api/login", json={"username": "oper", "password": PASSWORD})
    assert r.status_code == 200


def test_websocket_token_query_parameter(app_env) -> None:  # noqa: ANN001
    client, _, _, _ = app_env
    token = _login(client, "viewer")["Authorization"].split()[1]
    with client.websocket_connect(f"/api/stream?token={token}") as ws:
        assert ws.receive_json() == {"user": "viewer"}
    bearer = {"Authorization": f"Bearer {token}"}
    with client.websocket_connect("/api/stream", headers=bearer) as ws:
        assert ws.receive_json() == {"user": "viewer"}
    with pytest.raises(WebSocketDenialResponse) as ei:
        with client.websocket_connect("/api/stream"):
            pass
    assert ei.value.status_code == 401
    with pytest.raises(WebSocketDenialResponse) as ei:
        with client.websocket_connect("/api/stream?token=gop_forged"):
            pass
    assert ei.value.status_code == 401


def test_dependency_rejects_unknown_action(store: UserStore) -> None:
    with pytest.raises(ValueError):
        Authenticator(store).dependency("fly")


# -- password input ---------------------------------------------------------------------------

_READ = (
    "import sys\n"
    "from groundops.auth import read_password_from_stdin_or_tty as r, PasswordInputError\n"
    "try:\n"
    "    sys.stdout.write(repr(r()))\n"
    "except PasswordInputError as e:\n"
    "    sys.stdout.write('ERR ' + str(e)); sys.exit(2)\n"
)


def _run_read(stdin: bytes) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run(
        [sys.executable, "-c", _READ], input=stdin, capture_output=True, env=env, timeout=60,
    )  # type: ignore[call-overload]


def test_password_from_piped_stdin() -> None:
    r = _run_read(b"  s3cret pass  \nsecond line\n")
    assert r.returncode == 0, r.stderr
    assert r.stdout.decode() == repr("  s3cret pass  ")  # only the newline is stripped
    r = _run_read(b"crlf-password\r\n")
    assert r.stdout.decode() == repr("crlf-password")
    r = _run_read(b"no-newline")
    assert r.stdout.decode() == repr("no-newline")


def test_empty_piped_password_is_an_error() -> None:
    for stdin in (b"", b"\n"):
        r = _run_read(stdin)
        assert r.returncode == 2
        assert r.stdout.decode().startswith("ERR empty password")


def _run_read_on_tty(entries: list[bytes]) -> tuple[int, str]:
    """Run the reader with a pseudo-terminal as stdin and controlling tty; type ``entries``."""
    import pty
    import select

    pid, fd = pty.fork()
    if pid == 0:  # child: stdin/stdout/stderr and /dev/tty are the pty
        os.environ["PYTHONPATH"] = str(REPO)
        os.execv(sys.executable, [sys.executable, "-c", _READ])
    out = b""
    pending = list(entries)
    try:
        while True:
            # Generous bound only to avoid a hung test; no timing is asserted.
            ready, _, _ = select.select([fd], [], [], 30.0)
            if not ready:
                break
            try:
                chunk = os.read(fd, 1024)
            except OSError:  # EIO: child closed the pty
                break
            if not chunk:
                break
            out += chunk
            # Answer each prompt once it has appeared ("Password: ", then "Repeat password: ").
            prompts = out.count(b"assword: ")
            while pending and prompts > len(entries) - len(pending):
                os.write(fd, pending.pop(0) + b"\n")
    finally:
        os.close(fd)
        _, status_ = os.waitpid(pid, 0)
    return os.waitstatus_to_exitcode(status_), out.decode(errors="replace")


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs a POSIX pseudo-terminal")
def test_password_from_tty_asked_twice_without_echo() -> None:
    code, out = _run_read_on_tty([b"tty secret 1", b"tty secret 1"])
    assert code == 0, out
    assert "Repeat password: " in out
    assert repr("tty secret 1") in out
    assert out.count("tty secret 1") == 1  # typed text was not echoed, only the final repr
    code, out = _run_read_on_tty([b"tty secret 1", b"tty secret 2"])
    assert code == 2 and "ERR the two passwords differ" in out
