"""The pre-descent uplink plan: every telecommand of the paper's pre-descent sequence, in order.

From the latest orbit-determination state (about 10 minutes before perilune) the ground coasts
the state to PDI in GRGM1200A (PDI :data:`PDI_BEFORE_PERILUNE_S` before the next perilune),
computes the fuel-optimal braking profile for it (:mod:`groundops.braking`), and lists the
telecommands that load it with the OD state, the landing target and the onboard terrain model,
orient to the burn-start attitude, check out the LLRFs, switch star-sensor updates off
(:data:`SSU_OFF_BEFORE_PDI_S` before PDI, at the held attitude) and arm and enter Descent mode,
each with what to wait for before it is sent (:class:`Wait`, onboard time). Procedures, tests
and the ``pdi`` and ``terminal`` scenarios all fly the same list.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import math

import numpy as np

from .braking import ApproachEntry, BrakingError, BrakingProfile, PdiState, Vehicle, plan_braking
from .orbits import GRGM_NAME, MU_MOON_M3_S2, Propagator, gravity_model
from .planner import OdState

#: Terrain model number of the site DEM's onboard (coarse) copy.
TERRAIN_MODEL_ID = 1


@dataclass(frozen=True)
class LandingTarget:
    """Landing target, Moon-fixed (principal-axis frame of the gravity model)."""

    lat_deg: float
    lon_deg: float
    elevation_m: float


PLAN_VEHICLE = Vehicle(main_thrust_n=460.0, main_isp_s=315.0, rct_thrust_n=20.625,
                       rct_isp_s=290.0, n_inner_rct=16)
"""Propulsion the braking plan flies: the 460 N main engine steady on plus up to 330 N of RCT
thrust (460..790 N). The lander has 8 inner-ring RCTs (22 N along +Z, 176 N) and two outer
blocks of 4 (22 N canted 10°, 21.7 N along +Z each); the onboard thrust manager
(``onboard_sim.fsw.descent.ThrustManager``) fills a demand with the inner ring first, then the
active outer block off-modulated, then the passive block held on, ≈ 348 N of axial RCT thrust
in all (460..≈ 808 N). The planner lumps those 16 RCTs into ``n_inner_rct=16`` of 20.625 N at
the RCT Isp: 330 N, below the onboard's 348 N so that the off-modulated block keeps headroom
for attitude torques. So the flown plan uses the outer blocks too, not the "main engine plus
inner RCTs" (460..636 N, :class:`groundops.braking.Vehicle`'s default) of the issue; the
fuel-optimal profile to :data:`PLAN_ENTRY` does fly above 636 N (up to the 790 N bound) in the
second part of Braking."""
PLAN_ENTRY = ApproachEntry(alt_m=7_000.0, v_h_mps=870.0, v_r_mps=-20.0)
"""Approach entry the braking plan targets (altitude above the mean sphere). 870 m/s, not
900: with PDI :data:`PDI_BEFORE_PERILUNE_S` before the perilune the D'Souza law asks 99 % of
T_max at Approach entry in the nominal case and 112 % with the main engine 3 % weak and the
heaviest vehicle (455 kg), which the saturated guidance still flies to the target; 900 m/s
from 60 s asked 113 % nominal and 127 % there, and such runs sank to the Turn floor short of
the site (docs/montecarlo.md)."""
PDI_BEFORE_PERILUNE_S = 70.0
"""PDI is this long before the perilune, s: the site lies about 100 km beyond the reach of a
Braking started at the perilune; an earlier PDI gives the Approach the distance to brake from
:data:`PLAN_ENTRY` within the thrust (≈ 200 km, ≈ 500 s)."""
ALL_PREDESCENT_STEPS = 0x1FF
"""``predescent_steps`` bits 0..8 (every step before arming, onboard ``PredescentStep``)."""
SSU_DISABLED_BIT = 0x002
"""``predescent_steps`` bit of SSU_DISABLED."""
SSU_OFF_BEFORE_PDI_S = 120.0
"""Star-sensor updates go off this long before PDI, onboard s: after the slew, at the held
burn-start attitude, so the attitude filter corrects what the slew did and the gyro-only
propagation lasts the descent and not ten minutes more (every Δv the navigation integrates is
tilted by the attitude knowledge error: ≈ 1 m of landing error per µrad, docs/montecarlo.md).
The paper only asks the updates off "during burns or manoeuvres where high attitude rates are
expected"; the slew itself is covered by the onboard rate gate."""


