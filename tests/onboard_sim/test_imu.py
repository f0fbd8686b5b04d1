"""IMU (integrated Δθ/Δv) error model, star-sensor sampling and sensor failures."""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest

from onboard_sim import frames as fr
from onboard_sim.dynamics import PointMassGravity
from onboard_sim.environment import utc_ns
from onboard_sim.sensors import AccelConfig, GyroConfig, Imu
from onboard_sim.spacecraft import Spacecraft
from onboard_sim.vehicle import Vehicle, VehicleConfig


def test_gyro_and_accel_noise_bias_statistics() -> None:
    """At rest, 10 Hz, 20 000 samples: Δθ noise σ = ARW √dt and Δv noise σ = VRW √dt within 5 %
    (Gauss-Markov part off), means = bias × dt within 4 σ/√n."""
    g = GyroConfig(bias_instability_deg_h=0.0)
    a = AccelConfig(bias_instability_ug=0.0)
    imu = Imu(g, a, np.random.default_rng(4))
    dt = 0.1
    s = [imu.measure((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), dt) for _ in range(20000)]
    th = np.array([x.dtheta_B_rad for x in s])
    dv = np.array([x.dv_B_mps for x in s])
    sig_t = math.radians(g.arw_deg_sqrt_h) / 60.0 * math.sqrt(dt)
    sig_v = a.vrw_ug_sqrt_hz * 1e-6 * 9.80665 * math.sqrt(dt)
    assert np.std(th, axis=0) == pytest.approx([sig_t] * 3, rel=0.05)
    assert np.std(dv, axis=0) == pytest.approx([sig_v] * 3, rel=0.05)
    n = len(s)
    assert np.all(np.abs(th.mean(axis=0) - np.array(imu.gyro_bias_B_rps) * dt)
                  < 4 * sig_t / math.sqrt(n))
    assert np.all(np.abs(dv.mean(axis=0) - np.array(imu.accel_bias_B_mps2) * dt)
                  < 4 * sig_v / math.sqrt(n))


