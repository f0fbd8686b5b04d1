"""Tests of the Approach-phase guidance laws (onboard_sim.fsw.guidance).

Oracles (gnc_reference.md §1.1, §1.2, §7):

* Pontryagin: the Hamiltonian H = Γ + ½|a|² + λ_r·v + λ_v·(a + g), with costates λ_v = −a and
  λ_r = u1 (the net-acceleration rate), written here independently of the module, vanishes at
  the chosen t_go; and H = dJ/dt_go, so the chosen root is a stationary point of the cost.
* Global optimality: J(t_go) is the minimum of J over a dense t grid (multi-root states too).
* Backward-constructed optimal arc: an arc built from its end (net acceleration linear in time,
  Γ fixed by H(t_f) = 0) must give back its own duration as t_go and its own acceleration.
* Closed loop in flat gravity (RK4 100 Hz dynamics, 10 Hz zero-order-hold guidance):
  t + t_go constant within 1e-3 while re-solved; miss at t_go = 0 < 1 m and < 1 m/s.
* Apollo: a state on the target quartic recovers its t_go from the jerk-target cubic and its
  acceleration from the law; the closed loop stays on the quartic down to t_go = 2 s.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard_sim.fsw.guidance import (
    DSouzaConfig,
    DSouzaGuidance,
    TurnGate,
    apollo_accel,
    apollo_tgo,
    dsouza_accel,
    dsouza_cost,
    dsouza_hamiltonian,
    dsouza_positive_roots,
    dsouza_quartic,
    dsouza_tgo,
    main_engine_plus_rct_limits,
)

G_MOON = 1.62
G_FLAT = (0.0, 0.0, -G_MOON)
MU_MOON = 4902.800e9  # m³/s², DE430 (gnc_reference.md §0)
R_MOON = 1737.4e3  # m, mean radius (gnc_reference.md §6)
G0 = 9.80665
ISP_EFF_S = 307.7  # 460 N ME at 315 s + 8 × 22 N RCT at 290 s (gnc_reference.md §6)
NO_LIMITS = dict(thrust_min_n=0.0, thrust_max_n=1e12)

# D'Souza's check case (gnc_reference.md §1.1): 8 km uprange, 3 km up, one positive root.
SINGLE_ROOT = ((-8000.0, 0.0, 3000.0), (120.0, -5.0, -40.0))
# Three positive roots; the cheapest is the smallest (fast, hard arrival).
MULTI_SMALL = ((-1800.0, 0.0, 500.0), (130.0, 0.0, -44.0))
# Three positive roots; the cheapest is the largest.
MULTI_LARGE = ((420.0, 0.0, 110.0), (-91.0, 0.0, -34.0))


def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _norm(a):
    return math.sqrt(_dot(a, a))


def _h_pontryagin(r, v, g, t, r_f, v_f, gamma):
    """H from the costates, independently of the module: λ_v = −a, λ_r = −dλ_v/dt = u1."""
    a = dsouza_accel(r, v, g, t, r_f=r_f, v_f=v_f)
    dr = _sub(r_f, r)
    lam_r = tuple(-12.0 * dr[i] / t**3 + 6.0 * (v[i] + v_f[i]) / t**2 for i in range(3))
    lam_v = tuple(-x for x in a)
    a_net = tuple(a[i] + g[i] for i in range(3))
    h = gamma + 0.5 * _dot(a, a) + _dot(lam_r, v) + _dot(lam_v, a_net)
    scale = (gamma + 0.5 * _dot(a, a) + abs(_dot(lam_r, v)) + abs(_dot(lam_v, a))
             + abs(_dot(lam_v, g)))
    return h, scale


def _cost_simpson(r, v, r_f, v_f, gamma, t):
    """Cost J(t) = Γt + ½∫|a|² of the fixed-time arcs of durations t (array, s), vectorised.

    Along the arc a(τ) = a0 + ȧ τ is linear, so |a|² is quadratic and Simpson's rule is exact.
    a0 is the law; ȧ = −12Δr/t³ + 6(v + v_f)/t² (the rate of the net acceleration)."""
    dr = np.subtract(r_f, r)[:, None]
    vv = np.asarray(v, float)[:, None]
    vf = np.asarray(v_f, float)[:, None]
    g = np.asarray(G_FLAT)[:, None]
    a0 = 6 * dr / t**2 - 2 * (2 * vv + vf) / t - g
    a_dot = -12 * dr / t**3 + 6 * (vv + vf) / t**2

    def sq(x):
        return np.sum(x * x, axis=0)

    integral = t / 6 * (sq(a0) + 4 * sq(a0 + a_dot * t / 2) + sq(a0 + a_dot * t))
    return gamma * t + 0.5 * integral


def _random_states(n, seed, fast_approach=False):
    """Descent-like states relative to a target, with general targets (r_f, v_f ≠ 0).

    ``fast_approach``: 80-150 m/s aimed roughly at the target from < 2 km, the corner of the
    state space where the quartic often has 3 positive roots (about 40 % of these draws)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        r_f = (rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(0, 200))
        v_f = (rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-2, 0))
        if fast_approach:
            d = np.array([rng.uniform(-2000, 2000), rng.uniform(-300, 300), rng.uniform(100, 1000)])
            r = tuple(np.add(r_f, d))
            v = tuple(-d / np.linalg.norm(d) * rng.uniform(80, 150) + rng.normal(0, 10, 3))
        else:
            r = (rng.uniform(-3000, 3000), rng.uniform(-500, 500), rng.uniform(100, 3000))
            v = (rng.uniform(-150, 150), rng.uniform(-20, 20), rng.uniform(-60, 20))
        gamma = float(rng.choice([0.0, 0.02, 0.1, 1.0]))
        out.append((r, v, r_f, v_f, gamma))
    return out


