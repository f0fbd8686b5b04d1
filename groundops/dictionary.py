"""The spacecraft dictionary (ICD): commands, telemetry packets, events and the mode graph.

One declarative YAML file (``onboard_sim/dictionary.yaml`` by default) is loaded by both the onboard
software and the ground segment. :func:`load` validates it completely: a malformed dictionary fails
at load with the file, the entry and the reason (:class:`groundops.errors.DictionaryError`).

Wire layout (mission-defined, big-endian): command application data is the command's arguments in
order; housekeeping source data is the SID (u16) followed by the packet's parameters in order; event
source data is the event id (u16) followed by its arguments in order.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from functools import partial
from pathlib import Path
from typing import Any

import yaml

from ._interlocks import Interlock, parse_interlocks
from .errors import ArgumentError, DictionaryError

DEFAULT_DICTIONARY = Path(__file__).resolve().parent.parent / "onboard_sim" / "dictionary.yaml"

#: Wire type name -> struct format character (big-endian, see ``_STRUCT_PREFIX``). ``bytes`` is
#: a fixed-size byte array (``size`` bytes, struct ``"<size>s"``): image thumbnails, bit maps.
WIRE_TYPES: dict[str, str] = {
    "u8": "B", "u16": "H", "u32": "I", "i8": "b", "i16": "h", "i32": "i",
    "f32": "f", "f64": "d", "bool": "B", "enum": "B", "bytes": "s",
}
#: Largest ``bytes`` field, bytes.
MAX_BYTES_SIZE = 4096
_INT_RANGES: dict[str, tuple[int, int]] = {
    "u8": (0, 0xFF), "u16": (0, 0xFFFF), "u32": (0, 0xFFFFFFFF),
    "i8": (-0x80, 0x7F), "i16": (-0x8000, 0x7FFF), "i32": (-0x80000000, 0x7FFFFFFF),
    "bool": (0, 1), "enum": (0, 0xFF),
}
_STRUCT_PREFIX = ">"
SEVERITIES = ("info", "low", "medium", "high")
LIMIT_SEVERITIES = ("warning", "critical")
CRITICALITIES = ("normal", "critical")


def _enum_raw_tm(labels: Mapping[str, int] | None, value: Any) -> int:
    """:meth:`Field.to_raw_tm` of an ``enum`` field."""
    return labels[value] if isinstance(value, str) and labels else int(value)


def _bool_raw_tm(value: Any) -> int:
    """:meth:`Field.to_raw_tm` of a ``bool`` field."""
    return int(bool(value))


def _int_raw_tm(lo: int, hi: int, value: Any) -> int:
    """:meth:`Field.to_raw_tm` of an uncalibrated integer field: NaN -> 0, saturated."""
    raw = float(value)
    if not math.isfinite(raw):
        return 0
    return min(hi, max(lo, int(round(raw))))


@dataclass(frozen=True)
class Field:
    """A typed value on the wire: a command argument, a telemetry parameter or an event argument.

    Attributes:
        name: Field name, unique within its command, packet or event.
        type: Wire type, one of :data:`WIRE_TYPES`.
        unit: Engineering unit, or ``None``.
        description: One line for people.
        enum: Label -> raw value for ``enum`` fields, else ``None``.
        min: Lowest allowed engineering value (commands), or ``None``.
        max: Highest allowed engineering value (commands), or ``None``.
        calibration: Polynomial coefficients raw -> engineering (``c0 + c1*raw + ...``), or ``None``.
        default: Default engineering value offered to operators, or ``None``.
        size: Length of a ``bytes`` field, bytes (``None`` for the other types).

    A ``bytes`` field's engineering (and decoded raw) value is its content as a lowercase hex
    string, so it stays JSON-ready on the ground; onboard it is given as ``bytes`` (or a hex
    string, or a sequence of 0..255), shorter content padded with zeros.
    """

    name: str
    type: str
    unit: str | None = None
    description: str = ""
    enum: Mapping[str, int] | None = None
    min: float | None = None
    max: float | None = None
    calibration: tuple[float, ...] | None = None
    default: Any = None
    size: int | None = None

    @property
    def fmt(self) -> str:
        """struct format of the raw value."""
        if self.type == "bytes":
            return f"{self.size}s"
        return WIRE_TYPES[self.type]

    def _to_bytes(self, value: Any, strict: bool) -> bytes:
        """A ``bytes`` field's value as exactly ``size`` bytes (zero-padded)."""
        n = int(self.size or 0)
        if isinstance(value, (bytes, bytearray, memoryview)):
            b = bytes(value)
        elif isinstance(value, str):
            try:
                b = bytes.fromhex(value)
            except ValueError:
                if strict:
                    raise ArgumentError(self.name, "type", f"'{self.name}' must be hex digits "
                                        f"({n} bytes); got {value[:20]!r}") from None
                b = b""
        elif isinstance(value, (list, tuple)) or hasattr(value, "tobytes"):
            try:
                b = bytes(bytearray(int(x) for x in (value.tolist() if hasattr(value, "tolist")
                                                     else value)))
            except (TypeError, ValueError):
                if strict:
                    raise ArgumentError(self.name, "type", f"'{self.name}' must be a list of "
                                        "integers 0..255") from None
                b = b""
        else:
            if strict:
                raise ArgumentError(self.name, "type", f"'{self.name}' must be {n} bytes (bytes, "
                                    f"hex string or list of 0..255); got {type(value).__name__}")
            b = b""          # telemetry "unavailable" (0, NaN): all zeros
        if len(b) > n:
            if strict:
                raise ArgumentError(self.name, "range", f"'{self.name}' holds {n} bytes; got "
                                    f"{len(b)}")
            b = b[:n]
        return b + bytes(n - len(b))

    @property
    def enum_labels(self) -> dict[int, str]:
        """Raw value -> label of an ``enum`` field (empty otherwise)."""
        return {v: k for k, v in (self.enum or {}).items()}

    # -- engineering <-> raw -------------------------------------------------------------------
    def to_raw(self, value: Any) -> int | float:
        """Engineering value -> raw wire value, checking type and range.

        Raises:
            ArgumentError: the value has the wrong type, is out of range or not in the enumeration.
        """
        if self.type == "enum":
            assert self.enum is not None
            if isinstance(value, str):
                if value not in self.enum:
                    raise ArgumentError(self.name, "enum", f"'{self.name}' must be one of "
                                        f"{', '.join(self.enum)}; got '{value}'")
                return self.enum[value]
            if isinstance(value, int) and not isinstance(value, bool) and value in self.enum_labels:
                return value
            raise ArgumentError(self.name, "enum", f"'{self.name}' must be one of "
                                f"{', '.join(self.enum)}; got {value!r}")
        if self.type == "bool":
            if not isinstance(value, bool):
                raise ArgumentError(self.name, "type", f"'{self.name}' must be true or false; "
                                    f"got {value!r}")
            return int(value)
        if self.type == "bytes":
            return self._to_bytes(value, strict=True)  # type: ignore[return-value]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ArgumentError(self.name, "type", f"'{self.name}' must be a number ({self.type}); "
                                f"got {value!r}")
        if isinstance(value, int) and abs(value) > 2**64:
            # Beyond every wire type (and beyond float: math.isfinite would overflow).
            raise ArgumentError(self.name, "range", f"'{self.name}' has {len(str(abs(value)))} "
                                f"digits; it does not fit in {self.type}")
        if not math.isfinite(value):
            raise ArgumentError(self.name, "type", f"'{self.name}' must be a finite number")
        self._check_range(value)
        raw: float = value
        if self.calibration:
            raw = self._invert_calibration(value)
        if self.type.startswith(("u", "i")):
            if not self.calibration and float(value) != int(value):
                raise ArgumentError(self.name, "type", f"'{self.name}' must be a whole number "
                                    f"({self.type}); got {value!r}")
            lo, hi = _INT_RANGES[self.type]
            raw_int = int(round(raw))
            if not lo <= raw_int <= hi:
                raise ArgumentError(self.name, "range", f"'{self.name}' = {value!r} does not fit "
                                    f"in {self.type}")
            return raw_int
        if self.type == "f32" and abs(raw) > 3.4028234663852886e38:
            raise ArgumentError(self.name, "range", f"'{self.name}' = {value!r} does not fit in "
                                "f32")
        return float(raw)

    def to_raw_tm(self, value: Any) -> int | float:
        """Engineering value -> raw value for telemetry: saturates integers, lets NaN through.

        Telemetry must always go out: a sensor reading beyond the raw range is clamped to it (the
        ground sees the saturated value) rather than dropping the packet.
        """
        if self.type == "enum":
            return _enum_raw_tm(self.enum, value)
        if self.type == "bool":
            return _bool_raw_tm(value)
        if self.type == "bytes":
            return self._to_bytes(value, strict=False)  # type: ignore[return-value]
        raw = float(value)
        if self.calibration and math.isfinite(raw):
            raw = self._invert_calibration(raw)
        if self.type.startswith(("u", "i")):
            return _int_raw_tm(*_INT_RANGES[self.type], raw)
        return raw

    def tm_converter(self) -> Callable[[Any], int | float | bytes]:
        """:meth:`to_raw_tm` specialised once for this field's type (the housekeeping hot path).

        The returned function gives exactly ``to_raw_tm``'s result (a test checks both agree).
        """
        if self.type == "bytes" or self.calibration:
            return self.to_raw_tm
        if self.type == "enum":
            return partial(_enum_raw_tm, self.enum)
        if self.type == "bool":
            return _bool_raw_tm
        if self.type.startswith(("u", "i")):
            return partial(_int_raw_tm, *_INT_RANGES[self.type])
        return float

    def _check_range(self, value: float) -> None:
        unit = f" {self.unit}" if self.unit else ""
        if self.min is not None and value < self.min:
            raise ArgumentError(self.name, "range", f"'{self.name}' = {value}{unit} is below its "
                                f"minimum {self.min}{unit}")
        if self.max is not None and value > self.max:
            raise ArgumentError(self.name, "range", f"'{self.name}' = {value}{unit} is above its "
                                f"maximum {self.max}{unit}")

    def _invert_calibration(self, value: float) -> float:
        assert self.calibration is not None
        c0, c1 = self.calibration[0], self.calibration[1]
        return (value - c0) / c1

    def to_eng(self, raw: int | float) -> Any:
        """Raw wire value -> engineering value (label for enums, bool for bools)."""
        if self.type == "enum":
            return self.enum_labels.get(int(raw), f"UNKNOWN({int(raw)})")
        if self.type == "bool":
            return bool(raw)
        if self.type == "bytes":
            return raw.hex() if isinstance(raw, (bytes, bytearray)) else str(raw)
        if self.calibration:
            return float(sum(c * raw**i for i, c in enumerate(self.calibration)))
        return raw

    def describe(self) -> dict[str, Any]:
        """JSON-ready description for the HTTP catalogue."""
        return {
            "name": self.name, "type": self.type, "unit": self.unit, "min": self.min,
            "max": self.max, "enum": list(self.enum) if self.enum else None,
            "default": self.default, "description": self.description,
            **({"size": self.size} if self.type == "bytes" else {}),
        }


