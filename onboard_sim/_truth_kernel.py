"""Compiled core of the truth physics (numba): thrusters, main engine, slosh, RK4, one burst.

The truth models (:mod:`.actuators`, :mod:`.slosh`, :mod:`.dynamics`, :class:`.vehicle.Vehicle`)
keep their Python classes, state and APIs; their per-step arithmetic is here, once, compiled.
:func:`advance` runs many physics steps of the vehicle in one call (what makes a Monte Carlo run
cheap: the 10 steps between two flight-software cycles cost one call instead of ~200 Python
function calls each); the single-step methods of the classes call the same functions.

Every function performs the floating-point operations of the Python code it replaced in the same
order (no fastmath, no reassociation), so a run is the same, bit for bit, compiled or not.

Arrays are float64 unless said; "inout" arrays are updated in place.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# --- vehicle scalars (float64 array ``vs``) ---------------------------------------------------
PROP = 0          # propellant, kg
MASS = 1          # total mass, kg
UNAPPLIED = 2     # propellant used since the last mass-properties update, kg
PEAK = 3          # peak |specific force| component since the last IMU sample, m/s²
DVB = 4           # 4..6 specific-force Δv since the last IMU sample, body axes, m/s
DVI = 7           # 7..9 accumulated non-gravitational Δv, frame I, m/s
WDOT = 10         # 10..12 body angular acceleration of the latest step, rad/s²
FORCE = 13        # 13..15 thruster + engine force of the latest step, body axes, N
SLOSH_T = 16      # 16..18 slosh torque of the latest step, N m
ME_THRUST = 19    # main-engine mean thrust of the latest step, N
MU = 20           # central gravitational parameter of the RK4 gravity, m³/s²
HELD_G = 21       # 21..23 held gravity perturbation, frame I, m/s²
ME_MDOT = 24      # main-engine mass flow at steady thrust, kg/s
ME_THRUST_N = 25  # main-engine steady thrust, N
N_VS = 26

# --- vehicle integers and flags (int64 array ``vi``) ------------------------------------------
PROP_AVAIL = 0    # thrusters have propellant
SLOSH_LIVE = 1    # slosh still moving after thrust ended
ON_MASK = 2       # RCT on-mask of the latest step
ME_LIVE = 3       # main engine needs stepping (commanded, burning, tailing off)
ME_VALVE = 4      # main-engine valve open (after the latency)
ME_STUCK = 5
ME_FAILED = 6
GG_ON = 7         # gravity-gradient torque modelled
HAS_SLOSH = 8
HAS_HELD_G = 9
HELD_UNTIL = 10   # the held perturbation is valid for steps starting before this time, ns
CONTACT_UNTIL = 11  # stop after a step ending at or after this time (contact check), ns
LAST_MASS_NS = 12   # time of the last mass-properties update, ns
MASS_EVERY_NS = 13  # least time between mass-properties updates, ns
PULSE_MODEL = 14
SCHED_START = 15  # RCT schedule: time of sub-step 0, ns
SCHED_SUB = 16    # RCT schedule: sub-step length, ns
PEND_NEXT = 17    # main engine: index of the next pending valve change
MASS_UPDATES = 18  # mass-properties updates done by the burst
N_VI = 19

INT64_MAX = np.iinfo(np.int64).max
XI1 = 1.8412
"""First root of J1' (first antisymmetric slosh mode of an upright cylinder)."""


