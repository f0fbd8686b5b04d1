"""Descent monitoring: phase-by-phase checks from PDI to touchdown confirmation."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from groundops.api import (
    Predicate,
    VerificationFailed,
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
    one_of,
    onboard_time_s,
    sleep,
    step,
    tm,
    verify,
    wait_for,
    within,
)
from groundops.proc._library import call

HEADER = {
    "title": "Descent monitoring",
    "purpose": "Follow the autonomous descent phase by phase (Braking, Approach, Turn, Terminal "
               "Descent, Vertical Descent, Free Fall, Landed) against per-phase bounds on "
               "thrust, altitude, sink rate and propellant; switch LLRFs when the active one is "
               "declared invalid (contingency llrf_switch); confirm touchdown by telemetry "
               "persistence.",
    "preconditions": ["Descent mode entered (pre_descent completed), before or at PDI",
                      "a healthy LLRF selected"],
    "status": "draft",
    "scenario": "pdi",
}

PHASES = ("PRE_DESCENT", "BRAKING", "APPROACH", "TURN", "TERMINAL", "VERTICAL", "FREE_FALL",
          "LANDED")
"""Descent phases in flight order (``descent_phase``)."""

# Per-phase bounds, from nominal descents with margins (observed ranges in brackets): a bound
# that breaks is a failed verification, with its values. Thrust: 460..808 N while the main
# engine burns (Braking, Approach), never above the 808 N the thrusters can give.
BOUNDS: dict[str, tuple[Predicate, ...]] = {
    "PRE_DESCENT": (less_than("att_err_deg", 5.0),),                       # [0.1]
    "BRAKING": (within("thrust_cmd_n", 440.0, 815.0),                      # [460, 790] N
                within("nav_alt_m", 5_000.0, 25_000.0),                    # [9.4, 15.7] km
                greater_than("prop_kg", 60.0)),                            # ends 131 kg
    "APPROACH": (within("thrust_cmd_n", 440.0, 815.0),                     # [537, 794] N
                 greater_than("nav_alt_m", 50.0),                          # ends 153 m
                 greater_than("nav_vv_mps", -40.0),                        # [-24, -2] m/s
                 greater_than("prop_kg", 8.0)),                            # ends 21 kg
    "TURN": (less_than("thrust_cmd_n", 815.0),                             # [382, 475] N
             within("nav_alt_m", 40.0, 400.0)),                            # [128, 153] m
    "TERMINAL": (less_than("thrust_cmd_n", 815.0),                         # [86, 735] N
                 greater_than("nav_vv_mps", -8.0)),                        # [-4.3, -0.8] m/s
    "VERTICAL": (within("tdd_vv_mps", -2.0, 0.5),                          # [-0.9, 0] m/s
                 less_than("tdd_alt_m", 20.0)),                            # from 10 m
    "FREE_FALL": (),
}
TIMEOUTS_S = {"BRAKING": 750.0, "APPROACH": 700.0, "TURN": 60.0, "TERMINAL": 240.0,
              "VERTICAL": 180.0, "FREE_FALL": 30.0}
"""Longest time in each phase, onboard s (nominal: 525, 464, 8, 49, 22, 0.4 s)."""


class _Watch:
    """One wait on several conditions; remembers which held (and the TOUCHDOWN report)."""

    def __init__(self, **conds: Predicate) -> None:
        self.conds = conds
        self.fired: list[str] = []
        self.touchdown: dict[str, Any] | None = None

    def predicate(self) -> Predicate:
        def test(view: Any) -> bool:
            for ev in view.events():
                if ev.get("name") == "TOUCHDOWN" and self.touchdown is None:
                    self.touchdown = dict(ev.get("args", {}))
            self.fired = [k for k, p in self.conds.items() if p(view)]
            return bool(self.fired)

        names = tuple(n for p in self.conds.values() for n in p.names)
        return Predicate(" or ".join(f"({p})" for p in self.conds.values()), test, names)


def _after(phase: str) -> Predicate:
    later = PHASES[PHASES.index(phase) + 1:]
    return one_of("descent_phase", later)


def _llrf_contingency(switch: Callable[..., Any]) -> bool:
    """Switch to the other LLRF if it is healthy; False when none is left."""
    failed = int(tm("llrf_active"))
    other = 3 - failed
    log(f"LLRF_INVALID: LLRF {failed} declared invalid (no range where the terrain is in "
        f"reach, a BIT fault or a failed range check: BIT ok {tm(f'llrf{failed}_bit_ok')}, "
        f"residual {tm(f'llrf{failed}_residual_m')} m)")
    if not tm(f"llrf{other}_healthy"):
        branch("llrf_none_left")
        log(f"LLRF {other} is not healthy either: the descent goes on on inertial navigation")
        return False
    branch("llrf_switch")
    switch(failed_index=failed)
    return True


BLOCK_THRUSTERS = {1: (0, 1, 2, 3), 2: (4, 5, 6, 7)}
"""Outer RCT blocks (``thr_active_block``) and their thrusters (bits of ``thr_failed_mask``)."""
RCT_RECOVERY_S = 30.0
"""The attitude must be back within the phase's bound this long after a declaration, onboard s."""


