"""Mass properties of the lander as propellant burns: dry structure plus four propellant tanks.

Tank model (documented assumptions; the paper gives no tank data):

* Bipropellant MMH/NTO, mixture ratio O/F = 1.65 by mass for every engine, so each kilogram burnt
  takes 1.65/2.65 kg from the oxidiser and 1/2.65 kg from the fuel.
* Four identical upright cylindrical tanks (axis along body +Z), inner radius 0.25 m, height
  0.51 m (100 l each): NTO (1440 kg/m³) at azimuth 0° and 180°, MMH (880 kg/m³) at 90° and 270°,
  on a 0.45 m radius, bottoms at z = −0.25 m. Equal volumes hold O/F ≈ 1.64 when full, which is
  why they are equal. Capacity 464.6 kg: the 245 kg lunar-orbit load fills them to 53 %, the
  318 kg capture-orbit load (scenarios.py) to 68 %.
  Tanks of one propellant are cross-fed and drain equally (no lateral imbalance from draining).
* The liquid sits at the tank bottom (−Z, the outlet end: thrust pushes the vehicle along +Z and a
  propellant-management device holds it there in coast) as a solid cylinder of height
  h = m/(ρπR²): centroid at bottom + h/2, inertia m R²/2 about the tank axis and m(3R² + h²)/12
  across it. A real liquid does not spin with the tank about its axis; the rigid-cylinder inertia
  is an upper bound (the difference is < 3 % of the vehicle's inertia).
* Dry structure: 210 kg, CoM at (+4, −3, +52) mm in the structural frame, inertia about the dry
  CoM (144, 143.5, 148.4) kg m² on the diagonal. Why 210 kg: the paper's timeline (Braking
  ≈ 500 s + Approach ≈ 450 s at 460 N plus the inner RCTs) burns ≈ 211 kg, and a ≈ 2 km/s
  descent at the mixed Isp burns ≈ 48 % of the PDI mass, so the paper-class lander is ≈ 450 kg
  at PDI and ≈ 230 kg at touchdown (gnc_reference.md §6). The lunar-orbit load is 245 kg
  (455 kg wet, inertia [[171.2, -2.2, 2.9], [-2.2, 182.9, -1.4], [2.9, -1.4, 205.7]] kg m²).
  The lateral dry-CoM offset is what the main engine thrust line misses (≈ 1.1 N m at 460 N).

The structural (body) frame origin is fixed to the structure: it is the wet CoM of the
reference load to within 2 cm, and thruster positions are given in it.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from . import _truth_kernel as _k
from .frames import Mat3, Vec3

MIXTURE_RATIO = 1.65
"""Oxidiser-to-fuel mass ratio of every engine (MMH/NTO)."""
RHO_NTO_KG_M3 = 1440.0
"""NTO density at 20 °C, kg/m³."""
RHO_MMH_KG_M3 = 880.0
"""MMH density at 20 °C, kg/m³."""
SIGMA_NTO_N_M = 0.027
"""NTO surface tension, N/m (capillary restoring force of the slosh model in coast)."""
SIGMA_MMH_N_M = 0.034
"""MMH surface tension, N/m."""


@dataclass(frozen=True)
class TankConfig:
    """One upright cylindrical propellant tank.

    Attributes:
        name: Label, e.g. "NTO1".
        oxidiser: True for an oxidiser tank, False for fuel.
        bottom_B_m: (3,) centre of the tank bottom (outlet end), structural frame, m.
        radius_m: Inner radius, m.
        height_m: Inner height, m.
        density_kg_m3: Liquid density, kg/m³.
        surface_tension_n_m: Liquid surface tension, N/m.
        slosh_damping: Damping ratio of the first lateral slosh mode (baffles/PMD), -.
    """

    name: str
    oxidiser: bool
    bottom_B_m: Vec3
    radius_m: float = 0.25
    height_m: float = 0.510
    density_kg_m3: float = RHO_NTO_KG_M3
    surface_tension_n_m: float = SIGMA_NTO_N_M
    slosh_damping: float = 0.02

    @property
    def capacity_kg(self) -> float:
        """Mass of liquid filling the tank, kg."""
        return self.density_kg_m3 * math.pi * self.radius_m ** 2 * self.height_m


def default_tanks() -> tuple[TankConfig, ...]:
    """The four-tank layout of the module docstring: NTO1, MMH1, NTO2, MMH2."""
    out = []
    for k, az in enumerate((0.0, 90.0, 180.0, 270.0)):
        ox = k % 2 == 0
        a = math.radians(az)
        out.append(TankConfig(
            f"{'NTO' if ox else 'MMH'}{k // 2 + 1}", ox,
            (0.45 * math.cos(a), 0.45 * math.sin(a), -0.25),
            density_kg_m3=RHO_NTO_KG_M3 if ox else RHO_MMH_KG_M3,
            surface_tension_n_m=SIGMA_NTO_N_M if ox else SIGMA_MMH_N_M))
    return tuple(out)


DRY_MASS_KG = 210.0
DRY_CM_B_M: Vec3 = (0.004, -0.003, 0.052)
DRY_INERTIA_B_KGM2: Mat3 = ((144.0, -2.2, 3.0), (-2.2, 143.5, -1.5), (3.0, -1.5, 148.4))
"""Dry inertia about the dry CoM, body axes, kg m² (see the module docstring)."""


def split_propellant(total_kg: float, tanks: Sequence[TankConfig]) -> list[float]:
    """Per-tank load for ``total_kg`` at the mixture ratio, tanks of one kind equal.

    Raises:
        ValueError: The load does not fit (the message gives the capacity).
    """
    n_ox = sum(1 for t in tanks if t.oxidiser)
    n_fu = len(tanks) - n_ox
    if total_kg < 0.0:
        raise ValueError(f"propellant mass must be >= 0 kg, got {total_kg}")
    if total_kg > 0.0 and (n_ox == 0 or n_fu == 0):
        raise ValueError("a bipropellant load needs at least one oxidiser and one fuel tank")
    ox = total_kg * MIXTURE_RATIO / (1.0 + MIXTURE_RATIO)
    out = [ox / n_ox if t.oxidiser else (total_kg - ox) / n_fu for t in tanks]
    for t, m in zip(tanks, out):
        if m > t.capacity_kg * (1.0 + 1e-12):
            cap = sum(x.capacity_kg for x in tanks)
            raise ValueError(
                f"{total_kg:.1f} kg of propellant does not fit: tank {t.name} would hold "
                f"{m:.1f} kg of {t.capacity_kg:.1f} kg (total capacity about {cap:.0f} kg); "
                "load less or give larger tanks in VehicleConfig.tanks")
    return out


def liquid_height_m(tank: TankConfig, mass_kg: float) -> float:
    """Height of ``mass_kg`` of liquid settled at the bottom of ``tank``, m."""
    return mass_kg / (tank.density_kg_m3 * math.pi * tank.radius_m ** 2)


def mass_properties(dry_mass_kg: float, dry_cm_B_m: Sequence[float],
                    dry_inertia_B_kgm2: Sequence[Sequence[float]],
                    tanks: Sequence[TankConfig], loads_kg: Sequence[float]
                    ) -> tuple[float, Vec3, Mat3]:
    """Total mass, CoM and inertia about that CoM.

    Args:
        dry_mass_kg: Dry mass, kg. dry_cm_B_m: (3,) dry CoM, m.
        dry_inertia_B_kgm2: 3×3 dry inertia about the dry CoM, body axes, kg m².
        tanks: Tank layout. loads_kg: (len(tanks),) liquid mass per tank, kg.

    Returns:
        (mass kg, CoM (3,) structural frame m, inertia 3×3 about the CoM kg m², rows).
    """
    # Point masses with their own central inertia, then the parallel-axis theorem (compiled:
    # the truth vehicle updates its mass properties inside its compiled step as well).
    density, radius, bottom, _ = tank_arrays(tuple(tanks))
    J = np.empty((3, 3))
    mt, cx, cy, cz = _k.mass_properties(
        float(dry_mass_kg), np.array(dry_cm_B_m, dtype=np.float64),
        np.array(dry_inertia_B_kgm2, dtype=np.float64), density, radius, bottom,
        np.array(loads_kg, dtype=np.float64).reshape(len(tanks)), J)
    r = J.tolist()
    return mt, (cx, cy, cz), ((r[0][0], r[0][1], r[0][2]), (r[1][0], r[1][1], r[1][2]),
                              (r[2][0], r[2][1], r[2][2]))


@functools.lru_cache(maxsize=64)
def tank_arrays(tanks: tuple[TankConfig, ...]
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(density kg/m³, radius m, bottom (n, 3) m, surface tension N/m) of the tanks as arrays
    (read-only; the compiled models' form)."""
    out = (np.array([t.density_kg_m3 for t in tanks], dtype=np.float64),
           np.array([t.radius_m for t in tanks], dtype=np.float64),
           np.array([t.bottom_B_m for t in tanks], dtype=np.float64).reshape(len(tanks), 3),
           np.array([t.surface_tension_n_m for t in tanks], dtype=np.float64))
    for a in out:
        a.flags.writeable = False
    return out