@njit(cache=True)
def mass_properties(dry_m, dry_cm, dry_J, density, radius, bottom, loads, J_out):
    """Total mass, CoM and inertia about it (model: :func:`.mass_properties.mass_properties`).

    Args:
        dry_m: Dry mass, kg. dry_cm: (3,) dry CoM, m. dry_J: (3, 3) dry inertia, kg m².
        density, radius: (n,) tank liquid density kg/m³ and inner radius m.
        bottom: (n, 3) tank bottom centres, m. loads: (n,) liquid per tank, kg.
        J_out: (3, 3) out: inertia about the CoM, body axes, kg m².

    Returns:
        (total mass kg, cx, cy, cz m).
    """
    n = loads.shape[0]
    # point masses with their central inertia (xx, yy, zz, xy, xz, yz); row 0 the dry body
    bm = np.empty(n + 1)
    bp = np.empty((n + 1, 3))
    bj = np.zeros((n + 1, 6))
    bm[0] = dry_m
    bp[0, 0], bp[0, 1], bp[0, 2] = dry_cm[0], dry_cm[1], dry_cm[2]
    bj[0, 0], bj[0, 1], bj[0, 2] = dry_J[0, 0], dry_J[1, 1], dry_J[2, 2]
    bj[0, 3], bj[0, 4], bj[0, 5] = dry_J[0, 1], dry_J[0, 2], dry_J[1, 2]
    nb = 1
    for i in range(n):
        m = loads[i]
        if m <= 0.0:
            continue
        r2 = radius[i] ** 2
        h = m / (density[i] * math.pi * r2)
        it = m * (3.0 * r2 + h * h) / 12.0
        bm[nb] = m
        bp[nb, 0], bp[nb, 1], bp[nb, 2] = bottom[i, 0], bottom[i, 1], bottom[i, 2] + 0.5 * h
        bj[nb, 0], bj[nb, 1], bj[nb, 2] = it, it, 0.5 * m * r2
        nb += 1
    mt = 0.0
    for b in range(nb):
        mt += bm[b]
    sx = sy = sz = 0.0
    for b in range(nb):
        sx += bm[b] * bp[b, 0]
    for b in range(nb):
        sy += bm[b] * bp[b, 1]
    for b in range(nb):
        sz += bm[b] * bp[b, 2]
    cx, cy, cz = sx / mt, sy / mt, sz / mt
    ixx = iyy = izz = ixy = ixz = iyz = 0.0
    for b in range(nb):
        m = bm[b]
        dx, dy, dz = bp[b, 0] - cx, bp[b, 1] - cy, bp[b, 2] - cz
        ixx += bj[b, 0] + m * (dy * dy + dz * dz)
        iyy += bj[b, 1] + m * (dx * dx + dz * dz)
        izz += bj[b, 2] + m * (dx * dx + dy * dy)
        ixy += bj[b, 3] - m * dx * dy
        ixz += bj[b, 4] - m * dx * dz
        iyz += bj[b, 5] - m * dy * dz
    J_out[0, 0], J_out[0, 1], J_out[0, 2] = ixx, ixy, ixz
    J_out[1, 0], J_out[1, 1], J_out[1, 2] = ixy, iyy, iyz
    J_out[2, 0], J_out[2, 1], J_out[2, 2] = ixz, iyz, izz
    return mt, cx, cy, cz


@njit(cache=True)
def inv3(m, out):
    """Inverse of the (3, 3) matrix ``m`` into ``out`` (see :func:`.frames.inv3`); False if
    |det| < 1e-12 (``out`` untouched)."""
    a, b, c = m[0, 0], m[0, 1], m[0, 2]
    d, e, f = m[1, 0], m[1, 1], m[1, 2]
    g, h, i = m[2, 0], m[2, 1], m[2, 2]
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    if abs(det) < 1e-12:
        return False
    out[0, 0], out[0, 1], out[0, 2] = (e * i - f * h) / det, (c * h - b * i) / det, \
        (b * f - c * e) / det
    out[1, 0], out[1, 1], out[1, 2] = (f * g - d * i) / det, (a * i - c * g) / det, \
        (c * d - a * f) / det
    out[2, 0], out[2, 1], out[2, 2] = (d * h - e * g) / det, (b * g - a * h) / det, \
        (a * e - b * d) / det
    return True


@njit(cache=True)
def slosh_loads(loads, density, radius, bottom, sigma, mass, pos, kgeo, acap):
    """Slosh mass, neutral position and frequency coefficients from the tank loads (in place;
    model: :meth:`.slosh.SloshModel.set_loads`)."""
    for i in range(loads.shape[0]):
        R = radius[i]
        m = loads[i]
        if m <= 1e-6:
            mass[i] = 0.0
            kgeo[i] = 0.0
            continue
        h = m / (density[i] * math.pi * R ** 2)
        th = math.tanh(XI1 * h / R)
        mass[i] = m * 2.0 * R / (XI1 * (XI1 * XI1 - 1.0) * h) * th
        kgeo[i] = XI1 / R * th
        acap[i] = sigma[i] * XI1 * XI1 / (density[i] * R * R)
        depth = R / XI1 * th
        pos[i, 0], pos[i, 1], pos[i, 2] = bottom[i, 0], bottom[i, 1], bottom[i, 2] + h - depth


@njit(cache=True)
def pulse_g(t: float, a: float, tau: float) -> float:
    """∫0^t (1 − a e^{−u/τ}) du: equivalent full-thrust time of a pulse's first t seconds, s."""
    if t > 30.0 * tau:
        return t - a * tau
    return t - a * tau * (1.0 - math.exp(-t / tau))


@njit(cache=True)
def thruster_torques(pos, cx, cy, cz, force, out):
    """``out[j] = (pos[j] − c) × force[j]``: (n, 3) torques about the CoM c, N m (in place)."""
    for j in range(pos.shape[0]):
        ax, ay, az = pos[j, 0] - cx, pos[j, 1] - cy, pos[j, 2] - cz
        fx, fy, fz = force[j, 0], force[j, 1], force[j, 2]
        out[j, 0] = ay * fz - az * fy
        out[j, 1] = az * fx - ax * fz
        out[j, 2] = ax * fy - ay * fx


