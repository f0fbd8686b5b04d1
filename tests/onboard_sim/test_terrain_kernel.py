"""The compiled terrain height lookup and ray cast (:mod:`onboard_sim._terrain_kernel`) give the
same results, bit for bit, as the Python they replaced.

The reference is ``_PyTerrain`` below: the default terrain with the Python height lookup and
local slope bounds (sums of :meth:`GridPatch.h` / :meth:`GridPatch.local_slope`, as the module
had them before it was compiled), marched by the Python ray cast ``Terrain._ray_range_py``
(which :class:`PlaneTerrain` still uses). Comparisons are ``==`` on floats, not approximate: a
whole descent run must not change by one bit when it is compiled.
"""

from __future__ import annotations

import copy
import math
import pickle

import numpy as np
import pytest

from onboard_sim import _terrain_kernel as tk
from onboard_sim.environment import R_MOON_M
from onboard_sim.terrain import (GridPatch, PlaneTerrain, Terrain, default_site,
                                 default_terrain)


class _PyTerrain(Terrain):
    """The Python height model (reference; the code the kernel replaced)."""

    def _height_u(self, ux: float, uy: float, uz: float) -> float:
        U = self._U
        du = ux * U[0] + uy * U[1] + uz * U[2]
        if du < self._cos_hz:
            return self._e0
        E, N = self._E, self._N
        k = self._rho / du
        return self._h_map(k * (ux * E[0] + uy * E[1] + uz * E[2]),
                           k * (ux * N[0] + uy * N[1] + uz * N[2]))

    def _local_slope(self, ux: float, uy: float, uz: float) -> tuple[float, float]:
        U = self._U
        du = ux * U[0] + uy * U[1] + uz * U[2]
        if du < self._cos_hz:
            return self.tan_slope_max, math.inf
        E, N = self._E, self._N
        k = self._rho / du
        e = k * (ux * E[0] + uy * E[1] + uz * E[2])
        n = k * (ux * N[0] + uy * N[1] + uz * N[2])
        ts, cap = 0.0, math.inf
        for p, st in zip(self.patches, self._stretch):
            t, c = p.local_slope(e, n)
            ts += t * st
            if c < cap:
                cap = c
        return ts, cap


def _reference(terr: Terrain) -> _PyTerrain:
    """``terr`` with the Python height model, sharing its patches (no repacking)."""
    ref = object.__new__(_PyTerrain)
    ref.__dict__.update(terr.__dict__)
    ref._compiled = False
    return ref


@pytest.fixture(scope="module")
def terrains() -> tuple[Terrain, _PyTerrain]:
    terr = default_terrain()
    return terr, _reference(terr)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _rays(terr: Terrain, rng: np.random.Generator, e: np.ndarray, n: np.ndarray,
          alt: np.ndarray, off_nadir_deg: np.ndarray) -> list[tuple[tuple, tuple]]:
    """Rays from ``alt`` above the terrain at map points (e, n), ``off_nadir_deg`` from the
    local down at random azimuths, as Python float tuples (what the sensors pass)."""
    site = terr.site
    out = []
    for k in range(len(e)):
        h = terr.height_m(float(e[k]), float(n[k])) + float(alt[k])
        o = np.array(site.M_from_map(float(e[k]), float(n[k]), h))
        up = o / np.linalg.norm(o)
        east = _unit(np.cross([0.0, 0.0, 1.0], up))
        north = np.cross(up, east)
        th, az = math.radians(float(off_nadir_deg[k])), rng.uniform(0.0, 2.0 * math.pi)
        d = -math.cos(th) * up + math.sin(th) * (math.cos(az) * east + math.sin(az) * north)
        out.append((tuple(float(x) for x in o), tuple(float(x) for x in d)))
    return out


