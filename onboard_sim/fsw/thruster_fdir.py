"""Thruster FDIR: failed-off and stuck-on RCTs detected from their firing confirmations.

Each RCT has a chamber-pressure switch (:meth:`onboard_sim.actuators.ThrusterBank.confirmation_mask`)
that closes when the thruster fires; the vehicle reports the switches of the previous cycle with
the sensors (``SensorFrame.rct_confirm_mask``). The monitor compares them with what the FSW
commanded in that cycle:

* failed off (reason ``NO_FIRING``): commanded and not confirmed, for a total commanded on-time
  of at least ``off_on_time_s`` over at least ``off_cycles`` commanded cycles, with no
  confirmation in between (one confirmation clears the count);
* stuck on (reason ``UNCOMMANDED_FIRING``): confirmed in ``stuck_cycles`` consecutive cycles in
  which it was not commanded.

A cycle in which several thrusters were commanded and none confirmed is a common cause
(pressurisation, propellant, power), not a thruster failure: it counts against no thruster.
Declared thrusters go through the FSW's declaration path (block takeover, the matched inner
partner dropped), as a ground declaration would, with the reason and ``autonomous`` set.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass

NO_FIRING = "NO_FIRING"
"""Declaration reason: commanded without firing confirmation (failed off)."""
UNCOMMANDED_FIRING = "UNCOMMANDED_FIRING"
"""Declaration reason: firing confirmed without command (stuck on)."""
GROUND = "GROUND"
"""Declaration reason: a ground telecommand."""


@dataclass(frozen=True)
class ThrusterFdirConfig:
    """Thresholds of the thruster monitor.

    Attributes:
        enabled: Declare failures autonomously.
        off_on_time_s: Commanded on-time without confirmation before a failed-off
            declaration, s (50 ms: a few Normal-mode pulses, half a cycle of the descent's
            off-modulated block).
        off_cycles: Commanded cycles without confirmation needed as well (persistence).
        stuck_cycles: Consecutive uncommanded cycles with confirmation before a stuck-on
            declaration.
    """

    enabled: bool = True
    off_on_time_s: float = 0.05
    off_cycles: int = 3
    stuck_cycles: int = 5


class ThrusterMonitor:
    """Per-thruster persistence counters (module docstring).

    Args:
        config: Thresholds.
        n: Number of thrusters (bit i of the masks is thruster i).
    """

    def __init__(self, config: ThrusterFdirConfig, n: int) -> None:
        self.config = config
        self.n = int(n)
        self._off_ns = [0] * self.n
        self._off_cycles = [0] * self.n
        self._stuck = [0] * self.n
        self._off_limit_ns = int(round(config.off_on_time_s * 1e9))
        self.confirm_mask = 0
        """Confirmation mask of the latest cycle (bit i: RCT i fired)."""

    def reset(self, index: int) -> None:
        """Forget thruster ``index``'s counts (its declaration was cleared)."""
        self._off_ns[index] = self._off_cycles[index] = self._stuck[index] = 0

    def update(self, on_time_ns: Sequence[int], confirm_mask: int, declared: Collection[int]
               ) -> list[tuple[int, str]]:
        """One cycle: the previous cycle's commands against its confirmations.

        Args:
            on_time_ns: (n,) commanded on-time per thruster over the previous cycle, ns.
            confirm_mask: Bit i set: RCT i's pressure switch closed in that cycle.
            declared: Thrusters already declared failed (not checked again).

        Returns:
            ``(index, reason)`` of the thrusters to declare failed now, in index order.
        """
        self.confirm_mask = confirm_mask
        cfg = self.config
        if not cfg.enabled:
            return []
        commanded = [i for i in range(self.n) if on_time_ns[i] > 0]
        common_cause = len(commanded) > 1 and not any(confirm_mask >> i & 1 for i in commanded)
        out: list[tuple[int, str]] = []
        for i in range(self.n):
            if i in declared:
                continue
            fired = bool(confirm_mask >> i & 1)
            if on_time_ns[i] > 0:
                self._stuck[i] = 0
                if fired:
                    self._off_ns[i] = self._off_cycles[i] = 0
                elif not common_cause:
                    self._off_ns[i] += int(on_time_ns[i])
                    self._off_cycles[i] += 1
                    if (self._off_ns[i] >= self._off_limit_ns
                            and self._off_cycles[i] >= cfg.off_cycles):
                        out.append((i, NO_FIRING))
            elif fired:
                self._stuck[i] += 1
                if self._stuck[i] >= cfg.stuck_cycles:
                    out.append((i, UNCOMMANDED_FIRING))
            else:
                self._stuck[i] = 0
        return out
