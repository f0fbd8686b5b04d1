# Spacecraft dictionary (the ICD) of the groundops lunar lander.
#
# Both the onboard software and the ground segment load this file (groundops.dictionary.load).
# Types: u8 u16 u32 i8 i16 i32 f32 f64 bool enum (an enum is a u8 on the wire), bytes (a
#   fixed-size byte array of `size` bytes; its value on the ground is a lowercase hex string).
# Calibration (telemetry): polynomial raw -> engineering, coefficients c0 + c1*raw + ...; only
#   first-degree polynomials can be inverted onboard for encoding.
# Limits: severity -> [low, high] (either may be null); per-mode overrides under limits.modes.
# Packets are big-endian (network order), in the order the parameters are listed.
# Criticality "critical" commands are held on the ground until a flight director releases them.

format_version: 1
vehicle: lander
spacecraft_id: 0x1C9

apids:
  obc: 0x042          # onboard computer: GNC, mode management, housekeeping

epoch: "2026-12-13T00:00:00Z"   # scenario epoch for the onboard clock (CDS short, ms resolution)

modes:
  - name: NORMAL
    value: 0
    description: Sun pointing in a relaxed ±15° deadband; the primary orbital mode.
  - name: SAFE
    value: 1
    description: Sun acquisition and hold on the analog Sun sensors (CASS) to stay power positive.
  - name: RATE_SAFE
    value: 2
    description: Persistent high body rates; all thruster activity terminated.
  - name: DESCENT
    value: 3
    description: Autonomous powered descent (Braking, Approach, Turn, Terminal Descent).
  - name: LANDED
    value: 4
    description: Touchdown detected; thrusters off.

# Solid lines of the paper's mode figure are "autonomous", dotted ones "commanded".
mode_graph:
  - {from: NORMAL, to: SAFE, kind: autonomous, trigger: "Sun deviation beyond threshold, or Sun lost"}
  - {from: NORMAL, to: RATE_SAFE, kind: autonomous, trigger: "persistent high body rates"}
  - {from: SAFE, to: RATE_SAFE, kind: autonomous, trigger: "persistent high body rates"}
  - {from: NORMAL, to: SAFE, kind: commanded}
  - {from: SAFE, to: NORMAL, kind: commanded}
  - {from: RATE_SAFE, to: SAFE, kind: commanded}
  - {from: RATE_SAFE, to: NORMAL, kind: commanded}
  - {from: NORMAL, to: DESCENT, kind: commanded, command: DESCENT_ENTER, trigger: "after DESCENT_ARM (both critical)"}
  - {from: DESCENT, to: LANDED, kind: autonomous, trigger: "touchdown detected from IMU and SLRF persistence"}

failure_codes:
  # ST[01] failure codes (16 bit). 0x01xx: acceptance (packet), 0x02xx: acceptance (content),
  # 0x05xx: execution.
  - {code: 0x0101, name: BAD_CRC, description: "Packet error control (CRC-16) does not match; re-send the command."}
  - {code: 0x0102, name: BAD_LENGTH, description: "Packet length field, or application data length for this command, is wrong."}
  - {code: 0x0103, name: BAD_APID, description: "APID is not served by this vehicle."}
  - {code: 0x0104, name: UNKNOWN_SERVICE, description: "No command with this service and subtype in the dictionary."}
  - {code: 0x0105, name: MALFORMED, description: "Not a PUS-C telecommand (header, version or secondary header invalid)."}
  - {code: 0x0106, name: DUPLICATE, description: "Same APID and sequence count already executed; not executed again."}
  - {code: 0x0201, name: ARG_OUT_OF_RANGE, description: "An argument is outside its dictionary range."}
  - {code: 0x0202, name: ARG_BAD_ENUM, description: "An enumeration argument has a value not in the dictionary."}
  - {code: 0x0203, name: NOT_ALLOWED_IN_MODE, description: "The command is not allowed in the current mode."}
  - {code: 0x0204, name: INVALID_TRANSITION, description: "The requested mode transition is not in the mode graph."}
  - {code: 0x0501, name: PRECONDITION, description: "A flight-software precondition for execution is not met."}
  - {code: 0x0502, name: EXECUTION_ERROR, description: "Execution failed in the flight software."}

