"""Landing: the pre-descent sequence, then the descent monitored down to touchdown."""

from __future__ import annotations

from groundops.api import all_of, equals, log, step, tm, verify
from groundops.proc._library import call

HEADER = {
    "title": "Pre-descent and landing",
    "purpose": "Fly the pre-descent sequence (pre_descent) from the descent orbit, then follow "
               "the autonomous descent phase by phase to a confirmed touchdown "
               "(descent_monitoring, with its LLRF contingency): the unit a validation "
               "campaign of the landing runs.",
    "preconditions": ["descent orbit (about 12.6 x 100 km), more than 11 minutes before PDI",
                      "NORMAL mode, Sun pointing", "propellant for the whole descent"],
    "status": "approved",
    "scenario": "pre-descent",
}


def main(seed: int | None = None, pdi_range_to_site_km: float | None = None) -> dict:
    """Pre-descent, descent, touchdown.

    Args:
        seed: Seed of the OD error draw.
        pdi_range_to_site_km: Passed to pre_descent (None: the planner's PDI, 70 s before the
            perilune).

    Returns:
        ``{"pre_descent": ..., "descent": ...}`` from the called procedures.
    """
    step("Pre-descent")
    pre = call("pre_descent", seed=seed, pdi_range_to_site_km=pdi_range_to_site_km)
    if not pre:
        log("no-go in the pre-descent sequence: no descent")
        return {"pre_descent": pre, "descent": None}
    verify(equals("gnc_mode", "DESCENT"))

    step("Descent")
    descent = call("descent_monitoring")

    step("Landed")
    verify(all_of(equals("gnc_mode", "LANDED"), equals("touchdown_detected", True)))
    log(f"landed with {float(tm('prop_kg')):.1f} kg of propellant left")
    return {"pre_descent": pre, "descent": descent}