@njit(cache=True)
def rct_outputs(k, dt_ns, prop_avail, pulse_model, sched_j, sched_f, sched_off, failed, stuck,
                min_on, loss, tau, force, torque, mdot, pulse_t, full):
    """Force, torque, flow and on-mask of the RCTs over sub-step ``k`` of the schedule.

    Args:
        k: Sub-step index (outside the schedule: nothing commanded). dt_ns: Step length, ns.
        sched_j, sched_f: (E,) int64 thruster index and on-fraction of every commanded entry,
            sub-step after sub-step, in the order commanded; sched_off: (K + 1,) int64, the
            entries of sub-step k are ``sched_off[k]:sched_off[k + 1]``.
        failed, stuck: (n,) bool truth failure flags.
        min_on, loss, tau: (n,) pulse model per thruster (s, -, s).
        force, torque: (n, 3) force and torque about the CoM at full thrust, N, N m.
        mdot: (n,) flow at full thrust, kg/s.
        pulse_t: (n,) inout time since each valve opened, s. full: (n,) bool inout.

    Returns:
        (fx, fy, fz, tx, ty, tz, mass flow kg/s, on-mask).
    """
    n = full.shape[0]
    if not prop_avail:
        for j in range(n):
            full[j] = False
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0
    if 0 <= k < sched_off.shape[0] - 1:
        e0, e1 = sched_off[k], sched_off[k + 1]
    else:
        e0 = e1 = 0
    any_stuck = False
    for j in range(n):
        if stuck[j]:
            any_stuck = True
    if e0 == e1 and not any_stuck:
        for j in range(n):
            full[j] = False
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0
    fx = fy = fz = tx = ty = tz = md = 0.0
    mask = 0
    dt = dt_ns * 1e-9
    inv_dt = 1.0 / dt
    fired_full = 0
    for e in range(e0, e1):
        j = sched_j[e]
        frac = sched_f[e]
        if failed[j] or stuck[j]:
            continue
        if pulse_model:
            on = frac * dt
            t0 = pulse_t[j] if full[j] else 0.0
            if t0 == 0.0 and on < min_on[j]:
                on = min_on[j] if min_on[j] <= dt else dt
            kf = (pulse_g(t0 + on, loss[j], tau[j]) - pulse_g(t0, loss[j], tau[j])) * inv_dt
            km = on * inv_dt
            pulse_t[j] = t0 + on
            if km >= 1.0 - 1e-9:
                fired_full |= 1 << j
        else:
            kf = km = frac
        fx += kf * force[j, 0]
        fy += kf * force[j, 1]
        fz += kf * force[j, 2]
        tx += kf * torque[j, 0]
        ty += kf * torque[j, 1]
        tz += kf * torque[j, 2]
        md += km * mdot[j]
        mask |= 1 << j
    for j in range(n):
        full[j] = (fired_full >> j) & 1 == 1
    for j in range(n):
        if stuck[j] and not failed[j]:
            fx += force[j, 0]
            fy += force[j, 1]
            fz += force[j, 2]
            tx += torque[j, 0]
            ty += torque[j, 1]
            tz += torque[j, 2]
            md += mdot[j]
            mask |= 1 << j
    return fx, fy, fz, tx, ty, tz, md, mask


@njit(cache=True)
def engine_response(u, x, mats, dt_s):
    """One exact step of the main engine's thrust response with the valve ``u`` held.

    Args:
        u: Valve, 1.0 open or 0.0 closed.
        x: (3,) inout response state [x1, x1', x3].
        mats: (2, 4, 5) transition rows [Φ | Γ], index 0 decay, 1 rise.
        dt_s: Step, s.

    Returns:
        (mean output fraction over the step ≥ 0, burning: False once fully decayed).
    """
    if u == 0.0 and abs(x[0]) < 1e-9 and abs(x[1]) < 1e-9 and abs(x[2]) < 1e-9:
        x[0] = x[1] = x[2] = 0.0
        return 0.0, False
    m = 1 if u else 0
    x0, x1, x2 = x[0], x[1], x[2]
    n0 = mats[m, 0, 0] * x0 + mats[m, 0, 1] * x1 + mats[m, 0, 2] * x2 + mats[m, 0, 4] * u
    n1 = mats[m, 1, 0] * x0 + mats[m, 1, 1] * x1 + mats[m, 1, 2] * x2 + mats[m, 1, 4] * u
    n2 = mats[m, 2, 0] * x0 + mats[m, 2, 1] * x1 + mats[m, 2, 2] * x2 + mats[m, 2, 4] * u
    q = mats[m, 3, 0] * x0 + mats[m, 3, 1] * x1 + mats[m, 3, 2] * x2 + mats[m, 3, 4] * u
    x[0] = n0
    x[1] = n1
    x[2] = n2
    r = q / dt_s
    return (r if r > 0.0 else 0.0), True  # no negative thrust


