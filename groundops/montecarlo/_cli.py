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
    p.add_argument("--runs", type=int, required=True, help="number of runs")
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
    from ._execute import rerun, run_campaign

    try:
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
    brief = {k: s.get(k) for k in ("runs", "success", "success_rate",
                                   "touchdown_bounds_fraction", "failed_criteria", "wall_s")}
    brief["ellipses"] = [{k: e[k] for k in ("p", "k", "fraction", "binomial_ok",
                                             "max_distance_from_target_m")}
                         for e in s.get("ellipses", [])]
    print(json.dumps(brief, indent=2))
    print(f"wrote {args.out}/runs.csv, summary.json, dispersion.png, touchdown.png, "
          "propellant.png")
    return 0


def bench_montecarlo(runs: int | None = None) -> Any:
    """Runs per second at 1, 2 and all workers (fresh processes: checkpoint build included
    once per worker, as a campaign pays it)."""
    import platform
    import tempfile

    from ._execute import run_campaign

    n_all = os.cpu_count() or 1
    for w in sorted({1, 2, n_all}):
        n = runs or 2 * w
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            s = run_campaign(Campaign(), runs=n, seed=0, out=Path(d), workers=w, progress=False)
            wall = time.perf_counter() - t0
        yield {"bench": "montecarlo", "figure": f"runs_per_s_{w}_workers",
               "value": round(n / wall, 4), "unit": "runs/s", "runs": n, "wall_s": round(wall, 1),
               "success_rate": s["success_rate"],
               "machine": f"{platform.machine()} {n_all} cpu"}
