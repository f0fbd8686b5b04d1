"""The descent checkpoint scenarios: ``pre-descent``, ``pdi`` and ``terminal``.

Both are the ``descent-orbit`` (S4) rehearsal flown forward, so they are what a rehearsal from
S4 reaches, not a separate set-up:

* The S4 orbit (12.6 × 100 km, perilune trimmed in the truth field) is coasted in the truth's
  gravity (GRGM1200A, translational only) to :data:`START_BEFORE_PERILUNE_S` before its first
  perilune; the scenario clock starts there (``epoch_ns`` is the S4 epoch plus that coast), in
  NORMAL mode, Sun pointing, with the S4 mass (452.1 kg: the attitude control of the skipped
  coast, ≈ 1 kg, is not charged).
* ``prepare`` (run by :class:`onboard_sim.spacecraft.Spacecraft` as the scenario starts) flies
  the paper's pre-descent sequence through the flight software's telecommand entry point
  (:meth:`Spacecraft.execute_command`), exactly the list a ground team sends: the OD state is
  the truth :data:`OD_AFTER_START_S` after the start plus one draw of the paper's OD errors, and
  the commands, their waits and the braking profile come from the ground's
  :func:`groundops.predescent.build_plan` (the scenario plays the ground team).
* ``pre-descent`` is the start itself (no ``prepare``): the pre-descent sequence is the
  rehearsal's to fly, 2 minutes before the paper's OD epoch.
* ``pdi`` stops :data:`PDI_LEAD_S` before PDI: Descent mode entered, burn-start attitude held,
  ignition at the profile's PDI time. ``terminal`` flies on, with the same flight software,
  until Terminal Descent begins (about 120 m); that takes about 1000 s of simulation (≈ 8 s of
  wall time on this machine).

Events raised while preparing are not downlinked (the checkpoint starts with a BOOT event);
``ScenarioInit.extras["prepared"]`` records the plan (PDI time, braking rows and CRC, OD error)
once ``prepare`` has run.
"""

from __future__ import annotations

import functools
import math
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np

from .dynamics import PointMassGravity, rk4_translational
from .environment import sun_direction_I
from .errors import OnboardSimError
from .frames import Vec3
from .gravity import SphericalHarmonicGravity
from .scenarios import (
    ScenarioInit,
    _sun_pointing_dispersed,
    descent_orbit,
    od_error_ric,
    register_scenario,
)

if TYPE_CHECKING:
    from .spacecraft import Spacecraft

START_BEFORE_PERILUNE_S = 780.0
"""The checkpoint scenarios start this long before the S4 perilune, s."""
OD_AFTER_START_S = 120.0
"""The OD epoch is this long after the start (≈ 11 min before perilune, paper: 10 min), s; the
coast before it lets the onboard accelerometer-bias estimate settle."""
PDI_LEAD_S = 2.0
"""``pdi`` starts this long before ignition, s."""
TERMINAL_MAX_S = 1500.0
"""``terminal``: longest flight from PDI to Terminal Descent before giving up, s."""


class CheckpointFailed(OnboardSimError):
    """A checkpoint scenario could not fly to its start (the message says where it stopped)."""


@functools.lru_cache(maxsize=4)
def _truth_field(epoch_ns: int, degree: int) -> SphericalHarmonicGravity:
    return SphericalHarmonicGravity(epoch_ns, degree)


def coast_truth(r_I_m: Vec3, v_I_mps: Vec3, epoch_ns: int, t0_s: float, duration_s: float,
                degree: int = 20, step_s: float = 2.0) -> tuple[Vec3, Vec3]:
    """Translational coast in GRGM1200A to ``degree`` (RK4, central term in every stage,
    harmonics at each step's midpoint), what the truth flies without thrust.

    Args:
        r_I_m, v_I_mps: (3,) state at ``t0_s``, frame I, m and m/s.
        epoch_ns: Unix ns of t = 0 of the field's clock.
        t0_s: Start time after ``epoch_ns``, s.
        duration_s: Coast length (may be negative), s.
        degree: Gravity degree and order.
        step_s: Largest RK4 step, s.

    Returns:
        (r, v) at ``t0_s + duration_s``.
    """
    sh = _truth_field(epoch_ns, degree)
    central = PointMassGravity(sh.mu_m3_s2)
    r, v, t = tuple(r_I_m), tuple(v_I_mps), float(t0_s)
    n = max(1, int(math.ceil(abs(duration_s) / step_s)))
    h = duration_s / n
    for _ in range(n):
        pert = sh.perturbation(r[0] + v[0] * h / 2, r[1] + v[1] * h / 2, r[2] + v[2] * h / 2,
                               t + h / 2)
        r, v = rk4_translational(r, v, h, t, central, pert)
        t += h
    return r, v


