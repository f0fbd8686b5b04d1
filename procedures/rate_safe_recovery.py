"""Contingency: recover from Rate Safe mode (thrusters off after persistent high rates)."""

from __future__ import annotations

from groundops.api import (
    all_of,
    branch,
    equals,
    log,
    send,
    step,
    tm,
    verify,
    wait_for,
    within,
)
from groundops.proc._library import call

HEADER = {
    "title": "Rate Safe recovery",
    "purpose": "From RATE_SAFE (all thrusters off): diagnose the rates, command SAFE so the "
               "Safe-mode law damps them within its 120 s rate-check grace, then recover "
               "NORMAL through the Safe mode recovery (the mode graph allows RATE_SAFE -> "
               "NORMAL directly only when the rates are already low and the Sun and the star "
               "sensor are available).",
    "preconditions": ["RATE_SAFE mode", "the cause of the rates is gone (no thruster stuck "
                      "on: declare it failed first)"],
    "status": "draft",
    "kind": "contingency",
    "scenario": "lunar-orbit",
}


def _rates_below(limit_dps: float):  # noqa: ANN202 - a Predicate
    return all_of(*(within(f"rate_{a}_dps", -limit_dps, limit_dps) for a in "xyz"))


def main(damp_timeout_s: float = 100.0, direct_rate_dps: float = 0.5) -> dict:
    """Recover NORMAL from RATE_SAFE.

    Args:
        damp_timeout_s: Longest wait for SAFE to bring the rates below 1 deg/s, onboard s
            (must stay below the 120 s during which SAFE masks the rate check).
        direct_rate_dps: Rates per axis below which NORMAL is commanded directly, deg/s.

    Returns:
        ``{"path": "direct" | "via_safe", "peak_rate_dps": ...}``.
    """
    step("Diagnose")
    verify(equals("gnc_mode", "RATE_SAFE"))
    rates = [float(tm(f"rate_{a}_dps")) for a in "xyz"]
    peak = max(abs(r) for r in rates)
    log(f"RATE_SAFE: body rates {rates[0]:.2f}, {rates[1]:.2f}, {rates[2]:.2f} deg/s, Sun "
        f"{'seen' if tm('sun_valid') else 'not seen'}, star sensor "
        f"{'valid' if tm('ssu_valid') else 'invalid'}, FDIR rate {tm('fdir_rate_enabled')}")
    direct = (peak < direct_rate_dps and bool(tm("sun_valid")) and bool(tm("ssu_valid"))
              and float(tm("sun_angle_deg")) < 20.0)

    if direct:
        branch("direct_to_normal")
        step("Command NORMAL")
        send("SET_MODE", mode="NORMAL")
        wait_for(equals("gnc_mode", "NORMAL"), 5.0)
        path = "direct"
    else:
        branch("via_safe")
        step("Command SAFE to damp the rates")
        send("SET_MODE", mode="SAFE")
        wait_for(equals("gnc_mode", "SAFE"), 5.0)
        wait_for(_rates_below(1.0), damp_timeout_s)
        log(f"rates damped: {tm('rate_x_dps')}, {tm('rate_y_dps')}, {tm('rate_z_dps')} deg/s")
        step("Recover NORMAL from SAFE")
        call("safe_mode_recovery")
        path = "via_safe"

    step("Verify")
    verify(all_of(equals("gnc_mode", "NORMAL"), _rates_below(1.0)))
    return {"path": path, "peak_rate_dps": peak}
