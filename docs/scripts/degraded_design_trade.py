"""Fly one degraded-plan design to touchdown: the design trade of docs/descent_interfaces.md.

The seed-0 pre-descent start with one RCT failed off and declared, a perfect OD state, no
dispersion but the start mass and (optionally) the main-engine thrust; the ground's pre-descent
plan is built with the given Approach entry and PDI lead in place of the shipped
``DEGRADED_DESIGNS`` row, then the descent is flown by the flight software.

Usage (about 12 s of CPU each)::

    python docs/scripts/degraded_design_trade.py RCT V_H_MPS LEAD_S MASS_KG [ALT_M [ENGINE_K]]
    python docs/scripts/degraded_design_trade.py 0 780 110 447          # shipped, lightest
    python docs/scripts/degraded_design_trade.py 0 780 105 455 7000 0.97  # heaviest, weak engine

Prints one JSON line: propellant left, touchdown figures, failed criteria.
"""

from __future__ import annotations

import argparse
import copy
import json
from dataclasses import replace

import numpy as np

import groundops.predescent as predescent
from groundops.montecarlo._campaign import Campaign, checkpoint, disperse, evaluate, fly
from onboard_sim.actuators import MainEngine
from onboard_sim.descent_scenarios import fly_predescent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rct", type=int, help="failed RCT (0-7 outer, 8-15 inner)")
    ap.add_argument("v_h_mps", type=float, help="Approach entry horizontal speed, m/s")
    ap.add_argument("lead_s", type=float, help="PDI before the perilune, s")
    ap.add_argument("mass_kg", type=float, help="start mass (447..455), kg")
    ap.add_argument("alt_m", type=float, nargs="?", default=7000.0, help="entry altitude, m")
    ap.add_argument("engine_k", type=float, nargs="?", default=1.0,
                    help="main-engine thrust scale factor")
    a = ap.parse_args()
    row = 1 if a.rct < 8 else 0       # DEGRADED_DESIGNS: inner pair first, outer block second
    designs = list(predescent.DEGRADED_DESIGNS)
    designs[row] = (designs[row][0],
                    predescent.ApproachEntry(alt_m=a.alt_m, v_h_mps=a.v_h_mps, v_r_mps=-20.0),
                    a.lead_s)
    predescent.DEGRADED_DESIGNS = tuple(designs)
    base = Campaign()
    none = Campaign.from_mapping({"dispersions": {
        "position_3sigma_ric_m": [0, 0, 0], "velocity_3sigma_ric_mps": [0, 0, 0],
        "attitude_uniform_deg": 0, "rate_uniform_dps": 0, "mass_kg": [a.mass_kg, a.mass_kg],
        "main_thrust_3sigma": 0, "rct_thrust_3sigma": 0, "isp_3sigma": 0,
        "imu_misalignment_3sigma_urad": 0, "imu_scale_factor_3sigma_ppm": 0,
        "llrf_misalignment_3sigma_deg": 0, "sensor_draws_per_run": False}}).dispersions
    sc = copy.deepcopy(checkpoint("pre-descent", 0, (a.rct,)))
    disperse(sc, np.random.default_rng(0), none)
    if a.engine_k != 1.0:
        me = sc.vehicle.main_engine
        weak = MainEngine(replace(me.spec, thrust_n=me.spec.thrust_n * a.engine_k))
        weak.failed_off, weak.stuck_on = me.failed_off, me.stuck_on
        sc.vehicle.main_engine = weak
    sc.init.extras["od_seed"] = None            # perfect OD
    fly_predescent(sc)
    turn, landed = fly(sc, base.max_flight_s)
    r = evaluate(sc, turn, landed, base.criteria)
    print(json.dumps({"rct": a.rct, "v_h_mps": a.v_h_mps, "lead_s": a.lead_s, "alt_m": a.alt_m,
                      "mass_kg": a.mass_kg, "engine_k": a.engine_k,
                      "prop_end_kg": round(r["prop_end_kg"], 2), "landed": r["landed"],
                      "v_vertical_mps": round(r.get("v_vertical_mps", float("nan")), 3),
                      "miss_m": round(r.get("miss_m", float("nan"))),
                      "turn_prop_kg": round(r.get("approach_end_prop_kg", float("nan")), 2),
                      "failed_criteria": r["failed_criteria"]}))


if __name__ == "__main__":
    main()
