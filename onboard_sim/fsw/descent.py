"""Descent GNC: pre-descent state, navigation aiding, phase logic, guidance and thrust management.

Paper ("Descent GNC", "Braking, Approach and Turn phases", "Terminal Descent phase"):

* ``PRE_DESCENT``: from the first pre-descent step to ignition; after DESCENT_ENTER the vehicle
  holds the burn-start attitude (thrust axis along row 0 of the profile at the predicted PDI
  state) until the profile's PDI time.
* ``BRAKING``: open-loop tracking of the uplinked pitch/thrust table against time from PDI;
  pitch is taken in the local horizontal frame of the *navigated* state, so attitude is closed
  loop. Main engine steady on; thrust above 460 N from the RCTs (:class:`ThrustManager`).
* ``APPROACH``: D'Souza guidance (:class:`onboard_sim.fsw.guidance.DSouzaGuidance`) in the
  landing-site ENU frame (Moon-fixed, rotating: gravity passed with the Coriolis and centrifugal
  terms), target 150 m above the site at rest; thrust = mass estimate × acceleration command,
  clipped to the thrust range (the vertical demand first when saturated); Turn gate on speed or
  t_go near 150 m (``TurnGate``).
* ``TURN``: an East-North-Up frame is defined once at the sub-vehicle point; main engine off, the
  RCTs carry the vehicle; +Z_B is pitched to the local vertical. Ends when the attitude is
  within ``turn_done_deg``.
* ``TERMINAL``: constant attitude and sink rate until the four SLRFs give valid ranges; then a
  TRN frame (plane fitted to the four ground points) and a Kalman filter on altitude and sink
  rate (IMU vertical acceleration as input, SLRF plane height as measurement); the lateral
  velocity from the descent cameras (``SensorFrame.lds``, an
  :class:`onboard_sim.vehicle.LdsReading` of the measurement model, or, with the rendered
  cameras, ``SensorFrame.lds_frames`` processed by the PCOC task
  :class:`onboard_sim.fsw.vision.VisionPipeline` into the same fields) is
  nulled by tilting the thrust; then, if propellant allows, a divert of up to ``divert_max_m``
  to the camera's safe spot; position hold above it.
* ``VERTICAL``: from ``vertical_start_m``: vertical descent with the main engine pulsed (one
  FSW cycle per pulse, sigma-delta on the thrust the RCTs cannot give) and the RCTs modulated
  for the sink rate; rotation about Z to the landing azimuth (+X_B, the solar panel, towards
  the Sun's azimuth); main engine cut-off at ``me_cutoff_m``; below it the RCTs alone (all on
  when the weight exceeds their thrust, as in the paper). With a declared RCT failure that
  removes thrust the cut-off is at ``me_cutoff_degraded_m``: the RCTs left fall further short
  of the weight and would sink the vehicle to the touchdown bound over the nominal drop.
* ``FREE_FALL``: all thrusters off from ``rct_cutoff_m``.
* ``LANDED``: touchdown detected from the persistence of the IMU's specific force (free fall
  reads ≈ 0, standing on the surface ≈ 1.62 m/s²) together with steady SLRF ranges, or, before
  the cut-offs, with the SLRF clearance at zero and no sink; event TOUCHDOWN, mode LANDED,
  thrusters off.

Altitudes in the terminal phases (``tdd_alt_m``) are the clearance of the footpads above the
SLRF ground plane: the SLRFs sit 0.70 m above the pad plane (:mod:`onboard_sim.rangefinders`,
:mod:`onboard_sim.contact`). The paper's cut-offs "approx. 2 m" and "approx. 1 m" read as sensor
heights are 1.3 m and 0.3 m of pad clearance; a 0.3 m free fall alone ends at 0.99 m/s, at the
paper's 1 m/s bound, so the RCT cut-off here is at 0.15 m of pad clearance (0.85 m sensor
height): from a 0.3 m/s sink that gives 0.76 m/s.

Thrust (:class:`ThrustManager`): total thrust T along +Z_B from the main engine (460 N) plus
RCTs, in order of preference: the inner ring (8 × 22 N along +Z, matched pairs, duty-cycled in
whole physics sub-steps with sigma-delta carry so consecutive cycles join into long pulses),
then the active outer block off-modulated (it still makes every attitude torque by switching
off), then the passive outer block held on (its four canted thrusters give a pure +Z push). The
range is 460..≈808 N with the main engine on, 0..≈344 N without it. The braking table's thrust
is this total (``groundops.braking`` plans with 460..636 N by default: the onboard accepts
anything inside its own range).

Mass (paper: "Estimates of the vehicle mass and CG are computed using IMU measurements and known
propulsion system performance parameters"): while the main engine is steadily on, the
accelerometer's specific force along +Z_B and the nominal thrust of the cycle's commands give
m = F/a, low-pass filtered; between such intervals the book-kept propellant use is subtracted.
CoM and inertia come from the tank model at the estimated propellant
(:func:`onboard_sim.mass_properties.mass_properties`) and update the controller.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import NamedTuple

import numpy as np

from ..actuators import ThrusterSpec
from ..environment import R_MOON_M
from ..errors import EXECUTION_ERROR, FSW_PRECONDITION_NOT_MET, CommandRejected
from ..frames import (
    Quat,
    Vec3,
    cross,
    dcm_to_q,
    norm,
    q_conj,
    q_from_rotvec,
    q_mul,
    q_to_rotvec,
    rotate,
    unit,
)
from ..mass_properties import (
    DRY_CM_B_M,
    DRY_INERTIA_B_KGM2,
    TankConfig,
    default_tanks,
    mass_properties,
    split_propellant,
)
from .dv_sequencer import Reference, SlewPlan
from .guidance import DSouzaConfig, DSouzaGuidance, TurnGate
from .navigation import (
    AccelBiasCalibrator,
    AidingConfig,
    AltitudeAiding,
    InertialNavigator,
    MoonModel,
    enu_basis_M,
    site_vector_M,
)
from .vision import FrameGeometry, VisionConfig, VisionPipeline
from .predescent import (
    ARM_REQUIRED,
    BrakingTable,
    LlrfConfig,
    LlrfManager,
    PredescentStep,
    braking_thrust_dir_I,
)

G_MOON_MPS2 = 1.62
"""Nominal lunar surface gravity used by the terminal sink-rate loop's feed-forward, m/s²."""


_AIR_HISTORY = 64
"""Cycles of airborne-state samples kept for the touchdown report."""
_AIR_HISTORY_MARGIN = 30
"""Cycles searched for contact before the touchdown detection run."""


class _AirSample(NamedTuple):
    """One cycle's state for the touchdown report."""

    t_ns: int
    vv: float
    """Sink speed (KF), m/s, positive downwards."""
    vl: float
    """Lateral speed, m/s."""
    rate_dps: float
    """Estimated body-rate magnitude, deg/s."""
    f: float
    """Sensed specific force magnitude, m/s²."""
    free_fall: bool
    """All thrusters were off (FREE_FALL phase)."""


class DescentPhase(str, Enum):
    """Descent phase; the value is the telemetry name (``descent_phase``)."""

    NONE = "NONE"
    PRE_DESCENT = "PRE_DESCENT"
    BRAKING = "BRAKING"
    APPROACH = "APPROACH"
    TURN = "TURN"
    TERMINAL = "TERMINAL"
    VERTICAL = "VERTICAL"
    FREE_FALL = "FREE_FALL"
    LANDED = "LANDED"


@dataclass(frozen=True)
class LandingTarget:
    """Landing target, Moon-fixed principal-axis frame.

    Attributes:
        lat_deg: Latitude, deg.
        lon_deg: East longitude, deg.
        elevation_m: Surface height above the 1737.4 km sphere, m.
    """

    lat_deg: float
    lon_deg: float
    elevation_m: float

    @functools.cached_property
    def r_M(self) -> Vec3:
        """Target surface point, frame M, m (computed once: the fields are frozen)."""
        return site_vector_M(self.lat_deg, self.lon_deg, self.elevation_m)

    @functools.cached_property
    def enu_M(self) -> tuple[Vec3, Vec3, Vec3]:
        """East, North, Up unit vectors at the target, frame M (:func:`enu_basis_M`)."""
        return enu_basis_M(self.r_M)


@dataclass
class MassModel:
    """What the FSW knows of the mass properties (for the CoM and inertia estimates).

    Attributes:
        dry_mass_kg: Dry mass, kg.
        dry_cm_B_m: (3,) dry CoM, structural frame, m.
        dry_inertia_B_kgm2: Dry inertia about the dry CoM, kg m².
        tanks: Tank layout.
    """

    dry_mass_kg: float = 210.0
    dry_cm_B_m: Vec3 = DRY_CM_B_M
    dry_inertia_B_kgm2: tuple[Vec3, Vec3, Vec3] = DRY_INERTIA_B_KGM2
    tanks: tuple[TankConfig, ...] = field(default_factory=default_tanks)