@njit(cache=True)
def slosh_step(dt_s, fx, fy, fz, wx, wy, wz, cx, cy, cz, mass, pos, kgeo, acap, smax, zeta, s, v):
    """Advance every tank's slosh mass one step (model: :class:`.slosh.SloshModel`).

    Args:
        dt_s: Step, s. fx..fz: specific force, body axes, m/s². wx..wz: ω̇, rad/s².
        cx..cz: CoM, structural frame, m. mass: (n,) slosh masses, kg (0: empty tank).
        pos: (n, 3) neutral positions, m. kgeo, acap, smax, zeta: (n,) mode coefficients.
        s, v: (n, 2) inout lateral displacement (m) and rate (m/s).

    Returns:
        (tx, ty, tz torque on the rigid body about the CoM N m, Σ m1 sx, Σ m1 sy kg m).
    """
    tx = ty = tz = 0.0
    mx = my = 0.0
    fzp = fz if fz > 0.0 else 0.0
    for i in range(mass.shape[0]):
        m1 = mass[i]
        if m1 == 0.0:
            continue
        px, py, pz = pos[i, 0] - cx, pos[i, 1] - cy, pos[i, 2] - cz
        ax = fx + (wy * pz - wz * py)
        ay = fy + (wz * px - wx * pz)
        om2 = kgeo[i] * (fzp + acap[i])
        om = math.sqrt(om2)
        c = 2.0 * zeta[i] * om
        accx = -ax - om2 * s[i, 0] - c * v[i, 0]
        accy = -ay - om2 * s[i, 1] - c * v[i, 1]
        v[i, 0] += accx * dt_s
        v[i, 1] += accy * dt_s
        s[i, 0] += v[i, 0] * dt_s
        s[i, 1] += v[i, 1] * dt_s
        lim = smax[i]
        r2 = s[i, 0] * s[i, 0] + s[i, 1] * s[i, 1]
        if r2 > lim * lim:  # inelastic stop at the linear model's limit
            kk = lim / math.sqrt(r2)
            s[i, 0] *= kk
            s[i, 1] *= kk
            radial = (v[i, 0] * s[i, 0] + v[i, 1] * s[i, 1]) / (lim * lim)
            if radial > 0.0:
                v[i, 0] -= radial * s[i, 0]
                v[i, 1] -= radial * s[i, 1]
        Fx, Fy = -m1 * accx, -m1 * accy
        tx += -pz * Fy
        ty += pz * Fx
        tz += px * Fy - py * Fx
        mx += m1 * s[i, 0]
        my += m1 * s[i, 1]
    return tx, ty, tz, mx, my


@njit(cache=True)
def slosh_active(s, v):
    """True when any slosh mass is displaced or moving by more than 1 µm or 1 µm/s."""
    for i in range(s.shape[0]):
        if (abs(s[i, 0]) > 1e-6 or abs(s[i, 1]) > 1e-6 or abs(v[i, 0]) > 1e-6
                or abs(v[i, 1]) > 1e-6):
            return True
    return False


@njit(cache=True)
def rotate(w, x, y, z, vx, vy, vz):
    """``R(q) v`` for q = (w, x, y, z): see :func:`.frames.rotate` (same operations)."""
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (vx + w * tx + (y * tz - z * ty), vy + w * ty + (z * tx - x * tz),
            vz + w * tz + (x * ty - y * tx))


@njit(cache=True)
def gravity_gradient(rx, ry, rz, qw, qx, qy, qz, mu, J):
    """Gravity-gradient torque ``3 μ/|r|⁵ r_B × (J r_B)``, body axes, N m (J: (3, 3))."""
    b0, b1, b2 = rotate(qw, -qx, -qy, -qz, rx, ry, rz)
    r2 = b0 * b0 + b1 * b1 + b2 * b2
    k = 3.0 * mu / (r2 * r2 * math.sqrt(r2))
    jx = J[0, 0] * b0 + J[0, 1] * b1 + J[0, 2] * b2
    jy = J[1, 0] * b0 + J[1, 1] * b1 + J[1, 2] * b2
    jz = J[2, 0] * b0 + J[2, 1] * b1 + J[2, 2] * b2
    return k * (b1 * jz - b2 * jy), k * (b2 * jx - b0 * jz), k * (b0 * jy - b1 * jx)