class _Layout:
    """Packs and unpacks an ordered list of fields (big-endian)."""

    def __init__(self, fields: Sequence[Field]) -> None:
        self.fields = tuple(fields)
        self._struct = struct.Struct(_STRUCT_PREFIX + "".join(f.fmt for f in fields))
        self._has_bytes = any(f.type == "bytes" for f in self.fields)
        self._tm_plan = tuple((f.name, f.tm_converter()) for f in self.fields)

    @property
    def size(self) -> int:
        """Packed size in bytes."""
        return self._struct.size

    def pack_eng(self, values: Mapping[str, Any]) -> bytes:
        """Engineering values (by name) -> bytes. Raises ArgumentError naming the field."""
        unknown = set(values) - {f.name for f in self.fields}
        if unknown:
            name = sorted(unknown)[0]
            raise ArgumentError(name, "unknown", f"unknown argument '{name}'; expected "
                                f"{', '.join(f.name for f in self.fields) or 'no arguments'}")
        raws = []
        for f in self.fields:
            if f.name not in values:
                raise ArgumentError(f.name, "missing", f"argument '{f.name}' is missing")
            raws.append(f.to_raw(values[f.name]))
        return self._struct.pack(*raws)

    def pack_tm(self, values: Mapping[str, Any]) -> bytes:
        """Engineering telemetry values -> bytes (saturating, NaN allowed; see Field.to_raw_tm)."""
        return self._struct.pack(*[conv(values[name]) for name, conv in self._tm_plan])

    def unpack_raw(self, data: bytes) -> tuple[Any, ...]:
        """Bytes -> raw values (a ``bytes`` field as its hex string). Raises struct.error if the
        length is wrong."""
        raws = self._struct.unpack(data)
        if self._has_bytes:
            return tuple(r.hex() if isinstance(r, bytes) else r for r in raws)
        return raws

    def unpack_eng(self, data: bytes) -> dict[str, Any]:
        """Bytes -> engineering values by name."""
        return {f.name: f.to_eng(r) for f, r in zip(self.fields, self.unpack_raw(data))}


