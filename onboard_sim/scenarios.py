"""Scenario registry: named initial conditions of a rehearsal.

A scenario builder takes a seeded generator (dispersions) and an optional epoch and returns a
:class:`ScenarioInit`. Register new ones with :func:`register_scenario`.

The orbit scenarios follow the paper's mission profile ("The mission profile"): lunar orbit
capture (LOC) into S1, parking orbit insertion (POI) into S2, circularisation (CRC) into S3,
descent orbit insertion (DOI, at the apolune) into S4, descent from a later perilune.

Common geometry (all orbit scenarios): the orbit plane is chosen from the Sun at the epoch, orbit
normal along the Sun (β = 90°, a terminator orbit, which suits the paper's dawn landing). Every
position is then perpendicular to the Sun, so the vehicle is never eclipsed, and the star sensor
(boresight −X, anti-Sun, perpendicular to the plane) stays 90° from nadir: clear of the lunar limb
plus its 5° margin down to 12.6 km (Moon angular radius 83.1° there, so the attitude may err
by only 1.9° towards nadir at the S4 perilune before the sensor is blinded). The line of
apsides lies along the ascending node on the EME2000 equator, ``n = Z × Sun``: S1 and S2 have
their perilune there (POI and CRC are burnt there), S3 starts there, S4 has its apolune there
(the DOI point) and its perilune opposite. Motion is prograde about the Sun direction.

Scenarios:

* ``capture`` (S1): 100 × 6700 km after LOC, starting 30 min before perilune (the POI point).
* ``parking`` (S2): 100 × 2000 km, starting 30 min before perilune (the CRC point). The paper
  gives no S2 size; 100 × 2000 km splits the 460 m/s from S1 to S3 into POI 201.9 m/s and CRC
  258.0 m/s (impulsive), with a 3.67 h period to wait for the dawn terminator in.
* ``lunar-orbit`` (S3): circular 100 km orbit (100 × 100 km), starting at the node ``n``.
* ``descent-orbit`` (S4): 12.6 × 100 km, starting at apolune (the DOI point, 56.8 min before
  perilune). The paper initiates descent at the third perilune pass after DOI; this scenario
  starts on the half revolution before the descent perilune, when the pre-descent sequence runs.
  The apolune speed is trimmed (+0.13 m/s at the default epoch) so that the perilune flown in
  the truth's gravity field (GRGM1200A to ``VehicleConfig.gravity_degree``) is 12.6 km, as a DOI
  planned on that field gives it; the two-body 12.6 × 100 km state would reach only 12.05 km.
  The osculating two-body elements in ``extras`` are therefore about 13.15 × 100 km.

Altitudes are above the mean sphere (1737.4 km). Except for ``descent-orbit``'s trimmed
perilune, the names give the osculating two-body apsides of the initial state; flown in the
truth field the apsides differ by up to ~0.6 km (capture perilune 100.3 km, parking 100.5 km,
lunar-orbit 99.4-100.0 km).
* ``pdi`` and ``terminal`` (descent start 2 s before PDI, and Terminal Descent at about 120 m)
  are ``descent-orbit`` flown forward through the pre-descent sequence and the descent:
  :mod:`onboard_sim.descent_scenarios`.

All start in NORMAL mode, Sun pointing, with dispersions (1σ, per axis) of 2° in attitude about
the Sun-pointing target and 0.01 deg/s in rate. The flight software starts knowing its attitude
(:data:`ATTITUDE_KNOWLEDGE_SIGMA_DEG`, drawn by the spacecraft from its own stream), as a
vehicle that has flown Sun pointing with star-sensor fixes before the start does: near the S4
perilune the lunar limb can blind the star sensor at the start (at the ``pre-descent`` start,
23.8 km, limb 80.6° plus the 5° margin, the boresight may err only 4.4° towards nadir; 4 of 200
dispersed starts do), and without that knowledge the FSW would have no attitude to hold. A
star-sensor fix in the first cycle replaces it, as at any start.

Mass: 455 kg in S3 (210 kg dry + 245 kg propellant, :class:`VehicleConfig`; the paper-class
lander of :mod:`onboard_sim.mass_properties`); the other scenarios
carry the propellant of the burns between them and S3, by the rocket equation at the main
engine's 315 s on the impulsive Δv (finite-burn and attitude-control losses, ~1 kg, neglected):
S1 528.0 kg, S2 494.6 kg, S4 452.1 kg.

Onboard navigation upload at time 0:
    ``lunar-orbit`` keeps its issue-2 draw (50 m, 0.05 m/s per inertial axis). The other orbit
    scenarios upload truth plus one draw of the paper's orbit-determination errors ("Orbit
    navigation") in RIC axes: position 1σ radial 7.5 m, in-track 160 m, cross-track 35 m;
    velocity 1σ 15 cm/s, 0.6 cm/s, 7.8 cm/s, with the in-track/radial-velocity and
    radial/in-track-velocity pairs fully correlated (a timing error at fixed energy, see
    :func:`od_error_ric`; the same model as ``groundops.planner``). Draw order: attitude (3),
    rate (3), OD error (6).

``ScenarioInit.extras`` holds, JSON-ready: ``profile`` (S1..S4), ``elements`` (osculating two-body
elements of the initial truth: a_m, e, i_deg, raan_deg, argp_deg, nu_deg, perilune_alt_m,
apolune_alt_m, period_s), ``next_perilune_s`` (two-body time of the next perilune after start,
s; None for the circular lunar-orbit), ``nav_error_ric`` (the draw: dr_m [3], dv_mps [3];
lunar-orbit has ``nav_error_inertial`` instead), ``next`` (the manoeuvre the scenario leads to);
descent-orbit adds ``nominal_state`` (the untrimmed two-body 12.6 × 100 km state: r_I_m,
v_I_mps), ``truth_gravity_degree``, ``trim_dv_mps`` and ``truth_first_perilune_alt_m``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .actuators import G0_MPS2
from .dynamics import State, circular_speed_mps
from .environment import MU_MOON_M3_S2, R_MOON_M, sun_direction_I, utc_ns
from .errors import UnknownScenario
from .frames import Vec3, cross, dot, norm, q_from_rotvec, q_mul, scale, unit
from .fsw.gnc import FswConfig, sun_pointing_target
from .fsw.modes import Mode
from .vehicle import VehicleConfig

DEFAULT_EPOCH_NS = utc_ns(2026, 12, 13)
"""Scenario epoch used when none is given: 2026-12-13T00:00:00Z (the dictionary's epoch)."""

OD_SIGMA_POS_RIC_M: Vec3 = (7.5, 160.0, 35.0)
"""Paper's OD position uncertainty, 1σ radial, in-track, cross-track, m."""
OD_SIGMA_VEL_RIC_MPS: Vec3 = (0.15, 0.006, 0.078)
"""Paper's OD velocity uncertainty, 1σ radial, in-track, cross-track, m/s."""

MAIN_ENGINE_ISP_S = 315.0
"""Main-engine Isp used for the propellant book-keeping between profile orbits, s."""
S2_APOLUNE_ALT_M = 2000e3
"""Apolune altitude of the parking orbit S2 (this project's choice, see the module docstring)."""
PRE_BURN_LEAD_S = 1800.0
"""capture and parking start this long before their perilune (the POI / CRC point), s."""
S3_MASS_KG = 455.0
"""Mass in the 100 km orbit: VehicleConfig's 210 kg dry + 245 kg propellant."""
ATTITUDE_KNOWLEDGE_SIGMA_DEG = 0.05
"""1σ per axis of the attitude the FSW carries into an orbit scenario's start, deg (the star
sensor's initialisation σ: the coast before the start was flown with star-sensor fixes)."""


@dataclass
class ScenarioInit:
    """Everything needed to start a vehicle and its flight software.

    Attributes:
        name: Scenario name.
        epoch_ns: Unix-epoch ns of simulation time 0.
        state: Initial 13-float truth state (see :mod:`onboard_sim.dynamics`).
        mode: Initial GNC mode.
        vehicle: Truth vehicle configuration.
        fsw: Flight-software configuration.
        nav_r_I_m, nav_v_I_mps: Orbit state uploaded to the FSW at time 0.
        fuel_estimate_kg: FSW's propellant estimate at time 0, kg.
        physics_period_ns, fsw_period_ns: Periods, ns.
        description: One line for listings.
        extras: Scenario facts, JSON-ready (see the module docstring).
        prepare: Run on the new spacecraft before the scenario starts (checkpoint scenarios
            fly to their start, :mod:`onboard_sim.descent_scenarios`), or None.
        attitude_knowledge_sigma_deg: The FSW starts knowing its attitude to this 1σ per
            axis (deg; it has flown with star-sensor fixes before time 0), used until its
            first star-sensor fix; None: it knows nothing until that fix.
    """

    name: str
    epoch_ns: int
    state: State
    mode: Mode
    vehicle: VehicleConfig
    fsw: FswConfig
    nav_r_I_m: Vec3
    nav_v_I_mps: Vec3
    fuel_estimate_kg: float
    physics_period_ns: int = 10_000_000
    fsw_period_ns: int = 100_000_000
    description: str = ""
    extras: dict = field(default_factory=dict)
    prepare: Callable[[Any], None] | None = None
    attitude_knowledge_sigma_deg: float | None = None


class ScenarioNotAvailable(UnknownScenario):
    """A scenario named by the design is not built yet.

    Attributes:
        name: The requested name.
        known: The scenarios that can be started.
        reason: When it comes and what to use meanwhile.
    """

    def __init__(self, name: str, known: tuple[str, ...], reason: str) -> None:
        super().__init__(name, known)
        self.reason = reason

    def __str__(self) -> str:
        return (f"scenario {self.name!r} is not available yet ({self.reason}); choose one of: "
                f"{', '.join(self.known)}")


ScenarioBuilder = Callable[[np.random.Generator, "int | None"], ScenarioInit]
_REGISTRY: dict[str, ScenarioBuilder] = {}
_PLANNED: dict[str, str] = {}
"""Names reserved for scenarios not built yet → when they come and what to use meanwhile."""


def register_scenario(name: str) -> Callable[[ScenarioBuilder], ScenarioBuilder]:
    """Decorator adding a builder ``f(rng, epoch_ns) -> ScenarioInit`` under ``name``."""

    def deco(fn: ScenarioBuilder) -> ScenarioBuilder:
        _REGISTRY[name] = fn
        _PLANNED.pop(name, None)
        return fn

    return deco


def scenario_names() -> tuple[str, ...]:
    """Registered (startable) scenario names, in registration order."""
    return tuple(_REGISTRY)


def planned_scenario_names() -> tuple[str, ...]:
    """Names reserved by the design that cannot be started yet."""
    return tuple(_PLANNED)


def build_scenario(name: str, rng: np.random.Generator, epoch_ns: int | None = None
                   ) -> ScenarioInit:
    """Build a registered scenario.

    Raises:
        ScenarioNotAvailable: ``name`` is planned but not built yet (an UnknownScenario).
        UnknownScenario: ``name`` is not registered (the message lists the known ones).
    """
    try:
        fn = _REGISTRY[name]
    except KeyError:
        if name in _PLANNED:
            raise ScenarioNotAvailable(name, scenario_names(), _PLANNED[name]) from None
        raise UnknownScenario(name, scenario_names()) from None
    return fn(rng, epoch_ns)


# --- orbit helpers (pure Python floats; groundops.orbits has the numpy versions) -------------


def circular_orbit_state(altitude_m: float, normal_I: Vec3, r_hat_I: Vec3,
                         mu: float = MU_MOON_M3_S2) -> tuple[Vec3, Vec3]:
    """Position and velocity on a circular orbit.

    Args:
        altitude_m: Above the mean lunar radius, m.
        normal_I: (3,) orbit normal (angular momentum direction), frame I.
        r_hat_I: (3,) direction of the initial position (made perpendicular to the normal).

    Returns:
        (r_BM_I m, v_BM_I m/s).
    """
    h = unit(normal_I)
    d = sum(a * b for a, b in zip(r_hat_I, h))
    rh = unit(tuple(r_hat_I[i] - d * h[i] for i in range(3)))
    r = R_MOON_M + altitude_m
    v = circular_speed_mps(r, mu)
    return scale(r, rh), scale(v, cross(h, rh))


def apsis_orbit_state(perilune_alt_m: float, apolune_alt_m: float, normal_I: Vec3,
                      p_hat_I: Vec3, dt_from_perilune_s: float = 0.0,
                      mu: float = MU_MOON_M3_S2) -> tuple[Vec3, Vec3]:
    """Position and velocity on the ellipse with the given apsis altitudes.

    Args:
        perilune_alt_m, apolune_alt_m: Above the mean lunar radius, m.
        normal_I: (3,) orbit normal, frame I.
        p_hat_I: (3,) perilune direction (made perpendicular to the normal), frame I.
        dt_from_perilune_s: Time since perilune passage (negative: before it), s.

    Returns:
        (r_BM_I m, v_BM_I m/s), from Kepler's equation (Newton to 1e-15 rad).
    """
    rp, ra = R_MOON_M + perilune_alt_m, R_MOON_M + apolune_alt_m
    a, e = 0.5 * (rp + ra), (ra - rp) / (ra + rp)
    h = unit(normal_I)
    d = dot(p_hat_I, h)
    p = unit(tuple(p_hat_I[i] - d * h[i] for i in range(3)))
    q = cross(h, p)
    n = math.sqrt(mu / a ** 3)
    m = n * dt_from_perilune_s
    ea = m if e < 0.8 else math.pi
    for _ in range(50):
        step = (ea - e * math.sin(ea) - m) / (1.0 - e * math.cos(ea))
        ea -= step
        if abs(step) < 1e-15:
            break
    b = a * math.sqrt(1.0 - e * e)
    ce, se = math.cos(ea), math.sin(ea)
    k = a * n / (1.0 - e * ce)
    x, y = a * (ce - e), b * se
    vx, vy = -k * se, k * math.sqrt(1.0 - e * e) * ce
    return (tuple(x * p[i] + y * q[i] for i in range(3)),
            tuple(vx * p[i] + vy * q[i] for i in range(3)))


def orbit_elements(r_I_m: Vec3, v_I_mps: Vec3, mu: float = MU_MOON_M3_S2) -> dict[str, float]:
    """Osculating two-body elements of a bound orbit, JSON-ready.

    Returns:
        a_m, e, i_deg (to the EME2000 equator), raan_deg, argp_deg (0 if circular), nu_deg
        (argument of latitude if circular), perilune_alt_m, apolune_alt_m (above 1737.4 km),
        period_s.
    """
    rn = norm(r_I_m)
    h = cross(r_I_m, v_I_mps)
    hn = norm(h)
    a = 1.0 / (2.0 / rn - dot(v_I_mps, v_I_mps) / mu)
    vxh = cross(v_I_mps, h)
    ev = tuple(vxh[i] / mu - r_I_m[i] / rn for i in range(3))
    e = norm(ev)
    nv = (-h[1], h[0], 0.0)
    nodes = norm(nv) > 1e-12 * hn
    nh = unit(nv) if nodes else (1.0, 0.0, 0.0)
    mh = cross(scale(1.0 / hn, h), nh)
    raan = math.atan2(nh[1], nh[0]) % (2.0 * math.pi) if nodes else 0.0
    if e < 1e-10:
        argp = 0.0
        nu = math.atan2(dot(r_I_m, mh), dot(r_I_m, nh))
    else:
        argp = math.atan2(dot(ev, mh), dot(ev, nh))
        nu = math.atan2(dot(r_I_m, mh), dot(r_I_m, nh)) - argp
    return {"a_m": a, "e": e, "i_deg": math.degrees(math.acos(max(-1.0, min(1.0, h[2] / hn)))),
            "raan_deg": math.degrees(raan), "argp_deg": math.degrees(argp) % 360.0,
            "nu_deg": math.degrees(nu) % 360.0, "perilune_alt_m": a * (1.0 - e) - R_MOON_M,
            "apolune_alt_m": a * (1.0 + e) - R_MOON_M,
            "period_s": 2.0 * math.pi * math.sqrt(a ** 3 / mu)}


def od_error_ric(r_I_m: Vec3, v_I_mps: Vec3, rng: np.random.Generator
                 ) -> tuple[Vec3, Vec3, Vec3, Vec3]:
    """One draw of the paper's OD errors applied to a state.

    Six normals ξ are drawn; δr_RIC = σ_r·(ξ0, ξ1, ξ2), δv_RIC = (−σ_vR ξ1, −σ_vI ξ0, σ_vC ξ5):
    the in-track/radial-velocity and radial/in-track-velocity pairs are fully correlated, a
    timing error at fixed energy, which is what the paper's sigmas describe
    (n·160 m = 14 cm/s, n·7.5 m = 0.67 cm/s at 100 km). The same model as
    ``groundops.planner.ric_error_draw`` (default).

    Returns:
        (r + δr, v + δv, δr_RIC m, δv_RIC m/s), frame I for the states.
    """
    rh = unit(r_I_m)
    ch = unit(cross(r_I_m, v_I_mps))
    ih = cross(ch, rh)
    xi = rng.standard_normal(6)
    sp, sv = OD_SIGMA_POS_RIC_M, OD_SIGMA_VEL_RIC_MPS
    dp_t = (sp[0] * float(xi[0]), sp[1] * float(xi[1]), sp[2] * float(xi[2]))
    dq_t = (-sv[0] * float(xi[1]), -sv[1] * float(xi[0]), sv[2] * float(xi[5]))
    r = tuple(r_I_m[i] + dp_t[0] * rh[i] + dp_t[1] * ih[i] + dp_t[2] * ch[i] for i in range(3))
    v = tuple(v_I_mps[i] + dq_t[0] * rh[i] + dq_t[1] * ih[i] + dq_t[2] * ch[i]
              for i in range(3))
    return r, v, dp_t, dq_t


def _vis_viva_perilune(hp: float, ha: float) -> float:
    rp, ra = R_MOON_M + hp, R_MOON_M + ha
    return math.sqrt(MU_MOON_M3_S2 * (2.0 / rp - 2.0 / (rp + ra)))


def _vis_viva_apolune(hp: float, ha: float) -> float:
    rp, ra = R_MOON_M + hp, R_MOON_M + ha
    return math.sqrt(MU_MOON_M3_S2 * (2.0 / ra - 2.0 / (rp + ra)))


def profile_impulsive_dv_mps() -> dict[str, float]:
    """Impulsive Δv of the profile's burns, m/s: POI (S1→S2 at perilune), CRC (S2→S3 at
    perilune), DOI (S3→S4 at apolune)."""
    return {
        "POI": _vis_viva_perilune(100e3, 6700e3) - _vis_viva_perilune(100e3, S2_APOLUNE_ALT_M),
        "CRC": _vis_viva_perilune(100e3, S2_APOLUNE_ALT_M) - _vis_viva_perilune(100e3, 100e3),
        "DOI": _vis_viva_apolune(100e3, 100e3) - _vis_viva_apolune(12.6e3, 100e3),
    }


def profile_mass_kg() -> dict[str, float]:
    """Vehicle mass at the start of each orbit scenario, kg (see the module docstring)."""
    c = MAIN_ENGINE_ISP_S * G0_MPS2
    dv = profile_impulsive_dv_mps()
    m3 = S3_MASS_KG
    m2 = m3 * math.exp(dv["CRC"] / c)
    return {"capture": m2 * math.exp(dv["POI"] / c), "parking": m2, "lunar-orbit": m3,
            "descent-orbit": m3 * math.exp(-dv["DOI"] / c)}


def _sun_pointing_dispersed(rng: np.random.Generator, sun: Vec3
                            ) -> tuple[tuple[float, float, float, float], Vec3]:
    """Sun-pointing attitude with 2° (1σ per axis) error and a 0.01 deg/s (1σ) rate."""
    q_t = sun_pointing_target(sun)
    d = rng.standard_normal(3) * math.radians(2.0)
    q0 = q_mul(q_t, q_from_rotvec((float(d[0]), float(d[1]), float(d[2]))))
    w0 = rng.standard_normal(3) * math.radians(0.01)
    return q0, (float(w0[0]), float(w0[1]), float(w0[2]))


def _node_direction(sun: Vec3) -> Vec3:
    """Ascending node of the terminator orbit on the EME2000 equator, unit, frame I."""
    return unit(cross((0.0, 0.0, 1.0), sun))


def _orbit_scenario(name: str, profile: str, rng: np.random.Generator, epoch_ns: int | None,
                    perilune_alt_m: float, apolune_alt_m: float, perilune_sign: float,
                    dt_from_perilune_s: float, description: str, next_burn: str,
                    trim_perilune: bool = False) -> ScenarioInit:
    """Common builder: terminator orbit with apsides on the node line (module docstring).

    With ``trim_perilune`` (the start must be an apolune) the speed is trimmed so the first
    perilune flown in the truth's gravity field is at ``perilune_alt_m``.
    """
    epoch = DEFAULT_EPOCH_NS if epoch_ns is None else int(epoch_ns)
    sun = sun_direction_I(epoch)
    p_hat = scale(perilune_sign, _node_direction(sun))
    r, v = apsis_orbit_state(perilune_alt_m, apolune_alt_m, sun, p_hat, dt_from_perilune_s)
    base = VehicleConfig()
    extras: dict = {"profile": profile}
    if trim_perilune:
        degree = int(getattr(base, "gravity_degree", 0))
        extras["nominal_state"] = {"r_I_m": list(r), "v_I_mps": list(v)}
        v, trim, flown = _trimmed_apolune_velocity(epoch, degree, r, v, perilune_alt_m)
        extras.update(truth_gravity_degree=degree, trim_dv_mps=trim,
                      truth_first_perilune_alt_m=flown)
    q0, w0 = _sun_pointing_dispersed(rng, sun)
    nav_r, nav_v, dp, dq = od_error_ric(r, v, rng)
    mass = profile_mass_kg()[name]
    veh = VehicleConfig(dry_mass_kg=base.dry_mass_kg, propellant_kg=mass - base.dry_mass_kg)
    el = orbit_elements(r, v)
    t_peri = (-dt_from_perilune_s) % el["period_s"]
    extras.update(elements=el, next_perilune_s=t_peri,
                  nav_error_ric={"dr_m": list(dp), "dv_mps": list(dq)}, next=next_burn)
    return ScenarioInit(
        name=name, epoch_ns=epoch, state=(*r, *v, *q0, *w0), mode=Mode.NORMAL, vehicle=veh,
        fsw=FswConfig(dry_mass_kg=veh.dry_mass_kg), nav_r_I_m=nav_r, nav_v_I_mps=nav_v,
        fuel_estimate_kg=veh.propellant_kg, description=description, extras=extras,
        attitude_knowledge_sigma_deg=ATTITUDE_KNOWLEDGE_SIGMA_DEG)


@functools.lru_cache(maxsize=16)
def _trimmed_apolune_velocity(epoch_ns: int, degree: int, r: Vec3, v: Vec3,
                              perilune_alt_m: float) -> tuple[Vec3, float, float]:
    """Apolune velocity scaled so the first perilune in the truth field is at the target.

    The truth (``VehicleConfig.gravity_degree``, GRGM1200A) is flown the way the vehicle flies
    it: central term inside RK4, harmonics held over each 5 s step at the predicted mid-step
    point. Secant on the speed from the two-body slope ∂r_p/∂v_a = 4 a² v_a / μ, to 1 m.
    Cached per epoch (about a second of work).

    Returns:
        (trimmed v_I m/s, speed change m/s, first perilune altitude flown, m). Unchanged for a
        point-mass truth (degree < 2).
    """
    rn, vn = norm(r), norm(v)
    a = 1.0 / (2.0 / rn - vn * vn / MU_MOON_M3_S2)
    if degree < 2:
        return v, 0.0, a * (1.0 - (rn / a - 1.0)) - R_MOON_M
    from .dynamics import PointMassGravity, rk4_translational
    from .gravity import SphericalHarmonicGravity

    sh = SphericalHarmonicGravity(epoch_ns, degree)
    central = PointMassGravity(sh.mu_m3_s2)
    dt = 5.0

    def first_perilune(dv: float) -> float:
        rr, vv = r, scale((vn + dv) / vn, v)
        t = 0.0
        radii = [rn]
        for _ in range(int(0.75 * 2.0 * math.pi * math.sqrt(a ** 3 / MU_MOON_M3_S2) / dt)):
            h = 0.5 * dt
            pert = sh.perturbation(rr[0] + vv[0] * h, rr[1] + vv[1] * h, rr[2] + vv[2] * h,
                                   t + h)
            rr, vv = rk4_translational(rr, vv, dt, t, central, pert)
            t += dt
            radii.append(norm(rr))
            if len(radii) > 2 and radii[-2] < radii[-3] and radii[-2] <= radii[-1]:
                y0, y1, y2 = radii[-3], radii[-2], radii[-1]
                return y1 - 0.125 * (y0 - y2) ** 2 / (y0 - 2.0 * y1 + y2) - R_MOON_M
        raise RuntimeError("no perilune within 0.75 revolution while trimming descent-orbit")

    slope = 4.0 * a * a * vn / MU_MOON_M3_S2
    dv, miss = 0.0, first_perilune(0.0) - perilune_alt_m
    for _ in range(6):
        if abs(miss) < 1.0:
            break
        dv_new = dv - miss / slope
        miss_new = first_perilune(dv_new) - perilune_alt_m
        if miss_new != miss:
            slope = (miss_new - miss) / (dv_new - dv)
        dv, miss = dv_new, miss_new
    return scale((vn + dv) / vn, v), dv, miss + perilune_alt_m


@register_scenario("capture")
def capture(rng: np.random.Generator, epoch_ns: int | None = None) -> ScenarioInit:
    """S1: 100 × 6700 km after lunar orbit capture, 30 min before the POI perilune."""
    return _orbit_scenario(
        "capture", "S1", rng, epoch_ns, 100e3, 6700e3, 1.0, -PRE_BURN_LEAD_S,
        "100 x 6700 km capture orbit (S1), 30 min before perilune (POI), NORMAL mode",
        "POI at the next perilune")


@register_scenario("parking")
def parking(rng: np.random.Generator, epoch_ns: int | None = None) -> ScenarioInit:
    """S2: 100 × 2000 km parking orbit, 30 min before the CRC perilune."""
    return _orbit_scenario(
        "parking", "S2", rng, epoch_ns, 100e3, S2_APOLUNE_ALT_M, 1.0, -PRE_BURN_LEAD_S,
        "100 x 2000 km parking orbit (S2), 30 min before perilune (CRC), NORMAL mode",
        "CRC at the next perilune")


@register_scenario("lunar-orbit")
def lunar_orbit(rng: np.random.Generator, epoch_ns: int | None = None) -> ScenarioInit:
    """S3: 100 × 100 km lunar orbit, NORMAL mode, Sun pointing (see the module docstring)."""
    epoch = DEFAULT_EPOCH_NS if epoch_ns is None else int(epoch_ns)
    sun = sun_direction_I(epoch)
    r, v = circular_orbit_state(100e3, sun, cross((0.0, 0.0, 1.0), sun))
    q_t = sun_pointing_target(sun)
    d = rng.standard_normal(3) * math.radians(2.0)
    q0 = q_mul(q_t, q_from_rotvec((float(d[0]), float(d[1]), float(d[2]))))
    w0 = rng.standard_normal(3) * math.radians(0.01)
    dr = rng.standard_normal(3) * 50.0
    dv = rng.standard_normal(3) * 0.05
    veh = VehicleConfig()
    state = (*r, *v, *q0, float(w0[0]), float(w0[1]), float(w0[2]))
    el = orbit_elements(r, v)
    return ScenarioInit(
        name="lunar-orbit", epoch_ns=epoch, state=state, mode=Mode.NORMAL, vehicle=veh,
        fsw=FswConfig(dry_mass_kg=veh.dry_mass_kg),
        nav_r_I_m=(r[0] + float(dr[0]), r[1] + float(dr[1]), r[2] + float(dr[2])),
        nav_v_I_mps=(v[0] + float(dv[0]), v[1] + float(dv[1]), v[2] + float(dv[2])),
        fuel_estimate_kg=veh.propellant_kg,
        description="100 x 100 km lunar orbit, NORMAL mode, Sun pointing, no eclipse",
        extras={"profile": "S3", "elements": el, "next_perilune_s": None,
                "nav_error_inertial": {"dr_m": [float(x) for x in dr],
                                       "dv_mps": [float(x) for x in dv]},
                "next": "DOI (any point: the orbit is circular)"},
        attitude_knowledge_sigma_deg=ATTITUDE_KNOWLEDGE_SIGMA_DEG)


@register_scenario("descent-orbit")
def descent_orbit(rng: np.random.Generator, epoch_ns: int | None = None) -> ScenarioInit:
    """S4: 12.6 × 100 km after DOI, at apolune, half a revolution before the descent perilune."""
    period = 2.0 * math.pi * math.sqrt((R_MOON_M + 0.5 * (12.6e3 + 100e3)) ** 3 / MU_MOON_M3_S2)
    return _orbit_scenario(
        "descent-orbit", "S4", rng, epoch_ns, 12.6e3, 100e3, -1.0, 0.5 * period,
        "12.6 x 100 km descent orbit (S4) at apolune, 56.8 min before perilune, NORMAL mode",
        "pre-descent sequence, then PDI at the next perilune", trim_perilune=True)


# The checkpoint scenarios (pdi, terminal) are S4 flown forward; registered here so that every
# user of the registry sees them.
from . import descent_scenarios  # noqa: E402,F401
