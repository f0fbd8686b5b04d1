"""Terrain truth: site choice, determinism, ray casting against closed forms, slope, the onboard
coarse copy and its CRC, Moon rotation interpolation."""

from __future__ import annotations

import math
import zlib

import numpy as np
import pytest

from onboard_sim.environment import OMEGA_MOON_RAD_S, R_MOON_M, moon_pa_from_i
from onboard_sim.terrain import (
    DEFAULT_EPOCH_NS,
    DEFAULT_TRACK_AZIMUTH_DEG,
    GridPatch,
    LandingSite,
    MoonFrame,
    PlaneTerrain,
    Terrain,
    TerrainConfig,
    crater_profile,
    default_site,
    default_terrain,
    flat_terrain,
    generate_terrain,
    onboard_terrain_model,
    site_for_descent_orbit,
)

SITE = default_site()
# A small terrain for generator checks (fast): 60 km strip, 1 km site patch.
SMALL = TerrainConfig(strip_uprange_m=50e3, strip_downrange_m=10e3, strip_half_width_m=8e3,
                      strip_taper_m=2e3, strip_craters=3, strip_crater_keepout_m=2e3,
                      site_half_size_m=500.0, site_taper_m=100.0, site_craters=5,
                      site_crater_d_m=(10.0, 60.0), site_clear_radius_m=40.0,
                      site_levels=None)


def _ray_sphere(o: np.ndarray, d: np.ndarray, radius: float) -> float:
    """Nearest positive intersection of the ray o + t d (|d| = 1) with a sphere (closed form)."""
    b = float(o @ d)
    c = float(o @ o) - radius * radius
    return -b - math.sqrt(b * b - c)


def _down_ray(site: LandingSite, h: float, off_nadir_deg: float, az_deg: float = 0.0
              ) -> tuple[np.ndarray, np.ndarray]:
    """Origin ``h`` above the site surface point, direction ``off_nadir_deg`` from nadir,
    leaning towards azimuth ``az_deg``."""
    U, E, N = (np.array(v) for v in (site.up_M, site.east_M, site.north_M))
    a, z = math.radians(off_nadir_deg), math.radians(az_deg)
    d = -math.cos(a) * U + math.sin(a) * (math.sin(z) * E + math.cos(z) * N)
    return np.array(site.r_M) + h * U, d


# --- site ------------------------------------------------------------------------------------


def test_default_site_is_under_the_descent_track_800_km_past_the_perilune() -> None:
    """The constants of default_site() are what the documented construction gives at the
    default epoch (to 1e-4°, ~3 m), the track runs south, and the site is mare-low (paper:
    15 km above the site at a 12.6 km perilune)."""
    site, az = site_for_descent_orbit(DEFAULT_EPOCH_NS)
    d = default_site()
    assert d.lat_deg == pytest.approx(site.lat_deg, abs=1e-4)
    assert d.lon_deg == pytest.approx(site.lon_deg, abs=1e-4)
    assert az == pytest.approx(DEFAULT_TRACK_AZIMUTH_DEG, abs=0.01)
    assert 170.0 < az < 190.0
    assert d.elevation_m == pytest.approx(12.6e3 - 15.0e3)


def test_site_frames_round_trip() -> None:
    """ENU and map coordinates invert exactly; near the site the two agree to the documented
    h·θ (map coordinates are the radial projection)."""
    s = SITE
    p = s.M_from_enu(123.0, -456.0, 78.0)
    assert s.enu_from_M(p) == pytest.approx((123.0, -456.0, 78.0), abs=1e-6)
    q = s.M_from_map(1500.0, -800.0, -2390.0)
    e, n = s.map_from_M(q)
    assert (e, n) == pytest.approx((1500.0, -800.0), abs=1e-6)
    assert math.dist(q, (0.0, 0.0, 0.0)) == pytest.approx(R_MOON_M - 2390.0, abs=1e-6)
    # a point 150 m above the ENU offset (300, 400): map coords within 150 m · (500 m / R)
    e, n = s.map_from_M(s.M_from_enu(300.0, 400.0, 150.0))
    assert math.hypot(e - 300.0, n - 400.0) < 150.0 * 500.0 / R_MOON_M * 1.1 + 1e-6
    with pytest.raises(ValueError, match="far hemisphere"):
        s.map_from_M(tuple(-x for x in s.r_M))


