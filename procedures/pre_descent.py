"""Pre-descent sequence: from the descent orbit to Descent mode, ready for PDI."""

from __future__ import annotations

import math
from typing import Any

from groundops.api import (
    ProcedureError,
    all_of,
    any_of,
    bits_set,
    branch,
    equals,
    event,
    greater_than,
    less_than,
    log,
    not_,
    od_state,
    onboard_time_s,
    prompt,
    send,
    sleep,
    step,
    tm,
    verify,
    wait_for,
    within,
)
from groundops.proc._library import call

HEADER = {
    "title": "Pre-descent sequence",
    "purpose": "Check the vehicle's health (an RCT checkout test-fires every thruster), take the "
               "OD state about 10 minutes before PDI, generate the fuel-optimal braking profile on"
               " the ground, uplink the OD state (inertial navigation starts), the braking table "
               "(CRC-checked), the landing target and the terrain model, switch star-sensor "
               "updates off, orient to the burn-start attitude, power and check out both LLRFs and"
               " select a healthy one, then, on go, arm the descent and enter Descent mode.",
    "preconditions": ["descent orbit (about 12.6 x 100 km), more than 11 minutes before PDI",
                      "NORMAL mode, Sun pointing, star sensor tracking",
                      "Delta-V sequencer idle, no descent armed",
                      "propellant for the whole descent on board",
                      "flight director available for the two critical commands"],
    "status": "draft",
    "scenario": "pre-descent",
}

STEP_BITS = {"OD_LOADED": 0, "SSU_DISABLED": 1, "BRAKING_PROFILE": 2, "BURN_ATTITUDE": 3,
             "LANDING_TARGET": 4, "TERRAIN_MODEL": 5, "LLRF_POWER": 6, "LLRF_CHECKOUT": 7,
             "LLRF_SELECTED": 8, "ARMED": 9, "DESCENT": 10}
"""``predescent_steps`` bit numbers (the flight software's PredescentStep)."""
R_MOON_M = 1_737_400.0
"""Mean lunar radius (ground ranges are arcs on it, as ``nav_range_to_target_m``), m."""


BLOCK_THRUSTERS = {1: (0, 1, 2, 3), 2: (4, 5, 6, 7)}
"""Outer RCT blocks (``thr_active_block``) and their thrusters (bits of ``thr_failed_mask``)."""


def _bit(name: str) -> int:
    return 1 << STEP_BITS[name]


def _rct_health(may_switch: bool) -> bool:
    """The active outer block has no declared RCT failure (``thr_failed_mask``).

    A failure the flight software declared (thruster FDIR) or the ground declared has already
    moved attitude control to the other block when that block was healthy: verify it. A
    failure left in the active block (the other block was not healthy when it was declared)
    is switched by ``rct_block_switch`` if the other block is healthy now and ``may_switch``.

    Returns:
        False (no-go) when both outer blocks have a declared failure, or when no degraded
        braking plan covers the thrust the declared failures leave.
    """
    mask = int(tm("thr_failed_mask"))
    if not mask:
        return True
    active = int(tm("thr_active_block"))
    names = ", ".join(str(i) for i in range(16) if mask >> i & 1)
    log(f"declared RCT failure(s): {names}; active block {active}")
    bad = {b: [i for i in ts if mask >> i & 1] for b, ts in BLOCK_THRUSTERS.items()}
    if bad[1] and bad[2]:
        branch("rct_no_redundancy")
        log("both outer blocks have a declared failure: no healthy block for attitude control "
            "and the descent's thrust; no-go")
        return False
    if bad[active]:
        if not may_switch:
            raise ProcedureError(f"RCT {bad[active][0]} of the active block {active} is declared "
                                 "failed and the other block is healthy: run rct_block_switch "
                                 "before the arm")
        branch("rct_commanded_switch")
        call("rct_block_switch", index=bad[active][0], declare=False, hold_s=30.0)
        active = int(tm("thr_active_block"))
    if bad[3 - active]:
        # The failed block is out of attitude control: switched away from (FDIR or ground) or
        # the standby block all along; the plan then flies without its spare thrust.
        branch(f"rct_block{3 - active}_out")
    verify(not_(any_of(*(bits_set("thr_failed_mask", 1 << i)
                         for i in BLOCK_THRUSTERS[active]))))
    inner = [i for i in range(8, 16) if mask >> i & 1]
    if inner:
        branch("rct_inner_pair_out")
        log(f"inner-ring RCT {', '.join(map(str, inner))} and the opposite partner(s) are out of "
            "the descent's thrust")
    log(f"block {active} holds attitude without the failed thruster(s)")
    from groundops.braking import BrakingError
    from groundops.predescent import plan_design

    try:
        plan_design(mask)
    except BrakingError as exc:         # e.g. an outer and an inner RCT: no degraded plan
        branch("rct_no_plan")
        log(f"{exc}: no-go")
        return False
    return True


