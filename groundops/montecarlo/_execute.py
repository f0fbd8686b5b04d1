"""Running a campaign: local worker processes or a Dask cluster, a progress bar, resumable
output, the summary, the plots, and the rerun of one run with the rehearsal's telemetry.

Output folder:

* ``runs.jsonl``: one JSON object per finished run (appended as runs finish, so an interrupted
  campaign keeps them; ``--resume`` skips the indices already there);
* ``runs.csv``: the same, one row per run in index order (inputs and results);
* ``summary.json``: campaign, success rate, statistics, ellipses with their empirical fractions
  and binomial checks, worst cases, propellant left against the start mass (fit, dry fraction);
* ``dispersion.png`` (landings with the 68.27 / 95.45 / 99.73 % ellipses), ``touchdown.png``
  (vertical vs lateral speed, body rate), ``propellant.png`` (propellant at the end: histogram,
  and against the start mass).
"""

from __future__ import annotations

import csv
import json
import multiprocessing as mp
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ._campaign import Campaign, evaluate, fly, prepare_run, run_one
from ._stats import LEVELS, binomial_check, ellipses
from .errors import CampaignError


def _init_worker(campaign_dict: dict[str, Any]) -> None:
    # Build the checkpoint once per process before the first run.
    from ._campaign import checkpoint

    c = Campaign.from_mapping(campaign_dict)
    checkpoint(c.start, c.checkpoint_seed, c.rct_failed)


def _task(args: tuple[dict[str, Any], int, int]) -> dict[str, Any]:
    return run_one(*args)


def _done_indices(path: Path) -> dict[int, dict[str, Any]]:
    out: dict[int, dict[str, Any]] = {}
    if path.exists():
        for line in path.read_text().splitlines():
            if line.strip():
                try:
                    row = json.loads(line)
                except json.JSONDecodeError:
                    continue  # a line cut by an interruption
                out[int(row["index"])] = row
    return out


