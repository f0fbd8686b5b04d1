"""A nominal powered descent from the S4 orbit 13 minutes before PDI to touchdown, against the
paper.

Runs (module fixtures, ~20 s each) of the ``pdi`` scenario (``test_descent_support``): the
paper-class lander (≈ 450 kg at PDI, 210 kg dry), the pre-descent sequence flown with the
ground's plan through the flight software's telecommand entry point, then the autonomous
descent with the truth terrain, rangefinders, contact and the camera measurement model. The
nominal run loads a perfect OD state; the dispersed run loads the truth plus the scenario's
draw of the paper's OD errors (in-track 160 m 1σ, which no descent sensor corrects). Figures
are truth unless named onboard.

Paper ("Descent GNC", "Braking, Approach and Turn phase simulation", "Terminal Descent Phase
simulation"): Braking ≈ 500 s over ≈ 650 km, the inertial speed roughly halved; Approach
≈ 450 s; altitude from ≈ 15 km above the site to ≈ 150 m in ≈ 850 s; touchdown lateral
< 0.5 m/s, vertical < 1 m/s, body rates < 1 deg/s; landing dispersion < 1 km.

Deviation from the paper's timeline (stated, not hidden by the bounds): the measured nominal
run takes PDI → Turn 1035 s, against the paper's "≈ 850 s" (+22 %) and its own 500 s + 450 s =
950 s for the two phases (+9 %); Braking lasts 534 s over 712 km and the Approach 501 s over
≈ 211 km of ground track, not the paper's last 150 km. The cause is a deliberate choice of the
ground plan (``groundops.predescent``): PDI 70 s before perilune (``PDI_BEFORE_PERILUNE_S``)
and an Approach entry at 870 m/s (``PLAN_ENTRY``), which leave the Approach guidance thrust
margin (the "saturated Approach guidance" finding of docs/montecarlo.md); a PDI at perilune
with a faster Approach entry is nearer the paper's timeline but saturates. The tests below
therefore bound PDI → Turn by the paper's phase sum + 15 %, not by 850 s.
"""

from __future__ import annotations

import math

import pytest

from test_descent_support import SCENARIO_OD, flight

PHASES = ("PRE_DESCENT", "BRAKING", "APPROACH", "TURN", "TERMINAL", "VERTICAL", "FREE_FALL",
          "LANDED")


@pytest.fixture(scope="module")
def run():
    return flight(None)


@pytest.fixture(scope="module")
def dispersed():
    return flight(SCENARIO_OD)


@pytest.fixture(scope="module")
def biased():
    """The nominal run with LLRF 2 (the standby unit) reading 500 m long from PDI on."""
    return flight(None, llrf2_bias_m=LLRF2_BIAS_M)


LLRF2_BIAS_M = 500.0
"""Range bias of LLRF 2 in the ``biased`` run, m (beyond the 200 m range-check tolerance)."""


def _names(rec):
    return [e[1] for e in rec.events]


def test_pre_descent_steps_are_all_done_and_reported(run):
    _, rec, _ = run
    steps = sorted({a["step"] for _, n, a in rec.events if n == "PREDESCENT_STEP"})
    assert steps == list(range(11))
    assert rec.tm_end["predescent_steps"] == 0x7FF
    prof = [a for _, n, a in rec.events if n == "BRAKING_PROFILE"]
    assert prof == [{"rows": 32, "crc_ok": True}]
    checks = {a["index"]: a["healthy"] for _, n, a in rec.events if n == "LLRF_CHECKOUT"}
    assert checks == {1: True, 2: True}
    assert ("LLRF_SELECTED", {"index": 1}) in [(n, a) for _, n, a in rec.events]


def test_phases_run_in_order_to_landed(run):
    _, rec, _ = run
    seq = [a["phase"] for _, n, a in rec.events if n == "DESCENT_PHASE"]
    assert seq == list(PHASES)
    modes = [(a["from_mode"], a["to_mode"], a["autonomous"])
             for _, n, a in rec.events if n == "MODE_CHANGE"]
    assert modes == [("NORMAL", "DESCENT", False), ("DESCENT", "LANDED", True)]
    assert rec.tm_end["gnc_mode"] == "LANDED" and rec.tm_end["descent_phase"] == "LANDED"
    assert rec.tm_end["touchdown_detected"] is True
    assert rec.truth_end["landed"] is True


