"""Descent Monte Carlo (groundops.montecarlo): ellipse statistics against the χ² closed form,
campaign reproducibility (same seed, resume, local workers vs a local Dask cluster), a run rerun
alone as a rehearsal giving the campaign's result bit for bit, and the output folder."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from groundops.montecarlo.api import (
    Campaign,
    CampaignError,
    binomial_check,
    ellipses,
    mahalanobis_k,
    report_campaign,
    rerun,
    run_campaign,
    run_one,
    summarise,
    verify_runs,
)

pytestmark = pytest.mark.timeout(900)


def test_mahalanobis_radii_are_the_chi2_2_contours() -> None:
    """k = √(−2 ln(1 − p)): 1.515 (68.27 %), 2.448 (95.0 %), 2.486 (95.45 %), 3.439 (99.73 %)."""
    assert mahalanobis_k(0.6827) == pytest.approx(1.515, abs=1e-3)
    assert mahalanobis_k(0.95) == pytest.approx(2.448, abs=1e-3)
    assert mahalanobis_k(0.9545) == pytest.approx(2.486, abs=1e-3)
    assert mahalanobis_k(0.9973) == pytest.approx(3.439, abs=1e-3)
    with pytest.raises(ValueError):
        mahalanobis_k(1.0)


def test_empirical_fraction_inside_each_ellipse_matches_its_probability() -> None:
    """5000 correlated Gaussian landings (fixed seed): the fraction inside each sample-covariance
    ellipse is within the binomial tolerance of its probability, and a 1/2/3-σ scaling would
    fail at 68.27 % and 95.45 %."""
    rng = np.random.default_rng(11)
    cov = np.array([[120.0 ** 2, 0.6 * 120 * 60], [0.6 * 120 * 60, 60.0 ** 2]])
    pts = rng.multivariate_normal([40.0, -25.0], cov, size=5000)
    ells, c = ellipses(pts[:, 0], pts[:, 1])
    for el in ells:
        inside = int(el.contains(pts[:, 0], pts[:, 1], c).sum())
        ok, tol = binomial_check(inside, len(pts), el.p)
        assert ok, (el.p, inside / len(pts), tol)
    # the naive scaling by 1 and 2 standard deviations covers only 39 % and 86 %
    d = pts - pts.mean(axis=0)
    m2 = np.einsum("ij,jk,ik->i", d, np.linalg.inv(c), d)
    for k, p in ((1.0, 0.6827), (2.0, 0.9545)):
        assert not binomial_check(int((m2 <= k * k).sum()), len(pts), p)[0]
    # the major axis follows the correlation
    assert 0.0 < ells[0].angle_deg < 45.0
    assert ells[2].semi_axes_m[0] == pytest.approx(
        mahalanobis_k(0.9973) / mahalanobis_k(0.6827) * ells[0].semi_axes_m[0], rel=1e-12)


SHORT = Campaign.from_mapping({"max_flight_s": 40.0})
"""Runs cut after 40 s of flight: enough to compare trajectories, cheap enough for CI."""


def _rows(out: Path) -> list[dict]:
    return sorted((json.loads(x) for x in (out / "runs.jsonl").read_text().splitlines()),
                  key=lambda r: r["index"])


def test_same_seed_same_table_resume_and_dask(tmp_path: Path) -> None:
    a = run_campaign(SHORT, runs=3, seed=5, out=tmp_path / "a", workers=1, progress=False)
    assert a["runs"] == 3 and (tmp_path / "a" / "runs.csv").exists()
    # interrupted after one run, then resumed: the same table
    run_campaign(SHORT, runs=1, seed=5, out=tmp_path / "b", workers=1, progress=False)
    with pytest.raises(CampaignError, match="--resume"):
        run_campaign(SHORT, runs=3, seed=5, out=tmp_path / "b", workers=1, progress=False)
    run_campaign(SHORT, runs=3, seed=5, out=tmp_path / "b", workers=1, progress=False,
                 resume=True)
    ra, rb = _rows(tmp_path / "a"), _rows(tmp_path / "b")
    assert ra == rb
    assert len({json.dumps(r["dr_ric_m"]) for r in ra}) == 3     # three different draws
    with pytest.raises(CampaignError, match="other settings or seed"):
        run_campaign(SHORT, runs=3, seed=6, out=tmp_path / "b", resume=True, progress=False)
    # a local Dask cluster (worker processes on loopback) gives the same table
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster, Client(cluster):
        run_campaign(SHORT, runs=3, seed=5, out=tmp_path / "d",
                     dask_address=cluster.scheduler_address, progress=False)
    assert _rows(tmp_path / "d") == ra
    # a finished table is kept in index order: the same bytes however the runs were flown
    table = (tmp_path / "a" / "runs.jsonl").read_bytes()
    assert (tmp_path / "b" / "runs.jsonl").read_bytes() == table
    assert (tmp_path / "d" / "runs.jsonl").read_bytes() == table


def test_report_summarises_the_finished_runs_of_an_unfinished_campaign(tmp_path: Path) -> None:
    """An interrupted campaign (two rows and a line cut mid-write): ``--report`` summarises
    the two finished runs into OUT/interim exactly as a campaign of those runs would, and
    leaves the campaign's own folder as it was; a folder without a campaign is refused."""
    full = tmp_path / "full"
    run_campaign(SHORT, runs=3, seed=5, out=full, workers=1, progress=False)
    rows = _rows(full)
    part = tmp_path / "part"
    part.mkdir()
    (part / "campaign.json").write_text((full / "campaign.json").read_text())
    lines = [json.dumps(r) for r in (rows[2], rows[0])]
    (part / "runs.jsonl").write_text("\n".join(lines) + "\n" + lines[0][:40])
    before = sorted(p.name for p in part.iterdir())
    proc = subprocess.run([sys.executable, "-m", "groundops", "montecarlo", "--out", str(part),
                           "--report"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout[:proc.stdout.rindex("}") + 1])["finished_runs"] == 2
    s = json.loads((part / "interim" / "summary.json").read_text())
    expect = summarise([rows[0], rows[2]], SHORT, 5)
    assert s["finished_runs"] == 2 and s["highest_index"] == 2
    assert {k: s[k] for k in expect} == json.loads(json.dumps(expect))
    for f in ("runs.csv", "dispersion.png", "touchdown.png", "propellant.png"):
        assert (part / "interim" / f).stat().st_size > 0
    assert sorted(p.name for p in part.iterdir()) == sorted(before + ["interim"])
    with pytest.raises(CampaignError, match="no campaign"):
        report_campaign(tmp_path / "nothing")


def test_a_run_rerun_alone_as_a_rehearsal_is_bit_identical(tmp_path: Path) -> None:
    """Run 0 flown to touchdown in the campaign, then alone through the lockstep rehearsal
    (TM through the ground, an MCAP file): the same touchdown to the last bit."""
    c = Campaign()
    s = run_campaign(c, runs=1, seed=2, out=tmp_path / "c", workers=1, progress=False)
    row = _rows(tmp_path / "c")[0]
    again = rerun(c, 2, 0, tmp_path / "c")
    for k in ("v_vertical_mps", "v_lateral_mps", "rate_dps", "east_m", "north_m", "miss_m",
              "touchdown_s", "prop_end_kg", "approach_end_prop_kg", "approach_end_alt_m",
              "success"):
        assert again[k] == row[k], k
    assert Path(again["archive"]).exists() and Path(again["archive"]).stat().st_size > 100_000
    for f in ("runs.csv", "summary.json", "dispersion.png", "touchdown.png", "propellant.png"):
        assert (tmp_path / "c" / f).stat().st_size > 0
    summary = json.loads((tmp_path / "c" / "summary.json").read_text())
    assert summary["runs"] == 1 and "worst" in summary and s["success_rate"] in (0.0, 1.0)
    assert row["landed"] and row["v_vertical_mps"] < 1.5 and math.isfinite(row["miss_m"])


def test_campaign_file_errors_are_named() -> None:
    with pytest.raises(CampaignError, match="unknown key"):
        Campaign.from_mapping({"dispersions": {"mass": [1, 2]}})
    with pytest.raises(CampaignError, match="mass_kg"):
        Campaign.from_mapping({"dispersions": {"mass_kg": [100, 200]}})
    with pytest.raises(CampaignError, match="start"):
        Campaign.from_mapping({"start": "orbit"})


def test_each_run_gets_its_own_sensor_realisation_drawn_from_the_filter_covariance() -> None:
    """Without a redraw every run inherits the checkpoint's one attitude-knowledge error (SSU
    updates are off from the pre-descent on, so it stays) and lands on the same offset. The
    redraw: knowledge errors with the estimator's own covariance (sample variances of 400 draws
    within ±25 % of P's diagonal: 3.5σ of a variance estimate from 400 samples), new IMU
    biases with the coast calibration's residual kept, new noise streams and camera bias."""
    import copy

    from groundops.montecarlo._campaign import checkpoint, redraw_sensors
    from onboard_sim.frames import q_conj, q_mul, q_to_rotvec

    sc = copy.deepcopy(checkpoint("descent", 0))
    veh, est, cal = sc.vehicle, sc.fsw.estimator, sc.fsw.descent.calib
    imu = veh.imu
    resid0 = [c - b for c, b in zip(cal.bias_B_mps2, imu.accel_bias_B_mps2)]
    p_diag = np.array([est.P_tt[0], est.P_tt[4], est.P_tt[8],
                       est.P_bb[0], est.P_bb[4], est.P_bb[8]])
    errs, biases, cam_bias = [], set(), set()
    for k in range(400):
        redraw_sensors(sc, np.random.SeedSequence([7, k]))
        th = q_to_rotvec(q_mul(q_conj(tuple(veh.y[6:10])), est.q_BI))
        true_b = [a + c for a, c in zip(imu.gyro_bias_B_rps, imu.gyro_gm_B_rps)]
        errs.append([*th, *(e - t for e, t in zip(est.bias_B_rps, true_b))])
        biases.add(imu.accel_bias_B_mps2)
        cam_bias.add(veh.camera.bias_en_mps)
        resid = [c - b for c, b in zip(cal.bias_B_mps2, imu.accel_bias_B_mps2)]
        assert resid == pytest.approx(resid0, abs=1e-12)
    ratio = np.var(np.array(errs), axis=0) / p_diag
    assert np.all((ratio > 0.75) & (ratio < 1.25)), ratio
    assert len(biases) == 400 and len(cam_bias) == 400
    # the same seed gives the same realisation
    a = copy.deepcopy(sc)
    redraw_sensors(sc, np.random.SeedSequence([7, 3]))
    redraw_sensors(a, np.random.SeedSequence([7, 3]))
    assert sc.fsw.estimator.q_BI == a.fsw.estimator.q_BI
    assert sc.vehicle.imu.rng.standard_normal() == a.vehicle.imu.rng.standard_normal()


def test_verify_flies_kept_rows_again_and_names_what_moved(tmp_path: Path) -> None:
    """``--verify K`` re-flies rows of a kept campaign with this code: identical rows pass; a row
    whose kept result no longer matches is reported with the key that moved and exit 1; an index
    the campaign never finished is refused with the range it has, and a damaged campaign
    record is refused with where to get it back."""
    out = tmp_path / "c"
    run_campaign(SHORT, runs=2, seed=5, out=out, workers=1, progress=False)
    res = verify_runs(out, [1, 0])
    assert [(r["index"], r["identical"], r["differences"]) for r in res] == [
        (1, True, {}), (0, True, {})]
    rows = _rows(out)
    moved = dict(rows[1], prop_end_kg=rows[1]["prop_end_kg"] + 1e-9)  # a last-digits change counts
    (out / "runs.jsonl").write_text(json.dumps(rows[0]) + "\n" + json.dumps(moved) + "\n")
    proc = subprocess.run([sys.executable, "-m", "groundops", "montecarlo", "--out", str(out),
                           "--verify", "0", "1"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1, proc.stderr
    assert "run 0: identical" in proc.stdout and "run 1: DIFFERS in prop_end_kg" in proc.stdout
    with pytest.raises(CampaignError, match=r"no row for run\(s\) \[7\]"):
        verify_runs(out, [7])
    with pytest.raises(CampaignError, match="no campaign"):
        verify_runs(tmp_path / "nothing", [0])
    (out / "campaign.json").write_text('{"campaign": {')     # a record cut mid-write
    with pytest.raises(CampaignError, match="not a campaign record.*restore it from git"):
        verify_runs(out, [0])
    with pytest.raises(CampaignError, match="not a campaign record"):
        report_campaign(out)


def test_an_rct_failure_campaign_flies_the_plan_for_the_thrust_left() -> None:
    """``rct_failed: [0]`` (the paper's design case, an outer RCT out before the descent): the
    runs start from a checkpoint with RCT 0 failed off and declared, block 2 in attitude
    control, and the ground's braking table kept under what the failure leaves (703.3 N of
    717.5 N: the nominal plan's 14.1 N margin); the nominal campaign's settings are unchanged
    (no ``rct_failed`` key, so kept nominal folders still resume). Failures no plan covers and
    indices that are not RCTs are refused with what to give."""
    from groundops.montecarlo._campaign import checkpoint
    from groundops.predescent import PLAN_VEHICLE, available_thrust_n

    c = Campaign.from_mapping({"rct_failed": [0], "max_flight_s": 40.0})
    assert c.as_dict()["rct_failed"] == [0] and c.rct_failed_mask == 1
    assert "rct_failed" not in Campaign().as_dict()
    assert Campaign.from_mapping(json.loads(json.dumps(c.as_dict()))) == c
    row = run_one(c.as_dict(), 5, 0)
    assert row["index"] == 0 and not row["landed"]          # 40 s of Braking flown
    sc = checkpoint("descent", 0, (0,))
    tm = sc.telemetry()
    assert tm["thr_failed_mask"] == 1 and tm["thr_active_block"] == 2 and sc.mode == "DESCENT"
    margin = available_thrust_n(0) - PLAN_VEHICLE.t_max_n
    prepared = sc.init.extras["prepared"]
    assert prepared["thr_failed_mask"] == 1
    assert prepared["braking_thrust_max_n"] <= available_thrust_n(1) - margin + 1e-3
    with pytest.raises(CampaignError, match="both outer RCT blocks"):
        Campaign.from_mapping({"rct_failed": [0, 4]})
    with pytest.raises(CampaignError, match=r"\[16\] are not RCTs"):
        Campaign.from_mapping({"rct_failed": [16]})
    with pytest.raises(CampaignError, match="list of RCT indices"):
        Campaign.from_mapping({"rct_failed": "RCT 3"})


def test_propellant_margin_fit_recovers_a_known_line_and_its_dry_fraction() -> None:
    """Rows drawn from prop = 0.5 + 0.5 (m − 447) kg with 0.5 kg Gaussian scatter, m uniform on
    447..455: the fit gives the line (to 0.02) and the scatter (to 2 %), and the dry fraction
    matches the closed form, the mean over m of Φ(−(0.5 + 0.5 (m − 447)) / 0.5) (0.0104), to
    5 %; it is also the fraction of the drawn rows below zero, to binomial 3σ."""
    from scipy.integrate import quad
    from scipy.stats import norm

    from groundops.montecarlo._execute import propellant_margin

    rng = np.random.default_rng(3)
    m = rng.uniform(447.0, 455.0, 20_000)
    p = 0.5 + 0.5 * (m - 447.0) + rng.normal(0.0, 0.5, m.size)
    rows = [{"mass_kg": float(a), "prop_end_kg": float(b)} for a, b in zip(m, p)]
    fit = propellant_margin(rows, (447.0, 455.0))
    assert fit is not None and fit["runs"] == 20_000
    assert fit["slope_kg_per_kg"] == pytest.approx(0.5, abs=0.02)
    assert fit["at_min_mass_kg"] == pytest.approx(0.5, abs=0.02)
    assert fit["at_max_mass_kg"] == pytest.approx(4.5, abs=0.02)
    assert fit["residual_sd_kg"] == pytest.approx(0.5, rel=0.02)
    exact = quad(lambda x: norm.cdf(-(0.5 + 0.5 * x) / 0.5), 0.0, 8.0)[0] / 8.0
    assert fit["p_dry"] == pytest.approx(exact, rel=0.05)
    assert abs(np.mean(p < 0.0) - exact) < 3.0 * math.sqrt(exact * (1 - exact) / p.size)
    assert propellant_margin(rows[:9], (447.0, 455.0)) is None
