"""LLRF and SLRF truth sensors: geometry against closed forms, ranges and limits, noise
statistics, the sample grid with repeated stamps, power and failure."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard_sim.environment import R_MOON_M, moon_pa_from_i
from onboard_sim.frames import dcm_to_q, q_from_rotvec, q_mul
from onboard_sim.rangefinders import (
    NO_DATA,
    SLRF_POSITIONS_B_M,
    STATUS_BIT_FAULT,
    STATUS_OK,
    Llrf,
    Slrf,
    llrf_config,
    make_llrfs,
    make_slrfs,
    read_all,
)
from onboard_sim.terrain import DEFAULT_EPOCH_NS, PlaneTerrain, default_site, flat_terrain

SITE = default_site()
FLAT = flat_terrain(SITE)
T_NS = 3_400 * 10**9
M = moon_pa_from_i(DEFAULT_EPOCH_NS + T_NS)
RHO = R_MOON_M + SITE.elevation_m


def _pose(h: float, rotvec_site: tuple[float, float, float] = (0.0, 0.0, 0.0),
          e: float = 0.0, n: float = 0.0, m=M):
    """CoM ``h`` above the site surface point at ENU (e, n); body axes X=E, Y=N, Z=U, then
    rotated by ``rotvec_site`` (rad, site ENU axes). Returns (r_BM_I, q_BI)."""
    U, E, N = np.array(SITE.up_M), np.array(SITE.east_M), np.array(SITE.north_M)
    r_M = np.array(SITE.M_from_enu(e, n, h))
    C_MB_level = np.column_stack([E, N, U])  # body → M
    q_level_M = dcm_to_q(C_MB_level.tolist())
    # rotation about site ENU axes expressed in M
    rv = np.column_stack([E, N, U]) @ np.array(rotvec_site)
    q_BM = q_mul(q_from_rotvec(tuple(rv)), q_level_M)
    mt = np.array(m).T
    r_I = mt @ r_M
    q_MI = dcm_to_q(mt.tolist())  # M axes in I
    return tuple(r_I), q_mul(q_MI, q_BM)


def _rng(seed: int) -> np.random.Generator:
    return np.random.default_rng(seed)


# --- geometry ---------------------------------------------------------------------------------


def test_slrf_level_over_flat_ground_reads_height_minus_mount_depth() -> None:
    """Level vehicle, CoM h above flat ground: each SLRF (0.60 m below the CoM, looking along
    −Z) reads h − 0.60 (within 1e-3 m: the 1 m lever arm changes the sphere by 3e-7 m)."""
    r, q = _pose(50.0)
    for u in make_slrfs(np.random.SeedSequence(1)):
        assert u.true_range_m(r, q, M, FLAT) == pytest.approx(50.0 - 0.60, abs=1e-3)
    # with the CoM 2 cm up and 5 mm off axis (lever arm)
    u = Slrf(1, _rng(0))
    assert u.true_range_m(r, q, M, FLAT, cm_B_m=(0.005, 0.0, 0.02)) == pytest.approx(
        50.0 - 0.62, abs=1e-3)


@pytest.mark.parametrize("theta_deg", [5.0, 15.0, 30.0])
def test_slrf_ranges_when_tilted_follow_the_closed_form(theta_deg: float) -> None:
    """Tilt θ about body X (site east): a unit at body (x, y, z) sits at height
    h + y sin θ + z cos θ and looks θ off nadir, so it reads (h + y sin θ + z cos θ)/cos θ
    (flat ground; curvature < 1e-3 m at 40 m)."""
    th = math.radians(theta_deg)
    h = 40.0
    r, q = _pose(h, (th, 0.0, 0.0))
    for i, u in enumerate(make_slrfs(np.random.SeedSequence(2))):
        _, y, z = SLRF_POSITIONS_B_M[i]
        expect = (h + y * math.sin(th) + z * math.cos(th)) / math.cos(th)
        assert u.true_range_m(r, q, M, FLAT) == pytest.approx(expect, abs=1e-3)


def test_llrf_boresight_is_canted_30_deg_and_reads_h_over_cos30() -> None:
    """Vertical attitude at 45 m over flat ground: the LLRF, 0.55 m below the CoM, reads
    (45 − 0.55) / cos 30° (within 1e-3 m); at 10 km the range is the exact ray-sphere
    distance, several metres longer than h / cos 30° because of the curvature."""
    c = llrf_config(1)
    assert c.boresight_B == pytest.approx((0.0, 0.5, -math.sqrt(3) / 2))
    u = Llrf(1, _rng(0), powered=True)
    r, q = _pose(45.0)
    expect = (45.0 - 0.55) / math.cos(math.radians(30))
    assert u.true_range_m(r, q, M, FLAT) == pytest.approx(expect, abs=1e-3)
    r, q = _pose(10_000.0)
    o, d = u.ray_M(r, q, M)
    o, d = np.array(o), np.array(d)
    b = float(o @ d)
    exact = -b - math.sqrt(b * b - (float(o @ o) - RHO ** 2))
    got = u.true_range_m(r, q, M, FLAT)
    assert got == pytest.approx(exact, abs=1e-3)
    assert got - (10_000.0 - 0.55) / math.cos(math.radians(30)) > 3.0


def test_llrf_over_a_sloped_plane_matches_ray_plane_intersection() -> None:
    plane = PlaneTerrain(SITE, 10.0, downhill_azimuth_deg=0.0)
    u = Llrf(2, _rng(0), powered=True)
    for h, rv in ((300.0, (0.0, 0.0, 0.0)), (2000.0, (0.2, 0.0, 0.5)), (6000.0, (-0.3, 0.1, 2.0))):
        r, q = _pose(h, rv)
        o, d = u.ray_M(r, q, M)
        assert u.true_range_m(r, q, M, plane) == pytest.approx(plane.ray_plane_range_M(o, d),
                                                               abs=1e-4)


def test_llrf_sees_the_ground_ahead_in_the_braking_attitude() -> None:
    """Braking attitude (thrust axis pitched φ = 20° up from retrograde, +X_B on the orbit
    normal) 8 km over flat ground: the boresight looks 30° + φ below the horizontal, so the
    range is the ray-sphere distance for that depression (≈ h / sin 50°) and within 16 km;
    rolled 180° (+X_B against the normal) it looks above the horizon: no return."""
    phi = math.radians(20.0)
    az = math.radians(182.0)
    U, E, N = np.array(SITE.up_M), np.array(SITE.east_M), np.array(SITE.north_M)
    fwd = math.sin(az) * E + math.cos(az) * N
    z_b = math.sin(phi) * U - math.cos(phi) * fwd
    for sign, expect_hit in ((1.0, True), (-1.0, False)):
        x_b = sign * np.cross(U, fwd)  # orbit normal = r × v
        y_b = np.cross(z_b, x_b)
        C_MB = np.column_stack([x_b, y_b, z_b])
        r_M = np.array(SITE.M_from_enu(0.0, 0.0, 8000.0))
        mt = np.array(M).T
        r_I = tuple(mt @ r_M)
        q_BI = dcm_to_q((mt @ C_MB).tolist())
        u = Llrf(1, _rng(0), powered=True)
        got = u.true_range_m(r_I, q_BI, M, FLAT)
        if not expect_hit:
            assert got is None
            continue
        o, d = (np.array(v) for v in u.ray_M(r_I, q_BI, M))
        depression = math.degrees(math.asin(-float(d @ U)))
        assert depression == pytest.approx(50.0, abs=1e-6)
        b = float(o @ d)
        assert got == pytest.approx(-b - math.sqrt(b * b - (float(o @ o) - RHO ** 2)), abs=1e-3)
        assert got == pytest.approx(8000.0 / math.sin(math.radians(50.0)), rel=0.01)


def test_out_of_range_gives_no_return() -> None:
    """LLRF beyond 16 km and below its 20 m minimum; SLRF beyond 100 m: None, reading
    invalid but stamped."""
    ll = Llrf(1, _rng(0), powered=True)
    r, q = _pose(14_500.0)  # slant ≈ 16.75 km
    assert ll.true_range_m(r, q, M, FLAT) is None
    rd = ll.read(T_NS, r, q, M, FLAT)
    assert (rd.range_m, rd.valid, rd.t_ns) == (None, False, T_NS)
    r, q = _pose(15.0)
    assert ll.true_range_m(r, q, M, FLAT) is None
    sl = Slrf(1, _rng(0))
    r, q = _pose(101.0)  # 100.4 m from the unit
    assert sl.true_range_m(r, q, M, FLAT) is None
    r, q = _pose(99.0)
    assert sl.true_range_m(r, q, M, FLAT) == pytest.approx(98.4, abs=1e-3)


# --- noise and timing ---------------------------------------------------------------------------


@pytest.mark.parametrize("kind,sigma,n", [("LLRF", 1.0 / 3.0, 1500), ("SLRF", 0.2 / 3.0, 3000)])
def test_noise_statistics(kind: str, sigma: float, n: int) -> None:
    """Mean within 4 standard errors of the true range, sample σ within 5 % (≈ 3 standard
    errors of σ) of the stated 1σ; 99.7 % of samples within the paper's ±1 m / ±0.2 m."""
    h = 80.0
    r, q = _pose(h)
    u = Llrf(1, _rng(7), powered=True) if kind == "LLRF" else Slrf(3, _rng(8))
    truth = u.true_range_m(r, q, M, FLAT)
    period = u._period_ns
    vals = np.array([u.read(k * period, r, q, M, FLAT).range_m for k in range(n)])
    assert abs(vals.mean() - truth) < 4 * sigma / math.sqrt(n)
    assert vals.std(ddof=1) == pytest.approx(sigma, rel=0.05)
    assert np.mean(np.abs(vals - truth) <= 3 * sigma) > 0.99