def test_braking_lasts_about_500_s_over_about_650_km_and_halves_the_speed(run):
    _, _, s = run
    assert 425.0 <= s["braking_s"] <= 575.0, s["braking_s"]          # 500 s ± 15 %
    assert 550e3 <= s["braking_downrange_m"] <= 750e3, s["braking_downrange_m"]
    assert 0.40 <= s["speed_ratio_braking"] <= 0.60, s["speed_ratio_braking"]


def test_approach_lasts_about_450_s_and_ends_near_150_m(run):
    _, _, s = run
    assert 382.5 <= s["approach_s"] <= 517.5, s["approach_s"]       # 450 s ± 15 %
    assert 120.0 <= s["alt_turn_site_m"] <= 200.0, s["alt_turn_site_m"]
    # the altitude history: ≈ 15 km above the site at PDI, ≈ 150 m about 850 s later
    assert 14e3 <= s["alt_pdi_site_m"] <= 16e3, s["alt_pdi_site_m"]
    # The paper gives ≈ 850 s for this (Fig. 20) but ≈ 500 s + 450 s for the two phases in
    # its text. What is claimed is the phase sum ± 15 % (807.5 … 1092.5 s): measured 1035 s,
    # 22 % above the 850 s (module docstring: the PDI 70 s before perilune, chosen for the
    # Approach thrust margin).
    assert 0.85 * (500.0 + 450.0) <= s["pdi_to_turn_s"] <= 1.15 * (500.0 + 450.0), \
        s["pdi_to_turn_s"]


def test_touchdown_within_the_paper_bounds(run):
    _, rec, s = run
    assert s["v_lateral_mps"] < 0.5, s
    assert s["v_vertical_mps"] < 1.0, s
    assert s["rate_dps"] < 1.0, s
    assert s["stable"]
    # the onboard touchdown report agrees with the contact truth
    ev = next(a for _, n, a in rec.events if n == "TOUCHDOWN")
    assert abs(ev["v_vertical_mps"] - s["v_vertical_mps"]) < 0.3, (ev, s)
    assert abs(ev["v_lateral_mps"] - s["v_lateral_mps"]) < 0.15, (ev, s)
    assert ev["rate_dps"] < 1.0


def test_nominal_landing_within_100_m_of_the_target(run):
    """Perfect OD: what is left is the inertial navigation error under thrust (attitude
    knowledge with the SSU off × 1.9 km/s of Δv, IMU scale factors and misalignments) and the
    ≤ 20 m divert to the safe spot; guidance brings the vehicle to where navigation puts the
    target."""
    _, rec, s = run
    print(f"\nnominal: miss {s['miss_m']:.1f} m, onboard range to target "
          f"{s['nav_range_to_target_m']:.1f} m, margin {s['prop_margin_kg']:.2f} kg")
    assert s["miss_m"] < 100.0, s
    assert s["nav_range_to_target_m"] < 40.0, s
    div = [a for _, n, a in rec.events if n == "DIVERT"]
    assert len(div) == 1 and div[0]["divert_m"] <= 20.0


def test_dispersed_landing_within_the_paper_1_km(dispersed):
    """With one draw of the paper's OD errors the miss adds the OD position error carried
    through the descent; the paper's requirement is a dispersion below 1 km."""
    _, rec, s = dispersed
    print(f"\ndispersed OD: miss {s['miss_m']:.1f} m, touchdown {s['v_vertical_mps']:.2f} / "
          f"{s['v_lateral_mps']:.2f} m/s, {s['rate_dps']:.2f} deg/s, margin "
          f"{s['prop_margin_kg']:.2f} kg")
    assert s["miss_m"] < 1000.0, s
    assert s["v_lateral_mps"] < 0.5 and s["v_vertical_mps"] < 1.0 and s["rate_dps"] < 1.0, s
    assert s["stable"]


