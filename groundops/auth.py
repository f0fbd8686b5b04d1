"""Users, roles, passwords, bearer tokens and the FastAPI glue that enforces them.

Roles and what they allow
=========================

A role is a set of rights (``role_allows(role, action)``). Actions:

=======================  ======  ========  ===============  =========
action                   viewer  operator  flight_director  conductor
=======================  ======  ========  ===============  =========
``read``                 yes     yes       yes              yes
``command``              no      yes       yes              no
``release``              no      no        yes              no
``authority``            no      no        yes              no
``override_interlock``   no      no        yes              no
``simctl``               no      no        no               yes
``admin``                no      no        yes              no
=======================  ======  ========  ===============  =========

What each action covers:

* ``read``: every ``GET``, and the live stream ``WS /api/stream``.
* ``command``: send telecommands; start, step, pause, resume and abort procedures; answer their
  prompts; acknowledge alarms.
* ``release``: release a held ``critical`` command sent by *someone else* (:func:`can_release`).
* ``authority``: take or hand over command authority.
* ``override_interlock``: send (or release) a command although a transmission interlock of the
  dictionary is violated (``override_interlocks`` in the request); recorded and audited.
* ``simctl``: drive the simulation as test conductor: scenario reset, speed, pause/step, faults.
* ``admin``: server-wide administration over the API (sessions, users).

So a flight director may also do everything an operator does, a conductor may also read, and nobody
but a conductor touches the simulation. A critical command is held until a flight director *other
than its sender* releases it; the "other than" part needs the sender, so the command server checks
it with :func:`can_release`.

Files
=====

* Users file (default :func:`default_users_path`, e.g. ``~/.config/groundops/users.json``; any
  command takes ``--users FILE``)::

      {"version": 1,
       "users": [{"name": "jane", "role": "operator", "password_hash": "$argon2id$..."}]}

  Only argon2id hashes are stored, never a password. The file is written atomically (temporary file,
  ``fsync``, ``os.replace``) with mode 0600, inside a directory created with mode 0700; writers on
  the same machine serialise on ``users.json.lock`` (``fcntl.flock``). The server re-reads the file
  when it changes on disk, so ``groundops users add/remove`` take effect without a restart; a
  removed user, or one whose role changed, loses their open sessions at the next request.
* ``initial-passwords.txt`` next to the users file (mode 0600): written once by
  :func:`ensure_default_users` on the first ``groundops run`` with the generated passwords of the
  local ``operator``, ``flight``, ``conductor`` and ``viewer`` users, so they can be found again
  after the terminal output is gone. Delete it after noting the passwords or after replacing them.

Tokens and logins
=================

``POST /api/login`` (:func:`login_router`) checks a password and issues an opaque bearer token that
expires (default 8 h) and lives in server memory only (kept as a SHA-256 digest), so a server
restart logs everyone out. Failed logins are rate-limited per (user name, client address) and,
more loosely, per client address (:class:`LoginRateLimiter`); a refused attempt costs no password
hashing. At most :attr:`Authenticator.MAX_CONCURRENT_VERIFY` password checks run at once.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import math
import os
import re
import secrets
import stat
import sys
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

import argon2
import platformdirs
from argon2.exceptions import InvalidHashError, VerificationError, VerifyMismatchError
from fastapi import APIRouter, Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import BaseModel, Field
from starlette.requests import HTTPConnection

from groundops.errors import (
    AuthError,
    InvalidRole,
    InvalidUserName,
    LoginFailed,
    LoginRateLimited,
    PasswordInputError,
    UnknownUser,
    UserExists,
    UsersFileError,
    WeakPassword,
)

__all__ = [
    "ACTIONS",
    "AuthError",
    "Authenticator",
    "InvalidRole",
    "InvalidUserName",
    "LoginFailed",
    "LoginRateLimited",
    "LoginRateLimiter",
    "MIN_PASSWORD_LENGTH",
    "PasswordInputError",
    "Role",
    "TokenStore",
    "UnknownUser",
    "User",
    "UserExists",
    "UserStore",
    "UsersFileError",
    "WeakPassword",
    "can_release",
    "default_users_path",
    "ensure_default_users",
    "initial_passwords_path",
    "login_router",
    "read_password_from_stdin_or_tty",
    "role_allows",
    "roles_allowed",
]

log = logging.getLogger(__name__)

USERS_FILE_VERSION = 1
MIN_PASSWORD_LENGTH = 8
_NAME_RE = re.compile(r"^[a-z][a-z0-9_.-]{1,31}$")
# Longest token or password we bother to look at; longer input is refused without work.
_MAX_SECRET_LEN = 1024


class Role(str, Enum):
    """A user's role; see the module docstring for the table of rights."""

    VIEWER = "viewer"
    OPERATOR = "operator"
    FLIGHT_DIRECTOR = "flight_director"
    CONDUCTOR = "conductor"