@dataclass(frozen=True)
class CommandDef:
    """A telecommand: PUS service/subtype, typed arguments, criticality and allowed modes."""

    name: str
    description: str
    apid: int
    service: int
    subtype: int
    args: tuple[Field, ...]
    criticality: str = "normal"
    criticality_reason: str | None = None
    allowed_modes: tuple[str, ...] = ()
    layout: _Layout = field(repr=False, compare=False, default=None)  # type: ignore[assignment]

    @property
    def is_critical(self) -> bool:
        """True when the ground must hold the command for a flight director's release."""
        return self.criticality == "critical"

    def encode_args(self, args: Mapping[str, Any]) -> bytes:
        """Validated engineering arguments -> application data. Raises ArgumentError."""
        return self.layout.pack_eng(args)

    def decode_args(self, app_data: bytes) -> dict[str, Any]:
        """Application data -> engineering arguments. Raises ArgumentError on a bad length/value."""
        if len(app_data) != self.layout.size:
            raise ArgumentError(None, "length", f"{self.name} takes {self.layout.size} bytes of "
                                f"application data, got {len(app_data)}")
        out: dict[str, Any] = {}
        for f, raw in zip(self.args, self.layout.unpack_raw(app_data)):
            if f.type == "enum" and raw not in f.enum_labels:
                raise ArgumentError(f.name, "enum", f"'{f.name}' raw value {raw} is not in the "
                                    "enumeration")
            if f.type == "bool" and raw not in (0, 1):
                raise ArgumentError(f.name, "type", f"'{f.name}' raw value {raw} is not a bool")
            eng = f.to_eng(raw)
            if f.type not in ("enum", "bool", "bytes"):
                # NaN passes both limit comparisons: refuse non-finite values explicitly.
                if not math.isfinite(eng):
                    raise ArgumentError(f.name, "range", f"'{f.name}' raw value {eng} is not a "
                                        "finite number")
                # The ground sends a limit as the nearest f32, which may lie just outside it.
                if f.type == "f32" and not f.calibration:
                    eng = next((float(b) for b in (f.min, f.max) if b is not None
                                and abs(b) < 3.4e38
                                and struct.unpack(">f", struct.pack(">f", b))[0] == eng), eng)
                f._check_range(eng)
            out[f.name] = eng
        return out

    def describe(self) -> dict[str, Any]:
        """JSON-ready description for ``GET /api/commands``."""
        return {
            "name": self.name, "description": self.description, "apid": self.apid,
            "service": self.service, "subtype": self.subtype, "criticality": self.criticality,
            "criticality_reason": self.criticality_reason, "allowed_modes": list(self.allowed_modes),
            "args": [a.describe() for a in self.args],
        }


