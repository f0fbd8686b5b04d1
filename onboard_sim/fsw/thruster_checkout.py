"""Pre-descent RCT checkout: every thruster not declared failed is test-fired, one at a time.

Before PDI only the active outer block fires (attitude control), so a failed-off RCT of the
standby block or of the inner ring would otherwise be found in Braking, after the ground built
its braking plan. The paper handles a single RCT failure before the descent ("no active fault
detection and reconfiguration of the actuation system is planned during descent"): this
sequencer makes such a failure visible then.

Each thruster in turn gets ``pulse_cycles`` cycles with a ``pulse_on_s`` opening at the start
of the cycle (3 × 20 ms = 60 ms: above the thruster FDIR's 50 ms and 3-cycle persistence), then
``gap_cycles`` quiet cycles in which the FDIR (:mod:`onboard_sim.fsw.thruster_fdir`) sees the
last pulse's confirmation and, without one, declares the thruster failed (reason
``NO_FIRING``) through the FSW's declaration path. Meanwhile the tracking law holds the attitude
the vehicle had when the checkout started, on the active block, and corrects each pulse's
disturbance. The sequencer itself declares nothing: it only fires, and reports which thrusters
it fired and which of them the FDIR declared (event THR_CHECKOUT).
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass

from ..frames import Quat
from .attitude_control import ThrusterCommand
from .dv_sequencer import Reference


@dataclass(frozen=True)
class ThrusterCheckoutConfig:
    """Timing of the checkout pulses.

    Attributes:
        pulse_on_s: Opening per pulse cycle, from the start of the cycle, s (a multiple of the
            physics sub-step, 10 ms).
        pulse_cycles: Consecutive cycles with a pulse per thruster (≥ the FDIR's
            ``off_cycles``; ``pulse_on_s × pulse_cycles`` ≥ its ``off_on_time_s``).
        gap_cycles: Quiet cycles after a thruster's pulses (≥ 1: the FDIR checks a cycle's
            command at the start of the next one; the rest lets the hold damp the pulse).
    """

    pulse_on_s: float = 0.02
    pulse_cycles: int = 3
    gap_cycles: int = 7


def add_pulse(cmd: ThrusterCommand, index: int, n_steps: int) -> None:
    """Hold thruster ``index`` fully open for the first ``n_steps`` sub-steps of ``cmd``.

    A sub-step in which the control law already opens it is widened to the full sub-step (the
    on-time is not counted twice).

    Args:
        cmd: The cycle's command, changed in place.
        index: Thruster (bit of ``on_mask``).
        n_steps: Sub-steps from the start of the cycle.
    """
    sub = cmd.substep_ns
    sched = list(cmd.schedule)
    for k in range(min(n_steps, len(sched))):
        step = sched[k]
        before = sum(on for j, on in step if j == index)
        sched[k] = tuple(p for p in step if p[0] != index) + ((index, sub),)
        cmd.on_time_ns[index] += sub - before
    cmd.schedule = sched
    if cmd.on_time_ns[index] > 0:
        cmd.on_mask |= 1 << index


class ThrusterCheckout:
    """The test-firing sequence (module docstring).

    Args:
        config: Pulse timing.
        substep_ns: Physics sub-step = modulator resolution, ns.
    """

    def __init__(self, config: ThrusterCheckoutConfig, substep_ns: int) -> None:
        self.config = config
        self.pulse_steps = max(1, int(round(config.pulse_on_s * 1e9 / substep_ns)))
        self._queue: list[int] = []
        self._current: int | None = None
        self._k = 0
        self._tested = 0
        self._hold_q: Quat | None = None
        self.events: list[tuple[str, dict]] = []
        """Events to report (THR_CHECKOUT at the end), emptied by the FSW."""

    @property
    def active(self) -> bool:
        """A checkout is in progress."""
        return self._hold_q is not None

    def start(self, candidates: Sequence[int], q_BI: Quat) -> None:
        """Start testing ``candidates`` in order, holding attitude ``q_BI`` (w-first)."""
        self._queue = list(candidates)
        self._current = None
        self._k = 0
        self._tested = 0
        self._hold_q = q_BI

    def hold_reference(self) -> Reference:
        """Attitude reference while the checkout runs: the attitude at its start, at rest."""
        assert self._hold_q is not None
        return Reference(self._hold_q)

    def step(self, cmd: ThrusterCommand, declared: Collection[int]) -> None:
        """One cycle: add the test pulse to ``cmd`` (in place), or finish the checkout.

        Args:
            cmd: The hold's command for the cycle.
            declared: Thrusters declared failed now (a thruster declared since the start is
                skipped; the tested ones declared are the checkout's result).
        """
        cfg = self.config
        if self._current is not None and self._k >= cfg.pulse_cycles + cfg.gap_cycles:
            self._current = None
        if self._current is None:
            while self._queue and self._queue[0] in declared:
                self._queue.pop(0)
            if not self._queue:
                self._finish(declared, aborted=False)
                return
            self._current = self._queue.pop(0)
            self._k = 0
        # A thruster declared failed during its own pulses (the FDIR, or the ground) is not
        # opened again.
        if self._k < cfg.pulse_cycles and self._current not in declared:
            add_pulse(cmd, self._current, self.pulse_steps)
            self._tested |= 1 << self._current
        self._k += 1

    def abort(self, declared: Collection[int]) -> None:
        """Stop now (NORMAL left, a Δv sequence or the burn-start hold took over)."""
        if self.active:
            self._finish(declared, aborted=True)

    def _finish(self, declared: Collection[int], aborted: bool) -> None:
        failed = sum(1 << j for j in declared if self._tested >> j & 1)
        self.events.append(("THR_CHECKOUT", {"tested_mask": self._tested, "failed_mask": failed,
                                             "aborted": aborted}))
        self._hold_q = None
        self._queue = []
        self._current = None
