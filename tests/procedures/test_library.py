"""The procedure library flown end to end against the simulation, in lockstep.

Every library procedure runs unattended (the default policy answers "go" and releases the
critical commands) against a fresh lockstep rehearsal from its scenario; each test checks what
the procedure is for against telemetry, events and the truth: the DOI perilune, the touchdown
speeds, the contingency branch taken and the mode the vehicle ends in.

Cost: ≈ 210 s of CPU for the file (one core; the mission rehearsal flies 4450 s, each of the
two descents ≈ 1800 s, the rest a few hundred seconds each).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import pytest

from groundops.api import LockstepRehearsal, ProcedureRun, approval_problems
from groundops.orbits import elements_from_state
from groundops.proc._library import discover

pytestmark = pytest.mark.timeout(600)

DESCENT_PHASES = ["PRE_DESCENT", "BRAKING", "APPROACH", "TURN", "TERMINAL", "VERTICAL",
                  "FREE_FALL", "LANDED"]
LIBRARY = {"delta_v_burn", "doi", "pre_descent", "descent_monitoring", "llrf_switch",
           "safe_mode_recovery", "rate_safe_recovery", "rct_block_switch", "landing",
           "mission_rehearsal"}


# -- helpers ------------------------------------------------------------------------------------
def _value(reh: LockstepRehearsal, name: str) -> Any:
    return reh.ground.store.values[name].value


def _events(reh: LockstepRehearsal, name: str) -> list[dict[str, Any]]:
    return [e.args for e in reh.ground.store.events if e.name == name]


def _advance_until(reh: LockstepRehearsal, cond: Callable[[], bool], limit_s: float,
                   what: str) -> None:
    t = 0.0
    while not cond():
        assert t < limit_s, f"the vehicle did not reach {what} within {limit_s} s"
        reh.advance(1.0)
        t += 1.0


def _assert_soft_touchdown(reh: LockstepRehearsal) -> dict[str, Any]:
    # The paper's landing envelope: below 1 m/s vertical and 0.5 m/s lateral (truth).
    td = reh.ground.last_truth["touchdown"]
    assert td is not None, "no touchdown in the truth"
    assert td["v_vertical_mps"] < 1.0, td
    assert td["v_lateral_mps"] < 0.5, td
    assert td["miss_m"] < 1000.0, td
    assert td["stable"], td
    return td


def _paths(run: ProcedureRun) -> list[str]:
    # Branches taken, less the touchdown-report flag (the flight software's one-sample in-air
    # rate estimate; the procedure decides on the rates at rest, which these tests check).
    return [b for b in run.branches if b != "touchdown_rate_flag"]


def _failed_llrf1(reh: LockstepRehearsal) -> None:
    # LLRF 1 fails before the checkout and its built-in test flags it (sim control
    # llrf_failed): the checkout, out of range before PDI, sees the BIT fault in the unit's
    # status word.
    reh.sim.spacecraft.inject_fault("llrf_failed", index=1)


def _silent_llrf1(reh: LockstepRehearsal) -> None:
    # LLRF 1 gives no return and its BIT sees nothing (sim control llrf_silent): only the
    # monitoring finds it, where the terrain model predicts a return (in Braking).
    reh.sim.spacecraft.inject_fault("llrf_silent", index=1)


# -- the library --------------------------------------------------------------------------------
def test_every_library_procedure_loads_with_a_header() -> None:
    """Headers are complete; an approved procedure still has the campaign report that approved
    it (procedures/reports/<name>/summary.json), and neither it nor any procedure it calls
    changed since (SHA-256 recorded in that summary)."""
    procs = {p.name: p for p in discover()}
    assert LIBRARY <= set(procs)
    for name in LIBRARY:
        h = procs[name].header
        assert h["status"] in ("draft", "approved") and h["scenario"], name
        assert h["title"] and h["purpose"] and h["preconditions"], name
        if h["status"] == "approved":
            assert approval_problems(procs[name]) == [], name
    assert {n for n in LIBRARY if procs[n].kind == "contingency"} == {
        "llrf_switch", "safe_mode_recovery", "rate_safe_recovery", "rct_block_switch"}


def test_delta_v_burn_delivers_the_commanded_delta_v(procedure) -> None:
    run = procedure("delta_v_burn", seed=1, params={"dv_mps": 1.0})
    assert run.state == "completed", run.error
    reh = run.rehearsal
    assert _events(reh, "DV_BURN_END")[-1]["reason"] == "DV"
    # Accelerometer delta-v of the burn, engine tail-off included (the sequencer cuts early).
    assert abs(_value(reh, "dv_accum_mps") - 1.0) < 0.05
    # Truth: non-gravitational delta-v of the whole run (burn plus attitude control).
    dv = math.sqrt(sum(x * x for x in reh.ground.last_truth["dv_I_mps"]))
    assert abs(dv - 1.0) < 0.1, dv


def test_doi_lowers_the_perilune_to_12_6_km(procedure) -> None:
    run = procedure("doi", seed=1, params={"seed": 1})
    assert run.state == "completed", run.error
    assert run.branches == []
    reh = run.rehearsal
    r = [_value(reh, f"r_BM_I_{a}_m") for a in "xyz"]
    v = [_value(reh, f"v_BM_I_{a}_mps") for a in "xyz"]
    el = elements_from_state(r, v)
    # Onboard two-body apsides: the planner targets a 12.6 km geometric perilune in GRGM1200A;
    # the osculating two-body perilune of that orbit lies ≈ 0.3 km higher.
    assert abs(el.perilune_alt_m - 12_600.0) < 1_000.0, el.perilune_alt_m
    assert abs(el.apolune_alt_m - 100_000.0) < 1_500.0, el.apolune_alt_m
    assert _events(reh, "DV_BURN_END")[-1]["reason"] == "DV"
    # Hohmann 100 km circular -> 12.6 x 100 km: 19.9 m/s impulsive (closed form); the finite
    # 20 s burn needs a little more.
    mu, rm = 4.9028e12, 1_737_400.0
    ra, rp = rm + 100e3, rm + 12.6e3
    hohmann = math.sqrt(mu / ra) - math.sqrt(2 * mu * rp / (ra * (ra + rp)))
    dv_burn = _value(reh, "dv_accum_mps")
    assert abs(dv_burn - hohmann) < 0.03 * hohmann, (dv_burn, hohmann)
    dv = math.sqrt(sum(x * x for x in reh.ground.last_truth["dv_I_mps"]))
    assert abs(dv - dv_burn) < 0.2, (dv, dv_burn)
    assert _value(reh, "gnc_mode") == "NORMAL"


def test_pre_descent_then_descent_monitoring_land_softly(procedure) -> None:
    # landing = pre_descent then descent_monitoring in one run (a campaign's unit).
    run = procedure("landing", params={"seed": 0})
    assert run.state == "completed", run.error
    assert _paths(run) == ["llrf1_selected"]
    reh = run.rehearsal
    labels = [s["label"] for s in run.steps]
    pre = ["Estimate PDI from the latest OD", "Wait for the pre-descent window", "Health checks",
           "Take the OD state and generate the braking profile",
           "Go / no-go for the pre-descent uplink",
           "Uplink the OD state and start inertial navigation",
           "Uplink the braking profile", "Landing target", "Terrain model",
           "Orient to the burn-start attitude", "LLRF power and checkout",
           "Select a healthy LLRF", "Wait for the burn-start attitude",
           "Go / no-go for descent arm", "Star-sensor updates off",
           "Go / no-go for Descent mode"]
    mon = ["Check Descent mode", "Monitor Pre Descent", "Monitor Braking", "Monitor Approach",
           "Monitor Turn", "Monitor Terminal", "Monitor Vertical", "Monitor Free Fall",
           "Confirm touchdown"]
    assert labels == ["Pre-descent", *pre, "Descent", *mon, "Landed"]
    # Every pre-descent step, the arm and Descent mode (bits 0..10).
    assert _value(reh, "predescent_steps") == 0x7FF
    checkouts = {e["index"]: e["healthy"] for e in _events(reh, "LLRF_CHECKOUT")}
    assert checkouts == {1: True, 2: True}
    commit = _events(reh, "BRAKING_PROFILE")[-1]
    assert commit["crc_ok"] is True and commit["rows"] >= 2
    assert [e["phase"] for e in _events(reh, "DESCENT_PHASE")] == DESCENT_PHASES
    holds = [e for e in run.asrun.entries if e.step == "Confirm touchdown"
             and e.kind == "verify"]
    assert len(holds) >= 6          # the wait, then one verification per second held
    assert _value(reh, "gnc_mode") == "LANDED" and _value(reh, "touchdown_detected") is True
    td = _assert_soft_touchdown(reh)
    print(f"\ntouchdown {td['v_vertical_mps']:.2f} m/s vertical, "
          f"{td['v_lateral_mps']:.2f} m/s lateral, miss {td['miss_m']:.0f} m")


def test_pre_descent_selects_llrf2_when_llrf1_fails_its_checkout(procedure) -> None:
    run = procedure("pre_descent", params={"seed": 0}, setup=_failed_llrf1)
    assert run.state == "completed", run.error
    assert run.branches == ["llrf2_selected"]
    reh = run.rehearsal
    checkouts = {e["index"]: (e["healthy"], e["bit_ok"], e["ranged"])
                 for e in _events(reh, "LLRF_CHECKOUT")}
    assert checkouts == {1: (False, False, False), 2: (True, True, False)}
    assert _value(reh, "llrf_active") == 2
    assert _value(reh, "llrf1_healthy") is False and _value(reh, "llrf2_healthy") is True
    assert _value(reh, "gnc_mode") == "DESCENT"
    assert _value(reh, "predescent_steps") == 0x7FF


def test_descent_monitoring_switches_llrf_when_the_active_one_fails(procedure) -> None:
    run = procedure("descent_monitoring", setup=_silent_llrf1)
    assert run.state == "completed", run.error
    assert _paths(run) == ["llrf_switch"]
    reh = run.rehearsal
    assert [e["index"] for e in _events(reh, "LLRF_INVALID")] == [1]
    assert _events(reh, "LLRF_SELECTED")[-1]["index"] == 2
    # llrf_switch ran end to end inside the monitoring, against the real failure: its steps
    # (a standalone run would fly the same steps at the price of another pdi checkpoint).
    labels = [s["label"] for s in run.steps]
    i = labels.index("Diagnose the active LLRF")
    assert labels[i:i + 4] == ["Diagnose the active LLRF", "Check the other LLRF",
                               "Select the other LLRF", "Verify the new LLRF ranges"]
    assert labels[i - 1] == "Monitor Braking"     # LLRF 1 comes into range in Braking
    assert _value(reh, "llrf_active") == 2
    assert _value(reh, "gnc_mode") == "LANDED"
    _assert_soft_touchdown(reh)


def _sun_blind_transient(reh: LockstepRehearsal) -> None:
    sc = reh.sim.spacecraft
    sc.inject_fault("sun_sensors_blind")
    _advance_until(reh, lambda: sc.mode == "SAFE", 30.0, "SAFE")   # 10 s persistence
    sc.inject_fault("sun_sensors_blind", enabled=False)


def test_safe_mode_recovery_returns_to_sun_pointing(procedure) -> None:
    run = procedure("safe_mode_recovery", seed=1, setup=_sun_blind_transient)
    assert run.state == "completed", run.error
    assert run.branches == ["sun_search"]
    reh = run.rehearsal
    assert _events(reh, "SAFE_ENTRY")[0]["reason"] == "SUN_LOST"
    last = _events(reh, "MODE_CHANGE")[-1]
    assert (last["from_mode"], last["to_mode"]) == ("SAFE", "NORMAL")
    assert _value(reh, "gnc_mode") == "NORMAL"
    assert _value(reh, "sun_angle_deg") < 15.0 and _value(reh, "att_err_deg") < 15.0


def _rate_spike(reh: LockstepRehearsal) -> None:
    sc = reh.sim.spacecraft
    sc.inject_fault("rate_spike", axis="y", delta_dps=20.0)
    _advance_until(reh, lambda: sc.mode == "RATE_SAFE", 20.0, "RATE_SAFE")  # 3 s persistence


def test_rate_safe_recovery_goes_through_safe_to_normal(procedure) -> None:
    run = procedure("rate_safe_recovery", seed=1, setup=_rate_spike)
    assert run.state == "completed", run.error
    assert run.branches[0] == "via_safe"
    reh = run.rehearsal
    modes = [(e["from_mode"], e["to_mode"]) for e in _events(reh, "MODE_CHANGE")]
    assert modes == [("NORMAL", "RATE_SAFE"), ("RATE_SAFE", "SAFE"), ("SAFE", "NORMAL")]
    assert _value(reh, "gnc_mode") == "NORMAL"
    assert all(abs(_value(reh, f"rate_{a}_dps")) < 1.0 for a in "xyz")


def _thruster0_failed(reh: LockstepRehearsal) -> None:
    reh.sim.spacecraft.inject_fault("thruster_failed_off", index=0)
    reh.advance(60.0)


@pytest.mark.parametrize("declare,path", [(True, "autonomous_switch"),
                                          (False, "commanded_switch")])
def test_rct_block_switch_moves_attitude_control_to_block_2(procedure, declare, path) -> None:
    run = procedure("rct_block_switch", seed=1, params={"index": 0, "declare": declare},
                    setup=_thruster0_failed)
    assert run.state == "completed", run.error
    assert run.branches == [path]
    reh = run.rehearsal
    assert _value(reh, "thr_active_block") == 2
    assert _events(reh, "BLOCK_SWITCH")[-1]["to_block"] == 2
    assert (_events(reh, "THRUSTER_DECLARED") != []) == declare
    assert _value(reh, "gnc_mode") == "NORMAL" and _value(reh, "att_err_deg") < 15.0
    # RCT 0 (block 1) is not fired once block 2 flies (thr_on_mask bit 0).
    assert not int(_value(reh, "thr_on_mask")) & 1


def test_mission_rehearsal_from_lunar_orbit_to_touchdown(procedure) -> None:
    run = procedure("mission_rehearsal", seed=1, params={"seed": 1})
    assert run.state == "completed", run.error
    assert _paths(run) == ["llrf1_selected"]
    reh = run.rehearsal
    labels = [s["label"] for s in run.steps]
    for expected in ("Descent orbit insertion", "Plan DOI", "Wait for the pre-descent window",
                     "Uplink the braking profile", "Monitor Approach", "Confirm touchdown",
                     "Mission end"):
        assert expected in labels
    assert [e["phase"] for e in _events(reh, "DESCENT_PHASE")] == DESCENT_PHASES
    assert _events(reh, "DV_BURN_END")[0]["reason"] == "DV"
    td = _assert_soft_touchdown(reh)
    print(f"\nmission: touchdown {td['v_vertical_mps']:.2f} m/s vertical, "
          f"{td['v_lateral_mps']:.2f} m/s lateral, miss {td['miss_m']:.0f} m")