@dataclass(frozen=True)
class Limits:
    """Limit ranges per severity: severity -> (low, high), either bound may be None."""

    ranges: Mapping[str, tuple[float | None, float | None]]

    def check(self, value: float) -> str:
        """Worst severity violated by ``value``: "ok", "warning" or "critical"."""
        worst = "ok"
        if isinstance(value, float) and math.isnan(value):
            return worst
        for sev in LIMIT_SEVERITIES:
            lo, hi = self.ranges.get(sev, (None, None))
            if (lo is not None and value < lo) or (hi is not None and value > hi):
                worst = sev
        return worst


@dataclass(frozen=True)
class ParameterDef(Field):
    """A telemetry parameter: a :class:`Field` plus its packet and limits (default and per mode)."""

    packet: str = ""
    limits: Limits | None = None
    mode_limits: Mapping[str, Limits] = field(default_factory=dict)

    def limits_for(self, mode: str | None) -> Limits | None:
        """Limits that apply in ``mode`` (the per-mode override, else the default)."""
        if mode is not None and mode in self.mode_limits:
            return self.mode_limits[mode]
        return self.limits


@dataclass(frozen=True)
class PacketDef:
    """A housekeeping packet TM[3,25]: structure id, default interval and parameters."""

    name: str
    sid: int
    description: str
    interval_ms: int
    parameters: tuple[ParameterDef, ...]
    layout: _Layout = field(repr=False, compare=False, default=None)  # type: ignore[assignment]

    def encode(self, values: Mapping[str, Any]) -> bytes:
        """Engineering values -> source data (SID u16 + parameters); saturating, NaN allowed.

        Raises:
            KeyError: a parameter of the packet is missing from ``values``.
        """
        return struct.pack(">H", self.sid) + self.layout.pack_tm(values)

    def decode(self, source_data: bytes) -> dict[str, tuple[Any, Any]]:
        """Source data -> {name: (raw, engineering)}. Raises ValueError on a bad SID or length."""
        if len(source_data) != 2 + self.layout.size:
            raise ValueError(f"{self.name}: expected {2 + self.layout.size} bytes of source data, "
                             f"got {len(source_data)}")
        raws = self.layout.unpack_raw(source_data[2:])
        return {p.name: (r, p.to_eng(r)) for p, r in zip(self.parameters, raws)}


@dataclass(frozen=True)
class EventDef:
    """An ST[05] event report: id, severity (-> subtype 1..4) and typed arguments."""

    id: int
    name: str
    severity: str
    description: str
    args: tuple[Field, ...]
    layout: _Layout = field(repr=False, compare=False, default=None)  # type: ignore[assignment]

    @property
    def subtype(self) -> int:
        """TM[5,x] subtype for this severity (1 info .. 4 high)."""
        return SEVERITIES.index(self.severity) + 1

    def encode(self, args: Mapping[str, Any]) -> bytes:
        """Engineering args -> source data (event id u16 + args); saturating like telemetry."""
        return struct.pack(">H", self.id) + self.layout.pack_tm(args)


@dataclass(frozen=True)
class Transition:
    """An edge of the mode graph."""

    from_mode: str
    to_mode: str
    kind: str  # "autonomous" | "commanded"
    trigger: str | None = None
    command: str | None = None  # the dedicated command of a commanded edge; None: SET_MODE


@dataclass(frozen=True)
class FailureCode:
    """A documented ST[01] failure code."""

    code: int
    name: str
    description: str


