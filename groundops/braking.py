"""Braking-phase profile generator: the fuel-optimal pitch/thrust table uplinked before PDI.

The paper ("Descent GNC", "Braking, Approach and Turn phases") has the vehicle track, open loop,
attitude and thrust profiles "uplinked as a part of the pre-descent sequence", computed on the
ground by an optimal-control solver, from powered-descent initiation (PDI, the perilune of the
12.6 × 100 km orbit) to the entry conditions of the Approach phase: about 500 s and 650 km of
downrange, the inertial speed roughly halved. This module computes that table.

Planning model (orbit plane, polar coordinates, point-mass Moon):
    state x = (r, θ, v_r, v_θ, m): radius from the Moon's centre (m), angle travelled from the PDI
    position (rad), radial and horizontal inertial velocity (m/s), mass (kg)::

        ṙ = v_r          v̇_r = v_θ²/r − μ/r² + (T/m) sin φ
        θ̇ = v_θ / r      v̇_θ = −v_r v_θ / r − (T/m) cos φ
        ṁ = −T_ME/(Isp_ME g0) − T_R/(Isp_R g0)

    Controls: pitch φ and the inner-RCT duty d ∈ [0, 1]. The main engine is steady on (460 N,
    Isp 315 s); the 8 inner RCTs (22 N, 290 s each) add T_R = d · 8 · 22 N, so T ∈ [460, 636] N
    (throttle emulation by RCT count/duty). μ = 4902.800 km³/s², R = 1737.4 km
    (:mod:`onboard_sim.environment`), g0 = 9.80665 m/s².

Pitch frame (what ``pitch_deg`` in the table means): the local horizontal/vertical frame of the
current navigated state, ``e_up = r̂`` and ``e_fwd = ĥ × r̂`` (horizontal, in the direction of
motion; ĥ = unit(r × v), the orbit normal). The thrust (main-engine axis) points along
``u = sin φ · e_up − cos φ · e_fwd``: φ = 0 is horizontal retrograde, φ > 0 tilts the thrust up
(away from the Moon). The burn stays in the orbit plane.

Optimal control: maximum final mass (fuel-optimal) with free final time in
[``t_min_s``, ``t_max_s``], by direct collocation, Hermite–Simpson in compressed form with
*piecewise-linear* control (the midpoint control is the mean of the node controls). That is
exactly what the onboard table lookup does (linear interpolation in time between rows), so the
open-loop fly-out of the table (:func:`simulate`) reproduces the collocation solution to the
discretisation error of a 4th-order scheme (measured: < 0.1 m and < 1 mm/s at the Approach
entry with 32 nodes). Solved by ``scipy.optimize.minimize(method="SLSQP")`` with analytic
Jacobians, first on a coarse mesh warm-started from a constant-pitch, full-thrust trajectory,
then on the final mesh warm-started from the coarse solution.

The nominal solution (450 kg at PDI) is bang-bang in thrust: inner RCTs off for the first
≈ 245 s (their Isp is lower, and the centrifugal term still carries the vehicle, so gravity
losses are small), then all on; the pitch rises almost linearly from −3° to +32°
(a linear-tangent-like law).

Approach entry (the terminal conditions, :class:`ApproachEntry`). The paper gives Braking 500 s
and 650 km of downrange, the Approach (D'Souza guidance) "the remaining 150 km" in about 450 s
down to about 150 m, altitude going from about 15 km above the site (12.6 km above the datum) to
150 m in about 850 s, and the inertial speed "reduced by approx. half during the Braking
phase". These cannot all hold for this vehicle: at 636 N from 450 kg, 500 s of burning gives a
Tsiolkovsky Δv of ≈ 800 m/s, so the speed cannot drop below ≈ (1694 − 800)/1694 = 0.53 of its
PDI value in 500 s even before the thrust spent holding the vehicle up. Defaults (above the mean
sphere, inertial):

* altitude 7.0 km and vertical speed −20 m/s (the Approach then descends ≈ 6.85 km in
  ≈ 450 s, a mean sink of ≈ 15 m/s, to about 150 m);
* horizontal speed 1050 m/s, chosen so that the fuel-optimal Braking lasts the paper's 500 s
  (measured 502 s). The inertial speed then ends at 0.62 of the PDI speed and the downrange is
  ≈ 700 km (+7 %);
* downrange free (``None``): the Approach guidance removes the inherited position error, and
  ops place PDI so that the site lies ≈ 150 km beyond the predicted end of Braking. Fixing it
  (``downrange_m=650e3``) is supported. 650 km is reachable only with ``v_h_mps`` ≳ 975 m/s at
  450 kg (1000 m/s gives 482 s), and the thrust history then has a short, non-unique throttle
  dip near PDI.

Downrange is the great-circle arc on the mean sphere (R·θ) from the sub-vehicle point at PDI.

The configuration actually flown differs from these defaults: the pre-descent plan
(:func:`groundops.predescent.build_plan`) calls :func:`plan_braking` with
``groundops.predescent.PLAN_VEHICLE`` and ``PLAN_ENTRY``, PDI 70 s before the perilune:

* vehicle: the main engine plus 330 N of RCT thrust, 460..790 N. The RCT share is that of all
  16 RCTs, the 8 inner-ring ones (176 N along +Z) and both outer blocks of 4 (the active one
  off-modulated, the passive one held on, ≈ 173 N along +Z), lumped as 16 × 20.625 N at the RCT
  Isp; not the issue's "main engine plus inner RCTs" (460..636 N, this module's default);
* Approach entry 7.0 km, 870 m/s horizontal, −20 m/s vertical (chosen for the Approach
  guidance's thrust margin, docs/montecarlo.md);
* result (450 kg at PDI): Braking ≈ 534 s over ≈ 712 km, the thrust above 636 N in its second
  part, up to the 790 N bound.

Uplink table (:meth:`BrakingProfile.to_uplink_rows`): one row per collocation node, at most
:data:`MAX_ROWS` (64), each ``{"index": u16, "t_s": f32, "pitch_deg": f32, "thrust_n": f32}``:

* ``t_s``: time from PDI (first row 0, strictly increasing);
* ``pitch_deg``: pitch as above;
* ``thrust_n``: total commanded thrust (main engine + RCTs). The onboard thruster
  management turns the excess over 460 N into the inner-RCT duty ``(thrust_n − 460)/(8·22)``
  up to 636 N, and above that into the outer blocks' share (active block off-modulated, passive
  block held on; ``onboard_sim.fsw.descent.ThrustManager``).

Values are rounded to IEEE-754 binary32 when the profile is built, so what the telecommand
carries is bit-identical to the table checksummed here. Between rows the onboard interpolates
both columns linearly in time; after the last row the Braking phase is over.

Packed table and checksum (:func:`pack_table`, :func:`table_crc32`):

* byte order **big-endian** (the dictionary's wire order);
* a header ``u16 n_rows``, then per row ``u16 index, f32 t_s, f32 pitch_deg, f32 thrust_n``
  (struct ``">H"`` + n × ``">Hfff"``, 2 + 14 n bytes);
* the checksum is CRC-32/ISO-HDLC of those bytes. This is the zlib/IEEE 802.3 CRC-32:
  polynomial 0x04C11DB7 reflected, init 0xFFFFFFFF, final xor 0xFFFFFFFF, check value
  0xCBF43926 for b"123456789".

The onboard recomputes the CRC from the received rows and accepts the table only if it matches
(:meth:`BrakingProfile.to_commit_args`).

Example::

    pdi = PdiState.from_od(od, mass_kg=448.0)        # next perilune after the OD epoch
    prof = plan_braking(pdi)
    for row in prof.to_uplink_rows():
        client.send("BRAKING_PROFILE_ROW", row)
    check = simulate(prof)                           # open-loop fly-out of the table
"""