@njit(cache=True)
def _rot_deriv(qw, qx, qy, qz, p, q, r, tx, ty, tz, J, Ji):
    hx = J[0, 0] * p + J[0, 1] * q + J[0, 2] * r
    hy = J[1, 0] * p + J[1, 1] * q + J[1, 2] * r
    hz = J[2, 0] * p + J[2, 1] * q + J[2, 2] * r
    mx = tx - (q * hz - r * hy)  # τ − ω × Jω
    my = ty - (r * hx - p * hz)
    mz = tz - (p * hy - q * hx)
    return (0.5 * (-qx * p - qy * q - qz * r), 0.5 * (qw * p + qy * r - qz * q),
            0.5 * (qw * q + qz * p - qx * r), 0.5 * (qw * r + qx * q - qy * p),
            Ji[0, 0] * mx + Ji[0, 1] * my + Ji[0, 2] * mz,
            Ji[1, 0] * mx + Ji[1, 1] * my + Ji[1, 2] * mz,
            Ji[2, 0] * mx + Ji[2, 1] * my + Ji[2, 2] * mz)


@njit(cache=True)
def rk4_rotational(a0, a1, a2, a3, b0, b1, b2, dt_s, tx, ty, tz, J, Ji):
    """One RK4 step of attitude kinematics and Euler's equations, torque held.

    Args:
        a0..a3: q_BI (w-first). b0..b2: ω, rad/s. dt_s: Step, s. tx..tz: torque, N m.
        J, Ji: (3, 3) inertia about the CoM and its inverse, body axes.

    Returns:
        (qw, qx, qy, qz renormalised, p, q, r).
    """
    h, h2 = dt_s, 0.5 * dt_s
    k1 = _rot_deriv(a0, a1, a2, a3, b0, b1, b2, tx, ty, tz, J, Ji)
    k2 = _rot_deriv(a0 + h2 * k1[0], a1 + h2 * k1[1], a2 + h2 * k1[2], a3 + h2 * k1[3],
                    b0 + h2 * k1[4], b1 + h2 * k1[5], b2 + h2 * k1[6], tx, ty, tz, J, Ji)
    k3 = _rot_deriv(a0 + h2 * k2[0], a1 + h2 * k2[1], a2 + h2 * k2[2], a3 + h2 * k2[3],
                    b0 + h2 * k2[4], b1 + h2 * k2[5], b2 + h2 * k2[6], tx, ty, tz, J, Ji)
    k4 = _rot_deriv(a0 + h * k3[0], a1 + h * k3[1], a2 + h * k3[2], a3 + h * k3[3],
                    b0 + h * k3[4], b1 + h * k3[5], b2 + h * k3[6], tx, ty, tz, J, Ji)
    h6 = h / 6.0
    qw = a0 + h6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0])
    qx = a1 + h6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1])
    qy = a2 + h6 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2])
    qz = a3 + h6 * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3])
    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    return (qw / n, qx / n, qy / n, qz / n,
            b0 + h6 * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4]),
            b1 + h6 * (k1[5] + 2.0 * (k2[5] + k3[5]) + k4[5]),
            b2 + h6 * (k1[6] + 2.0 * (k2[6] + k3[6]) + k4[6]))


@njit(cache=True)
def _point_mass(mu, x, y, z):
    r2 = x * x + y * y + z * z
    k = -mu / (r2 * math.sqrt(r2))
    return k * x, k * y, k * z


@njit(cache=True)
def rk4_point_mass(x, y, z, u, w, s, dt_s, mu, ex, ey, ez):
    """One RK4 step of the orbit in two-body gravity ``μ`` with ``e`` held (m/s², frame I).

    Returns:
        (x, y, z m, u, w, s m/s) at the end of the step.
    """
    h, h2 = dt_s, 0.5 * dt_s
    a1 = _point_mass(mu, x, y, z)
    x2, y2, z2 = x + h2 * u, y + h2 * w, z + h2 * s
    u2, w2, s2 = u + h2 * (a1[0] + ex), w + h2 * (a1[1] + ey), s + h2 * (a1[2] + ez)
    a2 = _point_mass(mu, x2, y2, z2)
    x3, y3, z3 = x + h2 * u2, y + h2 * w2, z + h2 * s2
    u3, w3, s3 = u + h2 * (a2[0] + ex), w + h2 * (a2[1] + ey), s + h2 * (a2[2] + ez)
    a3 = _point_mass(mu, x3, y3, z3)
    x4, y4, z4 = x + h * u3, y + h * w3, z + h * s3
    u4, w4, s4 = u + h * (a3[0] + ex), w + h * (a3[1] + ey), s + h * (a3[2] + ez)
    a4 = _point_mass(mu, x4, y4, z4)
    h6 = h / 6.0
    return (x + h6 * (u + 2.0 * (u2 + u3) + u4), y + h6 * (w + 2.0 * (w2 + w3) + w4),
            z + h6 * (s + 2.0 * (s2 + s3) + s4),
            u + h6 * (a1[0] + 2.0 * (a2[0] + a3[0]) + a4[0] + 6.0 * ex),
            w + h6 * (a1[1] + 2.0 * (a2[1] + a3[1]) + a4[1] + 6.0 * ey),
            s + h6 * (a1[2] + 2.0 * (a2[2] + a3[2]) + a4[2] + 6.0 * ez))


