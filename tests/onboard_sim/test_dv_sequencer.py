"""Δv sequencer: timeline pieces against closed forms, then whole sequences on the spacecraft:
a DOI-like main-engine burn against the paper's Figure 18/19 bounds, RCT/TIMER and PROFILE
burns, abort, and Safe / Rate Safe hand-over under injected faults with recovery by command.

Errors are truth-based: control error = angle between the true attitude and the attitude the
FSW steers to (``FlightSoftware.target_q_BI``); estimation error = true vs estimated attitude.
"Slew error" is the control error to the moving slew reference. The slew starts at the
vehicle's current estimated attitude, so it needs no capture transient: it is bounded from slew
start to slew end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import pytest

from groundops.dictionary import load as load_dictionary
from onboard_sim import frames as fr
from onboard_sim.errors import CommandRejected, InvalidFaultParameter
from onboard_sim.fsw.dv_sequencer import (
    AttitudeProfile,
    DvCommand,
    DvSequencer,
    DvSequencerConfig,
    DvState,
    SlewPlan,
    burn_attitude,
    slew_profile,
)
from onboard_sim.fsw.gnc import sun_pointing_target
from onboard_sim.spacecraft import Spacecraft

S = 1_000_000_000
DEG = math.pi / 180.0
DICTIONARY = load_dictionary()


def _assert_encodable(events: list[tuple[float, str, dict]]) -> None:
    """Every onboard event is in the dictionary (the ICD) and encodes with its arguments."""
    for _, name, args in events:
        ev = DICTIONARY.events[name]
        assert set(args) == {a.name for a in ev.args} or name == "MODE_CHANGE", (name, args)
        if name != "MODE_CHANGE":          # the node maps "autonomous" to the enum "cause"
            ev.encode(args)


# --- pieces --------------------------------------------------------------------------------------


def test_slew_profile_closed_form() -> None:
    """Trapezoid: t_acc = ω/α, coast (θ − α t_acc²)/ω; triangle below θ = ω²/α with
    t_acc = √(θ/α); the profile integrates back to θ."""
    w, a = 0.8 * DEG, 0.05 * DEG
    ta, wp, tc = slew_profile(90 * DEG, w, a)
    assert ta == pytest.approx(16.0) and wp == pytest.approx(w)
    assert tc == pytest.approx((90 * DEG - a * 16.0 ** 2) / w)
    assert a * ta * ta + wp * tc == pytest.approx(90 * DEG, rel=1e-12)
    ta, wp, tc = slew_profile(5 * DEG, w, a)            # 5° < ω²/α = 12.8°
    assert tc == 0.0 and ta == pytest.approx(math.sqrt(5 * DEG / a)) and wp < w


@pytest.mark.parametrize("angle_deg", [3.0, 90.0, 179.0])
def test_slew_plan_is_rest_to_rest_about_one_axis(angle_deg: float) -> None:
    """The reference starts at q0 and ends exactly at q1, at rest; mid-slew it turns about the
    eigen-axis at the planned rate; the rate is the derivative of the attitude (checked by a
    finite difference to 1e-6 rad/s)."""
    q0 = fr.q_from_rotvec((0.1, -0.2, 0.3))
    ax = fr.unit((0.3, 1.0, -0.5))
    q1 = fr.q_mul(q0, fr.q_from_rotvec(fr.scale(angle_deg * DEG, ax)))
    p = SlewPlan(1_000 * S, q0, q1, 0.8 * DEG, 0.05 * DEG)
    assert p.angle == pytest.approx(angle_deg * DEG, abs=1e-9)
    assert fr.q_angle(fr.q_mul(fr.q_conj(p.at(p.t0_ns).q_RI), q0)) < 1e-12
    end = p.at(p.end_ns)
    assert fr.q_angle(fr.q_mul(fr.q_conj(end.q_RI), q1)) < 1e-12 and end.w_R == (0, 0, 0)
    tm = p.t0_ns + int(p.duration_s * 0.5e9)
    mid = p.at(tm)
    nxt = p.at(tm + 1_000_000)
    rate = fr.scale(1e3, fr.q_to_rotvec(fr.q_mul(fr.q_conj(mid.q_RI), nxt.q_RI)))
    assert fr.norm(fr.sub(rate, mid.w_R)) < 1e-6
    assert fr.norm(fr.cross(mid.w_R, ax)) < 1e-12


def test_burn_attitude_puts_thrust_on_dir_and_panel_towards_sun() -> None:
    """+Z_B along dir_I; the Sun lies in the body X-Z half-plane with X towards it, so a burn
    across the Sun line keeps the panel normal on the Sun exactly."""
    sun = fr.unit((0.3, -0.9, 0.2))
    across = fr.unit(fr.cross(sun, (0.0, 0.0, 1.0)))
    for d in (across, fr.unit((1.0, 0.5, 0.5)), sun):
        q = burn_attitude(d, sun)
        assert fr.norm(fr.sub(fr.rotate(q, (0.0, 0.0, 1.0)), d)) < 1e-12
        s_b = fr.rotate_inv(q, sun)
        assert abs(s_b[1]) < 1e-12 or abs(fr.dot(d, sun)) > 0.999
        assert s_b[0] >= -1e-12
    assert fr.angle_between(fr.rotate(burn_attitude(across, sun), (1, 0, 0)), sun) < 1e-9


def test_profile_slerp_hold_and_validation() -> None:
    """Between points the profile is the slerp with the segment's constant rate; before the
    first and after the last it holds; loading is in order with unit quaternions only."""
    prof = AttitudeProfile(4)
    q0 = fr.q_from_rotvec((0.0, 0.0, 0.2))
    q1 = fr.q_mul(q0, fr.q_from_rotvec((0.04, 0.0, 0.0)))
    prof.load(0, 0.0, q0)
    prof.load(1, 10.0, q1)
    r = prof.at(2.5)
    assert fr.q_angle(fr.q_mul(fr.q_conj(r.q_RI), fr.q_mul(q0, fr.q_from_rotvec((0.01, 0, 0))))) \
        < 1e-12
    assert r.w_R == pytest.approx((0.004, 0.0, 0.0), abs=1e-15)
    assert prof.at(-5.0).q_RI == prof.points[0][1] and prof.at(99.0).q_RI == prof.points[1][1]
    assert prof.check() is None
    for bad in ((3, 1.0, q0), (2, float("nan"), q0), (2, 20.0, (1.0, 0.1, 0.0, 0.0))):
        with pytest.raises(CommandRejected) as exc:
            prof.load(*bad)
        assert exc.value.code == 0x0502
    prof.load(1, -1.0, q1)            # replace: now times decrease
    assert "increase" in prof.check()


def _seq_in_burn(cmd: DvCommand, cfg: DvSequencerConfig) -> tuple[DvSequencer, int]:
    """A sequencer driven through the timeline up to ignition (synthetic inputs)."""
    seq = DvSequencer(cfg, 100_000_000)
    seq.configure(cmd)
    q = fr.Q_IDENTITY
    t_ign = 200 * S
    seq.start(t_ign, 0, q, (1.0, 0.0, 0.0))
    t = 0
    while seq.state is not DvState.BURN:
        seq.step(t, q, q, 0.0, 0.0, 0.0)
        t += 100_000_000
        if seq.state is DvState.SETTLE:
            q = seq.q_burn
    return seq, t - 100_000_000


@pytest.mark.parametrize("dv, inc, tail", [(20.0, 0.091, 0.0), (20.0, 0.091, 0.2),
                                           (3.0, 0.044, 0.0)])
def test_main_engine_cutoff_lands_inside_the_cycle(dv: float, inc: float, tail: float) -> None:
    """MAIN, constant IMU increment a per cycle (the sample at a cycle covers the previous one,
    so accumulation starts the cycle after ignition): the cut-off cycle is the first k ≥ 1
    with k a + a + tail ≥ Δv, and the valve closes (Δv − k a − tail)/a of the way into it, so
    the delivered Δv (accumulated + in-cycle part + tail-off) is the command to 1e-9 m/s."""
    cfg = DvSequencerConfig(me_tailoff_s=tail)
    seq, t_ign = _seq_in_burn(DvCommand("MAIN", dv, (0.0, 0.0, 1.0), "DV", 500.0, 5.0,
                                        "INERTIAL"), cfg)
    accel = inc / 0.1
    k = 0
    while seq.state is DvState.BURN:
        ref = seq.step(t_ign + k * 100_000_000, seq.q_burn, seq.q_burn, inc if k else 0.0,
                       0.0, accel)
        assert ref.thrust
        k += 1
    k_cut = k - 1
    assert k_cut == math.floor((dv - tail * accel) / inc - 1.0) + 1
    left = dv - k_cut * inc - tail * accel
    assert 0.0 < left <= inc
    assert ref.cut_after_ns == int(100_000_000 * left / inc)
    end = [a for n, a in seq.events if n == "DV_BURN_END"][0]
    assert end["reason"] == "DV" and end["duration_s"] == pytest.approx(k_cut * 0.1)
    delivered = end["dv_mps"] + ref.cut_after_ns / 100_000_000 * inc + tail * accel
    assert delivered == pytest.approx(dv, abs=1e-6)


@pytest.mark.parametrize("dv, inc", [(20.0, 0.091), (3.0, 0.044)])
def test_rct_cutoff_is_the_cycle_nearest_the_commanded_dv(dv: float, inc: float) -> None:
    """RCT: the thrusters are cut at the first cycle k ≥ 1 with k a + ½ a ≥ Δv, so
    |Δv delivered − Δv| ≤ ½ a (within one control cycle)."""
    seq, t_ign = _seq_in_burn(DvCommand("RCT", dv, (0.0, 0.0, 1.0), "DV", 500.0, 5.0,
                                        "INERTIAL"), DvSequencerConfig())
    k = 0
    while seq.state is DvState.BURN:
        ref = seq.step(t_ign + k * 100_000_000, seq.q_burn, seq.q_burn, inc if k else 0.0,
                       0.0, inc / 0.1)
        if seq.state is DvState.BURN:
            assert ref.thrust
        k += 1
    k_cut = k - 1
    assert k_cut == math.ceil(dv / inc - 0.5)
    assert not ref.thrust and ref.cut_after_ns is None
    end = [a for n, a in seq.events if n == "DV_BURN_END"][0]
    assert end["reason"] == "DV" and abs(end["dv_mps"] - dv) <= 0.5 * inc + 1e-12


def test_timer_cutoff_and_dv_backup_timer() -> None:
    """TIMER: cut at the first cycle with burn time ≥ max_duration_s, whatever the Δv; DV mode
    with too small a max_duration_s ends on the backup timer with reason TIMER."""
    for mode, dv, dur in (("TIMER", 100.0, 7.3), ("DV", 100.0, 4.0)):
        seq, t_ign = _seq_in_burn(DvCommand("RCT", dv, (0.0, 0.0, 1.0), mode, dur, 0.0,
                                            "INERTIAL"), DvSequencerConfig())
        k = 0
        while seq.state is DvState.BURN:
            seq.step(t_ign + k * 100_000_000, seq.q_burn, seq.q_burn, 0.04, 0.0, 0.4)
            k += 1
        end = [a for n, a in seq.events if n == "DV_BURN_END"][0]
        assert end["reason"] == "TIMER"
        assert end["duration_s"] == pytest.approx(math.ceil(dur * 10 - 1e-9) / 10)


# --- whole sequences on the spacecraft ------------------------------------------------------------


def _angle_deg(qa: fr.Quat, qb: fr.Quat) -> float:
    return math.degrees(fr.q_angle(fr.q_mul(fr.q_conj(qa), qb)))


@dataclass
class Record:
    """Per-phase maxima of a run."""

    ctl: dict[str, float] = field(default_factory=dict)
    est: dict[str, float] = field(default_factory=dict)
    sun: dict[str, float] = field(default_factory=dict)
    events: list[tuple[float, str, dict]] = field(default_factory=list)
    me_on_states: set[str] = field(default_factory=set)


def _cycle(sc: Spacecraft) -> tuple[list, dict, dict]:
    """One FSW cycle then its physics steps (the order of ``advance``), with telemetry and
    truth sampled at the FSW instant, so estimate, target and truth refer to the same time."""
    ev = sc.step_fsw()
    tm, tr = sc.telemetry(), sc.truth()
    for _ in range(sc.fsw_period_ns // sc.physics_period_ns):
        sc.step_physics()
    return ev, tm, tr


def _run(sc: Spacecraft, seconds: float, rec: Record, until: str | None = None) -> None:
    """Advance cycle by cycle, recording truth errors per dvs_state (and per mode outside)."""
    end = sc.time_ns + int(seconds * S)
    while sc.time_ns < end:
        t = sc.time_ns
        ev, tm, tr = _cycle(sc)
        rec.events += [(t / S, n, a) for n, a in ev]
        key = tm["dvs_state"] if sc.mode == "NORMAL" else sc.mode
        q_t = tuple(tr["q_BI"])
        q_e = (tm["q_BI_w"], tm["q_BI_x"], tm["q_BI_y"], tm["q_BI_z"])
        rec.est[key] = max(rec.est.get(key, 0.0), _angle_deg(q_t, q_e))
        rec.sun[key] = max(rec.sun.get(key, 0.0), tr["sun_angle_deg"])
        target = sc.fsw.target_q_BI
        if target is not None:
            rec.ctl[key] = max(rec.ctl.get(key, 0.0), _angle_deg(q_t, target))
        if tm["me_on"]:
            rec.me_on_states.add(key)
        if until is not None and any(n == until for n, _ in ev):
            return
    if until is not None:
        raise AssertionError(f"no {until} within {seconds} s: {rec.events[-8:]}")


def _retrograde(sc: Spacecraft) -> tuple[float, float, float]:
    v = fr.unit(sc.truth()["v_BM_I_mps"])
    return (-v[0], -v[1], -v[2])


def _tilted_dir(sc: Spacecraft, deg: float) -> tuple[float, float, float]:
    """Thrust direction a ``deg`` rotation about the Sun line away from the Sun-pointing
    target's +Z (a short slew that keeps the panel on the Sun)."""
    q_t = sun_pointing_target(sc.fsw._sun_I(sc.time_ns))
    z, y = fr.rotate(q_t, (0.0, 0.0, 1.0)), fr.rotate(q_t, (0.0, 1.0, 0.0))
    c, s = math.cos(deg * DEG), math.sin(deg * DEG)
    return (c * z[0] + s * y[0], c * z[1] + s * y[1], c * z[2] + s * y[2])


