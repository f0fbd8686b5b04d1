"""Compiled core of the truth terrain (numba): height lookup, local slope bounds, ray cast.

:class:`.terrain.Terrain` keeps its Python class, state and API; at construction it packs its
grid patches into two flat arrays (:func:`pack`), and its height lookup
(``Terrain._height_u``), local slope bounds (``Terrain._local_slope``) and ray cast
(``Terrain.ray_range_M``) call the functions here. :meth:`.terrain.GridPatch.h` and
:meth:`.terrain.GridPatch.local_slope` are the Python statement of the same arithmetic.

Every function performs the floating-point operations of the Python code it replaced in the same
order (no fastmath, no reassociation), so a result is the same, bit for bit, compiled or not.
Python's ``min``/``max`` keep their first argument unless a later one is strictly smaller /
larger (which decides what a NaN gives): the helpers :func:`_pmin`/:func:`_pmax` do the same.
Python's ``x ** 2`` is the C library's ``pow(x, 2.0)``, which is not always ``x * x`` (about
one case in a thousand differs in the last bit): the exponent reaches the compiled code as data
(``kf[POW2]``), so LLVM cannot turn the ``pow`` call into a multiplication.

Packed layout (``kf`` float64, read-only; ``k32`` float32, read-only):

* ``kf[0:N_HEAD]``: terrain scalars (indices ``E0`` ... below).
* ``kf[N_HEAD + p·N_PATCH : N_HEAD + (p + 1)·N_PATCH]``: patch ``p``'s parameters (indices
  ``P_CE`` ... below; integers stored as exact floats).
* the patches' tile slope bounds and float64 heights follow, at the offsets in their parameters;
  float32 heights are in ``k32``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numba import njit

from .environment import R_MOON_M

# --- terrain scalars (kf[0:N_HEAD]) -----------------------------------------------------------
E0 = 0            # site elevation, m
RHO = 1           # site surface radius R + elevation, m
UX = 2            # 2..4 site unit up, frame M
EX = 5            # 5..7 site unit east, frame M
NX_ = 8           # 8..10 site unit north, frame M
COS_HZ = 11       # cosine of the horizon angle
N_P = 12          # number of patches
POW2 = 13         # 2.0, the exponent of Python's ``x ** 2`` (module docstring)
N_HEAD = 16

# --- per-patch parameters (kf[N_HEAD + p * N_PATCH + ...]) ------------------------------------
P_CE = 0          # centre east, m
P_CN = 1          # centre north, m
P_SA = 2          # sin azimuth
P_CA = 3          # cos azimuth
P_X0 = 4          # x of node (0, 0), m
P_Y0 = 5          # y of node (0, 0), m
P_INV = 6         # 1 / spacing, 1/m
P_NX = 7          # nodes per row
P_NX1 = 8         # nx − 1
P_NY1 = 9         # ny − 1
P_TILE = 10       # tile size of the local slope bounds, m
P_W = 11          # (nx − 1) spacing, m
P_H = 12          # (ny − 1) spacing, m
P_TSMAX = 13      # the patch's global slope bound
P_STRETCH = 14    # gnomonic stretch factor of the terrain's slope bounds
P_TI_N = 15       # tiles along x
P_TJ_N = 16       # tiles along y
P_BLK = 17        # offset of the tile bounds in kf
P_VAL = 18        # offset of the heights in kf (float64) or k32 (float32)
P_IS32 = 19       # 1.0: heights in k32
N_PATCH = 20

NO_HIT = -math.inf
"""What :func:`ray_range` returns for a ray that does not meet the surface within range."""


def pack(e0: float, rho: float, U: tuple[float, float, float], E: tuple[float, float, float],
         N: tuple[float, float, float], cos_hz: float, patches: Sequence,
         stretch: Sequence[float]) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """Pack a terrain and its grid patches into the flat arrays of the compiled functions.

    Args:
        e0: Site elevation, m. rho: Site surface radius, m.
        U, E, N: Site unit up, east, north, frame M.
        cos_hz: Cosine of the horizon angle (beyond it the height is ``e0``).
        patches: The :class:`.terrain.GridPatch` objects, in the order their heights sum.
        stretch: (len(patches),) gnomonic stretch factors of the patches' slope bounds.

    Returns:
        (kf, k32, views): the packed arrays (read-only) and, per patch, a read-only (ny, nx)
        view of its heights inside them (so the patch need not keep a copy of its own).
    """
    n = len(patches)
    nf64 = sum(p.values.size for p in patches if p.values.dtype == np.float64)
    n32 = sum(p.values.size for p in patches if p.values.dtype != np.float64)
    nblk = sum(len(p._block) for p in patches)
    head = N_HEAD + n * N_PATCH
    kf = np.zeros(head + nblk + nf64)
    k32 = np.zeros(n32, dtype=np.float32)
    kf[E0], kf[RHO], kf[COS_HZ] = e0, rho, cos_hz
    kf[UX:UX + 3], kf[EX:EX + 3], kf[NX_:NX_ + 3] = U, E, N
    kf[N_P] = n
    kf[POW2] = 2.0
    ob, o64, o32 = head, head + nblk, 0
    views = []
    for k, (p, st) in enumerate(zip(patches, stretch)):
        b = N_HEAD + k * N_PATCH
        kf[b + P_CE], kf[b + P_CN] = p.centre_e_m, p.centre_n_m
        kf[b + P_SA], kf[b + P_CA] = p._sa, p._ca
        kf[b + P_X0], kf[b + P_Y0], kf[b + P_INV] = p.x0_m, p.y0_m, p._inv
        kf[b + P_NX], kf[b + P_NX1], kf[b + P_NY1] = p.nx, p._nx1, p._ny1
        kf[b + P_TILE], kf[b + P_W], kf[b + P_H] = p.tile_m, p._w_m, p._h_m
        kf[b + P_TSMAX], kf[b + P_STRETCH] = p.tan_slope_max, st
        kf[b + P_TI_N], kf[b + P_TJ_N] = p._ti_n, p._tj_n
        nb = len(p._block)
        kf[ob:ob + nb] = np.frombuffer(p._block, dtype=np.float64)
        kf[b + P_BLK] = ob
        ob += nb
        m = p.values.size
        if p.values.dtype == np.float64:
            kf[o64:o64 + m] = p.values.reshape(-1)
            kf[b + P_VAL], kf[b + P_IS32] = o64, 0.0
            views.append((o64, m, True))
            o64 += m
        else:
            k32[o32:o32 + m] = p.values.reshape(-1)
            kf[b + P_VAL], kf[b + P_IS32] = o32, 1.0
            views.append((o32, m, False))
            o32 += m
    kf.setflags(write=False)
    k32.setflags(write=False)
    out = [(kf if f64 else k32)[o:o + m].reshape(p.values.shape)
           for (o, m, f64), p in zip(views, patches)]
    return kf, k32, out


@njit(cache=True)
def _pmax(a: float, b: float) -> float:
    """Python's ``max(a, b)``: ``a`` unless ``b > a``."""
    return b if b > a else a


