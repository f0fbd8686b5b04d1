"""Contingency: recover from Safe mode back to NORMAL (Sun pointing)."""

from __future__ import annotations

from groundops.api import (
    ProcedureCommandFailed,
    all_of,
    branch,
    equals,
    greater_than,
    less_than,
    log,
    send,
    sleep,
    step,
    tm,
    verify,
    wait_for,
    within,
)

HEADER = {
    "title": "Safe mode recovery",
    "purpose": "From SAFE (Sun acquisition and hold on the analog Sun sensors): diagnose the "
               "entry, wait until Safe mode holds the Sun with low rates and the star sensor "
               "gives an attitude (the NORMAL entry conditions), command NORMAL and verify "
               "that the vehicle Sun-points and stays in NORMAL.",
    "preconditions": ["SAFE mode", "the cause of the Safe entry is gone (a transient, or "
                      "the faulty unit isolated)"],
    "status": "draft",
    "kind": "contingency",
    "scenario": "lunar-orbit",
}


def _rates_below(limit_dps: float):  # noqa: ANN202 - a Predicate
    return all_of(*(within(f"rate_{a}_dps", -limit_dps, limit_dps) for a in "xyz"))


def main(sun_angle_max_deg: float = 10.0, rate_max_dps: float = 0.5,
         acquire_timeout_s: float = 900.0, settle_s: float = 20.0,
         normal_hold_s: float = 60.0) -> dict:
    """Recover NORMAL.

    Args:
        sun_angle_max_deg: Sun angle on the CASS to accept before commanding NORMAL, deg
            (NORMAL refuses above 30 deg while FDIR SUN_SAFE is on).
        rate_max_dps: Largest body rate per axis before commanding NORMAL, deg/s (NORMAL
            refuses above 1 deg/s).
        acquire_timeout_s: Longest wait for Safe mode to acquire and hold the Sun, onboard s.
        settle_s: The conditions must still hold this long later (persistence), onboard s.
        normal_hold_s: NORMAL and Sun pointing must hold this long after the transition, s.

    Returns:
        ``{"cause": ..., "attempts": n}``.
    """
    step("Diagnose")
    verify(equals("gnc_mode", "SAFE"))
    sun, ssu = tm("sun_valid"), tm("ssu_valid")
    log(f"SAFE: Sun {'seen' if sun else 'not seen'} (angle {tm('sun_angle_deg')} deg), "
        f"rates {tm('rate_x_dps')}, {tm('rate_y_dps')}, {tm('rate_z_dps')} deg/s, star sensor "
        f"{'valid' if ssu else 'invalid'}, sequencer {tm('dvs_state')}, FDIR Sun "
        f"{tm('fdir_sun_enabled')}, battery {tm('battery_soc_pct')} %")
    cause = "sun_search" if not sun else "sun_hold"
    branch(cause)
    if tm("dvs_state") not in ("IDLE", "COMPLETE", "ABORTED"):
        log("a Delta-V sequence is still listed: it is aborted by the mode change")

    step("Wait for Safe mode to hold the Sun")
    ready = all_of(equals("gnc_mode", "SAFE"), equals("sun_valid", True),
                   less_than("sun_angle_deg", sun_angle_max_deg), _rates_below(rate_max_dps))
    wait_for(ready, acquire_timeout_s)

    step("Clear the NORMAL entry conditions")
    # NORMAL needs a star-sensor attitude within the last 60 s and low rates.
    wait_for(equals("ssu_valid", True), 300.0)
    sleep(settle_s)
    wait_for(all_of(ready, equals("ssu_valid", True)), acquire_timeout_s)
    verify(greater_than("battery_soc_pct", 20.0))     # above the critical limit

    step("Command NORMAL")
    attempts = 0
    while True:
        attempts += 1
        try:
            send("SET_MODE", mode="NORMAL")
            break
        except ProcedureCommandFailed as exc:
            if attempts >= 2:
                raise
            branch("normal_refused")
            log(f"NORMAL refused ({exc}); waiting for the entry conditions again")
            sleep(30.0)
            wait_for(all_of(ready, equals("ssu_valid", True)), acquire_timeout_s)
    wait_for(equals("gnc_mode", "NORMAL"), 5.0)

    step("Verify Sun pointing")
    pointing = all_of(equals("gnc_mode", "NORMAL"), less_than("att_err_deg", 15.0),
                      less_than("sun_angle_deg", 15.0))
    wait_for(pointing, 300.0)
    held = 0.0
    while held < normal_hold_s:
        sleep(10.0)
        held += 10.0
        verify(pointing)
    log(f"NORMAL, Sun pointing held {held:.0f} s (attitude error {tm('att_err_deg')} deg)")
    return {"cause": cause, "attempts": attempts}
