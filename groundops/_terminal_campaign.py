"""Terminal-descent campaign with the descent cameras in the loop (issue 7): touchdown safety over
random terrain seeds.

Each run starts from one ``terminal`` checkpoint (the S4 rehearsal flown from PDI by the descent
GNC to the start of Terminal Descent, ≈ 130 m above the terrain, perfect OD as in the camera
fault test), built once per worker process and deep-copied per run; then, from the run's seed
``SeedSequence([campaign_seed, index])``:

* a new truth terrain (:func:`onboard_sim.terrain.generate_terrain` at the default site, seed
  drawn per run) put under the vehicle with :meth:`onboard_sim.vehicle.Vehicle.replace_terrain`
  (contact model and cameras rebuilt; sound because the SLRFs have not acquired yet: checked),
  and the PCOC's keyframes of the old terrain dropped;
* the Sun's elevation drawn uniformly in ``sun_elevation_deg`` (the default epoch has it 0.2°
  below the horizon; the true azimuth is kept);
* the truth position and velocity moved by uniform draws within ±``position_uniform_m`` and
  ±``velocity_uniform_mps`` per site ENU axis; the navigation keeps its estimate, so these are
  initial navigation errors the SLRF filter and the camera velocity must remove.

The run flies the flight software (the PCOC image processing on the rendered LDS frames at
``render_px``², same frame rate and latency as flight) to touchdown and records the contact
model's truth (sink and lateral speed, body rates, tilt, pad-plane slope, stability), the truth
hazards of the footprint at the touchdown point
(:meth:`onboard_sim.terrain.Terrain.footprint_hazards`: slope ≤ 12°, roughness ≤ 0.25 m, no
boulder under the 1.5 m radius), the divert decision, the safe spot the PCOC chose (and its
truth hazards), and the closed-loop camera statistics (solutions, invalid ones, velocity error
against the truth at each delivery).

A run is *hazard-free* when its touchdown footprint is truth-safe, *lateral-ok* when the lateral
touchdown speed is below 0.5 m/s; *failed* when it raised or did not touch down.

Output folder: ``runs.jsonl`` (appended as runs finish; ``--resume`` keeps them), ``runs.csv``,
``summary.json`` (fractions with Clopper-Pearson 95 % intervals, worst cases, wall time) and
``cases.md`` (every unsafe or failed run with its automatic diagnosis).

Run ``python -m groundops._terminal_campaign --runs 200 --out DIR --workers 2``. The run
terrains are never written to the terrain disk cache (86 MB a seed, used once); the checkpoint's
seed-0 terrain uses the cache as usual (``GROUNDOPS_TERRAIN_CACHE=off`` rebuilds it, ~10 s per
worker).
"""

from __future__ import annotations

import argparse
import copy
import csv
import json
import math
import multiprocessing as mp
import os
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

import groundops.montecarlo._campaign  # noqa: F401  (copy support: memoryviews, OpenCV ORB)
from groundops.montecarlo._execute import _done_indices
from onboard_sim._terrain_synth import terrain_cache_off

LATERAL_MAX_MPS = 0.5
"""Issue 7: lateral touchdown speed bound, m/s."""
VERTICAL_MAX_MPS = 1.0
"""Paper: vertical touchdown speed bound, m/s (reported, not a campaign criterion)."""


@dataclass(frozen=True)
class TerminalCampaign:
    """Settings of a terminal-descent campaign (module docstring).

    Attributes:
        checkpoint_seed: Scenario seed of the ``terminal`` checkpoint.
        render_px: LDS frame size (square, 60° FOV kept), px; the FSW's intrinsics follow.
        sun_elevation_deg: (low, high) uniform range of the Sun's elevation, deg.
        position_uniform_m: Truth position offset per ENU axis, uniform ±this, m.
        velocity_uniform_mps: Truth velocity offset per ENU axis, uniform ±this, m/s.
        max_flight_s: Longest flight from the checkpoint before a run counts as failed, s.
    """

    checkpoint_seed: int = 0
    render_px: int = 256
    sun_elevation_deg: tuple[float, float] = (6.0, 20.0)
    position_uniform_m: float = 5.0
    velocity_uniform_mps: float = 0.3
    max_flight_s: float = 240.0


