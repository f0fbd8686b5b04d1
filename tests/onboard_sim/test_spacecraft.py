"""Spacecraft facade: Sun pointing, FDIR transitions, Safe-mode recovery, commands, faults,
determinism. Simulation times are kept short enough for CI (whole file ≈ 15-30 s)."""

from __future__ import annotations

import json
import math

import pytest

from onboard_sim import frames as fr
from onboard_sim.errors import CommandRejected, InvalidFaultParameter, UnknownFault, UnknownScenario
from onboard_sim.spacecraft import Spacecraft

S = 1_000_000_000


def _first(events: list[tuple[str, dict]], name: str) -> dict | None:
    return next((a for n, a in events if n == name), None)


def _run_until(sc: Spacecraft, seconds: float, name: str) -> tuple[float, list]:
    """Advance in FSW cycles until event ``name``; return (elapsed s, events)."""
    t0 = sc.time_ns
    events: list = []
    while sc.time_ns - t0 < seconds * S:
        ev = sc.advance(sc.fsw_period_ns)
        events += ev
        if _first(ev, name) is not None:
            return (sc.time_ns - t0) / S, events
    raise AssertionError(f"no {name} within {seconds} s; events {events}")


def test_sun_pointing_held_30_min() -> None:
    """NORMAL for 30 min (a quarter of the paper's 2 h plot; the 2 h figure is in the report):
    true panel-normal-to-Sun angle within ±15° every second, attitude knowledge error below
    0.05°, the star sensor tracking all the time, no events, propellant below 50 g."""
    sc = Spacecraft("lunar-orbit", seed=1)
    angles, knowledge, star = [], [], []
    events = []
    for _ in range(1800):
        events += sc.advance(S)
        tr, tm = sc.truth(), sc.telemetry()
        angles.append(tr["sun_angle_deg"])
        q_est = (tm["q_BI_w"], tm["q_BI_x"], tm["q_BI_y"], tm["q_BI_z"])
        knowledge.append(math.degrees(fr.q_angle(fr.q_mul(fr.q_conj(tuple(tr["q_BI"])), q_est))))
        star.append(tm["star_valid"])
    assert max(angles) < 15.0, f"max Sun angle {max(angles):.2f} deg"
    assert max(knowledge[10:]) < 0.05
    assert all(star)
    assert events == [] and sc.mode == "NORMAL"
    assert 245.0 - tr["fuel_kg"] < 0.05
    assert tm["altitude_m"] == pytest.approx(100e3, abs=2e3)


def test_blinded_sun_sensors_enter_safe_after_persistence() -> None:
    """CASS blinded in NORMAL: SUN_LOST at once, then after the 10 s persistence (+ one cycle
    margin) MODE_CHANGE NORMAL→SAFE (autonomous) and SAFE_ENTRY(reason SUN_LOST), in order."""
    sc = Spacecraft("lunar-orbit", seed=2)
    sc.advance(20 * S)
    sc.inject_fault("sun_sensors_blind", enabled=True)
    dt, events = _run_until(sc, 15.0, "SAFE_ENTRY")
    persistence = sc.fsw.config.fdir.sun_persistence_s
    assert persistence <= dt <= persistence + 0.2
    names = [n for n, _ in events]
    assert names == ["SUN_LOST", "MODE_CHANGE", "SAFE_ENTRY"]
    assert events[1][1] == {"from_mode": "NORMAL", "to_mode": "SAFE", "autonomous": True}
    assert events[2][1] == {"reason": "SUN_LOST"}
    assert sc.mode == "SAFE" and sc.telemetry()["gnc_mode"] == "SAFE"
    assert sc.telemetry()["sun_valid"] is False and math.isnan(sc.telemetry()["sun_angle_deg"])


def test_sun_deviation_enters_safe_with_reason() -> None:
    """Star-sensor-based pointing driven off the Sun (rate spike below the rate limit, FDIR
    RATE_SAFE off so only the Sun check can act): SAFE_ENTRY reason SUN_DEVIATION."""
    sc = Spacecraft("lunar-orbit", seed=3)
    sc.set_fdir("RATE_SAFE", False)
    sc.advance(5 * S)
    sc.inject_fault("star_sensor_blind", enabled=True)
    # Corrupt the FSW attitude estimate so Normal mode points 40° away from the Sun.
    sc.fsw.estimator.q_BI = fr.q_mul(sc.fsw.estimator.q_BI, fr.q_from_rotvec(
        (0.0, math.radians(40.0), 0.0)))
    _, events = _run_until(sc, 300.0, "SAFE_ENTRY")
    assert _first(events, "SAFE_ENTRY") == {"reason": "SUN_DEVIATION"}


