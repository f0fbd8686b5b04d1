"""Braking-profile generator: optimiser, open-loop fly-out, paper figures, physics bounds, table.

One nominal profile (default PDI: perilune of 12.6 × 100 km at 450 kg, default Approach entry) is
solved once per module and flown once; the other tests read it.
"""

from __future__ import annotations

import json
import math
import struct

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from groundops import braking as b
from onboard_sim.environment import MU_MOON_M3_S2, R_MOON_M

G0 = 9.80665


def crc32_reference(data: bytes) -> int:
    """CRC-32/ISO-HDLC written out bit by bit (reflected poly 0xEDB88320, init/xorout ~0)."""
    crc = 0xFFFFFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xEDB88320 if crc & 1 else crc >> 1
    return crc ^ 0xFFFFFFFF


@pytest.fixture(scope="module")
def prof() -> b.BrakingProfile:
    return b.plan_braking()


@pytest.fixture(scope="module")
def sim(prof: b.BrakingProfile) -> b.BrakingSimulation:
    return b.simulate(prof)


# --- initial state ----------------------------------------------------------------------------


def test_nominal_pdi_is_the_perilune_of_the_descent_orbit():
    pdi = b.PdiState.from_orbit()
    # gnc_reference.md §6: v_p = 1694.1 m/s at 12.6 km for 12.6 × 100 km (R 1737.4 km).
    assert pdi.speed_mps == pytest.approx(1694.1, abs=0.05)
    assert pdi.alt_m == pytest.approx(12_600.0, abs=1e-6)
    x0 = pdi.polar()
    assert x0[2] == pytest.approx(0.0, abs=1e-9) and x0[4] == 450.0


def test_pdi_from_od_ten_minutes_before_perilune():
    # The paper's OD epoch is 10 min before perilune: carry an OD state back 600 s by numerical
    # two-body integration, then from_od must land on the same perilune and time.
    nom = b.PdiState.from_orbit(t_ns=0)
    y0 = np.r_[nom.r_I_m, nom.v_I_mps]
    back = solve_ivp(lambda t, y: np.r_[y[3:], -MU_MOON_M3_S2 * y[:3] / np.linalg.norm(y[:3]) ** 3],
                     (0.0, -600.0), y0, method="DOP853", rtol=1e-12, atol=1e-6)
    t_od = 1_800_000_000_000_000_000
    od = {"t_ns": t_od, "r_I_m": back.y[:3, -1], "v_I_mps": back.y[3:, -1]}
    pdi = b.PdiState.from_od(od, mass_kg=440.0)
    assert np.linalg.norm(np.subtract(pdi.r_I_m, nom.r_I_m)) < 1e-3        # m
    assert np.linalg.norm(np.subtract(pdi.v_I_mps, nom.v_I_mps)) < 1e-6    # m/s
    assert abs(pdi.t_ns - (t_od + 600_000_000_000)) < 1_000                # 1 µs
    assert pdi.mass_kg == 440.0
    here = b.PdiState.from_od(od, ignite="epoch")
    assert here.t_ns == t_od and here.r_I_m == tuple(float(v) for v in od["r_I_m"])


def test_pdi_from_near_circular_od_asks_for_epoch_ignition():
    r = (R_MOON_M + 100e3, 0.0, 0.0)
    v = (0.0, math.sqrt(MU_MOON_M3_S2 / r[0]), 0.0)
    with pytest.raises(b.BrakingError, match="ignite='epoch'"):
        b.PdiState.from_od({"t_ns": 0, "r_I_m": r, "v_I_mps": v})


# --- optimiser and fly-out --------------------------------------------------------------------


def test_optimiser_converges(prof):
    assert prof.solver.success, prof.solver.message
    assert prof.solver.max_defect < 1e-8
    assert len(prof.rows) == prof.solver.n_nodes == 32
    # Terminal conditions met by the collocation solution itself.
    e = prof.entry
    assert prof.final.alt_m == pytest.approx(e.alt_m, abs=0.01)
    assert prof.final.v_h_mps == pytest.approx(e.v_h_mps, abs=1e-3)
    assert prof.final.v_r_mps == pytest.approx(e.v_r_mps, abs=1e-3)
    assert e.t_min_s < prof.duration_s < e.t_max_s   # free final time, not stuck on a bound


