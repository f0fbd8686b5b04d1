"""RCT contingency of the landing: a thruster failing in Braking, flown end to end in lockstep.

The flight software declares the failed RCT itself (thruster FDIR) and recovers; the landing
procedure's descent monitoring takes its ``rct_failure`` branch, verifies the recovery and the
vehicle lands within the paper's envelope. ≈ 30 s of CPU (one landing from the pre-descent
checkpoint).
"""

from __future__ import annotations

from typing import Any

import pytest

from groundops.api import LockstepRehearsal

pytestmark = pytest.mark.timeout(600)

FAIL_INDEX = 9
"""Inner-ring RCT 9 (its partner is RCT 13)."""
FAIL_AFTER_BRAKING_S = 150.0


def _fail_in_braking(reh: LockstepRehearsal) -> None:
    """Fail RCT 9 off (truth) 150 s after the Braking phase starts."""
    sc = reh.sim.spacecraft
    advance = reh.advance_cycles
    state: dict[str, Any] = {"braking_ns": None}

    def advance_and_fail(count: int = 1) -> None:
        advance(count)
        if state["braking_ns"] is None:
            if sc.telemetry()["descent_phase"] == "BRAKING":
                state["braking_ns"] = sc.time_ns
        elif sc.time_ns - state["braking_ns"] >= FAIL_AFTER_BRAKING_S * 1e9 \
                and not sc.active_faults():
            sc.inject_fault("thruster_failed_off", index=FAIL_INDEX)

    reh.advance_cycles = advance_and_fail  # type: ignore[method-assign]


def test_landing_with_an_inner_rct_failed_in_braking_takes_the_rct_failure_branch(
        procedure) -> None:
    run = procedure("landing", setup=_fail_in_braking)
    assert run.state == "completed", run.error
    assert "rct_failure" in run.branches
    reh = run.rehearsal
    decl = [e.args for e in reh.ground.store.events if e.name == "THRUSTER_DECLARED"]
    assert decl == [{"index": FAIL_INDEX, "failed": True, "autonomous": True,
                     "reason": "NO_FIRING"}]
    assert not [e for e in reh.ground.store.events if e.name == "BLOCK_SWITCH"]
    vals = reh.ground.store.values
    assert vals["thr_failed_mask"].value == 1 << FAIL_INDEX
    assert vals["gnc_mode"].value == "LANDED"
    td = reh.ground.last_truth["touchdown"]
    assert td["v_vertical_mps"] < 1.0 and td["v_lateral_mps"] < 0.5 and td["stable"], td
    labels = [s["label"] for s in run.steps]
    assert "Monitor Braking" in labels


def _outer_failed_before(reh: LockstepRehearsal) -> None:
    """RCT 0 failed off (truth) and declared by the ground before the pre-descent starts."""
    reh.sim.spacecraft.inject_fault("thruster_failed_off", index=0)
    reh.sim.spacecraft.declare_thruster_failed(0, True)
    reh.advance(1.0)


def test_pre_descent_uplinks_the_degraded_plan_for_an_rct_declared_failed(procedure) -> None:
    """With RCT 0 declared failed before the sequence the procedure plans for the 717 N left:
    branch rct_degraded_plan, every uplinked braking row at most 703.4 N (nominal plan up to
    790 N), and Descent mode entered on block 2."""
    from groundops.predescent import available_thrust_n

    run = procedure("pre_descent", params={"seed": 0}, setup=_outer_failed_before)
    assert run.state == "completed", run.error
    assert "rct_degraded_plan" in run.branches and "rct_block1_out" in run.branches
    reh = run.rehearsal
    rows = [c["args"] for c in reh.ground.commander.history(500) if c["name"] == "BRAKING_ROW"]
    assert rows and max(r["thrust_n"] for r in rows) <= available_thrust_n(1) - 14.1
    assert max(r["thrust_n"] for r in rows) > 700.0     # the reduced range is used, not 636 N
    vals = reh.ground.store.values
    assert vals["gnc_mode"].value == "DESCENT" and vals["thr_active_block"].value == 2