# --- the checkpoint, once per process ------------------------------------------------------------

_CHECKPOINTS: dict[tuple[int, int], Any] = {}


def checkpoint(checkpoint_seed: int = 0, render_px: int = 256) -> Any:
    """The ``terminal`` spacecraft on the camera pipeline (built once per process, ≈ 35 s).

    The scenario's vehicle with ``lds_source="cameras"``, both LDS at ``render_px``² and the
    FSW's intrinsics to match, the Sun 10° up for the thumbnails of the flight from PDI; perfect
    OD (``od_seed`` None), as in the camera fault test.
    """
    key = (int(checkpoint_seed), int(render_px))
    sc = _CHECKPOINTS.get(key)
    if sc is None:
        from onboard_sim.cameras import CameraConfig, CameraIntrinsics, LdsCameraConfig
        from onboard_sim.fsw.vision import VisionConfig
        from onboard_sim.scenarios import build_scenario
        from onboard_sim.spacecraft import Spacecraft

        intr = CameraIntrinsics(render_px, render_px, 60.0)
        cams = tuple(CameraConfig(c.name, c.position_B_m, intr)
                     for c in LdsCameraConfig().cameras)
        scen_seq, _ = np.random.SeedSequence(int(checkpoint_seed)).spawn(2)
        init = build_scenario("terminal", np.random.Generator(np.random.PCG64(scen_seq)))
        init = replace(
            init, extras={**init.extras, "od_seed": None},
            vehicle=replace(init.vehicle, lds_source="cameras",
                            lds_cameras=LdsCameraConfig(cameras=cams, sun_elevation_deg=10.0)),
            fsw=replace(init.fsw, descent=replace(init.fsw.descent, vision=replace(
                VisionConfig(), intrinsics=intr))))
        sc = Spacecraft.from_init(init, int(checkpoint_seed))
        _CHECKPOINTS[key] = sc
    return sc


def run_seed(campaign_seed: int, index: int) -> np.random.SeedSequence:
    """Seed sequence of run ``index``."""
    return np.random.SeedSequence([int(campaign_seed), int(index)])


# --- one run --------------------------------------------------------------------------------------


def _enu_axes_I(veh: Any) -> tuple[np.ndarray, np.ndarray]:
    """(3, 3) rows E, N, U of the site in frame I now, and M (PA from I)."""
    site = veh.terrain.site
    M = np.array(veh.moon_frame.pa_from_i(veh.time_ns))
    enu_M = np.array([site.east_M, site.north_M, site.up_M])
    return enu_M @ M, M




