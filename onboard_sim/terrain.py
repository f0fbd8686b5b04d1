"""Landing site, truth terrain height model and the onboard (coarse) terrain model.

Frames and coordinates:
    M: the Moon-fixed DE430 principal-axis frame of the gravity model
    (:func:`onboard_sim.environment.moon_pa_from_i`), origin at the Moon's centre. Heights are
    above the reference sphere R = 1737.4 km (:data:`onboard_sim.environment.R_MOON_M`).

    Site ENU (defined once): origin at the site's surface point ``(R + elevation) U``, with
    ``U`` the unit radial of the site, ``E = unit(z_M × U)`` east and ``N = U × E`` north.
    :meth:`LandingSite.enu_from_M` gives the tangent-plane ENU offsets of any point.

    Map coordinates ``(east_m, north_m)`` (what :meth:`Terrain.height_m` takes): the gnomonic
    projection of the direction ``u`` of a point onto the site's tangent plane,
    ``east = ρ (u·E)/(u·U)``, ``north = ρ (u·N)/(u·U)`` with ``ρ = R + elevation`` the site's
    surface radius. Every surface point has one pair; great circles through the site are
    straight lines. Within 10 km of the site they differ from ground distance by < 0.2 m
    (``ρ tan θ`` against ``ρ θ``) and from the ENU offsets of a point at height h above the
    site elevation by about ``h θ`` (≤ 0.05 m for the terminal descent: 150 m up, 500 m out).

Default site (:func:`default_site`): under the ground track of the ``descent-orbit`` scenario
(:mod:`onboard_sim.scenarios`) at its default epoch 2026-12-13T00:00Z. That orbit's descent
perilune (two-body, 56.8 min after the scenario start) is over (4.77° S, 43.21° E) of frame M,
and the track runs south (the terminator orbit is nearly polar in M, inclination 91.4° to the
PA equator). Powered descent starts at that perilune; the paper puts the site about 800 km
downrange (Braking 650 km + Approach 150 km, "Descent GNC"). The site is the point of the
orbit plane 800 km (great-circle arc on the mean sphere) beyond the perilune, taken in frame M
at the expected touchdown 1050 s after PDI (Braking 500 s + Approach 450 s + Turn and Terminal
≈ 100 s), so the Moon's rotation under the descent (≈ 4 km eastward) is already in it and no
cross-range is needed: (31.1421° S, 42.3122° E). :func:`site_for_descent_orbit` computes it for
any epoch. Note that ``groundops.braking``'s default fuel-optimal Braking covers ≈ 700 km, so
ops place PDI ≈ 50 km later than the perilune for this site, or fix the Braking downrange.

Elevation: −2400 m. The paper's descent "starts at approx. 15 km (relative to landing site
elevation)" from a perilune "12.6 km above the datum radius", i.e. a site 2.4 km below the
datum, as expected for the paper's Mare Imbrium site (NAC_DTM_IMBRIUM; mare floors lie some
2-3 km below the datum). The real Moon at 31° S 42° E is highland; the synthetic terrain here
is mare-like by design.

Truth terrain (:func:`generate_terrain`, :func:`default_terrain`): height = site elevation +
a sum of bilinear grid patches in map coordinates, each tapered to zero at its edges, so the
surface is continuous everywhere; outside every patch the surface is the sphere at the site
elevation (the orbit phases only need an early-out there).

* Track strip: 250 m grid along the descent ground track, from 1150 km (map; ≈ 1015 km of
  ground) uprange of the site to 100 km beyond it, ±32 km across: regional "mare" relief as
  a sum of 24 cosine waves (wavelengths 8-300 km, 120 m RMS, amplitude ∝ wavelength) and a
  dozen degraded craters 2-8 km across (depth/diameter 0.08-0.15). Covers the last ~800 km
  of the descent for the LLRF: the descent track stays within 1 km of the strip axis (the
  Moon turns under it by < 1 km across in the ~1000 s). Earlier passes run 35 km per
  revolution west of it, over the flat datum.
* Site levels (issue 7, :mod:`onboard_sim._terrain_synth`): nested tiles around the site, each
  adding one band of detail: 5 m posts over ±3 km (the paper's NAC DTM resolution; roughness
  0.6 m RMS, Hartmann craters D ≥ 40 m, none within 80 m of the site), 0.5 m over ±400 m
  (craters 3.9-40 m) and 5 cm over ±100 m (craters 3.9-40 m that fit in it, and the boulder
  field above 1.5 m, power-law sizes), craters from the Hartmann production function in √2
  bins from 3.9 m to 8 km, capped at an equilibrium density. Deterministic from the seed and
  cached on disk (platformdirs user cache; ~10 s to build a seed, ~1 s to load). The site is
  at its stated elevation exactly. ``TerrainConfig(site_levels=None)`` gives the issue-4 single
  site patch instead (5 m grid, ±3 km, 1 m RMS roughness, ~60 craters 10-300 m).
* User DTM (:func:`load_dtm`): a real site model in a ``.npy`` + JSON-sidecar format replaces
  the 5 m base level, optionally refined by the synthetic finer levels.

Landing hazards (truth): :meth:`Terrain.footprint_hazards` fits a plane to the heights under a
3 m footprint and checks slope (≤ 12°), roughness (≤ 0.25 m off the plane) and boulders;
:meth:`Terrain.nearest_safe_spot` searches outward for the nearest safe footprint.

Crater profile (radius a, depth d, rim height hr): inside ``z = hr − (d + hr)(1 − (r/a)²)``,
outside ``z = hr ((a/r)³ − 1/27)/(1 − 1/27)`` to r = 3a, zero beyond.

The ray caster and the contact model use only ``_clearance``/``_height_u``, the slope bounds
(``tan_slope_max`` and ``_local_slope``) and ``min_height_m``/``max_height_m``; a new layer must
keep those bounds true (a GridPatch computes its own), and should taper to zero at its edges (a
step in height at a patch edge is found by the ray cast, but not guaranteed to be the first
crossing). The boulders' steep flanks make the 5 cm level's slope bound large (tan ≈ 30): the
march then relies on the local tile bounds there.

Compiled core (:mod:`onboard_sim._terrain_kernel`, numba): a :class:`Terrain` packs its grid
patches into two flat arrays at construction (the patches then read their heights from them);
``_height_u``, ``_local_slope`` and :meth:`Terrain.ray_range_M` run compiled, bit for bit the
arithmetic of the Python they replaced (:meth:`GridPatch.h`, :meth:`GridPatch.local_slope`
and ``Terrain._ray_range_py`` state it). A subclass with its own height model
(:class:`PlaneTerrain`) is marched by ``_ray_range_py`` on its own ``_height_u``.

Onboard terrain model (:meth:`Terrain.coarse_copy`, :func:`onboard_terrain_model`): the truth
sampled at the nodes of one strip-aligned grid (default 500 m), values rounded to float32, as
an uplinked DEM would be; :meth:`Terrain.crc32` checksums its packed bytes (layout in
:meth:`Terrain.pack`) for the ``load_terrain_model`` activation.

Moon rotation (:class:`MoonFrame`): the exact IAU/DE430 rotation every 60 s, interpolated at
constant angular rate in between (error < 1e-12 rad), cheap enough for every physics step.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import struct
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import _terrain_kernel as _tk
from ._terrain_synth import Dtm, SynthConfig, SynthResult, load_or_build, read_dtm
from .environment import R_MOON_M, moon_pa_from_i
from .frames import Mat3, Vec3, cross, dcm_to_q, q_from_rotvec, q_to_dcm, q_to_rotvec, unit

DEFAULT_EPOCH_NS = 1_797_120_000_000_000_000
"""2026-12-13T00:00:00Z, the scenarios' default epoch (as :data:`onboard_sim.scenarios`)."""
SITE_DOWNRANGE_M = 800e3
"""Great-circle arc from the PDI perilune to the site, m (paper: Braking 650 + Approach 150 km)."""
SITE_FLIGHT_TIME_S = 1050.0
"""PDI to touchdown, s (Braking 500 + Approach 450 + Turn/Terminal ≈ 100 s)."""
SITE_ELEVATION_M = -2400.0
"""Default site elevation above the 1737.4 km sphere, m (paper: 15 km above the site at a 12.6 km
perilune)."""
DEFAULT_SITE_LAT_DEG = -31.1421
DEFAULT_SITE_LON_DEG = 42.3122
DEFAULT_TRACK_AZIMUTH_DEG = 182.01
"""Direction of travel of the descent ground track at the default site, deg from north through
east (≈ south), from :func:`site_for_descent_orbit`."""
TILE_CELLS = 32
"""Cells per side of the tiles of a grid patch's local slope bounds."""
ONBOARD_SPACING_M = 500.0
"""Node spacing of the default onboard terrain model, m."""
FOOTPRINT_RADIUS_M = 1.5
"""Lander footprint radius for landing hazards, m (pads on a 1.34 m circle, plus pad size)."""
SAFE_SLOPE_MAX_DEG = 12.0
"""Largest slope of the footprint plane a landing tolerates, deg (tip-over is at 36°; the
margin covers the touchdown dynamics the contact model does not simulate)."""
SAFE_ROUGHNESS_MAX_M = 0.25
"""Largest height deviation from the footprint plane (a rock or rim under a pad), m."""

