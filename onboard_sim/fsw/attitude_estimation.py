"""Attitude determination: multiplicative extended Kalman filter (MEKF) on IMU and SSU.

Paper ("Orbital GNC", "Sensor operation plan"): attitude knowledge comes from propagating the
IMU rates, fused with the star-sensor (SSU) attitude at 10 Hz through a Kalman filter; SSU
updates are disabled during burns and high-rate manoeuvres; a consistency check compares the
IMU-propagated attitude with the SSU's.

Filter (Lefferts, Markley & Shuster 1982; Markley & Crassidis 2014, ch. 6):

* State: the attitude ``q_BI`` (kept as a quaternion) and the gyro bias ``b_B`` (rad/s, body
  axes, gyro output = ω + b + noise). The filter's error state is 6-dimensional:
  ``δθ`` (rad, body axes, ``q_true = q_est ⊗ δq(δθ)``) and ``δb = b_true − b_est``.
* Propagation over one FSW cycle with the IMU's integrated angle ``Δθ`` (or the gyro rate times
  dt when the IMU gives rates only): ``q ← q ⊗ δq(Δθ − b dt)``; error transition
  ``Φ = [[R(Δθ')ᵀ, −dt I], [0, I]]`` and the Farrenkopf process noise
  ``Q_θθ = (σ_v² dt + σ_u² dt³/3) I``, ``Q_θb = −σ_u² dt²/2 I``, ``Q_bb = σ_u² dt I``.
* SSU update: residual ``z = rotvec(q_est* ⊗ q_SSU)`` (body axes), ``H = [I 0]``, measurement
  covariance from the SSU's mounting (cross-boresight and roll σ). Gain ``K = P Hᵀ S⁻¹``;
  ``δx = K z`` is folded into ``q`` and ``b`` and the covariance updated as ``P − K S Kᵀ``.

The 6 × 6 covariance is held as three 3 × 3 blocks of plain floats (θθ, θb, bb; flat rows): the FSW
cycle must stay well under 1 ms in CPython.

Consistency check: every valid SSU attitude is compared with the IMU-propagated estimate
before the update (:attr:`AttitudeMekf.consistency_rad`). A disagreement above
``consistency_deg`` is never fused (outlier gate); if it persists for ``consistency_count``
readings while updates are enabled, the filter re-initialises its attitude on the SSU (the
absolute reference) and reports it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from ..frames import (
    Q_IDENTITY,
    Quat,
    Vec3,
    q_conj,
    q_from_rotvec,
    q_mul,
    q_normalize,
    q_to_rotvec,
    unit,
)

_ARCSEC = math.pi / (180.0 * 3600.0)


@dataclass
class MekfConfig:
    """MEKF tuning (the FSW's model of its sensors, not the truth).

    Attributes:
        arw_deg_sqrt_h: Gyro angle random walk σ_v, deg/√h (datasheet 0.01 plus 20 %; the
            bias is only observable to about σ_v/√T over a time T, so over-inflating σ_v costs
            bias knowledge; scale-factor and misalignment errors stay below 0.01° even over a
            180° slew).
        rrw_deg_h_sqrt_h: Gyro rate (bias) random walk σ_u, deg/h/√h (a 0.01 deg/h bias
            instability with a 600 s correlation time is σ·√(2/τ) ≈ 0.035 deg/h/√h).
        ssu_boresight_B: (3,) SSU boresight, body axes.
        ssu_sigma_cross_arcsec: SSU 1σ about the two axes across the boresight, arcsec.
        ssu_sigma_roll_arcsec: SSU 1σ about the boresight, arcsec.
        init_att_sigma_deg: Attitude 1σ on (re-)initialisation from the SSU, deg.
        init_bias_sigma_deg_h: Bias 1σ at start, deg/h.
        consistency_deg: IMU-vs-SSU disagreement above this is not fused and counts as
            inconsistent, deg.
        consistency_count: Consecutive inconsistent readings that re-initialise the attitude
            (when SSU updates are enabled) and raise the ATT_CONSISTENCY event.
        star_timeout_s: The estimate counts as valid this long after the last SSU update, s.
    """

    arw_deg_sqrt_h: float = 0.012
    rrw_deg_h_sqrt_h: float = 0.04
    ssu_boresight_B: Vec3 = (-1.0, 0.0, 0.0)
    ssu_sigma_cross_arcsec: float = 10.0
    ssu_sigma_roll_arcsec: float = 60.0
    init_att_sigma_deg: float = 0.05
    init_bias_sigma_deg_h: float = 1.0
    consistency_deg: float = 0.5
    consistency_count: int = 5
    star_timeout_s: float = 60.0


# --- 3 × 3 helpers on flat row-major lists of 9 floats (unrolled: the FSW cycle budget) -----

M3 = list[float]
"""3 × 3 matrix as a flat row-major list of 9 floats."""


def _mm(a: M3, b: M3) -> M3:
    """a b."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return [a0 * b0 + a1 * b3 + a2 * b6, a0 * b1 + a1 * b4 + a2 * b7, a0 * b2 + a1 * b5 + a2 * b8,
            a3 * b0 + a4 * b3 + a5 * b6, a3 * b1 + a4 * b4 + a5 * b7, a3 * b2 + a4 * b5 + a5 * b8,
            a6 * b0 + a7 * b3 + a8 * b6, a6 * b1 + a7 * b4 + a8 * b7, a6 * b2 + a7 * b5 + a8 * b8]


