"""The kept 5000-run descent campaign (``docs/montecarlo_5000/``): its rows meet the issue's
must-show figures, and this checkout's code flies its runs again to the last bit.

The second test is what keeps the kept campaign evidence for main: a change of the flight
software, the truth models or the dispersions that moves a run fails here, and the campaign has
to be flown again (``docs/montecarlo.md``, "The kept campaign").
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from groundops.montecarlo.api import Campaign, summarise, verify_runs

pytestmark = pytest.mark.timeout(900)

KEPT = Path(__file__).resolve().parents[2] / "docs" / "montecarlo_5000"
RUNS = 5000


def _kept(folder: Path = KEPT) -> tuple[dict, list[dict]]:
    meta = json.loads((folder / "campaign.json").read_text())
    rows = [json.loads(x) for x in (folder / "runs.jsonl").read_text().splitlines() if x.strip()]
    return meta, rows


def test_kept_campaign_rows_meet_the_landing_figures() -> None:
    """Every kept row is a distinct run of seed 2026 with the default campaign; over the rows
    kept: the 99.73 % ellipse lies inside 1 km of the target, the touchdown bounds (lateral
    < 0.5 m/s, vertical < 1 m/s, rates < 1 °/s) hold in at least 99.7 % of runs, and each
    ellipse holds its probability's share of landings within the binomial tolerance.

    While the campaign is being flown the folder holds its finished rows (at least
    200, enough for the binomial checks to mean something); a kept ``summary.json`` must be
    the summary of exactly these rows."""
    meta, rows = _kept()
    assert meta["seed"] == 2026
    assert meta["campaign"] == json.loads(json.dumps(Campaign().as_dict()))
    idx = [r["index"] for r in rows]
    assert len(set(idx)) == len(idx) and 0 <= min(idx) and max(idx) < RUNS
    if len(rows) == RUNS:       # the tool writes a finished table in index order
        assert idx == list(range(RUNS))
    assert all(r["seed"] == [2026, r["index"]] for r in rows)
    assert len(rows) >= 200
    s = summarise(rows, Campaign.from_mapping(meta["campaign"]), meta["seed"])
    assert s["touchdown_bounds_fraction"] >= 0.997
    outer = s["ellipses"][-1]
    assert outer["p"] == 0.9973 and outer["max_distance_from_target_m"] < 1000.0
    assert [e["binomial_ok"] for e in s["ellipses"]] == [True, True, True], s["ellipses"]
    kept_summary = KEPT / "summary.json"
    if kept_summary.exists():
        k = json.loads(kept_summary.read_text())
        assert {key: k[key] for key in s} == json.loads(json.dumps(s))


def test_kept_campaign_runs_fly_again_bit_for_bit() -> None:
    """The first kept run and the runs nearest the bounds (least propellant left, hardest
    vertical touchdown, farthest from the target), flown again with this code as the campaign
    flew them: every input and result equal to the kept row."""
    _, rows = _kept()
    landed = [r for r in rows if r.get("landed")]
    picks = {min(r["index"] for r in rows),
             min(landed, key=lambda r: r["prop_end_kg"])["index"],
             max(landed, key=lambda r: r["v_vertical_mps"])["index"],
             max(landed, key=lambda r: r["miss_m"])["index"]}
    res = verify_runs(KEPT, sorted(picks))
    assert [r["differences"] for r in res] == [{} for _ in res], res


RCT_KEPT = KEPT.parent / "montecarlo_rct"
"""Kept campaigns with one RCT failed off and declared before the descent (RCT 0 and RCT 8:
100 runs each; RCT 4: 1000)."""


@pytest.mark.parametrize("name,runs,failed", [("rct0", 100, []), ("rct4", 1000, [785, 833]),
                                              ("rct8", 100, [])])
def test_kept_rct_failure_campaigns_hold_the_figures_the_docs_give(name: str, runs: int,
                                                                   failed: list[int]) -> None:
    """Each kept RCT-failure campaign is ``runs`` runs of seed 2026 with that one RCT failed
    (RCT 4, the case with the least margin, 1000); its kept summary is the summary of its rows
    (the figures in docs/montecarlo.md come from it). Every run met the criteria and landed with
    propellant left except the ones the docs name: of the 1000 RCT-4 runs, run 785 (the
    lightest vehicle, dry before touchdown) and run 833 (1.00005 m/s vertical)."""
    folder = RCT_KEPT / name
    meta, rows = _kept(folder)
    assert meta["seed"] == 2026 and meta["campaign"]["rct_failed"] == [int(name[3:])]
    assert [r["index"] for r in rows] == list(range(runs))
    s = summarise(rows, Campaign.from_mapping(meta["campaign"]), meta["seed"])
    kept = json.loads((folder / "summary.json").read_text())
    assert {key: kept[key] for key in s} == json.loads(json.dumps(s))
    assert s["failed_runs"] == failed and s["success"] == runs - len(failed)
    assert all(r["prop_end_kg"] > 0.0 for r in rows if r["index"] not in failed)


def test_kept_outer_block_failure_campaign_flies_again_bit_for_bit() -> None:
    """The driest run of the RCT-4 campaign (an outer block out; the campaign whose light
    vehicles ran dry before the degraded vertical descent), flown again with this code."""
    folder = RCT_KEPT / "rct4"
    _, rows = _kept(folder)
    driest = min(rows, key=lambda r: r["prop_end_kg"])["index"]
    res = verify_runs(folder, [driest])
    assert res[0]["differences"] == {}, res


def test_the_go_no_go_evidence_of_the_degraded_plans_is_the_kept_campaigns() -> None:
    """``pre_descent`` shows the flight director, at the uplink go/no-go, what the Monte Carlo
    of the degraded plan showed (``groundops.predescent.DEGRADED_EVIDENCE``); those counts are
    the kept campaigns' (outer block: RCT 0 and RCT 4; inner pair: RCT 8), the outer block's
    dry run is stated, and the inner pair's stated propellant floor holds in its rows."""
    from groundops.predescent import DEGRADED_EVIDENCE, degraded_outlook

    def kept(name: str) -> dict:
        return json.loads((RCT_KEPT / name / "summary.json").read_text())

    outer = [kept("rct0"), kept("rct4")]
    assert DEGRADED_EVIDENCE["outer"][:2] == (sum(s["success"] for s in outer),
                                             sum(s["runs"] for s in outer))
    assert "1 of 1000" in DEGRADED_EVIDENCE["outer"][2]     # the dry run, stated at the go/no-go
    inner = kept("rct8")
    assert DEGRADED_EVIDENCE["inner"][:2] == (inner["success"], inner["runs"])
    assert inner["statistics"]["prop_end_kg"]["min"] >= 2.5
    assert "1098 of 1100" in degraded_outlook(1 << 4) and "100 of 100" in degraded_outlook(1 << 9)
    assert degraded_outlook(0) is None