def test_slrf_like_rays_bit_identical(terrains: tuple[Terrain, _PyTerrain]) -> None:
    """Near-vertical short rays over the 5 m / 0.5 m / 5 cm site levels (boulders, craters),
    including origins under the surface (0.0) and ranges shorter than the altitude (None)."""
    terr, ref = terrains
    rng = np.random.default_rng(11)
    m = 2000
    half = rng.choice([90.0, 380.0, 2900.0, 3500.0], m)  # each level, and the strip beyond
    e, n = rng.uniform(-1, 1, m) * half, rng.uniform(-1, 1, m) * half
    alt = np.where(rng.uniform(size=m) < 0.1, -rng.uniform(0.0, 3.0, m),
                   10.0 ** rng.uniform(-1.0, 2.2, m))
    rays = _rays(terr, rng, e, n, alt, rng.uniform(0.0, 25.0, m))
    max_r = rng.choice([10.0, 100.0, 150.0], m)
    got = [terr.ray_range_M(o, d, float(mr)) for (o, d), mr in zip(rays, max_r)]
    want = [ref._ray_range_py(o, d, float(mr)) for (o, d), mr in zip(rays, max_r)]
    assert got == want
    assert all(type(a) is type(b) for a, b in zip(got, want))
    hits = [g for g in got if g]
    assert got.count(None) > 50 and got.count(0.0) > 50 and len(hits) > 1000


def test_llrf_like_rays_bit_identical(terrains: tuple[Terrain, _PyTerrain]) -> None:
    """Oblique rays (30°-85° off nadir) from 100 m to 15 km over the track strip and the site,
    16 km range and the flight software's 0.5 m tolerance: long marches on the local tile
    bounds, hits and misses."""
    terr, ref = terrains
    rng = np.random.default_rng(12)
    m = 2000
    az = math.radians(terr.patches[0].azimuth_deg)
    x = np.where(rng.uniform(size=m) < 0.3, rng.uniform(-20e3, 5e3, m),
                 rng.uniform(-900e3, 5e3, m))           # along the track (site at 0)
    y = rng.uniform(-3e3, 3e3, m)
    e, n = x * math.sin(az) + y * math.cos(az), x * math.cos(az) - y * math.sin(az)
    alt = 10.0 ** rng.uniform(2.0, math.log10(15e3), m)
    rays = _rays(terr, rng, e, n, alt, rng.uniform(30.0, 85.0, m))
    tol = rng.choice([1e-5, 0.5], m)
    got = [terr.ray_range_M(o, d, 16e3, float(t)) for (o, d), t in zip(rays, tol)]
    want = [ref._ray_range_py(o, d, 16e3, float(t)) for (o, d), t in zip(rays, tol)]
    assert got == want
    hits = [g for g in got if g is not None]
    assert got.count(None) > 100 and len(hits) > 1000
    assert min(hits) < 200.0 and max(hits) > 10e3


def test_heights_and_slope_bounds_bit_identical(terrains: tuple[Terrain, _PyTerrain]) -> None:
    """Heights over directions (inside every level, between them, off every patch, beyond the
    horizon), map heights and local slope bounds agree exactly."""
    terr, ref = terrains
    rng = np.random.default_rng(13)
    m = 20000
    scale = rng.choice([50.0, 300.0, 2500.0, 40e3, 1e6, 3e6], m)
    e, n = rng.normal(size=m) * scale, rng.normal(size=m) * scale
    site = terr.site
    for k in range(m):
        ek, nk = float(e[k]), float(n[k])
        assert tk.h_map(terr._kf, terr._k32, ek, nk) == ref._h_map(ek, nk)
        p = site.M_from_map(ek, nk, 0.0)
        r = math.sqrt(p[0] ** 2 + p[1] ** 2 + p[2] ** 2)
        u = (p[0] / r, p[1] / r, p[2] / r)
        assert terr._height_u(*u) == ref._height_u(*u)
        assert terr._local_slope(*u) == ref._local_slope(*u)
        assert terr._clearance(*p) == ref._clearance(*p)
        assert terr.altitude_M(p) == ref.altitude_M(p)
    # far side of the Moon: beyond the horizon, the site elevation
    assert terr._height_u(*(-x for x in site.up_M)) == site.elevation_m


def test_nan_raises_as_python(terrains: tuple[Terrain, _PyTerrain]) -> None:
    """A NaN map point is an error in both (Python: int(nan)), not a silent height."""
    terr, ref = terrains
    with pytest.raises(ValueError):
        ref._h_map(math.nan, 0.0)
    with pytest.raises(ValueError):
        tk.h_map(terr._kf, terr._k32, math.nan, 0.0)