def _perilune_altitude_km(r: list[float], v: list[float]) -> float:
    mu = 4.9028e12
    rn, v2 = fr.norm(r), fr.dot(v, v)
    a = 1.0 / (2.0 / rn - v2 / mu)
    h = fr.norm(fr.cross(r, v))
    e = math.sqrt(max(0.0, 1.0 - h * h / (mu * a)))
    return (a * (1.0 - e) - 1737.4e3) / 1e3


def test_doi_sequence_meets_the_paper_bounds() -> None:
    """DOI-like: 20 m/s retrograde main-engine burn from the 100 km circular orbit (lowers
    perilune to ≈ 12.6 km: v_circ − v_apo of 100 × 12.6 km = 1633.5 − 1613.5 m/s). Paper
    Figure 18/19 bounds, truth-based: Sun pointing within 15°, slews within 1° of the slewing
    reference, burn within 0.2° of the burn attitude, estimation within 0.2° during the burn
    (SSU updates off). Timeline events in order; engine on only in BURN; the burn ends within
    one control cycle of 20 m/s (IMU and truth), and the orbit's perilune is ≈ 12.6 km."""
    sc = Spacecraft("lunar-orbit", seed=1)
    rec = Record()
    _run(sc, 30.0, rec)
    sc.configure_dv(engine="MAIN", dv_mps=20.0, dir_I=_retrograde(sc), end_mode="DV",
                    max_duration_s=60.0, settle_s=20.0, attitude_ref="INERTIAL")
    dv0 = sc.truth()["dv_I_mps"]
    sc.start_dv(sc.epoch_ns + sc.time_ns + 290 * S)
    _run(sc, 900.0, rec, until="DV_COMPLETE")
    _run(sc, 60.0, rec)
    names = [(n, a.get("phase", a.get("enabled"))) for _, n, a in rec.events
             if n.startswith("DV_") or n == "SSU_UPDATES"]
    assert names == [("DV_CONFIGURED", None), ("DV_ARMED", None), ("DV_PHASE", "FWD_SLEW"),
                     ("SSU_UPDATES", False), ("DV_PHASE", "SETTLE"), ("SSU_UPDATES", True),
                     ("DV_PHASE", "BURN"), ("SSU_UPDATES", False), ("DV_BURN_END", None),
                     ("DV_PHASE", "REV_SLEW"), ("DV_COMPLETE", None), ("SSU_UPDATES", True)]
    assert not [n for _, n, _ in rec.events if n in ("MODE_CHANGE", "ATT_CONSISTENCY")]
    _assert_encodable(rec.events)
    report = {k: (round(rec.ctl.get(k, 0), 3), round(rec.est[k], 3)) for k in rec.est}
    print("\nDOI per phase: max control error deg (truth vs target), max estimation error deg,"
          " max Sun angle deg")
    for k in rec.est:
        print(f"  {k:9s} {rec.ctl.get(k, float('nan')):7.3f} {rec.est[k]:7.4f} {rec.sun[k]:6.2f}")
    for k in ("IDLE", "ARMED", "COMPLETE"):
        assert rec.ctl[k] < 15.0 and rec.sun[k] < 15.0, report
    assert rec.ctl["FWD_SLEW"] < 1.0 and rec.ctl["REV_SLEW"] < 1.0, report
    assert rec.ctl["BURN"] < 0.2, report
    assert rec.est["BURN"] < 0.2, report
    # The valve closes inside the cut-off cycle, the first one of REV_SLEW.
    assert rec.me_on_states == {"BURN", "REV_SLEW"}
    end = next(a for _, n, a in rec.events if n == "DV_BURN_END")
    tm, tr = sc.telemetry(), sc.truth()
    a_cycle = 0.1 * 20.0 / end["duration_s"]           # Δv of one control cycle, m/s
    dv_truth = fr.norm(fr.sub(tr["dv_I_mps"], dv0))
    print(f"DOI: one cycle {a_cycle:.4f} m/s, onboard {tm['dv_accum_mps']:.4f} m/s, "
          f"truth {dv_truth:.4f} m/s")
    assert end["reason"] == "DV" and 0.1 < a_cycle < 0.13  # 460 N + inner RCTs on 455 kg
    # Sub-cycle cut-off: well inside one cycle's Δv (IMU noise and the tail-off prediction).
    assert abs(tm["dv_accum_mps"] - 20.0) <= 0.25 * a_cycle
    assert abs(dv_truth - 20.0) <= 0.25 * a_cycle
    assert _perilune_altitude_km(tr["r_BM_I_m"], tr["v_BM_I_mps"]) == pytest.approx(12.6, abs=2.0)
    assert tm["dvs_state"] == "COMPLETE" and tm["burn_elapsed_s"] == end["duration_s"]
    assert tm["mass_est_kg"] == pytest.approx(tr["mass_kg"], abs=3.0)
    print(f"  burn {end['duration_s']:.1f} s, IMU Δv {tm['dv_accum_mps']:.3f} m/s, truth Δv "
          f"{dv_truth:.3f} m/s, one cycle {a_cycle:.3f} m/s, perilune "
          f"{_perilune_altitude_km(tr['r_BM_I_m'], tr['v_BM_I_mps']):.1f} km")