def test_propellant_margin_is_positive_and_gauged(run):
    _, rec, s = run
    assert s["prop_margin_kg"] > 3.0, s
    # book-kept gauge vs truth
    assert abs(s["prop_onboard_kg"] - s["prop_margin_kg"]) < 2.5, s


def test_llrf_aiding_keeps_the_altitude_error_small(run):
    _, rec, _ = run
    errs = [abs(tt["nav_err_up_m"]) for t, tt, tm in rec.samples
            if tm["descent_phase"] == "APPROACH" and "nav_err_up_m" in tt]
    assert errs and max(errs) < 10.0, max(errs)
    valid = [tm["llrf_valid"] for t, tt, tm in rec.samples if tm["descent_phase"] == "APPROACH"]
    assert sum(valid) >= 0.9 * len(valid)


def test_descent_telemetry_keys(run):
    _, rec, _ = run
    tm = rec.tm_end
    keys = ("descent_phase", "nav_alt_m", "nav_vh_mps", "nav_vv_mps", "nav_range_to_target_m",
            "t_go_s", "thrust_cmd_n", "prop_kg", "llrf_active", "llrf_range_m", "llrf_valid",
            "llrf1_healthy", "llrf2_healthy", "slrf_valid_count", "tdd_alt_m", "tdd_vv_mps",
            "touchdown_detected", "predescent_steps")
    assert set(keys) <= set(tm)
    assert tm["slrf_valid_count"] == 4
    assert abs(tm["tdd_alt_m"]) < 0.2
    # Approach telemetry: t_go counts down, thrust inside the vehicle's range
    app = [tm for _, _, tm in rec.samples if tm["descent_phase"] == "APPROACH"]
    tg = [x["t_go_s"] for x in app]
    assert all(b < a for a, b in zip(tg, tg[1:]))
    assert all(455.0 <= x["thrust_cmd_n"] <= 805.0 for x in app)
    assert math.isfinite(app[0]["nav_range_to_target_m"])


def test_rotated_about_z_to_the_landing_azimuth(run):
    """+X_B (the solar panel) is turned towards the Sun's azimuth before touchdown (paper:
    "rotated along the Z axis to ensure desired landing azimuth to ensure power generation")."""
    _, rec, _ = run
    tr = rec.truth_end
    from onboard_sim.frames import rotate, unit

    up = unit(tr["r_BM_I_m"])
    x = rotate(tuple(tr["q_BI"]), (1.0, 0.0, 0.0))
    sun = tr["sun_I"]

    def horiz(a):
        d = sum(p * q for p, q in zip(a, up))
        return unit(tuple(p - d * q for p, q in zip(a, up)))

    c = sum(p * q for p, q in zip(horiz(x), horiz(sun)))
    assert math.degrees(math.acos(max(-1.0, min(1.0, c)))) < 10.0


def _cycles(rec, *phases):
    return [c for c in rec.cycles if c.phase in phases]


def test_mass_and_com_estimates_track_the_truth_in_braking_and_approach(run):
    """Paper: "Estimates of the vehicle mass and CG are computed using IMU measurements and
    known propulsion system performance parameters". The F/a estimate divides the *commanded
    nominal* force by the sensed acceleration; once the RCTs assist (from ≈ 240 s after PDI)
    the pulsed RCTs give less than nominal, and the estimate over-reads by ≈ 9.5 kg: measured
    worst 2.82 % in Braking and 3.11 % (8.5 kg) in the Approach, 800 s after PDI. The bounds
    are 3 % in Braking and 3.5 % in the Approach; the CoM estimate (tank model at the book-kept
    propellant, against the truth with slosh) stays within 2.4 mm, bound 5 mm."""
    _, rec, _ = run
    for phase, bound in (("BRAKING", 0.03), ("APPROACH", 0.035)):
        cyc = _cycles(rec, phase)
        assert len(cyc) > 4000, phase
        worst_mass = max(abs(c.mass_est_kg - c.mass_true_kg) / c.mass_true_kg for c in cyc)
        worst_cm = max(c.cm_err_m for c in cyc)
        print(f"\n{phase}: mass estimate within {100 * worst_mass:.2f} %, CoM within "
              f"{1000 * worst_cm:.2f} mm")
        assert worst_mass < bound, (phase, worst_mass)
        assert worst_cm < 0.005, (phase, worst_cm)