# --- small RK4 integrator for the truth (plain floats: speed) -------------------------------------


def _rk4(r, v, a, h, gfun):
    """One RK4 step of ṙ = v, v̇ = a + g(r) with a constant thrust acceleration a."""
    def acc(p):
        g = gfun(p)
        return (a[0] + g[0], a[1] + g[1], a[2] + g[2])

    k1v = acc(r)
    k1r = v
    r2 = (r[0] + 0.5 * h * k1r[0], r[1] + 0.5 * h * k1r[1], r[2] + 0.5 * h * k1r[2])
    v2 = (v[0] + 0.5 * h * k1v[0], v[1] + 0.5 * h * k1v[1], v[2] + 0.5 * h * k1v[2])
    k2v = acc(r2)
    r3 = (r[0] + 0.5 * h * v2[0], r[1] + 0.5 * h * v2[1], r[2] + 0.5 * h * v2[2])
    v3 = (v[0] + 0.5 * h * k2v[0], v[1] + 0.5 * h * k2v[1], v[2] + 0.5 * h * k2v[2])
    k3v = acc(r3)
    r4 = (r[0] + h * v3[0], r[1] + h * v3[1], r[2] + h * v3[2])
    v4 = (v[0] + h * k3v[0], v[1] + h * k3v[1], v[2] + h * k3v[2])
    k4v = acc(r4)
    rn = tuple(r[i] + h / 6.0 * (k1r[i] + 2.0 * v2[i] + 2.0 * v3[i] + v4[i]) for i in range(3))
    vn = tuple(v[i] + h / 6.0 * (k1v[i] + 2.0 * k2v[i] + 2.0 * k3v[i] + k4v[i]) for i in range(3))
    return rn, vn


def _flat(_r):
    return G_FLAT


def _spherical(r):
    """Point-mass Moon gravity in the landing-site ENU frame (Moon centre at z = −R)."""
    p = (r[0], r[1], r[2] + R_MOON)
    d = _norm(p)
    k = -MU_MOON / d**3
    return (k * p[0], k * p[1], k * p[2])


def _fly(guid, r, v, gfun, mass, *, use_gate, t_max=1000.0, dt_g=0.1, n_sub=10):
    """Closed loop: guidance at 1/dt_g Hz (zero-order hold), RK4 at n_sub/dt_g Hz, mass burnt at
    Isp_eff. Ends at the Turn gate (use_gate) or exactly at the counted-down t_go = 0."""
    t = 0.0
    hist = []
    while t < t_max:
        out = guid.step(t, r, v, gfun(r), mass)
        hist.append((t, out, r, v, mass))
        if use_gate and guid.should_transition(_norm(v), out.t_go_s, r[2]):
            return r, v, mass, hist
        last = out.t_go_frozen and out.t_go_s <= dt_g
        dt = out.t_go_s if last else dt_g  # land the last interval exactly on t_go = 0
        for _ in range(n_sub):
            r, v = _rk4(r, v, out.accel_cmd, dt / n_sub, gfun)
        mass -= out.thrust_cmd_n / (ISP_EFF_S * G0) * dt
        t += dt
        if last:
            hist.append((t, None, r, v, mass))
            return r, v, mass, hist
    raise AssertionError(f"closed loop did not finish within {t_max} s")