@dataclass
class DescentConfig:
    """Tunables of the descent GNC.

    Attributes:
        nav_gravity_degree: Onboard gravity for inertial navigation: 2 (point mass + J2) or
            3..20 (GRGM1200A to that degree, held at 1 Hz). See :class:`MoonModel`.
        aiding: LLRF altitude aiding.
        llrf: LLRF management.
        me_thrust_n: Nominal main-engine thrust, N.
        offmod_duty: Mean duty of an off-modulated outer block (what it gives for thrust).
        dsouza: Approach guidance (its thrust limits are set from the thrust range); the Turn
            gate fires at t_go 3 s, before the law's singular end (at 1 s the command tilts
            the vehicle ~35° to kill the last metres per second).
        approach_thrust_margin_n: Kept below the largest thrust for attitude control, N.
        orient_rate_dps, orient_accel_dps2: Slew to the burn-start attitude.
        orient_tol_deg: Burn-start attitude reached within this, deg.
        turn_rate_dps, turn_accel_dps2: Pitch manoeuvre of the Turn (planned slew).
        turn_done_deg: Turn complete when the attitude error is below this, deg.
        turn_done_rate_dps: ... and the rate below this, deg/s.
        terminal_sink_mps: Constant sink rate until SLRF acquisition, m/s.
        slrf_acquire_cycles: Cycles with four valid SLRFs that make the acquisition.
        slrf_degraded_cycles: ... or with at least three (one SLRF failed), cycles.
        sink_tau_s: After acquisition the sink-rate reference is clearance / τ ...
        sink_max_mps, sink_min_mps: ... limited to these, m/s.
        vertical_start_m: Pad clearance where the vertical descent starts, m (paper: 10 m).
        vertical_sink_mps: (at vertical start, at the main-engine cut-off) sink reference,
            m/s, linear in clearance.
        vertical_sink_degraded_mps: ... with a declared RCT failure that removes thrust, m/s
            ((1.5, 0.25): the vertical descent takes ≈ 14 s instead of ≈ 20-26 s; it burns
            ≈ 0.13 kg/s: with the nominal sink, 4 of 100 Monte Carlo runs with an outer block
            out ran dry in it; with this one, 1 of 1000, docs/montecarlo.md; the end speed at
            the cut-off is the nominal one).
        me_cutoff_m: Main-engine cut-off clearance, m.
        me_cutoff_degraded_m: ... with a declared RCT failure that removes thrust, m (0.6 m:
            the engine throat ≈ 1.35 m and its exit ≈ 1.1 m above the ground, above the
            paper's ≈ 0.5 m erosion limit though below its conservative 2 m; an outer block
            out leaves the RCTs ≈ 110 N short of a ≈ 225 kg vehicle's weight, ≈ 0.5 m/s², which
            over the nominal 1.15 m drop to the RCT cut-off ended at 1.0-1.1 m/s).
        rct_cutoff_m: RCT cut-off clearance, m (free fall below).
        sink_gain: Sink-rate loop gain, 1/s.
        lat_vel_gain: Lateral velocity loop gain, 1/s (0.4, was 0.6: the attitude reverses a
            7° tilt at ~1.5 deg/s, in ~9 s; with 0.6 a divert still moving when the hover
            above the vertical-descent start began could limit-cycle there, ±5 m, until the
            propellant ran out — seen on the issue-7 terrain).
        lat_pos_gain: Lateral position loop gain, 1/s (0.15, was 0.25, same reason).
        lat_speed_max_mps: Largest lateral speed commanded in a divert, m/s.
        tilt_max_deg: Largest tilt of the thrust from the vertical in Terminal, deg.
        latkill_done_mps: Lateral velocity kill done below this speed ...
        latkill_hold_s: ... held this long, s.
        divert_max_m: Largest divert, m (paper: 20 m).
        divert_decide_m: Without a safe spot from the cameras by this clearance, land where
            the lateral velocity kill left the vehicle, m.
        divert_arrive_m: A divert is complete within this of the spot (and still), m; until
            then the vehicle hovers 2 m above the vertical-descent start. 1.0 m: inside the
            SSI's 1.5 m margin, and the vertical segment keeps flying to the spot (2.0 m let
            touchdowns land 1.5-2.4 m off the spot). 0.5 m was too tight: a navigation
            velocity bias b against the camera-tracked spot leaves the position loop
            b / ``lat_pos_gain`` short (0.4-0.7 m for b ≈ 0.05-0.1 m/s), and such a hover
            never arrived (Monte Carlo seed 2026, runs 1318 and 1350: out of propellant).
        divert_hold_max_s: Longest such hover, s, and the hover a divert decision budgets
            for; it also ends when the propellant left would not bring the vehicle down with
            half the reserve (DIVERT event, HOLD_TIMEOUT / HOLD_PROPELLANT). 10 s (was 40 s):
            the hover burns ≈ 0.13 kg/s, and 40 s of it is most of a nominal landing margin.
        vertical_lat_speed_max_mps: Lateral speed limit of the aim-point hold in the vertical
            segment, m/s.
        divert_reserve_kg: Propellant kept after a divert, kg.
        lds_gate_mps: A camera velocity solution further than this from the navigation's is
            refused, m/s ...
        lds_gate_after: ... once this many have been taken ...
        lds_gate_run: ... unless this many in a row were refused (the navigation is wrong).
        terminal_flow_kg_s: Propellant flow assumed for a divert's cost (hover), kg/s.
        sensor_height_m: SLRF height above the pad plane, m.
        slrf_positions_B_m, slrf_boresights_B: SLRF mounting (FSW knowledge).
        footpad_z_B_m: Pad plane, body z, m.
        llrf_positions_B_m, llrf_boresights_B: LLRF mounting (FSW knowledge).
        kf_accel_psd: Terminal KF process noise, (m/s²)²/Hz.
        kf_sigma_m: Terminal KF measurement noise (plane height), m.
        trn_normal_tau_s: Time constant of the TRN normal's low-pass of the SLRF plane, s.
        trn_fit_gate_deg: An SLRF plane tilted more than this from the filtered normal is
            ignored (a beam on a rock), deg.
        trn_tilt_max_deg: Largest tilt of the TRN normal from the Turn frame's up, deg.
        pcoc_tilt_max_deg: Largest tilt of the ground plane handed to the PCOC, deg (its
            image spans tens of metres; the SLRF plane 1.4 m).
        td_accel_mps2: Touchdown: specific force above this ...
        td_persist_cycles: ... for this many cycles, with SLRF clearance below
            ``td_clearance_m``.
        td_clearance_m: See above, m.
        td_rate_jump_dps: A body-rate change between two FSW cycles above this marks contact
            in the touchdown report (the RCTs change the rate by < 0.6 deg/s per cycle), deg/s.
        td_accel_jump_mps2: So does a specific-force change above this (the main engine's
            pulses change it by ≈ 2 m/s²), m/s².
        mass_tau_s: Time constant of the accelerometer mass estimate, s.
        mass_update_s: CoM/inertia update interval, s.
        mass_model: The FSW's mass-properties model.
        vision: The PCOC image processing (used when the sensor frames carry camera frames).
    """

    nav_gravity_degree: int = 20
    aiding: AidingConfig = field(default_factory=AidingConfig)
    llrf: LlrfConfig = field(default_factory=LlrfConfig)
    me_thrust_n: float = 460.0
    offmod_duty: float = 0.94
    dsouza: DSouzaConfig = field(default_factory=lambda: DSouzaConfig(
        turn=TurnGate(speed_mps=2.0, t_go_s=3.0, altitude_max_m=250.0, altitude_floor_m=100.0)))
    approach_thrust_margin_n: float = 10.0
    orient_rate_dps: float = 0.8
    orient_accel_dps2: float = 0.05
    orient_tol_deg: float = 1.0
    turn_rate_dps: float = 6.0
    turn_accel_dps2: float = 3.0
    turn_done_deg: float = 3.0
    turn_done_rate_dps: float = 1.0
    terminal_sink_mps: float = 2.5
    slrf_acquire_cycles: int = 5
    slrf_degraded_cycles: int = 20
    sink_tau_s: float = 12.0
    sink_max_mps: float = 3.0
    sink_min_mps: float = 0.8
    vertical_start_m: float = 10.0
    vertical_sink_mps: tuple[float, float] = (0.8, 0.25)
    vertical_sink_degraded_mps: tuple[float, float] = (1.5, 0.25)
    me_cutoff_m: float = 1.3
    me_cutoff_degraded_m: float = 0.6
    rct_cutoff_m: float = 0.15
    sink_gain: float = 1.2
    lat_vel_gain: float = 0.4
    lat_pos_gain: float = 0.15
    lat_speed_max_mps: float = 1.0
    tilt_max_deg: float = 10.0
    latkill_done_mps: float = 0.1
    latkill_hold_s: float = 2.0
    divert_max_m: float = 20.0
    divert_decide_m: float = 40.0
    divert_arrive_m: float = 1.0
    divert_hold_max_s: float = 10.0
    vertical_lat_speed_max_mps: float = 0.2
    divert_reserve_kg: float = 3.0
    lds_gate_mps: float = 0.25
    lds_gate_after: int = 10
    lds_gate_run: int = 5
    terminal_flow_kg_s: float = 0.13
    sensor_height_m: float = 0.70
    slrf_positions_B_m: tuple[Vec3, ...] = (
        (0.70, 0.70, -0.60), (-0.70, 0.70, -0.60), (-0.70, -0.70, -0.60), (0.70, -0.70, -0.60))
    slrf_boresights_B: tuple[Vec3, ...] = ((0.0, 0.0, -1.0),) * 4
    footpad_z_B_m: float = -1.30
    llrf_positions_B_m: tuple[Vec3, Vec3] = ((0.25, 0.70, -0.55), (-0.25, 0.70, -0.55))
    llrf_boresights_B: tuple[Vec3, Vec3] = ((0.0, 0.5, -math.sqrt(3.0) / 2.0),
                                            (0.0, 0.5, -math.sqrt(3.0) / 2.0))
    kf_accel_psd: float = 0.05
    kf_sigma_m: float = 0.3
    trn_normal_tau_s: float = 3.0
    trn_fit_gate_deg: float = 15.0
    trn_tilt_max_deg: float = 15.0
    pcoc_tilt_max_deg: float = 3.0
    td_accel_mps2: float = 0.8
    td_persist_cycles: int = 3
    td_clearance_m: float = 0.3
    td_rate_jump_dps: float = 2.0
    td_accel_jump_mps2: float = 5.0
    mass_tau_s: float = 20.0
    mass_update_s: float = 5.0
    mass_model: MassModel = field(default_factory=MassModel)
    vision: VisionConfig = field(default_factory=VisionConfig)


@dataclass(frozen=True)
class DescentOutput:
    """What the descent GNC asks of attitude control and propulsion this cycle.

    Attributes:
        ref: Attitude reference (``thrust`` True while thrusting, ``integrate`` the integral).
        thrust_n: Total thrust demand along +Z_B, N.
        me_on: Main-engine valve command.
        off_mod: Off-modulate the active outer block.
        always_on: Thrusters held on the whole cycle (the passive block, full inner pairs).
        pulses: ``(thruster, first sub-step, sub-steps)`` partial inner-ring pulses.
        all_off: Nothing fires (free fall, landed).
    """

    ref: Reference
    thrust_n: float = 0.0
    me_on: bool = False
    off_mod: bool = False
    always_on: tuple[int, ...] = ()
    pulses: tuple[tuple[int, int, int], ...] = ()
    all_off: bool = False


class ThrustManager:
    """Total thrust → main engine, outer-block mode and inner-ring pulses (module docstring).

    Args:
        specs: RCT layout as the FSW knows it.
        me_thrust_n: Main-engine thrust, N.
        offmod_duty: Mean duty of an off-modulated block.
        n_sub: Sub-steps per FSW cycle.
    """

    def __init__(self, specs: Sequence[ThrusterSpec], me_thrust_n: float, offmod_duty: float,
                 n_sub: int) -> None:
        self.specs = tuple(specs)
        self.me_thrust_n = me_thrust_n
        self.offmod_duty = offmod_duty
        self.n_sub = int(n_sub)
        self._frac_acc = 0.0
        self._me_acc = 0.0
        self._parity = 0
        # Axial (+Z) thrust per thruster, N (the specs are frozen: computed once).
        self._axial_n = tuple(s.thrust_n * s.direction_B[2] for s in self.specs)

    def _axial(self, j: int) -> float:
        return self._axial_n[j]

    def capacities(self, inner: Sequence[int], active: Sequence[int], passive: Sequence[int]
                   ) -> tuple[float, float, float]:
        """(inner ring, active block off-modulated, passive block) axial thrust, N."""
        return (sum(self._axial(j) for j in inner),
                self.offmod_duty * sum(self._axial(j) for j in active),
                sum(self._axial(j) for j in passive))

    def rct_range_n(self, inner: Sequence[int], active: Sequence[int],
                    passive: Sequence[int]) -> float:
        """Largest axial RCT thrust, N."""
        return sum(self.capacities(inner, active, passive))

    def allocate(self, rct_n: float, inner_pairs: Sequence[tuple[int, int]],
                 active: Sequence[int], passive: Sequence[int]
                 ) -> tuple[bool, tuple[int, ...], tuple[tuple[int, int, int], ...]]:
        """RCT axial thrust demand → (off-modulate, thrusters on all cycle, partial pulses).

        Args:
            rct_n: Axial thrust wanted from the RCTs, N (≥ 0; clipped to the capacity).
            inner_pairs: Usable matched inner pairs.
            active: Active outer block.
            passive: Passive outer block (empty when it has a declared failure).
        """
        pair_n = [self._axial(a) + self._axial(b) for a, b in inner_pairs]
        inner_n = sum(pair_n)
        _, a_n, p_n = self.capacities((), active, passive)
        off_mod = False
        held: list[int] = []
        rest = max(0.0, rct_n)
        if rest > inner_n + 1e-9:
            off_mod = True
            rest -= a_n
            if rest > inner_n + 1e-9 and passive:
                held.extend(passive)
                rest -= p_n
        rest = min(max(rest, 0.0), inner_n)
        pulses: list[tuple[int, int, int]] = []
        for (a, b), pn in zip(inner_pairs, pair_n):
            if rest >= pn - 1e-9:
                held.extend((a, b))
                rest -= pn
                continue
            if rest > 0.0:
                # Sigma-delta in whole sub-steps; the block sits at the cycle's end on odd
                # cycles and at the start on even ones, so two cycles make one long pulse.
                self._frac_acc += rest / pn * self.n_sub
                k = int(self._frac_acc)
                self._frac_acc -= k
                if k >= self.n_sub:
                    held.extend((a, b))
                elif k > 0:
                    first = self.n_sub - k if self._parity else 0
                    pulses.extend(((a, first, k), (b, first, k)))
                self._parity ^= 1
            break
        return off_mod, tuple(held), tuple(pulses)

    def me_pulse(self, excess_n: float) -> bool:
        """Main-engine pulse decision for one cycle (sigma-delta on the thrust the RCTs cannot
        give)."""
        self._me_acc += max(0.0, excess_n) / self.me_thrust_n
        if self._me_acc >= 0.5:
            self._me_acc -= 1.0
            return True
        return False

    def reset_pulses(self) -> None:
        """Forget the sigma-delta carries (phase change)."""
        self._frac_acc = 0.0
        self._me_acc = 0.0


