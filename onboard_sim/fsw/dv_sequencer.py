"""Delta-V sequencer: Sun pointing → forward slew → settle → burn → reverse slew → Sun pointing.

Paper ("DeltaV sequencer", Figure 9; "Delta V sequencer simulation", Figures 18-19): a
configurable timeline, set by telecommand, that takes the vehicle from Sun pointing through burn
execution and back without ground intervention. Burns use the main engine or the RCTs alone;
the reference attitude is inertial or an uploaded profile; the burn ends on the accelerometer's
accumulated Δv (preferred) or a timer.

Timeline (times in simulation ns; ``start_dv`` gives the ignition time):

* ``CONFIGURED`` after ``configure``; ``ARMED`` after ``start`` until the forward-slew start
  ``t_fwd = t_ign − settle_s − T_slew(θ_plan) − arm_margin_s``, where θ_plan is the angle from
  the Sun-pointing target to the burn attitude plus ``slew_plan_margin_deg`` (the vehicle sits
  anywhere in its ±15° Sun-pointing deadband when the slew starts).
* ``FWD_SLEW``: an eigen-axis rest-to-rest slew from the *current estimated attitude* to the
  burn attitude, trapezoidal rate profile (``slew_accel_dps2``, ``slew_rate_dps``). Because it
  starts where the vehicle is, the reference needs no capture: the *slew error* (what the
  tests bound by ±1°) is the attitude error to this moving reference, measured from slew start
  to slew end.
* ``SETTLE``: hold the burn attitude until ignition (at least ``settle_s``; SSU updates are on
  again, so the burn starts from a fresh attitude fix). At ignition the
  estimated error must be below ``settle_max_error_deg``, else the sequence aborts
  (reason ``FAULT``).
* ``BURN``: main engine on (``MAIN``) or the inner RCT ring on (``RCT``); the outer block
  off-modulates for attitude. Δv is accumulated from the IMU: the sum of the body-axis
  Δv increments along the thrust axis +Z_B (rotation-free, so profile burns need no attitude
  in the sum). The sample read at a cycle covers the previous cycle, so accumulation starts
  the cycle after ignition. ``DV``: cut-off in the first cycle where
  ``accumulated + last increment + tail-off prediction ≥ commanded``. A main-engine burn
  closes the valve inside that cycle, ``(commanded − accumulated − tail-off) / last increment``
  of the way through it (the OBC's valve timer; at 1 m/s² a whole-cycle cut would be worth
  0.1 m/s); an RCT burn cuts at the cycle boundary nearest the crossing
  (``cutoff_lead_cycles``). ``max_duration_s`` is then a backup timer.
  ``TIMER``: cut-off at the first cycle with burn time ≥ ``max_duration_s``. Burn time counts
  from the ignition cycle: the first FSW cycle at or after the commanded ignition time.
* ``REV_SLEW``: hold the burn attitude ``post_burn_hold_s`` (engine tail-off; Δv still
  accumulated), then a slew from the current estimated attitude back to the Sun-pointing
  target; ``COMPLETE`` when it ends.
* ``ABORTED``: by command, by Safe/Rate Safe entry, on a commanded mode change, on an FSW
  fault (IMU lost, failed settle check, or a burn whose IMU Δv over the last
  ``thrust_check_window`` cycles is below ``thrust_check_fraction`` of what the commanded thrust
  gives, checked from ``thrust_check_s`` after ignition); engine off at once and Normal mode's Sun-pointing law
  takes over (reasons: :data:`ABORT_REASONS`).

Events (``events`` list, drained by the FSW each cycle): DV_CONFIGURED {dv_mps, engine},
DV_ARMED {start_in_s}, DV_PHASE {phase} for FWD_SLEW, SETTLE, BURN and REV_SLEW,
DV_BURN_END {dv_mps, duration_s, reason}, DV_COMPLETE, DV_ABORTED {reason}.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

from ..errors import EXECUTION_ERROR, FSW_PRECONDITION_NOT_MET, CommandRejected
from ..frames import (
    Quat,
    Vec3,
    cross,
    dcm_to_q,
    norm,
    q_angle,
    q_conj,
    q_from_rotvec,
    q_mul,
    q_normalize,
    q_to_rotvec,
    scale,
    unit,
)


class DvState(str, Enum):
    """Sequencer state; the value is the telemetry name (``dvs_state``)."""

    IDLE = "IDLE"
    CONFIGURED = "CONFIGURED"
    ARMED = "ARMED"
    FWD_SLEW = "FWD_SLEW"
    SETTLE = "SETTLE"
    BURN = "BURN"
    REV_SLEW = "REV_SLEW"
    COMPLETE = "COMPLETE"
    ABORTED = "ABORTED"


ACTIVE_STATES = frozenset({DvState.ARMED, DvState.FWD_SLEW, DvState.SETTLE, DvState.BURN,
                           DvState.REV_SLEW})
"""States in which a sequence is in progress (configuration and profile are locked)."""
MANOEUVRE_STATES = frozenset({DvState.FWD_SLEW, DvState.SETTLE, DvState.BURN, DvState.REV_SLEW})
"""States in which the sequencer owns the attitude reference."""
ABORT_REASONS = ("COMMAND", "SUN_LOST", "HIGH_RATE", "MODE_CHANGE", "FAULT", "OTHER")
"""DV_ABORTED reasons (the dictionary's ``abort_reason``): abort command; autonomous Safe
(Sun lost or deviating); autonomous Rate Safe; a commanded mode change out of NORMAL; an FSW
fault (IMU lost, burn attitude not reached at ignition)."""
ENGINES = ("MAIN", "RCT")
END_MODES = ("DV", "TIMER")
ATTITUDE_REFS = ("INERTIAL", "PROFILE")


@dataclass(frozen=True)
class DvCommand:
    """One burn as configured by telecommand.

    Attributes:
        engine: "MAIN" (main engine, outer block off-modulating) or "RCT" (inner ring on,
            outer block off-modulating).
        dv_mps: Commanded Δv magnitude, m/s.
        dir_I: (3,) unit thrust direction, frame I (INERTIAL reference: +Z_B along it).
        end_mode: "DV" (accelerometer) or "TIMER".
        max_duration_s: TIMER: burn duration; DV: backup cut-off, s.
        settle_s: Minimum settle time at the burn attitude before ignition, s.
        attitude_ref: "INERTIAL" or "PROFILE".
    """

    engine: str
    dv_mps: float
    dir_I: Vec3
    end_mode: str
    max_duration_s: float
    settle_s: float
    attitude_ref: str


@dataclass
class DvSequencerConfig:
    """Tunables of the sequencer.

    Attributes:
        slew_rate_dps: Slew coast rate, deg/s (below the SSU tracking limit of 2 deg/s and
            the 3 deg/s Rate Safe threshold).
        slew_accel_dps2: Slew acceleration, deg/s².
        slew_plan_margin_deg: Added to the Sun-target-to-burn angle when the timeline is
            planned at arm time, deg.
        arm_margin_s: Extra slack in the planned forward-slew start, s.
        post_burn_hold_s: Burn attitude held after cut-off (tail-off) before the reverse
            slew, s.
        cutoff_lead_cycles: RCT burns: fraction of the last cycle's Δv increment added to the
            accumulated Δv when deciding the cut-off (0.5: cut at the nearest cycle boundary).
        me_tailoff_s: Main-engine impulse after the valve-close command, in seconds of full
            thrust (added to the cut-off prediction), s. 0.20 s is the engine's shutdown
            characteristic (30 ms valve latency, then the decay transient), as a ground test
            would give it.
        settle_max_error_deg: Largest estimated error to the burn attitude at ignition, deg.
        thrust_check_s: From this long after ignition, the burn is checked for thrust, s.
        thrust_check_window: Cycles over which measured and commanded Δv are compared.
        thrust_check_fraction: The sequence aborts (FAULT) when the IMU Δv over the window is
            below this fraction of the Δv the commanded thrust should give (engine not
            firing, or the IMU not measuring).
        max_profile_points: Capacity of the attitude-profile table.
        max_dv_mps, max_duration_limit_s, max_settle_s: Argument limits.
    """

    slew_rate_dps: float = 0.8
    slew_accel_dps2: float = 0.05
    slew_plan_margin_deg: float = 20.0
    arm_margin_s: float = 2.0
    post_burn_hold_s: float = 3.0
    cutoff_lead_cycles: float = 0.5
    me_tailoff_s: float = 0.20
    settle_max_error_deg: float = 1.0
    thrust_check_s: float = 2.0
    thrust_check_window: int = 10
    thrust_check_fraction: float = 0.3
    max_profile_points: int = 64
    max_dv_mps: float = 500.0
    max_duration_limit_s: float = 3600.0
    max_settle_s: float = 3600.0


@dataclass(frozen=True)
class Reference:
    """What the sequencer asks of attitude control and propulsion this cycle.

    Attributes:
        q_RI: Reference attitude (w-first).
        w_R: (3,) reference rate, reference axes, rad/s.
        a_R: (3,) reference angular acceleration, reference axes, rad/s².
        thrust: Δv thrusters on this cycle (BURN before cut-off).
        integrate: Run the controller's integral term.
        cut_after_ns: Main engine: close the valve this long into the cycle (None: the whole
            cycle as ``thrust`` says), ns.
    """

    q_RI: Quat
    w_R: Vec3 = (0.0, 0.0, 0.0)
    a_R: Vec3 = (0.0, 0.0, 0.0)
    thrust: bool = False
    integrate: bool = False
    cut_after_ns: int | None = None


class SlewPlan:
    """Eigen-axis rest-to-rest slew with a trapezoidal (or triangular) rate profile.

    Args:
        t0_ns: Start time, ns.
        q0: Start attitude.
        q1: End attitude.
        rate_rps: Coast rate, rad/s.
        accel_rps2: Acceleration, rad/s².
    """

    def __init__(self, t0_ns: int, q0: Quat, q1: Quat, rate_rps: float, accel_rps2: float
                 ) -> None:
        self.t0_ns = int(t0_ns)
        self.q0 = q0
        self.q1 = q1
        phi = q_to_rotvec(q_mul(q_conj(q0), q1))   # in q0's (= every reference frame's) axes
        self.angle = norm(phi)
        self.axis: Vec3 = unit(phi) if self.angle > 1e-12 else (1.0, 0.0, 0.0)
        self.accel = accel_rps2
        self.t_acc, self.rate, self.t_coast = slew_profile(self.angle, rate_rps, accel_rps2)
        self.duration_s = 2.0 * self.t_acc + self.t_coast
        self.end_ns = self.t0_ns + int(math.ceil(self.duration_s * 1e9))

    def at(self, t_ns: int) -> Reference:
        """Reference attitude, rate and acceleration at ``t_ns``."""
        t = (t_ns - self.t0_ns) * 1e-9
        ta, tc, a, w = self.t_acc, self.t_coast, self.accel, self.rate
        if t <= 0.0:
            th, thd, thdd = 0.0, 0.0, 0.0
        elif t < ta:
            th, thd, thdd = 0.5 * a * t * t, a * t, a
        elif t < ta + tc:
            th, thd, thdd = 0.5 * a * ta * ta + w * (t - ta), w, 0.0
        elif t < 2.0 * ta + tc:
            td = 2.0 * ta + tc - t
            th, thd, thdd = self.angle - 0.5 * a * td * td, a * td, -a
        else:
            return Reference(self.q1)
        ax = self.axis
        return Reference(q_normalize(q_mul(self.q0, q_from_rotvec(scale(th, ax)))),
                         scale(thd, ax), scale(thdd, ax))


def slew_profile(angle_rad: float, rate_rps: float, accel_rps2: float
                 ) -> tuple[float, float, float]:
    """Trapezoidal profile of a rest-to-rest slew.

    Returns:
        (acceleration time s, peak rate rad/s, coast time s); the duration is
        ``2 t_acc + t_coast``.
    """
    if angle_rad <= 0.0:
        return 0.0, 0.0, 0.0
    t_acc = rate_rps / accel_rps2
    if accel_rps2 * t_acc * t_acc >= angle_rad:     # triangular: never reaches the coast rate
        t_acc = math.sqrt(angle_rad / accel_rps2)
        return t_acc, accel_rps2 * t_acc, 0.0
    return t_acc, rate_rps, (angle_rad - accel_rps2 * t_acc * t_acc) / rate_rps


def burn_attitude(dir_I: Sequence[float], sun_I: Sequence[float]) -> Quat:
    """Inertial burn attitude: thrust axis +Z_B along ``dir_I``, panel normal +X_B as close to
    the Sun as the constraint allows (power and CASS stay available when the burn direction is
    across the Sun line, as for the orbit-plane burns of a β = 90° orbit).

    Args:
        dir_I: (3,) thrust direction, frame I.
        sun_I: (3,) unit Sun direction, frame I.

    Returns:
        q_BI of the burn attitude.
    """
    z = unit(dir_I)
    ref = sun_I
    d = ref[0] * z[0] + ref[1] * z[1] + ref[2] * z[2]
    if abs(d) > 0.999:              # Sun (anti-)parallel to the thrust: any roll; use I's +Z
        ref = (0.0, 0.0, 1.0) if abs(z[2]) < 0.9 else (1.0, 0.0, 0.0)
        d = ref[0] * z[0] + ref[1] * z[1] + ref[2] * z[2]
    x = unit((ref[0] - d * z[0], ref[1] - d * z[1], ref[2] - d * z[2]))
    y = cross(z, x)
    return dcm_to_q(((x[0], y[0], z[0]), (x[1], y[1], z[1]), (x[2], y[2], z[2])))


class AttitudeProfile:
    """Uploaded burn attitude profile: points ``(t_s from ignition, q_BI)``, slerp between
    them, held before the first and after the last point."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.points: list[tuple[float, Quat]] = []

    def load(self, index: int, t_s: float, q_BI: Sequence[float]) -> None:
        """Store point ``index`` (replace, or append when ``index`` is the next free slot).

        Raises:
            CommandRejected: 0x0502 for an index beyond the next free slot or the capacity, a
                non-finite time, or a quaternion whose norm is not 1 within 1e-3.
        """
        n = len(self.points)
        if not isinstance(index, int) or isinstance(index, bool) or index < 0 \
                or index > n or index >= self.capacity:
            raise CommandRejected(EXECUTION_ERROR, (
                f"profile point index {index!r} not accepted: load points in order, the next "
                f"free index is {n} (capacity {self.capacity})"))
        t = float(t_s)
        if not math.isfinite(t):
            raise CommandRejected(EXECUTION_ERROR, f"profile time must be finite, got {t_s!r}")
        q = tuple(float(c) for c in q_BI)
        qn = math.sqrt(sum(c * c for c in q)) if len(q) == 4 else 0.0
        if len(q) != 4 or not math.isfinite(qn) or abs(qn - 1.0) > 1e-3:
            raise CommandRejected(EXECUTION_ERROR, (
                f"profile quaternion must be a unit quaternion (w, x, y, z), norm {qn:.6f}; "
                "send the normalised attitude"))
        pt = (t, q_normalize(q))
        if index == n:
            self.points.append(pt)
        else:
            self.points[index] = pt

    def clear(self) -> None:
        """Remove every point."""
        self.points = []

    def check(self) -> str | None:
        """Why the profile cannot be flown, or None when it can."""
        if not self.points:
            return "the attitude profile is empty; load at least one point"
        for (ta, _), (tb, _) in zip(self.points, self.points[1:]):
            if not tb > ta:
                return (f"profile times must increase strictly (found {ta:g} s then {tb:g} s); "
                        "reload the profile")
        return None

    def at(self, t_s: float) -> Reference:
        """Profile reference ``t_s`` after ignition (rate constant within a segment)."""
        pts = self.points
        if t_s <= pts[0][0]:
            return Reference(pts[0][1])
        for (ta, qa), (tb, qb) in zip(pts, pts[1:]):
            if t_s < tb:
                phi = q_to_rotvec(q_mul(q_conj(qa), qb))
                u = (t_s - ta) / (tb - ta)
                return Reference(q_normalize(q_mul(qa, q_from_rotvec(scale(u, phi)))),
                                 scale(1.0 / (tb - ta), phi))
        return Reference(pts[-1][1])


class DvSequencer:
    """The Δv sequencer state machine.

    Args:
        config: Tunables.
        period_ns: FSW cycle, ns.
    """

    def __init__(self, config: DvSequencerConfig, period_ns: int) -> None:
        self.config = config
        self.period_ns = int(period_ns)
        self.state = DvState.IDLE
        self.command: DvCommand | None = None
        self.profile = AttitudeProfile(config.max_profile_points)
        self.events: list[tuple[str, dict]] = []
        self.t_ign_ns: int | None = None
        """Commanded ignition time, ns."""
        self.t_fwd_ns: int | None = None
        """Planned forward-slew start, ns."""
        self.t_fire_ns: int | None = None
        """Cycle at which the burn started (first cycle at or after t_ign), ns."""
        self.t_cut_ns: int | None = None
        """Cycle at which the burn was cut off, ns."""
        self.t_abort_ns: int | None = None
        self.q_burn: Quat | None = None
        self.slew: SlewPlan | None = None
        self.dv_accum_mps = 0.0
        self.last_dv_inc_mps = 0.0
        self.burn_end_reason = ""
        self._hold: Quat | None = None
        self._window: list[tuple[float, float]] = []
        self._t_ns = 0

    # --- queries ---------------------------------------------------------------------------

    @property
    def active(self) -> bool:
        """A sequence is in progress (ARMED to REV_SLEW)."""
        return self.state in ACTIVE_STATES

    @property
    def manoeuvring(self) -> bool:
        """The sequencer owns the attitude reference (FWD_SLEW to REV_SLEW)."""
        return self.state in MANOEUVRE_STATES

    def burn_elapsed_s(self, t_ns: int) -> float:
        """Time since the ignition cycle during BURN, the burn duration afterwards (also of a
        burn cut short by an abort), 0 before, s."""
        t0 = self.t_fire_ns
        if t0 is None:
            return 0.0
        if self.t_cut_ns is not None:
            return (self.t_cut_ns - t0) * 1e-9
        if self.state is DvState.BURN:
            return (t_ns - t0) * 1e-9
        return (self.t_abort_ns - t0) * 1e-9 if self.t_abort_ns is not None else 0.0

    def time_to_start_s(self, t_ns: int) -> float:
        """Ignition time minus now, s (NaN without a start time)."""
        if self.t_ign_ns is None:
            return math.nan
        return (self.t_ign_ns - t_ns) * 1e-9

    # --- commands --------------------------------------------------------------------------

    def configure(self, cmd: DvCommand) -> None:
        """Store a burn configuration (state CONFIGURED).

        Raises:
            CommandRejected: 0x0501 while a sequence is in progress; 0x0502 for an argument
                outside what the FSW knows.
        """
        cfg = self.config
        if self.active:
            raise CommandRejected(FSW_PRECONDITION_NOT_MET, (
                f"Δv sequence in progress (state {self.state.value}); abort it before "
                "configuring a new burn"))
        if cmd.engine not in ENGINES:
            raise CommandRejected(EXECUTION_ERROR, f"engine must be one of {', '.join(ENGINES)}"
                                  f", got {cmd.engine!r}")
        if cmd.end_mode not in END_MODES:
            raise CommandRejected(EXECUTION_ERROR, f"end_mode must be one of "
                                  f"{', '.join(END_MODES)}, got {cmd.end_mode!r}")
        if cmd.attitude_ref not in ATTITUDE_REFS:
            raise CommandRejected(EXECUTION_ERROR, f"attitude_ref must be one of "
                                  f"{', '.join(ATTITUDE_REFS)}, got {cmd.attitude_ref!r}")
        for name, v, lo, hi in (("dv_mps", cmd.dv_mps, 0.0, cfg.max_dv_mps),
                                ("max_duration_s", cmd.max_duration_s, 0.0,
                                 cfg.max_duration_limit_s)):
            if not (math.isfinite(v) and lo < v <= hi):
                raise CommandRejected(EXECUTION_ERROR, f"{name} must be in ({lo:g}, {hi:g}], "
                                      f"got {v!r}")
        if not (math.isfinite(cmd.settle_s) and 0.0 <= cmd.settle_s <= cfg.max_settle_s):
            raise CommandRejected(EXECUTION_ERROR, f"settle_s must be in [0, "
                                  f"{cfg.max_settle_s:g}], got {cmd.settle_s!r}")
        n = norm(cmd.dir_I) if all(math.isfinite(c) for c in cmd.dir_I) else 0.0
        if not n > 1e-6:
            raise CommandRejected(EXECUTION_ERROR, "dir_I must be a non-zero finite vector "
                                  f"(thrust direction in frame I), got {tuple(cmd.dir_I)!r}")
        self.command = DvCommand(cmd.engine, float(cmd.dv_mps), unit(cmd.dir_I), cmd.end_mode,
                                 float(cmd.max_duration_s), float(cmd.settle_s),
                                 cmd.attitude_ref)
        self._clear_run()
        self.state = DvState.CONFIGURED
        self.events.append(("DV_CONFIGURED", {"dv_mps": self.command.dv_mps,
                                               "engine": self.command.engine}))

    def load_profile_point(self, index: int, t_s: float, q_BI: Sequence[float]) -> None:
        """Store an attitude-profile point (see :meth:`AttitudeProfile.load`).

        Raises:
            CommandRejected: 0x0501 while a sequence is in progress; 0x0502 for a bad point.
        """
        self._unlocked("load a profile point")
        self.profile.load(index, t_s, q_BI)

    def clear_profile(self) -> None:
        """Empty the attitude profile.

        Raises:
            CommandRejected: 0x0501 while a sequence is in progress.
        """
        self._unlocked("clear the profile")
        self.profile.clear()

    def _unlocked(self, what: str) -> None:
        if self.active:
            raise CommandRejected(FSW_PRECONDITION_NOT_MET, (
                f"cannot {what} while a Δv sequence is in progress (state "
                f"{self.state.value}); abort it first"))

    def burn_attitude_at_ignition(self, sun_I: Sequence[float]) -> Quat:
        """Burn attitude at ignition for the current configuration."""
        assert self.command is not None
        if self.command.attitude_ref == "PROFILE":
            return self.profile.at(0.0).q_RI
        return burn_attitude(self.command.dir_I, sun_I)

    def planned_slew_s(self, q_from: Quat, q_to: Quat) -> float:
        """Forward-slew duration planned at arm time (angle plus the planning margin), s."""
        cfg = self.config
        ang = min(math.pi, q_angle(q_mul(q_conj(q_from), q_to))
                  + math.radians(cfg.slew_plan_margin_deg))
        ta, _, tc = slew_profile(ang, math.radians(cfg.slew_rate_dps),
                                 math.radians(cfg.slew_accel_dps2))
        return 2.0 * ta + tc

    def start(self, t_ign_ns: int, now_ns: int, q_sun_target: Quat, sun_I: Sequence[float]
              ) -> None:
        """Arm the sequence for ignition at ``t_ign_ns`` (simulation time).

        Raises:
            CommandRejected: 0x0501 without a configuration, with an unusable profile, or when
                the ignition time leaves too little time for the slew and settle.
        """
        if self.active:
            raise CommandRejected(FSW_PRECONDITION_NOT_MET, (
                f"Δv sequence already in progress (state {self.state.value}); abort it first"))
        if self.command is None or self.state is not DvState.CONFIGURED:
            raise CommandRejected(FSW_PRECONDITION_NOT_MET, (
                "no Δv burn configured (state "
                f"{self.state.value}); send the Δv configuration before starting"))
        if self.command.attitude_ref == "PROFILE":
            why = self.profile.check()
            if why is not None:
                raise CommandRejected(FSW_PRECONDITION_NOT_MET, why)
        q_burn = self.burn_attitude_at_ignition(sun_I)
        lead_s = (self.command.settle_s + self.planned_slew_s(q_sun_target, q_burn)
                  + self.config.arm_margin_s)
        t_fwd = int(t_ign_ns) - int(math.ceil(lead_s * 1e9))
        if t_fwd < now_ns:
            raise CommandRejected(FSW_PRECONDITION_NOT_MET, (
                f"ignition {(t_ign_ns - now_ns) * 1e-9:.1f} s from now leaves no time for the "
                f"slew and settle ({lead_s:.1f} s needed); choose a start at least "
                f"{math.ceil(lead_s):.0f} s ahead"))
        self._clear_run()
        self.q_burn = q_burn
        self.t_ign_ns = int(t_ign_ns)
        self.t_fwd_ns = t_fwd
        self.state = DvState.ARMED
        self.events.append(("DV_ARMED", {"start_in_s": (t_ign_ns - now_ns) * 1e-9}))

    def abort(self, reason: str) -> None:
        """Abort the sequence now (engine off, back to Sun pointing).

        Raises:
            CommandRejected: 0x0501 when no sequence is in progress.
        """
        if not self.active:
            raise CommandRejected(FSW_PRECONDITION_NOT_MET, (
                f"no Δv sequence in progress (state {self.state.value}); nothing to abort"))
        if self.state is DvState.BURN:
            self.t_abort_ns = self._t_ns
        self.state = DvState.ABORTED
        self.slew = None
        self.events.append(("DV_ABORTED", {"reason": reason}))

    def _clear_run(self) -> None:
        self.t_ign_ns = self.t_fwd_ns = self.t_cut_ns = self.t_fire_ns = None
        self.t_abort_ns = None
        self.q_burn = None
        self.slew = None
        self.dv_accum_mps = 0.0
        self.last_dv_inc_mps = 0.0
        self.burn_end_reason = ""
        self._hold = None
        self._window: list[tuple[float, float]] = []

    # --- the cycle -------------------------------------------------------------------------

    def _phase(self, state: DvState) -> None:
        self.state = state
        self.events.append(("DV_PHASE", {"phase": state.value}))

    def _burn_ref(self, t_ns: int) -> Reference:
        assert self.command is not None and self.q_burn is not None
        if self.command.attitude_ref == "PROFILE":
            t0 = self.t_fire_ns if self.t_fire_ns is not None else self.t_ign_ns
            assert t0 is not None
            return self.profile.at((t_ns - t0) * 1e-9)
        return Reference(self.q_burn)

    def _new_slew(self, t_ns: int, q_from: Quat, q_to: Quat) -> SlewPlan:
        cfg = self.config
        return SlewPlan(t_ns, q_from, q_to, math.radians(cfg.slew_rate_dps),
                        math.radians(cfg.slew_accel_dps2))

    def step(self, t_ns: int, q_est: Quat, q_sun_target: Quat, dv_inc_mps: float,
             att_err_rad: float, accel_mps2: float, dv_cmd_inc_mps: float | None = None
             ) -> Reference | None:
        """Advance the sequence to ``t_ns``.

        Args:
            t_ns: Cycle time, ns.
            q_est: Estimated attitude.
            q_sun_target: Sun-pointing target (reverse-slew goal).
            dv_inc_mps: Δv along +Z_B over the previous cycle (IMU, or commanded when the
                IMU gives no Δv), m/s.
            att_err_rad: Estimated error to the previous cycle's reference, rad.
            accel_mps2: Main-engine thrust acceleration (tail-off prediction), m/s².
            dv_cmd_inc_mps: Δv along +Z_B the previous cycle's commands should have given
                (nominal thrust), m/s; None skips the thrust check.

        Returns:
            The reference for this cycle, or None when Normal-mode Sun pointing applies.
        """
        self._t_ns = t_ns
        st = self.state
        cfg = self.config
        cmd = self.command
        if st is DvState.ARMED:
            assert self.t_fwd_ns is not None and self.q_burn is not None
            if t_ns < self.t_fwd_ns:
                return None
            self.slew = self._new_slew(t_ns, q_est, self.q_burn)
            self._phase(DvState.FWD_SLEW)
            st = self.state
        if st is DvState.FWD_SLEW:
            assert self.slew is not None
            if t_ns < self.slew.end_ns:
                return self.slew.at(t_ns)
            self.slew = None
            self._phase(DvState.SETTLE)
            st = self.state
        assert cmd is not None and self.t_ign_ns is not None
        if st is DvState.SETTLE:
            if t_ns < self.t_ign_ns:
                return self._burn_ref(t_ns)
            if not att_err_rad <= math.radians(cfg.settle_max_error_deg):
                self.abort("FAULT")     # burn attitude not reached by ignition
                return None
            self.t_fire_ns = t_ns       # the valve opens with this cycle's command
            self._phase(DvState.BURN)
            return Reference(self._burn_ref(t_ns).q_RI, self._burn_ref(t_ns).w_R,
                             thrust=True, integrate=True)
        if st is DvState.BURN:
            assert self.t_fire_ns is not None
            if t_ns > self.t_fire_ns:
                self.dv_accum_mps += dv_inc_mps
                self.last_dv_inc_mps = dv_inc_mps
            elapsed = (t_ns - self.t_fire_ns) * 1e-9
            if dv_cmd_inc_mps is not None and t_ns > self.t_fire_ns:
                win = self._window
                win.append((dv_inc_mps, dv_cmd_inc_mps))
                if len(win) > cfg.thrust_check_window:
                    win.pop(0)
                if elapsed >= cfg.thrust_check_s and len(win) == cfg.thrust_check_window:
                    meas = sum(m for m, _ in win)
                    nom = sum(c for _, c in win)
                    if nom > 0.0 and meas < cfg.thrust_check_fraction * nom:
                        self.abort("FAULT")     # no thrust where the commands give some
                        return None
            reason = ""
            cut_after_ns: int | None = None
            if cmd.end_mode == "DV" and t_ns > self.t_fire_ns:
                if cmd.engine == "MAIN":
                    left = cmd.dv_mps - self.dv_accum_mps - cfg.me_tailoff_s * accel_mps2
                    if left < self.last_dv_inc_mps:
                        reason = "DV"
                        if left > 0.0:
                            cut_after_ns = int(self.period_ns * left / self.last_dv_inc_mps)
                elif (self.dv_accum_mps + cfg.cutoff_lead_cycles * self.last_dv_inc_mps
                      >= cmd.dv_mps):
                    reason = "DV"
            if not reason and elapsed >= cmd.max_duration_s - 1e-9:
                reason = "TIMER"
            ref = self._burn_ref(t_ns)
            if not reason:
                return Reference(ref.q_RI, ref.w_R, thrust=True, integrate=True)
            self.t_cut_ns = t_ns
            self.burn_end_reason = reason
            self.events.append(("DV_BURN_END", {"dv_mps": self.dv_accum_mps,
                                                "duration_s": elapsed, "reason": reason}))
            self._hold = ref.q_RI
            self._phase(DvState.REV_SLEW)
            if cut_after_ns:
                return Reference(ref.q_RI, ref.w_R, thrust=True, integrate=True,
                                 cut_after_ns=cut_after_ns)
            return Reference(ref.q_RI)
        if st is DvState.REV_SLEW:
            assert self.t_cut_ns is not None and self._hold is not None
            if self.slew is None:
                self.dv_accum_mps += dv_inc_mps   # tail-off and the last on-cycle
                if t_ns < self.t_cut_ns + int(cfg.post_burn_hold_s * 1e9):
                    return Reference(self._hold)
                self.slew = self._new_slew(t_ns, q_est, q_sun_target)
            if t_ns < self.slew.end_ns:
                return self.slew.at(t_ns)
            self.slew = None
            self.state = DvState.COMPLETE
            self.events.append(("DV_COMPLETE", {}))
            return None
        return None
