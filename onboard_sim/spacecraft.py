"""The facade the onboard node drives: truth vehicle + flight software for one vehicle.

The truth advances in physics steps of ``physics_period_ns`` (:meth:`Spacecraft.step_physics`,
or the vehicle's compiled ``step_many`` bursts that :meth:`advance` and the node's
:class:`~onboard_sim.simulation.Simulation` run between FSW cycles) and
:meth:`Spacecraft.step_fsw` runs every ``fsw_period_ns`` (a whole multiple), in integer ns. The FSW
sees only sensor outputs and commands; thruster commands issued by a cycle cover the next
``fsw_period_ns`` of physics steps from the time of the call, on the physics grid, so the order
of the two calls at a shared instant does not matter as long as it is always the same.

Example (the loop :meth:`Spacecraft.advance` runs)::

    sc = Spacecraft("lunar-orbit", seed=1)
    events = sc.advance(60 * 10**9)       # one minute: FSW first at each FSW tick, then physics
    sc.telemetry()["sun_angle_deg"]

Same scenario, seed, epoch and the same calls at the same simulation times give the same
``telemetry()`` and ``truth()`` floats, bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from .errors import ConfigurationError, InvalidFaultParameter, UnknownFault
from .frames import q_from_rotvec, q_mul
from .fsw.attitude_control import ThrusterCommand
from .fsw.gnc import FlightSoftware
from .fsw.modes import Mode
from .scenarios import ScenarioInit, build_scenario
from .vehicle import Vehicle

_AXES = {"x": 0, "y": 1, "z": 2}


class Spacecraft:
    """Truth vehicle + flight software for one vehicle. FSW sees only sensor outputs and commands.

    Args:
        scenario: Registered scenario name (``onboard_sim.scenarios.scenario_names()``).
        seed: Seed of every random draw (dispersions and sensor noise), ≥ 0.
        epoch_ns: Unix-epoch ns of simulation time 0; None uses the scenario's fixed epoch.

    Raises:
        UnknownScenario: The scenario name is not registered.
        ConfigurationError: The scenario's FSW period is not a multiple of its physics period.
    """

    known_faults: tuple[str, ...] = (
        "sun_sensors_blind", "rate_spike", "star_sensor_blind", "thruster_failed_off",
        "thruster_stuck_on", "main_engine_failed_off", "main_engine_stuck_on",
        "sensor_failed", "llrf_failed", "llrf_silent", "llrf_bias", "slrf_failed", "clear")
    """Fault names :meth:`inject_fault` accepts."""

    def __init__(self, scenario: str = "lunar-orbit", seed: int = 0,
                 epoch_ns: int | None = None) -> None:
        self.reset(scenario, seed, epoch_ns)

    def reset(self, scenario: str = "lunar-orbit", seed: int = 0,
              epoch_ns: int | None = None) -> None:
        """Start afresh from a scenario (same effect as constructing a new Spacecraft)."""
        seed = int(seed)
        if seed < 0:
            raise ConfigurationError(f"seed must be >= 0, got {seed}")
        ss = np.random.SeedSequence(seed)
        scen_seq, veh_seq = ss.spawn(2)
        init: ScenarioInit = build_scenario(
            scenario, np.random.Generator(np.random.PCG64(scen_seq)), epoch_ns)
        self._build(init, scenario, seed, veh_seq)

    @classmethod
    def from_init(cls, init: ScenarioInit, seed: int = 0) -> "Spacecraft":
        """A spacecraft started from an explicit :class:`ScenarioInit` (tests, batch runs and
        scenario development); the sensor noise comes from ``seed`` as in :meth:`reset`.

        Raises:
            ConfigurationError: Negative seed, or the FSW period not a multiple of the physics
                period.
        """
        seed = int(seed)
        if seed < 0:
            raise ConfigurationError(f"seed must be >= 0, got {seed}")
        sc = cls.__new__(cls)
        _, veh_seq = np.random.SeedSequence(seed).spawn(2)
        sc._build(init, init.name, seed, veh_seq)
        return sc

    def _build(self, init: ScenarioInit, scenario: str, seed: int,
               veh_seq: np.random.SeedSequence) -> None:
        if init.fsw_period_ns % init.physics_period_ns:
            raise ConfigurationError(
                f"FSW period {init.fsw_period_ns} ns is not a multiple of the physics period "
                f"{init.physics_period_ns} ns; fix the scenario periods")
        self.scenario = scenario
        self.seed = seed
        self.init = init
        self.physics_period_ns: int = init.physics_period_ns
        self.fsw_period_ns: int = init.fsw_period_ns
        self.vehicle = Vehicle(init.vehicle, init.state, init.epoch_ns, veh_seq)
        self.fsw = FlightSoftware(
            init.fsw, init.vehicle.thrusters, self.vehicle.cass.boresights_B,
            init.vehicle.cass.threshold, self.fsw_period_ns, self.physics_period_ns,
            init.epoch_ns, init.mode, init.nav_r_I_m, init.nav_v_I_mps, init.fuel_estimate_kg)
        if init.attitude_knowledge_sigma_deg is not None:
            self._set_attitude_prior(init, seed)
        self._faults: dict[str, Any] = {}
        if init.prepare is not None:
            # A checkpoint scenario flies to its start; the extras it records are this run's.
            self.init = replace(init, extras=dict(init.extras))
            init.prepare(self)

    def _set_attitude_prior(self, init: ScenarioInit, seed: int) -> None:
        # The attitude the FSW carries into the start: truth ⊗ δq(σ·ξ), ξ from a stream of its
        # own (child 2 of the seed; 0 and 1 are the scenario's and the vehicle's), so no other
        # draw moves.
        sig = math.radians(float(init.attitude_knowledge_sigma_deg))
        xi = np.random.Generator(np.random.PCG64(
            np.random.SeedSequence(seed, spawn_key=(2,)))).standard_normal(3)
        q = q_mul(tuple(init.state[6:10]),
                  q_from_rotvec((sig * float(xi[0]), sig * float(xi[1]), sig * float(xi[2]))))
        self.fsw.estimator.set_prior(q, float(init.attitude_knowledge_sigma_deg))

    # --- clocks ------------------------------------------------------------------------------

    @property
    def time_ns(self) -> int:
        """Simulation time since scenario start, ns."""
        return self.vehicle.time_ns

    @property
    def epoch_ns(self) -> int:
        """Unix-epoch ns of scenario start."""
        return self.vehicle.epoch_ns

    # --- stepping ----------------------------------------------------------------------------

    def step_physics(self) -> None:
        """Advance the truth by one physics period."""
        self.vehicle.step(self.physics_period_ns)

    def step_fsw(self) -> list[tuple[str, dict]]:
        """Read the sensors, run one FSW cycle, hand the thruster schedule to the vehicle.

        Returns:
            Onboard events ``(name, args)`` of this cycle, in order (including the MODE_CHANGE
            of a ground-commanded transition since the previous cycle).
        """
        veh = self.vehicle
        frame = veh.read_sensors(self.fsw_period_ns * 1e-9)
        # A rehearsal that moves the Sun's elevation at the site (rendered cameras) moves it
        # for the onboard ephemeris too: the PCOC's photometric slope test depends on it.
        desc = getattr(self.fsw, "descent", None)
        if desc is not None:
            desc.sun_elevation_override_deg = veh.config.lds_cameras.sun_elevation_deg \
                if veh.lds_cameras is not None else None
        cmd, events = self.fsw.step(frame)
        self._hand_over(cmd)
        return events

    def _hand_over(self, cmd: ThrusterCommand) -> None:
        # The vehicle takes the RCT schedule and the main-engine valve state of the cycle.
        veh = self.vehicle
        command = getattr(veh, "command", None)
        if command is not None:
            command(cmd)
        else:  # a vehicle without a main engine
            veh.thrusters.command(veh.time_ns, cmd.substep_ns, cmd.schedule)

    def advance(self, duration_ns: int) -> list[tuple[str, dict]]:
        """Run ``duration_ns`` of simulation: at each FSW tick the FSW first, then physics.

        A convenience for tests, benchmarks and batch runs; the node uses its own scheduler.

        Returns:
            All onboard events, in order.
        """
        end = self.time_ns + int(duration_ns)
        fsw_p = self.fsw_period_ns
        events: list[tuple[str, dict]] = []
        veh = self.vehicle
        dt = self.physics_period_ns
        while veh.time_ns < end:
            t = veh.time_ns
            if t % fsw_p == 0:
                events.extend(self.step_fsw())
            # physics to the next FSW tick (or the end) in one compiled burst
            n = min(fsw_p - t % fsw_p, end - t) // dt
            veh.step_many(max(1, n), dt)
        return events

    # --- views -------------------------------------------------------------------------------

    @property
    def mode(self) -> str:
        """FSW GNC mode: "NORMAL", "SAFE", "RATE_SAFE", "DESCENT" or "LANDED"."""
        return self.fsw.mode.value

    def telemetry(self) -> dict[str, float | int | bool | str]:
        """FSW view for TM, engineering units (estimates, not truth).

        Keys: gnc_mode, q_BI_w/x/y/z, rate_x/y/z_dps, sun_angle_deg (NaN without Sun),
        sun_valid, att_err_deg (NORMAL: 3-axis error to the Sun-pointing target; SAFE: CASS
        Sun-pointing error, NaN while searching; RATE_SAFE: NaN), thr_on_mask (commands of the
        latest cycle), thr_active_block, thr_failed_mask (declared failures), thr_confirm_mask
        (RCT firing confirmations of the previous cycle), fdir_sun_enabled, fdir_rate_enabled,
        r_BM_I_x/y/z_m, v_BM_I_x/y/z_mps, altitude_m (onboard navigation: the uploaded state
        propagated on point-mass gravity plus commanded ΔV; no onboard orbit measurement yet),
        fuel_kg (book-keeping), battery_soc_pct, solar_power_w; extras: star_valid,
        safe_phase ("" outside SAFE), eclipse_predicted.

        Orbital GNC (issue 3): dvs_state (IDLE, CONFIGURED, ARMED, FWD_SLEW, SETTLE, BURN,
        REV_SLEW, COMPLETE, ABORTED), dv_cmd_mps, dv_accum_mps (IMU Δv along +Z_B since
        ignition, tail-off included), burn_elapsed_s, dv_time_to_start_s (commanded ignition
        minus now; NaN when not armed), me_on (main-engine command of the latest cycle),
        ssu_enabled (SSU fused by the filter), ssu_valid (SSU has a solution), att_cons_deg
        (IMU-propagated vs SSU attitude; NaN without SSU), att_sigma_deg (filter 1σ, RSS of the
        three axes), gyro_bias_x/y/z_dps, mass_est_kg (accelerometer estimate F/a during the
        steady part of a burn, else dry mass + book-kept propellant), firings_orbit,
        prop_orbit_kg, firings_last_orbit, prop_last_orbit_kg (valve openings and book-kept
        propellant, per orbit of the onboard orbit). During a Δv sequence att_err_deg is the
        error to the sequencer's reference.

        Descent (issue 4, :mod:`onboard_sim.fsw.descent`): descent_phase (NONE, PRE_DESCENT,
        BRAKING, APPROACH, TURN, TERMINAL, VERTICAL, FREE_FALL, LANDED), nav_alt_m (inertial
        navigation above the onboard terrain model), nav_vh_mps, nav_vv_mps (surface-relative,
        up positive), nav_range_to_target_m, nav_r_BM_I_x/y/z_m, nav_v_BM_I_x/y/z_mps (the
        inertial navigation state, frame I; NaN before it starts), nav_mass_est_kg, t_go_s (Braking: to the end of the table;
        Approach: D'Souza t_go), thrust_cmd_n, prop_kg (book-kept propellant), llrf_active,
        llrf_range_m, llrf_valid, llrf1_healthy, llrf2_healthy, llrf1_bit_ok, llrf2_bit_ok
        (latest status word clean), llrf1_residual_m, llrf2_residual_m (latest measured PSPO
        residual, NaN before one), slrf_valid_count, tdd_alt_m
        (terminal filter: footpad clearance above the SLRF ground plane), tdd_vv_mps,
        touchdown_detected, predescent_steps (bit i = :class:`PredescentStep` i done). Once
        the OD state is loaded, r_BM_I / v_BM_I / altitude_m are the inertial navigation's.
        """
        return self.fsw.telemetry()

    def truth(self) -> dict:
        """Truth, JSON-serialisable.

        Keys: time_ns, epoch_ns, r_BM_I_m [3], v_BM_I_mps [3], q_BI [4, w-first],
        omega_BI_B_rps [3], sun_I [3], mass_kg, thr_on [16] (fired during the latest physics
        step, stuck-on included, failed-off excluded), mode; extras: fuel_kg, sun_angle_deg
        (true panel-normal-to-Sun angle), in_shadow; issue 3 (from the truth vehicle):
        cm_B_m [3], me_thrust_n, slosh_B_m [3], dv_I_mps [3] (accumulated non-gravitational
        Δv, frame I).
        """
        t = self.vehicle.truth()
        t["mode"] = self.mode
        return t

    # --- commands ----------------------------------------------------------------------------

    def request_mode(self, mode: str) -> None:
        """Ground-commanded mode transition (the caller has checked the mode graph).

        Raises:
            CommandRejected: code 0x0501 if an FSW precondition fails (NORMAL needs a valid
                star-sensor attitude, rates below 1 deg/s and, with FDIR SUN_SAFE on, the Sun
                within 30° on the CASS); 0x0502 for an unknown mode name.
        """
        self.fsw.request_mode(mode)

    def set_fdir(self, check: str, enabled: bool) -> None:
        """Enable/disable an autonomous transition: check "SUN_SAFE" or "RATE_SAFE".

        Raises:
            CommandRejected: code 0x0502 for an unknown check.
        """
        self.fsw.set_fdir(check, enabled)

    def select_thruster_block(self, block: int) -> None:
        """Use outer RCT block 1 or 2 for attitude control.

        Raises:
            CommandRejected: code 0x0502 if block is not 1 or 2.
        """
        self.fsw.select_thruster_block(block)

    def upload_nav_state(self, r_BM_I_m: list[float], v_BM_I_mps: list[float]) -> None:
        """Replace the onboard orbit state (frame I, m and m/s) valid at the current time."""
        self.fsw.upload_nav_state(r_BM_I_m, v_BM_I_mps)

    def declare_thruster_failed(self, index: int, failed: bool) -> None:
        """Ground declaration that RCT ``index`` (0-15) is failed (or healthy again).

        A declared failure in the active outer block hands attitude control to the other block
        (event BLOCK_SWITCH) if that block has no declared failure; a declared inner-ring
        failure also takes its matched opposite thruster out of Δv burns. Event
        THRUSTER_DECLARED {index, failed, autonomous False, reason GROUND} at the next FSW
        cycle (the thruster FDIR declares with autonomous True, reason NO_FIRING or
        UNCOMMANDED_FIRING).

        Raises:
            CommandRejected: code 0x0502 for an index outside 0..15.
        """
        self.fsw.declare_thruster_failed(index, failed)

    # --- Δv sequencer ------------------------------------------------------------------------

    def configure_dv(self, *, engine: str, dv_mps: float, dir_I: tuple[float, float, float],
                     end_mode: str, max_duration_s: float, settle_s: float,
                     attitude_ref: str) -> None:
        """Configure the next Δv burn (dvs_state CONFIGURED, event DV_CONFIGURED).

        Args:
            engine: "MAIN" (main engine; outer block off-modulates) or "RCT" (inner ring on;
                outer block off-modulates).
            dv_mps: Δv to deliver, m/s (accelerometer Δv along the thrust axis +Z_B).
            dir_I: (3,) thrust direction, frame I; with attitude_ref "INERTIAL" the burn
                attitude puts +Z_B along it and the panel normal +X_B as close to the Sun as
                possible.
            end_mode: "DV" (accumulated accelerometer Δv; max_duration_s is a backup) or
                "TIMER" (burn lasts max_duration_s).
            max_duration_s: Burn duration (TIMER) or backup cut-off (DV), s.
            settle_s: Minimum hold at the burn attitude before ignition, s.
            attitude_ref: "INERTIAL" or "PROFILE" (uploaded with :meth:`load_profile_point`).

        Raises:
            CommandRejected: 0x0501 while a sequence is in progress; 0x0502 for an argument
                outside what the FSW accepts (the message names it).
        """
        self.fsw.configure_dv(engine=engine, dv_mps=dv_mps, dir_I=dir_I, end_mode=end_mode,
                              max_duration_s=max_duration_s, settle_s=settle_s,
                              attitude_ref=attitude_ref)

    def load_profile_point(self, index: int, t_s: float,
                           q_BI: tuple[float, float, float, float]) -> None:
        """Store point ``index`` of the burn attitude profile: attitude ``q_BI`` (w-first)
        ``t_s`` seconds after ignition. Points are loaded in order (``index`` = the next free
        slot appends, a lower one replaces); times must increase. Slerp between points, held
        before the first and after the last.

        Raises:
            CommandRejected: 0x0501 while a sequence is in progress; 0x0502 for an index beyond
                the next free slot, a non-finite time or a non-unit quaternion.
        """
        self.fsw.load_profile_point(index, t_s, q_BI)

    def clear_profile(self) -> None:
        """Empty the burn attitude profile.

        Raises:
            CommandRejected: 0x0501 while a sequence is in progress.
        """
        self.fsw.clear_profile()

    def start_dv(self, start_obt_ns: int) -> None:
        """Arm the configured burn for ignition at onboard time ``start_obt_ns`` (Unix ns).

        The forward slew starts by itself early enough to settle by then (event DV_ARMED
        {start_in_s}; DV_PHASE at each phase; DV_BURN_END; DV_COMPLETE).

        Raises:
            CommandRejected: 0x0501 outside NORMAL, without a configuration (or PROFILE without
                a usable profile), or when the start leaves too little time for the slew and
                settle (the message gives the lead needed).
        """
        self.fsw.start_dv(start_obt_ns)

    def abort_dv(self) -> None:
        """Abort the Δv sequence in progress: engine off, back to Sun pointing (DV_ABORTED
        reason COMMAND).

        Raises:
            CommandRejected: 0x0501 when no sequence is in progress.
        """
        self.fsw.abort_dv()

    # --- pre-descent and descent (issue 4) -------------------------------------------------------

    def load_od_state(self, r_BM_I_m: list[float], v_BM_I_mps: list[float],
                      epoch_obt_ns: int) -> None:
        """Load the OD state (frame I) at onboard time ``epoch_obt_ns`` and start inertial
        navigation at that epoch (see :meth:`FlightSoftware.load_od_state`)."""
        self.fsw.load_od_state(r_BM_I_m, v_BM_I_mps, epoch_obt_ns)

    def set_ssu_updates(self, enabled: bool) -> None:
        """Enable or disable star-sensor updates of the attitude filter."""
        self.fsw.set_ssu_updates(enabled)

    def load_braking_row(self, index: int, t_s: float, pitch_deg: float,
                         thrust_n: float) -> None:
        """Stage one braking-profile row (see :meth:`FlightSoftware.load_braking_row`)."""
        self.fsw.load_braking_row(index, t_s, pitch_deg, thrust_n)

    def commit_braking_profile(self, n_rows: int, crc32: int, pdi_obt_ns: int) -> None:
        """Commit the braking profile (see :meth:`FlightSoftware.commit_braking_profile`)."""
        self.fsw.commit_braking_profile(n_rows, crc32, pdi_obt_ns)

    def orient_burn_start(self) -> None:
        """Slew to and hold the burn-start attitude (see
        :meth:`FlightSoftware.orient_burn_start`)."""
        self.fsw.orient_burn_start()

    def set_landing_target(self, lat_deg: float, lon_deg: float, elevation_m: float) -> None:
        """Load the landing target, Moon-fixed."""
        self.fsw.set_landing_target(lat_deg, lon_deg, elevation_m)

    def load_terrain_model(self, model_id: int, crc32: int) -> None:
        """Activate the onboard terrain model checked by its CRC-32."""
        self.fsw.load_terrain_model(model_id, crc32)

    def llrf_power(self, index: int, on: bool) -> None:
        """Switch LLRF ``index`` on or off (flight software and the unit).

        Raises:
            CommandRejected: 0x0502 for an index other than 1 or 2.
        """
        self.fsw.llrf_power(index, on)
        setp = getattr(self.vehicle, "set_llrf_power", None)
        if setp is not None:
            setp(index, on)

    def llrf_checkout(self, index: int) -> None:
        """PSPO checkout of LLRF ``index`` (event LLRF_CHECKOUT)."""
        self.fsw.llrf_checkout(index)

    def select_llrf(self, index: int) -> None:
        """Select the active LLRF (event LLRF_SELECTED)."""
        self.fsw.select_llrf(index)

    def thruster_checkout(self) -> None:
        """Test-fire every RCT not declared failed (see
        :meth:`FlightSoftware.thruster_checkout`; event THR_CHECKOUT at the end)."""
        self.fsw.thruster_checkout()

    def arm_descent(self) -> None:
        """Arm the descent (every pre-descent step done)."""
        self.fsw.arm_descent()

    def enter_descent(self) -> None:
        """Enter Descent mode; Braking ignites at the profile's PDI time."""
        self.fsw.enter_descent()

    gnc_commands: frozenset[str] = frozenset({
        "SET_MODE", "SET_FDIR", "DV_CONFIGURE", "DV_START", "DV_ABORT",
        "DV_PROFILE_POINT", "DV_PROFILE_CLEAR", "THR_DECLARE_FAILED",
        "THR_SELECT_BLOCK", "THR_CHECKOUT", "NAV_LOAD_OD", "SSU_ENABLE", "BRAKING_ROW",
        "BRAKING_COMMIT", "ORIENT_BURN_START", "LANDING_TARGET", "TERRAIN_LOAD",
        "LLRF_POWER", "LLRF_CHECKOUT", "LLRF_SELECT", "DESCENT_ARM", "DESCENT_ENTER",
        "NAV_UPLOAD_STATE"})
    """Telecommands :meth:`execute_command` carries out (the flight-software ones)."""

    completed_by_event: dict[str, str] = {"THR_CHECKOUT": "THR_CHECKOUT"}
    """Telecommands whose execution runs over several cycles: ST[01] completion is reported
    with this onboard event (failed when the event's ``aborted`` is true)."""

    def execute_command(self, name: str, args: dict[str, Any]) -> None:
        """Carry out a flight-software telecommand by its dictionary name, arguments in
        engineering units (what the TC service calls after acceptance; scenario checkpoints
        and batch runs call it directly).

        Raises:
            CommandRejected: The flight software refused it (code and reason).
            KeyError: ``name`` is not in :attr:`gnc_commands`.
        """
        sc = self
        if name == "SET_MODE":
            sc.request_mode(args["mode"])
        elif name == "SET_FDIR":
            sc.set_fdir(args["check"], bool(args["enabled"]))
        elif name == "DV_CONFIGURE":
            sc.configure_dv(engine=args["engine"], dv_mps=args["dv_mps"],
                            dir_I=(args["dir_x"], args["dir_y"], args["dir_z"]),
                            end_mode=args["end_mode"], max_duration_s=args["max_duration_s"],
                            settle_s=args["settle_s"], attitude_ref=args["attitude_ref"])
        elif name == "DV_START":
            sc.start_dv(int(round(args["start_obt_s"] * 1e9)))
        elif name == "DV_ABORT":
            sc.abort_dv()
        elif name == "DV_PROFILE_POINT":
            sc.load_profile_point(args["index"], args["t_s"],
                                  (args["q_w"], args["q_x"], args["q_y"], args["q_z"]))
        elif name == "DV_PROFILE_CLEAR":
            sc.clear_profile()
        elif name == "THR_DECLARE_FAILED":
            sc.declare_thruster_failed(args["index"], bool(args["failed"]))
        elif name == "THR_SELECT_BLOCK":
            sc.select_thruster_block(args["block"])
        elif name == "THR_CHECKOUT":
            sc.thruster_checkout()
        elif name == "NAV_LOAD_OD":
            sc.load_od_state([args["r_x_m"], args["r_y_m"], args["r_z_m"]],
                             [args["v_x_mps"], args["v_y_mps"], args["v_z_mps"]],
                             int(round(args["epoch_obt_s"] * 1e9)))
        elif name == "SSU_ENABLE":
            sc.set_ssu_updates(bool(args["enabled"]))
        elif name == "BRAKING_ROW":
            sc.load_braking_row(args["index"], args["t_s"], args["pitch_deg"], args["thrust_n"])
        elif name == "BRAKING_COMMIT":
            sc.commit_braking_profile(args["n_rows"], args["crc32"],
                                      int(round(args["pdi_obt_s"] * 1e9)))
        elif name == "ORIENT_BURN_START":
            sc.orient_burn_start()
        elif name == "LANDING_TARGET":
            sc.set_landing_target(args["lat_deg"], args["lon_deg"], args["elevation_m"])
        elif name == "TERRAIN_LOAD":
            sc.load_terrain_model(args["model_id"], args["crc32"])
        elif name == "LLRF_POWER":
            sc.llrf_power(args["index"], bool(args["on"]))
        elif name == "LLRF_CHECKOUT":
            sc.llrf_checkout(args["index"])
        elif name == "LLRF_SELECT":
            sc.select_llrf(args["index"])
        elif name == "DESCENT_ARM":
            sc.arm_descent()
        elif name == "DESCENT_ENTER":
            sc.enter_descent()
        elif name == "NAV_UPLOAD_STATE":
            sc.upload_nav_state([args["r_x_m"], args["r_y_m"], args["r_z_m"]],
                                [args["v_x_mps"], args["v_y_mps"], args["v_z_mps"]])
        else:
            raise KeyError(f"{name} is not a flight-software telecommand; "
                           f"known: {', '.join(sorted(self.gnc_commands))}")

    # --- sim control -------------------------------------------------------------------------

    def inject_fault(self, fault: str, **params: Any) -> None:
        """Inject (or clear) a fault in the truth models.

        Faults and parameters:
            sun_sensors_blind(enabled: bool = True): all three CASS heads read zero.
            star_sensor_blind(enabled: bool = True): no star-sensor solution.
            rate_spike(axis: "x"|"y"|"z", delta_dps: float): step change of the true body rate.
            thruster_failed_off(index: 0-15, enabled: bool = True): the RCT never fires.
            thruster_stuck_on(index: 0-15, enabled: bool = True): the RCT fires continuously.
            main_engine_failed_off(enabled: bool = True): the main-engine valve never opens.
            main_engine_stuck_on(enabled: bool = True): the valve stays open whatever is
                commanded.
            sensor_failed(sensor: "IMU"|"SSU"|"CASS"|"CASS1"|"CASS2"|"CASS3"|"LDS1"|"LDS2",
                enabled: bool = True): the sensor gives nothing (IMU: no Δθ/Δv; SSU: no
                solution; CASS heads read zero).
            llrf_failed(index: 1|2, enabled: bool = True): the LLRF fails and its built-in test
                flags it: samples stay time-stamped, invalid, with the status word's BIT-fault
                bit set (the checkout and the in-flight monitoring see it at once).
            llrf_silent(index: 1|2, enabled: bool = True): the LLRF gives no return but its
                BIT sees nothing (time-stamped, invalid, status OK): only a range check where
                the terrain is in reach finds it.
            llrf_bias(index: 1|2, bias_m: float): the LLRF's valid ranges read ``bias_m``
                long (BIT OK; 0 removes it).
            slrf_failed(index: 1..4, enabled: bool = True): the SLRF gives no return.
            clear(): remove every persistent fault above.

        Raises:
            UnknownFault: ``fault`` is not in :attr:`known_faults`.
            InvalidFaultParameter: a parameter is missing, unknown or out of range.
        """
        veh = self.vehicle
        if fault not in self.known_faults:
            raise UnknownFault(fault, self.known_faults)
        if fault == "clear":
            _only(fault, params, set())
            clear = getattr(veh, "clear_faults", None)
            if clear is not None:
                clear()
            veh.cass.blinded = False
            veh.star.blinded = False
            for i in range(veh.thrusters.n):
                veh.thrusters.failed_off[i] = False
                veh.thrusters.stuck_on[i] = False
            self._faults.clear()
        elif fault in ("main_engine_failed_off", "main_engine_stuck_on"):
            _only(fault, params, {"enabled"})
            on = _bool(fault, params.get("enabled", True))
            if fault == "main_engine_failed_off":
                veh.set_main_engine_fault(failed_off=on)
            else:
                veh.set_main_engine_fault(stuck_on=on)
            self._set_active(fault, on, True)
        elif fault == "sensor_failed":
            _only(fault, params, {"sensor", "enabled"})
            sensor = params.get("sensor")
            names = ("IMU", "SSU", "CASS", "CASS1", "CASS2", "CASS3", "LDS1", "LDS2")
            if sensor not in names:
                raise InvalidFaultParameter(
                    fault, f"sensor must be one of {', '.join(names)}, got {sensor!r}")
            on = _bool(fault, params.get("enabled", True))
            veh.set_sensor_failed(sensor, on)
            failed = sorted(veh.failed_sensors())
            self._set_active(fault, bool(failed), failed)
        elif fault in ("llrf_failed", "slrf_failed"):
            _only(fault, params, {"index", "enabled"})
            n = 2 if fault == "llrf_failed" else 4
            idx = params.get("index")
            if not isinstance(idx, int) or isinstance(idx, bool) or not 1 <= idx <= n:
                raise InvalidFaultParameter(
                    fault, f"index must be an integer 1..{n}, got {idx!r}")
            on = _bool(fault, params.get("enabled", True))
            setf = getattr(veh, "set_rangefinder_failed", None)
            if setf is not None:
                setf("LLRF" if fault == "llrf_failed" else "SLRF", idx, on)
            kind = "LLRF" if fault == "llrf_failed" else "SLRF"
            failed = sorted(int(nm[4:]) for nm in getattr(veh, "failed_rangefinders", list)()
                            if nm.startswith(kind))
            self._set_active(fault, bool(failed), failed)
        elif fault in ("llrf_silent", "llrf_bias"):
            self._inject_llrf_unflagged(fault, params)
        elif fault in ("sun_sensors_blind", "star_sensor_blind"):
            _only(fault, params, {"enabled"})
            on = _bool(fault, params.get("enabled", True))
            if fault == "sun_sensors_blind":
                veh.cass.blinded = on
            else:
                veh.star.blinded = on
            self._set_active(fault, on, True)
        elif fault == "rate_spike":
            _only(fault, params, {"axis", "delta_dps"})
            axis = params.get("axis")
            if axis not in _AXES:
                raise InvalidFaultParameter(fault, f"axis must be 'x', 'y' or 'z', got {axis!r}")
            try:
                delta = float(params["delta_dps"])
            except (KeyError, TypeError, ValueError):
                raise InvalidFaultParameter(
                    fault, "delta_dps (deg/s, a number) is required") from None
            if not math.isfinite(delta):
                raise InvalidFaultParameter(fault, f"delta_dps must be finite, got {delta}")
            d = [0.0, 0.0, 0.0]
            d[_AXES[axis]] = math.radians(delta)
            veh.apply_rate_change((d[0], d[1], d[2]))
        else:  # thruster faults
            _only(fault, params, {"index", "enabled"})
            idx = params.get("index")
            if not isinstance(idx, int) or isinstance(idx, bool) or not 0 <= idx < veh.thrusters.n:
                raise InvalidFaultParameter(
                    fault, f"index must be an integer 0..{veh.thrusters.n - 1}, got {idx!r}")
            on = _bool(fault, params.get("enabled", True))
            flags = (veh.thrusters.failed_off if fault == "thruster_failed_off"
                     else veh.thrusters.stuck_on)
            flags[idx] = on
            active = sorted(i for i, f in enumerate(flags) if f)
            self._set_active(fault, bool(active), active)

    def _inject_llrf_unflagged(self, fault: str, params: dict[str, Any]) -> None:
        """``llrf_silent`` / ``llrf_bias``: LLRF faults the unit's built-in test misses."""
        veh = self.vehicle
        value_key = "enabled" if fault == "llrf_silent" else "bias_m"
        _only(fault, params, {"index", value_key})
        idx = params.get("index")
        if not isinstance(idx, int) or isinstance(idx, bool) or not 1 <= idx <= 2:
            raise InvalidFaultParameter(fault, f"index must be an integer 1..2, got {idx!r}")
        setf = getattr(veh, "set_llrf_fault", None)
        if fault == "llrf_silent":
            on = _bool(fault, params.get("enabled", True))
            if setf is not None:
                setf(idx, silent=on)
            active: Any = getattr(veh, "llrf_faults", dict)().get("silent", [])
        else:
            bias = params.get("bias_m")
            if (not isinstance(bias, (int, float)) or isinstance(bias, bool)
                    or not math.isfinite(bias)):
                raise InvalidFaultParameter(
                    fault, f"bias_m (the range bias, m, a finite number) is required, got {bias!r}")
            if setf is not None:
                setf(idx, bias_m=float(bias))
            biases = getattr(veh, "llrf_faults", dict)().get("bias_m", [])
            active = [i + 1 for i, b in enumerate(biases) if b]
        self._set_active(fault, bool(active), active)

    def _set_active(self, fault: str, on: bool, value: Any) -> None:
        if on:
            self._faults[fault] = value
        else:
            self._faults.pop(fault, None)

    def active_faults(self) -> dict[str, Any]:
        """Persistent faults now active, e.g. ``{"sun_sensors_blind": True,
        "thruster_failed_off": [3], "sensor_failed": ["SSU"]}`` (rate spikes are instantaneous
        and not listed)."""
        return dict(self._faults)


def _only(fault: str, params: dict[str, Any], allowed: set[str]) -> None:
    extra = set(params) - allowed
    if extra:
        want = ", ".join(sorted(allowed)) if allowed else "no parameters"
        raise InvalidFaultParameter(
            fault, f"unknown parameter(s) {', '.join(sorted(extra))}; it takes {want}")


def _bool(fault: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise InvalidFaultParameter(fault, f"enabled must be true or false, got {value!r}")
    return value


__all__ = ["Mode", "Spacecraft"]