def _degraded_lead_s(mask: int) -> float:
    """How much earlier the ground's plan for the declared RCT failures ``mask`` places PDI
    than the nominal plan, s (less thrust brakes over more ground); 0 with no failure, or when
    no plan covers them (the health checks then say no-go)."""
    from groundops.braking import BrakingError
    from groundops.predescent import PDI_BEFORE_PERILUNE_S, plan_design

    try:
        return plan_design(mask).pdi_before_perilune_s - PDI_BEFORE_PERILUNE_S
    except BrakingError:
        return 0.0


def pdi_lead_for_range(od: Any, mass_kg: float, range_to_site_m: float) -> float:
    """PDI lead before the next perilune that puts PDI at a ground range from the landing site.

    Ops place PDI so that the site lies a fixed distance beyond the predicted end of Braking;
    after a DOI flown late on the circular orbit the perilune moves downrange with the burn
    point, and a PDI a fixed time before the perilune would overshoot the site.

    Args:
        od: OD state (``groundops.planner.OdState``).
        mass_kg: Mass for the coast (irrelevant without thrust; kept for the planner's call).
        range_to_site_m: Ground range from the PDI sub-point to the site, m.

    Returns:
        Seconds before the perilune (GRGM1200A coast of the OD state) at which to place PDI.

    Raises:
        ValueError: The range is not reached between 25 min before the perilune and it.
    """
    from groundops.orbits import kepler_propagate
    from groundops.predescent import pdi_state
    from onboard_sim.environment import moon_pa_from_i   # mission data shared with the sim
    from onboard_sim.terrain import default_site

    _, t_peri_ns = pdi_state(od, mass_kg=mass_kg)
    site = default_site()
    la, lo = math.radians(site.lat_deg), math.radians(site.lon_deg)
    s_M = (math.cos(la) * math.cos(lo), math.cos(la) * math.sin(lo), math.sin(la))

    def ground_range_m(t_ns: int) -> float:
        # Two-body from the OD epoch: over < 1 h the along-track error is a few km, a couple of
        # seconds of PDI time, which the Approach guidance absorbs.
        r, _ = kepler_propagate(od.r_I_m, od.v_I_mps, (t_ns - od.t_ns) * 1e-9)
        m = moon_pa_from_i(t_ns)
        r_M = [sum(m[i][j] * float(r[j]) for j in range(3)) for i in range(3)]
        c = sum(a * b for a, b in zip(r_M, s_M)) / math.sqrt(sum(a * a for a in r_M))
        return R_MOON_M * math.acos(max(-1.0, min(1.0, c)))

    lo_ns = max(od.t_ns + 60_000_000_000, t_peri_ns - 1_500_000_000_000)
    hi_ns = t_peri_ns + 600_000_000_000
    if not ground_range_m(lo_ns) > range_to_site_m > ground_range_m(hi_ns):
        raise ValueError(f"the site is not {range_to_site_m / 1e3:.0f} km ahead between "
                         f"{(t_peri_ns - lo_ns) / 1e9:.0f} s before the perilune and 600 s "
                         "after it: check the OD state and the orbit")
    for _ in range(40):      # bisection to 1 ms
        mid = (lo_ns + hi_ns) // 2
        if ground_range_m(mid) > range_to_site_m:
            lo_ns = mid
        else:
            hi_ns = mid
    return (t_peri_ns - lo_ns) * 1e-9


