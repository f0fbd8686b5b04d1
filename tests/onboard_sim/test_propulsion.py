"""Main engine and RCT truth models: latency, rise/decay, Tsiolkovsky, pulse-mode Isp, minimum
impulse bit, failures, CoM-offset disturbance torque, mass properties as propellant burns."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from onboard_sim import frames as fr
from onboard_sim.actuators import (
    G0_MPS2,
    ME_ISP_S,
    ME_THRUST_N,
    RCT_ISP_S,
    RCT_THRUST_N,
    MainEngine,
    ThrusterBank,
    lander_rct_layout,
)
from onboard_sim.dynamics import PointMassGravity
from onboard_sim.environment import utc_ns
from onboard_sim.mass_properties import default_tanks, mass_properties, split_propellant
from onboard_sim.vehicle import DEFAULT_INERTIA_B_KGM2, Vehicle, VehicleConfig

DT = 10_000_000
SPECS = lander_rct_layout()


def _cmd(on: bool, schedule=None) -> SimpleNamespace:
    return SimpleNamespace(substep_ns=DT, schedule=schedule or [], main_engine_on=on)


def _free_vehicle(**kw) -> Vehicle:
    # free space (mu = 0), for rocket-equation checks
    cfg = VehicleConfig(gravity_gradient=False, **kw)
    state = (2e6, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    return Vehicle(cfg, state, utc_ns(2026, 12, 13), np.random.SeedSequence(1),
                   gravity=PointMassGravity(0.0))


def _thrust_profile(me: MainEngine, on_s: float, total_s: float) -> np.ndarray:
    out = []
    me.command(0, True)
    for k in range(int(round(total_s / 0.01))):
        if k == int(round(on_s / 0.01)):
            me.command(k * DT, False)
        me.step(k * DT, DT)
        out.append(me.thrust_n)
    return np.array(out)


def test_main_engine_latency_rise_decay_and_impulse() -> None:
    """460 N engine: no thrust before the 30 ms latency; 10-90 % rise in 0.08-0.16 s; steady
    thrust 460 N to 0.1 % within 1 s; after OFF, tail-off to < 1 N within 1 s. The impulse of a
    5 s command is F (5 s + Δ), Δ = (τ_d + 2ζ_d/ω_d) − (τ_r + 2ζ_r/ω_r) the difference of the
    first moments of the decay and rise responses (the latency cancels), to 1e-5 (the tiny
    negative undershoot of the tail-off is clipped: no negative thrust)."""
    f = _thrust_profile(MainEngine(), 5.0, 7.0)
    t = np.arange(len(f)) * 0.01
    assert np.all(f[:3] == 0.0) and f[3] > 0.0
    t10, t90 = t[np.argmax(f >= 0.1 * ME_THRUST_N)], t[np.argmax(f >= 0.9 * ME_THRUST_N)]
    assert 0.08 <= t90 - t10 <= 0.16
    assert f[100:500] == pytest.approx(ME_THRUST_N, rel=1e-3)
    assert f.max() < ME_THRUST_N * 1.02 and f.min() >= 0.0
    assert f[600] < 1.0
    impulse = f.sum() * 0.01
    spec = MainEngine().spec
    delta = ((spec.decay.tau_s + 2 * spec.decay.zeta / spec.decay.omega_rad_s)
             - (spec.rise.tau_s + 2 * spec.rise.zeta / spec.rise.omega_rad_s))
    assert impulse == pytest.approx(ME_THRUST_N * (5.0 + delta), rel=1e-5)


def test_main_engine_failed_off_and_stuck_on() -> None:
    """failed_off: commanded ON, no thrust at all; stuck_on: never commanded, full thrust after
    its build-up (until propellant runs out)."""
    me = MainEngine()
    me.failed_off = True
    assert not np.any(_thrust_profile(me, 2.0, 2.5))
    me = MainEngine()
    me.stuck_on = True
    for k in range(200):
        me.step(k * DT, DT)
    assert me.thrust_n == pytest.approx(ME_THRUST_N, rel=1e-3)
    me.step(200 * DT, DT, propellant_available=False)
    for k in range(201, 400):
        me.step(k * DT, DT, propellant_available=False)
    assert me.thrust_n < 1.0


def test_main_engine_burn_obeys_the_rocket_equation() -> None:
    """A 300 s main-engine burn in free space on a vehicle whose CoM is on the thrust line (no
    torque, no rotation): |Δv| = Isp g0 ln(m0/m1) within 0.1 % (issue: 0.5 %), propellant used
    = mean thrust × time / (Isp g0), and the mass never goes below dry."""
    veh = _free_vehicle(dry_cm_B_m=(0.0, 0.0, 0.05), slosh=False)
    m0 = veh.mass.mass_kg
    veh.command(_cmd(True))
    for _ in range(30_000):
        veh.step(DT)
    veh.command(_cmd(False))
    for _ in range(200):
        veh.step(DT)
    m1 = veh.mass.mass_kg
    dv = fr.norm(veh.v_BM_I_mps)
    assert m0 - m1 == pytest.approx(ME_THRUST_N * 300.0 / (ME_ISP_S * G0_MPS2), rel=0.01)
    assert dv == pytest.approx(ME_ISP_S * G0_MPS2 * math.log(m0 / m1), rel=1e-3)
    assert fr.norm(veh.dv_I_mps) == pytest.approx(dv, rel=1e-12)
    assert fr.norm(veh.omega_BI_B_rps) < 1e-9
    assert m1 == pytest.approx(210.0 + veh.propellant_kg, abs=1e-9)


def test_burn_through_offset_com_gives_the_disturbance_torque() -> None:
    """Default vehicle (lateral CoM 1.8, −1.4 mm): at steady 460 N the body angular
    acceleration is J⁻¹ (r_engine − c) × F within 2 % (slosh off), i.e. about 0.64 N m about X
    and 0.85 N m about Y; no thrust, no rate."""
    veh = _free_vehicle(slosh=False)
    veh.command(_cmd(True))
    for _ in range(60):
        veh.step(DT)
    w0 = veh.omega_BI_B_rps
    veh.step(DT)
    wdot = fr.scale(1.0 / 0.01, fr.sub(veh.omega_BI_B_rps, w0))
    c = veh.mass.cm_B_m
    tau = fr.cross(fr.sub((0.0, 0.0, -0.55), c), (0.0, 0.0, veh.main_engine.thrust_n))
    J = veh.mass.inertia_B_kgm2
    ref = fr.mat_vec(fr.inv3(J), tau)
    assert fr.norm(fr.sub(wdot, ref)) < 0.02 * fr.norm(ref)
    assert abs(tau[0]) == pytest.approx(0.64, abs=0.02) and abs(tau[1]) == pytest.approx(0.85,
                                                                                      abs=0.02)


def test_mass_properties_follow_the_propellant() -> None:
    """Reference load 245 kg: 455 kg and the default inertia within 0.1 kg m²; empty: the dry
    CoM and inertia; from 400 kg down to 200 kg the vertical CoM drops as the liquid columns
    (settled at the tank bottoms, below the dry CoM) shorten, and a burn updates the vehicle's
    CoM and the thruster torque arms."""
    tanks = default_tanks()
    m, c, J = mass_properties(210.0, (0.004, -0.003, 0.052), VehicleConfig().dry_inertia_B_kgm2,
                              tanks, split_propellant(245.0, tanks))
    assert m == pytest.approx(455.0, abs=1e-9)
    assert np.allclose(J, DEFAULT_INERTIA_B_KGM2, atol=0.1)
    m_e, c_e, J_e = mass_properties(210.0, (0.004, -0.003, 0.052),
                                    VehicleConfig().dry_inertia_B_kgm2, tanks, [0.0] * 4)
    assert c_e == pytest.approx((0.004, -0.003, 0.052), abs=1e-15)
    assert np.allclose(J_e, VehicleConfig().dry_inertia_B_kgm2, atol=1e-12)
    zs = [mass_properties(285.0, (0.0, 0.0, 0.052), ((200, 0, 0), (0, 200, 0), (0, 0, 200)),
                          tanks, split_propellant(p, tanks))[1][2] for p in (400, 300, 200)]
    assert zs[0] > zs[1] > zs[2]
    with pytest.raises(ValueError, match="does not fit"):
        split_propellant(500.0, tanks)
    veh = _free_vehicle(slosh=False)
    c0 = veh.mass.cm_B_m
    arm0 = veh.thrusters.torque_B[0]
    veh.command(_cmd(True))
    for _ in range(3000):
        veh.step(DT)
    assert veh.mass.cm_B_m[2] < c0[2] and veh.thrusters.torque_B[0] != arm0
    assert veh.truth()["cm_B_m"] == pytest.approx(list(veh.mass.cm_B_m), abs=1e-12)


def test_rct_pulse_mode_isp_and_minimum_impulse_bit() -> None:
    """RCT pulse model: steady Isp 290 s; 200-260 s for 20-50 ms pulses (gnc_reference.md §6);
    a 2 ms command delivers the minimum impulse bit of a 5 ms opening (0.058 N s)."""
    s = SPECS[0]
    assert s.pulse_isp_s(10.0) == pytest.approx(RCT_ISP_S, rel=0.01)
    assert 200.0 <= s.pulse_isp_s(0.020) <= s.pulse_isp_s(0.050) <= 260.0
    mib = s.pulse_impulse_ns(0.005)
    assert mib == pytest.approx(0.058, abs=0.001)
    assert s.pulse_impulse_ns(0.002) == mib
    # The bank executes the same model on the physics grid, across sub-steps.
    for on_ms, substeps in ((2, [((0, 2_000_000),)]),
                            (35, [((0, DT),), ((0, DT),), ((0, DT),), ((0, 5_000_000),)])):
        bank = ThrusterBank(SPECS)
        bank.command(0, DT, substeps)
        impulse = 0.0
        prop = 0.0
        for k in range(6):
            f, _, md, _ = bank.outputs_dt(k * DT, DT)
            impulse += fr.norm(f) * 0.01
            prop += md * 0.01
        assert impulse == pytest.approx(s.pulse_impulse_ns(on_ms * 1e-3), rel=1e-12)
        assert impulse / (prop * G0_MPS2) == pytest.approx(s.pulse_isp_s(on_ms * 1e-3), rel=1e-12)


def test_vehicle_rct_burn_uses_isp_and_reads_missing_main_engine_flag() -> None:
    """Four inner RCTs fully on for 20 s use 4 × 22 N × 20 s / (Isp_pulse g0) of propellant
    (pulse losses included, within 0.1 %); the impulse matches within 0.5 % (the vehicle turns
    a little under the thrusters' residual torque about the CoM, a cosine loss); a command
    without ``main_engine_on`` leaves the engine off."""
    veh = _free_vehicle(slosh=False)
    m0 = veh.mass.mass_kg
    sched = [tuple((j, DT) for j in (8, 10, 12, 14))] * 10
    cmd = SimpleNamespace(substep_ns=DT, schedule=sched)  # no main_engine_on attribute
    for _ in range(200):
        veh.command(cmd)
        for _ in range(10):
            veh.step(DT)
    assert veh.main_engine.thrust_n == 0.0 and not veh.main_engine.commanded_on
    used = m0 - veh.mass.mass_kg
    assert used == pytest.approx(4 * RCT_THRUST_N * 20.0 / (RCT_ISP_S * G0_MPS2), rel=1e-3)
    impulse = fr.norm(veh.v_BM_I_mps) * (m0 + veh.mass.mass_kg) / 2
    assert impulse == pytest.approx(4 * RCT_THRUST_N * 20.0 * SPECS[8].pulse_isp_s(20.0)
                                    / RCT_ISP_S, rel=5e-3)


def test_truth_faults_and_clear() -> None:
    """Vehicle fault hooks: main-engine stuck on fires without a command; clear_faults()
    restores every flag (sensors, RCTs, engine)."""
    veh = _free_vehicle(slosh=False)
    veh.set_main_engine_fault(stuck_on=True)
    for _ in range(100):
        veh.step(DT)
    assert veh.truth()["me_thrust_n"] == pytest.approx(ME_THRUST_N, rel=0.01)
    veh.thrusters.failed_off[3] = True
    veh.set_sensor_failed("SSU")
    veh.set_sensor_failed("CASS2")
    assert veh.failed_sensors() == ["SSU", "CASS2"]
    veh.clear_faults()
    assert not veh.main_engine.stuck_on and not any(veh.thrusters.failed_off)
    assert veh.failed_sensors() == []
    with pytest.raises(ValueError, match="known: IMU"):
        veh.set_sensor_failed("LIDAR")