#: Every action a route can demand, with the words used in 403 messages.
ACTIONS: dict[str, str] = {
    "read": "read data",
    "command": "send commands",
    "release": "release critical commands",
    "authority": "take command authority",
    "override_interlock": "override transmission interlocks",
    "simctl": "drive the simulation",
    "admin": "administer the server",
}

_RIGHTS: dict[Role, frozenset[str]] = {
    Role.VIEWER: frozenset({"read"}),
    Role.OPERATOR: frozenset({"read", "command"}),
    Role.FLIGHT_DIRECTOR: frozenset({"read", "command", "release", "authority",
                                     "override_interlock", "admin"}),
    Role.CONDUCTOR: frozenset({"read", "simctl"}),
}


def _check_action(action: str) -> None:
    if action not in ACTIONS:
        # A typo in a route must fail loudly at start-up, not silently deny or allow.
        raise ValueError(f"unknown action {action!r}; expected one of {', '.join(ACTIONS)}")


def role_allows(role: Role, action: str) -> bool:
    """Whether ``role`` has the right to perform ``action``.

    Args:
        role: The user's role (a :class:`Role` or its string value).
        action: One of :data:`ACTIONS`: ``read``, ``command``, ``release``, ``authority``,
            ``override_interlock``, ``simctl``, ``admin``.

    Returns:
        True if the table in the module docstring says yes.

    Raises:
        ValueError: ``action`` is not a known action (a programming error).
    """
    _check_action(action)
    return action in _RIGHTS[Role(role)]


def roles_allowed(action: str) -> list[Role]:
    """The roles that may perform ``action``, in table order (for error messages and docs)."""
    _check_action(action)
    return [r for r in Role if action in _RIGHTS[r]]


@dataclass(frozen=True)
class User:
    """An authenticated user.

    Attributes:
        name: User name (matches ``^[a-z][a-z0-9_.-]{1,31}$``).
        role: The user's role.
    """

    name: str
    role: Role


def can_release(releaser: User, sender: str) -> bool:
    """Whether ``releaser`` may release a held critical command that ``sender`` sent.

    Four-eyes rule: the releaser must be a flight director and must not be the sender.

    Args:
        releaser: The user asking to release.
        sender: Name of the user who sent the command.
    """
    return role_allows(releaser.role, "release") and releaser.name != sender


def _parse_role(role: Role | str) -> Role:
    try:
        return Role(role)
    except ValueError:
        raise InvalidRole(role, tuple(r.value for r in Role)) from None


def default_users_path() -> Path:
    """The users file used when no ``--users FILE`` is given.

    Returns:
        ``<platformdirs user config dir>/groundops/users.json`` (``~/.config/groundops/users.json``
        on Linux, honouring ``XDG_CONFIG_HOME``).
    """
    return Path(platformdirs.user_config_dir("groundops", appauthor=False)) / "users.json"


def initial_passwords_path(users_path: Path) -> Path:
    """Where :func:`ensure_default_users` writes the generated passwords for ``users_path``."""
    return Path(users_path).with_name("initial-passwords.txt")