class TerminalFilter:
    """Kalman filter on pad clearance h (m) and vertical speed v (m/s, up positive).

    Prediction with the IMU's vertical specific force minus gravity; measurement the clearance
    from the SLRF ground plane.

    Args:
        accel_psd: Process noise, (m/s²)²/Hz.
        sigma_m: Measurement noise, m.
    """

    def __init__(self, accel_psd: float, sigma_m: float) -> None:
        self.q = accel_psd
        self.r = sigma_m * sigma_m
        self.h = math.nan
        self.v = math.nan
        self.p = [[1e4, 0.0], [0.0, 25.0]]
        self.initialised = False

    def init(self, h: float, v: float, sigma_h: float, sigma_v: float) -> None:
        """Start from a prior."""
        self.h, self.v = h, v
        self.p = [[sigma_h ** 2, 0.0], [0.0, sigma_v ** 2]]
        self.initialised = True

    def predict(self, dt: float, a_up: float) -> None:
        """Propagate over ``dt`` with vertical acceleration ``a_up`` (m/s²)."""
        self.h += self.v * dt + 0.5 * a_up * dt * dt
        self.v += a_up * dt
        p, q = self.p, self.q
        p00 = p[0][0] + dt * (p[0][1] + p[1][0]) + dt * dt * p[1][1] + q * dt ** 3 / 3.0
        p01 = p[0][1] + dt * p[1][1] + q * dt * dt / 2.0
        p11 = p[1][1] + q * dt
        self.p = [[p00, p01], [p01, p11]]

    def update(self, h_meas: float) -> None:
        """Fuse one clearance measurement, m."""
        p = self.p
        s = p[0][0] + self.r
        k0, k1 = p[0][0] / s, p[1][0] / s
        nu = h_meas - self.h
        self.h += k0 * nu
        self.v += k1 * nu
        self.p = [[(1.0 - k0) * p[0][0], (1.0 - k0) * p[0][1]],
                  [p[1][0] - k1 * p[0][0], p[1][1] - k1 * p[0][1]]]


def thrust_attitude(z_I: Sequence[float], x_hint_I: Sequence[float]) -> Quat:
    """Attitude with +Z_B along ``z_I`` and +X_B as close to ``x_hint_I`` as allowed."""
    z = unit(z_I)
    d = x_hint_I[0] * z[0] + x_hint_I[1] * z[1] + x_hint_I[2] * z[2]
    x = (x_hint_I[0] - d * z[0], x_hint_I[1] - d * z[1], x_hint_I[2] - d * z[2])
    if norm(x) < 1e-6:
        alt = (1.0, 0.0, 0.0) if abs(z[0]) < 0.9 else (0.0, 1.0, 0.0)
        d = alt[0] * z[0] + alt[1] * z[1] + alt[2] * z[2]
        x = (alt[0] - d * z[0], alt[1] - d * z[1], alt[2] - d * z[2])
    x = unit(x)
    y = cross(z, x)
    return dcm_to_q(((x[0], y[0], z[0]), (x[1], y[1], z[1]), (x[2], y[2], z[2])))


def _plane_fit(points: Sequence[Vec3]) -> tuple[float, float, float] | None:
    """Least-squares plane z = a + b x + c y through ≥ 3 points, or None if degenerate."""
    n = len(points)
    if n < 3:
        return None
    sx = sum(p[0] for p in points) / n
    sy = sum(p[1] for p in points) / n
    sz = sum(p[2] for p in points) / n
    sxx = sum((p[0] - sx) ** 2 for p in points)
    syy = sum((p[1] - sy) ** 2 for p in points)
    sxy = sum((p[0] - sx) * (p[1] - sy) for p in points)
    sxz = sum((p[0] - sx) * (p[2] - sz) for p in points)
    syz = sum((p[1] - sy) * (p[2] - sz) for p in points)
    det = sxx * syy - sxy * sxy
    if abs(det) < 1e-9:
        return None
    b = (sxz * syy - syz * sxy) / det
    c = (syz * sxx - sxz * sxy) / det
    return sz - b * sx - c * sy, b, c


def _tilt_clamp(n: Vec3, max_deg: float) -> Vec3:
    """Unit vector ``n`` with its tilt from (0, 0, 1) limited to ``max_deg``."""
    h = math.hypot(n[0], n[1])
    lim = math.tan(math.radians(max_deg)) * n[2] if n[2] > 0.0 else 0.0
    if h <= lim:
        return n
    if max_deg <= 0.0 or h < 1e-12:
        return (0.0, 0.0, 1.0)
    s, c = math.sin(math.radians(max_deg)), math.cos(math.radians(max_deg))
    return (n[0] / h * s, n[1] / h * s, c)