def _optimal_arc(s_go, u_f, u1, r_f, v_f, g):
    """State and Γ of a D'Souza-optimal arc, s_go seconds before its end.

    The net acceleration of the optimal arc is linear in time: u(τ) = u_f + u1 (τ − t_f).
    Integrating backwards from (r_f, v_f): v = v_f − u_f s + u1 s²/2,
    r = r_f − v_f s + u_f s²/2 − u1 s³/6. Γ follows from H(t_f) = 0:
    Γ = ½|u_f|² − ½|g|² − u1·v_f.
    """
    s = s_go
    v = tuple(v_f[i] - u_f[i] * s + u1[i] * s * s / 2 for i in range(3))
    r = tuple(r_f[i] - v_f[i] * s + u_f[i] * s * s / 2 - u1[i] * s**3 / 6 for i in range(3))
    a = tuple(u_f[i] - u1[i] * s - g[i] for i in range(3))
    gamma = 0.5 * _dot(u_f, u_f) - 0.5 * _dot(g, g) - _dot(u1, v_f)
    return r, v, a, gamma


# Approach-like optimal arc (documented case): 450 s to the Turn target 150 m above the site,
# ending with 1.63 m/s² of net braking (Γ = 0.02). It starts 144.7 km uprange at 7 km with
# 600 m/s: the paper's "about 450 s, the last 150 km". Thrust acceleration along it is
# 1.77 → 2.44 m/s², i.e. 580 → 620 N at 330 → 255 kg: inside the 460-636 N envelope.
APPROACH_S = 450.0
APPROACH_U_F = (-1.62, 0.0, 0.2)
APPROACH_U1 = ((600.0 - 1.62 * 450.0) / (450.0**2 / 2), 0.0,
               (0.2 * 450.0**2 / 2 + 150.0 - 7000.0) / (450.0**3 / 6))
TURN_TARGET = (0.0, 0.0, 150.0)


# --- quartic and optimality -----------------------------------------------------------------------


def test_quartic_reduces_to_dsouza_published_form():
    r, v = SINGLE_ROOT
    gamma = 0.1
    c = dsouza_quartic(r, v, G_FLAT, gamma=gamma)
    expected = (gamma + G_MOON**2 / 2, 0.0, -2 * _dot(v, v), -12 * _dot(r, v), -18 * _dot(r, r))
    assert c == pytest.approx(expected, rel=1e-14)


def test_quartic_is_hamiltonian_times_t4_and_h_is_dcost_dt():
    """P(t) = t⁴ H(t) for any t (general targets), and H = dJ/dt (finite differences)."""
    for r, v, r_f, v_f, gamma in _random_states(200, seed=11):
        c4, c3, c2, c1, c0 = dsouza_quartic(r, v, G_FLAT, r_f=r_f, v_f=v_f, gamma=gamma)
        for t in (3.0, 40.0, 250.0):
            p = c4 * t**4 + c3 * t**3 + c2 * t**2 + c1 * t + c0
            h, scale = _h_pontryagin(r, v, G_FLAT, t, r_f, v_f, gamma)
            assert p / t**4 == pytest.approx(h, abs=1e-12 * scale)
            assert dsouza_hamiltonian(r, v, G_FLAT, t, r_f=r_f, v_f=v_f, gamma=gamma) == (
                pytest.approx(h, abs=1e-12 * scale))
            dt = 1e-4 * t
            djdt = (dsouza_cost(r, v, G_FLAT, t + dt, r_f=r_f, v_f=v_f, gamma=gamma)
                    - dsouza_cost(r, v, G_FLAT, t - dt, r_f=r_f, v_f=v_f, gamma=gamma)) / (2 * dt)
            assert djdt == pytest.approx(h, abs=1e-6 * scale)


