"""Descent-camera benchmark and the open-loop vision trials the tests share.

:func:`bench_cameras` yields the ``groundops bench`` records (``{"bench": "cameras", "figure",
"value", "unit", ...}``):

* ``render_fps``: 512 × 512 frames rendered and exposed per second on one core (OpenCV set to
  one thread), over the terminal-descent altitudes;
* ``proc_ms_p50`` / ``proc_ms_p99``: PCOC processing time per frame (ORB, matching, RANSAC,
  Lucas-Kanade refinement), ms;
* ``vel_err_rms_mps`` / ``vel_err_p99_mps``: lateral-velocity error of the pipeline at 512 ×
  512 over :func:`velocity_trials` (altitudes 10-120 m, Sun 6-20°, several terrain seeds).

A trial (:func:`velocity_trial`) flies a truth camera over the terrain for 1.2 s at constant
acceleration and body rate (lateral speed up to 2 m/s, sink 1-3 m/s, tilt up to 10°, 2 deg/s),
renders a frame every 200 ms, hands the pipeline the FSW's view (attitude with 0.01° noise,
CoM height above the local SLRF plane with 0.1 m noise, IMU Δv with 1 mm/s noise per cycle),
and compares each delivered solution with the truth velocity at its time.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass, field, replace

import numpy as np

SIZE_BENCH = 512


@dataclass
class TrialResult:
    """One velocity trial.

    Attributes:
        errors_mps: (n, 2) solution minus truth, (east, north), m/s.
        altitude_m: Start altitude, m.
        sun_elevation_deg: Sun elevation, deg.
        seed: Terrain seed.
        proc_ms: Processing time per frame, ms.
        render_ms: Render time per frame, ms.
        solutions: Solutions delivered; invalid ones are not in ``errors_mps``.
        invalid: Invalid solutions.
        times_s: (n,) delivery time of each valid solution from the trial start, s.
        truth_mps: (n, 2) truth (east, north) velocity at those times, m/s.
        height_m: (n,) truth CoM height above the terrain under it at those times, m.
        valid_seq: Validity of every delivered solution in order (True valid).
    """

    errors_mps: np.ndarray
    altitude_m: float
    sun_elevation_deg: float
    seed: int
    proc_ms: list[float]
    render_ms: list[float]
    solutions: int
    invalid: int
    times_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    truth_mps: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    height_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    valid_seq: list[bool] = field(default_factory=list)


def sun_vector(elevation_deg: float, azimuth_deg: float = 92.0) -> np.ndarray:
    """Unit Sun direction in ENU from elevation and azimuth (deg from north through east)."""
    el, az = math.radians(elevation_deg), math.radians(azimuth_deg)
    return np.array([math.cos(el) * math.sin(az), math.cos(el) * math.cos(az), math.sin(el)])


def _rot(rv: np.ndarray) -> np.ndarray:
    from onboard_sim.frames import q_from_rotvec, q_to_dcm

    return np.array(q_to_dcm(q_from_rotvec(tuple(float(x) for x in rv))))


def velocity_trial(scene, rng: np.random.Generator, altitude_m: float, size: int = 512,
                   duration_s: float = 1.2, vision_config=None,
                   seed: int = 0) -> TrialResult:
    """One open-loop trial (module docstring) over ``scene`` (a
    :class:`onboard_sim.cameras.TerrainScene`)."""
    from onboard_sim.cameras import R_B_FROM_C, CameraConfig, CameraIntrinsics, expose
    from onboard_sim.fsw.vision import FrameGeometry, VisionConfig, VisionPipeline

    intr = CameraIntrinsics(size, size, 60.0)
    vcfg = replace(vision_config or VisionConfig(), intrinsics=intr)
    vp = VisionPipeline(vcfg, seed=int(rng.integers(1 << 30)))
    cam_cfg = CameraConfig("LDS1", vcfg.camera_positions_B_m[0], intr)
    rays = intr.rays_C()
    # truth motion: CoM position (ENU), velocity, acceleration; attitude and body rate
    p0 = np.array([*rng.uniform(-40.0, 40.0, 2), 0.0])
    p0[2] = scene.ground_height(p0[0], p0[1]) + altitude_m
    v0 = np.array([*rng.uniform(-1.5, 1.5, 2), -rng.uniform(1.0, 3.0) * min(1.0,
                                                                           altitude_m / 30.0)])
    acc = np.array([*rng.uniform(-0.25, 0.25, 2), rng.uniform(-0.1, 0.1)])
    tilt = math.radians(rng.uniform(0.0, 10.0))
    t_az = rng.uniform(0.0, 2 * math.pi)
    yaw = rng.uniform(0.0, 2 * math.pi)
    R0 = _rot(np.array([-math.cos(t_az), math.sin(t_az), 0.0]) * tilt) @ _rot(
        np.array([0.0, 0.0, yaw]))
    w_B = np.radians(rng.uniform(-2.0, 2.0, 3))
    cm_B = np.zeros(3)
    pos_B = np.asarray(vcfg.camera_positions_B_m[0])
    mis = _rot(np.radians(rng.uniform(-0.05, 0.05, 3)))
    att_err = _rot(np.radians(rng.normal(0.0, 0.01, 3)))
    h_bias = rng.normal(0.0, 0.1)
    errs, proc, rend = [], [], []
    times, truths, heights, seq = [], [], [], []
    n_inv = n_sol = 0
    last_stamp = None
    dt = 0.1
    steps = int(round(duration_s / dt)) + 4
    for k in range(steps + 1):
        t = k * dt
        t_ns = int(round(t * 1e9))
        p = p0 + v0 * t + 0.5 * acc * t * t
        R_TB = R0 @ _rot(w_B * t)
        if k > 0:
            vp.log_dv(t_ns, *(acc[:2] * dt + rng.normal(0.0, 1e-3, 2)))
        frames = None
        if k <= int(round(duration_s / dt)):
            cam_p = p + R_TB @ (pos_B - cm_B)
            R_cam = R_TB @ np.array(R_B_FROM_C) @ mis

            class _F:
                def __init__(self, img):
                    self.img = img

                def capture(self, index, size=None):
                    return self.img

            if t_ns >= vp._next_frame_ns:
                t0 = time.perf_counter()
                rad = scene.render(cam_p, R_cam, rays, intr.f_px)
                img, _ = expose(rad, cam_cfg, rng)
                rend.append(1000.0 * (time.perf_counter() - t0))

                @dataclass
                class _Img:
                    t_ns: int
                    camera: int
                    image: np.ndarray
                    exposure_e_per_unit: float = 0.0

                frames = _F(_Img(t_ns, 1, img))
        # FSW view: local SLRF-plane height (mean of the terrain under the four SLRFs)
        gh = np.mean([scene.ground_height(p[0] + dx, p[1] + dy)
                      for dx in (-0.7, 0.7) for dy in (-0.7, 0.7)])
        geom = FrameGeometry(att_err @ R_TB, (0.0, 0.0, 0.0), float(p[2] - gh + h_bias),
                             (0.0, 0.0, 1.0), True, float(scene.sun_elevation_deg))
        n_before = len(vp.proc_ms_log)
        sol = vp.cycle(t_ns, frames, geom, terminal=True)
        if len(vp.proc_ms_log) > n_before:
            proc.append(vp.proc_ms_log[-1])
        if sol is not None and sol.t_ns != last_stamp:
            last_stamp = sol.t_ns
            seq.append(bool(sol.valid))
            if sol.valid:
                ts = sol.t_ns * 1e-9
                v_true = v0[:2] + acc[:2] * ts
                errs.append(np.array(sol.v_lateral_en_mps) - v_true)
                times.append(ts)
                truths.append(v_true)
                heights.append(float(p[2] - scene.ground_height(p[0], p[1])))
                n_sol += 1
            else:
                n_inv += 1
    return TrialResult(np.array(errs).reshape(-1, 2), altitude_m,
                       float(scene.sun_elevation_deg), seed, proc, rend, n_sol, n_inv,
                       np.array(times), np.array(truths).reshape(-1, 2), np.array(heights),
                       seq)


def trial_terrain(seed: int, small: bool = True):
    """A terrain for trials: the default one, or (``small``) the default levels shrunk (base
    ±600 m, 0.5 m ±200 m, 5 cm ±60 m) so a seed builds in a few seconds."""
    from onboard_sim._terrain_synth import DEFAULT_LEVELS, SynthConfig
    from onboard_sim.terrain import TerrainConfig, default_site, default_terrain, generate_terrain

    if not small:
        return default_terrain(seed)
    lv = (replace(DEFAULT_LEVELS[0], half_size_m=600.0, taper_m=100.0),
          replace(DEFAULT_LEVELS[1], half_size_m=200.0, taper_m=20.0),
          replace(DEFAULT_LEVELS[2], half_size_m=60.0, taper_m=5.0))
    cfg = TerrainConfig(strip_uprange_m=30e3, strip_downrange_m=10e3, strip_half_width_m=6e3,
                        strip_taper_m=2e3, strip_craters=2, strip_crater_keepout_m=2e3,
                        site_levels=SynthConfig(levels=lv))
    return generate_terrain(default_site(), cfg, seed)


def velocity_trials(n: int = 100, size: int = 512, seeds: tuple[int, ...] = (1, 2, 3, 4),
                    elevations: tuple[float, ...] = (6.0, 10.0, 15.0, 20.0),
                    altitudes: tuple[float, float] = (10.0, 120.0), small_terrain: bool = True,
                    rng_seed: int = 7) -> list[TrialResult]:
    """``n`` trials spread over terrain seeds × Sun elevations, altitudes log-uniform."""
    from onboard_sim.cameras import TerrainScene

    rng = np.random.default_rng(rng_seed)
    out = []
    per = int(math.ceil(n / (len(seeds) * len(elevations))))
    for s in seeds:
        terr = trial_terrain(s, small_terrain)
        for e in elevations:
            scene = TerrainScene(terr, sun_vector(e), seed=s)
            for _ in range(per):
                if len(out) >= n:
                    break
                alt = float(math.exp(rng.uniform(math.log(altitudes[0]),
                                                 math.log(altitudes[1]))))
                out.append(velocity_trial(scene, rng, alt, size, seed=s))
            del scene
    return out


def summarize(trials: list[TrialResult]) -> dict[str, float]:
    """Error statistics over trials: RMS and 99th percentile of the error magnitude, m/s;
    validity; processing and render times, ms."""
    e = np.concatenate([t.errors_mps for t in trials if len(t.errors_mps)])
    mag = np.hypot(e[:, 0], e[:, 1])
    proc = np.concatenate([t.proc_ms for t in trials])
    rend = np.concatenate([t.render_ms for t in trials])
    sol = sum(t.solutions for t in trials)
    inv = sum(t.invalid for t in trials)
    return {"rms_mps": float(np.sqrt(np.mean(mag ** 2))),
            "p99_mps": float(np.percentile(mag, 99.0)), "max_mps": float(mag.max()),
            "bias_e_mps": float(e[:, 0].mean()), "bias_n_mps": float(e[:, 1].mean()),
            "sigma_axis_mps": float(e.std(axis=0).mean()),
            "n_solutions": int(sol), "n_invalid": int(inv),
            "trials_with_solution": int(sum(1 for t in trials if t.solutions)),
            "proc_ms_p50": float(np.percentile(proc, 50)),
            "proc_ms_p99": float(np.percentile(proc, 99)),
            "render_ms_p50": float(np.percentile(rend, 50))}


def bench_render(size: int = SIZE_BENCH, frames: int = 30, seed: int = 0) -> dict[str, float]:
    """Frames per second of render + exposure at ``size``² on one core (the default terrain,
    Sun 10°, altitudes 120 → 10 m)."""
    import cv2

    from onboard_sim.cameras import CameraConfig, CameraIntrinsics, TerrainScene, expose, \
        look_down_pose
    from onboard_sim.terrain import default_terrain

    cv2.setNumThreads(1)
    terr = default_terrain(seed)
    scene = TerrainScene(terr, sun_vector(10.0), seed=seed)
    intr = CameraIntrinsics(size, size, 60.0)
    rays = intr.rays_C()
    cam = CameraConfig("LDS1", (0.35, -0.7, -0.6), intr)
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    scene.render(np.array([0.0, 0.0, 120.0]), look_down_pose(None), rays, intr.f_px)
    scene.render(np.array([0.0, 0.0, 10.0]), look_down_pose(None), rays, intr.f_px)
    build = time.perf_counter() - t0
    alts = np.geomspace(120.0, 10.0, frames)
    t0 = time.perf_counter()
    for i, a in enumerate(alts):
        R = look_down_pose(None, 10.0 * i, 5.0, 30.0 * i)
        rad = scene.render(np.array([0.3 * i, -0.2 * i, a]), R, rays, intr.f_px)
        expose(rad, cam, rng)
    dt = time.perf_counter() - t0
    return {"fps": frames / dt, "scene_build_s": build}


def bench_cameras(quick: bool = False) -> Iterator[dict]:
    """``groundops bench`` records of the descent cameras (module docstring).

    Args:
        quick: Fewer trials (20 instead of 100) for a fast look.
    """
    import cv2

    cv2.setNumThreads(1)
    ctx = {"size": SIZE_BENCH, "threads": 1, "cpu_count": os.cpu_count()}
    r = bench_render()
    yield {"bench": "cameras", "figure": "render_fps", "value": r["fps"], "unit": "frames/s",
           **ctx}
    yield {"bench": "cameras", "figure": "scene_build_s", "value": r["scene_build_s"],
           "unit": "s", **ctx}
    trials = velocity_trials(20 if quick else 100, SIZE_BENCH)
    s = summarize(trials)
    yield {"bench": "cameras", "figure": "proc_ms_p50", "value": s["proc_ms_p50"],
           "unit": "ms", **ctx}
    yield {"bench": "cameras", "figure": "proc_ms_p99", "value": s["proc_ms_p99"],
           "unit": "ms", **ctx}
    yield {"bench": "cameras", "figure": "vel_err_rms_mps", "value": s["rms_mps"],
           "unit": "m/s", "trials": len(trials), **ctx}
    yield {"bench": "cameras", "figure": "vel_err_p99_mps", "value": s["p99_mps"],
           "unit": "m/s", "trials": len(trials), **ctx}


@dataclass
class SsiTrial:
    """One safe-spot identification over a truth terrain.

    Attributes:
        found: The pipeline found a spot.
        safe: The spot is hazard-free on the truth terrain (slope, roughness, boulders).
        spot_en_m: (east, north) map coordinates of the spot, m.
        divert_m: Distance from the point under the CoM, m.
        hazards: The truth hazard figures at the spot (:meth:`Terrain.footprint_hazards`).
        truth_nearest_m: Distance to the nearest truth-safe spot from the same centre, m.
        altitude_m: Camera altitude, m.
    """

    found: bool
    safe: bool
    spot_en_m: tuple[float, float]
    divert_m: float
    hazards: dict
    truth_nearest_m: float
    altitude_m: float
    result: object = None


def ssi_trial(scene, rng: np.random.Generator, altitude_m: float = 70.0, size: int = 512,
              centre_en_m: tuple[float, float] | None = None) -> SsiTrial:
    """Render one frame over ``centre_en_m`` (random within ±40 m when None) at
    ``altitude_m`` with a random tilt ≤ 5° and yaw, run SSI, check the spot on the truth."""
    from onboard_sim.cameras import R_B_FROM_C, CameraConfig, CameraIntrinsics, expose
    from onboard_sim.fsw.vision import FrameGeometry, VisionConfig, VisionPipeline

    intr = CameraIntrinsics(size, size, 60.0)
    vcfg = replace(VisionConfig(), intrinsics=intr)
    vp = VisionPipeline(vcfg)
    terr = scene.terrain
    c = np.array(centre_en_m if centre_en_m is not None else rng.uniform(-40.0, 40.0, 2))
    p = np.array([c[0], c[1], scene.ground_height(c[0], c[1]) + altitude_m])
    tilt, t_az, yaw = math.radians(rng.uniform(0, 5)), rng.uniform(0, 2 * math.pi), \
        rng.uniform(0, 2 * math.pi)
    R_TB = _rot(np.array([-math.cos(t_az), math.sin(t_az), 0.0]) * tilt) @ _rot(
        np.array([0.0, 0.0, yaw]))
    pos_B = np.asarray(vcfg.camera_positions_B_m[0])
    cam_p = p + R_TB @ pos_B
    rad = scene.render(cam_p, R_TB @ np.array(R_B_FROM_C), intr.rays_C(), intr.f_px)
    img, _ = expose(rad, CameraConfig("LDS1", tuple(pos_B), intr), rng)
    gh = np.mean([scene.ground_height(p[0] + dx, p[1] + dy)
                  for dx in (-0.7, 0.7) for dy in (-0.7, 0.7)])
    geom = FrameGeometry(R_TB, (0.0, 0.0, 0.0), float(p[2] - gh), (0.0, 0.0, 1.0), True,
                         float(scene.sun_elevation_deg))
    key = vp._key(0, img, geom)
    res = vp.identify_safe_spot(key, geom.sun_elevation_deg)
    spot = (float(c[0] + res.spot_rel_T[0]), float(c[1] + res.spot_rel_T[1]))
    hz = terr.footprint_hazards(np.array([spot[0]]), np.array([spot[1]]))
    hz = {k: (v[0].item() if hasattr(v[0], "item") else v[0]) for k, v in hz.items()}
    near = terr.nearest_safe_spot(float(c[0]), float(c[1]), 20.0, 0.5)
    nd = math.hypot(near[0] - c[0], near[1] - c[1]) if near is not None else math.inf
    return SsiTrial(bool(res.found), bool(hz["safe"]), spot,
                    float(np.hypot(*res.spot_rel_T)), hz, nd, altitude_m, res)