OFFMOD_DUTY = 0.94
"""Mean duty of the off-modulated (attitude-controlling) outer block in the descent, as the
onboard thrust manager counts it (``onboard_sim.fsw.descent.DescentConfig.offmod_duty``)."""


def available_thrust_n(thr_failed_mask: int = 0) -> float:
    """Largest total descent thrust with these RCTs declared failed, N.

    What the onboard thrust manager can allocate: the main engine, the usable inner-ring
    RCTs (a declared inner RCT and its matched partner are out, paper "Actuator failure
    scenarios"), the active outer block off-modulated and the passive block held on; a block
    with a declared failure is out (the other one takes attitude control, its spare thrust is
    lost). Axial (+Z) components, from the lander's RCT layout.

    Args:
        thr_failed_mask: Bit i set: RCT i declared failed (TM ``thr_failed_mask``).

    Returns:
        Main engine plus axial RCT thrust, N (≈ 804 N nominal, ≈ 717 N with an outer block
        out, ≈ 760 N with an inner pair out).

    Raises:
        BrakingError: Bits outside RCT 0..15, or both outer blocks have a declared failure
            (no block for attitude control: no descent).
    """
    from onboard_sim.actuators import lander_rct_layout   # mission data shared with the sim

    specs = lander_rct_layout()
    mask = int(thr_failed_mask)
    if mask < 0 or mask >> len(specs):
        raise BrakingError(f"thr_failed_mask 0x{mask:X} names thrusters outside RCT 0.."
                           f"{len(specs) - 1}; pass the telemetry's thr_failed_mask")
    failed = {s.index for s in specs if mask >> s.index & 1}
    axial = {s.index: s.thrust_n * s.direction_B[2] for s in specs}
    partner = {s.index: s.partner for s in specs}
    inner_out = failed | {partner[j] for j in failed if partner[j] >= 0}
    inner_n = sum(axial[s.index] for s in specs if s.block == 0 and s.index not in inner_out)
    blocks = {b: [s.index for s in specs if s.block == b] for b in (1, 2)}
    healthy = [b for b in (1, 2) if not failed & set(blocks[b])]
    if not healthy:
        raise BrakingError("both outer RCT blocks have a declared failure: no block is left for "
                           "attitude control and the descent cannot be flown; no-go")
    block_n = [sum(axial[j] for j in blocks[b]) for b in healthy]
    # One healthy block: it is the active (off-modulated) one; two: either is active.
    outer_n = OFFMOD_DUTY * block_n[0] + sum(block_n[1:])
    return PLAN_VEHICLE.main_thrust_n + inner_n + outer_n


@dataclass(frozen=True)
class PlanDesign:
    """What the braking plan is built for: propulsion, Approach entry and PDI placement.

    Attributes:
        vehicle: Propulsion the braking profile may use.
        entry: Approach entry conditions the profile ends at.
        pdi_before_perilune_s: PDI this long before the next perilune, s.
        thrust_available_n: Largest thrust the vehicle gives with its declared failures, N.
        thr_failed_mask: The declared RCT failures planned for.
    """

    vehicle: Vehicle
    entry: ApproachEntry
    pdi_before_perilune_s: float
    thrust_available_n: float
    thr_failed_mask: int = 0


DEGRADED_DESIGNS: tuple[tuple[float, ApproachEntry, float], ...] = (
    (750.0, ApproachEntry(alt_m=7_000.0, v_h_mps=830.0, v_r_mps=-20.0), 90.0),
    (710.0, ApproachEntry(alt_m=7_000.0, v_h_mps=780.0, v_r_mps=-20.0), 110.0),
)
"""``(least available thrust N, Approach entry, PDI before perilune s)`` of the degraded plans,
highest thrust first; a plan uses the first row its available thrust reaches. Rows: an inner
pair out (≈ 760 N) and an outer block out (≈ 717 N). The Approach (D'Souza) asks ≈ 99 % of its
ceiling at entry in the nominal plan; with less thrust the plan enters the Approach slower and
places PDI earlier so that the Approach flies within the reduced ceiling (measured figures in
docs/descent_interfaces.md, "Single RCT failure before the descent")."""


