"""Mission rehearsal: from the 100 x 100 km orbit to touchdown."""

from __future__ import annotations

from groundops.api import all_of, equals, log, step, tm, verify, within
from groundops.proc._library import call

HEADER = {
    "title": "Mission rehearsal: lunar orbit to touchdown",
    "purpose": "Fly the paper's mission end to end from the 100 x 100 km orbit: DOI, the coast "
               "on the descent orbit to the pre-descent window, the pre-descent sequence, and "
               "the autonomous descent monitored phase by phase down to touchdown.",
    "preconditions": ["100 x 100 km lunar orbit (S3), NORMAL mode, Sun pointing",
                      "the landing site under the orbit's track half a revolution after the "
                      "DOI point (the scenarios' terminator orbit: DOI on this revolution)",
                      "Delta-V sequencer idle, propellant for DOI and the descent"],
    "status": "draft",
    "scenario": "lunar-orbit",
}

PDI_RANGE_TO_SITE_KM = 924.0
"""Ground range from the PDI point to the landing site, km: the S4 descent orbit's own
geometry (PDI 70 s before its perilune, the ``pdi`` checkpoint: 923.7 km), Braking's ≈ 712 km
plus the Approach's ≈ 212 km. A DOI burnt later than the node moves the perilune downrange; PDI
keeps its distance from the site."""


def main(seed: int = 0, doi_lead_s: float = 300.0,
         pdi_range_to_site_km: float = PDI_RANGE_TO_SITE_KM) -> dict:
    """Fly the mission.

    Args:
        seed: Seed of the OD error draws (DOI: ``seed``, pre-descent: ``seed + 1``).
        doi_lead_s: DOI ignition at least this long after the OD epoch, onboard s. DOI must
            happen on this revolution: the Moon turns the site ≈ 28 km out of the orbit plane
            per revolution.
        pdi_range_to_site_km: See :data:`PDI_RANGE_TO_SITE_KM`.

    Returns:
        ``{"doi": ..., "pre_descent": ..., "descent": ...}`` from the called procedures.
    """
    step("Mission start checks")
    verify(all_of(equals("gnc_mode", "NORMAL"), within("altitude_m", 90_000.0, 110_000.0),
                  equals("descent_phase", "NONE")))
    log(f"start: {float(tm('altitude_m')) / 1e3:.1f} km, propellant {float(tm('fuel_kg')):.1f} "
        "kg")

    step("Descent orbit insertion")
    doi = call("doi", seed=seed, lead_s=doi_lead_s)
    if not doi:
        log("no-go for DOI: the rehearsal stops in the 100 km orbit")
        return {"doi": doi, "pre_descent": None, "descent": None}
    verify(equals("gnc_mode", "NORMAL"))

    step("Coast and pre-descent")
    pre = call("pre_descent", seed=seed + 1, pdi_range_to_site_km=pdi_range_to_site_km)
    if not pre:
        log("no-go in the pre-descent sequence: the vehicle stays on the descent orbit")
        return {"doi": doi, "pre_descent": pre, "descent": None}
    verify(equals("gnc_mode", "DESCENT"))

    step("Descent")
    descent = call("descent_monitoring")

    step("Mission end")
    verify(all_of(equals("gnc_mode", "LANDED"), equals("touchdown_detected", True)))
    log(f"landed with {float(tm('prop_kg')):.1f} kg of propellant left")
    return {"doi": doi, "pre_descent": pre, "descent": descent}