# --- determinism and structure ------------------------------------------------------------------


def test_same_seed_same_terrain_other_seed_differs() -> None:
    a = generate_terrain(SITE, SMALL, seed=3)
    b = generate_terrain(SITE, SMALL, seed=3)
    c = generate_terrain(SITE, SMALL, seed=4)
    for pa, pb in zip(a.patches, b.patches):
        assert np.array_equal(pa.values, pb.values)
    assert a.crc32() == b.crc32()
    assert not np.array_equal(a.patches[0].values, c.patches[0].values)
    assert not np.array_equal(a.patches[1].values, c.patches[1].values)
    assert a.crc32() != c.crc32()
    assert default_terrain(0) is default_terrain(0)  # cached


def test_default_terrain_is_mare_like_and_the_site_landable() -> None:
    """Site at its elevation exactly; relief along the track of order 100 m; gentle slopes at
    the 5 m scale (RMS < 6°), < 10° within 60 m of the site (no crater of 40 m or more within
    80 m); nested 5 m / 0.5 m / 5 cm site levels with Hartmann craters and a boulder field;
    most 3 m footprints near the site within the landing limits; bounded heights."""
    t = default_terrain(0)
    assert t.height_m(0.0, 0.0) == SITE.elevation_m
    strip, site, fine, detail = t.patches
    assert [p.spacing_m for p in (site, fine, detail)] == [5.0, 0.5, 0.05]
    assert detail.nx == detail.ny == 4001 and detail.values.dtype == np.float32
    assert 50.0 < float(np.std(strip.values)) < 300.0
    rng = np.random.default_rng(5)
    pts = rng.uniform(-2000.0, 2000.0, (400, 2))
    slopes = np.array([t.slope_deg(e, n, 5.0) for e, n in pts])
    assert math.sqrt(float(np.mean(slopes ** 2))) < 6.0
    near = [t.slope_deg(r * math.cos(a), r * math.sin(a), 5.0)
            for r in (0.0, 20.0, 40.0, 60.0) for a in np.linspace(0, 2 * math.pi, 8)]
    assert max(near) < 10.0
    assert len(t.craters["strip"]) == 12
    assert len(t.craters["site"]) > 500 and len(t.craters["site_fine"]) > 500
    assert min(c[2] for c in t.craters["site_fine"]) >= 3.9 / 2
    assert 30 <= len(t.boulders_en) <= 150        # 0.002 m⁻² above 1.5 m on (2 × 90 m)²
    hz = t.footprint_hazards(rng.uniform(-80, 80, 1000), rng.uniform(-80, 80, 1000))
    assert 0.8 < float(hz["safe"].mean()) < 0.99
    assert t.min_height_m <= float(t.heights_m(pts[:, 0], pts[:, 1]).min())
    assert t.max_height_m >= float(t.heights_m(pts[:, 0], pts[:, 1]).max())


def test_height_at_M_matches_height_m_and_far_points_use_the_datum() -> None:
    t = default_terrain(0)
    for e, n in ((0.0, 0.0), (1234.5, -987.6), (-3.0e4, 4.0e5), (2.0e3, -2.9e4)):
        r = t.site.M_from_map(e, n, 5000.0)
        assert t.height_at_M(r) == pytest.approx(t.height_m(e, n), abs=1e-9)
        assert t.altitude_M(r) == pytest.approx(5000.0 - t.height_m(e, n), abs=1e-6)
    anti = tuple(-x for x in t.site.r_M)
    assert t.height_at_M(anti) == SITE.elevation_m
    assert t.covers_map(0.0, 0.0) and not t.covers_map(0.0, 2e6)


def test_crater_profile_closed_form() -> None:
    """Bottom −d at the centre, rim +hr at r = a (continuous from both sides), 0 at r ≥ 3a."""
    a, d, hr = 100.0, 20.0, 4.0
    z = crater_profile(np.array([0.0, a - 1e-9, a + 1e-9, 3 * a, 5 * a]), a, d, hr)
    assert z == pytest.approx([-d, hr, hr, 0.0, 0.0], abs=1e-6)