def plan_design(thr_failed_mask: int = 0) -> PlanDesign:
    """The plan's propulsion, Approach entry and PDI lead for the declared RCT failures.

    No failure: :data:`PLAN_VEHICLE`, :data:`PLAN_ENTRY`, :data:`PDI_BEFORE_PERILUNE_S` (the
    nominal plan, unchanged). With failures the braking profile's upper bound keeps the
    nominal plan's margin below :func:`available_thrust_n` (≈ 14 N, for attitude torques) and
    the entry and lead come from :data:`DEGRADED_DESIGNS` (paper, "Risk mitigation": a single
    RCT failure before the descent is designed for; none during it is reconfigured).

    Raises:
        BrakingError: Both outer blocks failed, or less thrust than any degraded design.
    """
    mask = int(thr_failed_mask)
    if mask == 0:
        return PlanDesign(PLAN_VEHICLE, PLAN_ENTRY, PDI_BEFORE_PERILUNE_S, available_thrust_n(0))
    cap_n = available_thrust_n(mask)
    top_n = cap_n - (available_thrust_n(0) - PLAN_VEHICLE.t_max_n)
    vehicle = replace(PLAN_VEHICLE, rct_thrust_n=(top_n - PLAN_VEHICLE.main_thrust_n)
                      / PLAN_VEHICLE.n_inner_rct)
    for least_n, entry, lead in DEGRADED_DESIGNS:
        if cap_n >= least_n:
            return PlanDesign(vehicle, entry, lead, cap_n, mask)
    raise BrakingError(f"the declared RCT failures (mask 0x{mask:04X}) leave {cap_n:.0f} N, less "
                       f"than any degraded plan ({DEGRADED_DESIGNS[-1][0]:.0f} N): only a single "
                       "RCT failure is designed for; no-go")


DEGRADED_EVIDENCE: dict[str, tuple[int, int, str]] = {
    "outer": (1098, 1100, "the lightest vehicles land with the least propellant: 1 of 1000 "
                          "with block 2 out ran dry before touchdown (1.3 m/s), and 1 touched "
                          "down at 1.0 m/s"),
    "inner": (100, 100, "at least 2.5 kg of propellant left"),
}
"""What the Monte Carlo of each degraded plan showed: ``(runs landed within the criteria, runs,
what to expect)``, from the kept campaigns ``docs/montecarlo_rct/`` (RCT 0 and RCT 4 for an
outer block, 100 and 1000 runs; RCT 8 for an inner pair, 100; seed 2026, default dispersions).
A test keeps these counts equal to the kept summaries."""


def degraded_outlook(thr_failed_mask: int) -> str | None:
    """The Monte Carlo evidence for the plan these declared RCT failures get, in words, for the
    flight director's go/no-go; None with no failure.

    Raises:
        BrakingError: As :func:`available_thrust_n` (bits outside RCT 0..15).
    """
    from onboard_sim.actuators import lander_rct_layout   # mission data shared with the sim

    mask = int(thr_failed_mask)
    available_thrust_n(mask)
    if not mask:
        return None
    specs = lander_rct_layout()
    outer = any(mask >> s.index & 1 and s.block != 0 for s in specs)
    ok, n, expect = DEGRADED_EVIDENCE["outer" if outer else "inner"]
    what = "an outer RCT block out" if outer else "an inner RCT pair out"
    return (f"Monte Carlo of the degraded plan with {what}: {ok} of {n} dispersed runs met "
            f"every landing criterion ({100.0 * ok / n:.1f} %); {expect}")


@dataclass(frozen=True)
class Wait:
    """What to wait for before sending a command of the plan (onboard time).

    Attributes:
        after_s: Onboard seconds after the previous command completed.
        steps_mask: ``predescent_steps`` bits that must all be set (0: none).
        timeout_s: Longest wait for ``steps_mask``, onboard s; then the sequence stops (no-go).
        why: What the wait is for, in words.
        not_before_pdi_s: Then, if set, not before this long before PDI (the plan's
            ``pdi_obt_ns``), onboard s.
    """

    after_s: float = 0.0
    steps_mask: int = 0
    timeout_s: float = 0.0
    why: str = ""
    not_before_pdi_s: float | None = None

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {"after_s": self.after_s, "steps_mask": self.steps_mask,
                "timeout_s": self.timeout_s, "why": self.why,
                "not_before_pdi_s": self.not_before_pdi_s}


