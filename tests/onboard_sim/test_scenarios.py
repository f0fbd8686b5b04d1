"""Orbit scenarios of the paper's profile: closed forms, geometry, mass, navigation upload."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard_sim.environment import in_moon_shadow, sun_direction_I
from onboard_sim.errors import UnknownScenario
from onboard_sim.fsw.gnc import sun_pointing_target
from onboard_sim.frames import cross, q_from_rotvec, q_mul
from onboard_sim.scenarios import (
    DEFAULT_EPOCH_NS,
    OD_SIGMA_POS_RIC_M,
    OD_SIGMA_VEL_RIC_MPS,
    ScenarioNotAvailable,
    apsis_orbit_state,
    build_scenario,
    circular_orbit_state,
    od_error_ric,
    planned_scenario_names,
    profile_impulsive_dv_mps,
    scenario_names,
)
from onboard_sim.sensors import StarSensorConfig
from onboard_sim.spacecraft import Spacecraft

MU = 4902.800e9  # m³/s²
R = 1737.4e3  # m
PROMISED = {"capture": (100e3, 6700e3), "parking": (100e3, 2000e3),
            "lunar-orbit": (100e3, 100e3), "descent-orbit": (12.6e3, 100e3)}


def _acc(r: np.ndarray) -> np.ndarray:
    return -MU * r / np.linalg.norm(r) ** 3


def _rk4(r: np.ndarray, v: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    k1r, k1v = v, _acc(r)
    k2r, k2v = v + 0.5 * dt * k1v, _acc(r + 0.5 * dt * k1r)
    k3r, k3v = v + 0.5 * dt * k2v, _acc(r + 0.5 * dt * k2r)
    k4r, k4v = v + dt * k3v, _acc(r + dt * k3r)
    return (r + dt / 6 * (k1r + 2 * k2r + 2 * k3r + k4r),
            v + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v))


def _apsides(r: np.ndarray, v: np.ndarray) -> tuple[float, float]:
    rn = np.linalg.norm(r)
    a = 1.0 / (2.0 / rn - v @ v / MU)
    e = np.linalg.norm(np.cross(v, np.cross(r, v)) / MU - r / rn)
    return a * (1 - e) - R, a * (1 + e) - R


def test_descent_orbit_perilune_speed_and_period() -> None:
    """S4's 12.6 × 100 km orbit from the scenario (its two-body nominal state), propagated
    point mass (RK4, 2 s): perilune speed 1694.1 ± 0.5 m/s and period 113.6 ± 0.1 min
    (gnc_reference.md §6, R = 1737.4 km, GM = 4902.800 km³/s²); the period is timed between two
    apolune passes."""
    s = build_scenario("descent-orbit", np.random.default_rng(0))
    nominal = s.extras["nominal_state"]
    r, v = np.array(nominal["r_I_m"]), np.array(nominal["v_I_mps"])
    assert np.allclose(r, s.state[0:3])  # the same point; the trim only scales the speed
    assert np.allclose(v / np.linalg.norm(v), np.array(s.state[3:6]) / np.linalg.norm(
        s.state[3:6]), atol=1e-12)
    dt = 2.0
    t = 0.0
    speeds: list[float] = []
    radial = [float(r @ v)]
    crossings: list[float] = []
    while t < 1.2 * 6816.8:
        r, v = _rk4(r, v, dt)
        t += dt
        speeds.append(float(np.linalg.norm(v)))
        radial.append(float(r @ v))
        if radial[-2] > 0.0 >= radial[-1] and t > 100.0:  # apolune: r·v from + to −
            crossings.append(t - dt * radial[-1] / (radial[-1] - radial[-2]))
    # The start is an apolune (r·v = 0 there), so the first crossing is one period later.
    period_min = crossings[0] / 60.0
    # Perilune speed: vertex of the parabola through the three samples around the maximum.
    i = int(np.argmax(speeds))
    y0, y1, y2 = speeds[i - 1], speeds[i], speeds[i + 1]
    v_p = y1 + 0.125 * (y0 - y2) ** 2 / (2 * y1 - y0 - y2)
    print(f"\nS4: perilune speed {v_p:.3f} m/s, period {period_min:.4f} min")
    assert v_p == pytest.approx(1694.1, abs=0.5)
    assert period_min == pytest.approx(113.6, abs=0.1)
    # Closed forms (vis-viva, Kepler III) agree with the integration.
    a = R + 0.5 * (12.6e3 + 100e3)
    assert v_p == pytest.approx(math.sqrt(MU * (2 / (R + 12.6e3) - 1 / a)), abs=0.01)
    assert period_min * 60 == pytest.approx(2 * math.pi * math.sqrt(a ** 3 / MU), abs=0.1)


@pytest.mark.parametrize("name", list(PROMISED))
def test_scenario_orbit_geometry(name: str) -> None:
    """Every orbit scenario: finite state, the altitudes its name promises (to 1 m), orbit
    normal along the Sun (β = 90°), never in the Moon's shadow around the whole orbit, unit
    quaternion near the Sun-pointing target, NORMAL mode, extras consistent."""
    s = build_scenario(name, np.random.default_rng(5))
    assert all(math.isfinite(x) for x in s.state)
    r, v = np.array(s.state[0:3]), np.array(s.state[3:6])
    hp, ha = _apsides(r, v)
    if name == "descent-orbit":  # perilune trimmed for the truth field (next test)
        assert ha == pytest.approx(PROMISED[name][1], abs=1.0)
        assert hp == pytest.approx(13.15e3, abs=0.2e3)
        hp = PROMISED[name][0]
    assert (hp, ha) == pytest.approx(PROMISED[name], abs=1.0)
    assert s.extras["elements"]["perilune_alt_m"] == pytest.approx(_apsides(r, v)[0], abs=1e-3)
    assert s.extras["elements"]["apolune_alt_m"] == pytest.approx(ha, abs=1e-3)
    sun = np.array(sun_direction_I(s.epoch_ns))
    h = np.cross(r, v)
    assert h @ sun / np.linalg.norm(h) > 1.0 - 1e-12
    period = s.extras["elements"]["period_s"]
    n = 60
    for _ in range(n):
        for _ in range(10):
            r, v = _rk4(r, v, period / (10 * n))
        assert not in_moon_shadow(tuple(r), tuple(sun))
    q = np.array(s.state[6:10])
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)
    q_t = np.array(sun_pointing_target(tuple(sun)))
    assert 2 * math.degrees(math.acos(min(1.0, abs(q @ q_t)))) < 15.0  # 2° per axis, 1σ
    assert s.mode.value == "NORMAL"
    assert s.vehicle.dry_mass_kg == 210.0


def test_descent_orbit_perilune_is_12_6_km_in_the_truth_field() -> None:
    """descent-orbit flown in the truth's field (GRGM1200A degree 20, integrated here with
    groundops' DOP853 propagator, harmonics at every stage): first perilune 12.6 km ± 5 m, the
    next two within 100 m, apolune 100 km ± 50 m. The trim that does it is a fraction of a m/s
    (two-body 12.6 × 100 km would fly 0.5 km lower)."""
    from groundops.orbits import Propagator, gravity_model

    s = build_scenario("descent-orbit", np.random.default_rng(0))
    assert s.extras["truth_gravity_degree"] == 20
    assert 0.0 < s.extras["trim_dv_mps"] < 0.5
    assert s.extras["truth_first_perilune_alt_m"] == pytest.approx(12.6e3, abs=1.0)
    prop = Propagator(gravity_model("grgm1200a", s.epoch_ns), rtol=1e-10)
    aps = prop.apsides(0.0, np.array([*s.state[0:6], 596.0]), 2.6 * 6817.0)
    peri = [a.alt_m for a in aps if a.kind == "perilune"]
    apo = [a.alt_m for a in aps if a.kind == "apolune"]
    print(f"\nS4 in the truth field: perilunes {[round(p, 1) for p in peri]} m")
    assert len(peri) == 3
    assert peri[0] == pytest.approx(12.6e3, abs=5.0)
    assert all(abs(p - 12.6e3) < 100.0 for p in peri)
    assert all(abs(a - 100e3) < 50.0 for a in apo)


def test_scenario_start_points() -> None:
    """capture and parking start 30 min before perilune; descent-orbit at apolune with the
    perilune T/2 = 56.8 min later; lunar-orbit at the ascending node of the EME2000 equator."""
    for name in ("capture", "parking"):
        s = build_scenario(name, np.random.default_rng(0))
        r, v = np.array(s.state[0:3]), np.array(s.state[3:6])
        for _ in range(900):
            r, v = _rk4(r, v, 2.0)
        assert np.linalg.norm(r) - R == pytest.approx(100e3, abs=1.0)
        assert abs(r @ v) / np.linalg.norm(r) < 1e-3  # radial velocity ~ 0 at perilune
        assert s.extras["next_perilune_s"] == pytest.approx(1800.0)
    s = build_scenario("descent-orbit", np.random.default_rng(0))
    r, v = np.array(s.state[0:3]), np.array(s.state[3:6])
    assert np.linalg.norm(r) - R == pytest.approx(100e3, abs=1e-3)
    assert abs(r @ v) / np.linalg.norm(r) < 1e-9
    assert s.extras["next_perilune_s"] / 60 == pytest.approx(113.6 / 2, abs=0.05)
    s3 = build_scenario("lunar-orbit", np.random.default_rng(0))
    # The DOI point of S3's start is where S4 has its apolune: the profile lines up.
    assert np.allclose(np.array(s3.state[0:3]), r, atol=1e-6)


def test_star_sensor_clear_of_the_moon_at_12_6_km() -> None:
    """In the terminator orbit the SSU boresight (−X, anti-Sun) is 90° from nadir; at the S4
    perilune the lunar limb plus its margin reaches 88.1°, at S3 76.0°: the attitude may err
    by 1.9° (S4) before the sensor is blinded — a tight margin, documented for the pre-descent
    attitude."""
    cfg = StarSensorConfig()
    limb_s4 = math.degrees(math.asin(R / (R + 12.6e3))) + cfg.moon_limb_margin_deg
    limb_s3 = math.degrees(math.asin(R / (R + 100e3))) + cfg.moon_limb_margin_deg
    assert 90.0 - limb_s4 == pytest.approx(1.88, abs=0.01)
    assert 90.0 - limb_s3 > 13.0


def test_profile_masses_follow_the_rocket_equation() -> None:
    """S3 has 455 kg; S1/S2 carry the POI and CRC propellant, S4 has spent the DOI's:
    m = 455 kg · exp(ΣΔv / (315 s · g0)) on the impulsive Δv (POI 201.9, CRC 258.0, DOI 20.0
    m/s)."""
    dv = profile_impulsive_dv_mps()
    assert dv["POI"] == pytest.approx(201.9, abs=0.05)
    assert dv["CRC"] == pytest.approx(258.0, abs=0.05)
    assert dv["DOI"] == pytest.approx(20.02, abs=0.01)
    c = 315.0 * 9.80665
    mass = {n: (lambda veh: veh.dry_mass_kg + veh.propellant_kg)(
        build_scenario(n, np.random.default_rng(0)).vehicle) for n in PROMISED}
    assert mass["lunar-orbit"] == 455.0
    assert mass["parking"] == pytest.approx(455.0 * math.exp(dv["CRC"] / c), abs=1e-9)
    assert mass["capture"] == pytest.approx(mass["parking"] * math.exp(dv["POI"] / c), abs=1e-9)
    assert mass["descent-orbit"] == pytest.approx(455.0 * math.exp(-dv["DOI"] / c), abs=1e-9)
    for n in PROMISED:
        s = build_scenario(n, np.random.default_rng(0))
        assert s.fuel_estimate_kg == s.vehicle.propellant_kg


@pytest.mark.parametrize("name", ["capture", "parking", "descent-orbit"])
def test_navigation_upload_is_truth_plus_the_documented_od_draw(name: str) -> None:
    """nav − truth, in the truth's RIC axes, is the draw in extras; the draw uses the paper's
    sigmas with δv_R = −σ_vR ξ_I and δv_I = −σ_vI ξ_R; same seed, same upload."""
    s = build_scenario(name, np.random.default_rng(11))
    r, v = np.array(s.state[0:3]), np.array(s.state[3:6])
    rh = r / np.linalg.norm(r)
    ch = np.cross(r, v) / np.linalg.norm(np.cross(r, v))
    basis = np.array([rh, np.cross(ch, rh), ch])
    dr = basis @ (np.array(s.nav_r_I_m) - r)
    dv = basis @ (np.array(s.nav_v_I_mps) - v)
    assert np.allclose(dr, s.extras["nav_error_ric"]["dr_m"], atol=1e-6)
    assert np.allclose(dv, s.extras["nav_error_ric"]["dv_mps"], atol=1e-9)
    assert dv[0] / OD_SIGMA_VEL_RIC_MPS[0] == pytest.approx(-dr[1] / OD_SIGMA_POS_RIC_M[1])
    assert dv[1] / OD_SIGMA_VEL_RIC_MPS[1] == pytest.approx(-dr[0] / OD_SIGMA_POS_RIC_M[0])
    again = build_scenario(name, np.random.default_rng(11))
    assert again.nav_r_I_m == s.nav_r_I_m and again.state == s.state


def test_od_error_ric_statistics() -> None:
    """3000 draws of the scenario OD error: per-axis 1σ within 5 % of the paper's numbers."""
    rng = np.random.default_rng(3)
    r, v = (1837.4e3, 0.0, 0.0), (0.0, 1633.5, 0.0)
    d = np.array([od_error_ric(r, v, rng)[2] + od_error_ric(r, v, rng)[3] for _ in range(3000)])
    sig = np.array(OD_SIGMA_POS_RIC_M + OD_SIGMA_VEL_RIC_MPS)
    assert np.all(np.abs(d.std(axis=0, ddof=1) / sig - 1.0) < 0.05)