def _short_burn(sc: Spacecraft, engine: str, dv: float, end_mode: str = "DV",
                max_duration_s: float = 60.0, attitude_ref: str = "INERTIAL",
                tilt_deg: float = 30.0, lead_s: float = 100.0) -> None:
    sc.configure_dv(engine=engine, dv_mps=dv, dir_I=_tilted_dir(sc, tilt_deg),
                    end_mode=end_mode, max_duration_s=max_duration_s, settle_s=10.0,
                    attitude_ref=attitude_ref)
    sc.start_dv(sc.epoch_ns + sc.time_ns + int(lead_s * S))


def test_rct_timer_burn() -> None:
    """RCT-only burn on a timer: inner ring (8 RCTs) held on, outer block off-modulating, main
    engine never commanded; the burn lasts max_duration_s to the cycle; the IMU Δv agrees with
    the truth to 2 % and with the nominal thrust (8 × 22 N + 4 × 22 N cos 10° off-modulated)
    to 10 %."""
    sc = Spacecraft("lunar-orbit", seed=3)
    sc.advance(5 * S)
    _short_burn(sc, "RCT", 50.0, end_mode="TIMER", max_duration_s=8.0)
    rec = Record()
    _run(sc, 200.0, rec, until="DV_PHASE")                  # FWD_SLEW
    _run(sc, 200.0, rec, until="DV_PHASE")                  # SETTLE
    _run(sc, 200.0, rec, until="DV_PHASE")                  # BURN
    dv0 = sc.truth()["dv_I_mps"]
    while sc.fsw.sequencer.slew is None:        # burn and post-burn hold: Δv is accumulated
        _run(sc, 0.1, rec)
    dv_truth = fr.norm(fr.sub(sc.truth()["dv_I_mps"], dv0))
    dv_imu = sc.telemetry()["dv_accum_mps"]
    _run(sc, 200.0, rec, until="DV_COMPLETE")
    end = next(a for _, n, a in rec.events if n == "DV_BURN_END")
    assert end["reason"] == "TIMER" and end["duration_s"] == pytest.approx(8.0)
    assert rec.me_on_states == set()
    assert rec.ctl["BURN"] < 0.2
    assert dv_imu == pytest.approx(dv_truth, rel=0.02)
    nominal = (8 * 22.0 + 4 * 22.0 * math.cos(10 * DEG)) * 8.0 / sc.truth()["mass_kg"]
    assert dv_imu == pytest.approx(nominal, rel=0.10)


