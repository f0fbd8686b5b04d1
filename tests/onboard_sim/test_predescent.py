"""Pre-descent sequence onboard: braking table and CRC, facade preconditions and step reporting,
LLRF checkout and monitoring, thrust management (:mod:`onboard_sim.fsw.predescent`,
:mod:`onboard_sim.fsw.descent`)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from groundops import braking as gb
from onboard_sim.actuators import lander_rct_layout
from onboard_sim.errors import CommandRejected, InvalidFaultParameter
from onboard_sim.fsw.descent import DescentPhase, ThrustManager
from onboard_sim.fsw.predescent import (
    BrakingTable,
    LlrfConfig,
    LlrfManager,
    PredescentStep,
    braking_table_crc32,
    braking_thrust_dir_I,
    pack_braking_table,
)
from onboard_sim.rangefinders import STATUS_BIT_FAULT, STATUS_OK, RangeReading
from onboard_sim.spacecraft import Spacecraft
from onboard_sim.terrain import onboard_terrain_model

ROWS = [(0, 0.0, -3.0, 460.0), (1, 120.5, 4.25, 512.0), (2, 300.0, 18.0, 636.0),
        (3, 500.0, 31.5, 790.0)]


def _brows():
    return [gb.BrakingRow(i, t, p, f) for i, t, p, f in ROWS]


def test_packed_table_and_crc_are_the_grounds():
    assert pack_braking_table(ROWS) == gb.pack_table(_brows())
    assert braking_table_crc32(ROWS) == gb.table_crc32(_brows())
    assert len(pack_braking_table(ROWS)) == 2 + 14 * len(ROWS)


def test_commit_checks_size_gaps_order_limits_and_crc():
    tab = BrakingTable((460.0, 804.0))
    for r in ROWS:
        tab.load_row(*r)
    crc = braking_table_crc32(ROWS)
    with pytest.raises(CommandRejected, match="CRC-32 mismatch") as e:
        tab.commit(4, crc ^ 1, 1000.0)
    assert e.value.code == 0x0502
    with pytest.raises(CommandRejected, match="lie beyond"):
        tab.commit(3, crc, 1000.0)
    with pytest.raises(CommandRejected, match="2..64"):
        tab.commit(65, crc, 1000.0)
    with pytest.raises(CommandRejected, match="gaps"):
        tab.commit(5, crc, 1000.0)
    prof = tab.commit(4, crc, 1000.0)
    assert prof.duration_s == 500.0 and prof.pdi_t_s == 1000.0
    # linear in time between rows, held outside
    p, f = prof.at(60.25)
    assert math.isclose(math.degrees(p), -3.0 + 0.5 * 7.25, rel_tol=1e-6)
    assert math.isclose(f, 460.0 + 0.5 * 52.0, rel_tol=1e-6)
    assert prof.at(-5.0)[1] == 460.0 and prof.at(900.0)[1] == 790.0
    bad = BrakingTable((460.0, 700.0))
    for r in ROWS:
        bad.load_row(*r)
    with pytest.raises(CommandRejected, match="outside what the vehicle gives"):
        bad.commit(4, crc, 1000.0)
    back = BrakingTable((460.0, 804.0))
    for r in [(0, 0.0, 0.0, 460.0), (1, 10.0, 0.0, 460.0), (2, 10.0, 0.0, 460.0)]:
        back.load_row(*r)
    with pytest.raises(CommandRejected, match="increase"):
        back.commit(3, braking_table_crc32([(0, 0.0, 0.0, 460.0), (1, 10.0, 0.0, 460.0),
                                            (2, 10.0, 0.0, 460.0)]), 1000.0)
    with pytest.raises(CommandRejected):
        tab.load_row(64, 1.0, 0.0, 500.0)


def test_pitch_frame_is_the_planners():
    r = np.array([1.70e6, 3.0e5, -2.0e5])
    v = np.array([-200.0, 1500.0, 700.0])
    for pitch in (-0.05, 0.0, 0.3, 1.2):
        a = braking_thrust_dir_I(tuple(r), tuple(v), pitch)
        b = gb.thrust_dir_I(r, v, pitch)
        assert np.allclose(a, b, atol=1e-12)


@pytest.fixture()
def sc():
    s = Spacecraft("descent-orbit", seed=2)
    s.step_fsw()
    return s


def _events(sc, cycles=1):
    out = []
    for _ in range(cycles):
        out += sc.advance(sc.fsw_period_ns)
    return out


def test_facade_refuses_out_of_order_steps_and_reports_done_ones(sc):
    with pytest.raises(CommandRejected) as e:
        sc.request_mode("DESCENT")
    assert e.value.code == 0x0502
    with pytest.raises(CommandRejected) as e:
        sc.arm_descent()
    assert e.value.code == 0x0501 and "OD_LOADED" in e.value.message
    with pytest.raises(CommandRejected) as e:
        sc.enter_descent()
    assert e.value.code == 0x0501 and "DESCENT_ARM" in e.value.message
    with pytest.raises(CommandRejected) as e:
        sc.orient_burn_start()
    assert e.value.code == 0x0501
    with pytest.raises(CommandRejected) as e:
        sc.load_terrain_model(0, 0)
    assert e.value.code == 0x0501 and "landing target" in e.value.message
    with pytest.raises(CommandRejected) as e:
        sc.load_terrain_model(99, 0)
    assert e.value.code == 0x0502
    with pytest.raises(CommandRejected) as e:
        sc.llrf_checkout(1)
    assert e.value.code == 0x0501
    tr = sc.truth()
    sc.load_od_state(tr["r_BM_I_m"], tr["v_BM_I_mps"], sc.epoch_ns + sc.fsw.t_ns)
    sc.set_ssu_updates(False)
    sc.set_landing_target(-31.1421, 42.3122, -2400.0)
    with pytest.raises(CommandRejected, match="CRC-32 mismatch"):
        sc.load_terrain_model(1, 12345)
    sc.load_terrain_model(1, onboard_terrain_model(1).crc32())
    for r in ROWS:
        sc.load_braking_row(*r)
    pdi = sc.epoch_ns + 3_000 * 10 ** 9
    with pytest.raises(CommandRejected):
        sc.commit_braking_profile(4, braking_table_crc32(ROWS) ^ 0xFF, pdi)
    with pytest.raises(CommandRejected, match="past"):
        sc.commit_braking_profile(4, braking_table_crc32(ROWS), sc.epoch_ns)
    sc.commit_braking_profile(4, braking_table_crc32(ROWS), pdi)
    sc.llrf_power(1, True)
    ev = _events(sc)
    steps = [a["step"] for n, a in ev if n == "PREDESCENT_STEP"]
    assert steps == [0, 1, 4, 5, 2, 6]
    prof = [a for n, a in ev if n == "BRAKING_PROFILE"]
    assert prof == [{"rows": 4, "crc_ok": False}, {"rows": 4, "crc_ok": True}]
    assert ("DESCENT_PHASE", {"phase": "PRE_DESCENT"}) in ev
    tm = sc.telemetry()
    assert tm["predescent_steps"] == sum(1 << s for s in (0, 1, 2, 4, 5, 6))
    assert tm["descent_phase"] == "PRE_DESCENT" and tm["gnc_mode"] == "NORMAL"
    with pytest.raises(CommandRejected) as e:
        sc.arm_descent()
    assert "BURN_ATTITUDE" in e.value.message and "LLRF_CHECKOUT" in e.value.message
    assert sc.vehicle.truth()["llrf_powered"] == [True, False]


def test_llrf_faults_through_sim_control(sc):
    with pytest.raises(InvalidFaultParameter):
        sc.inject_fault("llrf_failed", index=3)
    with pytest.raises(InvalidFaultParameter):
        sc.inject_fault("slrf_failed", index=0)
    sc.inject_fault("llrf_failed", index=2)
    sc.inject_fault("slrf_failed", index=4, enabled=True)
    assert sc.active_faults() == {"llrf_failed": [2], "slrf_failed": [4]}
    assert sorted(sc.truth()["rangefinders_failed"]) == ["LLRF2", "SLRF4"]
    sc.inject_fault("clear")
    assert sc.active_faults() == {} and sc.truth()["rangefinders_failed"] == []
    # the faults the unit's BIT misses
    with pytest.raises(InvalidFaultParameter, match="bias_m"):
        sc.inject_fault("llrf_bias", index=1)
    with pytest.raises(InvalidFaultParameter, match="index"):
        sc.inject_fault("llrf_silent", index=0)
    sc.inject_fault("llrf_silent", index=1)
    sc.inject_fault("llrf_bias", index=2, bias_m=500.0)
    assert sc.active_faults() == {"llrf_silent": [1], "llrf_bias": [2]}
    tr = sc.truth()
    assert tr["llrf_silent"] == [1] and tr["llrf_bias_m"] == [0.0, 500.0]
    sc.inject_fault("llrf_bias", index=2, bias_m=0.0)
    sc.inject_fault("llrf_silent", index=1, enabled=False)
    assert sc.active_faults() == {}


def _reading(t, rng, status=STATUS_OK):
    return RangeReading(rng, rng is not None, t, status)


def _feed(m, seconds, ranges, predict, monitoring, status=(STATUS_OK, STATUS_OK)):
    """One sample a second of both units over ``seconds`` (``ranges``: (r1, r2), m or None)."""
    for k in seconds:
        t = k * 1_000_000_000
        m.process(t, (_reading(t, ranges[0], status[0]), _reading(t, ranges[1], status[1])),
                  predict, monitoring)


def test_checkout_out_of_range_says_not_ranged_and_a_failed_unit_flags_its_bit():
    """Before PDI nothing is in reach: the checkout reports the BIT and ``ranged`` false, never
    a measured check. A unit failed before its checkout (``llrf_failed``: BIT fault in its
    status word) is unhealthy, though no return was expected of either unit."""
    m = LlrfManager()
    for i in (1, 2):
        m.power(i, True)
        m.start_checkout(i, 0)
    _feed(m, range(12), (None, None), lambda i: None, False,
          status=(STATUS_BIT_FAULT, STATUS_OK))
    co = {a["index"]: a for n, a in m.events if n == "LLRF_CHECKOUT"}
    assert co[1]["healthy"] is False and co[1]["bit_ok"] is False
    assert co[1]["ranged"] is False and math.isnan(co[1]["residual_m"])
    assert co[2]["healthy"] is True and co[2]["bit_ok"] is True
    assert co[2]["ranged"] is False and math.isnan(co[2]["residual_m"])
    assert [a for n, a in m.events if n == "LLRF_BIT_FAULT"] == [
        {"index": 1, "status": STATUS_BIT_FAULT}]
    assert m.units[1].healthy is False and m.units[2].healthy is True
    # a checkout in reach does range: ranged, with the median residual
    m.start_checkout(2, 20_000_000_000)
    _feed(m, range(20, 32), (None, 8_004.0), lambda i: 8_000.0, False)
    co = [a for n, a in m.events if n == "LLRF_CHECKOUT"][-1]
    assert co == {"index": 2, "healthy": True, "bit_ok": True, "ranged": True,
                  "residual_m": 4.0}


def test_range_check_in_braking_flags_a_biased_or_silent_unit():
    """The PSPO range check on the first returns in reach (Braking), on both powered units:
    a unit within the tolerance passes (residual reported), a unit biased beyond it or giving
    no return is marked unhealthy; the active one also raises LLRF_INVALID. Nothing happens
    before monitoring or while no return is predicted, and each unit is checked once."""
    tol = LlrfConfig().checkout_tol_m
    n = LlrfConfig().range_check_returns
    m = LlrfManager()
    for i in (1, 2):
        m.power(i, True)
    m.select(1)
    m.events = []
    _feed(m, range(0, 10), (None, None), lambda i: 9_000.0, False)    # not in Descent
    _feed(m, range(10, 20), (None, None), lambda i: None, True)       # out of reach
    # at the edge of the range (predicted beyond 0.95 × 16 km): no miss counted
    _feed(m, range(20, 25), (None, None), lambda i: 15_500.0, True)
    assert m.events == [] and not m.units[1].range_checked
    # the first returns count, wherever the terrain model is within the range
    _feed(m, range(25, 27), (15_503.0, 15_500.0 + tol + 50.0), lambda i: 15_500.0, True)
    _feed(m, range(27, 25 + n), (9_003.0, 9_000.0 + tol + 50.0), lambda i: 9_000.0, True)
    rc = {a["index"]: a for nm, a in m.events if nm == "LLRF_RANGE_CHECK"}
    assert rc[1] == {"index": 1, "healthy": True, "residual_m": 3.0, "returns": n,
                     "missed": 0}
    assert rc[2]["healthy"] is False and rc[2]["residual_m"] == tol + 50.0
    assert m.units[1].healthy is not False and m.units[2].healthy is False
    assert m.units[1].residual_m == 3.0 and m.units[2].residual_m == tol + 50.0
    assert not [e for e in m.events if e[0] == "LLRF_INVALID"]     # the standby one
    m.events = []
    _feed(m, range(30, 40), (9_500.0, 9_500.0), lambda i: 9_000.0, True)
    assert [e for e in m.events if e[0] == "LLRF_RANGE_CHECK"] == []   # checked once
    # the active unit biased: LLRF_INVALID, the path the ground's llrf_switch acts on
    m2 = LlrfManager()
    m2.power(1, True)
    m2.select(1)
    _feed(m2, range(n), (9_600.0, None), lambda i: 9_000.0, True)
    assert ("LLRF_INVALID", {"index": 1}) in m2.events and m2.units[1].healthy is False
    # a silent standby unit (no return, BIT clean): unhealthy after n missed returns
    m3 = LlrfManager()
    for i in (1, 2):
        m3.power(i, True)
    m3.select(1)
    _feed(m3, range(n), (9_001.0, None), lambda i: 9_000.0, True)
    rc = [a for nm, a in m3.events if nm == "LLRF_RANGE_CHECK" and a["index"] == 2]
    assert rc and rc[0]["healthy"] is False and rc[0]["missed"] == n
    assert math.isnan(rc[0]["residual_m"]) and m3.units[2].healthy is False
    # power-cycled, a unit is range-checked afresh
    m3.power(2, False)
    m3.power(2, True)
    m3.events = []
    _feed(m3, range(10, 10 + n), (9_001.0, 8_999.0), lambda i: 9_000.0, True)
    assert [a["healthy"] for nm, a in m3.events if nm == "LLRF_RANGE_CHECK"] == [True]


def test_bit_fault_in_flight_invalidates_the_active_unit_at_once():
    m = LlrfManager()
    for i in (1, 2):
        m.power(i, True)
    m.select(1)
    m.events = []
    _feed(m, range(2), (None, 9_000.0), lambda i: None, True, status=(STATUS_BIT_FAULT, 0))
    assert m.events[:2] == [("LLRF_BIT_FAULT", {"index": 1, "status": STATUS_BIT_FAULT}),
                            ("LLRF_INVALID", {"index": 1})]
    assert [e[0] for e in m.events].count("LLRF_INVALID") == 1
    assert m.units[1].healthy is False and m.units[1].bit_ok is False


def test_llrf_checkout_and_monitoring():
    m = LlrfManager()
    with pytest.raises(CommandRejected):
        m.start_checkout(1, 0)
    m.power(1, True)
    m.power(2, True)
    m.start_checkout(1, 0)
    m.start_checkout(2, 0)
    for k in range(12):
        t = k * 1_000_000_000
        # unit 1 agrees with the prediction (3 m), unit 2 is silent where a return is expected
        m.process(t, (_reading(t, 8_003.0), _reading(t, None)), lambda i: 8_000.0, False)
    res = {a["index"]: a for n, a in m.events if n == "LLRF_CHECKOUT"}
    assert res[1]["healthy"] is True and math.isclose(res[1]["residual_m"], 3.0)
    assert res[2]["healthy"] is False
    # out of range: no return expected, none given: healthy, residual unknown
    m2 = LlrfManager()
    m2.power(1, True)
    m2.start_checkout(1, 0)
    for k in range(12):
        t = k * 1_000_000_000
        m2.process(t, (_reading(t, None), RangeReading(None, False, None)), lambda i: None, False)
    (n, a), = m2.events
    assert a["healthy"] is True and math.isnan(a["residual_m"])
    # monitoring: the active unit silent where the terrain model predicts a return
    m.events = []
    m.select(1)
    got = []
    for k in range(12, 20):
        t = k * 1_000_000_000
        got.append(m.process(t, (_reading(t, None), _reading(t, 9_000.0)),
                             lambda i: 9_000.0, True))
    assert got == [None] * 8
    assert [e for e in m.events if e[0] == "LLRF_INVALID"] == [("LLRF_INVALID", {"index": 1})]
    assert m.units[1].healthy is False
    m.select(2)
    t = 21 * 1_000_000_000
    assert m.process(t, (_reading(t, None), _reading(t, 9_001.0)), lambda i: 9_000.0,
                     True) == (2, 9_001.0)


def test_thrust_manager_gives_the_demanded_axial_thrust():
    specs = lander_rct_layout()
    tm = ThrustManager(specs, 460.0, 0.94, 10)
    inner = tuple(j for j in range(8, 16))
    pairs = [(j, specs[j].partner) for j in inner if j < specs[j].partner]
    active, passive = (0, 1, 2, 3), (4, 5, 6, 7)
    cap = tm.rct_range_n(inner, active, passive)
    assert 340.0 < cap < 346.0                       # 176 + 0.94·86.7 + 86.7
    for demand in (0.0, 30.0, 176.0, 200.0, 300.0, cap):
        total = 0.0
        for _ in range(100):
            off, held, pulses = tm.allocate(demand, pairs, active, passive)
            f = sum(22.0 * specs[j].direction_B[2] for j in held)
            f += sum(22.0 * specs[j].direction_B[2] * k / 10 for j, _, k in pulses)
            f += 0.94 * sum(22.0 * specs[j].direction_B[2] for j in active) if off else 0.0
            total += f
        assert math.isclose(total / 100, demand, abs_tol=0.6), demand
    # main-engine pulses: the sigma-delta mean equals the excess over the RCTs
    n_on = sum(tm.me_pulse(115.0) for _ in range(400))
    assert math.isclose(n_on / 400, 115.0 / 460.0, abs_tol=0.003)


def test_descent_phase_names_are_the_dictionarys():
    import groundops.dictionary as gd

    enum = gd.load().enumerations["descent_phase"]
    assert [p.value for p in DescentPhase] == list(enum)
    assert PredescentStep.DESCENT == 10
