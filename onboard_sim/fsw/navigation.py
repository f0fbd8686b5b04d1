"""Descent navigation: IMU inertial navigation in the Moon-centred inertial frame, the onboard
Moon model (rotation, gravity, landing site), and LLRF altitude aiding.

Paper ("Descent GNC"): orbit determination on the ground gives position and velocity at an epoch
10 minutes before perilune; from that epoch the vehicle propagates them in the Moon-centred
inertial frame with the IMU and an onboard gravity model. During Braking and Approach the LLRF
range, with an onboard terrain model, aids the altitude.

Frames: I is the Moon-centred inertial frame of :mod:`onboard_sim.environment`; M is the
Moon-fixed principal-axis frame of the gravity field (the frame of landing-site latitude and
longitude); ENU is East-North-Up at a Moon-fixed point.

* :class:`MoonModel` is the onboard Moon: the rotation I → M as a uniform spin about the PA pole
  (the IAU model evaluated once, then ``W`` advanced at 13.17635815°/day: over an hour the
  neglected periodic terms move a surface point by < 1 m), GM and J2 (C̄20) of GRGM1200A.
* :class:`InertialNavigator` integrates ``r̈ = g(r) + a_sensed`` by RK4 over each FSW cycle with
  the IMU's Δv (rotated to I with the attitude estimate at mid-cycle, accelerometer bias removed)
  held as a constant acceleration over the cycle.
* :class:`AccelBiasCalibrator` estimates the accelerometer bias from the coasting cycles between
  the OD epoch and ignition (a 50 µg bias integrated over a 1000 s descent would otherwise put
  0.5 m/s and 250 m into the state).
* :class:`AltitudeAiding` is a two-state (altitude, vertical speed) error Kalman filter. Each LLRF
  sample gives the ground point ``p = r + ρ d`` (nav position, measured range ρ, boresight d in
  I from the attitude estimate); ``|p| − R − h_terrain(p)`` is the navigation's altitude error
  (zero if nav and terrain model were right, ``+e`` if nav is ``e`` too high: the ground point
  moves with the nav position, the terrain under it does not, to first order in the slope).
  That needs only terrain heights, no ray cast. A gate rejects single outliers; a run of
  rejections re-opens the gate so a real nav error is not locked out (the HAKUTO-R lesson:
  rejection logic must not turn a true terrain step into a permanent altitude error).

All vectors are 3-tuples of floats (SI units); no numpy in the cycle (speed, see
gnc_reference.md §4.6).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from ..environment import R_MOON_M, moon_me_from_i, moon_pa_from_i
from ..frames import Vec3, cross, norm, unit

# GRGM1200A (Lemoine et al. 2014): the truth field's own GM, reference radius and C̄20.
GM_GRGM_M3_S2 = 4902.8001224453e9
"""GM of GRGM1200A, m³/s² (the truth's central term)."""
R_REF_GRGM_M = 1738.0e3
"""Reference radius of GRGM1200A, m."""
C20_NORM = -9.0884339e-5
"""Fully normalised C̄20 of GRGM1200A (J2 = −√5 C̄20 = 2.03224e-4)."""
J2_MOON = -math.sqrt(5.0) * C20_NORM
"""Unnormalised J2 of the Moon (GRGM1200A)."""
W_RATE_RAD_S = math.radians(13.17635815) / 86400.0
"""Rate of the IAU prime-meridian angle W, rad/s (sidereal rotation)."""


def _mat_t_vec(m: Sequence[Sequence[float]], v: Sequence[float]) -> Vec3:
    """mᵀ v for a 3 × 3 row matrix."""
    return (m[0][0] * v[0] + m[1][0] * v[1] + m[2][0] * v[2],
            m[0][1] * v[0] + m[1][1] * v[1] + m[2][1] * v[2],
            m[0][2] * v[0] + m[1][2] * v[1] + m[2][2] * v[2])


def _mat_vec(m: Sequence[Sequence[float]], v: Sequence[float]) -> Vec3:
    return (m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
            m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
            m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2])


def site_vector_M(lat_deg: float, lon_deg: float, elevation_m: float) -> Vec3:
    """Moon-fixed position of a point at latitude, east longitude and elevation above the
    1737.4 km sphere, frame M, m."""
    la, lo = math.radians(lat_deg), math.radians(lon_deg)
    r = R_MOON_M + elevation_m
    return (r * math.cos(la) * math.cos(lo), r * math.cos(la) * math.sin(lo), r * math.sin(la))


