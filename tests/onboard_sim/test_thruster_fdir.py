"""Thruster FDIR: failed-off and stuck-on RCTs declared from the firing confirmations.

The monitor's persistence rules on synthetic cycles (no sim), then the flight software in lunar
orbit: an active-block RCT failed off in the truth is declared by the FSW itself and attitude
control moves to the redundant block; a stuck-on RCT is declared too. The nominal descent's
absence of false declarations is checked on the cached nominal flight
(``test_descent_nominal.py``).
"""

from __future__ import annotations

import pytest

from onboard_sim.fsw.thruster_fdir import (
    NO_FIRING,
    UNCOMMANDED_FIRING,
    ThrusterFdirConfig,
    ThrusterMonitor,
)
from onboard_sim.spacecraft import Spacecraft

MS = 1_000_000
S = 1_000_000_000


def _on(**ms: int) -> list[int]:
    t = [0] * 16
    for k, v in ms.items():
        t[int(k[1:])] = v * MS
    return t


def test_failed_off_needs_both_the_on_time_and_the_cycles() -> None:
    """50 ms of unconfirmed on-time over 3 commanded cycles declares NO_FIRING; one confirmed
    cycle in between starts the count again; a quiet cycle neither counts nor resets."""
    m = ThrusterMonitor(ThrusterFdirConfig(), 16)
    assert m.update(_on(r2=100), 0, set()) == []            # 100 ms but 1 cycle
    assert m.update(_on(r2=100), 0, set()) == []            # 2 cycles
    assert m.update(_on(r2=100), 1 << 2, set()) == []       # confirmed: reset
    assert m.update(_on(), 0, set()) == []                  # not commanded: no count
    for _ in range(2):
        assert m.update(_on(r2=10), 0, set()) == []
    assert m.update(_on(r2=10), 0, set()) == []             # 3 cycles, only 30 ms
    assert m.update(_on(r2=20), 0, set()) == [(2, NO_FIRING)]
    assert m.update(_on(r2=100), 0, {2}) == []              # declared: not checked again


def test_a_cycle_where_no_commanded_thruster_fires_is_a_common_cause() -> None:
    """Four thrusters commanded and none confirmed (pressurisation, propellant): nobody is
    declared; one commanded alone without confirmation does count."""
    m = ThrusterMonitor(ThrusterFdirConfig(), 16)
    for _ in range(10):
        assert m.update(_on(r0=100, r1=100, r8=100, r12=100), 0, set()) == []
    for k in range(3):
        got = m.update(_on(r8=100), 0, set())
    assert got == [(8, NO_FIRING)]


def test_stuck_on_is_five_uncommanded_confirmed_cycles() -> None:
    m = ThrusterMonitor(ThrusterFdirConfig(), 16)
    got = [m.update(_on(r0=20), 1 << 0 | 1 << 5, set()) for _ in range(5)]
    assert got == [[], [], [], [], [(5, UNCOMMANDED_FIRING)]]
    off = ThrusterMonitor(ThrusterFdirConfig(enabled=False), 16)
    assert all(off.update(_on(r2=100), 0, set()) == [] for _ in range(10))


def _fly_until(sc: Spacecraft, name: str, limit_s: float) -> list[tuple[float, str, dict]]:
    out: list[tuple[float, str, dict]] = []
    for _ in range(int(limit_s * 10)):
        out.extend((sc.time_ns * 1e-9, n, a) for n, a in sc.advance(S // 10))
        if any(n == name for _, n, _ in out):
            return out
    pytest.fail(f"no {name} within {limit_s} s: {out}")


def test_active_block_rct_failed_off_is_declared_and_the_block_switches() -> None:
    """RCT 2 (block 1, active) never fires from t = 0, a 0.2 deg/s drift pushes the Sun-pointing
    limit cycle to the deadband edge: the FSW declares RCT 2 (autonomous, NO_FIRING) at its
    third unconfirmed pulse, within 60 s (29 s measured), switches to block 2, and the next
    minute of pointing commands block 2 only, inside the 15 deg deadband."""
    sc = Spacecraft("lunar-orbit", seed=31)
    sc.inject_fault("rate_spike", axis="z", delta_dps=-0.2)
    sc.inject_fault("thruster_failed_off", index=2)
    t0 = sc.time_ns * 1e-9
    ev = _fly_until(sc, "BLOCK_SWITCH", 60.0)
    decl = [(t, a) for t, n, a in ev if n == "THRUSTER_DECLARED"]
    assert [a for _, a in decl] == [{"index": 2, "failed": True, "autonomous": True,
                                     "reason": NO_FIRING}]
    assert decl[0][0] - t0 < 60.0
    assert ev[-1][1:] == ("BLOCK_SWITCH", {"to_block": 2})
    tm = sc.telemetry()
    assert tm["thr_failed_mask"] == 1 << 2 and tm["thr_active_block"] == 2
    mask = 0
    for _ in range(600):
        sc.advance(S // 10)
        mask |= sc.telemetry()["thr_on_mask"]
        assert sc.truth()["sun_angle_deg"] < 15.0
    assert mask and mask & ~0xF0 == 0


def test_stuck_on_rct_is_declared_uncommanded_firing() -> None:
    """RCT 6 (standby block 2) stuck on: its switch confirms firing it was never commanded to,
    and the FSW declares it within 1 s (five 0.1 s cycles); block 1 stays active, and the
    confirmation mask shows the firing."""
    sc = Spacecraft("lunar-orbit", seed=31)
    sc.inject_fault("thruster_stuck_on", index=6)
    ev = _fly_until(sc, "THRUSTER_DECLARED", 1.0)
    assert [a for _, n, a in ev if n == "THRUSTER_DECLARED"] == [
        {"index": 6, "failed": True, "autonomous": True, "reason": UNCOMMANDED_FIRING}]
    tm = sc.telemetry()
    assert tm["thr_active_block"] == 1 and tm["thr_failed_mask"] == 1 << 6
    assert tm["thr_confirm_mask"] & 1 << 6