def _small_terrain() -> Terrain:
    rng = np.random.default_rng(5)
    a = GridPatch(rng.normal(size=(60, 80)) * 20.0, 50.0, -2000.0, -1500.0, 100.0, -50.0,
                  150.0, "coarse")
    b = GridPatch(rng.normal(size=(101, 101)), 1.0, -50.0, -50.0, 0.0, 0.0, 90.0, "fine",
                  dtype=np.float32)
    return Terrain(default_site(), (a, b), "small")


def test_pickle_and_deepcopy_keep_results() -> None:
    """A pickled terrain (worker processes) rebuilds its packed arrays, ships the heights once,
    and casts the same rays; a deep copy is the terrain itself (shared, immutable)."""
    terr = _small_terrain()
    assert copy.deepcopy(terr) is terr
    data = pickle.dumps(terr)
    heights = sum(p.values.nbytes for p in terr.patches)
    assert len(data) < 1.1 * heights + 100_000
    back = pickle.loads(data)
    rng = np.random.default_rng(6)
    rays = _rays(terr, rng, rng.uniform(-100, 100, 300), rng.uniform(-100, 100, 300),
                 rng.uniform(-2.0, 80.0, 300), rng.uniform(0.0, 60.0, 300))
    got = [back.ray_range_M(o, d, 100.0) for o, d in rays]
    assert got == [terr.ray_range_M(o, d, 100.0) for o, d in rays]
    assert got == [_reference(terr)._ray_range_py(o, d, 100.0) for o, d in rays]
    assert back._kf is not terr._kf and np.array_equal(back._kf, terr._kf)


def test_patches_share_the_packed_heights() -> None:
    """The patches read their heights from the terrain's packed arrays (one copy in memory),
    unchanged and still read-only."""
    rng = np.random.default_rng(7)
    v = rng.normal(size=(30, 40))
    terr = Terrain(default_site(), (GridPatch(v, 2.0, 0.0, 0.0),
                                    GridPatch(v, 3.0, 0.0, 0.0, dtype=np.float32)))
    p64, p32 = terr.patches
    assert np.shares_memory(p64.values, terr._kf) and np.shares_memory(p32.values, terr._k32)
    assert np.array_equal(p64.values, v) and np.array_equal(p32.values, v.astype(np.float32))
    assert not p64.values.flags.writeable and not terr._kf.flags.writeable


def test_plane_terrain_keeps_its_own_height_model() -> None:
    """A subclass with its own heights (the closed-form plane) is marched in Python on them."""
    site = default_site()
    plane = PlaneTerrain(site, 20.0, 45.0)
    assert not plane._compiled and default_terrain()._compiled
    o = site.M_from_map(3.0, -4.0, site.elevation_m + 40.0)
    up = np.array(o) / np.linalg.norm(o)
    d = tuple(float(x) for x in _unit(-up + 0.3 * np.cross([0.0, 0.0, 1.0], up)))
    got = plane.ray_range_M(o, d, 200.0, 1e-7)
    assert got == pytest.approx(plane.ray_plane_range_M(o, d), abs=1e-6)


def test_flat_terrain_range_is_closed_form() -> None:
    """With no patches, a vertical ray from h above the sphere meets it at h (to the
    refinement tolerance)."""
    site = default_site()
    flat = Terrain(site, (), "flat")
    o = site.M_from_map(0.0, 0.0, site.elevation_m + 123.0)
    d = tuple(-x / (R_MOON_M + site.elevation_m + 123.0) for x in o)
    assert flat.ray_range_M(o, d, 200.0, 1e-7) == pytest.approx(123.0, abs=1e-6)
    assert flat.ray_range_M(o, d, 100.0) is None


def test_unrolled_matrix_product_bit_identical() -> None:
    """``terrain._mm`` (unrolled for MoonFrame.pa_from_i) sums in the order of the loop form."""
    from onboard_sim.terrain import _mm
    rng = np.random.default_rng(8)
    for _ in range(2000):
        a = tuple(tuple(float(x) for x in r) for r in rng.normal(size=(3, 3)) * 1e3)
        b = tuple(tuple(float(x) for x in r) for r in rng.normal(size=(3, 3)))
        assert _mm(a, b) == tuple(tuple(a[i][0] * b[0][j] + a[i][1] * b[1][j]
                                        + a[i][2] * b[2][j] for j in range(3))
                                  for i in range(3))
