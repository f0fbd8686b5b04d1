"""One Monte Carlo run: the nominal checkpoint, dispersed, flown to touchdown by the rehearsal's
own flight software and truth models (no second, simplified GNC).

Start ``descent`` (default): the ``pdi`` checkpoint (S4 flown through the pre-descent sequence
by the ground's plan, 2 s before ignition) is built once per worker process and copied for each
run. Start ``pre-descent``: the ``pre-descent`` scenario, dispersed, then the pre-descent
sequence flown by the ground's plan, then the descent (≈ 8 s more per run).

Dispersions (paper, "Monte Carlo runs for landing dispersion"; all from the run's seed):

* truth position and velocity: Gaussian in RIC axes with the given 3σ (default 3 × the paper's
  OD 1σ); the navigation keeps its estimate, so this is the initial navigation error (the
  checkpoint is built with a perfect OD, so it is all of it). Start ``pre-descent``: the
  dispersion of the initial state, and the OD state uplinked is that run's truth plus its own
  draw of the paper's OD errors;
* attitude (truth and estimate rotated together: a control transient, not a knowledge error)
  and body rates: uniform per axis;
* descent-start mass: truth propellant uniform between the bounds (the onboard book-keeping
  keeps the nominal, as a gauging error would);
* main-engine and per-RCT thrust scale factors (Gaussian, 3σ given), specific-impulse scale
  (mixture-ratio error, Gaussian);
* IMU misalignment and scale factors re-drawn (3σ given), LLRF boresights tilted (3σ given);
* (``sensor_draws_per_run``, default on) the run's own sensor realisation: attitude-knowledge
  and gyro-bias errors from the estimator's covariance, IMU constant biases, every sensor's
  noise stream (:func:`redraw_sensors`).

Success criteria (configurable): propellant and altitude at the end of the Approach above
thresholds, touchdown vertical and lateral speed and body rate below thresholds, miss distance
below a threshold.
"""

from __future__ import annotations

import copy
import copyreg
import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from .._yaml_file import read_mapping
from .errors import CampaignError

# The terrain keeps memoryviews on its arrays; let copies and pickles share the arrays' data.
copyreg.pickle(memoryview, lambda m: (memoryview, (m.obj,)))


def _register_cv2() -> None:
    # The vision flight software holds an OpenCV ORB detector: copy it by its parameters.
    try:
        import cv2
    except ImportError:  # pragma: no cover - opencv is a dependency
        return
    orb_type = type(cv2.ORB_create())

    def reduce_orb(o: Any) -> tuple:
        return (cv2.ORB_create, (o.getMaxFeatures(), o.getScaleFactor(), o.getNLevels(),
                                 o.getEdgeThreshold(), o.getFirstLevel(), o.getWTA_K(),
                                 int(o.getScoreType()), o.getPatchSize(), o.getFastThreshold()))

    copyreg.pickle(orb_type, reduce_orb)


_register_cv2()


@dataclass(frozen=True)
class Dispersions:
    """Dispersion settings (see the module docstring); 3σ values unless named otherwise."""

    position_3sigma_ric_m: tuple[float, float, float] = (22.5, 480.0, 105.0)
    velocity_3sigma_ric_mps: tuple[float, float, float] = (0.45, 0.018, 0.234)
    attitude_uniform_deg: float = 0.5
    rate_uniform_dps: float = 0.02
    mass_kg: tuple[float, float] = (447.0, 455.0)
    main_thrust_3sigma: float = 0.03
    rct_thrust_3sigma: float = 0.05
    isp_3sigma: float = 0.01
    imu_misalignment_3sigma_urad: float = 300.0
    imu_scale_factor_3sigma_ppm: float = 300.0
    llrf_misalignment_3sigma_deg: float = 0.3
    sensor_draws_per_run: bool = True


@dataclass(frozen=True)
class Criteria:
    """Success thresholds."""

    approach_end_prop_min_kg: float = 3.0
    approach_end_alt_min_m: float = 80.0
    touchdown_vertical_max_mps: float = 1.0
    touchdown_lateral_max_mps: float = 0.5
    touchdown_rate_max_dps: float = 1.0
    miss_max_m: float = 1000.0