def lat_lon_deg(r_M: Sequence[float]) -> tuple[float, float]:
    """Latitude and east longitude (−180..180) of a Moon-fixed point, deg."""
    x, y, z = r_M
    return (math.degrees(math.atan2(z, math.hypot(x, y))), math.degrees(math.atan2(y, x)))


def enu_basis_M(r_M: Sequence[float]) -> tuple[Vec3, Vec3, Vec3]:
    """East, North, Up unit vectors at a Moon-fixed point, frame M (rows of the M → ENU
    rotation). At a pole East is taken along M's +Y."""
    u = unit(r_M)
    e = cross((0.0, 0.0, 1.0), u)
    en = norm(e)
    e = (e[0] / en, e[1] / en, e[2] / en) if en > 1e-12 else (0.0, 1.0, 0.0)
    n = cross(u, e)
    return e, n, u


class MoonModel:
    """The onboard Moon: orientation, gravity and Moon-fixed conversions.

    Gravity: ``degree`` 0 is a point mass, 2 the point mass plus J2 about the PA pole (closed
    form), 3..20 GRGM1200A to that degree and order, its non-central part evaluated once per
    ``hold_s`` at the navigated position and held (the central term exact at every RK4 stage).

    Orientation: the IAU model (:func:`onboard_sim.environment.moon_pa_from_i`) evaluated at an
    anchor time, then a uniform spin about the ME pole at the rate of ``W``; the anchor moves
    every ``reanchor_s`` (the IAU periodic terms otherwise move a surface point ~1 m in 10 min).

    Args:
        epoch_ns: Unix-epoch ns of simulation time 0.
        t_ref_s: First anchor time, s since scenario start.
        degree: Gravity model (see above).
        hold_s: Hold interval of the harmonic part, s.
        reanchor_s: Orientation re-anchoring interval, s.
    """

    def __init__(self, epoch_ns: int, t_ref_s: float, degree: int = 2, hold_s: float = 1.0,
                 reanchor_s: float = 60.0) -> None:
        self.epoch_ns = int(epoch_ns)
        self.reanchor_s = float(reanchor_s)
        self._grid0_s = float(t_ref_s)
        self._anchor(float(t_ref_s))
        self.mu = GM_GRGM_M3_S2
        self.degree = int(degree)
        if self.degree not in (0, 2) and not 3 <= self.degree <= 20:
            raise ValueError(f"onboard gravity degree must be 0, 2 or 3..20, got {degree}")
        self.j2 = J2_MOON if self.degree == 2 else 0.0
        self._k_j2 = 1.5 * self.j2 * self.mu * R_REF_GRGM_M ** 2
        self._sh = None
        if self.degree >= 3:
            from ..gravity import SphericalHarmonicField, load_grgm1200a

            self._sh = SphericalHarmonicField(load_grgm1200a(self.degree))
            self.mu = self._sh.field.mu_m3_s2
        self.hold_s = float(hold_s)
        self._held: Vec3 = (0.0, 0.0, 0.0)
        self._held_until = -math.inf

    def _anchor(self, t_s: float) -> None:
        t_ns = self.epoch_ns + int(round(t_s * 1e9))
        self.t_ref_s = t_s
        self.m0 = moon_pa_from_i(t_ns)
        """Rotation I → M (rows) at the anchor time."""
        me0 = moon_me_from_i(t_ns)
        self._me0 = me0
        # Constant ME → PA rotation P = A0 · ME0ᵀ; A(t) = P · Rz(Δ) · ME0 (spin about the ME pole).
        self._p = tuple(tuple(sum(self.m0[i][k] * me0[j][k] for k in range(3)) for j in range(3))
                        for i in range(3))
        self.pole_I: Vec3 = (self.m0[2][0], self.m0[2][1], self.m0[2][2])
        """PA +Z (the J2 axis) in frame I."""
        spin = (me0[2][0], me0[2][1], me0[2][2])
        self.omega_I: Vec3 = (W_RATE_RAD_S * spin[0], W_RATE_RAD_S * spin[1],
                              W_RATE_RAD_S * spin[2])
        """Moon angular velocity in frame I, rad/s."""
        self._cache_t = t_s
        self._cache_m = self.m0

    def m_from_i(self, t_s: float) -> tuple[Vec3, Vec3, Vec3]:
        """Rotation matrix (rows) ``v_M = A v_I`` at ``t_s`` (s since scenario start)."""
        if t_s == self._cache_t:
            return self._cache_m
        if abs(t_s - self.t_ref_s) > self.reanchor_s:
            # Anchors on a fixed grid from the first one, so the orientation does not depend on
            # who asked first (telemetry or the navigation): runs repeat bit for bit.
            n = round((t_s - self._grid0_s) / self.reanchor_s)
            self._anchor(self._grid0_s + n * self.reanchor_s)
        a = W_RATE_RAD_S * (t_s - self.t_ref_s)
        c, s = math.cos(a), math.sin(a)
        r0, r1, r2 = self._me0
        rot = ((c * r0[0] + s * r1[0], c * r0[1] + s * r1[1], c * r0[2] + s * r1[2]),
               (-s * r0[0] + c * r1[0], -s * r0[1] + c * r1[1], -s * r0[2] + c * r1[2]),
               r2)
        p = self._p
        m = tuple(tuple(p[i][0] * rot[0][j] + p[i][1] * rot[1][j] + p[i][2] * rot[2][j]
                        for j in range(3)) for i in range(3))
        self._cache_t, self._cache_m = t_s, m
        return m  # type: ignore[return-value]

    def to_M(self, v_I: Sequence[float], t_s: float) -> Vec3:
        """Frame I vector → frame M."""
        return _mat_vec(self.m_from_i(t_s), v_I)

    def to_I(self, v_M: Sequence[float], t_s: float) -> Vec3:
        """Frame M vector → frame I."""
        return _mat_t_vec(self.m_from_i(t_s), v_M)

    def velocity_rel_I(self, r_I: Sequence[float], v_I: Sequence[float]) -> Vec3:
        """Velocity relative to the rotating Moon, ``v − ω × r``, frame I axes, m/s."""
        w = self.omega_I
        return (v_I[0] - (w[1] * r_I[2] - w[2] * r_I[1]),
                v_I[1] - (w[2] * r_I[0] - w[0] * r_I[2]),
                v_I[2] - (w[0] * r_I[1] - w[1] * r_I[0]))

    def acceleration(self, x: float, y: float, z: float, t_s: float = 0.0) -> Vec3:
        """Onboard gravity at (x, y, z) of frame I, m/s², frame I (a
        :class:`onboard_sim.dynamics.GravityModel`)."""
        r2 = x * x + y * y + z * z
        r = math.sqrt(r2)
        ir3 = 1.0 / (r2 * r)
        mu = self.mu
        ax, ay, az = -mu * x * ir3, -mu * y * ir3, -mu * z * ir3
        if self._k_j2:
            p = self.pole_I
            zp = (x * p[0] + y * p[1] + z * p[2]) / r       # sine of the latitude
            k = self._k_j2 * ir3 / r2
            f = k * (5.0 * zp * zp - 1.0)
            g = -2.0 * k * zp * r
            ax += f * x + g * p[0]
            ay += f * y + g * p[1]
            az += f * z + g * p[2]
        elif self._sh is not None:
            if t_s >= self._held_until or t_s < self._held_until - self.hold_s:
                m = self.m_from_i(t_s)
                pm = _mat_vec(m, (x, y, z))
                self._held = _mat_t_vec(m, self._sh.acceleration_bf(pm[0], pm[1], pm[2], False))
                self._held_until = t_s + self.hold_s
            h = self._held
            ax += h[0]; ay += h[1]; az += h[2]  # noqa: E702
        return (ax, ay, az)