def test_lunar_orbit_unchanged() -> None:
    """lunar-orbit is the issue-2 scenario bit for bit: same state and upload for a seed, from
    the same draws (attitude 2°, rate 0.01 deg/s, nav 50 m / 0.05 m/s per axis)."""
    s = build_scenario("lunar-orbit", np.random.default_rng(9))
    rng = np.random.default_rng(9)
    sun = sun_direction_I(DEFAULT_EPOCH_NS)
    r, v = circular_orbit_state(100e3, sun, cross((0.0, 0.0, 1.0), sun))
    d = rng.standard_normal(3) * math.radians(2.0)
    q0 = q_mul(sun_pointing_target(sun), q_from_rotvec(tuple(float(x) for x in d)))
    w0 = rng.standard_normal(3) * math.radians(0.01)
    dr = rng.standard_normal(3) * 50.0
    dv = rng.standard_normal(3) * 0.05
    assert s.state == (*r, *v, *q0, *(float(x) for x in w0))
    assert s.nav_r_I_m == tuple(r[i] + float(dr[i]) for i in range(3))
    assert s.nav_v_I_mps == tuple(v[i] + float(dv[i]) for i in range(3))
    assert s.vehicle.propellant_kg == 245.0


def test_apsis_orbit_state_kepler() -> None:
    """The Kepler-equation state builder: t = 0 is the perilune, T/2 the apolune, T back at the
    perilune (1e-6 m), and the vis-viva speed everywhere."""
    h, p = (0.0, 0.0, 1.0), (1.0, 0.0, 0.0)
    a = R + 0.5 * (100e3 + 6700e3)
    period = 2 * math.pi * math.sqrt(a ** 3 / MU)
    r0, _ = apsis_orbit_state(100e3, 6700e3, h, p, 0.0)
    rh, vh = apsis_orbit_state(100e3, 6700e3, h, p, 0.5 * period)
    r1, _ = apsis_orbit_state(100e3, 6700e3, h, p, period)
    assert np.allclose(r0, (R + 100e3, 0.0, 0.0), atol=1e-6)
    assert np.allclose(rh, (-(R + 6700e3), 0.0, 0.0), atol=1e-3)
    assert np.allclose(r1, r0, atol=1e-6)
    rq, vq = apsis_orbit_state(100e3, 6700e3, h, p, 1234.0)
    rn = np.linalg.norm(rq)
    assert np.linalg.norm(vq) == pytest.approx(math.sqrt(MU * (2 / rn - 1 / a)), rel=1e-12)


