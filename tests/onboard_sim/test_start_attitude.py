"""Dispersed NORMAL starts hold their Sun pointing: the FSW starts knowing its attitude, and
without that knowledge it holds the Sun on the CASS instead of slewing out of the Sun cone.

Seed 278071048 is run 4 of ``groundops proc validate landing --seed 1``: its ``pre-descent``
start puts the star-sensor boresight 85.0° from nadir, inside the lunar limb plus its 5° margin
(85.6° at 23.8 km), so the SSU gives no fix. The FSW used to steer its uninitialised (identity)
estimate to the Sun-pointing target, a 102° slew that took the panel 30° off the Sun and
entered SAFE (SUN_DEVIATION) 36 s after the start.
"""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from onboard_sim.environment import sun_direction_I
from onboard_sim.frames import Vec3, angle_between, norm, q_conj, q_mul, q_to_rotvec, rotate
from onboard_sim.fsw.gnc import sun_pointing_target
from onboard_sim.scenarios import build_scenario
from onboard_sim.spacecraft import Spacecraft

import numpy as np

BLIND_START_SEED = 278071048
"""A ``pre-descent`` seed whose star sensor is blinded by the lunar limb at the start."""
FLIGHT_S = 60.0
"""How long each start is flown in NORMAL, s."""
SUN_CONE_DEG = 8.0 * math.sqrt(2.0)
"""The NORMAL law's 8° per-axis deadband keeps the panel normal inside this cone, deg."""


def _fly(sc: Spacecraft, seconds: float) -> tuple[list[str], float]:
    """Fly whole FSW cycles; (modes left to, largest true panel-to-Sun angle deg)."""
    left: list[str] = []
    worst = 0.0
    cyc = sc.fsw_period_ns
    for _ in range(int(round(seconds * 1e9 / cyc))):
        for name, args in sc.advance(cyc):
            if name == "MODE_CHANGE" and args["to_mode"] != "NORMAL":
                left.append(args["to_mode"])
        worst = max(worst, _sun_angle_deg(sc))
    return left, worst


def _sun_angle_deg(sc: Spacecraft) -> float:
    q = tuple(sc.truth()["q_BI"])
    sun = sun_direction_I(sc.epoch_ns + sc.time_ns)
    return math.degrees(angle_between(rotate(q, (1.0, 0.0, 0.0)), sun))


def _angle_deg(q_a: tuple[float, ...], q_b: tuple[float, ...]) -> float:
    e: Vec3 = q_to_rotvec(q_mul(q_conj(q_a), q_b))
    return math.degrees(norm(e))


def _target_error_deg(sc: Spacecraft) -> float:
    q_t = sun_pointing_target(sun_direction_I(sc.epoch_ns + sc.time_ns))
    return _angle_deg(tuple(sc.truth()["q_BI"]), q_t)


@pytest.mark.parametrize("scenario, seeds", [
    ("pre-descent", (BLIND_START_SEED, *range(8))),
    ("lunar-orbit", tuple(range(4))),
])
def test_dispersed_starts_fly_a_minute_of_normal_without_safe(scenario: str,
                                                              seeds: tuple[int, ...]) -> None:
    for seed in seeds:
        sc = Spacecraft(scenario, seed)
        left, worst = _fly(sc, FLIGHT_S)
        assert left == [], f"{scenario} seed {seed} left NORMAL for {left}"
        # The panel never leaves the cone the NORMAL deadband holds (SAFE trips at 30°).
        assert worst < SUN_CONE_DEG, (scenario, seed, worst)
        # The FSW knows its attitude (star-sensor σ 10-60 arcsec, prior σ 0.05° per axis) and
        # its reported error to the target is the true one.
        assert _angle_deg(tuple(sc.truth()["q_BI"]), sc.fsw.estimator.q_BI) < 0.3, seed
        tm = sc.telemetry()
        assert abs(tm["att_err_deg"] - _target_error_deg(sc)) < 0.3, seed
        assert _target_error_deg(sc) < SUN_CONE_DEG, seed


def test_the_blind_start_keeps_its_start_attitude_until_the_star_sensor_sees() -> None:
    sc = Spacecraft("pre-descent", BLIND_START_SEED)
    e0 = _target_error_deg(sc)
    _fly(sc, FLIGHT_S)
    assert not sc.telemetry()["ssu_valid"]      # still blinded by the limb: the prior flew
    # Inside the deadband the law only drifts (0.01 deg/s rates): within 1° of the start.
    assert abs(_target_error_deg(sc) - e0) < 1.0


def test_without_attitude_knowledge_normal_holds_the_sun_on_the_cass() -> None:
    init = build_scenario("pre-descent", np.random.Generator(np.random.PCG64(
        np.random.SeedSequence(BLIND_START_SEED).spawn(2)[0])))
    sc = Spacecraft.from_init(replace(init, attitude_knowledge_sigma_deg=None),
                              BLIND_START_SEED)
    left, worst = _fly(sc, FLIGHT_S)
    assert left == []
    assert worst < SUN_CONE_DEG
    assert not sc.fsw.estimator.knows_attitude
    assert math.isnan(sc.telemetry()["att_err_deg"])   # unknown, not the identity's 102°


def test_attitude_knowledge_changes_nothing_when_the_star_sensor_sees_at_once() -> None:
    # The first fix initialises the filter as before: the flight is the same to the bit.
    seed = 3
    init = build_scenario("lunar-orbit", np.random.Generator(np.random.PCG64(
        np.random.SeedSequence(seed).spawn(2)[0])))
    assert init.attitude_knowledge_sigma_deg is not None
    a = Spacecraft.from_init(init, seed)
    b = Spacecraft.from_init(replace(init, attitude_knowledge_sigma_deg=None), seed)
    _fly(a, 5.0)
    _fly(b, 5.0)
    assert a.truth()["q_BI"] == b.truth()["q_BI"]
    assert a.fsw.estimator.q_BI == b.fsw.estimator.q_BI
