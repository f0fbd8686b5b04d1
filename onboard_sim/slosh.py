"""Propellant slosh: first lateral mode of each tank as a spring-mass-damper (equivalent mechanical
model), parameters varying with fill fraction and acceleration.

Per tank (upright cylinder of radius R, liquid height h, liquid mass m_L; Abramson 1966, NASA
SP-106, Table 6.1, first mode, ξ1 = 1.8412 the first root of J1'):

    slosh mass        m1 = m_L · 2R / (ξ1 (ξ1² − 1) h) · tanh(ξ1 h/R) = m_L d/(4.4h) tanh(3.68h/d)
    frequency         ω1² = (ξ1/R) tanh(ξ1 h/R) · (a_ax⁺ + σ ξ1²/(ρ R²))
    location          ℓ1 = (R/ξ1) tanh(ξ1 h/R) below the free surface, on the tank axis
    damping ratio     ζ1 (tank constant: baffles / PMD)

a_ax⁺ is the axial specific force pushing the liquid onto the tank bottom (thrust / mass). The
second term is the capillary restoring acceleration σk²/ρ of a capillary-gravity wave with the
mode's wavenumber k = ξ1/R (about 7e-4 m/s² for NTO here), so the mode keeps a finite frequency
(a period of minutes) in coast instead of a singular zero; the linear model is only indicative
there. Reading ℓ1 from the free surface is our interpretation of SP-106's
ℓ1 = (d/3.68) tanh(3.68h/d): it puts the mass at the bottom for a shallow liquid and R/ξ1 under
the surface for a deep one.

Dynamics of the lateral displacement s (body x, y; tank axis = body z) of each slosh mass,
driven by the lateral specific force f of the tank at the slosh mass (vehicle non-gravitational
acceleration plus ω̇ × p; the centripetal term is neglected, < 1e-5 m/s² at the rates flown):

    s̈ = −f_lat − ω1² s − 2 ζ1 ω1 ṡ

integrated semi-implicitly at the physics step (stable: ω1 dt < 0.05). The displacement is held
inside half the tank radius (beyond that the linear model is meaningless; the stop is inelastic).

Coupling to the rigid body (the slosh masses count in the vehicle's mass and inertia at their
neutral positions, so only the relative motion is added):
    * force of the relative acceleration on the tank, F = −m1 s̈, applied at the slosh mass:
      torque p × F about the vehicle CoM;
    * the CoM moves by Δc = Σ m1 s / m, so every thruster force F_thr adds −Δc × F_thr.
Translation of the vehicle CoM is unaffected (internal forces).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from . import _truth_kernel as _k
from .frames import Vec3
from .mass_properties import TankConfig, tank_arrays

XI1 = _k.XI1
"""First root of J1' (first antisymmetric mode of an upright cylinder)."""


class SloshModel:
    """Lateral slosh of every tank.

    Args:
        tanks: Tank layout.
    """

    def __init__(self, tanks: Sequence[TankConfig]) -> None:
        self.tanks = tuple(tanks)
        n = len(self.tanks)
        self.s = np.zeros((n, 2))
        """(n, 2) lateral displacement of each slosh mass from neutral, body x/y, m."""
        self.v = np.zeros((n, 2))
        """(n, 2) its rate, m/s."""
        self.mass_kg = np.zeros(n)
        """(n,) slosh mass m1 of each tank, kg."""
        self.pos_B_m = np.zeros((n, 3))
        """(n, 3) neutral position of each slosh mass, structural frame, m."""
        self._kgeo = np.zeros(n)      # (ξ/R) tanh(ξh/R), 1/m
        self._acap = np.zeros(n)      # capillary restoring acceleration, m/s²
        self._smax = np.array([0.5 * t.radius_m for t in self.tanks], dtype=np.float64)
        self._zeta = np.array([t.slosh_damping for t in self.tanks], dtype=np.float64)

    def set_loads(self, loads_kg: Sequence[float]) -> None:
        """Update slosh mass, location and frequency coefficient from the tank loads (kg)."""
        density, radius, bottom, sigma = tank_arrays(self.tanks)
        _k.slosh_loads(np.array(loads_kg, dtype=np.float64).reshape(len(self.tanks)), density,
                       radius, bottom, sigma, self.mass_kg, self.pos_B_m, self._kgeo, self._acap)

    def arrays(self) -> tuple[np.ndarray, ...]:
        """(mass, pos, kgeo, acap, smax, zeta, s, v): the model for the compiled step."""
        return (self.mass_kg, self.pos_B_m, self._kgeo, self._acap, self._smax, self._zeta,
                self.s, self.v)

    def frequency_rad_s(self, i: int, axial_accel_mps2: float) -> float:
        """First-mode angular frequency of tank ``i`` at an axial specific force, rad/s."""
        return math.sqrt(self._kgeo[i] * (max(0.0, axial_accel_mps2) + self._acap[i]))

    def step(self, dt_s: float, f_B: Sequence[float], wdot_B: Sequence[float],
             cm_B: Sequence[float]) -> tuple[Vec3, Vec3]:
        """Advance every slosh mass one physics step.

        Args:
            dt_s: Step, s.
            f_B: (3,) vehicle non-gravitational acceleration (specific force), body axes, m/s².
            wdot_B: (3,) body angular acceleration, rad/s².
            cm_B: (3,) vehicle CoM (slosh masses neutral), structural frame, m.

        Returns:
            (torque on the rigid body about the CoM from the relative slosh accelerations, N m,
            body axes; Σ m1 s, kg m, body axes: the first moment of the displacements).
        """
        tx, ty, tz, mx, my = _k.slosh_step(
            float(dt_s), float(f_B[0]), float(f_B[1]), float(f_B[2]), float(wdot_B[0]),
            float(wdot_B[1]), float(wdot_B[2]), float(cm_B[0]), float(cm_B[1]), float(cm_B[2]),
            *self.arrays())
        return (tx, ty, tz), (mx, my, 0.0)

    def mean_displacement_B_m(self) -> Vec3:
        """Slosh-mass-weighted mean displacement of the slosh masses, body axes, m."""
        mt = sum(self.mass_kg)
        if mt <= 0.0:
            return (0.0, 0.0, 0.0)
        return (float(sum(m * s[0] for m, s in zip(self.mass_kg, self.s)) / mt),
                float(sum(m * s[1] for m, s in zip(self.mass_kg, self.s)) / mt), 0.0)

    def active(self) -> bool:
        """True when any slosh mass is displaced or moving (more than 1 µm or 1 µm/s)."""
        return bool(_k.slosh_active(self.s, self.v))
