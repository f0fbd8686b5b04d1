"""Ground manoeuvre planner: DOI/POI/CRC against closed forms and an independent propagation.

The flights in these tests use the test's own fixed-step RK4 (not groundops.orbits): a constant
460 N, Isp 315 s burn along the planned inertial direction, cut when the sensed Δv reaches the
commanded one (the sequencer's DV end mode), then a coast.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from groundops.planner import (
    NOMINAL_MASS_KG,
    OD_SIGMA_POS_RIC_M,
    OD_SIGMA_VEL_RIC_MPS,
    Manoeuvre,
    OdState,
    PlannerError,
    burn_duration_s,
    hohmann_doi_dv_mps,
    od_from_truth,
    plan,
    plan_crc,
    plan_doi,
    plan_poi,
)
from onboard_sim.scenarios import build_scenario

MU = 4902.800e9  # m³/s²
R = 1737.4e3  # m
G0 = 9.80665
F_MAIN, ISP_MAIN = 460.0, 315.0


# --- the test's own propagation ---------------------------------------------------------------


def _acc_point(r: np.ndarray) -> np.ndarray:
    return -MU * r / np.linalg.norm(r) ** 3


def _rk4(r, v, m, dt, acc, thrust_I=None, mdot=0.0):  # noqa: ANN001, ANN202 - test helper
    def f(r_, v_, m_):  # noqa: ANN001, ANN202
        a = acc(r_)
        if thrust_I is not None:
            a = a + thrust_I / m_
        return v_, a, -mdot

    k1 = f(r, v, m)
    k2 = f(r + 0.5 * dt * k1[0], v + 0.5 * dt * k1[1], m + 0.5 * dt * k1[2])
    k3 = f(r + 0.5 * dt * k2[0], v + 0.5 * dt * k2[1], m + 0.5 * dt * k2[2])
    k4 = f(r + dt * k3[0], v + dt * k3[1], m + dt * k3[2])
    return (r + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]),
            v + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1]),
            m + dt / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2]))


def _coast(r, v, t_s, acc=_acc_point, dt=5.0):  # noqa: ANN001, ANN202
    n = max(1, math.ceil(abs(t_s) / dt))
    h = t_s / n
    for _ in range(n):
        r, v, _m = _rk4(r, v, 1.0, h, acc)
    return r, v


def _fly(truth: OdState, m: Manoeuvre, mass_kg: float, acc=_acc_point):  # noqa: ANN001, ANN202
    """Coast to ignition, burn until the sensed Δv equals m.dv_mps; state at burn end."""
    r, v = np.array(truth.r_I_m), np.array(truth.v_I_mps)
    r, v = _coast(r, v, (m.start_obt_ns - truth.t_ns) / 1e9, acc)
    c = ISP_MAIN * G0
    t_burn = mass_kg * c / F_MAIN * (1.0 - math.exp(-m.dv_mps / c))  # sensed Δv = c ln(m0/m1)
    n = math.ceil(t_burn / 0.5)
    mass = mass_kg
    u = np.array(m.dir_I)
    for _ in range(n):
        r, v, mass = _rk4(r, v, mass, t_burn / n, acc, F_MAIN * u, F_MAIN / c)
    return r, v, (m.start_obt_ns - truth.t_ns) / 1e9 + t_burn


def _kepler_apsides(r: np.ndarray, v: np.ndarray) -> tuple[float, float, float]:
    """(perilune alt, apolune alt, a·e) of the two-body orbit, m."""
    rn = np.linalg.norm(r)
    a = 1.0 / (2.0 / rn - v @ v / MU)
    e = np.linalg.norm(np.cross(v, np.cross(r, v)) / MU - r / rn)
    return a * (1 - e) - R, a * (1 + e) - R, a * e


def _min_radius(r, v, span_s, acc=_acc_point, dt=5.0, nth=1):  # noqa: ANN001, ANN202
    """Geometric perilune number ``nth`` within span: parabola through the three samples
    around the sampled minimum of |r| (exact to < 0.1 m at 5 s steps)."""
    prev = [np.linalg.norm(r)]
    found = 0
    for _ in range(int(span_s / dt)):
        r, v, _m = _rk4(r, v, 1.0, dt, acc)
        prev.append(np.linalg.norm(r))
        if len(prev) >= 3 and prev[-2] < prev[-3] and prev[-2] <= prev[-1]:
            found += 1
            if found == nth:
                y0, y1, y2 = prev[-3], prev[-2], prev[-1]
                den = y0 - 2 * y1 + y2
                x = 0.5 * (y0 - y2) / den
                return y1 - 0.25 * (y0 - y2) * x
    raise AssertionError("no perilune in the span")


@pytest.fixture(scope="module")
def s3_truth() -> OdState:
    """Exact initial state of the lunar-orbit scenario (100 × 100 km)."""
    s = build_scenario("lunar-orbit", np.random.default_rng(0))
    return OdState(s.epoch_ns, s.state[0:3], s.state[3:6])


# --- closed forms -----------------------------------------------------------------------------


def test_hohmann_doi_closed_form_and_finite_burn_loss(s3_truth: OdState) -> None:
    """DOI Δv = v_circ − v_apo of the 12.6 × 100 km ellipse (20.02 m/s); the finite burn costs
    (n t_b)²/24 · Δv more (≈ 0.5 mm/s for 26 s): the planned Δv is within 2 mm/s above it."""
    ra, rp = R + 100e3, R + 12.6e3
    v_circ = math.sqrt(MU / ra)
    v_apo = math.sqrt(MU * (2 / ra - 2 / (ra + rp)))
    assert hohmann_doi_dv_mps() == pytest.approx(v_circ - v_apo, abs=1e-9)
    assert 19.9 < v_circ - v_apo < 20.1
    m = plan_doi(s3_truth, gravity="point")
    n = math.sqrt(MU / ra ** 3)
    loss = (n * m.duration_s) ** 2 / 24 * m.dv_mps
    assert 0.0 <= m.dv_mps - (v_circ - v_apo) < 2e-3
    assert m.dv_mps - (v_circ - v_apo) == pytest.approx(loss, rel=0.2)
    assert m.duration_s == pytest.approx(burn_duration_s(m.dv_mps, 455.0, F_MAIN, ISP_MAIN))
    assert 19.5 < m.duration_s < 20.0  # 460 N on 455 kg: 1.01 m/s²


def test_doi_exact_state_finite_burn_hits_12_6_km(s3_truth: OdState) -> None:
    """Planned from the exact 100 × 100 km state, flown as a finite burn with the test's own
    RK4: perilune 12.6 km within ±300 m (in fact within a few m); centred on the impulsive
    point; apolune stays at 100 km."""
    m = plan_doi(s3_truth, gravity="point")
    r, v, t_end = _fly(s3_truth, m, 455.0)
    hp, ha, _ = _kepler_apsides(r, v)
    geometric = _min_radius(r, v, 0.8 * 6816.0) - R
    print(f"\nDOI exact state: dv {m.dv_mps:.4f} m/s, {m.duration_s:.2f} s, perilune "
          f"{hp:.2f} m (two-body) / {geometric:.2f} m (sampled), apolune {ha:.1f} m")
    assert abs(hp - 12_600.0) < 300.0
    assert abs(hp - 12_600.0) < 5.0
    assert abs(geometric - hp) < 1.0
    assert abs(ha - 100e3) < 50.0
    assert m.perilune_alt_m == pytest.approx(12_600.0, abs=0.5)
    # Burn centred on the impulsive point (600 s lead + half the burn), direction retrograde.
    assert (m.centre_obt_ns - m.start_obt_ns) / 1e9 == pytest.approx(0.5 * m.duration_s, abs=1e-6)
    assert (m.start_obt_ns - s3_truth.t_ns) / 1e9 >= 600.0 - 1e-6
    v_c = _coast(np.array(s3_truth.r_I_m), np.array(s3_truth.v_I_mps),
                 (m.centre_obt_ns - s3_truth.t_ns) / 1e9)[1]
    assert float(np.dot(m.dir_I, -v_c / np.linalg.norm(v_c))) > math.cos(math.radians(0.01))


def _od_spread(truth: OdState, correlated: bool, seeds: range) -> np.ndarray:
    errs = []
    for seed in seeds:
        od = od_from_truth(truth, np.random.default_rng(seed), correlated=correlated)
        m = plan_doi(od, gravity="point")
        r, v, _ = _fly(truth, m, 455.0)
        errs.append(_kepler_apsides(r, v)[0] - 12_600.0)
    return np.array(errs)


def test_doi_with_paper_od_errors_20_seeds(s3_truth: OdState) -> None:
    """Planned from truth + the paper's OD errors (seeds 0-19, default correlated model),
    flown from the truth: every perilune within 12.6 km ± 300 m (in fact ± 30 m). The spread
    is printed."""
    errs = _od_spread(s3_truth, True, range(20))
    print(f"\nDOI perilune error, 20 correlated OD draws: mean {errs.mean():+.1f} m, std "
          f"{errs.std(ddof=1):.1f} m, min {errs.min():+.1f} m, max {errs.max():+.1f} m")
    assert np.all(np.abs(errs) < 300.0)
    assert np.all(np.abs(errs) < 30.0)
    assert errs.std(ddof=1) > 0.5  # the OD errors do reach the result


def test_doi_with_independent_od_errors_spread(s3_truth: OdState) -> None:
    """With the six RIC components independent, the 15 cm/s radial-velocity error is a fake
    eccentricity of up to 0.15/1633 = 9e-5, i.e. up to a·δe = 170 m of perilune per σ
    (projected on the apse line): the spread is ~130 m (1σ) and a 2σ draw leaves ±300 m.
    Asserted: every error inside 4σ of that closed form, and the spread well above the
    correlated model's."""
    errs = _od_spread(s3_truth, False, range(20))
    print(f"\nDOI perilune error, 20 independent OD draws: mean {errs.mean():+.1f} m, std "
          f"{errs.std(ddof=1):.1f} m, min {errs.min():+.1f} m, max {errs.max():+.1f} m")
    bound = (R + 56.3e3) * 0.15 / 1633.5
    assert np.all(np.abs(errs) < 4 * bound)
    assert 40.0 < errs.std(ddof=1) < 1.5 * bound