_DEG = math.pi / 180.0


# --- site -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LandingSite:
    """Landing target in the Moon-fixed principal-axis frame M.

    Attributes:
        lat_deg: Planetocentric latitude in frame M, deg.
        lon_deg: East longitude in frame M, deg.
        elevation_m: Surface height above the 1737.4 km sphere at the site, m.
        name: Label for listings.
    """

    lat_deg: float
    lon_deg: float
    elevation_m: float
    name: str = ""

    @property
    def up_M(self) -> Vec3:
        """Unit radial (local vertical) at the site, frame M."""
        la, lo = self.lat_deg * _DEG, self.lon_deg * _DEG
        return (math.cos(la) * math.cos(lo), math.cos(la) * math.sin(lo), math.sin(la))

    @property
    def east_M(self) -> Vec3:
        """Unit east at the site, frame M."""
        lo = self.lon_deg * _DEG
        return (-math.sin(lo), math.cos(lo), 0.0)

    @property
    def north_M(self) -> Vec3:
        """Unit north at the site, frame M."""
        return cross(self.up_M, self.east_M)

    @property
    def r_M(self) -> Vec3:
        """Site surface point (origin of the site ENU), frame M, m."""
        k = R_MOON_M + self.elevation_m
        u = self.up_M
        return (k * u[0], k * u[1], k * u[2])

    def enu_from_M(self, r_M: Sequence[float]) -> Vec3:
        """Tangent-plane ENU offsets of a Moon-fixed point from the site surface point, m."""
        o, e, n, u = self.r_M, self.east_M, self.north_M, self.up_M
        d = (r_M[0] - o[0], r_M[1] - o[1], r_M[2] - o[2])
        return (d[0] * e[0] + d[1] * e[1] + d[2] * e[2], d[0] * n[0] + d[1] * n[1] + d[2] * n[2],
                d[0] * u[0] + d[1] * u[1] + d[2] * u[2])

    def M_from_enu(self, east_m: float, north_m: float, up_m: float) -> Vec3:
        """Inverse of :meth:`enu_from_M`: frame-M position of a site-ENU point, m."""
        o, e, n, u = self.r_M, self.east_M, self.north_M, self.up_M
        return tuple(o[i] + east_m * e[i] + north_m * n[i] + up_m * u[i]  # type: ignore
                     for i in range(3))

    def map_from_M(self, r_M: Sequence[float]) -> tuple[float, float]:
        """Map coordinates (gnomonic east, north; module docstring) of a Moon-fixed point, m.

        Raises:
            ValueError: The point is 90° or more from the site (no gnomonic image).
        """
        e, n, u = self.east_M, self.north_M, self.up_M
        du = r_M[0] * u[0] + r_M[1] * u[1] + r_M[2] * u[2]
        if du <= 0.0:
            raise ValueError("point is on the far hemisphere from the landing site; map "
                             "coordinates exist only within 90° of the site")
        k = (R_MOON_M + self.elevation_m) / du
        return (k * (r_M[0] * e[0] + r_M[1] * e[1] + r_M[2] * e[2]),
                k * (r_M[0] * n[0] + r_M[1] * n[1] + r_M[2] * n[2]))

    def M_from_map(self, east_m: float, north_m: float, height_m: float = 0.0) -> Vec3:
        """Frame-M point at ``height_m`` above the sphere over map coordinates (east, north)."""
        e, n, u = self.east_M, self.north_M, self.up_M
        rho = R_MOON_M + self.elevation_m
        a, b = east_m / rho, north_m / rho
        d = unit((u[0] + a * e[0] + b * n[0], u[1] + a * e[1] + b * n[1],
                  u[2] + a * e[2] + b * n[2]))
        k = R_MOON_M + height_m
        return (k * d[0], k * d[1], k * d[2])

    def as_dict(self) -> dict:
        """JSON-ready ``{lat_deg, lon_deg, elevation_m, name}``."""
        return {"lat_deg": self.lat_deg, "lon_deg": self.lon_deg,
                "elevation_m": self.elevation_m, "name": self.name}


def default_site() -> LandingSite:
    """The default landing site under the ``descent-orbit`` track (module docstring)."""
    return LandingSite(DEFAULT_SITE_LAT_DEG, DEFAULT_SITE_LON_DEG, SITE_ELEVATION_M,
                       "descent-orbit site (synthetic mare)")


def site_for_descent_orbit(epoch_ns: int = DEFAULT_EPOCH_NS,
                           downrange_m: float = SITE_DOWNRANGE_M,
                           flight_time_s: float = SITE_FLIGHT_TIME_S,
                           elevation_m: float = SITE_ELEVATION_M) -> tuple[LandingSite, float]:
    """Site under the ``descent-orbit`` scenario's track for a scenario epoch.

    Uses the scenario's two-body geometry (12.6 × 100 km terminator orbit, perilune half a
    revolution after the start; :mod:`onboard_sim.scenarios`): the site is the orbit-plane
    direction ``downrange_m / R`` beyond the perilune, in frame M at PDI + ``flight_time_s``.

    Returns:
        (site, track azimuth at the site in deg from north through east, direction of travel,
        from the Moon-fixed PDI sub-point through the site).
    """
    from .environment import MU_MOON_M3_S2, sun_direction_I

    sun = sun_direction_I(epoch_ns)
    node = unit(cross((0.0, 0.0, 1.0), sun))
    p = (-node[0], -node[1], -node[2])  # descent-orbit: perilune opposite the node (DOI point)
    h = unit(sun)
    q = cross(h, p)
    a = R_MOON_M + 0.5 * (12.6e3 + 100e3)
    t_pdi_s = math.pi * math.sqrt(a ** 3 / MU_MOON_M3_S2)
    th = downrange_m / R_MOON_M
    u_I = tuple(math.cos(th) * p[i] + math.sin(th) * q[i] for i in range(3))
    t_land_ns = epoch_ns + int(round((t_pdi_s + flight_time_s) * 1e9))
    u_M = _mv(moon_pa_from_i(t_land_ns), u_I)
    lat = math.degrees(math.asin(max(-1.0, min(1.0, u_M[2]))))
    lon = math.degrees(math.atan2(u_M[1], u_M[0]))
    site = LandingSite(lat, lon, elevation_m, "descent-orbit site (synthetic mare)")
    p_M = _mv(moon_pa_from_i(epoch_ns + int(round(t_pdi_s * 1e9))), p)
    pe, pn = site.map_from_M(p_M)
    az = math.degrees(math.atan2(-pe, -pn)) % 360.0  # travel: from the PDI point to the site
    return site, az


# --- small helpers ----------------------------------------------------------------------------


def _mv(m: Sequence[Sequence[float]], v: Sequence[float]) -> Vec3:
    r0, r1, r2 = m
    return (r0[0] * v[0] + r0[1] * v[1] + r0[2] * v[2], r1[0] * v[0] + r1[1] * v[1] + r1[2] * v[2],
            r2[0] * v[0] + r2[1] * v[1] + r2[2] * v[2])


def _mtv(m: Sequence[Sequence[float]], v: Sequence[float]) -> Vec3:
    """``mᵀ v``."""
    r0, r1, r2 = m
    return (r0[0] * v[0] + r1[0] * v[1] + r2[0] * v[2], r0[1] * v[0] + r1[1] * v[1] + r2[1] * v[2],
            r0[2] * v[0] + r1[2] * v[1] + r2[2] * v[2])


