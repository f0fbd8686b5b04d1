"""Pre-descent sequence: the onboard side of each telecommanded step, and LLRF management.

Paper ("Descent GNC", "Sensor Operation plan", "Risk mitigation studies"): the pre-descent
sequence loads the OD state and its epoch and starts inertial navigation, disables SSU updates,
orients the vehicle to the burn-start attitude, and loads the braking profile, the landing target
and the onboard terrain model; the LLRFs are powered and checked out (measured against predicted
ranges) and the active index is selected; Descent mode is then armed and entered by ground
command. Each step is a telecommand; every one done sets a bit of ``predescent_steps`` and
reports ``PREDESCENT_STEP {step}`` with the bit number (:class:`PredescentStep`).

Braking table (from :mod:`groundops.braking`, the same layout and checksum): rows
``{index, t_s, pitch_deg, thrust_n}`` loaded one per telecommand into a staging table, then
committed with the row count, the CRC-32 (zlib / ISO-HDLC) of the packed table
(``>H`` n_rows, then n × ``>Hfff`` big-endian) and the PDI time. The commit is refused for more
than :data:`MAX_BRAKING_ROWS` rows, missing rows, a row count that differs from what was loaded,
a first row not at 0 s, times not increasing, pitch outside ±90°, thrust outside what the vehicle
can give, or a CRC mismatch (event ``BRAKING_PROFILE {rows, crc_ok}`` either way). Onboard,
pitch and thrust are interpolated linearly in time; after the last row Braking is over.

LLRF checkout and PSPO range check (:class:`LlrfManager`). Every LLRF sample carries the unit's
status word (built-in test, ``RangeReading.status``); a sample whose status flags a fault makes
the unit unhealthy at once (event ``LLRF_BIT_FAULT {index, status}``, and ``LLRF_INVALID
{index}`` when it is the active unit during Braking or Approach).

* Checkout (``LLRF_CHECKOUT`` telecommand): over ``checkout_s`` every sample is compared with the
  range predicted by ray-casting the onboard terrain model from the navigated position along
  the boresight (attitude estimate). Event ``LLRF_CHECKOUT {index, healthy, bit_ok, ranged,
  residual_m}``: ``bit_ok`` when the unit sent status words and none flagged a fault;
  ``ranged`` when valid returns were compared with the prediction, ``residual_m`` their median
  (NaN when not ranged). Healthy when the unit is alive (time-stamped samples: an unpowered
  unit gives no data), its BIT is clean, it misses at most half of the returns predicted, and
  its median residual is within ``checkout_tol_m``. Before PDI the burn-start attitude puts the
  boresight about 27° below the horizon from 15 km (slant ≈ 33 km, beyond the 16 km range):
  that checkout is ``ranged: false``; it says only that the unit is alive and its BIT clean,
  never that a measured check happened.
* Range check (the measured part of the PSPO check, done where the terrain first comes in
  reach): in Braking and Approach, for every powered unit (the standby one too: both are
  powered, paper "Sensor Operation plan"), the first ``range_check_returns`` valid returns
  where the terrain model is within the maximum range are compared with the prediction (the
  active unit's first ones, each residual taken before the aiding uses that sample: the
  aiding's gate rejects the first four innovations beyond 5σ, so the five residuals of a
  grossly biased active unit are all taken against the navigation it has not pulled over);
  a sample without a return counts as missed where
  a return is expected (predicted range below ``expect_margin`` of the range). Event ``LLRF_RANGE_CHECK {index,
  healthy, residual_m, returns, missed}`` when ``range_check_returns`` valid returns (healthy
  when their median residual is within ``checkout_tol_m``) or as many missed returns have been
  seen (unhealthy, residual NaN). A unit failing it is marked unhealthy (``llrfN_healthy``
  false, which the ground's ``llrf_switch`` contingency acts on); the active one also raises
  ``LLRF_INVALID``. Pure monitoring: navigation uses the active unit's ranges as before.
  Tolerance: the residual is the sensor error (±1 m) plus the navigated altitude error and the
  terrain-model error, both divided by the sine of the boresight's depression (≈ 0.8 at the
  first returns), plus the slant range times the cotangent of the depression times the
  boresight alignment error (0.3° 3σ: ≈ 65 m at 15 km); ``checkout_tol_m`` = 200 m is that 3σ
  budget with margin. A single unit cannot tell a sensor bias below it from a navigation
  error.
* Monitoring in Braking and Approach (:meth:`LlrfManager.process`): the active unit giving no
  return for ``invalid_persist`` samples in a row while the predicted range is inside its range
  raises ``LLRF_INVALID {index}`` and marks it unhealthy. Switching the active index is a
  telecommand (paper: "the active sensor index will be telecommanded"); there is no autonomous
  switch.
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import IntEnum

from ..errors import EXECUTION_ERROR, FSW_PRECONDITION_NOT_MET, CommandRejected
from ..frames import Vec3

MAX_BRAKING_ROWS = 64
"""Largest braking table the onboard accepts, rows."""
_HEADER = struct.Struct(">H")
_ROW = struct.Struct(">Hfff")


class PredescentStep(IntEnum):
    """Bit numbers of ``predescent_steps`` (and the ``step`` of ``PREDESCENT_STEP``)."""

    OD_LOADED = 0
    """OD state loaded, inertial navigation running."""
    SSU_DISABLED = 1
    """Star-sensor updates disabled."""
    BRAKING_PROFILE = 2
    """Braking table committed with a matching CRC."""
    BURN_ATTITUDE = 3
    """Burn-start attitude reached (within ``orient_tol_deg``)."""
    LANDING_TARGET = 4
    """Landing target loaded."""
    TERRAIN_MODEL = 5
    """Onboard terrain model activated (CRC matched)."""
    LLRF_POWER = 6
    """The active LLRF is powered."""
    LLRF_CHECKOUT = 7
    """The active LLRF passed its checkout."""
    LLRF_SELECTED = 8
    """Active LLRF index selected."""
    ARMED = 9
    """Descent armed."""
    DESCENT = 10
    """Descent mode entered."""


ARM_REQUIRED = (PredescentStep.OD_LOADED, PredescentStep.SSU_DISABLED,
                PredescentStep.BRAKING_PROFILE, PredescentStep.BURN_ATTITUDE,
                PredescentStep.LANDING_TARGET, PredescentStep.TERRAIN_MODEL,
                PredescentStep.LLRF_POWER, PredescentStep.LLRF_CHECKOUT,
                PredescentStep.LLRF_SELECTED)
"""Steps :meth:`FlightSoftware.arm_descent` checks."""


# --- braking table ---------------------------------------------------------------------------


def _f32(x: float) -> float:
    return struct.unpack(">f", struct.pack(">f", x))[0]


def pack_braking_table(rows: Sequence[tuple[int, float, float, float]]) -> bytes:
    """Packed table the CRC covers: ``>H`` n_rows, then per row ``>Hfff`` (index, t_s,
    pitch_deg, thrust_n), big-endian (identical to ``groundops.braking.pack_table``)."""
    buf = bytearray(_HEADER.pack(len(rows)))
    for idx, t, p, f in rows:
        buf += _ROW.pack(idx, t, p, f)
    return bytes(buf)


def braking_table_crc32(rows: Sequence[tuple[int, float, float, float]]) -> int:
    """CRC-32/ISO-HDLC (zlib) of :func:`pack_braking_table`, unsigned."""
    return zlib.crc32(pack_braking_table(rows)) & 0xFFFFFFFF


@dataclass(frozen=True)
class BrakingProfileOnboard:
    """A committed braking table.

    Attributes:
        t_s: Row times from PDI, s (first 0, increasing).
        pitch_rad: Thrust pitch above the retrograde local horizontal, rad.
        thrust_n: Total thrust, N.
        pdi_t_s: PDI, s since scenario start.
        crc32: The checksum it was committed with.
    """

    t_s: tuple[float, ...]
    pitch_rad: tuple[float, ...]
    thrust_n: tuple[float, ...]
    pdi_t_s: float
    crc32: int

    @property
    def duration_s(self) -> float:
        """Time of the last row (end of Braking), s from PDI."""
        return self.t_s[-1]

    def at(self, tau_s: float) -> tuple[float, float]:
        """(pitch rad, thrust N) at ``tau_s`` from PDI, linear between rows, held outside."""
        t = self.t_s
        if tau_s <= t[0]:
            return self.pitch_rad[0], self.thrust_n[0]
        if tau_s >= t[-1]:
            return self.pitch_rad[-1], self.thrust_n[-1]
        lo, hi = 0, len(t) - 1
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if t[mid] <= tau_s:
                lo = mid
            else:
                hi = mid
        a = (tau_s - t[lo]) / (t[hi] - t[lo])
        return (self.pitch_rad[lo] + a * (self.pitch_rad[hi] - self.pitch_rad[lo]),
                self.thrust_n[lo] + a * (self.thrust_n[hi] - self.thrust_n[lo]))


class BrakingTable:
    """Staging table of braking rows and the committed profile.

    Args:
        thrust_range_n: (min, max) total thrust the vehicle can give, N.
        max_rows: Size limit, rows.
    """

    def __init__(self, thrust_range_n: tuple[float, float],
                 max_rows: int = MAX_BRAKING_ROWS) -> None:
        self.thrust_range_n = thrust_range_n
        self.max_rows = max_rows
        self.rows: dict[int, tuple[float, float, float]] = {}
        self.profile: BrakingProfileOnboard | None = None

    def load_row(self, index: int, t_s: float, pitch_deg: float, thrust_n: float) -> None:
        """Store one row (replaces a row of the same index; the committed profile stays in use
        until the next commit).

        Raises:
            CommandRejected: 0x0502 for an index outside 0..max_rows−1 or a non-finite value.
        """
        if not isinstance(index, int) or isinstance(index, bool) or \
                not 0 <= index < self.max_rows:
            raise CommandRejected(EXECUTION_ERROR, (
                f"braking row index must be 0..{self.max_rows - 1} (the onboard table holds "
                f"{self.max_rows} rows), got {index!r}"))
        vals = (float(t_s), float(pitch_deg), float(thrust_n))
        if not all(math.isfinite(v) for v in vals):
            raise CommandRejected(EXECUTION_ERROR, f"braking row {index} has a non-finite value "
                                  f"{vals}; re-send the row from the planner output")
        # Stored as binary32, what the telecommand carries and the CRC covers.
        self.rows[index] = (_f32(vals[0]), _f32(vals[1]), _f32(vals[2]))

    def commit(self, n_rows: int, crc32: int, pdi_t_s: float) -> BrakingProfileOnboard:
        """Validate the staged rows 0..n_rows−1 against the CRC and make them the profile.

        Raises:
            CommandRejected: 0x0502 with what is wrong (size, gaps, order, limits, CRC).
        """
        n = int(n_rows)
        if not 2 <= n <= self.max_rows:
            raise CommandRejected(EXECUTION_ERROR, (
                f"braking table size {n} not accepted: the onboard takes 2..{self.max_rows} "
                "rows; plan the profile with fewer nodes"))
        missing = [i for i in range(n) if i not in self.rows]
        if missing:
            raise CommandRejected(EXECUTION_ERROR, (
                f"braking table has gaps: row(s) {', '.join(map(str, missing[:8]))} not loaded; "
                "send every BRAKING_ROW 0..n_rows-1 before the commit"))
        extra = sorted(i for i in self.rows if i >= n)
        if extra:
            raise CommandRejected(EXECUTION_ERROR, (
                f"{len(self.rows)} rows are loaded but the commit says {n}; rows "
                f"{', '.join(map(str, extra[:8]))} lie beyond it: check the row count"))
        rows = [(i, *self.rows[i]) for i in range(n)]
        if rows[0][1] != 0.0:
            raise CommandRejected(EXECUTION_ERROR, (
                f"the first braking row must be at t_s = 0 (PDI), got {rows[0][1]} s"))
        for a, b in zip(rows, rows[1:]):
            if not b[1] > a[1]:
                raise CommandRejected(EXECUTION_ERROR, (
                    f"braking row times must increase: row {b[0]} at {b[1]} s after row "
                    f"{a[0]} at {a[1]} s"))
        lo, hi = self.thrust_range_n
        tol = 1e-3 * hi
        for i, t, p, f in rows:
            if abs(p) > 90.0:
                raise CommandRejected(EXECUTION_ERROR, f"braking row {i}: pitch {p}° outside "
                                      "±90°")
            if not lo - tol <= f <= hi + tol:
                raise CommandRejected(EXECUTION_ERROR, (
                    f"braking row {i}: thrust {f:.1f} N outside what the vehicle gives "
                    f"({lo:.1f}..{hi:.1f} N: main engine plus RCT assist); re-plan with these "
                    "limits"))
        crc = braking_table_crc32(rows)
        if crc != (int(crc32) & 0xFFFFFFFF):
            raise CommandRejected(EXECUTION_ERROR, (
                f"braking table CRC-32 mismatch: onboard 0x{crc:08X}, commanded "
                f"0x{int(crc32) & 0xFFFFFFFF:08X}; a row was corrupted or not the planned one: "
                "re-send the rows"))
        self.profile = BrakingProfileOnboard(
            tuple(r[1] for r in rows), tuple(math.radians(r[2]) for r in rows),
            tuple(r[3] for r in rows), float(pdi_t_s), crc)
        return self.profile


def braking_thrust_dir_I(r_I: Sequence[float], v_I: Sequence[float], pitch_rad: float) -> Vec3:
    """Thrust unit vector for a table pitch at a state, frame I: ``sin φ·r̂ − cos φ·(ĥ × r̂)``
    with ĥ = unit(r × v) (the pitch frame of ``groundops.braking``)."""
    rx, ry, rz = r_I
    rn = math.sqrt(rx * rx + ry * ry + rz * rz)
    u = (rx / rn, ry / rn, rz / rn)
    hx = ry * v_I[2] - rz * v_I[1]
    hy = rz * v_I[0] - rx * v_I[2]
    hz = rx * v_I[1] - ry * v_I[0]
    hn = math.sqrt(hx * hx + hy * hy + hz * hz)
    hx, hy, hz = hx / hn, hy / hn, hz / hn
    f = (hy * u[2] - hz * u[1], hz * u[0] - hx * u[2], hx * u[1] - hy * u[0])
    s, c = math.sin(pitch_rad), math.cos(pitch_rad)
    return (s * u[0] - c * f[0], s * u[1] - c * f[1], s * u[2] - c * f[2])


# --- LLRFs ------------------------------------------------------------------------------------


@dataclass
class LlrfConfig:
    """LLRF management.

    Attributes:
        checkout_s: Length of the checkout window, s.
        checkout_min_samples: Time-stamped samples needed in the window.
        checkout_tol_m: Largest |median residual| of a healthy unit, m (nav position and
            terrain-model errors; a 1σ OD radial error is 7.5 m).
        max_range_m: LLRF maximum range, m (paper: 16 km).
        min_range_m: LLRF minimum range, m (no return closer).
        expect_margin: A return is expected only when the predicted range is below this
            fraction of the maximum range.
        invalid_persist: No-return samples in a row (while a return is expected) that raise
            LLRF_INVALID.
        range_check_returns: Returns (or missed returns) of the in-flight range check.
    """

    checkout_s: float = 10.0
    checkout_min_samples: int = 5
    checkout_tol_m: float = 200.0
    max_range_m: float = 16_000.0
    min_range_m: float = 20.0
    expect_margin: float = 0.95
    invalid_persist: int = 3
    range_check_returns: int = 5


@dataclass
class _Checkout:
    index: int
    end_ns: int
    stamps: int = 0
    expected: int = 0
    residuals: list[float] = field(default_factory=list)
    missed: int = 0
    bit_faults: int = 0


@dataclass
class _RangeCheck:
    residuals: list[float] = field(default_factory=list)
    missed: int = 0


@dataclass
class LlrfState:
    """What the FSW knows about one LLRF.

    Attributes:
        powered: Commanded power state.
        healthy: From the checkout and monitoring (None: not checked yet).
        last_stamp: Stamp of the latest sample used, ns.
        range_m: Latest range (NaN: none).
        valid: Latest sample valid.
        no_return_run: Samples in a row without a return while one was expected.
        reported_invalid: LLRF_INVALID already raised for the current episode.
        bit_ok: The latest status word reported no fault.
        residual_m: Median residual of the latest measured check (checkout or range check),
            m; NaN before one.
        range_checked: The in-flight range check is done (since the unit was powered on).
    """

    powered: bool = False
    healthy: bool | None = None
    last_stamp: int | None = None
    range_m: float = math.nan
    valid: bool = False
    no_return_run: int = 0
    reported_invalid: bool = False
    bit_ok: bool = True
    residual_m: float = math.nan
    range_checked: bool = False


class LlrfManager:
    """Power, checkout, selection and monitoring of the two LLRFs.

    Args:
        config: Tunables.
    """

    def __init__(self, config: LlrfConfig | None = None) -> None:
        self.config = config or LlrfConfig()
        self.units = {1: LlrfState(), 2: LlrfState()}
        self.active = 1
        self.selected = False
        self._checkouts: dict[int, _Checkout] = {}
        self._range_checks: dict[int, _RangeCheck] = {}
        self.events: list[tuple[str, dict]] = []

    @staticmethod
    def check_index(index: int) -> int:
        """``index`` as 1 or 2.

        Raises:
            CommandRejected: 0x0502 for anything else.
        """
        if not isinstance(index, int) or isinstance(index, bool) or index not in (1, 2):
            raise CommandRejected(EXECUTION_ERROR, f"LLRF index must be 1 or 2, got {index!r}")
        return index

    def power(self, index: int, on: bool) -> None:
        """Record the commanded power state (the vehicle switches the unit)."""
        u = self.units[self.check_index(index)]
        u.powered = bool(on)
        if not on:
            u.valid, u.range_m, u.last_stamp = False, math.nan, None
            self._checkouts.pop(index, None)
            # a unit powered on again is range-checked afresh
            self._range_checks.pop(index, None)
            u.range_checked = False

    def start_checkout(self, index: int, t_ns: int) -> None:
        """Begin the checkout window of a powered unit.

        Raises:
            CommandRejected: 0x0501 when the unit is not powered.
        """
        index = self.check_index(index)
        if not self.units[index].powered:
            raise CommandRejected(FSW_PRECONDITION_NOT_MET, (
                f"LLRF {index} is not powered; send LLRF_POWER index {index} on first"))
        self._checkouts[index] = _Checkout(
            index, t_ns + int(round(self.config.checkout_s * 1e9)))

    def select(self, index: int) -> None:
        """Make ``index`` the LLRF navigation uses (event LLRF_SELECTED)."""
        index = self.check_index(index)
        self.active = index
        self.selected = True
        u = self.units[index]
        u.no_return_run, u.reported_invalid = 0, False
        self.events.append(("LLRF_SELECTED", {"index": index}))

    def checkout_running(self, index: int) -> bool:
        """A checkout of ``index`` is in progress."""
        return index in self._checkouts

    def process(self, t_ns: int, readings: Sequence[object] | None,
                predict: Callable[[int], float | None], monitoring: bool
                ) -> tuple[int, float] | None:
        """Consume this cycle's LLRF readings.

        Args:
            t_ns: FSW time, ns.
            readings: ``SensorFrame.llrf`` (two ``RangeReading``), or None (no LLRFs fitted).
            predict: Predicted range of LLRF ``index`` from navigation and the terrain model, m
                (None: no return expected within the maximum range).
            monitoring: Raise LLRF_INVALID for the active unit (in Descent mode).

        Returns:
            ``(index, range_m)`` of a new valid sample of the active unit, or None.
        """
        cfg = self.config
        out = None
        for index in (1, 2):
            u = self.units[index]
            rd = readings[index - 1] if readings is not None else None
            stamp = getattr(rd, "t_ns", None) if rd is not None else None
            co = self._checkouts.get(index)
            if stamp is None or not u.powered or stamp == u.last_stamp:
                if stamp is None or not u.powered:
                    u.valid = False
                if co is not None and t_ns >= co.end_ns:
                    self._finish(co)
                continue
            u.last_stamp = stamp
            valid = bool(getattr(rd, "valid", False)) and getattr(rd, "range_m", None) is not None
            u.valid = valid
            u.range_m = float(rd.range_m) if valid else math.nan  # type: ignore[attr-defined]
            status = int(getattr(rd, "status", 0) or 0)
            self._bit(index, status, monitoring)
            rc_open = monitoring and not u.range_checked and u.bit_ok
            need_pred = co is not None or rc_open or (monitoring and index == self.active)
            pred = predict(index) if need_pred else None
            expected = (pred is not None
                        and cfg.min_range_m * 1.5 < pred < cfg.expect_margin * cfg.max_range_m)
            if co is not None:
                co.stamps += 1
                co.bit_faults += status != 0
                if valid and pred is not None:
                    co.residuals.append(u.range_m - pred)
                elif expected and not valid:
                    co.missed += 1
                if expected:
                    co.expected += 1
                if t_ns >= co.end_ns:
                    self._finish(co)
            # the very first returns count (before the aiding has used them), so a unit is
            # compared with the navigation it has not yet corrected; misses count only where a
            # return is expected well inside the range
            if rc_open and pred is not None and (valid or expected):
                rc = self._range_checks.setdefault(index, _RangeCheck())
                if valid:
                    rc.residuals.append(u.range_m - pred)
                else:
                    rc.missed += 1
                n = cfg.range_check_returns
                if len(rc.residuals) >= n or rc.missed >= n:
                    self._finish_range_check(index, rc)
            if index == self.active:
                if valid:
                    u.no_return_run = 0
                    u.reported_invalid = False
                    out = (index, u.range_m)
                elif monitoring and expected:
                    u.no_return_run += 1
                    if u.no_return_run >= cfg.invalid_persist:
                        self._invalid(index)
        return out

    def _invalid(self, index: int) -> None:
        """Mark ``index`` unhealthy; LLRF_INVALID once per episode."""
        u = self.units[index]
        u.healthy = False
        if not u.reported_invalid:
            u.reported_invalid = True
            self.events.append(("LLRF_INVALID", {"index": index}))

    def _bit(self, index: int, status: int, monitoring: bool) -> None:
        """Act on a sample's status word: a fault makes the unit unhealthy at once."""
        u = self.units[index]
        ok = status == 0
        if not ok:
            if u.bit_ok:
                self.events.append(("LLRF_BIT_FAULT", {"index": index, "status": status}))
            u.healthy = False
            if monitoring and index == self.active:
                self._invalid(index)
        u.bit_ok = ok

    def _finish_range_check(self, index: int, rc: _RangeCheck) -> None:
        cfg = self.config
        u = self.units[index]
        self._range_checks.pop(index, None)
        u.range_checked = True
        med = _median(rc.residuals)
        healthy = (len(rc.residuals) >= cfg.range_check_returns
                   and abs(med) <= cfg.checkout_tol_m)
        u.residual_m = med
        self.events.append(("LLRF_RANGE_CHECK", {
            "index": index, "healthy": healthy, "residual_m": med,
            "returns": len(rc.residuals), "missed": rc.missed}))
        if not healthy:
            if index == self.active:
                self._invalid(index)
            else:
                u.healthy = False

    def _finish(self, co: _Checkout) -> None:
        cfg = self.config
        self._checkouts.pop(co.index, None)
        u = self.units[co.index]
        med = _median(co.residuals)
        ranged = bool(co.residuals)
        bit_ok = co.stamps > 0 and co.bit_faults == 0     # no status word is no BIT pass
        healthy = (co.stamps >= cfg.checkout_min_samples and bit_ok
                   and co.missed * 2 <= co.expected
                   and (not ranged or abs(med) <= cfg.checkout_tol_m))
        u.healthy = healthy
        if ranged:
            u.residual_m = med
        u.no_return_run, u.reported_invalid = 0, False
        self.events.append(("LLRF_CHECKOUT", {"index": co.index, "healthy": healthy,
                                              "bit_ok": bit_ok, "ranged": ranged,
                                              "residual_m": med}))


def _median(values: Sequence[float]) -> float:
    """Upper median of ``values`` (NaN when empty)."""
    if not values:
        return math.nan
    return sorted(values)[len(values) // 2]
