"""Reaction control thrusters (RCT): geometry, force/torque from on-times, failure flags.

Layout (after the paper, "GNC Architecture"): 16 × 22 N bipropellant RCTs on the lower side of the
main deck, in two concentric rings. Body frame: origin at the nominal centre of mass, +Z the
longitudinal (thrust) axis, the main engine and the RCT nozzles below (-Z side), so every RCT
pushes the vehicle towards +Z.

* Outer ring, radius 0.80 m, 0.40 m below the CoM: 8 RCTs canted 10° in the plane tangent to the
  ring ("in-plane canting w.r.t. the longitudinal axis"), alternating sense, so their thrust
  lines are skew to the Z axis and give roll torque as well as pitch/yaw. Two redundant blocks of
  four for 3-axis control:
  block 1 = RCT 0-3 at azimuth 0°, 90°, 180°, 270°; block 2 = RCT 4-7 at 45°, 135°, 225°, 315°.
  Within a block the four torques sum to zero (firing all four is a pure +Z push), so every 3-axis
  torque has a non-negative on-time solution.
* Inner ring, radius 0.35 m, 0.45 m below the CoM: RCT 8-15 at azimuth 22.5° + k·45°, thrust along
  +Z to augment the main engine. Matched pairs (k, k+4) are diametrically opposite: a pair gives a
  pure +Z force and no torque about a CoM on the Z axis (the paper's "matched thruster" rule).

Azimuth is measured from +X towards +Y. Forces are on the vehicle (opposite to the exhaust).

RCT pulse model (truth; the FSW does not know it): a pulse that starts when the valve opens
delivers thrust ``F (1 − a e^{−t/τ})`` after t seconds (a = 0.6, τ = 10 ms: chamber filling and
pressure build-up, with the tail-off lumped in), while propellant flows at the steady rate
``F/(Isp g0)`` the whole time the valve is open. The pulse-mode specific impulse is therefore
``Isp · (1 − aτ(1 − e^{−T/τ})/T)`` for an on-time T: 153 s at 5 ms, 180 s at 10 ms, 215 s at
20 ms, 255 s at 50 ms, 273 s at 100 ms, → 290 s steady (gnc_reference.md §6: 200-260 s at tens
of ms). A commanded on-time shorter than the valve's minimum opening (5 ms) is executed as 5 ms,
so no pulse gives less than the minimum impulse bit
``F (T_min − aτ(1 − e^{−T_min/τ}))`` = 0.058 N s.

Main engine (:class:`MainEngine`): 460 N, Isp 315 s, on the Z axis 0.55 m below the structural
origin, thrust along +Z. The valve command acts after a latency (30 ms, rounded to the physics
step) and the thrust follows the valve through ``ω²/(s² + 2ζωs + ω²) · 1/(τs + 1)``; rise
ω = 2π·4 rad/s, ζ = 0.8, τ = 30 ms (10-90 % in 0.12 s, overshoot 0.8 %), decay ω = 2π·2.5 rad/s,
ζ = 0.9, τ = 60 ms (90-10 % in 0.23 s): assumed values of a 400-500 N apogee-engine class, the
paper's engines are characterised by test data we do not have. Propellant flow follows the
delivered thrust at constant Isp. The response is integrated exactly over each physics step
(zero-order-hold discretisation of the linear system, with the impulse integrated too).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from . import _truth_kernel as _k
from .frames import Vec3, cross

ME_THRUST_N = 460.0
"""Main engine thrust, N (paper: 460 N)."""
ME_ISP_S = 315.0
"""Main engine specific impulse, s (400-500 N MMH/NTO class, gnc_reference.md §6)."""

G0_MPS2 = 9.80665
"""Standard gravity for Isp → mass flow, m/s²."""
RCT_THRUST_N = 22.0
"""Nominal RCT thrust, N (paper: 16 × 22 N)."""
RCT_ISP_S = 290.0
"""Steady-state RCT specific impulse, s (22 N biprop class, gnc_reference.md §6)."""

OUTER_RING_RADIUS_M = 0.80
OUTER_RING_Z_M = -0.40
OUTER_CANT_DEG = 10.0
INNER_RING_RADIUS_M = 0.35
INNER_RING_Z_M = -0.45


@dataclass(frozen=True)
class ThrusterSpec:
    """One thruster.

    Attributes:
        index: 0-15, bit position in on-masks.
        name: "RCT01".."RCT16".
        position_B_m: (3,) nozzle throat position in the body structural frame, m.
        direction_B: (3,) unit vector of the force on the vehicle, body axes.
        thrust_n: Steady thrust, N.
        isp_s: Steady specific impulse, s.
        block: 1 or 2 for the outer attitude-control blocks, 0 for the inner ring.
        partner: Index of the matched (opposite) inner thruster, or -1.
        pulse_loss: Thrust deficit ``a`` at valve opening (pulse model, module docstring).
        pulse_tau_s: Thrust build-up time constant τ of a pulse, s.
        min_on_s: Shortest valve opening; shorter commands are executed this long, s.
    """

    index: int
    name: str
    position_B_m: Vec3
    direction_B: Vec3
    thrust_n: float = RCT_THRUST_N
    isp_s: float = RCT_ISP_S
    block: int = 0
    partner: int = -1
    pulse_loss: float = 0.6
    pulse_tau_s: float = 0.010
    min_on_s: float = 0.005

    @property
    def mass_flow_kg_s(self) -> float:
        """Propellant flow when on, kg/s."""
        return self.thrust_n / (self.isp_s * G0_MPS2)

    def pulse_impulse_ns(self, on_s: float) -> float:
        """Impulse of one isolated pulse of commanded on-time ``on_s`` (truth model), N s."""
        t = max(on_s, self.min_on_s) if on_s > 0.0 else 0.0
        return self.thrust_n * _pulse_g(t, self.pulse_loss, self.pulse_tau_s)

    def pulse_isp_s(self, on_s: float) -> float:
        """Effective specific impulse of one isolated pulse of on-time ``on_s``, s."""
        t = max(on_s, self.min_on_s)
        return self.pulse_impulse_ns(on_s) / (self.mass_flow_kg_s * t * G0_MPS2)


def _pulse_g(t: float, a: float, tau: float) -> float:
    """∫0^t (1 − a e^{−u/τ}) du: equivalent full-thrust time of the first t seconds of a pulse."""
    return _k.pulse_g(float(t), float(a), float(tau))


def lander_rct_layout(thrust_n: float = RCT_THRUST_N, isp_s: float = RCT_ISP_S
                      ) -> tuple[ThrusterSpec, ...]:
    """The 16-RCT layout described in the module docstring."""
    specs: list[ThrusterSpec] = []
    cant = math.radians(OUTER_CANT_DEG)
    for i in range(8):
        block = 1 if i < 4 else 2
        az = math.radians(90.0 * (i % 4) + (0.0 if block == 1 else 45.0))
        sense = 1.0 if i % 2 == 0 else -1.0
        ca, sa = math.cos(az), math.sin(az)
        pos = (OUTER_RING_RADIUS_M * ca, OUTER_RING_RADIUS_M * sa, OUTER_RING_Z_M)
        tangent = (-sa, ca, 0.0)
        d = (sense * math.sin(cant) * tangent[0], sense * math.sin(cant) * tangent[1],
             math.cos(cant))
        specs.append(ThrusterSpec(i, f"RCT{i + 1:02d}", pos, d, thrust_n, isp_s, block))
    for k in range(8):
        az = math.radians(22.5 + 45.0 * k)
        pos = (INNER_RING_RADIUS_M * math.cos(az), INNER_RING_RADIUS_M * math.sin(az),
               INNER_RING_Z_M)
        idx = 8 + k
        partner = 8 + (k + 4) % 8
        specs.append(ThrusterSpec(idx, f"RCT{idx + 1:02d}", pos, (0.0, 0.0, 1.0), thrust_n,
                                  isp_s, 0, partner))
    return tuple(specs)


class ThrusterBank:
    """Truth model of the thrusters: executes on-time schedules on the physics grid.

    A command is a schedule over one FSW cycle: for each sub-step of ``substep_ns`` (equal to the
    physics period) a list of ``(thruster index, on-time ns)``. During the physics step that
    covers a sub-step, a thruster's force is its thrust times ``on-time / sub-step``, so the
    impulse is exact and PWPFM pulses keep their timing to one physics step. Within a sub-step the
    on-time starts at the sub-step start; a thruster fully on in one sub-step and on in the next
    continues the same pulse. Each pulse follows the pulse model of the module docstring (thrust
    build-up, minimum opening), so short pulses give less impulse per kilogram.

    Failure flags (truth, invisible to the FSW): ``failed_off[i]`` never fires; ``stuck_on[i]``
    fires continuously whatever is commanded (until propellant runs out). The FSW sees their
    effect only through the firing confirmations (:meth:`confirmation_mask`).

    Args:
        specs: Thruster layout.
        cm_B_m: (3,) centre of mass, body structural frame, m.
    """

    def __init__(self, specs: Sequence[ThrusterSpec], cm_B_m: Sequence[float] = (0.0, 0.0, 0.0)
                 ) -> None:
        self.specs = tuple(specs)
        self.n = len(self.specs)
        self.failed_off = [False] * self.n
        self.stuck_on = [False] * self.n
        self.propellant_available = True
        self.pulse_model = True
        """Apply the pulse model (False: ideal rectangular pulses, as in issue 2)."""
        self._pulse_t = np.zeros(self.n)   # time since the valve opened, s (continuing pulses)
        self._pulse_full = np.zeros(self.n, dtype=np.bool_)  # previous step was fully on
        self._min_on = np.array([s.min_on_s for s in self.specs], dtype=np.float64)
        self._loss = np.array([s.pulse_loss for s in self.specs], dtype=np.float64)
        self._tau = np.array([s.pulse_tau_s for s in self.specs], dtype=np.float64)
        self.force_B: list[Vec3] = [
            (s.thrust_n * s.direction_B[0], s.thrust_n * s.direction_B[1],
             s.thrust_n * s.direction_B[2]) for s in self.specs]
        """Force of each thruster at full thrust, body axes, N."""
        self.mdot = [s.mass_flow_kg_s for s in self.specs]
        """Propellant flow of each thruster when on, kg/s."""
        self._force = np.array(self.force_B, dtype=np.float64).reshape(self.n, 3)
        self._mdot = np.array(self.mdot, dtype=np.float64)
        self._pos = np.array([s.position_B_m for s in self.specs],
                             dtype=np.float64).reshape(self.n, 3)
        self._start_ns = 0
        self._substep_ns = 1
        self.clear_command()
        self.set_cm(cm_B_m)

    def set_cm(self, cm_B_m: Sequence[float]) -> None:
        """Move the centre of mass (recomputes every thruster's torque arm)."""
        self.cm_B_m = (float(cm_B_m[0]), float(cm_B_m[1]), float(cm_B_m[2]))
        self._torque = np.empty((self.n, 3))
        _k.thruster_torques(self._pos, *self.cm_B_m, self._force, self._torque)
        self._torque_list: list[Vec3] | None = None

    @property
    def torque_B(self) -> list[Vec3]:
        """Torque of each thruster at full thrust about the current CoM, body axes, N m."""
        if self._torque_list is None:
            self._torque_list = [tuple(r) for r in self._torque.tolist()]  # type: ignore[misc]
        return self._torque_list  # type: ignore[return-value]

    def force_torque(self, fractions: Sequence[float]) -> tuple[Vec3, Vec3, float]:
        """Force, torque and mass flow for given duty fractions, ignoring failure flags.

        Args:
            fractions: (n,) fraction of full thrust per thruster, 0..1.

        Returns:
            (force_B N, torque about the CoM body axes N m, mass flow kg/s).
        """
        fx = fy = fz = tx = ty = tz = md = 0.0
        torque_B = self.torque_B
        for i, k in enumerate(fractions):
            if k:
                f, t = self.force_B[i], torque_B[i]
                fx += k * f[0]; fy += k * f[1]; fz += k * f[2]  # noqa: E702
                tx += k * t[0]; ty += k * t[1]; tz += k * t[2]  # noqa: E702
                md += k * self.mdot[i]
        return (fx, fy, fz), (tx, ty, tz), md

    def command(self, start_ns: int, substep_ns: int,
                schedule: Sequence[Sequence[tuple[int, int]]]) -> None:
        """Replace the current schedule.

        Args:
            start_ns: Simulation time of sub-step 0, ns.
            substep_ns: Sub-step length, ns (the physics period).
            schedule: Per sub-step, ``(thruster index, on-time ns)`` pairs; missing means off.
        """
        self._start_ns = int(start_ns)
        self._substep_ns = int(substep_ns)
        inv = 1.0 / self._substep_ns
        # flattened, in the order commanded (the sums keep that order)
        k = len(schedule)
        if k and all(step is schedule[0] for step in schedule):
            # a demand held over the cycle: one row repeated (the FSW's usual command)
            row = np.array([(j, on) for j, on in schedule[0] if on > 0],
                           dtype=np.int64).reshape(-1, 2)
            flat = np.tile(row, (k, 1))
            off = np.arange(k + 1, dtype=np.int64) * len(row)
            self._sched = (np.ascontiguousarray(flat[:, 0]), np.minimum(flat[:, 1] * inv, 1.0),
                           off)
        else:
            rows = [[(j, on) for j, on in step if on > 0] for step in schedule]
            self._sched = (np.array([j for r in rows for j, _ in r], dtype=np.int64),
                           np.minimum(np.array([on for r in rows for _, on in r],
                                               dtype=np.float64) * inv, 1.0),
                           np.array([0, *itertools.accumulate(len(r) for r in rows)],
                                    dtype=np.int64))

    def clear_command(self) -> None:
        """Command every thruster off."""
        self._sched = (np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(1, dtype=np.int64))

    def confirmation_mask(self) -> int:
        """Firing confirmations of the current schedule (the chamber-pressure switches).

        Bit i is set when RCT i fires during the schedule: it has commanded on-time (or is
        stuck on), is not failed off, and propellant is available. Read at the start of the
        next FSW cycle, it confirms the previous cycle's commands. No noise and no random draw:
        the switch closes within the first millisecond of a pulse (thrust starts at 40 % of
        the steady value, pulse model), well before the shortest 5 ms opening ends.

        Returns:
            16-bit mask, bit i = RCT i.
        """
        if not self.propellant_available:
            return 0
        sj, sf, _ = self._sched
        mask = 0
        for j in set(sj[sf > 0.0].tolist()):
            mask |= 1 << j
        for i in range(self.n):
            if self.stuck_on[i]:
                mask |= 1 << i
            if self.failed_off[i]:
                mask &= ~(1 << i)
        return mask

    def flags(self) -> tuple[np.ndarray, np.ndarray]:
        """(failed_off, stuck_on) as (n,) bool arrays (for the compiled step)."""
        return (np.array(self.failed_off, dtype=np.bool_), np.array(self.stuck_on, dtype=np.bool_))

    def outputs(self, t_ns: int) -> tuple[Vec3, Vec3, float, int]:
        """What the thrusters do during the physics step that starts at ``t_ns``.

        Returns:
            (force_B N, torque_B N m about the CoM, mass flow kg/s, on-mask bit i = RCT i fired).
        """
        return self.outputs_dt(t_ns, self._substep_ns)

    def outputs_dt(self, t_ns: int, dt_ns: int) -> tuple[Vec3, Vec3, float, int]:
        """:meth:`outputs` for a physics step of ``dt_ns`` (the pulse model needs its length).

        Stateful (pulse tracking): call once per physics step, in time order.
        """
        failed, stuck = self.flags()
        sj, sf, sn = self._sched
        fx, fy, fz, tx, ty, tz, md, mask = _k.rct_outputs(
            (t_ns - self._start_ns) // self._substep_ns, int(dt_ns), self.propellant_available,
            self.pulse_model, sj, sf, sn, failed, stuck, self._min_on, self._loss, self._tau,
            self._force, self._torque, self._mdot, self._pulse_t, self._pulse_full)
        return (fx, fy, fz), (tx, ty, tz), md, mask


# --- main engine -------------------------------------------------------------------------------


@dataclass(frozen=True)
class EngineTransient:
    """Thrust response to the valve: ``ω²/(s² + 2ζωs + ω²) · 1/(τs + 1)``.

    Attributes:
        omega_rad_s: Natural frequency ω of the second-order part, rad/s.
        zeta: Damping ratio ζ.
        tau_s: First-order lag τ, s.
    """

    omega_rad_s: float
    zeta: float
    tau_s: float


@dataclass(frozen=True)
class MainEngineSpec:
    """Main engine (see the module docstring for where the numbers come from).

    Attributes:
        thrust_n: Steady thrust, N. isp_s: Specific impulse, s.
        position_B_m: (3,) thrust application point (throat), structural frame, m.
        direction_B: (3,) unit force direction on the vehicle, body axes.
        latency_s: Valve command to start of the response, s (rounded to the physics step).
        rise: Response after an ON command. decay: Response after an OFF command.
    """

    thrust_n: float = ME_THRUST_N
    isp_s: float = ME_ISP_S
    position_B_m: Vec3 = (0.0, 0.0, -0.55)
    direction_B: Vec3 = (0.0, 0.0, 1.0)
    latency_s: float = 0.030
    rise: EngineTransient = EngineTransient(2.0 * math.pi * 4.0, 0.8, 0.030)
    decay: EngineTransient = EngineTransient(2.0 * math.pi * 2.5, 0.9, 0.060)

    @property
    def mass_flow_kg_s(self) -> float:
        """Propellant flow at steady thrust, kg/s."""
        return self.thrust_n / (self.isp_s * G0_MPS2)


def _zoh_matrices(tr: EngineTransient, dt_s: float) -> np.ndarray:
    """Exact one-step transition of [x1, x1', x3, q] with the valve u held over the step.

    x3 is the first-order lag (ẋ3 = (u − x3)/τ), x1 the second-order output
    (ẍ1 = ω²(x3 − x1) − 2ζω ẋ1), q = ∫ x1 dt. Returns the (4, 5) matrix [Φ | Γ].
    """
    from scipy.linalg import expm

    w, z, tau = tr.omega_rad_s, tr.zeta, tr.tau_s
    a = np.zeros((5, 5))
    a[0, 1] = 1.0
    a[1, 0], a[1, 1], a[1, 2] = -w * w, -2.0 * z * w, w * w
    a[2, 2], a[2, 4] = -1.0 / tau, 1.0 / tau
    a[3, 0] = 1.0
    return np.ascontiguousarray(expm(a * dt_s)[:4])


class MainEngine:
    """Truth main engine: valve latency, thrust build-up and tail-off, failure flags.

    Failure flags (truth, invisible to the FSW): ``failed_off`` (the valve never opens) and
    ``stuck_on`` (the valve stays open whatever is commanded, until propellant runs out).

    Args:
        spec: Engine parameters.
    """

    def __init__(self, spec: MainEngineSpec | None = None) -> None:
        self.spec = spec or MainEngineSpec()
        self.failed_off = False
        self.stuck_on = False
        self.commanded_on = False
        """Latest valve command received from the FSW."""
        self.valve_open = False
        """Valve state after the latency."""
        self._pending: list[tuple[int, bool]] = []
        self._x = np.zeros(3)
        self._zoh: dict[int, np.ndarray] = {}
        self._live = False
        self._latency_ns = int(round(self.spec.latency_s * 1e9))
        self.thrust_n = 0.0
        """Mean thrust of the latest physics step, N."""
        s = self.spec
        self.force_unit_B = (s.thrust_n * s.direction_B[0], s.thrust_n * s.direction_B[1],
                             s.thrust_n * s.direction_B[2])
        self.set_cm((0.0, 0.0, 0.0))

    def set_cm(self, cm_B_m: Sequence[float]) -> None:
        """Move the centre of mass (recomputes the torque arm)."""
        p = self.spec.position_B_m
        arm = (p[0] - cm_B_m[0], p[1] - cm_B_m[1], p[2] - cm_B_m[2])
        self.torque_unit_B = cross(arm, self.force_unit_B)
        # the compiled step's forms, (1, 3) each: thrust point m, force N, torque N m
        self.pos_arr = np.array([p], dtype=np.float64)
        self.force_arr = np.array([self.force_unit_B], dtype=np.float64)
        self.torque_arr = np.array([self.torque_unit_B], dtype=np.float64)

    def command(self, t_ns: int, on: bool) -> None:
        """Valve command issued at simulation time ``t_ns`` (takes effect after the latency)."""
        on = bool(on)
        if on != self.commanded_on:
            self.commanded_on = on
            self._pending.append((int(t_ns) + self._latency_ns, on))
            self._live = True

    @property
    def live(self) -> bool:
        """True while the engine needs stepping: commanded, burning, tailing off, or stuck on."""
        return self._live or self.stuck_on

    def step(self, t_ns: int, dt_ns: int, propellant_available: bool = True
             ) -> tuple[Vec3, Vec3, float]:
        """Advance one physics step ``[t_ns, t_ns + dt_ns)``. A valve change is applied at the
        first step starting at or after command time + latency.

        Returns:
            (mean force N body axes, mean torque about the CoM N m, mass flow kg/s).
        """
        while self._pending and self._pending[0][0] <= t_ns:
            self.valve_open = self._pending.pop(0)[1]
        u_open = (self.valve_open or self.stuck_on) and not self.failed_off
        u = 1.0 if (u_open and propellant_available) else 0.0
        frac, burning = _k.engine_response(u, self._x, self.zoh(dt_ns), dt_ns * 1e-9)
        if not burning:
            self.thrust_n = 0.0
            self._live = bool(self._pending) or self.valve_open
            return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0
        self.thrust_n = frac * self.spec.thrust_n
        f, t = self.force_unit_B, self.torque_unit_B
        return ((frac * f[0], frac * f[1], frac * f[2]), (frac * t[0], frac * t[1], frac * t[2]),
                frac * self.spec.mass_flow_kg_s)

    def zoh(self, dt_ns: int) -> np.ndarray:
        """(2, 4, 5) exact transitions over a step of ``dt_ns``: [decay, rise] (cached)."""
        mats = self._zoh.get(dt_ns)
        if mats is None:
            mats = self._zoh[dt_ns] = np.stack((_zoh_matrices(self.spec.decay, dt_ns * 1e-9),
                                                _zoh_matrices(self.spec.rise, dt_ns * 1e-9)))
        return mats