@njit(cache=True)
def _pmin(a: float, b: float) -> float:
    """Python's ``min(a, b)``: ``a`` unless ``b < a``."""
    return b if b < a else a


@njit(cache=True)
def patch_h(kf: np.ndarray, k32: np.ndarray, p: int, e: float, n: float) -> float:
    """Height offset of patch ``p`` at map coordinates (e, n), m (:meth:`.GridPatch.h`).

    Raises:
        ValueError: e or n is NaN (as Python's ``int(nan)``).
    """
    b = N_HEAD + p * N_PATCH
    de, dn = e - kf[b + P_CE], n - kf[b + P_CN]
    sa, ca, inv = kf[b + P_SA], kf[b + P_CA], kf[b + P_INV]
    fx = (de * sa + dn * ca - kf[b + P_X0]) * inv
    fy = (de * ca - dn * sa - kf[b + P_Y0]) * inv
    if fx < 0.0 or fy < 0.0 or fx >= kf[b + P_NX1] or fy >= kf[b + P_NY1]:
        return 0.0
    if fx != fx or fy != fy:
        raise ValueError("cannot convert float NaN to integer")
    i, j = int(fx), int(fy)
    tx, ty = fx - i, fy - j
    nx = int(kf[b + P_NX])
    k = int(kf[b + P_VAL]) + j * nx + i
    if kf[b + P_IS32] != 0.0:
        a, bb = np.float64(k32[k]), np.float64(k32[k + 1])
        c, d = np.float64(k32[k + nx]), np.float64(k32[k + nx + 1])
    else:
        a, bb = kf[k], kf[k + 1]
        c, d = kf[k + nx], kf[k + nx + 1]
    lo = a + (bb - a) * tx
    return lo + (c + (d - c) * tx - lo) * ty