def test_perilune_sensitivity_matches_closed_form(s3_truth: OdState) -> None:
    """∂r_p/∂Δv = −4 a² v_a / μ ≈ −4.2 km per m/s: the ±300 m box is ±0.07 m/s of Δv."""
    m = plan_doi(s3_truth, gravity="point")
    a = R + 0.5 * (12.6e3 + 100e3)
    closed = -4 * a ** 2 * math.sqrt(MU * (2 / (R + 100e3) - 1 / a)) / MU
    assert m.extras["perilune_m_per_dv_mps"] == pytest.approx(closed, rel=1e-3)
    bumped = Manoeuvre(**{**m.__dict__, "dv_mps": m.dv_mps + 0.01})
    r, v, _ = _fly(s3_truth, bumped, 455.0)
    assert _kepler_apsides(r, v)[0] - 12_600.0 == pytest.approx(0.01 * closed, rel=0.02, abs=2.0)


def test_doi_j2_model_consistent_with_independent_j2(s3_truth: OdState) -> None:
    """Planned with "j2" for the third perilune (the paper's descent pass), flown with the
    test's own J2 (classical component form in the pole frame): third perilune on target to
    ±5 m. Planned with "point" instead, J2 alone moves it by tens to hundreds of m."""
    from groundops.orbits import moon_pole_I

    k = moon_pole_I(s3_truth.t_ns)
    x = np.cross([0.0, 0.0, 1.0], k)
    x /= np.linalg.norm(x)
    rot = np.array([x, np.cross(k, x), k])  # rows: pole-frame axes in I
    j2, rj = 2.032236e-4, 1738.0e3

    def acc_j2(r: np.ndarray) -> np.ndarray:
        xp, yp, zp = rot @ r
        rn = np.linalg.norm(r)
        c = -1.5 * j2 * MU * rj ** 2 / rn ** 5
        s = 5 * zp ** 2 / rn ** 2
        a_p = np.array([c * xp * (1 - s), c * yp * (1 - s), c * zp * (3 - s)])
        return _acc_point(r) + rot.T @ a_p

    span = 2.6 * 6816.0
    m = plan_doi(s3_truth, gravity="j2", perilune_pass=3)
    r, v, _ = _fly(s3_truth, m, 455.0, acc_j2)
    hp3 = _min_radius(r, v, span, acc_j2, nth=3) - R
    mp = plan_doi(s3_truth, gravity="point", perilune_pass=3)
    r, v, _ = _fly(s3_truth, mp, 455.0, acc_j2)
    hp3_point = _min_radius(r, v, span, acc_j2, nth=3) - R
    print(f"\nthird perilune in J2: planned with j2 {hp3 - 12600:+.1f} m, with point mass "
          f"{hp3_point - 12600:+.1f} m")
    assert abs(hp3 - 12_600.0) < 5.0
    assert abs(m.perilune_alt_m - 12_600.0) < 0.5
    assert abs(hp3_point - 12_600.0) > 20.0


