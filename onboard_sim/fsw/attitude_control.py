"""Attitude control: PD(+I) law → per-axis PWPFM → thruster on-times over the active RCT block.

Chain (paper, "Orbital GNC": PD controller + PWPFM, relaxed ±15° deadband, short pulses):

1. A PD law gives a normalised torque demand per body axis,
   ``r_i = k_att,i · e_i − k_rate,i · ω_i + b_i`` (e: rotation vector from body to target, rad;
   ω: body rate error, rad/s; b: feed-forward and integral terms), clipped to ±1.2.
   *Normal and Safe* laws set gains from a deadband: with ``k_att = d / deadband`` and
   ``k_rate = d · τ_d / deadband``, where ``d = U_on/K_m`` is the PWPFM dead zone, the modulator
   stays silent while ``|e + τ_d ω| < deadband``; the vehicle then drifts in a limit cycle and
   fires only at its edges, as in the paper's Figure 8. The *tracking* law (Δv sequencer slews,
   settle and burn) sets gains from a closed-loop bandwidth and the axis inertia instead, with a
   PWPFM of small dead zone, an integral term and rate/torque feed-forward.
2. A PWPFM per axis (first-order filter ``K_m/(T_m s + 1)`` on ``r − u`` and a Schmitt trigger
   ``U_on``/``U_off``, gnc_reference.md §2). ``r`` is constant over the FSW cycle, so between
   switchings the filter state is an exact exponential and the switching instants are solved
   in closed form (:class:`PwpfmChannel`): pulse edges are exact, not tied to a sub-step grid.
   They are then quantised to the valve-driver resolution (1 ms), so on- and off-times match
   the static characteristics ``T_on = −T_m ln[1 − h/(U_on − K_m(E − 1))]``,
   ``T_off = −T_m ln[1 − h/(K_m E − U_off)]`` to ±1 ms.
3. Allocation: between switchings the torque demand ``(u_x τ̄_x, u_y τ̄_y, u_z τ̄_z)`` is mapped
   onto the four thrusters of the active outer block by the pseudo-inverse plus the null-space
   vector (1, 1, 1, 1) (all four fired is a pure +Z push). *Minimum-propellant* allocation shifts
   the duties so the smallest is zero; *off-modulation* (main-engine and RCT Δv burns) shifts
   them so the largest is one: the block then pushes with the engine and makes torque by
   switching thrusters off. ``τ̄_i`` is the largest pure torque about axis i the block gives.
   The 27 demands are solved once per block (table lookup per interval), and each interval's
   duties are spread over the physics sub-steps it covers.

On-times are integer ns, quantised to the valve-driver resolution (1 ms); an isolated piece
shorter than the minimum on-time (2 ms) is dropped.

The per-cycle arithmetic (the three channels, the quantisation of their switchings, the spreading
of each interval's duties over the sub-steps, the sliver rule, the schedule) runs compiled in
:mod:`._control_kernel`, operation for operation as the Python it replaced (bit-identical
commands); the classes here keep their state and API.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..actuators import ThrusterSpec
from ..frames import Vec3, cross, inv3, norm
from . import _control_kernel as _ck

R_MAX = 1.2
"""Clip of the normalised PWPFM input (slightly above saturation 1 + U_off/K_m)."""


@dataclass
class PwpfmParams:
    """Pulse-width pulse-frequency modulator parameters (normalised, thruster output ±1).

    Attributes:
        km: Filter gain K_m.
        tm_s: Filter time constant T_m, s.
        u_on: Schmitt trigger on level.
        u_off: Schmitt trigger off level (< u_on).
    """

    km: float = 4.5
    tm_s: float = 0.3
    u_on: float = 0.45
    u_off: float = 0.15

    @property
    def dead_zone(self) -> float:
        """Input below which the modulator never fires, ``U_on / K_m``."""
        return self.u_on / self.km

    @property
    def min_pulse_s(self) -> float:
        """Approximate minimum pulse, ``(U_on − U_off) T_m / K_m``, s."""
        return (self.u_on - self.u_off) * self.tm_s / self.km

    def on_time_s(self, e: float) -> float:
        """Closed-form steady on-time for a constant input ``e`` (dead zone < e < saturation),
        s."""
        h = self.u_on - self.u_off
        return -self.tm_s * math.log(1.0 - h / (self.u_on - self.km * (e - 1.0)))

    def off_time_s(self, e: float) -> float:
        """Closed-form steady off-time for a constant input ``e`` (dead zone < e < saturation),
        s."""
        h = self.u_on - self.u_off
        return -self.tm_s * math.log(1.0 - h / (self.km * e - self.u_off))


def tracking_pwpfm() -> PwpfmParams:
    """PWPFM of the tracking law: dead zone 0.02, minimum pulse about 4 ms."""
    return PwpfmParams(km=4.5, tm_s=0.3, u_on=0.09, u_off=0.03)


class Pwpfm:
    """One PWPFM channel stepped at a fixed sub-step (discrete reference implementation).

    The flight chain uses the exact-switching :class:`PwpfmChannel`; this one is kept as the
    textbook discrete form ``f_k = α f_{k−1} + (1 − α) K_m (r − u_{k−1})``.

    Args:
        params: Modulator parameters.
        dt_s: Sub-step, s.
    """

    __slots__ = ("params", "alpha", "gain", "f", "u")

    def __init__(self, params: PwpfmParams, dt_s: float) -> None:
        self.params = params
        self.alpha = math.exp(-dt_s / params.tm_s)
        self.gain = (1.0 - self.alpha) * params.km
        self.f = 0.0
        self.u = 0

    def reset(self) -> None:
        """Zero the filter and the output."""
        self.f = 0.0
        self.u = 0

    def step(self, r: float) -> int:
        """Advance one sub-step with input ``r``; return the output −1, 0 or +1."""
        u = self.u
        f = self.alpha * self.f + self.gain * (r - u)
        self.f = f
        p = self.params
        if u == 0:
            if f >= p.u_on:
                u = 1
            elif f <= -p.u_on:
                u = -1
        elif u * f <= p.u_off:
            u = 0
        self.u = u
        return u


class PwpfmChannel:
    """One PWPFM channel advanced over a whole interval of constant input, switching exactly.

    With ``r`` and ``u`` constant the filter obeys ``f(t) = f∞ + (f0 − f∞) e^(−t/T_m)``,
    ``f∞ = K_m (r − u)``, so the time to the next Schmitt-trigger level is
    ``T_m ln((f0 − f∞)/(level − f∞))``. Each switching changes ``u`` and the loop goes on to the
    end of the interval.

    Args:
        params: Modulator parameters.
    """

    __slots__ = ("params", "f", "u", "_decay_T", "_decay")

    MAX_SWITCHES = 256
    """Guard on switchings per interval (the maximum pulse rate is K_m/(4 h T_m))."""

    def __init__(self, params: PwpfmParams) -> None:
        self.params = params
        self.f = 0.0
        self.u = 0
        self._decay_T = -1.0
        self._decay = 0.0

    def reset(self) -> None:
        """Zero the filter and the output."""
        self.f = 0.0
        self.u = 0

    def advance(self, r: float, duration_s: float) -> list[tuple[float, int]]:
        """Advance by ``duration_s`` with constant input ``r``.

        Returns:
            Switchings ``(time from the interval start s, new output −1/0/+1)``, in order.
        """
        # Compiled (_control_kernel.pwpfm_advance); most intervals are whole FSW cycles without
        # a switching, whose decay the channel caches.
        p = self.params
        n_max = self.MAX_SWITCHES
        ev_t, ev_u = _advance_scratch(n_max)
        self.f, self.u, self._decay_T, self._decay, n = _ck.pwpfm_advance(
            self.f, self.u, r, duration_s, p.km, p.tm_s, p.u_on, p.u_off, self._decay_T,
            self._decay, n_max, ev_t, ev_u, 0)
        if not n:
            return []
        return list(zip(ev_t[:n].tolist(), ev_u[:n].tolist()))


_ADVANCE_SCRATCH: list[np.ndarray] = [np.zeros(0), np.zeros(0, np.int64)]


def _advance_scratch(n: int) -> list[np.ndarray]:
    """Shared (≥ n,) switching-time (s) and output buffers of :meth:`PwpfmChannel.advance`."""
    if _ADVANCE_SCRATCH[0].shape[0] < n:
        _ADVANCE_SCRATCH[:] = [np.zeros(n), np.zeros(n, np.int64)]
    return _ADVANCE_SCRATCH


def _table_arrays(table: dict[tuple[int, int, int], tuple[tuple[int, float], ...]], n_thr: int
                  ) -> tuple[np.ndarray, list[tuple[int, ...]]]:
    """An allocation table as the array of :mod:`._control_kernel`.

    Returns:
        ``tab`` (27, 1 + 2 m): per key code the number of entries, the thruster indices, the
        duties; and per key code the thruster indices as a tuple.
    """
    m = max([len(v) for v in table.values()] + [1])
    tab = np.zeros((27, 1 + 2 * m))
    members: list[tuple[int, ...]] = [()] * 27
    for (ux, uy, uz), duties in table.items():
        c = _ck.key_code(ux, uy, uz)
        tab[c, 0] = len(duties)
        for e, (j, frac) in enumerate(duties):
            if not 0 <= j < min(n_thr, 63):
                raise ValueError(f"allocation table names thruster {j}: the controller has "
                                 f"{n_thr} thrusters (indices 0..{min(n_thr, 63) - 1}); give "
                                 "AttitudeController an n_thr covering the layout")
            tab[c, 1 + e] = j
            tab[c, 1 + m + e] = frac
        members[c] = tuple(j for j, _ in duties)
    return tab, members


class ThrusterAllocator:
    """Maps 3-axis torque demands onto the active outer RCT block.

    Args:
        specs: The RCT layout as the FSW knows it (nominal, not truth).
        cm_B_m: (3,) CoM the FSW assumes, m.
    """

    def __init__(self, specs: Sequence[ThrusterSpec], cm_B_m: Sequence[float] = (0.0, 0.0, 0.0)
                 ) -> None:
        self.specs = tuple(specs)
        self.cm_B_m = tuple(cm_B_m)
        self.blocks = {b: tuple(s.index for s in self.specs if s.block == b) for b in (1, 2)}
        self.block = 1
        self.set_block(1)

    def torque_of(self, s: ThrusterSpec) -> Vec3:
        """Torque of one thruster at full thrust about the assumed CoM, body axes, N m."""
        arm = tuple(s.position_B_m[i] - self.cm_B_m[i] for i in range(3))
        return cross(arm, tuple(s.thrust_n * d for d in s.direction_B))

    def set_block(self, block: int) -> None:
        """Select outer block 1 or 2 and precompute its allocation tables."""
        members = self.blocks[block]
        cols = [self.torque_of(self.specs[j]) for j in members]
        # A: 3 × n torque per unit duty. A⁺ = Aᵀ (A Aᵀ)⁻¹.
        aat = tuple(tuple(sum(c[i] * c[k] for c in cols) for k in range(3)) for i in range(3))
        aat_inv = inv3(aat)
        self._pinv = [tuple(sum(c[i] * aat_inv[i][k] for i in range(3)) for k in range(3))
                      for c in cols]
        self.block = block
        self.members = members
        self.axis_torque_nm = tuple(1.0 / max(self._raw(tuple(1.0 if i == a else 0.0
                                                              for i in range(3))))
                                    for a in range(3))
        """Largest pure torque about each body axis the block can give, N m."""
        self.table: dict[tuple[int, int, int], tuple[tuple[int, float], ...]] = {}
        """Minimum-propellant duties per PWPFM output triple."""
        self.table_off: dict[tuple[int, int, int], tuple[tuple[int, float], ...]] = {}
        """Off-modulation duties (largest duty 1) per PWPFM output triple."""
        for ux in (-1, 0, 1):
            for uy in (-1, 0, 1):
                for uz in (-1, 0, 1):
                    tau = (ux * self.axis_torque_nm[0], uy * self.axis_torque_nm[1],
                           uz * self.axis_torque_nm[2])
                    duties = self.allocate(tau)
                    self.table[(ux, uy, uz)] = duties
                    d = dict(duties)
                    top = max(d.values()) if d else 0.0
                    self.table_off[(ux, uy, uz)] = tuple(
                        (j, d.get(j, 0.0) + 1.0 - top) for j in members
                        if d.get(j, 0.0) + 1.0 - top > 1e-9)

    def _raw(self, tau: Sequence[float]) -> list[float]:
        t = [p[0] * tau[0] + p[1] * tau[1] + p[2] * tau[2] for p in self._pinv]
        lo = min(t)
        return [x - lo for x in t]

    def allocate(self, tau_B: Sequence[float]) -> tuple[tuple[int, float], ...]:
        """Duty fractions (0..1) giving torque ``tau_B`` (N m) with least propellant.

        Returns:
            ``(thruster index, fraction)`` pairs with fraction > 0. If the demand exceeds the
            block's capacity all fractions are scaled by the same factor (direction kept).
        """
        if not (tau_B[0] or tau_B[1] or tau_B[2]):
            return ()
        t = self._raw(tau_B)
        top = max(t)
        k = 1.0 / top if top > 1.0 else 1.0
        return tuple((j, x * k) for j, x in zip(self.members, t) if x * k > 1e-9)


@dataclass
class ThrusterCommand:
    """One FSW cycle of thruster commands.

    Attributes:
        substep_ns: Sub-step length (= physics period), ns.
        schedule: Per sub-step, ``(thruster index, on-time ns)`` pairs.
        on_time_ns: (16,) total commanded on-time per thruster over the cycle, ns.
        on_mask: Bit i set when thruster i has a non-zero on-time in the cycle.
        main_engine_on: Commanded main-engine valve state for the cycle.
        main_engine_off_after_ns: With ``main_engine_on``: the valve closes this long into the
            cycle (the Δv cut-off), ns; None: open for the whole cycle.
    """

    substep_ns: int
    schedule: list[tuple[tuple[int, int], ...]]
    on_time_ns: list[int]
    on_mask: int = 0
    main_engine_on: bool = False
    main_engine_off_after_ns: int | None = None

    @classmethod
    def off(cls, n_sub: int, substep_ns: int, n_thr: int = 16) -> "ThrusterCommand":
        """All thrusters and the main engine off for the cycle."""
        return cls(substep_ns, [()] * n_sub, [0] * n_thr, 0, False)


class AttitudeController:
    """PD + PWPFM + allocation, shared by the control laws.

    Args:
        allocator: Thruster allocator (holds the active block).
        pwpfm: Modulator parameters.
        n_sub: Sub-steps per FSW cycle.
        substep_ns: Sub-step length (= physics period), ns.
        n_thr: Number of thrusters (length of on-time lists).
        resolution_ns: Valve-driver on-time resolution, ns.
        min_on_ns: Shortest commanded on-time, ns.
    """

    def __init__(self, allocator: ThrusterAllocator, pwpfm: PwpfmParams, n_sub: int,
                 substep_ns: int, n_thr: int = 16, resolution_ns: int = 1_000_000,
                 min_on_ns: int = 2_000_000) -> None:
        self.allocator = allocator
        self.params = pwpfm
        self.n_sub = int(n_sub)
        self.substep_ns = int(substep_ns)
        self.cycle_ns = self.n_sub * self.substep_ns
        self.n_thr = n_thr
        self.resolution_ns = resolution_ns
        self.min_on_ns = min_on_ns
        self.channels = [PwpfmChannel(pwpfm) for _ in range(3)]
        self.last_r: Vec3 = (0.0, 0.0, 0.0)
        self.last_switches: list[tuple[int, int, int]] = []
        """Quantised switchings of the latest cycle: (time in cycle ns, axis, new output)."""
        self._const: dict[tuple, tuple[tuple[int, int], ...]] = {}
        self._open_at_end: set[int] = set()
        # Allocation tables as kernel arrays, per off_mod (rebuilt when the table object changes,
        # as set_block makes new ones), and the kernel's scratch.
        self._tabs: dict[bool, tuple] = {}
        self._scratch_key: tuple[int, ...] | None = None

    @property
    def dead_zone(self) -> float:
        """PWPFM dead zone d (normalised)."""
        return self.params.dead_zone

    def reset(self) -> None:
        """Reset the modulators (on mode entry)."""
        for c in self.channels:
            c.reset()
        self._open_at_end = set()

    def _const_step(self, key: tuple[int, int, int], off_mod: bool
                    ) -> tuple[tuple[int, int], ...]:
        # Sub-step on-times of a demand held over a whole sub-step (cached per block and key).
        ck = (self.allocator.block, off_mod, key)
        step = self._const.get(ck)
        if step is None:
            table = self.allocator.table_off if off_mod else self.allocator.table
            res, sub = self.resolution_ns, self.substep_ns
            step = tuple((j, int(round(frac * sub / res)) * res) for j, frac in table[key]
                         if int(round(frac * sub / res)) * res >= self.min_on_ns)
            self._const[ck] = step
        return step

    def command(self, k_att: Sequence[float], e_B: Sequence[float], k_rate: Sequence[float],
                w_B: Sequence[float], r_bias: Sequence[float] = (0.0, 0.0, 0.0), *,
                off_mod: bool = False, always_on: Sequence[int] = (),
                main_engine_on: bool = False) -> ThrusterCommand:
        """Thruster commands for one FSW cycle.

        Args:
            k_att: (3,) attitude gains, 1/rad (normalised).
            e_B: (3,) attitude error, rotation vector body → target, body axes, rad.
            k_rate: (3,) rate gains, s/rad (normalised).
            w_B: (3,) rate error (body rate minus reference rate), body axes, rad/s.
            r_bias: (3,) feed-forward + integral demand added before the clip (normalised).
            off_mod: Off-modulate the block (all four on unless torque is needed).
            always_on: Thrusters held on for the whole cycle (Δv thrusters of an RCT burn).
            main_engine_on: Main-engine valve state for the cycle.
        """
        # max(-R_MAX, min(R_MAX, x)) spelt out (the same comparisons, NaN → R_MAX).
        hi = R_MAX
        lo = -hi
        r0 = k_att[0] * e_B[0] - k_rate[0] * w_B[0] + r_bias[0]
        r0 = r0 if r0 < hi else hi
        r0 = r0 if r0 > lo else lo
        r1 = k_att[1] * e_B[1] - k_rate[1] * w_B[1] + r_bias[1]
        r1 = r1 if r1 < hi else hi
        r1 = r1 if r1 > lo else lo
        r2 = k_att[2] * e_B[2] - k_rate[2] * w_B[2] + r_bias[2]
        r2 = r2 if r2 < hi else hi
        r2 = r2 if r2 > lo else lo
        self.last_r = (r0, r1, r2)
        n_sub, sub = self.n_sub, self.substep_ns
        c0, c1, c2 = self.channels
        key0 = (c0.u, c1.u, c2.u)
        max_sw = PwpfmChannel.MAX_SWITCHES
        if self._scratch_key != (self.n_thr, n_sub, max_sw, sub, self.resolution_ns):
            self._make_scratch(max_sw)
        table = self.allocator.table_off if off_mod else self.allocator.table
        tabs = self._tabs.get(off_mod)
        if tabs is None or tabs[0] is not table:
            tabs = self._tabs[off_mod] = (table, *_table_arrays(table, self.n_thr))
        before = 0
        for j in self._open_at_end:
            before |= 1 << j
        p0, p1, p2 = c0.params, c1.params, c2.params
        sc = self._scr
        # The three channels and, if any switches, the whole schedule: compiled.
        (c0.f, c0.u, c0._decay_T, c0._decay, c1.f, c1.u, c1._decay_T, c1._decay,
         c2.f, c2.u, c2._decay_T, c2._decay, n_sw, mask, code_end) = _ck.command_cycle(
            r0, r1, r2,
            c0.f, key0[0], c0._decay_T, c0._decay, p0.km, p0.tm_s, p0.u_on, p0.u_off,
            c1.f, key0[1], c1._decay_T, c1._decay, p1.km, p1.tm_s, p1.u_on, p1.u_off,
            c2.f, key0[2], c2._decay_T, c2._decay, p2.km, p2.tm_s, p2.u_on, p2.u_off,
            self.cycle_ns, sub, n_sub, self.resolution_ns, self.min_on_ns, max_sw, before,
            self._code_base,
            tabs[1], self.n_thr, sc[0], sc[1])
        full = tuple([(j, sub) for j in always_on]) if always_on else ()
        if not n_sw:
            self.last_switches = []
            step = self._const.get((self.allocator.block, off_mod, key0))
            if step is None:
                step = self._const_step(key0, off_mod)
            self._open_at_end = {j for j, _ in step}
            step = step + full
            on_time = [0] * self.n_thr
            if not step:
                return ThrusterCommand(sub, [()] * n_sub, on_time, 0, main_engine_on)
            for j, on in step:
                on_time[j] += on * n_sub
                mask |= 1 << j
            return ThrusterCommand(sub, [step] * n_sub, on_time, mask, main_engine_on)
        # Sorted quantised switchings: (time in cycle ns, axis, new output).
        # Outputs sliced from the kernel's int buffer (no stored views: a deep copy of the
        # controller would not keep them views of its buffer).
        ibuf = sc[0]
        i_pairs, i_off, i_on, n_thr = self._layout
        # on_time (n_thr), codes (n_sub), switchings (3 n_sw) lie back to back.
        out = ibuf[i_on:i_on + n_thr + n_sub + 3 * n_sw].tolist()
        on_time = out[:n_thr]
        codes = out[n_thr:n_thr + n_sub]
        it = iter(out[n_thr + n_sub:])
        self.last_switches = list(zip(it, it, it))
        # Sub-steps by their code (kernel): most patterns repeat, so their tuples are kept.
        steps = self._steps
        schedule = list(map(steps.get, codes))
        if None in schedule:
            offs = ibuf[i_off:i_on].tolist()
            it = iter(ibuf[i_pairs:i_pairs + 2 * offs[n_sub]].tolist())
            pairs = list(zip(it, it))
            for k in range(n_sub):
                if schedule[k] is None:
                    s = tuple(pairs[offs[k]:offs[k + 1]])
                    schedule[k] = s
                    if codes[k] >= 0:
                        if len(steps) >= 4096:
                            steps.clear()
                        steps[codes[k]] = s
        if full:
            for j, on in full:
                on_time[j] += on * n_sub
                mask |= 1 << j
            schedule = [s + full for s in schedule]
        self._open_at_end = set(tabs[2][code_end])
        return ThrusterCommand(sub, schedule, on_time, mask, main_engine_on)

    def _make_scratch(self, max_sw: int) -> None:
        # Kernel buffers (_control_kernel.command_cycle) and where its outputs are in the int
        # buffer: sw, pairs, offsets, on_time, codes.
        n_thr, n_sub = self.n_thr, self.n_sub
        _, i_sw, i_q, i_pairs, i_off, i_on, i_code, n_i = _ck.int_layout(n_thr, n_sub, max_sw)
        ibuf = np.zeros(n_i, np.int64)
        fbuf = np.zeros(_ck.float_layout(n_thr, n_sub, max_sw)[1])
        self._scr = (ibuf, fbuf)
        self._layout = (i_pairs, i_off, i_on, n_thr)
        # Sub-step codes Σ (on/res) M^j need on/res < M (a sub-step's on-time is at most the
        # sub-step) and M^n_thr within int64; else none are cached (codes −1, all misses).
        base = self.substep_ns // self.resolution_ns + 2
        self._code_base = base if base ** n_thr < 2 ** 62 else 0
        self._steps: dict[int, tuple[tuple[int, int], ...]] = {}
        self._scratch_key = (n_thr, n_sub, max_sw, self.substep_ns, self.resolution_ns)


# --- control laws ------------------------------------------------------------------------------

@dataclass
class NormalControlConfig:
    """Normal-mode (3-axis inertial Sun pointing) control law.

    Attributes:
        deadband_deg: Attitude deadband per axis, deg. 8° per axis keeps the panel normal
            (error about Y and Z) inside about 11°, inside the paper's ±15°.
        tau_d_s: Rate-to-attitude time constant of the switching line, s.
        slew_clamp_deg: Attitude error fed to the PD is clamped to this norm, which limits
            slew rate to about (clamp − deadband)/τ_d = 1.2 deg/s.
    """

    deadband_deg: float = 8.0
    tau_d_s: float = 10.0
    slew_clamp_deg: float = 20.0


@dataclass
class SafeControlConfig:
    """Safe-mode (CASS-only Sun acquisition and hold) control law.

    Attributes:
        deadband_deg: Sun-pointing deadband about the two axes across the panel normal, deg.
        tau_d_s: Switching-line time constant, s.
        slew_clamp_deg: Pointing error clamp (slew rate ≈ (clamp − deadband)/τ_d), deg.
        roll_rate_deadband_dps: Rate deadband about the panel normal while holding, deg/s.
        damp_enter_dps: Rate-norm above which Safe first damps rates, deg/s.
        damp_exit_dps: Rate-norm below which rate damping ends, deg/s.
        damp_rate_deadband_dps: Rate deadband while damping or searching, deg/s.
        search_rate_dps: Search spin rate when no CASS head sees the Sun, deg/s.
        search_axis_B: (3,) search spin axis, body axes (perpendicular to the panel normal, so
            the normal sweeps a great circle; with ≥ 95° single-head coverage that finds the
            Sun within one turn from anywhere).
    """

    deadband_deg: float = 5.0
    tau_d_s: float = 10.0
    slew_clamp_deg: float = 12.0
    roll_rate_deadband_dps: float = 0.1
    damp_enter_dps: float = 1.5
    damp_exit_dps: float = 0.2
    damp_rate_deadband_dps: float = 0.05
    search_rate_dps: float = 0.8
    search_axis_B: Vec3 = (0.0, 0.0, 1.0)


def clamp_norm(e: Sequence[float], limit: float) -> Vec3:
    """``e`` scaled down to norm ``limit`` if longer (keeps the eigen-axis)."""
    n = norm(e)
    if n <= limit:
        return (e[0], e[1], e[2])
    k = limit / n
    return (k * e[0], k * e[1], k * e[2])


def panel_to_sun_rotvec(n_B: Sequence[float], sun_B: Sequence[float]) -> tuple[Vec3, float]:
    """Shortest rotation taking the panel normal onto the Sun (two axes; none about the Sun).

    Args:
        n_B: (3,) unit panel normal, body axes.
        sun_B: (3,) Sun direction (any length > 0), body axes.

    Returns:
        (rotation vector body → Sun-pointed, rad, body axes; angle between them, rad). Exactly
        anti-Sun or on the Sun the axis is +Z (any perpendicular axis works).
    """
    tn = norm(sun_B)
    t = (sun_B[0] / tn, sun_B[1] / tn, sun_B[2] / tn)
    axis = cross(n_B, t)
    s_ang = norm(axis)
    ang = math.atan2(s_ang, sum(a * b for a, b in zip(n_B, t)))
    if s_ang > 1e-12:
        return (axis[0] * ang / s_ang, axis[1] * ang / s_ang, axis[2] * ang / s_ang), ang
    return (0.0, 0.0, ang), ang


class NormalPointingLaw:
    """Normal mode: PD on the 3-axis estimated attitude error to the target.

    Args:
        controller: Shared PD/PWPFM/allocation chain.
        config: Gains.
    """

    def __init__(self, controller: AttitudeController, config: NormalControlConfig) -> None:
        self.ctl = controller
        self.config = config

    def command(self, e_B: Sequence[float], w_B: Sequence[float]) -> ThrusterCommand:
        """Commands from the attitude error (rotation vector body → target, rad) and the
        estimated body rate (rad/s)."""
        cfg = self.config
        d = self.ctl.dead_zone
        db = math.radians(cfg.deadband_deg)
        ka = d / db
        kr = ka * cfg.tau_d_s
        e = clamp_norm(e_B, math.radians(cfg.slew_clamp_deg))
        return self.ctl.command((ka, ka, ka), e, (kr, kr, kr), w_B)

    def command_sun_hold(self, panel_normal_B: Sequence[float], sun_B: Sequence[float] | None,
                         w_B: Sequence[float]) -> ThrusterCommand:
        """Commands while the attitude is unknown (no star-sensor fix yet): the same law on the
        CASS panel-to-Sun error (two axes, nothing about the Sun line), or on the rates alone
        when the CASS sees no Sun. The vehicle then stays in the Sun cone instead of slewing
        towards a target measured from an arbitrary attitude.

        Args:
            panel_normal_B: (3,) unit panel normal, body axes.
            sun_B: (3,) CASS Sun direction, body axes, or None.
            w_B: (3,) estimated body rate, rad/s.
        """
        e = (0.0, 0.0, 0.0) if sun_B is None else panel_to_sun_rotvec(panel_normal_B, sun_B)[0]
        return self.command(e, w_B)


class SafeModeLaw:
    """Safe mode on CASS and gyro only: rate damping, Sun search, acquisition and hold.

    Phases: ``RATE_DAMP`` (rate norm above ``damp_enter_dps`` until below ``damp_exit_dps``),
    then each cycle ``SUN_HOLD`` (Sun vector valid: PD on the panel-normal-to-Sun error, rates
    damped), ``SUN_STEER`` (only some heads lit: PD towards the current-weighted mean of the lit
    boresights) or ``SUN_SEARCH`` (no head lit: spin about ``search_axis_B``).

    Args:
        controller: Shared PD/PWPFM/allocation chain.
        config: Gains and thresholds.
        panel_normal_B: (3,) panel normal, body axes.
        boresights_B: The three CASS head boresights, body axes (FSW's knowledge).
    """

    def __init__(self, controller: AttitudeController, config: SafeControlConfig,
                 panel_normal_B: Sequence[float], boresights_B: Sequence[Sequence[float]]) -> None:
        self.ctl = controller
        self.config = config
        self.n = tuple(panel_normal_B)
        self.boresights = tuple(tuple(b) for b in boresights_B)
        self.phase = "RATE_DAMP"
        self.pointing_error_rad = math.nan

    def reset(self) -> None:
        """Start again from rate damping (on Safe entry)."""
        self.phase = "RATE_DAMP"
        self.pointing_error_rad = math.nan

    def command(self, sun_B: Vec3 | None, currents: Sequence[float], threshold: float,
                w_B: Sequence[float]) -> ThrusterCommand:
        """Commands for one cycle.

        Args:
            sun_B: (3,) CASS Sun vector, body axes, or None.
            currents: (3,) CASS head currents (fraction of normal incidence).
            threshold: Current above which a head sees the Sun.
            w_B: (3,) estimated body rate, rad/s.
        """
        cfg = self.config
        d = self.ctl.dead_zone
        rate = norm(w_B)
        if self.phase == "RATE_DAMP":
            if rate < math.radians(cfg.damp_exit_dps):
                self.phase = "SUN_SEARCH"
        elif rate > math.radians(cfg.damp_enter_dps):
            self.phase = "RATE_DAMP"
        kd = d / math.radians(cfg.damp_rate_deadband_dps)
        if self.phase == "RATE_DAMP":
            self.pointing_error_rad = (math.nan if sun_B is None else
                                       math.atan2(norm(cross(self.n, sun_B)),
                                                  sum(a * b for a, b in zip(self.n, sun_B))))
            return self.ctl.command((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (kd, kd, kd), w_B)

        target = sun_B
        if target is not None:
            self.phase = "SUN_HOLD"
        else:
            lit = [(c, b) for c, b in zip(currents, self.boresights) if c >= threshold]
            if lit:
                s = [sum(c * b[i] for c, b in lit) for i in range(3)]
                target = (s[0], s[1], s[2])
                self.phase = "SUN_STEER"
            else:
                self.phase = "SUN_SEARCH"
        if target is None:
            self.pointing_error_rad = math.nan
            wr = math.radians(cfg.search_rate_dps)
            a = cfg.search_axis_B
            w_err = (w_B[0] - wr * a[0], w_B[1] - wr * a[1], w_B[2] - wr * a[2])
            return self.ctl.command((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (kd, kd, kd), w_err)

        e, ang = panel_to_sun_rotvec(self.n, target)
        self.pointing_error_rad = ang if self.phase == "SUN_HOLD" else math.nan
        e = clamp_norm(e, math.radians(cfg.slew_clamp_deg))
        db = math.radians(cfg.deadband_deg)
        ka = d / db
        kr = ka * cfg.tau_d_s
        k_roll = d / math.radians(cfg.roll_rate_deadband_dps)
        # Gains per body axis: the panel normal is +X in this vehicle; project generally by
        # weighting each axis with how much it lies across the normal.
        n = self.n
        k_att = tuple(ka * (1.0 - n[i] * n[i]) for i in range(3))
        k_rate = tuple(kr * (1.0 - n[i] * n[i]) + k_roll * n[i] * n[i] for i in range(3))
        return self.ctl.command(k_att, e, k_rate, w_B)


@dataclass
class TrackingControlConfig:
    """Tracking law of the Δv sequencer (slews, settle, burn): PID + feed-forward.

    Gains come from a closed-loop bandwidth and the nominal axis inertia, per axis i:
    ``k_att,i = J_ii ω_n² / τ̄_i``, ``k_rate,i = 2 ζ ω_n J_ii / τ̄_i`` (normalised by the block's
    axis torque τ̄_i), integral ``k_att,i / T_i``. With the PWPFM quasi-linear (duty ≈ r) this
    gives a second-order loop at ω_n.

    Attributes:
        bandwidth_rad_s: ω_n, rad/s. The rate loop (2 ζ ω_n) stays well below the 10 Hz FSW
            rate with its one-cycle delay.
        damping: ζ.
        integral_time_s: T_i, s (0 disables the integral term). Cancels the steady torque of
            a main-engine thrust line off the centre of mass.
        integral_limit: Clip of the integral demand (normalised).
        error_clamp_deg: Error fed to the law is clamped to this norm (a large error then
            slews back at a moderate rate instead of saturating), deg.
        pwpfm: Modulator of the tracking law (small dead zone, short pulses).
    """

    bandwidth_rad_s: float = 1.2
    damping: float = 0.9
    integral_time_s: float = 6.0
    integral_limit: float = 0.5
    error_clamp_deg: float = 3.0
    pwpfm: PwpfmParams = field(default_factory=tracking_pwpfm)


class TrackingLaw:
    """Tight 3-axis tracking of a moving reference (PID + rate and torque feed-forward).

    Args:
        controller: PD/PWPFM/allocation chain with the tracking PWPFM.
        config: Gains.
        inertia_B_kgm2: Nominal inertia the FSW assumes, body axes, kg m² (rows).
        dt_s: FSW cycle, s (integral step).
    """

    def __init__(self, controller: AttitudeController, config: TrackingControlConfig,
                 inertia_B_kgm2: Sequence[Sequence[float]], dt_s: float) -> None:
        self.ctl = controller
        self.config = config
        self.J = tuple(tuple(float(x) for x in row) for row in inertia_B_kgm2)
        self.dt_s = dt_s
        self.integral: list[float] = [0.0, 0.0, 0.0]
        """Integral demand per axis (normalised)."""

    def reset(self) -> None:
        """Reset the modulators and the integrator (on entry into tracking)."""
        self.ctl.reset()
        self.integral = [0.0, 0.0, 0.0]

    def command(self, e_B: Sequence[float], w_err_B: Sequence[float],
                torque_ff_B: Sequence[float] = (0.0, 0.0, 0.0), *, integrate: bool = False,
                off_mod: bool = False, always_on: Sequence[int] = (),
                main_engine_on: bool = False) -> ThrusterCommand:
        """Commands for one cycle.

        Args:
            e_B: (3,) error, rotation vector body → reference, body axes, rad.
            w_err_B: (3,) body rate minus reference rate, body axes, rad/s.
            torque_ff_B: (3,) feed-forward torque (reference acceleration), body axes, N m.
            integrate: Run the integral term this cycle (else it is held).
            off_mod, always_on, main_engine_on: See :meth:`AttitudeController.command`.
        """
        cfg = self.config
        wn, z = cfg.bandwidth_rad_s, cfg.damping
        tau = self.ctl.allocator.axis_torque_nm
        J = self.J
        e = clamp_norm(e_B, math.radians(cfg.error_clamp_deg))
        k_att = [J[i][i] * wn * wn / tau[i] for i in range(3)]
        k_rate = [2.0 * z * wn * J[i][i] / tau[i] for i in range(3)]
        integ = self.integral
        if integrate and cfg.integral_time_s > 0.0:
            lim = cfg.integral_limit
            k = self.dt_s / cfg.integral_time_s
            for i in range(3):
                integ[i] = max(-lim, min(lim, integ[i] + k * k_att[i] * e[i]))
        bias = [integ[i] + torque_ff_B[i] / tau[i] for i in range(3)]
        return self.ctl.command(k_att, e, k_rate, w_err_B, bias, off_mod=off_mod,
                                always_on=always_on, main_engine_on=main_engine_on)