def test_chosen_root_satisfies_h_zero_and_is_the_global_cost_minimum():
    """Over 400 seeded states (half of them fast close approaches, many with 3 positive roots):
    H(t_go) = 0 to 1e-6 relative, and J(t_go) <= J(t) on a dense grid t ∈ [0.01, 30]·t_go."""
    n_multi = 0
    n_not_largest = 0
    k_grid = np.geomspace(0.01, 30.0, 3000)
    states = _random_states(200, seed=7) + _random_states(200, seed=8, fast_approach=True)
    for r, v, r_f, v_f, gamma in states:
        t_go = dsouza_tgo(r, v, G_FLAT, r_f=r_f, v_f=v_f, gamma=gamma)
        h, scale = _h_pontryagin(r, v, G_FLAT, t_go, r_f, v_f, gamma)
        assert abs(h) <= 1e-6 * scale
        roots = dsouza_positive_roots(r, v, G_FLAT, r_f=r_f, v_f=v_f, gamma=gamma)
        n_multi += len(roots) > 1
        n_not_largest += t_go != roots[-1]
        j_star = _cost_simpson(r, v, r_f, v_f, gamma, np.array([t_go]))[0]
        assert dsouza_cost(r, v, G_FLAT, t_go, r_f=r_f, v_f=v_f, gamma=gamma) == (
            pytest.approx(j_star, rel=1e-9))
        assert j_star <= _cost_simpson(r, v, r_f, v_f, gamma, k_grid * t_go).min() * (1 + 1e-12)
    # The sample really exercises the multi-root choice, including "cheapest is not largest".
    assert n_multi >= 40
    assert n_not_largest >= 5


@pytest.mark.parametrize("state, cheapest", [(MULTI_SMALL, 0), (MULTI_LARGE, 2)])
def test_three_root_states_pick_the_cost_minimum(state, cheapest):
    r, v = state
    gamma = 0.1
    roots = dsouza_positive_roots(r, v, G_FLAT, gamma=gamma)
    assert len(roots) == 3
    costs = [dsouza_cost(r, v, G_FLAT, t, gamma=gamma) for t in roots]
    for t in roots:
        h, scale = _h_pontryagin(r, v, G_FLAT, t, (0, 0, 0), (0, 0, 0), gamma)
        assert abs(h) <= 1e-9 * scale
    # The middle root is the cost maximum between the two minima (dJ/dt = H changes + → −).
    assert costs[1] > costs[0] and costs[1] > costs[2]
    t_go = dsouza_tgo(r, v, G_FLAT, gamma=gamma)
    assert t_go == roots[cheapest] == roots[int(np.argmin(costs))]


def test_branch_continuity_no_chatter_between_two_near_equal_minima():
    """Where the two cost minima swap order, re-solving from scratch would jump t_go by ~85 s
    between consecutive cycles; the guidance keeps its branch unless the gain beats the margin."""
    r = (-1800.0, 0.0, 500.0)

    def v_of(vx):
        return (vx, 0.0, -44.0)

    def j_small_minus_large(vx):
        roots = dsouza_positive_roots(r, v_of(vx), G_FLAT, gamma=0.1)
        assert len(roots) == 3
        return (dsouza_cost(r, v_of(vx), G_FLAT, roots[0], gamma=0.1)
                - dsouza_cost(r, v_of(vx), G_FLAT, roots[2], gamma=0.1))

    lo, hi = 139.0, 145.0  # small root cheaper at lo, large root cheaper at hi
    assert j_small_minus_large(lo) < 0.0 < j_small_minus_large(hi)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if j_small_minus_large(mid) < 0.0 else (lo, mid)
    va, vb = lo + 0.05, lo - 0.05  # large root cheaper at va, small root cheaper at vb
    roots_a = dsouza_positive_roots(r, v_of(va), G_FLAT, gamma=0.1)
    roots_b = dsouza_positive_roots(r, v_of(vb), G_FLAT, gamma=0.1)
    assert dsouza_tgo(r, v_of(va), G_FLAT, gamma=0.1) == roots_a[2]
    assert dsouza_tgo(r, v_of(vb), G_FLAT, gamma=0.1) == roots_b[0]
    assert abs(j_small_minus_large(vb)) < 0.01 * dsouza_cost(r, v_of(vb), G_FLAT, roots_b[2],
                                                            gamma=0.1)
    for margin, expected in ((0.01, roots_b[2]), (0.0, roots_b[0])):
        guid = DSouzaGuidance(DSouzaConfig(gamma=0.1, r_f=(0.0, 0.0, 0.0),
                                           branch_jump_rel=margin, **NO_LIMITS))
        assert guid.step(0.0, r, v_of(va), G_FLAT, 300.0).t_go_s == roots_a[2]
        assert guid.step(0.1, r, v_of(vb), G_FLAT, 300.0).t_go_s == expected