def test_braking_main_engine_steady_inner_ring_pulsed_and_turn_unpowered(run):
    """Braking: the main engine steady on (no toggle) and the inner ring pulsed for the residual
    thrust above the engine's 460 N (``ThrustManager``); Turn: the main engine off, the RCTs
    carry the vehicle."""
    _, rec, _ = run
    braking = _cycles(rec, "BRAKING")
    assert braking and all(c.me_on for c in braking)
    pulsed = sum(c.inner_partial > 0 for c in braking) / len(braking)
    assert pulsed > 0.25, pulsed          # audit: 57.8 % of the cycles
    assert sum(c.inner_on_ns for c in braking) > 0
    turn = _cycles(rec, "TURN")
    assert turn and not any(c.me_on for c in turn)
    assert all(c.inner_on_ns > 0 for c in turn)


def test_terminal_main_engine_pulsed_then_cut_off_then_free_fall(run):
    """Paper: the main engine in pulse mode with the RCTs for the sink rate, main-engine
    cut-off about 2 m, RCT cut-off about 1 m, free fall. The cut-offs act on the terminal
    filter's footpad clearance (``DescentConfig.me_cutoff_m`` 1.3 m and ``rct_cutoff_m``
    0.15 m); the SLRFs sit 0.70 m above the pads, so these are 2.0 m and 0.85 m of sensor
    height (module docstring of ``onboard_sim.fsw.descent``)."""
    from onboard_sim.fsw.descent import DescentConfig

    cfg = DescentConfig()
    _, rec, _ = run
    powered = _cycles(rec, "TERMINAL", "VERTICAL")
    toggles = sum(a.me_on != b.me_on for a, b in zip(powered, powered[1:]))
    assert toggles > 10, toggles           # pulse mode (audit: 68 + 20 toggles)
    on_h = [c.clearance_m for c in powered if c.me_on and math.isfinite(c.clearance_m)]
    assert on_h and min(on_h) > cfg.me_cutoff_m, min(on_h)
    # after the main-engine cut-off nothing but the RCTs until the RCT cut-off
    assert not any(c.me_on for c in _cycles(rec, "FREE_FALL", "LANDED"))
    ff = _cycles(rec, "FREE_FALL")
    assert ff, "no free fall"
    # FREE_FALL starts in the cycle the clearance first reads ≤ rct_cutoff_m: at most one
    # cycle of sink (< 1 m/s × 0.1 s) below it
    h_ff = ff[0].clearance_m
    assert cfg.rct_cutoff_m - 0.1 <= h_ff <= cfg.rct_cutoff_m, h_ff
    assert all(c.inner_on_ns == 0 and not c.me_on for c in ff)
    print(f"\nlast main-engine pulse at {min(on_h):.2f} m clearance, free fall from "
          f"{h_ff:.2f} m clearance ({h_ff + 0.70:.2f} m SLRF height), {len(ff)} cycles")


def test_thruster_fdir_declares_nothing_in_a_nominal_descent(run):
    """Every RCT fires when commanded: the thruster FDIR declares nothing from the pre-descent
    sequence to touchdown, and block 1 flies the whole descent."""
    _, rec, _ = run
    assert [e for e in rec.events if e[1] in ("THRUSTER_DECLARED", "BLOCK_SWITCH")] == []
    assert rec.tm_end["thr_failed_mask"] == 0 and rec.tm_end["thr_active_block"] == 1


