"""Laser rangefinder truth models: two long-range LLRFs and four short-range SLRFs, ray-cast on
the truth terrain (:mod:`onboard_sim.terrain`).

Geometry (structural body frame: origin at the nominal CoM, +Z the thrust axis, landing gear on
the −Z side; :mod:`onboard_sim.actuators`):

* LLRF 1 and 2 (paper: "a pair of military-grade LLRFs ... range of 16 km and accuracy of
  ±1 m", the second a backup): on the lower deck at (±0.25, 0.70, −0.55) m, both with the
  boresight canted 30° from −Z_B towards +Y_B, in the body Y-Z plane:
  ``b = (0, sin 30°, −cos 30°)``. Why +Y: in Braking the thrust axis +Z_B points along
  ``sin φ·up − cos φ·forward`` (``groundops.braking`` pitch φ); with +X_B (solar panel) on the
  orbit normal, as Sun pointing in the terminator orbit leaves it, +Y_B = Z_B × X_B points
  down-range-and-down, and the boresight looks ``30° + φ`` below the local horizontal, ahead
  of the vehicle (27° at PDI, 62° at the end of Braking). A vehicle rolled the other way
  (+X_B against the orbit normal) points the LLRFs 30° − φ *above* the horizon: no return.
  In the vertical attitude of the Terminal phase the boresight is 30° off nadir.
* SLRF 1-4 (paper: "a cluster of short-range laser range finders, with accuracy of ± 0.2 m"):
  at the corners of the lower deck, (±0.70, ±0.70, −0.60) m in the order (+,+), (−,+), (−,−),
  (+,−) (counter-clockwise from +X+Y seen from +Z), boresights along −Z_B.

Error and timing model:

* LLRF: 1 Hz; white Gaussian range noise 1σ = 1/3 m (the paper's "±1 m" read as 3σ); range
  20 m to 16 km (no return outside; a military LRF has a minimum range).
* SLRF: 10 Hz; 1σ = 0.2/3 m (±0.2 m as 3σ); range 0.2 m to 100 m. 100 m, not more: the paper's
  Terminal Descent starts at about 120 m and flies "constant attitude and sink velocity ...
  till the short-range LRFs start providing valid range measurements", so they acquire below
  the 120 m start; after touchdown they still read the ~0.7 m gap under the deck (the paper's
  touchdown confirmation uses "persistence of expected IMU and SLRF measurements").
* Point beam (no footprint averaging), no incidence-angle dropout, no bias, no quantisation.
* Samples on a fixed grid of the sensor period (multiples of it from time 0, like the star
  sensor); between samples the last reading is returned unchanged, stamp included, so a
  consumer uses each sample once. Exactly one normal deviate is drawn per sample, whether or
  not the sample is valid, from the sensor's own generator, so a failure or an out-of-range
  stretch shifts no other sample's noise.
* Power: LLRFs start unpowered (the pre-descent sequence powers them, ``set_llrf_power``);
  SLRFs start powered. Unpowered: ``RangeReading(None, False, None)`` (no data at all).
* Status word (built-in test): every sample carries ``status`` (:data:`STATUS_OK`, or
  :data:`STATUS_BIT_FAULT`: the unit's own BIT found a laser or receiver fault). The real
  units report it in each output message; the flight software reads it at checkout and in
  flight (:class:`onboard_sim.fsw.predescent.LlrfManager`).
* Three truth faults (sim control), each acting at once, not at the next sample:

  - ``failed`` (``llrf_failed`` / ``slrf_failed``): the unit flags itself: every sample is
    invalid (stamped) with ``status`` :data:`STATUS_BIT_FAULT`;
  - ``silent`` (``llrf_silent``): every sample is invalid (stamped) but the BIT sees nothing
    wrong (``status`` OK): a fault only a range check can find (a dirty window, a
    misaligned receiver);
  - ``bias_m`` (``llrf_bias``): valid samples read ``bias_m`` long (BIT OK): wrong ranges.

Noise generators: one ``numpy.random.Generator`` per unit, passed in (:func:`make_llrfs` and
:func:`make_slrfs` spawn them from a ``SeedSequence``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .frames import Mat3, Quat, Vec3, rotate, unit
from .terrain import Terrain

LLRF_CANT_DEG = 30.0
"""LLRF boresight cant from −Z_B towards +Y_B, deg."""
STATUS_OK = 0
"""Status word: built-in test passed."""
STATUS_BIT_FAULT = 0x01
"""Status word bit: the built-in test found a laser or receiver fault (no ranges)."""


@dataclass(frozen=True)
class RangeReading:
    """One rangefinder output.

    Attributes:
        range_m: Measured range along the boresight, m; None when there is no return (out of
            range, failed, unpowered).
        valid: True when ``range_m`` is a measurement.
        t_ns: Simulation time of the sample, ns; repeated unchanged between samples; None when
            the unit is unpowered (no output at all).
        status: Status word of the sample's built-in test (:data:`STATUS_OK` or a bit mask of
            :data:`STATUS_BIT_FAULT`); meaningless when ``t_ns`` is None.
    """

    range_m: float | None
    valid: bool
    t_ns: int | None
    status: int = STATUS_OK

    def as_dict(self) -> dict:
        """JSON-ready ``{range_m, valid, t_ns, status}``."""
        return {"range_m": self.range_m, "valid": self.valid, "t_ns": self.t_ns,
                "status": self.status}


NO_DATA = RangeReading(None, False, None)
"""The output of an unpowered unit."""


@dataclass(frozen=True)
class RangefinderConfig:
    """One rangefinder's mounting and error model.

    Attributes:
        name: "LLRF1", "SLRF3", ...
        position_B_m: (3,) optical centre, structural frame, m.
        boresight_B: (3,) boresight direction, body axes (normalised on use).
        min_range_m, max_range_m: Returns only between these, m.
        sigma_m: 1σ white range noise, m.
        rate_hz: Sample rate, Hz.
    """

    name: str
    position_B_m: Vec3
    boresight_B: Vec3
    min_range_m: float
    max_range_m: float
    sigma_m: float
    rate_hz: float


def llrf_config(index: int) -> RangefinderConfig:
    """Default LLRF ``index`` (1 or 2), see the module docstring."""
    if index not in (1, 2):
        raise ValueError(f"LLRF index must be 1 or 2, not {index!r}")
    c = math.radians(LLRF_CANT_DEG)
    x = 0.25 if index == 1 else -0.25
    return RangefinderConfig(f"LLRF{index}", (x, 0.70, -0.55), (0.0, math.sin(c), -math.cos(c)),
                             20.0, 16_000.0, 1.0 / 3.0, 1.0)


SLRF_POSITIONS_B_M: tuple[Vec3, Vec3, Vec3, Vec3] = (
    (0.70, 0.70, -0.60), (-0.70, 0.70, -0.60), (-0.70, -0.70, -0.60), (0.70, -0.70, -0.60))
"""SLRF optical centres, structural frame, m (counter-clockwise from +X+Y seen from +Z)."""


def slrf_config(index: int) -> RangefinderConfig:
    """Default SLRF ``index`` (1..4), see the module docstring."""
    if index not in (1, 2, 3, 4):
        raise ValueError(f"SLRF index must be 1..4, not {index!r}")
    return RangefinderConfig(f"SLRF{index}", SLRF_POSITIONS_B_M[index - 1], (0.0, 0.0, -1.0),
                             0.2, 100.0, 0.2 / 3.0, 10.0)


class Rangefinder:
    """A laser rangefinder sampling the truth terrain on its own time grid.

    Args:
        config: Mounting and error model.
        rng: Noise generator (own stream).
        powered: Initial power state.
    """

    def __init__(self, config: RangefinderConfig, rng: np.random.Generator,
                 powered: bool = True) -> None:
        self.config = config
        self.rng = rng
        self.powered = bool(powered)
        self.failed = False
        """Truth failure flag (sim control): no returns, the BIT flags it in ``status``."""
        self.silent = False
        """Truth silent-failure flag (sim control): no returns, BIT status OK."""
        self.bias_m = 0.0
        """Truth range bias of valid samples (sim control), m."""
        self._b_B: Vec3 = unit(config.boresight_B)
        self._period_ns = max(1, int(round(1e9 / config.rate_hz)))
        self._last: RangeReading | None = None
        self._next_ns = 0

    @property
    def name(self) -> str:
        """Unit name, e.g. "LLRF1"."""
        return self.config.name

    def set_power(self, on: bool) -> None:
        """Power the unit on or off; a unit powered on samples at once."""
        on = bool(on)
        if on and not self.powered:
            self._last = None
        self.powered = on

    def ray_M(self, r_BM_I: Sequence[float], q_BI: Quat, pa_from_i: Mat3,
              cm_B_m: Sequence[float] = (0.0, 0.0, 0.0)) -> tuple[Vec3, Vec3]:
        """Boresight ray in frame M: (origin m, unit direction).

        Args:
            r_BM_I: (3,) CoM position wrt the Moon's centre, frame I, m.
            q_BI: Attitude (w-first).
            pa_from_i: Rotation I → M (rows), e.g. ``MoonFrame.pa_from_i(t_ns)``.
            cm_B_m: (3,) current CoM in the structural frame, m (the lever arm to the unit).
        """
        q_BI = (float(q_BI[0]), float(q_BI[1]), float(q_BI[2]), float(q_BI[3]))
        p = self.config.position_B_m
        lever = rotate(q_BI, (p[0] - cm_B_m[0], p[1] - cm_B_m[1], p[2] - cm_B_m[2]))
        o = (float(r_BM_I[0]) + lever[0], float(r_BM_I[1]) + lever[1],
             float(r_BM_I[2]) + lever[2])
        d = rotate(q_BI, self._b_B)
        m0, m1, m2 = pa_from_i
        return ((m0[0] * o[0] + m0[1] * o[1] + m0[2] * o[2],
                 m1[0] * o[0] + m1[1] * o[1] + m1[2] * o[2],
                 m2[0] * o[0] + m2[1] * o[1] + m2[2] * o[2]),
                (m0[0] * d[0] + m0[1] * d[1] + m0[2] * d[2],
                 m1[0] * d[0] + m1[1] * d[1] + m1[2] * d[2],
                 m2[0] * d[0] + m2[1] * d[1] + m2[2] * d[2]))

    def true_range_m(self, r_BM_I: Sequence[float], q_BI: Quat, pa_from_i: Mat3,
                     terrain: Terrain, cm_B_m: Sequence[float] = (0.0, 0.0, 0.0)
                     ) -> float | None:
        """Noise-free range to the terrain, m, or None outside [min, max] range (truth)."""
        cfg = self.config
        # Cheap reject first (no rotation to frame M, no terrain lookup): every point within
        # max range is farther from the Moon's centre than the highest terrain.
        p = cfg.position_B_m
        lv = rotate(q_BI, (p[0] - cm_B_m[0], p[1] - cm_B_m[1], p[2] - cm_B_m[2]))
        ox, oy, oz = r_BM_I[0] + lv[0], r_BM_I[1] + lv[1], r_BM_I[2] + lv[2]
        if (math.sqrt(ox * ox + oy * oy + oz * oz) - cfg.max_range_m
                > terrain.radius_m + terrain.max_height_m):
            return None
        o, d = self.ray_M(r_BM_I, q_BI, pa_from_i, cm_B_m)
        rng = terrain.ray_range_M(o, d, cfg.max_range_m)
        if rng is None or rng < self.config.min_range_m:
            return None
        return rng

    def read(self, t_ns: int, r_BM_I: Sequence[float], q_BI: Quat, pa_from_i: Mat3,
             terrain: Terrain, cm_B_m: Sequence[float] = (0.0, 0.0, 0.0)) -> RangeReading:
        """The output at time ``t_ns``: a new sample on the sensor's grid, else the last one.

        Args:
            t_ns: Simulation time, ns (the pose must be the truth at this time).
            r_BM_I, q_BI, pa_from_i, cm_B_m: As :meth:`ray_M`.
            terrain: Truth terrain.
        """
        if not self.powered:
            self._last = None
            return NO_DATA
        last = self._last
        if last is None or t_ns >= self._next_ns or t_ns < (last.t_ns or 0):
            noise = float(self.rng.standard_normal())
            dark = self.failed or self.silent
            rng = None if dark else self.true_range_m(r_BM_I, q_BI, pa_from_i, terrain, cm_B_m)
            status = STATUS_BIT_FAULT if self.failed else STATUS_OK
            if rng is None:
                last = RangeReading(None, False, t_ns, status)
            else:
                if self.bias_m:                 # only when set: the nominal sum is untouched
                    rng += self.bias_m
                last = RangeReading(max(0.0, rng + self.config.sigma_m * noise), True, t_ns)
            self._last = last
            p = self._period_ns
            self._next_ns = (t_ns // p + 1) * p
        elif self.failed and last.status == STATUS_OK or self.silent and last.valid:
            # a failure acts at once, not at the next sample
            last = self._last = RangeReading(
                None, False, t_ns, STATUS_BIT_FAULT if self.failed else STATUS_OK)
        return last


class Llrf(Rangefinder):
    """Long-range laser rangefinder (16 km, ±1 m, 1 Hz); starts unpowered.

    Args:
        index: 1 or 2 (default mounting :func:`llrf_config`).
        rng: Noise generator.
        config: Overrides the default mounting/error model.
        powered: Initial power state.
    """

    def __init__(self, index: int, rng: np.random.Generator,
                 config: RangefinderConfig | None = None, powered: bool = False) -> None:
        super().__init__(config or llrf_config(index), rng, powered)
        self.index = int(index)


class Slrf(Rangefinder):
    """Short-range laser rangefinder (100 m, ±0.2 m, 10 Hz); starts powered.

    Args:
        index: 1..4 (default mounting :func:`slrf_config`).
        rng: Noise generator.
        config: Overrides the default mounting/error model.
        powered: Initial power state.
    """

    def __init__(self, index: int, rng: np.random.Generator,
                 config: RangefinderConfig | None = None, powered: bool = True) -> None:
        super().__init__(config or slrf_config(index), rng, powered)
        self.index = int(index)


def make_llrfs(seed_seq: np.random.SeedSequence) -> tuple[Llrf, Llrf]:
    """LLRF 1 and 2 with noise streams spawned from ``seed_seq`` (2 children)."""
    a, b = seed_seq.spawn(2)
    return (Llrf(1, np.random.Generator(np.random.PCG64(a))),
            Llrf(2, np.random.Generator(np.random.PCG64(b))))


def make_slrfs(seed_seq: np.random.SeedSequence) -> tuple[Slrf, Slrf, Slrf, Slrf]:
    """SLRF 1..4 with noise streams spawned from ``seed_seq`` (4 children)."""
    s = seed_seq.spawn(4)
    g = [np.random.Generator(np.random.PCG64(x)) for x in s]
    return (Slrf(1, g[0]), Slrf(2, g[1]), Slrf(3, g[2]), Slrf(4, g[3]))


def read_all(units: Sequence[Rangefinder], t_ns: int, r_BM_I: Sequence[float], q_BI: Quat,
             pa_from_i: Mat3, terrain: Terrain, cm_B_m: Sequence[float] = (0.0, 0.0, 0.0)
             ) -> tuple[RangeReading, ...]:
    """:meth:`Rangefinder.read` of every unit, in order (for ``SensorFrame.llrf``/``slrf``)."""
    return tuple(u.read(t_ns, r_BM_I, q_BI, pa_from_i, terrain, cm_B_m) for u in units)
