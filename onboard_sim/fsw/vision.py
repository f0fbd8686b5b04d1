"""PCOC image processing of the descent cameras (LDS): lateral velocity, safe-spot
identification and tracking, camera fault handling, thumbnails.

Paper ("Terminal Descent phase"): "the terrain relative lateral velocity of the vehicle is
computed by the scale and rotation invariant ... (SURF) algorithm applied to matched feature
pairs from LDS images ... Safe Spot identification uses images acquired from the LDS to
determine, in real-time, a safe landing spot (up to a 20m divert) free of hazards like boulders
and craters. Morphological image gradients and local variance-based techniques are used in a
spiral search strategy to identify the closest available hazard free region ... The position and
velocity of the vehicle relative to the identified safe spot is continuously provided by
combining SURF with a tracking algorithm." The LDS are wired to the PCOC card, a faster
processor apart from the OBC.

Task and timing (:class:`VisionPipeline`): the OBC hands the PCOC, at each 10 Hz cycle, the
sensor sample (``SensorFrame.lds_frames``) with its own navigation data for that instant
(:class:`FrameGeometry`: camera-to-TRN rotation from the attitude estimate, camera lever arm,
CoM height above the TRN plane from the SLRF Kalman filter, the plane's normal) and the IMU's
horizontal Δv of the cycle. The PCOC takes a frame every ``terminal_period_s`` (200 ms) in
Terminal Descent and every ``cruise_period_s`` (5 s) before (thumbnails only); a result is
usable ``latency_s`` (150 ms; SSI ``ssi_latency_s``) after the exposure, at the next OBC cycle.
The results are what ``SensorFrame.lds`` carries in the measurement-model configuration
(:class:`LdsSolution`, same fields as :class:`onboard_sim.vehicle.LdsReading`).

Lateral velocity (:meth:`VisionPipeline._velocity`):

1. ORB features (oriented FAST + rotated BRIEF: rotation invariant, 4-level scale pyramid;
   patent-free, where SURF is not) in the new frame B; matched by Hamming distance (ratio test
   0.8) to a keyframe A taken 0.4-1.0 s earlier (a longer baseline divides the pixel error).
2. Each matched pixel is back-projected with the attitude of its frame and intersected with the
   TRN plane at the frame's SLRF height: ground points relative to the CoM, r_A and r_B; a
   static point gives the CoM displacement ``r_A − r_B`` per match. RANSAC over one-match
   translation hypotheses (inlier radius 2.5 ground pixels) rejects the outliers.
3. Refinement: A is warped into B's view by the plane homography of that displacement
   (``H = K R_Bᵀ (I + Δ nᵀ / h_A) R_A K⁻¹``), the inliers are tracked into B by pyramidal
   Lucas-Kanade (sub-pixel, no scale or rotation left), and the displacement is the mean over
   the matches within 2 ground pixels of the median.
4. The mean velocity over [t_A, t_B] is turned into the velocity at t_B with the IMU:
   ``v(t_B) = (Δc + Σ Δv_k (t_k − t_A)) / (t_B − t_A)`` (Δv_k the horizontal Δv of each cycle),
   and carried to the delivery time by the later Δv. The result does not depend on the
   navigation velocity (which the OBC corrects with it).

Valid: ≥ ``min_inliers`` inliers and an inlier fraction ≥ 0.3, the SLRF plane acquired,
altitude within ``min_altitude_m``..``max_altitude_m`` (the 5 cm terrain is magnified below
~5 m and features thin out).

Safe spot identification (:meth:`VisionPipeline._ssi`, once, on request from guidance after
the lateral-velocity kill, below ``ssi_altitude_m``), on the image smoothed to ~1/4 footprint:

* shadow and photometric slope: pixels darker than ``r_dark`` or brighter than ``r_bright``
  times the image median, where r is the lunar-Lambert brightness ratio of a surface tilted by
  ``slope_test_deg`` (9°, a margin below the lander's 12° limit) away from / towards the Sun
  at the current solar elevation (from the onboard ephemeris) — the lander's slope limit seen
  by the camera; a slope across the Sun's azimuth is not seen;
* morphological gradient (dilate − erode over ~0.2 m) above ``grad_thr`` × median: boulder
  and rim edges;
* local standard deviation over ~1 m above ``var_thr`` × median: rough patches;
* the union is dilated by the lander footprint radius plus ``spot_margin_m`` (the landing
  precision); spots closer than 1 footprint to the image edge are excluded;
* spiral search: candidates on a 0.5 m ground grid around the point under the CoM, visited in
  order of distance (a Euclidean spiral), to ``search_radius_m`` (20 m); the first whose
  pixel is safe is the spot.

Tracking: the spot is kept as a ground point relative to the CoM; each frame predicts it with
the velocity solution, then refines it by normalised cross-correlation of the SSI template
(rotated and scaled to the new view from the attitude and the heights) within ±12 px, the
peak to sub-pixel by a parabola; the template is re-taken only when the view has grown 1.4×
(a template re-taken every frame drifts). The output is the (east, north) vector from the
CoM's sub-point to the spot.

Cameras: LDS 1 is used first; when the active camera delivers no frame for
``switch_after_frames`` frame periods, the PCOC switches to the other (event
LDS_CAMERA_SWITCH) and restarts the keyframes (the other mounting). The spot and its template
are kept (a ground point), so tracking continues after one frame.

Telemetry (:meth:`VisionPipeline.telemetry`): the LDS packet (velocity solution, inliers,
camera, spot, processing time) and the LDS_THUMB packet: a 32 × 32 8-bit thumbnail of the
latest frame, the 32 × 32 hazard map of the SSI frame (1 bit per cell, row-major, MSB first)
and the spot's cell.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

try:
    import cv2
except ImportError as exc:  # pragma: no cover
    raise ImportError("the LDS image processing needs OpenCV: pip install "
                      "opencv-python-headless") from exc

from ..cameras import R_B_FROM_C, CameraIntrinsics

FOOTPRINT_RADIUS_M = 1.5
"""Lander footprint radius, m (as :data:`onboard_sim.terrain.FOOTPRINT_RADIUS_M`)."""
THUMB_SIZE = 32
"""Thumbnail and hazard-map side, cells."""


@dataclass(frozen=True)
class VisionConfig:
    """Tunables of the PCOC image processing (module docstring).

    Attributes:
        intrinsics: Camera intrinsics (FSW knowledge).
        camera_positions_B_m: (x, y, z) of LDS 1 and 2, structural frame, m.
        terminal_period_s, cruise_period_s: Frame period in Terminal Descent / before, s.
        cruise_render_px: Frames taken for thumbnails only are asked at this size.
        latency_s: Velocity solution ready this long after the exposure, s.
        ssi_latency_s: Safe-spot solution ready this long after its frame, s.
        min_altitude_m, max_altitude_m: Velocity solutions only between these camera
            heights, m.
        orb_features: ORB features per frame.
        ratio_test: Lowe ratio of the descriptor matching.
        baseline_s: (min, max) keyframe age for the velocity pair, s.
        min_inliers: Fewest RANSAC inliers for a valid solution.
        ransac_iterations: RANSAC hypotheses.
        inlier_px: RANSAC inlier radius, ground pixels.
        lk_window_px: Lucas-Kanade window, px.
        lk_max_points: Most inliers refined by Lucas-Kanade (evenly thinned).
        ssi_altitude_m: SSI runs at or below this camera height, m.
        search_radius_m: Spiral search radius, m (paper: 20 m divert).
        search_step_m: Spiral search grid, m.
        spot_margin_m: Clearance kept around the footprint (landing precision), m.
        slope_test_deg: Tilt towards / away from the Sun the photometric slope test flags,
            deg: 9°, below the lander's 12° limit, so a 12-16° slope is still flagged when its
            uphill direction is within 41-56° of the Sun's azimuth (a slope across it
            changes the brightness to second order only).
        slope_dilate_m: Extra widening of the photometric slope hazards, m (slopes across
            the Sun's azimuth are invisible to the test).
        grad_thr, var_thr: Morphological-gradient and local-deviation thresholds, robust
            standard deviations (1.4826 MAD) above the frame's median.
        switch_after_frames: Missing frames before switching cameras.
        thumb_period_s: Thumbnail refresh period, s.
        track_search_px: Tracking search half-width, px.
        track_refresh_scale: The spot's template is re-taken when the view has grown by this
            since it was taken (else the SSI frame's template, scaled and rotated).
    """

    intrinsics: CameraIntrinsics = CameraIntrinsics()
    camera_positions_B_m: tuple[tuple[float, float, float], ...] = (
        (0.35, -0.70, -0.60), (-0.35, -0.70, -0.60))
    terminal_period_s: float = 0.2
    cruise_period_s: float = 5.0
    cruise_render_px: int = 128
    latency_s: float = 0.15
    ssi_latency_s: float = 0.5
    min_altitude_m: float = 3.0
    max_altitude_m: float = 150.0
    orb_features: int = 500
    ratio_test: float = 0.8
    baseline_s: tuple[float, float] = (0.4, 1.0)
    min_inliers: int = 12
    ransac_iterations: int = 60
    inlier_px: float = 2.5
    lk_window_px: int = 15
    lk_max_points: int = 200
    ssi_altitude_m: float = 80.0
    search_radius_m: float = 20.0
    search_step_m: float = 0.5
    spot_margin_m: float = 1.5
    slope_test_deg: float = 9.0
    slope_dilate_m: float = 0.0
    grad_thr: float = 6.0
    var_thr: float = 6.0
    switch_after_frames: int = 3
    thumb_period_s: float = 2.0
    track_search_px: int = 12
    track_refresh_scale: float = 1.4


@dataclass(frozen=True)
class FrameGeometry:
    """The OBC's navigation data for one exposure (TRN frame T: the Turn frame's ENU axes).

    Attributes:
        R_TB: (3, 3) body-to-T rotation from the attitude estimate (columns: body axes in T).
        cm_B_m: (3,) CoM estimate, structural frame, m.
        h_cm_m: CoM height above the TRN plane along its normal, m (SLRF Kalman filter).
        normal_T: (3,) unit normal of the TRN plane, T frame.
        altitude_valid: The SLRF plane is acquired (the height is measured).
        sun_elevation_deg: Sun elevation above the local horizontal, deg (onboard ephemeris).
    """

    R_TB: np.ndarray
    cm_B_m: tuple[float, float, float]
    h_cm_m: float
    normal_T: tuple[float, float, float] = (0.0, 0.0, 1.0)
    altitude_valid: bool = True
    sun_elevation_deg: float = 10.0


@dataclass(frozen=True)
class LdsSolution:
    """A PCOC result as the OBC reads it (fields of :class:`onboard_sim.vehicle.LdsReading`).

    Attributes:
        t_ns: Time the solution applies to (its delivery), ns.
        valid: A velocity solution is available.
        v_lateral_en_mps: (east, north) terrain-relative velocity in T at ``t_ns``, m/s.
        spot_rel_en_m: (east, north) from the CoM's sub-point to the safe spot, m, or None.
    """

    t_ns: int
    valid: bool
    v_lateral_en_mps: tuple[float, float] = (0.0, 0.0)
    spot_rel_en_m: tuple[float, float] | None = None


@dataclass
class _Key:
    t_ns: int
    camera: int
    image: np.ndarray
    kp: np.ndarray           # (n, 2) float32 pixel positions
    des: np.ndarray | None   # (n, 32) uint8
    R_TC: np.ndarray
    off_T: np.ndarray        # camera position relative to the CoM, T frame
    h_cam: float             # camera height above the plane
    normal: np.ndarray


@dataclass
class SsiResult:
    """Outcome of one safe-spot identification.

    Attributes:
        found: A safe spot was found within the search radius.
        spot_rel_T: (2,) CoM sub-point to spot at the frame time, m (target if not found).
        hazard: (h, w) bool hazard map (before the footprint dilation).
        unsafe: (h, w) bool map of unsafe spot centres.
        spot_px: (u, v) pixel of the spot, or None.
        hazard_fraction: Fraction of hazardous pixels.
        t_ns: Frame time.
        gsd_m: Ground pixel size at the image centre, m.
        candidates_checked: Spiral candidates visited.
    """

    found: bool
    spot_rel_T: np.ndarray
    hazard: np.ndarray
    unsafe: np.ndarray
    spot_px: tuple[float, float] | None
    hazard_fraction: float
    t_ns: int
    gsd_m: float
    candidates_checked: int


def _robust_threshold(x: np.ndarray, k: float) -> float:
    """median + k · 1.4826 · MAD of a sample (k robust standard deviations above the median)."""
    if x.size == 0:
        return math.inf
    sub = x[:: max(1, x.size // 20000)]
    m = float(np.median(sub))
    return m + k * 1.4826 * float(np.median(np.abs(sub - m)))


def _peak_offset(res: np.ndarray, i: int, j: int, axis: int) -> float:
    """Sub-pixel offset of a correlation peak at (row i, col j) along ``axis`` (parabola
    through the peak and its two neighbours), px; 0 at the border."""
    n = res.shape[axis]
    k = i if axis == 0 else j
    if k <= 0 or k >= n - 1:
        return 0.0
    if axis == 0:
        a, b, c = float(res[i - 1, j]), float(res[i, j]), float(res[i + 1, j])
    else:
        a, b, c = float(res[i, j - 1]), float(res[i, j]), float(res[i, j + 1])
    den = a - 2.0 * b + c
    return 0.0 if den >= 0.0 else max(-0.5, min(0.5, 0.5 * (a - c) / den))


def lunar_lambert(mu0: float, mu: float = 1.0, lw: float = 0.4) -> float:
    """Lunar-Lambert brightness for incidence cosine ``mu0`` and emission cosine ``mu``."""
    mu0 = max(0.0, mu0)
    return (1.0 - lw) * mu0 + 2.0 * lw * mu0 / (mu0 + mu)


class VisionPipeline:
    """The PCOC image processing (module docstring).

    Args:
        config: Tunables.
        seed: Seed of the RANSAC hypothesis draws.
    """

    def __init__(self, config: VisionConfig = VisionConfig(), seed: int = 0) -> None:
        self.config = config
        self.rng = np.random.default_rng([int(seed), 0x1D5])
        intr = config.intrinsics
        self.K = np.array([[intr.f_px, 0.0, intr.cx], [0.0, intr.f_px, intr.cy],
                           [0.0, 0.0, 1.0]])
        self.K_inv = np.linalg.inv(self.K)
        self.R_BC = np.array(R_B_FROM_C)
        self._make_cv()
        self.active = 1
        self.camera_failed = [False, False]
        self._missing = 0
        self.events: list[tuple[str, dict]] = []
        self.keys: deque[_Key] = deque(maxlen=8)
        self._dv: deque[tuple[int, float, float]] = deque(maxlen=64)
        self._next_frame_ns = 0
        self._pending: list[tuple[int, str, object]] = []
        self.last: LdsSolution | None = None
        """Latest solution delivered."""
        self.ssi_requested = False
        self.ssi: SsiResult | None = None
        self._spot_rel: np.ndarray | None = None     # CoM sub-point → spot, T frame, at _spot_t
        self._spot_t: int = 0
        self._template: tuple[np.ndarray, float, np.ndarray] | None = None
        self._v_last: np.ndarray | None = None
        self._v_last_t: int = 0
        # diagnostics / telemetry
        self.frames = 0
        self.solutions = 0
        self.inliers = 0
        self.matches = 0
        self.features = 0
        self.proc_ms = math.nan
        self.proc_ms_log: list[float] = []
        self.thumb = bytes(THUMB_SIZE * THUMB_SIZE)
        self.hazard_bits = bytes(THUMB_SIZE * THUMB_SIZE // 8)
        self.thumb_t_ns = 0
        self.thumb_spot = (255, 255)
        self.thumb_gsd_m = math.nan
        self._next_thumb_ns = 0
        self.track_score = math.nan

    def _make_cv(self) -> None:
        self.orb = cv2.ORB_create(nfeatures=self.config.orb_features, scaleFactor=1.2,
                                  nlevels=4, edgeThreshold=15, patchSize=31, fastThreshold=8)
        self.matcher = cv2.BFMatcher(cv2.NORM_HAMMING)

    # OpenCV objects do not pickle: copies (Monte Carlo, checkpoints) rebuild them.
    def __getstate__(self) -> dict:
        d = dict(self.__dict__)
        d.pop("orb", None)
        d.pop("matcher", None)
        return d

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._make_cv()

    # --- inputs ----------------------------------------------------------------------------

    def log_dv(self, t_ns: int, dv_e: float, dv_n: float) -> None:
        """The IMU's horizontal Δv (T frame) of the cycle ending at ``t_ns``, m/s."""
        self._dv.append((int(t_ns), float(dv_e), float(dv_n)))

    def request_ssi(self) -> None:
        """Guidance asks for a safe spot (after the lateral-velocity kill)."""
        self.ssi_requested = True

    # --- the task ---------------------------------------------------------------------------

    def cycle(self, t_ns: int, frames: object, geom: FrameGeometry | None,
              terminal: bool) -> LdsSolution | None:
        """One OBC cycle: maybe take and process a frame; deliver what is due.

        Args:
            t_ns: Cycle time, ns.
            frames: ``SensorFrame.lds_frames`` (an :class:`onboard_sim.cameras.LdsFrames`), or
                None.
            geom: Navigation data for this instant (None: no TRN frame yet; thumbnails only).
            terminal: Terminal Descent (the fast frame rate).

        Returns:
            The latest delivered solution (unchanged between deliveries), or None.
        """
        cfg = self.config
        period = cfg.terminal_period_s if terminal and geom is not None else cfg.cruise_period_s
        p_ns = int(round(period * 1e9))
        if self._next_frame_ns > t_ns + p_ns:
            self._next_frame_ns = t_ns        # the rate went up (Terminal Descent): take one now
        if frames is not None and t_ns >= self._next_frame_ns:
            self._next_frame_ns = (t_ns // p_ns + 1) * p_ns
            self._take(t_ns, frames, geom)
        # deliver what is due
        due = [p for p in self._pending if p[0] <= t_ns]
        self._pending = [p for p in self._pending if p[0] > t_ns]
        for t_ready, kind, val in due:
            if kind == "vel":
                v, t_frame = val  # type: ignore[misc]
                v_now = self._carry(np.asarray(v), t_frame, t_ns)
                self._v_last, self._v_last_t = v_now, t_ns
                spot = self._spot_now(t_ns)
                self.last = LdsSolution(t_ns, True, (float(v_now[0]), float(v_now[1])), spot)
                self.solutions += 1
            elif kind == "invalid":
                self.last = LdsSolution(t_ns, False, (0.0, 0.0), self._spot_now(t_ns))
            elif kind == "ssi":
                res: SsiResult = val  # type: ignore[assignment]
                self.ssi = res
                self._spot_rel = res.spot_rel_T.copy()
                self._spot_t = res.t_ns
                self.events.append(("SAFE_SPOT", {
                    "found": res.found, "spot_e_m": float(res.spot_rel_T[0]),
                    "spot_n_m": float(res.spot_rel_T[1]),
                    "hazard_pct": 100.0 * res.hazard_fraction}))
        return self.last

    def _take(self, t_ns: int, frames: object, geom: FrameGeometry | None) -> None:
        cfg = self.config
        if geom is None:
            img = frames.capture(self.active, cfg.cruise_render_px)  # type: ignore[attr-defined]
        else:
            img = frames.capture(self.active)  # type: ignore[attr-defined]
        if img is None:
            self._missing += 1
            if self._missing >= cfg.switch_after_frames:
                self._switch("NO_FRAMES")
            return
        self._missing = 0
        self.frames += 1
        t0 = time.perf_counter()
        image = img.image
        if t_ns >= self._next_thumb_ns:
            self._next_thumb_ns = t_ns + int(round(cfg.thumb_period_s * 1e9))
            self._make_thumb(image, t_ns, geom)
        if geom is None:
            return
        key = self._key(t_ns, image, geom)
        ok_alt = geom.altitude_valid and cfg.min_altitude_m <= key.h_cam <= cfg.max_altitude_m
        if ok_alt:
            v = self._velocity(key)
            if v is not None:
                self._pending.append((t_ns + int(round(cfg.latency_s * 1e9)), "vel", (v, t_ns)))
            else:
                self._pending.append((t_ns + int(round(cfg.latency_s * 1e9)), "invalid", None))
        else:
            self._pending.append((t_ns + int(round(cfg.latency_s * 1e9)), "invalid", None))
        if self._spot_rel is not None and self._template is not None:
            self._track(key)
        if (self.ssi_requested and self.ssi is None and geom.altitude_valid
                and key.h_cam <= cfg.ssi_altitude_m
                and not any(k == "ssi" for _, k, _ in self._pending)):
            res = self.identify_safe_spot(key, geom.sun_elevation_deg)
            self._pending.append((t_ns + int(round(cfg.ssi_latency_s * 1e9)), "ssi", res))
        if geom.altitude_valid:
            self.keys.append(key)
        else:
            # a frame without a measured height would pair with a later one at the wrong
            # scale (the height before the SLRFs acquire is the navigation's)
            self.keys.clear()
        self.proc_ms = 1000.0 * (time.perf_counter() - t0)
        self.proc_ms_log.append(self.proc_ms)

    def _switch(self, reason: str) -> None:
        self.camera_failed[self.active - 1] = True
        other = 2 if self.active == 1 else 1
        self._missing = 0
        if self.camera_failed[other - 1]:
            return
        self.active = other
        self.keys.clear()
        self.events.append(("LDS_CAMERA_SWITCH", {"to_camera": other, "reason": reason}))

    # --- geometry ---------------------------------------------------------------------------

    def _key(self, t_ns: int, image: np.ndarray, geom: FrameGeometry) -> _Key:
        R_TB = np.asarray(geom.R_TB, dtype=float)
        R_TC = R_TB @ self.R_BC
        pos = np.asarray(self.config.camera_positions_B_m[self.active - 1]) - np.asarray(
            geom.cm_B_m)
        off = R_TB @ pos
        n = np.asarray(geom.normal_T, dtype=float)
        n = n / np.linalg.norm(n)
        h_cam = float(geom.h_cm_m + n @ off)
        kps, des = self.orb.detectAndCompute(image, None)
        kp = np.array([k.pt for k in kps], dtype=np.float32).reshape(-1, 2)
        self.features = len(kp)
        return _Key(t_ns, self.active, image, kp, des, R_TC, off, h_cam, n)

    def ground_points(self, key: _Key, px: np.ndarray) -> np.ndarray:
        """Ground points (T frame) relative to the CoM of pixels ``px`` (n, 2) of a frame."""
        uv1 = np.column_stack([px, np.ones(len(px))])
        rays = (key.R_TC @ (self.K_inv @ uv1.T)).T
        den = rays @ key.normal
        den = np.where(den < -1e-6, den, -1e-6)
        t = -key.h_cam / den
        return rays * t[:, None] + key.off_T

    def project(self, key: _Key, r_cm: np.ndarray) -> np.ndarray:
        """Pixels of T-frame points given relative to the CoM (n, 3) → (n, 2)."""
        q = np.atleast_2d(r_cm) - key.off_T
        c = (key.R_TC.T @ q.T)
        uv = self.K @ c
        return (uv[:2] / np.where(np.abs(uv[2]) > 1e-9, uv[2], 1e-9)).T

    def _homography(self, a: _Key, b: _Key, d_cm_h: np.ndarray) -> np.ndarray:
        """Plane homography taking pixels of ``a`` to ``b`` for a CoM displacement
        ``d_cm_h`` (horizontal, T frame) from a to b."""
        n = a.normal
        d = np.array([d_cm_h[0], d_cm_h[1], 0.0]) + b.off_T - a.off_T
        # vertical part from the heights (the plane normal is within a few degrees of up)
        d = d + n * ((a.h_cam - b.h_cam) - n @ d)
        m = np.eye(3) + np.outer(d, n) / max(a.h_cam, 0.05)
        return self.K @ b.R_TC.T @ m @ a.R_TC @ self.K_inv

    # --- velocity ----------------------------------------------------------------------------

    def _pick_key(self, b: _Key) -> _Key | None:
        lo, hi = (int(x * 1e9) for x in self.config.baseline_s)
        best = None
        for k in self.keys:
            age = b.t_ns - k.t_ns
            if k.camera != b.camera or k.des is None or age <= 0:
                continue
            if lo <= age <= hi + 1:
                if best is None or k.t_ns < best.t_ns:
                    best = k
        if best is None:   # start-up: the oldest frame we have
            cands = [k for k in self.keys if k.camera == b.camera and k.des is not None
                     and b.t_ns - k.t_ns > 0]
            best = cands[0] if cands else None
        return best

    def _velocity(self, b: _Key) -> np.ndarray | None:
        """Velocity (east, north) at b's time, T frame, m/s, or None (module docstring)."""
        a = self._pick_key(b)
        if a is None or b.des is None or len(b.kp) < self.config.min_inliers:
            return None
        d = self.displacement(a, b)
        if d is None:
            return None
        dt = (b.t_ns - a.t_ns) * 1e-9
        s = np.zeros(2)
        for t, de, dn in self._dv:
            if a.t_ns < t <= b.t_ns:
                # Δv of the cycle ending at t acts over [t − cycle, t]; its mid-time
                s += np.array([de, dn]) * ((t - a.t_ns) * 1e-9 - 0.05)
        return (d + s) / dt

    def displacement(self, a: _Key, b: _Key) -> np.ndarray | None:
        """CoM displacement from frame a to frame b, (east, north) T frame, m, or None."""
        cfg = self.config
        knn = self.matcher.knnMatch(b.des, a.des, k=2)
        ia, ib = [], []
        for m in knn:
            if len(m) == 2 and m[0].distance < cfg.ratio_test * m[1].distance:
                ib.append(m[0].queryIdx)
                ia.append(m[0].trainIdx)
            elif len(m) == 1:
                ib.append(m[0].queryIdx)
                ia.append(m[0].trainIdx)
        self.matches = len(ia)
        if len(ia) < cfg.min_inliers:
            self.inliers = 0
            return None
        pa, pb = a.kp[ia], b.kp[ib]
        ga, gb = self.ground_points(a, pa), self.ground_points(b, pb)
        disp = (ga - gb)[:, :2]
        gsd = max(b.h_cam, 0.1) / self.K[0, 0]
        thr = cfg.inlier_px * gsd
        best, best_n = None, 0
        n = len(disp)
        picks = self.rng.integers(0, n, cfg.ransac_iterations)
        for i in picks:
            inl = np.sum((disp - disp[i]) ** 2, axis=1) < thr * thr
            c = int(inl.sum())
            if c > best_n:
                best, best_n = inl, c
        if best is None or best_n < cfg.min_inliers or best_n < 0.3 * n:
            self.inliers = best_n
            return None
        d0 = disp[best].mean(axis=0)
        # refinement: warp a into b's view, Lucas-Kanade from the predicted positions
        H = self._homography(a, b, d0)
        h, w = b.image.shape
        warped = cv2.warpPerspective(a.image, H, (w, h), flags=cv2.INTER_LINEAR)
        src = pa[best].astype(np.float64)
        pred = cv2.perspectiveTransform(src.reshape(-1, 1, 2), H).reshape(-1, 2)
        inside = ((pred[:, 0] > 12) & (pred[:, 1] > 12) & (pred[:, 0] < w - 13)
                  & (pred[:, 1] < h - 13))
        pred, src = pred[inside], src[inside]
        if len(pred) > cfg.lk_max_points:
            sel = np.linspace(0, len(pred) - 1, cfg.lk_max_points).astype(int)
            pred, src = pred[sel], src[sel]
        if len(pred) >= cfg.min_inliers:
            p0 = pred.astype(np.float32).reshape(-1, 1, 2)
            win = (cfg.lk_window_px, cfg.lk_window_px)
            p1, st, _ = cv2.calcOpticalFlowPyrLK(warped, b.image, p0, p0.copy(), winSize=win,
                                                 maxLevel=1, flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
                                                 criteria=(cv2.TERM_CRITERIA_EPS
                                                           | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
            ok = (st.reshape(-1) == 1)
            p1 = p1.reshape(-1, 2)
            ok &= np.hypot(*(p1 - pred).T) < 3.0
            if ok.sum() >= cfg.min_inliers:
                g1a = self.ground_points(a, src[ok].astype(np.float32))
                g1b = self.ground_points(b, p1[ok])
                disp2 = (g1a - g1b)[:, :2]
                med = np.median(disp2, axis=0)
                close = np.sum((disp2 - med) ** 2, axis=1) < (2.0 * gsd) ** 2
                d1 = disp2[close].mean(axis=0) if close.any() else d0
                # The refinement is a sub-pixel correction of the RANSAC solution; one that
                # moves it by more than the inlier radius tracked something else (seen: 13 of
                # 200 points, 1 m/s off, over a 28° crater wall) and RANSAC's stands.
                if close.sum() >= cfg.min_inliers and np.hypot(*(d1 - d0)) <= thr:
                    self.inliers = int(close.sum())
                    return d1
        self.inliers = best_n
        return d0

    def _carry(self, v: np.ndarray, t_from: int, t_to: int) -> np.ndarray:
        """Velocity carried from ``t_from`` to ``t_to`` with the IMU Δv in between."""
        out = v.astype(float).copy()
        for t, de, dn in self._dv:
            if t_from < t <= t_to:
                out += (de, dn)
        return out

    # --- safe spot ---------------------------------------------------------------------------

    def identify_safe_spot(self, key: _Key, sun_elevation_deg: float,
                           target_rel_T: Sequence[float] | None = None) -> SsiResult:
        """Hazard map and spiral search on one frame (module docstring).

        Args:
            key: The frame (with its geometry).
            sun_elevation_deg: Sun elevation, deg.
            target_rel_T: (2,) search centre relative to the CoM's sub-point, m (default: the
                sub-point itself).

        Returns:
            The result (``spot_rel_T`` is the target when nothing safe was found).
        """
        cfg = self.config
        img = key.image.astype(np.float32)
        gsd = max(key.h_cam, 0.1) / self.K[0, 0]
        fp_px = FOOTPRINT_RADIUS_M / gsd
        # footprint-scale brightness: the photometric slope test
        sm = cv2.GaussianBlur(img, (0, 0), max(0.8, 0.5 / gsd))
        valid = img > 2.0
        med = float(np.median(sm[valid])) if np.any(valid) else 1.0
        med = max(med, 1.0)
        el = max(0.5, sun_elevation_deg)
        f0 = lunar_lambert(math.sin(math.radians(el)))
        tilt = cfg.slope_test_deg
        r_bright = lunar_lambert(math.sin(math.radians(min(90.0, el + tilt)))) / f0
        r_dark = lunar_lambert(math.sin(math.radians(max(0.0, el - tilt)))) / f0
        slope = (sm > r_bright * 0.9 * med) | (sm < max(0.25, r_dark * 1.1) * med)
        if cfg.slope_dilate_m > 0.0:
            # a slope seen along the Sun's azimuth continues across it, where the camera
            # cannot see it (a crater wall): widen the photometric slope hazards
            kx = int(2 * math.ceil(cfg.slope_dilate_m / gsd) + 1)
            slope = cv2.dilate(slope.astype(np.uint8), cv2.getStructuringElement(
                cv2.MORPH_ELLIPSE, (kx, kx))) > 0
        hazard = slope
        # shadows wider than ~0.8 m (a boulder's or a steep wall's, not a pebble's)
        fine = cv2.GaussianBlur(img, (0, 0), 0.8)
        shadow = (fine < 0.3 * med).astype(np.uint8)
        ko = max(3, int(round(0.8 / gsd)) | 1)
        shadow = cv2.morphologyEx(shadow, cv2.MORPH_OPEN,
                                  cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (ko, ko)))
        hazard |= shadow > 0
        # morphological gradient and local deviation: outliers against the scene's texture
        # (robust: median + k·MAD, so the thresholds follow the Sun elevation and the terrain)
        k_g = max(3, int(round(0.3 / gsd)) | 1)
        grad = cv2.morphologyEx(fine, cv2.MORPH_GRADIENT,
                                cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k_g, k_g)))
        hazard |= grad > _robust_threshold(grad[valid], cfg.grad_thr)
        w_v = max(5, int(round(1.0 / gsd)) | 1)
        mu = cv2.boxFilter(img, -1, (w_v, w_v))
        mu2 = cv2.boxFilter(img * img, -1, (w_v, w_v))
        sd = np.sqrt(np.maximum(mu2 - mu * mu, 0.0))
        hazard |= sd > _robust_threshold(sd[valid], cfg.var_thr)
        # unsafe spot centres: hazards within the footprint plus margin
        r_px = (FOOTPRINT_RADIUS_M + cfg.spot_margin_m) / gsd
        kd = int(2 * math.ceil(r_px) + 1)
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (kd, kd))
        unsafe = cv2.dilate(hazard.astype(np.uint8), disc) > 0
        h, w = img.shape
        edge = int(math.ceil(r_px)) + 2
        unsafe[:edge, :] = True
        unsafe[-edge:, :] = True
        unsafe[:, :edge] = True
        unsafe[:, -edge:] = True
        # spiral search on the ground grid, nearest first
        tgt = np.zeros(2) if target_rel_T is None else np.asarray(target_rel_T, dtype=float)
        k = int(cfg.search_radius_m / cfg.search_step_m)
        g = np.arange(-k, k + 1) * cfg.search_step_m
        ox, oy = np.meshgrid(g, g)
        r = np.hypot(ox, oy).ravel()
        order = np.argsort(r, kind="stable")
        order = order[r[order] <= cfg.search_radius_m]
        cand = np.column_stack([ox.ravel()[order] + tgt[0], oy.ravel()[order] + tgt[1]])
        pts = self._ground_3d(key, cand)
        uv = self.project(key, pts)
        ui, vi = np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int)
        inside = (ui >= 0) & (vi >= 0) & (ui < w) & (vi < h)
        ok = np.zeros(len(cand), bool)
        ok[inside] = ~unsafe[vi[inside], ui[inside]]
        hazard_fraction = float(hazard.mean())
        if np.any(ok):
            j = int(np.argmax(ok))
            spot = cand[j]
            spot_px = (float(uv[j, 0]), float(uv[j, 1]))
            found, checked = True, j + 1
        else:
            spot, spot_px, found, checked = tgt.copy(), None, False, len(cand)
        res = SsiResult(found, np.asarray(spot, dtype=float), hazard, unsafe, spot_px,
                        hazard_fraction, key.t_ns, gsd, checked)
        if found:
            self._set_template(key, spot)
        self._hazard_thumb(hazard, spot_px, img.shape)
        return res

    def _ground_3d(self, key: _Key, en: np.ndarray) -> np.ndarray:
        """Points on the TRN plane (relative to the CoM) at horizontal offsets ``en``."""
        n = key.normal
        # plane: n · r = −h_cm with h_cm = h_cam − n · off
        h_cm = key.h_cam - key.normal @ key.off_T
        z = (-h_cm - n[0] * en[:, 0] - n[1] * en[:, 1]) / n[2]
        return np.column_stack([en, z])

    # --- tracking ----------------------------------------------------------------------------

    def _set_template(self, key: _Key, spot: np.ndarray) -> None:
        uv = self.project(key, self._ground_3d(key, spot.reshape(1, 2)))[0]
        half = 24
        u, v = int(round(uv[0])), int(round(uv[1]))
        h, w = key.image.shape
        if half <= u < w - half and half <= v < h - half:
            patch = key.image[v - half:v + half + 1, u - half:u + half + 1].copy()
            self._template = (patch, key.h_cam, key.R_TC.copy())
        else:
            self._template = None

    def _track(self, key: _Key) -> None:
        """Predict and refine the spot in a new frame (module docstring)."""
        rel = self._spot_now(key.t_ns, raw=True)
        if rel is None or self._template is None:
            return
        patch, h0, R0 = self._template
        pred = self.project(key, self._ground_3d(key, rel.reshape(1, 2)))[0]
        # template into the new view: scale by the height ratio, rotate by the change of the
        # image axes about the boresight
        scale = h0 / max(key.h_cam, 0.1)
        x0 = R0[:, 0]
        x1 = key.R_TC[:, 0]
        y1 = key.R_TC[:, 1]
        ang = -math.degrees(math.atan2(float(x0 @ y1), float(x0 @ x1)))
        ph, pw = patch.shape
        M = cv2.getRotationMatrix2D(((pw - 1) / 2, (ph - 1) / 2), ang, scale)
        size = int(max(9, min(121, round(ph * scale)))) | 1
        M[0, 2] += (size - pw) / 2
        M[1, 2] += (size - ph) / 2
        tpl = cv2.warpAffine(patch, M, (size, size), flags=cv2.INTER_LINEAR)
        s = self.config.track_search_px
        u, v = int(round(pred[0])), int(round(pred[1]))
        hs = size // 2
        h, w = key.image.shape
        if not (hs + s <= u < w - hs - s and hs + s <= v < h - hs - s):
            self._spot_rel, self._spot_t = rel, key.t_ns
            return
        win = key.image[v - hs - s:v + hs + s + 1, u - hs - s:u + hs + s + 1]
        res = cv2.matchTemplate(win, tpl, cv2.TM_CCOEFF_NORMED)
        _, score, _, loc = cv2.minMaxLoc(res)
        self.track_score = float(score)
        if score > 0.6:
            du = loc[0] - s + _peak_offset(res, loc[1], loc[0], axis=1)
            dv = loc[1] - s + _peak_offset(res, loc[1], loc[0], axis=0)
            px = np.array([[u + du, v + dv]], dtype=np.float32)
            g = self.ground_points(key, px)[0]
            self._spot_rel, self._spot_t = g[:2].copy(), key.t_ns
            # A template re-taken every frame walks off the spot (each match's error is kept:
            # seen, 2.7 m in 25 s); keep the SSI's and re-take it only when the view has
            # grown by ``track_refresh_scale``.
            if scale > self.config.track_refresh_scale:
                self._set_template(key, g[:2])
        else:
            self._spot_rel, self._spot_t = rel, key.t_ns

    def _spot_now(self, t_ns: int, raw: bool = False):
        """Spot relative to the CoM's sub-point at ``t_ns`` (moved by the velocity)."""
        if self._spot_rel is None:
            return None
        rel = self._spot_rel.copy()
        if self._v_last is not None and t_ns > self._spot_t:
            rel -= self._v_last * (t_ns - self._spot_t) * 1e-9
        if raw:
            return rel
        return (float(rel[0]), float(rel[1]))

    # --- telemetry -----------------------------------------------------------------------------

    def _make_thumb(self, image: np.ndarray, t_ns: int, geom: FrameGeometry | None) -> None:
        th = cv2.resize(image, (THUMB_SIZE, THUMB_SIZE), interpolation=cv2.INTER_AREA)
        self.thumb = th.astype(np.uint8).tobytes()
        self.thumb_t_ns = t_ns
        if geom is not None:
            self.thumb_gsd_m = float(max(geom.h_cm_m, 0.1) / self.K[0, 0]
                                     * self.config.intrinsics.width / THUMB_SIZE)

    def _hazard_thumb(self, hazard: np.ndarray, spot_px: tuple[float, float] | None,
                      shape: tuple[int, int]) -> None:
        h, w = shape
        cells = cv2.resize(hazard.astype(np.uint8) * 255, (THUMB_SIZE, THUMB_SIZE),
                           interpolation=cv2.INTER_AREA) > 25
        self.hazard_bits = np.packbits(cells.reshape(-1)).tobytes()
        if spot_px is None:
            self.thumb_spot = (255, 255)
        else:
            self.thumb_spot = (int(min(THUMB_SIZE - 1, spot_px[0] * THUMB_SIZE / w)),
                               int(min(THUMB_SIZE - 1, spot_px[1] * THUMB_SIZE / h)))

    def telemetry(self) -> dict[str, float | int | bool | str | bytes]:
        """The LDS and LDS_THUMB packets' vision parameters."""
        ssi = self.ssi
        return {
            "lds_source": "CAMERAS",
            "lds_camera_active": self.active,
            "lds1_healthy": not self.camera_failed[0],
            "lds2_healthy": not self.camera_failed[1],
            "lds_frames": self.frames & 0xFFFFFFFF,
            "lds_solutions": self.solutions & 0xFFFFFFFF,
            "lds_features": min(self.features, 0xFFFF),
            "lds_matches": min(self.matches, 0xFFFF),
            "lds_inliers": min(self.inliers, 0xFFFF),
            "lds_proc_ms": self.proc_ms,
            "lds_ssi_done": ssi is not None,
            "lds_spot_found": bool(ssi is not None and ssi.found),
            "lds_hazard_pct": 100.0 * ssi.hazard_fraction if ssi is not None else math.nan,
            "lds_track_score": self.track_score,
            "lds_thumb_t_s": self.thumb_t_ns * 1e-9,
            "lds_thumb_gsd_m": self.thumb_gsd_m,
            "lds_thumb_spot_u": self.thumb_spot[0],
            "lds_thumb_spot_v": self.thumb_spot[1],
            "lds_thumb_image": self.thumb,
            "lds_hazard_map": self.hazard_bits,
        }