# --- ray casting ---------------------------------------------------------------------------------


@pytest.mark.parametrize("h,ang", [(50.0, 0.0), (50.0, 30.0), (1000.0, 30.0), (1.2e4, 30.0),
                                   (1.2e4, 60.0), (3.0, 45.0)])
def test_ray_on_flat_terrain_equals_the_sphere_intersection(h: float, ang: float) -> None:
    """Flat terrain is the sphere R + elevation: the cast equals the closed-form ray-sphere
    distance within 1e-3 m; at 50 m it is also h / cos(angle) within 1e-3 m (curvature
    2.4e-4 m there)."""
    t = flat_terrain(SITE)
    o, d = _down_ray(SITE, h, ang, 40.0)
    got = t.ray_range_M(o, d, 40_000.0)
    assert got == pytest.approx(_ray_sphere(o, d, R_MOON_M + SITE.elevation_m), abs=1e-3)
    if h <= 50.0:
        assert got == pytest.approx(h / math.cos(math.radians(ang)), abs=1e-3)


def test_ray_on_a_sloped_plane_matches_the_analytic_intersection() -> None:
    """Rays in many directions at 10 m to 8 km against a 10° plane: the march + regula falsi
    equals the closed-form ray-plane distance within 1e-4 m."""
    t = PlaneTerrain(SITE, 10.0, downhill_azimuth_deg=60.0)
    for h in (10.0, 120.0, 2000.0, 8000.0):
        for ang in (0.0, 20.0, 45.0, 70.0):
            for az in (0.0, 60.0, 150.0, 240.0):
                o, d = _down_ray(SITE, h, ang, az)
                exact = t.ray_plane_range_M(o, d)
                got = t.ray_range_M(o, d, 1e5)
                assert got == pytest.approx(exact, abs=1e-4), (h, ang, az)


def test_ray_out_of_range_upward_and_underground() -> None:
    t = flat_terrain(SITE)
    o, d = _down_ray(SITE, 15_000.0, 30.0)  # 17.3 km slant
    assert t.ray_range_M(o, d, 16_000.0) is None
    assert t.ray_range_M(o, d, 18_000.0) == pytest.approx(
        _ray_sphere(o, d, R_MOON_M + SITE.elevation_m), abs=1e-3)
    assert t.ray_range_M(o, -d, 1e6) is None  # pointing up
    o2, d2 = _down_ray(SITE, -1.0, 0.0)
    assert t.ray_range_M(o2, d2, 100.0) == 0.0


def test_ray_cast_finds_the_first_crossing_over_craters() -> None:
    """Against a brute-force scan of the clearance every 0.25 m: random oblique rays near the
    site's craters hit where the scan first crosses (within 1e-3 m), never a later crossing."""
    t = default_terrain(0)
    rng = np.random.default_rng(11)
    checked = 0
    for cx, cy, a, _, _ in t.craters["site"][:12]:
        e0, n0 = cx, -cy  # site patch axes: x east, y south
        h = float(rng.uniform(5.0, 60.0))
        ang = float(rng.uniform(30.0, 75.0))
        az = float(rng.uniform(0.0, 360.0))
        z = math.radians(az)
        start = t.site.M_from_map(e0 - 1.5 * a * math.sin(z), n0 - 1.5 * a * math.cos(z),
                                  t.height_m(e0 - 1.5 * a * math.sin(z),
                                             n0 - 1.5 * a * math.cos(z)) + h)
        up = np.array(start) / np.linalg.norm(start)
        E, N = np.array(t.site.east_M), np.array(t.site.north_M)
        d = -math.cos(math.radians(ang)) * up + math.sin(math.radians(ang)) * (
            math.sin(z) * E + math.cos(z) * N)
        d /= np.linalg.norm(d)
        got = t.ray_range_M(start, d, 500.0)
        ts = np.arange(0.0, 500.0, 0.25)
        f = np.array([t.altitude_M(np.array(start) + s * d) for s in ts])
        below = np.nonzero(f <= 0.0)[0]
        if len(below) == 0:
            assert got is None or f.min() < 0.05
            continue
        k = int(below[0])
        assert got is not None and ts[k - 1] - 1e-3 <= got <= ts[k] + 1e-3
        checked += 1
    assert checked >= 8