def test_open_loop_flyout_reaches_the_approach_entry(prof, sim):
    # The table is flown open loop in 3-D Cartesian (independent of the polar transcription),
    # with binary32 table values. Residual = Hermite-Simpson discretisation error + rounding:
    # tolerances 5 m, 0.05 m/s, 0.01 kg (measured ~0.01 m, ~1e-4 m/s).
    f, e = sim.final, prof.entry
    assert f.t_s == prof.duration_s
    assert f.alt_m == pytest.approx(e.alt_m, abs=5.0)
    assert f.v_r_mps == pytest.approx(e.v_r_mps, abs=0.05)
    assert f.v_h_mps == pytest.approx(e.v_h_mps, abs=0.05)
    assert f.downrange_m == pytest.approx(prof.downrange_m, abs=5.0)
    assert f.mass_kg == pytest.approx(prof.final.mass_kg, abs=0.01)
    pos_err = np.linalg.norm(np.subtract(f.r_I_m, prof.final.r_I_m))
    vel_err = np.linalg.norm(np.subtract(f.v_I_mps, prof.final.v_I_mps))
    assert pos_err < 10.0 and vel_err < 0.05
    # ... and along the way, at every row.
    for node in prof.nodes:
        s = sim.state_at(node.t_s)
        assert s.alt_m == pytest.approx(node.alt_m, abs=5.0)
        assert s.v_h_mps == pytest.approx(node.v_h_mps, abs=0.05)


def test_nominal_braking_reproduces_the_paper(prof, sim):
    # Paper: Braking over 500 s covering 650 km. Issue 4 tolerance: 500 s ± 15 %; downrange
    # ± 20 % (the default entry leaves downrange free; the fixed case is tested below).
    assert 425.0 <= prof.duration_s <= 575.0
    assert 520e3 <= sim.final.downrange_m <= 780e3
    # Descends from 12.6 km to the Approach entry, never below it, never above 13 km.
    alts = [n.alt_m for n in prof.nodes]
    assert max(alts) < 13_000.0 and min(alts) == pytest.approx(prof.entry.alt_m, abs=0.01)


def test_inertial_speed_roughly_halved(prof, sim):
    # Paper: "reduced by approx. half". Band 0.35–0.65: at most 636 N from 450 kg for ≈ 500 s the
    # Tsiolkovsky Δv is ≈ 800 m/s, so the ratio cannot fall below ≈ 0.53 in that time; 0.65
    # still removes > 1/3 of the speed. The closed-form floor is checked as well.
    v0 = prof.pdi.speed_mps
    ratio = sim.final.speed_mps / v0
    assert 0.35 <= ratio <= 0.65
    veh = prof.vehicle
    mdot_max = veh.main_mdot_kg_s + veh.rct_block_mdot_kg_s
    m_end = prof.pdi.mass_kg - mdot_max * prof.duration_s
    dv_cap = veh.main_isp_s * G0 * math.log(prof.pdi.mass_kg / m_end)
    assert ratio >= 1.0 - dv_cap / v0


def test_thrust_and_pitch_within_limits_at_every_node(prof):
    veh = prof.vehicle
    assert (veh.t_min_n, veh.t_max_n) == (460.0, 636.0)
    for row in prof.rows:
        assert veh.t_min_n <= row.thrust_n <= veh.t_max_n
        assert -90.0 <= row.pitch_deg <= 90.0
        assert 0.0 <= veh.rct_duty(row.thrust_n) <= 1.0
    # Fuel-optimal structure: main engine alone early, all inner RCTs on at the end.
    assert prof.rows[0].thrust_n == pytest.approx(veh.t_min_n, abs=1.0)
    assert prof.rows[-1].thrust_n == pytest.approx(veh.t_max_n, abs=1.0)


def test_propellant_consistent_with_tsiolkovsky(prof, sim):
    m0, mf = prof.pdi.mass_kg, sim.final.mass_kg
    assert prof.propellant_kg == pytest.approx(m0 - mf, abs=0.01)
    # Sensed Δv ∫T/m dt against the rocket equation: the effective Isp T/(ṁ g0) lies between
    # the all-on mix (307.7 s) and the main engine alone (315 s).
    isp_lo, isp_hi = prof.vehicle.isp_range_s()
    assert isp_lo == pytest.approx(307.7, abs=0.05)
    log_ratio = math.log(m0 / mf)
    assert isp_lo * G0 * log_ratio <= sim.dv_thrust_mps <= isp_hi * G0 * log_ratio
    # Closed-form floor: while descending (v_r <= 0) gravity never slows the vehicle
    # (g·v̂ = −μ v_r / (r² |v|) >= 0), so d|v|/dt >= −T/m and the speed drop is at most the
    # sensed Δv; the excess is the gravity/steering loss.
    ts = np.linspace(0.0, prof.duration_s, 400)
    y = sim.sol.sol(ts)
    v_r = np.einsum("ik,ik->k", y[0:3], y[3:6]) / np.linalg.norm(y[0:3], axis=0)
    assert np.all(v_r[1:] <= 1e-6)
    speed_drop = prof.pdi.speed_mps - sim.final.speed_mps
    assert sim.dv_thrust_mps > speed_drop
    m_floor = m0 * (1.0 - math.exp(-speed_drop / (isp_hi * G0)))
    assert prof.propellant_kg >= m_floor
    # Losses are real but modest for a shallow braking burn (measured ≈ 48 m/s).
    assert 0.0 < sim.dv_thrust_mps - speed_drop < 150.0