def _rk4(r: Vec3, v: Vec3, dt: float, t: float, grav: Callable[..., Vec3], a_ext: Vec3
         ) -> tuple[Vec3, Vec3]:
    ex, ey, ez = a_ext
    h2 = 0.5 * dt
    x, y, z = r
    u, w, s = v
    a1 = grav(x, y, z, t)
    x2, y2, z2 = x + h2 * u, y + h2 * w, z + h2 * s
    u2, w2, s2 = u + h2 * (a1[0] + ex), w + h2 * (a1[1] + ey), s + h2 * (a1[2] + ez)
    a2 = grav(x2, y2, z2, t + h2)
    x3, y3, z3 = x + h2 * u2, y + h2 * w2, z + h2 * s2
    u3, w3, s3 = u + h2 * (a2[0] + ex), w + h2 * (a2[1] + ey), s + h2 * (a2[2] + ez)
    a3 = grav(x3, y3, z3, t + h2)
    x4, y4, z4 = x + dt * u3, y + dt * w3, z + dt * s3
    u4, w4, s4 = u + dt * (a3[0] + ex), w + dt * (a3[1] + ey), s + dt * (a3[2] + ez)
    a4 = grav(x4, y4, z4, t + dt)
    h6 = dt / 6.0
    return ((x + h6 * (u + 2.0 * (u2 + u3) + u4), y + h6 * (w + 2.0 * (w2 + w3) + w4),
             z + h6 * (s + 2.0 * (s2 + s3) + s4)),
            (u + h6 * (a1[0] + 2.0 * (a2[0] + a3[0]) + a4[0] + 6.0 * ex),
             w + h6 * (a1[1] + 2.0 * (a2[1] + a3[1]) + a4[1] + 6.0 * ey),
             s + h6 * (a1[2] + 2.0 * (a2[2] + a3[2]) + a4[2] + 6.0 * ez)))