def test_samples_on_their_grid_and_repeat_stamps_between() -> None:
    """Read at the 10 Hz FSW rate for 3.05 s: the LLRF gives one new sample per second
    (stamps 0, 1, 2, 3 s), returning the same reading in between; the SLRFs one per 0.1 s."""
    ll = Llrf(1, _rng(1), powered=True)
    sl = Slrf(1, _rng(2))
    r, q = _pose(60.0)
    seen_l, seen_s = [], []
    for k in range(31):
        t = k * 100_000_000
        a = ll.read(t, r, q, M, FLAT)
        b = sl.read(t, r, q, M, FLAT)
        assert a.t_ns == (t // 10**9) * 10**9 and b.t_ns == t
        seen_l.append(a)
        seen_s.append(b)
    assert len({id(x) for x in seen_l}) == 4
    assert seen_l[1] is seen_l[0] and seen_l[10] is not seen_l[9]
    assert len({x.t_ns for x in seen_s}) == 31


def test_power_and_failure() -> None:
    """LLRFs start unpowered: NO_DATA (no stamp). Powered: valid. Failed between samples:
    invalid at once, stamped at the failure; restored: valid again at the next sample. A
    failed SLRF gives invalid readings. The noise stream advances once per sample whatever
    the validity, so later samples are the same as without the failure."""
    r, q = _pose(500.0)
    ll1, ll2 = make_llrfs(np.random.SeedSequence(5))
    assert ll1.read(0, r, q, M, FLAT) is NO_DATA
    ll1.set_power(True)
    ll2.set_power(True)
    a = ll1.read(0, r, q, M, FLAT)
    assert a.valid and a.t_ns == 0
    ll2.read(0, r, q, M, FLAT)
    ll1.failed = True
    b = ll1.read(300_000_000, r, q, M, FLAT)
    assert (b.range_m, b.valid, b.t_ns) == (None, False, 300_000_000)
    assert a.status == STATUS_OK and b.status == STATUS_BIT_FAULT   # the unit flags itself
    assert ll1.read(1_000_000_000, r, q, M, FLAT).valid is False
    ll2.read(1_000_000_000, r, q, M, FLAT)
    ll1.failed = False
    assert ll1.read(1_500_000_000, r, q, M, FLAT).valid is False  # held until the next sample
    c1 = ll1.read(2_000_000_000, r, q, M, FLAT)
    c2 = ll2.read(2_000_000_000, r, q, M, FLAT)
    assert c1.valid and c1.t_ns == 2_000_000_000
    # unit 1 failed for one sample but drew its deviate: its third sample's noise is the third
    # draw of its own stream, the same as an unfailed twin built from the same seed
    twin, _ = make_llrfs(np.random.SeedSequence(5))
    twin.set_power(True)
    for t in (0, 1_000_000_000, 2_000_000_000):
        last = twin.read(t, r, q, M, FLAT)
    assert last.range_m == c1.range_m
    assert c2.range_m != c1.range_m  # independent streams
    ll1.set_power(False)
    assert ll1.read(2_100_000_000, r, q, M, FLAT) is NO_DATA
    slrfs = make_slrfs(np.random.SeedSequence(6))
    slrfs[2].failed = True
    out = read_all(slrfs, 0, *_pose(30.0), M, FLAT)
    assert [x.valid for x in out] == [True, True, False, True]


def test_silent_and_biased_llrfs_keep_a_clean_status_word() -> None:
    """The faults the unit's built-in test misses: silent (no returns, status OK, at once) and
    biased (valid ranges ``bias_m`` long, status OK); the same noise draws as a healthy twin,
    so the bias is exact; both removed, the readings are the healthy twin's."""
    r, q = _pose(500.0)
    unit, _ = make_llrfs(np.random.SeedSequence(7))
    twin, _ = make_llrfs(np.random.SeedSequence(7))
    unit.set_power(True)
    twin.set_power(True)
    a = unit.read(0, r, q, M, FLAT)
    twin.read(0, r, q, M, FLAT)
    unit.silent = True
    b = unit.read(200_000_000, r, q, M, FLAT)
    assert a.valid and (b.valid, b.range_m, b.t_ns, b.status) == (False, None, 200_000_000,
                                                                  STATUS_OK)
    unit.silent, unit.bias_m = False, 250.0
    c, ct = unit.read(1_000_000_000, r, q, M, FLAT), twin.read(1_000_000_000, r, q, M, FLAT)
    assert c.valid and c.status == STATUS_OK
    assert math.isclose(c.range_m - ct.range_m, 250.0, abs_tol=1e-9)
    unit.bias_m = 0.0
    d, dt = unit.read(2_000_000_000, r, q, M, FLAT), twin.read(2_000_000_000, r, q, M, FLAT)
    assert d == dt
