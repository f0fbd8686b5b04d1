"""Descent cameras (LDS): intrinsics, mounting, exposure and noise, and a fast terrain renderer.

Two cameras, LDS 1 (active) and LDS 2 (backup), are read by the PCOC image processing
(:mod:`onboard_sim.fsw.vision`). This module is the truth side: what each camera sees.

Geometry (structural body frame B: origin at the nominal CoM, +Z the thrust axis, landing gear
on −Z; :mod:`onboard_sim.actuators`):

* Mounting: both on the lower deck looking along −Z_B (nadir in the Terminal Descent attitude,
  where +Z_B is kept within ``tilt_max_deg`` = 10° of the local vertical), LDS 1 at
  (0.35, −0.70, −0.60) m and LDS 2 at (−0.35, −0.70, −0.60) m (the −Y side: the LLRFs are on
  +Y). Camera frame C: x right = +X_B, y down = −Y_B, z boresight = −Z_B (right-handed). Each
  unit has a fixed truth misalignment (a rotation drawn once, ``misalignment_deg`` per axis,
  uniform); the flight software knows the nominal mounting only.
* Intrinsics (:class:`CameraIntrinsics`): pinhole, 512 × 512 pixels, 60° field of view
  (f = 443.4 px), principal point at the centre, no distortion. The pad legs are outside the
  field of view (a pad is 66° off the boresight seen from a camera).
* In Braking the boresight looks forward and down along the flight path; images then show the
  oblique terrain ahead (used for the low-rate thumbnails only).

Scene (:class:`TerrainScene`): the truth terrain (:class:`onboard_sim.terrain.Terrain`) in the
site ENU frame (map coordinates as east/north; up is the height above the site elevation less
the sphere's drop ``(e² + n²) / 2ρ``). Per nested level (the 5 m, 0.5 m and 5 cm site tiles; a
250 m grid resampled from the track strip for high altitudes) it keeps a mip pyramid (factor 2,
box filtered) of the total height and of two shading channels computed once per Sun direction
at full resolution and box-filtered down:

* lit = cast-shadow visibility: a sweep along the Sun's azimuth (rotate the grid so light
  travels along +x, running maximum of ``h + x tan(elevation)``), also multiplied by the
  coarser level's visibility so relief outside a tile shadows into it;
* μ0 = cos(incidence) with the local normal (clipped at 0).

Reflectance: lunar-Lambert (McEwen 1991), ``I = A [(1 − L) μ0 + 2 L μ0 / (μ0 + μ)] · lit``,
the Lommel-Seeliger part weighted by ``L(α) = 1 − 0.0075 α`` (α the phase angle in deg, a linear
fit to McEwen's tabulated L(α)); μ = cos(emission) is taken against the flat surface normal
(the view is within 40° of nadir: a 20° slope changes the Lommel-Seeliger term by < 6 %); an
ambient term 0.01 A stands for the light scattered from the sunlit surroundings into shadows.
Albedo A = 0.12 (mare) with ±5 % multi-scale variation (seeded from the terrain seed).

Rendering (:meth:`TerrainScene.render`): per pixel, the ray is intersected with the height
field by fixed-point iteration ``t ← (z_cam − H(p(t))) / (−d_z)`` from the plane at the nadir
height (3 iterations; converges where tan(off-nadir) × slope < 1, i.e. everywhere but boulder
flanks, which then land on the boulder's silhouette), sampling the finest level that covers the
point at the mip whose texel is just below the ground pixel size (``cv2.remap``, bilinear). The
shading channels are sampled at the final point. Rays above the horizon see black sky.

Exposure and noise (:class:`CameraConfig`): automatic exposure puts the frame's 99th-percentile
radiance at 80 % of the 10 000 e⁻ full well (ideal, no lag; exposure ≤ 5 ms so motion blur
< 1.5 cm, not modelled), a Gaussian optics blur (σ = 0.6 px), shot noise (Gaussian, variance =
signal), 20 e⁻ read noise, 8-bit quantisation (39 e⁻/DN). Noise comes from each camera's own
generator.

Frame rate: the cameras expose on demand; the PCOC takes a frame every 5 s in Braking and
Approach (thumbnails only: rendered at 128 × 128, the same field of view) and every 200 ms in
Terminal Descent (:mod:`onboard_sim.fsw.vision`).
:meth:`LdsCameras.snapshot` records the truth pose at a sensor sample; the image is rendered
only when the PCOC asks for that camera (:meth:`LdsFrames.capture`).

Sun: from :func:`onboard_sim.environment.sun_direction_I` at the first snapshot (it moves
0.5°/h: fixed over a descent). ``sun_elevation_deg`` overrides the elevation (keeping the true
azimuth): at the default scenario epoch the Sun is 0.2° *below* the site's horizon at
touchdown (the descent orbit is a terminator orbit), where the paper lands in the early
morning, with the Sun a few degrees to ~20° up.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from .frames import Mat3, Vec3, q_from_rotvec, q_to_dcm

if TYPE_CHECKING:
    from .terrain import Terrain

try:  # cv2 is a declared dependency; the import error says what to install
    import cv2
except ImportError as exc:  # pragma: no cover
    raise ImportError("the descent cameras need OpenCV: pip install opencv-python-headless") \
        from exc

R_B_FROM_C: Mat3 = ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, -1.0))
"""Nominal camera-to-body rotation (columns: the camera axes in B): x = +X_B, y = −Y_B,
z = −Z_B."""
ALBEDO = 0.12
"""Mean normal albedo of the synthetic mare."""


# --- camera description ----------------------------------------------------------------------


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics.

    Attributes:
        width, height: Image size, px.
        fov_deg: Full horizontal field of view, deg.
    """

    width: int = 512
    height: int = 512
    fov_deg: float = 60.0

    @property
    def f_px(self) -> float:
        """Focal length, px."""
        return 0.5 * self.width / math.tan(math.radians(0.5 * self.fov_deg))

    @property
    def cx(self) -> float:
        """Principal point x, px (pixel centres at integers)."""
        return 0.5 * (self.width - 1)

    @property
    def cy(self) -> float:
        """Principal point y, px."""
        return 0.5 * (self.height - 1)

    def scaled(self, size: int) -> "CameraIntrinsics":
        """The same field of view on a ``size`` × ``size`` sensor (tests, thumbnails)."""
        return CameraIntrinsics(size, size, self.fov_deg)

    def rays_C(self) -> np.ndarray:
        """(h, w, 3) float32 unit ray directions, camera frame."""
        u = (np.arange(self.width, dtype=np.float32) - self.cx) / self.f_px
        v = (np.arange(self.height, dtype=np.float32) - self.cy) / self.f_px
        uu, vv = np.meshgrid(u, v)
        d = np.stack([uu, vv, np.ones_like(uu)], axis=-1)
        return d / np.linalg.norm(d, axis=-1, keepdims=True)