def test_slope_of_a_plane_and_of_the_flat_sphere() -> None:
    """A 10° plane through the site: 10° there; elsewhere the local vertical has turned by
    distance/ρ, so the slope differs by at most that angle."""
    t = PlaneTerrain(SITE, 10.0, 135.0)
    for e, n in ((0.0, 0.0), (40.0, -25.0), (-300.0, 200.0)):
        turn = math.degrees(math.hypot(e, n) / (R_MOON_M + SITE.elevation_m))
        assert abs(t.slope_deg(e, n) - 10.0) <= turn + 1e-3
    assert flat_terrain(SITE).slope_deg(500.0, 500.0) == pytest.approx(0.0, abs=1e-6)


# --- onboard copy -------------------------------------------------------------------------------


def test_coarse_copy_within_the_bilinear_bound_on_smooth_relief() -> None:
    """Waves only (no craters, no site patch): truth on a 250 m grid and the copy on 1 km
    both interpolate the same waves, so |copy − truth| ≤ (1000² + 250²)/8 · Σ A k² (the
    bilinear error bound, per wave ∂²/∂x² + ∂²/∂y² ≤ A k²)."""
    cfg = TerrainConfig(strip_uprange_m=200e3, strip_downrange_m=20e3, strip_half_width_m=20e3,
                        strip_taper_m=1.0, strip_craters=0, site_half_size_m=0.0)
    truth = generate_terrain(SITE, cfg, seed=2)
    copy = truth.coarse_copy(1000.0)
    k = np.arange(cfg.wave_count)
    lam = cfg.wave_max_m * (cfg.wave_min_m / cfg.wave_max_m) ** (k / (cfg.wave_count - 1))
    amp = lam / math.sqrt(float(np.sum(lam ** 2)) / 2.0) * cfg.wave_rms_m
    bound = (1000.0 ** 2 + 250.0 ** 2) / 8.0 * float(np.sum(amp * (2 * math.pi / lam) ** 2))
    rng = np.random.default_rng(1)
    az = math.radians(cfg.track_azimuth_deg)
    x = rng.uniform(-190e3, 10e3, 5000)
    y = rng.uniform(-15e3, 15e3, 5000)
    e, n = x * math.sin(az) + y * math.cos(az), x * math.cos(az) - y * math.sin(az)
    diff = np.abs(copy.heights_m(e, n) - truth.heights_m(e, n))
    assert float(diff.max()) <= bound + 1e-3  # float32 rounding of ~100 m values: 4e-6 m
    assert bound < 5.0  # and the bound itself says "within its resolution"


def test_default_onboard_model_agrees_with_truth_along_the_track() -> None:
    """500 m onboard model vs truth over the descent strip: RMS < 2 m (craters' walls give the
    tail); the 5 m site detail it cannot hold stays at the roughness level (RMS < 3 m)."""
    t = default_terrain(0)
    ob = onboard_terrain_model(1)
    assert ob.patches[0].spacing_m == 500.0
    rng = np.random.default_rng(2)
    az = math.radians(DEFAULT_TRACK_AZIMUTH_DEG)
    x, y = rng.uniform(-1.0e6, 9e4, 20000), rng.uniform(-2.4e4, 2.4e4, 20000)
    e, n = x * math.sin(az) + y * math.cos(az), x * math.cos(az) - y * math.sin(az)
    d = ob.heights_m(e, n) - t.heights_m(e, n)
    assert math.sqrt(float(np.mean(d ** 2))) < 2.0
    e2, n2 = rng.uniform(-2500, 2500, 5000), rng.uniform(-2500, 2500, 5000)
    d2 = ob.heights_m(e2, n2) - t.heights_m(e2, n2)
    assert math.sqrt(float(np.mean(d2 ** 2))) < 3.0
    # the onboard model casts rays too (the FSW predicts LLRF ranges with it)
    o, dr = _down_ray(SITE, 8000.0, 30.0, 0.0)
    assert ob.ray_range_M(o, dr, 16e3) == pytest.approx(t.ray_range_M(o, dr, 16e3), abs=30.0)