def test_fixed_downrange_entry_hits_650_km():
    # The paper's 650 km imposed; v_h 1000 m/s is reachable there at 450 kg.
    entry = b.ApproachEntry(downrange_m=650e3, v_h_mps=1000.0)
    p = b.plan_braking(entry=entry, n_nodes=24, coarse_nodes=12)
    s = b.simulate(p)
    assert p.downrange_m == pytest.approx(650e3, abs=1.0)
    assert s.final.downrange_m == pytest.approx(650e3, abs=50.0)
    assert s.final.alt_m == pytest.approx(entry.alt_m, abs=5.0)
    assert s.final.v_h_mps == pytest.approx(1000.0, abs=0.05)
    assert 425.0 <= p.duration_s <= 575.0


def test_unreachable_entry_is_refused_with_advice():
    # 1094 m/s of braking in at most 400 s needs more than the ≈ 626 m/s of Δv available.
    entry = b.ApproachEntry(v_h_mps=600.0, t_max_s=400.0)
    with pytest.raises(b.BrakingError, match="raise entry.v_h_mps"):
        b.plan_braking(entry=entry, n_nodes=12, coarse_nodes=0, max_iter=60)


# --- uplink table -----------------------------------------------------------------------------


def test_uplink_rows_are_the_telecommand_arguments(prof):
    rows = prof.to_uplink_rows()
    assert [set(r) for r in rows] == [{"index", "t_s", "pitch_deg", "thrust_n"}] * len(rows)
    assert [r["index"] for r in rows] == list(range(len(rows)))
    assert rows[0]["t_s"] == 0.0
    assert all(b_["t_s"] > a["t_s"] for a, b_ in zip(rows, rows[1:]))
    # Already binary32: what a f32 telecommand field carries is bit-identical.
    for r in rows:
        for k in ("t_s", "pitch_deg", "thrust_n"):
            assert float(np.float32(r[k])) == r[k]


def test_checksum_round_trip_and_layout(prof):
    raw = prof.pack()
    n = len(prof.rows)
    assert len(raw) == 2 + 14 * n
    assert struct.unpack_from(">H", raw, 0) == (n,)
    r1 = prof.rows[1]
    assert struct.unpack_from(">Hfff", raw, 2 + 14) == (1, r1.t_s, r1.pitch_deg, r1.thrust_n)
    # CRC-32/ISO-HDLC: check value, independent bitwise implementation, round trip.
    assert crc32_reference(b"123456789") == 0xCBF43926
    assert prof.crc32 == crc32_reference(raw) == b.table_crc32(prof.to_uplink_rows())
    back = b.unpack_table(raw)
    assert back == list(prof.rows)
    assert b.table_crc32(back) == prof.crc32
    assert prof.to_commit_args() == {"n_rows": n, "crc32": prof.crc32}
    # One ulp of thrust in one row changes the checksum.
    rows = prof.to_uplink_rows()
    rows[5]["thrust_n"] = float(np.nextafter(np.float32(rows[5]["thrust_n"]), np.float32(1e4)))
    assert b.table_crc32(rows) != prof.crc32
    with pytest.raises(b.BrakingTableError, match="bytes"):
        b.unpack_table(raw[:-1])


def test_table_size_limit_is_enforced(prof):
    with pytest.raises(b.BrakingTableError, match="at most 64"):
        b.plan_braking(n_nodes=65)
    long_rows = [{"index": i, "t_s": float(i), "pitch_deg": 0.0, "thrust_n": 500.0}
                 for i in range(65)]
    with pytest.raises(b.BrakingTableError, match="at most 64"):
        b.pack_table(long_rows)
    assert len(b.pack_table(long_rows[:64])) == 2 + 14 * 64


def test_malformed_tables_are_rejected(prof):
    rows = prof.to_uplink_rows()
    bad_time = [dict(r) for r in rows]
    bad_time[3]["t_s"] = bad_time[2]["t_s"]
    with pytest.raises(b.BrakingTableError, match="increase strictly"):
        b.validate_rows(bad_time)
    bad_thrust = [dict(r) for r in rows]
    bad_thrust[0]["thrust_n"] = 700.0
    with pytest.raises(b.BrakingTableError, match="outside the vehicle's range"):
        b.validate_rows(bad_thrust, prof.vehicle)
    with pytest.raises(b.BrakingTableError, match="empty"):
        b.pack_table([])


