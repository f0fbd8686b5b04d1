"""Transmission interlocks: dictionary conditions a telecommand must meet to leave the ground.

The spacecraft dictionary's top-level ``interlocks`` list names, for one or more commands, the
vehicle mode and telemetry values that must hold when the command is transmitted::

    interlocks:
      - name: BURN_PROPELLANT
        commands: [DV_START]
        reason: Below the 20 kg critical limit the tanks may run dry mid-burn.
        when: {engine: MAIN}              # optional: only for these argument values
        max_age_s: 5.0                    # optional: telemetry older than this is stale
        require:
          - {mode: [NORMAL]}                                  # the vehicle mode
          - {parameter: fuel_kg, min: 20.0}                   # >=
          - {parameter: rate_x_dps, abs_max: 1.0}             # |value| <=
          - {parameter: dvs_state, equals: CONFIGURED}        # enum label, bool or number
          - {parameter: dvs_state, in: [IDLE, COMPLETE]}
          - {parameter: predescent_steps, mask: 0x1FF, equals: 0x1FF}   # bits

Comparators: ``equals``, ``in``, ``min`` (value >= min), ``max`` (value <= max), ``abs_max``
(|value| <= abs_max); several in one condition must all hold. ``mask`` (unsigned integer
parameters) ANDs the raw value before ``equals``/``in``. Values are engineering values in the
parameter's unit.

The ground evaluates every interlock of a command against the latest telemetry immediately
before transmission: at submission for a normal command, at release for a held critical one (the
state that matters is the one when it goes out). A parameter never received, older than
``max_age_s`` (default: 3 intervals of its packet, the console's "stale", but at least
:data:`MIN_MAX_AGE_S`), or NaN counts as violated: the ground fails safe when it cannot see
the vehicle. A violated interlock refuses the command (:class:`InterlockError`, HTTP 409)
unless a user with the ``override_interlock`` right overrides it by name (or all of them); the
override is recorded on the command and in the audit trail.

:func:`parse_interlocks` validates the section for :func:`groundops.dictionary.load`;
:func:`evaluate` checks one command.
"""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from .errors import ArgumentError, DictionaryError

if TYPE_CHECKING:
    from .dictionary import CommandDef, Dictionary, ParameterDef

#: Interlock names: upper-case identifiers (they appear in requests and the audit trail).
NAME_RE = re.compile(r"^[A-Z][A-Z0-9_]{1,63}$")
COMPARATORS = ("equals", "in", "min", "max", "abs_max")
_INTERLOCK_KEYS = {"name", "commands", "reason", "when", "require", "max_age_s"}
_CONDITION_KEYS = {"parameter", "mode", "mask", *COMPARATORS}
_UNSIGNED = ("u8", "u16", "u32")
_NUMERIC = ("u8", "u16", "u32", "i8", "i16", "i32", "f32", "f64")
MIN_MAX_AGE_S = 2.0
"""Floor of the default freshness bound, ground s: a 10 Hz packet is stale after 2 s, not
0.3 s, so a sim run slower than real time or a jittery link does not block commanding (LOS is
declared within 3 s anyway)."""

#: ``lookup(parameter) -> (engineering value, ground reception time ns)`` or None (never seen).
Lookup = Callable[[str], "tuple[Any, int | None] | None"]


