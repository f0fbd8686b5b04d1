"""Ground manoeuvre planner for the lunar orbit phase: POI, CRC and DOI.

From an orbit-determination state it computes the Δv, the burn attitude and the ignition time of
the paper's orbit manoeuvres ("The mission profile"):

* **POI** (parking orbit insertion): S1 100 × 6700 km → S2 100 × 2000 km, at perilune.
* **CRC** (circularisation): S2 → S3 100 × 100 km, at perilune.
* **DOI** (descent orbit insertion): S3 → S4 12.6 × 100 km, at the apolune of S4 (the burn point),
  the perilune half a revolution later.

Strategy (all three):
    1. Impulsive solution: retrograde (anti-velocity) Δv at the burn point, closed form
       (Hohmann-like: POI/CRC lower the apolune from the perilune, DOI lowers the perilune from
       the apolune; :func:`hohmann_doi_dv_mps` is the textbook value for DOI).
    2. Finite burn: constant thrust (460 N, Isp 315 s for the main engine) along a fixed
       inertial direction (the sequencer's INERTIAL attitude reference), centred in time on the
       impulsive point. The burn and the coast after it are propagated numerically (scipy
       DOP853) with the planning gravity model, and the unknowns are corrected until the
       resulting orbit is on target:

       * DOI: Δv (secant iterations from the closed-form slope ∂r_p/∂Δv = −4 a² v_a / μ ≈
         −4.2 km per m/s) so that the *geometric* perilune (minimum radius along the propagated
         trajectory, pass ``perilune_pass``) is at the target altitude to 0.1 m. With a
         perilune direction, the burn-centre time too (Newton, finite differences).
       * POI: Δv so that the geometric apolune after the burn is the target to 1 m; the
         perilune stays (a retrograde burn at perilune cannot move it). With
         ``target_perilune_alt_m`` the in-plane pitch of the thrust is solved as well.
       * CRC: Δv, pitch and burn-centre time by least squares so that the osculating orbit
         after the burn has a = R + 100 km and the smallest eccentricity reachable: a ~6 min
         (~25° of arc) burn cannot make it exactly 0 (point mass: 99.99 × 100.01 km).

    The Δv commanded (``dv_mps``) is the accelerometer-sensed (non-gravitational) Δv of the
    burn, ``Isp g0 ln(m0/m1)``, which is what the sequencer's DV end mode integrates. Finite-burn
    losses over the impulsive Δv: DOI 0.5 mm/s (26 s), POI 0.58 m/s (297 s), CRC 1.06 m/s
    (352 s).

Gravity for planning (``gravity`` option, :func:`groundops.orbits.gravity_model`):
    * "j2" (default): point mass + J2 about the IAU pole; 0.1 s per DOI plan.
    * "point": point mass.
    * "grgm1200a": the truth's field (GRGM1200A degree/order 20, DE430 PA frame, evaluated by
      ``onboard_sim.gravity``); a few seconds per DOI plan.
    * a callable ``g(t_unix_s, r_I_m) -> a_I`` (absolute time, Unix seconds).

    Expected DOI perilune error against the degree-20 truth field (100 km terminator orbit of
    the scenarios, 12 burn points over one revolution, measured with this module's propagator):
    "j2" −316…+24 m on the first perilune (rms 156 m), −554…+291 m on the third; "point"
    −593…+35 m (rms 376 m); "grgm1200a" 0.0 m. The ±300 m requirement therefore needs
    "grgm1200a" (or luck with the burn longitude); the remaining error is then the OD error
    (~5 m rms with the correlated model below) and the burn execution (±0.07 m/s of Δv is
    ±300 m).

Orbit-determination errors: the paper's ("Orbit navigation") 1σ RIC uncertainties: position
radial 7.5 m, in-track 160 m, cross-track 35 m; velocity radial 15 cm/s, in-track 0.6 cm/s,
cross-track 7.8 cm/s. The paper gives no correlations; by default the in-track/radial-velocity
and radial/in-track-velocity pairs are drawn fully correlated, as a timing error at fixed
energy, which the numbers match (:func:`ric_error_draw`); ``correlated=False`` draws all six
independently.

Times are absolute onboard time, integer ns since the Unix epoch. Frame I is the Moon-centred
EME2000 frame of the simulation. Nothing here imports the onboard flight software.

Example::

    od = od_from_truth(truth, np.random.default_rng(7))
    m = plan("doi", od, mass_kg=455.0)
    client.send("DV_CONFIGURE", m.to_dv_configure_args())
    client.send("DV_START", m.to_dv_start_args())
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import brentq, least_squares
from scipy.spatial.transform import Rotation

from onboard_sim.environment import MU_MOON_M3_S2, R_MOON_M

from .orbits import (
    G0_MPS2,
    Elements,
    GravityFn,
    Propagator,
    elements_from_state,
    gravity_model,
    ric_basis,
)

OD_SIGMA_POS_RIC_M: tuple[float, float, float] = (7.5, 160.0, 35.0)
"""Paper's OD position uncertainty, 1σ radial, in-track, cross-track, m."""
OD_SIGMA_VEL_RIC_MPS: tuple[float, float, float] = (0.15, 0.006, 0.078)
"""Paper's OD velocity uncertainty, 1σ radial, in-track, cross-track, m/s."""

ENGINES: dict[str, tuple[float, float]] = {"MAIN": (460.0, 315.0), "RCT": (8 * 22.0, 290.0)}
"""Engine → (thrust N, Isp s). MAIN: 460 N at 315 s (gnc_reference.md §6). RCT: the eight
inner-ring 22 N thrusters along +Z at 290 s (onboard_sim.actuators)."""

NOMINAL_MASS_KG: dict[str, float] = {"POI": 528.0, "CRC": 494.6, "DOI": 455.0}
"""Vehicle mass before each burn when none is given, kg: the masses of the ``capture``,
``parking`` and ``lunar-orbit`` scenarios (455 kg in S3, the rocket equation back through CRC
and POI at 315 s)."""

_A_WEIGHT = 100.0  # CRC least squares: semi-major axis error weighs 100× the a·e components


class PlannerError(ValueError):
    """A manoeuvre cannot be planned as asked; the message says what to change."""


# --- orbit determination ----------------------------------------------------------------------