def test_fdir_sun_disabled_blinding_keeps_normal() -> None:
    """With FDIR SUN_SAFE disabled, 60 s of blinded CASS: still NORMAL and still Sun pointing
    (Normal mode uses the star sensor), only SUN_LOST is reported."""
    sc = Spacecraft("lunar-orbit", seed=4)
    sc.set_fdir("SUN_SAFE", False)
    assert sc.telemetry()["fdir_sun_enabled"] is False
    sc.inject_fault("sun_sensors_blind", enabled=True)
    events = sc.advance(60 * S)
    assert [n for n, _ in events] == ["SUN_LOST"]
    assert sc.mode == "NORMAL"
    assert sc.truth()["sun_angle_deg"] < 15.0


def test_safe_mode_reacquires_the_sun() -> None:
    """Blinded → SAFE → 90 s of Sun search (the vehicle turns away) → blinding cleared: the Sun
    is reacquired (SUN_ACQUIRED) and held within 8° (deadband 5°) from 240 s after clearing to
    300 s; then NORMAL is accepted and brings the error back inside 15°."""
    sc = Spacecraft("lunar-orbit", seed=5)
    sc.inject_fault("sun_sensors_blind", enabled=True)
    _run_until(sc, 15.0, "SAFE_ENTRY")
    sc.advance(90 * S)
    assert sc.telemetry()["safe_phase"] == "SUN_SEARCH"
    away = sc.truth()["sun_angle_deg"]
    assert away > 30.0
    sc.inject_fault("sun_sensors_blind", enabled=False)
    events = sc.advance(240 * S)
    assert _first(events, "SUN_ACQUIRED") is not None
    late = []
    for _ in range(60):
        sc.advance(S)
        late.append(sc.truth()["sun_angle_deg"])
    assert max(late) < 8.0, f"Sun angle {max(late):.1f} deg after reacquisition from {away:.0f}"
    assert sc.telemetry()["safe_phase"] == "SUN_HOLD"
    sc.request_mode("NORMAL")
    events = sc.advance(120 * S)
    assert events[0] == ("MODE_CHANGE", {"from_mode": "SAFE", "to_mode": "NORMAL",
                                         "autonomous": False})
    assert sc.truth()["sun_angle_deg"] < 15.0


def test_rate_spike_enters_rate_safe_and_never_fires() -> None:
    """30 deg/s spike about Z: RATE_SAFE_ENTRY within the 3 s persistence + 0.2 s, rate_dps
    above the 3 deg/s limit; afterwards, for 60 s of physics steps, no thruster fires (truth
    thr_on all false), no command (thr_on_mask 0) and the mass does not change."""
    sc = Spacecraft("lunar-orbit", seed=6)
    sc.advance(10 * S)
    sc.inject_fault("rate_spike", axis="z", delta_dps=30.0)
    dt, events = _run_until(sc, 5.0, "RATE_SAFE_ENTRY")
    assert dt <= sc.fsw.config.fdir.rate_persistence_s + 0.2
    assert _first(events, "RATE_SAFE_ENTRY")["rate_dps"] > 3.0
    assert _first(events, "MODE_CHANGE") == {"from_mode": "NORMAL", "to_mode": "RATE_SAFE",
                                             "autonomous": True}
    mass = sc.truth()["mass_kg"]
    per = sc.fsw_period_ns // sc.physics_period_ns
    for _ in range(600):
        sc.step_fsw()
        assert sc.telemetry()["thr_on_mask"] == 0
        for _ in range(per):
            sc.step_physics()
            assert not any(sc.truth()["thr_on"])
    assert sc.truth()["mass_kg"] == mass and sc.mode == "RATE_SAFE"
    rate = math.degrees(fr.norm(sc.truth()["omega_BI_B_rps"]))
    assert rate > 20.0  # still tumbling: nothing damps it in RATE_SAFE