def test_doi_against_the_truth_gravity_field(s3_truth: OdState) -> None:
    """The truth's field (GRGM1200A degree 20, onboard_sim.gravity) flown by the test's RK4:
    planned with "grgm1200a" the first perilune is on 12.6 km to ±5 m; planned with "j2" it is
    off by tens to a few hundred m (the expected error the module docstring states)."""
    from onboard_sim.gravity import SphericalHarmonicGravity

    field = SphericalHarmonicGravity(s3_truth.t_ns, 20)
    clock = {"t": 0.0}  # the field rotates with the Moon: feed it the flight time

    def acc_sh(r: np.ndarray) -> np.ndarray:
        return np.array(field.acceleration(float(r[0]), float(r[1]), float(r[2]), clock["t"]))

    out = {}
    for model in ("grgm1200a", "j2"):
        m = plan_doi(s3_truth, gravity=model)
        # The clock is advanced per RK4 step (held within a step: the Moon turns 1e-5 rad).
        r, v = np.array(s3_truth.r_I_m), np.array(s3_truth.v_I_mps)
        t_ign = (m.start_obt_ns - s3_truth.t_ns) / 1e9
        n = math.ceil(t_ign / 5.0)
        for k in range(n):
            clock["t"] = k * t_ign / n
            r, v, _ = _rk4(r, v, 1.0, t_ign / n, acc_sh)
        c = ISP_MAIN * G0
        t_burn = 455.0 * c / F_MAIN * (1.0 - math.exp(-m.dv_mps / c))
        mass, nb = 455.0, math.ceil(t_burn / 0.5)
        for k in range(nb):
            clock["t"] = t_ign + k * t_burn / nb
            r, v, mass = _rk4(r, v, mass, t_burn / nb, acc_sh, F_MAIN * np.array(m.dir_I),
                              F_MAIN / c)
        t = t_ign + t_burn
        radii = []
        for _ in range(int(0.7 * 6816.0 / 5.0)):
            clock["t"] = t
            r, v, _ = _rk4(r, v, 1.0, 5.0, acc_sh)
            t += 5.0
            radii.append(np.linalg.norm(r))
        i = int(np.argmin(radii))
        y0, y1, y2 = radii[i - 1], radii[i], radii[i + 1]
        out[model] = y1 - 0.125 * (y0 - y2) ** 2 / (y0 - 2 * y1 + y2) - R - 12_600.0
    print(f"\nfirst perilune in the degree-20 field: planned with grgm1200a "
          f"{out['grgm1200a']:+.1f} m, with j2 {out['j2']:+.1f} m")
    assert abs(out["grgm1200a"]) < 5.0
    assert 5.0 < abs(out["j2"]) < 400.0


