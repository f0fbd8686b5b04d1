"""Slosh equivalent mechanical model: frequency and mass against the closed forms, static
deflection, coupling into the attitude during a burn."""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest

from onboard_sim import frames as fr
from onboard_sim.dynamics import PointMassGravity
from onboard_sim.environment import utc_ns
from onboard_sim.mass_properties import default_tanks, liquid_height_m, split_propellant
from onboard_sim.slosh import XI1, SloshModel
from onboard_sim.vehicle import Vehicle, VehicleConfig

TANKS = default_tanks()


def _model(load_kg: float = 315.0) -> SloshModel:
    sl = SloshModel(TANKS)
    sl.set_loads(split_propellant(load_kg, TANKS))
    return sl


def test_slosh_mass_and_frequency_closed_forms() -> None:
    """Abramson SP-106 first mode: m1/m_L = d/(4.4 h) tanh(3.68 h/d) and ω² = (ξ1 a/R)
    tanh(ξ1 h/R); the slosh mass fraction falls and the frequency rises with fill; the
    frequency scales with √a and stays finite (capillary) at a = 0."""
    loads = split_propellant(315.0, TANKS)
    sl = _model()
    t, m = TANKS[0], loads[0]
    h, d = liquid_height_m(t, m), 2 * t.radius_m
    assert sl.mass_kg[0] == pytest.approx(m * d / (4.4 * h) * math.tanh(3.68 * h / d), rel=2e-4)
    a = 460.0 / 600.0
    w = sl.frequency_rad_s(0, a)
    assert w ** 2 == pytest.approx(XI1 * a / t.radius_m * math.tanh(XI1 * h / t.radius_m),
                                   rel=2e-3)  # capillary term is 1e-3 of a here
    assert 1.5 < w < 3.0  # period 2-4 s in a main-engine burn
    full, low = _model(450.0), _model(60.0)
    assert full.mass_kg[0] / 217.0 < low.mass_kg[0] / 29.0
    assert full.frequency_rad_s(0, a) > low.frequency_rad_s(0, a)
    assert sl.frequency_rad_s(0, 4 * a) == pytest.approx(2 * w, rel=2e-3)
    assert 0.01 < sl.frequency_rad_s(0, 0.0) < 0.2


def test_free_oscillation_period_and_static_deflection() -> None:
    """Constant 0.77 m/s² axial acceleration: an undamped displaced slosh mass oscillates with
    period 2π/ω within 0.5 %; a lateral acceleration b gives the static deflection −b/ω²."""
    undamped = tuple(dataclasses.replace(t, slosh_damping=0.0) for t in TANKS)
    sl = SloshModel(undamped)
    sl.set_loads(split_propellant(315.0, undamped))
    a = 0.77
    w = sl.frequency_rad_s(0, a)
    sl.s[0][0] = 0.01
    dt = 0.001
    xs = []
    for _ in range(20000):
        sl.step(dt, (0.0, 0.0, a), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        xs.append(sl.s[0][0])
    xs = np.array(xs)
    up = np.where((xs[:-1] < 0) & (xs[1:] >= 0))[0]
    period = np.mean(np.diff(up)) * dt
    assert period == pytest.approx(2 * math.pi / w, rel=5e-3)
    sl2 = _model()
    b = 0.02
    for _ in range(60000):
        sl2.step(0.005, (b, 0.0, a), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert sl2.s[0][0] == pytest.approx(-b / sl2.frequency_rad_s(0, a) ** 2, rel=1e-3)


def test_slosh_couples_into_attitude_during_a_burn() -> None:
    """Default vehicle, 60 s main-engine burn in free space: the slosh masses swing (mean
    displacement > 10 µm) and their torque (reaction + CoM shift) is visible (> 1e-3 N m at some
    point) but small (< 0.1 N m, against 1.1 N m from the CoM offset and ~10 N m RCT torques);
    after the burn the body rate differs from the same burn without slosh by > 1e-6 rad/s and
    < 5e-3 rad/s (0.1 N m for 60 s on ≈ 180 kg m² bounds it at 3e-2)."""
    rates = []
    for slosh in (True, False):
        veh = Vehicle(VehicleConfig(gravity_gradient=False, slosh=slosh),
                      (2e6, 0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0), utc_ns(2026, 12, 13),
                      np.random.SeedSequence(3), gravity=PointMassGravity(0.0))  # free space
        veh.command(SimpleNamespace(substep_ns=10_000_000, schedule=[], main_engine_on=True))
        peak_tau = peak_s = 0.0
        for _ in range(6000):
            veh.step(10_000_000)
            peak_tau = max(peak_tau, fr.norm(veh.slosh_torque_B_nm))
            peak_s = max(peak_s, fr.norm(veh.truth()["slosh_B_m"]) if slosh else 0.0)
        if slosh:
            assert peak_s > 1e-5
            assert 1e-3 < peak_tau < 0.1
        rates.append(veh.omega_BI_B_rps)
    diff = fr.norm(fr.sub(rates[0], rates[1]))
    assert 1e-6 < diff < 5e-3
