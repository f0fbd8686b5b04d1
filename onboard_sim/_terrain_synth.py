"""Landing-site terrain synthesis: nested detail tiles, Hartmann craters, a boulder field, the
disk cache, and the user-DTM reader.

Everything here works on height-offset grids in the conventions of
:class:`onboard_sim.terrain.GridPatch` with azimuth 90°: axis ``x`` east, axis ``y`` south, node
``values[j, i]`` at ``x = x0 + i·dx``, ``y = y0 + j·dx``, map origin at the landing site.

Levels (:class:`SiteLevel`, defaults in :data:`DEFAULT_LEVELS`): each adds one band of detail,
tapered to zero at its edges, so the surface is the sum of the levels (and the track strip):

=========  =======  ==========  =====================================================
level      spacing  extent      content
=========  =======  ==========  =====================================================
site       5 m      ±3 km       roughness 0.6 m RMS, λ 10-500 m; craters D ≥ 40 m
site_fine  0.5 m    ±400 m      roughness 6 cm RMS, λ 1-10 m; craters 3.9-40 m
site_detail 5 cm    ±100 m      roughness 1 cm RMS, λ 0.1-1 m; craters 3.9-40 m
                                whose 3-radius skirt lies inside it; boulders
=========  =======  ==========  =====================================================

The base tile has the 5 m posts of the paper's NAC DTM; the two finer levels are the
"super-resolution" to 5 cm. Roughness is Gaussian noise filtered to PSD ∝ k^-β inside each
level's wavelength band, scaled to the band RMS (the RMS values are chosen, not measured: a
single k^-3 law from 1 m RMS at 500 m would give 40° RMS slopes at 5 cm). With the crater
parameters below the default site has RMS slopes of ≈ 4-5° on a 5 m baseline and ≈ 90-95 % of 3 m
footprints within the landing limits of :mod:`onboard_sim.terrain` (slope ≤ 12°, roughness ≤
0.25 m, no boulder).

Craters (:func:`hartmann_bin_counts`): Hartmann production function (Hartmann 2005, Icarus
174; log-incremental, craters per km² in the bin [D, √2 D), D in km):

* log N = −2.616 − 3.82 log D   (D < 1.41 km)
* log N = −2.920 − 1.80 log D   (1.41 km ≤ D < 64 km)
* log N = −2.198 − 2.20 log D   (D ≥ 64 km)

times ``age_factor`` (1: the HPF's average-mare level), capped at an equilibrium density
``equilibrium_coeff · D⁻²`` per bin (D in km; 0.03, about 2 % of geometric saturation
1.54 D⁻², a chosen value), as small craters on a mare are in equilibrium (the uncapped HPF at
3.9 m would be 4·10⁶ per km²).
Bins are √2 wide from 3.9 m to 8 km (22 bins, the paper's range); the count in each bin and
area is a Poisson draw, the diameter inside a bin follows the bin's local power law, positions
are uniform. Depth/diameter: a fraction ``fresh_fraction`` (5 %) fresh (0.12-0.20), the rest degraded
(log-uniform 0.02-0.08), rim height ``rim_ratio`` × depth; profile
:func:`onboard_sim.terrain.crater_profile`.

Boulders (:func:`boulder_cumulative_per_m2`): a power-law cumulative SFD
``N(>D) = boulder_density_per_m2 · (D / boulder_d_min_m)^-boulder_exponent`` per m², D from
``boulder_d_min_m`` (1.5 m, the paper's lower bound) to ``boulder_d_max_m``; the paper used
Slyuta's "carpet" distribution, whose coefficients are not given: the defaults (0.002 m⁻² above
1.5 m, i.e. 80 on the 200 m detail tile, exponent 2.5) are a chosen moderately rocky mare. Shape: a spheroidal cap of radius D/2
and height ``boulder_height_ratio`` × D (default 0.5, i.e. a half-buried sphere); boulders
replace the surface under them by max(surface, cap) and live on the detail level only.

Cache (:func:`load_or_build`): levels, craters and boulders in one ``.npz`` under the
platformdirs user cache directory (``…/groundops/terrain``, or ``$GROUNDOPS_TERRAIN_CACHE``;
"off" disables it), keyed by seed, :data:`SYNTH_VERSION` and a hash of the parameters.

User DTM (:func:`read_dtm`): a ``.npy`` (or ``.npz`` with an array ``heights``) of heights in
metres above the 1737.4 km sphere, rows from north to south and columns from west to east (an
image), with a JSON sidecar ``<same stem>.json``::

    {"post_spacing_m": 5.0, "center_lat_deg": -31.14, "center_lon_deg": 42.31,
     "nodata": -32768.0}

``center_*`` is the location of the grid's centre node (between nodes for even sizes); the grid
is taken as the site's tangent plane (map coordinates), right for DTMs of a few km (the gnomonic
map differs from ground distance by < 0.2 m at 10 km). ``nodata`` holes are filled with the
mean of the valid posts (optional key).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

SYNTH_VERSION = 1
"""Bump when the generator changes so old cache files are not reused."""

HPF_D_MIN_M = 3.9
HPF_D_MAX_M = 8000.0


# --- Hartmann production function --------------------------------------------------------------


def hartmann_incremental_per_km2(d_low_km: float | np.ndarray) -> np.ndarray:
    """Hartmann production function: craters per km² in the √2 bin starting at ``d_low_km``."""
    d = np.asarray(d_low_km, dtype=float)
    lg = np.log10(d)
    out = np.where(d < 1.41, -2.616 - 3.82 * lg,
                   np.where(d < 64.0, -2.920 - 1.80 * lg, -2.198 - 2.20 * lg))
    return 10.0 ** out


def crater_bin_edges_m(d_min_m: float = HPF_D_MIN_M, d_max_m: float = HPF_D_MAX_M) -> np.ndarray:
    """Lower edges of the √2 bins from ``d_min_m`` up to (below) ``d_max_m``, plus the last
    upper edge, m."""
    n = int(math.floor(math.log(d_max_m / d_min_m) / math.log(math.sqrt(2.0)) + 1e-9))
    return d_min_m * math.sqrt(2.0) ** np.arange(n + 1)


def hartmann_bin_counts(edges_m: np.ndarray, area_km2: float, age_factor: float = 1.0,
                        equilibrium_coeff: float | None = 0.1) -> np.ndarray:
    """Expected crater count per bin [edges[k], edges[k+1]) over ``area_km2``.

    Args:
        edges_m: Bin edges, m (√2 apart for the HPF's own bins).
        area_km2: Area, km².
        age_factor: Multiplier of the HPF (surface age relative to the HPF's average mare).
        equilibrium_coeff: Cap ``c D⁻²`` per km² per √2 bin (D km), or None for no cap.

    Returns:
        (len(edges) − 1,) expected counts.
    """
    e = np.asarray(edges_m, dtype=float) / 1000.0
    lo, hi = e[:-1], e[1:]
    # Bins of other widths: scale the √2-bin density by the log width.
    w = np.log(hi / lo) / math.log(math.sqrt(2.0))
    n = hartmann_incremental_per_km2(lo) * age_factor
    if equilibrium_coeff is not None:
        n = np.minimum(n, equilibrium_coeff * lo ** -2.0)
    return n * w * area_km2


def _bin_slope(d_lo_m: float) -> float:
    """Cumulative power-law exponent of the capped HPF inside the bin starting at d (≥ 0)."""
    d = d_lo_m / 1000.0
    if d < 1.41:
        return 3.82
    return 1.80 if d < 64.0 else 2.20


def draw_diameters(rng: np.random.Generator, n: int, d_lo: float, d_hi: float,
                   slope: float) -> np.ndarray:
    """``n`` diameters in [d_lo, d_hi) from a cumulative power law N(>D) ∝ D^-slope."""
    u = rng.uniform(size=n)
    if abs(slope) < 1e-9:
        return d_lo * (d_hi / d_lo) ** u
    a, b = d_lo ** -slope, d_hi ** -slope
    return (a - u * (a - b)) ** (-1.0 / slope)


# --- boulders ----------------------------------------------------------------------------------


def boulder_cumulative_per_m2(d_m: float | np.ndarray, density_per_m2: float, d_min_m: float,
                              exponent: float) -> np.ndarray:
    """Cumulative boulder density N(>D) per m² (power law anchored at ``d_min_m``)."""
    return density_per_m2 * (np.asarray(d_m, dtype=float) / d_min_m) ** -exponent


# --- configuration -----------------------------------------------------------------------------


@dataclass(frozen=True)
class SiteLevel:
    """One nested detail level around the site.

    Attributes:
        name: Patch name.
        spacing_m: Node spacing, m.
        half_size_m: Half width of the square level, m.
        taper_m: Width of the edge taper to zero, m.
        roughness_rms_m: RMS of this level's band of roughness, m.
        roughness_band_m: (shortest, longest) wavelength of the band, m.
        crater_d_m: (min, max) crater diameter placed on this level, m (craters of the range
            that a finer level takes are left to it).
        boulders: This level holds the boulder field.
        dtype: Storage type of the heights ("float32" or "float64").
    """

    name: str
    spacing_m: float
    half_size_m: float
    taper_m: float
    roughness_rms_m: float
    roughness_band_m: tuple[float, float]
    crater_d_m: tuple[float, float]
    boulders: bool = False
    dtype: str = "float32"


DEFAULT_LEVELS: tuple[SiteLevel, ...] = (
    SiteLevel("site", 5.0, 3000.0, 500.0, 0.6, (10.0, 500.0), (40.0, HPF_D_MAX_M),
              dtype="float64"),
    SiteLevel("site_fine", 0.5, 400.0, 50.0, 0.06, (1.0, 10.0), (HPF_D_MIN_M, 40.0)),
    SiteLevel("site_detail", 0.05, 100.0, 10.0, 0.01, (0.1, 1.0), (HPF_D_MIN_M, 40.0),
              boulders=True),
)


@dataclass(frozen=True)
class SynthConfig:
    """Parameters of the site levels (module docstring).

    Attributes:
        levels: Nested levels, coarsest first.
        roughness_psd_exponent: β of PSD ∝ k^-β inside each band.
        age_factor, equilibrium_coeff: HPF scaling and equilibrium cap (see
            :func:`hartmann_bin_counts`).
        crater_d_range_m: (min, max) diameter drawn at all, m (paper: 3.9 m - 8 km).
        fresh_fraction: Fraction of fresh craters.
        fresh_depth_ratio: (min, max) depth/diameter of fresh craters.
        degraded_depth_ratio: (min, max) depth/diameter of degraded craters (log-uniform).
        rim_ratio: Rim height / depth.
        clear_radius_m: No crater of the base level (D ≥ 40 m) has its skirt within this of
            the site (the site is picked on a smooth patch); 0 disables.
        boulder_density_per_m2: N(>boulder_d_min_m) per m².
        boulder_d_min_m, boulder_d_max_m: Boulder diameter range, m.
        boulder_exponent: Cumulative SFD exponent.
        boulder_height_ratio: Cap height / diameter.
    """

    levels: tuple[SiteLevel, ...] = DEFAULT_LEVELS
    roughness_psd_exponent: float = 3.0
    age_factor: float = 1.0
    equilibrium_coeff: float | None = 0.03
    crater_d_range_m: tuple[float, float] = (HPF_D_MIN_M, HPF_D_MAX_M)
    fresh_fraction: float = 0.05
    fresh_depth_ratio: tuple[float, float] = (0.12, 0.20)
    degraded_depth_ratio: tuple[float, float] = (0.02, 0.08)
    rim_ratio: float = 0.2
    clear_radius_m: float = 80.0
    boulder_density_per_m2: float = 2.0e-3
    boulder_d_min_m: float = 1.5
    boulder_d_max_m: float = 6.0
    boulder_exponent: float = 2.5
    boulder_height_ratio: float = 0.5

    def key(self) -> str:
        """Short stable hash of every parameter (cache key)."""
        txt = json.dumps(dataclasses.asdict(self), sort_keys=True, default=str)
        return hashlib.sha1(txt.encode()).hexdigest()[:12]


@dataclass
class SynthResult:
    """Generated site levels.

    Attributes:
        values: Per level, the (ny, nx) height offsets, m (GridPatch layout, azimuth 90°).
        craters: Per level, (n, 5) craters: x east m, y south m, radius m, depth m, rim m.
        boulders: (n, 4): x east m, y south m, diameter m, height m.
        config: What was generated.
        seed: Seed.
    """

    values: list[np.ndarray]
    craters: list[np.ndarray]
    boulders: np.ndarray
    config: SynthConfig
    seed: int
    extras: dict = field(default_factory=dict)


# --- building blocks ---------------------------------------------------------------------------


def smoothstep_taper(coord: np.ndarray, lo: float, hi: float, width: float) -> np.ndarray:
    """0 at the ends of [lo, hi], 1 beyond ``width`` inside, smoothstep between."""
    d = np.clip(np.minimum(coord - lo, hi - coord) / width, 0.0, 1.0)
    return d * d * (3.0 - 2.0 * d)


def fractal_band(rng: np.random.Generator, n: int, spacing_m: float, rms_m: float,
                 beta: float, band_m: tuple[float, float]) -> np.ndarray:
    """(n, n) Gaussian roughness with PSD ∝ k^-β between wavelengths ``band_m``, RMS ``rms_m``.

    Generated on a fast FFT size ≥ n and cropped (4001 is prime: an FFT of it is slow).
    """
    if rms_m <= 0.0:
        return np.zeros((n, n))
    from scipy import fft as sfft

    m = sfft.next_fast_len(n, real=True)
    white = rng.standard_normal((m, m)).astype(np.float32)
    fy = np.fft.fftfreq(m, spacing_m).astype(np.float32)
    fx = np.fft.rfftfreq(m, spacing_m).astype(np.float32)
    kk = np.sqrt(fy[:, None] ** 2 + fx[None, :] ** 2)
    kmin, kmax = 1.0 / band_m[1], 1.0 / band_m[0]
    with np.errstate(divide="ignore"):
        filt = np.where((kk >= kmin) & (kk <= kmax), np.maximum(kk, kmin) ** (-beta / 2.0),
                        0.0).astype(np.float32)
    rough = sfft.irfft2(sfft.rfft2(white) * filt, s=(m, m))[:n, :n]
    sd = float(np.std(rough))
    return (rough * (rms_m / sd)).astype(np.float64) if sd > 0 else np.zeros((n, n))


def crater_profile_np(r: np.ndarray, a: float, d: float, hr: float) -> np.ndarray:
    """:func:`onboard_sim.terrain.crater_profile` (kept here to avoid an import cycle)."""
    q = r / a
    inside = hr - (d + hr) * (1.0 - q * q)
    with np.errstate(divide="ignore"):
        outside = hr * (np.minimum(1.0, 1.0 / np.maximum(q, 1e-12) ** 3) - 1.0 / 27.0) / (
            1.0 - 1.0 / 27.0)
    return np.where(q <= 1.0, inside, np.where(q < 3.0, outside, 0.0))


def stamp_craters(vals: np.ndarray, x0: float, y0: float, dx: float,
                  craters: np.ndarray) -> None:
    """Add crater profiles (rows x, y, radius, depth, rim) to ``vals[j, i]`` in place."""
    ny, nx = vals.shape
    for cx, cy, a, d, hr in craters:
        i0 = max(0, int(math.floor((cx - 3 * a - x0) / dx)))
        i1 = min(nx, int(math.ceil((cx + 3 * a - x0) / dx)) + 1)
        j0 = max(0, int(math.floor((cy - 3 * a - y0) / dx)))
        j1 = min(ny, int(math.ceil((cy + 3 * a - y0) / dx)) + 1)
        if i0 >= i1 or j0 >= j1:
            continue
        xs = (x0 + dx * np.arange(i0, i1) - cx).astype(vals.dtype)
        ys = (y0 + dx * np.arange(j0, j1) - cy).astype(vals.dtype)
        r = np.sqrt(ys[:, None] ** 2 + xs[None, :] ** 2)
        vals[j0:j1, i0:i1] += crater_profile_np(r, a, d, hr).astype(vals.dtype)


def stamp_boulders(vals: np.ndarray, x0: float, y0: float, dx: float,
                   boulders: np.ndarray) -> None:
    """Put spheroidal caps (rows x, y, diameter, height) on ``vals`` in place: the surface
    under a boulder becomes max(surface, base + cap), base the surface at its centre."""
    ny, nx = vals.shape
    for bx, by, dd, hb in boulders:
        a = 0.5 * dd
        i0 = max(0, int(math.floor((bx - a - x0) / dx)))
        i1 = min(nx, int(math.ceil((bx + a - x0) / dx)) + 1)
        j0 = max(0, int(math.floor((by - a - y0) / dx)))
        j1 = min(ny, int(math.ceil((by + a - y0) / dx)) + 1)
        if i0 >= i1 or j0 >= j1:
            continue
        ic = min(nx - 1, max(0, int(round((bx - x0) / dx))))
        jc = min(ny - 1, max(0, int(round((by - y0) / dx))))
        base = float(vals[jc, ic])
        xs = x0 + dx * np.arange(i0, i1) - bx
        ys = y0 + dx * np.arange(j0, j1) - by
        q2 = (ys[:, None] ** 2 + xs[None, :] ** 2) / (a * a)
        cap = base + hb * np.sqrt(np.clip(1.0 - q2, 0.0, None))
        blk = vals[j0:j1, i0:i1]
        np.maximum(blk, np.where(q2 < 1.0, cap, -np.inf).astype(vals.dtype), out=blk)


def _draw_depths(rng: np.random.Generator, d: np.ndarray, cfg: SynthConfig) -> np.ndarray:
    fresh = rng.uniform(size=d.size) < cfg.fresh_fraction
    fr = rng.uniform(*cfg.fresh_depth_ratio, size=d.size)
    lo, hi = cfg.degraded_depth_ratio
    dg = lo * (hi / lo) ** rng.uniform(size=d.size)
    return np.where(fresh, fr, dg)


def draw_craters(rng: np.random.Generator, cfg: SynthConfig, half_size_m: float,
                 d_range_m: tuple[float, float]) -> np.ndarray:
    """Craters with diameters in ``d_range_m`` over the square ±half_size (centres uniform),
    per the capped HPF. Returns (n, 5): x, y, radius, depth, rim."""
    edges = crater_bin_edges_m(*cfg.crater_d_range_m)
    area_km2 = (2.0 * half_size_m / 1000.0) ** 2
    lam = hartmann_bin_counts(edges, area_km2, cfg.age_factor, cfg.equilibrium_coeff)
    out = []
    for k in range(len(edges) - 1):
        lo, hi = edges[k], edges[k + 1]
        # only the part of the bin in this level's range (fraction by the in-bin power law)
        a, b = max(lo, d_range_m[0]), min(hi, d_range_m[1])
        n = int(rng.poisson(lam[k]))
        if n == 0:
            continue
        d = draw_diameters(rng, n, lo, hi, _bin_slope(lo))
        xy = rng.uniform(-half_size_m, half_size_m, (n, 2))
        dr = _draw_depths(rng, d, cfg)
        keep = (d >= a) & (d < b)
        if not np.any(keep):
            continue
        d, xy, dr = d[keep], xy[keep], dr[keep]
        out.append(np.column_stack([xy[:, 0], xy[:, 1], 0.5 * d, dr * d, cfg.rim_ratio * dr * d]))
    return np.concatenate(out) if out else np.zeros((0, 5))


def draw_boulders(rng: np.random.Generator, cfg: SynthConfig, half_size_m: float
                  ) -> np.ndarray:
    """Boulders over the square ±half_size: Poisson count, power-law diameters. (n, 4)."""
    area = (2.0 * half_size_m) ** 2
    n_mean = area * float(boulder_cumulative_per_m2(
        cfg.boulder_d_min_m, cfg.boulder_density_per_m2, cfg.boulder_d_min_m,
        cfg.boulder_exponent) - boulder_cumulative_per_m2(
        cfg.boulder_d_max_m, cfg.boulder_density_per_m2, cfg.boulder_d_min_m,
        cfg.boulder_exponent))
    n = int(rng.poisson(n_mean))
    d = draw_diameters(rng, n, cfg.boulder_d_min_m, cfg.boulder_d_max_m, cfg.boulder_exponent)
    xy = rng.uniform(-half_size_m, half_size_m, (n, 2))
    return np.column_stack([xy, d, cfg.boulder_height_ratio * d]) if n else np.zeros((0, 4))


# --- the levels ----------------------------------------------------------------------------------


def synthesize(seed: int, cfg: SynthConfig = SynthConfig(),
               base_values: np.ndarray | None = None) -> SynthResult:
    """Generate the site levels from ``seed`` (module docstring).

    Draw order (fixed, one stream per level spawned from ``[seed, 0x7E44A1, 1]``): roughness,
    craters, boulders. The site node (0, 0) of every level is at zero offset, so the site stays
    at its elevation exactly.

    Args:
        seed: Seed.
        cfg: Parameters.
        base_values: Replaces the coarsest level's values (a user DTM already on that level's
            grid): then only the finer levels are generated ("super-resolution").
    """
    ss = np.random.SeedSequence([int(seed), 0x7E44A1, 1])
    streams = ss.spawn(len(cfg.levels))
    values, craters_out = [], []
    boulders = np.zeros((0, 4))
    # Craters of a level's range go to the finest level that holds their whole skirt.
    for li, lev in enumerate(cfg.levels):
        rng = np.random.Generator(np.random.PCG64(streams[li]))
        n = int(round(2 * lev.half_size_m / lev.spacing_m)) + 1
        s0 = -lev.half_size_m
        if li == 0 and base_values is not None:
            vals = np.array(base_values, dtype=np.float64)
            values.append(vals)
            craters_out.append(np.zeros((0, 5)))
            continue
        vals = fractal_band(rng, n, lev.spacing_m, lev.roughness_rms_m,
                            cfg.roughness_psd_exponent, lev.roughness_band_m)
        cr = draw_craters(rng, cfg, lev.half_size_m, lev.crater_d_m)
        inner = lev.half_size_m - lev.taper_m
        if li == 0 and cfg.clear_radius_m > 0 and len(cr):
            cr = cr[np.hypot(cr[:, 0], cr[:, 1]) >= 3 * cr[:, 2] + cfg.clear_radius_m]
        # leave to a finer level what fits inside it; keep here only what does not
        for fin in cfg.levels[li + 1:]:
            fin_inner = fin.half_size_m - fin.taper_m
            same = (fin.crater_d_m[0] <= lev.crater_d_m[0]) and (
                fin.crater_d_m[1] >= lev.crater_d_m[1])
            if same and len(cr):
                inside = (np.maximum(np.abs(cr[:, 0]), np.abs(cr[:, 1])) + 3 * cr[:, 2]
                          < fin_inner)
                cr = cr[~inside]
        prev = cfg.levels[li - 1] if li > 0 else None
        if prev is not None and prev.crater_d_m == lev.crater_d_m and len(cr):
            # a finer level with the same range only takes craters wholly inside it
            cr = cr[np.maximum(np.abs(cr[:, 0]), np.abs(cr[:, 1])) + 3 * cr[:, 2] < inner]
        vals = vals.astype(lev.dtype)
        stamp_craters(vals, s0, s0, lev.spacing_m, cr)
        if lev.boulders:
            b = draw_boulders(rng, cfg, inner - 0.5 * cfg.boulder_d_max_m)
            stamp_boulders(vals, s0, s0, lev.spacing_m, b)
            boulders = b
        c = n // 2
        vals -= vals[c, c]
        xs = (s0 + lev.spacing_m * np.arange(n)).astype(lev.dtype)
        t = smoothstep_taper(xs, xs[0], xs[-1], lev.taper_m).astype(lev.dtype)
        vals *= t[:, None]
        vals *= t[None, :]
        values.append(vals)
        craters_out.append(cr)
    return SynthResult(values, craters_out, boulders, cfg, int(seed))


# --- cache ---------------------------------------------------------------------------------------


@contextlib.contextmanager
def terrain_cache_off() -> Iterator[None]:
    """No terrain disk cache inside (``GROUNDOPS_TERRAIN_CACHE=off``; campaigns over many seeds
    would fill the disk at 86 MB a seed), the previous setting restored after."""
    key = "GROUNDOPS_TERRAIN_CACHE"
    old = os.environ.get(key)
    os.environ[key] = "off"
    try:
        yield
    finally:
        if old is None:
            del os.environ[key]
        else:
            os.environ[key] = old


def cache_dir() -> Path | None:
    """Terrain cache directory (created), or None when caching is off."""
    env = os.environ.get("GROUNDOPS_TERRAIN_CACHE")
    if env is not None and env.strip().lower() in ("off", "0", "none", ""):
        return None
    if env:
        p = Path(env)
    else:
        import platformdirs

        p = Path(platformdirs.user_cache_dir("groundops", appauthor=False)) / "terrain"
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    return p


def load_or_build(seed: int, cfg: SynthConfig = SynthConfig()) -> SynthResult:
    """:func:`synthesize`, from the disk cache when present (written after a build).

    A cache file that cannot be read is rebuilt and overwritten; a cache directory that
    cannot be written is skipped (the terrain is then rebuilt at every start).
    """
    d = cache_dir()
    path = d / f"site-v{SYNTH_VERSION}-s{int(seed)}-{cfg.key()}.npz" if d else None
    if path is not None and path.exists():
        try:
            with np.load(path) as z:
                n = int(z["n_levels"])
                values = [z[f"v{k}"] for k in range(n)]
                craters = [z[f"c{k}"] for k in range(n)]
                res = SynthResult(values, craters, z["boulders"], cfg, int(seed),
                                  {"cache": str(path)})
            if len(values) == len(cfg.levels):
                return res
        except (OSError, KeyError, ValueError):
            pass
    res = synthesize(seed, cfg)
    if path is not None:
        tmp = path.with_suffix(f".tmp{os.getpid()}.npz")
        try:
            arrays = {f"v{k}": v for k, v in enumerate(res.values)}
            arrays.update({f"c{k}": c for k, c in enumerate(res.craters)})
            np.savez(tmp, n_levels=len(res.values), boulders=res.boulders, **arrays)
            os.replace(tmp, path)
            res.extras["cache"] = str(path)
        except OSError:
            try:
                tmp.unlink()
            except OSError:
                pass
    return res


# --- user DTM ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Dtm:
    """A user DTM read by :func:`read_dtm`.

    Attributes:
        heights_m: (rows, cols) heights above the 1737.4 km sphere, row 0 north, col 0 west, m.
        spacing_m: Post spacing, m.
        center_lat_deg, center_lon_deg: Location of the grid centre, deg (frame M).
        path: Source file.
    """

    heights_m: np.ndarray
    spacing_m: float
    center_lat_deg: float
    center_lon_deg: float
    path: str


def read_dtm(path: str | Path) -> Dtm:
    """Read a ``.npy``/``.npz`` DTM with its JSON sidecar (module docstring).

    Raises:
        ValueError: Missing sidecar, missing key, wrong array shape or no valid post; the
            message says what to fix.
    """
    p = Path(path)
    side = p.with_suffix(".json")
    if not p.exists():
        raise ValueError(f"DTM file {p} does not exist")
    if not side.exists():
        raise ValueError(f"DTM {p} needs a JSON sidecar {side} with post_spacing_m, "
                         "center_lat_deg and center_lon_deg")
    meta = json.loads(side.read_text(encoding="utf-8"))
    for k in ("post_spacing_m", "center_lat_deg", "center_lon_deg"):
        if k not in meta:
            raise ValueError(f"DTM sidecar {side} lacks '{k}'")
    if p.suffix == ".npz":
        with np.load(p) as z:
            if "heights" not in z:
                raise ValueError(f"DTM {p}: an .npz DTM needs an array named 'heights'")
            h = np.array(z["heights"], dtype=np.float64)
    else:
        h = np.array(np.load(p), dtype=np.float64)
    if h.ndim != 2 or min(h.shape) < 3:
        raise ValueError(f"DTM {p}: expected a 2-D array of at least 3 × 3 heights, got shape "
                         f"{h.shape}")
    bad = ~np.isfinite(h)
    if "nodata" in meta:
        bad |= h == float(meta["nodata"])
    if bad.all():
        raise ValueError(f"DTM {p} has no valid post")
    if bad.any():
        h[bad] = float(np.mean(h[~bad]))
    sp = float(meta["post_spacing_m"])
    if not sp > 0:
        raise ValueError(f"DTM sidecar {side}: post_spacing_m must be > 0")
    return Dtm(h, sp, float(meta["center_lat_deg"]), float(meta["center_lon_deg"]), str(p))


def write_dtm(path: str | Path, heights_m: np.ndarray, spacing_m: float, center_lat_deg: float,
              center_lon_deg: float, nodata: float | None = None) -> Path:
    """Write a DTM in the :func:`read_dtm` format (``.npy`` + sidecar). Returns the path."""
    p = Path(path).with_suffix(".npy")
    np.save(p, np.asarray(heights_m, dtype=np.float32))
    meta: dict = {"post_spacing_m": float(spacing_m), "center_lat_deg": float(center_lat_deg),
                  "center_lon_deg": float(center_lon_deg)}
    if nodata is not None:
        meta["nodata"] = float(nodata)
    p.with_suffix(".json").write_text(json.dumps(meta, indent=1), encoding="utf-8")
    return p


def resample_to_level(dtm: Dtm, site_e_m: float, site_n_m: float, level: SiteLevel
                      ) -> tuple[np.ndarray, np.ndarray]:
    """The DTM's heights bilinearly resampled onto a level grid centred on the site.

    Args:
        dtm: DTM.
        site_e_m, site_n_m: Site position relative to the DTM centre on its plane, m.
        level: Target grid (its spacing and half size).

    Returns:
        ((n, n) heights m, (n, n) bool: node inside the DTM).
    """
    n = int(round(2 * level.half_size_m / level.spacing_m)) + 1
    ax = -level.half_size_m + level.spacing_m * np.arange(n)
    rows, cols = dtm.heights_m.shape
    # DTM node (r, c) at east = (c − (cols−1)/2)·s, north = ((rows−1)/2 − r)·s from its centre
    e = site_e_m + ax[None, :]
    nn = site_n_m - ax[:, None]        # level row j is south-increasing
    fc = e / dtm.spacing_m + (cols - 1) / 2.0
    fr = (rows - 1) / 2.0 - nn / dtm.spacing_m
    fc = np.broadcast_to(fc, (n, n))
    fr = np.broadcast_to(fr, (n, n))
    inside = (fc >= 0) & (fr >= 0) & (fc <= cols - 1) & (fr <= rows - 1)
    c0 = np.clip(np.floor(fc), 0, cols - 2).astype(int)
    r0 = np.clip(np.floor(fr), 0, rows - 2).astype(int)
    tc, tr = np.clip(fc - c0, 0, 1), np.clip(fr - r0, 0, 1)
    h = dtm.heights_m
    v = ((h[r0, c0] * (1 - tc) + h[r0, c0 + 1] * tc) * (1 - tr)
         + (h[r0 + 1, c0] * (1 - tc) + h[r0 + 1, c0 + 1] * tc) * tr)
    return v, inside


def level_axes(level: SiteLevel) -> np.ndarray:
    """Node coordinates along either axis of a level, m."""
    n = int(round(2 * level.half_size_m / level.spacing_m)) + 1
    return -level.half_size_m + level.spacing_m * np.arange(n)


def site_levels_for(names: Sequence[str], cfg: SynthConfig = SynthConfig()) -> list[SiteLevel]:
    """The configured levels with the given names, in order."""
    by = {lv.name: lv for lv in cfg.levels}
    return [by[n] for n in names]