def _range_check_tolerance_m(rec, t_check, truth):
    """The physical bound on a healthy unit's range-check residual, m: LLRF ±1 m (3σ), plus,
    divided by the sine of the boresight depression (altitude / slant at the check): the
    navigated altitude error before the first returns (the largest over the minute before the
    check, from the truth) and 15 m of onboard terrain-model height error (3σ of the aiding's
    5 m: the 500 m-grid copy's bilinear error), plus the navigated horizontal error times
    tan 10° (a mare slope bound) over the same sine."""
    sin_e = truth["alt_terrain_m"] / truth["llrf_range_m"]
    err = [tt for t, tt, _ in rec.samples if t_check - 60.0 <= t <= t_check]
    up = max(abs(tt["nav_err_up_m"]) for tt in err)
    h = max(tt["nav_err_h_m"] for tt in err)
    return 1.0 + (up + 15.0 + h * math.tan(math.radians(10.0))) / sin_e


@pytest.mark.parametrize("which", ["run", "dispersed"])
def test_pspo_range_check_in_braking_finds_both_units_healthy(which, request):
    """The measured part of the PSPO check: before PDI the checkout cannot range (slant
    ≈ 33 km > 16 km) and says so; the first returns in Braking are compared with the range
    predicted from navigation and the terrain model, for both units (the standby one is
    powered too); both pass, with residuals within the physical tolerance."""
    _, rec, _ = request.getfixturevalue(which)
    co = {a["index"]: a for _, n, a in rec.events if n == "LLRF_CHECKOUT"}
    assert {i: (a["healthy"], a["bit_ok"], a["ranged"]) for i, a in co.items()} == {
        1: (True, True, False), 2: (True, True, False)}
    assert all(math.isnan(a["residual_m"]) for a in co.values())
    checks = rec.range_checks
    assert sorted(a["index"] for _, a, _ in checks) == [1, 2]
    t_pdi, t_app = rec.phase_t_s["BRAKING"], rec.phase_t_s["APPROACH"]
    for t, a, truth in checks:
        tol = _range_check_tolerance_m(rec, t, truth)
        print(f"\n{which}: LLRF {a['index']} range check at PDI + {t - t_pdi:.0f} s: "
              f"residual {a['residual_m']:+.2f} m, tolerance {tol:.1f} m")
        assert t_pdi < t < t_app
        assert a["healthy"] is True and a["returns"] == 5 and a["missed"] == 0
        assert abs(a["residual_m"]) <= tol, (a, tol)
    assert rec.tm_end["llrf1_healthy"] is True and rec.tm_end["llrf2_healthy"] is True
    assert rec.tm_end["llrf1_bit_ok"] is True and rec.tm_end["llrf2_bit_ok"] is True
    assert math.isfinite(rec.tm_end["llrf1_residual_m"])
    assert not [n for _, n, _ in rec.events if n in ("LLRF_INVALID", "LLRF_BIT_FAULT")]


def test_pspo_range_check_flags_a_biased_standby_unit_and_changes_nothing_else(run, biased):
    """LLRF 2 reads 500 m long (sim control ``llrf_bias``, BIT clean): its range check fails
    (residual the bias, within the same tolerance), ``llrf2_healthy`` goes false, so the
    ground's llrf_switch would refuse it; LLRF 1 passes. Pure monitoring: the flight is the
    nominal one, bit for bit."""
    _, rec, s = biased
    _, rec0, s0 = run
    rc = {a["index"]: (t, a, truth) for t, a, truth in rec.range_checks}
    t, a, truth = rc[2]
    tol = _range_check_tolerance_m(rec, t, truth)
    assert a["healthy"] is False and abs(a["residual_m"] - LLRF2_BIAS_M) <= tol, (a, tol)
    assert rc[1][1]["healthy"] is True
    assert rec.tm_end["llrf2_healthy"] is False and rec.tm_end["llrf1_healthy"] is True
    assert rec.tm_end["llrf2_bit_ok"] is True
    assert not [n for _, n, _ in rec.events if n == "LLRF_INVALID"]
    assert s == s0 | {"rtf": s["rtf"]}
    assert rec.touchdown == rec0.touchdown