def test_crc_is_zlib_of_the_documented_packing_and_stable() -> None:
    """crc32() = zlib.crc32(pack()); pack() has the documented layout; rebuilding from the seed
    gives the same CRC; one changed node changes it; values are float32-exact onboard."""
    t = generate_terrain(SITE, SMALL, seed=9)
    c1 = t.coarse_copy(1000.0)
    c2 = generate_terrain(SITE, SMALL, seed=9).coarse_copy(1000.0)
    assert c1.crc32() == c2.crc32() == zlib.crc32(c1.pack()) & 0xFFFFFFFF
    p = c1.patches[0]
    assert len(c1.pack()) == 28 + 56 + 4 * p.nx * p.ny
    assert np.array_equal(p.values, p.values.astype(np.float32).astype(np.float64))
    v = p.values.copy()
    v[3, 4] += 0.5
    bumped = Terrain(SITE, (GridPatch(v, p.spacing_m, p.x0_m, p.y0_m, p.centre_e_m,
                                      p.centre_n_m, p.azimuth_deg),))
    assert bumped.crc32() != c1.crc32()
    with pytest.raises(KeyError, match="known"):
        onboard_terrain_model(99)


# --- Moon rotation -------------------------------------------------------------------------------


def test_moon_frame_interpolation_and_rate() -> None:
    """Interpolated rotation within 1e-11 of the exact IAU/DE430 matrix (2e-5 m on the
    surface); angular velocity = sidereal rate 2π/27.3216 d within 1 %, along M's z axis."""
    mf = MoonFrame(DEFAULT_EPOCH_NS)
    rng = np.random.default_rng(0)
    for t in rng.integers(0, 10 * 86400 * 10**9, 20):
        t = int(t)
        exact = np.array(moon_pa_from_i(DEFAULT_EPOCH_NS + t))
        assert np.abs(np.array(mf.pa_from_i(t)) - exact).max() < 1e-11
        w_M = exact @ np.array(mf.omega_I(t))
        assert np.linalg.norm(w_M) == pytest.approx(OMEGA_MOON_RAD_S, rel=0.01)
        assert w_M[2] / np.linalg.norm(w_M) > 0.999


# --- issue 7: Hartmann craters, boulders, nested levels, cache, user DTM --------------------------


def test_hartmann_production_function_closed_form_and_continuity() -> None:
    """log N = −2.616 − 3.82 log D below 1.41 km (N per km² per √2 bin, D km); the three
    branches meet at 1.41 and 64 km to < 1 %; the capped density is c·D⁻² where the HPF
    exceeds it (D < 250 m)."""
    from onboard_sim._terrain_synth import (
        crater_bin_edges_m,
        hartmann_bin_counts,
        hartmann_incremental_per_km2,
    )

    assert hartmann_incremental_per_km2(1.0) == pytest.approx(10 ** -2.616)
    assert hartmann_incremental_per_km2(0.1) == pytest.approx(10 ** (-2.616 + 3.82))
    for d in (1.41, 64.0):
        lo, hi = hartmann_incremental_per_km2([d * 0.9999, d * 1.0001])
        assert hi == pytest.approx(lo, rel=0.01)
    edges = crater_bin_edges_m()
    assert edges[0] == 3.9 and edges[-1] <= 8000.0 and len(edges) == 23   # 22 √2 bins
    assert np.allclose(edges[1:] / edges[:-1], math.sqrt(2.0))
    n = hartmann_bin_counts(edges, 1.0, 1.0, 0.03)
    d_km = edges[:-1] / 1000.0
    assert n[0] == pytest.approx(0.03 * d_km[0] ** -2)                  # capped (equilibrium)
    k = int(np.searchsorted(d_km, 0.4))
    assert n[k] == pytest.approx(hartmann_incremental_per_km2(d_km[k]))  # HPF itself