def test_bias_instability_is_a_gauss_markov_process() -> None:
    """Gauss-Markov gyro bias with τ = 2 s sampled at 0.1 s for 40 000 samples: stationary σ
    within 5 % of the configured one and lag-τ autocorrelation e⁻¹ within 0.05."""
    g = GyroConfig(bias_instability_deg_h=1.0, bias_corr_time_s=2.0)
    imu = Imu(g, AccelConfig(), np.random.default_rng(5))
    b = []
    for _ in range(40000):
        imu.measure((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.1)
        b.append(imu.gyro_gm_B_rps[0])
    b = np.array(b)
    sig = math.radians(1.0) / 3600.0
    assert np.std(b) == pytest.approx(sig, rel=0.05)
    lag = 20
    rho = np.corrcoef(b[:-lag], b[lag:])[0, 1]
    assert rho == pytest.approx(math.exp(-1.0), abs=0.05)


def test_scale_factor_misalignment_and_saturation() -> None:
    """A 1 rad increment about X and a 10 m/s Δv along Z come out as the fixed error matrices'
    columns (scale factor + misalignment, ≤ 5σ), noise-free; beyond the range the sample is
    flagged saturated and clipped."""
    g = GyroConfig(arw_deg_sqrt_h=0.0, bias_sigma_deg_h=0.0, bias_instability_deg_h=0.0)
    a = AccelConfig(vrw_ug_sqrt_hz=0.0, bias_sigma_ug=0.0, bias_instability_ug=0.0)
    imu = Imu(g, a, np.random.default_rng(6))
    s = imu.measure((1.0, 0.0, 0.0), (0.0, 0.0, 10.0), 0.1)
    col_g = [imu.gyro_error[i][0] for i in range(3)]
    col_a = [imu.accel_error[i][2] * 10.0 for i in range(3)]
    assert s.dtheta_B_rad == pytest.approx(col_g, abs=1e-15)
    assert s.dv_B_mps == pytest.approx(col_a, abs=1e-14)
    assert abs(s.dtheta_B_rad[0] - 1.0) < 5 * g.scale_factor_ppm * 1e-6
    assert max(abs(s.dtheta_B_rad[1]), abs(s.dtheta_B_rad[2])) < 5 * g.misalignment_urad * 1e-6
    assert not s.saturated
    big = imu.measure((1.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.001, peak_rate_rps=math.radians(500))
    assert big.saturated and abs(big.dtheta_B_rad[0]) <= math.radians(400) * 0.001 + 1e-15


def test_vehicle_imu_integrates_attitude_and_delta_v() -> None:
    """Vehicle spinning at 2 deg/s about the thrust axis (+Z) with the main engine burning:
    each FSW-cycle Δθ equals the true attitude increment and the summed Δv along Z the truth
    non-gravitational Δv within the IMU error budget; gyro_rate_B_rps is Δθ/dt."""
    w = math.radians(2.0)
    veh = Vehicle(VehicleConfig(gravity_gradient=False, slosh=False, dry_cm_B_m=(0, 0, 0.05)),
                  (2e6, 0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0.0, 0.0, w), utc_ns(2026, 12, 13),
                  np.random.SeedSequence(7), gravity=PointMassGravity(0.0))  # free space
    veh.read_sensors(0.1)  # first sample starts the integration
    veh.command(SimpleNamespace(substep_ns=10_000_000, schedule=[], main_engine_on=True))
    dv_sum = 0.0
    for _ in range(100):
        q0 = veh.q_BI
        for _ in range(10):
            veh.step(10_000_000)
        fr_ = veh.read_sensors(0.1)
        true = fr.q_to_rotvec(fr.q_mul(fr.q_conj(q0), veh.q_BI))
        # Budget: 5σ ARW over 0.1 s (4.6e-6 rad) + scale factor/misalignment on 3.5 mrad.
        assert fr.norm(fr.sub(fr_.imu.dtheta_B_rad, true)) < 5e-6
        assert fr_.gyro_rate_B_rps == pytest.approx([x / 0.1 for x in fr_.imu.dtheta_B_rad])
        dv_sum += fr_.imu.dv_B_mps[2]
    truth_dv = fr.norm(veh.dv_I_mps)
    assert truth_dv > 5.0
    assert dv_sum == pytest.approx(truth_dv, rel=1e-3)


def test_star_sensor_10_hz_and_sensor_failures() -> None:
    """SSU readings are stamped on its 10 Hz grid (read at 20 Hz: each stamp twice, after a
    first reading at the first read); SSU, IMU
    and CASS heads fail by sim control (FAILED status at once, no IMU sample and no gyro rate,
    a failed head reads zero current and gives no Sun vector)."""
    sc = Spacecraft("lunar-orbit", seed=3)
    veh = sc.vehicle
    stamps = []
    for _ in range(8):
        for _ in range(5):
            veh.step(10_000_000)
        stamps.append(veh.read_sensors(0.05).star.t_ns)
    ms = 1_000_000
    assert stamps == [50 * ms, 100 * ms, 100 * ms, 200 * ms, 200 * ms, 300 * ms, 300 * ms,
                      400 * ms]
    veh.set_sensor_failed("SSU")
    veh.set_sensor_failed("IMU")
    veh.set_sensor_failed("CASS1")
    veh.step(10_000_000)
    f = veh.read_sensors(0.1)
    assert f.star.status == "FAILED" and f.imu is None and f.gyro_rate_B_rps is None
    assert f.cass.currents[0] == 0.0 and f.cass.sun_B is None
    veh.set_sensor_failed("IMU", False)
    f = veh.read_sensors(0.1)
    assert f.imu is not None and f.gyro_rate_B_rps is not None


def test_star_sensor_invalid_above_rate_limit_in_vehicle() -> None:
    """A 3 deg/s spin (limit 2 deg/s) gives no SSU solution, status RATE."""
    sc = Spacecraft("lunar-orbit", seed=4)
    sc.vehicle.apply_rate_change((0.0, 0.0, math.radians(3.0)))
    sc.vehicle.step(100_000_000)
    assert sc.vehicle.read_sensors(0.1).star.status == "RATE"
    cfg = dataclasses.replace(VehicleConfig().star, max_rate_dps=5.0)
    assert cfg.max_rate_dps == 5.0