@dataclass(frozen=True)
class CameraConfig:
    """One LDS camera.

    Attributes:
        name: "LDS1" or "LDS2".
        position_B_m: (3,) optical centre, structural frame, m.
        intrinsics: Sensor and lens.
        full_well_e: Full-well capacity, e⁻.
        read_noise_e: Read noise 1σ, e⁻.
        bits: ADC bits (8: uint8 output).
        blur_sigma_px: Optics blur, px.
        ae_fill: Automatic exposure puts the 99th percentile at this fraction of full well.
    """

    name: str
    position_B_m: Vec3
    intrinsics: CameraIntrinsics = CameraIntrinsics()
    full_well_e: float = 10_000.0
    read_noise_e: float = 20.0
    bits: int = 8
    blur_sigma_px: float = 0.6
    ae_fill: float = 0.8


@dataclass(frozen=True)
class LdsCameraConfig:
    """The pair of descent cameras.

    Attributes:
        cameras: LDS 1 (active) and LDS 2 (backup).
        misalignment_deg: Truth mounting error per axis, uniform ±this, deg (drawn once).
        sun_elevation_deg: Override of the Sun's elevation at the site, deg (None: the true
            Sun). The azimuth stays the true one.
        albedo: Mean normal albedo.
        albedo_variation: Relative RMS of the albedo texture.
    """

    cameras: tuple[CameraConfig, CameraConfig] = (
        CameraConfig("LDS1", (0.35, -0.70, -0.60)), CameraConfig("LDS2", (-0.35, -0.70, -0.60)))
    misalignment_deg: float = 0.05
    sun_elevation_deg: float | None = None
    albedo: float = ALBEDO
    albedo_variation: float = 0.05


# --- the scene -----------------------------------------------------------------------------------


@dataclass
class _Mip:
    spacing: float
    ox: float            # tile x (east) of node (0, 0), m
    oy: float            # tile y (south) of node (0, 0), m
    h: np.ndarray        # (ny, nx) float32 render height (ENU up), m
    shade: np.ndarray | None = None  # (ny, nx, 2) float32: A·μ0·lit, μ0·lit
    lit: np.ndarray | None = None    # (ny, nx) float32 (mip 0 only)


@dataclass
class _Tile:
    name: str
    mips: list[_Mip]
    x_lo: float
    x_hi: float
    y_lo: float
    y_hi: float
    parent: "_Tile | None" = None
    shaded: bool = False

    def covers(self, x0: float, x1: float, y0: float, y1: float) -> bool:
        return x0 >= self.x_lo and x1 <= self.x_hi and y0 >= self.y_lo and y1 <= self.y_hi