def test_rate_safe_then_commanded_safe_damps_rates() -> None:
    """RATE_SAFE → NORMAL is refused (0x0501, rates high); RATE_SAFE → SAFE is accepted and
    damps a 20 deg/s tumble below 0.5 deg/s within 60 s without re-entering RATE_SAFE."""
    sc = Spacecraft("lunar-orbit", seed=7)
    sc.inject_fault("rate_spike", axis="x", delta_dps=20.0)
    _run_until(sc, 5.0, "RATE_SAFE_ENTRY")
    with pytest.raises(CommandRejected) as exc:
        sc.request_mode("NORMAL")
    assert exc.value.code == 0x0501 and "rates" in str(exc.value)
    sc.request_mode("SAFE")
    events = sc.advance(60 * S)
    assert events[0][0] == "MODE_CHANGE" and events[0][1]["autonomous"] is False
    assert _first(events, "RATE_SAFE_ENTRY") is None
    assert math.degrees(fr.norm(sc.truth()["omega_BI_B_rps"])) < 0.5
    assert sc.mode == "SAFE"


def test_commanded_transitions_and_rejections() -> None:
    """NORMAL→SAFE commanded gives MODE_CHANGE(autonomous False) on the next cycle only;
    re-requesting the current mode changes nothing; unknown modes and FDIR checks are
    rejected with 0x0502; RATE_SAFE can be commanded and stops all firing."""
    sc = Spacecraft("lunar-orbit", seed=8)
    sc.advance(2 * S)
    sc.request_mode("SAFE")
    assert sc.mode == "SAFE"
    assert sc.step_fsw() == [("MODE_CHANGE", {"from_mode": "NORMAL", "to_mode": "SAFE",
                                              "autonomous": False})]
    assert sc.step_fsw() == []
    sc.request_mode("SAFE")
    assert sc.step_fsw() == []
    for bad in ("DESCENT", "normal"):
        with pytest.raises(CommandRejected) as exc:
            sc.request_mode(bad)
        assert exc.value.code == 0x0502
    with pytest.raises(CommandRejected) as exc:
        sc.set_fdir("SUN", True)
    assert exc.value.code == 0x0502 and "SUN_SAFE" in str(exc.value)
    sc.request_mode("RATE_SAFE")
    sc.advance(S)
    assert sc.telemetry()["thr_on_mask"] == 0 and sc.mode == "RATE_SAFE"


def test_normal_refused_when_sun_outside_cone() -> None:
    """SAFE while the CASS is blinded: NORMAL refused with 0x0501 naming the Sun condition;
    with FDIR SUN_SAFE disabled the same request is accepted."""
    sc = Spacecraft("lunar-orbit", seed=9)
    sc.request_mode("SAFE")
    sc.inject_fault("sun_sensors_blind", enabled=True)
    sc.advance(S)
    with pytest.raises(CommandRejected) as exc:
        sc.request_mode("NORMAL")
    assert exc.value.code == 0x0501 and "Sun" in exc.value.message
    sc.set_fdir("SUN_SAFE", False)
    sc.request_mode("NORMAL")
    assert sc.mode == "NORMAL"


def test_thruster_failure_and_block_switch() -> None:
    """RCT 1 (block 1) failed off and block 2 selected: pointing still held for 10 min and
    only block-2 thrusters (bits 4-7) are commanded."""
    sc = Spacecraft("lunar-orbit", seed=10)
    sc.inject_fault("thruster_failed_off", index=1)
    sc.select_thruster_block(2)
    mask = 0
    for _ in range(600):
        sc.advance(S)
        mask |= sc.telemetry()["thr_on_mask"]
        assert sc.truth()["sun_angle_deg"] < 15.0
    assert mask & ~0xF0 == 0
    assert sc.telemetry()["thr_active_block"] == 2
    assert sc.active_faults() == {"thruster_failed_off": [1]}
    with pytest.raises(CommandRejected):
        sc.select_thruster_block(3)


def test_stuck_on_thruster_triggers_rate_safe() -> None:
    """An outer RCT stuck on spins the vehicle up: RATE_SAFE within 10 s (it keeps firing:
    RATE_SAFE cannot close a stuck valve; the truth still shows it on)."""
    sc = Spacecraft("lunar-orbit", seed=11)
    sc.inject_fault("thruster_stuck_on", index=0)
    _run_until(sc, 10.0, "RATE_SAFE_ENTRY")
    sc.advance(S)
    assert sc.truth()["thr_on"][0] and sc.telemetry()["thr_on_mask"] == 0


