"""Shared flight harness of the descent tests (no tests here): the ``pdi`` scenario (the S4
rehearsal flown through the pre-descent sequence by the ground's plan, see
:mod:`onboard_sim.descent_scenarios`), then a run to touchdown that records what the tests check.

The lander is the project's paper-class vehicle (210 kg dry, ≈ 450 kg at PDI,
:mod:`onboard_sim.mass_properties`); the OD state the pre-descent loads is the truth plus one draw
of the paper's OD errors (the scenario's draw, or another seed), or the truth itself for a
nominal run.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np
import pytest

from onboard_sim.environment import R_MOON_M
from onboard_sim.frames import norm, unit
from onboard_sim.scenarios import build_scenario
from onboard_sim.spacecraft import Spacecraft
from onboard_sim.terrain import default_site

SCENARIO_OD = "scenario"
"""``od_seed`` value: keep the scenario's own OD error draw."""


def pdi_spacecraft(od_seed: int | str | None = SCENARIO_OD, seed: int = 0) -> Spacecraft:
    """The ``pdi`` scenario with ``seed``, its OD error drawn from ``od_seed`` (None: perfect)."""
    scen_seq, _ = np.random.SeedSequence(seed).spawn(2)
    init = build_scenario("pdi", np.random.Generator(np.random.PCG64(scen_seq)))
    if od_seed != SCENARIO_OD:
        init = replace(init, extras={**init.extras, "od_seed": od_seed})
    return Spacecraft.from_init(init, seed)


class CycleSample(NamedTuple):
    """One FSW cycle of a recorded descent: what the thrust and mass tests check."""

    t_s: float
    phase: str
    me_on: bool
    """Main-engine valve commanded on for the cycle."""
    inner_partial: int
    """Inner-ring RCTs with an on-time strictly inside the cycle (pulsed)."""
    inner_on_ns: int
    """Total inner-ring on-time of the cycle, ns."""
    clearance_m: float
    """Terminal filter footpad clearance (``tdd_alt_m``), m; NaN before the filter starts."""
    mass_est_kg: float
    mass_true_kg: float
    cm_err_m: float
    """|onboard CoM estimate − truth CoM (slosh included)|, structural frame, m."""


@dataclass
class FlightRecord:
    """What a run to touchdown recorded."""

    events: list = field(default_factory=list)
    phase_t_s: dict = field(default_factory=dict)
    phase_truth: dict = field(default_factory=dict)
    touchdown: dict | None = None
    truth_end: dict | None = None
    tm_end: dict | None = None
    samples: list = field(default_factory=list)
    cycles: list = field(default_factory=list)
    """A :class:`CycleSample` per FSW cycle in Descent mode."""
    range_checks: list = field(default_factory=list)
    """``(t, LLRF_RANGE_CHECK args, truth)``: :func:`site_frame_truth` and :func:`nav_error`
    at the event, and the active LLRF's range then (``llrf_range_m``)."""
    wall_s: float = 0.0
    sim_s: float = 0.0


def site_frame_truth(truth: dict, site) -> dict:
    """Truth altitude above the site sphere, speed, downrange helpers from a truth dict."""
    r = truth["r_BM_I_m"]
    v = truth["v_BM_I_mps"]
    return {"alt_site_m": norm(r) - R_MOON_M - site.elevation_m, "speed_I_mps": norm(v),
            "mass_kg": truth["mass_kg"], "fuel_kg": truth["fuel_kg"], "r": list(r),
            "alt_terrain_m": truth.get("altitude_terrain_m")}


def nav_error(sc: Spacecraft, truth: dict) -> dict:
    """Navigation minus truth: ``nav_err_up_m`` (along the true local vertical), ``nav_err_h_m``
    (horizontal magnitude), m, and ``nav_err_v_mps`` (velocity magnitude); {} without nav."""
    nav = sc.fsw.descent.nav
    if nav is None:
        return {}
    dr = [a - b for a, b in zip(nav.r, truth["r_BM_I_m"])]
    dv = [a - b for a, b in zip(nav.v, truth["v_BM_I_mps"])]
    up_m = sum(a * b for a, b in zip(dr, unit(truth["r_BM_I_m"])))
    return {"nav_err_up_m": up_m, "nav_err_h_m": math.sqrt(max(0.0, norm(dr) ** 2 - up_m ** 2)),
            "nav_err_v_mps": norm(dv)}