def test_rct_burn_skips_a_declared_inner_thruster_and_its_partner() -> None:
    """Declared failure of inner RCT 9 (index 9): it and its matched opposite (13) stay off in
    an RCT burn, the other six inner RCTs are on every cycle of the burn."""
    sc = Spacecraft("lunar-orbit", seed=4)
    sc.declare_thruster_failed(9, True)
    assert sc.fsw.inner_dv_thrusters() == (8, 10, 11, 12, 14, 15)
    _short_burn(sc, "RCT", 1.0)
    masks = []
    while sc.telemetry()["dvs_state"] not in ("REV_SLEW", "ABORTED"):
        sc.advance(sc.fsw_period_ns)
        if sc.telemetry()["dvs_state"] == "BURN":
            masks.append(sc.telemetry()["thr_on_mask"])
    inner = sum(1 << j for j in (8, 10, 11, 12, 14, 15))
    assert masks and all(m & 0xFF00 == inner for m in masks)


def test_profile_burn_tracks_the_uploaded_profile() -> None:
    """PROFILE reference: the burn attitude turns 3° about the panel normal over 10 s; the
    vehicle follows the slerped profile within 0.2° during the burn, and a profile cannot be
    changed while the sequence runs (0x0501)."""
    sc = Spacecraft("lunar-orbit", seed=5)
    sc.advance(5 * S)
    q0 = burn_attitude(_tilted_dir(sc, 30.0), sc.fsw._sun_I(sc.time_ns))
    q1 = fr.q_mul(q0, fr.q_from_rotvec((3 * DEG, 0.0, 0.0)))
    sc.load_profile_point(0, 0.0, q0)
    sc.load_profile_point(1, 10.0, q1)
    _short_burn(sc, "MAIN", 8.0, attitude_ref="PROFILE")
    with pytest.raises(CommandRejected) as exc:
        sc.clear_profile()
    assert exc.value.code == 0x0501
    rec = Record()
    _run(sc, 200.0, rec, until="DV_BURN_END")
    assert rec.ctl["BURN"] < 0.2
    end = next(a for _, n, a in rec.events if n == "DV_BURN_END")
    expect = fr.q_mul(q0, fr.q_from_rotvec((3 * DEG * min(1.0, end["duration_s"] / 10), 0, 0)))
    assert _angle_deg(tuple(sc.truth()["q_BI"]), expect) < 0.2 + 0.1 * 0.3   # + one cycle