# ---------------------------------------------------------------------------------------------
# Model
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Condition:
    """One requirement on one telemetry parameter (or the vehicle mode).

    Attributes:
        parameter: Telemetry parameter (for a mode condition: the mode parameter).
        ops: ``(comparator, operand)`` pairs, all of which must hold.
        mask: Bit mask ANDed onto the (integer) value first, or None.
        unit: The parameter's unit, for messages.
        is_mode: True for a ``{mode: [...]}`` condition.
    """

    parameter: str
    ops: tuple[tuple[str, Any], ...]
    mask: int | None = None
    unit: str | None = None
    is_mode: bool = False

    @property
    def text(self) -> str:
        """The condition as people write it, e.g. ``fuel_kg >= 20 kg``."""
        unit = f" {self.unit}" if self.unit else ""
        lhs = f"{self.parameter} & {self.mask:#05X}".replace("0X", "0x") if self.mask is not None \
            else self.parameter
        parts = []
        for op, val in self.ops:
            if op == "equals":
                parts.append(f"{lhs} == {self._fmt(val)}{unit if _is_num(val) else ''}")
            elif op == "in":
                parts.append(f"{lhs} in [{', '.join(self._fmt(v) for v in val)}]")
            elif op == "min":
                parts.append(f"{lhs} >= {self._fmt(val)}{unit}")
            elif op == "max":
                parts.append(f"{lhs} <= {self._fmt(val)}{unit}")
            else:  # abs_max
                parts.append(f"|{lhs}| <= {self._fmt(val)}{unit}")
        return " and ".join(parts)

    def _fmt(self, v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if self.mask is not None and isinstance(v, int):
            return f"{v:#05X}".replace("0X", "0x")
        if isinstance(v, float):
            return f"{v:g}"
        return str(v)

    def format_value(self, value: Any) -> str:
        """A current value as shown in messages (hex when masked)."""
        if value is None or (isinstance(value, float) and math.isnan(value)):
            return "not available (NaN)" if value is not None else "none"
        if self.mask is not None and isinstance(value, int) and not isinstance(value, bool):
            return f"{value:#06X}".replace("0X", "0x")
        unit = f" {self.unit}" if self.unit and _is_num(value) else ""
        if isinstance(value, float):
            return f"{value:.6g}{unit}"
        return f"{self._fmt(value)}{unit}"

    def holds(self, value: Any) -> bool:
        """Whether ``value`` (engineering) meets the condition; None and NaN never do."""
        if value is None or (isinstance(value, float) and not math.isfinite(value)):
            return False
        if self.mask is not None:
            if isinstance(value, bool) or not isinstance(value, int):
                return False
            value = value & self.mask
        for op, operand in self.ops:
            if op == "equals":
                if not _same(value, operand):
                    return False
            elif op == "in":
                if not any(_same(value, o) for o in operand):
                    return False
            else:
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    return False
                if op == "min" and not value >= operand:
                    return False
                if op == "max" and not value <= operand:
                    return False
                if op == "abs_max" and not abs(value) <= operand:
                    return False
        return True

    def describe(self) -> dict[str, Any]:
        """JSON-ready."""
        return {"parameter": self.parameter, "condition": self.text,
                **({"mode": True} if self.is_mode else {})}


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _same(a: Any, b: Any) -> bool:
    # True == 1 in Python; a bool parameter only equals a bool operand (types checked at load).
    if isinstance(a, bool) or isinstance(b, bool):
        return isinstance(a, bool) and isinstance(b, bool) and a is b
    return a == b


@dataclass(frozen=True)
class Interlock:
    """A named transmission interlock of one or more commands.

    Attributes:
        name: Upper-case name, unique in the dictionary.
        commands: The commands it guards.
        reason: Why, for the operator who hits it.
        require: Conditions that must all hold at transmission.
        when: ``(argument, raw values)`` pairs: the interlock applies only when every named
            argument has one of its values (empty: always).
        when_text: ``when`` as written (labels), for messages.
        max_age_s: Telemetry older than this is stale, s; None: 3 packet intervals (at least
            :data:`MIN_MAX_AGE_S`).
    """

    name: str
    commands: tuple[str, ...]
    reason: str
    require: tuple[Condition, ...]
    when: tuple[tuple[str, tuple[Any, ...]], ...] = ()
    when_text: str = ""
    max_age_s: float | None = None

    def applies(self, cmd: CommandDef, args: Mapping[str, Any]) -> bool:
        """Whether the interlock guards this command with these (validated) arguments."""
        if cmd.name not in self.commands:
            return False
        fields = {f.name: f for f in cmd.args}
        for arg, raws in self.when:
            try:
                raw = fields[arg].to_raw(args[arg])
            except (KeyError, ArgumentError):
                return True      # cannot tell: guard it (fail safe)
            if raw not in raws:
                return False
        return True

    def describe(self) -> dict[str, Any]:
        """JSON-ready, for the command catalogue."""
        return {"name": self.name, "reason": self.reason,
                "conditions": [c.text for c in self.require],
                "when": self.when_text or None, "max_age_s": self.max_age_s}


@dataclass(frozen=True)
class Violation:
    """One condition of one interlock that does not hold (or cannot be checked) now.

    Attributes:
        interlock: Interlock name.
        reason: The interlock's reason.
        condition: The condition, as text.
        parameter: Telemetry parameter.
        value: Its latest engineering value (None when never received or NaN).
        unit: Its unit.
        state: ``violated`` (fresh value fails), ``stale`` (too old) or ``missing`` (never
            received, or NaN).
        age_s: Age of the value at evaluation, s (None when missing).
        max_age_s: Freshness bound used, s.
        value_text: The value as shown in the message.
    """

    interlock: str
    reason: str
    condition: str
    parameter: str
    value: Any
    unit: str | None
    state: str
    age_s: float | None
    max_age_s: float
    value_text: str

    @property
    def message(self) -> str:
        """One sentence for people."""
        if self.state == "violated":
            return (f"{self.interlock} needs {self.condition}, but {self.parameter} is "
                    f"{self.value_text} now ({self.reason})")
        if self.state == "stale":
            return (f"{self.interlock} needs {self.condition}, but the latest {self.parameter} "
                    f"({self.value_text}) is {self.age_s:.1f} s old, beyond {self.max_age_s:g} s: "
                    "telemetry is stale, so the interlock counts as violated (fail safe); check "
                    f"the link and that the parameter's housekeeping packet is enabled "
                    f"({self.reason})")
        what = ("is not available (NaN)" if self.value_text.startswith("not available")
                else "has not been received yet")
        return (f"{self.interlock} needs {self.condition}, but {self.parameter} {what}: the "
                f"interlock counts as violated (fail safe) ({self.reason})")

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        value = self.value
        if isinstance(value, float) and not math.isfinite(value):
            value = None
        return {"interlock": self.interlock, "condition": self.condition,
                "parameter": self.parameter, "value": value, "unit": self.unit,
                "state": self.state, "age_s": None if self.age_s is None else round(self.age_s, 3),
                "max_age_s": self.max_age_s, "reason": self.reason, "message": self.message}


OVERRIDE_HINT = ("to transmit it anyway, a flight director repeats the request with "
                 "\"override_interlocks\": [\"NAME\", ...] (or true for every interlock); the "
                 "override is recorded on the command and in the audit trail")


class InterlockError(ArgumentError):
    """A command was refused because transmission interlocks are violated (HTTP 409).

    An :class:`~groundops.errors.ArgumentError` with rule ``interlock`` (the command as a whole
    breaks a dictionary rule), so whatever handles a refused command handles this one too.

    Attributes:
        command: Command name.
        violations: What does not hold, one entry per failed condition.
        command_id: The held command's id when the refusal came at release (else None).
    """

    def __init__(self, command: str, violations: Sequence[Violation], *,
                 command_id: int | None = None) -> None:
        self.command = command
        self.violations = list(violations)
        self.command_id = command_id
        names = list(dict.fromkeys(v.interlock for v in self.violations))
        where = (f"held command {command_id} ({command}) not released" if command_id is not None
                 else f"{command} not sent")
        super().__init__(None, "interlock",
                         f"{where}: interlock {', '.join(names)} violated. "
                         + " ".join(v.message + "." for v in self.violations)
                         + f" It stays {'held' if command_id is not None else 'unsent'}; "
                         + OVERRIDE_HINT + ".")

    @property
    def interlocks(self) -> list[str]:
        """Names of the violated interlocks, in dictionary order."""
        return list(dict.fromkeys(v.interlock for v in self.violations))

    def as_dict(self) -> dict[str, Any]:
        """The JSON ``detail`` of the HTTP 409."""
        return {"message": str(self), "rule": "interlock", "command": self.command,
                "command_id": self.command_id, "interlocks": self.interlocks,
                "violations": [v.as_dict() for v in self.violations],
                "override": OVERRIDE_HINT}


# ---------------------------------------------------------------------------------------------
# Evaluation
# ---------------------------------------------------------------------------------------------


def store_lookup(store: Any) -> Lookup:
    """A :data:`Lookup` over a :class:`groundops.telemetry.TelemetryStore` (its current values)."""

    def lookup(name: str) -> tuple[Any, int | None] | None:
        with store.lock:
            pv = store.values.get(name)
            return None if pv is None else (pv.value, pv.ground_ns)

    return lookup


def interlocks_for(dictionary: Dictionary, cmd: CommandDef,
                   args: Mapping[str, Any]) -> list[Interlock]:
    """The dictionary's interlocks guarding ``cmd`` with these arguments."""
    return [i for i in getattr(dictionary, "interlocks", ()) if i.applies(cmd, args)]


def evaluate(dictionary: Dictionary, cmd: CommandDef, args: Mapping[str, Any], lookup: Lookup,
             now_ns: int) -> tuple[list[Interlock], list[Violation]]:
    """Check every interlock of a command against the latest telemetry.

    Args:
        dictionary: The spacecraft dictionary.
        cmd: The command.
        args: Its validated engineering arguments.
        lookup: Latest value and ground reception time of a parameter.
        now_ns: Ground time of the check (the clock the reception times use), ns.

    Returns:
        ``(interlocks that apply, violations)``; no violations means clear to send.
    """
    from .telemetry import STALE_INTERVALS   # lazy: telemetry imports the dictionary module

    applying = interlocks_for(dictionary, cmd, args)
    violations: list[Violation] = []
    for il in applying:
        for cond in il.require:
            pdef = dictionary.parameters[cond.parameter]
            max_age = il.max_age_s if il.max_age_s is not None else max(
                MIN_MAX_AGE_S, STALE_INTERVALS * dictionary.packets[pdef.packet].interval_ms / 1e3)
            got = lookup(cond.parameter)
            value, t_ns = got if got is not None else (None, None)
            state = None
            age = None if t_ns is None else (now_ns - t_ns) / 1e9
            if t_ns is None or value is None or (isinstance(value, float)
                                                 and not math.isfinite(value)):
                state = "missing"
            elif age is not None and age > max_age:
                state = "stale"
            elif not cond.holds(value):
                state = "violated"
            if state is not None:
                violations.append(Violation(il.name, il.reason, cond.text, cond.parameter,
                                            value, cond.unit, state, age, max_age,
                                            cond.format_value(value)))
    return applying, violations


def resolve_override(applying: Sequence[Interlock], override: bool | Sequence[str] | None,
                     command: str) -> set[str]:
    """The interlock names an override request covers.

    Args:
        applying: Interlocks guarding the command.
        override: True (every interlock), a list of names, or None/False (none).
        command: Command name, for the error message.

    Raises:
        ArgumentError: a name is not an interlock of this command (rule ``override``).
    """
    if override is None or override is False:
        return set()
    if override is True:
        return {i.name for i in applying}
    if isinstance(override, str) or not isinstance(override, Sequence):
        raise ArgumentError("override_interlocks", "override", "override_interlocks must be "
                            "true or a list of interlock names")
    known = {i.name for i in applying}
    for name in override:
        if name not in known:
            raise ArgumentError("override_interlocks", "override",
                                f"{name!r} is not an interlock of {command} (with these "
                                f"arguments); its interlocks are "
                                f"{', '.join(sorted(known)) or 'none'}")
    return set(override)


# ---------------------------------------------------------------------------------------------
# Loading (called by groundops.dictionary.load)
# ---------------------------------------------------------------------------------------------

Fail = Callable[[str, str], DictionaryError]


def _suggest(name: Any, known: Sequence[str]) -> str:
    close = difflib.get_close_matches(str(name), list(known), n=3) if isinstance(name, str) else []
    return f"; did you mean {' or '.join(close)}?" if close else ""


def _mode_parameter(parameters: Mapping[str, ParameterDef],
                    modes: Mapping[str, int]) -> ParameterDef | None:
    for p in parameters.values():
        if p.type == "enum" and p.enum is not None and dict(p.enum) == dict(modes):
            return p
    return None


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _parse_condition(obj: Any, entry: str, *, parameters: Mapping[str, ParameterDef],
                     modes: Mapping[str, int], fail: Fail) -> Condition:
    if not isinstance(obj, dict):
        raise fail(entry, "a condition must be a mapping like {parameter: fuel_kg, min: 20} or "
                          "{mode: [NORMAL]}")
    extra = set(obj) - _CONDITION_KEYS
    if extra:
        raise fail(entry, f"unknown key '{sorted(map(str, extra))[0]}'; a condition takes "
                          f"parameter or mode, optional mask, and {', '.join(COMPARATORS)}")
    if ("parameter" in obj) == ("mode" in obj):
        raise fail(entry, "a condition needs exactly one of 'parameter' or 'mode'")
    if "mode" in obj:
        if set(obj) != {"mode"}:
            raise fail(entry, "a mode condition takes only 'mode: [MODE, ...]'")
        want = obj["mode"]
        want = [want] if isinstance(want, str) else want
        if not isinstance(want, list) or not want:
            raise fail(f"{entry}.mode", "must be a mode name or a non-empty list of them")
        for m in want:
            if not isinstance(m, str) or m not in modes:
                raise fail(f"{entry}.mode", f"unknown mode {m!r}; modes are "
                                            f"{', '.join(modes)}{_suggest(m, list(modes))}")
        mp = _mode_parameter(parameters, modes)
        if mp is None:
            raise fail(f"{entry}.mode", "no telemetry parameter carries the mode (type enum, "
                                        "enum: mode); add one or use a parameter condition")
        ops = (("equals", want[0]),) if len(want) == 1 else (("in", tuple(want)),)
        return Condition(mp.name, ops, None, None, is_mode=True)

    name = obj["parameter"]
    if not isinstance(name, str) or name not in parameters:
        raise fail(f"{entry}.parameter", f"unknown telemetry parameter {name!r}"
                                         f"{_suggest(name, list(parameters))}; GET "
                                         "/api/parameters lists them")
    p = parameters[name]
    comps = [c for c in COMPARATORS if c in obj]
    if not comps:
        raise fail(entry, f"a condition on {name} needs a comparator: {', '.join(COMPARATORS)}")
    if p.type == "bytes":
        raise fail(f"{entry}.parameter", f"{name} is a bytes field; it cannot be interlocked")
    mask = obj.get("mask")
    if "mask" in obj:
        if p.type not in _UNSIGNED or p.calibration:
            raise fail(f"{entry}.mask", f"mask applies to uncalibrated unsigned integers; {name} "
                                        f"is {p.type}{' (calibrated)' if p.calibration else ''}")
        hi = {"u8": 0xFF, "u16": 0xFFFF, "u32": 0xFFFFFFFF}[p.type]
        if isinstance(mask, bool) or not isinstance(mask, int) or not 0 < mask <= hi:
            raise fail(f"{entry}.mask", f"must be an integer 1..{hi:#x} for {p.type}, got {mask!r}")
        if any(c in obj for c in ("min", "max", "abs_max")):
            raise fail(entry, "a masked condition takes equals or in (bit patterns), not "
                              "min/max/abs_max")
    ops: list[tuple[str, Any]] = []
    for comp in comps:
        val = obj[comp]
        where = f"{entry}.{comp}"
        if comp in ("equals", "in"):
            vals = val if comp == "in" else [val]
            if comp == "in" and (not isinstance(val, list) or not val):
                raise fail(where, "must be a non-empty list of values")
            for v in vals:
                if p.type == "enum":
                    labels = list(p.enum or {})
                    if not isinstance(v, str) or v not in labels:
                        raise fail(where, f"{v!r} is not a value of {name}; use one of "
                                          f"{', '.join(labels)}")
                elif p.type == "bool":
                    if not isinstance(v, bool):
                        raise fail(where, f"{name} is a bool: compare with true or false, "
                                          f"got {v!r}")
                elif not _number(v):
                    raise fail(where, f"{name} is a number ({p.type}); got {v!r}")
                elif mask is not None and (not isinstance(v, int) or v & ~mask):
                    raise fail(where, f"{v!r} has bits outside the mask {mask:#x}")
            ops.append((comp, tuple(vals) if comp == "in" else val))
        else:
            if p.type not in _NUMERIC:
                raise fail(where, f"{comp} needs a numeric parameter; {name} is {p.type} (use "
                                  "equals or in)")
            if not _number(val):
                raise fail(where, f"must be a finite number, got {val!r}")
            if comp == "abs_max" and val < 0:
                raise fail(where, f"must not be negative, got {val!r}")
            ops.append((comp, float(val) if isinstance(val, float) else val))
    if "min" in obj and "max" in obj and obj["min"] > obj["max"]:
        raise fail(entry, f"min {obj['min']} is above max {obj['max']}: it can never hold")
    return Condition(name, tuple(ops), mask, p.unit)


def parse_interlocks(obj: Any, *, commands: Mapping[str, CommandDef],
                     parameters: Mapping[str, ParameterDef], modes: Mapping[str, int],
                     fail: Fail) -> tuple[Interlock, ...]:
    """Validate the dictionary's ``interlocks`` section.

    Args:
        obj: The section as loaded from YAML (None: no interlocks).
        commands: The dictionary's commands by name.
        parameters: Its telemetry parameters by name.
        modes: Its modes (name -> value).
        fail: ``fail(entry, reason)`` -> the loader's :class:`DictionaryError`.

    Returns:
        The interlocks in file order.

    Raises:
        DictionaryError: an entry is malformed, or names an unknown command, argument,
            parameter, mode or value.
    """
    if obj is None:
        return ()
    if not isinstance(obj, list):
        raise fail("interlocks", "must be a list of interlocks (name, commands, reason, require)")
    out: list[Interlock] = []
    seen: dict[str, str] = {}
    for i, il in enumerate(obj):
        entry = f"interlocks[{i}]"
        if not isinstance(il, dict):
            raise fail(entry, "must be a mapping with name, commands, reason and require")
        name = il.get("name")
        if not isinstance(name, str) or not NAME_RE.match(name):
            raise fail(entry, f"needs 'name:' in upper case (A-Z, 0-9, _; 2..64 characters), "
                              f"got {name!r}")
        entry = f"{entry} ({name})"
        if name in seen:
            raise fail(entry, f"duplicate interlock name {name!r} (also at {seen[name]})")
        seen[name] = entry
        extra = set(il) - _INTERLOCK_KEYS
        if extra:
            raise fail(entry, f"unknown key '{sorted(map(str, extra))[0]}'; allowed keys are "
                              f"{', '.join(sorted(_INTERLOCK_KEYS))}")
        cmds = il.get("commands")
        cmds = [cmds] if isinstance(cmds, str) else cmds
        if not isinstance(cmds, list) or not cmds:
            raise fail(f"{entry}.commands", "must be a command name or a non-empty list of them")
        for c in cmds:
            if not isinstance(c, str) or c not in commands:
                raise fail(f"{entry}.commands", f"unknown command {c!r}"
                                                f"{_suggest(c, list(commands))}")
        reason = il.get("reason")
        if not isinstance(reason, str) or not reason.strip():
            raise fail(entry, "needs a 'reason:' telling the operator why the interlock exists")
        max_age = il.get("max_age_s")
        if max_age is not None and (not _number(max_age) or max_age <= 0):
            raise fail(f"{entry}.max_age_s", f"must be a positive number of seconds, got "
                                             f"{max_age!r}")
        when_obj = il.get("when") or {}
        if not isinstance(when_obj, dict):
            raise fail(f"{entry}.when", "must map argument names to a value or a list of values")
        when: list[tuple[str, tuple[Any, ...]]] = []
        texts: list[str] = []
        for arg, want in when_obj.items():
            vals = want if isinstance(want, list) else [want]
            if not vals:
                raise fail(f"{entry}.when.{arg}", "needs at least one value")
            raws: list[Any] = []
            for c in cmds:
                f = next((a for a in commands[c].args if a.name == arg), None)
                if f is None:
                    names = ", ".join(a.name for a in commands[c].args) or "none"
                    raise fail(f"{entry}.when", f"{c} has no argument {arg!r}; its arguments are "
                                                f"{names}")
                for v in vals:
                    try:
                        raw = f.to_raw(v)
                    except ArgumentError as exc:
                        raise fail(f"{entry}.when.{arg}", exc.message) from None
                    except (TypeError, ValueError, OverflowError) as exc:
                        raise fail(f"{entry}.when.{arg}", f"{v!r} is not a value of {arg} "
                                                          f"({exc})") from None
                    if raw not in raws:
                        raws.append(raw)
            when.append((str(arg), tuple(raws)))
            texts.append(f"{arg} in [{', '.join(map(str, vals))}]" if len(vals) > 1
                         else f"{arg} = {vals[0]}")
        req = il.get("require")
        if not isinstance(req, list) or not req:
            raise fail(f"{entry}.require", "must be a non-empty list of conditions")
        conds = tuple(_parse_condition(c, f"{entry}.require[{j}]", parameters=parameters,
                                       modes=modes, fail=fail) for j, c in enumerate(req))
        out.append(Interlock(name, tuple(cmds), " ".join(reason.split()), conds, tuple(when),
                             ", ".join(texts), float(max_age) if max_age is not None else None))
    return tuple(out)
