"""Live 3D view of the lander, the Moon and the landing site in the browser, served by viser on
loopback (``http://127.0.0.1:8080/`` by default). See ``docs/view3d.md`` for a user's summary.

What is shown:

* the Moon to scale (a 1737.4 km sphere with a 30° graticule, turning with the Moon-fixed frame
  M), the axes of the Moon-centred inertial frame I;
* the flown track (truth positions, decimated, bounded; kept in frame M so it stays on the
  ground it was flown over) and the predicted orbit (two-body propagation of the latest truth
  state over one period, cut where it meets the site's datum);
* the lander built from primitives (body box, four legs and footpads, solar panel on +X_B, main
  engine on -Z_B, the 16 RCT nozzles) with the telemetered attitude, and the truth pose as a
  semi-transparent ghost carrying the thruster plumes (RCT i when truth ``thr_on[i]``; the main
  engine's plume scaled by ``me_thrust_n`` / 460 N). With truth the lander stands at the true
  position (the beams then meet the terrain where they really do) and a marker shows the
  onboard navigation position (ORBIT telemetry); without truth the lander stands there;
* the LLRF beam (the active unit, 30° cant) and the SLRF beams as segments of the measured
  length from the DESCENT telemetry;
* the landing-site terrain as nested meshes of decreasing resolution away from the site (8 km,
  2 km, 50 m, 5 m; ≈ 164k triangles), the target marker, the chosen safe spot and a dispersion
  ellipse (both settable), and the touchdown point from the truth;
* camera presets (GUI buttons and :meth:`LanderView.set_camera`): ``orbit``, ``descent``
  (follow, behind and above the lander), ``terminal`` (close-up, tens of metres);
* a GUI with the attitude numbers, link status, descent numbers and layer switches.

Frames (scene tree below): the viser world has the axes of frame I (+Z up for viser). Its
origin is re-centred: the ``/inertial`` node, parent of everything, sits at ``-origin_I``
where ``origin_I`` is the Moon's centre in the ``orbit`` preset and the lander in the near
presets (the site while the lander's position is unknown). The GPU works in float32: a vertex
1737 km from the origin is quantised to 0.125 m and the projection of a small offset far from
the origin loses as much. With the re-centring every node's position is computed in float64
(Python, then JavaScript), and only offsets of at most a few kilometres around the camera
reach the GPU: the terrain vertices are site-ENU offsets (millimetres within ±4 km), the
lander parts body offsets, and the track and orbit polylines are stored relative to an anchor
point of each chunk. Since the world origin moves with the lander, a camera left in place
follows it.

Quaternion convention (the project's, ``onboard_sim/frames.py``): Hamilton, scalar first,
``q_BI = (w, x, y, z)`` with ``v_I = q_BI ⊗ v_B ⊗ q_BI*``, exactly viser's ``wxyz`` (rotation
from the local to the parent frame), so attitudes go to the scene unchanged (normalised).

Threading: every ``update_*``/``set_*`` method may be called from any thread. It validates,
stores the latest values under a lock and returns; one pusher thread sends the latest state
to the browsers at most :attr:`LanderView.MAX_RATE_HZ` times a second (intermediate updates are
coalesced, the newest is always shown). Bad input (NaN, wrong lengths, non-unit quaternions)
never raises: it is counted (:attr:`LanderView.stats`) and logged at counts 1, 10, 100, ...

Time: each sample carries its onboard time; the display time is the time of the latest sample
fed (or the replay clock given to :meth:`LanderView.set_time`). The Moon's rotation is drawn at
that time and the vehicle states are carried to it by two-body motion (at most 30 s), so the
lander, the ghost and the terrain agree. A replay feeds older samples and calls ``set_time``:
the flown track is trimmed to the replay clock.

Scene tree (names are stable; the ``*_NODE`` constants)::

    /inertial                       frame I, at -origin_I (the re-centring)
    /inertial/axes                  axes of I at the Moon's centre (orbit preset)
    /inertial/moon                  frame M  <- rotation M -> I at the display time
    /inertial/moon/sphere           the 1737.4 km sphere (+ /graticule)
    /inertial/moon/track/cNNN       flown track, 256 points per node, frame M
    /inertial/moon/site             site ENU frame (origin at the site's surface point)
    /inertial/moon/site/terrain/L0_regional, L1_track, L2_site, L3_close
    /inertial/moon/site/target, /safe_spot, /dispersion, /touchdown, /label
    /inertial/predicted             predicted orbit, frame I
    /inertial/lander                frame B <- telemetered q_BI; /body, /solar_panel, /engine,
                                    /legs, /rct, /labels, /llrf/LLRF1|2, /slrf/SLRF1..4
    /inertial/ghost                 truth pose (r_BM_I_m, q_BI); same parts, translucent
    /inertial/ghost/plumes/RCT01..RCT16, /main
    /inertial/sun                   +X towards the Sun, at the lander; /arrow
    /inertial/nav                   onboard navigation position (with truth only)
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import os
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from onboard_sim.actuators import ThrusterSpec, lander_rct_layout
from onboard_sim.environment import R_MOON_M, moon_pa_from_i
from onboard_sim.terrain import DEFAULT_EPOCH_NS, Terrain, default_terrain

from . import _view3d_geometry as _geo
from ._view3d_geometry import (
    CAMERA_PRESETS,
    DEFAULT_LODS,
    CameraPose,
    CameraPreset,
    LodLevel,
    build_terrain_lods,
)
from ._view3d_scene import (
    AXES_NODE,
    DISPERSION_NODE,
    FLOWN_TRACK_NODE,
    GHOST_NODE,
    INERTIAL_NODE,
    LANDER_NODE,
    LAYERS,
    LLRF_NODE,
    MAIN_PLUME_NODE,
    MOON_NODE,
    NAV_NODE,
    MOON_SPHERE_NODE,
    PLUMES_NODE,
    PREDICTED_NODE,
    SAFE_SPOT_NODE,
    SITE_NODE,
    SLRF_NODE,
    SUN_NODE,
    TARGET_NODE,
    TERRAIN_NODE,
    TOUCHDOWN_NODE,
    SceneGraph,
    TimedState,
    TrackUpdate,
    TruthSample,
    ViewState,
)

__all__ = [
    "AXES_NODE", "CAMERA_PRESETS", "DISPERSION_NODE", "FLOWN_TRACK_NODE", "GHOST_NODE",
    "INERTIAL_NODE", "LANDER_NODE", "LAYERS", "LLRF_NODE", "MAIN_PLUME_NODE", "MOON_NODE",
    "MOON_SPHERE_NODE", "NAV_NODE", "PLUMES_NODE", "PREDICTED_NODE", "SAFE_SPOT_NODE",
    "SITE_NODE", "SLRF_NODE", "SUN_NODE", "TARGET_NODE", "TERRAIN_NODE", "TOUCHDOWN_NODE",
    "CameraPose", "CameraPreset", "LanderView", "LodLevel", "ViewStats", "build_terrain_lods",
    "view_listener",
]

_log = logging.getLogger(__name__)

_UNIT_NORM_TOL = 1e-3
"""Largest accepted | |q| - 1 |: quaternions are normalised onboard and in the sim (float32
rounding is ~1e-7), so anything further off is a corrupted or uninitialised value."""
_MAX_MARKER_OFFSET_M = 1_000e3
"""Markers farther than this from the site (map coordinates) are rejected as nonsense."""
_LOOPBACK_HOSTS = frozenset({"127.0.0.1", "localhost", "::1"})
_DESCENT_PHASES = ("NONE", "PRE_DESCENT", "BRAKING", "APPROACH", "TURN", "TERMINAL", "VERTICAL",
                   "FREE_FALL", "LANDED")
_PRESET_ALIASES: dict[str, CameraPreset] = {
    "orbit": "orbit", "descent": "descent", "descent_follow": "descent", "follow": "descent",
    "terminal": "terminal", "terminal_closeup": "terminal", "closeup": "terminal"}


@dataclasses.dataclass(frozen=True)
class ViewStats:
    """Counters of what the view did with its inputs (monotonic since construction), and the
    size of what it draws.

    Attributes:
        accepted: data updates that passed validation (attitude, truth, nav, descent, site
            markers, replay clock).
        rejected: data updates ignored as a whole (attitude ``q_BI`` not a finite unit
            quaternion of length 4; truth without a finite r_BM_I_m [3], unit q_BI [4] or a
            time; malformed nav, descent, marker or clock input).
        coalesced: accepted updates superseded by a newer one before they reached the scene
            (dropped by the <= MAX_RATE_HZ throttle).
        ignored_fields: optional fields ignored because they were malformed (rates, Sun
            direction, thr_on of the wrong length, ...); the rest of the update was applied.
        pushes: scene updates sent to the browsers.
        track_points: points held by the flown track.
        predicted_points: points of the predicted orbit shown (0: none).
        terrain_triangles: triangles of the terrain meshes (0 before start()).
        triangles: triangles of every mesh in the scene, terrain included (0 before start()).
    """

    accepted: int
    rejected: int
    coalesced: int
    ignored_fields: int
    pushes: int
    track_points: int = 0
    predicted_points: int = 0
    terrain_triangles: int = 0
    triangles: int = 0


def _is_count_to_report(n: int) -> bool:
    """True for 1, 10, 100, ...: warn on those counts only, so a bad stream cannot flood the log."""
    while n >= 10 and n % 10 == 0:
        n //= 10
    return n == 1


def _as_finite_vector(value: Any, size: int) -> npt.NDArray[np.float64] | None:
    """``value`` as a float array of shape (size,), or None if it is not one or not finite."""
    if value is None or isinstance(value, (str, bytes)):
        return None
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        return None
    if arr.shape != (size,) or not np.all(np.isfinite(arr)):
        return None
    return arr


def _as_unit_quat(value: Any) -> npt.NDArray[np.float64] | None:
    q = _as_finite_vector(value, 4)
    if q is None:
        return None
    n = float(np.linalg.norm(q))
    return q / n if abs(n - 1.0) <= _UNIT_NORM_TOL else None


def _as_int(value: Any) -> int | None:
    """An integer (not a bool), or a float holding one; else None."""
    if isinstance(value, (bool, np.bool_)):
        return None
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)) and math.isfinite(value) and value == int(value):
        return int(value)
    return None


def _as_float(value: Any) -> float | None:
    """A finite float; None for anything else (NaN and None included)."""
    if isinstance(value, (bool, np.bool_)) or value is None:
        return None
    try:
        f = float(value)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _as_bool(value: Any) -> bool | None:
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)) and value in (0, 1):
        return bool(value)
    return None


_NO = object()  # "malformed" marker of the descent parsers


def _p_optional_float(v: Any) -> Any:
    """Finite float, or None for "no value" (None/NaN); _NO when not a number."""
    if v is None:
        return None
    if isinstance(v, (bool, np.bool_)):
        return _NO
    try:
        f = float(v)
    except (TypeError, ValueError):
        return _NO
    return f if math.isfinite(f) else (None if math.isnan(f) else _NO)


def _p_bool(v: Any) -> Any:
    b = _as_bool(v)
    return _NO if b is None else b


def _p_int_in(lo: int, hi: int) -> Callable[[Any], Any]:
    def parse(v: Any) -> Any:
        i = _as_int(v)
        return i if i is not None and lo <= i <= hi else _NO
    return parse


def _p_phase(v: Any) -> Any:
    if isinstance(v, str) and 0 < len(v) <= 32:
        return v
    i = _as_int(v)
    if i is not None and 0 <= i < len(_DESCENT_PHASES):
        return _DESCENT_PHASES[i]
    return _NO


_DESCENT_FIELDS: dict[str, Callable[[Any], Any]] = {
    "descent_phase": _p_phase,
    "llrf_active": _p_int_in(1, 2),
    "llrf_range_m": _p_optional_float,
    "llrf_valid": _p_bool,
    "slrf_valid_count": _p_int_in(0, 4),
    "tdd_alt_m": _p_optional_float,
    "tdd_vv_mps": _p_optional_float,
    "nav_alt_m": _p_optional_float,
    "nav_vh_mps": _p_optional_float,
    "nav_vv_mps": _p_optional_float,
    "nav_range_to_target_m": _p_optional_float,
    "t_go_s": _p_optional_float,
    "thrust_cmd_n": _p_optional_float,
    "prop_kg": _p_optional_float,
    "touchdown_detected": _p_bool,
    **{f"slrf{k}_range_m": _p_optional_float for k in range(1, 5)},
    **{f"slrf{k}_valid": _p_bool for k in range(1, 5)},
}
"""DESCENT telemetry parameters the view uses, with their parsers (others are ignored)."""


@functools.lru_cache(maxsize=4)
def _terrain_lods(terrain: Terrain, levels: tuple[LodLevel, ...]) -> tuple[_geo.TerrainMesh, ...]:
    return _geo.build_terrain_lods(terrain, levels)


class LanderView:
    """The viser 3D view of one vehicle, fed live from telemetry and the sim's truth.

    Example::

        view = LanderView(port=8080, vehicle="lander").start()
        print(view.url)                      # http://127.0.0.1:8080/ (or the port viser moved to)
        view.update_truth(sim.spacecraft.truth())          # ghost, plumes, track, orbit
        view.update_attitude((1, 0, 0, 0), rates_dps=(0, 0, 0.5), mode="NORMAL", obt_s=12.0)
        view.update_descent({"llrf_active": 1, "llrf_range_m": 1520.0, "llrf_valid": True})
        view.set_safe_spot(35.0, -12.0)
        view.set_camera("terminal")
        view.stop()

    Args:
        host: Interface to listen on. Loopback by default; anything else exposes the view to the
            network and is logged as a warning.
        port: Requested TCP port. If it is taken, viser silently takes the next free one; read
            :attr:`port` after :meth:`start`. 0 lets the OS pick.
        vehicle: Vehicle id, shown in the GUI title.
        terrain: Terrain to draw (its site is the landing site); default the sim's truth terrain
            ``default_terrain(terrain_seed)``.
        terrain_seed: Seed of the default terrain (``VehicleConfig.terrain_seed``).
        thrusters: RCT layout (``VehicleConfig.thrusters``); default ``lander_rct_layout()``.
            ``thr_on`` in the truth must have one entry per thruster.
        lods: Terrain levels of detail, coarse to fine (default :data:`DEFAULT_LODS`).
        track_points: Capacity of the flown track.
    """

    MAX_RATE_HZ: float = 20.0
    """Most scene pushes per second; browsers gain nothing from more and viser's buffer would
    grow."""

    def __init__(self, *, host: str = "127.0.0.1", port: int = 8080, vehicle: str = "lander",
                 terrain: Terrain | None = None, terrain_seed: int = 0,
                 thrusters: Sequence[ThrusterSpec] | None = None,
                 lods: Sequence[LodLevel] = DEFAULT_LODS, track_points: int = 4096) -> None:
        self._host = host
        self._requested_port = int(port)
        self._vehicle = vehicle
        self._terrain_arg = terrain
        self._terrain_seed = int(terrain_seed)
        self._thrusters = tuple(thrusters) if thrusters is not None else lander_rct_layout()
        self._lods = tuple(lods)
        self._geometry = _geo.LanderGeometry()

        self._lock = threading.Condition()
        self._state = ViewState()
        self._track = _geo.FlownTrack(max_points=track_points)
        self._track_source: str | None = None  # "truth" or "nav"
        self._track_pushed_version = -1
        self._epoch_ns: int | None = None
        self._site_elevation_m = (terrain.site.elevation_m if terrain is not None else None)
        self._dirty = False
        self._pending = False  # an accepted update is waiting for the pusher
        self._seq_accepted = 0  # bumped on every change
        self._seq_applied = 0  # seq of the state last pushed to the scene
        self._accepted = 0
        self._rejected = 0
        self._rejected_by_kind: dict[str, int] = {}
        self._coalesced = 0
        self._ignored_fields = 0
        self._pushes = 0
        self._stopping = False

        self._life_lock = threading.Lock()  # serialises start()/stop()
        self._server: Any = None  # viser.ViserServer once started
        self._scene: SceneGraph | None = None
        self._pusher: threading.Thread | None = None

    # --- lifecycle ---------------------------------------------------------------------------

    def start(self) -> LanderView:
        """Start the viser server, build the scene and start pushing updates.

        Builds the terrain meshes on first use (the default terrain takes ~1 s to generate,
        then it is cached for the process).

        Returns:
            self, so ``view = LanderView(...).start()`` works.

        Raises:
            RuntimeError: if the view is already running.
            OSError: if viser cannot bind any port from the requested one upwards.
        """
        import viser  # deferred: importing viser costs ~0.5 s and is not needed to build the object

        with self._life_lock:
            if self._server is not None:
                raise RuntimeError("LanderView is already running; call stop() before start().")
            if self._host not in _LOOPBACK_HOSTS:
                _log.warning(
                    "3D view listening on %s, not loopback: anyone who can reach this machine can "
                    "watch it. Use host='127.0.0.1' unless that is intended.", self._host)
            terrain = self.terrain
            lods = _terrain_lods(terrain, self._lods)
            server = viser.ViserServer(host=self._host, port=self._requested_port, label=None,
                                       verbose=False)
            actual = server.get_port()
            if os.environ.get("_VISER_PORT_OVERRIDE") is not None:
                _log.warning(
                    "_VISER_PORT_OVERRIDE is set, so viser ignored the requested port %d; the 3D "
                    "view is on http://127.0.0.1:%d/ (unset the variable to choose the port).",
                    self._requested_port, actual)
            elif self._requested_port != 0 and actual != self._requested_port:
                _log.warning(
                    "Port %d was already in use, so the 3D view is on port %d instead: open "
                    "http://127.0.0.1:%d/ (or pass --viser-port with a free port).",
                    self._requested_port, actual, actual)
            self._server = server
            try:
                self._scene = SceneGraph(
                    server, vehicle=self._vehicle, terrain=terrain, lods=lods,
                    thrusters=self._thrusters, geometry=self._geometry,
                    on_preset=self.set_camera, on_layer=self.set_layer)
            except Exception:
                self._server = self._scene = None
                server.stop()
                raise
            with self._lock:
                self._stopping = False
                self._track.dirty_from = 0  # a new scene needs every chunk
                self._track_pushed_version = -1
                self._touch_locked()  # show whatever arrived before start()
            self._pusher = threading.Thread(target=self._push_loop, name="view3d-pusher",
                                            daemon=True)
            self._pusher.start()
        return self

    def stop(self) -> None:
        """Stop pushing, stop the viser server and free its port. Safe to call twice."""
        with self._life_lock:
            with self._lock:
                self._stopping = True
                self._lock.notify_all()
            if self._pusher is not None:
                self._pusher.join(timeout=5.0)
                self._pusher = None
            if self._server is not None:
                self._server.stop()
                self._server = None
            self._scene = None

    def __enter__(self) -> LanderView:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- properties --------------------------------------------------------------------------

    @property
    def host(self) -> str:
        """Interface the server listens on (the one it actually bound once started)."""
        return self._server.get_host() if self._server is not None else self._host

    @property
    def port(self) -> int:
        """TCP port actually bound (after :meth:`start`), else the requested one."""
        return self._server.get_port() if self._server is not None else self._requested_port

    @property
    def url(self) -> str:
        """Address to open in a browser, e.g. ``http://127.0.0.1:8080/``."""
        host = self.host
        if host in ("", "::", "localhost") or ipaddress_is_unspecified(host):
            host = "127.0.0.1"  # the wildcard is not an address a browser can open
        elif ":" in host:
            host = f"[{host}]"
        return f"http://{host}:{self.port}/"

    @property
    def server(self) -> Any:
        """The underlying ``viser.ViserServer`` while running, else None (for extensions/tests)."""
        return self._server

    @property
    def terrain(self) -> Terrain:
        """The terrain drawn (its ``site`` is the landing site of the map coordinates)."""
        if self._terrain_arg is None:
            self._terrain_arg = default_terrain(self._terrain_seed)
            self._site_elevation_m = self._terrain_arg.site.elevation_m
        return self._terrain_arg

    @property
    def thrusters(self) -> tuple[ThrusterSpec, ...]:
        """RCT layout drawn (index i is ``thr_on[i]``)."""
        return self._thrusters

    @property
    def stats(self) -> ViewStats:
        """Snapshot of the input/output counters."""
        scene = self._scene
        with self._lock:
            return ViewStats(
                accepted=self._accepted, rejected=self._rejected, coalesced=self._coalesced,
                ignored_fields=self._ignored_fields, pushes=self._pushes,
                track_points=len(self._track),
                predicted_points=scene.predicted_points if scene is not None else 0,
                terrain_triangles=scene.terrain_triangles if scene is not None else 0,
                triangles=scene.triangles if scene is not None else 0)

    @property
    def rejected_by_kind(self) -> dict[str, int]:
        """Rejected updates per input kind ("attitude", "truth", "nav", "descent", ...)."""
        with self._lock:
            return dict(self._rejected_by_kind)

    @property
    def camera(self) -> CameraPose | None:
        """The camera preset last applied to the scene, resolved (None before the first push)."""
        scene = self._scene
        return scene.camera if scene is not None else None

    @property
    def preset(self) -> CameraPreset:
        """Current camera preset name."""
        with self._lock:
            return self._state.preset

    @property
    def sun_I(self) -> tuple[float, float, float] | None:
        """Latest unit Sun direction in frame I, or None. Assigning it calls :meth:`set_sun`."""
        with self._lock:
            s = self._state.sun_I
        return None if s is None else (float(s[0]), float(s[1]), float(s[2]))

    @sun_I.setter
    def sun_I(self, value: Sequence[float]) -> None:
        self.set_sun(value)

    @property
    def _gui(self) -> Any:
        """GUI handles (tests read the read-only widgets back)."""
        scene = self._scene
        return scene.gui if scene is not None else None

    def flown_track_M(self) -> npt.NDArray[np.float64]:
        """Copy of the flown track, (N, 3) positions in the Moon-fixed frame M, m, oldest first."""
        with self._lock:
            return self._track.points_M()

    # --- bookkeeping (lock held) -------------------------------------------------------------

    def _touch_locked(self) -> None:
        self._dirty = True
        self._seq_accepted += 1
        self._lock.notify_all()

    def _accept_locked(self, n_bad_fields: int = 0) -> int:
        self._accepted += 1
        if self._pending:
            self._coalesced += 1
        self._pending = True
        self._ignored_fields += n_bad_fields
        self._touch_locked()
        return self._ignored_fields

    def _reject(self, kind: str, message: str, *args: Any) -> None:
        with self._lock:
            self._rejected += 1
            self._state.rejected = self._rejected
            n = self._rejected_by_kind[kind] = self._rejected_by_kind.get(kind, 0) + 1
            self._touch_locked()  # refresh the "rejected" counter in the GUI
        if _is_count_to_report(n):
            _log.warning(message + " (%d %s update(s) ignored so far)", *args, n, kind)

    def _warn_fields(self, what: str, bad: list[str], count: int) -> None:
        if bad and _is_count_to_report(count):
            _log.warning(
                "3D view ignored malformed field(s) %s of %s (need finite numbers of the right "
                "length); the rest was still shown (%d fields ignored so far).",
                ", ".join(bad), what, count)

    # --- inputs (any thread) -----------------------------------------------------------------

    def update_attitude(self, q_BI_wxyz: Sequence[float], *,
                        rates_dps: Sequence[float] | None = None, mode: str | None = None,
                        obt_s: float | None = None,
                        sun_I: Sequence[float] | None = None) -> None:
        """Show a new telemetered attitude (and optionally rates, mode, onboard time, Sun).

        Cheap and thread-safe. A malformed quaternion drops the whole update, a malformed
        optional field drops only that field; both are counted (:attr:`stats`) and logged.

        Args:
            q_BI_wxyz: shape (4,), w first; orientation of body B in inertial I
                (``v_I = q ⊗ v_B ⊗ q*``). Must be finite and unit within 1e-3; it is
                renormalised.
            rates_dps: shape (3,), body rate omega_BI_B in body axes [deg/s].
            mode: GNC mode name as telemetered (shown as text).
            obt_s: onboard time [s] (Unix epoch); becomes the display time.
            sun_I: shape (3,), direction from the vehicle to the Sun in frame I (any length > 0).
        """
        q = _as_unit_quat(q_BI_wxyz)
        if q is None:
            raw = _as_finite_vector(q_BI_wxyz, 4)
            n = float(np.linalg.norm(raw)) if raw is not None else math.nan
            self._reject("attitude",
                         "3D view ignored an attitude update: q_BI=%r is not a finite unit "
                         "quaternion (w, x, y, z) (|q| = %.6g). Check the attitude estimate in "
                         "the GNC telemetry", q_BI_wxyz, n)
            return
        bad: list[str] = []
        rates = None
        if rates_dps is not None:
            rates = _as_finite_vector(rates_dps, 3)
            if rates is None:
                bad.append(f"rates_dps={rates_dps!r}")
        sun = None
        if sun_I is not None:
            sun = self._unit_sun(sun_I)
            if sun is None:
                bad.append(f"sun_I={sun_I!r}")
        obt = None
        if obt_s is not None:
            obt = _as_float(obt_s)
            if obt is None:
                bad.append(f"obt_s={obt_s!r}")
        with self._lock:
            st = self._state
            st.q_BI = q
            if rates is not None:
                st.rates_dps = rates
            if mode is not None:
                st.mode = str(mode)[:64]
            if obt is not None:
                st.obt_s = obt
                st.att_t_ns = st.clock_ns = int(round(obt * 1e9))
            if sun is not None:
                st.sun_I = sun
            count = self._accept_locked(len(bad))
        self._warn_fields("an attitude update", bad, count)

    def update_truth(self, truth: Mapping[str, Any]) -> None:
        """Show a truth sample from the sim (``Spacecraft.truth()`` / the ``truth`` message).

        Required: ``r_BM_I_m`` (3 finite, m, frame I), ``q_BI`` (4, unit within 1e-3, w first)
        and a time: ``obt_ns`` (onboard, Unix-epoch ns) or ``time_ns`` since the scenario start
        plus ``epoch_ns``. Optional, each ignored (and counted) when malformed:
        ``v_BM_I_mps`` (3), ``thr_on`` (one bool per thruster), ``me_thrust_n`` (>= 0 N),
        ``sun_I`` (3), ``altitude_terrain_m``, ``landed``, ``touchdown`` (dict or None),
        ``mode``. A sample older than the last one (a replay going back) trims the flown track.

        Args:
            truth: The truth dict; other keys are ignored.
        """
        if not isinstance(truth, Mapping):
            self._reject("truth", "3D view ignored a truth sample: %r is not a dict", truth)
            return
        r = _as_finite_vector(truth.get("r_BM_I_m"), 3)
        q = _as_unit_quat(truth.get("q_BI"))
        t = self._truth_time_ns(truth)
        if r is None or q is None or t is None or not np.linalg.norm(r) > 0.0:
            missing = [k for k, ok in (("r_BM_I_m [3 finite]", r is not None and
                                        np.linalg.norm(r) > 0.0),
                                       ("q_BI [4, unit]", q is not None),
                                       ("time_ns + epoch_ns or obt_ns", t is not None)) if not ok]
            self._reject("truth", "3D view ignored a truth sample: bad or missing %s. The sim's "
                         "truth dict needs r_BM_I_m, q_BI and a time", ", ".join(missing))
            return
        bad: list[str] = []
        v = self._opt_vector(truth, "v_BM_I_mps", 3, bad)
        thr = None
        if "thr_on" in truth:
            raw = truth["thr_on"]
            vals = ([_as_bool(x) for x in raw]
                    if isinstance(raw, (list, tuple, np.ndarray)) else None)
            if vals is None or len(vals) != len(self._thrusters) or None in vals:
                bad.append(f"thr_on (need {len(self._thrusters)} booleans)")
            else:
                thr = tuple(bool(x) for x in vals)
        me = None
        if "me_thrust_n" in truth:
            me = _as_float(truth["me_thrust_n"])
            if me is None or me < 0.0:
                bad.append(f"me_thrust_n={truth['me_thrust_n']!r}")
                me = None
        sun = None
        if truth.get("sun_I") is not None:
            sun = self._unit_sun(truth["sun_I"])
            if sun is None:
                bad.append("sun_I")
        alt = None
        if "altitude_terrain_m" in truth:
            raw = truth["altitude_terrain_m"]
            if raw is None or (isinstance(raw, float) and math.isnan(raw)):
                alt = math.nan  # the sim has no terrain
            else:
                alt = _as_float(raw)
                if alt is None:
                    bad.append("altitude_terrain_m")
        landed = _as_bool(truth.get("landed")) if "landed" in truth else None
        td_present = "touchdown" in truth
        td = truth.get("touchdown")
        if td is not None and not isinstance(td, Mapping):
            bad.append("touchdown")
            td_present, td = False, None
        mode = truth.get("mode")
        mode = str(mode)[:64] if isinstance(mode, str) else None
        # Moon-fixed position for the track (outside the lock: ~15 µs)
        r_M = np.asarray(moon_pa_from_i(t)) @ r
        height = alt if alt is not None and math.isfinite(alt) else (
            float(np.linalg.norm(r)) - R_MOON_M - (self._site_elevation_m or 0.0))
        with self._lock:
            st = self._state
            prev = st.truth
            st.truth = TruthSample(
                state=TimedState(t, r, v),
                q_BI=q,
                thr_on=thr if thr is not None else (prev.thr_on if prev else None),
                me_thrust_n=me if me is not None else (prev.me_thrust_n if prev else None),
                altitude_terrain_m=alt if alt is not None else (
                    prev.altitude_terrain_m if prev else None),
                landed=landed if landed is not None else (prev.landed if prev else None),
                mode=mode or (prev.mode if prev else None))
            if sun is not None:
                st.sun_I = sun
            if td_present:
                st.touchdown = dict(td) if td is not None else None
            st.clock_ns = t
            if self._track_source != "truth":
                self._track.clear()  # truth replaces a track drawn from onboard nav
                self._track_source = "truth"
            self._track.add(t, r_M, height)
            count = self._accept_locked(len(bad))
        self._warn_fields("a truth sample", bad, count)

    def update_nav(self, r_BM_I_m: Sequence[float], v_BM_I_mps: Sequence[float] | None = None,
                   *, obt_ns: int | None = None) -> None:
        """Show the onboard navigation state (ORBIT telemetry).

        Without truth the lander model stands at this position; with truth (a rehearsal) it
        stands at the true one and this position gets its own marker (:data:`NAV_NODE`).

        Args:
            r_BM_I_m: shape (3,), position wrt the Moon's centre, frame I, m.
            v_BM_I_mps: shape (3,), velocity, frame I, m/s (to carry the position to the
                display time and for the predicted orbit without truth).
            obt_ns: onboard time of the state, Unix-epoch ns.
        """
        r = _as_finite_vector(r_BM_I_m, 3)
        t = _as_int(obt_ns) if obt_ns is not None else None
        if r is None or not np.linalg.norm(r) > 0.0 or (obt_ns is not None and t is None):
            self._reject("nav", "3D view ignored a navigation state: r=%r (need 3 finite "
                         "numbers, not all zero), obt_ns=%r (need an integer)", r_BM_I_m, obt_ns)
            return
        bad: list[str] = []
        v = None
        if v_BM_I_mps is not None:
            v = _as_finite_vector(v_BM_I_mps, 3)
            if v is None:
                bad.append("v_BM_I_mps")
        r_M = np.asarray(moon_pa_from_i(t if t is not None else DEFAULT_EPOCH_NS)) @ r
        height = float(np.linalg.norm(r)) - R_MOON_M - (self._site_elevation_m or 0.0)
        with self._lock:
            st = self._state
            st.nav = TimedState(t, r, v)
            if t is not None:
                st.clock_ns = t
            if self._track_source in (None, "nav") and t is not None:
                self._track_source = "nav"  # a track from nav until truth arrives
                self._track.add(t, r_M, height)
            count = self._accept_locked(len(bad))
        self._warn_fields("a navigation state", bad, count)

    def update_descent(self, params: Mapping[str, Any], *, obt_ns: int | None = None) -> None:
        """Show DESCENT telemetry values (by parameter name, engineering values).

        Used: ``llrf_active`` (1|2), ``llrf_range_m`` (m; None/NaN: no range), ``llrf_valid``,
        ``slrf_valid_count`` (0-4), ``tdd_alt_m`` (m), ``descent_phase`` (name or number),
        the ``nav_*``, ``t_go_s``, ``thrust_cmd_n``, ``prop_kg`` numbers, and per-unit
        ``slrf{k}_range_m``/``slrf{k}_valid`` if a dictionary carries them. Other names are
        ignored; a malformed value of a used name is ignored and counted.

        Args:
            params: {parameter name: value}.
            obt_ns: onboard time of the packet, Unix-epoch ns (becomes the display time).
        """
        if not isinstance(params, Mapping):
            self._reject("descent", "3D view ignored descent telemetry %r: need a dict of "
                         "{parameter name: value}", params)
            return
        vals: dict[str, Any] = {}
        bad: list[str] = []
        for name, raw in params.items():
            parse = _DESCENT_FIELDS.get(name)
            if parse is None:
                continue
            val = parse(raw)
            if val is _NO:
                bad.append(f"{name}={raw!r}")
            else:
                vals[name] = val
        t = _as_int(obt_ns) if obt_ns is not None else None
        if obt_ns is not None and t is None:
            bad.append(f"obt_ns={obt_ns!r}")
        with self._lock:
            st = self._state
            st.descent = {**st.descent, **vals}
            if t is not None:
                st.clock_ns = t
            count = self._accept_locked(len(bad))
        self._warn_fields("descent telemetry", bad, count)

    def set_sun(self, sun_I: Sequence[float]) -> None:
        """Show the Sun direction alone.

        Args:
            sun_I: shape (3,), direction from the vehicle to the Sun in frame I (any length > 0).
                Malformed values are ignored, counted and logged.
        """
        sun = self._unit_sun(sun_I)
        with self._lock:
            if sun is None:
                self._ignored_fields += 1
                count = self._ignored_fields
            else:
                self._state.sun_I = sun
                self._touch_locked()
        if sun is None and _is_count_to_report(count):
            _log.warning("3D view ignored Sun direction %r: it must be 3 finite numbers, not all "
                         "zero (%d fields ignored so far).", sun_I, count)

    def set_link(self, aos: bool) -> None:
        """Show the link status in the GUI.

        Args:
            aos: True for acquisition of signal (telemetry flowing), False for loss of signal.
        """
        with self._lock:
            self._state.aos = bool(aos)
            self._touch_locked()

    def set_target(self, east_m: float, north_m: float) -> None:
        """Move the target marker (default: the site itself, (0, 0)).

        Args:
            east_m, north_m: Map coordinates from the site (≈ site ENU offsets), m.
        """
        en = self._marker_en(east_m, north_m, "target")
        if en is None:
            return
        with self._lock:
            self._state.target_en = en
            self._state.markers_version += 1
            self._accept_locked()

    def set_safe_spot(self, east_m: float | None, north_m: float | None = None) -> None:
        """Show the chosen safe spot (or clear it with ``None``).

        Args:
            east_m, north_m: Map coordinates from the site (≈ site ENU offsets), m.
        """
        en = None
        if east_m is not None:
            en = self._marker_en(east_m, north_m, "safe spot")
            if en is None:
                return
        with self._lock:
            self._state.safe_spot_en = en
            self._state.markers_version += 1
            self._accept_locked()

    def set_dispersion_ellipse(self, east_m: float | None, north_m: float = 0.0,
                               semi_major_m: float = 0.0, semi_minor_m: float = 0.0,
                               orientation_deg: float = 0.0) -> None:
        """Show the landing dispersion ellipse draped on the terrain (``None`` clears it).

        Args:
            east_m, north_m: Centre, map coordinates from the site, m.
            semi_major_m, semi_minor_m: Semi-axes, m (> 0, at most 100 km).
            orientation_deg: Azimuth of the major axis, deg from north through east.
        """
        if east_m is None:
            ell = None
        else:
            vals = [_as_float(x) for x in (east_m, north_m, semi_major_m, semi_minor_m,
                                           orientation_deg)]
            ok = (None not in vals and all(0.0 < vals[i] <= 100e3 for i in (2, 3))  # type: ignore
                  and math.hypot(vals[0], vals[1]) <= _MAX_MARKER_OFFSET_M)  # type: ignore
            if not ok:
                self._reject("ellipse", "3D view ignored dispersion ellipse %r: need a finite "
                             "centre, semi-axes in (0, 100 km] and a finite orientation",
                             (east_m, north_m, semi_major_m, semi_minor_m, orientation_deg))
                return
            ell = tuple(vals)  # type: ignore[assignment]
        with self._lock:
            self._state.ellipse = ell  # type: ignore[assignment]
            self._state.markers_version += 1
            self._accept_locked()

    def set_time(self, obt_ns: int) -> None:
        """Set the display clock (replay): the Moon's rotation and the vehicle states are shown
        at this onboard time and the flown track is trimmed to it.

        Args:
            obt_ns: Onboard time, Unix-epoch ns.
        """
        t = _as_int(obt_ns)
        if t is None or t < 0:
            self._reject("time", "3D view ignored replay time %r: need a non-negative integer "
                         "of onboard ns", obt_ns)
            return
        with self._lock:
            self._state.clock_ns = t
            self._track.trim(t)
            self._accept_locked()

    # --- replay hold -------------------------------------------------------------------------
    _live_held_until: float = 0.0

    def hold_live(self, seconds: float = 600.0) -> None:
        """Stop drawing live telemetry for ``seconds`` (a replay is showing archived states);
        every replay seek renews it, :meth:`release_live` ends it. The hold lapses by itself so
        a replay left open in a closed browser does not freeze the view.

        Args:
            seconds: Hold length, s of wall time.
        """
        self._live_held_until = time.monotonic() + float(seconds)

    def release_live(self) -> None:
        """Draw live telemetry again (the replay ended)."""
        self._live_held_until = 0.0

    @property
    def live_held(self) -> bool:
        """Live telemetry is not drawn (a replay holds the view)."""
        return time.monotonic() < self._live_held_until

    def set_camera(self, preset: str) -> None:
        """Apply a camera preset to every browser and as the initial camera of new ones.

        ``orbit``: the whole Moon and the orbit, world origin at the Moon's centre.
        ``descent``: behind and above the lander (30 m back, 12 m up), origin at the lander.
        ``terminal``: a close-up of the lander and the ground (16 m back, 7 m up).
        The near presets hide the Moon sphere (the site lies 2.4 km below it) and the I axes;
        ``orbit`` shows them. Details: :func:`groundops._view3d_geometry.camera_pose`.

        Args:
            preset: "orbit", "descent" or "terminal" (also "descent_follow",
                "terminal_closeup").

        Raises:
            ValueError: Unknown preset (the message lists the known ones).
        """
        name = _PRESET_ALIASES.get(str(preset).lower())
        if name is None:
            raise ValueError(f"unknown camera preset {preset!r}; use one of {CAMERA_PRESETS}")
        with self._lock:
            st = self._state
            st.preset = name
            st.camera_seq += 1
            st.layers = {**st.layers, "moon": name == "orbit", "axes": name == "orbit"}
            self._touch_locked()

    def set_layer(self, layer: str, visible: bool) -> None:
        """Show or hide a layer (one of :data:`LAYERS`; the GUI's "Layers" checkboxes).

        Raises:
            ValueError: Unknown layer.
        """
        if layer not in LAYERS:
            raise ValueError(f"unknown layer {layer!r}; use one of {LAYERS}")
        with self._lock:
            st = self._state
            if st.layers.get(layer) == bool(visible):
                return
            st.layers = {**st.layers, layer: bool(visible)}
            self._touch_locked()

    def flush(self, timeout_s: float = 2.0) -> bool:
        """Wait until everything accepted so far has been pushed to the scene.

        Args:
            timeout_s: longest wait [s].

        Returns:
            True if the scene is up to date, False on timeout or if the view is not running.
        """
        deadline = time.monotonic() + timeout_s
        with self._lock:
            if self._pusher is None:
                return False
            target = self._seq_accepted
            while self._seq_applied < target:
                remaining = deadline - time.monotonic()
                if remaining <= 0.0 or self._stopping or self._pusher is None:
                    return False
                self._lock.wait(remaining)
        server = self._server
        if server is not None:
            server.flush()  # and out of viser's windowed buffer to the browsers
        return True

    # --- validation helpers ------------------------------------------------------------------

    @staticmethod
    def _unit_sun(sun_I: Any) -> npt.NDArray[np.float64] | None:
        s = _as_finite_vector(sun_I, 3)
        if s is None:
            return None
        n = float(np.linalg.norm(s))
        return s / n if n > 0.0 else None

    @staticmethod
    def _opt_vector(d: Mapping[str, Any], key: str, size: int, bad: list[str]
                    ) -> npt.NDArray[np.float64] | None:
        if d.get(key) is None:
            return None
        v = _as_finite_vector(d[key], size)
        if v is None:
            bad.append(key)
        return v

    def _truth_time_ns(self, truth: Mapping[str, Any]) -> int | None:
        if truth.get("obt_ns") is not None:
            return _as_int(truth["obt_ns"])
        t = _as_int(truth.get("time_ns"))
        if t is None:
            return None
        epoch = _as_int(truth.get("epoch_ns")) if truth.get("epoch_ns") is not None else None
        if epoch is not None:
            self._epoch_ns = epoch
        else:
            epoch = self._epoch_ns if self._epoch_ns is not None else DEFAULT_EPOCH_NS
        return epoch + t

    def _marker_en(self, east_m: Any, north_m: Any, what: str) -> tuple[float, float] | None:
        e, n = _as_float(east_m), _as_float(north_m)
        if e is None or n is None or math.hypot(e, n) > _MAX_MARKER_OFFSET_M:
            self._reject(what.replace(" ", "_"), "3D view ignored %s (%r, %r): need finite map "
                         "coordinates (east, north) in metres within 1000 km of the site", what,
                         east_m, north_m)
            return None
        return (e, n)

    # --- pusher thread -----------------------------------------------------------------------

    def _push_loop(self) -> None:
        period = 1.0 / self.MAX_RATE_HZ
        next_slot = 0.0
        while True:
            with self._lock:
                while not self._stopping and not self._dirty:
                    self._lock.wait()
                # Throttle: new inputs during this wait only overwrite the state (latest wins).
                while not self._stopping and (delay := next_slot - time.monotonic()) > 0.0:
                    self._lock.wait(delay)
                if self._stopping:
                    return
                st = dataclasses.replace(self._state)
                track = None
                if self._track.version != self._track_pushed_version:
                    track = TrackUpdate(self._track.points_M(), self._track.dirty_from)
                    self._track.dirty_from = len(self._track)
                    self._track_pushed_version = self._track.version
                seq = self._seq_accepted
                self._dirty = False
                self._pending = False
            next_slot = time.monotonic() + period
            scene = self._scene
            try:
                if scene is not None:
                    scene.apply(st, track)
            except Exception:  # a scene glitch must never kill the live view
                _log.exception("3D view failed to update the scene; will retry on the next update")
                with self._lock:
                    self._track_pushed_version = -1  # resend the track next time
                    self._track.dirty_from = 0
            with self._lock:
                self._seq_applied = seq
                self._pushes += 1
                self._lock.notify_all()