def test_single_root_reference_case():
    r, v = SINGLE_ROOT
    roots = dsouza_positive_roots(r, v, G_FLAT, gamma=0.1)
    assert len(roots) == 1
    assert dsouza_tgo(r, v, G_FLAT, gamma=0.1) == roots[0]
    # Γ matters only relative to g²/2 = 1.31 (reference: 116 → 107 s for Γ 0.01 → 1).
    assert dsouza_tgo(r, v, G_FLAT, gamma=0.01) > dsouza_tgo(r, v, G_FLAT, gamma=1.0)
    assert 100.0 < dsouza_tgo(r, v, G_FLAT, gamma=1.0) < dsouza_tgo(r, v, G_FLAT, gamma=0.01) < 120


@pytest.mark.parametrize("v_f", [(0.0, 0.0, 0.0), (0.5, -0.3, -1.0)])
def test_backward_constructed_optimal_arc_recovers_its_tgo_and_accel(v_f):
    """Independent of the quartic: every state on an optimal arc has t_go = time left on it."""
    for s_go in (450.0, 200.0, 30.0):
        r, v, a, gamma = _optimal_arc(s_go, APPROACH_U_F, APPROACH_U1, TURN_TARGET, v_f, G_FLAT)
        assert gamma >= 0.0
        t_go = dsouza_tgo(r, v, G_FLAT, r_f=TURN_TARGET, v_f=v_f, gamma=gamma)
        assert t_go == pytest.approx(s_go, rel=1e-9)
        a_law = dsouza_accel(r, v, G_FLAT, t_go, r_f=TURN_TARGET, v_f=v_f)
        assert a_law == pytest.approx(a, abs=1e-9)


def test_fallback_when_no_positive_root():
    # Γ = 0 and g = 0 while flying away: every quartic coefficient <= 0, no positive root
    # (coasting longer is always cheaper).
    r, v = (100.0, 0.0, 0.0), (10.0, 0.0, 0.0)
    assert dsouza_positive_roots(r, v, (0, 0, 0), gamma=0.0) == []
    assert dsouza_tgo(r, v, (0, 0, 0), gamma=0.0, t_go_fallback=42.0) == 42.0
    # Kinematic fallback: |Δr| over the mean of |v| and |v_f| = 100 m / 5 m/s.
    assert dsouza_tgo(r, v, (0, 0, 0), gamma=0.0) == pytest.approx(20.0)
    # At rest on the target.
    assert dsouza_tgo((1, 2, 3), (0, 0, 0), G_FLAT, r_f=(1, 2, 3), gamma=0.1) == 0.0
    # On the target but moving: P = t²(c4 t² + c2), single root sqrt(2|v|²/(Γ + g²/2)).
    t = dsouza_tgo((0, 0, 0), (10.0, 0, 0), G_FLAT, gamma=0.1)
    assert t == pytest.approx(math.sqrt(200.0 / (0.1 + G_MOON**2 / 2)), rel=1e-12)


def test_bad_inputs_tell_the_user():
    r, v = SINGLE_ROOT
    with pytest.raises(ValueError, match="gamma"):
        dsouza_tgo(r, v, G_FLAT, gamma=-1.0)
    with pytest.raises(ValueError, match="finite"):
        dsouza_tgo((math.nan, 0, 0), v, G_FLAT, gamma=0.1)
    with pytest.raises(ValueError, match="t_go"):
        dsouza_accel(r, v, G_FLAT, 0.0)
    guid = DSouzaGuidance()
    with pytest.raises(ValueError, match="mass"):
        guid.step(0.0, r, v, G_FLAT, 0.0)
    guid.step(1.0, r, v, G_FLAT, 300.0)
    with pytest.raises(ValueError, match="backwards"):
        guid.step(0.5, r, v, G_FLAT, 300.0)
    with pytest.raises(ValueError, match="thrust"):
        DSouzaConfig(thrust_min_n=700.0, thrust_max_n=636.0)


# --- closed loop, flat gravity --------------------------------------------------------------------


