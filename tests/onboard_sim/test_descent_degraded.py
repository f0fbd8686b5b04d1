"""A single RCT failure declared before the descent (paper, "Risk mitigation"): the ground plans
for the thrust it leaves and the vehicle still lands.

An outer RCT failure hands attitude control to the other block and loses the failed block's
thrust (≈ 804 N → ≈ 717 N available); an inner one drops its matched partner too (≈ 760 N).
The ground's plan (:func:`groundops.predescent.plan_design`) then brakes below what is left,
enters the Approach slower and places PDI earlier, and the onboard cuts the main engine lower
(``DescentConfig.me_cutoff_degraded_m``). Cost: ≈ 25 s of CPU (one planned descent from the
pre-descent start, the braking plan solved once).

Measured (scenario seed 0, perfect OD, RCT 0 failed off and declared at the pre-descent
start; every index in docs/descent_interfaces.md): Braking 627 s, Approach 488 s (its D'Souza
command at most 677 N under the 707.5 N ceiling, never saturated), touchdown 0.75 m/s
vertical, 0.06 m/s lateral, 0.12 deg/s, 105 m from the target, 3.9 kg of propellant left
(nominal: 534 s, 501 s, 0.57 m/s, 0.04 m/s, 50 m, 6.6 kg).
"""

from __future__ import annotations

import functools
import math
from dataclasses import replace

import numpy as np
import pytest

from groundops.braking import BrakingError
from groundops.predescent import (
    PDI_BEFORE_PERILUNE_S,
    PLAN_ENTRY,
    PLAN_VEHICLE,
    available_thrust_n,
    plan_design,
)
from onboard_sim.actuators import lander_rct_layout
from onboard_sim.descent_scenarios import fly_predescent
from onboard_sim.fsw.descent import DescentConfig, ThrustManager
from onboard_sim.scenarios import build_scenario
from onboard_sim.spacecraft import Spacecraft
from onboard_sim.terrain import default_site
from test_descent_support import fly, summary

pytestmark = pytest.mark.timeout(600)

FAIL_INDEX = 0
"""Outer RCT 0 (block 1, the active block at the start: attitude control moves to block 2)."""


def _onboard_capacity_n(mask: int) -> float:
    """What the onboard thrust manager can give with the declared failures ``mask``, N."""
    specs = lander_rct_layout()
    cfg = DescentConfig()
    tm = ThrustManager(specs, cfg.me_thrust_n, cfg.offmod_duty, 10)
    failed = {j for j in range(16) if mask >> j & 1}
    off = failed | {specs[j].partner for j in failed if specs[j].block == 0}
    inner = [s.index for s in specs if s.block == 0 and s.index not in off]
    blocks = {b: [s.index for s in specs if s.block == b] for b in (1, 2)}
    active = 2 if failed & set(blocks[1]) else 1
    passive = () if failed & set(blocks[3 - active]) else blocks[3 - active]
    return cfg.me_thrust_n + tm.rct_range_n(inner, blocks[active], passive)


@pytest.mark.parametrize("index", range(16))
def test_ground_thrust_budget_matches_the_onboard_allocation(index: int) -> None:
    """The ground counts the thrust a single failure leaves as the onboard allocates it
    (to 1e-9 N): outer 717.5 N, inner 760.1 N, none 804.1 N."""
    mask = 1 << index
    assert available_thrust_n(mask) == pytest.approx(_onboard_capacity_n(mask), abs=1e-9)
    assert available_thrust_n(mask) == pytest.approx(717.46 if index < 8 else 760.13, abs=0.01)
    assert available_thrust_n(0) == pytest.approx(_onboard_capacity_n(0), abs=1e-9)


def test_no_failure_keeps_the_nominal_plan_inputs() -> None:
    """The Monte Carlo campaign flies the nominal plan: with no failure the design is the very
    PLAN_VEHICLE / PLAN_ENTRY / PDI_BEFORE_PERILUNE_S objects."""
    d = plan_design(0)
    assert d.vehicle is PLAN_VEHICLE and d.entry is PLAN_ENTRY
    assert d.pdi_before_perilune_s == PDI_BEFORE_PERILUNE_S


def test_both_outer_blocks_failed_is_refused() -> None:
    with pytest.raises(BrakingError, match="both outer RCT blocks"):
        plan_design(1 << 0 | 1 << 4)


@functools.lru_cache(maxsize=1)
def _degraded_flight() -> tuple[dict, dict]:
    """RCT ``FAIL_INDEX`` fails off and is declared at the pre-descent start; the pre-descent
    (the ground's plan from TM ``thr_failed_mask``) and the descent are flown to touchdown."""
    scen_seq, _ = np.random.SeedSequence(0).spawn(2)
    init = build_scenario("pre-descent", np.random.Generator(np.random.PCG64(scen_seq)))
    sc = Spacecraft.from_init(replace(init, extras={**init.extras, "od_seed": None}), 0)
    sc.inject_fault("thruster_failed_off", index=FAIL_INDEX)
    sc.declare_thruster_failed(FAIL_INDEX, True)
    info = fly_predescent(sc)
    rec = fly(sc, info["pdi_obt_ns"], default_site())
    return info, summary(rec) | {"block": rec.tm_end["thr_active_block"]}


def test_plan_for_an_outer_failure_respects_the_thrust_left() -> None:
    """The uplinked braking table stays below the thrust an outer block failure leaves, with
    the nominal plan's 14.1 N margin (703.3 N of 717.5 N), and PDI is 110 s before the
    perilune (nominal 70 s)."""
    info, _ = _degraded_flight()
    margin = available_thrust_n(0) - PLAN_VEHICLE.t_max_n
    assert margin == pytest.approx(14.13, abs=0.01)
    assert info["thr_failed_mask"] == 1 << FAIL_INDEX
    assert info["braking_thrust_max_n"] <= available_thrust_n(1 << FAIL_INDEX) - margin + 1e-3
    assert (info["perilune_obt_ns"] - info["pdi_obt_ns"]) / 1e9 == pytest.approx(110.0)


def test_descent_with_an_outer_rct_failed_before_the_plan_lands_within_bounds() -> None:
    _, s = _degraded_flight()
    assert s["block"] == 2
    # The paper's landing envelope (truth).
    assert s["v_vertical_mps"] < 1.0 and s["v_lateral_mps"] < 0.5, s
    assert s["rate_dps"] < 1.0 and s["stable"], s
    assert s["miss_m"] < 1000.0, s
    assert s["prop_margin_kg"] > 0.0, s
    # Measured 627 s and 488 s (module docstring): the plan, not a saturated Approach, flew it.
    assert 560.0 < s["braking_s"] < 700.0 and 400.0 < s["approach_s"] < 600.0, s
    assert math.isfinite(s["pdi_to_touchdown_s"])