def _mm(a: Sequence[Sequence[float]], b: Sequence[Sequence[float]]) -> Mat3:
    # unrolled (MoonFrame.pa_from_i calls it every physics step); same sums, same order
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = a
    (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = b
    return ((a00 * b00 + a01 * b10 + a02 * b20, a00 * b01 + a01 * b11 + a02 * b21,
             a00 * b02 + a01 * b12 + a02 * b22),
            (a10 * b00 + a11 * b10 + a12 * b20, a10 * b01 + a11 * b11 + a12 * b21,
             a10 * b02 + a11 * b12 + a12 * b22),
            (a20 * b00 + a21 * b10 + a22 * b20, a20 * b01 + a21 * b11 + a22 * b21,
             a20 * b02 + a21 * b12 + a22 * b22))


def _mmt(a: Sequence[Sequence[float]], b: Sequence[Sequence[float]]) -> Mat3:
    """``a bᵀ``."""
    return tuple(tuple(a[i][0] * b[j][0] + a[i][1] * b[j][1] + a[i][2] * b[j][2]
                       for j in range(3)) for i in range(3))  # type: ignore[return-value]


# --- Moon rotation ------------------------------------------------------------------------------


class MoonFrame:
    """Rotation I → M (``v_M = M v_I``) at simulation times, cheap enough for every step.

    The exact :func:`onboard_sim.environment.moon_pa_from_i` is evaluated at nodes every
    ``node_s``; in between, the relative rotation of the bracketing nodes is applied at a
    constant rate (the Moon's rate changes by ~1e-8 of itself in a minute, so the interpolation
    error is < 1e-12 rad, against 1e-3 m of surface position per 6e-10 rad).

    Args:
        epoch_ns: Unix-epoch ns of simulation time 0.
        node_s: Node spacing, s.
    """

    def __init__(self, epoch_ns: int, node_s: float = 60.0) -> None:
        self.epoch_ns = int(epoch_ns)
        self._node_ns = max(1, int(round(node_s * 1e9)))
        self._k: int | None = None
        self._ma: Mat3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
        self._phi: Vec3 = (0.0, 0.0, 0.0)
        self._omega_I: Vec3 = (0.0, 0.0, 0.0)
        self._t_last: int | None = None
        self._m_last: Mat3 = self._ma

    def _load(self, k: int) -> None:
        t0 = k * self._node_ns
        ma = moon_pa_from_i(self.epoch_ns + t0)
        mb = moon_pa_from_i(self.epoch_ns + t0 + self._node_ns)
        # Δ = M_b M_aᵀ is the rotation (in M axes) that carries the frame over one node step;
        # its rotation vector φ gives ω_M = −φ/Δt (components of fixed vectors in a frame
        # turning at ω change as −ω × v).
        phi = q_to_rotvec(dcm_to_q(_mmt(mb, ma)))
        dt = self._node_ns * 1e-9
        self._k, self._ma, self._phi = k, ma, phi
        self._omega_I = _mtv(ma, (-phi[0] / dt, -phi[1] / dt, -phi[2] / dt))

    def pa_from_i(self, t_ns: int) -> Mat3:
        """``M`` (rows) with ``v_M = M v_I`` at simulation time ``t_ns``."""
        if t_ns == self._t_last:
            return self._m_last  # contact, rangefinders and truth ask at the same instant
        k = t_ns // self._node_ns
        if k != self._k:
            self._load(k)
        a = (t_ns - k * self._node_ns) / self._node_ns
        if a == 0.0:
            return self._ma
        p = self._phi
        m = _mm(q_to_dcm(q_from_rotvec((a * p[0], a * p[1], a * p[2]))), self._ma)
        self._t_last, self._m_last = t_ns, m
        return m

    def omega_I(self, t_ns: int) -> Vec3:
        """Angular velocity of frame M wrt I, components in I, rad/s (≈ 2.66e-6 along the
        lunar pole)."""
        k = t_ns // self._node_ns
        if k != self._k:
            self._load(k)
        return self._omega_I


# --- height patches ---------------------------------------------------------------------------


class GridPatch:
    """Regular grid of height offsets in map coordinates, bilinear, zero outside.

    Grid axes: ``x`` along ``azimuth_deg`` (from north through east), ``y`` to its right;
    ``x = (e − ce) sin az + (n − cn) cos az``, ``y = (e − ce) cos az − (n − cn) sin az``.
    Nodes ``x0 + i·dx`` (i < nx), ``y0 + j·dx`` (j < ny); ``values[j, i]``.

    Args:
        values: (ny, nx) offsets, m (copied, made read-only).
        spacing_m: Node spacing dx, m.
        x0_m, y0_m: Coordinates of node (0, 0) on the patch axes, m.
        centre_e_m, centre_n_m: Map coordinates of the patch axes' origin, m.
        azimuth_deg: Direction of the x axis, deg from north through east.
        name: Label.
        dtype: Storage type: float64 (default) or float32 (the fine site levels: 16 M nodes
            take 64 MB instead of 128 MB; heights are offsets of a few metres, so float32
            keeps them to ~1 µm).
    """

    def __init__(self, values: np.ndarray, spacing_m: float, x0_m: float, y0_m: float,
                 centre_e_m: float = 0.0, centre_n_m: float = 0.0, azimuth_deg: float = 90.0,
                 name: str = "", dtype: type = np.float64) -> None:
        v = np.array(values, dtype=dtype, order="C")
        if v.ndim != 2 or v.shape[0] < 2 or v.shape[1] < 2:
            raise ValueError("a grid patch needs a 2-D array of at least 2 × 2 heights")
        if not np.all(np.isfinite(v)):
            raise ValueError("grid patch heights must be finite (check the DEM for NaN holes)")
        v.setflags(write=False)
        self.values = v
        self.ny, self.nx = v.shape
        self.spacing_m = float(spacing_m)
        self.x0_m, self.y0_m = float(x0_m), float(y0_m)
        self.centre_e_m, self.centre_n_m = float(centre_e_m), float(centre_n_m)
        self.azimuth_deg = float(azimuth_deg)
        self.name = name
        self._sa = math.sin(self.azimuth_deg * _DEG)
        self._ca = math.cos(self.azimuth_deg * _DEG)
        self._inv = 1.0 / self.spacing_m
        self._mv = memoryview(v.reshape(-1))
        self._nx1, self._ny1 = self.nx - 1, self.ny - 1
        # Gradient bound per cell: inside a bilinear cell ∂h/∂x is linear in y between the
        # two x-edge differences, so |∂h/∂x| ≤ their max / dx (likewise for y).
        dvx = np.abs(np.diff(v, axis=1))
        dvy = np.abs(np.diff(v, axis=0))
        g = np.hypot(np.maximum(dvx[:-1], dvx[1:]), np.maximum(dvy[:, :-1], dvy[:, 1:]))
        del dvx, dvy
        g *= self._inv
        if g.dtype != np.float64:
            g *= 1.0 + 1e-6   # float32 rounding of the differences: keep the bound a bound
        self.tan_slope_max = float(g.max())
        """Bound on the gradient magnitude of the bilinear surface (map coordinates)."""
        # Local bounds for the ray march: the max over each tile of TILE_CELLS² cells, then
        # over its 3 × 3 neighbourhood, so it holds anywhere within one tile of a point.
        tc = TILE_CELLS
        self._ti_n, self._tj_n = -(-self._nx1 // tc), -(-self._ny1 // tc)
        gp = np.zeros((self._tj_n * tc, self._ti_n * tc))
        gp[:self._ny1, :self._nx1] = g
        tiles = np.pad(gp.reshape(self._tj_n, tc, self._ti_n, tc).max(axis=(1, 3)), 1)
        block = np.zeros((self._tj_n, self._ti_n))
        for dj in range(3):
            for di in range(3):
                np.maximum(block, tiles[dj:dj + self._tj_n, di:di + self._ti_n], out=block)
        self._block = memoryview(block.reshape(-1))
        self.tile_m = tc * self.spacing_m
        """Tile size of the local slope bounds, m."""
        self._w_m = self._nx1 * self.spacing_m
        self._h_m = self._ny1 * self.spacing_m
        self.min_m, self.max_m = float(v.min()), float(v.max())
        xs = (self.x0_m, self.x0_m + self._nx1 * self.spacing_m)
        ys = (self.y0_m, self.y0_m + self._ny1 * self.spacing_m)
        self.reach_m = max(math.hypot(x, y) for x in xs for y in ys) + math.hypot(
            self.centre_e_m, self.centre_n_m)
        """Largest map distance from the site of any node, m."""

    def __getstate__(self) -> dict:
        # memoryviews do not pickle: ship the arrays (the heights once), rebuild the views.
        state = dict(self.__dict__)
        del state["_mv"]
        state["_block"] = np.frombuffer(self._block, dtype=np.float64).copy()
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.values.setflags(write=False)
        self._mv = memoryview(self.values.reshape(-1))
        self._block = memoryview(state["_block"])

    def _share_values(self, values: np.ndarray) -> None:
        """Use ``values`` (equal to :attr:`values`, read-only: a view into a terrain's packed
        arrays) instead of this patch's own copy, which is then freed."""
        assert values.shape == self.values.shape and not values.flags.writeable
        self.values = values
        self._mv = memoryview(values.reshape(-1))

    def h(self, e: float, n: float) -> float:
        """Offset at map coordinates (e, n), m (0 outside the grid; the compiled twin the
        terrain uses is :func:`._terrain_kernel.patch_h`)."""
        de, dn = e - self.centre_e_m, n - self.centre_n_m
        fx = (de * self._sa + dn * self._ca - self.x0_m) * self._inv
        fy = (de * self._ca - dn * self._sa - self.y0_m) * self._inv
        if fx < 0.0 or fy < 0.0 or fx >= self._nx1 or fy >= self._ny1:
            return 0.0
        i, j = int(fx), int(fy)
        tx, ty = fx - i, fy - j
        v, nx = self._mv, self.nx
        k = j * nx + i
        a, b = v[k], v[k + 1]
        c, d = v[k + nx], v[k + nx + 1]
        lo = a + (b - a) * tx
        return lo + (c + (d - c) * tx - lo) * ty

    def local_slope(self, e: float, n: float) -> tuple[float, float]:
        """Slope bound valid within a map distance of (e, n), for the ray march (compiled
        twin: :func:`._terrain_kernel.patch_local_slope`).

        Returns:
            (tan bound, distance m): the gradient of this patch stays below the bound within
            the distance of (e, n). Inside: the tile-neighbourhood bound and one tile; within a
            tile outside: the patch's global bound, unlimited; farther out: 0 up to the
            (Chebyshev) distance to the patch.
        """
        de, dn = e - self.centre_e_m, n - self.centre_n_m
        x = de * self._sa + dn * self._ca - self.x0_m
        y = de * self._ca - dn * self._sa - self.y0_m
        out = max(-x, x - self._w_m, -y, y - self._h_m)
        if out > self.tile_m:
            return 0.0, out
        if out > 0.0:
            return self.tan_slope_max, math.inf
        ti = min(int(x / self.tile_m), self._ti_n - 1)
        tj = min(int(y / self.tile_m), self._tj_n - 1)
        return self._block[tj * self._ti_n + ti], self.tile_m

    def h_array(self, e: np.ndarray, n: np.ndarray) -> np.ndarray:
        """Vectorised :meth:`h` (arrays of map coordinates, same shape), m."""
        de = np.asarray(e, dtype=float) - self.centre_e_m
        dn = np.asarray(n, dtype=float) - self.centre_n_m
        fx = (de * self._sa + dn * self._ca - self.x0_m) * self._inv
        fy = (de * self._ca - dn * self._sa - self.y0_m) * self._inv
        inside = (fx >= 0.0) & (fy >= 0.0) & (fx < self._nx1) & (fy < self._ny1)
        i = np.clip(np.floor(fx), 0, self._nx1 - 1).astype(np.int64)
        j = np.clip(np.floor(fy), 0, self._ny1 - 1).astype(np.int64)
        tx, ty = fx - i, fy - j
        v = self.values
        a, b = v[j, i], v[j, i + 1]
        c, d = v[j + 1, i], v[j + 1, i + 1]
        lo = a + (b - a) * tx
        out = lo + (c + (d - c) * tx - lo) * ty
        return np.where(inside, out, 0.0)

    def node_map_coords(self) -> tuple[np.ndarray, np.ndarray]:
        """Map coordinates (e, n) of every node, two (ny, nx) arrays, m."""
        x = self.x0_m + self.spacing_m * np.arange(self.nx)
        y = self.y0_m + self.spacing_m * np.arange(self.ny)
        xx, yy = np.meshgrid(x, y)
        # inverse of the axis rotation: e = x sin az + y cos az, n = x cos az − y sin az
        return (self.centre_e_m + xx * self._sa + yy * self._ca,
                self.centre_n_m + xx * self._ca - yy * self._sa)

    def pack(self) -> bytes:
        """Header ``>ddddddII`` (spacing, x0, y0, centre east, centre north, azimuth; nx, ny)
        and the values as big-endian float32, row j = 0 first (see :meth:`Terrain.pack`)."""
        head = struct.pack(">ddddddII", self.spacing_m, self.x0_m, self.y0_m, self.centre_e_m,
                           self.centre_n_m, self.azimuth_deg, self.nx, self.ny)
        return head + self.values.astype(">f4").tobytes()


# --- terrain ------------------------------------------------------------------------------------


class Terrain:
    """Surface height over the Moon-fixed sphere near a landing site.

    Height at map coordinates (e, n): ``site.elevation_m + Σ patch.h(e, n)``; farther than
    ``horizon_deg`` from the site, ``site.elevation_m``.

    Args:
        site: Landing site (origin of the map coordinates).
        patches: Height-offset grids.
        name: Label.
        horizon_deg: Angular distance from the site beyond which only the elevation is used.
    """

    def __init__(self, site: LandingSite, patches: Sequence[GridPatch] = (), name: str = "",
                 horizon_deg: float = 60.0) -> None:
        self.site = site
        self.patches: tuple[GridPatch, ...] = tuple(patches)
        self.name = name
        self.radius_m = R_MOON_M
        self._e0 = float(site.elevation_m)
        self._rho = R_MOON_M + self._e0
        self._U, self._E, self._N = site.up_M, site.east_M, site.north_M
        self._cos_hz = math.cos(horizon_deg * _DEG)
        self._horizon_deg = float(horizon_deg)
        # Slope bound per ground metre: map coordinates stretch ground distances by up to
        # sec²θ (gnomonic, radial direction) at the patch's farthest node.
        t = 0.0
        self._stretch: list[float] = []
        for p in self.patches:
            s = 1.0 + (p.reach_m / self._rho) ** 2
            self._stretch.append(s)
            t += p.tan_slope_max * s
        self.tan_slope_max = t
        """Bound on the surface gradient anywhere (height per metre of arc on the sphere of the
        site's radius), used by the ray march for its Lipschitz constant."""
        self.min_height_m = self._e0 + sum(min(0.0, p.min_m) for p in self.patches)
        self.max_height_m = self._e0 + sum(max(0.0, p.max_m) for p in self.patches)
        """Bounds of the surface height above the sphere anywhere, m."""
        self.seed: int | None = None
        """Generator seed (:func:`generate_terrain`), else None."""
        self.config: TerrainConfig | None = None
        """Generator parameters (:func:`generate_terrain`), else None."""
        self.craters: dict[str, list[tuple[float, float, float, float, float]]] = {}
        """Generated craters by patch name: (x, y on the patch axes m, radius, depth, rim)."""
        self.boulders_en: np.ndarray = np.zeros((0, 4))
        """Boulders, (n, 4): east m, north m (map), diameter m, height m."""
        self.synth: SynthResult | None = None
        """The site levels as generated (:mod:`onboard_sim._terrain_synth`), else None."""
        self.dtm: Dtm | None = None
        """The user DTM this terrain was loaded from (:func:`load_dtm`), else None."""
        self._pack()

    def _pack(self) -> None:
        # The compiled height lookup and ray cast (:mod:`._terrain_kernel`) read the patches
        # from two flat arrays; the patches then use views into them (no second copy).
        kf, k32, views = _tk.pack(self._e0, self._rho, self._U, self._E, self._N,
                                  self._cos_hz, self.patches, self._stretch)
        for p, v in zip(self.patches, views):
            p._share_values(v)
        self._kf, self._k32 = kf, k32
        # A subclass with its own height model (PlaneTerrain) takes the Python ray march.
        # (One that overrides ``_h_map`` must override ``_height_u`` too.)
        c = type(self)
        self._compiled = (c._height_u is Terrain._height_u and c._h_map is Terrain._h_map
                          and c._local_slope is Terrain._local_slope
                          and c._clearance is Terrain._clearance)

    def __deepcopy__(self, memo: dict) -> "Terrain":
        # The truth terrain is immutable (read-only height arrays): copies of a vehicle or a
        # spacecraft (Monte Carlo, checkpoints) share it instead of copying ~250 MB.
        return self

    def __getstate__(self) -> dict:
        # The packed arrays repeat the patches' data: a pickle carries the patches only.
        state = dict(self.__dict__)
        del state["_kf"], state["_k32"], state["_compiled"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._pack()

    # --- heights ---------------------------------------------------------------------------

    def _h_map(self, e: float, n: float) -> float:
        h = self._e0
        for p in self.patches:
            h += p.h(e, n)
        return h

    def height_m(self, east_m: float, north_m: float) -> float:
        """Surface height above the 1737.4 km sphere at map coordinates (east, north) from the
        site, m (map coordinates: module docstring; ≈ site ENU offsets near the site)."""
        return self._h_map(east_m, north_m)

    def heights_m(self, east_m: np.ndarray, north_m: np.ndarray) -> np.ndarray:
        """Vectorised :meth:`height_m` (for plots, resampling, ground tools), m."""
        e = np.asarray(east_m, dtype=float)
        n = np.asarray(north_m, dtype=float)
        h = np.full(np.broadcast(e, n).shape, self._e0)
        for p in self.patches:
            h = h + p.h_array(e, n)
        return h

    def _height_u(self, ux: float, uy: float, uz: float) -> float:
        """Height over the unit direction u (frame M), m: the map point of u (gnomonic, the
        site's surface radius), ``_h_map`` there; within ``horizon_deg`` of the site only
        (compiled: :func:`._terrain_kernel.height_u`)."""
        return _tk.height_u(self._kf, self._k32, ux, uy, uz)

    def height_at_M(self, r_M: Sequence[float]) -> float:
        """Height of the surface under (radially) a Moon-fixed point, m above the sphere."""
        x, y, z = float(r_M[0]), float(r_M[1]), float(r_M[2])
        r = math.sqrt(x * x + y * y + z * z)
        return self._height_u(x / r, y / r, z / r)

    def altitude_M(self, r_M: Sequence[float]) -> float:
        """Height of a Moon-fixed point above the surface under it (radial), m."""
        x, y, z = float(r_M[0]), float(r_M[1]), float(r_M[2])
        r = math.sqrt(x * x + y * y + z * z)
        return r - R_MOON_M - self._height_u(x / r, y / r, z / r)

    def _clearance(self, x: float, y: float, z: float) -> tuple[float, float, float, float]:
        """(radial clearance above the surface m, unit radial ux, uy, uz) at a frame-M point."""
        r = math.sqrt(x * x + y * y + z * z)
        ux, uy, uz = x / r, y / r, z / r
        return r - R_MOON_M - self._height_u(ux, uy, uz), ux, uy, uz

    def _local_slope(self, ux: float, uy: float, uz: float) -> tuple[float, float]:
        """(slope bound per metre of arc on the site sphere, map distance it holds for) near
        the unit direction u; the march's local Lipschitz data: the sum over the patches of
        :meth:`GridPatch.local_slope` at the map point of u times each patch's gnomonic
        stretch, and the least of their distances (compiled:
        :func:`._terrain_kernel.local_slope`)."""
        return _tk.local_slope(self._kf, ux, uy, uz, self.tan_slope_max)

    def slope_deg(self, east_m: float, north_m: float, baseline_m: float = 2.0) -> float:
        """Surface slope from the local horizontal at map coordinates, deg (central
        differences over ``baseline_m``)."""
        b = 0.5 * baseline_m
        ge = (self._h_map(east_m + b, north_m) - self._h_map(east_m - b, north_m)) / baseline_m
        gn = (self._h_map(east_m, north_m + b) - self._h_map(east_m, north_m - b)) / baseline_m
        return math.degrees(math.atan(math.hypot(ge, gn)))

    def covers_map(self, east_m: float, north_m: float) -> bool:
        """True when (east, north) lies inside one of the patches (modelled relief)."""
        for p in self.patches:
            de, dn = east_m - p.centre_e_m, north_m - p.centre_n_m
            fx = (de * p._sa + dn * p._ca - p.x0_m) * p._inv
            fy = (de * p._ca - dn * p._sa - p.y0_m) * p._inv
            if 0.0 <= fx <= p._nx1 and 0.0 <= fy <= p._ny1:
                return True
        return False

    def covers_M(self, r_M: Sequence[float]) -> bool:
        """:meth:`covers_map` for the point under a Moon-fixed position."""
        try:
            return self.covers_map(*self.site.map_from_M(r_M))
        except ValueError:
            return False

    # --- landing hazards (truth) --------------------------------------------------------------

    def footprint_hazards(self, east_m: np.ndarray, north_m: np.ndarray,
                          radius_m: float = FOOTPRINT_RADIUS_M) -> dict[str, np.ndarray]:
        """Truth hazard figures of lander footprints centred at map points.

        The footprint is the disc of ``radius_m``, sampled every ``radius_m / 6`` (~110
        points); a plane is fitted to the heights by least squares.

        Args:
            east_m, north_m: (n,) footprint centres, map coordinates, m.
            radius_m: Footprint radius, m (default: the pads' 1.34 m circle plus pad size).

        Returns:
            ``slope_deg`` (n,) slope of the fitted plane; ``roughness_m`` (n,) largest height
            deviation from it; ``boulder`` (n,) bool: a boulder overlaps the disc;
            ``safe`` (n,) bool: slope ≤ :data:`SAFE_SLOPE_MAX_DEG`, roughness ≤
            :data:`SAFE_ROUGHNESS_MAX_M` and no boulder.
        """
        e = np.atleast_1d(np.asarray(east_m, dtype=float))
        n = np.atleast_1d(np.asarray(north_m, dtype=float))
        st = radius_m / 6.0
        g = np.arange(-6, 7) * st
        ox, oy = np.meshgrid(g, g)
        keep = ox ** 2 + oy ** 2 <= radius_m ** 2 + 1e-9
        ox, oy = ox[keep], oy[keep]
        a = np.column_stack([np.ones_like(ox), ox, oy])
        pinv = np.linalg.pinv(a)                    # (3, k)
        h = self.heights_m(e[:, None] + ox[None, :], n[:, None] + oy[None, :])  # (n, k)
        coef = h @ pinv.T                           # (n, 3)
        res = h - coef @ a.T
        slope = np.degrees(np.arctan(np.hypot(coef[:, 1], coef[:, 2])))
        rough = np.max(np.abs(res), axis=1)
        b = self.boulders_en
        if len(b):
            d = np.hypot(e[:, None] - b[None, :, 0], n[:, None] - b[None, :, 1])
            boulder = np.any(d < radius_m + 0.5 * b[None, :, 2], axis=1)
        else:
            boulder = np.zeros(e.shape, dtype=bool)
        safe = (slope <= SAFE_SLOPE_MAX_DEG) & (rough <= SAFE_ROUGHNESS_MAX_M) & ~boulder
        return {"slope_deg": slope, "roughness_m": rough, "boulder": boulder, "safe": safe}

    def is_safe(self, east_m: float, north_m: float,
                radius_m: float = FOOTPRINT_RADIUS_M) -> bool:
        """A footprint at (east, north) is hazard-free (:meth:`footprint_hazards`)."""
        return bool(self.footprint_hazards(np.array([east_m]), np.array([north_m]),
                                           radius_m)["safe"][0])

    def nearest_safe_spot(self, east_m: float, north_m: float, max_radius_m: float = 20.0,
                          step_m: float = 0.5, radius_m: float = FOOTPRINT_RADIUS_M
                          ) -> tuple[float, float] | None:
        """Nearest hazard-free footprint centre to (east, north) on a ``step_m`` grid within
        ``max_radius_m`` (truth: what a perfect safe-spot identification would choose), or
        None. Candidates are checked in order of distance, in batches."""
        k = int(max_radius_m / step_m)
        g = np.arange(-k, k + 1) * step_m
        ox, oy = np.meshgrid(g, g)
        r = np.hypot(ox, oy).ravel()
        order = np.argsort(r, kind="stable")
        order = order[r[order] <= max_radius_m]
        ox, oy = ox.ravel()[order], oy.ravel()[order]
        for i in range(0, len(ox), 256):
            ce, cn = east_m + ox[i:i + 256], north_m + oy[i:i + 256]
            ok = self.footprint_hazards(ce, cn, radius_m)["safe"]
            if np.any(ok):
                j = int(np.argmax(ok))
                return float(ce[j]), float(cn[j])
        return None

    # --- ray cast --------------------------------------------------------------------------

    def ray_range_M(self, origin_M: Sequence[float], dir_M: Sequence[float],
                    max_range_m: float, tol_m: float = 1e-5) -> float | None:
        """Distance along a ray to its first intersection with the surface.

        Marches with steps ``clearance / L`` (L bounds the rate of change of the radial
        clearance along the ray from a slope bound, so no step crosses the surface: the longer
        of the steps allowed by the global bound and by the local tile bound of the patches,
        valid within a tile), then refines the bracketing step by Illinois regula falsi.
        Cost: ~5-10 evaluations for a near-vertical SLRF ray, ~10-40 for an oblique LLRF ray.

        Args:
            origin_M: (3,) ray origin, frame M, m.
            dir_M: (3,) direction, frame M (normalised here).
            max_range_m: Longest range searched, m.
            tol_m: Range tolerance of the refinement, m.

        Returns:
            Range, m (0.0 when the origin is under the surface), or None when the ray does not
            meet the surface within ``max_range_m``.
        """
        if self._compiled:
            r = _tk.ray_range(self._kf, self._k32, float(origin_M[0]), float(origin_M[1]),
                              float(origin_M[2]), float(dir_M[0]), float(dir_M[1]),
                              float(dir_M[2]), float(max_range_m), float(tol_m),
                              self.tan_slope_max, self.min_height_m)
            return None if r == _tk.NO_HIT else r
        return self._ray_range_py(origin_M, dir_M, max_range_m, tol_m)

    def _ray_range_py(self, origin_M: Sequence[float], dir_M: Sequence[float],
                      max_range_m: float, tol_m: float = 1e-5) -> float | None:
        """:meth:`ray_range_M` in Python, on the height model of ``_clearance`` and
        ``_local_slope`` (subclasses with their own, e.g. :class:`PlaneTerrain`; the statement
        of :func:`._terrain_kernel.ray_range`)."""
        # Python floats: numpy scalars would make every operation below several times slower.
        dx, dy, dz = float(dir_M[0]), float(dir_M[1]), float(dir_M[2])
        dn = math.sqrt(dx * dx + dy * dy + dz * dz)
        dx, dy, dz = dx / dn, dy / dn, dz / dn
        ox, oy, oz = float(origin_M[0]), float(origin_M[1]), float(origin_M[2])
        f, ux, uy, uz = self._clearance(ox, oy, oz)
        if f <= 0.0:
            return 0.0
        # Slope per metre of ray travel: the sub-point moves ρ/|p| as fast as the ray's
        # horizontal motion, and |p| ≥ R + min height.
        r_lo = R_MOON_M + max(-1e5, min(0.0, self.min_height_m))
        k_r = max(1.0, self._rho / r_lo) * 1.001
        ts_g = self.tan_slope_max * k_r
        U = self._U
        min_step = max(tol_m, 1e-3)
        t = 0.0
        for _ in range(10_000):
            c = dx * ux + dy * uy + dz * uz  # cosine of the ray from the local up
            s = math.sqrt(max(0.0, 1.0 - c * c))
            ac = abs(c)
            # Safe step with the global slope bound: sup |d clearance / dt| over a step of at
            # most sb is |c| + sin γ · slope plus the turn of the local vertical (≤ sb/|p|).
            sb = max_range_m - t
            q = f / (ac + s * ts_g + 1e-3)
            if q < sb:
                sb = q
            lip = ac + s * ts_g + sb / (r_lo + f) * (1.0 + ts_g) + 1e-12
            step = f / lip
            if s * ts_g > 0.2 * ac:
                # Oblique ray: the local bound (valid within ``cap`` map metres) may allow a
                # longer step; near-vertical rays would gain < 20 %.
                ts_l, cap = self._local_slope(ux, uy, uz)
                ts_l *= k_r
                if cap < math.inf:
                    # map metres per ray metre: gnomonic stretch sec²θ at the farthest point
                    # the step can reach
                    du = max(1e-3, ux * U[0] + uy * U[1] + uz * U[2])
                    d_map = self._rho * math.sqrt(max(0.0, 1.0 - du * du)) / du + cap
                    cap /= k_r * (1.0 + (d_map / self._rho) ** 2)
                sb = min(max_range_m - t, f / (ac + s * ts_l + 1e-3), cap)
                lip = ac + s * ts_l + sb / (r_lo + f) * (1.0 + ts_l) + 1e-12
                stl = f / lip
                if stl > sb:
                    stl = sb
                if stl > step:
                    step = stl
            if t + step >= max_range_m:
                # The clearance stays positive up to max range: no hit in range.
                return None
            t_new = min(t + max(step, min_step), max_range_m)
            f_new, ux, uy, uz = self._clearance(ox + t_new * dx, oy + t_new * dy, oz + t_new * dz)
            if f_new <= 0.0:
                return self._refine(ox, oy, oz, dx, dy, dz, t, f, t_new, f_new, tol_m)
            t, f = t_new, f_new
            if t >= max_range_m:
                return None
        raise RuntimeError("terrain ray march did not converge in 10000 steps; the slope bound "
                           "of this terrain is probably wrong (report this)")

    def _refine(self, ox: float, oy: float, oz: float, dx: float, dy: float, dz: float,
                ta: float, fa: float, tb: float, fb: float, tol_m: float) -> float:
        side = 0
        t = tb
        for _ in range(100):
            if tb - ta <= tol_m:
                break
            t = tb - fb * (tb - ta) / (fb - fa)
            if not ta < t < tb:
                t = 0.5 * (ta + tb)
            f, _, _, _ = self._clearance(ox + t * dx, oy + t * dy, oz + t * dz)
            if abs(f) < 1e-9:
                return t
            if f > 0.0:
                ta, fa = t, f
                if side == 1:
                    fb *= 0.5
                side = 1
            else:
                tb, fb = t, f
                if side == -1:
                    fa *= 0.5
                side = -1
        # The bracket is below the tolerance: its secant point.
        return tb - fb * (tb - ta) / (fb - fa) if fb != fa else tb

    # --- onboard copy ---------------------------------------------------------------------

    def coarse_copy(self, spacing_m: float = ONBOARD_SPACING_M, name: str = "") -> "Terrain":
        """The onboard terrain model: this terrain sampled at the nodes of one grid.

        The grid is aligned with this terrain's first patch (the track strip of the default
        terrain) and covers it; node values are the truth heights there, rounded to float32
        (what is uplinked and checksummed). Between nodes the copy interpolates bilinearly,
        so it agrees with the truth to the truth's curvature times spacing²/8.

        Raises:
            ValueError: This terrain has no patch to take the extent from.
        """
        if not self.patches:
            raise ValueError("a flat terrain has no extent to copy; there is nothing to model")
        p0 = self.patches[0]
        x1 = p0.x0_m + p0._nx1 * p0.spacing_m
        y1 = p0.y0_m + p0._ny1 * p0.spacing_m
        nx = int(math.floor((x1 - p0.x0_m) / spacing_m + 1e-9)) + 1
        ny = int(math.floor((y1 - p0.y0_m) / spacing_m + 1e-9)) + 1
        coarse = GridPatch(np.zeros((ny, nx)), spacing_m, p0.x0_m, p0.y0_m, p0.centre_e_m,
                           p0.centre_n_m, p0.azimuth_deg)
        e, n = coarse.node_map_coords()
        vals = (self.heights_m(e, n) - self._e0).astype(np.float32).astype(np.float64)
        patch = GridPatch(vals, spacing_m, p0.x0_m, p0.y0_m, p0.centre_e_m, p0.centre_n_m,
                          p0.azimuth_deg, name="onboard")
        return Terrain(self.site, (patch,), name or f"{self.name} onboard {spacing_m:g} m",
                       self._horizon_deg)

    def pack(self) -> bytes:
        """Canonical bytes of the model, big-endian: ``>dddI`` (site lat, lon, elevation,
        number of patches), then per patch ``>ddddddII`` (spacing, x0, y0, centre east,
        centre north, azimuth; nx, ny) and nx·ny float32 values, row j = 0 first."""
        s = self.site
        out = struct.pack(">dddI", s.lat_deg, s.lon_deg, s.elevation_m, len(self.patches))
        return out + b"".join(p.pack() for p in self.patches)

    def crc32(self) -> int:
        """CRC-32 (zlib/ISO-HDLC, as the braking table) of :meth:`pack`."""
        return zlib.crc32(self.pack()) & 0xFFFFFFFF


class PlaneTerrain(Terrain):
    """A true plane through the site surface point (closed-form checks of the ray cast and
    the contact model). Its normal is tilted ``slope_deg`` from the site vertical towards the
    downhill azimuth. Heights are exact: the radial line over u meets the plane at
    ``t = n̂·p0 / n̂·u``.

    Args:
        site: Landing site (the plane contains its surface point).
        slope_deg: Slope, deg (< 80).
        downhill_azimuth_deg: Direction of steepest descent, deg from north through east.
    """

    def __init__(self, site: LandingSite, slope_deg: float,
                 downhill_azimuth_deg: float = 90.0) -> None:
        super().__init__(site, (), f"plane {slope_deg:g}°", horizon_deg=30.0)
        s, a = slope_deg * _DEG, downhill_azimuth_deg * _DEG
        U, E, N = self._U, self._E, self._N
        d = tuple(math.sin(a) * E[i] + math.cos(a) * N[i] for i in range(3))
        self.normal_M: Vec3 = unit(tuple(math.cos(s) * U[i] + math.sin(s) * d[i]
                                         for i in range(3)))  # type: ignore[arg-type]
        p0 = site.r_M
        self._np0 = sum(self.normal_M[i] * p0[i] for i in range(3))
        self.tan_slope_max = math.tan(s) * 1.01 + 0.01
        self.min_height_m = -math.inf
        self.max_height_m = math.inf
        self.plane_slope_deg = float(slope_deg)

    def _height_u(self, ux: float, uy: float, uz: float) -> float:
        nm = self.normal_M
        c = ux * nm[0] + uy * nm[1] + uz * nm[2]
        if c <= 0.05:
            return self._e0
        return self._np0 / c - R_MOON_M

    def _local_slope(self, ux: float, uy: float, uz: float) -> tuple[float, float]:
        return self.tan_slope_max, math.inf

    def _h_map(self, e: float, n: float) -> float:
        U, E, N = self._U, self._E, self._N
        a, b = e / self._rho, n / self._rho
        x, y, z = (U[0] + a * E[0] + b * N[0], U[1] + a * E[1] + b * N[1],
                   U[2] + a * E[2] + b * N[2])
        r = math.sqrt(x * x + y * y + z * z)
        return self._height_u(x / r, y / r, z / r)

    def heights_m(self, east_m: np.ndarray, north_m: np.ndarray) -> np.ndarray:
        """Vectorised heights (element by element; tests and plots only)."""
        e = np.asarray(east_m, dtype=float)
        n = np.asarray(north_m, dtype=float)
        return np.vectorize(self._h_map)(e, n)

    def ray_plane_range_M(self, origin_M: Sequence[float], dir_M: Sequence[float]
                          ) -> float | None:
        """Closed-form ray-plane intersection distance (None when parallel or behind)."""
        d = unit(dir_M)
        nm = self.normal_M
        den = sum(nm[i] * d[i] for i in range(3))
        if abs(den) < 1e-15:
            return None
        t = (self._np0 - sum(nm[i] * origin_M[i] for i in range(3))) / den
        return t if t >= 0.0 else None


def flat_terrain(site: LandingSite | None = None) -> Terrain:
    """The sphere at the site elevation (no relief)."""
    return Terrain(site or default_site(), (), "flat")


# --- generator ------------------------------------------------------------------------------


@dataclass(frozen=True)
class TerrainConfig:
    """Parameters of the synthetic truth terrain (module docstring for the defaults' basis).

    Attributes:
        track_azimuth_deg: Direction of travel of the descent ground track at the site, deg.
        strip_uprange_m, strip_downrange_m: Strip extent behind / beyond the site along the
            track, map metres.
        strip_half_width_m: Strip half width across the track, m.
        strip_spacing_m: Strip node spacing, m.
        strip_taper_m: Width of the taper to zero at the strip edges, m.
        wave_count: Number of regional cosine waves.
        wave_min_m, wave_max_m: Wavelength range, m (log-spaced).
        wave_rms_m: RMS height of the waves, m.
        strip_craters: Number of large craters in the strip.
        strip_crater_d_m: (min, max) crater diameter, m.
        strip_crater_depth_ratio: (min, max) depth / diameter.
        strip_crater_keepout_m: No large crater's 3-radius skirt within this of the site, m.
        site_half_size_m: Site patch half size, m (0: no site patch).
        site_spacing_m: Site patch node spacing, m.
        site_taper_m: Taper width at the site patch edges, m.
        roughness_rms_m: RMS of the site-patch fractal roughness, m.
        roughness_psd_exponent: β of the roughness PSD ∝ k^-β.
        roughness_max_wavelength_m: Longest roughness wavelength, m.
        site_craters: Number of small craters in the site patch.
        site_crater_d_m: (min, max) diameter, m (N(>D) ∝ D^-2 between them).
        site_crater_depth_ratio: (min, max) depth / diameter.
        site_clear_radius_m: No small crater's skirt within this of the site, m.
        rim_ratio: Rim height / depth.
        site_levels: The nested site levels (5 m base, 0.5 m, 5 cm with boulders; Hartmann
            craters; :mod:`onboard_sim._terrain_synth`), which replace the single site patch
            above (whose other ``site_*`` fields are then unused; ``site_half_size_m`` 0
            still means no site relief at all); None: the single site patch.
    """

    track_azimuth_deg: float = DEFAULT_TRACK_AZIMUTH_DEG
    strip_uprange_m: float = 1_150e3
    strip_downrange_m: float = 100e3
    strip_half_width_m: float = 32e3
    strip_spacing_m: float = 250.0
    strip_taper_m: float = 8e3
    wave_count: int = 24
    wave_min_m: float = 8e3
    wave_max_m: float = 300e3
    wave_rms_m: float = 120.0
    strip_craters: int = 12
    strip_crater_d_m: tuple[float, float] = (2e3, 8e3)
    strip_crater_depth_ratio: tuple[float, float] = (0.08, 0.15)
    strip_crater_keepout_m: float = 5e3
    site_half_size_m: float = 3000.0
    site_spacing_m: float = 5.0
    site_taper_m: float = 500.0
    roughness_rms_m: float = 1.0
    roughness_psd_exponent: float = 3.0
    roughness_max_wavelength_m: float = 500.0
    site_craters: int = 60
    site_crater_d_m: tuple[float, float] = (10.0, 300.0)
    site_crater_depth_ratio: tuple[float, float] = (0.12, 0.20)
    site_clear_radius_m: float = 80.0
    rim_ratio: float = 0.2
    site_levels: SynthConfig | None = SynthConfig()


def crater_profile(r_m: np.ndarray, radius_m: float, depth_m: float, rim_m: float) -> np.ndarray:
    """Crater height offset at distances ``r_m`` from its centre, m (module docstring)."""
    r = np.asarray(r_m, dtype=float)
    q = r / radius_m
    inside = rim_m - (depth_m + rim_m) * (1.0 - q * q)
    with np.errstate(divide="ignore"):
        outside = rim_m * (np.minimum(1.0, 1.0 / np.maximum(q, 1e-12) ** 3) - 1.0 / 27.0) / (
            1.0 - 1.0 / 27.0)
    return np.where(q <= 1.0, inside, np.where(q < 3.0, outside, 0.0))


def _taper(coord: np.ndarray, lo: float, hi: float, width: float) -> np.ndarray:
    """Smoothstep weight: 0 at the ends [lo, hi], 1 beyond ``width`` inside them."""
    d = np.minimum(coord - lo, hi - coord) / width
    d = np.clip(d, 0.0, 1.0)
    return d * d * (3.0 - 2.0 * d)


def _add_craters(vals: np.ndarray, xs: np.ndarray, ys: np.ndarray,
                 craters: Sequence[tuple[float, float, float, float, float]]) -> None:
    """Add craters (x, y, radius, depth, rim) to ``vals[j, i]`` at nodes (xs[i], ys[j])."""
    dx = xs[1] - xs[0]
    for cx, cy, a, d, hr in craters:
        i0 = max(0, int(math.floor((cx - 3 * a - xs[0]) / dx)))
        i1 = min(len(xs), int(math.ceil((cx + 3 * a - xs[0]) / dx)) + 1)
        j0 = max(0, int(math.floor((cy - 3 * a - ys[0]) / dx)))
        j1 = min(len(ys), int(math.ceil((cy + 3 * a - ys[0]) / dx)) + 1)
        if i0 >= i1 or j0 >= j1:
            continue
        xx, yy = np.meshgrid(xs[i0:i1] - cx, ys[j0:j1] - cy)
        vals[j0:j1, i0:i1] += crater_profile(np.hypot(xx, yy), a, d, hr)


def generate_terrain(site: LandingSite, config: TerrainConfig = TerrainConfig(),
                     seed: int = 0) -> Terrain:
    """Build the synthetic truth terrain (module docstring) deterministically from ``seed``.

    Draw order (fixed): waves, strip craters, site craters, roughness.
    """
    cfg = config
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x7E44A1]))
    patches: list[GridPatch] = []
    # -- strip: waves + large craters, on axes x along the track (site at 0), y to the right.
    dx = cfg.strip_spacing_m
    nx = int(round((cfg.strip_uprange_m + cfg.strip_downrange_m) / dx)) + 1
    ny = int(round(2 * cfg.strip_half_width_m / dx)) + 1
    x0, y0 = -cfg.strip_uprange_m, -cfg.strip_half_width_m
    xs = x0 + dx * np.arange(nx)
    ys = y0 + dx * np.arange(ny)
    k = np.arange(cfg.wave_count)
    lam = cfg.wave_max_m * (cfg.wave_min_m / cfg.wave_max_m) ** (k / max(1, cfg.wave_count - 1))
    amp = lam / math.sqrt(float(np.sum(lam ** 2)) / 2.0) * cfg.wave_rms_m
    ang = rng.uniform(0.0, 2.0 * math.pi, cfg.wave_count)
    phs = rng.uniform(0.0, 2.0 * math.pi, cfg.wave_count)
    kx, ky = 2 * math.pi / lam * np.cos(ang), 2 * math.pi / lam * np.sin(ang)
    vals = np.zeros((ny, nx))
    for w in range(cfg.wave_count):
        # separable: cos(a + b) = cos a cos b − sin a sin b
        ax = kx[w] * xs + phs[w]
        by = ky[w] * ys
        vals += amp[w] * (np.outer(np.cos(by), np.cos(ax)) - np.outer(np.sin(by), np.sin(ax)))
    vals -= float(np.sum(amp * np.cos(phs)))  # the waves' value at the site (x = y = 0)
    craters = []
    lo_d, hi_d = cfg.strip_crater_d_m
    while len(craters) < cfg.strip_craters:
        cx = rng.uniform(x0 + cfg.strip_taper_m, xs[-1] - cfg.strip_taper_m)
        cy = rng.uniform(y0 + cfg.strip_taper_m, ys[-1] - cfg.strip_taper_m)
        dd = lo_d * (hi_d / lo_d) ** rng.uniform()
        ratio = rng.uniform(*cfg.strip_crater_depth_ratio)
        a = 0.5 * dd
        if math.hypot(cx, cy) < 3 * a + cfg.strip_crater_keepout_m:
            continue
        craters.append((cx, cy, a, ratio * dd, cfg.rim_ratio * ratio * dd))
    _add_craters(vals, xs, ys, craters)
    w = np.outer(_taper(ys, ys[0], ys[-1], cfg.strip_taper_m),
                 _taper(xs, xs[0], xs[-1], cfg.strip_taper_m))
    vals *= w
    patches.append(GridPatch(vals, dx, x0, y0, 0.0, 0.0, cfg.track_azimuth_deg, "strip"))
    strip_craters = craters
    # -- site levels (issue 7): nested 5 m / 0.5 m / 5 cm tiles, cached on disk.
    if cfg.site_levels is not None and cfg.site_half_size_m > 0:
        res = load_or_build(int(seed), cfg.site_levels)
        terr = _terrain_from_levels(site, patches, res, f"synthetic mare seed {seed}")
        terr.craters["strip"] = strip_craters
        terr.seed = int(seed)
        terr.config = cfg
        return terr
    # -- site patch: axes x east, y south (azimuth 90°), site at 0.
    if cfg.site_half_size_m > 0:
        ds = cfg.site_spacing_m
        n = int(round(2 * cfg.site_half_size_m / ds)) + 1
        s0 = -cfg.site_half_size_m
        xs = s0 + ds * np.arange(n)
        lo_d, hi_d = cfg.site_crater_d_m
        small = []
        while len(small) < cfg.site_craters:
            cx, cy = rng.uniform(s0, -s0, 2)
            u = rng.uniform()
            # N(>D) ∝ D^-2 truncated to [lo, hi]: inverse CDF.
            dd = 1.0 / math.sqrt(lo_d ** -2 - u * (lo_d ** -2 - hi_d ** -2))
            ratio = rng.uniform(*cfg.site_crater_depth_ratio)
            a = 0.5 * dd
            if math.hypot(cx, cy) < 3 * a + cfg.site_clear_radius_m:
                continue
            small.append((float(cx), float(cy), a, ratio * dd, cfg.rim_ratio * ratio * dd))
        vals = np.zeros((n, n))
        white = rng.standard_normal((n, n))
        if cfg.roughness_rms_m > 0:
            f = np.fft.fftfreq(n, ds)
            kk = np.hypot(f[:, None], f[None, :])
            kmin = 1.0 / cfg.roughness_max_wavelength_m
            filt = np.where(kk >= kmin, np.maximum(kk, kmin) ** (-cfg.roughness_psd_exponent / 2),
                            0.0)
            rough = np.real(np.fft.ifft2(np.fft.fft2(white) * filt))
            rough *= cfg.roughness_rms_m / float(np.std(rough))
            vals += rough
        _add_craters(vals, xs, xs, small)
        c = n // 2
        vals -= vals[c, c]  # the site is at its elevation exactly
        t = _taper(xs, xs[0], xs[-1], cfg.site_taper_m)
        vals *= np.outer(t, t)
        patches.append(GridPatch(vals, ds, s0, s0, 0.0, 0.0, 90.0, "site"))
    else:
        small = []
    terr = Terrain(site, patches, f"synthetic mare seed {seed}")
    terr.craters = {"strip": strip_craters, "site": small}
    terr.seed = int(seed)
    terr.config = cfg
    return terr