class _Uplink:
    """Sends the plan's telecommands strictly in the plan's order, honouring its waits."""

    def __init__(self, plan: Any) -> None:
        self.plan = plan
        self.cursor = 0
        self.last_done_s = onboard_time_s()

    def next(self, *names: str, override: dict[str, Any] | None = None) -> int:
        """Send the consecutive commands whose names are in ``names`` (at least one).

        Returns:
            How many were sent.
        """
        cmds = self.plan.commands
        sent = 0
        while self.cursor < len(cmds) and cmds[self.cursor][0] in names:
            name, args = cmds[self.cursor]
            wait = self.plan.waits.get(self.cursor)
            if wait is not None:
                rest = wait.after_s - (onboard_time_s() - self.last_done_s)
                if rest > 0.0:
                    log(f"plan wait before {name}: {rest:.1f} s ({wait.why})")
                    sleep(rest)
                if wait.steps_mask:
                    wait_for(bits_set("predescent_steps", wait.steps_mask), wait.timeout_s)
                if wait.not_before_pdi_s is not None:
                    rest = (self.plan.pdi_obt_ns * 1e-9 - wait.not_before_pdi_s
                            - onboard_time_s())
                    if rest > 0.0:
                        log(f"plan wait before {name}: {rest:.1f} s ({wait.why})")
                        sleep(rest)
            send(name, **(override if override is not None else args))
            self.last_done_s = onboard_time_s()
            self.cursor += 1
            sent += 1
        if not sent:
            nxt = cmds[self.cursor][0] if self.cursor < len(cmds) else "nothing"
            raise ProcedureError(f"the plan's next command is {nxt}, not {'/'.join(names)}: "
                                 "the plan's order changed; update this procedure")
        return sent