def test_crater_draws_follow_the_binned_distribution() -> None:
    """Per-bin counts of a large draw are within 4σ (Poisson) of the expected counts, in the
    equilibrium range (3.9-40 m, incremental log-slope −2) and in the HPF range (0.3-1.41 km,
    −3.82); diameters stay inside their range; the fitted incremental slopes match within
    0.15."""
    from onboard_sim._terrain_synth import (
        SynthConfig,
        crater_bin_edges_m,
        draw_craters,
        hartmann_bin_counts,
    )

    cfg = SynthConfig()
    edges = crater_bin_edges_m()
    for half, rng_d, seed, expect in ((1000.0, (3.9, 40.0), 1, 2.0),
                                      (40000.0, (300.0, 1410.0), 2, 3.82)):
        cr = draw_craters(np.random.default_rng(seed), cfg, half, rng_d)
        d = 2.0 * cr[:, 2]
        assert d.min() >= rng_d[0] - 1e-9 and d.max() < rng_d[1]
        lam = hartmann_bin_counts(edges, (2 * half / 1000.0) ** 2, cfg.age_factor,
                                  cfg.equilibrium_coeff)
        used = (edges[:-1] >= rng_d[0] - 1e-9) & (edges[1:] <= rng_d[1])
        counts = np.histogram(d, edges)[0]
        assert np.all(np.abs(counts[used] - lam[used]) <= 4.0 * np.sqrt(lam[used]) + 1.0)
        slope = -np.polyfit(np.log(edges[:-1][used]), np.log(counts[used]), 1,
                            w=np.sqrt(counts[used]))[0]
        assert slope == pytest.approx(expect, abs=0.15), slope


def test_boulder_sizes_follow_the_power_law() -> None:
    """Boulders of a large draw: N(>D) within 4σ of 0.002 ((D / 1.5)^-2.5 − (6 / 1.5)^-2.5)
    per m² (the power law truncated at 6 m) at 1.5-4 m; the fitted log-log slope within 0.15
    of the law's; heights half the diameters."""
    from onboard_sim._terrain_synth import (
        SynthConfig,
        boulder_cumulative_per_m2,
        draw_boulders,
    )

    cfg = SynthConfig()
    half = 1000.0
    b = draw_boulders(np.random.default_rng(3), cfg, half)
    area = (2 * half) ** 2
    ds = np.array([1.5, 2.0, 2.5, 3.0, 4.0])
    exp = area * (boulder_cumulative_per_m2(ds, cfg.boulder_density_per_m2, 1.5, 2.5)
                  - boulder_cumulative_per_m2(6.0, cfg.boulder_density_per_m2, 1.5, 2.5))
    got = np.array([(b[:, 2] > d).sum() for d in ds])
    assert np.all(np.abs(got - exp) <= 4.0 * np.sqrt(exp)), (got, exp)
    # the cumulative of the power law truncated at 6 m, fitted the same way
    slope = -np.polyfit(np.log(ds), np.log(got), 1)[0]
    slope_exp = -np.polyfit(np.log(ds), np.log(exp), 1)[0]
    assert slope == pytest.approx(slope_exp, abs=0.15)
    assert np.allclose(b[:, 3], 0.5 * b[:, 2])


def test_boulders_are_in_the_heights_and_make_footprints_unsafe() -> None:
    """A boulder's top is its height above the ground around it (±5 cm), the ray cast straight
    down meets its top, the truth hazard check flags a footprint on it, and the nearest safe
    spot is a few metres away."""
    t = default_terrain(0)
    b = t.boulders_en
    e, n, d, h = max(b[(np.abs(b[:, 0]) < 60) & (np.abs(b[:, 1]) < 60)], key=lambda r: r[2])
    ring = np.mean([t.height_m(e + 1.2 * d * math.cos(a), n + 1.2 * d * math.sin(a))
                    for a in np.linspace(0, 2 * math.pi, 12, endpoint=False)])
    assert t.height_m(e, n) - ring == pytest.approx(h, abs=0.05 + 0.1 * d)
    o = np.array(t.site.M_from_map(e, n, SITE.elevation_m + 30.0))
    rng_ = t.ray_range_M(o, -o / np.linalg.norm(o), 100.0)
    assert rng_ == pytest.approx(SITE.elevation_m + 30.0 - t.height_m(e, n), abs=0.02)
    assert not t.is_safe(e, n)
    assert t.footprint_hazards(np.array([e]), np.array([n]))["boulder"][0]
    s = t.nearest_safe_spot(e, n)
    assert s is not None and t.is_safe(*s)
    assert 0.5 * d + 1.5 <= math.hypot(s[0] - e, s[1] - n) < 10.0


