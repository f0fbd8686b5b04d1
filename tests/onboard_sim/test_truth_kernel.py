"""The compiled truth step: bursts of many steps equal single steps bit for bit, and a burst
breaks where the Python side has work (held gravity, mass-properties updates)."""

from __future__ import annotations

import copy
import math

import numpy as np

from onboard_sim.environment import utc_ns
from onboard_sim.frames import rotate
from onboard_sim.vehicle import Vehicle, VehicleConfig

DT = 10_000_000
R_ORBIT_M = 1_737_400.0 + 15_000.0


def _vehicle() -> Vehicle:
    """A lander in a 15 km circular orbit, harmonics held, slosh and gravity gradient on."""
    v = math.sqrt(4.9048695e12 / R_ORBIT_M)
    q = (math.cos(0.2), math.sin(0.2), 0.0, 0.0)
    state = (R_ORBIT_M, 0.0, 0.0, 0.0, v, 0.0, *q, 0.01, -0.02, 0.005)
    return Vehicle(VehicleConfig(gravity_degree=8), state, utc_ns(2026, 12, 13),
                   np.random.SeedSequence(5))


def _command(veh: Vehicle, k: int, engine_on: bool) -> None:
    """One 100 ms cycle: inner RCTs fully on, outer ones pulsed, the engine as asked."""
    full = tuple((j, DT) for j in range(8, 16))
    sched = [((k % 4, 3_000_000 + 700_000 * s), (4 + (k + s) % 4, 12_000_000)) + full
             for s in range(10)]
    veh.command(type("Cmd", (), {"substep_ns": DT, "schedule": sched,
                                 "main_engine_on": engine_on})())


def _fly(veh: Vehicle, burst: bool) -> list[tuple]:
    trace = []
    veh.thrusters.stuck_on[5] = True
    for k in range(60):  # 6 s: engine on for 3 s, off (tail-off), slosh keeps moving
        _command(veh, k, engine_on=k < 30)
        if burst:
            veh.step_many(10, DT)
        else:
            for _ in range(10):
                veh.step(DT)
        trace.append((veh.y, veh.propellant_kg, tuple(veh.tank_kg), veh.mass.cm_B_m,
                      veh.force_B_n, veh.slosh_torque_B_nm, veh.last_on_mask,
                      tuple(veh.dv_I_mps), veh.main_engine.thrust_n))
    return trace


def test_bursts_equal_single_steps_bit_for_bit() -> None:
    """Sixty 100 ms cycles (main-engine burn and tail-off, RCT pulses and full-on inner RCTs, a
    stuck-on RCT, slosh, held harmonics, mass-properties updates): ``step_many(10)`` gives
    exactly the state of ten ``step()`` calls after every cycle (==, not approx)."""
    a = _vehicle()
    b = copy.deepcopy(a)
    ta, tb = _fly(a, burst=False), _fly(b, burst=True)
    assert ta == tb
    assert a.time_ns == b.time_ns == 6_000_000_000
    # The flight did what the test claims: it burnt, moved the CoM and sloshed.
    assert a.propellant_kg < a.config.propellant_kg - 0.5
    assert a.mass.cm_B_m != _vehicle().mass.cm_B_m
    assert any(abs(t[5][0]) > 0.0 for t in ta)
    assert a.held_gravity is not None and a.held_gravity.evaluations >= 6


def test_burn_delta_v_matches_the_thrust_history() -> None:
    """The accumulated non-gravitational Δv (frame I) equals Σ R(q) F_B/m dt over the steps,
    with the attitude and mass at each step's start and the force the actuators delivered, to
    1e-12 relative: the compiled step integrates what the actuator models deliver."""
    veh = _vehicle()
    _command(veh, 0, engine_on=True)
    dv0 = np.array(veh.dv_I_mps)
    expected = np.zeros(3)
    for _ in range(10):
        m, q = veh.mass.mass_kg, veh.q_BI
        veh.step(DT)
        f = veh.force_B_n
        expected += np.array(rotate(q, (f[0] / m, f[1] / m, f[2] / m))) * (DT * 1e-9)
    got = np.array(veh.dv_I_mps) - dv0
    assert np.linalg.norm(expected) > 0.01  # RCTs and the rising engine pushed
    assert np.linalg.norm(got - expected) < 1e-12 * np.linalg.norm(expected)