def test_doi_perilune_direction_and_pass(s3_truth: OdState) -> None:
    """With perilune_dir_I the burn is re-timed so the perilune lies along that direction
    (to 0.001 rad), still at 12.6 km."""
    r0, v0 = np.array(s3_truth.r_I_m), np.array(s3_truth.v_I_mps)
    h = np.cross(r0, v0)
    h /= np.linalg.norm(h)
    target = np.cross(h, r0 / np.linalg.norm(r0))  # 90° ahead of the start
    m = plan_doi(s3_truth, gravity="point", perilune_dir_I=tuple(target))
    r, v, t_end = _fly(s3_truth, m, 455.0)
    t_peri = (m.perilune_obt_ns - s3_truth.t_ns) / 1e9 - t_end
    rp, _vp = _coast(r, v, t_peri, dt=1.0)
    assert math.acos(np.clip(rp @ target / np.linalg.norm(rp), -1, 1)) < 1e-3
    assert _kepler_apsides(r, v)[0] == pytest.approx(12_600.0, abs=5.0)
    # Burn half an orbit before: apolune opposite the perilune.
    assert (m.perilune_obt_ns - m.centre_obt_ns) / 1e9 == pytest.approx(0.5 * 6816.8, abs=20)


# --- POI and CRC ------------------------------------------------------------------------------