commands:
  - name: PING
    description: Connection test; the vehicle answers with a ping report TM[17,2].
    service: 17
    subtype: 1
    args: []

  - name: SET_MODE
    description: Ground-commanded mode transition along the mode graph.
    service: 200
    subtype: 1
    allowed_modes: [NORMAL, SAFE, RATE_SAFE]
    args:
      - {name: mode, type: enum, enum: mode, description: Target mode.}

  - name: SET_FDIR
    description: Enable or disable an autonomous safe-mode transition.
    service: 201
    subtype: 1
    criticality: critical
    criticality_reason: >-
      Disabling an autonomous transition removes the vehicle's protection against loss of Sun
      or high body rates; a flight director must agree.
    args:
      - {name: check, type: enum, values: {SUN_SAFE: 0, RATE_SAFE: 1}, description: Which autonomous transition.}
      - {name: enabled, type: bool, description: True to enable the transition.}

  - name: SET_HK_INTERVAL
    description: Modify the collection interval of a housekeeping packet (TC[3,31]).
    service: 3
    subtype: 31
    args:
      - {name: sid, type: enum, enum: packet_sid, description: Housekeeping structure.}
      - {name: interval_ms, type: u32, unit: ms, min: 100, max: 60000, description: New collection interval.}

  - name: ENABLE_HK
    description: Enable periodic generation of a housekeeping packet (TC[3,5]).
    service: 3
    subtype: 5
    args:
      - {name: sid, type: enum, enum: packet_sid, description: Housekeeping structure.}

  - name: DISABLE_HK
    description: Disable periodic generation of a housekeeping packet (TC[3,6]).
    service: 3
    subtype: 6
    args:
      - {name: sid, type: enum, enum: packet_sid, description: Housekeeping structure.}

  - name: DV_CONFIGURE
    description: Configure the Delta-V sequencer (engine, delta-v, thrust direction, end rule, timeline).
    service: 202
    subtype: 1
    allowed_modes: [NORMAL]
    args:
      - {name: engine, type: enum, values: {MAIN: 0, RCT: 1}, description: Main engine or RCTs alone.}
      - {name: dv_mps, type: f32, unit: m/s, min: 0.01, max: 500.0, description: Commanded delta-v magnitude.}
      - {name: dir_x, type: f32, min: -1.0, max: 1.0, description: "Thrust direction, Moon-centred inertial frame, X (normalised onboard)."}
      - {name: dir_y, type: f32, min: -1.0, max: 1.0, description: Thrust direction Y.}
      - {name: dir_z, type: f32, min: -1.0, max: 1.0, description: Thrust direction Z.}
      - {name: end_mode, type: enum, values: {DV: 0, TIMER: 1}, description: End the burn on accelerometer delta-v or on the timer.}
      - {name: max_duration_s, type: f32, unit: s, min: 1.0, max: 3000.0, description: "Burn duration for TIMER, backstop for DV."}
      - {name: settle_s, type: f32, unit: s, min: 0.0, max: 600.0, description: Settling time at burn attitude before ignition.}
      - {name: attitude_ref, type: enum, values: {INERTIAL: 0, PROFILE: 1}, description: Burn attitude from the direction above or the uplinked profile.}

  - name: DV_START
    description: Arm the configured sequence to ignite at an absolute onboard time.
    service: 202
    subtype: 2
    allowed_modes: [NORMAL]
    criticality: critical
    criticality_reason: >-
      Arms an orbit-changing burn that then runs without ground intervention; a flight director
      must agree with the configuration and the ignition time.
    args:
      - {name: start_obt_s, type: f64, unit: s, min: 0.0, max: 4.0e+9, description: "Ignition time, onboard time in seconds since 1970-01-01 UTC."}

  - name: DV_ABORT
    description: Abort the Delta-V sequence and return to Sun pointing.
    service: 202
    subtype: 3
    args: []

  - name: DV_PROFILE_POINT
    description: Upload one point of the burn attitude profile (time from ignition, attitude).
    service: 202
    subtype: 4
    args:
      - {name: index, type: u16, min: 0, max: 255, description: Point number.}
      - {name: t_s, type: f32, unit: s, min: 0.0, max: 3600.0, description: Time from ignition.}
      - {name: q_w, type: f32, min: -1.0, max: 1.0, description: "Attitude quaternion body wrt inertial, scalar."}
      - {name: q_x, type: f32, min: -1.0, max: 1.0, description: Attitude quaternion x.}
      - {name: q_y, type: f32, min: -1.0, max: 1.0, description: Attitude quaternion y.}
      - {name: q_z, type: f32, min: -1.0, max: 1.0, description: Attitude quaternion z.}

  - name: DV_PROFILE_CLEAR
    description: Clear the uploaded burn attitude profile.
    service: 202
    subtype: 5
    args: []

  - name: THR_DECLARE_FAILED
    description: Declare a thruster failed (or healthy again); the redundant block takes over.
    service: 203
    subtype: 1
    args:
      - {name: index, type: u8, min: 0, max: 15, description: "Thruster number (0-7 outer ring, 8-15 inner ring)."}
      - {name: failed, type: bool, description: True to declare failed.}

  - name: THR_SELECT_BLOCK
    description: Select the active outer RCT block for attitude control.
    service: 203
    subtype: 2
    args:
      - {name: block, type: u8, min: 1, max: 2, description: Block 1 or 2.}

  - name: THR_CHECKOUT
    description: >-
      Pre-descent RCT checkout: test-fire every thruster not declared failed, one at a time
      (3 x 20 ms, about 1 s each), holding attitude on the active block; the thruster FDIR
      declares those without firing confirmation. Completes (ST[01]) with event THR_CHECKOUT.
    service: 203
    subtype: 3
    allowed_modes: [NORMAL]
    args: []

  - name: NAV_UPLOAD_STATE
    description: Upload an orbit-determination state vector to onboard navigation.
    service: 204
    subtype: 1
    args:
      - {name: r_x_m, type: f64, unit: m, min: -1.0e+8, max: 1.0e+8, description: "Position, Moon-centred inertial, X."}
      - {name: r_y_m, type: f64, unit: m, min: -1.0e+8, max: 1.0e+8, description: Position Y.}
      - {name: r_z_m, type: f64, unit: m, min: -1.0e+8, max: 1.0e+8, description: Position Z.}
      - {name: v_x_mps, type: f64, unit: m/s, min: -1.0e+4, max: 1.0e+4, description: Velocity X.}
      - {name: v_y_mps, type: f64, unit: m/s, min: -1.0e+4, max: 1.0e+4, description: Velocity Y.}
      - {name: v_z_mps, type: f64, unit: m/s, min: -1.0e+4, max: 1.0e+4, description: Velocity Z.}

  - name: NAV_LOAD_OD
    description: "Pre-descent: load the OD state vector with its epoch and start inertial navigation."
    service: 205
    subtype: 1
    allowed_modes: [NORMAL]
    args:
      - {name: r_x_m, type: f64, unit: m, min: -1.0e+8, max: 1.0e+8, description: "Position, Moon-centred inertial, X."}
      - {name: r_y_m, type: f64, unit: m, min: -1.0e+8, max: 1.0e+8, description: Position Y.}
      - {name: r_z_m, type: f64, unit: m, min: -1.0e+8, max: 1.0e+8, description: Position Z.}
      - {name: v_x_mps, type: f64, unit: m/s, min: -1.0e+4, max: 1.0e+4, description: Velocity X.}
      - {name: v_y_mps, type: f64, unit: m/s, min: -1.0e+4, max: 1.0e+4, description: Velocity Y.}
      - {name: v_z_mps, type: f64, unit: m/s, min: -1.0e+4, max: 1.0e+4, description: Velocity Z.}
      - {name: epoch_obt_s, type: f64, unit: s, min: 0.0, max: 4.0e+9, description: "Epoch of the state, onboard time in seconds since 1970-01-01 UTC."}

  - name: SSU_ENABLE
    description: Enable or disable star-sensor updates of the attitude filter.
    service: 205
    subtype: 2
    args:
      - {name: enabled, type: bool, description: True to use star-sensor updates.}

  - name: BRAKING_ROW
    description: "Pre-descent: one row of the braking profile (time from PDI, pitch, thrust)."
    service: 205
    subtype: 3
    allowed_modes: [NORMAL]
    args:
      - {name: index, type: u16, min: 0, max: 63, description: Row number.}
      - {name: t_s, type: f32, unit: s, min: 0.0, max: 3000.0, description: Time from PDI.}
      - {name: pitch_deg, type: f32, unit: deg, min: -90.0, max: 90.0, description: Thrust angle above the backward local horizontal in the orbit plane.}
      - {name: thrust_n, type: f32, unit: N, min: 0.0, max: 810.0, description: Total thrust (main engine plus RCTs).}

  - name: BRAKING_COMMIT
    description: "Pre-descent: commit the braking profile (row count, CRC-32, PDI time)."
    service: 205
    subtype: 4
    allowed_modes: [NORMAL]
    args:
      - {name: n_rows, type: u16, min: 2, max: 64, description: Rows loaded.}
      - {name: crc32, type: u32, description: CRC-32 of the packed table.}
      - {name: pdi_obt_s, type: f64, unit: s, min: 0.0, max: 4.0e+9, description: "Powered-descent initiation, onboard time in seconds since 1970-01-01 UTC."}

  - name: ORIENT_BURN_START
    description: "Pre-descent: slew to the burn-start attitude of the braking profile."
    service: 205
    subtype: 5
    allowed_modes: [NORMAL]
    args: []

  - name: LANDING_TARGET
    description: "Pre-descent: the landing target, Moon-fixed."
    service: 205
    subtype: 6
    allowed_modes: [NORMAL]
    args:
      - {name: lat_deg, type: f64, unit: deg, min: -90.0, max: 90.0, description: Latitude.}
      - {name: lon_deg, type: f64, unit: deg, min: -180.0, max: 360.0, description: Longitude (east).}
      - {name: elevation_m, type: f32, unit: m, min: -10000.0, max: 12000.0, description: Elevation above the 1737.4 km sphere.}

  - name: TERRAIN_LOAD
    description: "Pre-descent: activate the onboard terrain model used for LLRF aiding, checked by CRC-32."
    service: 205
    subtype: 7
    allowed_modes: [NORMAL]
    args:
      - {name: model_id, type: u16, min: 0, max: 1000, description: Terrain model number.}
      - {name: crc32, type: u32, description: CRC-32 of the model grid.}

  - name: LLRF_POWER
    description: Switch a long-range laser rangefinder on or off.
    service: 205
    subtype: 8
    args:
      - {name: index, type: u8, min: 1, max: 2, description: LLRF 1 or 2.}
      - {name: "on", type: bool, description: True to power on.}

  - name: LLRF_CHECKOUT
    description: "Pre-descent PSPO check: measured against predicted ranges; health by event."
    service: 205
    subtype: 9
    args:
      - {name: index, type: u8, min: 1, max: 2, description: LLRF 1 or 2.}

  - name: LLRF_SELECT
    description: Select the active LLRF used by navigation.
    service: 205
    subtype: 10
    args:
      - {name: index, type: u8, min: 1, max: 2, description: LLRF 1 or 2.}

  - name: DESCENT_ARM
    description: Arm the autonomous descent once every pre-descent step is done.
    service: 205
    subtype: 11
    allowed_modes: [NORMAL]
    criticality: critical
    criticality_reason: >-
      Arming commits the vehicle to the powered descent checks; a flight director must confirm
      every pre-descent step is verified.
    args: []

  - name: DESCENT_ENTER
    description: Enter Descent mode; Braking ignites at the profile's PDI time.
    service: 205
    subtype: 12
    allowed_modes: [NORMAL]
    criticality: critical
    criticality_reason: >-
      Irreversible: the lander descends to the surface autonomously from here; a flight director
      must give the go.
    args: []

