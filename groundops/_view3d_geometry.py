"""Geometry of the 3D view (private to :mod:`groundops.view3d`): meshes built from primitives,
the terrain level-of-detail meshes, the flown-track buffer, the predicted orbit and the camera
presets.

Pure numpy (no viser), so every piece can be tested without a server. Frames and units as in
:mod:`groundops.view3d`: I Moon-centred inertial, M Moon-fixed principal axes, B body
(structural), site ENU (origin at the site's surface point, :class:`onboard_sim.terrain.
LandingSite`); metres, seconds, quaternions Hamilton scalar-first with ``v_parent = q ⊗ v_local
⊗ q*`` (viser's ``wxyz``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Literal

import numpy as np
import numpy.typing as npt

from onboard_sim.actuators import ME_THRUST_N, ThrusterSpec
from onboard_sim.contact import FOOTPADS_B_M
from onboard_sim.environment import MU_MOON_M3_S2, R_MOON_M
from onboard_sim.frames import dcm_to_q
from onboard_sim.rangefinders import SLRF_POSITIONS_B_M, llrf_config
from onboard_sim.terrain import LandingSite, Terrain


F64 = npt.NDArray[np.float64]
F32 = npt.NDArray[np.float32]
U32 = npt.NDArray[np.uint32]

CameraPreset = Literal["orbit", "descent", "terminal"]
"""Camera presets: the whole Moon and the orbit, following the lander during the descent, and a
close-up of the terminal descent."""
CAMERA_PRESETS: tuple[CameraPreset, ...] = ("orbit", "descent", "terminal")


# --- rotations ----------------------------------------------------------------------------------


def q_from_dcm(m: npt.ArrayLike) -> F64:
    """Quaternion (w-first, w >= 0) of the rotation matrix ``m`` (``v_parent = m v_local``)."""
    a = np.asarray(m, dtype=np.float64)
    return np.asarray(dcm_to_q(tuple(tuple(float(x) for x in row) for row in a)), np.float64)


def dcm_from_q(q: npt.ArrayLike) -> F64:
    """Rotation matrix (3, 3) of the unit quaternion ``q`` (w-first): ``v_parent = R v_local``."""
    w, x, y, z = (float(c) for c in np.asarray(q, dtype=np.float64))
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def q_rotating(a: npt.ArrayLike, d: npt.ArrayLike) -> F64:
    """Shortest-arc quaternion (w-first) turning the unit vector ``a`` onto the unit vector ``d``.

    Args:
        a, d: shape (3,), unit vectors (same frame).

    Returns:
        shape (4,), unit q with ``R(q) a = d``; a half turn about an axis perpendicular to ``a``
        when they are antiparallel.
    """
    a = np.asarray(a, dtype=np.float64)
    d = np.asarray(d, dtype=np.float64)
    c = float(np.dot(a, d))
    if c < -1.0 + 1e-9:
        # Antiparallel: any axis perpendicular to a will do; take the one least aligned with a.
        helper = np.zeros(3)
        helper[int(np.argmin(np.abs(a)))] = 1.0
        axis = np.cross(a, helper)
        axis /= np.linalg.norm(axis)
        return np.concatenate(([0.0], axis))
    q = np.concatenate(([1.0 + c], np.cross(a, d)))
    return q / np.linalg.norm(q)


_X = np.array([1.0, 0.0, 0.0])
_Z = np.array([0.0, 0.0, 1.0])


def q_rotating_x_to(d: npt.ArrayLike) -> F64:
    """Shortest-arc quaternion turning +X onto the unit vector ``d``."""
    return q_rotating(_X, d)


def q_rotating_z_to(d: npt.ArrayLike) -> F64:
    """Shortest-arc quaternion turning +Z onto the unit vector ``d``."""
    return q_rotating(_Z, d)


def _unit(v: F64) -> F64 | None:
    n = float(np.linalg.norm(v))
    return v / n if n > 0.0 and math.isfinite(n) else None


# --- lander model ----------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class LanderGeometry:
    """Dimensions of the lander model built from primitives, metres, structural body frame B.

    B origin at the nominal centre of mass, +Z_B the thrust axis, landing gear on -Z_B (as
    :mod:`onboard_sim.actuators`). The body box spans z = -0.40 m (lower deck: the outer RCT ring
    plane) to +0.60 m; the main-engine throat is at (0, 0, -0.55) m; the solar panel sits on the
    +X_B face with its normal along +X_B (``VehicleConfig.panel_normal_B``); the footpads are
    those of :mod:`onboard_sim.contact`; the rangefinder mountings those of
    :mod:`onboard_sim.rangefinders`.
    """

    body_size_m: tuple[float, float, float] = (1.4, 1.4, 1.0)
    body_centre_B_m: tuple[float, float, float] = (0.0, 0.0, 0.10)
    panel_size_m: tuple[float, float, float] = (0.04, 1.30, 0.90)
    panel_centre_B_m: tuple[float, float, float] = (0.73, 0.0, 0.15)
    chamber_radius_m: float = 0.08
    chamber_top_z_m: float = -0.40
    nozzle_throat_z_m: float = -0.55
    nozzle_throat_radius_m: float = 0.05
    nozzle_exit_z_m: float = -0.85
    nozzle_exit_radius_m: float = 0.17
    footpads_B_m: tuple[tuple[float, float, float], ...] = FOOTPADS_B_M
    leg_top_B_m: tuple[tuple[float, float, float], ...] = (
        (0.62, 0.62, -0.30), (-0.62, 0.62, -0.30), (-0.62, -0.62, -0.30), (0.62, -0.62, -0.30))
    leg_radius_m: float = 0.035
    pad_radius_m: float = 0.16
    pad_height_m: float = 0.04
    rct_nozzle_length_m: float = 0.08
    rct_nozzle_exit_radius_m: float = 0.03
    rct_plume_length_m: float = 0.60
    rct_plume_radius_m: float = 0.12
    me_plume_length_m: float = 4.0
    """Main-engine plume length at the nominal 460 N (scaled with the thrust)."""
    me_plume_radius_m: float = 0.55
    me_nominal_thrust_n: float = ME_THRUST_N
    body_axes_length_m: float = 1.8
    sun_arrow_from_m: float = 1.4
    sun_arrow_to_m: float = 4.0
    slrf_height_above_pads_m: float = 0.70
    """SLRF optical centres above the pad plane (:mod:`onboard_sim.fsw.descent`)."""


def llrf_mountings() -> tuple[tuple[F64, F64], tuple[F64, F64]]:
    """(position_B_m, unit boresight_B) of LLRF 1 and 2 (:func:`onboard_sim.rangefinders.
    llrf_config`: 30° cant from -Z_B towards +Y_B)."""
    out = []
    for k in (1, 2):
        cfg = llrf_config(k)
        b = np.asarray(cfg.boresight_B, dtype=np.float64)
        out.append((np.asarray(cfg.position_B_m, dtype=np.float64), b / np.linalg.norm(b)))
    return out[0], out[1]


def slrf_mountings() -> tuple[tuple[F64, F64], ...]:
    """(position_B_m, unit boresight_B = -Z_B) of SLRF 1..4."""
    down = np.array([0.0, 0.0, -1.0])
    return tuple((np.asarray(p, dtype=np.float64), down) for p in SLRF_POSITIONS_B_M)


def frustum_mesh(r0_m: float, r1_m: float, z0_m: float, z1_m: float, sides: int = 24
                 ) -> tuple[F32, U32]:
    """Open truncated cone about the local Z axis (rims at z0 with radius r0, z1 with r1).

    Returns:
        vertices (2·sides, 3) float32 m, faces (2·sides, 3) uint32.
    """
    phi = np.linspace(0.0, 2.0 * np.pi, sides, endpoint=False)
    c, s = np.cos(phi), np.sin(phi)
    top = np.stack([r0_m * c, r0_m * s, np.full(sides, z0_m)], 1)
    bot = np.stack([r1_m * c, r1_m * s, np.full(sides, z1_m)], 1)
    vertices = np.concatenate([top, bot]).astype(np.float32)
    i = np.arange(sides)
    j = (i + 1) % sides
    faces = np.concatenate([np.stack([i, sides + i, sides + j], 1),
                            np.stack([i, sides + j, j], 1)]).astype(np.uint32)
    return vertices, faces


def cone_mesh(length_m: float, radius_m: float, sides: int = 16) -> tuple[F32, U32]:
    """Open cone with its apex at the origin and its base circle at z = ``length_m`` (a plume:
    render double-sided)."""
    return frustum_mesh(0.0, radius_m, 0.0, length_m, sides)


def merge_meshes(parts: Sequence[tuple[npt.ArrayLike, npt.ArrayLike]]) -> tuple[F32, U32]:
    """Concatenate meshes (vertices, faces) into one."""
    vs, fs, base = [], [], 0
    for v, f in parts:
        v = np.asarray(v, dtype=np.float32)
        vs.append(v)
        fs.append(np.asarray(f, dtype=np.uint32) + base)
        base += len(v)
    return np.concatenate(vs).astype(np.float32), np.concatenate(fs).astype(np.uint32)


def transformed(vertices: npt.ArrayLike, q: npt.ArrayLike, t: npt.ArrayLike) -> F32:
    """``R(q) v + t`` for every vertex (rows)."""
    v = np.asarray(vertices, dtype=np.float64)
    return (v @ dcm_from_q(q).T + np.asarray(t, dtype=np.float64)).astype(np.float32)


def rct_nozzles_mesh(thrusters: Sequence[ThrusterSpec], g: LanderGeometry) -> tuple[F32, U32]:
    """All RCT nozzles as one mesh: small bells at the thruster positions, opening along the
    exhaust (opposite to the force ``direction_B``)."""
    parts = []
    base = frustum_mesh(0.012, g.rct_nozzle_exit_radius_m, 0.0, g.rct_nozzle_length_m, 10)
    for spec in thrusters:
        exhaust = -np.asarray(spec.direction_B, dtype=np.float64)
        exhaust /= np.linalg.norm(exhaust)
        parts.append((transformed(base[0], q_rotating_z_to(exhaust), spec.position_B_m), base[1]))
    return merge_meshes(parts)


def leg_pose(top_B_m: npt.ArrayLike, pad_B_m: npt.ArrayLike) -> tuple[F64, F64, float]:
    """Pose of a leg cylinder (viser cylinders run along local Z, centred on their origin).

    Returns:
        (quaternion, centre position B m, length m).
    """
    a = np.asarray(top_B_m, dtype=np.float64)
    b = np.asarray(pad_B_m, dtype=np.float64)
    d = b - a
    length = float(np.linalg.norm(d))
    return q_rotating_z_to(d / length), 0.5 * (a + b), length


# --- Moon -------------------------------------------------------------------------------------


def uv_sphere_mesh(radius_m: float, n_lat: int = 48, n_lon: int = 96) -> tuple[F32, U32]:
    """Latitude-longitude sphere about the local Z axis (frame M: Z the Moon's pole).

    Returns:
        vertices ((n_lat - 1)·n_lon + 2, 3) float32 m; faces (2·(n_lat - 1)·n_lon, 3), wound
        counter-clockwise seen from outside.
    """
    lat = np.linspace(-0.5 * np.pi, 0.5 * np.pi, n_lat + 1)[1:-1]
    lon = np.linspace(0.0, 2.0 * np.pi, n_lon, endpoint=False)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    ring = np.stack([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)], -1)
    v = np.concatenate([[[0.0, 0.0, -1.0]], ring.reshape(-1, 3), [[0.0, 0.0, 1.0]]]) * radius_m
    faces = []
    south, north = 0, len(v) - 1
    idx = lambda i, j: 1 + i * n_lon + (j % n_lon)  # noqa: E731 - a local index formula
    for j in range(n_lon):
        faces.append((south, idx(0, j + 1), idx(0, j)))
        faces.append((north, idx(n_lat - 2, j), idx(n_lat - 2, j + 1)))
    for i in range(n_lat - 2):
        for j in range(n_lon):
            a, b, c, d = idx(i, j), idx(i, j + 1), idx(i + 1, j), idx(i + 1, j + 1)
            faces.append((a, b, d))
            faces.append((a, d, c))
    return v.astype(np.float32), np.asarray(faces, dtype=np.uint32)


def graticule_segments(radius_m: float, step_deg: float = 30.0, per_circle: int = 96) -> F32:
    """Meridians and parallels every ``step_deg`` as line segments (N, 2, 3), frame M, m."""
    segs = []
    t = np.linspace(0.0, 2.0 * np.pi, per_circle + 1)
    for lat in np.arange(-90.0 + step_deg, 90.0, step_deg):
        la = math.radians(lat)
        p = np.stack([math.cos(la) * np.cos(t), math.cos(la) * np.sin(t),
                      np.full_like(t, math.sin(la))], 1)
        segs.append(np.stack([p[:-1], p[1:]], 1))
    s = np.linspace(-0.5 * np.pi, 0.5 * np.pi, per_circle // 2 + 1)
    for lon in np.arange(0.0, 360.0, step_deg):
        lo = math.radians(lon)
        p = np.stack([np.cos(s) * math.cos(lo), np.cos(s) * math.sin(lo), np.sin(s)], 1)
        segs.append(np.stack([p[:-1], p[1:]], 1))
    return (np.concatenate(segs) * radius_m).astype(np.float32)


# --- site and terrain ---------------------------------------------------------------------------


def enu_from_map(site: LandingSite, east_m: npt.ArrayLike, north_m: npt.ArrayLike,
                 height_m: npt.ArrayLike) -> F64:
    """Site-ENU position (…, 3) of the surface points at map coordinates and heights.

    Map coordinates are the gnomonic ones of :mod:`onboard_sim.terrain`: the direction of the
    point is ``unit(U + (e/ρ) E + (n/ρ) N)``, ρ = R + site elevation, and the point lies at
    ``R + height`` from the Moon's centre; its ENU offsets from the site surface point follow
    in the E, N, U basis directly (the same as ``site.enu_from_M(site.M_from_map(e, n, h))``).

    Args:
        site: Landing site (origin and axes).
        east_m, north_m: Map coordinates, m (broadcast together).
        height_m: Heights above the 1737.4 km sphere, m.
    """
    rho = R_MOON_M + site.elevation_m
    a = np.asarray(east_m, dtype=np.float64) / rho
    b = np.asarray(north_m, dtype=np.float64) / rho
    k = (R_MOON_M + np.asarray(height_m, dtype=np.float64)) / np.sqrt(1.0 + a * a + b * b)
    return np.stack(np.broadcast_arrays(k * a, k * b, k - rho), -1)


def site_enu_to_M(site: LandingSite) -> F64:
    """Rotation matrix whose columns are E, N, U in frame M (``v_M = A v_ENU``)."""
    return np.array([site.east_M, site.north_M, site.up_M], dtype=np.float64).T


@dataclasses.dataclass(frozen=True)
class LodLevel:
    """One terrain level of detail: a regular grid on the descent-track axes of the site.

    Axes (as :class:`onboard_sim.terrain.GridPatch`): x along the track azimuth from the site,
    y to its right; map ``e = x sin az + y cos az``, ``n = x cos az − y sin az``.

    Attributes:
        name: Scene node name of the level.
        spacing_m: Node spacing, m.
        x_m, y_m: Extent (min, max) along x and y, m; multiples of ``spacing_m``.
        skirt_m: Depth of a skirt hung from this level's outer edge, m, hiding the cracks where
            it meets the coarser level around it (0 for the outermost level).
    """

    name: str
    spacing_m: float
    x_m: tuple[float, float]
    y_m: tuple[float, float]
    skirt_m: float = 0.0


DEFAULT_LODS: tuple[LodLevel, ...] = (
    LodLevel("L0_regional", 8000.0, (-1_200e3, 304e3), (-200e3, 200e3)),
    LodLevel("L1_track", 2000.0, (-1_152e3, 104e3), (-32e3, 32e3), skirt_m=400.0),
    LodLevel("L2_site", 50.0, (-4000.0, 4000.0), (-4000.0, 4000.0), skirt_m=100.0),
    LodLevel("L3_close", 5.0, (-400.0, 400.0), (-400.0, 400.0), skirt_m=5.0),
)
"""Default levels, coarse to fine (≈ 163k triangles for the default terrain): the regional
8 km grid to ±200 km of the track (the horizon from 15 km up is 230 km away), the 2 km grid
over the truth terrain's track strip, 50 m over ±4 km of the site and the truth's 5 m over
±400 m (the terminal descent). Each level is cut out of the coarser one around it."""


@dataclasses.dataclass(frozen=True)
class TerrainMesh:
    """One terrain level as a triangle mesh.

    Attributes:
        name: Level name (scene node name).
        spacing_m: Node spacing, m.
        vertices: (V, 3) float32, site ENU, m.
        faces: (F, 3) uint32, counter-clockwise seen from above (outward for the skirt).
        extent: (x0, x1, y0, y1) on the track axes, m.
    """

    name: str
    spacing_m: float
    vertices: F32
    faces: U32
    extent: tuple[float, float, float, float]

    @property
    def triangles(self) -> int:
        """Number of triangles."""
        return int(len(self.faces))


def track_axis_azimuth_deg(terrain: Terrain) -> float:
    """Azimuth of the terrain's track strip (its first patch), else 90° (x east)."""
    return float(terrain.patches[0].azimuth_deg) if terrain.patches else 90.0


def _check_lods(levels: Sequence[LodLevel]) -> None:
    for lv in levels:
        for lo, hi in (lv.x_m, lv.y_m):
            n = (hi - lo) / lv.spacing_m
            if not hi > lo or abs(n - round(n)) > 1e-9:
                raise ValueError(f"terrain level {lv.name}: extent {lo}..{hi} m must be a "
                                 f"positive multiple of its spacing {lv.spacing_m} m")
    for coarse, fine in zip(levels[:-1], levels[1:]):
        for (clo, chi), (flo, fhi) in ((coarse.x_m, fine.x_m), (coarse.y_m, fine.y_m)):
            if not (clo <= flo and fhi <= chi):
                raise ValueError(f"terrain level {fine.name} must lie inside {coarse.name}")
            for edge in (flo, fhi):
                k = (edge - clo) / coarse.spacing_m
                if abs(k - round(k)) > 1e-9:
                    raise ValueError(f"terrain level {fine.name}: edge {edge} m is not on the "
                                     f"{coarse.spacing_m} m grid of {coarse.name}")


def build_terrain_lods(terrain: Terrain, levels: Sequence[LodLevel] = DEFAULT_LODS,
                       azimuth_deg: float | None = None) -> tuple[TerrainMesh, ...]:
    """Triangle meshes of the terrain at nested levels of detail, in site ENU.

    Each level samples the terrain's heights at its grid nodes (bilinear truth heights, so the
    5 m level reproduces the truth's site patch), drops the cells covered by the next finer
    level (finer edges lie on coarser grid lines, so the cut is exact) and hangs a skirt from
    its outer edge (the coarser level interpolates linearly between its own nodes along the
    shared edge, the finer one follows the relief: the skirt fills the sliver between them).

    Args:
        terrain: Height model (``heights_m`` over map coordinates from its site).
        levels: Coarse to fine; each inside the previous and aligned with its grid.
        azimuth_deg: Direction of the grid x axis; default the terrain's track strip.

    Raises:
        ValueError: The levels are not nested and aligned (the message says which).
    """
    _check_lods(levels)
    az = math.radians(track_axis_azimuth_deg(terrain) if azimuth_deg is None else azimuth_deg)
    sa, ca = math.sin(az), math.cos(az)
    site = terrain.site
    rho = R_MOON_M + site.elevation_m
    out = []
    for k, lv in enumerate(levels):
        d = lv.spacing_m
        nx = int(round((lv.x_m[1] - lv.x_m[0]) / d))
        ny = int(round((lv.y_m[1] - lv.y_m[0]) / d))
        xs = lv.x_m[0] + d * np.arange(nx + 1)
        ys = lv.y_m[0] + d * np.arange(ny + 1)
        X, Y = np.meshgrid(xs, ys)  # (ny+1, nx+1), row j = y
        e, n = X * sa + Y * ca, X * ca - Y * sa
        h = terrain.heights_m(e, n)
        verts = enu_from_map(site, e, n, h).reshape(-1, 3)
        # cells, minus the ones the finer level covers
        ci, cj = np.meshgrid(np.arange(nx), np.arange(ny))
        keep = np.ones((ny, nx), dtype=bool)
        if k + 1 < len(levels):
            f = levels[k + 1]
            xc, yc = xs[:-1] + 0.5 * d, ys[:-1] + 0.5 * d
            inside_x = (xc > f.x_m[0]) & (xc < f.x_m[1])
            inside_y = (yc > f.y_m[0]) & (yc < f.y_m[1])
            keep &= ~(inside_y[:, None] & inside_x[None, :])
        ci, cj = ci[keep], cj[keep]
        v00 = cj * (nx + 1) + ci
        v10, v01 = v00 + 1, v00 + (nx + 1)
        v11 = v01 + 1
        faces = np.concatenate([np.stack([v00, v10, v11], 1), np.stack([v00, v11, v01], 1)])
        faces = _orient(faces, verts, outward=lambda c: c + np.array([0.0, 0.0, rho]))
        if lv.skirt_m > 0.0:
            # Boundary nodes in order around the grid, then the same nodes lowered by skirt_m.
            b_i = np.concatenate([np.arange(nx), np.full(ny, nx), np.arange(nx, 0, -1),
                                  np.zeros(ny, dtype=int)])
            b_j = np.concatenate([np.zeros(nx, dtype=int), np.arange(ny), np.full(nx, ny),
                                  np.arange(ny, 0, -1)])
            top = b_j * (nx + 1) + b_i
            low = enu_from_map(site, e[b_j, b_i], n[b_j, b_i], h[b_j, b_i] - lv.skirt_m)
            base = len(verts)
            verts = np.concatenate([verts, low])
            a_top, b_top = top, np.roll(top, -1)
            a_low = base + np.arange(len(top))
            b_low = np.roll(a_low, -1)
            skirt = np.concatenate([np.stack([a_top, b_top, b_low], 1),
                                    np.stack([a_top, b_low, a_low], 1)])
            centre = verts[top].mean(axis=0)
            skirt = _orient(skirt, verts, outward=lambda c, o=centre: (c - o) * [1.0, 1.0, 0.0])
            faces = np.concatenate([faces, skirt])
        out.append(TerrainMesh(lv.name, d, verts.astype(np.float32), faces.astype(np.uint32),
                               (lv.x_m[0], lv.x_m[1], lv.y_m[0], lv.y_m[1])))
    return tuple(out)


def _orient(faces: npt.NDArray[np.int64], verts: F64, outward) -> npt.NDArray[np.int64]:
    """Flip the faces whose normal points against ``outward(face centroid)``."""
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    normal = np.cross(b - a, c - a)
    ref = outward((a + b + c) / 3.0)
    flip = np.einsum("ij,ij->i", normal, ref) < 0.0
    faces = faces.copy()
    faces[flip] = faces[flip][:, [0, 2, 1]]
    return faces


def ring_points_enu(terrain: Terrain, east_m: float, north_m: float, semi_major_m: float,
                    semi_minor_m: float, azimuth_deg: float, lift_m: float, n: int = 96) -> F64:
    """Closed ellipse draped on the terrain as (n + 1, 3) site-ENU points, m.

    Args:
        terrain: Heights for the draping.
        east_m, north_m: Centre, map coordinates, m.
        semi_major_m, semi_minor_m: Semi-axes, m.
        azimuth_deg: Direction of the major axis, deg from north through east.
        lift_m: Height above the terrain, m (keeps the line out of the surface).
        n: Number of segments.
    """
    t = np.linspace(0.0, 2.0 * np.pi, n + 1)
    az = math.radians(azimuth_deg)
    u, w = semi_major_m * np.cos(t), semi_minor_m * np.sin(t)
    # major axis along (sin az, cos az) in (e, n); minor axis 90° clockwise from it
    e = east_m + u * math.sin(az) + w * math.cos(az)
    nn = north_m + u * math.cos(az) - w * math.sin(az)
    return enu_from_map(terrain.site, e, nn, terrain.heights_m(e, nn) + lift_m)


def polyline_segments(points: npt.ArrayLike) -> F64:
    """(N, 3) polyline as (N - 1, 2, 3) segments."""
    p = np.asarray(points, dtype=np.float64)
    return np.stack([p[:-1], p[1:]], 1)


# --- flown track ------------------------------------------------------------------------------


class FlownTrack:
    """Bounded, decimated history of the vehicle position in the Moon-fixed frame M.

    Kept in M so that the track near the site stays on the ground it was flown over (in I the
    surface moves at up to 4.6 m/s with the Moon's rotation). A sample is kept when it lies at
    least ``clip(rel_spacing · height, min_spacing_m, max_spacing_m)`` from the last kept one
    (1 km in a 100 km orbit, 1 m at 100 m in the terminal descent, 0.5 m at the end) or
    ``max_gap_s`` after it. At ``max_points`` the older half is thinned to every other point,
    so memory is bounded and resolution falls off with age. A sample older than the last kept
    one (a replay scrubbing back) first trims the track to that time.

    Not thread-safe: the owner serialises access.

    Args:
        max_points: Capacity.
        min_spacing_m, max_spacing_m, rel_spacing: Decimation distance bounds and factor.
        max_gap_s: A sample this long after the last kept one is always kept, s.
    """

    def __init__(self, max_points: int = 4096, min_spacing_m: float = 0.5,
                 max_spacing_m: float = 2000.0, rel_spacing: float = 0.01,
                 max_gap_s: float = 60.0) -> None:
        if max_points < 8:
            raise ValueError("a flown track needs room for at least 8 points")
        self.max_points = int(max_points)
        self.min_spacing_m = float(min_spacing_m)
        self.max_spacing_m = float(max_spacing_m)
        self.rel_spacing = float(rel_spacing)
        self._max_gap_ns = int(max_gap_s * 1e9)
        self._r = np.zeros((self.max_points, 3))
        self._t = np.zeros(self.max_points, dtype=np.int64)
        self._n = 0
        self.version = 0
        """Bumped on every change."""
        self.dirty_from = 0
        """Lowest point index changed since the owner last reset it."""
        self.compactions = 0

    def __len__(self) -> int:
        return self._n

    def add(self, t_ns: int, r_M: F64, height_m: float) -> bool:
        """Offer a sample; True if it was kept.

        Args:
            t_ns: Sample time (onboard ns).
            r_M: (3,) position, frame M, m.
            height_m: Height above the local surface (or the sphere), m; sets the spacing.
        """
        n = self._n
        if n and t_ns < self._t[n - 1]:
            self.trim(t_ns)
            n = self._n
        if n:
            spacing = min(self.max_spacing_m, max(self.min_spacing_m,
                                                  self.rel_spacing * abs(height_m)))
            far = float(np.linalg.norm(r_M - self._r[n - 1])) >= spacing
            if not far and t_ns - self._t[n - 1] < self._max_gap_ns:
                return False
        if n == self.max_points:
            self._compact()
            n = self._n
        self._r[n] = r_M
        self._t[n] = t_ns
        self._n = n + 1
        self.dirty_from = min(self.dirty_from, n)
        self.version += 1
        return True

    def trim(self, t_ns: int) -> None:
        """Drop the points later than ``t_ns``."""
        n = int(np.searchsorted(self._t[:self._n], t_ns, side="right"))
        if n != self._n:
            self._n = n
            self.dirty_from = min(self.dirty_from, n)
            self.version += 1

    def clear(self) -> None:
        """Forget every point."""
        self.trim(np.iinfo(np.int64).min)

    def _compact(self) -> None:
        half = self._n // 2
        keep = np.concatenate([np.arange(0, half, 2), np.arange(half, self._n)])
        m = len(keep)
        self._r[:m] = self._r[keep]
        self._t[:m] = self._t[keep]
        self._n = m
        self.dirty_from = 0
        self.compactions += 1

    def points_M(self) -> F64:
        """Copy of the kept positions (N, 3), frame M, m, oldest first."""
        return self._r[:self._n].copy()

    def times_ns(self) -> npt.NDArray[np.int64]:
        """Copy of the kept sample times (N,), onboard ns."""
        return self._t[:self._n].copy()


# --- predicted orbit --------------------------------------------------------------------------


def predicted_orbit_I(r_I_m: npt.ArrayLike, v_I_mps: npt.ArrayLike, n: int = 256,
                      r_stop_m: float | None = None, mu: float = MU_MOON_M3_S2) -> F64 | None:
    """Two-body prediction of one orbital period from a state, as (k, 3) points in frame I.

    Samples at ``i·T/n``, i = 0..n (T the period), so for an orbit clear of the surface the
    last point is the first one again (the polyline closes). With ``r_stop_m`` the polyline
    ends where the orbit first goes below that radius (the point found by linear
    interpolation): during the descent the "orbit" is the ballistic arc to the ground.

    Returns:
        The points, or None for an unbound (parabolic, hyperbolic) or non-finite state, a state
        already below ``r_stop_m``, or an arc of fewer than 3 points.
    """
    r0 = np.asarray(r_I_m, dtype=np.float64)
    v0 = np.asarray(v_I_mps, dtype=np.float64)
    rn = float(np.linalg.norm(r0))
    if not (np.all(np.isfinite(r0)) and np.all(np.isfinite(v0)) and rn > 0.0):
        return None
    if r_stop_m is not None and rn < r_stop_m:
        return None
    inv_a = 2.0 / rn - float(v0 @ v0) / mu
    if not inv_a > 0.0:
        return None
    period = 2.0 * math.pi * math.sqrt(1.0 / inv_a ** 3 / mu)
    pts = kepler_positions(r0, v0, period * np.arange(n + 1) / n, mu)
    pts[0] = r0
    if not np.all(np.isfinite(pts)):
        return None
    if r_stop_m is not None:
        radii = np.linalg.norm(pts, axis=1)
        below = np.nonzero(radii < r_stop_m)[0]
        if len(below):
            k = int(below[0])  # k >= 1: the start is above r_stop_m
            rq, rp = radii[k - 1], radii[k]
            s = (rq - r_stop_m) / (rq - rp) if rq != rp else 0.0
            pts = np.concatenate([pts[:k], [pts[k - 1] + s * (pts[k] - pts[k - 1])]])
    if len(pts) < 3:
        return None
    return pts


def kepler_positions(r0_I_m: npt.ArrayLike, v0_I_mps: npt.ArrayLike, dt_s: npt.ArrayLike,
                     mu: float = MU_MOON_M3_S2) -> F64:
    """Two-body positions after each ``dt_s`` on an elliptic orbit, (N, 3) m, frame of r0.

    The vectorised form of :func:`groundops.orbits.kepler_propagate` (the same Lagrange f and
    g in the eccentric-anomaly difference, Newton iterations on all times at once).

    Raises:
        ValueError: The orbit is not elliptic.
    """
    r0 = np.asarray(r0_I_m, dtype=np.float64)
    v0 = np.asarray(v0_I_mps, dtype=np.float64)
    dt = np.asarray(dt_s, dtype=np.float64).reshape(-1)
    rn0 = float(np.linalg.norm(r0))
    a = 1.0 / (2.0 / rn0 - float(v0 @ v0) / mu)
    if not a > 0.0:
        raise ValueError("kepler_positions handles elliptic orbits only")
    sa = math.sqrt(a)
    sig0 = float(r0 @ v0) / math.sqrt(mu)
    nn = math.sqrt(mu / a ** 3)
    m = nn * dt
    c1, c2 = sig0 / sa, 1.0 - rn0 / a
    de = m.copy()
    with np.errstate(divide="ignore", invalid="ignore"):  # rectilinear orbits give NaN
        for _ in range(50):
            f = de + c1 * (1.0 - np.cos(de)) - c2 * np.sin(de) - m
            fp = 1.0 + c1 * np.sin(de) - c2 * np.cos(de)
            step = f / fp
            de -= step
            if np.all(np.abs(step) < 1e-15 * np.maximum(1.0, np.abs(de))):
                break
        f_ = 1.0 - a / rn0 * (1.0 - np.cos(de))
        g_ = dt + (np.sin(de) - de) / nn
    return f_[:, None] * r0 + g_[:, None] * v0


# --- camera presets ---------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class CameraPose:
    """A camera preset resolved for the current state.

    The viser world has the axes of frame I and its origin at ``origin_I_m`` (the re-centring:
    the scene's ``/inertial`` node sits at ``-origin_I_m``); camera vectors are world
    coordinates, m.

    Attributes:
        preset: Preset name.
        origin_I_m: (3,) frame-I point at the world origin, m.
        position_m: (3,) camera position, m.
        look_at_m: (3,) point looked at, m.
        up: (3,) unit up direction of the camera.
        near_m, far_m: Clipping distances, m.
        moon_visible: Whether the preset shows the 1737.4 km sphere (hidden in the near views:
            the site lies 2.4 km below it).
    """

    preset: CameraPreset
    origin_I_m: F64
    position_m: F64
    look_at_m: F64
    up: F64
    near_m: float
    far_m: float
    moon_visible: bool


ORBIT_VIEW_DISTANCE_R = 3.5
"""Orbit preset: camera distance from the Moon's centre, Moon radii."""
DESCENT_BACK_M, DESCENT_UP_M = 30.0, 12.0
"""Descent-follow preset: camera this far behind (against the velocity relative to the surface)
and above the lander, m."""
TERMINAL_BACK_M, TERMINAL_UP_M, TERMINAL_LOOK_DOWN_M = 16.0, 7.0, 3.0
"""Terminal close-up preset: camera behind and above the lander, m, looking at the point this
far below it (so the ground under the pads is in view)."""
_MIN_GROUND_SPEED_MPS = 0.5


def horizontal_heading_I(r_I: F64, v_rel_I: F64 | None, north_I: F64) -> F64:
    """Unit horizontal direction of travel at ``r_I`` (the velocity relative to the surface
    with its radial part removed), or local north when slower than 0.5 m/s."""
    up = r_I / np.linalg.norm(r_I)
    if v_rel_I is not None:
        h = v_rel_I - float(v_rel_I @ up) * up
        nh = float(np.linalg.norm(h))
        if nh >= _MIN_GROUND_SPEED_MPS:
            return h / nh
    h = north_I - float(north_I @ up) * up
    nh = float(np.linalg.norm(h))
    if nh > 1e-9:
        return h / nh
    # north parallel to up (a pole): any horizontal direction
    helper = np.zeros(3)
    helper[int(np.argmin(np.abs(up)))] = 1.0
    h = np.cross(up, helper)
    return h / np.linalg.norm(h)


def camera_pose(preset: CameraPreset, *, lander_r_I: F64 | None, lander_v_I: F64 | None,
                omega_moon_I: F64, site_r_I: F64, north_I: F64) -> CameraPose:
    """Resolve a camera preset (documented in ``docs/view3d.md``).

    * ``orbit``: origin at the Moon's centre; camera at 3.5 R along ``unit(r̂ + ĥ)`` (above the
      lander's side of the Moon, 45° out of the orbit plane; ĥ the orbit normal), looking at the
      centre, up ĥ; ``unit(1, -1, 1)`` and up +Z_I without a state. Clip 0.01 R .. 10 R.
    * ``descent``: origin at the lander; camera at ``-30 m ĥ_v + 12 m û`` (û local vertical,
      ĥ_v the horizontal direction of travel relative to the surface, north below 0.5 m/s),
      looking at the lander, up û. Clip 1 m .. 3000 km.
    * ``terminal``: origin at the lander; camera at ``-16 m ĥ_v + 7 m û`` looking at
      ``-3 m û`` (the pads and the ground under them), up û. Clip 0.1 m .. 100 km.

    Without a lander position the near presets centre on the site instead.

    Args:
        preset: Preset name.
        lander_r_I: (3,) lander position, frame I, m, or None.
        lander_v_I: (3,) lander velocity, frame I, m/s, or None.
        omega_moon_I: (3,) Moon rotation rate in I, rad/s (for the velocity over the ground).
        site_r_I: (3,) site surface point, frame I, m.
        north_I: (3,) local north at the site, frame I.
    """
    if preset == "orbit":
        origin = np.zeros(3)
        d = np.array([1.0, -1.0, 1.0]) / math.sqrt(3.0)
        up = np.array([0.0, 0.0, 1.0])
        if lander_r_I is not None:
            r_hat = lander_r_I / np.linalg.norm(lander_r_I)
            h_hat = _unit(np.cross(lander_r_I, lander_v_I)) if lander_v_I is not None else None
            if h_hat is not None:
                d, up = _unit(r_hat + h_hat), h_hat  # type: ignore[assignment]
            else:
                d = r_hat
                up = up if abs(float(r_hat @ up)) < 0.99 else np.array([1.0, 0.0, 0.0])
        eye = ORBIT_VIEW_DISTANCE_R * R_MOON_M * d
        return CameraPose(preset, origin, eye, np.zeros(3), up, 0.01 * R_MOON_M, 10 * R_MOON_M,
                          True)
    if preset not in ("descent", "terminal"):
        raise ValueError(f"unknown camera preset {preset!r}; use one of {CAMERA_PRESETS}")
    origin = np.asarray(lander_r_I if lander_r_I is not None else site_r_I, dtype=np.float64)
    up = origin / np.linalg.norm(origin)
    v_rel = None
    if lander_r_I is not None and lander_v_I is not None:
        v_rel = lander_v_I - np.cross(omega_moon_I, lander_r_I)
    h = horizontal_heading_I(origin, v_rel, north_I)
    if preset == "descent":
        eye = -DESCENT_BACK_M * h + DESCENT_UP_M * up
        return CameraPose(preset, origin, eye, np.zeros(3), up, 1.0, 3.0e6, False)
    eye = -TERMINAL_BACK_M * h + TERMINAL_UP_M * up
    return CameraPose(preset, origin, eye, -TERMINAL_LOOK_DOWN_M * up, up, 0.1, 1.0e5, False)