def _rct_declared(known_mask: int) -> Predicate:
    """THRUSTER_DECLARED arrived, or ``thr_failed_mask`` has a bit not in ``known_mask`` (the
    persistent trace of a declaration raised while no wait was listening)."""
    ev = event("THRUSTER_DECLARED", failed=True)
    new = _new_rct_failure(known_mask)
    return Predicate(f"{ev} or {new}", lambda view: ev(view) or new(view), new.names)


def _new_rct_failure(known_mask: int) -> Predicate:
    """``thr_failed_mask`` has a bit not in ``known_mask``."""
    def test(view: Any) -> bool:
        mask = view.value("thr_failed_mask")
        return isinstance(mask, int) and bool(mask & ~known_mask)

    return Predicate(f"thr_failed_mask has a bit outside 0x{known_mask:X}", test,
                     ("thr_failed_mask",))


def _rct_contingency(known_mask: int, phase: str) -> int:
    """Verify the flight software's recovery from an RCT failure declared during the descent.

    The descent is autonomous and the ground does not command in it: the thruster FDIR has
    declared the thruster, moved attitude control to the healthy block (failure in the active
    block) and dropped the thruster (and an inner-ring thruster's partner) from the thrust.
    Verify that the active block carries no declared failure and that the attitude comes back.

    Returns:
        The declared-failure mask now (the ones handled).
    """
    wait_for(_new_rct_failure(known_mask), 3.0)     # the 10 Hz mask follows the event
    mask = int(tm("thr_failed_mask"))
    new = [i for i in range(16) if (mask & ~known_mask) >> i & 1]
    active = int(tm("thr_active_block"))
    branch("rct_failure")
    where = {i: ("inner ring" if i >= 8 else f"block {1 if i < 4 else 2}") for i in new}
    log(f"THRUSTER_DECLARED in {phase}: RCT {', '.join(f'{i} ({where[i]})' for i in new)}; "
        f"active block {active}")
    verify(one_of("gnc_mode", ["DESCENT", "LANDED"]))
    if all(any(mask >> i & 1 for i in ts) for ts in BLOCK_THRUSTERS.values()):
        branch("rct_no_redundancy")
        log("both outer blocks have a declared failure: attitude control goes on with a failed "
            "thruster; the descent bounds decide")
        return mask
    verify(not_(any_of(*(bits_set("thr_failed_mask", 1 << i) for i in BLOCK_THRUSTERS[active]))))
    bound = {"PRE_DESCENT": 5.0, "BRAKING": 5.0, "APPROACH": 5.0}.get(phase)
    if bound is not None:
        wait_for(all_of(less_than("att_err_deg", bound),
                        *(within(f"rate_{a}_dps", -3.0, 3.0) for a in "xyz")), RCT_RECOVERY_S)
        log(f"attitude recovered on block {int(tm('thr_active_block'))}: error "
            f"{_fmt(tm('att_err_deg'))} deg")
    return mask