@njit(cache=True)
def advance(n_max, t_ns, dt_ns, y, vs, vi, tank_kg, tank_share, J, Ji, cm, mass_update_kg,
            dry_m, dry_cm, dry_J, t_density, t_radius, t_bottom, t_sigma,
            sched_j, sched_f, sched_off, failed, stuck, min_on, loss, tau, pos, force, torque,
            mdot, pulse_t, full, me_x, me_mats, me_pos, me_force, me_torque, pend_t, pend_on,
            sl_mass, sl_pos, sl_kgeo, sl_acap, sl_smax, sl_zeta, sl_s, sl_v):
    """Run up to ``n_max`` physics steps of the vehicle (see :meth:`.vehicle.Vehicle.step`).

    Stops early, so that Python can do its part before the next step: before a step that starts
    at or after ``vi[HELD_UNTIL]`` (a new held gravity value), after a step that ends at or after
    ``vi[CONTACT_UNTIL]`` (a contact check, then the mass update if due). Contact itself is not
    modelled here. Mass-properties updates due after other steps are done here (CoM, inertia,
    thruster and engine torque arms, slosh loads; ``vi[MASS_UPDATES]`` counts them).

    Args:
        y: (13,) inout truth state (r, v, q_BI, ω). vs, vi: inout scalars (module constants).
        tank_kg: (n_tanks,) inout loads, kg. tank_share: (n_tanks,) share of each kg burnt.
        J, Ji: (3, 3) inout inertia and inverse. cm: (3,) inout CoM, structural frame, m.
        mass_update_kg: Propellant used that makes a mass-properties update due, kg.
        dry_m .. t_sigma: dry mass properties and tank geometry (:func:`mass_properties`).
        sched_j .. full: RCT schedule and model (:func:`rct_outputs`); pos (n, 3) nozzle
            positions, m; torque is inout (the arms follow the CoM).
        me_x, me_mats: main-engine response state and matrices (:func:`engine_response`).
        me_pos, me_force: (1, 3) engine thrust point m and force at full thrust N;
            me_torque (1, 3) inout its torque about the CoM, N m.
        pend_t, pend_on: (p,) int64 pending valve changes (time ns, 1 open / 0 close).
        sl_*: slosh model (:func:`slosh_step`).

    Returns:
        Steps taken (≥ 1 unless the first step needed a new held gravity value).
    """
    dt = dt_ns * 1e-9
    steps = 0
    n_tanks = tank_kg.shape[0]
    while steps < n_max:
        if vi[HAS_HELD_G] and t_ns >= vi[HELD_UNTIL]:
            break
        # Thrusters.
        k = (t_ns - vi[SCHED_START]) // vi[SCHED_SUB]
        fx, fy, fz, tx, ty, tz, md, mask = rct_outputs(
            k, dt_ns, vi[PROP_AVAIL] != 0, vi[PULSE_MODEL] != 0, sched_j, sched_f, sched_off,
            failed, stuck, min_on, loss, tau, force, torque, mdot, pulse_t, full)
        vi[ON_MASK] = mask
        if vi[ME_LIVE] or vi[ME_STUCK]:
            p = vi[PEND_NEXT]
            while p < pend_t.shape[0] and pend_t[p] <= t_ns:
                vi[ME_VALVE] = pend_on[p]
                p += 1
            vi[PEND_NEXT] = p
            u_open = (vi[ME_VALVE] != 0 or vi[ME_STUCK] != 0) and vi[ME_FAILED] == 0
            u = 1.0 if (u_open and vs[PROP] > 0.0) else 0.0
            frac, burning = engine_response(u, me_x, me_mats, dt_ns * 1e-9)
            if burning:
                vs[ME_THRUST] = frac * vs[ME_THRUST_N]
                mm = frac * vs[ME_MDOT]
                if mm:
                    fx, fy, fz = (fx + frac * me_force[0, 0], fy + frac * me_force[0, 1],
                                  fz + frac * me_force[0, 2])
                    tx, ty, tz = (tx + frac * me_torque[0, 0], ty + frac * me_torque[0, 1],
                                  tz + frac * me_torque[0, 2])
                    md += mm
            else:
                vs[ME_THRUST] = 0.0
                vi[ME_LIVE] = 1 if (p < pend_t.shape[0] or vi[ME_VALVE] != 0) else 0
        vs[FORCE], vs[FORCE + 1], vs[FORCE + 2] = fx, fy, fz
        qw, qx, qy, qz = y[6], y[7], y[8], y[9]
        m = vs[MASS]
        thrusting = md != 0.0
        if thrusting:
            inv_m = 1.0 / m
            f0, f1, f2 = fx * inv_m, fy * inv_m, fz * inv_m
            a0, a1, a2 = rotate(qw, qx, qy, qz, f0, f1, f2)
            vs[DVB] += f0 * dt
            vs[DVB + 1] += f1 * dt
            vs[DVB + 2] += f2 * dt
            vs[DVI] += a0 * dt
            vs[DVI + 1] += a1 * dt
            vs[DVI + 2] += a2 * dt
            pk = max(abs(f0), abs(f1), abs(f2))
            if pk > vs[PEAK]:
                vs[PEAK] = pk
        else:
            f0 = f1 = f2 = 0.0
            a0 = a1 = a2 = 0.0
        if vi[HAS_HELD_G]:
            a0, a1, a2 = a0 + vs[HELD_G], a1 + vs[HELD_G + 1], a2 + vs[HELD_G + 2]
        slosh_on = vi[HAS_SLOSH] != 0 and (thrusting or vi[SLOSH_LIVE] != 0)
        if slosh_on:
            s0, s1, s2, mx, my = slosh_step(dt, f0, f1, f2, vs[WDOT], vs[WDOT + 1], vs[WDOT + 2],
                                            cm[0], cm[1], cm[2], sl_mass, sl_pos, sl_kgeo,
                                            sl_acap, sl_smax, sl_zeta, sl_s, sl_v)
            # Thrust acts about the CoM moved by the slosh displacement: −Δc × F.
            dcx, dcy = mx / m, my / m
            s0, s1, s2 = s0 - dcy * fz, s1 + dcx * fz, s2 - (dcx * fy - dcy * fx)
            tx, ty, tz = tx + s0, ty + s1, tz + s2
            vs[SLOSH_T], vs[SLOSH_T + 1], vs[SLOSH_T + 2] = s0, s1, s2
            vi[SLOSH_LIVE] = 1 if (thrusting or slosh_active(sl_s, sl_v)) else 0
        if vi[GG_ON]:
            g0, g1, g2 = gravity_gradient(y[0], y[1], y[2], qw, qx, qy, qz, vs[MU], J)
            tx, ty, tz = tx + g0, ty + g1, tz + g2
        w0x, w0y, w0z = y[10], y[11], y[12]
        y[0], y[1], y[2], y[3], y[4], y[5] = rk4_point_mass(
            y[0], y[1], y[2], y[3], y[4], y[5], dt, vs[MU], a0, a1, a2)
        y[6], y[7], y[8], y[9], y[10], y[11], y[12] = rk4_rotational(
            qw, qx, qy, qz, w0x, w0y, w0z, dt, tx, ty, tz, J, Ji)
        if slosh_on:  # ω̇ drives the slosh at the next step
            inv_dt = 1.0 / dt
            vs[WDOT] = (y[10] - w0x) * inv_dt
            vs[WDOT + 1] = (y[11] - w0y) * inv_dt
            vs[WDOT + 2] = (y[12] - w0z) * inv_dt
        else:
            vs[WDOT] = vs[WDOT + 1] = vs[WDOT + 2] = 0.0
        if md:
            want = md * dt
            used = vs[PROP] if vs[PROP] <= want else want
            vs[PROP] -= used
            vs[MASS] -= used
            if n_tanks:
                for i in range(n_tanks):
                    mt = tank_kg[i] - used * tank_share[i]
                    tank_kg[i] = mt if mt > 0.0 else 0.0
                vs[UNAPPLIED] += used
            if vs[PROP] <= 1e-9:
                vs[PROP] = 0.0
                vi[PROP_AVAIL] = 0
        t_ns += dt_ns
        steps += 1
        if t_ns >= vi[CONTACT_UNTIL]:
            break
        if (vs[UNAPPLIED] >= mass_update_kg
                and t_ns - vi[LAST_MASS_NS] >= vi[MASS_EVERY_NS]):
            _, cx, cy, cz = mass_properties(dry_m, dry_cm, dry_J, t_density, t_radius, t_bottom,
                                            tank_kg, J)
            cm[0], cm[1], cm[2] = cx, cy, cz
            inv3(J, Ji)
            thruster_torques(pos, cx, cy, cz, force, torque)
            thruster_torques(me_pos, cx, cy, cz, me_force, me_torque)
            if vi[HAS_SLOSH]:
                slosh_loads(tank_kg, t_density, t_radius, t_bottom, t_sigma, sl_mass, sl_pos,
                            sl_kgeo, sl_acap)
            vs[UNAPPLIED] = 0.0
            vi[LAST_MASS_NS] = t_ns
            vi[MASS_UPDATES] += 1
    return steps