from __future__ import annotations

import contextlib
import ctypes
import glob
import math
import os
import struct
import time
import zlib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy
from scipy.integrate import solve_ivp
from scipy.optimize import minimize

from onboard_sim.environment import MU_MOON_M3_S2, R_MOON_M

G0_MPS2 = 9.80665
"""Standard gravity for Isp → mass flow, m/s²."""
MAX_ROWS = 64
"""Largest braking table the onboard accepts, rows."""
HEADER_STRUCT = struct.Struct(">H")
"""Packed-table header: number of rows (big-endian u16)."""
ROW_STRUCT = struct.Struct(">Hfff")
"""One packed row: index u16, t_s f32, pitch_deg f32, thrust_n f32 (big-endian)."""

_NX = 5  # r, θ, v_r, v_θ, m
_NU = 2  # pitch φ (rad), inner-RCT duty d ∈ [0, 1]


class BrakingError(ValueError):
    """A braking profile cannot be planned as asked; the message says what to change."""


class BrakingTableError(BrakingError):
    """An uplink table is malformed or too large; the message says what to change."""


def _f32(x: float) -> float:
    """x rounded to IEEE-754 binary32, as the telecommand carries it."""
    return float(np.float32(x))


# --- vehicle and boundary conditions ----------------------------------------------------------


@dataclass(frozen=True)
class Vehicle:
    """Propulsion available during Braking.

    Attributes:
        main_thrust_n: Main engine thrust (steady on), N.
        main_isp_s: Main engine specific impulse, s.
        rct_thrust_n: Thrust of one inner RCT, N.
        rct_isp_s: Specific impulse of the RCTs (steady state), s.
        n_inner_rct: Inner RCTs that can add braking thrust.
    """

    main_thrust_n: float = 460.0
    main_isp_s: float = 315.0
    rct_thrust_n: float = 22.0
    rct_isp_s: float = 290.0
    n_inner_rct: int = 8

    def __post_init__(self) -> None:
        for name in ("main_thrust_n", "main_isp_s", "rct_thrust_n", "rct_isp_s"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0.0):
                raise BrakingError(f"Vehicle.{name} must be a positive number, "
                                   f"got {getattr(self, name)!r}")
        if int(self.n_inner_rct) != self.n_inner_rct or self.n_inner_rct < 0:
            raise BrakingError(f"Vehicle.n_inner_rct must be a whole number >= 0, "
                               f"got {self.n_inner_rct!r}")

    @property
    def t_min_n(self) -> float:
        """Lowest thrust: main engine alone, N."""
        return self.main_thrust_n

    @property
    def t_max_n(self) -> float:
        """Highest thrust: main engine plus every inner RCT, N."""
        return self.main_thrust_n + self.n_inner_rct * self.rct_thrust_n

    @property
    def rct_block_n(self) -> float:
        """Thrust of all inner RCTs together, N."""
        return self.n_inner_rct * self.rct_thrust_n

    @property
    def main_mdot_kg_s(self) -> float:
        """Main engine mass flow, kg/s."""
        return self.main_thrust_n / (self.main_isp_s * G0_MPS2)

    @property
    def rct_block_mdot_kg_s(self) -> float:
        """Mass flow of all inner RCTs at full duty, kg/s."""
        return self.rct_block_n / (self.rct_isp_s * G0_MPS2)

    def rct_duty(self, thrust_n: float) -> float:
        """Inner-RCT duty (0..1) that gives ``thrust_n`` with the main engine on."""
        if self.rct_block_n == 0.0:
            return 0.0
        return min(1.0, max(0.0, (thrust_n - self.main_thrust_n) / self.rct_block_n))

    def mass_flow_kg_s(self, thrust_n: float) -> float:
        """Propellant flow at total thrust ``thrust_n`` (main engine + RCT duty), kg/s."""
        return self.main_mdot_kg_s + self.rct_duty(thrust_n) * self.rct_block_mdot_kg_s

    def isp_range_s(self) -> tuple[float, float]:
        """(lowest, highest) effective Isp = T/(ṁ g0) over the thrust range, s."""
        lo = self.t_max_n / ((self.main_mdot_kg_s + self.rct_block_mdot_kg_s) * G0_MPS2)
        return min(lo, self.main_isp_s), max(lo, self.main_isp_s)