def _checkpoint_start(rng: np.random.Generator, epoch_ns: int | None, name: str,
                      description: str, prepare: Any) -> ScenarioInit:
    s4 = descent_orbit(rng, epoch_ns)
    t_start = round(s4.extras["next_perilune_s"] - START_BEFORE_PERILUNE_S, 1)
    r, v = coast_truth(s4.state[0:3], s4.state[3:6], s4.epoch_ns, 0.0, t_start,
                       s4.vehicle.gravity_degree)
    epoch = s4.epoch_ns + int(round(t_start * 1e9))
    q0, w0 = _sun_pointing_dispersed(rng, sun_direction_I(epoch))
    nav_r, nav_v, dp, dq = od_error_ric(r, v, rng)
    od_seed = int(rng.integers(2 ** 62))
    extras = {"profile": "S4", "from": "descent-orbit", "coast_from_s4_s": t_start,
              "nav_error_ric": {"dr_m": list(dp), "dv_mps": list(dq)}, "od_seed": od_seed,
              "next": {"pdi": "Braking at PDI", "terminal": "touchdown"}.get(
                  name, "the pre-descent sequence")}
    return replace(s4, name=name, epoch_ns=epoch, state=(*r, *v, *q0, *w0), nav_r_I_m=nav_r,
                   nav_v_I_mps=nav_v, description=description, extras=extras,
                   prepare=prepare)


def _run(sc: Spacecraft, seconds: float, log: list | None = None) -> None:
    # Whole FSW cycles, so the checkpoint ends on the FSW grid.
    cyc = sc.fsw_period_ns
    for name, args in sc.advance(int(round(seconds * 1e9 / cyc)) * cyc):
        if log is not None:
            log.append((sc.time_ns * 1e-9, name, args))