def _terrain_from_levels(site: LandingSite, patches: list[GridPatch], res: SynthResult,
                         name: str) -> Terrain:
    """A terrain of ``patches`` (the strip) plus the synthesized site levels of ``res``."""
    cfg = res.config
    out = list(patches)
    craters: dict[str, list] = {}
    for lev, vals, cr in zip(cfg.levels, res.values, res.craters):
        dt = np.float32 if lev.dtype == "float32" else np.float64
        out.append(GridPatch(vals, lev.spacing_m, -lev.half_size_m, -lev.half_size_m, 0.0, 0.0,
                             90.0, lev.name, dtype=dt))
        craters[lev.name] = [tuple(float(x) for x in row) for row in cr]
    terr = Terrain(site, out, name)
    terr.craters.update(craters)
    b = np.asarray(res.boulders, dtype=float).reshape(-1, 4)
    # patch axes (x east, y south) → (east, north)
    terr.boulders_en = np.column_stack([b[:, 0], -b[:, 1], b[:, 2], b[:, 3]])
    # the patches hold their own copies of the heights: keep only the crater and boulder lists
    terr.synth = dataclasses.replace(res, values=[])
    return terr


@functools.lru_cache(maxsize=4)
def default_terrain(seed: int = 0) -> Terrain:
    """Truth terrain around :func:`default_site` (deterministic, cached per seed in memory and
    on disk: the first build of a seed takes ~10 s, a cached start ~1 s; ~250 MB in memory,
    most of it the 5 cm detail level)."""
    return generate_terrain(default_site(), TerrainConfig(), seed)