@njit(cache=True)
def h_map(kf: np.ndarray, k32: np.ndarray, e: float, n: float) -> float:
    """Surface height at map coordinates (e, n), m above the sphere (``Terrain._h_map``)."""
    h = kf[E0]
    for p in range(int(kf[N_P])):
        h += patch_h(kf, k32, p, e, n)
    return h


@njit(cache=True)
def height_u(kf: np.ndarray, k32: np.ndarray, ux: float, uy: float, uz: float) -> float:
    """Height over the unit direction u (frame M), m (``Terrain._height_u``)."""
    du = ux * kf[UX] + uy * kf[UX + 1] + uz * kf[UX + 2]
    if du < kf[COS_HZ]:
        return kf[E0]
    k = kf[RHO] / du
    return h_map(kf, k32, k * (ux * kf[EX] + uy * kf[EX + 1] + uz * kf[EX + 2]),
                 k * (ux * kf[NX_] + uy * kf[NX_ + 1] + uz * kf[NX_ + 2]))


@njit(cache=True)
def clearance(kf: np.ndarray, k32: np.ndarray, x: float, y: float, z: float
              ) -> tuple[float, float, float, float]:
    """(radial clearance above the surface m, unit radial ux, uy, uz) at a frame-M point
    (``Terrain._clearance``)."""
    r = math.sqrt(x * x + y * y + z * z)
    ux, uy, uz = x / r, y / r, z / r
    return r - R_MOON_M - height_u(kf, k32, ux, uy, uz), ux, uy, uz


@njit(cache=True)
def patch_local_slope(kf: np.ndarray, p: int, e: float, n: float) -> tuple[float, float]:
    """(tan bound, distance m) of patch ``p`` near (e, n) (:meth:`.GridPatch.local_slope`).

    Raises:
        ValueError: e or n is NaN (as Python's ``int(nan)``).
    """
    b = N_HEAD + p * N_PATCH
    de, dn = e - kf[b + P_CE], n - kf[b + P_CN]
    sa, ca = kf[b + P_SA], kf[b + P_CA]
    x = de * sa + dn * ca - kf[b + P_X0]
    y = de * ca - dn * sa - kf[b + P_Y0]
    out = _pmax(_pmax(_pmax(-x, x - kf[b + P_W]), -y), y - kf[b + P_H])
    tile = kf[b + P_TILE]
    if out > tile:
        return 0.0, out
    if out > 0.0:
        return kf[b + P_TSMAX], math.inf
    q, r = x / tile, y / tile
    if q != q or r != r:
        raise ValueError("cannot convert float NaN to integer")
    ti_n = int(kf[b + P_TI_N])
    ti = min(int(q), ti_n - 1)
    tj = min(int(r), int(kf[b + P_TJ_N]) - 1)
    return kf[int(kf[b + P_BLK]) + tj * ti_n + ti], tile


@njit(cache=True)
def local_slope(kf: np.ndarray, ux: float, uy: float, uz: float, tan_slope_max: float
                ) -> tuple[float, float]:
    """(slope bound per metre of arc, map distance it holds for) near the unit direction u
    (``Terrain._local_slope``; ``tan_slope_max`` the terrain's global bound)."""
    du = ux * kf[UX] + uy * kf[UX + 1] + uz * kf[UX + 2]
    if du < kf[COS_HZ]:
        return tan_slope_max, math.inf
    k = kf[RHO] / du
    e = k * (ux * kf[EX] + uy * kf[EX + 1] + uz * kf[EX + 2])
    n = k * (ux * kf[NX_] + uy * kf[NX_ + 1] + uz * kf[NX_ + 2])
    ts, cap = 0.0, math.inf
    for p in range(int(kf[N_P])):
        t, c = patch_local_slope(kf, p, e, n)
        ts += t * kf[N_HEAD + p * N_PATCH + P_STRETCH]
        if c < cap:
            cap = c
    return ts, cap