@dataclass(frozen=True)
class ApproachEntry:
    """Terminal conditions of Braking (= entry conditions of the Approach phase).

    Defaults are derived from the paper in the module docstring.

    Attributes:
        alt_m: Altitude above the mean sphere, m.
        v_h_mps: Horizontal inertial speed (in the direction of motion), m/s.
        v_r_mps: Radial (vertical) inertial speed, m/s, negative descending.
        downrange_m: Arc on the mean sphere from the sub-vehicle point at PDI, m, or ``None`` to
            leave it free.
        t_min_s: Shortest allowed Braking duration, s.
        t_max_s: Longest allowed Braking duration, s.
    """

    alt_m: float = 7_000.0
    v_h_mps: float = 1050.0
    v_r_mps: float = -20.0
    downrange_m: float | None = None
    t_min_s: float = 250.0
    t_max_s: float = 900.0

    def __post_init__(self) -> None:
        vals = [self.alt_m, self.v_h_mps, self.v_r_mps, self.t_min_s, self.t_max_s]
        if self.downrange_m is not None:
            vals.append(self.downrange_m)
        if not all(math.isfinite(v) for v in vals):
            raise BrakingError(f"ApproachEntry values must be finite, got {self!r}")
        if self.alt_m <= 0.0:
            raise BrakingError(f"ApproachEntry.alt_m must be above the surface, got {self.alt_m}")
        if self.v_h_mps <= 0.0:
            raise BrakingError("ApproachEntry.v_h_mps must be > 0 (the Approach phase starts "
                               f"with forward motion), got {self.v_h_mps}")
        if not 0.0 < self.t_min_s < self.t_max_s:
            raise BrakingError(f"need 0 < t_min_s < t_max_s, got {self.t_min_s}, {self.t_max_s}")
        if self.downrange_m is not None and self.downrange_m <= 0.0:
            raise BrakingError(f"ApproachEntry.downrange_m must be > 0, got {self.downrange_m}")

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready copy."""
        return {"alt_m": self.alt_m, "v_h_mps": self.v_h_mps, "v_r_mps": self.v_r_mps,
                "downrange_m": self.downrange_m, "t_min_s": self.t_min_s,
                "t_max_s": self.t_max_s}


def _unit(v: np.ndarray, what: str) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if not n > 0.0:
        raise BrakingError(f"{what} is zero; give a non-degenerate state")
    return v / n


@dataclass(frozen=True)
class PdiState:
    """The state at powered-descent initiation (t = 0 of the table).

    Attributes:
        r_I_m: (3,) position wrt the Moon's centre, frame I (Moon-centred inertial), m.
        v_I_mps: (3,) inertial velocity, frame I, m/s.
        mass_kg: Vehicle mass at PDI, kg.
        t_ns: PDI epoch, onboard time (Unix-epoch ns), or ``None`` if not tied to a clock.
    """

    r_I_m: tuple[float, float, float]
    v_I_mps: tuple[float, float, float]
    mass_kg: float = 450.0
    t_ns: int | None = None

    def __post_init__(self) -> None:
        for name in ("r_I_m", "v_I_mps"):
            val = tuple(float(x) for x in getattr(self, name))
            if len(val) != 3 or not all(math.isfinite(x) for x in val):
                raise BrakingError(f"{name} must be 3 finite numbers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, val)
        if not (math.isfinite(self.mass_kg) and self.mass_kg > 0.0):
            raise BrakingError(f"mass_kg must be > 0, got {self.mass_kg!r}")
        object.__setattr__(self, "mass_kg", float(self.mass_kg))
        if self.t_ns is not None:
            object.__setattr__(self, "t_ns", int(self.t_ns))
        if np.linalg.norm(self.r_I_m) <= R_MOON_M:
            raise BrakingError(f"PDI position is below the mean sphere (|r| = "
                               f"{np.linalg.norm(self.r_I_m):.0f} m); check the units (m)")
        _unit(np.cross(self.r_I_m, self.v_I_mps), "r × v at PDI")

    @classmethod
    def from_orbit(cls, perilune_alt_m: float = 12_600.0, apolune_alt_m: float = 100e3,
                   mass_kg: float = 450.0, *, t_ns: int | None = None,
                   p_hat_I: Sequence[float] = (1.0, 0.0, 0.0),
                   h_hat_I: Sequence[float] = (0.0, 0.0, 1.0)) -> PdiState:
        """PDI at the perilune of an orbit given by its apsis altitudes (mean sphere).

        The nominal 12.6 × 100 km orbit gives v_p = 1694.1 m/s at 12.6 km.

        Args:
            perilune_alt_m: Perilune altitude, m.
            apolune_alt_m: Apolune altitude, m (>= perilune).
            mass_kg: Mass at PDI, kg.
            t_ns: PDI epoch (Unix-epoch ns), optional.
            p_hat_I: (3,) perilune direction, frame I (made normal to ``h_hat_I``).
            h_hat_I: (3,) orbit normal, frame I.
        """
        if not 0.0 < perilune_alt_m <= apolune_alt_m:
            raise BrakingError(f"need 0 < perilune_alt_m <= apolune_alt_m, got "
                               f"{perilune_alt_m}, {apolune_alt_m}")
        rp, ra = R_MOON_M + perilune_alt_m, R_MOON_M + apolune_alt_m
        h = _unit(np.asarray(h_hat_I, float), "h_hat_I")
        p = np.asarray(p_hat_I, float)
        p = _unit(p - (p @ h) * h, "p_hat_I (parallel to h_hat_I?)")
        vp = math.sqrt(MU_MOON_M3_S2 * 2.0 * ra / (rp * (rp + ra)))
        return cls(tuple(rp * p), tuple(vp * np.cross(h, p)), mass_kg, t_ns)

    @classmethod
    def from_od(cls, od: Any, mass_kg: float = 450.0, *, ignite: str = "perilune") -> PdiState:
        """PDI from an orbit-determination state.

        The paper's OD epoch is 10 min before perilune and PDI is at perilune, so by default the
        OD state is carried (two-body, closed form) to the next perilune.

        Args:
            od: Anything with ``t_ns``, ``r_I_m`` (3,) m and ``v_I_mps`` (3,) m/s, as attributes
                (e.g. :class:`groundops.planner.OdState`) or mapping keys.
            mass_kg: Mass at PDI, kg.
            ignite: ``"perilune"`` (next perilune after the OD epoch) or ``"epoch"`` (PDI at the
                OD state itself).

        Raises:
            BrakingError: Missing fields, an unbound or near-circular orbit with
                ``ignite="perilune"``, or an unknown ``ignite``.
        """
        def get(key: str) -> Any:
            if isinstance(od, Mapping):
                if key not in od:
                    raise BrakingError(f"OD state needs t_ns, r_I_m [3], v_I_mps [3]; "
                                       f"missing {key}")
                return od[key]
            if not hasattr(od, key):
                raise BrakingError(f"OD state needs t_ns, r_I_m [3], v_I_mps [3]; "
                                   f"missing {key}")
            return getattr(od, key)

        t_ns = int(get("t_ns"))
        r = np.asarray(get("r_I_m"), float)
        v = np.asarray(get("v_I_mps"), float)
        if ignite == "epoch":
            return cls(tuple(r), tuple(v), mass_kg, t_ns)
        if ignite != "perilune":
            raise BrakingError(f"ignite must be 'perilune' or 'epoch', got {ignite!r}")
        mu = MU_MOON_M3_S2
        rn = float(np.linalg.norm(r))
        energy = 0.5 * float(v @ v) - mu / rn
        if energy >= 0.0:
            raise BrakingError("OD state is not on a bound orbit; PDI needs an elliptic orbit")
        a = -mu / (2.0 * energy)
        h_vec = np.cross(r, v)
        e_vec = np.cross(v, h_vec) / mu - r / rn
        e = float(np.linalg.norm(e_vec))
        if e < 1e-4:
            raise BrakingError(f"orbit is near circular (e = {e:.1e}): the perilune is undefined; "
                               "pass ignite='epoch' to start braking at the OD state")
        # Eccentric anomaly from r and r·v (no angle wrapping issues), then time to perilune.
        big_e = math.atan2(float(r @ v) / math.sqrt(mu * a), 1.0 - rn / a)
        mean_anom = big_e - e * math.sin(big_e)
        n = math.sqrt(mu / a ** 3)
        dt_s = ((-mean_anom) % (2.0 * math.pi)) / n
        p_hat = e_vec / e
        h_hat = h_vec / np.linalg.norm(h_vec)
        rp = a * (1.0 - e)
        vp = math.sqrt(mu * (2.0 / rp - 1.0 / a))
        return cls(tuple(rp * p_hat), tuple(vp * np.cross(h_hat, p_hat)), mass_kg,
                   t_ns + round(dt_s * 1e9))

    @property
    def basis_I(self) -> np.ndarray:
        """(3, 3) rows p̂ (PDI position direction), q̂ = ĥ × p̂, ĥ (orbit normal), frame I."""
        p = _unit(np.asarray(self.r_I_m), "r_I_m")
        h = _unit(np.cross(self.r_I_m, self.v_I_mps), "r × v")
        return np.array([p, np.cross(h, p), h])

    @property
    def alt_m(self) -> float:
        """Altitude above the mean sphere, m."""
        return float(np.linalg.norm(self.r_I_m)) - R_MOON_M

    @property
    def speed_mps(self) -> float:
        """Inertial speed, m/s."""
        return float(np.linalg.norm(self.v_I_mps))

    def polar(self) -> np.ndarray:
        """(5,) planning state (r m, θ = 0 rad, v_r m/s, v_θ m/s, m kg)."""
        r = np.asarray(self.r_I_m)
        v = np.asarray(self.v_I_mps)
        rn = float(np.linalg.norm(r))
        v_r = float(r @ v) / rn
        v_t = float(np.linalg.norm(np.cross(r, v))) / rn
        return np.array([rn, 0.0, v_r, v_t, self.mass_kg])

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready copy."""
        return {"r_I_m": list(self.r_I_m), "v_I_mps": list(self.v_I_mps),
                "mass_kg": self.mass_kg, "t_ns": self.t_ns, "alt_m": self.alt_m,
                "speed_mps": self.speed_mps}