def load_dtm(path: str, site: LandingSite | None = None, *, refine: bool = True,
             strip_seed: int | None = 0, seed: int = 0,
             synth: SynthConfig | None = None) -> Terrain:
    """Truth terrain from a user DTM (a real site model, e.g. a PDS NAC DTM converted to the
    documented ``.npy`` + JSON format of :func:`onboard_sim._terrain_synth.read_dtm`).

    The DTM is resampled onto the base level (5 m, ±3 km by default) around the site, tapered
    to the site elevation over the level's taper width at its edges (outside the DTM, the site
    elevation); with ``refine`` the finer synthetic levels (0.5 m, 5 cm, Hartmann craters below
    40 m, boulders) are added on top, as the paper super-resolved its 5 m NAC DTM to 5 cm.

    Args:
        path: DTM file (``.npy`` or ``.npz``) with its ``.json`` sidecar.
        site: Landing site; default: the DTM centre, at the DTM's height there.
        refine: Add the synthetic detail levels.
        strip_seed: Seed of the synthetic track strip for the Braking/Approach LLRF (the DTM
            covers only the site); None: flat datum beyond the DTM.
        seed: Seed of the detail levels.
        synth: Level parameters (default :class:`SynthConfig`).

    Raises:
        ValueError: The file or its sidecar is unusable (the message says why).
    """
    dtm: Dtm = read_dtm(path)
    cfg = synth or SynthConfig()
    from ._terrain_synth import resample_to_level, smoothstep_taper, synthesize

    centre = LandingSite(dtm.center_lat_deg, dtm.center_lon_deg, 0.0)
    if site is None:
        r, c = dtm.heights_m.shape
        h0 = float(dtm.heights_m[(r - 1) // 2, (c - 1) // 2]) if r % 2 and c % 2 else float(
            np.mean(dtm.heights_m[(r - 1) // 2:r // 2 + 1, (c - 1) // 2:c // 2 + 1]))
        site = LandingSite(dtm.center_lat_deg, dtm.center_lon_deg, h0, f"DTM {path}")
    se, sn = centre.map_from_M(site.M_from_map(0.0, 0.0, site.elevation_m))
    base = cfg.levels[0]
    vals, inside = resample_to_level(dtm, se, sn, base)
    vals = np.where(inside, vals - site.elevation_m, 0.0)
    c = vals.shape[0] // 2
    vals -= vals[c, c]
    ax = -base.half_size_m + base.spacing_m * np.arange(vals.shape[0])
    t = smoothstep_taper(ax, ax[0], ax[-1], base.taper_m)
    vals *= np.outer(t, t)
    if refine:
        res = synthesize(seed, cfg, base_values=vals)
    else:
        res = SynthResult([vals], [np.zeros((0, 5))], np.zeros((0, 4)),
                          dataclasses.replace(cfg, levels=cfg.levels[:1]), seed)
    patches: list[GridPatch] = []
    if strip_seed is not None:
        strip = generate_terrain(site, TerrainConfig(site_half_size_m=0.0, site_levels=None),
                                 strip_seed)
        patches = list(strip.patches)
    terr = _terrain_from_levels(site, patches, res, f"DTM {Path(path).name}")
    terr.dtm = dtm
    return terr


ONBOARD_TERRAIN_MODELS: dict[int, tuple[int, float]] = {1: (0, ONBOARD_SPACING_M),
                                                        2: (0, 1000.0)}
"""Onboard terrain models by id: (truth seed, node spacing m)."""


@functools.lru_cache(maxsize=4)
def onboard_terrain_model(model_id: int = 1) -> Terrain:
    """The onboard terrain model ``model_id`` (coarse copy of the default terrain; cached).

    Raises:
        KeyError: Unknown id (the message lists the known ones).
    """
    try:
        seed, spacing = ONBOARD_TERRAIN_MODELS[int(model_id)]
    except KeyError:
        raise KeyError(f"unknown onboard terrain model {model_id}; known: "
                       f"{sorted(ONBOARD_TERRAIN_MODELS)}") from None
    return default_terrain(seed).coarse_copy(spacing, name=f"onboard model {model_id}")
