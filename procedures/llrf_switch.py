"""Contingency: the active LLRF failed; make the other one active."""

from __future__ import annotations

import math

from groundops.api import (
    ProcedureError,
    all_of,
    branch,
    equals,
    log,
    one_of,
    send,
    step,
    tm,
    verify,
    wait_for,
)

HEADER = {
    "title": "LLRF switch",
    "purpose": "The active long-range laser rangefinder gives no valid range (LLRF_INVALID, or "
               "unhealthy): confirm the failure, make sure the other unit is healthy and "
               "powered, select it, and verify that llrf_active and llrf_valid recover. "
               "Usable before PDI and during the descent (no autonomous switch onboard).",
    "preconditions": ["NORMAL (pre-descent) or DESCENT mode", "the LLRFs were checked out",
                      "the other LLRF is healthy"],
    "status": "draft",
    "kind": "contingency",
    "scenario": "pdi",
}


def main(failed_index: int | None = None, valid_timeout_s: float = 60.0,
         require_valid: bool = True) -> dict:
    """Switch LLRFs.

    Args:
        failed_index: The unit that failed (1 or 2); default the active one.
        valid_timeout_s: Longest wait for a valid range from the new unit, onboard s (it
            ranges once the terrain is within its 16 km).
        require_valid: Wait for a valid range (False before PDI, out of range).

    Returns:
        ``{"from": failed, "to": new}``.
    """
    step("Diagnose the active LLRF")
    verify(one_of("gnc_mode", ["NORMAL", "DESCENT"]))
    active = int(tm("llrf_active"))
    failed = active if failed_index is None else int(failed_index)
    if failed not in (1, 2):
        raise ProcedureError(f"failed_index must be 1 or 2, got {failed_index!r}")
    other = 3 - failed
    log(f"active LLRF {active}: valid {tm('llrf_valid')}, healthy LLRF 1 "
        f"{tm('llrf1_healthy')}, LLRF 2 {tm('llrf2_healthy')}")
    if failed != active:
        # Nothing to switch: the failed unit is the standby one.
        branch("standby_failed")
        log(f"LLRF {failed} is the standby unit; LLRF {active} stays active")
        return {"from": active, "to": active}

    step("Check the other LLRF")
    verify(equals(f"llrf{other}_healthy", True))
    send("LLRF_POWER", index=other, on=True)     # already on after the checkout: harmless

    step("Select the other LLRF")
    send("LLRF_SELECT", index=other)
    wait_for(all_of(equals("llrf_active", other), equals(f"llrf{other}_healthy", True)), 5.0)

    step("Verify the new LLRF ranges")
    # The new unit can only range once the terrain is within its 16 km: its in-flight PSPO
    # range check having passed (a finite residual) says it already has. A unit that fails
    # itself early in Braking (built-in test) is switched before any return is expected; the
    # onboard range check then checks the new unit's first returns.
    in_range = math.isfinite(float(tm(f"llrf{other}_residual_m")))
    if require_valid and in_range:
        wait_for(equals("llrf_valid", True), valid_timeout_s)
        log(f"LLRF {other} active and ranging: {float(tm('llrf_range_m')):.0f} m")
    else:
        why = "not asked" if not require_valid else "the terrain is not yet within range"
        log(f"LLRF {other} active; valid ranges not awaited ({why}): llrf_valid "
            f"{tm('llrf_valid')}")
    verify(all_of(equals("llrf_active", other), one_of("gnc_mode", ["NORMAL", "DESCENT"])))
    return {"from": failed, "to": other}