@dataclass
class Dictionary:
    """A loaded, validated spacecraft dictionary. Build it with :func:`load`."""

    path: Path
    vehicle: str
    spacecraft_id: int
    apids: dict[str, int]
    epoch_ns: int
    modes: dict[str, int]
    mode_descriptions: dict[str, str]
    mode_graph: tuple[Transition, ...]
    failure_codes: dict[str, FailureCode]
    commands: dict[str, CommandDef]
    packets: dict[str, PacketDef]
    events: dict[str, EventDef]
    enumerations: dict[str, dict[str, int]]
    interlocks: tuple[Interlock, ...] = ()
    """Transmission interlocks (groundops._interlocks), checked by the ground only."""

    def __post_init__(self) -> None:
        self.commands_by_key = {(c.apid, c.service, c.subtype): c for c in self.commands.values()}
        self.packets_by_sid = {p.sid: p for p in self.packets.values()}
        self.events_by_id = {e.id: e for e in self.events.values()}
        self.parameters: dict[str, ParameterDef] = {
            p.name: p for pk in self.packets.values() for p in pk.parameters}
        self.codes_by_value = {c.code: c for c in self.failure_codes.values()}

    def code(self, name: str) -> int:
        """Numeric ST[01] failure code of a documented failure name."""
        return self.failure_codes[name].code

    def transition_allowed(self, from_mode: str, to_mode: str, kind: str = "commanded", *,
                           command: str = "SET_MODE") -> bool:
        """True when the mode graph has an edge ``from_mode -> to_mode`` of this kind.

        A commanded edge that names its own command (e.g. DESCENT_ENTER) is not open to SET_MODE.
        """
        return any(t.from_mode == from_mode and t.to_mode == to_mode and t.kind == kind
                   and (kind != "commanded" or (t.command or "SET_MODE") == command)
                   for t in self.mode_graph)

    def check_command_in_mode(self, cmd: CommandDef, args: Mapping[str, Any],
                              mode: str | None) -> None:
        """Mode rules for a command: allowed modes and, for SET_MODE, the mode graph.

        Raises:
            ArgumentError: with rule ``mode`` or ``transition`` when not allowed.
        """
        if mode is None:
            return
        if cmd.allowed_modes and mode not in cmd.allowed_modes:
            raise ArgumentError(None, "mode", f"{cmd.name} is not allowed in {mode} mode; allowed "
                                f"in {', '.join(cmd.allowed_modes)}")
        target = args.get("mode") if cmd.name == "SET_MODE" else None
        if target is not None and not self.transition_allowed(mode, str(target)):
            allowed = [t.to_mode for t in self.mode_graph
                       if t.from_mode == mode and t.kind == "commanded" and t.command is None]
            raise ArgumentError("mode", "transition", f"{mode} -> {target} is not a commanded "
                                f"transition of the mode graph; from {mode} you may command "
                                f"{', '.join(allowed) or 'nothing'}")


# ---------------------------------------------------------------------------------------------
# Loading and validation
# ---------------------------------------------------------------------------------------------