def test_site_levels_are_cached_on_disk(tmp_path, monkeypatch) -> None:
    """The first build writes one .npz keyed by seed, version and parameters; the second
    reads it back identical; a changed parameter gets another file."""
    import dataclasses

    from onboard_sim import _terrain_synth as ts

    monkeypatch.setenv("GROUNDOPS_TERRAIN_CACHE", str(tmp_path))
    lv = (dataclasses.replace(ts.DEFAULT_LEVELS[0], half_size_m=200.0, taper_m=50.0),
          dataclasses.replace(ts.DEFAULT_LEVELS[1], half_size_m=40.0, taper_m=5.0))
    cfg = ts.SynthConfig(levels=lv)
    a = ts.load_or_build(5, cfg)
    files = list(tmp_path.glob("*.npz"))
    assert len(files) == 1 and f"v{ts.SYNTH_VERSION}-s5-" in files[0].name
    b = ts.load_or_build(5, cfg)
    assert b.extras["cache"] == str(files[0])
    for va, vb in zip(a.values, b.values):
        assert np.array_equal(va, vb)
    ts.load_or_build(5, dataclasses.replace(cfg, boulder_density_per_m2=0.004))
    assert len(list(tmp_path.glob("*.npz"))) == 2
    monkeypatch.setenv("GROUNDOPS_TERRAIN_CACHE", "off")
    assert ts.cache_dir() is None


def test_user_dtm_loads_from_npy_with_a_json_sidecar(tmp_path) -> None:
    """A DTM written as .npy + sidecar: heights on the grid come back (bilinear, exact on a
    plane), the site is at the DTM centre at its height, nodata holes are filled, refinement
    adds the detail levels, and a missing sidecar is a clear error."""
    import dataclasses

    from onboard_sim._terrain_synth import DEFAULT_LEVELS, SynthConfig, write_dtm
    from onboard_sim.terrain import load_dtm

    n, sp = 241, 5.0                                   # 1.2 km at 5 m posts
    ax = (np.arange(n) - (n - 1) / 2) * sp
    ee, nn = np.meshgrid(ax, -ax)                      # row 0 north, col 0 west
    h = -2300.0 + 0.02 * ee - 0.01 * nn
    h[5, 7] = -32768.0
    path = write_dtm(tmp_path / "site", h, sp, -31.0, 42.0, nodata=-32768.0)
    t = load_dtm(str(path), refine=False, strip_seed=None)
    assert t.site.lat_deg == -31.0 and t.site.elevation_m == pytest.approx(-2300.0)
    for e, n_ in ((0.0, 0.0), (100.0, -50.0), (-250.0, 200.0), (333.3, 123.4)):
        assert t.height_m(e, n_) == pytest.approx(-2300.0 + 0.02 * e - 0.01 * n_, abs=1e-3)
    assert math.isfinite(t.height_m(ax[7], -ax[5]))
    assert t.height_m(2900.0, 0.0) == pytest.approx(t.site.elevation_m)   # beyond: tapered
    small = SynthConfig(levels=(
        dataclasses.replace(DEFAULT_LEVELS[0], half_size_m=600.0, taper_m=100.0),
        dataclasses.replace(DEFAULT_LEVELS[1], half_size_m=50.0, taper_m=5.0)))
    r = load_dtm(str(path), refine=True, strip_seed=None, seed=1, synth=small)
    assert [p.name for p in r.patches] == ["site", "site_fine"]
    assert r.height_m(0.0, 0.0) == pytest.approx(-2300.0)
    (tmp_path / "site.json").unlink()
    with pytest.raises(ValueError, match="sidecar"):
        load_dtm(str(path))