@pytest.mark.parametrize(
    "state, r_f, v_f",
    [
        (SINGLE_ROOT, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
        (MULTI_SMALL, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
        (MULTI_LARGE, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
        (SINGLE_ROOT, (30.0, -20.0, 150.0), (0.5, 0.0, -1.0)),
    ],
)
def test_closed_loop_flat_gravity_tgo_consistent_and_terminal_miss_small(state, r_f, v_f):
    r0, v0 = state
    cfg = DSouzaConfig(gamma=0.1, r_f=r_f, v_f=v_f, **NO_LIMITS)
    r, v, _, hist = _fly(DSouzaGuidance(cfg), r0, v0, _flat, 300.0, use_gate=False)
    t_f0 = hist[0][0] + hist[0][1].t_go_s
    resolved = [(t, out.t_go_s) for t, out, *_ in hist[:-1] if not out.t_go_frozen]
    assert len(resolved) > 200  # the drift check covers a real stretch of re-solving
    drift = max(abs(t + tg - t_f0) for t, tg in resolved) / t_f0
    assert drift < 1e-3
    # The miss is taken exactly at the counted-down t_go = 0 (last entry: end of flight).
    assert hist[-1][0] == pytest.approx(t_f0, abs=0.05)
    assert _norm(_sub(r, r_f)) < 1.0
    assert _norm(_sub(v, v_f)) < 1.0


# --- thrust conversion, freeze, Turn gate ---------------------------------------------------------


def test_envelope_default_is_main_engine_plus_eight_rcts():
    assert main_engine_plus_rct_limits() == (460.0, 636.0)
    assert main_engine_plus_rct_limits(main_engine_on=False) == (0.0, 176.0)
    cfg = DSouzaConfig()
    assert (cfg.thrust_min_n, cfg.thrust_max_n) == (460.0, 636.0)


def test_thrust_is_mass_times_accel_and_clipped_vertical_first():
    r, v = SINGLE_ROOT
    t_go = dsouza_tgo(r, v, G_FLAT, gamma=0.1)
    a_req = dsouza_accel(r, v, G_FLAT, t_go)
    a_mag = _norm(a_req)
    u = tuple(x / a_mag for x in a_req)

    def step(mass, t_min, t_max):
        cfg = DSouzaConfig(gamma=0.1, r_f=(0, 0, 0), thrust_min_n=t_min, thrust_max_n=t_max,
                           cycle_s=0.0)  # no hold compensation: a_req is the bare law
        return DSouzaGuidance(cfg).step(0.0, r, v, G_FLAT, mass)

    # Inside the envelope: T = m |a|, the command is the law.
    out = step(300.0, 0.0, 1e6)
    assert out.t_go_s == t_go
    assert out.thrust_cmd_n == pytest.approx(300.0 * a_mag, rel=1e-12)
    assert out.accel_cmd == pytest.approx(a_req, rel=1e-12)
    assert out.accel_req == pytest.approx(a_req, rel=1e-12)
    assert not out.saturated
    assert out.thrust_dir_unit == pytest.approx(u, rel=1e-12)
    # a = T/m: twice the mass, twice the thrust.
    assert step(600.0, 0.0, 1e6).thrust_cmd_n == pytest.approx(2 * out.thrust_cmd_n, rel=1e-12)
    # Above T_max: T_max, delivered acceleration T_max / m, the vertical demand first (it fits
    # here), the rest along the demanded horizontal direction.
    hi = step(300.0, 0.0, 0.97 * out.thrust_cmd_n)
    assert hi.saturated and hi.thrust_cmd_n == 0.97 * out.thrust_cmd_n
    a_max = hi.thrust_cmd_n / 300.0
    assert _norm(hi.accel_cmd) == pytest.approx(a_max, rel=1e-12)
    assert hi.accel_req == pytest.approx(a_req, rel=1e-12)
    assert 0.0 < a_req[2] < a_max
    assert hi.accel_cmd[2] == pytest.approx(a_req[2], rel=1e-12)
    h_req, h_cmd = a_req[:2], hi.accel_cmd[:2]
    assert math.hypot(*h_cmd) == pytest.approx(math.sqrt(a_max**2 - a_req[2] ** 2), rel=1e-12)
    assert h_cmd[0] * h_req[1] - h_cmd[1] * h_req[0] == pytest.approx(0.0, abs=1e-12)
    assert h_cmd[0] * h_req[0] + h_cmd[1] * h_req[1] > 0.0
    assert hi.thrust_dir_unit == pytest.approx(tuple(x / a_max for x in hi.accel_cmd),
                                               rel=1e-12)
    # Not even the vertical demand fits: all of T_max straight up.
    top = step(300.0, 0.0, 0.5 * 300.0 * a_req[2])
    assert top.thrust_dir_unit == pytest.approx((0.0, 0.0, 1.0), abs=1e-12)
    # Below T_min (main engine steadily on): raised to T_min.
    lo = step(300.0, 2 * out.thrust_cmd_n, 1e6)
    assert lo.saturated and lo.thrust_cmd_n == 2 * out.thrust_cmd_n
    assert _norm(lo.accel_cmd) == pytest.approx(2 * a_mag, rel=1e-12)


def test_saturated_approach_keeps_its_height_and_reaches_the_turn_gate():
    """150 km out at 9 km, 800 m/s, 357 kg, flat gravity, T_max 860 N: the law asks for more
    than T_max for most of the flight. Meeting the vertical demand first, the closed loop never
    descends below the 150 m target height and reaches the Turn gate within 5 m of the target at
    ≤ 2 m/s. (Scaling the whole demand down instead, as before, gave up height: the same case
    hit the 100 m floor 11 km short at 223 m/s: the Monte Carlo's two crashes in 83 runs.)"""
    g = DSouzaGuidance(DSouzaConfig(thrust_max_n=860.0))
    r, v, _m, hist = _fly(g, (0.0, -150_000.0, 9_000.0), (0.0, 800.0, -20.0), _flat, 357.0,
                          use_gate=True, t_max=2000.0)
    saturated = sum(1 for h in hist if h[1] is not None and h[1].saturated)
    assert saturated > 0.6 * len(hist)
    assert min(h[2][2] for h in hist) >= 150.0 - 1.0
    assert _norm(_sub(r, (0.0, 0.0, 150.0))) < 5.0
    assert _norm(v) <= 2.0 + 1e-9


def test_tgo_freezes_below_threshold_counts_down_and_holds_the_last_command():
    r, v = SINGLE_ROOT
    t_go0 = dsouza_tgo(r, v, G_FLAT, gamma=0.1)
    cfg = DSouzaConfig(gamma=0.1, r_f=(0, 0, 0), t_go_freeze_s=t_go0 + 1.0, t_go_hold_s=0.5)
    guid = DSouzaGuidance(cfg)
    out0 = guid.step(10.0, r, v, G_FLAT, 300.0)
    assert out0.t_go_frozen and guid.frozen and out0.t_go_s == t_go0
    # Frozen: t_go follows the clock whatever the state says.
    out1 = guid.step(15.0, (0.0, 0.0, 5000.0), (0.0, 0.0, 0.0), G_FLAT, 300.0)
    assert out1.t_go_s == pytest.approx(t_go0 - 5.0, abs=1e-12)
    # Below t_go_hold_s the law (singular at 0) is not evaluated: the last command is held.
    t_near = 10.0 + t_go0 - 0.6
    a_near = guid.step(t_near, (1.0, 0.0, 1.0), (-1.0, 0.0, -1.0), G_FLAT, 300.0).accel_req
    held = guid.step(t_near + 0.3, (50.0, 0.0, 50.0), (9.0, 0.0, 9.0), G_FLAT, 300.0)
    assert held.accel_req == a_near
    late = guid.step(10.0 + t_go0 + 5.0, (50.0, 0.0, 50.0), (9.0, 0.0, 9.0), G_FLAT, 300.0)
    assert late.t_go_s == 0.0 and late.accel_req == a_near
    # A retarget (ground command) re-solves from scratch.
    guid.retarget((0.0, 0.0, 150.0))
    assert not guid.frozen
    assert guid.target == ((0.0, 0.0, 150.0), (0.0, 0.0, 0.0))


def test_turn_predicate_fires_at_the_thresholds():
    gate = TurnGate(speed_mps=2.0, t_go_s=1.0, altitude_max_m=250.0, altitude_floor_m=100.0)
    guid = DSouzaGuidance(DSouzaConfig(turn=gate))
    f = guid.should_transition
    assert f(2.0, 30.0, 150.0)  # speed at threshold
    assert not f(2.01, 30.0, 150.0)
    assert f(40.0, 1.0, 150.0)  # t_go at threshold
    assert not f(40.0, 1.01, 150.0)
    assert f(1.0, 0.5, 250.0) and not f(1.0, 0.5, 250.1)  # never above the gate window
    assert f(80.0, 60.0, 100.0)  # floor: unconditional
    assert not f(80.0, 60.0, 100.1)
    # Defaults: near 150 m, as in the paper.
    d = DSouzaConfig().turn
    assert d.altitude_floor_m < 150.0 < d.altitude_max_m


# --- realistic Approach ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "dr, dv",
    [((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), ((1000.0, -500.0, 300.0), (10.0, 5.0, -3.0))],
)
def test_approach_450s_150km_spherical_moon_thrust_limits_reaches_turn_gate(dr, dv):
    """Documented Approach case (APPROACH_* above) with inherited errors of 1 km and 10 m/s,
    flown in point-mass spherical gravity recomputed at the vehicle each cycle, TIGER thrust
    envelope 460-636 N, 330 kg at Approach entry burning at Isp_eff 307.7 s."""
    r_arc, v_arc, _, gamma = _optimal_arc(APPROACH_S, APPROACH_U_F, APPROACH_U1, TURN_TARGET,
                                          (0.0, 0.0, 0.0), G_FLAT)
    assert r_arc == pytest.approx((-144675.0, 0.0, 7000.0), abs=1e-6)
    assert _norm(v_arc) == pytest.approx(600.0, abs=0.01)
    r0 = tuple(r_arc[i] + dr[i] for i in range(3))
    v0 = tuple(v_arc[i] + dv[i] for i in range(3))
    guid = DSouzaGuidance(DSouzaConfig(gamma=gamma))  # default target: 150 m above the site
    # Dynamics at 20 Hz (2 RK4 substeps per guidance cycle): the field is smooth and the
    # thrust constant over a cycle, so this is ample and keeps the 450 s flight cheap.
    r, v, mass, hist = _fly(guid, r0, v0, _spherical, 330.0, use_gate=True, n_sub=2)
    t_end = hist[-1][0]
    assert 430.0 < t_end < 470.0
    assert r[2] == pytest.approx(150.0, abs=5.0)  # the Turn starts near 150 m ...
    assert _norm(v) <= 2.0  # ... with near-zero terrain-relative speed
    assert math.hypot(r[0], r[1]) < 5.0  # over the site
    thrusts = [out.thrust_cmd_n for _, out, *_ in hist]
    assert min(thrusts) >= 460.0 and max(thrusts) <= 636.0
    assert sum(out.saturated for _, out, *_ in hist) / len(hist) < 0.05
    assert 320.0 > mass > 200.0


# --- Apollo ---------------------------------------------------------------------------------------

# A P64-like target quartic (x downrange, z up): aim point 20 m short of and 150 m above the
# site; 120 s before it the vehicle is 2.3 km uprange at 1 km with 57 m/s.
AP_R_T = (-20.0, 0.0, 150.0)
AP_V_T = (2.0, 0.0, -1.0)
AP_A_T = (-0.2, 0.0, 0.1)
AP_J_T = (-0.004, 0.0, 0.0006)
AP_S_T = (-0.0002, 0.0, 0.00002)


def _apollo_ref(t_go):
    tt = -t_go  # Klumpp's TTF
    r = tuple(AP_R_T[i] + AP_V_T[i] * tt + AP_A_T[i] * tt**2 / 2 + AP_J_T[i] * tt**3 / 6
              + AP_S_T[i] * tt**4 / 24 for i in range(3))
    v = tuple(AP_V_T[i] + AP_A_T[i] * tt + AP_J_T[i] * tt**2 / 2 + AP_S_T[i] * tt**3 / 6
              for i in range(3))
    a = tuple(AP_A_T[i] + AP_J_T[i] * tt + AP_S_T[i] * tt**2 / 2 for i in range(3))
    return r, v, a


def test_apollo_tgo_and_accel_on_the_target_quartic():
    for t_go in (120.0, 60.0, 2.0):
        r, v, a = _apollo_ref(t_go)
        t_solved = apollo_tgo(r, v, r_T=AP_R_T, v_T=AP_V_T, a_T=AP_A_T, j_T=AP_J_T,
                              downrange_unit=(1.0, 0.0, 0.0))
        assert t_solved == pytest.approx(t_go, rel=1e-9)
        a_thr = apollo_accel(r, v, G_FLAT, t_go, r_T=AP_R_T, v_T=AP_V_T, a_T=AP_A_T)
        assert tuple(a_thr[i] + G_FLAT[i] for i in range(3)) == pytest.approx(a, abs=1e-9)


def test_apollo_closed_loop_stays_on_the_quartic_to_tgo_2s():
    t_go = 120.0
    r, v, _ = _apollo_ref(t_go)
    while t_go > 2.0 + 1e-9:
        a = apollo_accel(r, v, G_FLAT, t_go, r_T=AP_R_T, v_T=AP_V_T, a_T=AP_A_T)
        for _ in range(10):
            r, v = _rk4(r, v, a, 0.01, _flat)
        t_go -= 0.1
    r_ref, v_ref, _ = _apollo_ref(2.0)
    assert _norm(_sub(r, r_ref)) < 0.5
    assert _norm(_sub(v, v_ref)) < 0.1