# Transmission interlocks (ground only; groundops/_interlocks.py): conditions on the latest
# telemetry that must hold when the command is transmitted (at submission, or at release for a
# critical command). Stale (older than 3 packet intervals, or max_age_s), missing or NaN
# telemetry counts as violated. A flight director may override by name; the override is logged.
# Conditions: {mode: [..]} or {parameter: P, [mask: M,] equals|in|min|max|abs_max: ...}.
interlocks:
  - name: DV_SEQUENCE_CONFIGURED
    commands: [DV_START]
    reason: >-
      Arm only a burn configuration the ground has seen accepted in telemetry (DV_CONFIGURE done,
      no other sequence armed or burning).
    require:
      - {mode: [NORMAL]}
      - {parameter: dvs_state, equals: CONFIGURED}

  - name: BURN_PROPELLANT
    commands: [DV_START]
    reason: >-
      Below the 20 kg critical propellant limit the tanks may run dry mid-burn (an uncontrolled
      cut-off and an orbit nobody planned) and nothing is left for the descent.
    require:
      - {parameter: fuel_kg, min: 20.0}

  - name: BURN_RATES_LOW
    commands: [DV_START]
    reason: >-
      Do not arm a burn while the vehicle turns faster than the 1 deg/s warning limit: the
      slew to burn attitude would start from an unsettled, possibly failing, attitude control.
    require:
      - {parameter: rate_x_dps, abs_max: 1.0}
      - {parameter: rate_y_dps, abs_max: 1.0}
      - {parameter: rate_z_dps, abs_max: 1.0}

  - name: PREDESCENT_COMPLETE
    commands: [DESCENT_ARM, DESCENT_ENTER]
    reason: >-
      Every pre-descent step (OD loaded, SSU off, braking profile, burn-start attitude, target,
      terrain model, LLRF power, checkout and selection) must be confirmed in telemetry.
    require:
      - {mode: [NORMAL]}
      - {parameter: predescent_steps, mask: 0x1FF, equals: 0x1FF}

  - name: DESCENT_ARMED
    commands: [DESCENT_ENTER]
    reason: >-
      Descent mode is irreversible: enter it only once telemetry confirms DESCENT_ARM
      (predescent_steps bit 9).
    require:
      - {parameter: predescent_steps, mask: 0x200, equals: 0x200}

  - name: DESCENT_PROPELLANT
    commands: [DESCENT_ARM, DESCENT_ENTER]
    reason: >-
      The nominal powered descent uses about 230 kg of propellant; with less than 200 kg the
      lander cannot reach touchdown even on the nominal trajectory.
    require:
      - {parameter: fuel_kg, min: 200.0}

  - name: LLRF1_HEALTHY
    commands: [LLRF_SELECT]
    when: {index: 1}
    reason: Never make navigation use a laser rangefinder that failed its checkout or monitoring.
    require:
      - {parameter: llrf1_healthy, equals: true}

  - name: LLRF2_HEALTHY
    commands: [LLRF_SELECT]
    when: {index: 2}
    reason: Never make navigation use a laser rangefinder that failed its checkout or monitoring.
    require:
      - {parameter: llrf2_healthy, equals: true}