def main(pdi_timeout_s: float = 900.0, touchdown_hold_s: float = 5.0,
         max_v_vertical_mps: float = 1.0, max_v_lateral_mps: float = 0.5,
         max_rate_dps: float = 2.0) -> dict:
    """Monitor the descent down to a confirmed touchdown.

    Args:
        pdi_timeout_s: Longest wait for Braking (ignition at PDI), onboard s.
        touchdown_hold_s: touchdown_detected and LANDED must hold this long, onboard s.
        max_v_vertical_mps, max_v_lateral_mps: Limits on the TOUCHDOWN report (the paper's
            landing envelope: below 1 m/s vertical, 0.5 m/s lateral); a failed verification.
        max_rate_dps: Body rate in the TOUCHDOWN report above which the run is flagged
            (branch ``touchdown_rate_flag``), deg/s.

    Returns:
        ``{"phases": [...], "touchdown": {...}, "llrf_switches": n, "rct_failed_mask": m}``.
    """
    step("Check Descent mode")
    verify(all_of(one_of("gnc_mode", ["DESCENT"]),
                  one_of("descent_phase", PHASES[:-1])))
    phase = str(tm("descent_phase"))
    seen = [phase]
    switches = 0
    llrf_left = True                  # a healthy LLRF remains to switch to
    rct_known = int(tm("thr_failed_mask"))   # declared before the descent: pre_descent's
    touchdown: dict[str, Any] | None = None
    while phase != "LANDED":
        step(f"Monitor {phase.replace('_', ' ').title()}")
        bounds = {f"bound{i}": b for i, b in enumerate(BOUNDS.get(phase, ()))}
        end_s = onboard_time_s() + (pdi_timeout_s if phase == "PRE_DESCENT"
                                    else TIMEOUTS_S[phase])
        if phase == "APPROACH" and llrf_left:
            # The LLRF aids navigation in the Approach: it must range (else LLRF_INVALID).
            wait_for(equals("llrf_valid", True) | _llrf_invalid(), 30.0)
        while True:
            conds = {"next": _after(phase),
                     "left": not_(one_of("gnc_mode", ["DESCENT", "LANDED"]))}
            if llrf_left:
                conds["llrf"] = _llrf_invalid()
            conds["rct"] = _rct_declared(rct_known)
            conds.update({k: not_(b) for k, b in bounds.items()})
            w = _Watch(**conds)
            wait_for(w.predicate(), max(1.0, end_s - onboard_time_s()))
            touchdown = touchdown or w.touchdown
            if "next" in w.fired:
                break
            if "left" in w.fired:
                verify(one_of("gnc_mode", ["DESCENT", "LANDED"]))
            if "rct" in w.fired:
                rct_known = _rct_contingency(rct_known, phase)
                if "llrf" not in w.fired:
                    continue
            if "llrf" in w.fired:
                if _llrf_contingency(lambda **kw: call("llrf_switch", **kw)):
                    switches += 1
                else:
                    llrf_left = False
                continue
            for key in [k for k in w.fired if k in bounds]:
                verify(bounds[key])     # fails with the values seen (unless an operator skips)
                log(f"{phase}: bound '{bounds.pop(key)}' waived for the rest of the phase")
        new = str(tm("descent_phase"))
        if PHASES.index(new) > PHASES.index(phase) + 1:
            log(f"phase(s) {', '.join(PHASES[PHASES.index(phase) + 1:PHASES.index(new)])} "
                "passed between two samples")
        phase = new
        seen.append(phase)
        log(f"descent phase {phase}: altitude {_fmt(tm('nav_alt_m'))} m, "
            f"sink {_fmt(tm('nav_vv_mps'))} m/s, propellant {_fmt(tm('prop_kg'))} kg")

    step("Confirm touchdown")
    # Landed and at rest: the flags and the gyro rates must hold over the whole hold.
    landed = all_of(equals("touchdown_detected", True), equals("gnc_mode", "LANDED"),
                    *(within(f"rate_{a}_dps", -1.0, 1.0) for a in "xyz"))
    wait_for(landed, 10.0)
    held = 0.0
    while held < touchdown_hold_s:    # persistence: every sample over the hold must agree
        sleep(1.0)
        held += 1.0
        verify(landed)
    log(f"touchdown confirmed: held {held:.0f} s")
    if touchdown is not None:
        vv = abs(float(touchdown.get("v_vertical_mps", math.nan)))
        vl = abs(float(touchdown.get("v_lateral_mps", math.nan)))
        rate = abs(float(touchdown.get("rate_dps", math.nan)))
        log(f"TOUCHDOWN report: {vv:.2f} m/s vertical, {vl:.2f} m/s lateral, {rate:.2f} deg/s")
        if not (vv < max_v_vertical_mps and vl < max_v_lateral_mps):
            raise VerificationFailed(
                f"touchdown within {max_v_vertical_mps} m/s vertical and {max_v_lateral_mps} m/s "
                "lateral", {"v_vertical_mps": vv, "v_lateral_mps": vl})
        if not rate < max_rate_dps:
            # One in-air sample of the rate estimate; the rates at rest above decide.
            branch("touchdown_rate_flag")
            log(f"the TOUCHDOWN report's rate {rate:.1f} deg/s is above {max_rate_dps} deg/s; "
                "the vehicle is at rest (rates held below 1 deg/s): flag for the GNC team")
    else:
        log("no TOUCHDOWN report received (telemetry persistence confirms the landing)")
    return {"phases": seen, "touchdown": touchdown, "llrf_switches": switches,
            "rct_failed_mask": rct_known}


def _llrf_invalid() -> Predicate:
    """LLRF_INVALID arrived, or the active LLRF is marked unhealthy (the persistent trace of
    an LLRF_INVALID raised while no wait was listening)."""
    ev = event("LLRF_INVALID")

    def test(view: Any) -> bool:
        if ev(view):
            return True
        active = view.value("llrf_active")
        return active in (1, 2) and view.value(f"llrf{int(active)}_healthy") is False

    return Predicate("event LLRF_INVALID is received or the active LLRF is unhealthy", test,
                     ("llrf_active", "llrf1_healthy", "llrf2_healthy"))


def _fmt(v: Any) -> str:
    try:
        return f"{float(v):.1f}"
    except (TypeError, ValueError):
        return str(v)
