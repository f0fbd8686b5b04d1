"""Predicates over telemetry that print as plain English (F´ integration-test style).

A predicate is evaluated against a :class:`TelemetryView` (current values by parameter name and
the events seen since a point) and reports what it saw, so a failed ``verify`` or a timed-out
``wait_for`` names the value that was there::

    >>> p = all_of(equals("gnc_mode", "NORMAL"), less_than("att_err_deg", 1.0))
    >>> str(p)
    'gnc_mode equals NORMAL and att_err_deg is less than 1.0'
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, Protocol


class TelemetryView(Protocol):
    """What predicates read."""

    def value(self, name: str) -> Any:
        """Current engineering value of a parameter (KeyError when unknown)."""

    def events(self) -> Sequence[dict[str, Any]]:
        """Onboard and ground events seen since the predicate's wait or verify began, oldest
        first (``{"name", "args", "obt_ns", ...}``)."""


class Predicate:
    """A named boolean condition on telemetry.

    Args:
        description: The condition in words.
        test: ``test(view) -> bool``.
        names: Parameters the condition reads (reported when it fails).
    """

    def __init__(self, description: str, test: Callable[[TelemetryView], bool],
                 names: Sequence[str] = ()) -> None:
        self.description = description
        self._test = test
        self.names = tuple(names)

    def __call__(self, view: TelemetryView) -> bool:
        return bool(self._test(view))

    def observed(self, view: TelemetryView) -> dict[str, Any]:
        """The values this predicate reads, as seen now."""
        out: dict[str, Any] = {}
        for n in self.names:
            try:
                out[n] = view.value(n)
            except KeyError:
                out[n] = "<unknown parameter>"
        return out

    def __str__(self) -> str:
        return self.description

    def __repr__(self) -> str:
        return f"Predicate({self.description!r})"

    def __and__(self, other: Predicate) -> Predicate:
        return all_of(self, other)

    def __or__(self, other: Predicate) -> Predicate:
        return any_of(self, other)

    def __invert__(self) -> Predicate:
        return not_(self)


def _num(v: Any) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return math.nan
    return x


def _fmt(v: Any) -> str:
    return v if isinstance(v, str) else repr(v)


def equals(name: str, expected: Any) -> Predicate:
    """``name`` equals ``expected`` (enumeration labels compare as text)."""
    return Predicate(f"{name} equals {_fmt(expected)}",
                     lambda tm: tm.value(name) == expected, (name,))


def not_equals(name: str, value: Any) -> Predicate:
    """``name`` differs from ``value``."""
    return Predicate(f"{name} is not {_fmt(value)}", lambda tm: tm.value(name) != value, (name,))


def one_of(name: str, values: Sequence[Any]) -> Predicate:
    """``name`` is one of ``values``."""
    vals = tuple(values)
    return Predicate(f"{name} is one of {', '.join(_fmt(v) for v in vals)}",
                     lambda tm: tm.value(name) in vals, (name,))


def greater_than(name: str, limit: float) -> Predicate:
    """``name`` > ``limit`` (NaN is never greater)."""
    return Predicate(f"{name} is greater than {limit:g}",
                     lambda tm: _num(tm.value(name)) > limit, (name,))


def less_than(name: str, limit: float) -> Predicate:
    """``name`` < ``limit`` (NaN is never less)."""
    return Predicate(f"{name} is less than {limit:g}",
                     lambda tm: _num(tm.value(name)) < limit, (name,))


def within(name: str, low: float, high: float) -> Predicate:
    """``low`` ≤ ``name`` ≤ ``high``."""
    if not low <= high:
        raise ValueError(f"within({name!r}, {low}, {high}): low must not exceed high")
    return Predicate(f"{name} is within [{low:g}, {high:g}]",
                     lambda tm: low <= _num(tm.value(name)) <= high, (name,))


def near(name: str, value: float, tolerance: float) -> Predicate:
    """``|name − value| ≤ tolerance``."""
    return Predicate(f"{name} is {value:g} ± {tolerance:g}",
                     lambda tm: abs(_num(tm.value(name)) - value) <= tolerance, (name,))


def bits_set(name: str, mask: int) -> Predicate:
    """Every bit of ``mask`` is set in the integer parameter ``name``."""
    return Predicate(f"{name} has bits 0x{mask:X} set",
                     lambda tm: (int(_num(tm.value(name)) if math.isfinite(_num(tm.value(name)))
                                     else 0) & mask) == mask, (name,))


def event(name: str, **args: Any) -> Predicate:
    """An event ``name`` (with these argument values) arrived since the wait began."""
    what = f"event {name}" + (f" with {', '.join(f'{k}={_fmt(v)}' for k, v in args.items())}"
                              if args else "")

    def test(tm: TelemetryView) -> bool:
        for ev in tm.events():
            if ev.get("name") == name and all(ev.get("args", {}).get(k) == v
                                              for k, v in args.items()):
                return True
        return False

    return Predicate(f"{what} is received", test)


def all_of(*preds: Predicate) -> Predicate:
    """Every predicate holds."""
    return Predicate(" and ".join(p.description for p in preds),
                     lambda tm: all(p(tm) for p in preds),
                     tuple(n for p in preds for n in p.names))


def any_of(*preds: Predicate) -> Predicate:
    """At least one predicate holds."""
    return Predicate(" or ".join(f"({p.description})" if " and " in p.description
                                 else p.description for p in preds),
                     lambda tm: any(p(tm) for p in preds),
                     tuple(n for p in preds for n in p.names))


def not_(pred: Predicate) -> Predicate:
    """The predicate does not hold."""
    return Predicate(f"not ({pred.description})", lambda tm: not pred(tm), pred.names)