@dataclass(frozen=True)
class OdState:
    """An orbit-determination state.

    Attributes:
        t_ns: Epoch of the state, onboard time (Unix-epoch ns).
        r_I_m: (3,) position wrt the Moon's centre, frame I, m.
        v_I_mps: (3,) velocity, frame I, m/s.
    """

    t_ns: int
    r_I_m: tuple[float, float, float]
    v_I_mps: tuple[float, float, float]

    def __post_init__(self) -> None:
        object.__setattr__(self, "t_ns", int(self.t_ns))
        for name in ("r_I_m", "v_I_mps"):
            val = tuple(float(x) for x in getattr(self, name))
            if len(val) != 3 or not all(math.isfinite(x) for x in val):
                raise PlannerError(f"{name} must be 3 finite numbers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, val)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready ``{"t_ns", "r_I_m", "v_I_mps"}``."""
        return {"t_ns": self.t_ns, "r_I_m": list(self.r_I_m), "v_I_mps": list(self.v_I_mps)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> OdState:
        """Inverse of :meth:`as_dict`; also accepts a ``Spacecraft.truth()`` dict
        (``time_ns`` + ``epoch_ns``, ``r_BM_I_m``, ``v_BM_I_mps``).

        Raises:
            PlannerError: Keys missing.
        """
        try:
            if "t_ns" in d:
                return cls(int(d["t_ns"]), tuple(d["r_I_m"]), tuple(d["v_I_mps"]))
            return cls(int(d["epoch_ns"]) + int(d["time_ns"]), tuple(d["r_BM_I_m"]),
                       tuple(d["v_BM_I_mps"]))
        except KeyError as exc:
            raise PlannerError(
                f"OD state needs t_ns, r_I_m [3] and v_I_mps [3] (or a truth dict with "
                f"time_ns, epoch_ns, r_BM_I_m, v_BM_I_mps); missing {exc}") from None
        except PlannerError:
            raise
        except (TypeError, ValueError, OverflowError) as exc:
            raise PlannerError(
                f"OD state: t_ns must be an integer (Unix ns), r_I_m and v_I_mps three numbers "
                f"each ({exc})") from None

    @property
    def elements(self) -> Elements:
        """Osculating two-body elements."""
        return elements_from_state(self.r_I_m, self.v_I_mps)


def ric_error_draw(rng: np.random.Generator, *, correlated: bool = True,
                   sigma_pos_ric_m: Sequence[float] = OD_SIGMA_POS_RIC_M,
                   sigma_vel_ric_mps: Sequence[float] = OD_SIGMA_VEL_RIC_MPS
                   ) -> tuple[np.ndarray, np.ndarray]:
    """One OD error draw in RIC axes with the paper's 1σ per axis.

    Six standard normals are always drawn (ξ_R, ξ_I, ξ_C for position, then ξ4, ξ5, ξ_vC), so
    the generator advances the same way in both models.

    * ``correlated=True`` (default): δr = σ_r·(ξ_R, ξ_I, ξ_C), δv_R = −σ_vR·ξ_I,
      δv_I = −σ_vI·ξ_R, δv_C = σ_vC·ξ_vC. The paper's numbers are those of an error that is
      mostly a timing (along-track) offset at well-determined energy: a time offset δt gives
      δs_I = v δt and δv_R = −n δs_I, and an energy-preserving radial offset gives
      δv_I = −n δr_R; at 100 km n·160 m = 14.2 cm/s (paper: 15) and n·7.5 m = 0.67 cm/s
      (paper: 0.6). Drawn independently, those pairs would fake an eccentricity error of
      ~1e-4 (≈150 m of DOI perilune, 1σ) that a Doppler OD does not have.
    * ``correlated=False``: the six components independent.

    Returns:
        (δr_RIC m, δv_RIC m/s), each (3,).
    """
    sp = np.asarray(sigma_pos_ric_m, float)
    sv = np.asarray(sigma_vel_ric_mps, float)
    xi = rng.standard_normal(6)
    dr = sp * xi[:3]
    if correlated:
        dv = np.array([-sv[0] * xi[1], -sv[1] * xi[0], sv[2] * xi[5]])
    else:
        dv = sv * xi[3:]
    return dr, dv


def od_from_truth(truth_state: OdState | Mapping[str, Any] | Sequence[Any],
                  rng: np.random.Generator, *, correlated: bool = True,
                  sigma_pos_ric_m: Sequence[float] = OD_SIGMA_POS_RIC_M,
                  sigma_vel_ric_mps: Sequence[float] = OD_SIGMA_VEL_RIC_MPS) -> OdState:
    """Truth plus one draw of the paper's OD errors (see :func:`ric_error_draw`).

    Args:
        truth_state: An exact :class:`OdState`, a ``Spacecraft.truth()`` dict, or
            ``(t_ns, r_I_m, v_I_mps)``.
        rng: Generator of the draw (six normals).
        correlated: Along-track/radial-velocity and radial/in-track-velocity pairs fully
            correlated (default) or all six components independent.
        sigma_pos_ric_m: 1σ position error, radial, in-track, cross-track, m.
        sigma_vel_ric_mps: 1σ velocity error, same axes, m/s.

    Returns:
        The OD state at the truth's epoch.
    """
    if isinstance(truth_state, OdState):
        truth = truth_state
    elif isinstance(truth_state, Mapping):
        truth = OdState.from_dict(truth_state)
    else:
        t, r, v = truth_state
        truth = OdState(int(t), tuple(r), tuple(v))
    m = ric_basis(truth.r_I_m, truth.v_I_mps)
    dr, dv = ric_error_draw(rng, correlated=correlated, sigma_pos_ric_m=sigma_pos_ric_m,
                            sigma_vel_ric_mps=sigma_vel_ric_mps)
    return OdState(truth.t_ns, tuple(np.asarray(truth.r_I_m) + m.T @ dr),
                   tuple(np.asarray(truth.v_I_mps) + m.T @ dv))


# --- results ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Manoeuvre:
    """A planned burn and the orbit it is predicted to give.

    Attributes:
        name: "POI", "CRC" or "DOI".
        start_obt_ns: Ignition, onboard time (Unix-epoch ns).
        dv_mps: Sensed (non-gravitational) Δv magnitude to command, m/s.
        dir_I: (3,) unit thrust direction (+Z_B), frame I.
        duration_s: Burn duration at the planning thrust and mass, s.
        engine: "MAIN" or "RCT".
        perilune_alt_m: Predicted perilune altitude: for DOI the geometric minimum of the targeted
            pass, for POI/CRC the first geometric perilune after the burn, m.
        apolune_alt_m: Predicted geometric apolune altitude after the burn, m.
        perilune_obt_ns: Time of that perilune, Unix-epoch ns.
        centre_obt_ns: Burn centre (= impulsive point unless re-timed by the targeting), ns.
        impulsive_dv_mps: Impulsive Δv of the same transfer (closed form), m/s.
        q_BI: Burn attitude (w-first): +Z_B along dir_I, +X_B as close as possible to the Sun
            (``sun_I`` option) or else to the orbit normal.
        elements_after: Osculating elements at burn end (two-body, for display).
        thrust_n, isp_s, mass_kg: Planning assumptions. propellant_kg: predicted use, kg.
        gravity: Name of the planning gravity model.
        max_duration_s: Timer back-up for the DV end mode, s. settle_s: settle before ignition, s.
        iterations: Newton iterations of the finite-burn targeting.
        od_t_ns: Epoch of the OD state used.
    """

    name: str
    start_obt_ns: int
    dv_mps: float
    dir_I: tuple[float, float, float]
    duration_s: float
    engine: str
    perilune_alt_m: float
    apolune_alt_m: float
    perilune_obt_ns: int
    centre_obt_ns: int
    impulsive_dv_mps: float
    q_BI: tuple[float, float, float, float]
    elements_after: Elements
    thrust_n: float
    isp_s: float
    mass_kg: float
    propellant_kg: float
    gravity: str
    max_duration_s: float
    settle_s: float
    iterations: int
    od_t_ns: int
    extras: dict[str, Any] = field(default_factory=dict)

    def to_dv_configure_args(self) -> dict[str, Any]:
        """Arguments of the ``DV_CONFIGURE`` telecommand (accelerometer end mode, inertial
        attitude reference)."""
        return {"engine": self.engine, "dv_mps": float(self.dv_mps),
                "dir_x": float(self.dir_I[0]), "dir_y": float(self.dir_I[1]),
                "dir_z": float(self.dir_I[2]), "end_mode": "DV",
                "max_duration_s": float(self.max_duration_s), "settle_s": float(self.settle_s),
                "attitude_ref": "INERTIAL"}

    def to_dv_start_args(self) -> dict[str, float]:
        """Arguments of ``DV_START``: ignition as Unix seconds (float)."""
        return {"start_obt_s": self.start_obt_ns / 1e9}

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready summary (the HTTP endpoint returns this)."""
        return {
            "name": self.name, "start_obt_ns": self.start_obt_ns,
            "start_obt_s": self.start_obt_ns / 1e9, "dv_mps": self.dv_mps,
            "dir_I": list(self.dir_I), "duration_s": self.duration_s, "engine": self.engine,
            "perilune_alt_m": self.perilune_alt_m, "apolune_alt_m": self.apolune_alt_m,
            "perilune_obt_ns": self.perilune_obt_ns, "centre_obt_ns": self.centre_obt_ns,
            "impulsive_dv_mps": self.impulsive_dv_mps, "q_BI": list(self.q_BI),
            "elements_after": self.elements_after.as_dict(), "thrust_n": self.thrust_n,
            "isp_s": self.isp_s, "mass_kg": self.mass_kg, "propellant_kg": self.propellant_kg,
            "gravity": self.gravity, "max_duration_s": self.max_duration_s,
            "settle_s": self.settle_s, "iterations": self.iterations, "od_t_ns": self.od_t_ns,
            "dv_configure_args": self.to_dv_configure_args(),
            "dv_start_args": self.to_dv_start_args(),
            **({"extras": _jsonable(self.extras)} if self.extras else {}),
        }


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, np.ndarray)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return x


# --- closed forms -----------------------------------------------------------------------------


def hohmann_doi_dv_mps(circular_alt_m: float = 100e3, perilune_alt_m: float = 12.6e3,
                       mu: float = MU_MOON_M3_S2) -> float:
    """Impulsive DOI from a circular orbit: v_circ − v_apolune of the transfer ellipse, m/s."""
    ra, rp = R_MOON_M + circular_alt_m, R_MOON_M + perilune_alt_m
    return math.sqrt(mu / ra) - math.sqrt(mu * (2.0 / ra - 2.0 / (ra + rp)))


def burn_duration_s(dv_mps: float, mass_kg: float, thrust_n: float, isp_s: float) -> float:
    """Constant-thrust duration giving a sensed Δv (rocket equation), s."""
    c = isp_s * G0_MPS2
    return mass_kg * c / thrust_n * (1.0 - math.exp(-dv_mps / c))


def burn_attitude_q_BI(dir_I: Sequence[float], x_hint_I: Sequence[float]
                       ) -> tuple[float, float, float, float]:
    """Attitude with +Z_B along ``dir_I`` and +X_B as close as possible to ``x_hint_I``.

    Returns:
        q_BI, w-first, w ≥ 0 (columns of its DCM are the body axes in I).

    Raises:
        PlannerError: The hint is parallel to the thrust direction.
    """
    z = np.asarray(dir_I, float)
    z = z / np.linalg.norm(z)
    s = np.asarray(x_hint_I, float)
    x = s - (s @ z) * z
    if np.linalg.norm(x) < 1e-6 * max(1e-300, float(np.linalg.norm(s))):
        raise PlannerError("the +X hint (sun_I) is parallel to the thrust direction; give "
                           "another sun_I or leave it out")
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    qx, qy, qz, qw = Rotation.from_matrix(np.column_stack([x, y, z])).as_quat()
    if qw < 0.0:
        qw, qx, qy, qz = -qw, -qx, -qy, -qz
    return (float(qw), float(qx), float(qy), float(qz))


# --- planning core ----------------------------------------------------------------------------


@dataclass
class _Setup:
    od: OdState
    gravity: GravityFn
    gravity_name: str
    prop: Propagator
    y0: np.ndarray  # (7,) OD state with mass, at t = 0 (= od.t_ns)
    thrust_n: float
    isp_s: float
    mass_kg: float
    engine: str
    t_min_s: float  # earliest ignition, s after od.t_ns


def _setup(name: str, od: OdState, *, mass_kg: float | None, engine: str,
           thrust_n: float | None, isp_s: float | None, gravity: str | GravityFn,
           min_lead_s: float) -> _Setup:
    if not isinstance(od, OdState):
        raise PlannerError(f"od must be an OdState, got {type(od).__name__}")
    engine = str(engine).upper()
    if engine not in ENGINES:
        raise PlannerError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    f_nom, isp_nom = ENGINES[engine]
    thrust = _num("thrust_n", f_nom if thrust_n is None else thrust_n)
    isp = _num("isp_s", isp_nom if isp_s is None else isp_s)
    mass = _num("mass_kg", NOMINAL_MASS_KG[name] if mass_kg is None else mass_kg)
    min_lead_s = _num("min_lead_s", min_lead_s)
    for label, val in (("thrust_n", thrust), ("isp_s", isp), ("mass_kg", mass)):
        if not (math.isfinite(val) and val > 0.0):
            raise PlannerError(f"{label} must be a positive number, got {val!r}")
    if not (math.isfinite(min_lead_s) and min_lead_s >= 0.0):
        raise PlannerError(f"min_lead_s must be >= 0 s, got {min_lead_s!r}")
    try:
        el = od.elements
    except ValueError as exc:
        raise PlannerError(f"OD state is not on a bound lunar orbit: {exc}") from None
    if el.perilune_radius_m < R_MOON_M:
        raise PlannerError(f"OD orbit intersects the Moon (perilune altitude "
                           f"{el.perilune_alt_m / 1e3:.1f} km); check the OD state")
    g = gravity_model(gravity, od.t_ns)
    gname = gravity if isinstance(gravity, str) else getattr(gravity, "name", "custom")
    y0 = np.array([*od.r_I_m, *od.v_I_mps, mass])
    return _Setup(od, g, gname, Propagator(g), y0, thrust, isp, mass, engine, float(min_lead_s))


@dataclass
class _Burn:
    """One evaluated finite burn."""

    t_centre_s: float
    t_ign_s: float
    duration_s: float
    dv_mps: float
    dir_I: np.ndarray
    y_end: np.ndarray
    t_end_s: float
    h_hat: np.ndarray


def _fly(s: _Setup, t_centre_s: float, dv: float, pitch: float,
         cache: dict[float, np.ndarray]) -> _Burn:
    """Coast to the burn centre, aim anti-velocity (pitched by ``pitch`` rad towards +radial),
    back off half the duration, burn, return the end state."""
    if dv <= 0.0:
        raise PlannerError(f"the targeting asked for a non-positive Δv ({dv:.3f} m/s); the "
                           "target is not reachable by a retrograde burn from this orbit")
    if t_centre_s not in cache:
        cache[t_centre_s] = s.prop.coast(0.0, s.y0, t_centre_s)
    yc = cache[t_centre_s]
    r, v = yc[:3], yc[3:6]
    rh = r / np.linalg.norm(r)
    vh = v / np.linalg.norm(v)
    u = -math.cos(pitch) * vh + math.sin(pitch) * rh
    u = u / np.linalg.norm(u)
    dur = burn_duration_s(dv, s.mass_kg, s.thrust_n, s.isp_s)
    t_ign = t_centre_s - 0.5 * dur
    y_ign = s.prop.coast(t_centre_s, yc, t_ign)
    y_ign[6] = s.mass_kg  # the coast carried the mass unchanged; keep it exact
    y_end = s.prop.burn(t_ign, y_ign, dur, u, s.thrust_n, s.isp_s)
    h = np.cross(r, v)
    return _Burn(t_centre_s, t_ign, dur, dv, u, y_end, t_ign + dur, h / np.linalg.norm(h))


def _newton(fun: Callable[[np.ndarray], np.ndarray], x0: np.ndarray, steps: np.ndarray,
            tol: np.ndarray, what: str, max_iter: int = 15) -> tuple[np.ndarray, int]:
    """Newton's method with a forward-difference Jacobian and step halving."""
    x = np.array(x0, float)
    f = fun(x)
    for it in range(1, max_iter + 1):
        if np.all(np.abs(f) <= tol):
            return x, it - 1
        jac = np.empty((len(f), len(x)))
        for j in range(len(x)):
            xp = x.copy()
            xp[j] += steps[j]
            jac[:, j] = (fun(xp) - f) / steps[j]
        try:
            dx = np.linalg.solve(jac, -f)
        except np.linalg.LinAlgError:
            raise PlannerError(f"{what}: the targeting Jacobian is singular; the targets may "
                               "be unreachable from this orbit") from None
        lam = 1.0
        norm0 = float(np.linalg.norm(f / tol))
        for _ in range(8):
            xn = x + lam * dx
            try:
                fn = fun(xn)
            except PlannerError:
                fn = None
            if fn is not None and float(np.linalg.norm(fn / tol)) < norm0:
                break
            lam *= 0.5
        else:
            raise PlannerError(f"{what}: the finite-burn targeting does not converge; check "
                               "the OD state and the targets")
        x, f = xn, fn
    if np.all(np.abs(f) <= tol):
        return x, max_iter
    raise PlannerError(f"{what}: the finite-burn targeting did not converge in {max_iter} "
                       f"iterations (residual {f}); check the OD state and the targets")


def _orbit_after(s: _Setup, b: _Burn, n_perilune: int) -> tuple[Elements, list]:
    """Osculating elements at burn end and the geometric apsides over the following orbits."""
    el = elements_from_state(b.y_end[:3], b.y_end[3:6])
    span = (max(1, n_perilune) + 0.25) * el.period_s
    return el, s.prop.apsides(b.t_end_s, b.y_end, span)


def _pick(aps: list, kind: str, n: int = 1) -> Any:
    hits = [a for a in aps if a.kind == kind]
    if len(hits) < n:
        raise PlannerError(f"no {kind} number {n} found after the burn; the predicted orbit is "
                           "not elliptic enough to have one (check the targets)")
    return hits[n - 1]


def _first_perilune_after(s: _Setup, t_after_s: float) -> float:
    """Time (s after OD) of the first geometric perilune of the OD orbit after t_after_s."""
    el = s.od.elements
    aps = s.prop.apsides(0.0, s.y0, t_after_s + 1.25 * el.period_s)
    for a in aps:
        if a.kind == "perilune" and a.t_s >= t_after_s:
            return a.t_s
    raise PlannerError("no perilune found on the OD orbit within one revolution of the "
                       "earliest ignition; is the orbit circular?")


def _x_hint(sun_I: Sequence[float] | None, h_hat: np.ndarray) -> np.ndarray:
    if sun_I is None:
        return h_hat
    s = np.asarray(sun_I, float)
    if s.shape != (3,) or not np.all(np.isfinite(s)) or np.linalg.norm(s) == 0.0:
        raise PlannerError(f"sun_I must be a non-zero 3-vector, got {sun_I!r}")
    return s


def _result(name: str, s: _Setup, b: _Burn, el: Elements, peri: Any, apo_alt_m: float,
            impulsive: float, iterations: int, sun_I: Sequence[float] | None,
            settle_s: float, timer_margin: float, extras: dict[str, Any]) -> Manoeuvre:
    t0 = s.od.t_ns
    settle_s, timer_margin = _num("settle_s", settle_s), _num("timer_margin", timer_margin)
    if b.t_ign_s < s.t_min_s - 1e-9:
        raise PlannerError(f"{name}: ignition {b.t_ign_s:.1f} s after the OD epoch is before "
                           f"the minimum lead ({s.t_min_s:.0f} s); pick a later burn centre or "
                           "lower min_lead_s")
    if not (math.isfinite(settle_s) and settle_s >= 0.0):
        raise PlannerError(f"settle_s must be >= 0 s, got {settle_s!r}")
    if not (math.isfinite(timer_margin) and 0.0 <= timer_margin <= 1.0):
        raise PlannerError(f"timer_margin must be in 0..1, got {timer_margin!r}")
    return Manoeuvre(
        name=name, start_obt_ns=t0 + round(b.t_ign_s * 1e9), dv_mps=float(b.dv_mps),
        dir_I=tuple(float(x) for x in b.dir_I), duration_s=float(b.duration_s),
        engine=s.engine, perilune_alt_m=float(peri.alt_m), apolune_alt_m=float(apo_alt_m),
        perilune_obt_ns=t0 + round(peri.t_s * 1e9),
        centre_obt_ns=t0 + round(b.t_centre_s * 1e9), impulsive_dv_mps=float(impulsive),
        q_BI=burn_attitude_q_BI(b.dir_I, _x_hint(sun_I, b.h_hat)), elements_after=el,
        thrust_n=s.thrust_n, isp_s=s.isp_s, mass_kg=s.mass_kg,
        propellant_kg=float(s.mass_kg - b.y_end[6]), gravity=s.gravity_name,
        max_duration_s=float(b.duration_s * (1.0 + timer_margin) + 1.0),
        settle_s=float(settle_s), iterations=iterations, od_t_ns=t0, extras=extras)


def _num(label: str, val: Any) -> float:
    """A number from an option (JSON gives int, float or junk)."""
    if isinstance(val, bool):
        raise PlannerError(f"{label} must be a number, got {val!r}")
    try:
        return float(val)
    except (TypeError, ValueError):
        raise PlannerError(f"{label} must be a number, got {val!r}") from None


def _check_alt(label: str, val: float) -> float:
    val = _num(label, val)
    if not (math.isfinite(val) and 0.0 < val < 1e8):
        raise PlannerError(f"{label} must be a positive altitude in m, got {val!r}")
    return val


def _centre_from_obt(s: _Setup, burn_centre_obt_ns: int | None) -> float | None:
    if burn_centre_obt_ns is None:
        return None
    t = (int(burn_centre_obt_ns) - s.od.t_ns) / 1e9
    if t < s.t_min_s:
        raise PlannerError(
            f"burn centre {t:.0f} s after the OD epoch is earlier than the minimum lead "
            f"({s.t_min_s:.0f} s); pick a later time or lower min_lead_s")
    return t


# --- public planners --------------------------------------------------------------------------


def plan_doi(od: OdState, *, target_perilune_alt_m: float = 12_600.0,
             perilune_pass: int = 1, burn_centre_obt_ns: int | None = None,
             perilune_dir_I: Sequence[float] | None = None, mass_kg: float | None = None,
             engine: str = "MAIN", thrust_n: float | None = None, isp_s: float | None = None,
             gravity: str | GravityFn = "j2", min_lead_s: float = 600.0,
             settle_s: float = 20.0, timer_margin: float = 0.05,
             sun_I: Sequence[float] | None = None) -> Manoeuvre:
    """Plan DOI: lower the perilune to the target, burning retrograde at the future apolune.

    Args:
        od: Orbit-determination state (near-circular 100 km orbit S3, or any ellipse).
        target_perilune_alt_m: Geometric perilune altitude to reach, m (12.6 km: the paper).
        perilune_pass: Which perilune after the burn is on target (1 = the first; the paper
            initiates descent at the third).
        burn_centre_obt_ns: Burn centre (impulsive point), Unix ns. Default: the next apolune
            of the OD orbit when it has one (e > 0.002), else the earliest time allowed by
            ``min_lead_s``.
        perilune_dir_I: (3,) direction (frame I) the targeted perilune must lie along (projected
            on the orbit plane); the burn-centre time is then solved for too. Exclusive with
            ``burn_centre_obt_ns``.
        mass_kg: Mass at ignition (default 455 kg, the lunar-orbit scenario).
        engine: "MAIN" (460 N, 315 s) or "RCT" (176 N, 290 s); ``thrust_n``/``isp_s`` override.
        gravity: "j2", "point", "grgm1200a" (the truth's field: needed for ±300 m against it)
            or a callable (see the module docstring).
        min_lead_s: Earliest ignition after the OD epoch, s (uplink, slew and settle time).
        settle_s: Settle time commanded to the sequencer, s.
        timer_margin: Timer back-up = duration × (1 + margin) + 1 s.
        sun_I: (3,) Sun direction for the burn-attitude roll (+X_B towards it); default the
            orbit normal (the Sun in the scenarios' terminator orbits).

    Returns:
        The manoeuvre; ``perilune_alt_m`` is the predicted perilune of pass ``perilune_pass``.

    Raises:
        PlannerError: Bad options, unreachable target, no convergence.
    """
    s = _setup("DOI", od, mass_kg=mass_kg, engine=engine, thrust_n=thrust_n, isp_s=isp_s,
               gravity=gravity, min_lead_s=min_lead_s)
    hp = _check_alt("target_perilune_alt_m", target_perilune_alt_m)
    rp_t = R_MOON_M + hp
    if not isinstance(perilune_pass, int) or isinstance(perilune_pass, bool) or not (
            1 <= perilune_pass <= 10):
        raise PlannerError(f"perilune_pass must be an integer 1..10, got {perilune_pass!r}")
    if burn_centre_obt_ns is not None and perilune_dir_I is not None:
        raise PlannerError("give burn_centre_obt_ns or perilune_dir_I, not both")
    el0 = od.elements
    if rp_t >= el0.perilune_radius_m - 1.0:
        raise PlannerError(f"target perilune {hp / 1e3:.1f} km is not below the current one "
                           f"({el0.perilune_alt_m / 1e3:.1f} km); DOI only lowers the perilune")
    v_est = math.sqrt(MU_MOON_M3_S2 / el0.a_m)
    dur_est = burn_duration_s(max(1.0, v_est - math.sqrt(MU_MOON_M3_S2 * (
        2.0 / el0.a_m - 2.0 / (el0.a_m + rp_t)))), s.mass_kg, s.thrust_n, s.isp_s)
    # Margin: the finite-burn Δv (hence duration) ends up a little above the estimate.
    t_earliest = s.t_min_s + 0.5 * dur_est * 1.02 + 0.5
    t_c = _centre_from_obt(s, burn_centre_obt_ns)
    if t_c is not None and t_c - 0.5 * dur_est < s.t_min_s:
        raise PlannerError(f"ignition would be before the minimum lead ({s.t_min_s:.0f} s "
                           "after the OD epoch); pick a later burn centre")
    target_dir = None
    if perilune_dir_I is not None:
        p = np.asarray(perilune_dir_I, float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise PlannerError(f"perilune_dir_I must be 3 finite numbers, got {perilune_dir_I!r}")
        h = np.cross(od.r_I_m, od.v_I_mps)
        h = h / np.linalg.norm(h)
        p = p - (p @ h) * h
        if np.linalg.norm(p) < 1e-6:
            raise PlannerError("perilune_dir_I is along the orbit normal; give a direction in "
                               "or near the orbit plane")
        target_dir = p / np.linalg.norm(p)
        t_c = _time_at_direction(s, -target_dir, t_earliest)
    elif t_c is None:
        if el0.e > 0.002:
            aps = s.prop.apsides(0.0, s.y0, t_earliest + 1.25 * el0.period_s)
            t_c = next((a.t_s for a in aps if a.kind == "apolune" and a.t_s >= t_earliest),
                       t_earliest)
        else:
            t_c = t_earliest
    cache: dict[float, np.ndarray] = {}
    yc = s.prop.coast(0.0, s.y0, t_c)
    cache[t_c] = yc
    dv0 = _impulsive_perilune_dv(yc[:3], yc[3:6], rp_t)
    npass = perilune_pass

    def evaluate(dv: float, tc: float) -> tuple[_Burn, Any]:
        b = _fly(s, tc, dv, 0.0, cache)
        el = elements_from_state(b.y_end[:3], b.y_end[3:6])
        aps = s.prop.apsides(b.t_end_s, b.y_end, (npass - 0.5 + 0.3) * el.period_s)
        return b, _pick(aps, "perilune", npass)

    if target_dir is None:
        # Secant iterations from the closed-form slope ∂r_p/∂Δv = −4 a² v_a / μ: 2-4
        # propagations, which matters with an expensive gravity model.
        rc = float(np.linalg.norm(yc[:3]))
        a_t = 0.5 * (rc + rp_t)
        slope = -4.0 * a_t ** 2 * math.sqrt(MU_MOON_M3_S2 * (2.0 / rc - 1.0 / a_t)) / MU_MOON_M3_S2
        xk, fk = dv0, evaluate(dv0, t_c)[1].radius_m - rp_t
        iters = 0
        while abs(fk) > 0.1:
            iters += 1
            if iters > 12:
                raise PlannerError(f"DOI: the finite-burn targeting did not converge (perilune "
                                   f"off by {fk:.1f} m); check the OD state and the target")
            xn = xk - fk / slope
            fn = evaluate(xn, t_c)[1].radius_m - rp_t
            if xn != xk and fn != fk:
                slope = (fn - fk) / (xn - xk)
            xk, fk = xn, fn
        x = np.array([xk])
        tc_final = t_c
    else:
        def fun(x: np.ndarray) -> np.ndarray:
            _, peri = evaluate(x[0], t_c + x[1])
            rn = peri.r_I_m / np.linalg.norm(peri.r_I_m)
            ang = math.atan2(float(np.cross(target_dir, rn) @ _h(s)), float(target_dir @ rn))
            # Angle expressed as arc length at the perilune (m), so one tolerance fits both.
            return np.array([peri.radius_m - rp_t, ang * rp_t])

        x, iters = _newton(fun, np.array([dv0, 0.0]), np.array([1e-3, 0.05]),
                           np.array([0.1, 10.0]), "DOI")
        tc_final = t_c + x[1]
        if tc_final - 0.5 * dur_est < s.t_min_s:
            raise PlannerError("the perilune direction asks for an ignition before the minimum "
                               "lead; ask for the next pass (perilune_pass) or lower min_lead_s")
    b, peri = evaluate(x[0], tc_final)
    el, aps = _orbit_after(s, b, npass)
    apo = max((a.alt_m for a in aps if a.kind == "apolune"),
              default=float(np.linalg.norm(b.y_end[:3])) - R_MOON_M)
    hohmann = hohmann_doi_dv_mps(el0.a_m - R_MOON_M, hp)
    return _result("DOI", s, b, el, peri, apo, dv0, iters, sun_I, settle_s, timer_margin,
                   {"perilune_pass": npass, "hohmann_dv_mps": hohmann,
                    "target_perilune_alt_m": hp,
                    # r_p = 2a − r_a and vis-viva: ∂r_p/∂Δv = −4 a² v / μ at the burn point.
                    "perilune_m_per_dv_mps": -4.0 * el.a_m ** 2 * float(
                        np.linalg.norm(b.y_end[3:6])) / MU_MOON_M3_S2})


def _h(s: _Setup) -> np.ndarray:
    h = np.cross(s.od.r_I_m, s.od.v_I_mps)
    return h / np.linalg.norm(h)


def _time_at_direction(s: _Setup, d: np.ndarray, t_after_s: float) -> float:
    """First time ≥ t_after_s (s after OD) the OD orbit's position lies along unit ``d``
    (two-body phase, refined on the planning model)."""
    h = _h(s)
    el = s.od.elements
    n = 2.0 * math.pi / el.period_s
    t = t_after_s
    for _ in range(6):
        y = s.prop.coast(0.0, s.y0, t)
        rn = y[:3] / np.linalg.norm(y[:3])
        ang = math.atan2(float(np.cross(rn, d) @ h), float(rn @ d))  # still to travel
        if t == t_after_s and ang < 0.0:
            ang += 2.0 * math.pi
        t += ang / n
        if abs(ang) < 1e-9:
            break
    return t


def _impulsive_perilune_dv(r: np.ndarray, v: np.ndarray, rp_target: float) -> float:
    """Retrograde impulsive Δv at (r, v) that gives a two-body perilune radius rp_target."""
    vh = v / np.linalg.norm(v)

    def rp(dv: float) -> float:
        return elements_from_state(r, v - dv * vh).perilune_radius_m - rp_target

    hi = 0.5 * float(np.linalg.norm(v))
    if rp(0.0) <= 0.0 or rp(hi) >= 0.0:
        raise PlannerError("the target perilune cannot be reached by a retrograde burn at "
                           "this point of the orbit")
    return brentq(rp, 0.0, hi, xtol=1e-9)


def _plan_apolune_lowering(name: str, od: OdState, *, target_perilune_alt_m: float | None,
                           target_apolune_alt_m: float, burn_centre_obt_ns: int | None,
                           mass_kg: float | None, engine: str, thrust_n: float | None,
                           isp_s: float | None, gravity: str | GravityFn, min_lead_s: float,
                           settle_s: float, timer_margin: float,
                           sun_I: Sequence[float] | None) -> Manoeuvre:
    """POI and CRC: retrograde burn centred on a perilune (see the module docstring)."""
    s = _setup(name, od, mass_kg=mass_kg, engine=engine, thrust_n=thrust_n, isp_s=isp_s,
               gravity=gravity, min_lead_s=min_lead_s)
    ha = _check_alt("target_apolune_alt_m", target_apolune_alt_m)
    hp = None if target_perilune_alt_m is None else _check_alt("target_perilune_alt_m",
                                                               target_perilune_alt_m)
    if hp is not None and ha < hp:
        raise PlannerError(f"target apolune ({ha / 1e3:.1f} km) is below the target perilune "
                           f"({hp / 1e3:.1f} km)")
    ra_t = R_MOON_M + ha
    el0 = od.elements
    if ra_t >= el0.apolune_radius_m:
        raise PlannerError(f"target apolune {ha / 1e3:.0f} km is not below the current one "
                           f"({el0.apolune_alt_m / 1e3:.0f} km); {name} lowers the apolune")
    if ra_t < el0.perilune_radius_m - 1e3:
        raise PlannerError(f"target apolune {ha / 1e3:.0f} km is below the current perilune "
                           f"({el0.perilune_alt_m / 1e3:.0f} km); lower the perilune first (DOI)")
    # Impulsive estimate at the current perilune, for the duration and the lead check.
    vp = math.sqrt(MU_MOON_M3_S2 * (2.0 / el0.perilune_radius_m - 1.0 / el0.a_m))
    dv_est = vp - math.sqrt(MU_MOON_M3_S2 * (2.0 / el0.perilune_radius_m
                                             - 2.0 / (el0.perilune_radius_m + ra_t)))
    dur_est = burn_duration_s(dv_est, s.mass_kg, s.thrust_n, s.isp_s)
    t_c = _centre_from_obt(s, burn_centre_obt_ns)
    if t_c is None:
        # Margin for the finite-burn duration and CRC's re-timing (a few s).
        t_c = _first_perilune_after(s, s.t_min_s + 0.5 * dur_est * 1.05 + 5.0)
    elif t_c - 0.5 * dur_est < s.t_min_s:
        raise PlannerError(f"ignition would be before the minimum lead ({s.t_min_s:.0f} s "
                           "after the OD epoch); pick a later burn centre")
    cache: dict[float, np.ndarray] = {}
    yc = s.prop.coast(0.0, s.y0, t_c)
    cache[t_c] = yc
    r_c, v_c = yc[:3], yc[3:6]
    rc = float(np.linalg.norm(r_c))
    impulsive = float(np.linalg.norm(v_c)) - math.sqrt(
        MU_MOON_M3_S2 * (2.0 / rc - 2.0 / (rc + ra_t)))
    circular = hp is not None and abs(ha - hp) < 1e3

    if circular:
        a_t = R_MOON_M + 0.5 * (hp + ha)
        p_hat = r_c / rc  # in-plane basis for the eccentricity vector
        q_hat = np.cross(_h(s), p_hat)

        def fun(x: np.ndarray) -> np.ndarray:
            b = _fly(s, t_c + x[2], x[0], x[1], cache)
            r, v = b.y_end[:3], b.y_end[3:6]
            rn = float(np.linalg.norm(r))
            e_vec = np.cross(v, np.cross(r, v)) / MU_MOON_M3_S2 - r / rn
            a = 1.0 / (2.0 / rn - float(v @ v) / MU_MOON_M3_S2)
            return np.array([_A_WEIGHT * (a - a_t), float(e_vec @ p_hat) * a_t,
                             float(e_vec @ q_hat) * a_t])

        # A finite burn cannot make e exactly 0 at a = a_t (the perilune it burns around bounds
        # the radius; the system is singular there), so minimise a·e by least squares, a held
        # on target by its weight.
        sol = least_squares(fun, np.array([impulsive, 0.0, 0.0]), method="lm",
                            x_scale=np.array([1.0, 1e-3, 1.0]), diff_step=1e-7,
                            xtol=1e-12, ftol=1e-12, max_nfev=200)
        x, iters = sol.x, int(sol.nfev)
        res = fun(x)
        res[0] /= _A_WEIGHT
        if abs(res[0]) > 1.0 or math.hypot(res[1], res[2]) > 1e3:
            raise PlannerError(f"{name}: circularisation did not converge (a off by "
                               f"{res[0]:.1f} m, a·e = {math.hypot(res[1], res[2]):.0f} m); "
                               "check the OD state")
    else:
        def apsides_after(dv: float, pitch: float) -> tuple[Any, Any]:
            b = _fly(s, t_c, dv, pitch, cache)
            el = elements_from_state(b.y_end[:3], b.y_end[3:6])
            aps = s.prop.apsides(b.t_end_s, b.y_end, 1.2 * el.period_s)
            apo = _pick(aps, "apolune", 1)
            peri = next((a for a in aps if a.kind == "perilune" and a.t_s > apo.t_s), None)
            if peri is None:
                raise PlannerError(f"{name}: no perilune found one revolution after the burn")
            return apo, peri

        if hp is None:
            def fun1(x: np.ndarray) -> np.ndarray:
                return np.array([apsides_after(x[0], 0.0)[0].radius_m - ra_t])

            x1, iters = _newton(fun1, np.array([impulsive]), np.array([1e-3]),
                                np.array([1.0]), name)
            x = np.array([x1[0], 0.0, 0.0])
        else:
            rp_t = R_MOON_M + hp

            def fun2(x: np.ndarray) -> np.ndarray:
                apo, peri = apsides_after(x[0], x[1])
                return np.array([peri.radius_m - rp_t, apo.radius_m - ra_t])

            x2, iters = _newton(fun2, np.array([impulsive, 0.0]), np.array([1e-3, 1e-6]),
                                np.array([1.0, 1.0]), name)
            x = np.array([x2[0], x2[1], 0.0])
    b = _fly(s, t_c + x[2], x[0], x[1], cache)
    el, aps = _orbit_after(s, b, 1)
    apo_ev = [a for a in aps if a.kind == "apolune"]
    apo = apo_ev[0].alt_m if apo_ev else el.apolune_alt_m
    peri = next((a for a in aps if a.kind == "perilune"
                 and (not apo_ev or a.t_s > apo_ev[0].t_s)), None) or _pick(aps, "perilune", 1)
    return _result(name, s, b, el, peri, apo, impulsive, iters, sun_I, settle_s, timer_margin,
                   {"pitch_deg": math.degrees(x[1]), "centre_shift_s": float(x[2]),
                    "target_perilune_alt_m": hp, "target_apolune_alt_m": ha,
                    "osculating_perilune_alt_m": el.perilune_alt_m,
                    "osculating_apolune_alt_m": el.apolune_alt_m})


def plan_poi(od: OdState, *, target_apolune_alt_m: float = 2000e3,
             target_perilune_alt_m: float | None = None, burn_centre_obt_ns: int | None = None,
             mass_kg: float | None = None, engine: str = "MAIN", thrust_n: float | None = None,
             isp_s: float | None = None, gravity: str | GravityFn = "j2",
             min_lead_s: float = 600.0, settle_s: float = 20.0, timer_margin: float = 0.05,
             sun_I: Sequence[float] | None = None) -> Manoeuvre:
    """Plan POI: S1 (100 × 6700 km) → S2 parking orbit (default 100 × 2000 km) at perilune.

    The burn is centred on the next perilune whose ignition respects ``min_lead_s`` (or on
    ``burn_centre_obt_ns``), thrust anti-velocity there; Δv is solved so the geometric apolune
    after the burn is ``target_apolune_alt_m`` (1 m). The perilune stays where it is (a
    retrograde burn at perilune cannot move it); with ``target_perilune_alt_m`` the in-plane
    pitch of the thrust towards the radial is solved as well, which costs cosine loss. Default
    mass 528.0 kg (the capture scenario). Other arguments as :func:`plan_doi`.

    Returns:
        The manoeuvre; ``apolune_alt_m`` and ``perilune_alt_m`` are the first geometric apolune
        after the burn and the perilune that follows it.
    """
    return _plan_apolune_lowering(
        "POI", od, target_perilune_alt_m=target_perilune_alt_m,
        target_apolune_alt_m=target_apolune_alt_m, burn_centre_obt_ns=burn_centre_obt_ns,
        mass_kg=mass_kg, engine=engine, thrust_n=thrust_n, isp_s=isp_s, gravity=gravity,
        min_lead_s=min_lead_s, settle_s=settle_s, timer_margin=timer_margin, sun_I=sun_I)


def plan_crc(od: OdState, *, target_alt_m: float = 100e3, burn_centre_obt_ns: int | None = None,
             mass_kg: float | None = None, engine: str = "MAIN", thrust_n: float | None = None,
             isp_s: float | None = None, gravity: str | GravityFn = "j2",
             min_lead_s: float = 600.0, settle_s: float = 20.0, timer_margin: float = 0.05,
             sun_I: Sequence[float] | None = None) -> Manoeuvre:
    """Plan CRC: S2 → near-circular S3 at ``target_alt_m`` (default 100 km), around perilune.

    Δv, pitch and burn-centre time are solved by least squares so the osculating orbit after
    the burn has a = R + target_alt_m (to 1 m) and the smallest eccentricity reachable (exactly
    0 is not, with a finite burn). Default mass 494.6 kg (the parking scenario). Other arguments
    as :func:`plan_doi`.

    Returns:
        The manoeuvre; ``perilune_alt_m``/``apolune_alt_m`` are the geometric extremes over the
        revolution after the burn (with "j2" they include its short-period radius changes).
    """
    return _plan_apolune_lowering(
        "CRC", od, target_perilune_alt_m=target_alt_m, target_apolune_alt_m=target_alt_m,
        burn_centre_obt_ns=burn_centre_obt_ns, mass_kg=mass_kg, engine=engine,
        thrust_n=thrust_n, isp_s=isp_s, gravity=gravity, min_lead_s=min_lead_s,
        settle_s=settle_s, timer_margin=timer_margin, sun_I=sun_I)


_PLANNERS: dict[str, Callable[..., Manoeuvre]] = {"poi": plan_poi, "crc": plan_crc,
                                                   "doi": plan_doi}


def plan(name: str, od: OdState, **options: Any) -> Manoeuvre:
    """Plan a manoeuvre by name ("poi", "crc", "doi", any case) with keyword options.

    Options arrive from JSON as plain numbers, strings and lists; they are those of
    :func:`plan_poi`, :func:`plan_crc` and :func:`plan_doi`.

    Raises:
        PlannerError: Unknown name or option (the message lists the valid ones), bad values,
            unreachable targets.
    """
    fn = _PLANNERS.get(str(name).lower())
    if fn is None:
        raise PlannerError(f"unknown manoeuvre {name!r}; choose one of: poi, crc, doi")
    allowed = [p for p in inspect.signature(fn).parameters if p != "od"]
    extra = sorted(set(options) - set(allowed))
    if extra:
        raise PlannerError(f"unknown option(s) {', '.join(extra)} for {str(name).lower()}; "
                           f"it takes: {', '.join(allowed)}")
    if isinstance(od, Mapping):
        od = OdState.from_dict(od)
    if options.get("burn_centre_obt_ns") is not None:
        try:
            options["burn_centre_obt_ns"] = int(options["burn_centre_obt_ns"])
        except (TypeError, ValueError):
            raise PlannerError("burn_centre_obt_ns must be an integer (Unix ns), got "
                               f"{options['burn_centre_obt_ns']!r}") from None
    return fn(od, **options)


__all__ = [
    "ENGINES", "NOMINAL_MASS_KG", "OD_SIGMA_POS_RIC_M", "OD_SIGMA_VEL_RIC_MPS", "Manoeuvre",
    "OdState", "PlannerError", "burn_attitude_q_BI", "burn_duration_s",
    "hohmann_doi_dv_mps", "od_from_truth", "plan", "plan_crc", "plan_doi", "plan_poi",
    "ric_error_draw",
]
