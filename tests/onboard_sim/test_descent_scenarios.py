"""The descent checkpoint scenarios ``pdi`` and ``terminal`` (:mod:`onboard_sim.descent_scenarios`):
the S4 rehearsal flown forward by the ground's pre-descent plan and the descent GNC."""

from __future__ import annotations

import math

import pytest

from groundops.predescent import PDI_BEFORE_PERILUNE_S
from onboard_sim.environment import R_MOON_M
from onboard_sim.frames import norm
from onboard_sim.simulation import Simulation
from onboard_sim.spacecraft import Spacecraft
from onboard_sim.terrain import default_site


@pytest.fixture(scope="module")
def pdi() -> Spacecraft:
    return Spacecraft("pdi", 0)


def test_pdi_starts_in_descent_mode_two_seconds_before_ignition(pdi: Spacecraft) -> None:
    """Every pre-descent step done (bits 0..10), Descent mode entered, the main engine still
    off, ignition 2 s ahead; the mass is the S4 vehicle less the pre-descent attitude control
    (< 1 kg); the vehicle is 15 km above the site, 12.6 km above the mean sphere ± 0.5 km."""
    tm, tr = pdi.telemetry(), pdi.truth()
    info = pdi.init.extras["prepared"]
    assert pdi.mode == "DESCENT" and tm["descent_phase"] == "PRE_DESCENT"
    assert tm["predescent_steps"] == 0x7FF
    # on the 0.1 s FSW grid
    assert (info["pdi_obt_ns"] - (pdi.epoch_ns + pdi.time_ns)) / 1e9 == pytest.approx(2.0,
                                                                                    abs=0.1)
    assert (info["perilune_obt_ns"] - info["pdi_obt_ns"]) / 1e9 == pytest.approx(
        PDI_BEFORE_PERILUNE_S)
    assert info["commands"] == 45 and info["braking_rows"] == 32
    assert 451.0 < tr["mass_kg"] < 452.1
    assert tr["me_thrust_n"] == 0.0
    alt = norm(tr["r_BM_I_m"]) - R_MOON_M
    assert 12.6e3 - 500.0 < alt < 12.6e3 + 500.0, alt
    assert 14e3 < alt - default_site().elevation_m < 16e3
    names = [n for _, n, _ in info["events"]]
    assert names.count("PREDESCENT_STEP") == 11 and "BRAKING_PROFILE" in names


def test_pdi_is_reproducible_and_the_od_draw_follows_the_seed() -> None:
    """Same seed, same checkpoint bit for bit; another seed draws another OD error."""
    a, b = Spacecraft("pdi", 3), Spacecraft("pdi", 3)
    assert a.truth() == b.truth() and a.telemetry() == b.telemetry()
    c = Spacecraft("pdi", 4)
    assert a.init.extras["prepared"]["od"] != c.init.extras["prepared"]["od"]


def test_the_simulation_clock_continues_from_the_checkpoint(pdi: Spacecraft) -> None:
    """A Simulation on ``pdi`` starts its scheduler at the checkpoint time; onboard time is the
    scenario epoch plus it, and Braking ignites at the planned PDI time."""
    sim = Simulation("pdi", 0)
    assert sim.time_ns == pdi.time_ns and sim.obt_ns == pdi.epoch_ns + pdi.time_ns
    sim.advance_to(sim.time_ns + 3_000_000_000)
    assert sim.spacecraft.telemetry()["descent_phase"] == "BRAKING"


def test_terminal_starts_terminal_descent_near_120_m() -> None:
    """``terminal``: flown from PDI by the descent GNC until Terminal Descent begins, about
    120 m above the terrain, nearly vertical and slow."""
    sc = Spacecraft("terminal", 0)
    tm, tr = sc.telemetry(), sc.truth()
    assert sc.mode == "DESCENT" and tm["descent_phase"] == "TERMINAL"
    assert 80.0 < tr["altitude_terrain_m"] < 200.0, tr["altitude_terrain_m"]
    assert norm(tr["v_BM_I_mps"]) < 100.0   # inertial, includes the Moon's surface speed
    phases = [a["phase"] for _, n, a in sc.init.extras["prepared"]["events"]
              if n == "DESCENT_PHASE"]
    assert phases == ["PRE_DESCENT", "BRAKING", "APPROACH", "TURN", "TERMINAL"]
    assert math.isfinite(tm["tdd_alt_m"]) or tm["slrf_valid_count"] == 0