def _lerp_axis(v: np.ndarray, idx: np.ndarray, n: int, axis: int) -> np.ndarray:
    """Linear interpolation of ``v`` known at integer positions ``idx`` (sorted) along
    ``axis`` onto all positions 0..n−1."""
    pos = np.arange(n)
    j = np.clip(np.searchsorted(idx, pos, side="right") - 1, 0, len(idx) - 2)
    w = (pos - idx[j]) / (idx[j + 1] - idx[j])
    a = np.take(v, j, axis=axis)
    b = np.take(v, j + 1, axis=axis)
    shape = [1, 1]
    shape[axis] = n
    w = w.reshape(shape)
    return a + (b - a) * w


def _lerp_up(sub: np.ndarray, iy: np.ndarray, ix: np.ndarray, ny: int, nx: int) -> np.ndarray:
    """Separable linear upsampling of values at rows ``iy`` × columns ``ix`` to (ny, nx)."""
    t = _lerp_axis(sub.astype(np.float32), ix, nx, axis=1)
    return _lerp_axis(t, iy, ny, axis=0)


def _box_down(a: np.ndarray) -> np.ndarray:
    ny, nx = a.shape[0] // 2 * 2, a.shape[1] // 2 * 2
    b = a[:ny, :nx]
    return 0.25 * (b[0::2, 0::2] + b[1::2, 0::2] + b[0::2, 1::2] + b[1::2, 1::2])