def test_every_design_scenario_is_registered_and_unknown_names_list_them() -> None:
    """DESIGN §4 names six scenarios, plus pre-descent (the checkpoints' start); all can be
    started (none left planned); any other name
    is an UnknownScenario whose message lists the known ones (the node reports it)."""
    known = scenario_names()
    assert set(known) == set(PROMISED) | {"pre-descent", "pdi", "terminal"}
    assert planned_scenario_names() == ()
    with pytest.raises(UnknownScenario) as exc2:
        build_scenario("lunar_orbit", np.random.default_rng(0))
    assert not isinstance(exc2.value, ScenarioNotAvailable)
    assert all(k in str(exc2.value) for k in known)


@pytest.mark.parametrize("name", list(PROMISED))
def test_spacecraft_boots_each_scenario(name: str) -> None:
    """Each scenario runs 20 s in the full Spacecraft: NORMAL held, star sensor valid, no
    eclipse, finite telemetry, onboard altitude near the truth (OD error ≪ 1 km)."""
    sc = Spacecraft(name, seed=2)
    sc.advance(20 * 10**9)
    tm = sc.telemetry()
    tr = sc.truth()
    assert sc.mode == "NORMAL"
    assert tm["star_valid"] is True
    assert tr["in_shadow"] is False
    assert all(math.isfinite(x) for x in tr["r_BM_I_m"] + tr["v_BM_I_mps"])
    alt_truth = np.linalg.norm(tr["r_BM_I_m"]) - R
    assert abs(tm["altitude_m"] - alt_truth) < 1e3