# --- spherical-harmonic gravity (used by the truth, the onboard navigation and ground tools) ---


@njit(cache=True)
def sh_vw(x, y, z, nmax, R, a, b, cm, V, W):
    """V̄nm, W̄nm for n ≤ nmax into V, W (flat, index n(n+1)/2 + m; see
    :meth:`.gravity.SphericalHarmonicField.acceleration_bf`).

    Args:
        x, y, z: Body-fixed position, m. nmax: Highest degree. R: Reference radius, m.
        a, b: Recursion coefficients (flat). cm: (nmax + 1,) sectorial coefficients.
        V, W: Out, zeroed by the caller.
    """
    r2 = x * x + y * y + z * z
    k = R / r2
    x0, y0, z0, rho = x * k, y * k, z * k, R * k
    V[0] = R / math.sqrt(r2)
    for m in range(0, nmax + 1):
        i = (m * (m + 3)) // 2  # idx(m, m)
        if m:
            j = i - m - 1           # idx(m − 1, m − 1)
            vj, wj = V[j], W[j]
            c_ = cm[m]
            V[i] = c_ * (x0 * vj - y0 * wj)
            W[i] = c_ * (x0 * wj + y0 * vj)
        if m == nmax:
            break
        # n = m + 1 (no n − 2 term), then the three-term recursion; idx(n, m) steps by n
        v2, w2 = V[i], W[i]
        j = i + m + 1           # idx(m + 1, m)
        az = a[j] * z0
        v1 = az * v2
        w1 = az * w2
        V[j] = v1
        W[j] = w1
        for n in range(m + 2, nmax + 1):
            j += n
            az = a[j] * z0
            br = b[j] * rho
            v = az * v1 - br * v2
            w = az * w1 - br * w2
            V[j] = v
            W[j] = w
            v2, w2, v1, w1 = v1, w1, v, w


