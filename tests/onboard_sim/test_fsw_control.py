"""Flight attitude-control chain: exact-switching PWPFM against its closed form at the flight
cycle, off-modulation, thruster-block takeover on declared failures, firing statistics."""

from __future__ import annotations

import math

import pytest

from onboard_sim.actuators import ThrusterBank, lander_rct_layout
from onboard_sim.errors import CommandRejected
from onboard_sim.fsw.attitude_control import (
    AttitudeController,
    PwpfmChannel,
    PwpfmParams,
    ThrusterAllocator,
    ThrusterCommand,
    tracking_pwpfm,
)
from onboard_sim.fsw.gnc import FiringStats
from onboard_sim.spacecraft import Spacecraft

SPECS = lander_rct_layout()
S = 1_000_000_000
MS = 1_000_000


def _steady_pulse(times: list[tuple[float, int]]) -> tuple[float, float]:
    """(on, off) durations of the last complete positive pulse in a switching list."""
    on = [t for t, u in times if u == 1]
    off = [t for t, u in times if u == 0]
    t_on = on[-2]
    t_off = min(t for t in off if t > t_on)
    return t_off - t_on, on[-1] - t_off


@pytest.mark.parametrize("params, e", [(PwpfmParams(), 0.12), (PwpfmParams(), 0.3),
                                       (PwpfmParams(), 0.5), (PwpfmParams(), 0.8),
                                       (tracking_pwpfm(), 0.05), (tracking_pwpfm(), 0.6)])
def test_exact_pwpfm_matches_the_closed_form(params: PwpfmParams, e: float) -> None:
    """Constant input E advanced in 100 ms FSW cycles: the switching instants solved in closed
    form give T_on = −Tm ln[1 − h/(Uon − Km(E−1))] and T_off = −Tm ln[1 − h/(Km E − Uoff)]
    (gnc_reference.md §2) to 1e-9 s, independent of the cycle grid."""
    ch = PwpfmChannel(params)
    times = []
    for k in range(60):
        times += [(k * 0.1 + t, u) for t, u in ch.advance(e, 0.1)]
    on, off = _steady_pulse(times)
    assert on == pytest.approx(params.on_time_s(e), abs=1e-9)
    assert off == pytest.approx(params.off_time_s(e), abs=1e-9)
    assert params.dead_zone == pytest.approx(params.u_on / params.km)


def test_dead_zone_and_saturation() -> None:
    """Below U_on/K_m the modulator never fires; above 1 + U_off/K_m it stays on."""
    p = PwpfmParams()
    ch = PwpfmChannel(p)
    assert all(ch.advance(0.999 * p.dead_zone, 0.1) == [] for _ in range(300))
    ch = PwpfmChannel(p)
    ev = [e for _ in range(50) for e in ch.advance(1.0 + 1.01 * p.u_off / p.km, 0.1)]
    assert [u for _, u in ev] == [1] and ch.u == 1


@pytest.mark.parametrize("e", [0.3, 0.5, 0.8])
def test_thruster_on_times_match_the_closed_form_within_1ms(e: float) -> None:
    """The flight chain (PD → PWPFM → allocation → per-sub-step on-times on the 1 ms valve
    grid): a constant +X demand E fires pulses whose on-time on the full-duty thruster (RCT 1
    of block 1), summed over the sub-steps of a pulse, and whose gaps match the closed-form
    T_on and T_off within 1 ms."""
    p = PwpfmParams()
    alloc = ThrusterAllocator(SPECS)
    ctl = AttitudeController(alloc, p, 10, 10 * MS)
    assert dict(alloc.table[(1, 0, 0)])[1] == pytest.approx(1.0)
    on_ns = []
    for _ in range(60):
        cmd = ctl.command((0.0,) * 3, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3, (e, 0.0, 0.0))
        for step in cmd.schedule:
            on_ns.append(dict(step).get(1, 0))
    # T_off ≥ 27 ms here, so pulses are runs of sub-steps with on-time.
    pulses, cur = [], 0
    for on in on_ns:
        if on:
            cur += on
        elif cur:
            pulses.append(cur)
            cur = 0
    assert len(pulses) > 4
    t_on, t_off = p.on_time_s(e), p.off_time_s(e)
    for w in pulses[2:]:
        assert abs(w * 1e-9 - t_on) <= 1e-3, (w, t_on)
    # Off-times from the quantised switching instants (pulse starts sit on the 1 ms grid too).
    times = []
    ch = PwpfmChannel(p)
    for k in range(60):
        times += [(k * 0.1 + round(t * 1e3) * 1e-3, u) for t, u in ch.advance(e, 0.1)]
    on_q, off_q = _steady_pulse(times)
    assert abs(on_q - t_on) <= 1e-3 and abs(off_q - t_off) <= 1e-3


def test_off_modulation_keeps_the_torque_and_pushes_with_all_four() -> None:
    """Off-modulation table: zero demand fires all four block thrusters (a pure +Z push, no
    torque); every demand gives the same torque as minimum-propellant allocation with the
    largest duty at 1."""
    bank = ThrusterBank(SPECS)
    for block in (1, 2):
        alloc = ThrusterAllocator(SPECS)
        alloc.set_block(block)
        assert dict(alloc.table_off[(0, 0, 0)]) == {j: 1.0 for j in alloc.members}
        for key, duties in alloc.table_off.items():
            f_off = [0.0] * 16
            f_min = [0.0] * 16
            for j, d in duties:
                f_off[j] = d
            for j, d in alloc.table[key]:
                f_min[j] = d
            _, t_off, _ = bank.force_torque(f_off)
            _, t_min, _ = bank.force_torque(f_min)
            assert max(abs(a - b) for a, b in zip(t_off, t_min)) < 1e-12
            assert max(d for _, d in duties) == pytest.approx(1.0)


