"""Truth dynamics: translational orbit motion and rigid-body attitude, one RK4 step at a time.

State vector (13 floats, a flat tuple for speed):
    ``(r_BM_I[3] m, v_BM_I[3] m/s, q_BI[4] w-first, omega_BI_B[3] rad/s)``
    r, v: body centre of mass B wrt Moon centre M, frame I. q_BI: orientation of B in I (see
    :mod:`onboard_sim.frames`). omega_BI_B: body rate wrt I in body axes.

Equations:
    dr/dt = v
    dv/dt = g(r, t) + F_I / m                      (gravity model + external force)
    dq/dt = ½ q ⊗ (0, ω)                           (quaternion kinematics)
    dω/dt = J⁻¹ (τ_B − ω × J ω)                    (Euler's equations, full inertia tensor)

The force and torque are held constant over a step (the actuator model averages on-times over
the physics step, so impulses are exact). Gravity is behind :class:`GravityModel` so the next
issue can put a spherical-harmonic field in its place; mass, centre of mass and inertia are in
:class:`MassProperties` so mass depletion, CoM shift and slosh can change them between steps.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from . import _truth_kernel as _k
from .environment import MU_MOON_M3_S2
from .frames import Vec3, inv3

State = tuple[float, ...]
"""13 floats: r_BM_I (m), v_BM_I (m/s), q_BI (w-first), omega_BI_B (rad/s)."""


class GravityModel(Protocol):
    """Gravitational acceleration at a point. Implementations must be pure (no hidden state)
    so RK4 may call them at trial points."""

    mu_m3_s2: float
    """Gravitational parameter used for gravity-gradient torque and closed forms, m³/s²."""

    def acceleration(self, x: float, y: float, z: float, t_s: float) -> Vec3:
        """Acceleration at position (x, y, z) m of frame I, at t_s seconds since scenario
        start (needed by rotating-body fields). Returns m/s², frame I."""
        ...


class PointMassGravity:
    """Two-body gravity ``-μ r / |r|³``.

    Args:
        mu_m3_s2: Gravitational parameter, m³/s² (default: the Moon).
    """

    def __init__(self, mu_m3_s2: float = MU_MOON_M3_S2) -> None:
        self.mu_m3_s2 = float(mu_m3_s2)

    def acceleration(self, x: float, y: float, z: float, t_s: float = 0.0) -> Vec3:
        r2 = x * x + y * y + z * z
        k = -self.mu_m3_s2 / (r2 * math.sqrt(r2))
        return (k * x, k * y, k * z)


@dataclass
class MassProperties:
    """Mass, centre of mass and inertia of the vehicle (truth).

    Attributes:
        mass_kg: Total mass, kg.
        cm_B_m: (3,) centre of mass in the body structural frame, m. Body-frame origin is the
            nominal CoM, so this is (0, 0, 0) until the next issue moves it.
        inertia_B_kgm2: 3×3 inertia tensor about the CoM, body axes, kg m², rows.
    """

    mass_kg: float
    cm_B_m: Vec3
    inertia_B_kgm2: tuple[Vec3, Vec3, Vec3]

    def __post_init__(self) -> None:
        self.set_inertia(self.inertia_B_kgm2)

    def set_inertia(self, inertia_B_kgm2: tuple[Vec3, Vec3, Vec3]) -> None:
        """Replace the inertia tensor (keeps the cached inverse consistent)."""
        self.inertia_B_kgm2 = inertia_B_kgm2
        self.inertia_inv = inv3(inertia_B_kgm2)
        """Inverse of the inertia tensor, rows, 1/(kg m²)."""
        self.J = np.array(inertia_B_kgm2, dtype=np.float64)
        """(3, 3) the inertia as an array (the compiled step's form), kg m²."""
        self.J_inv = np.array(self.inertia_inv, dtype=np.float64)
        """(3, 3) its inverse, 1/(kg m²)."""


def gravity_gradient_torque_B(r_BM_I: Sequence[float], q_BI: Sequence[float], mu: float,
                              inertia: Sequence[Sequence[float]]) -> Vec3:
    """Gravity-gradient torque ``3 μ / |r|⁵ · r_B × (J r_B)`` in body axes, N m.

    Args:
        r_BM_I: (3,) position wrt the attracting body, frame I, m.
        q_BI: Attitude.
        mu: Gravitational parameter, m³/s².
        inertia: 3×3 inertia about the CoM, body axes, kg m².
    """
    return _k.gravity_gradient(float(r_BM_I[0]), float(r_BM_I[1]), float(r_BM_I[2]),
                               float(q_BI[0]), float(q_BI[1]), float(q_BI[2]), float(q_BI[3]),
                               float(mu), np.asarray(inertia, dtype=np.float64))


def rk4_rotational(q_BI: Sequence[float], w_B: Sequence[float], dt_s: float,
                   torque_B: Sequence[float], mass: MassProperties
                   ) -> tuple[tuple[float, float, float, float], Vec3]:
    """One RK4 step of attitude kinematics and Euler's equations (torque held over the step).

    Args:
        q_BI: Attitude (w-first). w_B: (3,) body rate, rad/s. dt_s: Step, s.
        torque_B: (3,) torque about the CoM, body axes, N m. mass: inertia and its inverse.

    Returns:
        (q_BI renormalised, omega_BI_B) at the end of the step.
    """
    out = _k.rk4_rotational(float(q_BI[0]), float(q_BI[1]), float(q_BI[2]), float(q_BI[3]),
                            float(w_B[0]), float(w_B[1]), float(w_B[2]), float(dt_s),
                            float(torque_B[0]), float(torque_B[1]), float(torque_B[2]),
                            mass.J, mass.J_inv)
    return (out[0], out[1], out[2], out[3]), (out[4], out[5], out[6])


def rk4_step(y: State, dt_s: float, t_s: float, gravity: GravityModel,
             accel_ext_I: Sequence[float], torque_B: Sequence[float],
             mass: MassProperties) -> State:
    """Advance the 13-float state by one classical Runge-Kutta step.

    With the external force (in I) and torque (in B) held over the step, the orbit and the
    attitude equations do not feed each other within the step, so one RK4 step of the full
    13-state system equals an RK4 step of each block: that is how it is computed (faster).

    Args:
        y: State at ``t_s`` (see module docstring).
        dt_s: Step, s.
        t_s: Time of ``y``, seconds since scenario start.
        gravity: Gravity model.
        accel_ext_I: (3,) non-gravitational acceleration, frame I, m/s² (held over the step).
        torque_B: (3,) external torque about the CoM, body axes, N m (held over the step).
        mass: Mass properties (inertia and its inverse are used).

    Returns:
        State at ``t_s + dt_s`` with the quaternion renormalised.
    """
    if type(gravity) is PointMassGravity:
        e = accel_ext_I
        o = _k.rk4_point_mass(y[0], y[1], y[2], y[3], y[4], y[5], float(dt_s), gravity.mu_m3_s2,
                              float(e[0]), float(e[1]), float(e[2]))
        r, v = (o[0], o[1], o[2]), (o[3], o[4], o[5])
    else:
        r, v = rk4_translational((y[0], y[1], y[2]), (y[3], y[4], y[5]), dt_s, t_s, gravity,
                                 accel_ext_I)
    q, w = rk4_rotational((y[6], y[7], y[8], y[9]), (y[10], y[11], y[12]), dt_s, torque_B,
                          mass)
    return (*r, *v, *q, *w)


def rk4_translational(r: Sequence[float], v: Sequence[float], dt_s: float, t_s: float,
                      gravity: GravityModel,
                      accel_ext_I: Sequence[float] = (0.0, 0.0, 0.0)) -> tuple[Vec3, Vec3]:
    """One RK4 step of the orbit alone (used by onboard navigation and tests).

    Args:
        r: (3,) position, frame I, m. v: (3,) velocity, frame I, m/s.
        dt_s: Step, s. t_s: Time of (r, v), seconds since scenario start.
        gravity: Gravity model. accel_ext_I: (3,) extra acceleration held over the step, m/s².

    Returns:
        (r, v) at t_s + dt_s.
    """
    acc = gravity.acceleration
    ex, ey, ez = accel_ext_I
    h, h2 = dt_s, 0.5 * dt_s
    x, y, z = r
    u, w, s = v
    a1 = acc(x, y, z, t_s)
    x2, y2, z2 = x + h2 * u, y + h2 * w, z + h2 * s
    u2, w2, s2 = u + h2 * (a1[0] + ex), w + h2 * (a1[1] + ey), s + h2 * (a1[2] + ez)
    a2 = acc(x2, y2, z2, t_s + h2)
    x3, y3, z3 = x + h2 * u2, y + h2 * w2, z + h2 * s2
    u3, w3, s3 = u + h2 * (a2[0] + ex), w + h2 * (a2[1] + ey), s + h2 * (a2[2] + ez)
    a3 = acc(x3, y3, z3, t_s + h2)
    x4, y4, z4 = x + h * u3, y + h * w3, z + h * s3
    u4, w4, s4 = u + h * (a3[0] + ex), w + h * (a3[1] + ey), s + h * (a3[2] + ez)
    a4 = acc(x4, y4, z4, t_s + h)
    h6 = h / 6.0
    r_new = (x + h6 * (u + 2.0 * (u2 + u3) + u4), y + h6 * (w + 2.0 * (w2 + w3) + w4),
             z + h6 * (s + 2.0 * (s2 + s3) + s4))
    v_new = (u + h6 * (a1[0] + 2.0 * (a2[0] + a3[0]) + a4[0] + 6.0 * ex),
             w + h6 * (a1[1] + 2.0 * (a2[1] + a3[1]) + a4[1] + 6.0 * ey),
             s + h6 * (a1[2] + 2.0 * (a2[2] + a3[2]) + a4[2] + 6.0 * ez))
    return r_new, v_new


def circular_speed_mps(r_m: float, mu: float = MU_MOON_M3_S2) -> float:
    """Circular orbit speed ``sqrt(μ/r)``, m/s."""
    return math.sqrt(mu / r_m)


def orbital_period_s(a_m: float, mu: float = MU_MOON_M3_S2) -> float:
    """Keplerian period ``2π sqrt(a³/μ)``, s."""
    return 2.0 * math.pi * math.sqrt(a_m ** 3 / mu)