def prepare_run(c: TerminalCampaign, campaign_seed: int, index: int) -> tuple[Any, dict]:
    """The spacecraft of run ``index`` (ready to fly) and its inputs row.

    Draw order (fixed): terrain seed, Sun elevation, position (3), velocity (3); the cameras'
    misalignment and noise come from a second stream of the run seed.

    Raises:
        RuntimeError: The checkpoint's SLRFs have already acquired (the terrain swap would
            leave the flight software with measurements of the old terrain).
    """
    from onboard_sim.cameras import LdsCameraConfig
    from onboard_sim.terrain import TerrainConfig, default_site, generate_terrain

    base = checkpoint(c.checkpoint_seed, c.render_px)
    sc = copy.deepcopy(base)
    desc = sc.fsw.descent
    if desc.slrf_acquired:
        raise RuntimeError("the terminal checkpoint has the SLRFs acquired already; the terrain "
                           "can only be swapped before (build the checkpoint earlier)")
    draw_seq, cam_seq = run_seed(campaign_seed, index).spawn(2)
    rng = np.random.Generator(np.random.PCG64(draw_seq))
    terrain_seed = int(rng.integers(1_000_000, 2 ** 31 - 1))
    sun_el = float(rng.uniform(*c.sun_elevation_deg))
    dp = rng.uniform(-1.0, 1.0, 3) * c.position_uniform_m
    dv = rng.uniform(-1.0, 1.0, 3) * c.velocity_uniform_mps
    veh = sc.vehicle
    # generate_terrain, not default_terrain: its lru cache would keep 4 seeds (1 GB) alive;
    # a run's seed is used once, so it is not written to the disk cache (86 MB a seed)
    with terrain_cache_off():
        terr = generate_terrain(default_site(), TerrainConfig(), terrain_seed)
    cams = replace(veh.config.lds_cameras, sun_elevation_deg=sun_el)
    veh.replace_terrain(terr, np.random.Generator(np.random.PCG64(cam_seq)), cams)
    # the PCOC's frames of the old terrain (Turn-phase keyframes, pending results) go with it
    vis = desc.vision
    vis.keys.clear()
    vis._pending = []
    enu_I, _ = _enu_axes_I(veh)
    y = list(veh.y)
    r = np.array(y[0:3]) + enu_I.T @ dp
    v = np.array(y[3:6]) + enu_I.T @ dv
    veh.y = (*map(float, r), *map(float, v), *y[6:])
    alt = veh.contact.altitude_terrain_m(veh.time_ns, veh.r_BM_I_m)
    inputs = {"index": int(index), "seed": [int(campaign_seed), int(index)],
              "terrain_seed": terrain_seed, "sun_elevation_deg": sun_el,
              "dp_enu_m": [float(x) for x in dp], "dv_enu_mps": [float(x) for x in dv],
              "start_alt_m": float(alt), "start_fuel_kg": float(veh.propellant_kg),
              "boulders": int(len(terr.boulders_en))}
    return sc, inputs


def _truth_v_T(sc: Any) -> tuple[float, float] | None:
    """Truth terrain-relative (east, north) velocity in the FSW's Turn frame now, m/s."""
    desc, veh = sc.fsw.descent, sc.vehicle
    if desc.enu_T is None:
        return None
    t = veh.time_ns
    r, v = veh.r_BM_I_m, veh.v_BM_I_mps
    om = veh.moon_frame.omega_I(t)
    vr = np.array([v[0] - (om[1] * r[2] - om[2] * r[1]), v[1] - (om[2] * r[0] - om[0] * r[2]),
                   v[2] - (om[0] * r[1] - om[1] * r[0])])
    vm = np.array(veh.moon_frame.pa_from_i(t)) @ vr
    e, n, _ = desc.enu_T
    return float(np.dot(e, vm)), float(np.dot(n, vm))


def _truth_map(veh: Any) -> tuple[float, float]:
    """Map (east, north) of the truth CoM's sub-point now, m."""
    M = veh.moon_frame.pa_from_i(veh.time_ns)
    r = np.array(M) @ np.array(veh.r_BM_I_m)
    return veh.terrain.site.map_from_M(tuple(r))


def _hazards(terr: Any, east: float, north: float) -> dict[str, Any]:
    hz = terr.footprint_hazards(np.array([east]), np.array([north]))
    out = {k: (bool(v[0]) if v.dtype == bool else float(v[0])) for k, v in hz.items()}
    # uphill direction of the ground under the footprint, from a 1.5 m central difference
    b = 1.5
    ge = (terr.height_m(east + b, north) - terr.height_m(east - b, north)) / (2 * b)
    gn = (terr.height_m(east, north + b) - terr.height_m(east, north - b)) / (2 * b)
    out["uphill_az_deg"] = math.degrees(math.atan2(ge, gn)) % 360.0
    bl = terr.boulders_en
    if len(bl):
        d = np.hypot(bl[:, 0] - east, bl[:, 1] - north) - 0.5 * bl[:, 2]
        j = int(np.argmin(d))
        out["nearest_boulder_edge_m"] = float(d[j])
        out["nearest_boulder_d_m"] = float(bl[j, 2])
    else:
        out["nearest_boulder_edge_m"] = math.inf
        out["nearest_boulder_d_m"] = 0.0
    return out