class InertialNavigator:
    """Position and velocity of the vehicle in frame I, propagated with the IMU.

    Args:
        moon: Onboard Moon model (gravity).
        r_I_m: (3,) position at ``t_s``, frame I, m.
        v_I_mps: (3,) velocity at ``t_s``, frame I, m/s.
        t_s: Time of the state, s since scenario start.
    """

    def __init__(self, moon: MoonModel, r_I_m: Sequence[float], v_I_mps: Sequence[float],
                 t_s: float) -> None:
        self.moon = moon
        self.r: Vec3 = (float(r_I_m[0]), float(r_I_m[1]), float(r_I_m[2]))
        self.v: Vec3 = (float(v_I_mps[0]), float(v_I_mps[1]), float(v_I_mps[2]))
        self.t_s = float(t_s)
        self.sensed_accel_I: Vec3 = (0.0, 0.0, 0.0)
        """Mean non-gravitational acceleration of the latest cycle, frame I, m/s²."""

    def coast_to(self, t_s: float, max_step_s: float = 10.0) -> None:
        """Propagate on gravity alone to ``t_s`` (the OD epoch may lie in the past)."""
        while self.t_s < t_s - 1e-12:
            dt = min(max_step_s, t_s - self.t_s)
            self.r, self.v = _rk4(self.r, self.v, dt, self.t_s, self.moon.acceleration,
                                  (0.0, 0.0, 0.0))
            self.t_s += dt

    def propagate(self, dt_s: float, dv_I: Sequence[float]) -> None:
        """Advance one cycle with the IMU Δv of that cycle (frame I, m/s) spread evenly over
        it."""
        k = 1.0 / dt_s
        a = (dv_I[0] * k, dv_I[1] * k, dv_I[2] * k)
        self.sensed_accel_I = a
        self.r, self.v = _rk4(self.r, self.v, dt_s, self.t_s, self.moon.acceleration, a)
        self.t_s += dt_s

    @property
    def radius_m(self) -> float:
        """Distance from the Moon's centre, m."""
        r = self.r
        return math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])

    @property
    def altitude_m(self) -> float:
        """Altitude above the 1737.4 km sphere, m."""
        return self.radius_m - R_MOON_M

    @property
    def anomaly_rate_rps(self) -> float:
        """Angular rate of the position vector ``|r × v| / |r|²``, rad/s."""
        r, v = self.r, self.v
        h = cross(r, v)
        return norm(h) / (r[0] * r[0] + r[1] * r[1] + r[2] * r[2])

    def correct_radial(self, d_alt_m: float, d_vr_mps: float) -> None:
        """Add ``d_alt_m`` to the altitude and ``d_vr_mps`` to the radial velocity."""
        u = unit(self.r)
        self.r = (self.r[0] + d_alt_m * u[0], self.r[1] + d_alt_m * u[1],
                  self.r[2] + d_alt_m * u[2])
        self.v = (self.v[0] + d_vr_mps * u[0], self.v[1] + d_vr_mps * u[1],
                  self.v[2] + d_vr_mps * u[2])


class AccelBiasCalibrator:
    """Accelerometer bias (body axes) from the IMU output of coasting cycles.

    Only cycles with no thruster or engine command in that cycle and the one before count (an RCT
    pulse's Δv would bias the mean). The estimate is the running mean over the first
    ``window_s`` of quiet time, then an exponential average with that time constant (it follows
    the slowly varying part of the bias); frozen at ignition.

    Args:
        min_cycles: Quiet cycles needed before the estimate is used.
        window_s: Averaging time constant, s.
    """

    def __init__(self, min_cycles: int = 50, window_s: float = 300.0) -> None:
        self.min_cycles = int(min_cycles)
        self.window_s = float(window_s)
        self._mean = [0.0, 0.0, 0.0]
        self._t = 0.0
        self.n = 0
        self.frozen = False

    def add(self, dv_B: Sequence[float], dt_s: float) -> None:
        """Account one quiet cycle's Δv (body axes, m/s) over ``dt_s``."""
        if self.frozen or dt_s <= 0.0:
            return
        self._t += dt_s
        self.n += 1
        k = dt_s / min(self._t, self.window_s)
        m = self._mean
        for i in range(3):
            m[i] += k * (dv_B[i] / dt_s - m[i])

    @property
    def bias_B_mps2(self) -> Vec3:
        """Estimated bias, body axes, m/s² (zero until ``min_cycles`` quiet cycles)."""
        if self.n < self.min_cycles:
            return (0.0, 0.0, 0.0)
        return (self._mean[0], self._mean[1], self._mean[2])