def _atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically with mode 0600; raise OSError on failure."""
    path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), 0o600)  # mkstemp already gives 0600; say it explicitly anyway
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    # Make the rename itself durable; not all platforms/filesystems allow fsync on a directory.
    with contextlib.suppress(OSError):
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


class UserStore:
    """The users file: names, roles and argon2id password hashes.

    Thread-safe. Reads are cached and refreshed whenever the file changes on disk (checked with one
    ``stat`` per call), so a running server sees ``groundops users add`` at once.

    Args:
        path: The users JSON file (need not exist yet).
        hasher: Password hasher; ``None`` means argon2-cffi's defaults (RFC 9106 low-memory
            profile). Pass cheaper parameters only in tests.
    """

    def __init__(self, path: Path, *, hasher: argon2.PasswordHasher | None = None) -> None:
        self.path = Path(path)
        self._hasher = hasher if hasher is not None else argon2.PasswordHasher()
        if self._hasher.type is not argon2.Type.ID:
            raise ValueError("UserStore needs an argon2id hasher (argon2.Type.ID)")
        self._lock = threading.RLock()
        self._cache_key: tuple[int, int, int, int] | None = None
        self._cache: list[dict[str, str]] = []
        self._dummy_hash: str | None = None

    # -- reading ------------------------------------------------------------------------------

    def _entries(self, *, fresh: bool = False) -> list[dict[str, str]]:
        """Current entries of the file ([] if it does not exist); raises UsersFileError.

        ``fresh`` bypasses the stat cache (writers use it: a re-used inode with an unchanged size
        and a coarse mtime could otherwise hide another process's change).
        """
        with self._lock:
            try:
                st = self.path.stat()
            except FileNotFoundError:
                self._cache_key, self._cache = None, []
                return []
            except OSError as e:
                raise UsersFileError(self.path, f"cannot read it ({e.strerror})") from e
            key = (st.st_ino, st.st_mtime_ns, st.st_ctime_ns, st.st_size)
            if fresh or key != self._cache_key:
                self._cache = self._parse(st)
                self._cache_key = key
            return self._cache

    def _parse(self, st: os.stat_result) -> list[dict[str, str]]:
        try:
            raw = self.path.read_bytes()
        except OSError as e:
            raise UsersFileError(self.path, f"cannot read it ({e.strerror})") from e
        if st.st_mode & 0o077:
            log.warning(
                "users file %s can be read by other users (mode %o); run: chmod 600 %s",
                self.path, stat.S_IMODE(st.st_mode), self.path,
            )
        try:
            doc = json.loads(raw)
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise UsersFileError(self.path, f"it is not valid JSON ({e})") from e
        if not isinstance(doc, dict) or not isinstance(doc.get("users"), list):
            raise UsersFileError(
                self.path, 'expected a JSON object {"version": 1, "users": [...]}'
            )
        if doc.get("version") != USERS_FILE_VERSION:
            raise UsersFileError(
                self.path,
                f"version {doc.get('version')!r} is not supported (this groundops reads "
                f"version {USERS_FILE_VERSION})",
            )
        entries: list[dict[str, str]] = []
        seen: set[str] = set()
        for i, e in enumerate(doc["users"]):
            where = f"users[{i}]"
            if not isinstance(e, dict):
                raise UsersFileError(self.path, f"{where} is not an object")
            if "password" in e:
                raise UsersFileError(
                    self.path,
                    f"{where} holds a plain-text 'password'; remove that field and set the "
                    "password with `groundops users add NAME --role ROLE --replace`",
                )
            name, role, h = e.get("name"), e.get("role"), e.get("password_hash")
            if not (isinstance(name, str) and _NAME_RE.match(name)):
                raise UsersFileError(self.path, f"{where} has no valid 'name'")
            if name in seen:
                raise UsersFileError(self.path, f"user {name!r} appears twice")
            if role not in {r.value for r in Role}:
                raise UsersFileError(
                    self.path,
                    f"user {name!r} has role {role!r}; valid roles: "
                    + ", ".join(r.value for r in Role),
                )
            if not (isinstance(h, str) and h.startswith("$argon2id$")):
                raise UsersFileError(
                    self.path, f"user {name!r} has no argon2id 'password_hash'"
                )
            seen.add(name)
            entries.append({"name": name, "role": role, "password_hash": h})
        return entries

    def exists(self) -> bool:
        """Whether the users file exists (it may still hold no users)."""
        return self.path.exists()

    def users(self) -> list[User]:
        """All users, in file order; [] if the file does not exist.

        Raises:
            UsersFileError: The file is corrupt or unreadable.
        """
        return [User(e["name"], Role(e["role"])) for e in self._entries()]

    def get(self, name: str) -> User | None:
        """The user called ``name``, or None."""
        for e in self._entries():
            if e["name"] == name:
                return User(e["name"], Role(e["role"]))
        return None

    # -- writing ------------------------------------------------------------------------------

    @contextlib.contextmanager
    def _write_lock(self) -> Iterator[None]:
        """Serialise read-modify-write cycles between threads and between processes."""
        with self._lock:
            try:
                import fcntl
            except ImportError:  # not POSIX: thread lock only
                yield
                return
            lock_path = self.path.with_name(self.path.name + ".lock")
            try:
                lock_path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
                fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o600)
            except OSError as e:
                raise UsersFileError(self.path, f"cannot create {lock_path} ({e.strerror})") from e
            try:
                fcntl.flock(fd, fcntl.LOCK_EX)
                yield
            finally:
                os.close(fd)  # closing releases the flock

    def _save(self, entries: list[dict[str, str]]) -> None:
        doc = {"version": USERS_FILE_VERSION, "users": entries}
        data = (json.dumps(doc, indent=2) + "\n").encode()
        try:
            _atomic_write(self.path, data)
        except OSError as e:
            raise UsersFileError(self.path, f"cannot write it ({e.strerror or e})") from e
        self._cache_key = None  # re-read (and re-validate) on next access

    def _validated_entry(self, name: str, role: Role | str, password: str) -> dict[str, str]:
        if not isinstance(name, str) or not _NAME_RE.match(name):
            raise InvalidUserName(str(name))
        r = _parse_role(role)
        if len(password) < MIN_PASSWORD_LENGTH:
            raise WeakPassword(len(password), MIN_PASSWORD_LENGTH)
        if len(password) > _MAX_SECRET_LEN:
            raise PasswordInputError(
                f"password is longer than {_MAX_SECRET_LEN} characters; use a shorter one"
            )
        return {"name": name, "role": r.value, "password_hash": self._hasher.hash(password)}

    def add(self, name: str, role: Role | str, password: str, *, replace: bool = False) -> User:
        """Add a user, or replace one (role and password) when ``replace`` is set.

        Args:
            name: User name, ``^[a-z][a-z0-9_.-]{1,31}$``.
            role: A :class:`Role` or its value (``"operator"``...).
            password: Plain password, at least :data:`MIN_PASSWORD_LENGTH` characters; only its
                argon2id hash is stored.
            replace: Overwrite an existing user of that name instead of raising.

        Returns:
            The new user.

        Raises:
            InvalidUserName, InvalidRole, WeakPassword, UserExists, UsersFileError.
        """
        entry = self._validated_entry(name, role, password)  # hash outside the lock
        with self._write_lock():
            entries = list(self._entries(fresh=True))
            idx = next((i for i, e in enumerate(entries) if e["name"] == name), None)
            if idx is None:
                entries.append(entry)
            elif replace:
                entries[idx] = entry
            else:
                raise UserExists(name, self.path)
            self._save(entries)
        log.info("users file %s: %s user %r (%s)", self.path,
                 "replaced" if idx is not None else "added", name, entry["role"])
        return User(name, Role(entry["role"]))

    def remove(self, name: str) -> None:
        """Remove a user.

        Raises:
            UnknownUser: No such user in the file.
            UsersFileError: The file is corrupt or cannot be written.
        """
        with self._write_lock():
            entries = self._entries(fresh=True)
            kept = [e for e in entries if e["name"] != name]
            if len(kept) == len(entries):
                raise UnknownUser(name, self.path, tuple(e["name"] for e in entries))
            self._save(kept)
        log.info("users file %s: removed user %r", self.path, name)

    # -- checking passwords -------------------------------------------------------------------

    def _dummy(self) -> str:
        if self._dummy_hash is None:
            self._dummy_hash = self._hasher.hash(secrets.token_urlsafe(16))
        return self._dummy_hash

    def verify(self, name: str, password: str) -> User | None:
        """Check a password.

        Takes about one hash computation whether or not the user exists, so response time does not
        tell an attacker which names are real. Re-hashes and saves the stored hash when the hasher's
        parameters have changed since it was made.

        Args:
            name: User name.
            password: Plain password.

        Returns:
            The user if the password is right, else None.

        Raises:
            UsersFileError: The file is corrupt or unreadable.
        """
        entry = None
        if isinstance(name, str) and isinstance(password, str) and len(password) <= _MAX_SECRET_LEN:
            entry = next((e for e in self._entries() if e["name"] == name), None)
        try:
            if entry is None:
                with contextlib.suppress(VerificationError, InvalidHashError):
                    self._hasher.verify(self._dummy(), str(password)[:_MAX_SECRET_LEN])
                return None
            self._hasher.verify(entry["password_hash"], password)
        except (VerifyMismatchError, VerificationError, InvalidHashError):
            return None
        if self._hasher.check_needs_rehash(entry["password_hash"]):
            self._rehash(name, entry["password_hash"], password)
        return User(entry["name"], Role(entry["role"]))

    def _rehash(self, name: str, old_hash: str, password: str) -> None:
        new_hash = self._hasher.hash(password)
        try:
            with self._write_lock():
                entries = [dict(e) for e in self._entries(fresh=True)]
                for e in entries:
                    # Only if nobody changed this user's password meanwhile.
                    if e["name"] == name and e["password_hash"] == old_hash:
                        e["password_hash"] = new_hash
                        self._save(entries)
                        break
        except AuthError as e:  # the login itself is valid; upgrading the hash can wait
            log.warning("could not re-hash the password of %r: %s", name, e)


_DEFAULT_USERS: tuple[tuple[str, Role], ...] = (
    ("operator", Role.OPERATOR),
    ("flight", Role.FLIGHT_DIRECTOR),
    ("conductor", Role.CONDUCTOR),
    ("viewer", Role.VIEWER),
)


def ensure_default_users(store: UserStore) -> dict[str, str] | None:
    """On first run, create one local user per role with random passwords.

    If the users file is missing or holds no users, creates ``operator`` (operator), ``flight``
    (flight_director), ``conductor`` (conductor) and ``viewer`` (viewer), each with a password from
    ``secrets.token_urlsafe(9)`` (12 characters), and writes the names, roles and passwords to
    :func:`initial_passwords_path` (``initial-passwords.txt`` next to the users file, mode 0600) so
    they can be found again. A corrupt users file is never overwritten.

    Args:
        store: The users file.

    Returns:
        ``{name: password}`` of the users created (show them once), or None if users existed.

    Raises:
        UsersFileError: The users file is corrupt, or a file cannot be written.
    """
    with store._write_lock():
        if store._entries(fresh=True):
            return None
        passwords = {name: secrets.token_urlsafe(9) for name, _ in _DEFAULT_USERS}
        entries = [store._validated_entry(n, r, passwords[n]) for n, r in _DEFAULT_USERS]
        pw_path = initial_passwords_path(store.path)
        lines = [
            "# groundops initial passwords, generated on first run for the users file",
            f"#   {store.path}",
            "# Log in to the console with one of these. Replace a password with",
            "#   groundops users add NAME --role ROLE --replace",
            "# and delete this file once the passwords are noted or replaced.",
            "# name        role             password",
        ]
        lines += [f"{n:<12}  {r.value:<15}  {passwords[n]}" for n, r in _DEFAULT_USERS]
        try:
            # Passwords file first: if writing the users file then fails, nothing is locked out.
            _atomic_write(pw_path, ("\n".join(lines) + "\n").encode())
        except OSError as e:
            raise UsersFileError(pw_path, f"cannot write it ({e.strerror or e})") from e
        store._save(entries)
    log.info("created initial users %s in %s", ", ".join(passwords), store.path)
    return passwords


class TokenStore:
    """Issued bearer tokens, in memory, each expiring ``ttl_s`` after issue.

    Only a SHA-256 digest of each token is kept. Thread-safe.

    Args:
        ttl_s: Token lifetime, s.
        clock: Monotonic clock used for expiry, s (inject a fake one in tests).
        wall_clock: Unix clock used only to report ``expires_at_unix``, s.
    """

    def __init__(
        self,
        *,
        ttl_s: float = 8 * 3600,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        if ttl_s <= 0:
            raise ValueError("ttl_s must be positive")
        self.ttl_s = float(ttl_s)
        self._clock = clock
        self._wall_clock = wall_clock
        self._lock = threading.Lock()
        self._tokens: dict[str, tuple[User, float]] = {}  # digest -> (user, expires at clock())

    @staticmethod
    def _digest(token: str) -> str:
        return hashlib.sha256(token.encode()).hexdigest()

    def issue(self, user: User) -> tuple[str, float]:
        """Issue a token for ``user``.

        Returns:
            ``(token, expires_at_unix)``: the opaque token (``gop_`` + 43 URL-safe characters,
            256 random bits) and its expiry time, Unix seconds.
        """
        token = "gop_" + secrets.token_urlsafe(32)
        now = self._clock()
        with self._lock:
            # Drop expired tokens here so the table stays bounded by logins per ttl.
            for d in [d for d, (_, exp) in self._tokens.items() if exp <= now]:
                del self._tokens[d]
            self._tokens[self._digest(token)] = (user, now + self.ttl_s)
        return token, self._wall_clock() + self.ttl_s

    def resolve(self, token: str) -> User | None:
        """The user a token was issued to, or None if it is unknown, revoked or expired."""
        if not isinstance(token, str) or not token or len(token) > _MAX_SECRET_LEN:
            return None
        d = self._digest(token)
        with self._lock:
            rec = self._tokens.get(d)
            if rec is None:
                return None
            if self._clock() >= rec[1]:
                del self._tokens[d]
                return None
            return rec[0]

    def revoke(self, token: str) -> None:
        """Forget a token (log out); unknown tokens are ignored."""
        if isinstance(token, str):
            with self._lock:
                self._tokens.pop(self._digest(token), None)

    def revoke_user(self, name: str) -> int:
        """Forget every token of user ``name``; returns how many were revoked."""
        with self._lock:
            gone = [d for d, (u, _) in self._tokens.items() if u.name == name]
            for d in gone:
                del self._tokens[d]
        return len(gone)


class LoginRateLimiter:
    """Sliding-window limit on failed logins per key (e.g. user name and client address).

    After ``max_failures`` failures within ``window_s``, further attempts for that key are refused
    until the oldest of those failures is ``window_s`` old. A success clears the key. Thread-safe.

    Args:
        max_failures: Failures allowed within the window.
        window_s: Window length, s.
        clock: Monotonic clock, s.
    """

    _SWEEP_ABOVE = 1024  # keys; beyond this, stale keys are swept on each failure

    def __init__(
        self,
        *,
        max_failures: int = 5,
        window_s: float = 60.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if max_failures < 1 or window_s <= 0:
            raise ValueError("max_failures must be >= 1 and window_s > 0")
        self.max_failures = int(max_failures)
        self.window_s = float(window_s)
        self._clock = clock
        self._lock = threading.Lock()
        self._failures: dict[str, deque[float]] = {}

    def _prune(self, key: str, now: float) -> deque[float] | None:
        q = self._failures.get(key)
        if q is None:
            return None
        while q and q[0] <= now - self.window_s:
            q.popleft()
        if not q:
            del self._failures[key]
            return None
        return q

    def check(self, key: str) -> float:
        """Seconds to wait before ``key`` may try again; 0.0 if it may try now."""
        now = self._clock()
        with self._lock:
            q = self._prune(key, now)
            if q is None or len(q) < self.max_failures:
                return 0.0
            # Wait until enough failures have left the window to bring the count below the limit.
            return max(0.0, q[len(q) - self.max_failures] + self.window_s - now)

    def record_failure(self, key: str) -> None:
        """Count a failed attempt for ``key`` now."""
        now = self._clock()
        with self._lock:
            if len(self._failures) > self._SWEEP_ABOVE:
                for k in list(self._failures):
                    self._prune(k, now)
            self._failures.setdefault(key, deque()).append(now)

    def record_success(self, key: str) -> None:
        """Forget the failures of ``key``."""
        with self._lock:
            self._failures.pop(key, None)


def read_password_from_stdin_or_tty(prompt: str = "Password: ") -> str:
    """Read a new password: interactively when stdin is a terminal, else one line from stdin.

    On a terminal the password is asked twice without echo and both entries must match. Otherwise
    exactly one line is read and its line ending removed (so
    ``printf '%s\\n' "$PW" | groundops users add ...`` works in scripts); other whitespace is kept
    as part of the password.

    Args:
        prompt: Prompt shown on the terminal.

    Returns:
        The password.

    Raises:
        PasswordInputError: Empty password, end of input, or the two entries differ.
    """
    import getpass

    stdin = sys.stdin
    if stdin is None:
        raise PasswordInputError("no standard input to read the password from; pipe one line in")
    if stdin.isatty():
        try:
            first = getpass.getpass(prompt)
            second = getpass.getpass("Repeat " + prompt[:1].lower() + prompt[1:])
        except EOFError:
            raise PasswordInputError("no password entered; try again") from None
        if first != second:
            raise PasswordInputError("the two passwords differ; try again")
        password = first
    else:
        line = stdin.readline()
        password = line[:-1] if line.endswith("\n") else line
        if password.endswith("\r"):
            password = password[:-1]
    if not password:
        raise PasswordInputError(
            "empty password; type one, or pipe it as one line on standard input, "
            "e.g. printf '%s\\n' \"$PASSWORD\" | groundops users add NAME --role ROLE"
        )
    return password


# auto_error=False: we raise our own 401s with actionable messages. Being a security scheme,
# HTTPBearer also documents itself in OpenAPI, so /docs offers an "Authorize" button.
_BEARER = HTTPBearer(
    auto_error=False,
    scheme_name="bearer",
    description="Token from POST /api/login, sent as 'Authorization: Bearer <token>'.",
)


class Authenticator:
    """Logins, tokens and the FastAPI dependencies that check them.

    Args:
        store: The users file.
        tokens: Token table; default 8 h tokens.
        limiter: Per (user name, client) failure limit; default 5 failures per 60 s.
        client_limiter: Per client failure limit (against trying many user names from one
            address); default four times ``limiter``'s count over the same window.
    """

    #: Password checks allowed at once; each argon2 check holds ~64 MiB with default parameters,
    #: so this bounds login memory whatever the HTTP thread pool size.
    MAX_CONCURRENT_VERIFY = 2

    def __init__(
        self,
        store: UserStore,
        tokens: TokenStore | None = None,
        limiter: LoginRateLimiter | None = None,
        client_limiter: LoginRateLimiter | None = None,
    ) -> None:
        self.store = store
        self.tokens = tokens if tokens is not None else TokenStore()
        self.limiter = limiter if limiter is not None else LoginRateLimiter()
        self.client_limiter = (
            client_limiter
            if client_limiter is not None
            else LoginRateLimiter(
                max_failures=4 * self.limiter.max_failures,
                window_s=self.limiter.window_s,
                clock=self.limiter._clock,
            )
        )
        self._verify_slots = threading.BoundedSemaphore(self.MAX_CONCURRENT_VERIFY)

    def login(self, name: str, password: str, client: str) -> tuple[str, float, User]:
        """Check a password and issue a token.

        Blocking (one argon2 hash, tens of ms with production parameters): call it from a plain
        ``def`` endpoint or ``run_in_threadpool``, not directly on the event loop.

        Args:
            name: User name.
            password: Plain password.
            client: Client identity for rate limiting, e.g. its IP address.

        Returns:
            ``(token, expires_at_unix, user)``.

        Raises:
            LoginRateLimited: Too many recent failures for this name/client; nothing was checked.
            LoginFailed: Unknown user or wrong password.
            UsersFileError: The users file is corrupt.
        """
        key = f"{name}\x00{client}"
        client_key = f"\x00{client}"
        wait = max(self.limiter.check(key), self.client_limiter.check(client_key))
        if wait > 0:
            log.warning("login of %r from %s refused: rate limited for %.0f s", name, client, wait)
            raise LoginRateLimited(name, wait)
        with self._verify_slots:
            user = self.store.verify(name, password)
        if user is None:
            self.limiter.record_failure(key)
            self.client_limiter.record_failure(client_key)
            log.warning("failed login of %r from %s", name, client)
            raise LoginFailed(name)
        self.limiter.record_success(key)
        token, expires_at = self.tokens.issue(user)
        log.info("user %r (%s) logged in from %s", user.name, user.role.value, client)
        return token, expires_at, user

    def logout(self, token: str) -> None:
        """Revoke a token."""
        self.tokens.revoke(token)

    def user_for_token(self, token: str | None) -> User | None:
        """The user behind a token, or None if missing, unknown, expired, or no longer valid.

        A token stops being valid when its user has been removed from the users file or given
        another role since login (the user must log in again).
        """
        if not token:
            return None
        user = self.tokens.resolve(token)
        if user is None:
            return None
        try:
            current = self.store.get(user.name)
        except UsersFileError as e:
            # Fail closed: a broken users file must not keep old sessions alive.
            log.error("%s", e)
            return None
        if current != user:
            self.tokens.revoke(token)
            return None
        return user

    def dependency(self, action: str) -> Callable[..., Any]:
        """A FastAPI dependency that admits users whose role allows ``action``.

        Reads ``Authorization: Bearer <token>``; on a WebSocket also a ``token`` query parameter
        (browsers cannot set headers on WebSocket handshakes). Use as
        ``user: User = Depends(auth.dependency("command"))`` on the route, or in ``dependencies=``.

        Args:
            action: One of :data:`ACTIONS`.

        Returns:
            The dependency; it returns the :class:`User` and raises ``HTTPException`` 401 (with
            ``WWW-Authenticate: Bearer``) when the token is missing, invalid or expired, or 403 when
            the role does not allow ``action``. On a WebSocket the same status is sent as the
            handshake's denial response.

        Raises:
            ValueError: ``action`` is not known (at route definition, not per request).
        """
        _check_action(action)
        allowed = ", ".join(r.value for r in roles_allowed(action))
        bearer = _BEARER

        async def require(
            conn: HTTPConnection,
            credentials: HTTPAuthorizationCredentials | None = Depends(bearer),
        ) -> User:
            token = credentials.credentials if credentials is not None else None
            if token is None and conn.scope.get("type") == "websocket":
                token = conn.query_params.get("token")
            if not token:
                raise HTTPException(
                    status.HTTP_401_UNAUTHORIZED,
                    detail="not logged in: log in with POST /api/login and send the token as "
                    "'Authorization: Bearer <token>'",
                    headers={"WWW-Authenticate": "Bearer"},
                )
            user = self.user_for_token(token)
            if user is not None:
                conn.scope.setdefault("state", {})["user"] = user   # for the audit trail
            if user is None:
                raise HTTPException(
                    status.HTTP_401_UNAUTHORIZED,
                    detail="token is invalid or has expired: log in again with POST /api/login",
                    headers={"WWW-Authenticate": 'Bearer error="invalid_token"'},
                )
            if not role_allows(user.role, action):
                raise HTTPException(
                    status.HTTP_403_FORBIDDEN,
                    detail=f"user {user.name!r} has role {user.role.value!r}, which may not "
                    f"{ACTIONS[action]}; that needs role {allowed}. Log in as such a user.",
                )
            return user

        require.__name__ = f"require_{action}"
        return require


class LoginRequest(BaseModel):
    """Body of ``POST /api/login``."""

    username: str = Field(max_length=64)
    password: str = Field(max_length=_MAX_SECRET_LEN)


class LoginResponse(BaseModel):
    """Answer of ``POST /api/login``."""

    token: str
    token_type: str = "bearer"
    expires_at: float = Field(description="Token expiry, Unix seconds")
    user: str
    role: Role


class WhoAmI(BaseModel):
    """Answer of ``GET /api/me``."""

    user: str
    role: Role
    actions: list[str]


def login_router(auth: Authenticator, *, prefix: str = "/api") -> APIRouter:
    """Routes ``POST {prefix}/login``, ``POST {prefix}/logout`` and ``GET {prefix}/me``.

    Login answers 401 for a wrong name or password and 429 with ``Retry-After`` (seconds) when rate
    limited; errors are JSON ``{"detail": message}``.

    Args:
        auth: The authenticator.
        prefix: Path prefix.
    """
    router = APIRouter(prefix=prefix, tags=["auth"])
    bearer = _BEARER

    @router.post("/login", response_model=LoginResponse)
    def login(body: LoginRequest, request: Request) -> LoginResponse:
        # Plain def: FastAPI runs it in its threadpool, keeping argon2 off the event loop.
        client = request.client.host if request.client else "unknown"
        try:
            token, expires_at, user = auth.login(body.username, body.password, client)
        except LoginRateLimited as e:
            raise HTTPException(
                status.HTTP_429_TOO_MANY_REQUESTS,
                detail=str(e),
                headers={"Retry-After": str(max(1, math.ceil(e.retry_after_s)))},
            ) from None
        except LoginFailed as e:
            raise HTTPException(
                status.HTTP_401_UNAUTHORIZED, detail=str(e), headers={"WWW-Authenticate": "Bearer"}
            ) from None
        except UsersFileError as e:
            log.error("%s", e)
            raise HTTPException(
                status.HTTP_503_SERVICE_UNAVAILABLE,
                detail="the server's users file is broken; ask the administrator to check the "
                "server log",
            ) from None
        return LoginResponse(token=token, expires_at=expires_at, user=user.name, role=user.role)

    @router.post("/logout", status_code=status.HTTP_204_NO_CONTENT)
    def logout(
        _user: User = Depends(auth.dependency("read")),
        credentials: HTTPAuthorizationCredentials | None = Depends(bearer),
    ) -> None:
        if credentials is not None:
            auth.logout(credentials.credentials)

    @router.get("/me", response_model=WhoAmI)
    def me(user: User = Depends(auth.dependency("read"))) -> WhoAmI:
        return WhoAmI(
            user=user.name,
            role=user.role,
            actions=[a for a in ACTIONS if role_allows(user.role, a)],
        )

    return router