def fly_run(sc: Any, max_s: float) -> dict[str, Any]:
    """Fly one prepared run to touchdown (or ``max_s``); returns the results row part."""
    desc, veh = sc.fsw.descent, sc.vehicle
    vis = desc.vision
    events: list[tuple[float, str, dict]] = []
    errs: list[tuple[float, float, float]] = []   # (CoM height m, err e, err n)
    n_invalid = n_drop = 0
    last_stamp = vis.last.t_ns if vis.last is not None else None
    t0 = sc.time_ns
    end = t0 + int(max_s * 1e9)
    cyc = sc.fsw_period_ns
    landed = False
    sub: dict[int, tuple[float, float]] = {}      # cycle time → truth sub-point (recent)
    spot_map: tuple[float, float] | None = None
    decide_map: tuple[float, float] | None = None
    while sc.time_ns < end:
        v_truth = _truth_v_T(sc)
        h_truth = veh.contact.altitude_terrain_m(veh.time_ns, veh.r_BM_I_m)
        t_cycle = sc.time_ns
        sub[t_cycle] = _truth_map(veh)
        sub.pop(t_cycle - 50 * cyc, None)
        for name, args in sc.advance(cyc):
            events.append(((sc.time_ns - t0) * 1e-9, name, args))
            if name == "DIVERT":
                decide_map = sub[t_cycle]
        if spot_map is None and vis.ssi is not None and vis.ssi.t_ns in sub:
            # the spot on the truth ground: the truth sub-point at the SSI frame plus the
            # PCOC's vector to the spot (T axes ≈ site ENU axes within 1e-4 rad here)
            c0, rel = sub[vis.ssi.t_ns], vis.ssi.spot_rel_T
            spot_map = (c0[0] + float(rel[0]), c0[1] + float(rel[1]))
        sol = vis.last
        if sol is not None and sol.t_ns != last_stamp:
            last_stamp = sol.t_ns
            if not sol.valid:
                n_invalid += 1
                # inside the PCOC's envelope (SLRF plane acquired, camera ≥ ~4 m up): a dropout
                if desc.slrf_acquired and h_truth > 4.5:
                    n_drop += 1
            elif v_truth is not None and sol.t_ns == t_cycle:
                errs.append((h_truth, sol.v_lateral_en_mps[0] - v_truth[0],
                             sol.v_lateral_en_mps[1] - v_truth[1]))
        if sc.mode == "LANDED" and veh.contact.landed:
            landed = True
            break
        if sc.mode not in ("DESCENT", "LANDED"):
            break
    out: dict[str, Any] = {"landed": landed, "mode": sc.mode,
                           "flight_s": (sc.time_ns - t0) * 1e-9}
    names = [n for _, n, _ in events]
    out["events"] = sorted(set(names))
    td = veh.contact.touchdown
    terr = veh.terrain
    if td is not None:
        out.update(v_vertical_mps=td.v_vertical_mps, v_lateral_mps=td.v_lateral_mps,
                   rate_dps=td.rate_dps, tilt_deg=td.tilt_deg, slope_deg=td.slope_deg,
                   settled_tilt_deg=td.settled_tilt_deg, stable=bool(td.stable),
                   td_east_m=td.east_m, td_north_m=td.north_m, miss_m=td.miss_m)
        hz = _hazards(terr, td.east_m, td.north_m)
        out.update({f"fp_{k}": v for k, v in hz.items()})
    out["fuel_end_kg"] = float(veh.propellant_kg)
    info = desc.divert_info or {}
    out["divert_reason"] = info.get("reason", "NONE")
    out["divert_m"] = float(info.get("divert_m", 0.0))
    out["divert_spot_m"] = float(info.get("spot_m", info.get("divert_m", math.nan)))
    ssi = vis.ssi
    out["ssi_ran"] = ssi is not None
    if ssi is not None:
        out.update(ssi_found=bool(ssi.found), ssi_hazard_pct=100.0 * ssi.hazard_fraction,
                   ssi_gsd_m=float(ssi.gsd_m))
    if spot_map is not None:
        shz = _hazards(terr, *spot_map)
        out.update(spot_east_m=spot_map[0], spot_north_m=spot_map[1], spot_safe=shz["safe"],
                   spot_boulder=shz["boulder"], spot_slope_deg=shz["slope_deg"])
    # where the vehicle meant to land, on the truth ground: the spot after a divert, else
    # the point under it when it decided not to divert
    aim = spot_map if out["divert_reason"] == "SAFE_SPOT" else decide_map
    if aim is not None:
        ahz = _hazards(terr, *aim)
        out.update(target_east_m=aim[0], target_north_m=aim[1], target_safe=ahz["safe"])
        if td is not None:
            out["td_from_target_m"] = math.hypot(td.east_m - aim[0], td.north_m - aim[1])
    sw = [a for _, n, a in events if n == "LDS_CAMERA_SWITCH"]
    out["camera_switches"] = len(sw)
    out["lds_solutions"] = len(errs)
    out["lds_invalid"] = n_invalid
    out["lds_dropouts"] = n_drop
    if errs:
        e = np.array(errs)
        mag = np.hypot(e[:, 1], e[:, 2])
        out["lds_err_rms_mps"] = float(np.sqrt(np.mean(mag ** 2)))
        out["lds_err_max_mps"] = float(mag.max())
        for lo, hi, tag in ((0.0, 20.0, "below20"), (20.0, 50.0, "20_50"),
                            (50.0, math.inf, "above50")):
            band = (e[:, 0] >= lo) & (e[:, 0] < hi)
            out[f"lds_err_rms_{tag}_mps"] = (float(np.sqrt(np.mean(mag[band] ** 2)))
                                             if band.any() else math.nan)
        out["lds_last_valid_h_m"] = float(e[:, 0].min())
    out["frames_rendered"] = int(sum(veh.lds_cameras.frames_rendered))
    out["render_s"] = float(veh.lds_cameras.render_s)
    tdev = [a for _, n, a in events if n == "TOUCHDOWN"]
    if tdev:
        out["fsw_td_v_lateral_mps"] = float(tdev[0]["v_lateral_mps"])
        out["fsw_td_v_vertical_mps"] = float(tdev[0]["v_vertical_mps"])
    return out