enumerations:
  # `enum: mode` refers to the mode list above; others are listed here.
  packet_sid: {GNC: 1, ORBIT: 2, SYSTEM: 3, DVSEQ: 4, ATTITUDE: 5, DESCENT: 6, LDS: 7, LDS_THUMB: 8}
  descent_phase: {NONE: 0, PRE_DESCENT: 1, BRAKING: 2, APPROACH: 3, TURN: 4, TERMINAL: 5, VERTICAL: 6, FREE_FALL: 7, LANDED: 8}
  event_cause: {COMMANDED: 0, AUTONOMOUS: 1}
  safe_reason: {SUN_DEVIATION: 0, SUN_LOST: 1}
  thruster_declare_reason: {GROUND: 0, NO_FIRING: 1, UNCOMMANDED_FIRING: 2}
  dvs_state: {IDLE: 0, CONFIGURED: 1, ARMED: 2, FWD_SLEW: 3, SETTLE: 4, BURN: 5, REV_SLEW: 6, COMPLETE: 7, ABORTED: 8}
  dv_engine: {MAIN: 0, RCT: 1}
  burn_end_reason: {DV: 0, TIMER: 1, OTHER: 2}
  divert_reason: {SAFE_SPOT: 0, NO_SPOT: 1, PROPELLANT: 2, TOO_FAR: 3, OTHER: 4, HOLD_PROPELLANT: 5,
                  HOLD_TIMEOUT: 6}
  abort_reason: {COMMAND: 0, SUN_LOST: 1, HIGH_RATE: 2, MODE_CHANGE: 3, FAULT: 4, OTHER: 5}
  lds_source: {NONE: 0, MODEL: 1, CAMERAS: 2}
  lds_switch_reason: {NO_FRAMES: 0, OTHER: 1}

