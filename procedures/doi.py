"""Descent orbit insertion: lower the perilune of the 100 x 100 km orbit to 12.6 km."""

from __future__ import annotations

import math

from groundops.api import (
    Predicate,
    all_of,
    branch,
    equals,
    event,
    less_than,
    log,
    near,
    od_state,
    onboard_time_s,
    one_of,
    prompt,
    send,
    step,
    tm,
    verify,
    wait_for,
)

HEADER = {
    "title": "Descent orbit insertion (DOI)",
    "purpose": "Plan DOI with the ground's manoeuvre planner from the latest OD state (finite "
               "burn targeted in GRGM1200A), refresh the onboard orbit, get a go, configure and "
               "arm the Delta-V sequencer, verify the burn and its cut-off, and check the new "
               "orbit's apsides from the onboard state (two-body, ORBIT telemetry).",
    "preconditions": ["NORMAL mode, Sun pointing (attitude error below 15 deg)",
                      "Delta-V sequencer IDLE, COMPLETE or ABORTED",
                      "near-circular 100 km orbit (S3)",
                      "OD state from flight dynamics available"],
    "status": "draft",
    "scenario": "lunar-orbit",
}

_ORBIT_TM = ("r_BM_I_x_m", "r_BM_I_y_m", "r_BM_I_z_m",
             "v_BM_I_x_mps", "v_BM_I_y_mps", "v_BM_I_z_mps")


def onboard_apsides_m(value) -> tuple[float, float]:  # noqa: ANN001 - a TelemetryView or tm
    """Two-body perilune and apolune altitudes of the onboard navigation state.

    Args:
        value: ``value(name)`` giving ORBIT telemetry (frame I, m and m/s).

    Returns:
        (perilune, apolune) altitude above the 1737.4 km sphere, m (NaN without a state).
    """
    from groundops.orbits import elements_from_state

    x = [value(n) for n in _ORBIT_TM]
    if any(v is None or not math.isfinite(float(v)) for v in x):
        return math.nan, math.nan
    try:
        el = elements_from_state([float(v) for v in x[:3]], [float(v) for v in x[3:]])
    except ValueError:        # not an elliptic state
        return math.nan, math.nan
    return el.perilune_alt_m, el.apolune_alt_m


def perilune_near(target_m: float, tol_m: float) -> Predicate:
    """Predicate: the onboard two-body perilune altitude is ``target_m`` ± ``tol_m``."""
    def test(view) -> bool:  # noqa: ANN001
        hp, _ = onboard_apsides_m(view.value)
        return abs(hp - target_m) <= tol_m

    return Predicate(f"the onboard two-body perilune altitude is {target_m / 1e3:.3f} km ± "
                     f"{tol_m / 1e3:g} km", test, _ORBIT_TM)


