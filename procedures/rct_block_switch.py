"""Contingency: a reaction-control thruster failed; fly on the redundant outer block."""

from __future__ import annotations

from groundops.api import (
    ProcedureError,
    all_of,
    bits_set,
    branch,
    equals,
    less_than,
    log,
    not_,
    one_of,
    send,
    sleep,
    step,
    tm,
    verify,
    wait_for,
    within,
)

HEADER = {
    "title": "RCT block switch",
    "purpose": "A thruster is diagnosed failed (e.g. firing without the expected torque): "
               "declare it failed (the flight software hands attitude control to the other "
               "outer block when the thruster is in the active one, and drops an inner-ring "
               "thruster and its partner from Delta-V burns), or select the other block "
               "directly, then verify the active block and that attitude is held without the "
               "failed thruster.",
    "preconditions": ["NORMAL or SAFE mode", "no Delta-V sequence in progress",
                      "the other outer block has no declared failure"],
    "status": "draft",
    "kind": "contingency",
    "scenario": "lunar-orbit",
}


def _block_of(index: int) -> int:
    """Outer block 1 (RCT 0-3), 2 (RCT 4-7), or 0 for the inner ring (8-15)."""
    return 1 if index < 4 else 2 if index < 8 else 0


def main(index: int = 0, declare: bool = True, hold_s: float = 120.0,
         att_err_max_deg: float = 15.0) -> dict:
    """Isolate thruster ``index``.

    Args:
        index: Thruster number 0..15 (0-7 outer ring, 8-15 inner ring).
        declare: Declare it failed (THR_DECLARE_FAILED); False selects the other block
            only (THR_SELECT_BLOCK), e.g. while the diagnosis is still open.
        hold_s: Attitude must hold this long on the new configuration, onboard s.
        att_err_max_deg: Largest attitude error accepted (NORMAL deadband 15 deg), deg.

    Returns:
        ``{"from_block": b0, "to_block": b1, "path": ...}``.
    """
    if not 0 <= int(index) <= 15:
        raise ProcedureError(f"thruster index must be 0..15, got {index!r}")
    index = int(index)
    step("Check the configuration")
    verify(all_of(one_of("gnc_mode", ["NORMAL", "SAFE"]),
                  one_of("dvs_state", ["IDLE", "COMPLETE", "ABORTED"])))
    mode = str(tm("gnc_mode"))
    b0 = int(tm("thr_active_block"))
    blk = _block_of(index)
    other = 3 - b0
    log(f"RCT {index} is in {'block %d' % blk if blk else 'the inner ring'}; active block {b0}; "
        f"attitude error {tm('att_err_deg')} deg")

    if declare:
        step("Declare the thruster failed")
        send("THR_DECLARE_FAILED", index=index, failed=True)
        if blk == b0:
            branch("autonomous_switch")
            wait_for(equals("thr_active_block", other), 5.0)
            log(f"the flight software switched to block {other}")
        elif blk == 0:
            branch("inner_ring")
            log("inner-ring thruster: it and its partner are out of Delta-V burns; the "
                "attitude blocks are unchanged")
            verify(equals("thr_active_block", b0))
        else:
            branch("passive_block")
            log(f"RCT {index} is in the standby block {blk}: block {b0} stays active")
            verify(equals("thr_active_block", b0))
    else:
        step("Select the other block")
        if blk not in (0, b0):
            log(f"RCT {index} is not in the active block: nothing to switch")
            branch("passive_block")
        else:
            branch("commanded_switch")
            send("THR_SELECT_BLOCK", block=other)
            wait_for(equals("thr_active_block", other), 5.0)
    b1 = int(tm("thr_active_block"))

    step("Verify attitude hold")
    hold = all_of(equals("gnc_mode", mode), equals("thr_active_block", b1),
                  less_than("att_err_deg", att_err_max_deg),
                  *(within(f"rate_{a}_dps", -0.5, 0.5) for a in "xyz"))
    unused = not_(bits_set("thr_on_mask", 1 << index))
    wait_for(hold, 120.0)
    held = 0.0
    while held < hold_s:
        sleep(10.0)
        held += 10.0
        verify(hold)
        if blk == b0 and b1 != b0:
            verify(unused)          # the failed thruster is no longer commanded
    log(f"attitude held {held:.0f} s on block {b1} (error {tm('att_err_deg')} deg)")
    return {"from_block": b0, "to_block": b1,
            "path": "declared" if declare else "selected"}