def cast_shadow_lit(h: np.ndarray, spacing_m: float, sun_xyz: Sequence[float]) -> np.ndarray:
    """Visibility of the Sun (1 lit, 0 shadow, soft at edges) over a height grid.

    Args:
        h: (ny, nx) heights, m, on tile axes (x along columns, y along rows).
        spacing_m: Node spacing, m.
        sun_xyz: Unit Sun direction in tile axes (x, y, z up).

    Returns:
        (ny, nx) float32 visibility.
    """
    sx, sy, sz = (float(c) for c in sun_xyz)
    hor = math.hypot(sx, sy)
    if sz <= 0.0:
        return np.zeros(h.shape, np.float32)
    if hor < 1e-6:
        return np.ones(h.shape, np.float32)
    tan_el = sz / hor
    phi = math.degrees(math.atan2(-sy, -sx))   # light travels along −s (grid x right, y down)
    ny, nx = h.shape
    m = cv2.getRotationMatrix2D(((nx - 1) / 2.0, (ny - 1) / 2.0), phi, 1.0)
    c, s = abs(m[0, 0]), abs(m[0, 1])
    w2, h2 = int(math.ceil(nx * c + ny * s)) + 2, int(math.ceil(nx * s + ny * c)) + 2
    m[0, 2] += (w2 - 1) / 2.0 - (nx - 1) / 2.0
    m[1, 2] += (h2 - 1) / 2.0 - (ny - 1) / 2.0
    hr = cv2.warpAffine(h.astype(np.float32), m, (w2, h2), flags=cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)
    g = hr + (np.arange(w2, dtype=np.float32) * np.float32(spacing_m * tan_el))[None, :]
    cm = np.maximum.accumulate(g, axis=1)
    shadow = np.zeros_like(g)
    # a small tolerance keeps flat ground lit against float32 rounding of the ramp
    tol = np.float32(1e-3 + 1e-6 * spacing_m * tan_el * w2)
    shadow[:, 1:] = (cm[:, :-1] > g[:, 1:] + tol).astype(np.float32)
    inv = cv2.invertAffineTransform(m)
    back = cv2.warpAffine(shadow, inv, (nx, ny), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    return (1.0 - back).astype(np.float32)


class TerrainScene:
    """Rendering data of a terrain for one Sun direction (module docstring).

    Args:
        terrain: Truth terrain.
        sun_enu: Unit Sun direction in the site ENU frame.
        albedo: Mean albedo.
        albedo_variation: Relative RMS albedo variation.
        seed: Seed of the albedo texture.
    """

    def __init__(self, terrain: Terrain, sun_enu: Sequence[float], albedo: float = ALBEDO,
                 albedo_variation: float = 0.05, seed: int = 0) -> None:
        self.terrain = terrain
        s = np.asarray(sun_enu, dtype=float)
        self.sun_enu = s / np.linalg.norm(s)
        # tile axes: x east, y south, z up
        self.sun_tile = (float(self.sun_enu[0]), float(-self.sun_enu[1]),
                         float(self.sun_enu[2]))
        self.albedo = float(albedo)
        self.albedo_variation = float(albedo_variation)
        self.seed = int(seed)
        self._e0 = terrain.site.elevation_m
        self._rho = terrain._rho
        self.tiles: list[_Tile] = []     # finest first
        self._build_tiles()
        self.build_s = 0.0
        """Seconds spent building shading so far."""

    def __deepcopy__(self, memo: dict) -> "TerrainScene":
        # Rendering data depend only on the terrain and the Sun: copies share them.
        return self

    @property
    def sun_elevation_deg(self) -> float:
        """Sun elevation above the site's horizon, deg."""
        return math.degrees(math.asin(max(-1.0, min(1.0, float(self.sun_enu[2])))))

    # -- build -------------------------------------------------------------------------------

    def _render_height(self, xx: np.ndarray, yy: np.ndarray) -> np.ndarray:
        e, n = xx, -yy
        h = self.terrain.heights_m(e, n) - self._e0 - (e * e + n * n) / (2.0 * self._rho)
        return h.astype(np.float32)

    def _build_tiles(self) -> None:
        terr = self.terrain
        site_patches = [p for p in terr.patches
                        if abs(p.azimuth_deg - 90.0) < 1e-9 and p.centre_e_m == 0.0
                        and p.centre_n_m == 0.0 and p.spacing_m <= 10.0]
        site_patches.sort(key=lambda p: p.spacing_m)
        tiles: list[_Tile] = []
        for p in site_patches:
            tiles.append(_Tile(p.name or f"{p.spacing_m:g} m", [], p.x0_m,
                               p.x0_m + (p.nx - 1) * p.spacing_m, p.y0_m,
                               p.y0_m + (p.ny - 1) * p.spacing_m))
            tiles[-1]._patch = p  # type: ignore[attr-defined]
        # coarse far-field tile: the strip (or any other patch) resampled on an E-N grid
        others = [p for p in terr.patches if p not in site_patches]
        if others:
            x_lo = y_lo = math.inf
            x_hi = y_hi = -math.inf
            for p in others:
                e, n = p.node_map_coords()
                for arr_e, arr_n in ((e[[0, 0, -1, -1], [0, -1, 0, -1]],
                                      n[[0, 0, -1, -1], [0, -1, 0, -1]]),):
                    x_lo, x_hi = min(x_lo, arr_e.min()), max(x_hi, arr_e.max())
                    y_lo, y_hi = min(y_lo, -arr_n.max()), max(y_hi, -arr_n.min())
            sp = max(250.0, min(p.spacing_m for p in others))
            tiles.append(_Tile("far", [], x_lo, x_lo + math.floor((x_hi - x_lo) / sp) * sp,
                               y_lo, y_lo + math.floor((y_hi - y_lo) / sp) * sp))
            tiles[-1]._far_spacing = sp  # type: ignore[attr-defined]
        for a, b in zip(tiles, tiles[1:]):
            a.parent = b
        self.tiles = tiles

    def _ensure(self, tile: _Tile) -> None:
        if tile.shaded:
            return
        t0 = time.perf_counter()
        if tile.parent is not None:
            self._ensure(tile.parent)
        p = getattr(tile, "_patch", None)
        if p is not None:
            sp = p.spacing_m
            x = (p.x0_m + sp * np.arange(p.nx)).astype(np.float64)
            y = (p.y0_m + sp * np.arange(p.ny)).astype(np.float64)
        else:
            sp = tile._far_spacing  # type: ignore[attr-defined]
            x = np.arange(tile.x_lo, tile.x_hi + 0.5 * sp, sp)
            y = np.arange(tile.y_lo, tile.y_hi + 0.5 * sp, sp)
        h = self._tile_heights(tile, x, y, sp)
        lit = cast_shadow_lit(h, sp, self.sun_tile)
        if tile.parent is not None:
            lit *= self._sample_parent_lit(tile.parent, x, y)
        gy, gx = np.gradient(h, sp)
        sx, sy, sz = self.sun_tile
        mu0 = (-gx * sx - gy * sy + sz) / np.sqrt(1.0 + gx * gx + gy * gy)
        mu0 = np.clip(mu0, 0.0, None).astype(np.float32) * lit
        a = self._albedo(h.shape, tile.name)
        shade = np.stack([a * mu0, mu0], axis=-1).astype(np.float32)
        mips = [_Mip(sp, float(x[0]), float(y[0]), h, shade, lit)]
        while min(mips[-1].h.shape) >= 64:
            m = mips[-1]
            h2 = _box_down(m.h)
            s2 = np.stack([_box_down(m.shade[..., 0]), _box_down(m.shade[..., 1])], axis=-1)
            mips.append(_Mip(m.spacing * 2, m.ox + 0.5 * m.spacing, m.oy + 0.5 * m.spacing,
                             h2.astype(np.float32), s2.astype(np.float32)))
        tile.mips = mips
        tile.shaded = True
        self.build_s += time.perf_counter() - t0

    def _tile_heights(self, tile: _Tile, x: np.ndarray, y: np.ndarray, sp: float) -> np.ndarray:
        """Total render height on the tile nodes (x east, y south), float32.

        Each patch is evaluated exactly (bilinear, float64) on a sub-grid of the tile's nodes
        that contains its own nodes when the grids align (nested site levels: exact), or every
        ~1/4 of its spacing otherwise (the strip: its cells are tilted 2°, the difference is
        second order), then linearly interpolated along each axis. ``cv2.remap`` is not used
        here: it quantises the interpolation weights to 1/32, which leaves steps in a coarse
        patch's contribution.
        """
        out = np.zeros((len(y), len(x)), np.float32)
        for p in self.terrain.patches:
            ratio = p.spacing_m / sp
            if ratio < 0.25:
                continue          # relief far below this tile's resolution
            k = int(round(ratio))
            aligned = (abs(ratio - k) < 1e-9 and abs(p.azimuth_deg - 90.0) < 1e-9
                       and p.centre_e_m == 0.0 and p.centre_n_m == 0.0)
            if aligned and k >= 2:
                # sub-grid nodes on the patch's nodes
                off_x = int(round(((p.x0_m - x[0]) / sp) % k))
                off_y = int(round(((p.y0_m - y[0]) / sp) % k))
            else:
                k = max(1, int(ratio // 4))
                off_x = off_y = 0
            if aligned and k == 1 and p.nx == len(x) and p.ny == len(y) and abs(
                    p.x0_m - x[0]) < 1e-9 and abs(p.y0_m - y[0]) < 1e-9:
                out += p.values.astype(np.float32)      # the tile's own level
                continue
            if k == 1:
                xx, yy = np.meshgrid(x, y)
                out += p.h_array(xx, -yy).astype(np.float32)
                continue
            ix = np.unique(np.r_[0, np.arange(off_x, len(x), k), len(x) - 1])
            iy = np.unique(np.r_[0, np.arange(off_y, len(y), k), len(y) - 1])
            xx, yy = np.meshgrid(x[ix], y[iy])
            sub = p.h_array(xx, -yy)
            if not np.any(sub):
                continue
            out += _lerp_up(sub, iy, ix, len(y), len(x)).astype(np.float32)
        xs = x.astype(np.float64)
        ys = y.astype(np.float64)
        out -= (xs[None, :] ** 2 / (2.0 * self._rho)).astype(np.float32)
        out -= (ys[:, None] ** 2 / (2.0 * self._rho)).astype(np.float32)
        return out

    def _sample_parent_lit(self, parent: _Tile, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        m = parent.mips[0]
        fx = ((x - m.ox) / m.spacing).astype(np.float32)
        fy = ((y - m.oy) / m.spacing).astype(np.float32)
        mx, my = np.meshgrid(fx, fy)
        return cv2.remap(m.lit, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def _albedo(self, shape: tuple[int, int], name: str) -> np.ndarray:
        rng = np.random.default_rng([self.seed, 0xA1BED0, sum(map(ord, name))])
        ny, nx = shape
        a = np.zeros(shape, np.float32)
        # two octaves: ~40 texels and ~3 texels
        for div, w in ((40, 0.8), (3, 0.6)):
            cy, cx = max(2, ny // div), max(2, nx // div)
            small = rng.standard_normal((cy, cx)).astype(np.float32)
            a += w * cv2.resize(small, (nx, ny), interpolation=cv2.INTER_CUBIC)
        sd = float(a.std()) or 1.0
        return (self.albedo * (1.0 + self.albedo_variation * a / sd)).astype(np.float32)

    # -- render ------------------------------------------------------------------------------

    def ground_height(self, east_m: float, north_m: float) -> float:
        """Render height (ENU up) of the terrain at map (east, north), m."""
        return float(self._render_height(np.array([east_m]), np.array([-north_m]))[0])

    def render(self, pos_enu: Sequence[float], R_enu_from_cam: np.ndarray,
               rays_C: np.ndarray, f_px: float, iterations: int = 3) -> np.ndarray:
        """Radiance image (arbitrary units: reflectance × the Sun's irradiance).

        Args:
            pos_enu: (3,) camera position, site ENU (up above the site elevation), m.
            R_enu_from_cam: (3, 3) columns: camera axes in ENU.
            rays_C: (h, w, 3) float32 unit rays, camera frame (:meth:`CameraIntrinsics.rays_C`).
            f_px: Focal length, px (for the ground pixel size).
            iterations: Height-field iterations.

        Returns:
            (h, w) float32 radiance.
        """
        R = np.asarray(R_enu_from_cam, dtype=np.float32)
        dx, dy, dz = cv2.split(cv2.transform(rays_C, R))      # ENU components, contiguous
        ce, cn, cz = (float(v) for v in pos_enu)
        down = dz < -1e-3
        z_ref = self.ground_height(ce, cn)
        alt = max(0.05, cz - z_ref)
        # −1/d_z for rays that can meet the ground, 0 for the sky (t then stays 0)
        inv = np.zeros(dz.shape, np.float32)
        np.divide(-1.0, dz, out=inv, where=down)
        # Oblique rays (Braking): bound the range so the iteration stays bounded.
        t = np.minimum(alt * inv, np.float32(50.0 * alt + 2e4))
        gsd = alt / f_px
        # footprint box from the image border (the plane footprint's extreme points lie on it)
        bsel = (np.s_[0, :], np.s_[-1, :], np.s_[:, 0], np.s_[:, -1])
        fe = np.concatenate([ce + t[b] * dx[b] for b in bsel] + [np.array([ce])])
        fn = np.concatenate([cn + t[b] * dy[b] for b in bsel] + [np.array([cn])])
        box = (float(fe.min()) - 5.0, float(fe.max()) + 5.0, float(-fn.max()) - 5.0,
               float(-fn.min()) + 5.0)
        use: list[tuple[_Tile, _Mip]] = []
        covered = False
        for tile in self.tiles:
            if box[1] < tile.x_lo or box[0] > tile.x_hi or box[3] < tile.y_lo or \
                    box[2] > tile.y_hi:
                continue
            self._ensure(tile)
            sp0 = tile.mips[0].spacing
            k = int(math.floor(math.log2(gsd / sp0))) if gsd > sp0 else 0
            k = max(0, min(len(tile.mips) - 1, k))
            use.append((tile, tile.mips[k]))
            if tile.covers(*box):
                covered = True
                break
        use.reverse()                                   # coarse first, finer overwrite
        # per-mip affine maps: texel x = a + t·bx, texel y = c + t·by
        maps = [((ce - m.ox) / m.spacing, dx * np.float32(1.0 / m.spacing),
                 (-cn - m.oy) / m.spacing, dy * np.float32(-1.0 / m.spacing)) for _, m in use]
        mx = np.empty(dz.shape, np.float32)
        my = np.empty(dz.shape, np.float32)
        czf = np.float32(cz)
        for _ in range(iterations):
            hgt = self._sample(use, maps, t, mx, my, None, covered)
            np.subtract(czf, hgt, out=hgt)
            np.multiply(hgt, inv, out=t)
            np.maximum(t, 0.0, out=t)
        shade = self._sample(use, maps, t, mx, my, "shade", covered)
        c0, c1 = shade[..., 0], shade[..., 1]
        mu = np.maximum(np.float32(0.05), -dz)
        lw = self._lunar_lambert_weight(dx, dy, dz)
        c1 += mu
        np.divide(c0, c1, out=c1)
        img = (1.0 - lw) * c0
        img += (2.0 * lw) * c1
        img += np.float32(0.01 * self.albedo)
        img[~down] = 0.0
        return img

    def _lunar_lambert_weight(self, dx: np.ndarray, dy: np.ndarray,
                              dz: np.ndarray) -> np.ndarray:
        """L(α) = 1 − 0.0075 α (deg) per pixel; α varies smoothly over the image, so it is
        computed every 8th pixel and interpolated."""
        sx, sy, sz = (np.float32(v) for v in self.sun_enu)
        c = -(dx[::8, ::8] * sx + dy[::8, ::8] * sy + dz[::8, ::8] * sz)
        small = np.clip(1.0 - 0.0075 * np.degrees(np.arccos(np.clip(c, -1.0, 1.0))),
                        0.0, 1.0).astype(np.float32)
        h, w = dz.shape
        return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)

    def _sample(self, use: list[tuple[_Tile, _Mip]], maps: list, t: np.ndarray,
                mx: np.ndarray, my: np.ndarray, channel: str | None,
                covered: bool) -> np.ndarray:
        out = None
        for (tile, m), (a, bx, c, by) in zip(use, maps):
            np.multiply(t, bx, out=mx)
            mx += np.float32(a)
            np.multiply(t, by, out=my)
            my += np.float32(c)
            src = m.h if channel is None else m.shade
            v = cv2.remap(src, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            if out is None and covered and len(use) == 1:
                return v
            inside = ((mx >= 0) & (my >= 0) & (mx <= m.h.shape[1] - 1)
                      & (my <= m.h.shape[0] - 1))
            if out is None:
                out = v
                if channel is None and not inside.all():
                    # beyond the coarsest tile: the sphere at the site elevation
                    e = mx * np.float32(m.spacing) + np.float32(m.ox)
                    n = -(my * np.float32(m.spacing) + np.float32(m.oy))
                    flat = -(e * e + n * n) / np.float32(2.0 * self._rho)
                    out = np.where(inside, v, flat)
                continue
            if inside.all():
                out = v
            else:
                if channel is not None:
                    inside = inside[..., None]
                out = np.where(inside, v, out)
        if out is None:  # no tile: flat sphere, flat shading
            if channel is None:
                return np.zeros(t.shape, np.float32)
            mu0 = max(0.0, float(self.sun_enu[2]))
            base = np.empty(t.shape + (2,), np.float32)
            base[..., 0] = self.albedo * mu0
            base[..., 1] = mu0
            return base
        return out


def expose(radiance: np.ndarray, cam: CameraConfig, rng: np.random.Generator,
           exposure_scale: float | None = None) -> tuple[np.ndarray, float]:
    """Camera response: automatic exposure, blur, shot and read noise, quantisation.

    Args:
        radiance: (h, w) float32 radiance.
        cam: Camera parameters.
        rng: Noise generator.
        exposure_scale: Electrons per unit radiance (None: automatic exposure).

    Returns:
        (uint8 image, electrons per unit radiance used).
    """
    if exposure_scale is None:
        p99 = float(np.percentile(radiance[::4, ::4], 99.0))
        exposure_scale = cam.ae_fill * cam.full_well_e / max(p99, 1e-6)
    sig = radiance * np.float32(exposure_scale)
    if cam.blur_sigma_px > 0:
        sig = cv2.GaussianBlur(sig, (0, 0), cam.blur_sigma_px)
    noise = rng.standard_normal(sig.shape, dtype=np.float32)
    sd = np.maximum(sig, 0.0)
    sd += np.float32(cam.read_noise_e ** 2)
    np.sqrt(sd, out=sd)
    sd *= noise
    sig += sd
    full = (1 << cam.bits) - 1
    sig *= np.float32(full / cam.full_well_e)
    sig += np.float32(0.5)                  # round half up on the truncating cast below
    np.clip(sig, 0, full + 0.49, out=sig)
    return sig.astype(np.uint8 if cam.bits <= 8 else np.uint16), float(exposure_scale)


# --- the camera pair (truth) --------------------------------------------------------------------


@dataclass(frozen=True)
class CameraImage:
    """One exposed frame.

    Attributes:
        t_ns: Exposure time, ns since scenario start.
        camera: 1 or 2.
        image: (h, w) uint8.
        exposure_e_per_unit: Electrons per unit radiance (the exposure), for diagnostics.
    """

    t_ns: int
    camera: int
    image: np.ndarray
    exposure_e_per_unit: float


@dataclass
class CameraPose:
    """Truth pose of one camera at a snapshot: ENU position (m) and camera-to-ENU rotation."""

    pos_enu: np.ndarray
    R_enu_from_cam: np.ndarray


class LdsCameras:
    """The two descent cameras (truth): failure flags, misalignment, noise, the scene.

    Args:
        config: Cameras.
        terrain: Truth terrain.
        epoch_ns: Unix-epoch ns of simulation time 0 (for the Sun).
        rng: Generator for the misalignment draw and the noise streams (own stream).
    """

    def __init__(self, config: LdsCameraConfig, terrain: Terrain, epoch_ns: int,
                 rng: np.random.Generator) -> None:
        self.config = config
        self.terrain = terrain
        self.epoch_ns = int(epoch_ns)
        self.failed = [False, False]
        m = config.misalignment_deg
        self.R_B_from_C: list[np.ndarray] = []
        for _ in config.cameras:
            rv = np.radians(rng.uniform(-m, m, 3))
            dR = np.array(q_to_dcm(q_from_rotvec(tuple(float(x) for x in rv))))
            self.R_B_from_C.append(np.array(R_B_FROM_C) @ dR)
        self._noise = [np.random.default_rng(rng.integers(2 ** 63)) for _ in config.cameras]
        self._rays: dict[CameraIntrinsics, np.ndarray] = {}
        self.scene: TerrainScene | None = None
        self.frames_rendered = [0, 0]
        self.render_s = 0.0
        """Wall time spent rendering, s."""

    def sun_enu(self, t_ns: int) -> np.ndarray:
        """Unit Sun direction in the site ENU at ``t_ns`` (with the elevation override)."""
        from .environment import moon_pa_from_i, sun_direction_I
        from .terrain import _mv

        t = self.epoch_ns + int(t_ns)
        s_M = _mv(moon_pa_from_i(t), sun_direction_I(t))
        site = self.terrain.site
        e = sum(a * b for a, b in zip(s_M, site.east_M))
        n = sum(a * b for a, b in zip(s_M, site.north_M))
        u = sum(a * b for a, b in zip(s_M, site.up_M))
        el = self.config.sun_elevation_deg
        if el is not None:
            az = math.atan2(e, n)
            c = math.cos(math.radians(el))
            e, n, u = c * math.sin(az), c * math.cos(az), math.sin(math.radians(el))
        v = np.array([e, n, u])
        return v / np.linalg.norm(v)

    def ensure_scene(self, t_ns: int) -> TerrainScene:
        """The rendering scene (built at the first call, with the Sun of that time)."""
        if self.scene is None:
            seed = self.terrain.seed if self.terrain.seed is not None else 0
            self.scene = TerrainScene(self.terrain, self.sun_enu(t_ns), self.config.albedo,
                                      self.config.albedo_variation, seed)
        return self.scene

    def set_failed(self, index: int, failed: bool = True) -> None:
        """Fail (or restore) camera ``index`` (1 or 2): it delivers no frame."""
        if index not in (1, 2):
            raise ValueError(f"LDS camera index must be 1 or 2, got {index!r}")
        self.failed[index - 1] = bool(failed)

    def snapshot(self, t_ns: int, r_M: Sequence[float], C_MB: np.ndarray,
                 cm_B_m: Sequence[float] = (0.0, 0.0, 0.0)) -> "LdsFrames":
        """Truth poses of both cameras now (images rendered on demand).

        Args:
            t_ns: Sample time, ns.
            r_M: (3,) CoM position, frame M, m.
            C_MB: (3, 3) body-to-M rotation (columns: body axes in M).
            cm_B_m: (3,) CoM, structural frame, m (camera lever arms are from it).
        """
        site = self.terrain.site
        E, N, U = (np.array(v) for v in (site.east_M, site.north_M, site.up_M))
        C_enu_M = np.stack([E, N, U])
        poses = []
        for cfg, Rbc in zip(self.config.cameras, self.R_B_from_C):
            lev = np.asarray(cfg.position_B_m) - np.asarray(cm_B_m)
            p_M = np.asarray(r_M, dtype=float) + C_MB @ lev
            enu = np.array(site.enu_from_M(tuple(p_M)))
            poses.append(CameraPose(enu, C_enu_M @ C_MB @ Rbc))
        return LdsFrames(self, int(t_ns), poses, (self.failed[0], self.failed[1]))

    def render(self, index: int, t_ns: int, pose: CameraPose,
               intrinsics: CameraIntrinsics | None = None) -> CameraImage:
        """Render and expose camera ``index`` (1, 2) at ``pose`` (no failure check)."""
        cfg = self.config.cameras[index - 1]
        intr = intrinsics or cfg.intrinsics
        rays = self._rays.get(intr)
        if rays is None:
            rays = self._rays[intr] = intr.rays_C()
        t0 = time.perf_counter()
        scene = self.ensure_scene(t_ns)
        rad = scene.render(pose.pos_enu, pose.R_enu_from_cam, rays, intr.f_px)
        img, k = expose(rad, cfg, self._noise[index - 1])
        self.render_s += time.perf_counter() - t0
        self.frames_rendered[index - 1] += 1
        return CameraImage(int(t_ns), index, img, k)


@dataclass
class LdsFrames:
    """What the cameras would deliver at one sensor sample (``SensorFrame.lds_frames``).

    The flight software calls :meth:`capture` for the camera it reads; only that one is
    rendered. Failure flags are those of the sample time.
    """

    cameras: LdsCameras
    t_ns: int
    poses: list[CameraPose]
    failed: tuple[bool, bool]
    _cache: dict = field(default_factory=dict)

    def capture(self, index: int, size: int | None = None) -> CameraImage | None:
        """The image of camera ``index`` (1 or 2), or None when that camera has failed.

        Args:
            index: Camera.
            size: Render at ``size`` × ``size`` with the same field of view (a frame only
                thumbnailed needs no full resolution: a simulation shortcut); None: native.
        """
        if self.failed[index - 1]:
            return None
        img = self._cache.get((index, size))
        if img is None:
            cfg = self.cameras.config.cameras[index - 1]
            intr = cfg.intrinsics.scaled(size) if size else None
            img = self._cache[(index, size)] = self.cameras.render(
                index, self.t_ns, self.poses[index - 1], intr)
        return img


def look_down_pose(pos_enu: Sequence[float], yaw_deg: float = 0.0, tilt_deg: float = 0.0,
                   tilt_az_deg: float = 0.0) -> np.ndarray:
    """Camera-to-ENU rotation of a nadir camera (tests, benchmarks): body +Z tilted
    ``tilt_deg`` from up towards azimuth ``tilt_az_deg``, body +X at ``yaw_deg`` from east
    (counter-clockwise seen from above) before the tilt; camera on −Z_B as mounted."""
    del pos_enu
    y = math.radians(yaw_deg)
    Rz = np.array([[math.cos(y), -math.sin(y), 0.0], [math.sin(y), math.cos(y), 0.0],
                   [0.0, 0.0, 1.0]])
    a, t = math.radians(tilt_az_deg), math.radians(tilt_deg)
    axis = np.array([-math.cos(a), math.sin(a), 0.0])   # z × (sin a, cos a, 0): +Z leans there
    rv = axis * t
    Rt = np.array(q_to_dcm(q_from_rotvec(tuple(float(x) for x in rv))))
    return Rt @ Rz @ np.array(R_B_FROM_C)