@dataclass(frozen=True)
class PredictedState:
    """A state along Braking, relative to PDI.

    Attributes:
        t_s: Time from PDI, s.
        alt_m: Altitude above the mean sphere, m.
        downrange_m: Arc on the mean sphere from the sub-vehicle point at PDI, m.
        v_r_mps: Radial inertial speed, m/s (negative descending).
        v_h_mps: Horizontal inertial speed, m/s.
        mass_kg: Mass, kg.
        r_I_m: (3,) position, frame I, m.
        v_I_mps: (3,) velocity, frame I, m/s.
    """

    t_s: float
    alt_m: float
    downrange_m: float
    v_r_mps: float
    v_h_mps: float
    mass_kg: float
    r_I_m: tuple[float, float, float]
    v_I_mps: tuple[float, float, float]

    @property
    def speed_mps(self) -> float:
        """Inertial speed, m/s."""
        return math.hypot(self.v_r_mps, self.v_h_mps)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready copy."""
        return {"t_s": self.t_s, "alt_m": self.alt_m, "downrange_m": self.downrange_m,
                "v_r_mps": self.v_r_mps, "v_h_mps": self.v_h_mps, "speed_mps": self.speed_mps,
                "mass_kg": self.mass_kg, "r_I_m": list(self.r_I_m),
                "v_I_mps": list(self.v_I_mps)}


def _predicted(t_s: float, x: np.ndarray, basis: np.ndarray) -> PredictedState:
    """PredictedState from a polar planning state (5,) and the PDI basis rows p̂, q̂, ĥ."""
    r, th, v_r, v_t, m = (float(c) for c in x)
    e_r = math.cos(th) * basis[0] + math.sin(th) * basis[1]
    e_t = -math.sin(th) * basis[0] + math.cos(th) * basis[1]
    return PredictedState(t_s, r - R_MOON_M, R_MOON_M * th, v_r, v_t, m,
                          tuple((r * e_r).tolist()), tuple((v_r * e_r + v_t * e_t).tolist()))


# --- uplink table -----------------------------------------------------------------------------


@dataclass(frozen=True)
class BrakingRow:
    """One row of the uplink table (values as binary32, see the module docstring).

    Attributes:
        index: Row number from 0.
        t_s: Time from PDI, s.
        pitch_deg: Thrust pitch above the retrograde horizontal, deg.
        thrust_n: Total commanded thrust (main engine + inner RCTs), N.
    """

    index: int
    t_s: float
    pitch_deg: float
    thrust_n: float

    def as_dict(self) -> dict[str, Any]:
        """The arguments of one ``BRAKING_PROFILE_ROW`` telecommand."""
        return {"index": self.index, "t_s": self.t_s, "pitch_deg": self.pitch_deg,
                "thrust_n": self.thrust_n}


def _rows_from(rows: Sequence[BrakingRow | Mapping[str, Any]]) -> list[BrakingRow]:
    out = []
    for i, row in enumerate(rows):
        if isinstance(row, BrakingRow):
            out.append(row)
            continue
        try:
            out.append(BrakingRow(int(row["index"]), float(row["t_s"]), float(row["pitch_deg"]),
                                  float(row["thrust_n"])))
        except (KeyError, TypeError, ValueError) as exc:
            raise BrakingTableError(f"row {i} needs numeric index, t_s, pitch_deg, thrust_n "
                                    f"({exc})") from None
    return out


def validate_rows(rows: Sequence[BrakingRow | Mapping[str, Any]],
                  vehicle: Vehicle | None = None, *, max_rows: int = MAX_ROWS) -> list[BrakingRow]:
    """Check a table the way the onboard would before accepting it.

    Args:
        rows: Table rows (:class:`BrakingRow` or their ``as_dict()`` form).
        vehicle: If given, thrust must lie in [t_min_n, t_max_n] (binary32 rounding allowed).
        max_rows: Size limit, rows.

    Returns:
        The rows as :class:`BrakingRow`.

    Raises:
        BrakingTableError: Empty or too long, indices not 0..n−1, time not starting at 0 or not
            strictly increasing, pitch outside ±90°, thrust outside the vehicle's range, or a
            non-finite value.
    """
    out = _rows_from(rows)
    if not out:
        raise BrakingTableError("the braking table is empty; plan a profile first")
    if len(out) > max_rows:
        raise BrakingTableError(f"the braking table has {len(out)} rows but the onboard accepts at "
                                f"most {max_rows}; plan with n_nodes <= {max_rows}")
    for i, row in enumerate(out):
        if row.index != i:
            raise BrakingTableError(f"row {i} carries index {row.index}; indices must be 0..n-1 "
                                    "in order")
        if not all(math.isfinite(v) for v in (row.t_s, row.pitch_deg, row.thrust_n)):
            raise BrakingTableError(f"row {i} has a non-finite value: {row.as_dict()}")
        if abs(row.pitch_deg) > 90.0:
            raise BrakingTableError(f"row {i}: pitch {row.pitch_deg}° outside ±90°")
        if vehicle is not None:
            tol = 1e-6 * vehicle.t_max_n
            if not vehicle.t_min_n - tol <= row.thrust_n <= vehicle.t_max_n + tol:
                raise BrakingTableError(
                    f"row {i}: thrust {row.thrust_n} N outside the vehicle's range "
                    f"[{vehicle.t_min_n}, {vehicle.t_max_n}] N")
    if out[0].t_s != 0.0:
        raise BrakingTableError(f"the first row must be at t_s = 0 (PDI), got {out[0].t_s}")
    for a, b in zip(out, out[1:]):
        if not b.t_s > a.t_s:
            raise BrakingTableError(f"t_s must increase strictly: row {b.index} at {b.t_s} s "
                                    f"after row {a.index} at {a.t_s} s")
    return out


def pack_table(rows: Sequence[BrakingRow | Mapping[str, Any]], *,
               max_rows: int = MAX_ROWS) -> bytes:
    """Packed table: ``>H`` n_rows then n × ``>Hfff`` (index, t_s, pitch_deg, thrust_n).

    Raises:
        BrakingTableError: See :func:`validate_rows`.
    """
    out = validate_rows(rows, max_rows=max_rows)
    buf = bytearray(HEADER_STRUCT.pack(len(out)))
    for row in out:
        buf += ROW_STRUCT.pack(row.index, row.t_s, row.pitch_deg, row.thrust_n)
    return bytes(buf)


def unpack_table(data: bytes) -> list[BrakingRow]:
    """Inverse of :func:`pack_table`.

    Raises:
        BrakingTableError: Length inconsistent with the header.
    """
    if len(data) < HEADER_STRUCT.size:
        raise BrakingTableError(f"packed table too short ({len(data)} bytes)")
    (n,) = HEADER_STRUCT.unpack_from(data, 0)
    want = HEADER_STRUCT.size + n * ROW_STRUCT.size
    if len(data) != want:
        raise BrakingTableError(f"packed table of {n} rows must be {want} bytes, got {len(data)}")
    return [BrakingRow(*ROW_STRUCT.unpack_from(data, HEADER_STRUCT.size + i * ROW_STRUCT.size))
            for i in range(n)]


def table_crc32(rows: Sequence[BrakingRow | Mapping[str, Any]], *,
                max_rows: int = MAX_ROWS) -> int:
    """CRC-32/ISO-HDLC (zlib) of :func:`pack_table`, as an unsigned 32-bit int."""
    return zlib.crc32(pack_table(rows, max_rows=max_rows)) & 0xFFFFFFFF


# --- the profile ------------------------------------------------------------------------------


@dataclass(frozen=True)
class SolverInfo:
    """How the optimiser went.

    Attributes:
        success: SLSQP reported convergence on the final mesh.
        message: SLSQP's message.
        iterations: SLSQP iterations (coarse + final mesh).
        n_nodes: Collocation nodes (= table rows).
        max_defect: Largest scaled collocation/boundary residual at the solution.
        solve_s: Wall-clock time of the solve, s (information only).
    """

    success: bool
    message: str
    iterations: int
    n_nodes: int
    max_defect: float
    solve_s: float

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready copy."""
        return {"success": self.success, "message": self.message, "iterations": self.iterations,
                "n_nodes": self.n_nodes, "max_defect": self.max_defect, "solve_s": self.solve_s}