@dataclass
class PreDescentPlan:
    """The telecommands of the pre-descent sequence and what they were computed from.

    Attributes:
        waits: Command index → what to wait for before sending it.
    """

    od: OdState
    pdi_obt_ns: int
    profile: BrakingProfile
    target: LandingTarget
    terrain_crc32: int
    commands: list[tuple[str, dict[str, Any]]] = field(default_factory=list)
    active_llrf: int = 1
    waits: dict[int, Wait] = field(default_factory=dict)
    perilune_obt_ns: int = 0
    design: PlanDesign | None = None
    """What the plan was built for (None: built by hand)."""

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready; each command carries its ``wait`` (or null)."""
        return {"od": self.od.as_dict(), "pdi_obt_ns": self.pdi_obt_ns,
                "perilune_obt_ns": self.perilune_obt_ns,
                "target": vars(self.target), "terrain_crc32": self.terrain_crc32,
                "braking": {"rows": len(self.profile.rows), "crc32": self.profile.crc32,
                            "duration_s": self.profile.duration_s,
                            "downrange_m": self.profile.downrange_m,
                            "propellant_kg": self.profile.propellant_kg,
                            "thrust_max_n": max(r.thrust_n for r in self.profile.rows)},
                "design": None if self.design is None else {
                    "thr_failed_mask": self.design.thr_failed_mask,
                    "thrust_available_n": self.design.thrust_available_n,
                    "thrust_max_n": self.design.vehicle.t_max_n,
                    "pdi_before_perilune_s": self.design.pdi_before_perilune_s,
                    "entry": self.design.entry.as_dict()},
                "commands": [{"name": n, "args": a,
                              "wait": self.waits[i].as_dict() if i in self.waits else None}
                             for i, (n, a) in enumerate(self.commands)]}


def pdi_state(od: OdState, *, mass_kg: float,
              pdi_before_perilune_s: float = PDI_BEFORE_PERILUNE_S,
              gravity: str = GRGM_NAME) -> tuple[PdiState, int]:
    """The state at PDI: the OD state coasted in ``gravity`` to the next perilune less the lead.

    Returns:
        (PDI state, perilune onboard time ns).

    Raises:
        BrakingError: No perilune within an orbit, or PDI would precede the OD epoch.
    """
    prop = Propagator(gravity_model(gravity, od.t_ns))
    y0 = np.array([*od.r_I_m, *od.v_I_mps, mass_kg], float)
    r0 = float(np.linalg.norm(od.r_I_m))
    a = 1.0 / (2.0 / r0 - float(np.dot(od.v_I_mps, od.v_I_mps)) / MU_MOON_M3_S2)
    if not a > 0.0:
        raise BrakingError("OD state is not on a bound orbit; PDI needs an elliptic orbit")
    period = 2.0 * math.pi * math.sqrt(a ** 3 / MU_MOON_M3_S2)
    peri = [ap for ap in prop.apsides(0.0, y0, 1.05 * period) if ap.kind == "perilune"]
    if not peri:
        raise BrakingError("no perilune within one orbit of the OD epoch; check the OD state")
    t_pdi = peri[0].t_s - pdi_before_perilune_s
    if t_pdi < 60.0:
        raise BrakingError(f"PDI would be {t_pdi:.0f} s after the OD epoch: the OD state must be "
                           "at least 60 s before PDI (the paper's is 10 min before the "
                           "perilune); take a newer OD for the next perilune or plan later")
    y = prop.coast(0.0, y0, t_pdi)
    t_ns = od.t_ns + int(round(t_pdi * 1e9))
    return (PdiState(tuple(y[:3]), tuple(y[3:6]), mass_kg, t_ns),
            od.t_ns + int(round(peri[0].t_s * 1e9)))


def _site_and_terrain(target: LandingTarget | None, terrain_crc32: int | None
                      ) -> tuple[LandingTarget, int]:
    # The landing site and its DEM are mission data shared with the simulation.
    from onboard_sim.terrain import default_site

    if target is None:
        site = default_site()
        target = LandingTarget(site.lat_deg, site.lon_deg, site.elevation_m)
    if terrain_crc32 is None:
        terrain_crc32 = onboard_terrain_crc32()
    return target, terrain_crc32


def onboard_terrain_crc32() -> int:
    """CRC-32 of the onboard (coarse) copy of the site DEM that LLRF aiding uses."""
    from onboard_sim.terrain import default_terrain

    terrain = default_terrain()
    model = terrain.coarse_copy() if hasattr(terrain, "coarse_copy") else terrain
    return int(model.crc32())


def build_plan(od: OdState | Mapping[str, Any], *, mass_kg: float,
               target: LandingTarget | None = None, terrain_crc32: int | None = None,
               llrf: int = 1, n_nodes: int = 32,
               pdi_before_perilune_s: float | None = None,
               entry: ApproachEntry | None = None, vehicle: Vehicle | None = None,
               gravity: str = GRGM_NAME, thr_failed_mask: int = 0) -> PreDescentPlan:
    """The pre-descent telecommands from an OD state.

    Args:
        od: OD state (or a truth dict), about 10 minutes before perilune.
        mass_kg: Vehicle mass expected at PDI, kg (the onboard estimate in a rehearsal).
        target: Landing target; default the simulation's site.
        terrain_crc32: CRC-32 of the onboard terrain model; default the simulation's.
        llrf: LLRF to make active (1 or 2).
        n_nodes: Rows of the braking table.
        pdi_before_perilune_s: PDI this long before the next perilune, s; None: the
            :func:`plan_design` lead for ``thr_failed_mask``.
        entry: Approach entry conditions the braking profile ends at; None: the design's.
        vehicle: Propulsion the braking profile may use; None: the design's.
        gravity: Field the OD state is coasted in to PDI (planner names).
        thr_failed_mask: RCTs declared failed (TM ``thr_failed_mask``); the plan is built for
            the thrust they leave (:func:`plan_design`). 0: the nominal plan.

    Returns:
        The plan with ``commands`` in flight order.

    Raises:
        BrakingError: No feasible profile, or failures no degraded plan covers.
    """
    design = plan_design(thr_failed_mask)
    if pdi_before_perilune_s is None:
        pdi_before_perilune_s = design.pdi_before_perilune_s
    entry = design.entry if entry is None else entry
    vehicle = design.vehicle if vehicle is None else vehicle
    od = od if isinstance(od, OdState) else OdState.from_dict(od)
    target, terrain_crc32 = _site_and_terrain(target, terrain_crc32)
    if llrf not in (1, 2):
        raise BrakingError(f"llrf must be 1 or 2, got {llrf!r}")
    pdi, t_peri_ns = pdi_state(od, mass_kg=mass_kg, pdi_before_perilune_s=pdi_before_perilune_s,
                               gravity=gravity)
    profile = plan_braking(pdi, entry=entry, vehicle=vehicle, n_nodes=n_nodes)
    assert pdi.t_ns is not None
    waits: dict[int, Wait] = {}
    cmds: list[tuple[str, dict[str, Any]]] = []
    r, v = od.r_I_m, od.v_I_mps
    cmds.append(("NAV_LOAD_OD", {"r_x_m": r[0], "r_y_m": r[1], "r_z_m": r[2], "v_x_mps": v[0],
                                 "v_y_mps": v[1], "v_z_mps": v[2],
                                 "epoch_obt_s": od.t_ns / 1e9}))
    for row in profile.to_uplink_rows():
        cmds.append(("BRAKING_ROW", {k: row[k] for k in ("index", "t_s", "pitch_deg",
                                                         "thrust_n")}))
    cmds.append(("BRAKING_COMMIT", {**profile.to_commit_args(), "pdi_obt_s": pdi.t_ns / 1e9}))
    cmds.append(("LANDING_TARGET", {"lat_deg": target.lat_deg, "lon_deg": target.lon_deg,
                                    "elevation_m": target.elevation_m}))
    cmds.append(("TERRAIN_LOAD", {"model_id": TERRAIN_MODEL_ID, "crc32": terrain_crc32}))
    cmds.append(("ORIENT_BURN_START", {}))
    for index in (1, 2):
        cmds.append(("LLRF_POWER", {"index": index, "on": True}))
    for index in (1, 2):
        if index == 1:
            waits[len(cmds)] = Wait(after_s=5.0, why="LLRF warm-up after power on")
        cmds.append(("LLRF_CHECKOUT", {"index": index}))
    waits[len(cmds)] = Wait(after_s=12.0, why="the 10 s LLRF checkout window")
    cmds.append(("LLRF_SELECT", {"index": llrf}))
    waits[len(cmds)] = Wait(steps_mask=ALL_PREDESCENT_STEPS & ~SSU_DISABLED_BIT,
                            timeout_s=600.0, not_before_pdi_s=SSU_OFF_BEFORE_PDI_S,
                            why="every other pre-descent step done (burn-start attitude "
                                "reached), then star-sensor updates until "
                                f"{SSU_OFF_BEFORE_PDI_S:.0f} s before PDI")
    cmds.append(("SSU_ENABLE", {"enabled": False}))
    waits[len(cmds)] = Wait(steps_mask=ALL_PREDESCENT_STEPS, timeout_s=5.0,
                            why="every pre-descent step done")
    cmds.append(("DESCENT_ARM", {}))
    cmds.append(("DESCENT_ENTER", {}))
    return PreDescentPlan(od, pdi.t_ns, profile, target, terrain_crc32, cmds, llrf, waits,
                          t_peri_ns, design)