def main(seed: int | None = None, od_before_pdi_s: float = 600.0,
         pdi_range_to_site_km: float | None = None,
         min_propellant_kg: float = 225.0) -> dict:
    """Fly the pre-descent sequence up to Descent mode.

    Args:
        seed: Seed of the OD error draw (rehearsal OD = truth + the paper's OD errors).
        od_before_pdi_s: The OD state is taken this long before PDI, onboard s (the sequence
            waits for it if the procedure starts earlier; paper: about 10 minutes).
        pdi_range_to_site_km: Place PDI at this ground range from the landing site (None: the
            planner's default ``PDI_BEFORE_PERILUNE_S``, 70 s before the perilune, right for the
            S4 orbit).
        min_propellant_kg: Propellant needed on board to start, kg (the descent uses ~231 kg).

    Returns:
        ``{"pdi_obt_s", "llrf", "braking_rows", "braking_crc32", "pdi_before_perilune_s"}``
        (empty when no-go).
    """
    from groundops.predescent import (
        ALL_PREDESCENT_STEPS,
        PDI_BEFORE_PERILUNE_S,
        SSU_OFF_BEFORE_PDI_S,
        build_plan,
        pdi_state,
    )

    step("Estimate PDI from the latest OD")
    verify(all_of(equals("gnc_mode", "NORMAL"), equals("descent_phase", "NONE")))
    mass = float(tm("mass_est_kg"))
    od0 = od_state(seed)
    lead = (PDI_BEFORE_PERILUNE_S if pdi_range_to_site_km is None
            else pdi_lead_for_range(od0, mass, pdi_range_to_site_km * 1e3)) \
        + _degraded_lead_s(int(tm("thr_failed_mask")))
    _, t_peri_ns = pdi_state(od0, mass_kg=mass, pdi_before_perilune_s=lead)
    pdi_est_s = t_peri_ns / 1e9 - lead
    log(f"PDI expected {lead:.0f} s before the perilune, in {pdi_est_s - onboard_time_s():.0f} s")
    wait_s = pdi_est_s - od_before_pdi_s - onboard_time_s()
    if wait_s > 0.0:
        step("Wait for the pre-descent window")
        log(f"coasting {wait_s:.0f} s to the OD epoch ({od_before_pdi_s:.0f} s before PDI)")
        sleep(wait_s)

    step("Health checks")
    verify(all_of(equals("gnc_mode", "NORMAL"), less_than("att_err_deg", 15.0),
                  within("rate_x_dps", -0.5, 0.5), within("rate_y_dps", -0.5, 0.5),
                  within("rate_z_dps", -0.5, 0.5)))
    verify(all_of(equals("sun_valid", True), greater_than("battery_soc_pct", 40.0)))
    # Low on the descent orbit the lunar limb may enter the star sensor's field in the
    # +-15 deg NORMAL deadband; the gyros carry the attitude and SSU updates go off anyway.
    log(f"star sensor {'tracking' if tm('ssu_valid') else 'not tracking'}, attitude 1-sigma "
        f"{tm('att_sigma_deg')} deg")
    verify(greater_than("fuel_kg", min_propellant_kg))
    verify(equals("dvs_state", "IDLE") | equals("dvs_state", "COMPLETE")
           | equals("dvs_state", "ABORTED"))
    # Before PDI only the active block fires: test-fire every RCT so that a failed-off standby
    # or inner thruster is declared (thruster FDIR, NO_FIRING) before the plan is built. The
    # last declaration comes >= 0.6 s before the event, so the 10 Hz GNC packet shows it.
    untested = int(tm("thr_failed_mask"))
    checkout = send("THR_CHECKOUT", wait=False)
    # The FDIR may declare an active-block RCT between the mask read above and the checkout's
    # start (the 10 Hz packet lags): the checkout then skips it, so its tested mask is not
    # asserted here; the onboard sequencer tests every RCT not declared at its start.
    wait_for(event("THR_CHECKOUT"), 30.0)
    fail = checkout.await_complete(5.0).failure()
    if fail is not None:
        raise fail          # an aborted checkout fails its command (SAFE, a Delta-V sequence)
    verify(equals("gnc_mode", "NORMAL"))
    found = int(tm("thr_failed_mask")) & ~untested
    names = ", ".join(str(i) for i in range(16) if found >> i & 1)
    log(f"RCT checkout: declared failed {names}" if found else "RCT checkout: no new failure")
    if not _rct_health(may_switch=True):
        return {}
    send("PING")                          # the round trip proves the up- and downlink
    log("link verified: PING completed")

    step("Take the OD state and generate the braking profile")
    od = od_state(seed)
    mass = float(tm("mass_est_kg"))
    # The plan is built for the thrust the declared RCT failures leave (paper, "Risk
    # mitigation": a single RCT failure before the descent is designed for).
    planned_mask = int(tm("thr_failed_mask"))
    lead = (PDI_BEFORE_PERILUNE_S if pdi_range_to_site_km is None
            else pdi_lead_for_range(od, mass, pdi_range_to_site_km * 1e3)) \
        + _degraded_lead_s(planned_mask)
    plan = build_plan(od, mass_kg=mass, pdi_before_perilune_s=lead,
                      thr_failed_mask=planned_mask)
    outlook = ""
    if planned_mask:
        from groundops.predescent import degraded_outlook

        branch("rct_degraded_plan")
        log(f"degraded plan for RCT mask 0x{planned_mask:04X}: "
            f"{plan.design.thrust_available_n:.0f} N available, braking up to "
            f"{plan.design.vehicle.t_max_n:.0f} N, Approach entry "
            f"{plan.design.entry.v_h_mps:.0f} m/s")
        outlook = f" {degraded_outlook(planned_mask)}."
        log(outlook.strip())
    prof = plan.profile
    pdi_s = plan.pdi_obt_ns / 1e9
    log(f"braking profile: {len(prof.rows)} rows, CRC-32 0x{prof.crc32:08X}, "
        f"{prof.duration_s:.0f} s, {prof.downrange_m / 1e3:.0f} km downrange, "
        f"{prof.propellant_kg:.1f} kg; PDI in {pdi_s - onboard_time_s():.0f} s "
        f"({lead:.0f} s before the perilune)")
    # Braking's propellant plus the Approach to touchdown (≈ 120 kg nominal, of which the
    # ≈ 11 kg left at touchdown are margin).
    verify(greater_than("fuel_kg", prof.propellant_kg + 110.0))
    if pdi_s - onboard_time_s() < 300.0:
        raise ProcedureError(f"PDI is only {pdi_s - onboard_time_s():.0f} s away: too late for "
                             "the pre-descent sequence; plan the next perilune")

    step("Go / no-go for the pre-descent uplink")
    if prompt(f"Braking profile {len(prof.rows)} rows, {prof.propellant_kg:.0f} kg, PDI at "
              f"{pdi_s:.1f} s onboard.{outlook} Go for the pre-descent uplink?",
              ["go", "no-go"]) != "go":
        branch("no_go_uplink")
        return {}
    up = _Uplink(plan)

    step("Uplink the OD state and start inertial navigation")
    up.next("NAV_LOAD_OD")
    wait_for(bits_set("predescent_steps", _bit("OD_LOADED")), 5.0)
    log("inertial navigation started at the OD epoch")

    step("Uplink the braking profile")
    n = up.next("BRAKING_ROW", "BRAKING_COMMIT")
    wait_for(bits_set("predescent_steps", _bit("BRAKING_PROFILE")), 5.0)
    log(f"braking table committed ({n - 1} rows, CRC accepted onboard)")

    step("Landing target")
    up.next("LANDING_TARGET")
    wait_for(all_of(bits_set("predescent_steps", _bit("LANDING_TARGET")),
                    less_than("nav_range_to_target_m", 5.0e6)), 5.0)
    log(f"range to the landing target {float(tm('nav_range_to_target_m')) / 1e3:.0f} km")

    step("Terrain model")
    up.next("TERRAIN_LOAD")
    wait_for(bits_set("predescent_steps", _bit("TERRAIN_MODEL")), 5.0)

    step("Orient to the burn-start attitude")
    up.next("ORIENT_BURN_START")
    log("slewing to the burn-start attitude (checked before the arm)")

    step("LLRF power and checkout")
    up.next("LLRF_POWER")
    wait_for(bits_set("predescent_steps", _bit("LLRF_POWER")), 5.0)
    up.next("LLRF_CHECKOUT")               # after the plan's warm-up wait
    wait_for(all_of(event("LLRF_CHECKOUT", index=1), event("LLRF_CHECKOUT", index=2)), 30.0)
    ok1, ok2 = bool(tm("llrf1_healthy")), bool(tm("llrf2_healthy"))
    log(f"LLRF checkout: LLRF 1 {'healthy' if ok1 else 'UNHEALTHY'}, "
        f"LLRF 2 {'healthy' if ok2 else 'UNHEALTHY'}")

    step("Select a healthy LLRF")
    verify(equals("llrf1_healthy", True) | equals("llrf2_healthy", True))
    if ok1:
        llrf = 1
        branch("llrf1_selected")
    else:
        llrf = 2
        branch("llrf2_selected")
        log("LLRF 1 failed its checkout: LLRF 2 becomes the active unit")
    up.next("LLRF_SELECT", override={"index": llrf})
    wait_for(all_of(equals("llrf_active", llrf),
                    bits_set("predescent_steps", _bit("LLRF_POWER") | _bit("LLRF_CHECKOUT")
                             | _bit("LLRF_SELECTED"))), 5.0)

    step("Wait for the burn-start attitude")
    wait_for(bits_set("predescent_steps", ALL_PREDESCENT_STEPS & ~_bit("SSU_DISABLED")), 600.0)
    log(f"every pre-descent step but star-sensor updates off done; PDI in "
        f"{pdi_s - onboard_time_s():.0f} s")

    step("Go / no-go for descent arm")
    if not _rct_health(may_switch=False):    # a failure declared during the uplink
        return {}
    if int(tm("thr_failed_mask")) != planned_mask:
        branch("rct_failure_after_plan")
        log("an RCT failure was declared after the braking plan: the plan asks more thrust "
            "than is left; no-go, plan again for the next perilune")
        return {}
    if prompt(f"All pre-descent steps verified, LLRF {llrf} active, PDI in "
              f"{pdi_s - onboard_time_s():.0f} s. Go to arm the descent (star-sensor updates "
              f"off {SSU_OFF_BEFORE_PDI_S:.0f} s before PDI, then the arm)?",
              ["go", "no-go"]) != "go":
        branch("no_go_arm")
        return {}

    step("Star-sensor updates off")
    up.next("SSU_ENABLE")                  # after the plan's wait: PDI - SSU_OFF_BEFORE_PDI_S
    wait_for(all_of(bits_set("predescent_steps", ALL_PREDESCENT_STEPS),
                    equals("ssu_enabled", False)), 5.0)
    up.next("DESCENT_ARM")
    wait_for(bits_set("predescent_steps", _bit("ARMED")), 5.0)

    step("Go / no-go for Descent mode")
    if prompt(f"Descent armed. Enter Descent mode (irreversible: PDI at {pdi_s:.1f} s "
              "onboard)?", ["go", "no-go"]) != "go":
        branch("no_go_descent")
        return {}
    up.next("DESCENT_ENTER")
    wait_for(all_of(equals("gnc_mode", "DESCENT"), equals("descent_phase", "PRE_DESCENT"),
                    bits_set("predescent_steps", _bit("DESCENT"))), 5.0)
    left = pdi_s - onboard_time_s()
    if left < 10.0:
        raise ProcedureError(f"Descent mode entered only {left:.1f} s before PDI: too late for "
                             "the burn-start attitude hold")
    log(f"Descent mode: ignition in {left:.0f} s (PDI {pdi_s:.1f} s onboard)")
    return {"pdi_obt_s": pdi_s, "llrf": llrf, "braking_rows": len(prof.rows),
            "braking_crc32": prof.crc32, "pdi_before_perilune_s": lead}