def test_poi_from_capture_orbit() -> None:
    """POI from the exact S1 state: apolune 2000 km (±50 m), perilune kept at 100 km (±10 km),
    finite-burn Δv 0–1 % above the impulsive 201.9 m/s, burn centred on the perilune."""
    s = build_scenario("capture", np.random.default_rng(0))
    truth = OdState(s.epoch_ns, s.state[0:3], s.state[3:6])
    mass = s.vehicle.dry_mass_kg + s.vehicle.propellant_kg
    m = plan_poi(truth, gravity="point", mass_kg=mass)
    r, v, _ = _fly(truth, m, mass)
    hp, ha, _ = _kepler_apsides(r, v)
    print(f"\nPOI: dv {m.dv_mps:.3f} m/s (impulsive {m.impulsive_dv_mps:.3f}), "
          f"{m.duration_s:.1f} s, orbit {hp / 1e3:.3f} x {ha / 1e3:.3f} km")
    assert abs(ha - 2000e3) < 50.0
    assert abs(hp - 100e3) < 10e3
    assert 0.0 < m.dv_mps / m.impulsive_dv_mps - 1.0 < 0.01
    assert m.impulsive_dv_mps == pytest.approx(201.9, abs=0.1)
    centre = (m.centre_obt_ns - s.epoch_ns) / 1e9
    assert centre == pytest.approx(s.extras["next_perilune_s"], abs=1.0)


def test_crc_from_parking_orbit() -> None:
    """CRC from the exact S2 state: a = R + 100 km (±10 m), a·e < 50 m (100 × 100 km within
    ±50 m), Δv 0–1 % above the impulsive 258.0 m/s."""
    s = build_scenario("parking", np.random.default_rng(0))
    truth = OdState(s.epoch_ns, s.state[0:3], s.state[3:6])
    mass = s.vehicle.dry_mass_kg + s.vehicle.propellant_kg
    m = plan_crc(truth, gravity="point", mass_kg=mass)
    r, v, _ = _fly(truth, m, mass)
    hp, ha, ae = _kepler_apsides(r, v)
    print(f"\nCRC: dv {m.dv_mps:.3f} m/s (impulsive {m.impulsive_dv_mps:.3f}), "
          f"{m.duration_s:.1f} s, orbit {hp / 1e3:.3f} x {ha / 1e3:.3f} km")
    assert abs(0.5 * (hp + ha) - 100e3) < 10.0
    assert ae < 50.0
    assert 0.0 < m.dv_mps / m.impulsive_dv_mps - 1.0 < 0.01
    assert m.impulsive_dv_mps == pytest.approx(258.0, abs=0.1)


def test_nominal_masses_match_scenarios() -> None:
    """Default planning masses are the masses of the scenario each burn starts from."""
    for name, scen in (("POI", "capture"), ("CRC", "parking"), ("DOI", "lunar-orbit")):
        veh = build_scenario(scen, np.random.default_rng(0)).vehicle
        assert NOMINAL_MASS_KG[name] == pytest.approx(veh.dry_mass_kg + veh.propellant_kg,
                                                      abs=0.05)


# --- OD errors --------------------------------------------------------------------------------


@pytest.mark.parametrize("correlated", [True, False])
def test_od_error_statistics_in_ric(s3_truth: OdState, correlated: bool) -> None:
    """4000 draws: per-axis RIC standard deviations within 5 % of the paper's (the standard
    error of a std over 4000 samples is 1.1 %), means within 4 standard errors of 0, epoch
    unchanged. Correlated model: corr(δs_I, δv_R) = corr(δr_R, δv_I) = −1, the others 0
    (±0.07, 4.5 standard errors); independent model: all correlations 0 (±0.07)."""
    rng = np.random.default_rng(42)
    r0, v0 = np.array(s3_truth.r_I_m), np.array(s3_truth.v_I_mps)
    rh = r0 / np.linalg.norm(r0)
    ch = np.cross(r0, v0) / np.linalg.norm(np.cross(r0, v0))
    basis = np.array([rh, np.cross(ch, rh), ch])
    n = 4000
    dr = np.empty((n, 3))
    dv = np.empty((n, 3))
    for i in range(n):
        od = od_from_truth(s3_truth, rng, correlated=correlated)
        assert od.t_ns == s3_truth.t_ns
        dr[i] = basis @ (np.array(od.r_I_m) - r0)
        dv[i] = basis @ (np.array(od.v_I_mps) - v0)
    for data, sig in ((dr, OD_SIGMA_POS_RIC_M), (dv, OD_SIGMA_VEL_RIC_MPS)):
        sig = np.array(sig)
        assert np.all(np.abs(data.std(axis=0, ddof=1) / sig - 1.0) < 0.05)
        assert np.all(np.abs(data.mean(axis=0)) < 4 * sig / math.sqrt(n))
    corr = np.corrcoef(np.hstack([dr, dv]).T)
    expected = np.eye(6)
    if correlated:
        expected[1, 3] = expected[3, 1] = expected[0, 4] = expected[4, 0] = -1.0
    assert np.allclose(corr, expected, atol=0.07)
    assert OD_SIGMA_POS_RIC_M == (7.5, 160.0, 35.0)
    assert OD_SIGMA_VEL_RIC_MPS == (0.15, 0.006, 0.078)


