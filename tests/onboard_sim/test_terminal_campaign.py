"""Terminal-descent campaign with the LDS cameras in the loop (:mod:`groundops._terminal_campaign`):
the runner writes its table, summary and case list, a run repeats bit for bit from its seed, and
the terrain swap it relies on (:meth:`onboard_sim.vehicle.Vehicle.replace_terrain`) refuses a
landed vehicle.

Frames are rendered at 128² here (the test budget; the campaign default is 256²): the checkpoint
flight from PDI (≈ 35 s) and three terminal descents (≈ 15 s each on an idle core).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from groundops._terminal_campaign import (
    TerminalCampaign,
    fly_run,
    prepare_run,
    run_campaign,
)
from onboard_sim.errors import ConfigurationError

pytestmark = pytest.mark.timeout(900)   # ~100 s on an idle machine; margin for a loaded one

CAMPAIGN = TerminalCampaign(render_px=128)
SEED = 3


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("terminal")
    summary = run_campaign(CAMPAIGN, runs=2, seed=SEED, out=out, workers=0, progress=False)
    return out, summary


def test_the_runner_writes_the_table_the_summary_and_the_case_list(campaign) -> None:
    """Two runs: ``runs.csv`` has one row per run with the touchdown truth and the footprint
    hazards, different terrain seeds and Sun elevations inside 6-20°; the summary gives each
    fraction with a Clopper-Pearson interval that contains it; ``cases.md`` lists exactly the
    unsafe runs; both runs land (vertical < 1.5 m/s, from ≈ 130 m)."""
    out, s = campaign
    with (out / "runs.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r["index"]) for r in rows] == [0, 1]
    assert rows[0]["terrain_seed"] != rows[1]["terrain_seed"]
    for r in rows:
        assert 6.0 <= float(r["sun_elevation_deg"]) <= 20.0
        assert 100.0 < float(r["start_alt_m"]) < 170.0
        assert r["landed"] == "True" and r["error"] == ""
        assert float(r["v_vertical_mps"]) < 1.5
        assert r["fp_safe"] in ("True", "False") and float(r["fp_slope_deg"]) >= 0.0
        assert r["divert_reason"] in ("SAFE_SPOT", "NO_SPOT", "TOO_FAR", "PROPELLANT")
        assert int(r["lds_solutions"]) > 50          # the cameras were in the loop
    assert s["runs"] == 2
    for key in ("hazard_free", "lateral_ok", "failed"):
        frac, (lo, hi) = s[key]["fraction"], s[key]["ci95"]
        assert lo <= frac <= hi and 0.0 <= lo and hi <= 1.0
    # Clopper-Pearson for 2 of 2: [0.158, 1]
    if s["hazard_free"]["count"] == 2:
        assert s["hazard_free"]["ci95"][0] == pytest.approx(0.1581, abs=1e-4)
    saved = json.loads((out / "summary.json").read_text())
    assert saved["unsafe_indices"] == s["unsafe_indices"]
    md = (out / "cases.md").read_text()
    for k in s["unsafe_indices"]:
        assert f"* run {k} " in md
    assert md.count("* run ") == len(s["unsafe_indices"])


def test_a_run_repeats_bit_for_bit_and_a_landed_vehicle_keeps_its_terrain(campaign) -> None:
    """Run 1 prepared and flown again in this process gives the campaign's touchdown numbers to
    the last bit; swapping the terrain of the landed vehicle is refused."""
    out, _ = campaign
    row = next(json.loads(x) for x in (out / "runs.jsonl").read_text().splitlines()
               if json.loads(x)["index"] == 1)
    sc, inputs = prepare_run(CAMPAIGN, SEED, 1)
    again = {**inputs, **fly_run(sc, CAMPAIGN.max_flight_s)}
    for k in ("terrain_seed", "sun_elevation_deg", "v_vertical_mps", "v_lateral_mps",
              "rate_dps", "tilt_deg", "td_east_m", "td_north_m", "fp_slope_deg",
              "fp_roughness_m", "divert_m", "fuel_end_kg", "lds_err_rms_mps"):
        assert again[k] == row[k], k
    assert math.isfinite(again["v_lateral_mps"])
    with pytest.raises(ConfigurationError, match="touched down"):
        sc.vehicle.replace_terrain(sc.vehicle.terrain, np.random.default_rng(0))