@dataclass(frozen=True)
class BrakingProfile:
    """A fuel-optimal Braking profile and its uplink table.

    Attributes:
        rows: The uplink table.
        pdi: State at PDI the profile was planned from.
        vehicle: Propulsion model used.
        entry: Terminal (Approach entry) conditions targeted.
        nodes: Predicted state at every row (collocation solution).
        solver: Optimiser report.
    """

    rows: tuple[BrakingRow, ...]
    pdi: PdiState
    vehicle: Vehicle
    entry: ApproachEntry
    nodes: tuple[PredictedState, ...]
    solver: SolverInfo
    crc32: int = field(init=False)

    def __post_init__(self) -> None:
        validate_rows(self.rows, self.vehicle)
        object.__setattr__(self, "crc32", table_crc32(self.rows))

    @property
    def final(self) -> PredictedState:
        """Predicted state at the end of Braking (Approach entry)."""
        return self.nodes[-1]

    @property
    def duration_s(self) -> float:
        """Braking duration, s."""
        return self.rows[-1].t_s

    @property
    def downrange_m(self) -> float:
        """Predicted downrange covered in Braking, m."""
        return self.final.downrange_m

    @property
    def propellant_kg(self) -> float:
        """Predicted propellant used in Braking, kg."""
        return self.pdi.mass_kg - self.final.mass_kg

    def to_uplink_rows(self) -> list[dict[str, Any]]:
        """Arguments of the ``BRAKING_PROFILE_ROW`` telecommands, in order."""
        return [row.as_dict() for row in self.rows]

    def to_commit_args(self) -> dict[str, int]:
        """``{"n_rows", "crc32"}``: what a table-commit telecommand would carry so the onboard
        accepts the rows only if its own CRC-32 of them matches."""
        return {"n_rows": len(self.rows), "crc32": self.crc32}

    def pack(self) -> bytes:
        """The packed table the checksum covers (see :func:`pack_table`)."""
        return pack_table(self.rows)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready summary: table, checksum, predictions, inputs and solver report."""
        return {
            "rows": self.to_uplink_rows(),
            "n_rows": len(self.rows),
            "crc32": self.crc32,
            "crc32_hex": f"0x{self.crc32:08X}",
            "table_format": {"byte_order": "big-endian", "header": ">H n_rows",
                             "row": ">Hfff index,t_s,pitch_deg,thrust_n",
                             "crc": "CRC-32/ISO-HDLC (zlib.crc32) of header+rows",
                             "pitch_frame": "deg above the retrograde local horizontal, in the "
                                            "orbit plane",
                             "max_rows": MAX_ROWS},
            "t_pdi_ns": self.pdi.t_ns,
            "duration_s": self.duration_s,
            "downrange_m": self.downrange_m,
            "propellant_kg": self.propellant_kg,
            "pdi": self.pdi.as_dict(),
            "final": self.final.as_dict(),
            "entry": self.entry.as_dict(),
            "vehicle": {"main_thrust_n": self.vehicle.main_thrust_n,
                        "main_isp_s": self.vehicle.main_isp_s,
                        "rct_thrust_n": self.vehicle.rct_thrust_n,
                        "rct_isp_s": self.vehicle.rct_isp_s,
                        "n_inner_rct": self.vehicle.n_inner_rct,
                        "t_min_n": self.vehicle.t_min_n, "t_max_n": self.vehicle.t_max_n},
            "predicted": [{"t_s": s.t_s, "alt_m": s.alt_m, "downrange_m": s.downrange_m,
                           "v_r_mps": s.v_r_mps, "v_h_mps": s.v_h_mps,
                           "speed_mps": s.speed_mps, "mass_kg": s.mass_kg,
                           "rct_duty": self.vehicle.rct_duty(r.thrust_n)}
                          for s, r in zip(self.nodes, self.rows)],
            "solver": self.solver.as_dict(),
        }


# --- collocation ------------------------------------------------------------------------------


@contextlib.contextmanager
def _blas_single_thread() -> Iterator[None]:
    """Run the block with scipy's OpenBLAS single-threaded in this thread only.

    SLSQP's dense subproblems (a few hundred variables) are too small for BLAS threads: on a
    loaded 2-core machine the spinning worker threads made the solve ~20× slower (measured 23 s
    against 1 s). ``openblas_set_num_threads_local`` (OpenBLAS >= 0.3.27) affects the calling
    thread only and is restored on exit; without it this is a no-op.
    """
    fn = None
    try:
        libdir = os.path.join(os.path.dirname(scipy.__file__), os.pardir, "scipy.libs")
        libs = glob.glob(os.path.join(libdir, "libscipy_openblas*.so"))
        if libs:
            fn = getattr(ctypes.CDLL(libs[0]), "openblas_set_num_threads_local", None)
    except OSError:
        fn = None
    if fn is None:
        yield
        return
    fn.restype, fn.argtypes = ctypes.c_int, [ctypes.c_int]
    prev = fn(1)
    try:
        yield
    finally:
        fn(prev)


class _Problem:
    """Compressed Hermite–Simpson transcription with piecewise-linear control.

    Decision vector z (scaled): n nodes × (5 states), n nodes × (φ rad, duty), t_f / t_scale.
    States are scaled as (r − R)/10 km, θ/0.4 rad, v_r/100 m/s, v_θ/1 km/s, m/m0.
    """

    def __init__(self, n: int, x0: np.ndarray, entry: ApproachEntry, veh: Vehicle) -> None:
        self.n = n
        self.x0 = x0
        self.entry = entry
        self.mu = MU_MOON_M3_S2
        self.t_me = veh.main_thrust_n
        self.t_rb = veh.rct_block_n
        self.a_md = veh.main_mdot_kg_s
        self.b_md = veh.rct_block_mdot_kg_s
        self.sx = np.array([1e4, 0.4, 100.0, 1000.0, x0[4]])
        self.ox = np.array([R_MOON_M, 0.0, 0.0, 0.0, 0.0])
        self.t_scale = 500.0
        self.nz = n * (_NX + _NU) + 1
        self.iu = n * _NX
        tgt = [R_MOON_M + entry.alt_m, None if entry.downrange_m is None
               else entry.downrange_m / R_MOON_M, entry.v_r_mps, entry.v_h_mps]
        self.term = [(j, v) for j, v in enumerate(tgt) if v is not None]

    # z <-> physical
    def unpack(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        x = z[:self.iu].reshape(self.n, _NX) * self.sx + self.ox
        u = z[self.iu:-1].reshape(self.n, _NU)
        return x, u, float(z[-1]) * self.t_scale

    def pack(self, x: np.ndarray, u: np.ndarray, tf: float) -> np.ndarray:
        return np.concatenate([((x - self.ox) / self.sx).ravel(), u.ravel(), [tf / self.t_scale]])

    def f(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Dynamics (k, 5) at states (k, 5) and controls (k, 2)."""
        r, _, v_r, v_t, m = x.T
        ph, d = u.T
        thr = self.t_me + self.t_rb * d
        return np.stack([v_r, v_t / r, v_t * v_t / r - self.mu / (r * r) + thr / m * np.sin(ph),
                         -v_r * v_t / r - thr / m * np.cos(ph),
                         -(self.a_md + self.b_md * d)], axis=1)

    def jac_f(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """∂f/∂x (k, 5, 5) and ∂f/∂u (k, 5, 2)."""
        r, _, v_r, v_t, m = x.T
        ph, d = u.T
        k = len(r)
        thr = self.t_me + self.t_rb * d
        s, c = np.sin(ph), np.cos(ph)
        jx = np.zeros((k, _NX, _NX))
        ju = np.zeros((k, _NX, _NU))
        jx[:, 0, 2] = 1.0
        jx[:, 1, 0] = -v_t / (r * r)
        jx[:, 1, 3] = 1.0 / r
        jx[:, 2, 0] = -v_t * v_t / (r * r) + 2.0 * self.mu / r ** 3
        jx[:, 2, 3] = 2.0 * v_t / r
        jx[:, 2, 4] = -thr / (m * m) * s
        jx[:, 3, 0] = v_r * v_t / (r * r)
        jx[:, 3, 2] = -v_t / r
        jx[:, 3, 3] = -v_r / r
        jx[:, 3, 4] = thr / (m * m) * c
        ju[:, 2, 0] = thr / m * c
        ju[:, 2, 1] = self.t_rb / m * s
        ju[:, 3, 0] = thr / m * s
        ju[:, 3, 1] = -self.t_rb / m * c
        ju[:, 4, 1] = -self.b_md
        return jx, ju

    def _segments(self, z: np.ndarray) -> dict[str, Any]:
        x, u, tf = self.unpack(z)
        h = tf / (self.n - 1)
        fk = self.f(x, u)
        um = 0.5 * (u[:-1] + u[1:])
        xm = 0.5 * (x[:-1] + x[1:]) + h / 8.0 * (fk[:-1] - fk[1:])
        fm = self.f(xm, um)
        return {"x": x, "u": u, "tf": tf, "h": h, "fk": fk, "um": um, "xm": xm, "fm": fm}

    def defects(self, z: np.ndarray) -> np.ndarray:
        """Scaled Hermite–Simpson defects, ((n−1)·5,)."""
        s = self._segments(z)
        d = (s["x"][1:] - s["x"][:-1]
             - s["h"] / 6.0 * (s["fk"][:-1] + 4.0 * s["fm"] + s["fk"][1:]))
        return (d / self.sx).ravel()

    def defects_jac(self, z: np.ndarray) -> np.ndarray:
        """Jacobian of :meth:`defects` wrt z, ((n−1)·5, nz)."""
        s = self._segments(z)
        n, h = self.n, s["h"]
        jx, ju = self.jac_f(s["x"], s["u"])
        jxm, jum = self.jac_f(s["xm"], s["um"])
        eye = np.eye(_NX)
        # x_m = (x_k + x_k1)/2 + h/8 (f_k − f_k1); u_m = (u_k + u_k1)/2
        dxm_dxk = 0.5 * eye + h / 8.0 * jx[:-1]
        dxm_dxk1 = 0.5 * eye - h / 8.0 * jx[1:]
        dxm_duk = h / 8.0 * ju[:-1]
        dxm_duk1 = -h / 8.0 * ju[1:]
        dfm_dxk = jxm @ dxm_dxk
        dfm_dxk1 = jxm @ dxm_dxk1
        dfm_duk = jxm @ dxm_duk + 0.5 * jum
        dfm_duk1 = jxm @ dxm_duk1 + 0.5 * jum
        c = h / 6.0
        d_xk = -eye - c * (jx[:-1] + 4.0 * dfm_dxk)
        d_xk1 = eye - c * (jx[1:] + 4.0 * dfm_dxk1)
        d_uk = -c * (ju[:-1] + 4.0 * dfm_duk)
        d_uk1 = -c * (ju[1:] + 4.0 * dfm_duk1)
        # t_f enters through h (and x_m); dh/dz_tf = t_scale/(n−1).
        dxm_dh = (s["fk"][:-1] - s["fk"][1:]) / 8.0
        dfm_dh = np.einsum("kij,kj->ki", jxm, dxm_dh)
        d_h = -(s["fk"][:-1] + 4.0 * s["fm"] + s["fk"][1:]) / 6.0 - c * 4.0 * dfm_dh
        sxr = 1.0 / self.sx
        jac = np.zeros(((n - 1) * _NX, self.nz))
        for k in range(n - 1):
            rows = slice(_NX * k, _NX * (k + 1))
            jac[rows, _NX * k:_NX * (k + 1)] = sxr[:, None] * d_xk[k] * self.sx[None, :]
            jac[rows, _NX * (k + 1):_NX * (k + 2)] = sxr[:, None] * d_xk1[k] * self.sx[None, :]
            iu = self.iu + _NU * k
            jac[rows, iu:iu + _NU] = sxr[:, None] * d_uk[k]
            jac[rows, iu + _NU:iu + 2 * _NU] = sxr[:, None] * d_uk1[k]
            jac[rows, -1] = sxr * d_h[k] * self.t_scale / (n - 1)
        return jac

    def boundary(self, z: np.ndarray) -> np.ndarray:
        """Scaled initial-state and terminal residuals."""
        x, _, _ = self.unpack(z)
        res = list((x[0] - self.x0) / self.sx)
        res += [(x[-1, j] - v) / self.sx[j] for j, v in self.term]
        return np.array(res)

    def boundary_jac(self, z: np.ndarray) -> np.ndarray:
        jac = np.zeros((_NX + len(self.term), self.nz))
        jac[:_NX, :_NX] = np.eye(_NX)
        for i, (j, _) in enumerate(self.term):
            jac[_NX + i, _NX * (self.n - 1) + j] = 1.0
        return jac

    def bounds(self) -> list[tuple[float, float]]:
        lo = np.full(self.nz, -np.inf)
        hi = np.full(self.nz, np.inf)
        lo[0:self.iu:_NX] = 0.0                       # stay above the mean sphere
        lo[4:self.iu:_NX], hi[4:self.iu:_NX] = 0.2, 1.0
        lo[self.iu:-1:_NU], hi[self.iu:-1:_NU] = -0.5 * math.pi, 0.5 * math.pi
        lo[self.iu + 1:-1:_NU], hi[self.iu + 1:-1:_NU] = 0.0, 1.0
        lo[-1] = self.entry.t_min_s / self.t_scale
        hi[-1] = self.entry.t_max_s / self.t_scale
        return list(zip(lo, hi))

    def solve(self, z0: np.ndarray, max_iter: int, tol: float) -> Any:
        gobj = np.zeros(self.nz)
        gobj[self.iu - 1] = -1.0                        # maximise m_N / m0
        return minimize(lambda z: -z[self.iu - 1], z0, jac=lambda z: gobj, method="SLSQP",
                        bounds=self.bounds(),
                        constraints=[{"type": "eq", "fun": self.defects,
                                      "jac": self.defects_jac},
                                     {"type": "eq", "fun": self.boundary,
                                      "jac": self.boundary_jac}],
                        options={"maxiter": max_iter, "ftol": tol})

    def residual(self, z: np.ndarray) -> float:
        return float(max(np.max(np.abs(self.defects(z))), np.max(np.abs(self.boundary(z)))))


def _guess(prob: _Problem, x0: np.ndarray, entry: ApproachEntry) -> np.ndarray:
    """Constant-attitude, full-thrust warm start.

    The pitch is the one that, flown for t_guess, leaves the radial speed at the target; t_guess
    is the full-thrust burn time for the horizontal speed change. States are then those of the
    simulated trajectory, blended linearly towards the terminal targets so the guess meets both
    boundary conditions.
    """
    thr, mdot = prob.t_me + prob.t_rb, prob.a_md + prob.b_md
    isp_g0 = thr / mdot
    dv = max(x0[3] - entry.v_h_mps, 1.0) * 1.05
    t_g = x0[4] / mdot * (1.0 - math.exp(-dv / isp_g0))
    t_g = min(max(t_g, entry.t_min_s), entry.t_max_s)
    ts = np.linspace(0.0, t_g, prob.n)

    def fly(ph: float) -> np.ndarray:
        u = np.array([[ph, 1.0]])
        sol = solve_ivp(lambda t, x: prob.f(x[None, :], u)[0], (0.0, t_g), x0, t_eval=ts,
                        rtol=1e-8, atol=1e-6)
        return sol.y.T

    # secant on the pitch for the final radial speed (smooth, monotone in φ)
    p0, p1 = 0.0, math.radians(20.0)
    e0 = fly(p0)[-1, 2] - entry.v_r_mps
    e1 = fly(p1)[-1, 2] - entry.v_r_mps
    for _ in range(8):
        if e1 == e0:
            break
        p0, p1, e0 = p1, min(max(p1 - e1 * (p1 - p0) / (e1 - e0), -1.2), 1.2), e1
        e1 = fly(p1)[-1, 2] - entry.v_r_mps
        if abs(e1) < 0.5:
            break
    xs = fly(p1)
    w = np.linspace(0.0, 1.0, prob.n)[:, None]
    for j, v in prob.term:
        xs[:, j] += w[:, 0] * (v - xs[-1, j])
    u = np.column_stack([np.full(prob.n, p1), np.ones(prob.n)])
    return prob.pack(xs, u, t_g)


def _resample(prob_from: _Problem, z: np.ndarray, prob_to: _Problem) -> np.ndarray:
    x, u, tf = prob_from.unpack(z)
    s_from = np.linspace(0.0, 1.0, prob_from.n)
    s_to = np.linspace(0.0, 1.0, prob_to.n)
    xi = np.column_stack([np.interp(s_to, s_from, x[:, j]) for j in range(_NX)])
    ui = np.column_stack([np.interp(s_to, s_from, u[:, j]) for j in range(_NU)])
    return prob_to.pack(xi, ui, tf)


def plan_braking(pdi: PdiState | None = None, *, entry: ApproachEntry | None = None,
                 vehicle: Vehicle | None = None, n_nodes: int = 32, coarse_nodes: int = 16,
                 max_iter: int = 400, tol: float = 1e-10,
                 feasibility_tol: float = 1e-6) -> BrakingProfile:
    """Fuel-optimal Braking profile from PDI to the Approach entry conditions.

    Args:
        pdi: State at PDI; default the perilune of the nominal 12.6 × 100 km orbit at 450 kg.
        entry: Terminal conditions; default :class:`ApproachEntry` ().
        vehicle: Propulsion; default :class:`Vehicle` () (460 N main + 8 × 22 N inner RCTs).
        n_nodes: Collocation nodes = table rows (3..:data:`MAX_ROWS`).
        coarse_nodes: Nodes of the warm-start mesh (solved first); 0 to skip it.
        max_iter: SLSQP iteration limit per mesh.
        tol: SLSQP ``ftol`` (objective is m_f/m0).
        feasibility_tol: Largest scaled defect/boundary residual accepted.

    Returns:
        The profile (table + predictions).

    Raises:
        BrakingTableError: ``n_nodes`` above the table limit.
        BrakingError: The optimiser did not find a feasible solution (the message suggests what
            to relax).
    """
    pdi = pdi or PdiState.from_orbit()
    entry = entry or ApproachEntry()
    vehicle = vehicle or Vehicle()
    if n_nodes > MAX_ROWS:
        raise BrakingTableError(f"n_nodes = {n_nodes} would make a table of {n_nodes} rows; the "
                                f"onboard accepts at most {MAX_ROWS}: use n_nodes <= {MAX_ROWS}")
    if n_nodes < 3:
        raise BrakingError(f"n_nodes must be >= 3, got {n_nodes}")
    x0 = pdi.polar()
    if x0[3] <= entry.v_h_mps:
        raise BrakingError(f"PDI horizontal speed {x0[3]:.1f} m/s is not above the Approach entry "
                           f"speed {entry.v_h_mps:.1f} m/s; nothing to brake")
    t_start = time.perf_counter()
    iters = 0
    prob = _Problem(n_nodes, x0, entry, vehicle)
    with _blas_single_thread():
        if 3 <= coarse_nodes < n_nodes:
            coarse = _Problem(coarse_nodes, x0, entry, vehicle)
            res_c = coarse.solve(_guess(coarse, x0, entry), max_iter, tol)
            iters += int(res_c.nit)
            z0 = _resample(coarse, res_c.x, prob)
        else:
            z0 = _guess(prob, x0, entry)
        res = prob.solve(z0, max_iter, tol)
    iters += int(res.nit)
    resid = prob.residual(res.x)
    solve_s = time.perf_counter() - t_start
    if resid > feasibility_tol:
        raise BrakingError(
            f"no feasible braking profile found (largest residual {resid:.1e}, SLSQP: "
            f"{res.message}); the Approach entry may be out of reach from this PDI state: "
            "raise entry.v_h_mps, widen [t_min_s, t_max_s], free the downrange "
            "(downrange_m=None) or lower the PDI mass")
    x, u, tf = prob.unpack(res.x)
    u[:, 0] = np.clip(u[:, 0], -0.5 * math.pi, 0.5 * math.pi)
    u[:, 1] = np.clip(u[:, 1], 0.0, 1.0)
    ts = np.linspace(0.0, tf, n_nodes)
    basis = pdi.basis_I
    rows = tuple(BrakingRow(i, _f32(ts[i]), _f32(math.degrees(u[i, 0])),
                            _f32(vehicle.t_min_n + vehicle.rct_block_n * u[i, 1]))
                 for i in range(n_nodes))
    nodes = tuple(_predicted(float(ts[i]), x[i], basis) for i in range(n_nodes))
    info = SolverInfo(bool(res.success), str(res.message), iters, n_nodes, resid, solve_s)
    return BrakingProfile(rows, pdi, vehicle, entry, nodes, info)


# --- forward simulation -----------------------------------------------------------------------


@dataclass(frozen=True)
class BrakingSimulation:
    """Open-loop fly-out of a braking table.

    Attributes:
        final: State at the last row's time.
        dv_thrust_mps: Sensed (non-gravitational) Δv ∫ T/m dt, m/s.
        sol: Dense solution stitched over the rows: ``.t`` (k,) s from PDI, ``.y`` (8, k) and
            ``.sol(t)``, with y = (r_I (3) m, v_I (3) m/s, m kg, ∫T/m dt m/s), frame I.
        initial: The state flown from.
    """

    final: PredictedState
    dv_thrust_mps: float
    sol: Any
    initial: PdiState

    def state_at(self, t_s: float) -> PredictedState:
        """Interpolated state at ``t_s`` from PDI (dense output)."""
        y = self.sol.sol(t_s)
        return _from_cartesian(t_s, y, self.initial)

    def speeds_mps(self, t_s: np.ndarray) -> np.ndarray:
        """Inertial speed at times (k,), m/s."""
        y = self.sol.sol(np.asarray(t_s, float))
        return np.linalg.norm(y[3:6], axis=0)


def _from_cartesian(t_s: float, y: np.ndarray, initial: PdiState) -> PredictedState:
    r, v = np.asarray(y[0:3], float), np.asarray(y[3:6], float)
    rn = float(np.linalg.norm(r))
    r0 = np.asarray(initial.r_I_m)
    ang = math.atan2(float(np.linalg.norm(np.cross(r0, r))), float(r0 @ r))
    v_r = float(r @ v) / rn
    v_h = float(np.linalg.norm(np.cross(r, v))) / rn
    return PredictedState(t_s, rn - R_MOON_M, R_MOON_M * ang, v_r, v_h, float(y[6]),
                          tuple(r.tolist()), tuple(v.tolist()))


def thrust_dir_I(r_I_m: np.ndarray, v_I_mps: np.ndarray, pitch_rad: float) -> np.ndarray:
    """Inertial thrust unit vector for a table pitch at the current state.

    Args:
        r_I_m: (3,) position, frame I, m.
        v_I_mps: (3,) velocity, frame I, m/s.
        pitch_rad: Pitch above the retrograde local horizontal, rad.

    Returns:
        (3,) unit vector, frame I: sin φ · r̂ − cos φ · (ĥ × r̂), ĥ = unit(r × v).
    """
    e_up = r_I_m / np.linalg.norm(r_I_m)
    h = np.cross(r_I_m, v_I_mps)
    e_fwd = np.cross(h / np.linalg.norm(h), e_up)
    return math.sin(pitch_rad) * e_up - math.cos(pitch_rad) * e_fwd


def simulate(profile: BrakingProfile, initial_state: PdiState | None = None, *,
             rtol: float = 1e-10, atol: float = 1e-6) -> BrakingSimulation:
    """Fly the uplink table open loop, 3-D Cartesian, frame I, point-mass Moon.

    Independent of the planning transcription: Cartesian rather than polar equations, the
    thrust direction rebuilt from the table pitch and the current state (:func:`thrust_dir_I`),
    pitch and thrust interpolated linearly between rows as onboard, mass flow from the thrust
    split (main engine steady, the rest on the inner RCTs). Integrated by DOP853 with
    integration breaks at the rows (the control has kinks there).

    Args:
        profile: The profile whose table (``rows``, binary32 values) is flown.
        initial_state: Start state; default ``profile.pdi`` (pass a dispersed one to see the
            open-loop sensitivity).
        rtol: Integrator relative tolerance.
        atol: Integrator absolute tolerance.

    Returns:
        The simulation, ending at the last row's time.
    """
    st = initial_state or profile.pdi
    veh = profile.vehicle
    t_rows = np.array([r.t_s for r in profile.rows])
    ph_rows = np.radians([r.pitch_deg for r in profile.rows])
    thr_rows = np.array([r.thrust_n for r in profile.rows])
    mu = MU_MOON_M3_S2

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        r, v, m = y[0:3], y[3:6], y[6]
        ph = float(np.interp(t, t_rows, ph_rows))
        thr = float(np.interp(t, t_rows, thr_rows))
        rn = float(np.linalg.norm(r))
        acc_t = thr / m
        a = -mu / rn ** 3 * r + acc_t * thrust_dir_I(r, v, ph)
        return np.concatenate([v, a, [-veh.mass_flow_kg_s(thr), acc_t]])

    y = np.concatenate([st.r_I_m, st.v_I_mps, [st.mass_kg, 0.0]])
    segs = []
    for t0, t1 in zip(t_rows[:-1], t_rows[1:]):
        seg = solve_ivp(rhs, (t0, t1), y, method="DOP853", rtol=rtol, atol=atol,
                        dense_output=True)
        if not seg.success:
            raise BrakingError(f"forward simulation failed at t = {t0:.1f} s: {seg.message}")
        segs.append(seg)
        y = seg.y[:, -1]
    sol = _Stitched(segs)
    final = _from_cartesian(float(t_rows[-1]), y, st)
    return BrakingSimulation(final, float(y[7]), sol, st)


class _Stitched:
    """Dense output over consecutive solve_ivp segments, exposed like ``OdeResult``."""

    def __init__(self, segs: list[Any]) -> None:
        self.segs = segs
        self.t = np.concatenate([segs[0].t[:1]] + [s.t[1:] for s in segs])
        self.y = np.concatenate([segs[0].y[:, :1]] + [s.y[:, 1:] for s in segs], axis=1)
        self._breaks = np.array([s.t[-1] for s in segs])

    def sol(self, t: float | np.ndarray) -> np.ndarray:
        """State (8,) or (8, k) at time(s) t, s from PDI."""
        ta = np.atleast_1d(np.asarray(t, float))
        idx = np.clip(np.searchsorted(self._breaks, ta), 0, len(self.segs) - 1)
        out = np.empty((self.y.shape[0], ta.size))
        for i in np.unique(idx):
            sel = idx == i
            out[:, sel] = self.segs[i].sol(ta[sel])
        return out[:, 0] if np.ndim(t) == 0 else out