@njit(cache=True)
def sh_acceleration(x, y, z, nmax, R, a, b, cm, V, W, zi, zf, ti, tf, k):
    """Acceleration of a spherical-harmonic field at body-fixed (x, y, z) m, m/s².

    Args:
        nmax, R, a, b, cm, V, W: as :func:`sh_vw` (V, W scratch of the field's size).
        zi, zf: (nz, 2) int64 (i(n+1,m+1), i(n+1,m)) and (nz, 4) (C̄, S̄, fa, fz) zonal terms.
        ti, tf: (nt, 3) int64 (i(n+1,m+1), i(n+1,m), i(n+1,m−1)) and (nt, 5)
            (C̄, S̄, fa, fz, fb) tesseral terms.
        k: GM / R², m/s².

    Returns:
        (ax, ay, az), body-fixed axes.
    """
    V[:] = 0.0
    W[:] = 0.0
    sh_vw(x, y, z, nmax, R, a, b, cm, V, W)
    ax = ay = az = 0.0
    for t in range(zi.shape[0]):
        ip, i0 = zi[t, 0], zi[t, 1]
        cnm, fa, fz = zf[t, 0], zf[t, 2], zf[t, 3]
        az -= fz * cnm * V[i0]
        ax -= fa * cnm * V[ip]
        ay -= fa * cnm * W[ip]
    bx = by = 0.0
    for t in range(ti.shape[0]):
        ip, i0, im = ti[t, 0], ti[t, 1], ti[t, 2]
        cnm, snm, fa, fz, fb = tf[t, 0], tf[t, 1], tf[t, 2], tf[t, 3], tf[t, 4]
        vp, wp, vm, wm = V[ip], W[ip], V[im], W[im]
        az -= fz * (cnm * V[i0] + snm * W[i0])
        bx += fb * (cnm * vm + snm * wm) - fa * (cnm * vp + snm * wp)
        by += fb * (snm * vm - cnm * wm) - fa * (cnm * wp - snm * vp)
    ax += 0.5 * bx
    ay += 0.5 * by
    return k * ax, k * ay, k * az
