"""PCOC image processing: lateral velocity against the truth over 100 open-loop trials, safe
spots checked on the truth terrain, camera switching, telemetry, and a closed-loop Terminal
Descent on the camera pipeline with LDS 1 and SLRF 3 failed.

Open-loop trials (:mod:`groundops._bench_cameras`): 192 × 192 frames here (the test budget;
``groundops bench`` reports the 512 × 512 figures), altitudes 10-120 m log-uniform, Sun 6, 10,
15, 20° from the east, four terrain seeds; per trial 1.2 s of flight at up to 2 m/s lateral,
1-3 m/s sink, 0.25 m/s² lateral acceleration, tilt ≤ 10°, 2 deg/s body rates, with the FSW's
errors (attitude 0.01°, SLRF height 0.1 m, IMU Δv 1 mm/s per cycle).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from groundops._bench_cameras import (
    ssi_trial,
    summarize,
    sun_vector,
    trial_terrain,
    velocity_trials,
)
from groundops.dictionary import load as load_dictionary
from onboard_sim.cameras import CameraConfig, CameraIntrinsics, LdsCameraConfig, TerrainScene
from onboard_sim.fsw.vision import FrameGeometry, VisionConfig, VisionPipeline

REQUIREMENT_MPS = 0.1
"""Paper: lateral-velocity error ≤ 0.1 m/s."""


@pytest.fixture(scope="module")
def trials():
    return velocity_trials(n=100, size=192, seeds=(1, 2, 3, 4),
                           elevations=(6.0, 10.0, 15.0, 20.0))


@pytest.mark.timeout(400)   # ~40 s on an idle core; margin for a loaded machine
def test_lateral_velocity_error_within_the_requirement(trials) -> None:
    """Over 100 trials (≥ 400 solutions), the error magnitude's RMS and 99th percentile are
    within 0.1 m/s; no per-axis bias beyond 0.02 m/s;
    every trial gives solutions and at most one invalid solution per trial (the first frame,
    which has no keyframe). At 192 × 192 the measured RMS is ≈ 0.02 m/s and the p99
    ≈ 0.05 m/s."""
    s = summarize(trials)
    print(f"\nvelocity error over {len(trials)} trials, {s['n_solutions']} solutions: "
          f"RMS {s['rms_mps']:.4f} m/s, p99 {s['p99_mps']:.4f} m/s, max {s['max_mps']:.4f} m/s, "
          f"bias ({s['bias_e_mps']:+.4f}, {s['bias_n_mps']:+.4f}) m/s")
    assert len(trials) == 100 and s["n_solutions"] >= 400
    assert s["rms_mps"] <= REQUIREMENT_MPS and s["p99_mps"] <= REQUIREMENT_MPS
    assert max(abs(s["bias_e_mps"]), abs(s["bias_n_mps"])) < 0.02
    assert s["trials_with_solution"] == 100
    assert all(t.invalid <= 1 for t in trials)
    alts = [t.altitude_m for t in trials]
    assert min(alts) < 15.0 and max(alts) > 90.0
    assert {round(t.sun_elevation_deg) for t in trials} == {6, 10, 15, 20}


def test_safe_spots_are_hazard_free_on_the_truth() -> None:
    """SSI from 45-80 m with the vehicle above a boulder (the point under it unsafe): in every
    trial a spot is found within 20 m and the truth terrain under its 3 m footprint has no
    boulder, slope ≤ 12° and roughness ≤ 0.25 m; the divert is within 20 m."""
    out = []
    for seed in (3, 4):
        terr = trial_terrain(seed)
        b = terr.boulders_en
        inner = b[(np.abs(b[:, 0]) < 35) & (np.abs(b[:, 1]) < 35)]
        for el in (6.0, 12.0, 20.0):
            scene = TerrainScene(terr, sun_vector(el), seed=seed)
            rng = np.random.default_rng(seed * 100 + int(el))
            for k in range(3):
                c = inner[k % len(inner), :2] + rng.normal(0.0, 0.5, 2)
                assert not terr.is_safe(*c)
                out.append(ssi_trial(scene, rng, float(rng.uniform(45.0, 80.0)),
                                     centre_en_m=(float(c[0]), float(c[1]))))
    print("\nSSI: " + ", ".join(f"{t.divert_m:.1f} m" for t in out))
    assert len(out) == 18
    assert all(t.found for t in out)
    assert all(t.safe for t in out), [t.hazards for t in out if not t.safe]
    assert all(t.divert_m <= 20.0 for t in out)
    assert all(0.0 < t.result.hazard_fraction < 0.5 for t in out)


class _Frames:
    """A stand-in for ``SensorFrame.lds_frames``: camera 1 failed, camera 2 a fixed image."""

    def __init__(self, img):
        self.img = img
        self.asked: list[int] = []

    def capture(self, index, size=None):
        self.asked.append(index)
        if index == 1:
            return None

        class _I:
            image = self.img
        return _I()


def test_a_failed_camera_switches_to_the_backup_after_three_frames() -> None:
    """LDS 1 delivers nothing: after three frame periods the PCOC reads LDS 2 and reports
    LDS_CAMERA_SWITCH; telemetry shows camera 2 active and LDS 1 unhealthy."""
    vp = VisionPipeline()
    fr = _Frames(np.full((512, 512), 80, np.uint8))
    geom = FrameGeometry(np.eye(3), (0.0, 0.0, 0.0), 50.0)
    for k in range(6):
        vp.cycle(k * 200_000_000, fr, geom, terminal=True)
    assert fr.asked[:3] == [1, 1, 1] and fr.asked[3:] == [2, 2, 2]
    assert vp.events == [("LDS_CAMERA_SWITCH", {"to_camera": 2, "reason": "NO_FRAMES"})]
    tm = vp.telemetry()
    assert tm["lds_camera_active"] == 2 and not tm["lds1_healthy"] and tm["lds2_healthy"]


def test_telemetry_fills_the_lds_packets() -> None:
    """Every LDS / LDS_THUMB parameter comes from the pipeline (or the descent GNC), and the
    packets encode and decode with the thumbnail bytes intact."""
    d = load_dictionary()
    vp = VisionPipeline()
    vp._make_thumb(np.arange(512 * 512, dtype=np.uint32).reshape(512, 512).astype(np.uint8),
                   5, None)
    tm = vp.telemetry()
    tm.update({"lds_valid": True, "lds_vel_e_mps": 0.1, "lds_vel_n_mps": -0.2,
               "lds_spot_e_m": 1.0, "lds_spot_n_m": 2.0})
    for name in ("LDS", "LDS_THUMB"):
        pk = d.packets[name]
        assert {p.name for p in pk.parameters} <= set(tm)
        dec = pk.decode(pk.encode(tm))
        if name == "LDS_THUMB":
            assert bytes.fromhex(dec["lds_thumb_image"][1]) == tm["lds_thumb_image"]
            assert len(dec["lds_hazard_map"][1]) == 2 * 128
        else:
            assert dec["lds_source"][1] == "CAMERAS"


def test_same_inputs_same_solution() -> None:
    """Determinism: two pipelines on the same frames give the same velocity, bit for bit."""
    terr = trial_terrain(1)
    scene = TerrainScene(terr, sun_vector(10.0), seed=1)
    from groundops._bench_cameras import velocity_trial

    a = velocity_trial(scene, np.random.default_rng(5), 40.0, 128, duration_s=0.6)
    b = velocity_trial(scene, np.random.default_rng(5), 40.0, 128, duration_s=0.6)
    assert np.array_equal(a.errors_mps, b.errors_mps) and a.solutions >= 1


# --- closed loop -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def camera_td():
    """The ``terminal`` scenario (perfect OD) on the camera pipeline at 256 × 256 with the
    Sun 10° up, LDS 1 and SLRF 3 failed as Terminal Descent starts; flown to touchdown."""
    from onboard_sim.scenarios import build_scenario
    from onboard_sim.spacecraft import Spacecraft

    intr = CameraIntrinsics(256, 256, 60.0)
    cams = tuple(CameraConfig(c.name, c.position_B_m, intr)
                 for c in LdsCameraConfig().cameras)
    scen_seq, _ = np.random.SeedSequence(0).spawn(2)
    init = build_scenario("terminal", np.random.Generator(np.random.PCG64(scen_seq)))
    init = replace(init, extras={**init.extras, "od_seed": None},
                   vehicle=replace(init.vehicle, lds_source="cameras",
                                   lds_cameras=LdsCameraConfig(cameras=cams,
                                                               sun_elevation_deg=10.0)),
                   fsw=replace(init.fsw, descent=replace(init.fsw.descent, vision=replace(
                       VisionConfig(), intrinsics=intr))))
    sc = Spacecraft.from_init(init, 0)
    before = list(sc.vehicle.lds_cameras.frames_rendered)   # thumbnails of the flight so far
    sc.vehicle.set_camera_failed(1, True)
    sc.inject_fault("slrf_failed", index=3, enabled=True)
    ev, tms = [], []
    t0 = sc.time_ns
    while sc.time_ns - t0 < 150e9:
        for name, args in sc.advance(sc.fsw_period_ns):
            ev.append((name, args))
        tm = sc.telemetry()
        tms.append({k: tm[k] for k in ("descent_phase", "slrf_valid_count", "tdd_alt_m",
                                       "lds_valid", "lds_camera_active")}
                   | {"alt_truth": sc.truth()["altitude_terrain_m"]})
        if sc.mode == "LANDED" and sc.truth()["landed"]:
            break
    return sc, ev, tms, before


@pytest.mark.timeout(600)   # ~60 s on an idle core (the checkpoint flight + 70 s of descent)
def test_camera_pipeline_lands_on_the_backup_camera_with_one_slrf_failed(camera_td) -> None:
    """The PCOC switches to LDS 2 at once and its velocity solutions drive Terminal Descent to
    a touchdown within the paper's bounds (lateral < 0.5 m/s, vertical < 1 m/s), stable, on a
    hazard-free spot of the truth terrain."""
    sc, ev, tms, before = camera_td
    names = [n for n, _ in ev]
    assert ("LDS_CAMERA_SWITCH", {"to_camera": 2, "reason": "NO_FRAMES"}) in ev
    rendered = sc.vehicle.lds_cameras.frames_rendered
    assert rendered[0] == before[0] and before[1] == 0      # LDS 1 silent after its failure
    assert rendered[1] > 100
    assert "SAFE_SPOT" in names and "TOUCHDOWN" in names
    td = sc.truth()["touchdown"]
    assert td["v_lateral_mps"] < 0.5 and td["v_vertical_mps"] < 1.0 and td["stable"]
    assert sc.vehicle.terrain.is_safe(td["east_m"], td["north_m"])
    valid = [t["lds_valid"] for t in tms if t["descent_phase"] in ("TERMINAL",)]
    assert sum(valid) > 0.5 * len(valid)
    k = next(i for i, t in enumerate(tms) if t["lds_camera_active"] == 2)
    assert k <= 15 and all(t["lds_camera_active"] == 2 for t in tms[k:])   # within 1.5 s


def test_a_failed_slrf_is_left_out_of_the_trn_plane(camera_td) -> None:
    """With SLRF 3 failed, at most three SLRFs make the plane (``slrf_valid_count`` ≤ 3), all
    three once the slant ranges are well inside the 100 m range (below 80 m; near acquisition
    a canted beam over a dip can be beyond it), and the terminal filter's pad clearance follows
    the truth within 0.3 m above 2 m."""
    _, _, tms, _ = camera_td
    acq = [t for t in tms if t["descent_phase"] in ("TERMINAL", "VERTICAL")
           and math.isfinite(t["tdd_alt_m"]) and t["slrf_valid_count"] > 0]
    assert acq and all(t["slrf_valid_count"] <= 3 for t in acq)
    low = [t for t in acq if t["alt_truth"] < 80.0]
    assert low and all(t["slrf_valid_count"] == 3 for t in low)
    # truth CoM height above the terrain minus the pads' depth below the CoM (~1.3 m)
    err = [abs(t["tdd_alt_m"] - (t["alt_truth"] - 1.3)) for t in acq if t["tdd_alt_m"] > 2.0]
    assert err and float(np.median(err)) < 0.3
