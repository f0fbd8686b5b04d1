"""LLRF contingency: the active LLRF fails during Braking (sim control).

Paper ("Risk mitigation studies"): "If one of the redundant LLRFs is identified as failed, the
active sensor index will be telecommanded". LLRF 1 fails silently (sim control ``llrf_silent``:
no return, its built-in test sees nothing; a self-flagged ``llrf_failed`` would be reported at
once) 300 s after PDI, before its first returns (the boresight looks 30° + pitch below the horizon: returns start ≈ 380 s after PDI,
when the slant range comes under 16 km). Onboard monitoring sees no return where the terrain
model predicts one and reports it (event LLRF_INVALID, ``llrf_valid`` false,
``llrf1_healthy`` false). Two runs of the ``pdi`` scenario (module fixtures, ~20 s each) with
its OD error draw:

* switch: LLRF_SELECT 2 at PDI + 400 s: navigation goes on (same inertial state, no restart);
  LLRF 2's first samples remove the altitude error accumulated unaided since the OD epoch
  (more than 10 m by then) and the landing is nominal;
* no switch: no altitude aiding for the whole descent. The OD radial-velocity error of this
  draw and the IMU errors under thrust integrate to a navigation altitude more than 10 m below
  the truth at the Approach entry and more than 150 m below it at the Turn: guidance flies to
  150 m navigated, i.e. above 250 m true. Terminal Descent then sinks at its constant 2.5 m/s
  until the SLRFs (100 m range) acquire, far longer than planned, more than the propellant
  margin: the propellant runs out in the terminal descent and the vehicle falls, touching
  down above 5 m/s (a crash). With an error of the other sign the Approach would fly into the
  ground before the Turn.
"""

from __future__ import annotations

import pytest

from test_descent_support import flight

FAIL_S = 300.0
SWITCH_S = 400.0


@pytest.fixture(scope="module")
def switched():
    return flight(llrf_fail_at_s=FAIL_S, llrf_switch_at_s=SWITCH_S)


@pytest.fixture(scope="module")
def not_switched():
    return flight(llrf_fail_at_s=FAIL_S)


def _after_pdi(rec, t_s):
    return t_s - rec.phase_t_s["BRAKING"]


def test_the_failure_shows_in_telemetry_and_events(not_switched):
    _, rec, _ = not_switched
    inv = [(t, a) for t, n, a in rec.events if n == "LLRF_INVALID"]
    assert len(inv) == 1 and inv[0][1] == {"index": 1}
    # detected when a return is first expected, within a few samples
    assert FAIL_S < _after_pdi(rec, inv[0][0]) < 420.0
    late = [tm for t, tt, tm in rec.samples
            if tm["descent_phase"] in ("BRAKING", "APPROACH") and _after_pdi(rec, t) > 400.0]
    assert late and not any(tm["llrf_valid"] for tm in late)
    assert rec.tm_end["llrf1_healthy"] is False and rec.tm_end["llrf2_healthy"] is True
    assert rec.tm_end["llrf_active"] == 1


def test_switching_keeps_navigation_continuous_and_lands(switched):
    _, rec, s = switched
    sel = [(t, a) for t, n, a in rec.events if n == "LLRF_SELECTED"]
    assert sel[-1][1] == {"index": 2}
    assert rec.tm_end["llrf_active"] == 2
    smp = [(_after_pdi(rec, t), tt, tm) for t, tt, tm in rec.samples
           if tm["descent_phase"] in ("BRAKING", "APPROACH")]
    before = [x for x in smp if 300.0 < x[0] < SWITCH_S]
    after = [x for x in smp if SWITCH_S + 20.0 < x[0]]
    # no restart: the horizontal navigation error carries straight across the switch
    h0, h1 = before[-1][1]["nav_err_h_m"], after[0][1]["nav_err_h_m"]
    assert abs(h1 - h0) < 10.0, (h0, h1)
    # LLRF 2 aids from its first samples: valid ranges, the unaided error removed
    assert abs(before[-1][1]["nav_err_up_m"]) > 10.0
    assert all(abs(tt["nav_err_up_m"]) < 10.0 for _, tt, _ in after)
    assert sum(tm["llrf_valid"] for _, _, tm in after) >= 0.9 * len(after)
    assert s["v_vertical_mps"] < 1.0 and s["v_lateral_mps"] < 0.5 and s["rate_dps"] < 1.0
    assert s["miss_m"] < 1000.0 and s["prop_margin_kg"] > 3.0


def test_without_the_switch_the_turn_starts_high_and_the_propellant_runs_out(not_switched,
                                                                            switched):
    _, rec, s = not_switched
    _, _, s_sw = switched
    err = [tt["nav_err_up_m"] for t, tt, tm in rec.samples
           if tm["descent_phase"] == "APPROACH"]
    # unaided all the way: the navigation altitude error grows through the Approach to
    # hundreds of metres (negative: the vehicle is higher than it believes) ...
    assert err[0] < -10.0 and err[-1] < -150.0, (err[0], err[-1])
    assert all(b < a + 1.0 for a, b in zip(err, err[1:]))
    # ... so the Turn starts far above 150 m (the switched run: ≈ 150 m)
    assert s["alt_turn_site_m"] > 250.0, s
    assert abs(s_sw["alt_turn_site_m"] - 150.0) < 40.0, s_sw
    # the long constant-sink descent to SLRF acquisition exhausts the propellant: a crash
    assert rec.truth_end["fuel_kg"] == 0.0
    assert s["v_vertical_mps"] > 5.0, s