_VIEW_PACKETS = frozenset({"GNC", "ORBIT", "DESCENT"})
"""The TM packets the 3D view draws from."""


def view_listener(view: LanderView) -> Callable[[dict[str, Any]], None]:
    """A ground-segment listener (``GroundSegment.add_listener``) that feeds ``view``.

    Handles ``{"type": "tm", "packet": "GNC" | "ORBIT" | "DESCENT", "params": {name: {"value":
    v}}, "obt_ns": t}`` (attitude, onboard navigation, descent sensors), ``{"type": "link",
    "status": "AOS" | "LOS"}`` and ``{"type": "truth", **truth}``; other messages are ignored.
    It never raises (it runs on the ingest thread): a malformed message is logged and counted
    by the view (``rejected_by_kind["message"]`` when the message itself is unusable).
    """

    def on_msg(msg: dict[str, Any]) -> None:
        if view.live_held:
            return      # a replay is showing the archive: live data would overwrite it
        try:
            kind = msg.get("type")
            if kind == "tm":
                packet, obt_ns = msg.get("packet"), msg.get("obt_ns")
                if packet not in _VIEW_PACKETS:
                    return      # most of the TM: nothing for the view, keep the ingest thread free
                params = msg.get("params") or {}
                values = {k: (v.get("value") if isinstance(v, Mapping) else v)
                          for k, v in params.items()}
                if packet == "GNC":
                    q = [values.get(k) for k in ("q_BI_w", "q_BI_x", "q_BI_y", "q_BI_z")]
                    if all(c is None for c in q):
                        return
                    rk = ("rate_x_dps", "rate_y_dps", "rate_z_dps")
                    rates = [values[k] for k in rk] if all(k in values for k in rk) else None
                    view.update_attitude(q, rates_dps=rates, mode=values.get("gnc_mode"),
                                         obt_s=obt_ns / 1e9 if obt_ns is not None else None)
                elif packet == "ORBIT":
                    r = [values.get(f"r_BM_I_{a}_m") for a in "xyz"]
                    v = [values.get(f"v_BM_I_{a}_mps") for a in "xyz"]
                    view.update_nav(r, None if None in v else v, obt_ns=obt_ns)
                elif packet == "DESCENT":
                    view.update_descent(values, obt_ns=obt_ns)
            elif kind == "link":
                view.set_link(msg.get("status") == "AOS")
            elif kind == "truth":
                view.update_truth({k: v for k, v in msg.items() if k != "type"})
        except Exception as exc:  # noqa: BLE001 - the ingest thread must never see our errors
            _log.debug("3D view listener failed on %r", msg, exc_info=True)
            view._reject("message", "3D view listener could not use a %r message (%s: %s); "
                         "expected the ground segment's live message format",
                         msg.get("type") if isinstance(msg, Mapping) else type(msg).__name__,
                         type(exc).__name__, exc)

    return on_msg


def ipaddress_is_unspecified(host: str) -> bool:
    """True for the all-interfaces address (IPv4 or IPv6 "unspecified")."""
    import ipaddress

    try:
        return ipaddress.ip_address(host).is_unspecified
    except ValueError:
        return False
