"""Ground commanding with a fake clock and bus: stages, failures, timeouts, critical release."""

from __future__ import annotations

import pytest

from groundops.commanding import Commander
from groundops.dictionary import load
from groundops.errors import ArgumentError, CommandStateError
from groundops.packets import VerificationReport, decode_tc

D = load()


class Clock:
    def __init__(self) -> None:
        self.t = 1_000_000_000

    def __call__(self) -> int:
        return self.t


@pytest.fixture
def rig():
    sent: list[bytes] = []
    changes: list[str] = []
    clock = Clock()
    cmdr = Commander(D, sent.append, lambda r: changes.append(r.state), clock_ns=clock)
    return cmdr, sent, changes, clock


def _report(raw: bytes, stage: str, ok: bool = True, code: int | None = None):
    tc = decode_tc(raw, D)
    return VerificationReport(tc.apid, tc.seq_count, stage, ok, code)


def test_stages_in_order_with_onboard_times(rig):
    cmdr, sent, changes, clock = rig
    rec = cmdr.submit("PING", {}, user="op", mode="NORMAL")
    assert rec.state == "sent" and len(sent) == 1 and decode_tc(sent[0], D).command.name == "PING"
    for i, stage in enumerate(("accepted", "started", "completed")):
        clock.t += 1_000_000
        cmdr.on_report(_report(sent[0], stage), obt_ns=100 + i, ground_ns=clock.t)
    assert rec.state == "completed" and changes == ["sent", "accepted", "started", "completed"]
    assert [s.obt_ns for s in rec.stages[2:]] == [100, 101, 102]


def test_failure_names_the_onboard_code_and_ends_the_command(rig):
    cmdr, sent, _, clock = rig
    rec = cmdr.submit("SET_MODE", {"mode": "SAFE"}, user="op", mode="NORMAL")
    cmdr.on_report(_report(sent[0], "accepted", False, 0x0204), obt_ns=1, ground_ns=clock.t)
    assert rec.state == "failed"
    acc = next(s for s in rec.stages if s.stage == "accepted")
    assert acc.code == 0x0204 and acc.message.startswith("INVALID_TRANSITION")
    assert all(s.status == "failed" for s in rec.stages if s.stage in ("started", "completed"))


def test_timeout_when_a_window_passes_and_late_reports_are_kept(rig):
    cmdr, sent, _, clock = rig
    rec = cmdr.submit("PING", {}, user="op", mode=None)
    clock.t += int(4.9e9)
    cmdr.check_timeouts()
    assert rec.state == "sent"
    clock.t += int(0.2e9)
    cmdr.check_timeouts()
    assert rec.state == "timeout"
    acc = next(s for s in rec.stages if s.stage == "accepted")
    assert acc.status == "timeout" and "5 s" in acc.message
    cmdr.on_report(_report(sent[0], "accepted"), obt_ns=1, ground_ns=clock.t)
    assert rec.state == "timeout" and acc.status == "ok" and "after" in acc.message


def test_validation_before_anything_leaves(rig):
    cmdr, sent, _, _ = rig
    with pytest.raises(ArgumentError):
        cmdr.submit("SET_HK_INTERVAL", {"sid": "GNC", "interval_ms": 1}, user="op", mode=None)
    with pytest.raises(ArgumentError) as err:
        cmdr.submit("SET_MODE", {"mode": "RATE_SAFE"}, user="op", mode="NORMAL")
    assert err.value.rule == "transition"
    with pytest.raises(ArgumentError):
        cmdr.submit("NOPE", {}, user="op", mode=None)
    assert sent == [] and cmdr.records == {}


def test_critical_is_held_until_another_flight_director_releases(rig):
    cmdr, sent, _, _ = rig
    rec = cmdr.submit("SET_FDIR", {"check": "SUN_SAFE", "enabled": False}, user="fd1", mode=None)
    assert rec.state == "awaiting_release" and sent == []
    with pytest.raises(CommandStateError):
        cmdr.release(rec.id, user="fd1")
    assert sent == []
    cmdr.release(rec.id, user="fd2")
    assert rec.state == "sent" and rec.released_by == "fd2" and len(sent) == 1
    with pytest.raises(CommandStateError):
        cmdr.release(rec.id, user="fd3")


def test_sequence_counts_are_distinct(rig):
    cmdr, sent, _, _ = rig
    for _ in range(5):
        cmdr.submit("PING", {}, user="op", mode=None)
    seqs = [decode_tc(r, D).seq_count for r in sent]
    assert len(set(seqs)) == 5 and cmdr.history(2)[0]["id"] == 5


def test_a_held_critical_command_expires_when_nobody_releases_it(rig):
    """The release window (600 s by default): after it the command times out at
    awaiting_release with a message saying it expired; a late release is refused; nothing was
    sent."""
    cmdr, sent, changes, clock = rig
    rec = cmdr.submit("SET_FDIR", {"check": "SUN_SAFE", "enabled": False}, user="fd1", mode=None)
    clock.t += int(599e9)
    cmdr.check_timeouts()
    assert rec.state == "awaiting_release"
    clock.t += int(2e9)
    cmdr.check_timeouts()
    assert rec.state == "timeout" and changes[-1] == "timeout"
    held = next(s for s in rec.stages if s.stage == "awaiting_release")
    assert held.status == "timeout" and "expired" in held.message
    with pytest.raises(CommandStateError, match="not awaiting release"):
        cmdr.release(rec.id, user="fd2")
    assert sent == []