@dataclass
class AidingConfig:
    """LLRF altitude aiding.

    Attributes:
        sigma_alt0_m: Initial 1σ altitude error (OD radial 7.5 m plus the coast), m.
        sigma_vr0_mps: Initial 1σ vertical-speed error (OD radial velocity 0.15 m/s), m/s.
        accel_psd: Vertical acceleration error spectral density (accelerometer bias and noise,
            gravity model, thrust misalignment), (m/s²)²/Hz.
        sigma_range_m: LLRF range noise (paper: ±1 m), m.
        sigma_terrain_m: Onboard terrain-model height error (coarse copy), m.
        gate_sigma: Innovations beyond this many σ are rejected ...
        gate_reopen: ... unless this many in a row were rejected: then the covariance is
            re-initialised to the innovation and the sample used (a persistent offset is a real
            navigation error, not an outlier).
    """

    sigma_alt0_m: float = 30.0
    sigma_vr0_mps: float = 0.5
    accel_psd: float = 1e-6
    sigma_range_m: float = 1.0
    sigma_terrain_m: float = 5.0
    gate_sigma: float = 5.0
    gate_reopen: int = 5


class AltitudeAiding:
    """Error-state Kalman filter on (altitude, vertical speed) fed by LLRF-derived altitude
    errors; corrections go straight into the navigator (the error state is reset each time).

    Args:
        config: Tunables.
    """

    def __init__(self, config: AidingConfig | None = None) -> None:
        self.config = config or AidingConfig()
        c = self.config
        self.p = [[c.sigma_alt0_m ** 2, 0.0], [0.0, c.sigma_vr0_mps ** 2]]
        self.rejected_run = 0
        self.updates = 0
        self.last_innovation_m = math.nan
        self.last_accepted = False

    def propagate(self, dt_s: float) -> None:
        """Covariance over one cycle (constant-velocity error model)."""
        p = self.p
        q = self.config.accel_psd
        p00 = p[0][0] + dt_s * (p[0][1] + p[1][0]) + dt_s * dt_s * p[1][1] + q * dt_s ** 3 / 3.0
        p01 = p[0][1] + dt_s * p[1][1] + q * dt_s * dt_s / 2.0
        p11 = p[1][1] + q * dt_s
        self.p = [[p00, p01], [p01, p11]]

    def update(self, alt_error_m: float, cos_off_nadir: float) -> tuple[float, float] | None:
        """One LLRF sample.

        Args:
            alt_error_m: Navigation altitude minus LLRF/terrain-derived altitude, m.
            cos_off_nadir: Cosine of the boresight's angle from nadir (scales the range noise
                into altitude).

        Returns:
            (altitude correction m, vertical-speed correction m/s) to add to the nav state, or
            None if the sample was rejected.
        """
        c = self.config
        rr = (c.sigma_range_m * cos_off_nadir) ** 2 + c.sigma_terrain_m ** 2
        p = self.p
        s = p[0][0] + rr
        nu = -alt_error_m          # innovation: measured − predicted altitude
        self.last_innovation_m = nu
        if nu * nu > c.gate_sigma ** 2 * s:
            self.rejected_run += 1
            if self.rejected_run < c.gate_reopen:
                self.last_accepted = False
                return None
            # Re-opened: a persistent disagreement is a navigation error, not an outlier. The
            # covariance is re-initialised to it, so the filter moves to the measured level.
            p = self.p = [[max(p[0][0], nu * nu), 0.0],
                          [0.0, p[1][1] + c.sigma_vr0_mps ** 2]]
            s = p[0][0] + rr
        self.rejected_run = 0
        k0, k1 = p[0][0] / s, p[1][0] / s
        self.p = [[(1.0 - k0) * p[0][0], (1.0 - k0) * p[0][1]],
                  [p[1][0] - k1 * p[0][0], p[1][1] - k1 * p[0][1]]]
        self.updates += 1
        self.last_accepted = True
        return k0 * nu, k1 * nu

    @property
    def sigma_alt_m(self) -> float:
        """Filter 1σ altitude error, m."""
        return math.sqrt(max(0.0, self.p[0][0]))