packets:
  - name: GNC
    sid: 1
    description: GNC state at 10 Hz.
    interval_ms: 100
    parameters:
      - {name: gnc_mode, type: enum, enum: mode, description: GNC mode.}
      - {name: q_BI_w, type: f32, description: "Estimated attitude quaternion body wrt inertial, scalar."}
      - {name: q_BI_x, type: f32, description: "Estimated attitude quaternion, x."}
      - {name: q_BI_y, type: f32, description: "Estimated attitude quaternion, y."}
      - {name: q_BI_z, type: f32, description: "Estimated attitude quaternion, z."}
      - name: rate_x_dps
        type: i16
        unit: deg/s
        calibration: [0.0, 0.01]
        description: Body rate about X (gyro), 0.01 deg/s per count.
        limits: &rate_limits {warning: [-1.0, 1.0], critical: [-3.0, 3.0]}
      - {name: rate_y_dps, type: i16, unit: deg/s, calibration: [0.0, 0.01], limits: *rate_limits, description: Body rate about Y (gyro).}
      - {name: rate_z_dps, type: i16, unit: deg/s, calibration: [0.0, 0.01], limits: *rate_limits, description: Body rate about Z (gyro).}
      - name: sun_angle_deg
        type: f32
        unit: deg
        description: Angle between the CASS Sun vector and the solar-panel normal (NaN when no Sun).
        limits:
          default: {warning: [null, 15.0], critical: [null, 30.0]}
          modes:
            SAFE: {warning: [null, 45.0], critical: [null, 90.0]}
            RATE_SAFE: {warning: [null, 90.0]}
      - {name: sun_valid, type: bool, description: CASS sees the Sun.}
      - {name: att_err_deg, type: f32, unit: deg, description: Attitude error to the current target.}
      - {name: thr_on_mask, type: u16, description: "Bit i set: RCT i fired in the last control cycle."}
      - {name: thr_active_block, type: u8, description: Active outer RCT block (1 or 2).}
      - {name: thr_failed_mask, type: u16, description: "Bit i set: RCT i is declared failed (by the ground or the thruster FDIR)."}
      - {name: thr_confirm_mask, type: u16, description: "Bit i set: RCT i's firing confirmation (chamber-pressure switch) closed in the previous control cycle."}

  - name: ORBIT
    sid: 2
    description: Onboard navigation state, Moon-centred inertial frame, at 1 Hz.
    interval_ms: 1000
    parameters:
      - {name: r_BM_I_x_m, type: f64, unit: m, description: Position X.}
      - {name: r_BM_I_y_m, type: f64, unit: m, description: Position Y.}
      - {name: r_BM_I_z_m, type: f64, unit: m, description: Position Z.}
      - {name: v_BM_I_x_mps, type: f32, unit: m/s, description: Velocity X.}
      - {name: v_BM_I_y_mps, type: f32, unit: m/s, description: Velocity Y.}
      - {name: v_BM_I_z_mps, type: f32, unit: m/s, description: Velocity Z.}
      - name: altitude_m
        type: f32
        unit: m
        description: Altitude above the mean lunar radius.
        limits: {warning: [50000.0, null], critical: [20000.0, null]}

  - name: SYSTEM
    sid: 3
    description: Platform housekeeping at 1 Hz.
    interval_ms: 1000
    parameters:
      - {name: tc_accepted_count, type: u16, description: Telecommands accepted since reset.}
      - {name: tc_rejected_count, type: u16, description: Telecommands rejected since reset.}
      - {name: fdir_sun_enabled, type: bool, description: Autonomous Safe transition enabled.}
      - {name: fdir_rate_enabled, type: bool, description: Autonomous Rate Safe transition enabled.}
      - name: fuel_kg
        type: f32
        unit: kg
        description: Propellant remaining.
        limits: {warning: [50.0, null], critical: [20.0, null]}
      - name: battery_soc_pct
        type: f32
        unit: "%"
        description: Battery state of charge.
        limits: {warning: [40.0, null], critical: [20.0, null]}
      - {name: solar_power_w, type: f32, unit: W, description: Solar array output.}

  - name: DVSEQ
    sid: 4
    description: Delta-V sequencer state at 2 Hz.
    interval_ms: 500
    parameters:
      - {name: dvs_state, type: enum, enum: dvs_state, description: Sequencer state.}
      - {name: dv_cmd_mps, type: f32, unit: m/s, description: Commanded delta-v.}
      - {name: dv_accum_mps, type: f32, unit: m/s, description: Accumulated accelerometer delta-v of the burn.}
      - {name: burn_elapsed_s, type: f32, unit: s, description: Time since ignition.}
      - {name: dv_time_to_start_s, type: f32, unit: s, description: Time to ignition (negative after).}
      - {name: me_on, type: bool, description: Main engine commanded on.}

  - name: ATTITUDE
    sid: 5
    description: Attitude determination and propulsion bookkeeping at 1 Hz.
    interval_ms: 1000
    parameters:
      - {name: ssu_enabled, type: bool, description: Star sensor updates used by the filter.}
      - {name: ssu_valid, type: bool, description: Star sensor solution valid.}
      - name: att_cons_deg
        type: f32
        unit: deg
        description: Angle between the IMU-propagated and the star-sensor attitude.
        limits: {warning: [null, 0.5], critical: [null, 2.0]}
      - {name: att_sigma_deg, type: f32, unit: deg, description: Attitude filter 1-sigma.}
      - {name: gyro_bias_x_dps, type: f32, unit: deg/s, description: Estimated gyro bias X.}
      - {name: gyro_bias_y_dps, type: f32, unit: deg/s, description: Estimated gyro bias Y.}
      - {name: gyro_bias_z_dps, type: f32, unit: deg/s, description: Estimated gyro bias Z.}
      - {name: mass_est_kg, type: f32, unit: kg, description: Onboard mass estimate.}
      - {name: firings_orbit, type: u16, description: RCT firing cycles in the current orbit.}
      - {name: prop_orbit_kg, type: f32, unit: kg, description: Propellant used in the current orbit.}
      - {name: firings_last_orbit, type: u16, description: RCT firing cycles in the last full orbit.}
      - {name: prop_last_orbit_kg, type: f32, unit: kg, description: Propellant used in the last full orbit.}

  - name: DESCENT
    sid: 6
    description: Descent navigation, guidance and sensors at 10 Hz.
    interval_ms: 100
    parameters:
      - {name: descent_phase, type: enum, enum: descent_phase, description: Descent phase.}
      - {name: nav_alt_m, type: f32, unit: m, description: Navigation altitude above the terrain model.}
      - {name: nav_vh_mps, type: f32, unit: m/s, description: Navigation horizontal speed.}
      - {name: nav_vv_mps, type: f32, unit: m/s, description: Navigation vertical speed (up positive).}
      - {name: nav_range_to_target_m, type: f32, unit: m, description: Ground range to the landing target.}
      - {name: nav_r_BM_I_x_m, type: f64, unit: m, description: "Navigation position X, Moon-centred inertial frame (NaN before NAV_LOAD_OD)."}
      - {name: nav_r_BM_I_y_m, type: f64, unit: m, description: Navigation position Y (inertial).}
      - {name: nav_r_BM_I_z_m, type: f64, unit: m, description: Navigation position Z (inertial).}
      - {name: nav_v_BM_I_x_mps, type: f32, unit: m/s, description: "Navigation velocity X, Moon-centred inertial frame (NaN before NAV_LOAD_OD)."}
      - {name: nav_v_BM_I_y_mps, type: f32, unit: m/s, description: Navigation velocity Y (inertial).}
      - {name: nav_v_BM_I_z_mps, type: f32, unit: m/s, description: Navigation velocity Z (inertial).}
      - {name: nav_mass_est_kg, type: f32, unit: kg, description: "Descent mass estimate (IMU and propulsion model; NaN before NAV_LOAD_OD)."}
      - {name: t_go_s, type: f32, unit: s, description: Guidance time to go.}
      - {name: thrust_cmd_n, type: f32, unit: N, description: Commanded total thrust.}
      - name: prop_kg
        type: f32
        unit: kg
        description: Propellant remaining (estimate).
        limits: {warning: [30.0, null], critical: [10.0, null]}
      - {name: llrf_active, type: u8, description: Active LLRF (1 or 2).}
      - {name: llrf_range_m, type: f32, unit: m, description: Active LLRF range.}
      - {name: llrf_valid, type: bool, description: Active LLRF range valid.}
      - {name: llrf1_healthy, type: bool, description: LLRF 1 health from checkout and monitoring.}
      - {name: llrf2_healthy, type: bool, description: LLRF 2 health from checkout and monitoring.}
      - {name: llrf1_bit_ok, type: bool, description: "LLRF 1 status word: built-in test clean in the latest sample."}
      - {name: llrf2_bit_ok, type: bool, description: "LLRF 2 status word: built-in test clean in the latest sample."}
      - {name: llrf1_residual_m, type: f32, unit: m, description: "LLRF 1 PSPO residual, measured minus predicted range (latest checkout or in-flight range check that ranged; NaN before one)."}
      - {name: llrf2_residual_m, type: f32, unit: m, description: "LLRF 2 PSPO residual, measured minus predicted range (latest checkout or in-flight range check that ranged; NaN before one)."}
      - {name: slrf_valid_count, type: u8, description: SLRFs with a valid range (0-4).}
      - {name: tdd_alt_m, type: f32, unit: m, description: Terminal-descent filter altitude.}
      - {name: tdd_vv_mps, type: f32, unit: m/s, description: Terminal-descent filter sink rate (up positive).}
      - {name: touchdown_detected, type: bool, description: Touchdown detected.}
      - {name: predescent_steps, type: u16, description: Bit mask of pre-descent steps done.}

  - name: LDS
    sid: 7
    description: Descent cameras and PCOC image processing (lateral velocity, safe spot) at 1 Hz.
    interval_ms: 1000
    parameters:
      - {name: lds_source, type: enum, enum: lds_source, description: "What SensorFrame.lds comes from: the measurement model or the camera pipeline."}
      - {name: lds_valid, type: bool, description: Latest lateral-velocity solution valid.}
      - {name: lds_vel_e_mps, type: f32, unit: m/s, description: "Lateral velocity solution, east (TRN frame)."}
      - {name: lds_vel_n_mps, type: f32, unit: m/s, description: "Lateral velocity solution, north (TRN frame)."}
      - {name: lds_spot_e_m, type: f32, unit: m, description: "Safe spot from the point under the vehicle, east (NaN before SSI)."}
      - {name: lds_spot_n_m, type: f32, unit: m, description: "Safe spot from the point under the vehicle, north (NaN before SSI)."}
      - {name: lds_camera_active, type: u8, description: Camera the PCOC reads (1 or 2; 0 without cameras).}
      - {name: lds1_healthy, type: bool, description: LDS 1 delivers frames.}
      - {name: lds2_healthy, type: bool, description: LDS 2 delivers frames.}
      - {name: lds_frames, type: u32, description: Frames processed since boot.}
      - {name: lds_solutions, type: u32, description: Valid velocity solutions since boot.}
      - {name: lds_features, type: u16, description: ORB features in the latest frame.}
      - {name: lds_matches, type: u16, description: Descriptor matches of the latest velocity pair.}
      - {name: lds_inliers, type: u16, description: RANSAC inliers of the latest velocity pair.}
      - {name: lds_proc_ms, type: f32, unit: ms, description: PCOC processing time of the latest frame (wall clock of the simulation host).}
      - {name: lds_ssi_done, type: bool, description: Safe spot identification has run.}
      - {name: lds_spot_found, type: bool, description: SSI found a hazard-free spot within the search radius.}
      - {name: lds_hazard_pct, type: f32, unit: "%", description: Hazardous fraction of the SSI frame.}
      - {name: lds_track_score, type: f32, description: Normalised correlation of the spot tracking (latest frame).}

  - name: LDS_THUMB
    sid: 8
    description: "Latest LDS image thumbnail (32 x 32, 8 bit, row-major from the top-left), the SSI hazard map (32 x 32 cells, 1 bit each, row-major, MSB first) and the chosen spot's cell, every 2 s."
    interval_ms: 2000
    parameters:
      - {name: lds_thumb_t_s, type: f64, unit: s, description: Exposure time of the thumbnail's frame (simulation time).}
      - {name: lds_thumb_gsd_m, type: f32, unit: m, description: Ground size of one thumbnail cell at the image centre.}
      - {name: lds_thumb_spot_u, type: u8, description: "Safe spot's thumbnail column (255: none)."}
      - {name: lds_thumb_spot_v, type: u8, description: "Safe spot's thumbnail row (255: none)."}
      - {name: lds_thumb_image, type: bytes, size: 1024, description: Thumbnail pixels.}
      - {name: lds_hazard_map, type: bytes, size: 128, description: Hazard map bits.}

events:
  # ST[05] reports: severity info -> TM[5,1], low -> [5,2], medium -> [5,3], high -> [5,4].
  - {id: 1, name: BOOT, severity: info, description: "Flight software started or reset., args: []"}
  - id: 2
    name: MODE_CHANGE
    severity: low
    description: GNC mode changed.
    args:
      - {name: from_mode, type: enum, enum: mode}
      - {name: to_mode, type: enum, enum: mode}
      - {name: cause, type: enum, enum: event_cause}
  - id: 3
    name: SAFE_ENTRY
    severity: medium
    description: Autonomous transition to Safe mode.
    args:
      - {name: reason, type: enum, enum: safe_reason}
  - id: 4
    name: RATE_SAFE_ENTRY
    severity: high
    description: Autonomous transition to Rate Safe mode; all thrusters off.
    args:
      - {name: rate_dps, type: f32, unit: deg/s}
  - {id: 5, name: SUN_LOST, severity: medium, description: "The Sun sensors no longer see the Sun., args: []"}
  - {id: 6, name: SUN_ACQUIRED, severity: info, description: "The Sun sensors see the Sun., args: []"}
  - id: 7
    name: TC_REJECTED
    severity: low
    description: A telecommand failed acceptance or execution.
    args:
      - {name: service, type: u8}
      - {name: subtype, type: u8}
      - {name: code, type: u16}
  - id: 8
    name: DV_CONFIGURED
    severity: info
    description: Delta-V sequence configured.
    args:
      - {name: dv_mps, type: f32, unit: m/s}
      - {name: engine, type: enum, enum: dv_engine}
  - id: 9
    name: DV_ARMED
    severity: info
    description: Delta-V sequence armed.
    args:
      - {name: start_in_s, type: f32, unit: s}
  - id: 10
    name: DV_PHASE
    severity: info
    description: Delta-V sequencer phase change.
    args:
      - {name: phase, type: enum, enum: dvs_state}
  - id: 11
    name: DV_BURN_END
    severity: info
    description: Burn ended.
    args:
      - {name: dv_mps, type: f32, unit: m/s}
      - {name: duration_s, type: f32, unit: s}
      - {name: reason, type: enum, enum: burn_end_reason}
  - {id: 12, name: DV_COMPLETE, severity: info, description: "Delta-V sequence complete; back to Sun pointing.", args: []}
  - id: 13
    name: DV_ABORTED
    severity: medium
    description: Delta-V sequence aborted.
    args:
      - {name: reason, type: enum, enum: abort_reason}
  - id: 14
    name: ATT_CONSISTENCY
    severity: medium
    description: IMU-propagated and star-sensor attitudes disagree.
    args:
      - {name: angle_deg, type: f32, unit: deg}
  - id: 15
    name: SSU_UPDATES
    severity: info
    description: Star sensor updates to the attitude filter switched.
    args:
      - {name: enabled, type: bool}
  - id: 16
    name: BLOCK_SWITCH
    severity: medium
    description: Active outer RCT block changed.
    args:
      - {name: to_block, type: u8}
  - id: 17
    name: THRUSTER_DECLARED
    severity: medium
    description: A thruster was declared failed or healthy, by the ground or autonomously by the thruster FDIR.
    args:
      - {name: index, type: u8}
      - {name: failed, type: bool}
      - {name: autonomous, type: bool}
      - {name: reason, type: enum, enum: thruster_declare_reason}
  - id: 18
    name: PREDESCENT_STEP
    severity: info
    description: A pre-descent step was done.
    args:
      - {name: step, type: u8}
  - id: 19
    name: BRAKING_PROFILE
    severity: info
    description: Braking profile committed (or refused).
    args:
      - {name: rows, type: u16}
      - {name: crc_ok, type: bool}
  - id: 20
    name: LLRF_CHECKOUT
    severity: info
    description: "LLRF checkout result: bit_ok (status words clean), ranged (returns compared with the range predicted from navigation and the terrain model; false out of range, e.g. before PDI), residual_m (median measured minus predicted, NaN when not ranged)."
    args:
      - {name: index, type: u8}
      - {name: healthy, type: bool}
      - {name: bit_ok, type: bool}
      - {name: ranged, type: bool}
      - {name: residual_m, type: f32, unit: m}
  - id: 21
    name: LLRF_SELECTED
    severity: info
    description: Active LLRF changed.
    args:
      - {name: index, type: u8}
  - id: 22
    name: LLRF_INVALID
    severity: high
    description: "The active LLRF gives no valid range, flags a BIT fault or fails its range check."
    args:
      - {name: index, type: u8}
  # LLRF events added in session 8 (ids 40+, clear of the ids other entries take in turn)
  - id: 40
    name: LLRF_RANGE_CHECK
    severity: info
    description: "In-flight PSPO range check of an LLRF (first returns in reach, Braking): median of measured minus predicted range over the first returns; unhealthy beyond the tolerance or when the returns are missing."
    args:
      - {name: index, type: u8}
      - {name: healthy, type: bool}
      - {name: residual_m, type: f32, unit: m}
      - {name: returns, type: u8}
      - {name: missed, type: u8}
  - id: 41
    name: LLRF_BIT_FAULT
    severity: medium
    description: "An LLRF's status word flags a built-in-test fault (laser or receiver): the unit is marked unhealthy."
    args:
      - {name: index, type: u8}
      - {name: status, type: u8}
  - id: 23
    name: DESCENT_PHASE
    severity: low
    description: Descent phase change.
    args:
      - {name: phase, type: enum, enum: descent_phase}
  - id: 24
    name: TOUCHDOWN
    severity: medium
    description: Touchdown detected.
    args:
      - {name: v_vertical_mps, type: f32, unit: m/s}
      - {name: v_lateral_mps, type: f32, unit: m/s}
      - {name: rate_dps, type: f32, unit: deg/s}
  - id: 25
    name: DIVERT
    severity: low
    description: Terminal-descent divert decision.
    args:
      - {name: divert_m, type: f32, unit: m}
      - {name: reason, type: enum, enum: divert_reason}
  - id: 26
    name: LDS_CAMERA_SWITCH
    severity: medium
    description: The PCOC switched descent cameras (the active one delivered no frames).
    args:
      - {name: to_camera, type: u8}
      - {name: reason, type: enum, enum: lds_switch_reason}
  - id: 27
    name: SAFE_SPOT
    severity: low
    description: Safe spot identification result (spot relative to the point under the vehicle).
    args:
      - {name: found, type: bool}
      - {name: spot_e_m, type: f32, unit: m}
      - {name: spot_n_m, type: f32, unit: m}
      - {name: hazard_pct, type: f32, unit: "%"}
  - id: 28
    name: THR_CHECKOUT
    severity: info
    description: RCT checkout ended (tested thrusters, those of them declared failed, aborted when NORMAL was left or a manoeuvre took over).
    args:
      - {name: tested_mask, type: u16}
      - {name: failed_mask, type: u16}
      - {name: aborted, type: bool}