def classify(row: dict[str, Any]) -> dict[str, Any]:
    """The run's verdicts: ``hazard_free``, ``lateral_ok``, ``failed`` and ``unsafe``."""
    failed = bool(row.get("error")) or not row.get("landed") or "v_lateral_mps" not in row
    hz = bool(row.get("fp_safe", False)) and not failed
    lat = (not failed) and row["v_lateral_mps"] < LATERAL_MAX_MPS
    return {"failed": failed, "hazard_free": hz, "lateral_ok": lat,
            "unsafe": failed or not hz or not lat}


def diagnose(row: dict[str, Any]) -> str:
    """Automatic diagnosis of an unsafe or failed run (what the row says; a person reads the
    case to explain it)."""
    if row.get("error"):
        return f"raised: {row['error']}"
    if not row.get("landed"):
        return (f"no touchdown within {row.get('flight_s', math.nan):.0f} s (mode "
                f"{row.get('mode')})")
    parts = []
    if not row.get("fp_safe", True):
        why = []
        if row.get("fp_boulder"):
            why.append(f"boulder under the footprint ({row['fp_nearest_boulder_d_m']:.1f} m "
                       f"boulder, its edge {row['fp_nearest_boulder_edge_m']:+.2f} m from the "
                       "footprint centre; radius 1.5 m)")
        if row.get("fp_slope_deg", 0.0) > 12.0:
            rel = (row["fp_uphill_az_deg"] - row.get("sun_az_deg", math.nan)) % 360.0
            why.append(f"slope {row['fp_slope_deg']:.1f}° (uphill azimuth "
                       f"{row['fp_uphill_az_deg']:.0f}°, {rel:.0f}° from the Sun's)")
        if row.get("fp_roughness_m", 0.0) > 0.25:
            why.append(f"roughness {row['fp_roughness_m']:.2f} m")
        parts.append("touchdown footprint unsafe: " + "; ".join(why))
        if row.get("divert_reason") == "SAFE_SPOT":
            ts = row.get("target_safe")
            parts.append(f"diverted {row['divert_m']:.1f} m to a spot that is "
                         f"{'truth-safe' if ts else 'itself unsafe on the truth'}; touchdown "
                         f"{row.get('td_from_target_m', math.nan):.2f} m from it")
        else:
            parts.append(f"no divert ({row.get('divert_reason')}, spot "
                         f"{row.get('divert_spot_m', math.nan):.1f} m away); landed where it was")
    if row.get("v_lateral_mps", 0.0) >= LATERAL_MAX_MPS:
        parts.append(f"lateral speed {row['v_lateral_mps']:.2f} m/s at contact (FSW estimate "
                     f"{row.get('fsw_td_v_lateral_mps', math.nan):.2f} m/s; closed-loop LDS "
                     f"error RMS {row.get('lds_err_rms_mps', math.nan):.3f} m/s)")
    return "; ".join(parts)