def test_commands_are_checked() -> None:
    """Configuration arguments outside what the FSW knows: 0x0502 naming the argument; start
    without configuration, too soon, outside NORMAL or while running: 0x0501 saying what to do;
    abort with nothing running: 0x0501; PROFILE without points: 0x0501; a commanded mode change
    out of NORMAL aborts an armed sequence (DV_ABORTED MODE_CHANGE)."""
    sc = Spacecraft("lunar-orbit", seed=6)
    now = sc.epoch_ns + sc.time_ns
    good = dict(engine="MAIN", dv_mps=5.0, dir_I=(0.0, 0.0, 1.0), end_mode="DV",
                max_duration_s=30.0, settle_s=10.0, attitude_ref="INERTIAL")
    with pytest.raises(CommandRejected) as exc:
        sc.start_dv(now + 600 * S)
    assert exc.value.code == 0x0501 and "configur" in exc.value.message
    for k, v in (("engine", "ION"), ("end_mode", "FUEL"), ("attitude_ref", "SUN"),
                 ("dv_mps", -1.0), ("max_duration_s", 0.0), ("settle_s", -2.0),
                 ("dir_I", (0.0, 0.0, 0.0))):
        with pytest.raises(CommandRejected) as exc:
            sc.configure_dv(**{**good, k: v})
        assert exc.value.code == 0x0502 and k in exc.value.message
    sc.configure_dv(**good)
    assert sc.step_fsw() == [("DV_CONFIGURED", {"dv_mps": 5.0, "engine": "MAIN"})]
    assert sc.telemetry()["dvs_state"] == "CONFIGURED" and sc.telemetry()["dv_cmd_mps"] == 5.0
    with pytest.raises(CommandRejected) as exc:
        sc.start_dv(now + 20 * S)
    assert exc.value.code == 0x0501 and "ahead" in exc.value.message
    with pytest.raises(CommandRejected) as exc:
        sc.abort_dv()
    assert exc.value.code == 0x0501
    sc.start_dv(now + 900 * S)
    ev = sc.step_fsw()
    assert ev[0][0] == "DV_ARMED" and ev[0][1]["start_in_s"] == pytest.approx(900.0, abs=0.2)
    assert sc.telemetry()["dv_time_to_start_s"] == pytest.approx(899.9, abs=0.2)
    for call in (lambda: sc.configure_dv(**good), lambda: sc.start_dv(now + 2000 * S),
                 lambda: sc.load_profile_point(0, 0.0, (1.0, 0.0, 0.0, 0.0))):
        with pytest.raises(CommandRejected) as exc:
            call()
        assert exc.value.code == 0x0501
    sc.abort_dv()
    assert sc.step_fsw()[0] == ("DV_ABORTED", {"reason": "COMMAND"})
    sc.configure_dv(**{**good, "attitude_ref": "PROFILE"})
    with pytest.raises(CommandRejected) as exc:
        sc.start_dv(now + 900 * S)
    assert exc.value.code == 0x0501 and "profile" in exc.value.message
    sc.load_profile_point(0, 0.0, (1.0, 0.0, 0.0, 0.0))
    sc.start_dv(now + 900 * S)
    sc.step_fsw()
    sc.request_mode("SAFE")                    # a commanded mode change aborts the sequence
    assert sc.step_fsw() == [
        ("MODE_CHANGE", {"from_mode": "NORMAL", "to_mode": "SAFE", "autonomous": False}),
        ("DV_ABORTED", {"reason": "MODE_CHANGE"})]
    with pytest.raises(CommandRejected) as exc:
        sc.start_dv(now + 900 * S)
    assert exc.value.code == 0x0501 and "NORMAL" in exc.value.message