def fly_predescent(sc: Spacecraft) -> dict[str, Any]:
    """Fly the pre-descent sequence from the checkpoint start to :data:`PDI_LEAD_S` before PDI.

    The OD error draw comes from ``sc.init.extras["od_seed"]``; None sends the truth (a
    perfect OD, for nominal runs).

    Returns:
        What was sent: ``pdi_obt_ns``, ``perilune_obt_ns``, braking rows and CRC, the OD state,
        and ``events`` (time s, name, args) raised meanwhile.

    Raises:
        CheckpointFailed: A telecommand was refused or a wait timed out.
    """
    # The scenario plays the ground team: the ground's plan, sent as the ground would send it.
    from groundops.planner import OdState
    from groundops.predescent import build_plan

    from .errors import CommandRejected

    log: list[tuple[float, str, dict]] = []
    _run(sc, OD_AFTER_START_S, log)
    tr = sc.truth()
    od_r, od_v = tuple(tr["r_BM_I_m"]), tuple(tr["v_BM_I_mps"])
    od_seed = sc.init.extras.get("od_seed")
    if od_seed is not None:
        od_r, od_v, _, _ = od_error_ric(od_r, od_v, np.random.default_rng(od_seed))
    od = OdState(sc.epoch_ns + sc.time_ns, tuple(od_r), tuple(od_v))
    # The ground plans for the RCT failures the vehicle has declared (its telemetry).
    plan = build_plan(od, mass_kg=tr["mass_kg"],
                      thr_failed_mask=int(sc.telemetry()["thr_failed_mask"]))
    for i, (name, args) in enumerate(plan.commands):
        wait = plan.waits.get(i)
        if wait is not None:
            _run(sc, wait.after_s, log)
            waited = 0.0
            while wait.steps_mask and (
                    int(sc.telemetry()["predescent_steps"]) & wait.steps_mask) != wait.steps_mask:
                if waited >= wait.timeout_s:
                    raise CheckpointFailed(
                        f"pre-descent stopped before {name}: waited {wait.timeout_s:.0f} s for "
                        f"{wait.why} (steps 0x{int(sc.telemetry()['predescent_steps']):03X}, "
                        f"need 0x{wait.steps_mask:03X})")
                _run(sc, 1.0, log)
                waited += 1.0
            if wait.not_before_pdi_s is not None:
                rest = (plan.pdi_obt_ns - (sc.epoch_ns + sc.time_ns)) * 1e-9 \
                    - wait.not_before_pdi_s
                if rest > 0.0:
                    _run(sc, rest, log)
        try:
            sc.execute_command(name, args)
        except CommandRejected as exc:
            raise CheckpointFailed(f"pre-descent telecommand {name} was refused: "
                                   f"{exc.message}") from exc
        _run(sc, 0.1, log)
    to_go = (plan.pdi_obt_ns - (sc.epoch_ns + sc.time_ns)) * 1e-9 - PDI_LEAD_S
    if to_go < 0.0:
        raise CheckpointFailed(f"the pre-descent sequence ended {-to_go:.0f} s after PDI "
                               f"- {PDI_LEAD_S} s; start the checkpoint earlier")
    _run(sc, to_go, log)
    info = {"pdi_obt_ns": plan.pdi_obt_ns, "perilune_obt_ns": plan.perilune_obt_ns,
            "braking_rows": len(plan.profile.rows), "braking_crc32": plan.profile.crc32,
            "braking_duration_s": plan.profile.duration_s, "od": od.as_dict(),
            "thr_failed_mask": plan.design.thr_failed_mask if plan.design else 0,
            "braking_thrust_max_n": max(r.thrust_n for r in plan.profile.rows),
            "commands": len(plan.commands), "events": log}
    sc.init.extras["prepared"] = info
    return info


def fly_to_terminal(sc: Spacecraft) -> None:
    """:func:`fly_predescent`, then the descent until Terminal Descent begins.

    Raises:
        CheckpointFailed: No Terminal Descent within :data:`TERMINAL_MAX_S` after PDI, or the
            vehicle left Descent mode.
    """
    log = fly_predescent(sc)["events"]
    cyc = sc.fsw_period_ns
    for _ in range(int(TERMINAL_MAX_S * 1e9 / cyc)):
        for name, args in sc.advance(cyc):
            log.append((sc.time_ns * 1e-9, name, args))
            if name == "DESCENT_PHASE" and args["phase"] == "TERMINAL":
                sc.init.extras["prepared"]["terminal_obt_ns"] = sc.epoch_ns + sc.time_ns
                return
        if sc.mode != "DESCENT":
            raise CheckpointFailed(f"the descent left Descent mode (now {sc.mode}) before "
                                   "Terminal Descent")
    raise CheckpointFailed(f"no Terminal Descent within {TERMINAL_MAX_S:.0f} s of PDI")


@register_scenario("pre-descent")
def pre_descent(rng: np.random.Generator, epoch_ns: int | None = None) -> ScenarioInit:
    """S4 13 min before perilune, NORMAL mode: where the pre-descent sequence starts (the
    checkpoints' start, not flown further)."""
    return _checkpoint_start(rng, epoch_ns, "pre-descent",
                             "S4 13 min before perilune, NORMAL mode: fly the pre-descent "
                             "sequence", None)


@register_scenario("pdi")
def pdi(rng: np.random.Generator, epoch_ns: int | None = None) -> ScenarioInit:
    """Descent start: pre-descent done, Descent mode entered, 2 s before PDI ignition."""
    return _checkpoint_start(rng, epoch_ns, "pdi",
                             "descent start: pre-descent flown, Descent mode, 2 s before PDI",
                             fly_predescent)


@register_scenario("terminal")
def terminal(rng: np.random.Generator, epoch_ns: int | None = None) -> ScenarioInit:
    """Start of Terminal Descent (about 120 m), flown from ``pdi`` by the descent GNC."""
    return _checkpoint_start(rng, epoch_ns, "terminal",
                             "start of Terminal Descent (about 120 m), flown from PDI",
                             fly_to_terminal)
