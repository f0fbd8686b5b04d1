"""Compiled core of the attitude-control chain (numba): exact-switching PWPFM, one FSW cycle.

:class:`.attitude_control.PwpfmChannel` and :class:`.attitude_control.AttitudeController` keep
their Python classes, state and APIs; their per-cycle arithmetic is here, compiled:
:func:`pwpfm_advance` is one channel over an interval of constant input, :func:`command_cycle`
the three channels of a cycle plus, when any switches, the quantisation of the switchings, the
spreading of each interval's duties over the sub-steps, the sliver rule and the schedule.

Every function performs the floating-point operations of the Python code it replaced in the same
order (no fastmath, no reassociation), so a run is the same, bit for bit, compiled or not.
Python's ``round`` of a float (round half to even, to an int) is ``int(np.rint(x))``: the same
rounding of the same double.

An allocation table (``{(ux, uy, uz): ((j, duty), ...)}``) is a (27, 1 + 2 m) float64 array
``tab`` indexed by the key code :func:`key_code`: row c holds the number of entries, the m
thruster indices, then the m duties, in the table's order (counts and indices are small
integers, exact as floats; one array is one argument less to pass per call).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


def key_code(ux: int, uy: int, uz: int) -> int:
    """Row of a PWPFM output triple (each −1, 0 or +1) in the allocation-table arrays."""
    return (ux + 1) * 9 + (uy + 1) * 3 + (uz + 1)


@njit(cache=True)
def quantise_ns(x, res):
    """``round(x / res) * res`` as Python computes it for a float ``x`` and an int ``res``:
    true division, round half to even, an integer multiple of ``res``."""
    return int(np.rint(x / res)) * res


@njit(cache=True)
def int_layout(n_thr, n_sub, max_sw):
    """Offsets in the int64 buffer of :func:`command_cycle`: ev_u, sw, q, pairs, offsets,
    on_time, codes, and the buffer length. In memory: ev_u, q, pairs, offsets, then on_time,
    codes and sw back to back (the caller reads those three with one slice)."""
    i_q = 3 * max_sw
    i_pairs = i_q + n_thr * n_sub
    i_off = i_pairs + 2 * n_thr * n_sub
    i_on = i_off + n_sub + 1
    i_code = i_on + n_thr
    i_sw = i_code + n_sub
    return 0, i_sw, i_q, i_pairs, i_off, i_on, i_code, i_sw + 9 * max_sw


@njit(cache=True)
def float_layout(n_thr, n_sub, max_sw):
    """Offsets in the float64 buffer of :func:`command_cycle`: acc, and the buffer length
    (ev_t first)."""
    return 3 * max_sw, 3 * max_sw + n_thr * n_sub


@njit(cache=True)
def pwpfm_advance(f, u, r, duration_s, km, tm, u_on, u_off, decay_T, decay, max_sw,
                  ev_t, ev_u, off):
    """One PWPFM channel over ``duration_s`` s of constant input ``r`` (exact switching).

    Model and operation order: :meth:`.attitude_control.PwpfmChannel.advance`.

    Args:
        f: Filter state. u: Trigger output (−1, 0, +1). r: Input (normalised).
        duration_s: Interval, s. km, tm, u_on, u_off: Modulator parameters (tm in s).
        decay_T, decay: Cached whole-interval decay (interval s, factor).
        max_sw: Guard on switchings per interval.
        ev_t: float64 out: switching times from the interval start, s, from index ``off``.
        ev_u: int64 out: new outputs, from index ``off``.
        off: First index written in ``ev_t``/``ev_u``.

    Returns:
        (f, u, decay_T, decay, number of switchings written).
    """
    t = 0.0
    n = 0
    for _ in range(max_sw):
        finf = km * (r - u)
        has_level = True
        level = 0.0
        new = 0
        if u == 0:
            if finf > u_on:
                level = u_on
                new = 1
            elif finf < -u_on:
                level = -u_on
                new = -1
            else:
                has_level = False
        elif u == 1:
            if finf < u_off:
                level = u_off
            else:
                has_level = False
        else:
            if finf > -u_off:
                level = -u_off
            else:
                has_level = False
        rem = duration_s - t
        tau = 0.0
        if has_level:
            ratio = (f - finf) / (level - finf)
            tau = tm * math.log(ratio) if ratio > 1.0 else 0.0
        if not has_level or tau >= rem:
            if rem == decay_T:
                d = decay
            else:
                d = math.exp(-rem / tm)
                if t == 0.0:
                    decay_T = rem
                    decay = d
            f = finf + (f - finf) * d
            break
        t += tau
        f = level
        u = new
        ev_t[off + n] = t
        ev_u[off + n] = u
        n += 1
    return f, u, decay_T, decay, n


@njit(cache=True)
def command_cycle(r0, r1, r2,
                  f0, u0, dT0, d0, km0, tm0, on0, off0,
                  f1, u1, dT1, d1, km1, tm1, on1, off1,
                  f2, u2, dT2, d2, km2, tm2, on2, off2,
                  cyc, sub, n_sub, res, min_on, max_sw, before_mask, code_base,
                  tab, n_thr, ibuf, fbuf):
    """The three PWPFM channels of one FSW cycle and, if any switches, the cycle's schedule.

    Model and operation order: :meth:`.attitude_control.AttitudeController.command`.

    Args:
        r0, r1, r2: Clipped PWPFM inputs per axis.
        f*, u*, dT*, d*: Channel states (filter, output, cached decay interval s and factor).
        km*, tm*, on*, off*: Channel parameters K_m, T_m s, U_on, U_off.
        cyc: Cycle, ns. sub: Sub-step, ns. n_sub: Sub-steps per cycle. res: On-time
            resolution, ns. min_on: Shortest on-time, ns. max_sw: Switchings guard per channel.
        before_mask: Bit j set when thruster j was open at the end of the previous cycle.
        code_base: M > 0: also code each sub-step's pairs as ``Σ_j (on_j / res) M^j`` (the
            caller makes sure M^n_thr fits an int64), −1 where some on_j / res ≥ M; 0: no codes.
        tab: The allocation table in use (module docstring)
        n_thr: Number of thrusters.
        ibuf: int64 scratch and outputs, :func:`int_layout`: ``ev_u`` (3 max_sw,) the channels'
            new outputs; ``sw`` (3 max_sw, 3) out: quantised switchings (time ns, axis,
            output), sorted; ``q`` (n_thr, n_sub) quantised on-times ns; ``pairs``
            (n_thr n_sub, 2) out: the schedule's (thruster, on-time ns) pairs sub-step by
            sub-step; ``offsets`` (n_sub + 1,) out: sub-step k's pairs are
            ``pairs[offsets[k]:offsets[k+1]]``; ``on_time`` (n_thr,) out: on-time per thruster
            over the cycle, ns; ``codes`` (n_sub,) out: the sub-step codes (``code_base``).
        fbuf: float64 scratch, :func:`float_layout`: ``ev_t`` (3 max_sw,) switching times s;
            ``acc`` (n_thr, n_sub) on-time per thruster and sub-step, ns.

    Returns:
        (the 12 new channel states f0, u0, dT0, d0, f1, ..., d2; number of switchings; on-mask;
        key code of the outputs at the cycle end). Without switchings only the states are
        meaningful (the caller builds the held-demand command).
    """
    i_ev, i_sw, i_q, i_pairs, i_off, i_on, i_code, n_i = int_layout(n_thr, n_sub, max_sw)
    ev_u = ibuf[i_ev:i_q]
    sw = ibuf[i_sw:n_i].reshape((3 * max_sw, 3))
    q = ibuf[i_q:i_pairs].reshape((n_thr, n_sub))
    pairs = ibuf[i_pairs:i_off].reshape((n_thr * n_sub, 2))
    offsets = ibuf[i_off:i_on]
    on_time = ibuf[i_on:i_code]
    codes = ibuf[i_code:i_sw]
    f_acc, n_f = float_layout(n_thr, n_sub, max_sw)
    ev_t = fbuf[:f_acc]
    acc = fbuf[f_acc:n_f].reshape((n_thr, n_sub))
    tw = (tab.shape[1] - 1) // 2  # entries per table row
    key_a = u0
    key_b = u1
    key_c = u2
    cyc_s = cyc * 1e-9
    f0, u0, dT0, d0, n0 = pwpfm_advance(f0, u0, r0, cyc_s, km0, tm0, on0, off0, dT0, d0,
                                        max_sw, ev_t, ev_u, 0)
    f1, u1, dT1, d1, n1 = pwpfm_advance(f1, u1, r1, cyc_s, km1, tm1, on1, off1, dT1, d1,
                                        max_sw, ev_t, ev_u, n0)
    f2, u2, dT2, d2, n2 = pwpfm_advance(f2, u2, r2, cyc_s, km2, tm2, on2, off2, dT2, d2,
                                        max_sw, ev_t, ev_u, n0 + n1)
    n_sw = n0 + n1 + n2
    if n_sw == 0:
        return (f0, u0, dT0, d0, f1, u1, dT1, d1, f2, u2, dT2, d2, 0, 0, 0)
    # Quantised switchings, then a lexicographic sort of (time, axis, output) as Python's
    # sort of the tuples (equal times on one axis are ordered by output, not chronologically).
    for i in range(n_sw):
        axis = 0 if i < n0 else (1 if i < n0 + n1 else 2)
        tq = quantise_ns(ev_t[i] * 1e9, res)
        sw[i, 0] = tq if tq < cyc else cyc
        sw[i, 1] = axis
        sw[i, 2] = ev_u[i]
    for i in range(1, n_sw):
        a0 = sw[i, 0]
        a1 = sw[i, 1]
        a2 = sw[i, 2]
        m = i - 1
        while m >= 0 and (sw[m, 0] > a0 or (sw[m, 0] == a0 and (
                sw[m, 1] > a1 or (sw[m, 1] == a1 and sw[m, 2] > a2)))):
            sw[m + 1, 0] = sw[m, 0]
            sw[m + 1, 1] = sw[m, 1]
            sw[m + 1, 2] = sw[m, 2]
            m -= 1
        sw[m + 1, 0] = a0
        sw[m + 1, 1] = a1
        sw[m + 1, 2] = a2
    # Spread each interval's duties over its sub-steps.
    acc[:, :] = 0.0
    t0 = 0
    for i in range(n_sw + 1):
        if i < n_sw:
            t1 = sw[i, 0]
            axis = sw[i, 1]
            u = sw[i, 2]
        else:
            t1 = cyc
            axis = -1
            u = 0
        if t1 > t0:
            code = (key_a + 1) * 9 + (key_b + 1) * 3 + (key_c + 1)
            for e in range(int(tab[code, 0])):
                j = int(tab[code, 1 + e])
                frac = tab[code, 1 + tw + e]
                a = t0
                k = a // sub
                while a < t1:
                    edge = (k + 1) * sub
                    b = edge if edge < t1 else t1
                    acc[j, k] += frac * (b - a)
                    a = b
                    k += 1
            t0 = t1
        if axis == 0:
            key_a = u
        elif axis == 1:
            key_b = u
        elif axis == 2:
            key_c = u
    code_end = (key_a + 1) * 9 + (key_b + 1) * 3 + (key_c + 1)
    after_mask = 0
    for e in range(int(tab[code_end, 0])):
        after_mask |= 1 << int(tab[code_end, 1 + e])
    # Quantise, then emit sub-step by sub-step in thruster order, dropping isolated slivers (a
    # piece at a cycle edge is part of a longer pulse when the thruster is open across it).
    for j in range(n_thr):
        for k in range(n_sub):
            q[j, k] = quantise_ns(acc[j, k], res)
    last = n_sub - 1
    on_time[:] = 0
    mask = 0
    p = 0
    offsets[0] = 0
    for k in range(n_sub):
        code = 0 if code_base > 0 else -1
        w = 1
        for j in range(n_thr):
            on = q[j, k]
            if j > 0:
                w *= code_base
            if on <= 0:
                continue
            if on < min_on:
                prev_on = q[j, k - 1] > 0 if k > 0 else ((before_mask >> j) & 1) == 1
                next_on = q[j, k + 1] > 0 if k < last else ((after_mask >> j) & 1) == 1
                if not (prev_on or next_on):
                    continue  # an isolated sliver the valve driver cannot open for
            pairs[p, 0] = j
            pairs[p, 1] = on
            p += 1
            on_time[j] += on
            mask |= 1 << j
            if code >= 0:
                m = on // res
                code = code + m * w if m < code_base else -1
        offsets[k + 1] = p
        codes[k] = code
    return (f0, u0, dT0, d0, f1, u1, dT1, d1, f2, u2, dT2, d2, n_sw, mask, code_end)
