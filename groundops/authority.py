"""Command authority for one vehicle: who may send telecommands right now.

* Nobody holds it: every user with the ``command`` right may command (the rehearsal default).
* A user holds it (taken by a flight director, or handed over to a user): only the holder, the
  users the holder consented to, and flight directors may command.
* A running procedure holds it (taken when the run starts, given back when it ends): manual
  commands need the consent of the user who started the procedure, or a flight director.
  Only one procedure can hold it at a time, so one procedure commands a vehicle at a time.

Every change is reported to listeners (the archive's audit trail and the live stream) and is
visible in ``GET /api/authority``.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

from .errors import GroundopsError


class AuthorityDenied(GroundopsError):
    """The user may not command (or change authority) now; the message says who holds it."""


@dataclass
class Holder:
    """Who holds command authority.

    Attributes:
        kind: ``"user"`` or ``"procedure"``.
        name: User name, or the procedure run id.
        user: The responsible user (for a procedure, who started it).
        since_ns: When it was taken, Unix ns.
        consent: Users the holder allows to command meanwhile.
    """

    kind: str
    name: str
    user: str
    since_ns: int
    consent: list[str] = field(default_factory=list)


class CommandAuthority:
    """The authority of one vehicle (thread-safe).

    Args:
        clock_ns: Ground clock.
    """

    def __init__(self, clock_ns: Callable[[], int] = time.time_ns) -> None:
        self._clock = clock_ns
        self._lock = threading.Lock()
        self.holder: Holder | None = None
        self._listeners: list[Callable[[dict[str, Any]], None]] = []

    def add_listener(self, fn: Callable[[dict[str, Any]], None]) -> None:
        """``fn(state_dict)`` after every change."""
        self._listeners.append(fn)

    def state(self) -> dict[str, Any]:
        """JSON-ready: ``{"holder": null | {...}}``."""
        with self._lock:
            return {"holder": asdict(self.holder) if self.holder else None}

    def _changed(self, action: str, by: str) -> None:
        st = self.state()
        st.update(action=action, by=by, ground_ns=self._clock())
        for fn in self._listeners:
            try:
                fn(st)
            except Exception:  # noqa: BLE001 - a listener must not break authority
                pass

    # -- checks --------------------------------------------------------------------------------
    def check_command(self, user: str, is_flight_director: bool) -> None:
        """May ``user`` send a manual command now?

        Raises:
            AuthorityDenied: Someone else holds authority and has not consented.
        """
        with self._lock:
            h = self.holder
            if h is None or is_flight_director or user == h.user or user in h.consent:
                return
            what = (f"procedure run {h.name} (started by {h.user})" if h.kind == "procedure"
                    else f"{h.user}")
        raise AuthorityDenied(f"command authority is held by {what}; ask {h.user} to consent "
                              "(POST /api/authority/consent) or a flight director")

    # -- changes -------------------------------------------------------------------------------
    def take(self, user: str, *, is_flight_director: bool) -> None:
        """A flight director takes authority (not from a running procedure: abort it first).

        Raises:
            AuthorityDenied: Not a flight director, or a procedure holds it.
        """
        with self._lock:
            if not is_flight_director:
                raise AuthorityDenied("only a flight director can take command authority")
            if self.holder is not None and self.holder.kind == "procedure":
                raise AuthorityDenied(f"procedure run {self.holder.name} holds command "
                                      "authority; pause or abort it first")
            self.holder = Holder("user", user, user, self._clock())
        self._changed("take", user)

    def hand_over(self, by: str, to: str, *, is_flight_director: bool) -> None:
        """The holder (or a flight director) hands authority to another user.

        Raises:
            AuthorityDenied: ``by`` neither holds it nor is a flight director.
        """
        with self._lock:
            h = self.holder
            if not (is_flight_director or (h is not None and h.kind == "user" and h.user == by)):
                raise AuthorityDenied("only the holder or a flight director can hand over "
                                      "command authority")
            if h is not None and h.kind == "procedure":
                raise AuthorityDenied(f"procedure run {h.name} holds command authority")
            self.holder = Holder("user", to, to, self._clock())
        self._changed("hand_over", by)

    def release(self, by: str, *, is_flight_director: bool) -> None:
        """Give authority up (nobody holds it afterwards).

        Raises:
            AuthorityDenied: ``by`` neither holds it nor is a flight director, or a procedure
                holds it.
        """
        with self._lock:
            h = self.holder
            if h is None:
                return
            if h.kind == "procedure":
                raise AuthorityDenied(f"procedure run {h.name} holds command authority until "
                                      "it ends")
            if not (is_flight_director or h.user == by):
                raise AuthorityDenied("only the holder or a flight director can release "
                                      "command authority")
            self.holder = None
        self._changed("release", by)

    def consent(self, by: str, user: str) -> None:
        """The holder lets ``user`` command meanwhile.

        Raises:
            AuthorityDenied: Nobody holds authority, or ``by`` is not the holder.
        """
        with self._lock:
            h = self.holder
            if h is None:
                raise AuthorityDenied("nobody holds command authority: everyone with the "
                                      "command right may command")
            if h.user != by:
                raise AuthorityDenied(f"only {h.user} can consent")
            if user not in h.consent:
                h.consent.append(user)
        self._changed("consent", by)

    def take_for_procedure(self, run_id: str, user: str) -> None:
        """A procedure run takes authority as it starts.

        Raises:
            AuthorityDenied: Another procedure holds it, or a different user does.
        """
        with self._lock:
            h = self.holder
            if h is not None and h.kind == "procedure":
                raise AuthorityDenied(f"procedure run {h.name} already commands this vehicle; "
                                      "wait for it to end or abort it")
            if h is not None and h.user != user:
                raise AuthorityDenied(f"{h.user} holds command authority; ask them to hand "
                                      f"it over to {user} first")
            self.holder = Holder("procedure", run_id, user, self._clock())
        self._changed("procedure_start", user)

    def release_procedure(self, run_id: str) -> None:
        """The run ended: authority goes back to nobody."""
        with self._lock:
            if self.holder is None or self.holder.kind != "procedure" \
                    or self.holder.name != run_id:
                return
            user = self.holder.user
            self.holder = None
        self._changed("procedure_end", user)