def fly(sc: Spacecraft, pdi_obt_ns: int, site, *, max_s: float = 1900.0, hooks=None,
        sample_s: float = 10.0) -> FlightRecord:
    """Run from Descent entry to LANDED (or ``max_s``), recording phases and truth.

    Args:
        hooks: ``[(t_since_pdi_s, callable(sc))]`` run once when the time is reached (faults,
            telecommands).
    """
    import time

    rec = FlightRecord()
    hooks = sorted(hooks or [], key=lambda h: h[0])
    pdi_t = (pdi_obt_ns - sc.epoch_ns) * 1e-9
    wall0 = time.perf_counter()
    t_start = sc.time_ns
    end = sc.time_ns + int(max_s * 1e9)
    fsw_p = sc.fsw_period_ns
    veh = sc.vehicle
    next_sample = 0.0
    desc = sc.fsw.descent
    inner = tuple(spec.index for spec in desc.specs if spec.block == 0)
    while veh.time_ns < end:
        if veh.time_ns % fsw_p == 0:
            t = veh.time_ns * 1e-9
            while hooks and t - pdi_t >= hooks[0][0]:
                hooks.pop(0)[1](sc)
            for name, args in sc.step_fsw():
                rec.events.append((t, name, args))
                if name == "LLRF_RANGE_CHECK":
                    tr = sc.truth()
                    rec.range_checks.append((t, args, {
                        **site_frame_truth(tr, site), **nav_error(sc, tr),
                        "llrf_range_m": sc.telemetry()["llrf_range_m"]}))
                if name == "DESCENT_PHASE":
                    rec.phase_t_s[args["phase"]] = t
                    rec.phase_truth[args["phase"]] = site_frame_truth(sc.truth(), site)
            if sc.mode in ("DESCENT", "LANDED"):
                cmd = sc.fsw.last_command
                on = [cmd.on_time_ns[j] for j in inner]
                cm_t = veh.cm_B_m()
                rec.cycles.append(CycleSample(
                    t, desc.phase.value, bool(cmd.main_engine_on),
                    sum(1 for x in on if 0 < x < fsw_p), sum(on),
                    desc.kf.h if desc.kf.initialised else math.nan, desc.mass_kg,
                    veh.mass.mass_kg, norm([a - b for a, b in zip(desc.cm_B_m, cm_t)])))
            if t >= next_sample:
                next_sample = t + sample_s
                tr = sc.truth()
                tm = sc.telemetry()
                tt = site_frame_truth(tr, site)
                tt.update(nav_error(sc, tr))
                rec.samples.append((t, tt,
                                    {k: tm[k] for k in ("descent_phase", "nav_alt_m",
                                                        "nav_vh_mps", "nav_vv_mps", "t_go_s",
                                                        "thrust_cmd_n", "prop_kg",
                                                        "llrf_valid", "llrf_range_m",
                                                        "tdd_alt_m", "tdd_vv_mps",
                                                        "nav_range_to_target_m")}))
            if sc.mode == "LANDED" and veh.truth()["landed"]:
                break
        veh.step(sc.physics_period_ns)
    rec.wall_s = time.perf_counter() - wall0
    rec.sim_s = (sc.time_ns - t_start) * 1e-9
    rec.truth_end = sc.truth()
    rec.tm_end = sc.telemetry()
    rec.touchdown = rec.truth_end.get("touchdown")
    return rec


def summary(rec: FlightRecord) -> dict:
    """The paper's descent figures from a run (truth, except where named onboard)."""
    t, tr = rec.phase_t_s, rec.phase_truth
    out: dict = {}
    if "BRAKING" in t and "APPROACH" in t:
        out["braking_s"] = t["APPROACH"] - t["BRAKING"]
        r0, r1 = tr["BRAKING"]["r"], tr["APPROACH"]["r"]
        c = sum(a * b for a, b in zip(r0, r1)) / (norm(r0) * norm(r1))
        out["braking_downrange_m"] = R_MOON_M * math.acos(max(-1.0, min(1.0, c)))
        out["speed_ratio_braking"] = tr["APPROACH"]["speed_I_mps"] / tr["BRAKING"]["speed_I_mps"]
        out["alt_pdi_site_m"] = tr["BRAKING"]["alt_site_m"]
    if "APPROACH" in t and "TURN" in t:
        out["approach_s"] = t["TURN"] - t["APPROACH"]
        out["pdi_to_turn_s"] = t["TURN"] - t["BRAKING"]
        out["alt_turn_site_m"] = tr["TURN"]["alt_site_m"]
        out["alt_turn_terrain_m"] = tr["TURN"]["alt_terrain_m"]
    td = rec.touchdown
    if td is not None:
        out.update(v_vertical_mps=td["v_vertical_mps"], v_lateral_mps=td["v_lateral_mps"],
                   rate_dps=math.sqrt(sum(w * w for w in td["rates_dps"])),
                   miss_m=td["miss_m"], stable=td["stable"])
        out["prop_margin_kg"] = rec.truth_end["fuel_kg"]
        out["prop_onboard_kg"] = rec.tm_end["prop_kg"]
        out["nav_range_to_target_m"] = rec.tm_end["nav_range_to_target_m"]
        if "BRAKING" in t:
            out["pdi_to_touchdown_s"] = td["t_ns"] * 1e-9 - t["BRAKING"]
    out["rtf"] = rec.sim_s / rec.wall_s if rec.wall_s > 0 else math.nan
    return out