def test_command_carries_main_engine_and_held_thrusters() -> None:
    """main_engine_on and held-on (Δv) thrusters are part of the cycle's command; an idle
    command has the engine off."""
    alloc = ThrusterAllocator(SPECS)
    ctl = AttitudeController(alloc, PwpfmParams(), 10, 10 * MS)
    cmd = ctl.command((0.0,) * 3, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3, off_mod=True,
                      always_on=(8, 12), main_engine_on=True)
    assert cmd.main_engine_on and all(dict(s)[8] == 10 * MS == dict(s)[12] for s in cmd.schedule)
    assert cmd.on_time_ns[8] == 100 * MS and cmd.on_mask == 0x110F
    assert ThrusterCommand.off(10, 10 * MS).main_engine_on is False


def test_declared_failure_hands_over_to_the_redundant_block() -> None:
    """RCT 2 (block 1, active) declared failed: THRUSTER_DECLARED then BLOCK_SWITCH to block 2;
    the next 2 min of Sun pointing command only block-2 thrusters; block 1 cannot be selected
    until the declaration is cleared. A failure in the standby block does not switch; with both
    blocks holding a declared failure nothing switches. Bad index: 0x0502."""
    sc = Spacecraft("lunar-orbit", seed=31)
    sc.inject_fault("rate_spike", axis="z", delta_dps=0.2)   # drift to the deadband edge
    sc.declare_thruster_failed(2, True)
    assert sc.step_fsw() == [("THRUSTER_DECLARED", {"index": 2, "failed": True,
                                                    "autonomous": False, "reason": "GROUND"}),
                             ("BLOCK_SWITCH", {"to_block": 2})]
    mask = 0
    for _ in range(1200):
        sc.advance(S // 10)
        mask |= sc.telemetry()["thr_on_mask"]
        assert sc.truth()["sun_angle_deg"] < 15.0
    assert mask and mask & ~0xF0 == 0 and sc.telemetry()["thr_active_block"] == 2
    with pytest.raises(CommandRejected) as exc:
        sc.select_thruster_block(1)
    assert exc.value.code == 0x0501 and "declared" in exc.value.message
    sc.declare_thruster_failed(2, False)
    sc.select_thruster_block(1)
    assert sc.step_fsw() == [("THRUSTER_DECLARED", {"index": 2, "failed": False,
                                                    "autonomous": False, "reason": "GROUND"}),
                             ("BLOCK_SWITCH", {"to_block": 1})]
    sc.declare_thruster_failed(6, True)           # standby block
    sc.declare_thruster_failed(0, True)           # active block, but block 2 is not healthy
    assert [n for n, _ in sc.step_fsw()] == ["THRUSTER_DECLARED", "THRUSTER_DECLARED"]
    assert sc.telemetry()["thr_active_block"] == 1
    with pytest.raises(CommandRejected) as exc:
        sc.declare_thruster_failed(16, True)
    assert exc.value.code == 0x0502


def _cmd(steps: list[tuple[tuple[int, int], ...]]) -> ThrusterCommand:
    on = [0] * 16
    mask = 0
    for st in steps:
        for j, t in st:
            on[j] += t
            mask |= 1 << j
    return ThrusterCommand(10 * MS, steps, on, mask)


def test_firing_stats_count_valve_openings_and_roll_over_per_orbit() -> None:
    """A firing is a run of consecutive sub-steps with on-time (a pulse held across a cycle
    boundary counts once); the orbit rolls over after 360° of swept anomaly, moving the
    counts to the last-orbit fields."""
    fs = FiringStats()
    a = ((3, 10 * MS),)
    fs.add(_cmd([a, a, (), ((3, 4 * MS), (5, 2 * MS))] + [()] * 5 + [a]), 0.01, math.pi)
    assert fs.firings == 4 and fs.orbits_completed == 0      # RCT 3 three times, RCT 5 once
    fs.add(_cmd([a] + [()] * 9), 0.02, math.pi * 0.999)     # continues the last pulse
    assert fs.firings == 4 and fs.propellant_kg == pytest.approx(0.03)
    fs.add(_cmd([()] * 10), 0.0, 0.002 * math.pi)
    assert fs.orbits_completed == 1 and fs.last_firings == 4 and fs.firings == 0
    assert fs.last_propellant_kg == pytest.approx(0.03) and fs.propellant_kg == 0.0


def test_normal_mode_firings_match_the_truth_valve_openings() -> None:
    """10 min of Sun pointing after a 0.1 deg/s disturbance (so the drift reaches the deadband
    edges): firings_orbit equals the number of truth valve openings (rising edges of thr_on
    per physics step, failure-free), prop_orbit_kg equals the book-keeping propellant drop,
    and the limit cycle keeps the pulses few (fewer than one per 10 s per block thruster)."""
    sc = Spacecraft("lunar-orbit", seed=32)
    sc.inject_fault("rate_spike", axis="y", delta_dps=0.1)
    f0, p0 = sc.telemetry()["firings_orbit"], sc.telemetry()["fuel_kg"]
    per = sc.fsw_period_ns // sc.physics_period_ns
    prev = [False] * 16
    edges = 0
    for _ in range(6000):
        sc.step_fsw()
        for _ in range(per):
            sc.step_physics()
            on = sc.truth()["thr_on"]
            edges += sum(1 for a, b in zip(prev, on) if b and not a)
            prev = on
    tm = sc.telemetry()
    assert tm["firings_orbit"] - f0 == edges and edges > 0
    assert tm["prop_orbit_kg"] == pytest.approx(p0 - tm["fuel_kg"], rel=1e-9)
    assert edges < 600 / 10 * 4
