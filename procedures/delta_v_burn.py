"""Delta-V burn: configure, arm and verify the sequencer for one manoeuvre."""

from __future__ import annotations

import math

from groundops.api import (
    all_of,
    equals,
    event,
    less_than,
    log,
    near,
    onboard_time_s,
    one_of,
    send,
    step,
    tm,
    verify,
    wait_for,
)

HEADER = {
    "title": "Delta-V burn",
    "purpose": "Configure the Delta-V sequencer for one manoeuvre (engine, delta-v, inertial "
               "direction), arm it for an ignition time, and verify the burn, the cut-off and "
               "the return to Sun pointing.",
    "preconditions": ["NORMAL mode", "Delta-V sequencer IDLE, COMPLETE or ABORTED",
                      "attitude error below 15 deg (Sun pointing)"],
    "status": "draft",
    "scenario": "lunar-orbit",
}


def main(dv_mps: float = 1.0, engine: str = "MAIN", dir_I: tuple[float, float, float] | None = None,
         lead_s: float = 300.0, settle_s: float = 20.0, end_mode: str = "DV",
         max_duration_s: float | None = None) -> None:
    """Fly one burn.

    Args:
        dv_mps: Delta-v, m/s.
        engine: MAIN or RCT.
        dir_I: (3,) thrust direction, Moon-centred inertial; default retrograde (the onboard
            orbit velocity reversed).
        lead_s: Ignition this long after the arm command, onboard s (slew and settle fit).
        settle_s: Settling time at burn attitude before ignition, s.
        end_mode: DV (accelerometer) or TIMER.
        max_duration_s: Burn backstop, s; default twice the burn at the engine's thrust.
    """
    step("Check preconditions")
    verify(all_of(equals("gnc_mode", "NORMAL"),
                  one_of("dvs_state", ["IDLE", "COMPLETE", "ABORTED"])))
    if dir_I is None:
        v = [tm("v_BM_I_x_mps"), tm("v_BM_I_y_mps"), tm("v_BM_I_z_mps")]
        n = math.sqrt(sum(x * x for x in v))
        dir_I = (-v[0] / n, -v[1] / n, -v[2] / n)
        log(f"thrust direction: retrograde {dir_I}")
    if max_duration_s is None:
        thrust_n = 460.0 if engine == "MAIN" else 8 * 22.0
        max_duration_s = max(10.0, 2.0 * dv_mps * 600.0 / thrust_n)

    step("Configure the sequencer")
    send("DV_CONFIGURE", engine=engine, dv_mps=dv_mps, dir_x=dir_I[0], dir_y=dir_I[1],
         dir_z=dir_I[2], end_mode=end_mode, max_duration_s=max_duration_s, settle_s=settle_s,
         attitude_ref="INERTIAL")
    wait_for(all_of(equals("dvs_state", "CONFIGURED"), near("dv_cmd_mps", dv_mps, 1e-3)), 5.0)

    step("Arm for ignition")
    send("DV_START", start_obt_s=onboard_time_s() + lead_s)
    wait_for(equals("dvs_state", "ARMED") | equals("dvs_state", "FWD_SLEW"), 10.0)

    step("Burn")
    wait_for(equals("dvs_state", "BURN"), lead_s + 60.0)
    wait_for(event("DV_BURN_END"), max_duration_s + 30.0)

    step("Verify the cut-off and the return to Sun pointing")
    wait_for(equals("dvs_state", "COMPLETE"), 600.0)
    verify(near("dv_accum_mps", dv_mps, max(0.05, 0.02 * dv_mps)))
    wait_for(less_than("att_err_deg", 15.0), 300.0)
    verify(equals("gnc_mode", "NORMAL"))