@functools.lru_cache(maxsize=8)
def flight(od_seed: int | str | None = SCENARIO_OD, llrf_fail_at_s: float | None = None,
           llrf_switch_at_s: float | None = None, seed: int = 0,
           llrf_fault: str = "llrf_silent", llrf2_bias_m: float | None = None
           ) -> tuple[dict, FlightRecord, dict]:
    """A whole descent from the ``pdi`` scenario (cached per arguments: the test files share
    runs).

    Args:
        od_seed: OD error draw (None: perfect OD; ``SCENARIO_OD``: the scenario's).
        llrf_fail_at_s: Fail LLRF 1 (sim control ``llrf_fault``) this long after PDI, s.
        llrf_switch_at_s: Select LLRF 2 by telecommand this long after PDI, s.
        seed: Scenario seed.
        llrf_fault: ``llrf_silent`` (no returns, BIT clean: found only where a return is
            predicted) or ``llrf_failed`` (the unit flags it).
        llrf2_bias_m: Range bias of LLRF 2 from PDI on (sim control ``llrf_bias``), m.

    Returns:
        (what the pre-descent sent, the record, :func:`summary`).
    """
    sc = pdi_spacecraft(od_seed, seed)
    info = sc.init.extras["prepared"]
    hooks = []
    if llrf_fail_at_s is not None:
        hooks.append((llrf_fail_at_s,
                      lambda s: s.inject_fault(llrf_fault, index=1, enabled=True)))
    if llrf2_bias_m is not None:
        hooks.append((0.0, lambda s: s.inject_fault("llrf_bias", index=2, bias_m=llrf2_bias_m)))
    if llrf_switch_at_s is not None:
        hooks.append((llrf_switch_at_s, lambda s: s.select_llrf(2)))
    rec = fly(sc, info["pdi_obt_ns"], default_site(), hooks=hooks)
    rec.events = list(info["events"]) + rec.events
    return info, rec, summary(rec)


def _report(samples, td_run):
    """The touchdown report the descent FSW builds from these cycle samples."""
    from collections import deque

    from onboard_sim.fsw.descent import _AIR_HISTORY, DescentConfig, DescentGnc, _AirSample

    g = DescentGnc.__new__(DescentGnc)      # only the report's state, no vehicle
    g.config, g.period_ns, g._td_run = DescentConfig(), 100_000_000, td_run
    g._air_hist = deque((_AirSample(*s) for s in samples), maxlen=_AIR_HISTORY)
    g._last_air = (math.nan,) * 3
    return g._airborne_sample(DescentConfig().td_persist_cycles + 30)


def test_touchdown_report_skips_the_settling_spike_of_a_pad_on_a_rock():
    """A pad on a rock touches in the very cycle the RCTs cut off: that cycle's gyro carries
    the settling of the pads on the rock's plane (tens of deg/s in one cycle) and is no
    airborne rate; the report is the cycle before (sink 0.30 m/s, 0.05 m/s lateral, 0.1 deg/s)."""
    t = 10**12
    powered = [(t + k * 10**8, 0.30, 0.05, 0.10, 1.62, False) for k in range(10)]
    spike = (t + 10 * 10**8, 0.35, 0.06, 94.6, 1.62 + 3.0, False)    # contact in this cycle
    held = [(t + (11 + k) * 10**8, 0.0, 0.0, 1e-4, 1.62, True) for k in range(3)]
    (vv, vl, rate), t_contact = _report(powered + [spike] + held, td_run=3)
    assert (vv, vl, rate) == (0.30, 0.05, 0.10)
    assert t_contact == spike[0]


def test_touchdown_report_carries_the_free_fall_to_the_contact():
    """RCT cut-off at 0.3 m/s sink, three free-fall cycles at ≈ 0 specific force, contact in the
    fourth: the report is the last free-fall sample's sink plus g·(contact − one cycle − its
    time) = 0 here, its rate and lateral speed."""
    t = 10**12
    powered = [(t + k * 10**8, 0.30, 0.05, 0.10, 1.62, False) for k in range(5)]
    fall = [(t + (5 + k) * 10**8, 0.30 + 0.162 * (k + 1), 0.05, 0.10, 0.01, True)
            for k in range(3)]
    contact = (t + 8 * 10**8, 0.0, 0.0, 3.0, 9.0, True)
    held = [(t + (9 + k) * 10**8, 0.0, 0.0, 1e-4, 1.62, True) for k in range(3)]
    (vv, vl, rate), t_contact = _report(powered + fall + [contact] + held, td_run=3)
    assert vv == pytest.approx(0.30 + 0.162 * 3) and (vl, rate) == (0.05, 0.10)
    assert t_contact == contact[0]