def test_as_dict_is_json_ready(prof):
    d = json.loads(json.dumps(prof.as_dict()))
    assert d["rows"] == prof.to_uplink_rows()
    assert d["crc32"] == prof.crc32 and d["crc32_hex"] == f"0x{prof.crc32:08X}"
    assert d["duration_s"] == prof.duration_s
    assert d["propellant_kg"] == pytest.approx(prof.propellant_kg)
    assert d["final"]["alt_m"] == pytest.approx(prof.entry.alt_m, abs=0.01)
    assert len(d["predicted"]) == len(d["rows"])
    assert d["table_format"]["byte_order"] == "big-endian"


def test_flyout_does_not_depend_on_the_orbit_plane(prof, sim):
    # The pitch is applied in the local horizontal/vertical frame of the current state, so the
    # same table flown from the same PDI state in an inclined plane (any rotation of frame I)
    # gives the same altitude, downrange and speeds.
    pdi = b.PdiState.from_orbit(p_hat_I=(0.3, -0.5, 0.8), h_hat_I=(0.2, 0.9, 0.1))
    tilted = b.simulate(prof, pdi).final
    assert tilted.alt_m == pytest.approx(sim.final.alt_m, abs=1e-3)
    assert tilted.downrange_m == pytest.approx(sim.final.downrange_m, abs=1e-3)
    assert tilted.v_h_mps == pytest.approx(sim.final.v_h_mps, abs=1e-6)
    assert tilted.v_r_mps == pytest.approx(sim.final.v_r_mps, abs=1e-6)


def test_the_flown_plan_converges_within_the_uplink_limits():
    """The profile the pre-descent actually uplinks (``build_plan`` with ``PLAN_VEHICLE`` and
    ``PLAN_ENTRY``, PDI 70 s before perilune, from the S4 orbit): converged, every row inside
    the BRAKING_ROW telecommand's ranges and the onboard table's checks (size, order, thrust
    range, CRC), and a Braking of 500 s ± 15 %."""
    from groundops.dictionary import load
    from groundops.planner import OdState
    from groundops.predescent import PLAN_ENTRY, PLAN_VEHICLE, build_plan
    from onboard_sim.actuators import lander_rct_layout
    from onboard_sim.fsw.descent import DescentConfig, ThrustManager
    from onboard_sim.fsw.predescent import BrakingTable
    from onboard_sim.scenarios import build_scenario

    s4 = build_scenario("descent-orbit", np.random.default_rng(0))
    od = OdState(s4.epoch_ns, tuple(s4.state[:3]), tuple(s4.state[3:6]))
    plan = build_plan(od, mass_kg=450.0)
    prof = plan.profile
    assert prof.solver.success, prof.solver.message
    assert prof.solver.max_defect < 1e-8
    assert prof.vehicle == PLAN_VEHICLE and prof.entry == PLAN_ENTRY
    assert (PLAN_VEHICLE.t_min_n, PLAN_VEHICLE.t_max_n) == (460.0, 790.0)
    assert 425.0 <= prof.duration_s <= 575.0, prof.duration_s
    # The flown profile uses more than the main engine plus inner ring (636 N) can give.
    assert max(r.thrust_n for r in prof.rows) > 636.0
    rows = [args for name, args in plan.commands if name == "BRAKING_ROW"]
    assert len(rows) == len(prof.rows) <= b.MAX_ROWS
    cmd = load().commands["BRAKING_ROW"]
    for args in rows:
        cmd.encode_args(args)                  # ArgumentError if outside the TC ranges
        assert PLAN_VEHICLE.t_min_n - 1e-3 <= args["thrust_n"] <= PLAN_VEHICLE.t_max_n + 1e-3
    # The onboard table's own checks, at the onboard thrust range (main engine + every RCT's
    # axial share, the active block off-modulated).
    cfg = DescentConfig()
    specs = lander_rct_layout()
    tm = ThrustManager(specs, cfg.me_thrust_n, cfg.offmod_duty, n_sub=10)
    blocks = {k: [s.index for s in specs if s.block == k] for k in (0, 1, 2)}
    hi = cfg.me_thrust_n + tm.rct_range_n(blocks[0], blocks[1], blocks[2])
    assert hi >= PLAN_VEHICLE.t_max_n
    table = BrakingTable((cfg.me_thrust_n, hi))
    for args in rows:
        table.load_row(args["index"], args["t_s"], args["pitch_deg"], args["thrust_n"])
    commit = next(args for name, args in plan.commands if name == "BRAKING_COMMIT")
    table.commit(commit["n_rows"], commit["crc32"], commit["pdi_obt_s"])