@dataclass(frozen=True)
class Campaign:
    """A campaign: where runs start, what is dispersed, what counts as success.

    Attributes:
        start: ``"descent"`` or ``"pre-descent"``.
        checkpoint_seed: Seed of the nominal checkpoint (scenario seed).
        max_flight_s: Longest flight before a run is declared failed, s.
        lds_model: Descent-camera measurement model: ``"default"`` (the scenario's
            hand-picked bias and noise) or ``"fitted"`` (fitted to the PCOC pipeline's
            errors, :meth:`onboard_sim.vehicle.LdsConfig.fitted`, 512² frames; its draws from
            a stream of its own, so the dispersions are unchanged).
        rct_failed: RCT indices (0..15) failed off and declared before the pre-descent
            plan (paper, "Actuator failure scenarios": the single RCT failure the design
            accounts for). The checkpoint is built with them: block takeover or inner pair
            dropped, the ground's plan for the thrust left (:func:`groundops.predescent.
            plan_design`). Empty: the nominal campaign.
    """

    start: str = "descent"
    checkpoint_seed: int = 0
    max_flight_s: float = 1500.0
    lds_model: str = "default"
    rct_failed: tuple[int, ...] = ()
    dispersions: Dispersions = field(default_factory=Dispersions)
    criteria: Criteria = field(default_factory=Criteria)

    @classmethod
    def from_mapping(cls, d: dict[str, Any]) -> Campaign:
        """From a campaign file's content.

        Raises:
            CampaignError: Unknown keys or bad values, named.
        """
        d = dict(d or {})
        disp = d.pop("dispersions", {}) or {}
        crit = d.pop("criteria", {}) or {}
        for name, sub, klass in (("dispersions", disp, Dispersions),
                                 ("criteria", crit, Criteria)):
            known = set(klass.__dataclass_fields__)
            extra = set(sub) - known
            if extra:
                raise CampaignError(f"campaign {name}: unknown key(s) {', '.join(sorted(extra))};"
                                    f" known: {', '.join(sorted(known))}")
        extra = set(d) - {"start", "checkpoint_seed", "max_flight_s", "lds_model", "rct_failed"}
        if extra:
            raise CampaignError(f"campaign: unknown key(s) {', '.join(sorted(extra))}")
        if "rct_failed" in d:
            d["rct_failed"] = _rct_failed(d["rct_failed"])
        try:
            dd = Dispersions(**{k: tuple(v) if isinstance(v, list) else v
                                for k, v in disp.items()})
            cc = Criteria(**crit)
            c = cls(dispersions=dd, criteria=cc, **d)
        except TypeError as exc:
            raise CampaignError(f"campaign: {exc}") from exc
        if c.start not in ("descent", "pre-descent"):
            raise CampaignError("campaign start must be 'descent' or 'pre-descent'")
        if c.lds_model not in ("default", "fitted"):
            raise CampaignError(f"campaign lds_model must be 'default' or 'fitted', got "
                                f"{c.lds_model!r}")
        lo, hi = dd.mass_kg
        if not 220.0 < lo <= hi < 465.0:
            raise CampaignError(f"dispersions mass_kg {dd.mass_kg}: need 220 < min <= max < 465 "
                                "(dry 210 kg, tanks 465 kg)")
        return c

    @classmethod
    def from_file(cls, path: str | Path) -> Campaign:
        """From a YAML campaign file."""
        return cls.from_mapping(read_mapping(path, "campaign file", CampaignError))

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready (``rct_failed`` only when set, so a nominal campaign's settings read as
        they always have and its kept folders resume)."""
        d = asdict(self)
        if not self.rct_failed:
            del d["rct_failed"]
        else:
            d["rct_failed"] = list(self.rct_failed)
        return d

    @property
    def rct_failed_mask(self) -> int:
        """``rct_failed`` as the TM ``thr_failed_mask`` bits."""
        return sum(1 << i for i in set(self.rct_failed))


def _rct_failed(value: Any) -> tuple[int, ...]:
    """Validate the ``rct_failed`` campaign key: a list of RCT indices a plan exists for."""
    from ..braking import BrakingError
    from ..predescent import plan_design

    if isinstance(value, int) and not isinstance(value, bool):
        value = [value]
    if not isinstance(value, (list, tuple)) or not all(
            isinstance(i, int) and not isinstance(i, bool) for i in value):
        raise CampaignError(f"campaign rct_failed must be a list of RCT indices 0..15, got "
                            f"{value!r}")
    bad = [i for i in value if not 0 <= i <= 15]
    if bad:
        raise CampaignError(f"campaign rct_failed: {bad} are not RCTs (indices 0..15: 0-7 the "
                            "outer blocks, 8-15 the inner ring)")
    idx = tuple(sorted(set(value)))
    try:
        plan_design(sum(1 << i for i in idx))
    except BrakingError as exc:
        raise CampaignError(f"campaign rct_failed {list(idx)}: {exc}") from exc
    return idx


# -- the nominal checkpoint, once per process ---------------------------------------------------
_CHECKPOINTS: dict[tuple[str, int, tuple[int, ...]], Any] = {}


def checkpoint(start: str, seed: int, rct_failed: tuple[int, ...] = ()) -> Any:
    """The nominal spacecraft a run starts from (built once per process).

    Built with a perfect OD state (the scenario's own OD error draw is dropped): the runs'
    dispersions carry all of the OD error, so the landings scatter about the target and not
    about one shared OD error.

    With ``rct_failed`` those RCTs fail off and are declared at the pre-descent start, before
    the ground plans; start ``descent`` then flies the pre-descent sequence with the ground's
    plan for the thrust left (as the ``pdi`` scenario does with none).
    """
    key = (start, seed, tuple(rct_failed))
    sc = _CHECKPOINTS.get(key)
    if sc is None:
        from onboard_sim.scenarios import build_scenario
        from onboard_sim.spacecraft import Spacecraft

        scen_seq, _ = np.random.SeedSequence(int(seed)).spawn(2)
        name = "pdi" if start == "descent" and not rct_failed else "pre-descent"
        init = build_scenario(name, np.random.Generator(np.random.PCG64(scen_seq)))
        init = replace(init, extras={**init.extras, "od_seed": None})
        sc = Spacecraft.from_init(init, seed)
        for i in rct_failed:
            sc.inject_fault("thruster_failed_off", index=int(i))
            sc.declare_thruster_failed(int(i), True)
        if rct_failed and start == "descent":
            from onboard_sim.descent_scenarios import fly_predescent

            fly_predescent(sc)
        _CHECKPOINTS[key] = sc
    return sc


def run_seed(campaign_seed: int, index: int) -> np.random.SeedSequence:
    """The seed sequence of run ``index``."""
    return np.random.SeedSequence([int(campaign_seed), int(index)])


def _ric(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    rh = r / np.linalg.norm(r)
    c = np.cross(r, v)
    ch = c / np.linalg.norm(c)
    return np.vstack([rh, np.cross(ch, rh), ch])


def _small_rotation(rng: np.random.Generator, sigma_rad: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(rng.standard_normal(3) * sigma_rad).as_matrix()


def disperse(sc: Any, rng: np.random.Generator, d: Dispersions) -> dict[str, Any]:
    """Apply one draw of the dispersions to a spacecraft copy; returns the draw (inputs row).

    Draw order (fixed, so runs repeat): position (3), velocity (3), attitude (3), rate (3), mass
    (1), main thrust (1), RCT thrusts (16), Isp (1), IMU gyro (9), IMU accel (9), LLRF (2 × 3),
    then the seed of the run's sensor realisation (1, :func:`redraw_sensors`).
    """
    from onboard_sim.actuators import MainEngine, ThrusterBank
    from onboard_sim.frames import q_from_rotvec, q_mul

    veh = sc.vehicle
    y = list(veh.y)
    r, v = np.array(y[0:3]), np.array(y[3:6])
    m = _ric(r, v)
    dp = rng.standard_normal(3) * np.array(d.position_3sigma_ric_m) / 3.0
    dv = rng.standard_normal(3) * np.array(d.velocity_3sigma_ric_mps) / 3.0
    r2, v2 = r + m.T @ dp, v + m.T @ dv
    att = rng.uniform(-1.0, 1.0, 3) * math.radians(d.attitude_uniform_deg)
    rate = rng.uniform(-1.0, 1.0, 3) * math.radians(d.rate_uniform_dps)
    dq = q_from_rotvec(tuple(float(x) for x in att))
    q2 = q_mul(tuple(y[6:10]), dq)
    w2 = tuple(y[10 + i] + float(rate[i]) for i in range(3))
    veh.y = (*map(float, r2), *map(float, v2), *q2, *w2)
    # The estimate and the IMU's last sample move with the truth: an initial attitude error
    # the controller removes, not a knowledge error (and no spurious gyro increment).
    est = sc.fsw.estimator
    est.q_BI = q_mul(est.q_BI, dq)
    if getattr(veh, "_imu_q_prev", None) is not None:
        veh._imu_q_prev = q_mul(veh._imu_q_prev, dq)
        veh._imu_w_prev = w2
    mass = float(rng.uniform(*d.mass_kg))
    veh._use_propellant(veh.mass.mass_kg - mass)
    veh.thrusters.propellant_available = veh.propellant_kg > 0.0
    veh._update_mass_properties()
    k_me = 1.0 + float(rng.standard_normal()) * d.main_thrust_3sigma / 3.0
    k_rct = 1.0 + rng.standard_normal(veh.thrusters.n) * d.rct_thrust_3sigma / 3.0
    k_isp = 1.0 + float(rng.standard_normal()) * d.isp_3sigma / 3.0
    me = veh.main_engine
    spec = replace(me.spec, thrust_n=me.spec.thrust_n * k_me, isp_s=me.spec.isp_s * k_isp)
    new_me = MainEngine(spec)
    new_me.failed_off, new_me.stuck_on = me.failed_off, me.stuck_on
    veh.main_engine = new_me
    old = veh.thrusters
    specs = tuple(replace(s, thrust_n=s.thrust_n * float(k_rct[i]), isp_s=s.isp_s * k_isp)
                  for i, s in enumerate(old.specs))
    bank = ThrusterBank(specs, veh.mass.cm_B_m)
    bank.pulse_model = old.pulse_model
    bank.failed_off, bank.stuck_on = list(old.failed_off), list(old.stuck_on)
    bank.propellant_available = old.propellant_available
    veh.thrusters = bank
    veh._apply_cm()
    imu = veh.imu
    sf, mis = d.imu_scale_factor_3sigma_ppm / 3.0e6, d.imu_misalignment_3sigma_urad / 3.0e6
    errs = []
    for _ in range(2):
        x = rng.standard_normal(9)
        s, mm = x[:3] * sf, x[3:] * mis
        errs.append(((1.0 + s[0], mm[0], mm[1]), (mm[2], 1.0 + s[1], mm[3]),
                     (mm[4], mm[5], 1.0 + s[2])))
    imu.gyro_error = tuple(tuple(float(a) for a in row) for row in errs[0])
    imu.accel_error = tuple(tuple(float(a) for a in row) for row in errs[1])
    llrf_tilt = []
    for u in veh.llrfs or ():
        rot = _small_rotation(rng, math.radians(d.llrf_misalignment_3sigma_deg) / 3.0)
        b = rot @ np.array(u._b_B)
        u._b_B = tuple(float(x) for x in b / np.linalg.norm(b))
        llrf_tilt.append(math.degrees(math.acos(min(1.0, float(np.trace(rot) - 1.0) / 2.0))))
    row = {"dr_ric_m": [float(x) for x in dp], "dv_ric_mps": [float(x) for x in dv],
           "att_deg": [math.degrees(float(x)) for x in att],
           "rate_dps": [math.degrees(float(x)) for x in rate], "mass_kg": mass,
           "main_thrust_k": k_me, "rct_thrust_k_min": float(k_rct.min()),
           "rct_thrust_k_max": float(k_rct.max()), "isp_k": k_isp, "llrf_tilt_deg": llrf_tilt}
    if d.sensor_draws_per_run:
        row.update(redraw_sensors(sc, np.random.SeedSequence(int(rng.integers(2 ** 62)))))
    return row


def redraw_sensors(sc: Any, seq: np.random.SeedSequence) -> dict[str, Any]:
    """Give a checkpoint copy its own sensor realisation (else every run shares the
    checkpoint's one, and its errors land every run on the same offset):

    * the attitude estimate's knowledge error and gyro-bias error, drawn from the estimator's
      own 6 × 6 covariance at the checkpoint (SSU updates are off by then, so this error stays
      for the whole descent and tilts every Δv the navigation integrates);
    * the IMU's constant gyro and accelerometer biases (the coast calibration's estimate moves
      with the accelerometer bias, so its residual error is kept);
    * every sensor's noise stream (IMU, with its Gauss-Markov biases, CASS, SSU, LLRFs, SLRFs);
      the descent-camera model rebuilt from a stream of its own (its constant bias re-drawn).

    Returns:
        The knowledge errors drawn (inputs row): ``att_knowledge_urad`` (3,) body axes, µrad;
        ``gyro_bias_error_dph`` (3,) estimate − truth, deg/h.
    """
    from onboard_sim.frames import q_from_rotvec, q_mul
    from onboard_sim.vehicle import DescentCamera

    veh, est = sc.vehicle, sc.fsw.estimator
    s_imu, s_knw, s_cass, s_star, s_llrf, s_slrf, s_cam = seq.spawn(7)
    gen = lambda ss: np.random.Generator(np.random.PCG64(ss))  # noqa: E731
    imu = veh.imu
    g = gen(s_imu)
    old_ba = imu.accel_bias_B_mps2
    imu.draw_constant_biases(g)
    imu.rng = g
    cal = sc.fsw.descent.calib
    cal._mean = [m + (n - o) for m, n, o in zip(cal._mean, imu.accel_bias_B_mps2, old_ba)]
    P = np.zeros((6, 6))
    P[:3, :3] = np.reshape(est.P_tt, (3, 3))
    P[:3, 3:] = np.reshape(est.P_tb, (3, 3))
    P[3:, :3] = P[:3, 3:].T
    P[3:, 3:] = np.reshape(est.P_bb, (3, 3))
    x = np.linalg.cholesky(0.5 * (P + P.T)) @ gen(s_knw).standard_normal(6)
    est.q_BI = q_mul(tuple(veh.y[6:10]), q_from_rotvec(tuple(float(v) for v in x[:3])))
    true_bias = [a + c for a, c in zip(imu.gyro_bias_B_rps, imu.gyro_gm_B_rps)]
    est.bias_B_rps = tuple(tb + float(v) for tb, v in zip(true_bias, x[3:]))
    veh.cass.rng, veh.star.rng = gen(s_cass), gen(s_star)
    for unit, ss in zip(veh.llrfs or (), s_llrf.spawn(2)):
        unit.rng = gen(ss)
    for unit, ss in zip(veh.slrfs or (), s_slrf.spawn(4)):
        unit.rng = gen(ss)
    if veh.camera is not None:
        failed = veh.camera.failed
        veh.camera = DescentCamera(veh.camera.config, veh.terrain, gen(s_cam))
        veh.camera.failed = failed
    return {"att_knowledge_urad": [float(v) * 1e6 for v in x[:3]],
            "gyro_bias_error_dph": [math.degrees(float(v)) * 3600.0 for v in x[3:]]}


def use_fitted_lds(sc: Any, rng: np.random.Generator) -> None:
    """Put the fitted LDS error model (:meth:`onboard_sim.vehicle.LdsConfig.fitted`) in the
    vehicle's measurement model; rate and safe-spot settings stay the scenario's.

    Raises:
        CampaignError: The vehicle has no measurement model (no terrain, or the rendered
            cameras).
    """
    from onboard_sim.vehicle import DescentCamera, LdsConfig

    veh = sc.vehicle
    old = veh.camera
    if old is None:
        raise CampaignError("lds_model 'fitted' needs the descent-camera measurement model "
                            "(a terrain and lds_source 'model')")
    o = old.config
    cfg = replace(LdsConfig.fitted(), rate_hz=o.rate_hz,
                  safe_spot_offset_en_m=o.safe_spot_offset_en_m,
                  truth_safe_spot=o.truth_safe_spot, ssid_altitude_m=o.ssid_altitude_m,
                  spot_sigma_m=o.spot_sigma_m)
    veh.config = replace(veh.config, lds=cfg)
    veh.camera = DescentCamera(cfg, veh.terrain, rng)
    veh.camera.failed = old.failed


def prepare_run(campaign: Campaign, campaign_seed: int, index: int) -> tuple[Any, dict]:
    """The dispersed spacecraft of run ``index`` (ready to fly) and its inputs."""
    sc = copy.deepcopy(checkpoint(campaign.start, campaign.checkpoint_seed,
                                  campaign.rct_failed))
    rng = np.random.Generator(np.random.PCG64(run_seed(campaign_seed, index)))
    inputs = disperse(sc, rng, campaign.dispersions)
    if campaign.lds_model == "fitted":
        use_fitted_lds(sc, np.random.Generator(np.random.PCG64(np.random.SeedSequence(
            [int(campaign_seed), int(index), 0x1D5]))))
    if campaign.start == "pre-descent":
        from onboard_sim.descent_scenarios import fly_predescent

        # The OD state the ground uplinks: this run's truth then plus its own draw of the OD
        # errors (drawn after the dispersions, which keep their order).
        sc.init.extras["od_seed"] = int(rng.integers(2 ** 62))
        fly_predescent(sc)
    return sc, inputs


def evaluate(sc: Any, turn: dict[str, float] | None, landed: bool, c: Criteria) -> dict:
    """Results of a flown run against the criteria."""
    tr = sc.truth()
    td = tr.get("touchdown") or {}
    out: dict[str, Any] = {"landed": bool(landed and td)}
    if td:
        rates = td["rates_dps"]
        out.update(v_vertical_mps=td["v_vertical_mps"], v_lateral_mps=td["v_lateral_mps"],
                   rate_dps=math.sqrt(sum(w * w for w in rates)), east_m=td["east_m"],
                   north_m=td["north_m"], miss_m=td["miss_m"], stable=td["stable"],
                   tilt_deg=td["tilt_deg"], touchdown_s=td["t_ns"] * 1e-9)
    out["prop_end_kg"] = tr["fuel_kg"]
    if turn:
        out.update(approach_end_prop_kg=turn["prop_kg"], approach_end_alt_m=turn["alt_m"])
    fails = []
    if not out["landed"]:
        fails.append("no touchdown")
    else:
        if out["v_vertical_mps"] > c.touchdown_vertical_max_mps:
            fails.append("vertical speed")
        if out["v_lateral_mps"] > c.touchdown_lateral_max_mps:
            fails.append("lateral speed")
        if out["rate_dps"] > c.touchdown_rate_max_dps:
            fails.append("body rate")
        if out["miss_m"] > c.miss_max_m:
            fails.append("dispersion")
    if not turn:
        fails.append("no Turn")
    else:
        if turn["prop_kg"] < c.approach_end_prop_min_kg:
            fails.append("approach-end propellant")
        if turn["alt_m"] < c.approach_end_alt_min_m:
            fails.append("approach-end altitude")
    out["success"] = not fails
    out["failed_criteria"] = fails
    return out


def fly(sc: Any, max_s: float, step_cycles: int = 10) -> tuple[dict | None, bool]:
    """Fly to LANDED (or ``max_s``); returns (state at the Turn, landed)."""
    turn: dict[str, float] | None = None
    end = sc.time_ns + int(max_s * 1e9)
    step = step_cycles * sc.fsw_period_ns
    while sc.time_ns < end:
        for name, args in sc.advance(step):
            if name == "DESCENT_PHASE" and args["phase"] == "TURN" and turn is None:
                t = sc.truth()
                turn = {"prop_kg": t["fuel_kg"], "alt_m": t["altitude_terrain_m"]}
        if sc.mode == "LANDED" and sc.vehicle.truth()["landed"]:
            return turn, True
    return turn, False


def run_one(campaign_dict: dict[str, Any], campaign_seed: int, index: int) -> dict[str, Any]:
    """Run ``index`` of a campaign (what workers execute; arguments are picklable)."""
    campaign = Campaign.from_mapping(campaign_dict)
    sc, inputs = prepare_run(campaign, campaign_seed, index)
    turn, landed = fly(sc, campaign.max_flight_s)
    res = evaluate(sc, turn, landed, campaign.criteria)
    return {"index": index, "seed": [int(campaign_seed), int(index)], **inputs, **res}