def run_campaign(campaign: Campaign, *, runs: int, seed: int, out: Path,
                 workers: int | None = None, dask_address: str | None = None,
                 resume: bool = False, progress: bool = True,
                 on_row: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Run a campaign and write the output folder.

    Args:
        campaign: What to run.
        runs: Number of runs (indices 0..runs-1).
        seed: Campaign seed (run k uses SeedSequence([seed, k])).
        out: Output folder.
        workers: Local worker processes (default: all cores).
        dask_address: Run on this Dask scheduler instead (``tcp://127.0.0.1:8786``).
        resume: Keep the runs already in ``out/runs.jsonl``.
        progress: Show a progress bar (rate and ETA).
        on_row: Called with each finished row.

    Returns:
        The summary (also written to ``summary.json``).

    Raises:
        CampaignError: The folder holds another campaign's runs and ``resume`` is not set, or
            runs < 1.
    """
    if runs < 1:
        raise CampaignError("runs must be at least 1")
    out.mkdir(parents=True, exist_ok=True)
    jsonl = out / "runs.jsonl"
    meta_path = out / "campaign.json"
    meta = json.loads(json.dumps({"campaign": campaign.as_dict(), "seed": seed}))
    done: dict[int, dict[str, Any]] = {}
    if jsonl.exists() and jsonl.stat().st_size:
        if not resume:
            raise CampaignError(f"{out} already holds runs; pass --resume to continue that "
                                "campaign or choose another --out")
        old = json.loads(meta_path.read_text()) if meta_path.exists() else None
        if old is not None and old != meta:
            raise CampaignError(f"{out} holds a campaign with other settings or seed; "
                                "choose another --out")
        done = _done_indices(jsonl)
    meta_path.write_text(json.dumps(meta, indent=2))
    todo = [k for k in range(runs) if k not in done]
    cdict = campaign.as_dict()
    t0 = time.perf_counter()
    with jsonl.open("a") as f:
        def keep(row: dict[str, Any]) -> None:
            done[row["index"]] = row
            f.write(json.dumps(row) + "\n")
            f.flush()
            if on_row is not None:
                on_row(row)

        for row in _progress(_execute(cdict, seed, todo, workers, dask_address), len(todo),
                             progress):
            keep(row)
    wall = time.perf_counter() - t0
    # Workers finish out of order; the finished table is kept in index order, so a campaign's
    # runs.jsonl is the same bytes however many workers (or which cluster) flew it.
    tmp = jsonl.with_suffix(".jsonl.tmp")
    tmp.write_text("".join(json.dumps(done[k]) + "\n" for k in sorted(done)))
    os.replace(tmp, jsonl)
    rows = [done[k] for k in sorted(done) if k < runs]
    summary = summarise(rows, campaign, seed)
    summary["wall_s"] = wall
    summary["runs_per_s"] = len(todo) / wall if wall > 0 and todo else None
    write_outputs(out, rows, summary)
    return summary


def report_campaign(out: Path, into: Path | None = None) -> dict[str, Any]:
    """Summarise the finished runs of the campaign in ``out`` (running, interrupted or done)
    without running anything: the summary, table and plots of those runs, written to
    ``into`` (default ``out/interim``, so a running campaign's own outputs are not touched).

    Returns:
        The summary, with ``finished_runs`` (how many rows) and ``highest_index``.

    Raises:
        CampaignError: ``out`` holds no campaign (no ``campaign.json``) or no finished run.
    """
    campaign, seed, done = _kept_campaign(out)
    if not done:
        raise CampaignError(f"{out} holds no finished run yet; report again once runs.jsonl "
                            "has rows")
    rows = [done[k] for k in sorted(done)]
    summary = summarise(rows, campaign, seed)
    summary["finished_runs"] = len(rows)
    summary["highest_index"] = rows[-1]["index"]
    dest = into if into is not None else out / "interim"
    dest.mkdir(parents=True, exist_ok=True)
    write_outputs(dest, rows, summary)
    return summary


def verify_runs(out: Path, indices: list[int]) -> list[dict[str, Any]]:
    """Fly runs of the campaign kept in ``out`` again with this checkout's code, exactly as the
    campaign flew them (no telemetry), and compare each result with its row.

    This is how a kept campaign stays evidence for the code it describes: a change of the flight
    software, the truth models or the dispersions that moves any run shows as a differing row.

    Args:
        out: A campaign's output folder (``campaign.json`` and ``runs.jsonl``).
        indices: Run indices to fly again; each must have a row.

    Returns:
        One entry per index: ``index``, ``identical`` (every key equal, floats to the last
        bit) and ``differences`` (key -> [kept, now]).

    Raises:
        CampaignError: ``out`` holds no campaign, or an index has no row.
    """
    campaign, seed, done = _kept_campaign(out)
    cdict = campaign.as_dict()
    missing = [k for k in indices if k not in done]
    if missing:
        raise CampaignError(f"{out} has no row for run(s) {missing}; verify runs it finished "
                            f"(0..{max(done) if done else -1}, {len(done)} rows)")
    results = []
    for k in indices:
        # Through JSON, as the row was written, so floats compare to the last bit.
        now = json.loads(json.dumps(run_one(cdict, seed, k)))
        kept = done[k]
        diff = {key: [kept.get(key), now.get(key)] for key in sorted(set(kept) | set(now))
                if kept.get(key) != now.get(key)}
        results.append({"index": k, "identical": not diff, "differences": diff})
    return results


def _kept_campaign(out: Path) -> tuple[Campaign, int, dict[int, dict[str, Any]]]:
    """The campaign, seed and finished rows (by index) kept in ``out``.

    Raises:
        CampaignError: ``out`` has no readable ``campaign.json``.
    """
    meta_path = out / "campaign.json"
    if not meta_path.exists():
        raise CampaignError(f"{out} holds no campaign (no campaign.json); give the --out "
                            "folder of a campaign")
    try:
        meta = json.loads(meta_path.read_text())
        campaign, seed = Campaign.from_mapping(meta["campaign"]), int(meta["seed"])
    except (ValueError, KeyError, TypeError) as exc:
        raise CampaignError(f"{meta_path} is not a campaign record ({exc}); restore it from "
                            "git or fly the campaign again into a new --out") from exc
    return campaign, seed, _done_indices(out / "runs.jsonl")


def _execute(cdict: dict[str, Any], seed: int, todo: list[int], workers: int | None,
             dask_address: str | None) -> Iterator[dict[str, Any]]:
    if not todo:
        return
    if dask_address:
        from distributed import Client, as_completed

        with Client(dask_address, timeout="30s") as client:
            futures = client.map(run_one, [cdict] * len(todo), [seed] * len(todo), todo,
                                 pure=False)
            for fut in as_completed(futures):
                yield fut.result()
        return
    n = workers or os.cpu_count() or 1
    if n == 1:
        for k in todo:
            yield run_one(cdict, seed, k)
        return
    ctx = mp.get_context("spawn")
    with ctx.Pool(n, initializer=_init_worker, initargs=(cdict,)) as pool:
        yield from pool.imap_unordered(_task, [(cdict, seed, k) for k in todo])


def _progress(it: Iterator[dict[str, Any]], total: int, show: bool) -> Iterator[dict[str, Any]]:
    if not show or total == 0:
        yield from it
        return
    from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                               TimeElapsedColumn, TimeRemainingColumn)

    with Progress(TextColumn("Monte Carlo"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("{task.fields[rate]} runs/min"), TimeElapsedColumn(),
                  TextColumn("ETA"), TimeRemainingColumn()) as prog:
        task = prog.add_task("runs", total=total, rate="-")
        t0 = time.perf_counter()
        for k, row in enumerate(it, 1):
            rate = 60.0 * k / max(time.perf_counter() - t0, 1e-9)
            prog.update(task, advance=1, rate=f"{rate:.1f}")
            yield row


def summarise(rows: list[dict[str, Any]], campaign: Campaign, seed: int) -> dict[str, Any]:
    """Success rate, statistics, ellipses (with empirical fractions), worst cases."""
    n = len(rows)
    ok = [r for r in rows if r.get("success")]
    landed = [r for r in rows if r.get("landed")]
    s: dict[str, Any] = {"runs": n, "seed": seed, "campaign": campaign.as_dict(),
                         "success": len(ok), "success_rate": len(ok) / n if n else None}
    fails: dict[str, int] = {}
    for r in rows:
        for c in r.get("failed_criteria", []):
            fails[c] = fails.get(c, 0) + 1
    s["failed_criteria"] = fails
    stats = {}
    for key in ("v_vertical_mps", "v_lateral_mps", "rate_dps", "miss_m", "prop_end_kg",
                "approach_end_prop_kg", "approach_end_alt_m", "touchdown_s"):
        vals = np.array([r[key] for r in rows if r.get(key) is not None], float)
        if vals.size:
            stats[key] = {"mean": float(vals.mean()), "std": float(vals.std()),
                          "min": float(vals.min()), "p99": float(np.percentile(vals, 99)),
                          "max": float(vals.max())}
    s["statistics"] = stats
    bounds = [r for r in landed if r["v_lateral_mps"] < 0.5 and r["v_vertical_mps"] < 1.0
              and r["rate_dps"] < 1.0]
    s["touchdown_bounds_fraction"] = len(bounds) / n if n else None
    if len(landed) >= 3:
        e = np.array([r["east_m"] for r in landed])
        nn = np.array([r["north_m"] for r in landed])
        ells, cov = ellipses(e, nn)
        s["ellipses"] = []
        for el in ells:
            inside = int(el.contains(e, nn, cov).sum())
            okb, tol = binomial_check(inside, len(landed), el.p)
            s["ellipses"].append({"p": el.p, "k": el.k, "centre_en_m": el.centre_en_m,
                                  "semi_axes_m": el.semi_axes_m, "angle_deg": el.angle_deg,
                                  "max_distance_from_target_m": el.max_distance_from(0.0, 0.0),
                                  "inside": inside, "fraction": inside / len(landed),
                                  "binomial_tolerance": tol, "binomial_ok": okb})
    worst = {}
    for key in ("miss_m", "v_vertical_mps", "v_lateral_mps", "rate_dps"):
        cand = [r for r in landed if r.get(key) is not None]
        if cand:
            w = max(cand, key=lambda r: r[key])
            worst[key] = {"index": w["index"], "value": w[key]}
    cand = [r for r in rows if r.get("prop_end_kg") is not None]
    if cand:
        w = min(cand, key=lambda r: r["prop_end_kg"])
        worst["prop_end_kg"] = {"index": w["index"], "value": w["prop_end_kg"]}
    s["worst"] = worst
    s["failed_runs"] = [r["index"] for r in rows if not r.get("success")]
    s["propellant_vs_mass"] = propellant_margin(rows, campaign.dispersions.mass_kg)
    return s


def propellant_margin(rows: list[dict[str, Any]], mass_bounds_kg: tuple[float, float]
                      ) -> dict[str, Any] | None:
    """Propellant left at the end against the start mass: a straight-line fit and what it says
    about running dry, beyond what a few hundred runs can show.

    The start-mass dispersion is all propellant (the onboard book-keeping keeps the nominal), so
    the lightest vehicles land with the least. Assumes Gaussian scatter about the line (stated,
    not tested; a model, not a count).

    Args:
        rows: Campaign rows (``mass_kg``, ``prop_end_kg``).
        mass_bounds_kg: The campaign's uniform start-mass range, kg.

    Returns:
        ``slope_kg_per_kg``, ``at_min_mass_kg`` and ``at_max_mass_kg`` (the line at the range's
        ends), ``residual_sd_kg``, ``p_dry`` (fraction of runs expected to end with none left,
        mass uniform over the range), ``runs``; None with fewer than 10 rows.
    """
    from scipy.stats import norm

    pts = [(r["mass_kg"], r["prop_end_kg"]) for r in rows
           if r.get("mass_kg") is not None and r.get("prop_end_kg") is not None]
    if len(pts) < 10:
        return None
    m, p = np.array(pts, float).T
    lo, hi = mass_bounds_kg
    slope, icpt = np.polyfit(m - lo, p, 1)
    sd = float(np.std(p - (icpt + slope * (m - lo)), ddof=2))
    grid = np.linspace(0.0, hi - lo, 401)
    p_dry = float(np.mean(norm.cdf(-(icpt + slope * grid) / sd))) if sd > 0 else \
        float(np.mean(icpt + slope * grid <= 0.0))
    return {"slope_kg_per_kg": float(slope), "at_min_mass_kg": float(icpt),
            "at_max_mass_kg": float(icpt + slope * (hi - lo)), "residual_sd_kg": sd,
            "p_dry": p_dry, "runs": len(pts)}


def _flat(row: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in row.items():
        if isinstance(v, list):
            if v and all(isinstance(x, (int, float)) for x in v):
                for i, x in enumerate(v):
                    out[f"{k}_{i}"] = x
            else:
                out[k] = ";".join(map(str, v))
        else:
            out[k] = v
    return out


def write_outputs(out: Path, rows: list[dict[str, Any]], summary: dict[str, Any]) -> None:
    """runs.csv, summary.json and the plots."""
    flat = [_flat(r) for r in rows]
    keys: list[str] = []
    for r in flat:
        for k in r:
            if k not in keys:
                keys.append(k)
    with (out / "runs.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(flat)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float))
    from ._plots import plot_all

    plot_all(out, rows, summary)


def rerun(campaign: Campaign, seed: int, index: int, out: Path) -> dict[str, Any]:
    """Run ``index`` alone as a rehearsal: the same dispersed spacecraft in a lockstep
    :class:`~groundops.lockstep.LockstepRehearsal` (every TM packet through the ground, an MCAP
    file in ``out/run-<index>/``). The result equals the campaign's row bit for bit (FSW and
    physics do not see the TM services).

    Returns:
        The row, with ``archive`` (the MCAP file).
    """
    from ..lockstep import LockstepRehearsal

    sc, inputs = prepare_run(campaign, seed, index)
    arch = out / f"run-{index:05d}"
    reh = LockstepRehearsal(spacecraft=sc, archive_dir=arch)
    try:
        turn: dict[str, float] | None = None
        end = sc.time_ns + int(campaign.max_flight_s * 1e9)
        landed = False
        ev_seen = 0
        step = 10 * sc.fsw_period_ns
        while sc.time_ns < end:
            # The same chunks as the campaign's loop (Spacecraft.advance ends before the FSW
            # tick at the chunk's end; the scheduler runs through it).
            reh.sim.advance_to(sc.time_ns + step - sc.physics_period_ns)
            reh.ground.commander.check_timeouts()
            evs = reh.ground.store.events
            new = [e for e in evs if e.id > ev_seen]
            if new:
                ev_seen = new[-1].id
            for e in new:
                if e.name == "DESCENT_PHASE" and e.args.get("phase") == "TURN" and turn is None:
                    t = sc.truth()
                    turn = {"prop_kg": t["fuel_kg"], "alt_m": t["altitude_terrain_m"]}
            if sc.mode == "LANDED" and sc.vehicle.truth()["landed"]:
                landed = True
                break
        res = evaluate(sc, turn, landed, campaign.criteria)
        path = reh.ground.archive.path if reh.ground.archive else None
    finally:
        reh.close()
    return {"index": index, "seed": [int(seed), int(index)], **inputs, **res,
            "archive": str(path) if path else None}


def fly_only(campaign: Campaign, seed: int, index: int) -> dict[str, Any]:
    """Run ``index`` exactly as the campaign does (no TM), for comparisons."""
    sc, inputs = prepare_run(campaign, seed, index)
    turn, landed = fly(sc, campaign.max_flight_s)
    return {"index": index, **inputs, **evaluate(sc, turn, landed, campaign.criteria)}


def k_table() -> dict[str, float]:
    """The Mahalanobis radii of the paper's levels."""
    from ._stats import mahalanobis_k

    return {f"{100 * p:.2f}%": mahalanobis_k(p) for p in LEVELS}


__all__ = ["fly_only", "k_table", "rerun", "run_campaign", "summarise", "verify_runs",
           "write_outputs"]
