"""Approach-phase guidance: D'Souza (1997) optimal closed-loop law, plus the Apollo quadratic law.

Pure functions on 3-tuples of floats (SI units) and one small stateful wrapper,
:class:`DSouzaGuidance`, that the flight software calls at the guidance rate (10 Hz).

Frame: every vector given to one call must be in the same *target-fixed, flat, non-rotating*
frame, typically the ENU frame at the landing site (x east, y north, z up, origin at the site).
The laws are flat-planet, uniform-gravity results; over the 150 km Approach the local vertical
turns by about 5°, so the caller passes the gravity vector *at the current position* every cycle
and the closed loop absorbs the rest (gnc_reference.md §1.1 note 4).

D'Souza problem (gnc_reference.md §1.1)::

    ṙ = v,   v̇ = a + g,          minimise  J = Γ·t_f + ½ ∫₀^{t_f} |a|² dt,
    r(t_f) = r_f,  v(t_f) = v_f,  t_f free;   a = thrust acceleration (the control).

Closed-loop solution, with t = t_go and Δr = r_f − r::

    a = 6 Δr / t² − 2 (2 v + v_f) / t − g

The net acceleration u = a + g of the optimal arc is linear in time, u(τ) = u0 + u1 τ, with
u0 = 6Δr/t² − (4v + 2v_f)/t and u1 = −12Δr/t³ + 6(v + v_f)/t². The Hamiltonian is
H = Γ + ½|g|² − ½|u0|² + u1·v; free final time requires H = 0. Multiplying by t⁴ gives the
general quartic (derived in full in :func:`dsouza_quartic`)::

    (Γ + ½|g|²) t⁴ − 2(|v|² + v·v_f + |v_f|²) t² + 12 Δr·(v + v_f) t − 18 |Δr|² = 0

which reduces to D'Souza's published form for r_f = v_f = 0.

Root choice. The cost of the fixed-time optimal arc of duration t,
J(t) = Γt + ½(|w0|² t + (w0·u1) t² + |u1|² t³/3) with w0 = u0 − g, satisfies
dJ/dt = H(t) = P(t)/t⁴ (P the quartic). So the positive real roots of P are exactly the
stationary points of J over t_go. J → +∞ as t → 0⁺ (for Δr ≠ 0) and J grows like
(Γ + ½|g|²)·t for large t, hence the global minimum over t_go > 0 is one of the positive roots.
Descartes allows three positive roots (small-t minimum, maximum, large-t minimum); the largest is
usually but not always the cheapest, so every positive root is evaluated and the cheapest is
taken. :class:`DSouzaGuidance` adds branch continuity (it only jumps branch when the other root
is cheaper by a margin) so the command does not chatter between two nearly equal minima.

Apollo (Klumpp 1974, gnc_reference.md §1.2): the reference trajectory is a quartic in time that
meets the targets r_T, v_T, a_T (and, for t_go, the jerk target j_T) at t_go = 0::

    thrust acceleration  a = 12 (r_T − r)/t² − 6 (v_T + v)/t + a_T − g
    t_go from the jerk target (TTF = −t_go):
    j_T·TTF³ + 6 a_T·TTF² + (18 v_T + 6 v)·TTF + 24 (r_T − r) = 0   (downrange component)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from ..frames import Vec3

__all__ = [
    "DSouzaConfig",
    "DSouzaGuidance",
    "GuidanceOutput",
    "TurnGate",
    "apollo_accel",
    "apollo_tgo",
    "dsouza_accel",
    "dsouza_cost",
    "dsouza_hamiltonian",
    "dsouza_positive_roots",
    "dsouza_quartic",
    "dsouza_tgo",
    "main_engine_plus_rct_limits",
]

_ZERO: Vec3 = (0.0, 0.0, 0.0)

# Main engine 460 N and 8 inner RCTs of 22 N (gnc_reference.md §6, paper §Actuator configuration).
MAIN_ENGINE_THRUST_N = 460.0
INNER_RCT_THRUST_N = 22.0
N_INNER_RCT = 8


def main_engine_plus_rct_limits(
    main_engine_on: bool = True,
    n_inner_rct: int = N_INNER_RCT,
    main_n: float = MAIN_ENGINE_THRUST_N,
    rct_n: float = INNER_RCT_THRUST_N,
) -> tuple[float, float]:
    """Thrust envelope [T_min, T_max] of the main engine plus the pulsed inner RCTs.

    During Braking and Approach the main engine is steadily ON and the inner RCTs add between 0
    and ``n_inner_rct * rct_n`` of duty-cycled thrust (the paper), so T_min is the main-engine
    thrust. With the main engine off (Turn and later) only the RCTs remain.

    Args:
        main_engine_on: Main engine steadily on.
        n_inner_rct: Number of inner RCTs available for axial thrust.
        main_n: Main-engine thrust, N.
        rct_n: Thrust of one RCT, N.

    Returns:
        ``(T_min_n, T_max_n)``, N.
    """
    base = main_n if main_engine_on else 0.0
    return base, base + n_inner_rct * rct_n


# --- small vector helpers (plain floats: faster than numpy for 3-vectors) -----------------------


def _dot(a: Sequence[float], b: Sequence[float]) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _vec(a: Sequence[float], name: str) -> Vec3:
    """Validate and convert a 3-vector input, telling the caller what is wrong."""
    if len(a) != 3:
        raise ValueError(f"{name} must be a 3-vector (x, y, z) in the target frame, got {a!r}")
    x, y, z = float(a[0]), float(a[1]), float(a[2])
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        raise ValueError(f"{name} must be finite, got {a!r}: check the navigation solution")
    return (x, y, z)


def _check_gamma(gamma: float) -> float:
    g = float(gamma)
    if not (math.isfinite(g) and g >= 0.0):
        raise ValueError(f"gamma (time weight Γ, m²/s⁴) must be finite and >= 0, got {gamma!r}")
    return g


def _u0_u1(dr: Vec3, v: Vec3, v_f: Vec3, t: float) -> tuple[Vec3, Vec3]:
    """Net-acceleration polynomial u(τ) = u0 + u1 τ of the fixed-time optimal arc."""
    it = 1.0 / t
    it2 = it * it
    u0 = (
        6.0 * dr[0] * it2 - (4.0 * v[0] + 2.0 * v_f[0]) * it,
        6.0 * dr[1] * it2 - (4.0 * v[1] + 2.0 * v_f[1]) * it,
        6.0 * dr[2] * it2 - (4.0 * v[2] + 2.0 * v_f[2]) * it,
    )
    u1 = (
        -12.0 * dr[0] * it2 * it + 6.0 * (v[0] + v_f[0]) * it2,
        -12.0 * dr[1] * it2 * it + 6.0 * (v[1] + v_f[1]) * it2,
        -12.0 * dr[2] * it2 * it + 6.0 * (v[2] + v_f[2]) * it2,
    )
    return u0, u1


# --- D'Souza ------------------------------------------------------------------------------------


def dsouza_quartic(
    r: Sequence[float],
    v: Sequence[float],
    g: Sequence[float],
    *,
    r_f: Sequence[float] = _ZERO,
    v_f: Sequence[float] = _ZERO,
    gamma: float,
) -> tuple[float, float, float, float, float]:
    """Coefficients of the general D'Souza time-to-go quartic P(t) = Σ c_k t^k.

    Derivation (Δr = r_f − r). From H = Γ + ½g² − ½|u0|² + u1·v = 0, multiply by t⁴:

    * t⁴·½|u0|² = ½|6Δr − (4v + 2v_f)t|²
      = 18|Δr|² − 12 Δr·(2v + v_f) t + 2|2v + v_f|² t²
    * t⁴·u1·v = −12 (Δr·v) t + 6 (|v|² + v·v_f) t²

    so P(t) = (Γ + ½g²) t⁴ − 2(|v|² + v·v_f + |v_f|²) t² + 12 Δr·(v + v_f) t − 18|Δr|².
    The t² coefficient is ≤ 0 (|v|² + v·v_f + |v_f|² = ½(|v|² + |v_f|² + |v + v_f|²)) and
    P(0) = −18|Δr|² ≤ 0, so a positive root exists whenever Γ + ½g² > 0 and Δr ≠ 0.

    Args:
        r: Position wrt the target-frame origin, m, shape (3,).
        v: Velocity in the target frame, m/s, shape (3,).
        g: Gravity acceleration vector in the target frame, m/s² (only |g| enters).
        r_f: Target position, m.
        v_f: Target velocity, m/s.
        gamma: Time weight Γ ≥ 0, m²/s⁴ (cost units of ½|a|²).

    Returns:
        ``(c4, c3, c2, c1, c0)`` with c3 = 0; units m²/s⁴, -, m²/s², m²/s, m².
    """
    dr = (r_f[0] - r[0], r_f[1] - r[1], r_f[2] - r[2])
    vs = (v[0] + v_f[0], v[1] + v_f[1], v[2] + v_f[2])
    c4 = gamma + 0.5 * _dot(g, g)
    c2 = -2.0 * (_dot(v, v) + _dot(v, v_f) + _dot(v_f, v_f))
    c1 = 12.0 * _dot(dr, vs)
    c0 = -18.0 * _dot(dr, dr)
    return c4, 0.0, c2, c1, c0


def dsouza_hamiltonian(
    r: Sequence[float],
    v: Sequence[float],
    g: Sequence[float],
    t_go: float,
    *,
    r_f: Sequence[float] = _ZERO,
    v_f: Sequence[float] = _ZERO,
    gamma: float,
) -> float:
    """Hamiltonian H = Γ + ½|g|² − ½|u0|² + u1·v of the fixed-time arc of duration t_go.

    H = 0 is the free-final-time optimality condition; H = dJ/dt_go (see :func:`dsouza_cost`).

    Args:
        r, v, g, r_f, v_f, gamma: As :func:`dsouza_quartic`.
        t_go: Time to go, s, > 0.

    Returns:
        H, m²/s⁴.
    """
    dr = (r_f[0] - r[0], r_f[1] - r[1], r_f[2] - r[2])
    u0, u1 = _u0_u1(dr, v, v_f, t_go)
    return gamma + 0.5 * _dot(g, g) - 0.5 * _dot(u0, u0) + _dot(u1, v)


def dsouza_cost(
    r: Sequence[float],
    v: Sequence[float],
    g: Sequence[float],
    t_go: float,
    *,
    r_f: Sequence[float] = _ZERO,
    v_f: Sequence[float] = _ZERO,
    gamma: float,
) -> float:
    """Cost-to-go J = Γ t + ½∫|a|² of the fixed-time optimal arc of duration t = t_go.

    With a(τ) = w0 + u1 τ, w0 = u0 − g: J = Γt + ½(|w0|² t + (w0·u1) t² + |u1|² t³/3).

    Args:
        r, v, g, r_f, v_f, gamma: As :func:`dsouza_quartic`.
        t_go: Time to go, s, > 0.

    Returns:
        J, m²/s³.
    """
    t = t_go
    dr = (r_f[0] - r[0], r_f[1] - r[1], r_f[2] - r[2])
    u0, u1 = _u0_u1(dr, v, v_f, t)
    w0 = (u0[0] - g[0], u0[1] - g[1], u0[2] - g[2])
    return gamma * t + 0.5 * (
        _dot(w0, w0) * t + _dot(w0, u1) * t * t + _dot(u1, u1) * t * t * t / 3.0
    )


def _poly(c4: float, c2: float, c1: float, c0: float, t: float) -> float:
    t2 = t * t
    return (c4 * t2 + c2) * t2 + c1 * t + c0


def _cubic_real_roots(p: float, q: float) -> list[float]:
    """Real roots of the depressed cubic x³ + p x + q = 0 (closed form, then one Newton step)."""
    disc = 0.25 * q * q + p * p * p / 27.0
    if disc > 0.0:
        # One real root (Cardano), the larger-magnitude cube root first to avoid cancellation.
        a = math.cbrt(-0.5 * q - math.copysign(math.sqrt(disc), q))
        xs = [a - p / (3.0 * a) if a != 0.0 else 0.0]
    elif p < 0.0:
        m = 2.0 * math.sqrt(-p / 3.0)
        c = max(-1.0, min(1.0, 3.0 * q / (p * m)))
        th = math.acos(c) / 3.0
        xs = [m * math.cos(th - 2.0 * math.pi * k / 3.0) for k in range(3)]
    else:
        xs = [0.0]
    out = []
    for x in xs:
        d = 3.0 * x * x + p
        if d != 0.0:
            x -= ((x * x + p) * x + q) / d
        out.append(x)
    return out


def _real_poly_roots(c: list[float]) -> list[float]:
    """Real roots of c[0] x³ + c[1] x² + c[2] x + c[3] (leading zeros allowed), Newton-polished."""
    c3, c2, c1, c0 = c
    if c3 != 0.0:
        b, cc, d = c2 / c3, c1 / c3, c0 / c3
        sh = b / 3.0
        xs = [y - sh for y in _cubic_real_roots(cc - b * sh, d - cc * sh + 2.0 * sh**3)]
    elif c2 != 0.0:
        disc = c1 * c1 - 4.0 * c2 * c0
        if disc < 0.0:
            return []
        sq = math.copysign(math.sqrt(disc), c1)
        qq = -0.5 * (c1 + sq)
        xs = [qq / c2] + ([c0 / qq] if qq != 0.0 else [])
    elif c1 != 0.0:
        xs = [-c0 / c1]
    else:
        return []
    out = []
    for x in xs:
        for _ in range(2):
            d = (3.0 * c3 * x + 2.0 * c2) * x + c1
            if d == 0.0:
                break
            x -= (((c3 * x + c2) * x + c1) * x + c0) / d
        out.append(x)
    return out


def _positive_roots(c4: float, c2: float, c1: float, c0: float) -> list[float]:
    """Positive real roots of P(t) = c4 t⁴ + c2 t² + c1 t + c0 where P changes sign, ascending.

    Pure-Python bracketing, about 10× cheaper than a companion-matrix eigen-solve: the
    stationary points of P (roots of the cubic P') split t > 0 into monotonic pieces; each piece
    whose end values differ in sign holds exactly one root, found by safeguarded Newton to
    machine precision. Tangential (even-multiplicity) roots are skipped: P does not change sign
    there, so they are inflection points of J, never its minimum.
    """
    if c4 > 0.0:
        crit = [x for x in _cubic_real_roots(c2 / (2.0 * c4), c1 / (4.0 * c4)) if x > 0.0]
        crit.sort()
        # Fujiwara bound on the root moduli of the monic quartic (no t³ term).
        hi = 2.0 * max(abs(c2 / c4) ** 0.5, abs(c1 / c4) ** (1.0 / 3.0),
                       abs(0.5 * c0 / c4) ** 0.25)
        knots = [0.0] + [x for x in crit if x < hi] + [hi]
    elif c2 != 0.0:
        # Γ = 0 and g = 0: P is a quadratic.
        disc = c1 * c1 - 4.0 * c2 * c0
        if disc <= 0.0:
            return []
        sq = math.sqrt(disc)
        return sorted(x for x in ((-c1 + sq) / (2.0 * c2), (-c1 - sq) / (2.0 * c2)) if x > 0.0)
    else:
        return []
    roots: list[float] = []
    a = knots[0]
    fa = c0
    for b in knots[1:]:
        fb = _poly(c4, c2, c1, c0, b)
        if (fa < 0.0 < fb) or (fb < 0.0 < fa):
            roots.append(_bracketed_root(c4, c2, c1, c0, a, b, fa))
        a, fa = b, fb
    return roots


def _bracketed_root(c4: float, c2: float, c1: float, c0: float, a: float, b: float,
                    fa: float) -> float:
    """Root of P in [a, b] (P(a), P(b) of opposite sign): Newton, bisecting when it leaves."""
    t = 0.5 * (a + b)
    for _ in range(100):
        f = _poly(c4, c2, c1, c0, t)
        if f == 0.0:
            return t
        if (f < 0.0) == (fa < 0.0):
            a, fa = t, f
        else:
            b = t
        d = (4.0 * c4 * t * t + 2.0 * c2) * t + c1
        tn = t - f / d if d != 0.0 else a - 1.0
        if not (a < tn < b):
            tn = 0.5 * (a + b)
        if abs(tn - t) <= 4e-16 * tn or b - a <= 4e-16 * b:
            return tn
        t = tn
    return t


def dsouza_positive_roots(
    r: Sequence[float],
    v: Sequence[float],
    g: Sequence[float],
    *,
    r_f: Sequence[float] = _ZERO,
    v_f: Sequence[float] = _ZERO,
    gamma: float,
) -> list[float]:
    """All distinct positive real roots of the D'Souza quartic (candidate t_go), ascending, s.

    Args:
        r, v, g, r_f, v_f, gamma: As :func:`dsouza_quartic`.

    Returns:
        Between 0 and 3 roots, s (Descartes: at most 3 positive roots). A tangential double
        root (P touches 0 without crossing, a measure-zero case) is not reported: it is an
        inflection point of J, not a candidate minimum.
    """
    c4, _, c2, c1, c0 = dsouza_quartic(r, v, g, r_f=r_f, v_f=v_f, gamma=gamma)
    return _positive_roots(c4, c2, c1, c0)


def _kinematic_tgo(dr: Vec3, v: Vec3, v_f: Vec3) -> float:
    """Fallback t_go: cover |Δr| at the mean of the current and final speeds."""
    d = math.sqrt(_dot(dr, dr))
    mean_speed = 0.5 * (math.sqrt(_dot(v, v)) + math.sqrt(_dot(v_f, v_f)))
    return d / max(mean_speed, 1e-3) if d > 0.0 else 0.0


def dsouza_tgo(
    r: Sequence[float],
    v: Sequence[float],
    g: Sequence[float],
    *,
    r_f: Sequence[float] = _ZERO,
    v_f: Sequence[float] = _ZERO,
    gamma: float,
    t_go_fallback: float | None = None,
) -> float:
    """Optimal time-to-go: the positive root of the D'Souza quartic with the least cost J.

    See the module docstring for why the cheapest root is the right one (dJ/dt_go = P/t⁴).

    Fallback when no positive real root exists: this only happens at the target (Δr = 0 and
    v = v_f = 0) or when Γ = 0 and g = 0, where coasting longer is always cheaper. Then
    ``t_go_fallback`` is returned if given, else |Δr| over the mean of |v| and |v_f| (0 at the
    target).

    Args:
        r: Position in the target frame, m.
        v: Velocity in the target frame, m/s.
        g: Gravity vector in the target frame, m/s².
        r_f: Target position, m.
        v_f: Target velocity, m/s.
        gamma: Time weight Γ ≥ 0, m²/s⁴.
        t_go_fallback: Value to return when no positive root exists, s.

    Returns:
        t_go, s (≥ 0).

    Raises:
        ValueError: Non-finite or malformed inputs, or Γ < 0.
    """
    r, v, g = _vec(r, "r"), _vec(v, "v"), _vec(g, "g")
    r_f, v_f = _vec(r_f, "r_f"), _vec(v_f, "v_f")
    gamma = _check_gamma(gamma)
    roots = dsouza_positive_roots(r, v, g, r_f=r_f, v_f=v_f, gamma=gamma)
    if not roots:
        if t_go_fallback is not None:
            return float(t_go_fallback)
        return _kinematic_tgo((r_f[0] - r[0], r_f[1] - r[1], r_f[2] - r[2]), v, v_f)
    if len(roots) == 1:
        return roots[0]
    return min(roots, key=lambda t: dsouza_cost(r, v, g, t, r_f=r_f, v_f=v_f, gamma=gamma))


def dsouza_accel(
    r: Sequence[float],
    v: Sequence[float],
    g: Sequence[float],
    t_go: float,
    *,
    r_f: Sequence[float] = _ZERO,
    v_f: Sequence[float] = _ZERO,
) -> Vec3:
    """D'Souza / ZEM-ZEV thrust-acceleration command a = 6(r_f − r)/t² − 2(2v + v_f)/t − g.

    Args:
        r: Position in the target frame, m.
        v: Velocity in the target frame, m/s.
        g: Gravity vector in the target frame, m/s².
        t_go: Time to go, s, > 0 (the law is singular at 0: freeze/hold before, see
            :class:`DSouzaGuidance`).
        r_f: Target position, m.
        v_f: Target velocity, m/s.

    Returns:
        Thrust acceleration (non-gravitational, what the engines must deliver) in the target
        frame, m/s².

    Raises:
        ValueError: t_go not positive and finite.
    """
    t = float(t_go)
    if not (t > 0.0 and math.isfinite(t)):
        raise ValueError(f"t_go must be positive and finite, got {t_go!r}: hold the last command "
                         "instead of evaluating the law at t_go <= 0")
    it = 1.0 / t
    k6 = 6.0 * it * it
    k2 = 2.0 * it
    return (
        k6 * (r_f[0] - r[0]) - k2 * (2.0 * v[0] + v_f[0]) - g[0],
        k6 * (r_f[1] - r[1]) - k2 * (2.0 * v[1] + v_f[1]) - g[1],
        k6 * (r_f[2] - r[2]) - k2 * (2.0 * v[2] + v_f[2]) - g[2],
    )


# --- Apollo -------------------------------------------------------------------------------------


def apollo_accel(
    r: Sequence[float],
    v: Sequence[float],
    g: Sequence[float],
    t_go: float,
    *,
    r_T: Sequence[float],
    v_T: Sequence[float],
    a_T: Sequence[float],
) -> Vec3:
    """Apollo quadratic guidance thrust acceleration a = 12(r_T − r)/t² − 6(v_T + v)/t + a_T − g.

    The total acceleration 12(r_T − r)/t² − 6(v_T + v)/t + a_T is the acceleration, at the
    current time, of the unique quartic-in-time trajectory through (r, v) that meets r_T, v_T,
    a_T at t_go = 0 (Klumpp 1974; Lu's A2PDG with k_r = 12).

    Args:
        r, v, g: Position (m), velocity (m/s), gravity (m/s²) in the target frame.
        t_go: Time to go to the aim point, s, > 0.
        r_T, v_T, a_T: Aim-point position (m), velocity (m/s), total acceleration (m/s²).

    Returns:
        Thrust acceleration in the target frame, m/s².

    Raises:
        ValueError: t_go not positive and finite.
    """
    t = float(t_go)
    if not (t > 0.0 and math.isfinite(t)):
        raise ValueError(f"t_go must be positive and finite, got {t_go!r}: Apollo switches phase "
                         "before its aim point; do not evaluate the law at t_go <= 0")
    it = 1.0 / t
    k12 = 12.0 * it * it
    k6 = 6.0 * it
    return (
        k12 * (r_T[0] - r[0]) - k6 * (v_T[0] + v[0]) + a_T[0] - g[0],
        k12 * (r_T[1] - r[1]) - k6 * (v_T[1] + v[1]) + a_T[1] - g[1],
        k12 * (r_T[2] - r[2]) - k6 * (v_T[2] + v[2]) + a_T[2] - g[2],
    )


def apollo_tgo(
    r: Sequence[float],
    v: Sequence[float],
    *,
    r_T: Sequence[float],
    v_T: Sequence[float],
    a_T: Sequence[float],
    j_T: Sequence[float],
    downrange_unit: Sequence[float],
    t_go_guess: float | None = None,
) -> float:
    """Apollo time-to-go from the downrange jerk target (Klumpp's cubic in TTF = −t_go).

    Projects on ``downrange_unit`` (x) and solves
    j_Tx·TTF³ + 6 a_Tx·TTF² + (18 v_Tx + 6 v_x)·TTF + 24 (r_Tx − r_x) = 0, i.e. the downrange
    jerk of the quartic through the current state equals the target jerk at the aim point.

    Root choice: among the positive t_go, the one nearest ``t_go_guess`` (Apollo iterated from
    the previous cycle), else the smallest.

    Args:
        r, v: Position (m) and velocity (m/s) in the target frame.
        r_T, v_T, a_T, j_T: Aim-point position (m), velocity (m/s), acceleration (m/s²), jerk
            (m/s³) in the target frame.
        downrange_unit: Unit downrange direction in the target frame.
        t_go_guess: Previous t_go minus the cycle time, s, for branch continuity.

    Returns:
        t_go, s (> 0).

    Raises:
        ValueError: No positive real solution (the state cannot reach the aim point with that
            jerk target: check the targets or the phase-switch logic).
    """
    u = downrange_unit
    c3 = _dot(j_T, u)
    c2 = 6.0 * _dot(a_T, u)
    c1 = 18.0 * _dot(v_T, u) + 6.0 * _dot(v, u)
    c0 = 24.0 * (_dot(r_T, u) - _dot(r, u))
    cands = [-x for x in _real_poly_roots([c3, c2, c1, c0]) if x < 0.0]
    if not cands:
        raise ValueError("Apollo t_go cubic has no positive solution for this state and jerk "
                         "target: check r_T, v_T, a_T, j_T and the downrange direction")
    if t_go_guess is not None:
        return min(cands, key=lambda t: abs(t - t_go_guess))
    return min(cands)


# --- stateful wrapper ---------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class GuidanceOutput:
    """One guidance cycle's output. Vectors in the target frame.

    Attributes:
        accel_cmd: Thrust acceleration the clipped thrust delivers, thrust_cmd_n / m along
            thrust_dir_unit, m/s².
        thrust_cmd_n: Total thrust magnitude command, clipped to [T_min, T_max], N.
        t_go_s: Time to go used this cycle, s.
        thrust_dir_unit: Unit direction of the thrust force (the commanded thrust axis).
        saturated: The required thrust was outside [T_min, T_max] and was clipped.
        accel_req: Unclipped law output (with the hold compensation), m/s².
        t_go_frozen: t_go is no longer re-solved but counted down.
    """

    accel_cmd: Vec3
    thrust_cmd_n: float
    t_go_s: float
    thrust_dir_unit: Vec3
    saturated: bool
    accel_req: Vec3 = _ZERO
    t_go_frozen: bool = False


@dataclass(frozen=True)
class TurnGate:
    """Approach → Turn transition thresholds (paper: "dictated by speed or time-to-go
    thresholds", entering the Turn at about 150 m with near-zero terrain-relative speed).

    Attributes:
        speed_mps: Fire when the terrain-relative speed is at or below this, m/s ...
        t_go_s: ... or when t_go is at or below this, s ...
        altitude_max_m: ... provided the altitude is at or below this, m (so a slow moment high
            up, or a t_go glitch, cannot start the Turn early).
        altitude_floor_m: Fire unconditionally at or below this altitude, m (safety net: the
            Approach law must never fly the vehicle below the Turn).
    """

    speed_mps: float = 2.0
    t_go_s: float = 1.0
    altitude_max_m: float = 250.0
    altitude_floor_m: float = 100.0


@dataclass(frozen=True)
class DSouzaConfig:
    """Configuration of :class:`DSouzaGuidance`.

    Attributes:
        gamma: Time weight Γ, m²/s⁴ (compare with g²/2 = 1.31 on the Moon: larger flies faster
            and harder).
        r_f: Target position in the target frame, m (default 150 m above the site: the Turn).
        v_f: Target velocity, m/s.
        thrust_min_n: Lower thrust limit, N (main engine steadily on during Approach).
        thrust_max_n: Upper thrust limit, N (main engine + 8 inner RCTs).
        t_go_freeze_s: Below this re-solved t_go, stop re-solving and count down, s.
        t_go_hold_s: Below this counted-down t_go, hold the last command (the law is singular
            at t_go = 0), s.
        branch_jump_rel: Leave the current t_go branch only if another root's cost is lower by
            more than this fraction of the current cost.
        cycle_s: Guidance period, s. The optimal thrust acceleration is linear in time, so the
            command held for one cycle is its mean over the cycle, a(0) + ȧ·cycle/2, which
            removes the zero-order-hold lag (0 disables this).
        turn: Turn-transition thresholds.
    """

    gamma: float = 0.1
    r_f: Vec3 = (0.0, 0.0, 150.0)
    v_f: Vec3 = (0.0, 0.0, 0.0)
    thrust_min_n: float = MAIN_ENGINE_THRUST_N
    thrust_max_n: float = MAIN_ENGINE_THRUST_N + N_INNER_RCT * INNER_RCT_THRUST_N
    t_go_freeze_s: float = 5.0
    t_go_hold_s: float = 0.5
    branch_jump_rel: float = 0.01
    cycle_s: float = 0.1
    turn: TurnGate = field(default_factory=TurnGate)

    def __post_init__(self) -> None:
        _check_gamma(self.gamma)
        _vec(self.r_f, "r_f")
        _vec(self.v_f, "v_f")
        if not (0.0 <= self.thrust_min_n <= self.thrust_max_n and self.thrust_max_n > 0.0):
            raise ValueError(f"need 0 <= thrust_min_n <= thrust_max_n and thrust_max_n > 0, got "
                             f"[{self.thrust_min_n}, {self.thrust_max_n}] N")
        if not (self.t_go_freeze_s >= self.t_go_hold_s >= 0.0):
            raise ValueError(f"need t_go_freeze_s >= t_go_hold_s >= 0, got "
                             f"{self.t_go_freeze_s}, {self.t_go_hold_s} s")
        if self.branch_jump_rel < 0.0:
            raise ValueError(f"branch_jump_rel must be >= 0, got {self.branch_jump_rel}")
        if not (0.0 <= self.cycle_s < math.inf):
            raise ValueError(f"cycle_s must be >= 0 and finite, got {self.cycle_s}")


class DSouzaGuidance:
    """Approach-phase D'Souza guidance: t_go management, thrust conversion and the Turn gate.

    Each :meth:`step` (10 Hz):

    1. t_go: re-solve the quartic while t_go > ``t_go_freeze_s``. Among the positive roots keep
       the branch nearest the prediction t_go,prev − Δt unless another root is cheaper by more
       than ``branch_jump_rel`` (no command jumps between two nearly equal minima). Below the
       freeze threshold t_go counts down with the clock.
    2. a_req = :func:`dsouza_accel` plus ȧ·cycle_s/2 (the mean of the linear optimal profile
       over the coming cycle: without it the zero-order hold lags and t + t_go drifts by up to
       1.5e-3 in the tests, with it by < 1e-5); below ``t_go_hold_s`` the last a_req is held.
    3. Thrust T = m̂ |a_req| clipped to [T_min, T_max]; below T_min the direction is kept
       (gnc_reference.md §1.1 note 5). Above T_max the vertical demand (along −g) is met first
       and the horizontal demand gets what is left, in its own direction: scaling the whole
       vector down gives up height, and an Approach entered with too little thrust margin
       (a weak engine, a heavy vehicle) then flies into the ground short of the site instead
       of recovering as the mass falls (the descent Monte Carlo's crashes). ``accel_cmd`` =
       T/m̂ along the direction.

    Args:
        config: Guidance configuration.
    """

    def __init__(self, config: DSouzaConfig | None = None) -> None:
        self.config = config if config is not None else DSouzaConfig()
        self._r_f: Vec3 = self.config.r_f
        self._v_f: Vec3 = self.config.v_f
        self.reset()

    def reset(self) -> None:
        """Forget t_go history and the frozen state (call at Approach entry)."""
        self._t_prev: float | None = None
        self._t_go_prev: float | None = None
        self._freeze_t: float | None = None
        self._freeze_t_go = 0.0
        self._a_last: Vec3 | None = None
        self._dir_last: Vec3 | None = None

    def retarget(self, r_f: Sequence[float], v_f: Sequence[float] = _ZERO) -> None:
        """Change the target (ground retarget command); t_go is re-solved from scratch.

        Args:
            r_f: New target position in the target frame, m.
            v_f: New target velocity, m/s.
        """
        self._r_f = _vec(r_f, "r_f")
        self._v_f = _vec(v_f, "v_f")
        self.reset()

    @property
    def target(self) -> tuple[Vec3, Vec3]:
        """Current target ``(r_f, v_f)`` in the target frame, m and m/s."""
        return self._r_f, self._v_f

    @property
    def frozen(self) -> bool:
        """t_go is being counted down instead of re-solved."""
        return self._freeze_t is not None

    def _solve_tgo(self, r: Vec3, v: Vec3, g: Vec3, t_s: float) -> float:
        cfg = self.config
        r_f, v_f = self._r_f, self._v_f
        roots = dsouza_positive_roots(r, v, g, r_f=r_f, v_f=v_f, gamma=cfg.gamma)
        pred = None
        if self._t_go_prev is not None and self._t_prev is not None:
            pred = self._t_go_prev - (t_s - self._t_prev)
        if not roots:
            if pred is not None and pred > 0.0:
                return pred
            return _kinematic_tgo((r_f[0] - r[0], r_f[1] - r[1], r_f[2] - r[2]), v, v_f)
        if len(roots) == 1:
            return roots[0]
        costs = [dsouza_cost(r, v, g, t, r_f=r_f, v_f=v_f, gamma=cfg.gamma) for t in roots]
        i_min = min(range(len(roots)), key=costs.__getitem__)
        if pred is None:
            return roots[i_min]
        i_br = min(range(len(roots)), key=lambda i: abs(roots[i] - pred))
        # Same branch only if the nearest root is close to the prediction; otherwise the old
        # branch has vanished (two roots merged) and the cheapest root is taken.
        same_branch = abs(roots[i_br] - pred) <= 0.1 * abs(pred) + 1.0
        if same_branch and costs[i_br] - costs[i_min] <= cfg.branch_jump_rel * abs(costs[i_br]):
            return roots[i_br]
        return roots[i_min]

    def step(
        self,
        t_s: float,
        r: Sequence[float],
        v: Sequence[float],
        g: Sequence[float],
        mass_kg: float,
    ) -> GuidanceOutput:
        """One guidance cycle.

        Args:
            t_s: Onboard time, s (monotonic).
            r: Estimated position in the target frame, m.
            v: Estimated velocity in the target frame, m/s.
            g: Gravity vector at the current position, target frame, m/s².
            mass_kg: Mass estimate, kg (> 0).

        Returns:
            The cycle's :class:`GuidanceOutput`.

        Raises:
            ValueError: Non-finite state, non-positive mass, or time going backwards.
        """
        cfg = self.config
        r, v, g = _vec(r, "r"), _vec(v, "v"), _vec(g, "g")
        m = float(mass_kg)
        if not (m > 0.0 and math.isfinite(m)):
            raise ValueError(f"mass_kg must be positive and finite, got {mass_kg!r}: "
                             "check the mass estimator")
        if self._t_prev is not None and t_s < self._t_prev:
            raise ValueError(f"t_s went backwards ({t_s} < {self._t_prev}): call reset() after "
                             "a time jump")
        if self._freeze_t is None:
            t_go = self._solve_tgo(r, v, g, t_s)
            if t_go <= cfg.t_go_freeze_s:
                self._freeze_t, self._freeze_t_go = t_s, t_go
        else:
            t_go = max(self._freeze_t_go - (t_s - self._freeze_t), 0.0)
        frozen = self._freeze_t is not None
        self._t_prev, self._t_go_prev = t_s, t_go

        if (frozen and t_go < cfg.t_go_hold_s and self._a_last is not None) or t_go <= 0.0:
            a_req = self._a_last if self._a_last is not None else (-g[0], -g[1], -g[2])
        else:
            a_req = dsouza_accel(r, v, g, t_go, r_f=self._r_f, v_f=self._v_f)
            h = 0.5 * min(cfg.cycle_s, t_go)
            if h > 0.0:
                # Mean over the coming cycle of the linear optimal profile a(τ) = a + u1·τ.
                r_f, v_f = self._r_f, self._v_f
                _, u1 = _u0_u1((r_f[0] - r[0], r_f[1] - r[1], r_f[2] - r[2]), v, v_f, t_go)
                a_req = (a_req[0] + h * u1[0], a_req[1] + h * u1[1], a_req[2] + h * u1[2])
        self._a_last = a_req

        a_mag = math.sqrt(_dot(a_req, a_req))
        if a_mag > 0.0:
            d = (a_req[0] / a_mag, a_req[1] / a_mag, a_req[2] / a_mag)
        elif self._dir_last is not None:
            d = self._dir_last
        else:
            gm = math.sqrt(_dot(g, g))
            d = (-g[0] / gm, -g[1] / gm, -g[2] / gm) if gm > 0.0 else (0.0, 0.0, 1.0)
        self._dir_last = d
        t_req = m * a_mag
        thrust = min(max(t_req, cfg.thrust_min_n), cfg.thrust_max_n)
        saturated = thrust != t_req
        if t_req > cfg.thrust_max_n and a_mag > 0.0:
            # Saturated: the vertical demand first, what is left horizontally (scaling the whole
            # vector down would give up height, and a guidance that cannot brake in time would
            # fly into the ground instead of landing long).
            gm = math.sqrt(_dot(g, g))
            if gm > 0.0:
                up = (-g[0] / gm, -g[1] / gm, -g[2] / gm)
                a_max = cfg.thrust_max_n / m
                a_up = _dot(a_req, up)
                h = (a_req[0] - a_up * up[0], a_req[1] - a_up * up[1], a_req[2] - a_up * up[2])
                hm = math.sqrt(_dot(h, h))
                if a_up >= a_max or hm == 0.0:
                    a_cmd = (a_max * up[0], a_max * up[1], a_max * up[2])
                else:
                    kh = math.sqrt(a_max * a_max - max(a_up, 0.0) ** 2) / hm
                    au = max(a_up, 0.0)
                    a_cmd = (au * up[0] + kh * h[0], au * up[1] + kh * h[1],
                             au * up[2] + kh * h[2])
                n = math.sqrt(_dot(a_cmd, a_cmd))
                d = (a_cmd[0] / n, a_cmd[1] / n, a_cmd[2] / n)
                self._dir_last = d
        k = thrust / m
        return GuidanceOutput(
            accel_cmd=(k * d[0], k * d[1], k * d[2]),
            thrust_cmd_n=thrust,
            t_go_s=t_go,
            thrust_dir_unit=d,
            saturated=saturated,
            accel_req=a_req,
            t_go_frozen=frozen,
        )

    def should_transition(self, speed_mps: float, t_go_s: float, altitude_m: float) -> bool:
        """Approach → Turn predicate.

        Fires at or below ``turn.altitude_floor_m`` regardless, else, at or below
        ``turn.altitude_max_m``, when the speed or t_go reaches its threshold.

        Args:
            speed_mps: Terrain-relative speed, m/s.
            t_go_s: Current time to go, s.
            altitude_m: Altitude above the landing site, m.

        Returns:
            True when the Turn phase should start.
        """
        gate = self.config.turn
        if altitude_m <= gate.altitude_floor_m:
            return True
        if altitude_m > gate.altitude_max_m:
            return False
        return speed_mps <= gate.speed_mps or t_go_s <= gate.t_go_s
