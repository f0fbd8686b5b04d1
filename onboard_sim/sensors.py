"""Sensor truth models: IMU (gyros and accelerometers), three analog Sun sensors (CASS), star
sensor (SSU).

Every model draws its noise from its own ``numpy.random.Generator`` (seeded by the vehicle from
the scenario seed), in fixed-size batches, once per sample, so a run is reproducible bit for bit
and adding a sensor does not shift another sensor's noise.

Each sensor has failure/blinding flags set by fault injection; the flight software only sees the
outputs (``None`` / invalid readings), never the flags.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .frames import Quat, Vec3, angle_between, cross, inv3, mat_vec, q_from_rotvec, q_mul, unit

_ARCSEC = math.pi / (180.0 * 3600.0)


# --- gyro --------------------------------------------------------------------------------------


@dataclass
class GyroConfig:
    """Gyro (IMU rate channel) error model, navigation-grade space IMU class.

    Attributes:
        bias_sigma_deg_h: 1σ of the constant per-axis bias drawn at start, deg/h.
        arw_deg_sqrt_h: Angle random walk, deg/√h (white rate noise of σ = ARW/√dt per sample).
        range_dps: Measurement range (output saturates), deg/s.
        bias_instability_deg_h: 1σ (steady state) of the slowly varying bias, a first-order
            Gauss-Markov process on top of the constant bias, deg/h.
        bias_corr_time_s: Correlation time of that process, s.
        scale_factor_ppm: 1σ of each axis' fixed scale-factor error, ppm.
        misalignment_urad: 1σ of each of the six fixed axis misalignments, µrad.
    """

    bias_sigma_deg_h: float = 0.1
    arw_deg_sqrt_h: float = 0.01
    range_dps: float = 400.0
    bias_instability_deg_h: float = 0.01
    bias_corr_time_s: float = 600.0
    scale_factor_ppm: float = 50.0
    misalignment_urad: float = 50.0


class Gyro:
    """Three-axis rate gyro aligned with the body axes.

    Args:
        config: Error model.
        rng: Noise generator (own stream).
    """

    def __init__(self, config: GyroConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        b = rng.standard_normal(3) * math.radians(config.bias_sigma_deg_h) / 3600.0
        self.bias_B_rps: Vec3 = (float(b[0]), float(b[1]), float(b[2]))
        self.failed = False
        self._arw_rad_sqrt_s = math.radians(config.arw_deg_sqrt_h) / 60.0
        self._range = math.radians(config.range_dps)

    def measure(self, omega_BI_B: Sequence[float], dt_s: float) -> Vec3 | None:
        """Body rate sample.

        Args:
            omega_BI_B: (3,) true body rate, body axes, rad/s.
            dt_s: Sample interval, s (sets the white-noise σ).

        Returns:
            (3,) measured rate, rad/s, or None when the gyro is failed.
        """
        n = self.rng.standard_normal(3).tolist()
        if self.failed:
            return None
        s = self._arw_rad_sqrt_s / math.sqrt(dt_s)
        lim = self._range
        b = self.bias_B_rps
        return (max(-lim, min(lim, omega_BI_B[0] + b[0] + s * n[0])),
                max(-lim, min(lim, omega_BI_B[1] + b[1] + s * n[1])),
                max(-lim, min(lim, omega_BI_B[2] + b[2] + s * n[2])))


# --- CASS ---------------------------------------------------------------------------------------


@dataclass
class CassConfig:
    """Coarse analog Sun sensor triad around the solar-panel normal.

    Attributes:
        panel_normal_B: (3,) solar-panel normal, body axes (the Sun-pointing axis): +X.
        cant_deg: Cant of each head's boresight from the panel normal, deg. Heads at azimuths
            90°, 210°, 330° about the normal (first one tilted towards +Z).
        fov_half_deg: Half-angle of each head's field of view, deg (cosine response inside).
        noise_sigma: 1σ current noise, fraction of the normal-incidence current.
        scale_sigma: 1σ of each head's fixed scale-factor error (fraction), drawn at start.
        threshold: Minimum current (fraction) counted as "the head sees the Sun".
    """

    panel_normal_B: Vec3 = (1.0, 0.0, 0.0)
    cant_deg: float = 30.0
    fov_half_deg: float = 85.0
    noise_sigma: float = 0.003
    scale_sigma: float = 0.01
    threshold: float = 0.10


@dataclass(frozen=True)
class CassReading:
    """One CASS sample (what the CASS electronics deliver).

    Attributes:
        currents: (3,) head currents, fraction of the normal-incidence current.
        sun_B: (3,) unit Sun vector in body axes solved from all three heads, or None
            ("no Sun") when any head is below threshold (eclipse, blinded, Sun outside the
            common field of view, failed head).
    """

    currents: tuple[float, float, float]
    sun_B: Vec3 | None

    @property
    def valid(self) -> bool:
        """True when a Sun vector is available."""
        return self.sun_B is not None


class CassTriad:
    """Three cosine-response Sun sensor heads and their processing into a Sun vector.

    With heads canted 30° from the panel normal and 85° fields of view, all three see the Sun
    within at least 54° of the normal (the Sun vector cone), and at least one head sees it
    within at least 95° (used by Safe mode to steer before the vector is available).

    Args:
        config: Geometry and error model.
        rng: Noise generator (own stream).
    """

    def __init__(self, config: CassConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        n = unit(config.panel_normal_B)
        # Two axes perpendicular to the normal: e1 towards +Z when possible.
        ref = (0.0, 0.0, 1.0) if abs(n[2]) < 0.9 else (1.0, 0.0, 0.0)
        e2 = unit(cross(ref, n))
        e1 = cross(n, e2)
        c, s = math.cos(math.radians(config.cant_deg)), math.sin(math.radians(config.cant_deg))
        heads = []
        for az_deg in (90.0, 210.0, 330.0):
            # Azimuth measured from e2 towards e1, so the first head tilts towards e1 (+Z).
            az = math.radians(az_deg)
            ca, sa = math.cos(az), math.sin(az)
            heads.append(unit(tuple(c * n[i] + s * (ca * e2[i] + sa * e1[i]) for i in range(3))))
        self.boresights_B: tuple[Vec3, Vec3, Vec3] = (heads[0], heads[1], heads[2])
        self._n_inv = inv3(self.boresights_B)
        self._cos_fov = math.cos(math.radians(config.fov_half_deg))
        g = 1.0 + config.scale_sigma * rng.standard_normal(3)
        self.scale: tuple[float, float, float] = (float(g[0]), float(g[1]), float(g[2]))
        self.blinded = False
        self.head_failed = [False, False, False]

    def solve(self, currents: Sequence[float]) -> Vec3 | None:
        """Sun vector from three head currents (all above threshold), else None."""
        th = self.config.threshold
        if currents[0] < th or currents[1] < th or currents[2] < th:
            return None
        return unit(mat_vec(self._n_inv, currents))

    def measure(self, sun_B: Sequence[float], illuminated: bool) -> CassReading:
        """One sample.

        Args:
            sun_B: (3,) true unit Sun direction, body axes.
            illuminated: False in the Moon's shadow.

        Returns:
            The reading (currents and processed Sun vector).
        """
        noise = self.rng.standard_normal(3).tolist()
        cur = [0.0, 0.0, 0.0]
        sig = self.config.noise_sigma
        for k in range(3):
            b = self.boresights_B[k]
            cos_t = b[0] * sun_B[0] + b[1] * sun_B[1] + b[2] * sun_B[2]
            lit = illuminated and not self.blinded and not self.head_failed[k]
            signal = self.scale[k] * cos_t if (lit and cos_t > self._cos_fov) else 0.0
            cur[k] = max(0.0, signal + sig * noise[k]) if lit else 0.0
        currents = (cur[0], cur[1], cur[2])
        return CassReading(currents, self.solve(currents))


# --- star sensor -----------------------------------------------------------------------------


@dataclass
class StarSensorConfig:
    """Star sensor (SSU) model.

    Attributes:
        boresight_B: (3,) boresight, body axes: -X, i.e. anti-Sun in Sun pointing, and about 90°
            from nadir in the lunar-orbit scenario (Sun on the orbit normal).
        sigma_cross_arcsec: 1σ attitude noise about the two axes across the boresight, arcsec.
        sigma_roll_arcsec: 1σ attitude noise about the boresight, arcsec.
        sun_exclusion_deg: No output when the Sun is closer than this to the boresight, deg.
        moon_limb_margin_deg: No output when the lunar limb is closer than this, deg.
        max_rate_dps: No output (tracking lost) above this body rate, deg/s.
        rate_hz: Output rate, Hz (the vehicle samples it on this grid and holds the reading).
    """

    boresight_B: Vec3 = (-1.0, 0.0, 0.0)
    sigma_cross_arcsec: float = 10.0
    sigma_roll_arcsec: float = 60.0
    sun_exclusion_deg: float = 30.0
    moon_limb_margin_deg: float = 5.0
    max_rate_dps: float = 2.0
    rate_hz: float = 10.0


@dataclass(frozen=True)
class StarReading:
    """One SSU sample.

    Attributes:
        q_BI: Measured attitude (w-first), or None when the sensor gives no solution.
        status: "OK", "FAILED", "BLIND", "SUN", "MOON" or "RATE" (why there is no solution).
        t_ns: Simulation time of the measurement, ns, or None (not stamped). A reading repeated
            between two SSU samples keeps its stamp, so a consumer uses it once.
    """

    q_BI: Quat | None
    status: str = "OK"
    t_ns: int | None = None

    @property
    def valid(self) -> bool:
        """True when an attitude is available."""
        return self.q_BI is not None


@dataclass
class StarSensor:
    """Star sensor giving the body attitude with noise, or nothing.

    Args:
        config: Geometry and error model.
        rng: Noise generator (own stream).
    """

    config: StarSensorConfig
    rng: np.random.Generator
    blinded: bool = False
    failed: bool = False
    _frame: tuple[Vec3, Vec3, Vec3] = field(init=False)

    def __post_init__(self) -> None:
        b = unit(self.config.boresight_B)
        ref = (0.0, 0.0, 1.0) if abs(b[2]) < 0.9 else (1.0, 0.0, 0.0)
        e1 = unit(cross(ref, b))
        self._frame = (b, e1, cross(b, e1))
        self._sig = (self.config.sigma_roll_arcsec * _ARCSEC,
                     self.config.sigma_cross_arcsec * _ARCSEC,
                     self.config.sigma_cross_arcsec * _ARCSEC)

    def measure(self, q_BI: Quat, sun_B: Sequence[float], nadir_B: Sequence[float],
                moon_radius_rad: float, omega_BI_B: Sequence[float]) -> StarReading:
        """One sample.

        Args:
            q_BI: True attitude.
            sun_B: (3,) unit Sun direction, body axes.
            nadir_B: (3,) unit direction to the Moon's centre, body axes.
            moon_radius_rad: Apparent lunar radius, rad.
            omega_BI_B: (3,) true body rate, rad/s.
        """
        n = self.rng.standard_normal(3).tolist()
        cfg = self.config
        b = self._frame[0]
        if self.failed:
            return StarReading(None, "FAILED")
        if self.blinded:
            return StarReading(None, "BLIND")
        if angle_between(b, sun_B) < math.radians(cfg.sun_exclusion_deg):
            return StarReading(None, "SUN")
        if angle_between(b, nadir_B) < moon_radius_rad + math.radians(cfg.moon_limb_margin_deg):
            return StarReading(None, "MOON")
        w = omega_BI_B
        if math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]) > math.radians(cfg.max_rate_dps):
            return StarReading(None, "RATE")
        f0, f1, f2 = self._frame
        s0, s1, s2 = self._sig[0] * n[0], self._sig[1] * n[1], self._sig[2] * n[2]
        err = (s0 * f0[0] + s1 * f1[0] + s2 * f2[0], s0 * f0[1] + s1 * f1[1] + s2 * f2[1],
               s0 * f0[2] + s1 * f1[2] + s2 * f2[2])
        return StarReading(q_mul(q_BI, q_from_rotvec(err)), "OK")


# --- IMU -------------------------------------------------------------------------------------


@dataclass
class AccelConfig:
    """Accelerometer (IMU velocity channel) error model.

    Attributes:
        bias_sigma_ug: 1σ of the constant per-axis bias drawn at start, µg.
        vrw_ug_sqrt_hz: Velocity random walk, µg/√Hz (white specific-force noise; the Δv noise
            over an interval dt has σ = VRW·√dt).
        bias_instability_ug: 1σ (steady state) of the Gauss-Markov bias, µg.
        bias_corr_time_s: Its correlation time, s.
        scale_factor_ppm: 1σ of each axis' fixed scale-factor error, ppm.
        misalignment_urad: 1σ of each of the six fixed misalignments, µrad.
        range_mps2: Measurement range per axis, m/s² (saturates, flagged).
    """

    bias_sigma_ug: float = 50.0
    vrw_ug_sqrt_hz: float = 20.0
    bias_instability_ug: float = 5.0
    bias_corr_time_s: float = 600.0
    scale_factor_ppm: float = 100.0
    misalignment_urad: float = 50.0
    range_mps2: float = 100.0


G_MPS2 = 9.80665
"""1 g for µg conversions, m/s²."""


@dataclass(frozen=True)
class ImuSample:
    """Integrated IMU output over one FSW cycle (what a strapdown IMU delivers).

    Attributes:
        dtheta_B_rad: (3,) measured attitude increment over the cycle, body axes, rad (the
            rotation vector of the true attitude change, coning included, plus errors).
        dv_B_mps: (3,) measured non-gravitational Δv over the cycle, body axes, m/s.
        dt_s: Integration interval (the FSW period), s.
        saturated: A gyro or accelerometer axis exceeded its range during the cycle.
    """

    dtheta_B_rad: Vec3
    dv_B_mps: Vec3
    dt_s: float
    saturated: bool = False


def _small_rotation_errors(rng: np.random.Generator, sf_ppm: float, mis_urad: float
                           ) -> tuple[Vec3, Vec3, Vec3]:
    """I + scale factors on the diagonal + misalignments off it (rows), drawn once."""
    d = rng.standard_normal(9)
    sf = d[:3] * sf_ppm * 1e-6
    mis = d[3:] * mis_urad * 1e-6
    return ((1.0 + float(sf[0]), float(mis[0]), float(mis[1])),
            (float(mis[2]), 1.0 + float(sf[1]), float(mis[3])),
            (float(mis[4]), float(mis[5]), 1.0 + float(sf[2])))


class Imu:
    """Three gyros and three accelerometers on orthogonal, slightly misaligned axes.

    Measurement over an interval dt (per axis, after the fixed error matrix ``E = I + SF + M``):
        Δθ_m = E Δθ + (b_g + β_g) dt + n_θ,   n_θ ~ N(0, (ARW)² dt)
        Δv_m = E Δv + (b_a + β_a) dt + n_v,   n_v ~ N(0, (VRW)² dt)
    with b the constant biases and β first-order Gauss-Markov biases (σ, τ of the config), held
    over the interval and then propagated exactly. Δθ is the true attitude increment; Δv the
    true non-gravitational Δv at the IMU (the vehicle adds the lever-arm terms).

    The noise comes from one generator in fixed blocks (12 normals per sample), so a run is
    reproducible bit for bit whatever the sensor state.

    Args:
        gyro: Gyro error model. accel: Accelerometer error model.
        rng: Noise generator (own stream).
    """

    def __init__(self, gyro: GyroConfig, accel: AccelConfig, rng: np.random.Generator) -> None:
        self.gyro_config = gyro
        self.accel_config = accel
        self.rng = rng
        deg_h = math.radians(1.0) / 3600.0
        ug = 1e-6 * G_MPS2
        self.gyro_bias_B_rps: Vec3
        self.accel_bias_B_mps2: Vec3
        self.draw_constant_biases(rng)
        self.gyro_error = _small_rotation_errors(rng, gyro.scale_factor_ppm,
                                                 gyro.misalignment_urad)
        self.accel_error = _small_rotation_errors(rng, accel.scale_factor_ppm,
                                                  accel.misalignment_urad)
        gm = rng.standard_normal(6)
        self._sig_bg = gyro.bias_instability_deg_h * deg_h
        self._sig_ba = accel.bias_instability_ug * ug
        self.gyro_gm_B_rps = [float(x) * self._sig_bg for x in gm[:3]]
        self.accel_gm_B_mps2 = [float(x) * self._sig_ba for x in gm[3:]]
        self._arw = math.radians(gyro.arw_deg_sqrt_h) / 60.0      # rad/√s
        self._vrw = accel.vrw_ug_sqrt_hz * ug                      # (m/s²)/√Hz = m/s/√s
        self._g_range = math.radians(gyro.range_dps)
        self._a_range = accel.range_mps2
        self.failed = False
        """IMU failed (sim control): no output."""

    def draw_constant_biases(self, rng: np.random.Generator) -> None:
        """Draw the constant per-axis gyro and accelerometer biases (6 normals from ``rng``)
        with the configured 1σ; rad/s and m/s², body axes."""
        deg_h = math.radians(1.0) / 3600.0
        ug = 1e-6 * G_MPS2
        b = rng.standard_normal(6)
        self.gyro_bias_B_rps = tuple(float(x) * self.gyro_config.bias_sigma_deg_h * deg_h
                                     for x in b[:3])  # type: ignore[assignment]
        self.accel_bias_B_mps2 = tuple(float(x) * self.accel_config.bias_sigma_ug * ug
                                       for x in b[3:])  # type: ignore[assignment]

    @property
    def bias_B_rps(self) -> Vec3:
        """Current total gyro bias (constant + Gauss-Markov), rad/s (truth, for tests/plots)."""
        b, g = self.gyro_bias_B_rps, self.gyro_gm_B_rps
        return (b[0] + g[0], b[1] + g[1], b[2] + g[2])

    def measure(self, dtheta_B: Sequence[float], dv_B: Sequence[float], dt_s: float,
                peak_rate_rps: float = 0.0, peak_accel_mps2: float = 0.0) -> ImuSample | None:
        """One integrated sample.

        Args:
            dtheta_B: (3,) true attitude increment over the interval, rad.
            dv_B: (3,) true non-gravitational Δv at the IMU over the interval, m/s.
            dt_s: Interval, s.
            peak_rate_rps: Largest true body-rate component during the interval (saturation).
            peak_accel_mps2: Largest true specific-force component during the interval.

        Returns:
            The sample, or None when the IMU is failed (the noise is drawn anyway).
        """
        n = self.rng.standard_normal(12).tolist()
        # Propagate the Gauss-Markov biases first (they drift whether or not the IMU is failed).
        cg = self.gyro_config
        ca = self.accel_config
        phi_g = math.exp(-dt_s / cg.bias_corr_time_s)
        phi_a = math.exp(-dt_s / ca.bias_corr_time_s)
        qg = self._sig_bg * math.sqrt(1.0 - phi_g * phi_g)
        qa = self._sig_ba * math.sqrt(1.0 - phi_a * phi_a)
        bg = self.gyro_gm_B_rps
        ba = self.accel_gm_B_mps2
        bg_used = (bg[0], bg[1], bg[2])
        ba_used = (ba[0], ba[1], ba[2])
        for i in range(3):
            bg[i] = phi_g * bg[i] + qg * n[6 + i]
            ba[i] = phi_a * ba[i] + qa * n[9 + i]
        if self.failed:
            return None
        sq = math.sqrt(dt_s)
        eg, ea = self.gyro_error, self.accel_error
        b0, a0 = self.gyro_bias_B_rps, self.accel_bias_B_mps2
        dth = []
        dvm = []
        for i in range(3):
            rg, ra = eg[i], ea[i]
            dth.append(rg[0] * dtheta_B[0] + rg[1] * dtheta_B[1] + rg[2] * dtheta_B[2]
                       + (b0[i] + bg_used[i]) * dt_s + self._arw * sq * n[i])
            dvm.append(ra[0] * dv_B[0] + ra[1] * dv_B[1] + ra[2] * dv_B[2]
                       + (a0[i] + ba_used[i]) * dt_s + self._vrw * sq * n[3 + i])
        sat = False
        if peak_rate_rps > self._g_range:
            sat = True
            lim = self._g_range * dt_s
            dth = [max(-lim, min(lim, x)) for x in dth]
        if peak_accel_mps2 > self._a_range:
            sat = True
            lim = self._a_range * dt_s
            dvm = [max(-lim, min(lim, x)) for x in dvm]
        return ImuSample((dth[0], dth[1], dth[2]), (dvm[0], dvm[1], dvm[2]), dt_s, sat)