def test_abort_in_settle_returns_to_sun_pointing() -> None:
    """Abort while settling at the burn attitude (45° off Sun pointing): DV_ABORTED(COMMAND),
    no burn, the Normal law brings the vehicle back inside 15° of Sun pointing."""
    sc = Spacecraft("lunar-orbit", seed=7)
    _short_burn(sc, "MAIN", 5.0, tilt_deg=45.0, lead_s=120.0)
    rec = Record()
    _run(sc, 200.0, rec, until="DV_PHASE")                  # FWD_SLEW
    _run(sc, 200.0, rec, until="DV_PHASE")                  # SETTLE
    assert sc.telemetry()["dvs_state"] == "SETTLE"
    sc.abort_dv()
    _run(sc, 150.0, rec)
    assert ("DV_ABORTED", {"reason": "COMMAND"}) in [(n, a) for _, n, a in rec.events]
    assert not rec.me_on_states and sc.telemetry()["dvs_state"] == "ABORTED"
    q_t = sun_pointing_target(sc.fsw._sun_I(sc.time_ns))
    assert _angle_deg(tuple(sc.truth()["q_BI"]), q_t) < 15.0 and sc.mode == "NORMAL"


def test_sun_loss_during_slew_hands_over_to_safe_and_recovers() -> None:
    """CASS blinded during the forward slew: SUN_LOST, after the 10 s persistence SAFE
    (autonomous) and DV_ABORTED(SUN_LOST), engine never on; once the CASS sees again, Safe mode
    holds the Sun and NORMAL is accepted by command."""
    sc = Spacecraft("lunar-orbit", seed=8)
    _short_burn(sc, "MAIN", 5.0)
    rec = Record()
    _run(sc, 100.0, rec, until="DV_PHASE")                  # FWD_SLEW
    sc.advance(5 * S)
    sc.inject_fault("sun_sensors_blind", enabled=True)
    t0 = sc.time_ns
    _run(sc, 20.0, rec, until="DV_ABORTED")
    assert 10.0 <= (sc.time_ns - t0) / S <= 10.3
    assert [(n, a) for _, n, a in rec.events[-3:]] == [
        ("MODE_CHANGE", {"from_mode": "NORMAL", "to_mode": "SAFE", "autonomous": True}),
        ("SAFE_ENTRY", {"reason": "SUN_LOST"}), ("DV_ABORTED", {"reason": "SUN_LOST"})]
    assert sc.mode == "SAFE" and not rec.me_on_states
    _assert_encodable(rec.events)
    sc.inject_fault("sun_sensors_blind", enabled=False)
    _run(sc, 120.0, rec)
    assert sc.telemetry()["safe_phase"] == "SUN_HOLD" and sc.truth()["sun_angle_deg"] < 10.0
    sc.request_mode("NORMAL")
    _run(sc, 60.0, rec)
    assert sc.mode == "NORMAL" and sc.truth()["sun_angle_deg"] < 15.0