def _mtm(a: M3, b: M3) -> M3:
    """aᵀ b."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return [a0 * b0 + a3 * b3 + a6 * b6, a0 * b1 + a3 * b4 + a6 * b7, a0 * b2 + a3 * b5 + a6 * b8,
            a1 * b0 + a4 * b3 + a7 * b6, a1 * b1 + a4 * b4 + a7 * b7, a1 * b2 + a4 * b5 + a7 * b8,
            a2 * b0 + a5 * b3 + a8 * b6, a2 * b1 + a5 * b4 + a8 * b7, a2 * b2 + a5 * b5 + a8 * b8]


def _mv(a: M3, v: Sequence[float]) -> Vec3:
    """a v."""
    return (a[0] * v[0] + a[1] * v[1] + a[2] * v[2], a[3] * v[0] + a[4] * v[1] + a[5] * v[2],
            a[6] * v[0] + a[7] * v[1] + a[8] * v[2])


def _sym(a: M3) -> M3:
    """(a + aᵀ)/2."""
    m01 = 0.5 * (a[1] + a[3])
    m02 = 0.5 * (a[2] + a[6])
    m12 = 0.5 * (a[5] + a[7])
    return [a[0], m01, m02, m01, a[4], m12, m02, m12, a[8]]


def _sub(a: M3, b: M3) -> M3:
    """a − b."""
    return [a[0] - b[0], a[1] - b[1], a[2] - b[2], a[3] - b[3], a[4] - b[4], a[5] - b[5],
            a[6] - b[6], a[7] - b[7], a[8] - b[8]]


def _sub_sym(a: M3, b: M3) -> M3:
    """Symmetric part of a − b."""
    m01 = 0.5 * (a[1] - b[1] + a[3] - b[3])
    m02 = 0.5 * (a[2] - b[2] + a[6] - b[6])
    m12 = 0.5 * (a[5] - b[5] + a[7] - b[7])
    return [a[0] - b[0], m01, m02, m01, a[4] - b[4], m12, m02, m12, a[8] - b[8]]


def _diag(d: float) -> M3:
    return [d, 0.0, 0.0, 0.0, d, 0.0, 0.0, 0.0, d]


def _inv_spd(m: M3) -> M3:
    """Inverse of a symmetric positive-definite matrix (the innovation covariance, ~1e-9 rad²:
    no absolute determinant threshold)."""
    a, b, c, _, e, f, _, _, i = m
    A, B, C = e * i - f * f, c * f - b * i, b * f - c * e
    k = 1.0 / (a * A + b * B + c * C)
    D, E, F = a * i - c * c, b * c - a * f, a * e - b * b
    return [A * k, B * k, C * k, B * k, D * k, E * k, C * k, E * k, F * k]


def _dcm_flat(q: Sequence[float]) -> M3:
    """Rotation matrix of q (v_I = M v_B), flat rows."""
    w, x, y, z = q
    return [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]


class AttitudeMekf:
    """Gyro-propagated attitude with SSU updates and gyro-bias estimation (MEKF).

    Args:
        config: Tuning.

    Attributes:
        q_BI: Estimated attitude (w-first). Writable (tests corrupt it on purpose).
        bias_B_rps: (3,) estimated gyro bias, rad/s.
        initialised: An SSU attitude has initialised the filter.
        prior: The attitude came from :meth:`set_prior` (knowledge carried from before the
            start) and no SSU reading has initialised the filter yet.
        last_star_ns: Time of the last fused SSU attitude, ns, or None.
        consistency_rad: Angle between the IMU-propagated attitude and the latest SSU reading,
            rad (NaN when the SSU gave nothing this cycle).
        inconsistent: The disagreement has persisted ``consistency_count`` readings.
    """

    def __init__(self, config: MekfConfig) -> None:
        self.config = config
        self.q_BI: Quat = Q_IDENTITY
        self.bias_B_rps: Vec3 = (0.0, 0.0, 0.0)
        self.initialised = False
        self.prior = False
        self.last_star_ns: int | None = None
        self.consistency_rad = math.nan
        self.inconsistent = False
        self._bad_count = 0
        self._z: tuple | None = None
        sv = math.radians(config.arw_deg_sqrt_h) / 60.0          # rad/√s
        su = math.radians(config.rrw_deg_h_sqrt_h) / 3600.0 / 60.0  # rad/s/√s
        self._qv, self._qu = sv * sv, su * su
        b = unit(config.ssu_boresight_B)
        sc = (config.ssu_sigma_cross_arcsec * _ARCSEC) ** 2
        sr = (config.ssu_sigma_roll_arcsec * _ARCSEC) ** 2
        # R = σc² I + (σr² − σc²) b bᵀ: roll about the boresight, cross noise across it.
        self.R_B: M3 = [(sc if i == k else 0.0) + (sr - sc) * b[i] * b[k]
                        for i in range(3) for k in range(3)]
        self.P_tt: M3 = _diag(math.radians(180.0) ** 2)
        """Attitude-error covariance, rad², flat rows (likewise P_tb and P_bb)."""
        self.P_tb: M3 = _diag(0.0)
        self.P_bb: M3 = _diag((math.radians(config.init_bias_sigma_deg_h) / 3600.0) ** 2)

    # --- queries ---------------------------------------------------------------------------

    def rate(self, gyro_B_rps: Sequence[float] | None) -> Vec3:
        """Bias-corrected body rate, rad/s (zero when the gyro gives nothing)."""
        if gyro_B_rps is None:
            return (0.0, 0.0, 0.0)
        b = self.bias_B_rps
        return (gyro_B_rps[0] - b[0], gyro_B_rps[1] - b[1], gyro_B_rps[2] - b[2])

    @property
    def knows_attitude(self) -> bool:
        """True when ``q_BI`` is an attitude (SSU-initialised, or a prior), not the arbitrary
        initial value."""
        return self.initialised or self.prior

    def valid(self, t_ns: int) -> bool:
        """True when initialised and an SSU update came within the timeout."""
        return (self.initialised and self.last_star_ns is not None
                and t_ns - self.last_star_ns <= self.config.star_timeout_s * 1e9)

    @property
    def sigma_att_rad(self) -> float:
        """Attitude 1σ, rad: root of the trace of the attitude covariance (RSS of the three
        per-axis 1σ, so a bound on the total error angle at about 1σ)."""
        p = self.P_tt
        return math.sqrt(max(0.0, p[0] + p[4] + p[8]))

    # --- propagation -----------------------------------------------------------------------

    def propagate(self, dtheta_B_rad: Sequence[float] | None, dt_s: float) -> None:
        """Propagate over one interval.

        Args:
            dtheta_B_rad: (3,) measured integrated angle over the interval (gyro output, bias
                included), body axes, rad; None when the IMU gives nothing (attitude held,
                covariance grown as for a gyro that measures zero).
            dt_s: Interval, s.
        """
        b = self.bias_B_rps
        if dtheta_B_rad is None:
            d = (0.0, 0.0, 0.0)
        else:
            d = (dtheta_B_rad[0] - b[0] * dt_s, dtheta_B_rad[1] - b[1] * dt_s,
                 dtheta_B_rad[2] - b[2] * dt_s)
        dq = q_from_rotvec(d)
        self.q_BI = q_normalize(q_mul(self.q_BI, dq))
        # M = R(dq)ᵀ takes the error from the old body frame into the new one.
        R = _dcm_flat(dq)
        A, B, C = self.P_tt, self.P_tb, self.P_bb
        MAMt = _mm(_mtm(R, A), R)     # Rᵀ A R
        MB = _mtm(R, B)               # Rᵀ B
        # Pθθ' = M A Mᵀ − dt (M B + (M B)ᵀ) + dt² C + Qθθ ; Pθb' = M B − dt C + Qθb ;
        # Pbb' = C + Qbb   (Farrenkopf Q, isotropic)
        qv, qu = self._qv, self._qu
        h = dt_s
        h2 = h * h
        q_tt = qv * h + qu * h2 * h / 3.0
        q_tb = -qu * h2 / 2.0
        q_bb = qu * h
        m0, m1, m2, m3, m4, m5, m6, m7, m8 = MB
        c0, c1, c2, c3, c4, c5, c6, c7, c8 = C
        a01 = MAMt[1] - h * (m1 + m3) + h2 * c1
        a02 = MAMt[2] - h * (m2 + m6) + h2 * c2
        a12 = MAMt[5] - h * (m5 + m7) + h2 * c5
        self.P_tt = [MAMt[0] - 2.0 * h * m0 + h2 * c0 + q_tt, a01, a02,
                     a01, MAMt[4] - 2.0 * h * m4 + h2 * c4 + q_tt, a12,
                     a02, a12, MAMt[8] - 2.0 * h * m8 + h2 * c8 + q_tt]
        self.P_tb = [m0 - h * c0 + q_tb, m1 - h * c1, m2 - h * c2,
                     m3 - h * c3, m4 - h * c4 + q_tb, m5 - h * c5,
                     m6 - h * c6, m7 - h * c7, m8 - h * c8 + q_tb]
        self.P_bb = [c0 + q_bb, c1, c2, c3, c4 + q_bb, c5, c6, c7, c8 + q_bb]

    # --- SSU -------------------------------------------------------------------------------

    def check_consistency(self, q_meas: Sequence[float] | None) -> float:
        """Compare an SSU attitude with the IMU-propagated estimate (call once per cycle,
        before :meth:`update`).

        Returns:
            The disagreement angle, rad (NaN when ``q_meas`` is None; the persistence count is
            then held).
        """
        if q_meas is None:
            self.consistency_rad = math.nan
            return math.nan
        if not self.initialised:
            self.consistency_rad = math.nan
            return math.nan
        z = q_to_rotvec(q_mul(q_conj(self.q_BI), q_meas))
        ang = math.sqrt(z[0] * z[0] + z[1] * z[1] + z[2] * z[2])
        self.consistency_rad = ang
        self._z = (q_meas, z)
        if ang > math.radians(self.config.consistency_deg):
            self._bad_count += 1
        else:
            self._bad_count = 0
        self.inconsistent = self._bad_count >= self.config.consistency_count
        return ang

    def update(self, q_meas: Sequence[float], t_ns: int) -> str:
        """Fuse an SSU attitude (after :meth:`check_consistency` this cycle).

        Returns:
            "INIT" (first reading, or a persistent disagreement: the attitude is re-initialised
            on the SSU), "FUSED", or "REJECTED" (disagreement not yet persistent: not fused).
        """
        cfg = self.config
        if not self.initialised or self.inconsistent:
            self.reinitialise(q_meas, t_ns)
            return "INIT"
        if self.consistency_rad > math.radians(cfg.consistency_deg):
            return "REJECTED"
        zc = self._z
        z = zc[1] if zc is not None and zc[0] is q_meas else q_to_rotvec(
            q_mul(q_conj(self.q_BI), q_meas))
        self._z = None
        A, B, C = self.P_tt, self.P_tb, self.P_bb
        R = self.R_B
        S_inv = _inv_spd([A[0] + R[0], A[1] + R[1], A[2] + R[2], A[3] + R[3], A[4] + R[4],
                          A[5] + R[5], A[6] + R[6], A[7] + R[7], A[8] + R[8]])
        Ka = _mm(A, S_inv)            # Kθ = Pθθ S⁻¹
        Kb = _mtm(B, S_inv)           # Kb = Pθbᵀ S⁻¹
        dth = _mv(Ka, z)
        db = _mv(Kb, z)
        self.q_BI = q_normalize(q_mul(self.q_BI, q_from_rotvec(dth)))
        b = self.bias_B_rps
        self.bias_B_rps = (b[0] + db[0], b[1] + db[1], b[2] + db[2])
        # P − K S Kᵀ with K S = [A; Bᵀ]: Pθθ − Kθ A, Pθb − Kθ B, Pbb − Kb B.
        KaA, KaB, KbB = _mm(Ka, A), _mm(Ka, B), _mm(Kb, B)
        self.P_tt = _sub_sym(A, KaA)
        self.P_tb = _sub(B, KaB)
        self.P_bb = _sub_sym(C, KbB)
        self.last_star_ns = t_ns
        return "FUSED"

    def set_prior(self, q_BI: Sequence[float], sigma_deg: float) -> None:
        """Start from attitude knowledge carried from before time 0 (a vehicle that has flown
        with a star-sensor fix before the scenario starts), not from the identity.

        The filter stays uninitialised: its first SSU reading initialises it as at any start
        (so a start whose SSU sees stars at once is unchanged), and until then the prior is
        propagated with the gyros. Call before the first cycle.

        Args:
            q_BI: Known attitude (w-first).
            sigma_deg: Its 1σ per axis, deg.
        """
        self.q_BI = q_normalize(q_BI)
        self.P_tt = _diag(math.radians(sigma_deg) ** 2)
        self.P_tb = _diag(0.0)
        self.prior = True

    def reinitialise(self, q_meas: Sequence[float], t_ns: int) -> None:
        """Set the attitude to an SSU reading; attitude covariance to the init value, the
        attitude-bias correlation cleared, the bias and its covariance kept."""
        self.q_BI = q_normalize(q_meas)
        self.P_tt = _diag(math.radians(self.config.init_att_sigma_deg) ** 2)
        self.P_tb = _diag(0.0)
        self.initialised = True
        self.prior = False
        self.inconsistent = False
        self._bad_count = 0
        self.consistency_rad = 0.0
        self.last_star_ns = t_ns
