"""``groundops montecarlo`` and ``groundops bench montecarlo`` (wired into groundops.cli)."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from ._campaign import Campaign
from .errors import CampaignError


def add_parser(sub: Any) -> None:
    """Add the ``montecarlo`` subcommand."""
    p = sub.add_parser("montecarlo", help="descent Monte Carlo campaign (runs, summary, plots)")
    p.add_argument("--runs", type=int, default=None,
                   help="number of runs (needed unless --report)")
    p.add_argument("--seed", type=int, default=0, help="campaign seed")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--workers", type=int, default=None, help="local processes (default: cores)")
    p.add_argument("--dask", metavar="ADDRESS", default=None,
                   help="run on a Dask scheduler (e.g. tcp://127.0.0.1:8786)")
    p.add_argument("--start", choices=["pre-descent", "descent"], default=None,
                   help="where runs start (default: the campaign file's, else descent)")
    p.add_argument("--campaign", type=Path, default=None,
                   help="campaign file (YAML: start, dispersions, criteria)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted campaign")
    p.add_argument("--only", type=int, default=None, metavar="K",
                   help="rerun run K alone as a rehearsal (full telemetry and MCAP file)")
    p.add_argument("--report", action="store_true",
                   help="summarise the finished runs of the campaign in --out (running or "
                        "interrupted) into OUT/interim; runs nothing")
    p.add_argument("--verify", type=int, nargs="+", default=None, metavar="K",
                   help="fly runs K of the campaign in --out again with this code and compare "
                        "each with its row (exit 1 if any differs); runs nothing else")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_montecarlo)


def _campaign(args: argparse.Namespace) -> Campaign:
    c = Campaign.from_file(args.campaign) if args.campaign else Campaign()
    if args.start:
        d = c.as_dict()
        d["start"] = args.start
        c = Campaign.from_mapping(d)
    return c


def cmd_montecarlo(args: argparse.Namespace) -> int:
    """Run a campaign, or one run of it (``--only``)."""
    from ._execute import report_campaign, rerun, run_campaign, verify_runs

    try:
        if args.verify is not None:
            res = verify_runs(args.out, args.verify)
            for r in res:
                print(f"run {r['index']}: " + ("identical" if r["identical"] else
                      "DIFFERS in " + ", ".join(r["differences"])))
            print(json.dumps(res, indent=2))
            return 0 if all(r["identical"] for r in res) else 1
        if args.report:
            s = report_campaign(args.out)
            brief = _brief(s)
            del brief["wall_s"]  # nothing was run
            print(json.dumps(brief | {"finished_runs": s["finished_runs"],
                                      "highest_index": s["highest_index"]}, indent=2))
            print(f"wrote {args.out}/interim/runs.csv, summary.json, dispersion.png, "
                  "touchdown.png, propellant.png")
            return 0
        if args.runs is None:
            raise CampaignError("--runs is needed (how many runs the campaign has)")
        c = _campaign(args)
        if args.only is not None:
            if not 0 <= args.only < args.runs:
                raise CampaignError(f"--only {args.only}: runs are 0..{args.runs - 1}")
            args.out.mkdir(parents=True, exist_ok=True)
            row = rerun(c, args.seed, args.only, args.out)
            print(json.dumps(row, indent=2))
            return 0 if row.get("success") else 1
        s = run_campaign(c, runs=args.runs, seed=args.seed, out=args.out, workers=args.workers,
                         dask_address=args.dask, resume=args.resume,
                         progress=not args.no_progress and sys.stderr.isatty())
    except CampaignError as exc:
        print(f"groundops montecarlo: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: finished runs are kept; continue with --resume", file=sys.stderr)
        return 130
    print(json.dumps(_brief(s), indent=2))
    print(f"wrote {args.out}/runs.csv, summary.json, dispersion.png, touchdown.png, "
          "propellant.png")
    return 0


def _brief(s: dict[str, Any]) -> dict[str, Any]:
    """The summary's headline figures (what the CLI prints)."""
    brief = {k: s.get(k) for k in ("runs", "success", "success_rate",
                                   "touchdown_bounds_fraction", "failed_criteria", "wall_s")}
    brief["ellipses"] = [{k: e[k] for k in ("p", "k", "fraction", "binomial_ok",
                                             "max_distance_from_target_m")}
                         for e in s.get("ellipses", [])]
    fit = s.get("propellant_vs_mass")
    if fit:
        brief["propellant_left_at_min_mass_kg"] = round(fit["at_min_mass_kg"], 2)
        brief["p_dry_estimate"] = fit["p_dry"]
    return brief


def bench_montecarlo(runs: int | None = None) -> Any:
    """Runs per second at 1, 2 and all workers (fresh processes: checkpoint build included
    once per worker, as a campaign pays it).

    Two figures per worker count: ``runs_per_s_W_workers``, the whole campaign's wall time
    (process start, checkpoint builds and the output plots included: what a short campaign
    sees), and ``steady_runs_per_s_W_workers``, the runs after each worker's first one over the
    time between the W-th and the last finished run (what a long campaign converges to; its
    ``projected_5000_s`` is the time for 5000 runs at that rate). Default runs: 4 per worker.
    """
    import platform
    import tempfile

    from ._execute import run_campaign

    n_all = os.cpu_count() or 1
    machine = f"{platform.machine()} {n_all} cpu"
    for w in sorted({1, 2, n_all}):
        n = runs or 4 * w
        done_at: list[float] = []
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            s = run_campaign(Campaign(), runs=n, seed=0, out=Path(d), workers=w, progress=False,
                             on_row=lambda _row: done_at.append(time.perf_counter()))
            wall = time.perf_counter() - t0
        yield {"bench": "montecarlo", "figure": f"runs_per_s_{w}_workers",
               "value": round(n / wall, 4), "unit": "runs/s", "runs": n, "wall_s": round(wall, 1),
               "success_rate": s["success_rate"], "machine": machine}
        if n > w and done_at[-1] > done_at[w - 1]:
            rate = (n - w) / (done_at[-1] - done_at[w - 1])
            yield {"bench": "montecarlo", "figure": f"steady_runs_per_s_{w}_workers",
                   "value": round(rate, 4), "unit": "runs/s", "runs_timed": n - w,
                   "projected_5000_s": round(5000 / rate), "machine": machine}
