"""Flight software top level: sensor processing, estimation, navigation, guidance, modes, control.

One call of :meth:`FlightSoftware.step` per FSW cycle takes a
:class:`~onboard_sim.vehicle.SensorFrame` and returns the thruster commands for the next cycle
plus the onboard events.

Functions (paper, "GNC Architecture", "Orbital GNC", "Sensor operation plan"):

* Attitude determination: :class:`~onboard_sim.fsw.attitude_estimation.AttitudeMekf`, a
  multiplicative EKF propagating the IMU's integrated angles and fusing the SSU at 10 Hz, with
  gyro-bias states and the IMU-vs-SSU consistency check. SSU updates are disabled during the
  Δv sequencer's slews and burn and whenever the estimated rate exceeds
  ``ssu_rate_limit_dps`` (event SSU_UPDATES on each change).
* Navigation: :class:`OrbitNavigator`, the ground-uploaded state propagated with point-mass
  gravity (RK4 at the FSW rate) plus, during sequencer burns, the IMU's measured Δv (rotated
  with the attitude estimate), otherwise the Δv of the commanded RCT on-times (accelerometer
  bias would otherwise integrate into the orbit between burns).
* Guidance: Normal mode points the panel normal (+X) at the Sun (:func:`sun_pointing_target`);
  the Δv sequencer (:mod:`onboard_sim.fsw.dv_sequencer`) supplies slewing/burn references.
* Control: :mod:`onboard_sim.fsw.attitude_control`: Normal and Safe laws (deadband limit
  cycle) and the tracking law (PID + feed-forward) for the sequencer, all through PWPFM and the
  active outer block; block takeover when a thruster of the active block is declared failed,
  and the matched-thruster rule (a declared inner-ring failure also disables its opposite).
* Thruster FDIR (:mod:`onboard_sim.fsw.thruster_fdir`): each cycle the previous cycle's
  commands are checked against the RCT firing confirmations; a thruster commanded without
  firing (or firing without command) is declared failed autonomously, through the same path
  as a ground declaration (THRUSTER_DECLARED with ``autonomous`` and ``reason``).
* Propellant: book-keeping from commanded RCT on-times and main-engine valve time (it does not
  know about failed or stuck thrusters; the truth does). Firings (valve openings) and
  propellant are also counted per orbit (swept true anomaly of the onboard orbit ≥ 360°).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from ..actuators import G0_MPS2, ThrusterSpec
from ..dynamics import PointMassGravity, rk4_translational
from ..environment import R_MOON_M, in_moon_shadow, sun_direction_I
from ..errors import EXECUTION_ERROR, FSW_PRECONDITION_NOT_MET, CommandRejected
from ..frames import (
    Quat,
    Vec3,
    angle_between,
    cross,
    dcm_to_q,
    norm,
    q_conj,
    q_from_rotvec,
    q_mul,
    q_to_rotvec,
    rotate,
    rotate_inv,
    unit,
)
from ..vehicle import SensorFrame
from .attitude_control import (
    AttitudeController,
    NormalControlConfig,
    NormalPointingLaw,
    PwpfmParams,
    SafeControlConfig,
    SafeModeLaw,
    ThrusterAllocator,
    ThrusterCommand,
    TrackingControlConfig,
    TrackingLaw,
)
from .attitude_estimation import AttitudeMekf, MekfConfig
from .descent import DescentConfig, DescentGnc, DescentOutput, DescentPhase
from .dv_sequencer import DvCommand, DvSequencer, DvSequencerConfig, DvState, Reference
from .modes import FDIR_CHECKS, FdirConfig, Mode, ModeManager
from .thruster_checkout import ThrusterCheckout, ThrusterCheckoutConfig
from .thruster_fdir import GROUND, ThrusterFdirConfig, ThrusterMonitor

NOMINAL_INERTIA_B_KGM2: tuple[Vec3, Vec3, Vec3] = (
    (171.2, -2.2, 2.9), (-2.2, 182.9, -1.4), (2.9, -1.4, 205.7))
"""Inertia about the CoM the FSW assumes, body axes, kg m² (the vehicle's nominal value)."""


def _cut_held_thrusters(cmd: ThrusterCommand, held: Sequence[int], cut_ns: int) -> None:
    """Close the thrusters held on for a burn ``cut_ns`` into the cycle (the Δv cut-off cycle:
    the RCT assist stops with the main engine's valve)."""
    if not held:
        return
    held_set = set(held)
    sub = cmd.substep_ns
    sched = []
    for k, step in enumerate(cmd.schedule):
        t0 = k * sub
        keep = []
        for j, on in step:
            if j in held_set and on == sub:
                new_on = max(0, min(sub, cut_ns - t0))
                cmd.on_time_ns[j] -= on - new_on
                if new_on <= 0:
                    continue
                on = new_on
            keep.append((j, on))
        sched.append(tuple(keep))
    cmd.schedule = sched
    for j in held_set:
        if cmd.on_time_ns[j] <= 0:
            cmd.on_mask &= ~(1 << j)


class OrbitNavigator:
    """Onboard orbit: uploaded state propagated on point-mass gravity plus Δv.

    Args:
        r_BM_I_m: (3,) uploaded position, frame I, m.
        v_BM_I_mps: (3,) uploaded velocity, frame I, m/s.
    """

    def __init__(self, r_BM_I_m: Sequence[float], v_BM_I_mps: Sequence[float]) -> None:
        self.gravity = PointMassGravity()
        self.r: Vec3 = (float(r_BM_I_m[0]), float(r_BM_I_m[1]), float(r_BM_I_m[2]))
        self.v: Vec3 = (float(v_BM_I_mps[0]), float(v_BM_I_mps[1]), float(v_BM_I_mps[2]))

    def propagate(self, dt_s: float, t_s: float, dv_I: Sequence[float]) -> None:
        """Advance by ``dt_s`` and add an impulsive ΔV (frame I, m/s) at the end."""
        self.r, v = rk4_translational(self.r, self.v, dt_s, t_s, self.gravity)
        self.v = (v[0] + dv_I[0], v[1] + dv_I[1], v[2] + dv_I[2])

    @property
    def altitude_m(self) -> float:
        """Altitude above the mean lunar radius, m."""
        return norm(self.r) - R_MOON_M

    @property
    def anomaly_rate_rps(self) -> float:
        """Angular rate of the position vector, ``|r × v| / |r|²``, rad/s."""
        r, v = self.r, self.v
        h = cross(r, v)
        return norm(h) / (r[0] * r[0] + r[1] * r[1] + r[2] * r[2])


def sun_pointing_target(sun_I: Sequence[float], panel_normal_B: Sequence[float] = (1.0, 0.0, 0.0)
                        ) -> Quat:
    """Target attitude with the panel normal (+X) on the Sun.

    The rotation about the Sun line puts body +Z as close as possible to inertial +Z (EME2000
    north); the Sun is never within 66° of it, so the frame is well defined.

    Args:
        sun_I: (3,) unit Sun direction, frame I.
        panel_normal_B: Must be +X in this version (other normals raise ValueError).

    Returns:
        q_TI, orientation of the target frame in I.
    """
    if tuple(panel_normal_B) != (1.0, 0.0, 0.0):
        raise ValueError("sun_pointing_target supports panel normal +X only in this version")
    x = unit(sun_I)
    k = (0.0, 0.0, 1.0)
    kd = x[2]
    z = unit((k[0] - kd * x[0], k[1] - kd * x[1], k[2] - kd * x[2]))
    y = cross(z, x)
    # Columns are the target axes in I.
    return dcm_to_q(((x[0], y[0], z[0]), (x[1], y[1], z[1]), (x[2], y[2], z[2])))


class FiringStats:
    """Thruster firings (valve openings) and propellant, per orbit of the onboard orbit.

    A firing is a run of consecutive physics sub-steps in which a thruster has on-time (a
    thruster held on across cycles counts once). The orbit rolls over when the onboard orbit
    has swept 360° of true anomaly since the last rollover.
    """

    def __init__(self) -> None:
        self.firings = 0
        self.propellant_kg = 0.0
        self.last_firings = 0
        self.last_propellant_kg = 0.0
        self.orbits_completed = 0
        self.swept_rad = 0.0
        self._open_mask = 0

    def add(self, cmd: ThrusterCommand, propellant_kg: float, dtheta_rad: float) -> None:
        """Account one cycle: its commands, propellant used and anomaly swept."""
        if cmd.on_mask or self._open_mask:
            prev = self._open_mask
            n = 0
            last_step = None
            m = 0
            for step in cmd.schedule:
                if step is not last_step:   # a constant cycle repeats one tuple object
                    last_step = step
                    m = 0
                    for j, _ in step:
                        m |= 1 << j
                n += (m & ~prev).bit_count()
                prev = m
            self._open_mask = prev
            self.firings += n
        self.propellant_kg += propellant_kg
        self.swept_rad += dtheta_rad
        if self.swept_rad >= 2.0 * math.pi:
            self.swept_rad -= 2.0 * math.pi
            self.last_firings, self.last_propellant_kg = self.firings, self.propellant_kg
            self.firings, self.propellant_kg = 0, 0.0
            self.orbits_completed += 1


@dataclass
class FswConfig:
    """Every tunable of the flight software.

    Attributes:
        fdir: FDIR thresholds and enables.
        normal: Normal-mode control law.
        safe: Safe-mode control law.
        pwpfm: Modulator parameters of the Normal and Safe laws.
        tracking: Tracking law of the Δv sequencer (with its own modulator).
        estimator: Attitude MEKF.
        dv: Δv sequencer.
        descent: Descent GNC (issue 4).
        panel_normal_B: (3,) solar-panel normal, body axes.
        dry_mass_kg: Dry mass the FSW assumes, kg.
        inertia_B_kgm2: Inertia the FSW assumes, body axes, kg m² (rows).
        main_engine_thrust_n: Nominal main-engine thrust along +Z_B, N (paper: 460 N).
        main_engine_isp_s: Nominal main-engine specific impulse, s.
        inner_assist_main: During MAIN burns, also hold the inner RCT ring on.
        normal_entry_max_rate_dps: NORMAL is refused above this estimated rate, deg/s.
        target_update_s: The Sun-pointing target is recomputed this often, s.
        ssu_rate_limit_dps: SSU updates are disabled above this estimated rate and enabled
            again below 80 % of it, deg/s.
        sun_check_cone_deg: During a Δv sequence the Sun check runs only while the reference
            attitude puts the Sun within this angle of the panel normal (inside the CASS
            Sun-vector cone), deg.
        thruster_fdir: Thruster failure detection from the firing confirmations.
        thruster_checkout: Pulses of the pre-descent RCT checkout (THR_CHECKOUT).
    """

    fdir: FdirConfig = field(default_factory=FdirConfig)
    normal: NormalControlConfig = field(default_factory=NormalControlConfig)
    safe: SafeControlConfig = field(default_factory=SafeControlConfig)
    pwpfm: PwpfmParams = field(default_factory=PwpfmParams)
    tracking: TrackingControlConfig = field(default_factory=TrackingControlConfig)
    estimator: MekfConfig = field(default_factory=MekfConfig)
    dv: DvSequencerConfig = field(default_factory=DvSequencerConfig)
    descent: DescentConfig = field(default_factory=DescentConfig)
    panel_normal_B: Vec3 = (1.0, 0.0, 0.0)
    dry_mass_kg: float = 210.0
    inertia_B_kgm2: tuple[Vec3, Vec3, Vec3] = NOMINAL_INERTIA_B_KGM2
    main_engine_thrust_n: float = 460.0
    main_engine_isp_s: float = 315.0
    inner_assist_main: bool = False
    normal_entry_max_rate_dps: float = 1.0
    target_update_s: float = 10.0
    ssu_rate_limit_dps: float = 1.0
    sun_check_cone_deg: float = 45.0
    thruster_fdir: ThrusterFdirConfig = field(default_factory=ThrusterFdirConfig)
    thruster_checkout: ThrusterCheckoutConfig = field(default_factory=ThrusterCheckoutConfig)


Event = tuple[str, dict]


class FlightSoftware:
    """The lander's GNC flight software for the orbital segment.

    Args:
        config: Tunables.
        thrusters: RCT layout as the FSW knows it.
        cass_boresights_B: CASS head boresights (FSW's knowledge of the mounting).
        cass_threshold: Head current counted as lit.
        fsw_period_ns: FSW cycle, ns.
        physics_period_ns: Physics period = PWPFM sub-step, ns.
        epoch_ns: Unix-epoch ns of simulation time 0 (onboard time reference).
        mode: Initial mode.
        nav_r_I_m, nav_v_I_mps: Uploaded orbit state at time 0.
        fuel_kg: Propellant estimate at time 0, kg.
    """

    def __init__(self, config: FswConfig, thrusters: Sequence[ThrusterSpec],
                 cass_boresights_B: Sequence[Sequence[float]], cass_threshold: float,
                 fsw_period_ns: int, physics_period_ns: int, epoch_ns: int, mode: Mode,
                 nav_r_I_m: Sequence[float], nav_v_I_mps: Sequence[float],
                 fuel_kg: float) -> None:
        self.config = config
        self.thrusters = tuple(thrusters)
        self.period_ns = int(fsw_period_ns)
        self.dt_s = self.period_ns * 1e-9
        self.epoch_ns = int(epoch_ns)
        self.n_sub = self.period_ns // int(physics_period_ns)
        self.cass_threshold = cass_threshold
        self.modes = ModeManager(config.fdir, mode, self.period_ns)
        self.estimator = AttitudeMekf(config.estimator)
        self.nav = OrbitNavigator(nav_r_I_m, nav_v_I_mps)
        self.fuel_kg = float(fuel_kg)
        self.allocator = ThrusterAllocator(self.thrusters)
        n_thr = len(self.thrusters)
        self.controller = AttitudeController(self.allocator, config.pwpfm, self.n_sub,
                                             int(physics_period_ns), n_thr)
        self.normal_law = NormalPointingLaw(self.controller, config.normal)
        self.safe_law = SafeModeLaw(self.controller, config.safe, config.panel_normal_B,
                                    cass_boresights_B)
        self.tracking_controller = AttitudeController(
            self.allocator, config.tracking.pwpfm, self.n_sub, int(physics_period_ns), n_thr)
        self.tracking_law = TrackingLaw(self.tracking_controller, config.tracking,
                                        config.inertia_B_kgm2, self.dt_s)
        self.sequencer = DvSequencer(config.dv, self.period_ns)
        self.descent = DescentGnc(config.descent, self.thrusters, self.period_ns, self.n_sub,
                                  self.epoch_ns)
        self._ssu_commanded = True
        self._quiet_prev = True
        self.firing_stats = FiringStats()
        self.declared_failed: set[int] = set()
        self.thruster_monitor = ThrusterMonitor(config.thruster_fdir, n_thr)
        self.thr_checkout = ThrusterCheckout(config.thruster_checkout, int(physics_period_ns))
        self._pending_events: list[Event] = []
        self._mdot = [s.thrust_n / (s.isp_s * G0_MPS2) for s in self.thrusters]
        self._me_mdot = config.main_engine_thrust_n / (config.main_engine_isp_s * G0_MPS2)
        # Cycle outputs kept for telemetry and for command preconditions.
        self.t_ns = 0
        self.cycles = 0
        self.last_command = ThrusterCommand.off(self.n_sub, int(physics_period_ns), n_thr)
        self.rate_B_rps: Vec3 = (0.0, 0.0, 0.0)
        self.sun_B: Vec3 | None = None
        self.sun_valid_prev = True
        self.sun_angle_rad = math.nan
        self.att_err_rad = math.nan
        self.eclipse_predicted = False
        self.star_valid = False
        self.ssu_enabled = True
        self.solar_power_w = math.nan  # measured values are unknown before the first cycle
        self.battery_soc_pct = math.nan
        self.mass_est_kg = config.dry_mass_kg + self.fuel_kg
        self.target_q_BI: Quat | None = None
        """Attitude the control law steered to in the latest cycle: the Δv sequencer's
        reference, else the Sun-pointing target in NORMAL; None in SAFE and RATE_SAFE."""
        self.dv_source = "NONE"
        """Where the latest Δv increment came from: "IMU", "COMMANDED" or "NONE"."""
        self._mass_acc_kg: float | None = None
        self._cons_reported = False
        self._ssu_rate_ok = True
        self._tracking = False
        self._thrust_prev = False
        self._ref_q: Quat | None = None
        self._ref_err_rad = math.nan
        self._prev_raw_rate: Vec3 | None = None
        self._star_stamp: int | None = None
        self._target_q: Quat | None = None
        self._target_ns = -1
        self._sun_cache: tuple[int, Vec3] | None = None

    # --- ground commands ---------------------------------------------------------------------

    @property
    def mode(self) -> Mode:
        """Current GNC mode."""
        return self.modes.mode

    def request_mode(self, mode: str) -> None:
        """Ground-commanded transition, applied now; MODE_CHANGE is reported next cycle.

        Requesting the current mode is accepted and changes nothing. Leaving NORMAL aborts a
        Δv sequence in progress (DV_ABORTED reason MODE_CHANGE).

        Raises:
            CommandRejected: 0x0502 for an unknown mode name or DESCENT / LANDED (entered by
                DESCENT_ENTER and by touchdown, not by a mode request); 0x0501 when NORMAL is
                requested and the estimate is not valid, the rates are high, or (with FDIR
                SUN_SAFE on) the CASS does not see the Sun within the deviation threshold, and
                for any request in DESCENT or LANDED.
        """
        try:
            target = Mode(mode)
        except ValueError:
            raise CommandRejected(EXECUTION_ERROR, f"unknown mode {mode!r}; use one of "
                                  f"{', '.join(m.value for m in Mode)}") from None
        current = self.modes.mode
        if target is current:
            return
        if target is Mode.DESCENT:
            # Not a mode a mode request can name (an argument outside what it accepts).
            raise CommandRejected(EXECUTION_ERROR, (
                "Descent mode is entered with DESCENT_ARM then DESCENT_ENTER (both critical), "
                "not by a mode request"))
        if target is Mode.LANDED:
            raise CommandRejected(EXECUTION_ERROR, (
                "LANDED is entered autonomously at touchdown detection, not by a mode request"))
        if current in (Mode.DESCENT, Mode.LANDED):
            raise CommandRejected(FSW_PRECONDITION_NOT_MET, (
                f"the vehicle is in {current.value}: the descent is autonomous and has no "
                "commanded way out"))
        if target is Mode.NORMAL:
            self._check_normal_entry()
        self._pending_events.append(("MODE_CHANGE", {"from_mode": current.value,
                                                     "to_mode": target.value,
                                                     "autonomous": False}))
        self._enter(target, autonomous=False)

    def _check_normal_entry(self) -> None:
        cfg = self.config
        if not self.estimator.valid(self.t_ns):
            raise CommandRejected(FSW_PRECONDITION_NOT_MET, (
                "NORMAL needs a valid attitude estimate, but the star sensor has not given an "
                f"attitude in the last {cfg.estimator.star_timeout_s:g} s; wait for star-sensor "
                "tracking (rates below 2 deg/s, Sun and Moon out of its field of view)"))
        rate = math.degrees(norm(self.rate_B_rps))
        if rate > cfg.normal_entry_max_rate_dps:
            raise CommandRejected(FSW_PRECONDITION_NOT_MET, (
                f"NORMAL needs body rates below {cfg.normal_entry_max_rate_dps:g} deg/s, "
                f"estimated {rate:.2f} deg/s; command SAFE first to damp the rates"))
        if cfg.fdir.sun_safe_enabled:
            lim = cfg.fdir.sun_deviation_deg
            if self.sun_B is None or math.degrees(self.sun_angle_rad) > lim:
                seen = ("no Sun on the CASS" if self.sun_B is None else
                        f"Sun at {math.degrees(self.sun_angle_rad):.1f} deg")
                raise CommandRejected(FSW_PRECONDITION_NOT_MET, (
                    f"NORMAL needs the Sun within {lim:g} deg of the panel normal while FDIR "
                    f"SUN_SAFE is enabled ({seen}); wait for Safe mode to acquire the Sun, or "
                    "disable FDIR SUN_SAFE"))

    def set_fdir(self, check: str, enabled: bool) -> None:
        """Enable or disable an FDIR check (``SUN_SAFE`` or ``RATE_SAFE``).

        Raises:
            CommandRejected: 0x0502 for an unknown check name.
        """
        try:
            self.modes.set_fdir(check, enabled)
        except KeyError:
            raise CommandRejected(EXECUTION_ERROR, f"unknown FDIR check {check!r}; use one of "
                                  f"{', '.join(FDIR_CHECKS)}") from None

    def select_thruster_block(self, block: int) -> None:
        """Use outer RCT block 1 or 2 for attitude control (BLOCK_SWITCH when it changes).

        Raises:
            CommandRejected: 0x0502 if ``block`` is not 1 or 2; 0x0501 if a thruster of that
                block is declared failed.
        """
        if block not in (1, 2):
            raise CommandRejected(EXECUTION_ERROR, f"thruster block must be 1 or 2, got {block!r}")
        bad = sorted(j for j in self.allocator.blocks[block] if j in self.declared_failed)
        if bad:
            raise CommandRejected(FSW_PRECONDITION_NOT_MET, (
                f"block {block} has thruster(s) {', '.join(str(j) for j in bad)} declared "
                "failed; clear the declaration first if the thruster is healthy"))
        self._set_block(block)

    def _set_block(self, block: int) -> None:
        if block != self.allocator.block:
            self._pending_events.append(("BLOCK_SWITCH", {"to_block": block}))
        self.allocator.set_block(block)
        self.controller.reset()
        self.tracking_controller.reset()

    def declare_thruster_failed(self, index: int, failed: bool) -> None:
        """Ground declaration of a thruster failure (or its clearance).

        A failed thruster of the active outer block hands attitude control to the other block
        (BLOCK_SWITCH), if that block has no declared failure. A failed inner-ring thruster and
        its matched (opposite) partner are no longer used for Δv (paper, "Actuator failure
        scenarios"). Clearing a declaration does not switch back; it restarts the thruster's
        FDIR counts.

        Raises:
            CommandRejected: 0x0502 for an index outside 0..15 or a non-boolean flag.
        """
        n = len(self.thrusters)
        if not isinstance(index, int) or isinstance(index, bool) or not 0 <= index < n:
            raise CommandRejected(EXECUTION_ERROR, f"thruster index must be 0..{n - 1}, "
                                  f"got {index!r}")
        if not isinstance(failed, bool):
            raise CommandRejected(EXECUTION_ERROR, f"failed must be true or false, got "
                                  f"{failed!r}")
        self._declare(index, failed, autonomous=False, reason=GROUND)
        if not failed:
            self.thruster_monitor.reset(index)

    def _declare(self, index: int, failed: bool, autonomous: bool, reason: str) -> None:
        # The one declaration path of the ground and of the thruster FDIR.
        if failed:
            self.declared_failed.add(index)
        else:
            self.declared_failed.discard(index)
        self._pending_events.append(("THRUSTER_DECLARED", {
            "index": index, "failed": failed, "autonomous": autonomous, "reason": reason}))
        block = self.thrusters[index].block
        if failed and block == self.allocator.block:
            other = 3 - block
            if not any(j in self.declared_failed for j in self.allocator.blocks[other]):
                self._set_block(other)

    def inner_dv_thrusters(self) -> tuple[int, ...]:
        """Inner-ring thrusters usable for Δv: declared failures and their partners excluded."""
        off = set(self.declared_failed)
        for j in self.declared_failed:
            p = self.thrusters[j].partner
            if self.thrusters[j].block == 0 and p >= 0:
                off.add(p)
        return tuple(s.index for s in self.thrusters if s.block == 0 and s.index not in off)

    def thruster_checkout(self) -> None:
        """Test-fire every RCT not declared failed, one at a time, holding attitude on the
        active block; the thruster FDIR declares those that do not confirm (NO_FIRING). Event
        THR_CHECKOUT {tested_mask, failed_mask, aborted} at the end (about 1 s per thruster;
        see :mod:`onboard_sim.fsw.thruster_checkout`).

        Raises:
            CommandRejected: 0x0501 outside NORMAL, during a Δv sequence, once the burn-start
                hold or the descent arm is in place, or while a checkout runs.
        """
        desc = self.descent
        if (self.modes.mode is not Mode.NORMAL or self.sequencer.active or desc.holding
                or desc.armed or self.thr_checkout.active):
            raise CommandRejected(FSW_PRECONDITION_NOT_MET, (
                "the RCT checkout runs in NORMAL mode with no Δv sequence, burn-start hold, "
                f"descent arm or checkout in progress (now {self.modes.mode.value}, sequencer "
                f"{self.sequencer.state.value}); run it before ORIENT_BURN_START"))
        todo = [j for j in range(len(self.thrusters)) if j not in self.declared_failed]
        self.thr_checkout.start(todo, self.estimator.q_BI)

    def upload_nav_state(self, r_BM_I_m: Sequence[float], v_BM_I_mps: Sequence[float]) -> None:
        """Replace the onboard orbit by a ground-determined state valid now."""
        self.nav = OrbitNavigator(r_BM_I_m, v_BM_I_mps)

    # --- Δv sequencer commands ---------------------------------------------------------------

    def configure_dv(self, *, engine: str, dv_mps: float, dir_I: Sequence[float],
                     end_mode: str, max_duration_s: float, settle_s: float,
                     attitude_ref: str) -> None:
        """Configure the next burn (see :meth:`DvSequencer.configure`)."""
        try:
            d = tuple(float(c) for c in dir_I)
            if len(d) != 3:
                raise ValueError
            cmd = DvCommand(str(engine), float(dv_mps), (d[0], d[1], d[2]), str(end_mode),
                            float(max_duration_s), float(settle_s), str(attitude_ref))
        except (TypeError, ValueError):
            raise CommandRejected(EXECUTION_ERROR, (
                "Δv configuration needs numbers for dv_mps, max_duration_s, settle_s and three "
                "numbers for dir_I")) from None
        self.sequencer.configure(cmd)

    def load_profile_point(self, index: int, t_s: float, q_BI: Sequence[float]) -> None:
        """Store one point of the burn attitude profile (t_s from ignition)."""
        self.sequencer.load_profile_point(index, t_s, q_BI)

    def clear_profile(self) -> None:
        """Empty the burn attitude profile."""
        self.sequencer.clear_profile()

    def start_dv(self, start_obt_ns: int) -> None:
        """Arm the configured burn for ignition at onboard time ``start_obt_ns`` (Unix ns).

        Raises:
            CommandRejected: 0x0501 outside NORMAL mode, without a configuration, or when the
                start leaves too little time for the forward slew and settle.
        """
        if self.modes.mode is not Mode.NORMAL:
            raise CommandRejected(FSW_PRECONDITION_NOT_MET, (
                f"a Δv sequence starts from NORMAL mode only (now {self.modes.mode.value}); "
                "recover NORMAL first"))
        sun_I = self._sun_I(self.t_ns)
        self.sequencer.start(int(start_obt_ns) - self.epoch_ns, self.t_ns,
                             self._target(self.t_ns, sun_I), sun_I)

    def abort_dv(self) -> None:
        """Abort the Δv sequence in progress: engine off, back to Sun pointing."""
        self.sequencer.abort("COMMAND")

    # --- pre-descent sequence and descent (issue 4) ----------------------------------------

    def load_od_state(self, r_BM_I_m: Sequence[float], v_BM_I_mps: Sequence[float],
                      epoch_obt_ns: int) -> None:
        """Load the ground OD state (frame I, m, m/s) valid at onboard time ``epoch_obt_ns``
        (Unix ns) and start inertial navigation at that epoch: a past epoch is propagated to
        now on the onboard gravity model, a future one starts navigation when the clock gets
        there (step OD_LOADED).

        Raises:
            CommandRejected: 0x0502 for a non-finite state, one below the surface or an epoch
                more than 2 h old; 0x0501 once the descent has been entered.
        """
        self.descent.load_od_state(r_BM_I_m, v_BM_I_mps, int(epoch_obt_ns), self.t_ns)

    def set_ssu_updates(self, enabled: bool) -> None:
        """Enable or disable star-sensor updates of the attitude filter (disabled: step
        SSU_DISABLED). The rate gate and the Δv sequencer can still suspend them when enabled.
        """
        self._ssu_commanded = bool(enabled)
        self.descent.ssu_disabled(not enabled)

    def load_braking_row(self, index: int, t_s: float, pitch_deg: float,
                         thrust_n: float) -> None:
        """Stage braking-profile row ``index`` (time from PDI s, pitch deg, total thrust N).

        Raises:
            CommandRejected: 0x0502 for an index outside 0..63 or a non-finite value; 0x0501
                once the descent has been entered.
        """
        self.descent.load_braking_row(index, t_s, pitch_deg, thrust_n)

    def commit_braking_profile(self, n_rows: int, crc32: int, pdi_obt_ns: int) -> None:
        """Commit rows 0..n_rows−1 with their CRC-32 (``groundops.braking.pack_table`` layout)
        and the PDI time (onboard Unix ns). Event BRAKING_PROFILE {rows, crc_ok}; step
        BRAKING_PROFILE.

        Raises:
            CommandRejected: 0x0502 for a size above 64, gaps, a row count that differs from
                the rows loaded, bad times, pitch or thrust, a CRC mismatch or a PDI in the past.
        """
        self.descent.commit_braking_profile(n_rows, crc32, int(pdi_obt_ns), self.t_ns)

    def orient_burn_start(self) -> None:
        """Slew to the attitude of profile row 0 at the predicted PDI state and hold it (step
        BURN_ATTITUDE once reached within 1°).

        Raises:
            CommandRejected: 0x0501 outside NORMAL, during a Δv sequence, or without navigation
                or a committed profile.
        """
        if self.modes.mode is not Mode.NORMAL or self.sequencer.active:
            raise CommandRejected(FSW_PRECONDITION_NOT_MET, (
                "the burn-start slew runs in NORMAL mode with no Δv sequence in progress (now "
                f"{self.modes.mode.value}, sequencer {self.sequencer.state.value})"))
        self.descent.orient_burn_start(self.t_ns, self.estimator.q_BI, self._sun_I(self.t_ns))

    def set_landing_target(self, lat_deg: float, lon_deg: float, elevation_m: float) -> None:
        """Landing target, Moon-fixed (latitude, east longitude deg, elevation m above the
        1737.4 km sphere); step LANDING_TARGET.

        Raises:
            CommandRejected: 0x0502 for values out of range; 0x0501 once the descent has been
                entered.
        """
        self.descent.set_landing_target(lat_deg, lon_deg, elevation_m)

    def load_terrain_model(self, model_id: int, crc32: int) -> None:
        """Activate onboard terrain model ``model_id`` for LLRF aiding if its CRC-32 matches
        (model 0: the sphere at the target elevation; 1, 2: coarse copies of the site DEM,
        :data:`onboard_sim.terrain.ONBOARD_TERRAIN_MODELS`); step TERRAIN_MODEL.

        Raises:
            CommandRejected: 0x0502 for an unknown model or a CRC mismatch; 0x0501 for model 0
                without a landing target or once the descent has been entered.
        """
        self.descent.load_terrain_model(model_id, crc32)

    def llrf_power(self, index: int, on: bool) -> None:
        """Record LLRF ``index`` (1, 2) power (the facade switches the unit); step LLRF_POWER
        when the active unit is on.

        Raises:
            CommandRejected: 0x0502 for an index other than 1 or 2.
        """
        self.descent.llrf_power(index, on)

    def llrf_checkout(self, index: int) -> None:
        """PSPO checkout of LLRF ``index``: over the next 10 s its samples are compared with the
        ranges predicted from navigation and the terrain model; event LLRF_CHECKOUT {index,
        healthy, residual_m} (see :mod:`onboard_sim.fsw.predescent`).

        Raises:
            CommandRejected: 0x0501 without navigation, terrain model or power; 0x0502 for an
                index other than 1 or 2.
        """
        self.descent.llrf_checkout(index, self.t_ns)

    def select_llrf(self, index: int) -> None:
        """Make LLRF ``index`` the one navigation uses (also during the descent: the
        contingency); event LLRF_SELECTED, step LLRF_SELECTED.

        Raises:
            CommandRejected: 0x0502 for an index other than 1 or 2.
        """
        self.descent.select_llrf(index)

    def arm_descent(self) -> None:
        """Arm the descent; every pre-descent step must be done (step ARMED).

        Raises:
            CommandRejected: 0x0501 naming the steps not done, or outside NORMAL.
        """
        if self.modes.mode is not Mode.NORMAL:
            raise CommandRejected(FSW_PRECONDITION_NOT_MET, (
                f"the descent is armed from NORMAL mode (now {self.modes.mode.value})"))
        self.descent.arm()

    def enter_descent(self) -> None:
        """Enter Descent mode: hold the burn-start attitude, ignite at the profile's PDI time
        and fly Braking, Approach, Turn and Terminal Descent to touchdown (mode LANDED).

        Raises:
            CommandRejected: 0x0501 when not armed, outside NORMAL, during a Δv sequence, or
                when the PDI time has passed.
        """
        if self.modes.mode is not Mode.NORMAL or self.sequencer.active:
            raise CommandRejected(FSW_PRECONDITION_NOT_MET, (
                "Descent mode is entered from NORMAL with no Δv sequence in progress (now "
                f"{self.modes.mode.value}, sequencer {self.sequencer.state.value})"))
        self.descent.enter(self.t_ns)
        self._pending_events.append(("MODE_CHANGE", {"from_mode": Mode.NORMAL.value,
                                                     "to_mode": Mode.DESCENT.value,
                                                     "autonomous": False}))
        self._enter(Mode.DESCENT, autonomous=False)

    def _inner_pairs(self) -> list[tuple[int, int]]:
        usable = set(self.inner_dv_thrusters())
        return [(j, self.thrusters[j].partner) for j in sorted(usable)
                if j < self.thrusters[j].partner and self.thrusters[j].partner in usable]

    def _passive_block(self) -> tuple[int, ...]:
        other = self.allocator.blocks[3 - self.allocator.block]
        if any(j in self.declared_failed for j in other):
            return ()
        return other

    def _descent_command(self, out: DescentOutput, q_est: Quat, w: Vec3) -> ThrusterCommand:
        """Tracking law towards the descent reference plus the thrust allocation."""
        sub = self.controller.substep_ns
        n_thr = len(self.thrusters)
        if out.all_off:
            self._tracking = False
            self.att_err_rad = math.nan
            return ThrusterCommand.off(self.n_sub, sub, n_thr)
        ref = out.ref
        if not self._tracking:
            self._tracking = True
            self.tracking_law.reset()
        q_RB = q_mul(q_conj(q_est), ref.q_RI)
        e = q_to_rotvec(q_RB)
        w_ref = rotate(q_RB, ref.w_R)
        J = self.tracking_law.J
        jw = (J[0][0] * w[0] + J[0][1] * w[1] + J[0][2] * w[2],
              J[1][0] * w[0] + J[1][1] * w[1] + J[1][2] * w[2],
              J[2][0] * w[0] + J[2][1] * w[1] + J[2][2] * w[2])
        tff = cross(w, jw)
        self._ref_q = ref.q_RI
        self._ref_err_rad = norm(e)
        self.att_err_rad = self._ref_err_rad
        if self._thrust_prev and not out.me_on and self.descent.phase is DescentPhase.TURN:
            self.tracking_law.integral = [0.0, 0.0, 0.0]   # main engine off: its torque is gone
        self._thrust_prev = out.me_on
        cmd = self.tracking_law.command(
            e, (w[0] - w_ref[0], w[1] - w_ref[1], w[2] - w_ref[2]), tff,
            integrate=ref.integrate, off_mod=out.off_mod, always_on=out.always_on,
            main_engine_on=out.me_on)
        if out.pulses:
            sched = [list(step) for step in cmd.schedule]
            for j, first, k in out.pulses:
                for i in range(first, min(self.n_sub, first + k)):
                    sched[i].append((j, sub))
                cmd.on_time_ns[j] += k * sub
                cmd.on_mask |= 1 << j
            cmd.schedule = [tuple(step) for step in sched]
        return cmd

    def _enter(self, mode: Mode, autonomous: bool) -> None:
        self.modes.enter(mode)
        self.controller.reset()
        if mode is Mode.SAFE:
            self.safe_law.reset()
        if mode is not Mode.NORMAL and self.sequencer.active:
            self.sequencer.abort("MODE_CHANGE" if not autonomous else
                                 "SUN_LOST" if mode is Mode.SAFE else "HIGH_RATE")

    # --- the cycle ---------------------------------------------------------------------------

    def step(self, sensors: SensorFrame) -> tuple[ThrusterCommand, list[Event]]:
        """Run one FSW cycle.

        Args:
            sensors: Sensor outputs sampled at the start of the cycle.

        Returns:
            (thruster commands for the coming cycle, onboard events in order).
        """
        cfg = self.config
        seq = self.sequencer
        confirm = getattr(sensors, "rct_confirm_mask", None)
        if confirm is not None and self.cycles:
            # The previous cycle's commands against its firing confirmations; a declaration
            # takes effect in this cycle's control.
            for j, reason in self.thruster_monitor.update(self.last_command.on_time_ns, confirm,
                                                          self.declared_failed):
                self._declare(j, True, autonomous=True, reason=reason)
        events = self._pending_events
        self._pending_events = []
        if seq.events:
            events.extend(seq.events)
            seq.events = []
        t_ns = sensors.t_ns
        self.t_ns = t_ns
        dt = self.dt_s
        # --- IMU: integrated angle (or rate × dt) and Δv over the previous cycle
        est = self.estimator
        imu = getattr(sensors, "imu", None)
        raw = sensors.gyro_rate_B_rps
        dv_B: Vec3 | None = None
        if imu is not None:
            dt_imu = imu.dt_s if imu.dt_s > 0.0 else dt
            dth = imu.dtheta_B_rad
            raw = (dth[0] / dt_imu, dth[1] / dt_imu, dth[2] / dt_imu)
            dv_B = imu.dv_B_mps
        elif raw is not None:
            dt_imu = dt
            p = self._prev_raw_rate if self._prev_raw_rate is not None else raw
            # Trapezoidal rate over the cycle (second-order accurate for smooth motion).
            dth = ((p[0] + raw[0]) * 0.5 * dt, (p[1] + raw[1]) * 0.5 * dt,
                   (p[2] + raw[2]) * 0.5 * dt)
        else:
            dt_imu, dth = dt, None
        if self.cycles:
            est.propagate(dth, dt_imu)
        self._prev_raw_rate = raw
        if dth is None and seq.active:
            seq.abort("FAULT")   # IMU lost: no rates, no Δv, the sequence cannot go on
        w = est.rate(raw)
        self.rate_B_rps = w
        # --- SSU: consistency check always, updates only when enabled. A reading is used once
        # (the SSU samples on its own grid and repeats between samples); one taken before this
        # cycle is brought to the cycle time with the measured rate.
        star = sensors.star
        star_q = star.q_BI
        self.star_valid = star_q is not None
        stamp = getattr(star, "t_ns", None)
        if star_q is not None and stamp is not None:
            if stamp == self._star_stamp:
                star_q = None
            else:
                self._star_stamp = stamp
                age = (t_ns - stamp) * 1e-9
                if age > 0.0:
                    star_q = q_mul(star_q, q_from_rotvec((w[0] * age, w[1] * age, w[2] * age)))
        desc = self.descent
        manoeuvre = (seq.state in (DvState.FWD_SLEW, DvState.BURN, DvState.REV_SLEW)
                     or self.modes.mode is Mode.DESCENT)
        # Rate gate with hysteresis (off above the limit, on again below 80 % of it).
        lim = math.radians(cfg.ssu_rate_limit_dps) * (1.0 if self._ssu_rate_ok else 0.8)
        self._ssu_rate_ok = norm(w) <= lim
        enabled = self._ssu_commanded and not manoeuvre and self._ssu_rate_ok
        if enabled != self.ssu_enabled:
            self.ssu_enabled = enabled
            events.append(("SSU_UPDATES", {"enabled": enabled}))
        cons = est.check_consistency(star_q)
        if est.inconsistent and not self._cons_reported:
            events.append(("ATT_CONSISTENCY", {"angle_deg": math.degrees(cons)}))
            self._cons_reported = True
        elif self._cons_reported and cons <= math.radians(cfg.estimator.consistency_deg):
            self._cons_reported = False
        if star_q is not None and (enabled or not est.initialised):
            est.update(star_q, t_ns)
        # --- CASS
        cass = sensors.cass
        self.sun_B = cass.sun_B
        self.sun_angle_rad = (angle_between(cfg.panel_normal_B, cass.sun_B)
                              if cass.sun_B is not None else math.nan)
        self.solar_power_w = sensors.solar_power_w
        self.battery_soc_pct = sensors.battery_soc_pct
        sun_valid = cass.sun_B is not None
        if sun_valid != self.sun_valid_prev:
            events.append(("SUN_ACQUIRED", {}) if sun_valid else ("SUN_LOST", {}))
            self.sun_valid_prev = sun_valid
        # --- Δv over the previous cycle: IMU when it gives one, else commanded thrust
        last = self.last_command
        last_force_B = self._commanded_force_B(last)
        cmd_dv_B = self._commanded_dv_B(last, last_force_B)
        thrusting = seq.state is DvState.BURN or (seq.state is DvState.REV_SLEW
                                                  and seq.slew is None)
        if dv_B is not None:
            dv_inc_B, self.dv_source = dv_B, "IMU"
        else:
            dv_inc_B, self.dv_source = cmd_dv_B, "COMMANDED"
        # --- navigation (measured Δv only while thrusting; commanded otherwise)
        sun_I = self._sun_I(t_ns)
        nav_dv_B = dv_inc_B if thrusting else cmd_dv_B
        quiet = not (last.on_mask or last.main_engine_on)
        desc.navigate(t_ns, est.q_BI, dth if imu is not None else None, dv_B,
                      quiet and self._quiet_prev, sensors, self.fuel_kg,
                      last_force_B, last.main_engine_on)
        self._quiet_prev = quiet
        if desc.nav is not None:
            # Inertial navigation (pre-descent onwards) replaces the orbit propagator.
            self.nav.r, self.nav.v = desc.nav.r, desc.nav.v
        elif self.cycles:
            dv_I = rotate(est.q_BI, nav_dv_B) if (nav_dv_B[0] or nav_dv_B[1] or nav_dv_B[2]) \
                else (0.0, 0.0, 0.0)
            self.nav.propagate(dt, (t_ns - self.period_ns) * 1e-9, dv_I)
        self.eclipse_predicted = in_moon_shadow(self.nav.r, sun_I)
        self._update_mass(thrusting, dv_inc_B, t_ns, last_force_B)
        if self.modes.mode is Mode.DESCENT:
            self.mass_est_kg = desc.mass_kg
            if desc.mass_props_changed and desc.inertia_B_kgm2 is not None:
                desc.mass_props_changed = False
                self.allocator.cm_B_m = tuple(desc.cm_B_m)
                self.allocator.set_block(self.allocator.block)
                self.controller._const.clear()
                self.tracking_controller._const.clear()
                self.tracking_law.J = tuple(tuple(r) for r in desc.inertia_B_kgm2)
        # --- modes and FDIR (during a manoeuvre the Sun is checked against the reference)
        sun_ang, masked = self.sun_angle_rad, False
        if (seq.manoeuvring or desc.holding) and self._ref_q is not None:
            pred = rotate_inv(self._ref_q, sun_I)
            if angle_between(cfg.panel_normal_B, pred) > math.radians(cfg.sun_check_cone_deg):
                masked = True
            elif cass.sun_B is not None:
                sun_ang = angle_between(cass.sun_B, pred)
        tr = self.modes.check(sun_valid, sun_ang, norm(w), self.eclipse_predicted, masked)
        if tr is not None:
            old = self.modes.mode
            events.append(("MODE_CHANGE", {"from_mode": old.value, "to_mode": tr.to_mode.value,
                                           "autonomous": True}))
            events.extend(tr.events)
            self._enter(tr.to_mode, autonomous=True)
        # --- guidance and control
        mode = self.modes.mode
        ref = None
        if mode is Mode.NORMAL:
            q_T = self._target(t_ns, sun_I)
            if seq.active:
                accel = cfg.main_engine_thrust_n / max(1.0, self.mass_est_kg)
                ref = seq.step(t_ns, est.q_BI, q_T, dv_inc_B[2], self._ref_err_rad, accel,
                               cmd_dv_B[2] if self.dv_source == "IMU" else None)
            elif desc.holding:
                ref = desc.hold_reference(t_ns, est.q_BI)
            elif self.thr_checkout.active:
                ref = self.thr_checkout.hold_reference()
            if ref is None:
                if self._tracking:
                    self._tracking = False
                    self.controller.reset()
                if est.knows_attitude:
                    e = q_to_rotvec(q_mul(q_conj(est.q_BI), q_T))
                    self.att_err_rad = norm(e)
                    cmd = self.normal_law.command(e, w)
                else:
                    # No attitude yet (no prior, and the Moon or Sun in the star sensor's field
                    # of view since the start): the estimate is its arbitrary initial value,
                    # and steering it to the target would slew the vehicle out of the Sun
                    # cone. Hold the panel on the CASS Sun until the first star-sensor fix;
                    # the error to the target is unknown meanwhile.
                    self.att_err_rad = math.nan
                    cmd = self.normal_law.command_sun_hold(cfg.panel_normal_B, cass.sun_B, w)
            else:
                cmd = self._track(ref, est.q_BI, w)
        elif mode is Mode.DESCENT:
            out = desc.guide(t_ns, est.q_BI, w, sun_I, self._inner_pairs(),
                             self.allocator.members, self._passive_block())
            cmd = self._descent_command(out, est.q_BI, w)
            ref = None if out.all_off else out.ref
            if desc.phase is DescentPhase.LANDED:
                events.extend(desc.events)
                desc.events = []
                events.append(("MODE_CHANGE", {"from_mode": Mode.DESCENT.value,
                                               "to_mode": Mode.LANDED.value,
                                               "autonomous": True}))
                self._enter(Mode.LANDED, autonomous=True)
        elif mode is Mode.LANDED:
            self.att_err_rad = math.nan
            cmd = ThrusterCommand.off(self.n_sub, self.controller.substep_ns, len(self.thrusters))
        elif mode is Mode.SAFE:
            cmd = self.safe_law.command(cass.sun_B, cass.currents, self.cass_threshold, w)
            self.att_err_rad = self.safe_law.pointing_error_rad
        else:  # RATE_SAFE: no thruster activity at all
            self.att_err_rad = math.nan
            cmd = ThrusterCommand.off(self.n_sub, self.controller.substep_ns, len(self.thrusters))
        co = self.thr_checkout
        if co.active:
            # The test pulse rides on the checkout's hold; anything else that took over ends it.
            if mode is Mode.NORMAL and not (seq.active or desc.holding):
                co.step(cmd, self.declared_failed)
            else:
                co.abort(self.declared_failed)
            events.extend(co.events)
            co.events = []
        if ref is None:
            self._ref_q = None
            self._ref_err_rad = math.nan
            self._tracking = False
            self._thrust_prev = False
        self.target_q_BI = (ref.q_RI if ref is not None else
                            q_T if mode is Mode.NORMAL else None)
        if seq.events:
            events.extend(seq.events)
            seq.events = []
        if desc.events:
            events.extend(desc.events)
            desc.events = []
        # --- propellant book-keeping
        used = 0.0
        if cmd.on_mask:
            used = sum(on * 1e-9 * md for on, md in zip(cmd.on_time_ns, self._mdot))
        if cmd.main_engine_on:
            off = cmd.main_engine_off_after_ns
            used += self._me_mdot * (dt if off is None else min(dt, off * 1e-9))
        if used:
            self.fuel_kg = max(0.0, self.fuel_kg - used)
        self.firing_stats.add(cmd, used, self.nav.anomaly_rate_rps * dt)
        self.last_command = cmd
        self.cycles += 1
        return cmd, events

    def _track(self, ref: Reference, q_est: Quat, w: Vec3) -> ThrusterCommand:
        """Tracking-law command towards a sequencer reference."""
        cfg = self.config
        if not self._tracking:
            self._tracking = True
            self.tracking_law.reset()
        q_RB = q_mul(q_conj(q_est), ref.q_RI)       # reference in body axes
        e = q_to_rotvec(q_RB)
        w_ref = rotate(q_RB, ref.w_R)
        a_ref = rotate(q_RB, ref.a_R)
        J = cfg.inertia_B_kgm2
        jw = (J[0][0] * w[0] + J[0][1] * w[1] + J[0][2] * w[2],
              J[1][0] * w[0] + J[1][1] * w[1] + J[1][2] * w[2],
              J[2][0] * w[0] + J[2][1] * w[1] + J[2][2] * w[2])
        gyro = cross(w, jw)
        tff = tuple(J[i][0] * a_ref[0] + J[i][1] * a_ref[1] + J[i][2] * a_ref[2] + gyro[i]
                    for i in range(3))
        self._ref_q = ref.q_RI
        self._ref_err_rad = norm(e)
        self.att_err_rad = self._ref_err_rad
        engine = self.sequencer.command.engine if self.sequencer.command else "MAIN"
        thrust = ref.thrust
        if self._thrust_prev and not thrust:
            # Cut-off: the torque the integral was cancelling (thrust line off the CoM) is gone.
            self.tracking_law.integral = [0.0, 0.0, 0.0]
        self._thrust_prev = thrust
        always_on: tuple[int, ...] = ()
        if thrust and (engine == "RCT" or cfg.inner_assist_main):
            always_on = self.inner_dv_thrusters()
        cmd = self.tracking_law.command(
            e, (w[0] - w_ref[0], w[1] - w_ref[1], w[2] - w_ref[2]), tff,
            integrate=ref.integrate, off_mod=thrust, always_on=always_on,
            main_engine_on=thrust and engine == "MAIN")
        if ref.cut_after_ns is not None and thrust:
            if cmd.main_engine_on:
                cmd.main_engine_off_after_ns = ref.cut_after_ns
            _cut_held_thrusters(cmd, always_on, ref.cut_after_ns)
        return cmd

    def _update_mass(self, thrusting: bool, dv_B: Vec3, t_ns: int,
                     last_force_B: Vec3 | None = None) -> None:
        # Mass from the accelerometer and the nominal thrust of the previous cycle's commands
        # (paper, Table 2: IMU for propellant mass estimation), once the thrust is steady.
        cfg = self.config
        book = cfg.dry_mass_kg + self.fuel_kg
        seq = self.sequencer
        steady = (seq.state is DvState.BURN and seq.t_fire_ns is not None
                  and t_ns - seq.t_fire_ns >= 5 * self.period_ns and self.dv_source == "IMU")
        if steady:
            f = (last_force_B if last_force_B is not None
                 else self._commanded_force_B(self.last_command))[2]
            a = dv_B[2] / self.dt_s
            if f > 0.0 and a > 0.0:
                m = f / a
                self._mass_acc_kg = m if self._mass_acc_kg is None else (
                    self._mass_acc_kg + 0.2 * (m - self._mass_acc_kg))
        elif not thrusting:
            self._mass_acc_kg = None
        self.mass_est_kg = self._mass_acc_kg if self._mass_acc_kg is not None else book

    def _sun_I(self, t_ns: int) -> Vec3:
        # Onboard Sun ephemeris, refreshed every target_update_s (the Sun moves ~1°/day).
        cache = self._sun_cache
        if cache is None or t_ns - cache[0] >= self.config.target_update_s * 1e9:
            self._sun_cache = (t_ns, sun_direction_I(self.epoch_ns + t_ns))
        return self._sun_cache[1]

    def _target(self, t_ns: int, sun_I: Vec3) -> Quat:
        # The Sun moves about 1°/day: recompute the target every target_update_s only.
        if self._target_q is None or t_ns - self._target_ns >= self.config.target_update_s * 1e9:
            self._target_q = sun_pointing_target(sun_I, self.config.panel_normal_B)
            self._target_ns = t_ns
        return self._target_q

    def _commanded_force_B(self, cmd: ThrusterCommand) -> Vec3:
        # Mean force of one cycle's commands (nominal thrusters and main engine), body axes, N.
        fx = fy = fz = 0.0
        if cmd.on_mask:
            inv = 1.0 / (self.period_ns)
            for s, on in zip(self.thrusters, cmd.on_time_ns):
                if on:
                    k = s.thrust_n * on * inv
                    fx += k * s.direction_B[0]
                    fy += k * s.direction_B[1]
                    fz += k * s.direction_B[2]
        if cmd.main_engine_on:
            off = cmd.main_engine_off_after_ns
            fz += self.config.main_engine_thrust_n * (1.0 if off is None
                                                      else min(1.0, off / self.period_ns))
        return (fx, fy, fz)

    def _commanded_dv_B(self, cmd: ThrusterCommand, force_B: Vec3 | None = None) -> Vec3:
        # force_B: the cycle's commanded force when already computed (:meth:`_commanded_force_B`).
        if not (cmd.on_mask or cmd.main_engine_on):
            return (0.0, 0.0, 0.0)
        f = force_B if force_B is not None else self._commanded_force_B(cmd)
        k = self.dt_s / (self.config.dry_mass_kg + self.fuel_kg)
        return (f[0] * k, f[1] * k, f[2] * k)

    # --- telemetry ---------------------------------------------------------------------------

    def telemetry(self) -> dict[str, float | int | bool | str]:
        """FSW view for housekeeping TM (engineering units)."""
        q = self.estimator.q_BI
        w = self.rate_B_rps
        r, v = self.nav.r, self.nav.v
        fd = self.config.fdir
        seq = self.sequencer
        est = self.estimator
        b = est.bias_B_rps
        fs = self.firing_stats
        cmd = seq.command
        return {
            "gnc_mode": self.modes.mode.value,
            "q_BI_w": q[0], "q_BI_x": q[1], "q_BI_y": q[2], "q_BI_z": q[3],
            "rate_x_dps": math.degrees(w[0]),
            "rate_y_dps": math.degrees(w[1]),
            "rate_z_dps": math.degrees(w[2]),
            "sun_angle_deg": math.degrees(self.sun_angle_rad),
            "sun_valid": self.sun_B is not None,
            "att_err_deg": math.degrees(self.att_err_rad),
            "thr_on_mask": self.last_command.on_mask,
            "thr_active_block": self.allocator.block,
            "thr_failed_mask": sum(1 << j for j in self.declared_failed),
            "thr_confirm_mask": self.thruster_monitor.confirm_mask,
            "fdir_sun_enabled": fd.sun_safe_enabled,
            "fdir_rate_enabled": fd.rate_safe_enabled,
            "r_BM_I_x_m": r[0], "r_BM_I_y_m": r[1], "r_BM_I_z_m": r[2],
            "v_BM_I_x_mps": v[0], "v_BM_I_y_mps": v[1], "v_BM_I_z_mps": v[2],
            "altitude_m": self.nav.altitude_m,
            "fuel_kg": self.fuel_kg,
            "battery_soc_pct": self.battery_soc_pct,
            "solar_power_w": self.solar_power_w,
            "star_valid": self.star_valid,
            "safe_phase": self.safe_law.phase if self.modes.mode is Mode.SAFE else "",
            "eclipse_predicted": self.eclipse_predicted,
            "dvs_state": seq.state.value,
            "dv_cmd_mps": cmd.dv_mps if cmd is not None else 0.0,
            "dv_accum_mps": seq.dv_accum_mps,
            "burn_elapsed_s": seq.burn_elapsed_s(self.t_ns),
            "dv_time_to_start_s": seq.time_to_start_s(self.t_ns),
            "me_on": self.last_command.main_engine_on,
            "ssu_enabled": self.ssu_enabled,
            "ssu_valid": self.star_valid,
            "att_cons_deg": math.degrees(est.consistency_rad),
            "att_sigma_deg": math.degrees(est.sigma_att_rad),
            "gyro_bias_x_dps": math.degrees(b[0]),
            "gyro_bias_y_dps": math.degrees(b[1]),
            "gyro_bias_z_dps": math.degrees(b[2]),
            "mass_est_kg": self.mass_est_kg,
            "firings_orbit": fs.firings,
            "prop_orbit_kg": fs.propellant_kg,
            "firings_last_orbit": fs.last_firings,
            "prop_last_orbit_kg": fs.last_propellant_kg,
            **self.descent.telemetry(self.t_ns),
        }