@njit(cache=True)
def _refine(kf: np.ndarray, k32: np.ndarray, ox: float, oy: float, oz: float, dx: float,
            dy: float, dz: float, ta: float, fa: float, tb: float, fb: float,
            tol_m: float) -> float:
    """Illinois regula falsi on the bracket [ta, tb] (``Terrain._refine``)."""
    side = 0
    for _ in range(100):
        if tb - ta <= tol_m:
            break
        t = tb - fb * (tb - ta) / (fb - fa)
        if not ta < t < tb:
            t = 0.5 * (ta + tb)
        f = clearance(kf, k32, ox + t * dx, oy + t * dy, oz + t * dz)[0]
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
    return tb - fb * (tb - ta) / (fb - fa) if fb != fa else tb


@njit(cache=True)
def ray_range(kf: np.ndarray, k32: np.ndarray, ox: float, oy: float, oz: float, dx: float,
              dy: float, dz: float, max_range_m: float, tol_m: float, tan_slope_max: float,
              min_height_m: float) -> float:
    """Distance along a ray to its first intersection with the surface, m
    (``Terrain.ray_range_M``, whose docstring gives the method).

    Args:
        kf, k32: The packed terrain (:func:`pack`).
        ox, oy, oz: Ray origin, frame M, m. dx, dy, dz: Direction, frame M (normalised here).
        max_range_m: Longest range searched, m. tol_m: Range tolerance, m.
        tan_slope_max, min_height_m: The terrain's global slope bound and lowest height, m.

    Returns:
        Range, m (0.0 when the origin is under the surface), or :data:`NO_HIT`.

    Raises:
        RuntimeError: The march did not converge in 10000 steps.
    """
    dn = math.sqrt(dx * dx + dy * dy + dz * dz)
    dx, dy, dz = dx / dn, dy / dn, dz / dn
    f, ux, uy, uz = clearance(kf, k32, ox, oy, oz)
    if f <= 0.0:
        return 0.0
    rho = kf[RHO]
    r_lo = R_MOON_M + _pmax(-1e5, _pmin(0.0, min_height_m))
    k_r = _pmax(1.0, rho / r_lo) * 1.001
    ts_g = tan_slope_max * k_r
    two = kf[POW2]
    min_step = _pmax(tol_m, 1e-3)
    t = 0.0
    for _ in range(10_000):
        c = dx * ux + dy * uy + dz * uz
        s = math.sqrt(_pmax(0.0, 1.0 - c * c))
        ac = abs(c)
        sb = max_range_m - t
        q = f / (ac + s * ts_g + 1e-3)
        if q < sb:
            sb = q
        lip = ac + s * ts_g + sb / (r_lo + f) * (1.0 + ts_g) + 1e-12
        step = f / lip
        if s * ts_g > 0.2 * ac:
            ts_l, cap = local_slope(kf, ux, uy, uz, tan_slope_max)
            ts_l *= k_r
            if cap < math.inf:
                du = _pmax(1e-3, ux * kf[UX] + uy * kf[UX + 1] + uz * kf[UX + 2])
                d_map = rho * math.sqrt(_pmax(0.0, 1.0 - du * du)) / du + cap
                cap /= k_r * (1.0 + (d_map / rho) ** two)
            sb = _pmin(_pmin(max_range_m - t, f / (ac + s * ts_l + 1e-3)), cap)
            lip = ac + s * ts_l + sb / (r_lo + f) * (1.0 + ts_l) + 1e-12
            stl = f / lip
            if stl > sb:
                stl = sb
            if stl > step:
                step = stl
        if t + step >= max_range_m:
            return NO_HIT
        t_new = _pmin(t + _pmax(step, min_step), max_range_m)
        f_new, ux, uy, uz = clearance(kf, k32, ox + t_new * dx, oy + t_new * dy,
                                      oz + t_new * dz)
        if f_new <= 0.0:
            return _refine(kf, k32, ox, oy, oz, dx, dy, dz, t, f, t_new, f_new, tol_m)
        t, f = t_new, f_new
        if t >= max_range_m:
            return NO_HIT
    raise RuntimeError("terrain ray march did not converge in 10000 steps; the slope bound "
                       "of this terrain is probably wrong (report this)")