def run_one(campaign: dict[str, Any], campaign_seed: int, index: int) -> dict[str, Any]:
    """Run ``index`` (what workers execute; arguments picklable). Never raises: an exception
    becomes the row's ``error``."""
    c = TerminalCampaign(**{k: tuple(v) if isinstance(v, list) else v
                            for k, v in campaign.items()})
    t0 = time.perf_counter()
    row: dict[str, Any] = {"index": int(index)}
    try:
        sc, inputs = prepare_run(c, campaign_seed, index)
        row.update(inputs)
        cams = sc.vehicle.lds_cameras
        s = cams.sun_enu(sc.time_ns)
        row["sun_az_deg"] = math.degrees(math.atan2(s[0], s[1])) % 360.0
        row.update(fly_run(sc, c.max_flight_s))
    except Exception as exc:  # noqa: BLE001 - a campaign keeps going; the row says what broke
        row["error"] = f"{type(exc).__name__}: {exc}"
    row["wall_s"] = time.perf_counter() - t0
    row.update(classify(row))
    if row["unsafe"]:
        row["diagnosis"] = diagnose(row)
    return row


# --- the campaign ---------------------------------------------------------------------------------


def _init_worker(campaign: dict[str, Any], nice: int) -> None:
    if nice:
        try:
            os.nice(nice)
        except OSError:
            pass
    import cv2

    cv2.setNumThreads(1)
    c = TerminalCampaign(**{k: tuple(v) if isinstance(v, list) else v
                            for k, v in campaign.items()})
    checkpoint(c.checkpoint_seed, c.render_px)


def _task(args: tuple[dict[str, Any], int, int]) -> dict[str, Any]:
    return run_one(*args)


