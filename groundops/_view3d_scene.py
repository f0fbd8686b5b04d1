"""Scene graph of the 3D view (private to :mod:`groundops.view3d`): builds the viser nodes and
GUI once, then applies state snapshots to them from the pusher thread.

Node names are listed in :mod:`groundops.view3d` (constants ``*_NODE``) and
``docs/view3d.md``. Everything here runs on one thread at a time (start() builds, the pusher
applies); GUI callbacks only call back into the view's thread-safe setters.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from onboard_sim.actuators import ThrusterSpec
from onboard_sim.environment import R_MOON_M, moon_pa_from_i
from onboard_sim.terrain import DEFAULT_EPOCH_NS, Terrain

from . import _view3d_geometry as geo
from ._view3d_geometry import F64, CameraPose, CameraPreset, LanderGeometry, TerrainMesh
from .orbits import kepler_propagate

_log = logging.getLogger("groundops.view3d")

INERTIAL_NODE = "/inertial"
AXES_NODE = "/inertial/axes"
MOON_NODE = "/inertial/moon"
MOON_SPHERE_NODE = "/inertial/moon/sphere"
FLOWN_TRACK_NODE = "/inertial/moon/track"
SITE_NODE = "/inertial/moon/site"
TERRAIN_NODE = "/inertial/moon/site/terrain"
TARGET_NODE = "/inertial/moon/site/target"
SAFE_SPOT_NODE = "/inertial/moon/site/safe_spot"
DISPERSION_NODE = "/inertial/moon/site/dispersion"
TOUCHDOWN_NODE = "/inertial/moon/site/touchdown"
SITE_LABEL_NODE = "/inertial/moon/site/label"
PREDICTED_NODE = "/inertial/predicted"
LANDER_NODE = "/inertial/lander"
LLRF_NODE = "/inertial/lander/llrf"
SLRF_NODE = "/inertial/lander/slrf"
GHOST_NODE = "/inertial/ghost"
PLUMES_NODE = "/inertial/ghost/plumes"
MAIN_PLUME_NODE = "/inertial/ghost/plumes/main"
SUN_NODE = "/inertial/sun"
NAV_NODE = "/inertial/nav"

TRACK_CHUNK_POINTS = 256
"""Points per flown-track node: only the newest chunk is re-sent as the track grows."""
PREDICT_EVERY_NS = 1_000_000_000
"""Recompute the predicted orbit when its source state is this much newer (onboard time)."""
PROPAGATE_MAX_S = 30.0
"""Vehicle states are carried to the display time by two-body motion up to this far; an older
state is drawn where it was (it is stale anyway)."""
ME_PLUME_MIN_N = 2.3
"""Main-engine thrust below which no plume is drawn (0.5 % of 460 N), N."""

LAYERS: tuple[str, ...] = ("moon", "axes", "terrain", "track", "predicted", "ghost", "beams",
                           "markers")
"""Layer names of the view (GUI checkboxes)."""
_LAYER_LABELS = {"moon": "Moon sphere (1737.4 km)", "axes": "Frame I axes",
                 "terrain": "Terrain (LOD meshes)", "track": "Flown track",
                 "predicted": "Predicted orbit", "ghost": "Truth ghost and plumes",
                 "beams": "Rangefinder beams", "markers": "Target, safe spot, ellipse"}

_BODY_COLOUR = (205, 170, 60)  # gold MLI foil
_PANEL_COLOUR = (30, 55, 130)
_METAL = (150, 150, 160)
_GHOST_COLOUR = (120, 220, 255)
_GHOST_OPACITY = 0.3
_PLUME_COLOUR = (255, 150, 40)
_LLRF_COLOUR = (255, 40, 40)
_SLRF_COLOUR = (40, 255, 120)


# --- state handed from the view to the scene ----------------------------------------------------


@dataclasses.dataclass(frozen=True)
class TimedState:
    """A vehicle position (and velocity) at an onboard time.

    Attributes:
        t_ns: Onboard time, Unix-epoch ns, or None if unknown.
        r_I: (3,) position wrt the Moon's centre, frame I, m.
        v_I: (3,) velocity, frame I, m/s, or None.
    """

    t_ns: int | None
    r_I: F64
    v_I: F64 | None


@dataclasses.dataclass(frozen=True)
class TruthSample:
    """Validated truth from the sim (the fields the view draws).

    Attributes:
        state: Position and velocity at the truth time.
        q_BI: (4,) unit attitude, w first.
        thr_on: Per-RCT "fired in the latest physics step", or None if never received.
        me_thrust_n: Main-engine thrust, N, or None.
        altitude_terrain_m: CoM above the terrain under it, m (NaN without terrain), or None.
        landed: Contact model says landed, or None.
        mode: GNC mode name from the sim, or None.
    """

    state: TimedState
    q_BI: F64
    thr_on: tuple[bool, ...] | None
    me_thrust_n: float | None
    altitude_terrain_m: float | None
    landed: bool | None
    mode: str | None


@dataclasses.dataclass
class ViewState:
    """Everything the view shows; the pusher applies a shallow copy (fields are replaced, never
    mutated in place, so a copy is a consistent snapshot)."""

    q_BI: F64 | None = None  # (4,) telemetered attitude, w first, unit
    rates_dps: F64 | None = None  # (3,) omega_BI_B [deg/s]
    mode: str | None = None
    obt_s: float | None = None  # onboard time of the attitude [s]
    att_t_ns: int | None = None
    sun_I: F64 | None = None  # (3,) unit Sun direction in I
    aos: bool | None = None
    nav: TimedState | None = None  # onboard navigation (ORBIT TM)
    truth: TruthSample | None = None
    touchdown: dict[str, Any] | None = None
    descent: dict[str, Any] = dataclasses.field(default_factory=dict)
    target_en: tuple[float, float] = (0.0, 0.0)
    safe_spot_en: tuple[float, float] | None = None
    ellipse: tuple[float, float, float, float, float] | None = None  # e, n, a, b, azimuth deg
    markers_version: int = 0
    clock_ns: int | None = None  # display time (latest time fed, or set_time)
    preset: CameraPreset = "descent"
    camera_seq: int = 0
    layers: dict[str, bool] = dataclasses.field(
        default_factory=lambda: {name: name not in ("moon", "axes") for name in LAYERS})
    rejected: int = 0


@dataclasses.dataclass(frozen=True)
class TrackUpdate:
    """Flown-track points (frame M) and the lowest index changed since the last update."""

    points_M: F64
    dirty_from: int


@dataclasses.dataclass
class GuiHandles:
    """GUI widgets the pusher writes (read-only numbers)."""

    mode: Any
    obt: Any
    rates: Any
    quat: Any
    link: Any
    rejected: Any
    clock: Any
    preset: Any
    position_source: Any
    phase: Any
    llrf: Any
    slrf: Any
    altitude: Any
    touchdown: Any
    site: Any
    layers: dict[str, Any]


def propagate(state: TimedState, t_ns: int | None) -> F64:
    """Position of ``state`` carried to ``t_ns`` by two-body motion (see PROPAGATE_MAX_S)."""
    if state.v_I is None or state.t_ns is None or t_ns is None or t_ns == state.t_ns:
        return state.r_I
    dt = (t_ns - state.t_ns) * 1e-9
    if abs(dt) > PROPAGATE_MAX_S:
        return state.r_I
    try:
        r, _ = kepler_propagate(state.r_I, state.v_I, dt)
    except (ValueError, ZeroDivisionError, OverflowError):
        r = state.r_I + state.v_I * dt
    return r if np.all(np.isfinite(r)) else state.r_I


def moon_omega_I(t_ns: int) -> F64:
    """Angular velocity of frame M wrt I, frame I, rad/s (from the rotation over 60 s)."""
    a = np.asarray(moon_pa_from_i(t_ns))
    b = np.asarray(moon_pa_from_i(t_ns + 60_000_000_000))
    # delta = B Aᵀ carries M over 60 s in M axes; its rotation vector φ gives ω_M = -φ/60 s
    q = geo.q_from_dcm(b @ a.T)
    w, v = q[0], q[1:]
    s = float(np.linalg.norm(v))
    phi = v * (2.0 * math.atan2(s, w) / s) if s > 0 else 2.0 * v
    return a.T @ (-phi / 60.0)


class SceneGraph:
    """The viser scene and GUI of one view.

    Args:
        server: Running ``viser.ViserServer``.
        vehicle: Vehicle id (GUI title).
        terrain: Terrain drawn and used to drape markers.
        lods: Terrain meshes (site ENU).
        thrusters: RCT layout (positions and force directions, body frame).
        geometry: Lander dimensions.
        on_preset: Called with a preset name when a preset button is clicked.
        on_layer: Called with (layer, visible) when a layer checkbox changes.
    """

    def __init__(self, server: Any, *, vehicle: str, terrain: Terrain,
                 lods: Sequence[TerrainMesh], thrusters: Sequence[ThrusterSpec],
                 geometry: LanderGeometry, on_preset: Callable[[str], None],
                 on_layer: Callable[[str, bool], None]) -> None:
        self.server = server
        self.terrain = terrain
        self.site = terrain.site
        self.g = geometry
        self.thrusters = tuple(thrusters)
        self.triangles = 0
        self.terrain_triangles = 0
        self.predicted_points = 0
        self._on_preset = on_preset
        self._on_layer = on_layer
        self._llrf_mounts = geo.llrf_mountings()
        self._slrf_mounts = geo.slrf_mountings()
        self._enu_to_M = geo.site_enu_to_M(self.site)
        self._q_site = geo.q_from_dcm(self._enu_to_M)
        self._r_site_M = np.asarray(self.site.r_M, dtype=np.float64)
        self._chunks: list[Any] = []
        self._markers_version = -1
        self._camera_key: tuple[int, bool] | None = None
        self._pose: CameraPose | None = None
        self._predict_key: tuple[str, int | None] | None = None
        self._cache: dict[str, Any] = {}
        self._touchdown_key: Any = None
        self._touchdown_shown = False
        self._rings: dict[str, tuple[float, Any]] = {}

        scene = server.scene
        scene.set_up_direction("+z")
        self.inertial = scene.add_frame(INERTIAL_NODE, show_axes=False)
        self._build_axes(scene)
        self.moon = scene.add_frame(MOON_NODE, show_axes=False)
        self._build_moon(scene)
        self.track_root = scene.add_frame(FLOWN_TRACK_NODE, show_axes=False)
        self.site_frame = scene.add_frame(SITE_NODE, show_axes=False, wxyz=self._q_site,
                                          position=self._r_site_M)
        self._build_terrain(scene, lods)
        self._build_markers(scene)
        self.predicted = scene.add_line_segments(
            PREDICTED_NODE, np.zeros((1, 2, 3), np.float32), (120, 200, 255),
            thickness=1.5, thickness_units="screen", visible=False)
        self.lander = scene.add_frame(LANDER_NODE, axes_length=geometry.body_axes_length_m,
                                      axes_radius=0.035)
        self._add_lander_model(scene, LANDER_NODE, opacity=None, ghost=False)
        self._build_beams(scene)
        self.ghost = scene.add_frame(GHOST_NODE, show_axes=False, visible=False)
        self._add_lander_model(scene, GHOST_NODE, opacity=_GHOST_OPACITY, ghost=True)
        self._build_plumes(scene)
        self.sun = self._build_sun(scene)
        self.lander_label = scene.add_label(f"{INERTIAL_NODE}/lander_label", vehicle,
                                            visible=False)
        self.nav_marker = scene.add_frame(NAV_NODE, show_axes=False, visible=False)
        scene.add_icosphere(f"{NAV_NODE}/dot", radius=0.4, color=(255, 0, 255),
                            subdivisions=2, opacity=0.8)
        self.triangles += 320
        scene.add_label(f"{NAV_NODE}/label", "onboard nav", position=(0.0, 0.0, 0.8))
        self.gui = self._build_gui(server, vehicle)
        server.on_client_connect(self._on_connect)

    # --- building ------------------------------------------------------------------------

    def _mesh(self, scene: Any, name: str, vertices: np.ndarray, faces: np.ndarray,
              **kw: Any) -> Any:
        self.triangles += int(len(faces))
        return scene.add_mesh_simple(name, vertices=vertices, faces=faces, **kw)

    def _build_axes(self, scene: Any) -> None:
        length = 1.5 * R_MOON_M
        self.axes = scene.add_frame(AXES_NODE, axes_length=length, axes_radius=0.01 * R_MOON_M,
                                    origin_radius=0.02 * R_MOON_M, visible=False)
        for axis, tip in (("X_I", (length, 0, 0)), ("Y_I", (0, length, 0)),
                          ("Z_I", (0, 0, length))):
            scene.add_label(f"{AXES_NODE}/labels/{axis}", axis, position=tip)

    def _build_moon(self, scene: Any) -> None:
        v, f = geo.uv_sphere_mesh(R_MOON_M)
        self.moon_sphere = self._mesh(scene, MOON_SPHERE_NODE, v, f, color=(125, 122, 118),
                                      flat_shading=False, visible=False)
        scene.add_line_segments(f"{MOON_SPHERE_NODE}/graticule",
                                geo.graticule_segments(R_MOON_M * 1.0005), (80, 80, 90),
                                thickness=1.0, thickness_units="screen")

    def _build_terrain(self, scene: Any, lods: Sequence[TerrainMesh]) -> None:
        self.terrain_root = scene.add_frame(TERRAIN_NODE, show_axes=False)
        for m in lods:
            self._mesh(scene, f"{TERRAIN_NODE}/{m.name}", m.vertices, m.faces,
                       color=(150, 146, 138), flat_shading=False, cast_shadow=False,
                       receive_shadow=False)
            self.terrain_triangles += m.triangles

    def _build_markers(self, scene: Any) -> None:
        self.target = scene.add_frame(TARGET_NODE, show_axes=False)
        self._marker(scene, TARGET_NODE, "target", (255, 60, 60), ring_m=5.0, pole_m=8.0)
        self.safe_spot = scene.add_frame(SAFE_SPOT_NODE, show_axes=False, visible=False)
        self._marker(scene, SAFE_SPOT_NODE, "safe spot", (60, 230, 90), ring_m=3.0, pole_m=6.0)
        self.touchdown = scene.add_frame(TOUCHDOWN_NODE, show_axes=False, visible=False)
        cross = np.array([[[-2, -2, 0.3], [2, 2, 0.3]], [[-2, 2, 0.3], [2, -2, 0.3]]],
                         np.float32)
        scene.add_line_segments(f"{TOUCHDOWN_NODE}/cross", cross, (80, 140, 255), thickness=3.0,
                                thickness_units="screen")
        self.touchdown_label = scene.add_label(f"{TOUCHDOWN_NODE}/label", "touchdown",
                                               position=(0.0, 0.0, 3.0))
        self.dispersion = scene.add_line_segments(
            DISPERSION_NODE, np.zeros((1, 2, 3), np.float32), (255, 220, 40), thickness=2.0,
            thickness_units="screen", visible=False)
        self.site_label = scene.add_label(SITE_LABEL_NODE, "landing site",
                                          position=(0.0, 0.0, 3000.0), visible=False)

    def _marker(self, scene: Any, node: str, text: str, colour: tuple[int, int, int],
                ring_m: float, pole_m: float) -> None:
        t = np.linspace(0.0, 2.0 * np.pi, 49)
        ring = np.stack([ring_m * np.cos(t), ring_m * np.sin(t), np.full_like(t, 0.3)], 1)
        self._rings[node] = (ring_m, scene.add_line_segments(
            f"{node}/ring", geo.polyline_segments(ring).astype(np.float32), colour,
            thickness=3.0, thickness_units="screen"))
        scene.add_cylinder(f"{node}/pole", radius=0.12, height=pole_m, color=colour,
                           radial_segments=8, position=(0.0, 0.0, 0.5 * pole_m))
        self.triangles += 4 * 8
        scene.add_label(f"{node}/label", text, position=(0.0, 0.0, pole_m + 0.5))

    def _add_lander_model(self, scene: Any, root: str, *, opacity: float | None,
                          ghost: bool) -> None:
        g = self.g
        body = _GHOST_COLOUR if ghost else _BODY_COLOUR
        panel = _GHOST_COLOUR if ghost else _PANEL_COLOUR
        metal = _GHOST_COLOUR if ghost else _METAL
        scene.add_box(f"{root}/body", color=body, dimensions=g.body_size_m,
                      position=g.body_centre_B_m, opacity=opacity)
        scene.add_box(f"{root}/solar_panel", color=panel, dimensions=g.panel_size_m,
                      position=g.panel_centre_B_m, opacity=opacity)
        self.triangles += 24
        z0, zt, ze = g.chamber_top_z_m, g.nozzle_throat_z_m, g.nozzle_exit_z_m
        scene.add_cylinder(f"{root}/engine/chamber", radius=g.chamber_radius_m, height=z0 - zt,
                           color=metal, radial_segments=16, position=(0, 0, 0.5 * (z0 + zt)),
                           opacity=opacity)
        v, f = geo.frustum_mesh(g.nozzle_throat_radius_m, g.nozzle_exit_radius_m, zt, ze)
        self._mesh(scene, f"{root}/engine/nozzle", v, f, color=metal, side="double",
                   opacity=opacity)
        self.triangles += 64
        for k, (top, pad) in enumerate(zip(g.leg_top_B_m, g.footpads_B_m), start=1):
            q, centre, length = geo.leg_pose(top, pad)
            scene.add_cylinder(f"{root}/legs/leg{k}", radius=g.leg_radius_m, height=length,
                               color=metal, radial_segments=8, wxyz=q, position=centre,
                               opacity=opacity)
            scene.add_cylinder(f"{root}/legs/pad{k}", radius=g.pad_radius_m,
                               height=g.pad_height_m, color=metal, radial_segments=16,
                               position=(pad[0], pad[1], pad[2] + 0.5 * g.pad_height_m),
                               opacity=opacity)
            self.triangles += 32 + 64
        v, f = geo.rct_nozzles_mesh(self.thrusters, g)
        self._mesh(scene, f"{root}/rct", v, f, color=(90, 90, 100) if not ghost else metal,
                   side="double", opacity=opacity)
        if not ghost:
            self.lander_labels = scene.add_frame(f"{root}/labels", show_axes=False)
            length = g.body_axes_length_m
            for axis, tip in (("X_B", (length, 0, 0)), ("Y_B", (0, length, 0)),
                              ("Z_B", (0, 0, length))):
                scene.add_label(f"{root}/labels/{axis}", axis, position=tip)

    def _build_beams(self, scene: Any) -> None:
        self.llrf_root = scene.add_frame(LLRF_NODE, show_axes=False)
        self.llrf = []
        for k, (p, _b) in enumerate(geo.llrf_mountings(), start=1):
            seg = np.array([[p, p]], np.float32)
            self.llrf.append(scene.add_line_segments(f"{LLRF_NODE}/LLRF{k}", seg, _LLRF_COLOUR,
                                                     thickness=2.5, thickness_units="screen",
                                                     visible=False))
        self.llrf_label = scene.add_label(f"{LLRF_NODE}/label", "", visible=False)
        self.slrf_root = scene.add_frame(SLRF_NODE, show_axes=False)
        self.slrf = []
        for k, (p, _b) in enumerate(geo.slrf_mountings(), start=1):
            seg = np.array([[p, p]], np.float32)
            self.slrf.append(scene.add_line_segments(f"{SLRF_NODE}/SLRF{k}", seg, _SLRF_COLOUR,
                                                     thickness=2.0, thickness_units="screen",
                                                     visible=False))
        self.slrf_label = scene.add_label(f"{SLRF_NODE}/label", "", visible=False)

    def _build_plumes(self, scene: Any) -> None:
        g = self.g
        scene.add_frame(PLUMES_NODE, show_axes=False)
        v, f = geo.frustum_mesh(0.02, g.rct_plume_radius_m, g.rct_nozzle_length_m,
                                g.rct_nozzle_length_m + g.rct_plume_length_m, 12)
        self.rct_plumes = []
        for spec in self.thrusters:
            exhaust = -np.asarray(spec.direction_B, dtype=np.float64)
            exhaust /= np.linalg.norm(exhaust)
            self.rct_plumes.append(self._mesh(
                scene, f"{PLUMES_NODE}/{spec.name}", v, f, color=_PLUME_COLOUR, opacity=0.6,
                side="double", wxyz=geo.q_rotating_z_to(exhaust), position=spec.position_B_m,
                visible=False, cast_shadow=False, receive_shadow=False))
        v, f = geo.frustum_mesh(g.nozzle_exit_radius_m, g.me_plume_radius_m, 0.0,
                                g.me_plume_length_m, 24)
        self.main_plume = self._mesh(
            scene, MAIN_PLUME_NODE, v, f, color=_PLUME_COLOUR, opacity=0.5, side="double",
            wxyz=(0.0, 1.0, 0.0, 0.0),  # half turn about X: local +Z along -Z_B (the exhaust)
            position=(0.0, 0.0, g.nozzle_exit_z_m), visible=False, cast_shadow=False,
            receive_shadow=False)

    def _build_sun(self, scene: Any) -> Any:
        g = self.g
        frame = scene.add_frame(SUN_NODE, show_axes=False, visible=False)
        scene.add_arrows(f"{SUN_NODE}/arrow",
                         points=np.array([[[g.sun_arrow_from_m, 0, 0], [g.sun_arrow_to_m, 0, 0]]]),
                         colors=(255, 200, 0), shaft_radius=0.04, head_radius=0.12,
                         head_length=0.35)
        scene.add_label(f"{SUN_NODE}/label", "Sun", position=(g.sun_arrow_to_m + 0.3, 0, 0))
        return frame

    def _build_gui(self, server: Any, vehicle: str) -> GuiHandles:
        gui = server.gui
        gui.configure_theme(dark_mode=True)  # space is black; a white sky reads as fog
        gui.set_panel_label(f"groundops 3D: {vehicle}")
        with gui.add_folder("Camera"):
            for preset, label in (("orbit", "Orbit"), ("descent", "Descent follow"),
                                  ("terminal", "Terminal close-up")):
                button = gui.add_button(label, hint=f"Camera preset '{preset}'")
                button.on_click(lambda _e, p=preset: self._on_preset(p))
            preset_text = gui.add_text("Preset", "descent", disabled=True)
            clock = gui.add_text("Display time (UTC)", "none yet", disabled=True,
                                 hint="Onboard time of the latest sample fed (or the replay "
                                      "clock)")
            source = gui.add_text("Lander position", "unknown", disabled=True)
        layers = {}
        with gui.add_folder("Layers", expand_by_default=False):
            for name in LAYERS:
                box = gui.add_checkbox(_LAYER_LABELS[name], name not in ("moon", "axes"))
                box.on_update(lambda e, n=name: self._on_layer(n, bool(e.target.value)))
                layers[name] = box
        with gui.add_folder("Attitude (telemetry)"):
            mode = gui.add_text("Mode", "unknown", disabled=True)
            obt = gui.add_number("Onboard time [s]", 0.0, step=0.001, disabled=True)
            rates = gui.add_vector3("Rates B/I [deg/s]", (0.0, 0.0, 0.0), step=0.001,
                                    disabled=True)
            quat = gui.add_text("q_BI (w x y z)", "none yet", disabled=True,
                                hint="Orientation of B in I, w first")
            link = gui.add_text("Link", "unknown", disabled=True)
            rejected = gui.add_number(
                "Rejected updates", 0, step=1, disabled=True,
                hint="Inputs ignored because they were malformed (NaN, wrong length, not a "
                     "unit quaternion); see the log")
        with gui.add_folder("Descent"):
            phase = gui.add_text("Phase", "none", disabled=True)
            llrf = gui.add_text("LLRF", "no data", disabled=True)
            slrf = gui.add_text("SLRF", "no data", disabled=True)
            altitude = gui.add_text("Truth altitude", "no truth", disabled=True,
                                    hint="CoM above the terrain under it (sim truth)")
            touchdown = gui.add_text("Touchdown", "not yet", disabled=True)
        with gui.add_folder("Landing site", expand_by_default=False):
            site = gui.add_text("Markers", "target at the site", disabled=True, multiline=True)
        return GuiHandles(mode=mode, obt=obt, rates=rates, quat=quat, link=link,
                          rejected=rejected, clock=clock, preset=preset_text,
                          position_source=source, phase=phase, llrf=llrf, slrf=slrf,
                          altitude=altitude, touchdown=touchdown, site=site, layers=layers)

    # --- camera --------------------------------------------------------------------------

    @property
    def camera(self) -> CameraPose | None:
        """The camera preset last applied, resolved."""
        return self._pose

    def _apply_camera(self, pose: CameraPose) -> None:
        cam = self.server.initial_camera
        cam.position = pose.position_m
        cam.look_at = pose.look_at_m
        cam.up = pose.up
        cam.near = pose.near_m
        cam.far = pose.far_m
        for client in list(self.server.get_clients().values()):
            self._move_client(client, pose)

    def _move_client(self, client: Any, pose: CameraPose) -> None:
        try:
            with client.atomic():
                c = client.camera
                c.max_orbit_distance = float("inf")  # the orbit view stands 6000 km off
                c.near = pose.near_m
                c.far = pose.far_m
                c.up_direction = pose.up
                c.position = pose.position_m
                c.look_at = pose.look_at_m
        except Exception as exc:  # a client that has not reported its camera yet
            _log.debug("could not move the camera of client %s: %s", client.client_id, exc)

    def _on_connect(self, client: Any) -> None:
        pose = self._pose
        if pose is not None:
            self._move_client(client, pose)

    # --- applying state (pusher thread) ----------------------------------------------------

    def _set(self, key: str, value: Any, setter: Callable[[Any], None]) -> None:
        """Call ``setter(value)`` only when ``value`` changed (saves messages)."""
        old = self._cache.get(key, _MISSING)
        if old is not _MISSING and _equal(old, value):
            return
        self._cache[key] = value
        setter(value)

    def apply(self, st: ViewState, track: TrackUpdate | None) -> None:
        """Push one state snapshot to the scene and GUI."""
        t_view = st.clock_ns
        t_moon = t_view if t_view is not None else DEFAULT_EPOCH_NS
        pa = np.asarray(moon_pa_from_i(t_moon))  # v_M = pa v_I
        r_IM = pa.T
        site_I = r_IM @ self._r_site_M
        north_I = r_IM @ np.asarray(self.site.north_M)
        layers = st.layers

        ghost_r = propagate(st.truth.state, t_view) if st.truth is not None else None
        nav_r = propagate(st.nav, t_view) if st.nav is not None else None
        # With truth (a rehearsal) the telemetered attitude is drawn at the true position, so
        # the measured beams meet the terrain where they really do; the onboard navigation
        # position gets its own marker and its error is shown. Without truth (flight), the
        # lander stands at the onboard navigation position.
        if st.truth is not None:
            lander_r, lander_v = ghost_r, st.truth.state.v_I
            source = "truth (sim)" if nav_r is None else (
                f"truth (sim); onboard nav off by {np.linalg.norm(nav_r - ghost_r):.1f} m")
        elif st.nav is not None:
            lander_r, lander_v, source = nav_r, st.nav.v_I, "onboard nav"
        else:
            lander_r, lander_v, source = None, None, "unknown: drawn at the site"
        q_lander = st.q_BI if st.q_BI is not None else (
            st.truth.q_BI if st.truth is not None else np.array([1.0, 0.0, 0.0, 0.0]))

        # Re-resolve the preset when asked, and once the lander's position becomes known (a
        # pose resolved around the site would leave the camera misaligned at the lander).
        camera_key = (st.camera_seq, lander_r is not None)
        if camera_key != self._camera_key:
            self._camera_key = camera_key
            self._pose = geo.camera_pose(st.preset, lander_r_I=lander_r, lander_v_I=lander_v,
                                         omega_moon_I=moon_omega_I(t_moon), site_r_I=site_I,
                                         north_I=north_I)
            self._apply_camera(self._pose)
        if st.preset == "orbit":
            origin = np.zeros(3)
        else:
            origin = lander_r if lander_r is not None else site_I
        shown_r = lander_r if lander_r is not None else site_I

        g = self.gui
        with self.server.atomic():  # everything of one snapshot changes together
            self.inertial.position = -origin
            self.moon.wxyz = geo.q_from_dcm(r_IM)
            self.lander.position = shown_r
            self.lander.wxyz = q_lander
            self._apply_layers(st)
            self._apply_ghost(st, ghost_r, layers)
            self._apply_beams(st, q_lander, lander_r, layers["beams"])
            self.lander_label.position = shown_r
            self.nav_marker.visible = nav_r is not None and st.truth is not None
            if nav_r is not None:
                self.nav_marker.position = nav_r
            if st.sun_I is not None:
                self.sun.position = shown_r
                self.sun.wxyz = geo.q_rotating_x_to(st.sun_I)
            self.sun.visible = st.sun_I is not None and st.preset != "orbit"
            if st.markers_version != self._markers_version:
                self._markers_version = st.markers_version
                self._apply_markers(st)
            self._apply_touchdown(st)
            self.touchdown.visible = (layers["markers"] and self._touchdown_shown
                                      and st.preset != "orbit")
            if track is not None:
                self._apply_track(track)
            self._apply_predicted(st)
            # GUI
            if st.q_BI is not None:
                g.quat.value = "{:+.4f} {:+.4f} {:+.4f} {:+.4f}".format(*st.q_BI)
            if st.rates_dps is not None:
                g.rates.value = tuple(float(r) for r in st.rates_dps)
            if st.mode is not None:
                g.mode.value = st.mode
            if st.obt_s is not None:
                g.obt.value = st.obt_s
            if st.aos is not None:
                g.link.value = "AOS" if st.aos else "LOS (no telemetry)"
            g.rejected.value = st.rejected
            g.preset.value = st.preset
            g.position_source.value = source
            if t_view is not None:
                g.clock.value = _utc(t_view)
            self._apply_descent_gui(st)

    def _apply_layers(self, st: ViewState) -> None:
        lay = st.layers
        # Labels are drawn at screen size: seen from 6000 km every metre-scale label would pile
        # up on one pixel, so the orbit preset shows only "landing site" and the vehicle.
        near = st.preset != "orbit"
        self.moon_sphere.visible = lay["moon"]
        self.site_label.visible = not near and lay["markers"]
        self.lander_label.visible = not near
        self.lander_labels.visible = near
        self.axes.visible = lay["axes"]
        self.terrain_root.visible = lay["terrain"]
        self.track_root.visible = lay["track"]
        self.target.visible = near and lay["markers"]
        self.safe_spot.visible = near and lay["markers"] and st.safe_spot_en is not None
        self.dispersion.visible = near and lay["markers"] and st.ellipse is not None
        self.llrf_root.visible = near and lay["beams"]
        self.slrf_root.visible = near and lay["beams"]
        for name, box in self.gui.layers.items():
            if box.value != lay[name]:
                box.value = lay[name]

    def _apply_ghost(self, st: ViewState, ghost_r: F64 | None, layers: dict[str, bool]) -> None:
        tr = st.truth
        if tr is None or ghost_r is None:
            self.ghost.visible = False
            return
        self.ghost.visible = layers["ghost"]
        self.ghost.position = ghost_r
        self.ghost.wxyz = tr.q_BI
        on = tr.thr_on or ()
        for i, plume in enumerate(self.rct_plumes):
            plume.visible = bool(i < len(on) and on[i])
        f = (tr.me_thrust_n or 0.0) / self.g.me_nominal_thrust_n
        burning = tr.me_thrust_n is not None and tr.me_thrust_n >= ME_PLUME_MIN_N
        self.main_plume.visible = burning
        if burning:
            self._set("me_scale", round(f, 4), lambda s: setattr(self.main_plume, "scale", s))

    def _apply_beams(self, st: ViewState, q_lander: F64, lander_r: F64 | None,
                     shown: bool) -> None:
        d = st.descent
        active = d.get("llrf_active") if d.get("llrf_active") in (1, 2) else 1
        rng = d.get("llrf_range_m")
        valid = bool(d.get("llrf_valid")) and rng is not None and math.isfinite(rng)
        for k, ((p, b), beam) in enumerate(zip(self._llrf_mounts, self.llrf), start=1):
            on = valid and k == active
            if on:
                self._set(f"llrf{k}", float(rng), lambda r, h=beam, p=p, b=b: setattr(
                    h, "points", np.array([[p, p + r * b]], np.float32)))
            beam.visible = on
        self.llrf_label.visible = valid
        if valid:
            p, b = self._llrf_mounts[active - 1]
            self.llrf_label.position = p + float(rng) * b
            self._set("llrf_text", f"LLRF{active} {rng:.1f} m",
                      lambda s: setattr(self.llrf_label, "text", s))
        # SLRF: per-unit ranges when telemetered, else the estimate from the TDD altitude
        ranges = slrf_ranges(d, q_lander, lander_r, self.g.slrf_height_above_pads_m)
        any_on = False
        for k, ((p, b), beam, r) in enumerate(zip(self._slrf_mounts, self.slrf, ranges),
                                              start=1):
            on = r is not None
            any_on |= on
            if on:
                self._set(f"slrf{k}", round(float(r), 4), lambda r, h=beam, p=p, b=b: setattr(
                    h, "points", np.array([[p, p + r * b]], np.float32)))
            beam.visible = on
        self.slrf_label.visible = any_on
        if any_on:
            r0 = next(r for r in ranges if r is not None)
            self.slrf_label.position = self._slrf_mounts[0][0] + np.array([0, 0, -r0])
            count = d.get("slrf_valid_count")
            self._set("slrf_text", f"SLRF {count}/4 valid, {r0:.2f} m",
                      lambda s: setattr(self.slrf_label, "text", s))

    def _apply_markers(self, st: ViewState) -> None:
        terr = self.terrain

        def place(node: str, frame: Any, e: float, n: float) -> None:
            centre = geo.enu_from_map(self.site, e, n, terr.height_m(e, n))
            frame.position = centre
            radius, ring = self._rings[node]  # draped: a flat ring would dive into the relief
            pts = geo.ring_points_enu(terr, e, n, radius, radius, 0.0, lift_m=0.3, n=48)
            ring.points = geo.polyline_segments(pts - centre).astype(np.float32)

        place(TARGET_NODE, self.target, *st.target_en)
        lines = [f"target: E {st.target_en[0]:.1f} m, N {st.target_en[1]:.1f} m"]
        if st.safe_spot_en is not None:
            place(SAFE_SPOT_NODE, self.safe_spot, *st.safe_spot_en)
            lines.append(f"safe spot: E {st.safe_spot_en[0]:.1f} m, "
                         f"N {st.safe_spot_en[1]:.1f} m")
        if st.ellipse is not None:
            e, n, a, b, az = st.ellipse
            pts = geo.ring_points_enu(terr, e, n, a, b, az, lift_m=0.5, n=128)
            self.dispersion.points = geo.polyline_segments(pts).astype(np.float32)
            lines.append(f"dispersion: {a:.1f} × {b:.1f} m at {az:.1f}° about "
                         f"E {e:.1f}, N {n:.1f}")
        self.gui.site.value = "\n".join(lines)

    def _apply_touchdown(self, st: ViewState) -> None:
        td = st.touchdown
        key = None if td is None else (td.get("east_m"), td.get("north_m"))
        if key == self._touchdown_key:
            return
        self._touchdown_key = key
        self._touchdown_shown = False
        if td is None:
            self.gui.touchdown.value = "not yet"
            return
        try:
            e, n = float(td["east_m"]), float(td["north_m"])
        except (KeyError, TypeError, ValueError):
            return
        if not (math.isfinite(e) and math.isfinite(n)):
            return
        self.touchdown.position = geo.enu_from_map(self.site, e, n, self.terrain.height_m(e, n))
        self._touchdown_shown = True
        miss = math.hypot(e, n)
        self.touchdown_label.text = f"touchdown ({miss:.1f} m from the site)"
        parts = [f"miss {miss:.1f} m"]
        for key_, fmt in (("v_vertical_mps", "v_v {:.2f} m/s"), ("v_lateral_mps",
                                                                 "v_h {:.2f} m/s"),
                          ("tilt_deg", "tilt {:.1f}°")):
            v = td.get(key_)
            if isinstance(v, (int, float)) and math.isfinite(v):
                parts.append(fmt.format(v))
        if "stable" in td:
            parts.append("stable" if td["stable"] else "UNSTABLE")
        self.gui.touchdown.value = ", ".join(parts)

    def _apply_track(self, track: TrackUpdate) -> None:
        pts = track.points_M
        n = len(pts)
        k = TRACK_CHUNK_POINTS
        n_chunks = 0 if n < 2 else -(-(n - 1) // k)
        first = max(0, (track.dirty_from - 1) // k)
        scene = self.server.scene
        for c in range(first, n_chunks):
            seg = pts[c * k: min((c + 1) * k, n - 1) + 1]
            anchor = seg[0]
            rel = geo.polyline_segments(seg - anchor).astype(np.float32)
            if c < len(self._chunks):
                h = self._chunks[c]
                h.points = rel
                h.position = anchor
            else:
                self._chunks.append(scene.add_line_segments(
                    f"{FLOWN_TRACK_NODE}/c{c:03d}", rel, (255, 255, 255), thickness=2.0,
                    thickness_units="screen", position=anchor))
        while len(self._chunks) > n_chunks:
            self._chunks.pop().remove()

    def _apply_predicted(self, st: ViewState) -> None:
        src: TimedState | None
        kind = "truth" if st.truth is not None else "nav"
        src = st.truth.state if st.truth is not None else st.nav
        if src is None or src.v_I is None:
            if self.predicted_points:
                self.predicted.visible = False
                self.predicted_points = 0
            return
        key = self._predict_key
        if (key is not None and key[0] == kind and key[1] is not None and src.t_ns is not None
                and 0 <= src.t_ns - key[1] < PREDICT_EVERY_NS):
            self.predicted.visible = st.layers["predicted"] and self.predicted_points > 0
            return
        self._predict_key = (kind, src.t_ns)
        pts = geo.predicted_orbit_I(src.r_I, src.v_I, r_stop_m=R_MOON_M + self.site.elevation_m)
        if pts is None:
            self.predicted.visible = False
            self.predicted_points = 0
            return
        anchor = pts[0]
        self.predicted.points = geo.polyline_segments(pts - anchor).astype(np.float32)
        self.predicted.position = anchor
        self.predicted.visible = st.layers["predicted"]
        self.predicted_points = len(pts)

    def _apply_descent_gui(self, st: ViewState) -> None:
        g, d = self.gui, st.descent
        if "descent_phase" in d:
            g.phase.value = str(d["descent_phase"])
        if d:
            rng = d.get("llrf_range_m")
            active = d.get("llrf_active", 1)
            if d.get("llrf_valid") and rng is not None and math.isfinite(rng):
                g.llrf.value = f"LLRF{active}: {rng:.1f} m"
            else:
                g.llrf.value = f"LLRF{active}: no valid range"
            tdd = d.get("tdd_alt_m")
            tdd_s = f"{tdd:.2f} m" if tdd is not None and math.isfinite(tdd) else "n/a"
            g.slrf.value = f"{d.get('slrf_valid_count', 0)}/4 valid, TDD pad clearance {tdd_s}"
        if st.truth is not None:
            alt = st.truth.altitude_terrain_m
            g.altitude.value = (f"{alt:.2f} m" if alt is not None and math.isfinite(alt)
                                else "no terrain in the sim")


def slrf_ranges(descent: dict[str, Any], q_BI: F64, r_I: F64 | None,
                height_above_pads_m: float) -> list[float | None]:
    """Beam lengths of SLRF 1..4, m (None: no beam).

    Per-unit ``slrf{k}_range_m`` (with ``slrf{k}_valid``) are used when the telemetry carries
    them. The DESCENT packet of this dictionary does not: it has ``slrf_valid_count`` and
    ``tdd_alt_m`` (footpad clearance above the SLRF ground plane), so every beam is drawn with
    the range a level plane at that clearance gives, ``(tdd_alt_m + 0.70 m) / cos θ`` with θ
    the angle between -Z_B and the local down (0 without a position), when at least one unit
    is valid and θ < 78°.
    """
    per_unit = [descent.get(f"slrf{k}_range_m") for k in range(1, 5)]
    if any(r is not None for r in per_unit):
        out: list[float | None] = []
        for k, r in enumerate(per_unit, start=1):
            ok = descent.get(f"slrf{k}_valid", True) and r is not None and math.isfinite(r)
            out.append(float(r) if ok else None)
        return out
    count = descent.get("slrf_valid_count") or 0
    tdd = descent.get("tdd_alt_m")
    if count <= 0 or tdd is None or not math.isfinite(tdd):
        return [None] * 4
    cos_t = 1.0
    if r_I is not None:
        down_I = -r_I / np.linalg.norm(r_I)
        boresight_I = geo.dcm_from_q(q_BI) @ np.array([0.0, 0.0, -1.0])
        cos_t = float(boresight_I @ down_I)
    if cos_t < 0.2:
        return [None] * 4
    r = max(0.0, tdd + height_above_pads_m) / cos_t
    return [r] * 4


_MISSING = object()


def _equal(a: Any, b: Any) -> bool:
    try:
        return bool(np.array_equal(a, b)) if isinstance(a, np.ndarray) else a == b
    except (TypeError, ValueError):
        return False


def _utc(t_ns: int) -> str:
    import datetime

    try:
        dt = datetime.datetime.fromtimestamp(t_ns / 1e9, tz=datetime.timezone.utc)
    except (OverflowError, OSError, ValueError):
        return f"{t_ns} ns"
    return dt.strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"