class _Ctx:
    """Where we are in the file, for error messages."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def fail(self, entry: str, reason: str) -> DictionaryError:
        return DictionaryError(self.path, entry, reason)


def _req(ctx: _Ctx, obj: Any, key: str, entry: str, types: type | tuple[type, ...]) -> Any:
    if not isinstance(obj, dict):
        raise ctx.fail(entry, "must be a mapping")
    if key not in obj:
        raise ctx.fail(entry, f"missing required key '{key}'")
    val = obj[key]
    if not isinstance(val, types) or isinstance(val, bool) and bool not in _as_tuple(types):
        raise ctx.fail(f"{entry}.{key}", f"must be {_type_names(types)}, got {val!r}")
    return val


def _as_tuple(types: type | tuple[type, ...]) -> tuple[type, ...]:
    return types if isinstance(types, tuple) else (types,)


def _type_names(types: type | tuple[type, ...]) -> str:
    return " or ".join(t.__name__ for t in _as_tuple(types))


def _check_keys(ctx: _Ctx, obj: dict, allowed: set[str], entry: str) -> None:
    extra = set(obj) - allowed
    if extra:
        raise ctx.fail(entry, f"unknown key '{sorted(extra, key=str)[0]}'; allowed keys are "
                       f"{', '.join(sorted(allowed))}")


_FIELD_KEYS = {"name", "type", "unit", "description", "enum", "values", "min", "max",
               "calibration", "default", "limits", "size"}


def _parse_field(ctx: _Ctx, obj: Any, entry: str, enums: Mapping[str, Mapping[str, int]],
                 *, kind: str) -> dict[str, Any]:
    name = _req(ctx, obj, "name", entry, str)
    entry = f"{entry} ({name})"
    _check_keys(ctx, obj, _FIELD_KEYS, entry)
    typ = _req(ctx, obj, "type", entry, str)
    if typ not in WIRE_TYPES:
        raise ctx.fail(f"{entry}.type", f"unknown type '{typ}'; use one of "
                       f"{', '.join(WIRE_TYPES)}")
    enum: dict[str, int] | None = None
    if typ == "enum":
        if "values" in obj:
            enum = obj["values"]
            if not isinstance(enum, dict) or not enum:
                raise ctx.fail(f"{entry}.values", "must be a non-empty mapping label -> value")
        elif "enum" in obj:
            ref = obj["enum"]
            if not isinstance(ref, str) or ref not in enums:
                raise ctx.fail(f"{entry}.enum", f"unknown enumeration '{ref}'; known: "
                               f"{', '.join(enums)}")
            enum = dict(enums[ref])
        else:
            raise ctx.fail(entry, "an enum needs 'enum: <enumeration name>' or 'values: {...}'")
        for label, value in enum.items():
            if not isinstance(label, str) or not isinstance(value, int) or not 0 <= value <= 255:
                raise ctx.fail(f"{entry}.values", f"'{label}: {value}' must map a label to 0..255")
        if len(set(enum.values())) != len(enum):
            raise ctx.fail(f"{entry}.values", "two labels share one value")
    elif "enum" in obj or "values" in obj:
        raise ctx.fail(entry, f"'enum'/'values' only apply to type enum, not {typ}")
    size = None
    if typ == "bytes":
        size = obj.get("size")
        if isinstance(size, bool) or not isinstance(size, int) or not 1 <= size <= MAX_BYTES_SIZE:
            raise ctx.fail(f"{entry}.size", f"a bytes field needs 'size: <1..{MAX_BYTES_SIZE}>', "
                           f"got {size!r}")
        for key in ("min", "max", "calibration", "limits"):
            if key in obj:
                raise ctx.fail(f"{entry}.{key}", f"'{key}' does not apply to a bytes field")
    elif "size" in obj:
        raise ctx.fail(f"{entry}.size", f"'size' applies to type bytes only, not {typ}")
    lo, hi = obj.get("min"), obj.get("max")
    for key, val in (("min", lo), ("max", hi)):
        if val is not None and (isinstance(val, bool) or not isinstance(val, (int, float))):
            raise ctx.fail(f"{entry}.{key}", f"must be a number, got {val!r}")
    if lo is not None and hi is not None and lo > hi:
        raise ctx.fail(entry, f"min {lo} is above max {hi}")
    if typ in _INT_RANGES and typ not in ("bool", "enum") and "calibration" not in obj:
        tlo, thi = _INT_RANGES[typ]
        for key, val in (("min", lo), ("max", hi)):
            if val is not None and not tlo <= val <= thi:
                raise ctx.fail(f"{entry}.{key}", f"{val} does not fit in {typ} ({tlo}..{thi})")
    cal = obj.get("calibration")
    if cal is not None:
        if (not isinstance(cal, list) or len(cal) < 2
                or not all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in cal)):
            raise ctx.fail(f"{entry}.calibration", "must be a list of at least two numbers "
                           "(polynomial coefficients c0, c1, ...)")
        if typ in ("bool", "enum"):
            raise ctx.fail(f"{entry}.calibration", f"a {typ} cannot be calibrated")
        if cal[1] == 0:
            raise ctx.fail(f"{entry}.calibration", "c1 must not be zero")
        if kind == "command" and len(cal) > 2:
            raise ctx.fail(f"{entry}.calibration", "command arguments take first-degree "
                           "calibrations only (they are inverted to encode)")
    if "limits" in obj and kind != "parameter":
        raise ctx.fail(f"{entry}.limits", "limits apply to telemetry parameters only")
    return {
        "name": name, "type": typ, "unit": obj.get("unit"),
        "description": str(obj.get("description", "")), "enum": enum, "min": lo, "max": hi,
        "calibration": tuple(float(c) for c in cal) if cal else None,
        "default": obj.get("default"), "size": size,
    }


def _parse_limit_set(ctx: _Ctx, obj: Any, entry: str) -> Limits:
    if not isinstance(obj, dict):
        raise ctx.fail(entry, "must map severity -> [low, high]")
    ranges: dict[str, tuple[float | None, float | None]] = {}
    for sev, rng in obj.items():
        if sev not in LIMIT_SEVERITIES:
            raise ctx.fail(f"{entry}.{sev}", f"unknown severity; use {', '.join(LIMIT_SEVERITIES)}")
        if (not isinstance(rng, list) or len(rng) != 2
                or not all(v is None or isinstance(v, (int, float)) and not isinstance(v, bool)
                           for v in rng)):
            raise ctx.fail(f"{entry}.{sev}", "must be [low, high] with numbers or null")
        if rng[0] is not None and rng[1] is not None and rng[0] > rng[1]:
            raise ctx.fail(f"{entry}.{sev}", f"low {rng[0]} is above high {rng[1]}")
        ranges[sev] = (rng[0], rng[1])
    return Limits(ranges)


def _parse_limits(ctx: _Ctx, obj: Any, entry: str,
                  modes: Mapping[str, int]) -> tuple[Limits | None, dict[str, Limits]]:
    if obj is None:
        return None, {}
    if isinstance(obj, dict) and ("default" in obj or "modes" in obj):
        _check_keys(ctx, obj, {"default", "modes"}, entry)
        default = _parse_limit_set(ctx, obj["default"], f"{entry}.default") \
            if "default" in obj else None
        per_mode: dict[str, Limits] = {}
        for mode, lim in (obj.get("modes") or {}).items():
            if mode not in modes:
                raise ctx.fail(f"{entry}.modes.{mode}", f"unknown mode; modes are "
                               f"{', '.join(modes)}")
            per_mode[mode] = _parse_limit_set(ctx, lim, f"{entry}.modes.{mode}")
        return default, per_mode
    return _parse_limit_set(ctx, obj, entry), {}


def _unique(ctx: _Ctx, seen: dict, key: Any, entry: str, what: str) -> None:
    if key in seen:
        raise ctx.fail(entry, f"duplicate {what} {key!r} (also at {seen[key]})")
    seen[key] = entry


def _opt_list(ctx: _Ctx, obj: dict, key: str, entry: str) -> list:
    """An optional list entry (absent, null or empty: none)."""
    val = obj.get(key) or []
    if not isinstance(val, list):
        raise ctx.fail(f"{entry}.{key}", f"must be a list, got {val!r}")
    return val


def load(path: str | Path | None = None) -> Dictionary:
    """Load and validate a spacecraft dictionary.

    Args:
        path: YAML file; default ``onboard_sim/dictionary.yaml``.

    Returns:
        The validated :class:`Dictionary`.

    Raises:
        DictionaryError: the file is missing, not YAML, or an entry is invalid; the message names
            the file, the entry and the reason.
    """
    path = Path(path) if path is not None else DEFAULT_DICTIONARY
    ctx = _Ctx(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ctx.fail("(file)", f"cannot read the dictionary: {exc.strerror}; check the path "
                       "given with --dictionary") from exc
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ctx.fail("(file)", f"not valid YAML: {exc}") from exc
    if not isinstance(doc, dict):
        raise ctx.fail("(file)", "the top level must be a mapping")
    _check_keys(ctx, doc, {"format_version", "vehicle", "spacecraft_id", "apids", "epoch", "modes",
                           "mode_graph", "failure_codes", "commands", "enumerations", "packets",
                           "events", "interlocks"}, "(top level)")
    if doc.get("format_version") != 1:
        raise ctx.fail("format_version", f"unsupported format_version {doc.get('format_version')!r};"
                       " this groundops reads version 1")
    vehicle = _req(ctx, doc, "vehicle", "(top level)", str)
    scid = _req(ctx, doc, "spacecraft_id", "(top level)", int)
    apids = _req(ctx, doc, "apids", "(top level)", dict)
    for name, apid in apids.items():
        if not isinstance(apid, int) or not 0 <= apid < 0x7FF:
            raise ctx.fail(f"apids.{name}", f"APID must be 0..2046, got {apid!r}")
    if not apids:
        raise ctx.fail("apids", "at least one APID is needed")
    default_apid = next(iter(apids.values()))
    epoch_txt = _req(ctx, doc, "epoch", "(top level)", str)
    try:
        epoch_ns = int(datetime.fromisoformat(epoch_txt.replace("Z", "+00:00")).timestamp()) \
            * 1_000_000_000
    except ValueError as exc:
        raise ctx.fail("epoch", f"not an ISO-8601 UTC time: {epoch_txt!r}") from exc

    modes: dict[str, int] = {}
    mode_desc: dict[str, str] = {}
    for i, m in enumerate(_req(ctx, doc, "modes", "(top level)", list)):
        entry = f"modes[{i}]"
        name = _req(ctx, m, "name", entry, str)
        value = _req(ctx, m, "value", entry, int)
        if name in modes or value in modes.values():
            raise ctx.fail(entry, f"duplicate mode name or value ({name}, {value})")
        modes[name] = value
        mode_desc[name] = str(m.get("description", ""))
    enums: dict[str, dict[str, int]] = {"mode": modes}
    enum_doc = doc.get("enumerations") or {}
    if not isinstance(enum_doc, dict):
        raise ctx.fail("enumerations", "must be a mapping name -> {label: value, ...}")
    for name, values in enum_doc.items():
        if name == "mode":
            raise ctx.fail("enumerations.mode", "'mode' is reserved for the mode list")
        if not isinstance(values, dict) or not values:
            raise ctx.fail(f"enumerations.{name}", "must be a non-empty mapping label -> value")
        enums[name] = values

    graph = []
    for i, t in enumerate(_req(ctx, doc, "mode_graph", "(top level)", list)):
        entry = f"mode_graph[{i}]"
        src, dst = _req(ctx, t, "from", entry, str), _req(ctx, t, "to", entry, str)
        kind = _req(ctx, t, "kind", entry, str)
        for end in (src, dst):
            if end not in modes:
                raise ctx.fail(entry, f"unknown mode '{end}'; modes are {', '.join(modes)}")
        if kind not in ("autonomous", "commanded"):
            raise ctx.fail(f"{entry}.kind", f"must be autonomous or commanded, got {kind!r}")
        _check_keys(ctx, t, {"from", "to", "kind", "trigger", "command"}, entry)
        if not isinstance(t.get("command"), (str, type(None))):
            raise ctx.fail(f"{entry}.command", f"must be a command name, got {t['command']!r}")
        graph.append(Transition(src, dst, kind, t.get("trigger"), t.get("command")))

    codes: dict[str, FailureCode] = {}
    seen_codes: dict = {}
    for i, c in enumerate(_req(ctx, doc, "failure_codes", "(top level)", list)):
        entry = f"failure_codes[{i}]"
        code = _req(ctx, c, "code", entry, int)
        name = _req(ctx, c, "name", entry, str)
        _unique(ctx, seen_codes, code, entry, "failure code")
        if name in codes:
            raise ctx.fail(entry, f"duplicate failure code name '{name}'")
        codes[name] = FailureCode(code, name, str(c.get("description", "")))

    commands: dict[str, CommandDef] = {}
    seen_keys: dict = {}
    for i, c in enumerate(_req(ctx, doc, "commands", "(top level)", list)):
        entry = f"commands[{i}]"
        name = _req(ctx, c, "name", entry, str)
        entry = f"{entry} ({name})"
        _check_keys(ctx, c, {"name", "description", "service", "subtype", "apid", "args",
                             "criticality", "criticality_reason", "allowed_modes"}, entry)
        service = _req(ctx, c, "service", entry, int)
        subtype = _req(ctx, c, "subtype", entry, int)
        if not (0 < service < 256 and 0 < subtype < 256):
            raise ctx.fail(entry, "service and subtype must be 1..255")
        apid = c.get("apid", default_apid)
        if apid not in apids.values():
            raise ctx.fail(f"{entry}.apid", f"APID {apid} is not listed under apids")
        crit = c.get("criticality", "normal")
        if crit not in CRITICALITIES:
            raise ctx.fail(f"{entry}.criticality", f"must be one of {', '.join(CRITICALITIES)}")
        reason = c.get("criticality_reason")
        if crit == "critical" and not reason:
            raise ctx.fail(entry, "a critical command needs a criticality_reason telling the "
                           "flight director what is at stake")
        allowed = tuple(_opt_list(ctx, c, "allowed_modes", entry))
        for m in allowed:
            if not isinstance(m, str) or m not in modes:
                raise ctx.fail(f"{entry}.allowed_modes", f"unknown mode '{m}'")
        args = []
        arg_names: dict = {}
        for j, a in enumerate(_opt_list(ctx, c, "args", entry)):
            fe = f"{entry}.args[{j}]"
            spec = _parse_field(ctx, a, fe, enums, kind="command")
            _unique(ctx, arg_names, spec["name"], fe, "argument")
            args.append(Field(**spec))
        if name in commands:
            raise ctx.fail(entry, f"duplicate command name '{name}'")
        _unique(ctx, seen_keys, (apid, service, subtype), entry, "(apid, service, subtype)")
        commands[name] = CommandDef(name, str(c.get("description", "")), apid, service, subtype,
                                    tuple(args), crit, reason, allowed, _Layout(args))

    packets: dict[str, PacketDef] = {}
    seen_sids: dict = {}
    param_names: dict = {}
    for i, p in enumerate(_req(ctx, doc, "packets", "(top level)", list)):
        entry = f"packets[{i}]"
        name = _req(ctx, p, "name", entry, str)
        entry = f"{entry} ({name})"
        sid = _req(ctx, p, "sid", entry, int)
        _unique(ctx, seen_sids, sid, entry, "packet SID")
        if name in packets:
            raise ctx.fail(entry, f"duplicate packet name '{name}'")
        interval = _req(ctx, p, "interval_ms", entry, int)
        if interval < 10:
            raise ctx.fail(f"{entry}.interval_ms", "must be at least 10 ms")
        params = []
        for j, a in enumerate(_req(ctx, p, "parameters", entry, list)):
            fe = f"{entry}.parameters[{j}]"
            spec = _parse_field(ctx, a, fe, enums, kind="parameter")
            _unique(ctx, param_names, spec["name"], fe, "parameter")
            default, per_mode = _parse_limits(ctx, a.get("limits"), f"{fe} ({spec['name']}).limits",
                                              modes)
            params.append(ParameterDef(**spec, packet=name, limits=default, mode_limits=per_mode))
        packets[name] = PacketDef(name, sid, str(p.get("description", "")), interval,
                                  tuple(params), _Layout(params))

    events: dict[str, EventDef] = {}
    seen_ids: dict = {}
    for i, e in enumerate(_req(ctx, doc, "events", "(top level)", list)):
        entry = f"events[{i}]"
        eid = _req(ctx, e, "id", entry, int)
        name = _req(ctx, e, "name", entry, str)
        entry = f"{entry} ({name})"
        _unique(ctx, seen_ids, eid, entry, "event id")
        sev = _req(ctx, e, "severity", entry, str)
        if sev not in SEVERITIES:
            raise ctx.fail(f"{entry}.severity", f"must be one of {', '.join(SEVERITIES)}")
        if name in events:
            raise ctx.fail(entry, f"duplicate event name '{name}'")
        args = []
        ev_args: dict = {}
        for j, a in enumerate(_opt_list(ctx, e, "args", entry)):
            spec = _parse_field(ctx, a, f"{entry}.args[{j}]", enums, kind="event")
            _unique(ctx, ev_args, spec["name"], f"{entry}.args[{j}]", "argument")
            args.append(Field(**spec))
        events[name] = EventDef(eid, name, sev, str(e.get("description", "")), tuple(args),
                                _Layout(args))

    for i, t in enumerate(graph):
        if t.command is not None and t.command not in commands:
            raise ctx.fail(f"mode_graph[{i}].command", f"unknown command '{t.command}'")
    interlocks = parse_interlocks(
        doc.get("interlocks"), commands=commands,
        parameters={p.name: p for pk in packets.values() for p in pk.parameters}, modes=modes,
        fail=ctx.fail)
    return Dictionary(path, vehicle, scid, dict(apids), epoch_ns, modes, mode_desc, tuple(graph),
                      codes, commands, packets, events, enums, interlocks)