def main(seed: int = 0, lead_s: float = 300.0, target_perilune_alt_m: float = 12_600.0,
         perilune_tol_m: float = 1_000.0, upload_od: bool = True) -> dict:
    """Fly DOI.

    Args:
        seed: Seed of the OD error draw (rehearsal OD = truth + the paper's OD errors).
        lead_s: Earliest ignition after the OD epoch, onboard s (go/no-go, uplink, slew and
            settle must fit).
        target_perilune_alt_m: Perilune the planner targets (geometric, GRGM1200A), m.
        perilune_tol_m: Accepted difference of the onboard two-body perilune from the target,
            m (the two-body osculating perilune of the truth-field orbit differs by ~0.5 km).
        upload_od: Replace the onboard orbit by the OD state first (NAV_UPLOAD_STATE).

    Returns:
        ``{"dv_mps", "start_obt_s", "perilune_obt_s", "onboard_perilune_alt_m",
        "onboard_apolune_alt_m", "planned_osculating_perilune_alt_m"}`` (empty when no-go).
    """
    from groundops.orbits import kepler_propagate
    from groundops.planner import plan

    step("Check preconditions")
    verify(all_of(equals("gnc_mode", "NORMAL"),
                  one_of("dvs_state", ["IDLE", "COMPLETE", "ABORTED"]),
                  less_than("att_err_deg", 15.0)))
    hp0, ha0 = onboard_apsides_m(tm)
    log(f"onboard orbit before DOI: {hp0 / 1e3:.1f} x {ha0 / 1e3:.1f} km (two-body)")

    step("Get the OD state")
    od = od_state(seed)
    log(f"OD state at {od.t_ns / 1e9:.1f} s: |r| = {math.dist(od.r_I_m, (0, 0, 0)) / 1e3:.1f} km")

    if upload_od:
        step("Refresh the onboard orbit with the OD state")
        # NAV_UPLOAD_STATE is valid at execution: carry the OD to the onboard time it will be
        # executed at (one FSW cycle after now; two-body over < 2 s is exact to mm).
        dt = onboard_time_s() + 0.1 - od.t_ns / 1e9
        r, v = kepler_propagate(od.r_I_m, od.v_I_mps, dt)
        send("NAV_UPLOAD_STATE", r_x_m=float(r[0]), r_y_m=float(r[1]), r_z_m=float(r[2]),
             v_x_mps=float(v[0]), v_y_mps=float(v[1]), v_z_mps=float(v[2]))
        # The next ORBIT packet must show the OD orbit (its two-body perilune to 50 m).
        wait_for(perilune_near(od.elements.perilune_alt_m, 50.0), 5.0)

    step("Plan DOI")
    mass = tm("mass_est_kg")
    man = plan("doi", od, gravity="grgm1200a", target_perilune_alt_m=target_perilune_alt_m,
               min_lead_s=lead_s, mass_kg=float(mass) if mass else None)
    hp_osc = man.elements_after.perilune_alt_m
    log(f"DOI: {man.dv_mps:.3f} m/s {man.engine}, ignition in "
        f"{man.start_obt_ns / 1e9 - onboard_time_s():.0f} s, {man.duration_s:.1f} s burn, "
        f"perilune {man.perilune_alt_m / 1e3:.2f} km in "
        f"{(man.perilune_obt_ns - man.start_obt_ns) / 60e9:.0f} min; osculating after the "
        f"burn {hp_osc / 1e3:.2f} x {man.elements_after.apolune_alt_m / 1e3:.1f} km")

    step("Go / no-go for DOI")
    answer = prompt(f"DOI: {man.dv_mps:.2f} m/s at {man.start_obt_ns / 1e9:.1f} s onboard, "
                    f"predicted perilune {man.perilune_alt_m / 1e3:.2f} km. Go for DOI?",
                    ["go", "no-go"])
    if answer != "go":
        branch("no_go")
        log("DOI not flown (no-go)")
        return {}

    step("Configure the sequencer")
    cfg = man.to_dv_configure_args()
    send("DV_CONFIGURE", **cfg)
    wait_for(all_of(equals("dvs_state", "CONFIGURED"), near("dv_cmd_mps", man.dv_mps, 1e-3)),
             5.0)

    step("Arm for ignition")
    to_ign = man.start_obt_ns / 1e9 - onboard_time_s()
    send("DV_START", **man.to_dv_start_args())
    wait_for(one_of("dvs_state", ["ARMED", "FWD_SLEW", "SETTLE"]), 10.0)

    step("Burn")
    wait_for(equals("dvs_state", "BURN"), to_ign + 30.0)
    verify(equals("me_on", True) if man.engine == "MAIN" else equals("dvs_state", "BURN"))
    wait_for(event("DV_BURN_END", reason="DV"), cfg["max_duration_s"] + 10.0)

    step("Verify the cut-off and the return to Sun pointing")
    # The DVSEQ packet after the cut-off (2 Hz) carries the final accumulated delta-v.
    wait_for(one_of("dvs_state", ["REV_SLEW", "COMPLETE"]), 5.0)
    verify(near("dv_accum_mps", man.dv_mps, max(0.05, 0.02 * man.dv_mps)))
    wait_for(equals("dvs_state", "COMPLETE"), 600.0)
    wait_for(less_than("att_err_deg", 15.0), 300.0)
    verify(equals("gnc_mode", "NORMAL"))

    step("Check the new orbit from the onboard state")
    wait_for(perilune_near(target_perilune_alt_m, perilune_tol_m), 5.0)
    hp, ha = onboard_apsides_m(tm)
    log(f"onboard orbit after DOI: {hp / 1e3:.2f} x {ha / 1e3:.1f} km (two-body); planned "
        f"osculating {hp_osc / 1e3:.2f} km, geometric perilune {man.perilune_alt_m / 1e3:.2f} km "
        f"at {man.perilune_obt_ns / 1e9:.0f} s")
    return {"dv_mps": man.dv_mps, "start_obt_s": man.start_obt_ns / 1e9,
            "perilune_obt_s": man.perilune_obt_ns / 1e9, "onboard_perilune_alt_m": hp,
            "onboard_apolune_alt_m": ha, "planned_osculating_perilune_alt_m": hp_osc}