def clopper_pearson(k: int, n: int, conf: float = 0.95) -> tuple[float, float]:
    """Exact binomial ``conf`` interval of a proportion k/n."""
    from scipy.stats import beta

    a = 1.0 - conf
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def summarise(rows: list[dict[str, Any]], campaign: TerminalCampaign, seed: int
              ) -> dict[str, Any]:
    """Fractions with 95 % intervals, distributions and worst cases over the rows."""
    n = len(rows)
    out: dict[str, Any] = {"campaign": asdict(campaign), "seed": int(seed), "runs": n}
    for key in ("hazard_free", "lateral_ok", "failed"):
        k = sum(1 for r in rows if r[key])
        lo, hi = clopper_pearson(k, n) if n else (math.nan, math.nan)
        out[key] = {"count": k, "fraction": k / n if n else math.nan, "ci95": [lo, hi]}
    ok = [r for r in rows if not r["failed"]]
    k = sum(1 for r in ok if r["v_vertical_mps"] < VERTICAL_MAX_MPS)
    out["vertical_ok"] = {"count": k, "fraction": k / n if n else math.nan,
                          "ci95": list(clopper_pearson(k, n)) if n else None}
    k = sum(1 for r in ok if r["stable"])
    out["stable"] = {"count": k, "fraction": k / n if n else math.nan}
    k = sum(1 for r in rows if not r["unsafe"])
    out["all_ok"] = {"count": k, "fraction": k / n if n else math.nan,
                     "ci95": list(clopper_pearson(k, n)) if n else None}
    if ok:
        def stats(key: str) -> dict[str, float]:
            x = np.array([r[key] for r in ok if key in r and r[key] == r[key]], dtype=float)
            if not len(x):
                return {}
            return {"mean": float(x.mean()), "p50": float(np.percentile(x, 50)),
                    "p99": float(np.percentile(x, 99)), "max": float(x.max())}

        for key in ("v_lateral_mps", "v_vertical_mps", "rate_dps", "tilt_deg", "slope_deg",
                    "fp_slope_deg", "fp_roughness_m", "divert_m", "fuel_end_kg",
                    "lds_err_rms_mps", "lds_err_max_mps", "flight_s", "wall_s"):
            out[key] = stats(key)
        reasons: dict[str, int] = {}
        for r in rows:
            reasons[r.get("divert_reason", "NONE")] = reasons.get(
                r.get("divert_reason", "NONE"), 0) + 1
        out["divert_reasons"] = reasons
        out["target_unsafe"] = sum(1 for r in ok if r.get("target_safe") is False)
        for key in ("v_lateral_mps", "v_vertical_mps", "fp_slope_deg"):
            worst = sorted(ok, key=lambda r: -r.get(key, -math.inf))[:5]
            out[f"worst_{key}"] = [{"index": r["index"], key: r.get(key),
                                    "terrain_seed": r.get("terrain_seed"),
                                    "fp_safe": r.get("fp_safe")} for r in worst]
    out["unsafe_indices"] = [r["index"] for r in rows if r["unsafe"]]
    return out


CSV_FIELDS = ("index", "terrain_seed", "sun_elevation_deg", "sun_az_deg", "start_alt_m",
              "start_fuel_kg", "boulders", "landed", "failed", "hazard_free", "lateral_ok",
              "unsafe", "v_vertical_mps", "v_lateral_mps", "rate_dps", "tilt_deg", "slope_deg",
              "settled_tilt_deg", "stable", "td_east_m", "td_north_m", "fp_safe",
              "fp_slope_deg", "fp_roughness_m", "fp_boulder", "fp_nearest_boulder_edge_m",
              "divert_reason", "divert_m", "divert_spot_m", "ssi_ran", "ssi_found",
              "ssi_hazard_pct", "spot_east_m", "spot_north_m", "spot_safe", "spot_boulder",
              "spot_slope_deg", "target_safe", "td_from_target_m", "fuel_end_kg",
              "lds_solutions", "lds_invalid", "lds_dropouts", "lds_err_rms_mps",
              "lds_err_max_mps", "lds_err_rms_below20_mps", "lds_err_rms_20_50_mps",
              "lds_err_rms_above50_mps", "camera_switches", "frames_rendered", "flight_s",
              "wall_s", "error", "diagnosis")


def write_outputs(out: Path, rows: list[dict[str, Any]], summary: dict[str, Any]) -> None:
    """``runs.csv``, ``summary.json`` and ``cases.md`` in ``out``."""
    with (out / "runs.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(CSV_FIELDS), extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in CSV_FIELDS})
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float))
    lines = ["# Terminal-descent campaign: unsafe and failed runs", "",
             f"{summary['runs']} runs; hazard-free {summary['hazard_free']['count']}, "
             f"lateral < {LATERAL_MAX_MPS} m/s {summary['lateral_ok']['count']}, "
             f"failed {summary['failed']['count']}.", ""]
    bad = [r for r in rows if r["unsafe"]]
    if not bad:
        lines.append("No unsafe or failed run.")
    for r in bad:
        lines.append(f"* run {r['index']} (terrain seed {r.get('terrain_seed')}, Sun "
                     f"{r.get('sun_elevation_deg', math.nan):.1f}°): {r.get('diagnosis', '')}")
    (out / "cases.md").write_text("\n".join(lines) + "\n")