def test_rate_spike_during_burn_hands_over_to_rate_safe_and_recovers() -> None:
    """A 30 deg/s spike about X (the Sun line) during a main-engine burn: the tracking law
    cannot null it within the 3 s persistence, so RATE_SAFE, DV_ABORTED(HIGH_RATE); the engine
    is commanded off at once (its thrust decays to under 1 % within 0.5 s) and no RCT fires;
    commanded SAFE damps the rates below 0.2 deg/s within 60 s and holds the Sun; NORMAL is then
    accepted."""
    sc = Spacecraft("lunar-orbit", seed=9)
    _short_burn(sc, "MAIN", 15.0)
    rec = Record()
    _run(sc, 200.0, rec, until="DV_PHASE")                  # FWD_SLEW
    _run(sc, 200.0, rec, until="DV_PHASE")                  # SETTLE
    _run(sc, 200.0, rec, until="DV_PHASE")                  # BURN
    sc.advance(S)
    sc.inject_fault("rate_spike", axis="x", delta_dps=30.0)
    t0 = sc.time_ns
    _run(sc, 10.0, rec, until="RATE_SAFE_ENTRY")
    assert 3.0 <= (sc.time_ns - t0) / S <= 3.3
    assert ("DV_ABORTED", {"reason": "HIGH_RATE"}) in [(n, a) for _, n, a in rec.events]
    _assert_encodable(rec.events)
    assert sc.telemetry()["me_on"] is False and sc.telemetry()["thr_on_mask"] == 0
    sc.advance(S // 2)
    assert sc.truth()["me_thrust_n"] < 4.6 and not any(sc.truth()["thr_on"])
    assert math.degrees(fr.norm(sc.truth()["omega_BI_B_rps"])) > 3.0
    sc.request_mode("SAFE")
    _run(sc, 60.0, rec)
    assert math.degrees(fr.norm(sc.truth()["omega_BI_B_rps"])) < 0.2
    _run(sc, 120.0, rec)
    assert sc.telemetry()["safe_phase"] == "SUN_HOLD" and sc.truth()["sun_angle_deg"] < 10.0
    sc.request_mode("NORMAL")
    _run(sc, 30.0, rec)
    assert sc.mode == "NORMAL" and sc.telemetry()["dvs_state"] == "ABORTED"


def test_engine_that_does_not_fire_aborts_the_burn() -> None:
    """Main engine failed off (truth): from 2 s after ignition the IMU Δv over the last second
    is below 30 % of what the commands should give (only the off-modulated outer block
    pushes), so the sequence aborts (FAULT) instead of burning to the backup timer; the burn
    time shows how long it tried."""
    sc = Spacecraft("lunar-orbit", seed=10)
    sc.inject_fault("main_engine_failed_off")
    assert sc.active_faults() == {"main_engine_failed_off": True}
    _short_burn(sc, "MAIN", 10.0)
    rec = Record()
    _run(sc, 200.0, rec, until="DV_ABORTED")
    assert ("DV_ABORTED", {"reason": "FAULT"}) in [(n, a) for _, n, a in rec.events]
    assert not any(n == "DV_BURN_END" for _, n, _ in rec.events)
    assert 2.0 <= sc.telemetry()["burn_elapsed_s"] <= 2.2
    assert sc.telemetry()["dv_accum_mps"] < 0.5 and sc.telemetry()["me_on"] is False
    _assert_encodable(rec.events)


def test_imu_loss_during_the_slew_aborts_the_sequence() -> None:
    """IMU failed (truth) during the forward slew: no rates and no Δv, so DV_ABORTED(FAULT) at
    the next cycle; the engine is never commanded."""
    sc = Spacecraft("lunar-orbit", seed=11)
    _short_burn(sc, "MAIN", 5.0)
    rec = Record()
    _run(sc, 100.0, rec, until="DV_PHASE")                  # FWD_SLEW
    sc.inject_fault("sensor_failed", sensor="IMU")
    assert sc.active_faults() == {"sensor_failed": ["IMU"]}
    _run(sc, 1.0, rec, until="DV_ABORTED")
    assert rec.events[-1][1:] == ("DV_ABORTED", {"reason": "FAULT"})
    assert not rec.me_on_states
    sc.inject_fault("clear")
    assert sc.active_faults() == {}
    with pytest.raises(InvalidFaultParameter, match="sensor must be one of"):
        sc.inject_fault("sensor_failed", sensor="GPS")