def test_lead_scheduler_order_physics_first() -> None:
    """Calling step_physics before step_fsw at each shared instant (the node's scheduler
    order) also holds the Sun within 15° for 5 min: commands are aligned to the call time."""
    sc = Spacecraft("lunar-orbit", seed=12)
    per = sc.fsw_period_ns // sc.physics_period_ns
    worst = 0.0
    for _ in range(3000):
        sc.step_physics()
        sc.step_fsw()
        for _ in range(per - 1):
            sc.step_physics()
        worst = max(worst, sc.truth()["sun_angle_deg"])
    assert worst < 15.0 and sc.mode == "NORMAL"


def _snapshot(sc: Spacecraft) -> str:
    return json.dumps([sc.telemetry(), sc.truth()], sort_keys=True)


def test_same_seed_same_commands_bit_identical() -> None:
    """Two runs, same seed and same faults/commands at the same times: identical telemetry and
    truth (every float, via their JSON text); another seed differs."""
    def run(seed: int) -> list[str]:
        sc = Spacecraft("lunar-orbit", seed=seed)
        out = []
        sc.advance(20 * S)
        out.append(_snapshot(sc))
        sc.inject_fault("sun_sensors_blind", enabled=True)
        sc.advance(15 * S)
        sc.inject_fault("clear")
        sc.inject_fault("rate_spike", axis="y", delta_dps=2.0)
        sc.advance(20 * S)
        out.append(_snapshot(sc))
        return out

    a, b, c = run(42), run(42), run(43)
    assert a == b
    assert a[0] != c[0]


def test_reset_reproduces_a_fresh_vehicle() -> None:
    """reset(scenario, seed) gives the same state as a new Spacecraft with that seed."""
    sc = Spacecraft("lunar-orbit", seed=1)
    sc.advance(5 * S)
    sc.reset("lunar-orbit", seed=2)
    fresh = Spacecraft("lunar-orbit", seed=2)
    assert _snapshot(sc) == _snapshot(fresh)
    sc.advance(3 * S)
    fresh.advance(3 * S)
    assert _snapshot(sc) == _snapshot(fresh)


def test_unknown_fault_and_bad_parameters() -> None:
    """Unknown fault: UnknownFault listing the known faults; bad parameters:
    InvalidFaultParameter saying what is expected; 'clear' removes every persistent fault."""
    sc = Spacecraft()
    with pytest.raises(UnknownFault) as exc:
        sc.inject_fault("gyro_explodes")
    msg = str(exc.value)
    assert "gyro_explodes" in msg and all(f in msg for f in Spacecraft.known_faults)
    assert {"sun_sensors_blind", "rate_spike", "clear"} <= set(Spacecraft.known_faults)
    with pytest.raises(InvalidFaultParameter, match="axis"):
        sc.inject_fault("rate_spike", axis="w", delta_dps=1.0)
    with pytest.raises(InvalidFaultParameter, match="delta_dps"):
        sc.inject_fault("rate_spike", axis="x")
    with pytest.raises(InvalidFaultParameter, match="enabled"):
        sc.inject_fault("sun_sensors_blind", enabled="yes")
    with pytest.raises(InvalidFaultParameter, match="unknown parameter"):
        sc.inject_fault("sun_sensors_blind", enable=True)
    with pytest.raises(InvalidFaultParameter, match="index"):
        sc.inject_fault("thruster_stuck_on", index=16)
    sc.inject_fault("sun_sensors_blind", enabled=True)
    sc.inject_fault("thruster_stuck_on", index=3)
    assert set(sc.active_faults()) == {"sun_sensors_blind", "thruster_stuck_on"}
    sc.inject_fault("clear")
    assert sc.active_faults() == {}
    assert not sc.vehicle.cass.blinded and not any(sc.vehicle.thrusters.stuck_on)


def test_unknown_scenario() -> None:
    """Unknown scenario: UnknownScenario naming the registered ones."""
    with pytest.raises(UnknownScenario, match="lunar-orbit"):
        Spacecraft("lunar-orbitt")