def run_campaign(campaign: TerminalCampaign, *, runs: int, seed: int, out: Path,
                 workers: int = 2, resume: bool = False, nice: int = 10,
                 progress: bool = True) -> dict[str, Any]:
    """Run indices 0..runs-1 and write the output folder (module docstring).

    Args:
        campaign: Settings.
        runs: Number of runs.
        seed: Campaign seed.
        out: Output folder.
        workers: Worker processes (0: in this process).
        resume: Keep the runs already in ``out/runs.jsonl``.
        nice: Niceness added in the workers (interactive work keeps a core).
        progress: One line per finished run on stderr.

    Returns:
        The summary (also in ``summary.json``).

    Raises:
        ValueError: runs < 1, or ``out`` holds runs of another campaign (or any runs without
            ``resume``).
    """
    if runs < 1:
        raise ValueError("runs must be at least 1")
    out.mkdir(parents=True, exist_ok=True)
    jsonl, meta_path = out / "runs.jsonl", out / "campaign.json"
    meta = {"campaign": json.loads(json.dumps(asdict(campaign))), "seed": int(seed)}
    done: dict[int, dict[str, Any]] = {}
    if jsonl.exists() and jsonl.stat().st_size:
        if not resume:
            raise ValueError(f"{out} already holds runs; pass --resume or choose another --out")
        old = json.loads(meta_path.read_text()) if meta_path.exists() else None
        if old is not None and old != meta:
            raise ValueError(f"{out} holds a campaign with other settings or seed")
        done = _done_indices(jsonl)
    meta_path.write_text(json.dumps(meta, indent=2))
    todo = [k for k in range(runs) if k not in done]
    cdict = asdict(campaign)
    t0 = time.perf_counter()
    with jsonl.open("a") as f:
        def keep(row: dict[str, Any]) -> None:
            done[row["index"]] = row
            f.write(json.dumps(row, default=float) + "\n")
            f.flush()
            if progress:
                el = time.perf_counter() - t0
                print(f"[{len(done)}/{runs} {el:.0f} s] run {row['index']}: "
                      f"{'UNSAFE ' + row.get('diagnosis', '') if row['unsafe'] else 'ok'} "
                      f"(lat {row.get('v_lateral_mps', math.nan):.3f} m/s, "
                      f"wall {row['wall_s']:.0f} s)", file=sys.stderr, flush=True)

        if workers <= 0:
            _init_worker(cdict, 0)
            for k in todo:
                keep(run_one(cdict, seed, k))
        elif todo:
            ctx = mp.get_context("spawn")
            with ctx.Pool(workers, initializer=_init_worker, initargs=(cdict, nice),
                          maxtasksperchild=None) as pool:
                for row in pool.imap_unordered(_task, [(cdict, seed, k) for k in todo]):
                    keep(row)
    rows = [done[k] for k in sorted(done) if k < runs]
    summary = summarise(rows, campaign, seed)
    summary["wall_s"] = time.perf_counter() - t0
    summary["workers"] = workers
    write_outputs(out, rows, summary)
    return summary


def main(argv: list[str] | None = None) -> int:
    """``python -m groundops._terminal_campaign``."""
    p = argparse.ArgumentParser(prog="python -m groundops._terminal_campaign",
                                description="terminal descents with the LDS cameras in the loop "
                                "over random terrain seeds")
    p.add_argument("--runs", type=int, required=True)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--seed", type=int, default=0, help="campaign seed")
    p.add_argument("--workers", type=int, default=2, help="processes (0: in this one)")
    p.add_argument("--render-px", type=int, default=256, help="LDS frame size, px")
    p.add_argument("--resume", action="store_true")
    args = p.parse_args(argv)
    c = TerminalCampaign(render_px=args.render_px)
    try:
        s = run_campaign(c, runs=args.runs, seed=args.seed, out=args.out,
                         workers=args.workers, resume=args.resume)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({k: s[k] for k in ("runs", "hazard_free", "lateral_ok", "failed",
                                         "all_ok", "wall_s")}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
