"""Compiled attitude-control cycle (onboard_sim.fsw._control_kernel): the same commands, bit for
bit, as the Python chain it replaced, and the closed forms of the PWPFM at the flight cycle."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from onboard_sim.actuators import lander_rct_layout
from onboard_sim.fsw import _control_kernel as ck
from onboard_sim.fsw.attitude_control import (
    R_MAX,
    AttitudeController,
    PwpfmParams,
    ThrusterAllocator,
    ThrusterCommand,
    tracking_pwpfm,
)

MS = 1_000_000
SPECS = lander_rct_layout()


# --- the Python chain the kernel replaced (reference, kept verbatim in its arithmetic) --------

def _ref_advance(ch: dict, p: PwpfmParams, r: float, duration_s: float) -> list[tuple[float, int]]:
    km, tm, u_on, u_off = p.km, p.tm_s, p.u_on, p.u_off
    f, u = ch["f"], ch["u"]
    t = 0.0
    events = []
    for _ in range(256):
        finf = km * (r - u)
        if u == 0:
            if finf > u_on:
                level, new = u_on, 1
            elif finf < -u_on:
                level, new = -u_on, -1
            else:
                level = None
        elif u == 1:
            level, new = (u_off, 0) if finf < u_off else (None, 0)
        else:
            level, new = (-u_off, 0) if finf > -u_off else (None, 0)
        rem = duration_s - t
        if level is not None:
            ratio = (f - finf) / (level - finf)
            tau = tm * math.log(ratio) if ratio > 1.0 else 0.0
        if level is None or tau >= rem:
            if rem == ch["dT"]:
                d = ch["d"]
            else:
                d = math.exp(-rem / tm)
                if t == 0.0:
                    ch["dT"], ch["d"] = rem, d
            f = finf + (f - finf) * d
            break
        t += tau
        f = level
        u = new
        events.append((t, u))
    ch["f"], ch["u"] = f, u
    return events


class _RefController:
    """The per-cycle chain in plain Python (held-demand cache left out: it is shared code)."""

    def __init__(self, alloc: ThrusterAllocator, p: PwpfmParams, n_sub: int, sub: int) -> None:
        self.alloc, self.p, self.n_sub, self.sub = alloc, p, n_sub, sub
        self.ch = [dict(f=0.0, u=0, dT=-1.0, d=0.0) for _ in range(3)]
        self.open_at_end: set[int] = set()
        self.last_switches: list = []

    def command(self, r_in, off_mod=False, always_on=()):
        res, min_on, n_sub, sub = MS, 2 * MS, self.n_sub, self.sub
        r = [max(-R_MAX, min(R_MAX, x)) for x in r_in]
        cyc = n_sub * sub
        key0 = tuple(c["u"] for c in self.ch)
        switches = []
        for axis in range(3):
            for t, u in _ref_advance(self.ch[axis], self.p, r[axis], cyc * 1e-9):
                tq = round(t * 1e9 / res) * res
                switches.append((tq if tq < cyc else cyc, axis, u))
        self.last_switches = switches
        table = self.alloc.table_off if off_mod else self.alloc.table
        on_time = [0] * 16
        mask = 0
        full = tuple((j, sub) for j in always_on)
        if not switches:
            step = tuple((j, int(round(fr * sub / res)) * res) for j, fr in table[key0]
                         if int(round(fr * sub / res)) * res >= min_on)
            self.open_at_end = {j for j, _ in step}
            step = step + full
            for j, on in step:
                on_time[j] += on * n_sub
                mask |= 1 << j
            return ThrusterCommand(sub, [step] * n_sub, on_time, mask, False)
        switches.sort()
        acc: dict[int, list[float]] = {}
        key = list(key0)
        t0 = 0
        for t1, axis, u in switches + [(cyc, -1, 0)]:
            if t1 > t0:
                pieces = []
                a = t0
                k = a // sub
                while a < t1:
                    edge = (k + 1) * sub
                    b = edge if edge < t1 else t1
                    pieces.append((k, b - a))
                    a = b
                    k += 1
                for j, frac in table[tuple(key)]:
                    row = acc.setdefault(j, [0.0] * n_sub)
                    for k, dt_ns in pieces:
                        row[k] += frac * dt_ns
                t0 = t1
            if axis >= 0:
                key[axis] = u
        steps: list[list] = [[] for _ in range(n_sub)]
        before = self.open_at_end
        after = {j for j, _ in table[tuple(key)]}
        last = n_sub - 1
        for j in sorted(acc):
            q = [round(x / res) * res for x in acc[j]]
            fired = False
            for k, on in enumerate(q):
                if on <= 0:
                    continue
                if on < min_on and not ((q[k - 1] > 0 if k > 0 else j in before) or
                                        (q[k + 1] > 0 if k < last else j in after)):
                    continue
                steps[k].append((j, on))
                on_time[j] += on
                fired = True
            if fired:
                mask |= 1 << j
        for j, on in full:
            on_time[j] += on * n_sub
            mask |= 1 << j
        self.open_at_end = after
        return ThrusterCommand(sub, [tuple(s) + full for s in steps], on_time, mask, False)


def _types_are_python(cmd: ThrusterCommand) -> bool:
    return (type(cmd.on_mask) is int and all(type(x) is int for x in cmd.on_time_ns)
            and all(type(s) is tuple and all(type(p) is tuple and type(p[0]) is int
                                             and type(p[1]) is int for p in s)
                    for s in cmd.schedule))


@pytest.mark.parametrize("params, off_mod, always_on, block",
                         [(PwpfmParams(), False, (), 1), (tracking_pwpfm(), False, (), 2),
                          (tracking_pwpfm(), True, (8, 12), 1)])
def test_compiled_cycle_equals_the_python_chain_bit_for_bit(params, off_mod, always_on, block):
    """1500 cycles of random piecewise-held demands (many switchings per cycle, slivers, both
    tables, held-on thrusters): every command, switching list, channel state and open-at-end
    set equals the Python chain's exactly, with Python int/float types; a deep copy of the
    controller taken mid-run goes on giving the same commands."""
    rng = np.random.default_rng(20240611)
    alloc = ThrusterAllocator(SPECS)
    alloc.set_block(block)
    ctl = AttitudeController(alloc, params, 10, 10 * MS)
    ref = _RefController(alloc, params, 10, 10 * MS)
    twin = None
    z = (0.0, 0.0, 0.0)
    r = rng.uniform(-1.3, 1.3, 3)
    n_switch_cycles = 0
    for n in range(1500):
        if rng.random() < 0.3:
            r = rng.uniform(-1.3, 1.3, 3) * rng.choice([0.03, 0.3, 1.0])
        bias = (float(r[0]), float(r[1]), float(r[2]))
        cmd = ctl.command(z, z, z, z, bias, off_mod=off_mod, always_on=always_on)
        exp = ref.command(bias, off_mod=off_mod, always_on=always_on)
        assert cmd == exp, n
        assert _types_are_python(cmd)
        assert ctl.last_switches == ref.last_switches
        assert ctl._open_at_end == ref.open_at_end
        for c, rc in zip(ctl.channels, ref.ch):
            assert (c.f, c.u, c._decay_T, c._decay) == (rc["f"], rc["u"], rc["dT"], rc["d"])
            assert type(c.f) is float and type(c.u) is int
        n_switch_cycles += bool(ctl.last_switches)
        if twin is not None:
            assert twin.command(z, z, z, z, bias, off_mod=off_mod, always_on=always_on) == cmd
        if n == 700:
            twin = copy.deepcopy(ctl)
    assert n_switch_cycles > 300


def test_demand_below_the_dead_zone_never_fires_and_the_filter_follows_its_exponential():
    """r = 0.9 U_on/K_m held for 3 s: no switching, no thruster, and the filter state is
    K_m r (1 − e^(−t/T_m)) to 1e-12."""
    p = PwpfmParams()
    ctl = AttitudeController(ThrusterAllocator(SPECS), p, 10, 10 * MS)
    r = 0.9 * p.dead_zone
    z = (0.0, 0.0, 0.0)
    for _ in range(30):
        cmd = ctl.command(z, z, z, z, (r, -r, 0.5 * r))
        assert ctl.last_switches == [] and cmd.on_mask == 0
        assert cmd.schedule == [()] * 10 and cmd.on_time_ns == [0] * 16
    f_exp = p.km * r * (1.0 - math.exp(-3.0 / p.tm_s))
    assert ctl.channels[0].f == pytest.approx(f_exp, abs=1e-12)
    assert ctl.channels[1].f == pytest.approx(-f_exp, abs=1e-12)
    assert ctl.channels[2].f == pytest.approx(0.5 * f_exp, abs=1e-12)


def test_one_switching_at_the_closed_form_instant_quantised_to_1ms():
    """From rest, r = 1 on X: the trigger fires once at T_m ln(f∞/(f∞ − U_on)), f∞ = K_m
    (31.6 ms, on the 1 ms grid 32 ms), and the pulse lasts past the cycle (the off level is
    reached after T_m ln(U_on/U_off) = 330 ms). The full-duty thruster is on from 32 ms to the
    cycle end: 8 ms in sub-step 3, the whole of sub-steps 4..9, nothing before."""
    p = PwpfmParams()
    alloc = ThrusterAllocator(SPECS)
    ctl = AttitudeController(alloc, p, 10, 10 * MS)
    finf = p.km * 1.0
    t_on = p.tm_s * math.log(finf / (finf - p.u_on))
    tq = round(t_on * 1e3) * MS
    assert tq == 32 * MS
    z = (0.0, 0.0, 0.0)
    cmd = ctl.command(z, z, z, z, (1.0, 0.0, 0.0))
    assert ctl.last_switches == [(tq, 0, 1)]
    duties = dict(alloc.table[(1, 0, 0)])
    j_full = max(duties, key=duties.get)
    assert duties[j_full] == pytest.approx(1.0)
    per_step = [dict(s).get(j_full, 0) for s in cmd.schedule]
    assert per_step == [0, 0, 0, 8 * MS] + [10 * MS] * 6
    assert cmd.on_time_ns[j_full] == 100 * MS - tq
    assert ctl._open_at_end == set(duties)
    # The filter sits at U_on at the switching, then decays towards K_m (r − 1) = 0.
    assert ctl.channels[0].f == pytest.approx(p.u_on * math.exp(-(0.1 - t_on) / p.tm_s),
                                              abs=1e-12)


@pytest.mark.parametrize("x", [0.5, 1.5, 2.5, -0.5, -1.5, 2.4999999999999996,
                               2.5000000000000004, 31.5, 12345678.5, 7.0, 0.0])
def test_quantisation_rounds_half_to_even_as_python_round(x: float) -> None:
    """The kernel's ``round(x / res) * res`` is Python's for halves, near-halves and integers."""
    for res in (1, 1_000_000):
        assert ck.quantise_ns(x * res, res) == round(x * res / res) * res