def test_telemetry_and_truth_contract() -> None:
    """Every telemetry and truth key of the interface, with the right types; truth is JSON
    (no NaN); epoch fixed per scenario and overridable; FSW period a multiple of physics."""
    sc = Spacecraft(seed=0)
    sc.advance(S)
    tm = sc.telemetry()
    floats = ["q_BI_w", "q_BI_x", "q_BI_y", "q_BI_z", "rate_x_dps", "rate_y_dps", "rate_z_dps",
              "sun_angle_deg", "att_err_deg", "r_BM_I_x_m", "r_BM_I_y_m", "r_BM_I_z_m",
              "v_BM_I_x_mps", "v_BM_I_y_mps", "v_BM_I_z_mps", "altitude_m", "fuel_kg",
              "battery_soc_pct", "solar_power_w"]
    for k in floats:
        assert isinstance(tm[k], float), k
    for k in ("sun_valid", "fdir_sun_enabled", "fdir_rate_enabled"):
        assert isinstance(tm[k], bool), k
    assert isinstance(tm["thr_on_mask"], int) and tm["thr_active_block"] in (1, 2)
    assert tm["gnc_mode"] == "NORMAL" == sc.mode
    assert 300.0 < tm["solar_power_w"] < 480.0 and 0.0 < tm["battery_soc_pct"] <= 100.0
    tr = sc.truth()
    json.dumps(tr, allow_nan=False)
    assert set(tr) >= {"time_ns", "epoch_ns", "r_BM_I_m", "v_BM_I_mps", "q_BI", "omega_BI_B_rps",
                       "sun_I", "mass_kg", "thr_on", "mode"}
    assert len(tr["q_BI"]) == 4 and len(tr["thr_on"]) == 16 and tr["time_ns"] == sc.time_ns
    assert fr.norm(tr["sun_I"]) == pytest.approx(1.0, abs=1e-12)
    assert tr["mass_kg"] == pytest.approx(455.0, abs=0.01)
    assert sc.epoch_ns == Spacecraft(seed=5).epoch_ns == 1_797_120_000_000_000_000
    assert Spacecraft(epoch_ns=1_800_000_000 * S).epoch_ns == 1_800_000_000 * S
    assert sc.fsw_period_ns % sc.physics_period_ns == 0


def test_orbit_geometry_no_eclipse() -> None:
    """lunar-orbit: 100 km circular, orbit normal along the Sun (β = 90°), so not in shadow."""
    sc = Spacecraft(seed=0)
    tr = sc.truth()
    r, v = tr["r_BM_I_m"], tr["v_BM_I_mps"]
    h = fr.unit(fr.cross(r, v))
    assert math.degrees(fr.angle_between(h, tr["sun_I"])) < 0.01
    assert fr.norm(r) == pytest.approx(1737.4e3 + 100e3, abs=1e-6)
    assert fr.norm(v) == pytest.approx(math.sqrt(4.9028e12 / fr.norm(r)), rel=1e-12)
    assert not tr["in_shadow"]


def test_orbital_gnc_telemetry_contract() -> None:
    """The issue-3 housekeeping keys of docs/onboard_interfaces.md, with their types and idle
    values: sequencer IDLE with nothing commanded, engine off, SSU updating and valid, a small
    filter σ, the book-keeping mass, and per-orbit firing counters that start at zero."""
    sc = Spacecraft(seed=0)
    sc.advance(5 * S)
    tm = sc.telemetry()
    assert tm["dvs_state"] == "IDLE"
    floats = ["dv_cmd_mps", "dv_accum_mps", "burn_elapsed_s", "dv_time_to_start_s",
              "att_cons_deg", "att_sigma_deg", "gyro_bias_x_dps", "gyro_bias_y_dps",
              "gyro_bias_z_dps", "mass_est_kg", "prop_orbit_kg", "prop_last_orbit_kg"]
    for k in floats:
        assert isinstance(tm[k], float), k
    for k in ("me_on", "ssu_enabled", "ssu_valid"):
        assert isinstance(tm[k], bool), k
    for k in ("firings_orbit", "firings_last_orbit"):
        assert isinstance(tm[k], int) and tm[k] >= 0, k
    assert tm["dv_cmd_mps"] == tm["dv_accum_mps"] == tm["burn_elapsed_s"] == 0.0
    assert math.isnan(tm["dv_time_to_start_s"])
    assert tm["me_on"] is False and tm["ssu_enabled"] and tm["ssu_valid"]
    assert 0.0 < tm["att_sigma_deg"] < 0.05 and tm["att_cons_deg"] < 0.05
    assert tm["mass_est_kg"] == pytest.approx(210.0 + tm["fuel_kg"])
    assert tm["firings_last_orbit"] == 0 and tm["prop_last_orbit_kg"] == 0.0