class DescentGnc:
    """Everything of the descent segment the flight software does (module docstring).

    Args:
        config: Tunables.
        thrusters: RCT layout as the FSW knows it.
        period_ns: FSW cycle, ns.
        n_sub: PWPFM sub-steps per cycle.
        epoch_ns: Unix-epoch ns of simulation time 0 (onboard time reference).
    """

    def __init__(self, config: DescentConfig, thrusters: Sequence[ThrusterSpec],
                 period_ns: int, n_sub: int, epoch_ns: int) -> None:
        self.config = config
        self.specs = tuple(thrusters)
        self.period_ns = int(period_ns)
        self.dt = self.period_ns * 1e-9
        self.n_sub = int(n_sub)
        self.epoch_ns = int(epoch_ns)
        self.events: list[tuple[str, dict]] = []
        self.steps = 0
        self.phase = DescentPhase.NONE
        self.thrust = ThrustManager(self.specs, config.me_thrust_n, config.offmod_duty, n_sub)
        blk = {b: tuple(s.index for s in self.specs if s.block == b) for b in (1, 2)}
        inner = tuple(s.index for s in self.specs if s.block == 0)
        a_n, o_n, p_n = self.thrust.capacities(inner, blk[1], blk[2])
        self.thrust_range_n = (config.me_thrust_n, config.me_thrust_n + a_n + o_n + p_n)
        """(min, max) total thrust with the main engine on, N (nominal layout)."""
        self._rct_nominal_n = a_n + o_n + p_n
        self.table = BrakingTable(self.thrust_range_n)
        self.llrf = LlrfManager(config.llrf)
        self.target: LandingTarget | None = None
        self.terrain = None
        """Onboard terrain model (an ``onboard_sim.terrain.Terrain``), or None."""
        self.terrain_id: int | None = None
        # navigation
        self.moon: MoonModel | None = None
        self.nav: InertialNavigator | None = None
        self._pending_od: tuple[Vec3, Vec3, float] | None = None
        self.calib = AccelBiasCalibrator()
        self.aiding = AltitudeAiding(config.aiding)
        self._quiet_prev = False
        # pre-descent attitude
        self._slew: SlewPlan | None = None
        self._hold_q: Quat | None = None
        self.armed = False
        self.entered = False
        # guidance state
        dz = config.dsouza
        self.guidance = DSouzaGuidance(DSouzaConfig(
            gamma=dz.gamma, r_f=dz.r_f, v_f=dz.v_f,
            thrust_min_n=self.thrust_range_n[0],
            thrust_max_n=self.thrust_range_n[1] - config.approach_thrust_margin_n,
            t_go_freeze_s=dz.t_go_freeze_s, t_go_hold_s=dz.t_go_hold_s,
            branch_jump_rel=dz.branch_jump_rel, cycle_s=self.dt, turn=dz.turn))
        self.t_go_s = math.nan
        self.thrust_cmd_n = 0.0
        self.ignition_ns: int | None = None
        self.phase_t0_ns = 0
        self.phase_times_s: dict[str, float] = {}
        """Onboard time (s since scenario start) each phase began."""
        self._q_ref_prev: Quat | None = None
        self._x_hint: Vec3 | None = None
        self._turn_slew: SlewPlan | None = None
        # terminal
        self.enu_T: tuple[Vec3, Vec3, Vec3] | None = None
        self.site_T: tuple[float, float] | None = None
        """Landing target in the Turn frame (east, north), m (navigation's knowledge)."""
        self.origin_T_M: Vec3 | None = None
        self.kf = TerminalFilter(config.kf_accel_psd, config.kf_sigma_m)
        self.slrf_valid_count = 0
        self._slrf_run = 0
        self._slrf_run3 = 0
        self.slrf_acquired = False
        self.trn_normal_T: Vec3 | None = None
        self._lds_stamp: int | None = None
        self.lds_valid = False
        self.vision = VisionPipeline(config.vision)
        """PCOC image processing (runs only on camera frames, ``lds_source`` "cameras")."""
        self._lds_last: object | None = None
        self._lds_source = "NONE"
        self.spot_T: tuple[float, float] | None = None
        self._spot_n = 0
        self.divert_target_T: tuple[float, float] | None = None
        self.diverting = False
        self.divert_done = False
        self._hold_since_ns: int | None = None
        self._lds_taken = 0
        self._lds_gated_run = 0
        self.lds_gated = 0
        """Camera velocity solutions refused by the IMU gate (count)."""
        self.divert_decided = False
        self.divert_info: dict | None = None
        """Divert decision {divert_m, reason} (event DIVERT; not in the dictionary yet)."""
        self._latkill_ok_ns = 0
        self.latkill_done = False
        self._td_run = 0
        self.touchdown: dict | None = None
        self._last_air: tuple[float, float, float] = (math.nan, math.nan, math.nan)
        self._air_hist: deque[_AirSample] = deque(maxlen=_AIR_HISTORY)
        """The last cycles' airborne-state samples, for the touchdown report."""
        self._sun_I: Vec3 = (1.0, 0.0, 0.0)
        self.sun_elevation_override_deg: float | None = None
        """Sun elevation at the site when a rehearsal overrides it (the rendered cameras'
        ``sun_elevation_deg``; azimuth kept), deg; None: the onboard ephemeris's."""
        # mass
        self.mass_kg = math.nan
        """Mass for guidance, kg: the accelerometer's nominal-thrust / acceleration ratio while
        the main engine is steadily on, then minus the book-kept propellant used."""
        self._fuel_kg = 0.0
        self._m_acc: float | None = None
        self._fuel_at_acc = 0.0
        self._steady_cycles = 0
        self._mass_next_ns = 0
        self.cm_B_m: Vec3 = config.mass_model.dry_cm_B_m
        self.inertia_B_kgm2: tuple[Vec3, Vec3, Vec3] | None = None
        self.mass_props_changed = False

    # --- step bookkeeping --------------------------------------------------------------------

    def _step_done(self, step: PredescentStep) -> None:
        bit = 1 << int(step)
        if not self.steps & bit:
            self.steps |= bit
            self.events.append(("PREDESCENT_STEP", {"step": int(step)}))
        if self.phase is DescentPhase.NONE:
            self._set_phase(DescentPhase.PRE_DESCENT, None)

    def _step_undone(self, step: PredescentStep) -> None:
        self.steps &= ~(1 << int(step))

    def has(self, step: PredescentStep) -> bool:
        """Step ``step`` is done."""
        return bool(self.steps >> int(step) & 1)

    def _set_phase(self, phase: DescentPhase, t_ns: int | None) -> None:
        if phase is self.phase:
            return
        self.phase = phase
        if t_ns is not None:
            self.phase_t0_ns = t_ns
            self.phase_times_s[phase.value] = t_ns * 1e-9
        self.events.append(("DESCENT_PHASE", {"phase": phase.value}))
        self.thrust.reset_pulses()

    def _obt_to_t_s(self, obt_ns: int) -> float:
        return (int(obt_ns) - self.epoch_ns) * 1e-9

    # --- pre-descent commands -----------------------------------------------------------------

    def load_od_state(self, r_BM_I_m: Sequence[float], v_BM_I_mps: Sequence[float],
                      epoch_obt_ns: int, t_ns: int) -> None:
        """Load the OD state; navigation starts at its epoch (see the FSW facade)."""
        try:
            r = tuple(float(x) for x in r_BM_I_m)
            v = tuple(float(x) for x in v_BM_I_mps)
            ok = len(r) == 3 and len(v) == 3 and all(math.isfinite(x) for x in r + v)
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise CommandRejected(EXECUTION_ERROR, "OD state needs 3 finite numbers for the "
                                  "position (m) and 3 for the velocity (m/s)")
        if norm(r) <= R_MOON_M:
            raise CommandRejected(EXECUTION_ERROR, (
                f"OD position is {norm(r) - R_MOON_M:.0f} m from the 1737.4 km sphere, below "
                "the surface: check the units (m, Moon-centred inertial)"))
        if self.entered:
            raise CommandRejected(FSW_PRECONDITION_NOT_MET, (
                "the descent is under way: navigation cannot be re-initialised now"))
        t_ep = self._obt_to_t_s(epoch_obt_ns)
        now = t_ns * 1e-9
        if now - t_ep > 7200.0:
            raise CommandRejected(EXECUTION_ERROR, (
                f"OD epoch is {(now - t_ep) / 60:.0f} min in the past; the onboard accepts up "
                "to 2 h: send a fresher OD state"))
        self._pending_od = ((r[0], r[1], r[2]), (v[0], v[1], v[2]), t_ep)
        self.nav = None
        self._step_undone(PredescentStep.OD_LOADED)
        if t_ep <= now:
            self._start_nav(now)

    def _start_nav(self, now: float) -> None:
        assert self._pending_od is not None
        r, v, t_ep = self._pending_od
        self._pending_od = None
        self.moon = MoonModel(self.epoch_ns, t_ep, self.config.nav_gravity_degree)
        nav = InertialNavigator(self.moon, r, v, t_ep)
        nav.coast_to(now)
        self.nav = nav
        self.aiding = AltitudeAiding(self.config.aiding)
        self._step_done(PredescentStep.OD_LOADED)

    def ssu_disabled(self, disabled: bool) -> None:
        """Record the SSU-update state (step SSU_DISABLED when disabled)."""
        if disabled:
            self._step_done(PredescentStep.SSU_DISABLED)
        else:
            self._step_undone(PredescentStep.SSU_DISABLED)

    def load_braking_row(self, index: int, t_s: float, pitch_deg: float,
                         thrust_n: float) -> None:
        """Stage one braking row (see :class:`BrakingTable`)."""
        self._not_entered("braking rows")
        self.table.load_row(index, t_s, pitch_deg, thrust_n)

    def commit_braking_profile(self, n_rows: int, crc32: int, pdi_obt_ns: int,
                               t_ns: int) -> None:
        """Commit the staged rows (event BRAKING_PROFILE {rows, crc_ok})."""
        self._not_entered("the braking profile")
        pdi_t = self._obt_to_t_s(pdi_obt_ns)
        if pdi_t <= t_ns * 1e-9:
            raise CommandRejected(EXECUTION_ERROR, (
                f"PDI time is {t_ns * 1e-9 - pdi_t:.1f} s in the past; re-plan the braking "
                "profile for a later perilune"))
        try:
            self.table.commit(n_rows, crc32, pdi_t)
        except CommandRejected as exc:
            crc_fault = "CRC" in exc.message
            self.events.append(("BRAKING_PROFILE", {"rows": int(n_rows), "crc_ok": not crc_fault}))
            self._step_undone(PredescentStep.BRAKING_PROFILE)
            raise
        self.events.append(("BRAKING_PROFILE", {"rows": int(n_rows), "crc_ok": True}))
        self._step_done(PredescentStep.BRAKING_PROFILE)
        # A new profile needs a new burn-start attitude.
        if self._hold_q is not None or self._slew is not None:
            self._step_undone(PredescentStep.BURN_ATTITUDE)
            self._slew, self._hold_q = None, None

    def set_landing_target(self, lat_deg: float, lon_deg: float, elevation_m: float) -> None:
        """Store the landing target (Moon-fixed)."""
        self._not_entered("the landing target")
        vals = (float(lat_deg), float(lon_deg), float(elevation_m))
        if not all(math.isfinite(x) for x in vals) or abs(vals[0]) > 90.0 \
                or not -10_000.0 <= vals[2] <= 12_000.0:
            raise CommandRejected(EXECUTION_ERROR, (
                f"landing target needs latitude in ±90°, finite longitude and elevation in "
                f"-10..12 km, got {vals}"))
        self.target = LandingTarget(*vals)
        self._step_done(PredescentStep.LANDING_TARGET)

    def load_terrain_model(self, model_id: int, crc32: int) -> None:
        """Activate onboard terrain model ``model_id`` if its CRC-32 matches.

        Model 0 is the sphere at the landing target's elevation (needs the target); models
        1.. are the coarse copies of :func:`onboard_sim.terrain.onboard_terrain_model`.
        """
        self._not_entered("the terrain model")
        from .. import terrain as terrain_mod

        if int(model_id) == 0:
            if self.target is None:
                raise CommandRejected(FSW_PRECONDITION_NOT_MET, (
                    "terrain model 0 is the sphere at the landing target's elevation: load "
                    "the landing target first"))
            t = self.target
            model = terrain_mod.flat_terrain(terrain_mod.LandingSite(t.lat_deg, t.lon_deg,
                                                                     t.elevation_m))
        else:
            try:
                model = terrain_mod.onboard_terrain_model(int(model_id))
            except KeyError as exc:
                raise CommandRejected(EXECUTION_ERROR, str(exc.args[0])) from None
        crc = model.crc32()
        if crc != (int(crc32) & 0xFFFFFFFF):
            raise CommandRejected(EXECUTION_ERROR, (
                f"terrain model {model_id} CRC-32 mismatch: onboard 0x{crc:08X}, commanded "
                f"0x{int(crc32) & 0xFFFFFFFF:08X}; the ground and onboard copies differ"))
        self.terrain = model
        self.terrain_id = int(model_id)
        self._step_done(PredescentStep.TERRAIN_MODEL)

    def burn_start_attitude(self, sun_I: Vec3) -> Quat:
        """Attitude of profile row 0 at the predicted PDI state.

        Raises:
            CommandRejected: 0x0501 without navigation or a committed profile.
        """
        if self.nav is None:
            raise CommandRejected(FSW_PRECONDITION_NOT_MET, (
                "the burn-start attitude needs the navigation running: load the OD state "
                "(NAV_LOAD_OD) first"))
        prof = self.table.profile
        if prof is None:
            raise CommandRejected(FSW_PRECONDITION_NOT_MET, (
                "the burn-start attitude comes from the braking profile: commit it first"))
        pred = InertialNavigator(MoonModel(self.epoch_ns, self.nav.t_s, 2), self.nav.r,
                                 self.nav.v, self.nav.t_s)
        pred.coast_to(max(prof.pdi_t_s, pred.t_s))
        d = braking_thrust_dir_I(pred.r, pred.v, prof.pitch_rad[0])
        return thrust_attitude(d, cross(pred.r, pred.v))

    def orient_burn_start(self, t_ns: int, q_est: Quat, sun_I: Vec3) -> None:
        """Start the slew to the burn-start attitude, then hold it."""
        self._not_entered("the burn-start orientation")
        q1 = self.burn_start_attitude(sun_I)
        cfg = self.config
        self._slew = SlewPlan(t_ns, q_est, q1, math.radians(cfg.orient_rate_dps),
                              math.radians(cfg.orient_accel_dps2))
        self._hold_q = q1
        self._step_undone(PredescentStep.BURN_ATTITUDE)

    @property
    def holding(self) -> bool:
        """The burn-start slew/hold owns the attitude (before ignition)."""
        return self._hold_q is not None and self.ignition_ns is None

    def hold_reference(self, t_ns: int, q_est: Quat) -> Reference:
        """Attitude reference of the burn-start slew and hold; marks the step once reached."""
        assert self._hold_q is not None
        slew = self._slew
        if slew is not None and t_ns < slew.end_ns:
            return slew.at(t_ns)
        q = self._hold_q
        if not self.has(PredescentStep.BURN_ATTITUDE):
            err = norm(q_to_rotvec(q_mul(q_conj(q_est), q)))
            if err <= math.radians(self.config.orient_tol_deg):
                self._step_done(PredescentStep.BURN_ATTITUDE)
        return Reference(q)

    def llrf_power(self, index: int, on: bool) -> None:
        """Record LLRF power (the vehicle switches it)."""
        self.llrf.power(index, on)
        self._llrf_power_step()

    def _llrf_power_step(self) -> None:
        if self.llrf.units[self.llrf.active].powered:
            self._step_done(PredescentStep.LLRF_POWER)
        else:
            self._step_undone(PredescentStep.LLRF_POWER)

    def llrf_checkout(self, index: int, t_ns: int) -> None:
        """Start the PSPO checkout of LLRF ``index``.

        Raises:
            CommandRejected: 0x0501 without navigation, terrain model or power.
        """
        if self.nav is None or self.terrain is None:
            raise CommandRejected(FSW_PRECONDITION_NOT_MET, (
                "the LLRF checkout predicts ranges from navigation and the terrain model: load "
                "the OD state and the terrain model first"))
        self.llrf.start_checkout(index, t_ns)

    def select_llrf(self, index: int) -> None:
        """Make ``index`` the active LLRF (allowed during the descent: the contingency)."""
        self.llrf.select(index)
        self._step_done(PredescentStep.LLRF_SELECTED)
        self._llrf_power_step()
        u = self.llrf.units[self.llrf.active]
        if u.healthy:
            self._step_done(PredescentStep.LLRF_CHECKOUT)
        elif not self.entered:
            self._step_undone(PredescentStep.LLRF_CHECKOUT)

    def arm(self) -> None:
        """Arm the descent: every pre-descent step must be done.

        Raises:
            CommandRejected: 0x0501 naming the missing steps.
        """
        missing = [s.name for s in ARM_REQUIRED if not self.has(s)]
        if missing:
            raise CommandRejected(FSW_PRECONDITION_NOT_MET, (
                f"descent not armed: pre-descent step(s) {', '.join(missing)} not done "
                f"(predescent_steps = 0x{self.steps:04X})"))
        self.armed = True
        self._step_done(PredescentStep.ARMED)

    def enter(self, t_ns: int) -> None:
        """Enter Descent mode (the caller switches the mode).

        Raises:
            CommandRejected: 0x0501 when not armed or the PDI time has passed.
        """
        if not self.armed:
            raise CommandRejected(FSW_PRECONDITION_NOT_MET, (
                "Descent mode needs DESCENT_ARM first (it checks every pre-descent step)"))
        prof = self.table.profile
        assert prof is not None
        if prof.pdi_t_s < t_ns * 1e-9 + self.dt:
            raise CommandRejected(FSW_PRECONDITION_NOT_MET, (
                f"the profile's PDI time passed {t_ns * 1e-9 - prof.pdi_t_s:.1f} s ago; upload "
                "a profile for a later PDI"))
        self.entered = True
        self._step_done(PredescentStep.DESCENT)

    def _not_entered(self, what: str) -> None:
        if self.entered:
            raise CommandRejected(FSW_PRECONDITION_NOT_MET, (
                f"{what} cannot change once the descent has been entered"))

    # --- navigation ---------------------------------------------------------------------------

    def navigate(self, t_ns: int, q_est: Quat, dtheta_B: Vec3 | None, dv_B: Vec3 | None,
                 quiet: bool, frame: object, fuel_kg: float, cmd_force_B: Vec3,
                 me_on_prev: bool) -> None:
        """One navigation cycle: inertial propagation, LLRF, SLRF and camera processing, mass.

        Args:
            t_ns: Cycle time, ns.
            q_est: Attitude estimate at the cycle time.
            dtheta_B: IMU angle increment of the cycle that ended (None: IMU failed).
            dv_B: IMU Δv of the cycle that ended, body axes (None: IMU failed).
            quiet: No thruster or engine command in that cycle or the one before.
            frame: The sensor frame (``llrf``, ``slrf``, ``lds`` read if present).
            fuel_kg: Book-kept propellant, kg.
            cmd_force_B: Nominal force of the previous cycle's commands, body axes, N.
            me_on_prev: The main engine was commanded on in the previous cycle.
        """
        now = t_ns * 1e-9
        # Accelerometer bias from every quiet coasting cycle since boot (frozen at ignition),
        # so the estimate is mature when navigation starts.
        if dv_B is not None and quiet and self.ignition_ns is None:
            self.calib.add(dv_B, self.dt)
        if self.ignition_ns is not None:
            self.calib.frozen = True
        if self.nav is None:
            if self._pending_od is not None and self._pending_od[2] <= now:
                self._start_nav(now)
            else:
                self._update_mass(None, fuel_kg, cmd_force_B, me_on_prev, t_ns)
                return
            dv_used: Vec3 | None = None
        else:
            dv_used = dv_B
        nav = self.nav
        assert nav is not None and self.moon is not None
        landed = self.phase is DescentPhase.LANDED
        dt = self.dt
        if landed:
            self._hold_on_surface(now)
        elif dv_used is not None and nav.t_s < now - 1e-9:
            b = self.calib.bias_B_mps2
            dvc = (dv_used[0] - b[0] * dt, dv_used[1] - b[1] * dt, dv_used[2] - b[2] * dt)
            q_mid = q_est
            if dtheta_B is not None:
                q_mid = q_mul(q_est, q_from_rotvec((-0.5 * dtheta_B[0], -0.5 * dtheta_B[1],
                                                    -0.5 * dtheta_B[2])))
            nav.propagate(now - nav.t_s, rotate(q_mid, dvc))
        elif nav.t_s < now - 1e-9:
            nav.propagate(now - nav.t_s, (0.0, 0.0, 0.0))  # IMU lost: gravity only
        self.aiding.propagate(dt)
        self._update_mass(dv_B, fuel_kg, cmd_force_B, me_on_prev, t_ns)
        if landed:
            return
        self._llrf_cycle(t_ns, q_est, frame)
        if self.enu_T is not None:
            self._terminal_nav(t_ns, q_est, frame, dv_B)
        elif getattr(frame, "lds_frames", None) is not None:
            # before the TRN frame: low-rate frames for the thumbnails only
            self._lds_source = "CAMERAS"
            self.vision.cycle(t_ns, frame.lds_frames, None, terminal=False)  # type: ignore
            self.events.extend(self.vision.events)
            self.vision.events = []

    def _hold_on_surface(self, now: float) -> None:
        # Landed: the navigated position stays Moon-fixed.
        nav, moon = self.nav, self.moon
        assert nav is not None and moon is not None
        r_M = moon.to_M(nav.r, nav.t_s)
        nav.t_s = now
        nav.r = moon.to_I(r_M, now)
        w = moon.omega_I
        nav.v = cross(w, nav.r)

    def _llrf_cycle(self, t_ns: int, q_est: Quat, frame: object) -> None:
        readings = getattr(frame, "llrf", None)
        nav, moon = self.nav, self.moon
        assert nav is not None and moon is not None
        now = t_ns * 1e-9
        cfg = self.config
        terr = self.terrain

        def ray(index: int) -> tuple[Vec3, Vec3]:
            p = cfg.llrf_positions_B_m[index - 1]
            c = self.cm_B_m
            lev = rotate(q_est, (p[0] - c[0], p[1] - c[1], p[2] - c[2]))
            o = (nav.r[0] + lev[0], nav.r[1] + lev[1], nav.r[2] + lev[2])
            return moon.to_M(o, now), moon.to_M(rotate(q_est, unit(
                cfg.llrf_boresights_B[index - 1])), now)

        def predict(index: int) -> float | None:
            if terr is None:
                return None
            o, d = ray(index)
            return terr.ray_range_M(o, d, cfg.llrf.max_range_m, 0.5)

        got = self.llrf.process(t_ns, readings, predict,
                                self.phase in (DescentPhase.BRAKING, DescentPhase.APPROACH))
        self.events.extend(self.llrf.events)
        self.llrf.events = []
        u = self.llrf.units[self.llrf.active]
        if u.healthy and self.llrf.selected and self.has(PredescentStep.LLRF_POWER):
            self._step_done(PredescentStep.LLRF_CHECKOUT)
        if got is None or terr is None:
            return
        index, rng = got
        o, d = ray(index)
        p = (o[0] + rng * d[0], o[1] + rng * d[1], o[2] + rng * d[2])
        pn = norm(p)
        alt_err = pn - R_MOON_M - terr.height_at_M(p)
        cos_nadir = max(0.05, -(d[0] * p[0] + d[1] * p[1] + d[2] * p[2]) / pn)
        corr = self.aiding.update(alt_err, cos_nadir)
        if corr is not None:
            nav.correct_radial(corr[0], corr[1])

    # --- terminal navigation -------------------------------------------------------------------

    def _to_T(self, v_I: Sequence[float], now: float) -> Vec3:
        assert self.moon is not None and self.enu_T is not None
        m = self.moon.to_M(v_I, now)
        e, n, u = self.enu_T
        return (e[0] * m[0] + e[1] * m[1] + e[2] * m[2], n[0] * m[0] + n[1] * m[1] + n[2] * m[2],
                u[0] * m[0] + u[1] * m[1] + u[2] * m[2])

    def _from_T(self, v_T: Sequence[float], now: float) -> Vec3:
        assert self.moon is not None and self.enu_T is not None
        e, n, u = self.enu_T
        m = tuple(v_T[0] * e[i] + v_T[1] * n[i] + v_T[2] * u[i] for i in range(3))
        return self.moon.to_I(m, now)

    def nav_T(self, now: float) -> tuple[Vec3, Vec3]:
        """Navigated position (from the Turn-frame origin) and surface-relative velocity in the
        Turn ENU frame, m and m/s."""
        nav, moon = self.nav, self.moon
        assert nav is not None and moon is not None and self.origin_T_M is not None
        r_M = moon.to_M(nav.r, now)
        o = self.origin_T_M
        e, n, u = self.enu_T  # type: ignore[misc]
        d = (r_M[0] - o[0], r_M[1] - o[1], r_M[2] - o[2])
        p = (e[0] * d[0] + e[1] * d[1] + e[2] * d[2], n[0] * d[0] + n[1] * d[1] + n[2] * d[2],
             u[0] * d[0] + u[1] * d[1] + u[2] * d[2])
        return p, self._to_T(moon.velocity_rel_I(nav.r, nav.v), now)

    def _terminal_nav(self, t_ns: int, q_est: Quat, frame: object, dv_B: Vec3 | None) -> None:
        cfg = self.config
        now = t_ns * 1e-9
        nav = self.nav
        assert nav is not None
        p_T, v_T = self.nav_T(now)
        # vertical filter: predict with the IMU vertical specific force minus gravity
        up_I = self._from_T((0.0, 0.0, 1.0), now)
        g = self.moon.acceleration(*nav.r, now)  # type: ignore[union-attr]
        a_up = ((nav.sensed_accel_I[0] + g[0]) * up_I[0] + (nav.sensed_accel_I[1] + g[1]) * up_I[1]
                + (nav.sensed_accel_I[2] + g[2]) * up_I[2])
        kf = self.kf
        if not kf.initialised:
            kf.init(p_T[2] - self._pad_depth(q_est, up_I), v_T[2], 30.0, 1.0)
        else:
            kf.predict(self.dt, a_up)
        # SLRF plane
        readings = getattr(frame, "slrf", None)
        pts: list[Vec3] = []
        if readings is not None:
            c = self.cm_B_m
            for k, rd in enumerate(readings):
                if not getattr(rd, "valid", False) or getattr(rd, "range_m", None) is None:
                    continue
                pb = cfg.slrf_positions_B_m[k]
                lev = rotate(q_est, (pb[0] - c[0], pb[1] - c[1], pb[2] - c[2]))
                d = rotate(q_est, unit(cfg.slrf_boresights_B[k]))
                rng = float(rd.range_m)  # type: ignore[attr-defined]
                g_I = (lev[0] + rng * d[0], lev[1] + rng * d[1], lev[2] + rng * d[2])
                pts.append(self._to_T(g_I, now))   # ground point relative to the CoM
        self.slrf_valid_count = len(pts)
        self._slrf_run = self._slrf_run + 1 if len(pts) == 4 else 0
        self._slrf_run3 = self._slrf_run3 + 1 if len(pts) >= 3 else 0
        if not self.slrf_acquired and (self._slrf_run >= cfg.slrf_acquire_cycles
                                       or self._slrf_run3 >= cfg.slrf_degraded_cycles):
            # Four SLRFs (paper); three for longer if one has failed (a plane needs three).
            self.slrf_acquired = True
        if self.slrf_acquired and pts:
            n_f = self._trn_normal_update(pts)
            # CoM height above the ground along the TRN normal: the median of the ground
            # points' depths (a beam on a rock is one of four; a plane through it would tilt)
            depth = sorted(-(p[0] * n_f[0] + p[1] * n_f[1] + p[2] * n_f[2]) for p in pts)
            m = len(depth)
            h_cm = depth[m // 2] if m % 2 else 0.5 * (depth[m // 2 - 1] + depth[m // 2])
            kf.update(h_cm - self._pad_depth(q_est, up_I))
        # cameras: lateral velocity and safe spot
        lds = getattr(frame, "lds", None)
        frames = getattr(frame, "lds_frames", None)
        if frames is not None:
            lds = self._vision_cycle(t_ns, q_est, frames, now, up_I, g)
        elif lds is not None:
            self._lds_source = "MODEL"
        self._lds_last = lds
        self.lds_valid = False
        if lds is not None and getattr(lds, "valid", False):
            stamp = getattr(lds, "t_ns", None)
            self.lds_valid = True
            if stamp != self._lds_stamp:
                self._lds_stamp = stamp
                ve, vn = lds.v_lateral_en_mps
                k = 0.5
                innov = math.hypot(ve - v_T[0], vn - v_T[1])
                # Between solutions (0.2 s) the IMU keeps the velocity to mm/s: once the first
                # solutions have removed the initial error, one far from it is an outlier;
                # a run of them means the navigation is wrong and they are taken.
                if (self._lds_taken >= cfg.lds_gate_after and innov > cfg.lds_gate_mps
                        and self._lds_gated_run < cfg.lds_gate_run):
                    self._lds_gated_run += 1
                    self.lds_gated += 1
                    k = 0.0
                else:
                    self._lds_gated_run = 0
                    self._lds_taken += 1
                dv_T = (k * (ve - v_T[0]), k * (vn - v_T[1]), 0.0)
                dv_I = self._from_T(dv_T, now)
                nav.v = (nav.v[0] + dv_I[0], nav.v[1] + dv_I[1], nav.v[2] + dv_I[2])
                spot = lds.spot_rel_en_m
                if spot is not None:
                    s = (p_T[0] + spot[0], p_T[1] + spot[1])
                    if self.spot_T is None:
                        self.spot_T, self._spot_n = s, 1
                    else:
                        self._spot_n = min(self._spot_n + 1, 5)   # tracked: follow it
                        w = 1.0 / self._spot_n
                        self.spot_T = (self.spot_T[0] + w * (s[0] - self.spot_T[0]),
                                       self.spot_T[1] + w * (s[1] - self.spot_T[1]))

    def _trn_normal_update(self, pts: Sequence[Vec3]) -> Vec3:
        """Low-pass the TRN plane normal with this cycle's SLRF plane (T frame).

        The four ground points are 1.4 m apart: ±0.2 m range noise tilts their plane by
        degrees and a beam on a rock by tens of degrees (seen: 40-50° over a boulder flank,
        which put the height 5-35 m low). So a fit counts only within
        ``trn_fit_gate_deg`` of the filtered normal, enters it with time constant
        ``trn_normal_tau_s``, and the normal's tilt stays within ``trn_tilt_max_deg``.
        """
        cfg = self.config
        n_f = self.trn_normal_T or (0.0, 0.0, 1.0)
        fit = _plane_fit(pts)
        if fit is not None:
            _, b, cc = fit
            nz = 1.0 / math.sqrt(1.0 + b * b + cc * cc)
            n_fit = (-b * nz, -cc * nz, nz)
            cos_d = n_fit[0] * n_f[0] + n_fit[1] * n_f[1] + n_fit[2] * n_f[2]
            if cos_d >= math.cos(math.radians(cfg.trn_fit_gate_deg)):
                al = min(1.0, self.dt / cfg.trn_normal_tau_s)
                n_f = unit((n_f[0] + al * (n_fit[0] - n_f[0]), n_f[1] + al * (n_fit[1] - n_f[1]),
                            n_f[2] + al * (n_fit[2] - n_f[2])))
        n_f = _tilt_clamp(n_f, cfg.trn_tilt_max_deg)
        self.trn_normal_T = n_f
        return n_f

    def _vision_cycle(self, t_ns: int, q_est: Quat, frames: object, now: float, up_I: Vec3,
                      g_I: Vec3) -> object:
        """Hand the PCOC this cycle's camera sample with the navigation data of the instant
        (issue 7): IMU horizontal Δv, attitude, SLRF height and plane, Sun elevation."""
        nav = self.nav
        assert nav is not None
        cfg = self.config
        self._lds_source = "CAMERAS"
        vis = self.vision
        sa = nav.sensed_accel_I
        a_T = self._to_T((sa[0] + g_I[0], sa[1] + g_I[1], sa[2] + g_I[2]), now)
        vis.log_dv(t_ns, a_T[0] * self.dt, a_T[1] * self.dt)
        cols = [self._to_T(rotate(q_est, ax), now)
                for ax in ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))]
        R_TB = [[cols[j][i] for j in range(3)] for i in range(3)]
        kf = self.kf
        h_cm = (kf.h + self._pad_depth(q_est, up_I)) if kf.initialised else math.nan
        s_T = self._to_T(self._sun_I, now)
        el = math.degrees(math.asin(max(-1.0, min(1.0, s_T[2] / max(1e-12, norm(s_T))))))
        if self.sun_elevation_override_deg is not None:
            el = float(self.sun_elevation_override_deg)
        # the image spans ~1.2 × the height: its ground plane is the terrain's large-scale
        # one, not the 1.4 m SLRF plane's local slope (within pcoc_tilt_max_deg of level)
        geom = FrameGeometry(np.array(R_TB), self.cm_B_m, h_cm,
                             _tilt_clamp(self.trn_normal_T or (0.0, 0.0, 1.0),
                                         cfg.pcoc_tilt_max_deg),
                             bool(self.slrf_acquired and math.isfinite(h_cm)), el)
        if self.latkill_done or (kf.initialised and kf.h < cfg.divert_decide_m + 25.0):
            vis.request_ssi()
        terminal = self.phase in (DescentPhase.TERMINAL, DescentPhase.VERTICAL)
        out = vis.cycle(t_ns, frames, geom, terminal=terminal)
        self.events.extend(vis.events)
        vis.events = []
        return out

    def _pad_depth(self, q_est: Quat, up_I: Vec3) -> float:
        """Depth of the lowest footpad below the CoM along the vertical, m."""
        c = self.cm_B_m
        z = self.config.footpad_z_B_m - c[2]
        zb = rotate(q_est, (0.0, 0.0, 1.0))
        cz = zb[0] * up_I[0] + zb[1] * up_I[1] + zb[2] * up_I[2]
        # pads at radius 1.34 m: a tilt lowers one of them by r sin(tilt)
        tilt_s = math.sqrt(max(0.0, 1.0 - cz * cz))
        return -z * cz + 1.34 * tilt_s

    # --- mass ----------------------------------------------------------------------------------

    def _update_mass(self, dv_B: Vec3 | None, fuel_kg: float, cmd_force_B: Vec3,
                     me_on_prev: bool, t_ns: int) -> None:
        cfg = self.config
        dry = cfg.mass_model.dry_mass_kg
        book = dry + fuel_kg
        self._fuel_kg = fuel_kg
        if me_on_prev and dv_B is not None:
            self._steady_cycles += 1
        else:
            self._steady_cycles = 0
        if self._steady_cycles > 10 and self.phase in (DescentPhase.BRAKING,
                                                       DescentPhase.APPROACH):
            a = dv_B[2] / self.dt  # type: ignore[index]
            f = cmd_force_B[2]
            if a > 0.1 and f > 0.0:
                m = f / a
                if self._m_acc is None:
                    self._m_acc = m
                else:
                    self._m_acc += (self.dt / cfg.mass_tau_s) * (m - self._m_acc)
                self._fuel_at_acc = fuel_kg
        if self._m_acc is not None:
            self.mass_kg = max(dry, self._m_acc - (self._fuel_at_acc - fuel_kg))
        else:
            self.mass_kg = book
        if t_ns >= self._mass_next_ns:
            self._mass_next_ns = t_ns + int(cfg.mass_update_s * 1e9)
            mm = cfg.mass_model
            prop = max(0.0, fuel_kg)
            try:
                loads = split_propellant(prop, mm.tanks) if mm.tanks else []
                _, cm, inertia = mass_properties(dry, mm.dry_cm_B_m, mm.dry_inertia_B_kgm2,
                                                 mm.tanks, loads)
            except ValueError:
                return
            self.cm_B_m = cm
            self.inertia_B_kgm2 = inertia
            self.mass_props_changed = True

    @property
    def propellant_kg(self) -> float:
        """Propellant remaining, kg: the book-kept value (commanded valve times at nominal
        flow). The accelerometer mass (:attr:`mass_kg`) is thrust-to-acceleration, so it also
        holds the thrust shortfall of RCT pulses (a few per cent in Braking): right for
        guidance, which asks for accelerations, wrong for the propellant gauge."""
        return max(0.0, self._fuel_kg)

    # --- guidance ------------------------------------------------------------------------------

    def _reference(self, q: Quat, thrust: bool, integrate: bool) -> Reference:
        # Reference rate from consecutive references (small angles), reference axes.
        prev = self._q_ref_prev
        self._q_ref_prev = q
        if prev is None:
            return Reference(q, thrust=thrust, integrate=integrate)
        e = q_to_rotvec(q_mul(q_conj(prev), q))
        k = 1.0 / self.dt
        w = (e[0] * k, e[1] * k, e[2] * k)
        if norm(w) > 0.05:   # a jump (phase change): no feed-forward
            w = (0.0, 0.0, 0.0)
        return Reference(q, w, thrust=thrust, integrate=integrate)

    def guide(self, t_ns: int, q_est: Quat, w_est: Vec3, sun_I: Vec3,
              inner_pairs: Sequence[tuple[int, int]], active: Sequence[int],
              passive: Sequence[int]) -> DescentOutput:
        """One guidance cycle in Descent mode.

        Args:
            t_ns: Cycle time, ns.
            q_est: Attitude estimate.
            w_est: Body-rate estimate, rad/s.
            sun_I: Unit Sun direction, frame I.
            inner_pairs: Usable matched inner-ring pairs.
            active: Active outer block.
            passive: Passive outer block (empty if it has a declared failure).
        """
        self._sun_I = sun_I
        nav = self.nav
        prof = self.table.profile
        assert nav is not None and prof is not None and self.moon is not None
        now = t_ns * 1e-9
        tau = now - prof.pdi_t_s
        if self.phase in (DescentPhase.NONE, DescentPhase.PRE_DESCENT):
            if tau < -1e-9:
                self.thrust_cmd_n = 0.0
                self.t_go_s = -tau
                q = self._hold_q if self._hold_q is not None else self.burn_start_attitude(sun_I)
                self._hold_q = q
                return DescentOutput(Reference(q))
            self.ignition_ns = t_ns
            self._set_phase(DescentPhase.BRAKING, t_ns)
        if self.phase is DescentPhase.BRAKING:
            if tau < prof.duration_s:
                pitch, thrust = prof.at(tau)
                d = braking_thrust_dir_I(nav.r, nav.v, pitch)
                q = thrust_attitude(d, cross(nav.r, nav.v))
                self.t_go_s = prof.duration_s - tau
                return self._thrust_out(q, thrust, True, inner_pairs, active, passive)
            self._set_phase(DescentPhase.APPROACH, t_ns)
            self.guidance.reset()
        if self.phase is DescentPhase.APPROACH:
            out = self._approach(t_ns, inner_pairs, active, passive)
            if out is not None:
                return out
            self._enter_turn(t_ns)
        if self.phase is DescentPhase.TURN:
            return self._turn(t_ns, q_est, w_est, inner_pairs, active, passive)
        if self.phase in (DescentPhase.TERMINAL, DescentPhase.VERTICAL):
            return self._terminal(t_ns, q_est, w_est, inner_pairs, active, passive)
        if self.phase is DescentPhase.FREE_FALL:
            self._check_touchdown(t_ns, q_est, w_est)
            return DescentOutput(Reference(q_est), all_off=True)
        return DescentOutput(Reference(q_est), all_off=True)   # LANDED

    def _thrust_out(self, q: Quat, thrust_n: float, me_on: bool,
                    inner_pairs: Sequence[tuple[int, int]], active: Sequence[int],
                    passive: Sequence[int]) -> DescentOutput:
        self.thrust_cmd_n = thrust_n
        rct = thrust_n - (self.config.me_thrust_n if me_on else 0.0)
        off_mod, held, pulses = self.thrust.allocate(rct, inner_pairs, active, passive)
        return DescentOutput(self._reference(q, True, True), thrust_n, me_on, off_mod, held,
                             pulses)

    def site_frame(self, now: float) -> tuple[Vec3, Vec3, Vec3, Vec3]:
        """(position m, surface-relative velocity m/s, apparent gravity m/s², in the landing
        site's ENU frame; and the ENU → I direction of a unit vector is :meth:`site_to_I`)."""
        nav, moon = self.nav, self.moon
        assert nav is not None and moon is not None and self.target is not None
        site = self.target.r_M
        e, n, u = self.target.enu_M
        r_M = moon.to_M(nav.r, now)
        v_rel_I = moon.velocity_rel_I(nav.r, nav.v)
        v_M = moon.to_M(v_rel_I, now)
        w = moon.omega_I
        g = moon.acceleration(*nav.r, now)
        cor = cross(w, v_rel_I)
        cen = cross(w, cross(w, nav.r))
        ga_M = moon.to_M((g[0] - 2.0 * cor[0] - cen[0], g[1] - 2.0 * cor[1] - cen[1],
                          g[2] - 2.0 * cor[2] - cen[2]), now)
        d = (r_M[0] - site[0], r_M[1] - site[1], r_M[2] - site[2])

        def enu(x: Sequence[float]) -> Vec3:
            return (e[0] * x[0] + e[1] * x[1] + e[2] * x[2], n[0] * x[0] + n[1] * x[1]
                    + n[2] * x[2], u[0] * x[0] + u[1] * x[1] + u[2] * x[2])

        return enu(d), enu(v_M), enu(ga_M), r_M

    def site_to_I(self, d_enu: Sequence[float], now: float) -> Vec3:
        """Site-ENU direction → frame I."""
        assert self.moon is not None and self.target is not None
        e, n, u = self.target.enu_M
        m = tuple(d_enu[0] * e[i] + d_enu[1] * n[i] + d_enu[2] * u[i] for i in range(3))
        return self.moon.to_I(m, now)

    def _approach(self, t_ns: int, inner_pairs: Sequence[tuple[int, int]],
                  active: Sequence[int], passive: Sequence[int]) -> DescentOutput | None:
        nav = self.nav
        assert nav is not None and self.target is not None
        now = t_ns * 1e-9
        r, v, g, r_M = self.site_frame(now)
        self._limit_approach_thrust(inner_pairs, active, passive)
        out = self.guidance.step(now, r, v, g, self.mass_kg)
        self.t_go_s = out.t_go_s
        alt_site = norm(r_M) - (R_MOON_M + self.target.elevation_m)
        if self.guidance.should_transition(norm(v), out.t_go_s, alt_site):
            return None
        d_I = self.site_to_I(out.thrust_dir_unit, now)
        q = thrust_attitude(d_I, cross(nav.r, nav.v))
        return self._thrust_out(q, out.thrust_cmd_n, True, inner_pairs, active, passive)

    def _limit_approach_thrust(self, inner_pairs: Sequence[tuple[int, int]],
                               active: Sequence[int], passive: Sequence[int]) -> None:
        """Hold the Approach guidance's thrust ceiling under what the thrusters still give.

        A declared RCT failure removes thrust (the passive block, or an inner pair): the
        guidance must plan with the smaller ceiling, else it asks for thrust the allocation
        clips and the trajectory it predicts is not flown. With every thruster healthy the
        ceiling stays the nominal one (the configuration is not touched).
        """
        if not self._rct_degraded(inner_pairs, active, passive):
            return
        cap_n = self.config.me_thrust_n + self.thrust.rct_range_n(
            [j for p in inner_pairs for j in p], active, passive)
        top = cap_n - self.config.approach_thrust_margin_n
        if top != self.guidance.config.thrust_max_n:
            self.guidance.config = dataclasses.replace(
                self.guidance.config, thrust_max_n=max(self.guidance.config.thrust_min_n, top))

    def _rct_degraded(self, inner_pairs: Sequence[tuple[int, int]], active: Sequence[int],
                      passive: Sequence[int]) -> bool:
        """True when declared RCT failures leave less axial RCT thrust than the layout's."""
        cap = self.thrust.rct_range_n([j for p in inner_pairs for j in p], active, passive)
        return cap < self._rct_nominal_n - 1e-6

    def _enter_turn(self, t_ns: int) -> None:
        nav, moon = self.nav, self.moon
        assert nav is not None and moon is not None and self.target is not None
        now = t_ns * 1e-9
        r_M = moon.to_M(nav.r, now)
        self.enu_T = enu_basis_M(r_M)
        u = self.enu_T[2]
        k = R_MOON_M + self.target.elevation_m
        self.origin_T_M = (k * u[0], k * u[1], k * u[2])
        self._set_phase(DescentPhase.TURN, t_ns)
        self.kf = TerminalFilter(self.config.kf_accel_psd, self.config.kf_sigma_m)
        self.t_go_s = math.nan
        s_M = self.target.r_M
        o = self.origin_T_M
        e, n, _ = self.enu_T
        d = (s_M[0] - o[0], s_M[1] - o[1], s_M[2] - o[2])
        self.site_T = (e[0] * d[0] + e[1] * d[1] + e[2] * d[2],
                       n[0] * d[0] + n[1] * d[1] + n[2] * d[2])

    def _vertical_thrust(self, v_up_ref: float, v_up: float, tilt_cos: float) -> float:
        cfg = self.config
        a = max(-G_MOON_MPS2, min(1.5, cfg.sink_gain * (v_up_ref - v_up)))
        g = G_MOON_MPS2
        if self.moon is not None and self.nav is not None:
            g = norm(self.moon.acceleration(*self.nav.r, self.nav.t_s))
        return max(0.0, self.mass_kg * (g + a) / max(0.5, tilt_cos))

    def _turn(self, t_ns: int, q_est: Quat, w_est: Vec3, inner_pairs: Sequence[tuple[int, int]],
              active: Sequence[int], passive: Sequence[int]) -> DescentOutput:
        cfg = self.config
        now = t_ns * 1e-9
        up_I = self._from_T((0.0, 0.0, 1.0), now)
        if self._x_hint is None:
            self._x_hint = rotate(q_est, (1.0, 0.0, 0.0))
        q_up = thrust_attitude(up_I, self._x_hint)
        if self._turn_slew is None:
            # The pitch manoeuvre: a planned rest-to-rest slew to the vertical (the tracking
            # law follows its rate; its error clamp alone would turn at ~2 deg/s).
            self._turn_slew = SlewPlan(t_ns, q_est, q_up, math.radians(cfg.turn_rate_dps),
                                       math.radians(cfg.turn_accel_dps2))
        ref = self._turn_slew.at(t_ns)
        p_T, v_T = self.nav_T(now)
        zb = rotate(q_est, (0.0, 0.0, 1.0))
        cz = sum(zb[i] * up_I[i] for i in range(3))
        vz = self.kf.v if self.kf.initialised else v_T[2]
        # Hold the sink rate (the RCTs alone; what they cannot give, gravity takes).
        thrust = self._vertical_thrust(min(vz, 0.0), vz, cz)
        err = norm(q_to_rotvec(q_mul(q_conj(q_est), q_up)))
        if t_ns >= self._turn_slew.end_ns and err < math.radians(cfg.turn_done_deg) and \
                norm(w_est) < math.radians(cfg.turn_done_rate_dps):
            self._set_phase(DescentPhase.TERMINAL, t_ns)
        out = self._rct_out(ref.q_RI, thrust, inner_pairs, active, passive, allow_me=False)
        return DescentOutput(Reference(ref.q_RI, ref.w_R, ref.a_R, thrust=True),
                             out.thrust_n, out.me_on, out.off_mod, out.always_on, out.pulses)

    def _rct_out(self, q: Quat, thrust_n: float, inner_pairs: Sequence[tuple[int, int]],
                 active: Sequence[int], passive: Sequence[int], allow_me: bool) -> DescentOutput:
        cap = self.thrust.rct_range_n([j for p in inner_pairs for j in p], active, passive)
        me_on = allow_me and self.thrust.me_pulse(thrust_n - cap)
        self.thrust_cmd_n = thrust_n
        off_mod, held, pulses = self.thrust.allocate(min(thrust_n, cap), inner_pairs, active,
                                                     passive)
        return DescentOutput(self._reference(q, True, False), thrust_n, me_on, off_mod, held,
                             pulses)

    def _terminal(self, t_ns: int, q_est: Quat, w_est: Vec3,
                  inner_pairs: Sequence[tuple[int, int]], active: Sequence[int],
                  passive: Sequence[int]) -> DescentOutput:
        cfg = self.config
        now = t_ns * 1e-9
        kf = self.kf
        p_T, v_T = self.nav_T(now)
        degraded = self._rct_degraded(inner_pairs, active, passive)
        me_cutoff_m = cfg.me_cutoff_degraded_m if degraded else cfg.me_cutoff_m
        up_I = self._from_T((0.0, 0.0, 1.0), now)
        h = kf.h
        vz = kf.v
        # --- a divert finishes before the vertical descent: hover above ``vertical_start_m``
        # + 2 m until over the spot and still
        holding = False
        if self.diverting and not self.divert_done and self.divert_target_T is not None:
            if self.spot_T is not None:
                # guidance flies to the spot as the cameras track it (relative navigation)
                self.divert_target_T = self.spot_T
            tgt = self.divert_target_T
            miss = math.hypot(tgt[0] - p_T[0], tgt[1] - p_T[1])
            if miss < cfg.divert_arrive_m and \
                    math.hypot(v_T[0], v_T[1]) < cfg.latkill_done_mps * 1.5:
                self.divert_done = True
            else:
                # Once begun, the hover lasts until the divert ends: a hover bobbing about
                # the hold clearance must not restart its clock.
                holding = self._hold_since_ns is not None or h <= cfg.vertical_start_m + 2.0
            if holding:
                self._hold_guard(t_ns, h, miss)
                holding = not self.divert_done
        if not holding:
            self._hold_since_ns = None
        # --- vertical reference
        if holding:
            v_ref = 0.0
        elif not self.slrf_acquired:
            v_ref = -cfg.terminal_sink_mps
        elif self.phase is DescentPhase.TERMINAL:
            v_ref = -max(cfg.sink_min_mps, min(cfg.sink_max_mps, h / cfg.sink_tau_s))
        else:
            v0, v1 = cfg.vertical_sink_degraded_mps if degraded else cfg.vertical_sink_mps
            f = max(0.0, min(1.0, (h - me_cutoff_m) / (cfg.vertical_start_m - me_cutoff_m)))
            v_ref = -(v1 + f * (v0 - v1))
        # --- lateral reference (Turn-frame horizontal)
        v_h = (v_T[0], v_T[1])
        target: tuple[float, float] | None = None
        if self.slrf_acquired:
            if not self.latkill_done:
                if math.hypot(*v_h) < cfg.latkill_done_mps and self.lds_valid:
                    if self._latkill_ok_ns == 0:
                        self._latkill_ok_ns = t_ns
                    elif t_ns - self._latkill_ok_ns >= cfg.latkill_hold_s * 1e9:
                        self.latkill_done = True
                else:
                    self._latkill_ok_ns = 0
            elif not self.divert_decided and (self.spot_T is not None
                                              or h < cfg.divert_decide_m):
                self._decide_divert(p_T, h)
            target = self.divert_target_T
        vmax = None
        if self.phase is DescentPhase.VERTICAL:
            # vertical segment: hold the aim point gently (the SSI's margin is 1.5 m)
            vmax = cfg.vertical_lat_speed_max_mps
        ax, ay = self._lateral_accel(p_T, v_T, target, vmax)
        if self.phase is DescentPhase.VERTICAL and h < me_cutoff_m:
            ax = ay = 0.0
        z_T = unit((ax, ay, G_MOON_MPS2))
        z_I = self._from_T(z_T, now)
        # --- yaw: keep the heading, then the landing azimuth in the vertical descent
        if self._x_hint is None:
            self._x_hint = rotate(q_est, (1.0, 0.0, 0.0))
        if self.phase is DescentPhase.VERTICAL or self.divert_decided:
            s_T = self._to_T(self._sun_I, now)
            if math.hypot(s_T[0], s_T[1]) > 1e-3:
                self._x_hint = self._from_T((s_T[0], s_T[1], 0.0), now)
        q = thrust_attitude(z_I, self._x_hint)
        zb = rotate(q_est, (0.0, 0.0, 1.0))
        cz = sum(zb[i] * up_I[i] for i in range(3))
        thrust = self._vertical_thrust(v_ref, vz, cz)
        # --- phase transitions by clearance
        if self.slrf_acquired:
            if self.phase is DescentPhase.TERMINAL and h <= cfg.vertical_start_m and not holding:
                self._set_phase(DescentPhase.VERTICAL, t_ns)
            elif self.phase is DescentPhase.VERTICAL and h <= cfg.rct_cutoff_m:
                self._store_air(v_T, w_est, t_ns)
                self._set_phase(DescentPhase.FREE_FALL, t_ns)
                return DescentOutput(Reference(q_est), all_off=True)
            if self._check_touchdown(t_ns, q_est, w_est, powered=True):
                return DescentOutput(Reference(q_est), all_off=True)
        self._store_air(v_T, w_est, t_ns)
        allow_me = not (self.phase is DescentPhase.VERTICAL and h <= me_cutoff_m)
        return self._rct_out(q, thrust, inner_pairs, active, passive, allow_me)

    def _lateral_accel(self, p_T: Vec3, v_T: Vec3, target: tuple[float, float] | None,
                       speed_max_mps: float | None = None) -> tuple[float, float]:
        """Horizontal acceleration (Turn frame) towards ``target`` at rest: a velocity loop on
        a position-loop reference limited to ``speed_max_mps`` (default
        ``lat_speed_max_mps``), the acceleration limited by the tilt."""
        cfg = self.config
        if target is None:
            vh_ref = (0.0, 0.0)
        else:
            k = cfg.lat_pos_gain
            vmax = cfg.lat_speed_max_mps if speed_max_mps is None else speed_max_mps
            vh_ref = (k * (target[0] - p_T[0]), k * (target[1] - p_T[1]))
            s = math.hypot(*vh_ref)
            if s > vmax:
                vh_ref = (vh_ref[0] * vmax / s, vh_ref[1] * vmax / s)
        ax = cfg.lat_vel_gain * (vh_ref[0] - v_T[0])
        ay = cfg.lat_vel_gain * (vh_ref[1] - v_T[1])
        a_max = G_MOON_MPS2 * math.tan(math.radians(cfg.tilt_max_deg))
        s = math.hypot(ax, ay)
        if s > a_max:
            ax, ay = ax * a_max / s, ay * a_max / s
        return ax, ay

    def _hold_guard(self, t_ns: int, h: float, miss_m: float) -> None:
        """End a divert's hover (land where the vehicle is) when the propellant left would no
        longer bring it down with the reserve, or after ``divert_hold_max_s``."""
        cfg = self.config
        if self._hold_since_ns is None:
            self._hold_since_ns = t_ns
        need = cfg.terminal_flow_kg_s * (h / 1.5 + 15.0) + 0.5 * cfg.divert_reserve_kg
        reason = None
        if self.propellant_kg < need:
            reason = "HOLD_PROPELLANT"
        elif t_ns - self._hold_since_ns > cfg.divert_hold_max_s * 1e9:
            reason = "HOLD_TIMEOUT"
        if reason is not None:
            self.divert_done = True
            self.divert_info = {**(self.divert_info or {}), "abandoned": reason}
            self.events.append(("DIVERT", {"divert_m": miss_m, "reason": reason}))

    def _decide_divert(self, p_T: Vec3, h: float) -> None:
        cfg = self.config
        self.divert_decided = True
        here = (p_T[0], p_T[1])
        spot = self.spot_T
        if spot is None:
            self.divert_target_T = here
            self.divert_info = {"divert_m": 0.0, "reason": "NO_SPOT"}
            self.events.append(("DIVERT", dict(self.divert_info)))
            return
        dist = math.hypot(spot[0] - here[0], spot[1] - here[1])
        self.divert_target_T = here
        # Cost: the time to fly there at the commanded speed and the longest hover, at hover
        # propellant flow.
        t_div = dist / max(0.1, cfg.lat_speed_max_mps) + cfg.divert_hold_max_s
        need = cfg.terminal_flow_kg_s * t_div + cfg.divert_reserve_kg
        # Rest of the descent: the sink profile averages ≈ 1.5 m/s, plus the vertical segment.
        t_rest = h / 1.5 + 15.0
        budget = self.propellant_kg - cfg.terminal_flow_kg_s * t_rest
        if dist <= cfg.divert_max_m and budget >= need:
            self.divert_target_T = spot
            self.diverting = True
            self.divert_info = {"divert_m": dist, "reason": "SAFE_SPOT"}
            self.events.append(("DIVERT", dict(self.divert_info)))
        else:
            self.divert_target_T = here
            reason = "TOO_FAR" if dist > cfg.divert_max_m else "PROPELLANT"
            self.divert_info = {"divert_m": 0.0, "reason": reason, "spot_m": dist}
            self.events.append(("DIVERT", dict(self.divert_info)))

    def _store_air(self, v_T: Vec3, w_est: Vec3, t_ns: int, free_fall: bool = False) -> None:
        """Record this cycle's state for the touchdown report (sink, lateral speed, rate)."""
        nav = self.nav
        assert nav is not None
        vv = self.kf.v if self.kf.initialised else v_T[2]
        self._air_hist.append(_AirSample(t_ns, -vv, math.hypot(v_T[0], v_T[1]),
                                         math.degrees(norm(w_est)), norm(nav.sensed_accel_I),
                                         free_fall))

    def _airborne_sample(self, window: int) -> tuple[tuple[float, float, float], int | None]:
        """The touchdown report's (sink, lateral speed, rate) and the contact time.

        The report is the last sample before the first sign of contact among the last
        ``window`` cycles: specific force in free fall, or a jump of the body rate or of the
        specific force between cycles (the contact model's settling of the pads on a sloped or
        rocky spot shows as a rate spike in one cycle, which a pad on a rock can put in the very
        cycle the RCTs cut off). Without any sign, the sample before the detection run.

        Returns:
            ((v_vertical_mps positive down, v_lateral_mps, rate_dps), contact t_ns or None).
        """
        cfg = self.config
        hist = list(self._air_hist)[-window:]
        if not hist:
            return self._last_air, None
        for i in range(1, len(hist)):
            prev, s = hist[i - 1], hist[i]
            if ((s.free_fall and s.f > 0.5 * cfg.td_accel_mps2)
                    or abs(s.rate_dps - prev.rate_dps) > cfg.td_rate_jump_dps
                    or abs(s.f - prev.f) > cfg.td_accel_jump_mps2):
                clean = prev
                vv = clean.vv
                if clean.free_fall:
                    # sink speed carried by free fall from that sample to the contact (≈ one
                    # cycle before the first cycle with the surface's push in it)
                    vv += G_MOON_MPS2 * max(0.0, (s.t_ns - self.period_ns - clean.t_ns) * 1e-9)
                return (vv, clean.vl, clean.rate_dps), s.t_ns
        clean = hist[max(0, len(hist) - 1 - self._td_run)]
        return (clean.vv, clean.vl, clean.rate_dps), None

    def _check_touchdown(self, t_ns: int, q_est: Quat, w_est: Vec3, powered: bool = False
                         ) -> bool:
        cfg = self.config
        nav = self.nav
        assert nav is not None
        f = norm(nav.sensed_accel_I)
        h = self.kf.h
        if powered:
            # Before the cut-offs: clearance at zero and no sink, persisting.
            cond = h < 0.05 and abs(self.kf.v) < 0.15 and self.slrf_valid_count >= 3
        else:
            cond = f > cfg.td_accel_mps2 and h < cfg.td_clearance_m
            p_T, v_T = self.nav_T(t_ns * 1e-9)
            self._store_air(v_T, w_est, t_ns, free_fall=True)
        self._td_run = self._td_run + 1 if cond else 0
        persist = cfg.td_persist_cycles if not powered else 10
        if self._td_run < persist:
            return False
        (vv, vl, rate), _ = self._airborne_sample(persist + _AIR_HISTORY_MARGIN)
        self._last_air = (vv, vl, rate)
        self.touchdown = {"t_ns": t_ns, "v_vertical_mps": vv, "v_lateral_mps": vl,
                          "rate_dps": rate}
        self.events.append(("TOUCHDOWN", {"v_vertical_mps": vv, "v_lateral_mps": vl,
                                          "rate_dps": rate}))
        self._set_phase(DescentPhase.LANDED, t_ns)
        return True

    # --- telemetry -----------------------------------------------------------------------------

    def telemetry(self, t_ns: int) -> dict[str, float | int | bool | str]:
        """The DESCENT packet's parameters (NaN where not defined)."""
        nav, moon = self.nav, self.moon
        alt = vh = vv = rng = math.nan
        if nav is not None and moon is not None:
            now = nav.t_s
            r_M = moon.to_M(nav.r, now)
            if self.terrain is not None:
                alt = self.terrain.altitude_M(r_M)
            elif self.target is not None:
                alt = norm(r_M) - R_MOON_M - self.target.elevation_m
            else:
                alt = norm(r_M) - R_MOON_M
            v_rel = moon.velocity_rel_I(nav.r, nav.v)
            u = unit(nav.r)
            vv = v_rel[0] * u[0] + v_rel[1] * u[1] + v_rel[2] * u[2]
            vh = math.sqrt(max(0.0, v_rel[0] ** 2 + v_rel[1] ** 2 + v_rel[2] ** 2 - vv * vv))
            if self.target is not None:
                s = self.target.r_M
                c = (r_M[0] * s[0] + r_M[1] * s[1] + r_M[2] * s[2]) / (norm(r_M) * norm(s))
                rng = R_MOON_M * math.acos(max(-1.0, min(1.0, c)))
        units = self.llrf.units
        act = units[self.llrf.active]
        return {
            "descent_phase": self.phase.value,
            "nav_alt_m": alt,
            "nav_vh_mps": vh,
            "nav_vv_mps": vv,
            "nav_range_to_target_m": rng,
            **self._nav_state_telemetry(),
            "t_go_s": self.t_go_s,
            "thrust_cmd_n": self.thrust_cmd_n,
            "prop_kg": self.propellant_kg,
            "llrf_active": self.llrf.active,
            "llrf_range_m": act.range_m,
            "llrf_valid": act.valid,
            "llrf1_healthy": bool(units[1].healthy),
            "llrf2_healthy": bool(units[2].healthy),
            "llrf1_bit_ok": units[1].bit_ok,
            "llrf2_bit_ok": units[2].bit_ok,
            "llrf1_residual_m": units[1].residual_m,
            "llrf2_residual_m": units[2].residual_m,
            "slrf_valid_count": self.slrf_valid_count,
            "tdd_alt_m": self.kf.h if self.kf.initialised else math.nan,
            "tdd_vv_mps": self.kf.v if self.kf.initialised else math.nan,
            "touchdown_detected": self.touchdown is not None,
            "predescent_steps": self.steps,
            **self._lds_telemetry(),
        }

    def _nav_state_telemetry(self) -> dict[str, float]:
        """The DESCENT packet's navigation state: inertial position (m) and velocity (m/s),
        frame I, and the mass estimate (kg); NaN before inertial navigation starts."""
        nav = self.nav
        r, v = (nav.r, nav.v) if nav is not None else ((math.nan,) * 3, (math.nan,) * 3)
        return {"nav_r_BM_I_x_m": r[0], "nav_r_BM_I_y_m": r[1], "nav_r_BM_I_z_m": r[2],
                "nav_v_BM_I_x_mps": v[0], "nav_v_BM_I_y_mps": v[1], "nav_v_BM_I_z_mps": v[2],
                "nav_mass_est_kg": self.mass_kg}

    def _lds_telemetry(self) -> dict[str, float | int | bool | str | bytes]:
        """The LDS / LDS_THUMB packets' parameters (issue 7)."""
        lds = self._lds_last
        spot = getattr(lds, "spot_rel_en_m", None) if lds is not None else None
        valid = bool(getattr(lds, "valid", False)) if lds is not None else False
        v = getattr(lds, "v_lateral_en_mps", (math.nan, math.nan)) if valid else (math.nan,
                                                                                 math.nan)
        out: dict[str, float | int | bool | str | bytes] = {
            "lds_source": self._lds_source, "lds_valid": valid,
            "lds_vel_e_mps": v[0], "lds_vel_n_mps": v[1],
            "lds_spot_e_m": spot[0] if spot is not None else math.nan,
            "lds_spot_n_m": spot[1] if spot is not None else math.nan,
            "lds_camera_active": 0, "lds1_healthy": True, "lds2_healthy": True}
        if self._lds_source == "CAMERAS":
            out.update(self.vision.telemetry())
        return out