def test_od_from_truth_inputs_and_seed_determinism() -> None:
    """A Spacecraft.truth()-style dict and a tuple give the same OD draw as an OdState."""
    truth = {"time_ns": 5_000_000_000, "epoch_ns": 1_797_120_000_000_000_000,
             "r_BM_I_m": [1837.4e3, 0.0, 0.0], "v_BM_I_mps": [0.0, 1633.5, 0.0]}
    a = od_from_truth(truth, np.random.default_rng(3))
    b = od_from_truth((1_797_120_005_000_000_000, truth["r_BM_I_m"], truth["v_BM_I_mps"]),
                      np.random.default_rng(3))
    assert a == b
    assert a.t_ns == 1_797_120_005_000_000_000
    assert OdState.from_dict(a.as_dict()) == a


# --- API and telecommand arguments ------------------------------------------------------------


def test_manoeuvre_telecommand_args_and_json(s3_truth: OdState) -> None:
    """DV_CONFIGURE / DV_START arguments as the lead's commands take them; as_dict is JSON;
    the burn attitude puts +Z_B on dir_I with +X_B towards the orbit normal (the Sun)."""
    m = plan("DOI", s3_truth, gravity="point")
    args = m.to_dv_configure_args()
    assert set(args) == {"engine", "dv_mps", "dir_x", "dir_y", "dir_z", "end_mode",
                         "max_duration_s", "settle_s", "attitude_ref"}
    assert args["engine"] == "MAIN" and args["end_mode"] == "DV"
    assert args["attitude_ref"] == "INERTIAL"
    assert math.hypot(args["dir_x"], args["dir_y"], args["dir_z"]) == pytest.approx(1.0)
    assert m.duration_s < args["max_duration_s"] < 1.2 * m.duration_s + 1.0
    start = m.to_dv_start_args()
    assert set(start) == {"start_obt_s"}
    assert start["start_obt_s"] == pytest.approx(m.start_obt_ns / 1e9, abs=1e-6)
    d = json.loads(json.dumps(m.as_dict()))
    assert d["name"] == "DOI" and d["dv_configure_args"] == args
    from scipy.spatial.transform import Rotation

    w, x, y, z = m.q_BI
    rot = Rotation.from_quat([x, y, z, w])
    assert np.allclose(rot.apply([0.0, 0.0, 1.0]), m.dir_I, atol=1e-12)
    h = np.cross(s3_truth.r_I_m, s3_truth.v_I_mps)
    h /= np.linalg.norm(h)
    assert rot.apply([1.0, 0.0, 0.0]) @ h > 0.9999
    assert plan("doi", s3_truth, gravity="point").dv_mps == m.dv_mps


def test_plan_rejects_bad_requests_with_actionable_messages(s3_truth: OdState) -> None:
    """Unknown manoeuvre, unknown option, a burn too soon, an unreachable target: PlannerError
    saying what to change."""
    with pytest.raises(PlannerError, match="poi, crc, doi"):
        plan("loi", s3_truth)
    with pytest.raises(PlannerError, match="target_perilune_alt_m"):
        plan("doi", s3_truth, target_perilune_alt=12e3)
    with pytest.raises(PlannerError, match="min_lead_s"):
        plan_doi(s3_truth, burn_centre_obt_ns=s3_truth.t_ns + 60 * 10**9)
    with pytest.raises(PlannerError, match="only lowers the perilune"):
        plan_doi(s3_truth, target_perilune_alt_m=150e3)
    with pytest.raises(PlannerError, match="engine"):
        plan_doi(s3_truth, engine="ION")
    with pytest.raises(PlannerError, match="lowers the apolune"):
        plan_poi(s3_truth)
    with pytest.raises(PlannerError, match="mass_kg must be a number"):
        plan("doi", s3_truth, mass_kg="heavy")
    # JSON-shaped input (what the HTTP endpoint passes) is accepted as is.
    m = plan("doi", s3_truth.as_dict(), gravity="point", perilune_pass=1, mass_kg=455,
             sun_I=[0.0, 0.0, 1.0])
    assert m.perilune_alt_m == pytest.approx(12_600.0, abs=0.5)
