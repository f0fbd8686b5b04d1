"""The divert's hover in Terminal Descent (:mod:`onboard_sim.fsw.descent`): a divert that has not
arrived hovers above the vertical-descent start, and that hover is bounded by its budget.

The Monte Carlo of session 6 (seed 2026) found two runs (1318, 1350) that hovered 59 s over the
last 0.5-0.7 m of a 10 m divert and ran out of propellant: a navigation velocity bias against
the camera-tracked spot left the position loop short of the 0.5 m arrival tolerance, and the
hover's clock restarted whenever the hover bobbed above its clearance, so the 40 s guard never
fired and the gauge (book-kept, ≈ 3 kg high by then) let it go on.
"""

from __future__ import annotations

import copy
from dataclasses import replace

import pytest

from onboard_sim.spacecraft import Spacecraft


@pytest.fixture(scope="module")
def terminal() -> Spacecraft:
    return Spacecraft("terminal", 0)


def _fly_to_landed(sc: Spacecraft, max_s: float = 200.0, bump_after_s: float | None = None
                   ) -> tuple[list, float | None]:
    """Fly FSW cycle by cycle; returns (events with time, s), first time a hover began).
    ``bump_after_s``: this long into the hover, raise the terminal filter's clearance by
    1.5 m once (what a beam on a rock does to the SLRF plane), lifting it above the hover's
    clearance."""
    d = sc.fsw.descent
    events, hover_at = [], None
    for _ in range(int(max_s * 1e9 / sc.fsw_period_ns)):
        for name, args in sc.advance(sc.fsw_period_ns):
            events.append((sc.time_ns * 1e-9, name, args))
        if hover_at is None and d._hold_since_ns is not None:
            hover_at = d._hold_since_ns * 1e-9
        if bump_after_s is not None and hover_at is not None and \
                sc.time_ns * 1e-9 >= hover_at + bump_after_s:
            d.kf.h += 1.5
            bump_after_s = None
        if sc.mode == "LANDED" and sc.vehicle.truth()["landed"]:
            break
    return events, hover_at


@pytest.mark.parametrize("bump", [False, True], ids=["steady", "clearance-jump"])
def test_a_divert_that_cannot_arrive_ends_its_hover_on_the_clock_and_lands(terminal, bump
                                                                           ) -> None:
    """With an arrival tolerance no vehicle meets (1 cm), the hover above the vertical start
    must end on HOLD_TIMEOUT ``divert_hold_max_s`` (10 s) after it began, ±0.2 s (two FSW
    cycles), also when the clearance jumps above the hover's clearance 3 s into it; and the
    vehicle lands within the touchdown bounds with propellant left (truth)."""
    sc = copy.deepcopy(terminal)
    d = sc.fsw.descent
    d.config = replace(d.config, divert_arrive_m=0.01)
    fuel0 = sc.truth()["fuel_kg"]
    events, hover_at = _fly_to_landed(sc, bump_after_s=3.0 if bump else None)
    div = [(t, a) for t, n, a in events if n == "DIVERT"]
    assert div and div[0][1]["reason"] == "SAFE_SPOT", div
    assert hover_at is not None, "the divert never hovered"
    ends = [(t, a) for t, a in div if a["reason"] in ("HOLD_TIMEOUT", "HOLD_PROPELLANT")]
    assert len(ends) == 1 and ends[0][1]["reason"] == "HOLD_TIMEOUT", div
    held = ends[0][0] - hover_at
    print(f"\nhover {held:.1f} s, from {fuel0:.2f} kg at Terminal to "
          f"{sc.truth()['fuel_kg']:.2f} kg at touchdown")
    assert d.config.divert_hold_max_s <= held <= d.config.divert_hold_max_s + 0.2, held
    td = [a for _, n, a in events if n == "TOUCHDOWN"]
    assert td and td[0]["v_vertical_mps"] < 1.0 and td[0]["v_lateral_mps"] < 0.5, td
    assert sc.truth()["fuel_kg"] > 0.0


def test_the_divert_decision_budgets_the_hover_it_may_need(terminal) -> None:
    """The decision's cost is the flight to the spot at the commanded speed plus the longest
    hover: with a hover budget larger than the propellant allows, the same 10 m divert is
    refused for propellant and the vehicle lands where it is."""
    sc = copy.deepcopy(terminal)
    d = sc.fsw.descent
    d.config = replace(d.config, divert_hold_max_s=200.0)  # 200 s × 0.13 kg/s = 26 kg
    events, hover_at = _fly_to_landed(sc)
    div = [a for _, n, a in events if n == "DIVERT"]
    assert [a["reason"] for a in div] == ["PROPELLANT"], div
    assert 5.0 < div[0]["spot_m"] < 20.0 and hover_at is None
