"""Property-based fuzzing of groundops' input boundaries (issue 9, "Bad input"), and the
``groundops bench fuzz`` benchmark.

Four targets. Each has a *case generator* written against :class:`Draw` and a *harness* whose
``check(case)`` feeds one case to the real code and raises :class:`PropertyViolation` when a
promise is broken. The same generator runs under hypothesis in CI (``tests/reliability/``, with
shrinking to a minimal failing case; :func:`hypothesis_draw`) and under a seeded numpy Generator
in the benchmark (:class:`NumpyDraw`, 100,000 cases):

``tc``
    The onboard TC service, :meth:`onboard_sim.simulation.Simulation.submit_tc` (what the zenoh
    node calls for every sample on ``groundops/<vehicle>/tc``), fed random bytes and mutations of
    valid telecommands (bit flips, truncation, extension, bad CRC, header fields, application
    data, raw argument values out of range, replays). An independent oracle (:func:`tc_defects`)
    says whether the packet is a valid, new, allowed telecommand. Promises: nothing raises; a
    valid TC is accepted (one TM[1,1]) and later executed (TM[1,3] then TM[1,7]/[1,8]); anything
    else is rejected with one TM[1,2] whose failure code is one the oracle expects (when the
    primary header is readable enough to address it) plus a TC_REJECTED event; a rejected TC
    changes nothing onboard but the rejection counter; every TM the vehicle sends decodes.
``tm``
    Ground ingest, :meth:`groundops.ground.GroundSegment.ingest` ``("tm", bytes)``, fed random
    bytes and mutations of valid housekeeping, event, verification and ping packets. Promises:
    nothing raises; :func:`~groundops.packets.decode_tm` raises only ``PacketError``; a packet
    the oracle (:func:`tm_expectation`) finds malformed is counted bad, logged (TM_BAD_PACKET)
    and changes no parameter, alarm or command; a well-formed one is counted and decoded.
``dictionary``
    :func:`groundops.dictionary.load` on mutated documents (removed keys, wrong types, bad
    ranges, duplicate names and ids, unknown references, unknown keys, damaged YAML text).
    Promises: the result is a Dictionary or a ``DictionaryError`` (never a bare KeyError,
    TypeError, AttributeError...); a mutation that breaks a rule raises, naming the entry.
``http``
    Every route of the server's OpenAPI schema and ``WS /api/stream``, on a server built with
    :func:`groundops.app.create_app` over a lockstep rehearsal (no zenoh peer, no sockets):
    random and near-valid JSON bodies, path parameters, query strings and tokens. Promises:
    never 5xx; every 4xx is JSON with a message a person can read; a 4xx changes no command,
    alarm, shelf, authority, run or onboard state; the WebSocket survives any client message.

Randomness: every draw comes from the :class:`Draw` given (a numpy Generator seeded from an
explicit seed in the benchmark), so a run is reproducible.
"""

from __future__ import annotations

import binascii
import copy
import json
import math
import shutil
import struct
import tempfile
import time
import urllib.parse
from collections import Counter, deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, TypeVar

import numpy as np
import yaml

from .dictionary import _INT_RANGES, DEFAULT_DICTIONARY, CommandDef, Dictionary, Field
from .dictionary import load as load_dictionary
from .errors import ArgumentError, DictionaryError, PacketError
from .packets import decode_tm, encode_event, encode_tm, encode_verification

T = TypeVar("T")


class PropertyViolation(AssertionError):
    """A fuzz case broke one of the promises of its target; the message says which and how."""


# =============================================================================================
# Draws: one generator definition, two drivers (hypothesis in tests, numpy in the benchmark)
# =============================================================================================


class Draw(Protocol):
    """Where a case generator gets its choices from."""

    def integer(self, lo: int, hi: int) -> int:
        """An integer in ``[lo, hi]``."""
        ...

    def choice(self, options: Sequence[T]) -> T:
        """One of ``options`` (non-empty)."""
        ...

    def binary(self, max_size: int) -> bytes:
        """Bytes, length ``0..max_size``."""
        ...

    def real(self) -> float:
        """Any float, NaN and infinities included."""
        ...

    def text(self, max_size: int) -> str:
        """A string, length ``0..max_size`` characters."""
        ...


_SPECIAL_REALS = (0.0, -0.0, math.nan, math.inf, -math.inf, 1e-320, 5e-324, 1.0, -1.0,
                  3.4028234663852886e38, 3.5e38, 1.7976931348623157e308, -1e300, 0.5, 1e15)
_ALPHABET = ("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-. /%:\\'\"{}[],"
             "\x00\t\né∆ß🚀\u202e\ufeff")


class NumpyDraw:
    """:class:`Draw` from a seeded numpy Generator (the benchmark's driver)."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def integer(self, lo: int, hi: int) -> int:
        span = hi - lo
        if span < 2**62:
            return lo + int(self.rng.integers(0, span + 1))
        return lo + int.from_bytes(self.rng.bytes(span.bit_length() // 8 + 1), "big") % (span + 1)

    def choice(self, options: Sequence[T]) -> T:
        return options[int(self.rng.integers(len(options)))]

    def binary(self, max_size: int) -> bytes:
        return self.rng.bytes(int(self.rng.integers(0, max_size + 1)))

    def real(self) -> float:
        if self.rng.random() < 0.3:
            return self.choice(_SPECIAL_REALS)
        return float(self.rng.normal() * 10.0 ** int(self.rng.integers(-8, 12)))

    def text(self, max_size: int) -> str:
        n = int(self.rng.integers(0, max_size + 1))
        return "".join(self.choice(_ALPHABET) for _ in range(n))


def hypothesis_draw(data: Any) -> Draw:
    """:class:`Draw` over hypothesis' ``st.data()`` object (the tests' driver; shrinks)."""
    from hypothesis import strategies as st

    class _HypothesisDraw:
        def integer(self, lo: int, hi: int) -> int:
            return data.draw(st.integers(lo, hi))

        def choice(self, options: Sequence[T]) -> T:
            return data.draw(st.sampled_from(options))

        def binary(self, max_size: int) -> bytes:
            return data.draw(st.binary(max_size=max_size))

        def real(self) -> float:
            return data.draw(st.floats())

        def text(self, max_size: int) -> str:
            return data.draw(st.text(max_size=max_size))

    return _HypothesisDraw()


# =============================================================================================
# Packet surgery shared by the TC and TM targets
# =============================================================================================


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (polynomial 0x1021, initial 0xFFFF): the PUS packet error control."""
    return binascii.crc_hqx(data, 0xFFFF)


def fix_packet(raw: bytes, *, length: bool = True, crc: bool = True) -> bytes:
    """Make the length field match ``len(raw)`` and the last two bytes the CRC of the rest, so a
    mutation reaches the checks behind the packet-level ones."""
    b = bytearray(raw)
    if length and len(b) >= 6:
        b[4:6] = ((len(b) - 7) & 0xFFFF).to_bytes(2, "big")
    if crc and len(b) >= 8:
        b[-2:] = crc16(bytes(b[:-2])).to_bytes(2, "big")
    return bytes(b)


# name -> (byte offset, bytes, bit shift, bit width) of a big-endian field
PRIMARY_FIELDS = {"version": (0, 6, 45, 3), "type": (0, 6, 44, 1), "sec_header": (0, 6, 43, 1),
                  "apid": (0, 6, 32, 11), "seq_flags": (0, 6, 30, 2), "seq_count": (0, 6, 16, 14),
                  "length": (0, 6, 0, 16)}
TC_SECONDARY_FIELDS = {"pus_version": (6, 1, 4, 4), "ack": (6, 1, 0, 4), "service": (7, 1, 0, 8),
                       "subtype": (8, 1, 0, 8), "source_id": (9, 2, 0, 16)}
TM_SECONDARY_FIELDS = {"pus_version": (6, 1, 4, 4), "time_ref": (6, 1, 0, 4),
                       "service": (7, 1, 0, 8), "subtype": (8, 1, 0, 8),
                       "msg_counter": (9, 2, 0, 16), "dest_id": (11, 2, 0, 16),
                       "cds_pfield": (13, 1, 0, 8), "cds_days": (14, 2, 0, 16),
                       "cds_ms": (16, 4, 0, 32), "sid_or_event_id": (20, 2, 0, 16)}
TC_DATA_OFFSET = 11   # 6 primary + 5 PUS-C TC secondary (version/ack, service, subtype, source)
TM_DATA_OFFSET = 20   # 6 primary + 7 PUS-C TM secondary + 7 CDS-short time stamp


def get_field(raw: bytes, spec: tuple[int, int, int, int]) -> int | None:
    """Value of a header field, or None when the packet is too short to hold it."""
    off, n, shift, width = spec
    if len(raw) < off + n:
        return None
    return (int.from_bytes(raw[off:off + n], "big") >> shift) & ((1 << width) - 1)


def set_field(raw: bytes, spec: tuple[int, int, int, int], value: int) -> bytes:
    """``raw`` with one header field set (unchanged when too short to hold it)."""
    off, n, shift, width = spec
    if len(raw) < off + n:
        return raw
    word = int.from_bytes(raw[off:off + n], "big")
    mask = ((1 << width) - 1) << shift
    word = (word & ~mask) | ((value << shift) & mask)
    return raw[:off] + word.to_bytes(n, "big") + raw[off + n:]


def flip_bits(raw: bytes, positions: Sequence[int]) -> bytes:
    """``raw`` with the given bit positions (0 = MSB of byte 0) inverted."""
    b = bytearray(raw)
    for p in positions:
        b[p // 8] ^= 0x80 >> (p % 8)
    return bytes(b)


def _f32(x: float) -> float:
    return struct.unpack(">f", struct.pack(">f", x))[0]


def _pack_raw(f: Field, value: Any) -> bytes:
    if f.type == "f32" and isinstance(value, float) and math.isfinite(value) \
            and abs(value) > 3.4028234663852886e38:
        value = math.copysign(math.inf, value)   # beyond f32: the wire can only carry inf
    return struct.pack(">" + f.fmt, value)


# =============================================================================================
# TC target (onboard)
# =============================================================================================

PACKET_LEVEL_CODES = frozenset({"MALFORMED", "BAD_LENGTH", "BAD_CRC"})
TC_KINDS = ("valid", "valid", "random", "flip", "truncate", "extend", "crc", "primary",
            "secondary", "args", "args", "appdata", "replay")


def _int_bounds(f: Field) -> tuple[int, int]:
    lo, hi = _INT_RANGES[f.type]
    if f.min is not None:
        lo = max(lo, math.ceil(f.min))
    if f.max is not None:
        hi = min(hi, math.floor(f.max))
    return lo, hi


def valid_arg(d: Draw, f: Field) -> Any:
    """An engineering value the ground accepts for ``f`` (edges included)."""
    if f.type == "enum":
        assert f.enum is not None
        return d.choice(sorted(f.enum, key=f.enum.__getitem__))
    if f.type == "bool":
        return d.choice((False, True))
    if f.type == "bytes":
        return d.binary(int(f.size or 0))
    pick = d.integer(0, 2)
    if f.type in _INT_RANGES and not f.calibration:
        lo, hi = _int_bounds(f)
        return lo if pick == 0 else hi if pick == 1 else d.integer(lo, hi)
    lo = f.min if f.min is not None else -1e6
    hi = f.max if f.max is not None else 1e6
    return float(lo if pick == 0 else hi if pick == 1 else lo + (hi - lo) * d.integer(0, 2**20)
                 / 2**20)


def raw_arg_bytes(d: Draw, f: Field) -> bytes:
    """One argument's wire bytes: a raw value chosen to break or skirt the dictionary rules."""
    if f.type == "bytes":
        b = d.binary(int(f.size or 0))
        return b + bytes(int(f.size or 0) - len(b))
    if f.type in ("enum", "bool"):
        valid = sorted(f.enum.values()) if f.enum else [0, 1]
        return _pack_raw(f, d.choice([*valid, d.integer(0, 255)]))
    if f.type in _INT_RANGES:
        tlo, thi = _INT_RANGES[f.type]
        cands = [tlo, thi, d.integer(tlo, thi)]
        if f.min is not None and math.ceil(f.min) - 1 >= tlo:
            cands += [math.ceil(f.min) - 1, math.ceil(f.min)]
        if f.max is not None and math.floor(f.max) + 1 <= thi:
            cands += [math.floor(f.max) + 1, math.floor(f.max)]
        return _pack_raw(f, d.choice(cands))
    cands = [math.nan, math.inf, -math.inf, -0.0, d.real()]
    for bound, way in ((f.min, -math.inf), (f.max, math.inf)):
        if bound is not None:
            b = _f32(bound) if f.type == "f32" else bound
            nxt = float(np.nextafter(np.float32(b), np.float32(way))) if f.type == "f32" \
                else math.nextafter(b, way)
            cands += [bound, b, nxt]
    return _pack_raw(f, d.choice(cands))


def valid_tc(d: Draw, dictionary: Dictionary) -> bytes:
    """A telecommand the ground segment would send (any command, valid arguments)."""
    from .packets import encode_tc

    cmd = d.choice(sorted(dictionary.commands.values(), key=lambda c: c.name))
    args = {f.name: valid_arg(d, f) for f in cmd.args}
    return encode_tc(cmd, args, seq_count=d.integer(0, 0x3FFF),
                     source_id=d.choice((0, d.integer(0, 0xFFFF))))


def tc_case(d: Draw, dictionary: Dictionary, history: Sequence[bytes] = ()) -> bytes:
    """One onboard TC input: random bytes, a valid TC, or a mutation of one."""
    kind = d.choice(TC_KINDS)
    if kind == "random":
        return d.binary(300)
    if kind == "replay" and history:
        return d.choice(list(history))
    base = valid_tc(d, dictionary)
    if kind in ("valid", "replay"):
        return base
    if kind == "flip":
        return flip_bits(base, [d.integer(0, len(base) * 8 - 1) for _ in range(d.integer(1, 3))])
    if kind == "truncate":
        return base[:d.integer(0, len(base) - 1)]
    if kind == "extend":
        out = base + bytes([d.integer(0, 255)]) + d.binary(40)
        return fix_packet(out, length=bool(d.integer(0, 1)), crc=bool(d.integer(0, 1)))
    if kind == "crc":
        return base[:-2] + (int.from_bytes(base[-2:], "big") ^ d.integer(1, 0xFFFF)).to_bytes(
            2, "big")
    if kind in ("primary", "secondary"):
        fields = PRIMARY_FIELDS if kind == "primary" else TC_SECONDARY_FIELDS
        name = d.choice(sorted(fields))
        spec = fields[name]
        out = set_field(base, spec, d.integer(0, (1 << spec[3]) - 1))
        return fix_packet(out, length=False, crc=bool(d.integer(0, 3)))
    cmd = dictionary.commands_by_key[(get_field(base, PRIMARY_FIELDS["apid"]) or 0, base[7],
                                      base[8])]
    if kind == "args":
        data = b"".join(raw_arg_bytes(d, f) for f in cmd.args)
    else:  # appdata: any length, any content
        data = d.binary(2 * cmd.layout.size + 8)
    return fix_packet(base[:TC_DATA_OFFSET] + data + b"\0\0")


def _arg_code(f: Field, chunk: bytes) -> tuple[str | None, Any]:
    """Oracle for one argument: (None, engineering value) when some value the ground accepts
    encodes to exactly these bytes, else (failure code name, None)."""
    (raw,) = struct.unpack(">" + f.fmt, chunk)
    if f.type == "enum":
        labels = f.enum_labels
        return (None, labels[raw]) if raw in labels else ("ARG_BAD_ENUM", None)
    if f.type == "bool":
        return (None, bool(raw)) if raw in (0, 1) else ("ARG_OUT_OF_RANGE", None)
    if f.type == "bytes":
        return None, raw.hex()
    for cand in (f.to_eng(raw), f.min, f.max):
        if cand is None:
            continue
        try:
            if _pack_raw(f, f.to_raw(cand)) == chunk:
                return None, cand
        except (ArgumentError, OverflowError, struct.error):
            continue
    return "ARG_OUT_OF_RANGE", None


def tc_defects(raw: bytes, dictionary: Dictionary, *, mode: str,
               seen: set[tuple[int, int]] | frozenset[tuple[int, int]]) -> frozenset[str]:
    """Independent oracle of the onboard acceptance checks.

    Returns:
        The empty set when ``raw`` is a valid telecommand the vehicle must accept now (in
        ``mode``, its (APID, sequence count) not in ``seen``); otherwise the failure codes any
        one of which the rejection may carry: the defects of the first level that has any
        (packet, then content, then duplicate, then mode), since a vehicle must not judge the
        content of a packet that failed its packet checks.
    """
    n = len(raw)
    if n < 6:
        return frozenset({"MALFORMED"})
    g = {k: get_field(raw, s) for k, s in PRIMARY_FIELDS.items()}
    level: set[str] = set()
    if g["version"] != 0 or g["type"] != 1 or g["sec_header"] != 1:
        level.add("MALFORMED")
    if n != (g["length"] or 0) + 7 or n < TC_DATA_OFFSET + 2:
        level.add("BAD_LENGTH")
    if n >= TC_DATA_OFFSET + 2:
        if crc16(raw[:-2]) != int.from_bytes(raw[-2:], "big"):
            level.add("BAD_CRC")
        if raw[6] >> 4 != 2:
            level.add("MALFORMED")
    if level:
        return frozenset(level)
    apid, seq = g["apid"], g["seq_count"]
    assert apid is not None and seq is not None
    if apid not in dictionary.apids.values():
        return frozenset({"BAD_APID"})
    cmd = dictionary.commands_by_key.get((apid, raw[7], raw[8]))
    if cmd is None:
        return frozenset({"UNKNOWN_SERVICE"})
    data = raw[TC_DATA_OFFSET:-2]
    if len(data) != cmd.layout.size:
        return frozenset({"BAD_LENGTH"})
    args: dict[str, Any] = {}
    off = 0
    for f in cmd.args:
        size = struct.calcsize(">" + f.fmt)
        code, value = _arg_code(f, data[off:off + size])
        off += size
        if code:
            level.add(code)
        else:
            args[f.name] = value
    if level:
        return frozenset(level)
    if (apid, seq) in seen:
        return frozenset({"DUPLICATE"})
    if cmd.allowed_modes and mode not in cmd.allowed_modes:
        return frozenset({"NOT_ALLOWED_IN_MODE"})
    if cmd.name == "SET_MODE" and not dictionary.transition_allowed(mode, args["mode"]):
        return frozenset({"INVALID_TRANSITION"})
    return frozenset()


def _vehicle_state(sim: Any) -> tuple:
    """What a rejected TC must not change: mode, accepted count, FSW telemetry, clocks,
    housekeeping schedule (repr so that NaN equals NaN)."""
    sc = sim.spacecraft
    tm = sc.telemetry()
    return (sc.mode, sim.counters.tc_accepted, sim.time_ns, sc.fsw.cycles,
            repr(sorted(tm.items())),
            tuple((k, t.period_ns, t.enabled) for k, t in sorted(sim.hk_tasks.items())))


class TcTarget:
    """The onboard TC service of one simulated vehicle, checked packet by packet.

    Args:
        dictionary: Spacecraft dictionary (default: the packaged one).
        scenario: Scenario the vehicle starts in.
        seed: Seed of the simulation.
    """

    def __init__(self, dictionary: Dictionary | None = None, *, scenario: str = "lunar-orbit",
                 seed: int = 0) -> None:
        from onboard_sim.simulation import DUPLICATE_WINDOW, Simulation

        self.dictionary = dictionary or load_dictionary()
        self.out: list[bytes] = []
        self.sim = Simulation(scenario, seed, dictionary=self.dictionary, send_tm=self.out.append)
        # Model of the vehicle's duplicate window: the (APID, count) of the last accepted TCs.
        self._window: deque[tuple[int, int]] = deque(maxlen=DUPLICATE_WINDOW)
        self._window_set: set[tuple[int, int]] = set()
        self.pending: list[tuple[int, int]] = []
        # Telecommands that run over several cycles (THR_CHECKOUT) complete with their onboard
        # event, later than the cycle they start in: (service, subtype), and the accepted ones
        # whose completion is still due.
        multi = sim_completed_by_event()
        self._deferred_kinds = {(c.service, c.subtype)
                                for name, c in self.dictionary.commands.items() if name in multi}
        self._deferred: set[tuple[int, int]] = set()
        self.history: deque[bytes] = deque(maxlen=64)
        self.outcomes: Counter[str] = Counter()
        self.code_name = {c.code: c.name for c in self.dictionary.failure_codes.values()}

    def _drain(self) -> list[Any]:
        pkts, self.out[:] = list(self.out), []
        decoded = []
        for p in pkts:
            try:
                decoded.append(decode_tm(p, self.dictionary))
            except PacketError as exc:
                raise PropertyViolation(f"the vehicle sent a TM the ground cannot decode: {exc}; "
                                        f"packet {p.hex()}") from exc
        return decoded

    def check(self, raw: bytes) -> str:
        """Submit one packet and check every promise; returns the outcome (``accepted`` or
        ``rejected:<CODE>``).

        Raises:
            PropertyViolation: a promise is broken (the message shows the packet).
        """
        sim, d = self.sim, self.dictionary
        self._drain()
        mode = sim.spacecraft.mode
        expected = tc_defects(raw, d, mode=mode, seen=self._window_set)
        before = _vehicle_state(sim)
        rejected_before = sim.counters.tc_rejected
        try:
            sim.submit_tc(raw)
        except Exception as exc:  # noqa: BLE001 - that is the finding
            raise PropertyViolation(f"submit_tc raised {type(exc).__name__}: {exc}; packet "
                                    f"{raw.hex()}") from exc
        tm = self._drain()
        reports = [p.content for p in tm if p.service == 1]
        rejections = [p.content[1] for p in tm if p.service == 5
                      and p.content[0].name == "TC_REJECTED"]
        where = f"packet {raw.hex()} in mode {mode}"
        if not expected:
            ok = (len(reports) == 1 and reports[0].stage == "accepted" and reports[0].success
                  and not rejections and sim.counters.tc_accepted == before[1] + 1)
            if not ok:
                raise PropertyViolation(f"a valid new TC was not accepted: reports {reports}, "
                                        f"rejections {rejections}; {where}")
            head = (get_field(raw, PRIMARY_FIELDS["apid"]), get_field(raw,
                                                                      PRIMARY_FIELDS["seq_count"]))
            if (reports[0].tc_apid, reports[0].tc_seq_count) != head:
                raise PropertyViolation(f"TM[1,1] names request {reports[0]} for {head}; {where}")
            if len(self._window) == self._window.maxlen:
                self._window_set.discard(self._window[0])
            self._window.append(head)     # type: ignore[arg-type]
            self._window_set.add(head)    # type: ignore[arg-type]
            self.pending.append(head)     # type: ignore[arg-type]
            if (raw[7], raw[8]) in self._deferred_kinds:
                self._deferred.add(head)  # type: ignore[arg-type]
            self.history.append(raw)
            self.outcomes["accepted"] += 1
            return "accepted"
        if any(r.stage == "accepted" and r.success for r in reports):
            raise PropertyViolation(f"accepted a TC the oracle refuses ({sorted(expected)}); "
                                    f"{where}")
        if sim.counters.tc_rejected != rejected_before + 1:
            raise PropertyViolation(f"rejection counter went {rejected_before} -> "
                                    f"{sim.counters.tc_rejected}; expected {sorted(expected)}; "
                                    f"{where}")
        if _vehicle_state(sim) != before:
            raise PropertyViolation(f"a rejected TC changed the vehicle (expected "
                                    f"{sorted(expected)}); {where}")
        if len(rejections) != 1:
            raise PropertyViolation(f"{len(rejections)} TC_REJECTED events for one rejected "
                                    f"packet; {where}")
        code = rejections[0]["code"]
        name = self.code_name.get(code)
        if name not in expected:
            raise PropertyViolation(f"rejected with {name or code} but the oracle expects one of "
                                    f"{sorted(expected)}; {where}")
        if len(raw) >= 6:
            if (len(reports) != 1 or reports[0].stage != "accepted" or reports[0].success
                    or reports[0].code != code or not reports[0].code):
                raise PropertyViolation(f"expected one TM[1,2] with code {name}, got {reports}; "
                                        f"{where}")
            head = (get_field(raw, PRIMARY_FIELDS["apid"]), get_field(raw,
                                                                      PRIMARY_FIELDS["seq_count"]))
            if (reports[0].tc_apid, reports[0].tc_seq_count) != head:
                raise PropertyViolation(f"TM[1,2] names request ({reports[0].tc_apid}, "
                                        f"{reports[0].tc_seq_count}) for {head}; {where}")
        elif reports:
            raise PropertyViolation(f"a report {reports} for a packet without a readable "
                                    f"primary header; {where}")
        self.outcomes[f"rejected:{name}"] += 1
        return f"rejected:{name}"

    def execute(self) -> int:
        """Run one flight-software cycle: exactly the accepted TCs start and finish.

        Returns:
            How many TCs were executed.

        Raises:
            PropertyViolation: a TC that was not accepted ran, or an accepted one did not.
        """
        self._drain()
        try:
            self.sim.step_cycles(1)
        except Exception as exc:  # noqa: BLE001
            raise PropertyViolation(f"a flight-software cycle raised {type(exc).__name__}: "
                                    f"{exc} after accepting {self.pending}") from exc
        reports = [p.content for p in self._drain() if p.service == 1]
        started = Counter((r.tc_apid, r.tc_seq_count) for r in reports if r.stage == "started")
        done = Counter((r.tc_apid, r.tc_seq_count) for r in reports if r.stage == "completed")
        want, self.pending = Counter(self.pending), []
        # A multi-cycle TC completes in a later cycle (or in this one when refused): its
        # completion may be missing now and may arrive after its start cycle, never twice.
        late = Counter({h: n for h, n in done.items() if h not in want and h in self._deferred})
        done -= late
        still_due = Counter({h: n for h, n in (want - done).items() if h in self._deferred})
        self._deferred -= set(late) | {h for h in want if h in done}
        if started != want or done != want - still_due:
            raise PropertyViolation(f"executed {sorted(started - want)} that were not accepted, "
                                    f"did not execute {sorted(want - started)} that were, "
                                    f"completed {sorted(done - want)} / not "
                                    f"{sorted(want - still_due - done)}")
        return sum(want.values())


def sim_completed_by_event() -> set[str]:
    """Names of the telecommands whose ST[01] completion comes with an onboard event."""
    from onboard_sim.spacecraft import Spacecraft

    return set(Spacecraft.completed_by_event)


# =============================================================================================
# TM target (ground)
# =============================================================================================

TM_KINDS = ("valid", "valid", "random", "flip", "truncate", "extend", "crc", "primary",
            "secondary", "secondary", "data")


def tm_value(d: Draw, p: Field) -> Any:
    """A telemetry engineering value (NaN and saturation included: telemetry always goes out)."""
    if p.type == "enum":
        assert p.enum is not None
        return d.choice(sorted(p.enum, key=p.enum.__getitem__))
    if p.type == "bool":
        return d.choice((False, True))
    if p.type == "bytes":
        return d.binary(int(p.size or 0))
    x = d.real()
    if p.type == "f32" and math.isfinite(x) and abs(x) > 3.4e38:
        x = math.copysign(math.inf, x)
    return x


class TmTarget:
    """Ground ingest of one vehicle (no zenoh, no archive), checked packet by packet.

    Args:
        dictionary: Spacecraft dictionary (default: the packaged one).
    """

    def __init__(self, dictionary: Dictionary | None = None) -> None:
        from .ground import GroundSegment

        self.dictionary = d = dictionary or load_dictionary()
        self._t = d.epoch_ns
        self.sent: list[bytes] = []
        self.ground = GroundSegment(d, archive_dir=None, clock_ns=self._clock, seq_start=0x100)
        self.ground.start_local(self.sent.append, lambda body: {"ok": False, "message": "none"})
        self.apid = next(iter(d.apids.values()))
        # Commands in flight, so that verification reports can hit a known request id.
        self.requests = [(self.apid, rec.seq_count or 0) for rec in (
            self.ground.send_command("PING", {}, user="fuzz") for _ in range(4))]
        self.outcomes: Counter[str] = Counter()

    def _clock(self) -> int:
        self._t += 1_000_000
        return self._t

    def valid_packet(self, d: Draw) -> bytes:
        """A well-formed TM packet: housekeeping, event, verification report or ping reply."""
        dic = self.dictionary
        kind = d.choice(("hk", "hk", "event", "verification", "ping"))
        seq, obt = d.integer(0, 0x3FFF), dic.epoch_ns + d.integer(0, 10**13)
        # Parameter values come from a generator seeded by one draw: dozens of values per
        # packet would make hypothesis slow, and shrinking them teaches nothing.
        bulk = NumpyDraw(np.random.default_rng(d.integer(0, 2**32 - 1)))
        if kind == "hk":
            pk = d.choice(sorted(dic.packets.values(), key=lambda p: p.sid))
            values = {p.name: tm_value(bulk, p) for p in pk.parameters}
            return encode_tm(apid=self.apid, service=3, subtype=25, seq_count=seq, obt_ns=obt,
                             source_data=pk.encode(values))
        if kind == "event":
            ev = d.choice(sorted(dic.events.values(), key=lambda e: e.id))
            args = {a.name: tm_value(bulk, a) for a in ev.args}
            return encode_event(ev, args, apid=self.apid, seq_count=seq, obt_ns=obt)
        if kind == "verification":
            from .packets import ReceivedTc

            apid, tc_seq = d.choice([*self.requests, (self.apid, d.integer(0, 0x3FFF))])
            sub = d.choice((1, 2, 3, 4, 7, 8))
            return encode_verification(
                apid=self.apid, subtype=sub, tc=ReceivedTc(apid, tc_seq, None, None, b""),
                seq_count=seq, obt_ns=obt, code=d.integer(0, 0xFFFF), text=d.text(40))
        return encode_tm(apid=self.apid, service=17, subtype=2, seq_count=seq, obt_ns=obt,
                         source_data=b"")

    def case(self, d: Draw) -> bytes:
        """One ground TM input: random bytes, a well-formed packet, or a mutation of one."""
        kind = d.choice(TM_KINDS)
        if kind == "random":
            return d.binary(300)
        base = self.valid_packet(d)
        if kind == "valid":
            return base
        if kind == "flip":
            return flip_bits(base, [d.integer(0, len(base) * 8 - 1)
                                    for _ in range(d.integer(1, 3))])
        if kind == "truncate":
            return base[:d.integer(0, len(base) - 1)]
        if kind == "extend":
            return fix_packet(base + bytes([d.integer(0, 255)]) + d.binary(40),
                              length=bool(d.integer(0, 1)), crc=bool(d.integer(0, 1)))
        if kind == "crc":
            return base[:-2] + (int.from_bytes(base[-2:], "big") ^ d.integer(1, 0xFFFF)
                                ).to_bytes(2, "big")
        if kind in ("primary", "secondary"):
            fields = PRIMARY_FIELDS if kind == "primary" else TM_SECONDARY_FIELDS
            name = d.choice(sorted(fields))
            spec = fields[name]
            value = d.integer(0, (1 << spec[3]) - 1)
            if name == "sid_or_event_id" and d.integer(0, 1):
                value = d.choice(sorted([*self.dictionary.packets_by_sid,
                                         *self.dictionary.events_by_id]))
            out = set_field(base, spec, value)
            return fix_packet(out, length=False, crc=bool(d.integer(0, 3)))
        data = d.binary(80) if d.integer(0, 1) else base[TM_DATA_OFFSET:-2][:d.integer(0, 60)]
        return fix_packet(base[:TM_DATA_OFFSET] + data + b"\0\0")

    def expectation(self, raw: bytes) -> str:
        """Oracle: ``bad`` (must be refused), ``good`` (must be decoded) or ``either``."""
        return tm_expectation(raw, self.dictionary)

    def _state(self) -> tuple:
        st = self.ground.store
        with st.lock:
            values = tuple((n, repr(v.raw), repr(v.value), v.obt_ns, v.ground_ns, v.limit)
                           for n, v in st.values.items())
            alarms = tuple(repr(sorted(vars(a).items())) for a in st.alarms.values())
        cm = self.ground.commander
        with cm._lock:
            cmds = tuple((r.id, r.state, tuple((x.stage, x.status, x.code, x.obt_ns)
                                               for x in r.stages)) for r in cm.records.values())
        return values, alarms, cmds

    def check(self, raw: bytes) -> str:
        """Ingest one packet and check every promise; returns ``good`` or ``bad:<reason>``.

        Raises:
            PropertyViolation: a promise is broken (the message shows the packet).
        """
        g, d = self.ground, self.dictionary
        expect = self.expectation(raw)
        where = f"packet {raw.hex()}"
        try:
            decode_tm(raw, d)
            reason = None
        except PacketError as exc:
            reason = exc.reason
        except Exception as exc:  # noqa: BLE001 - that is the finding
            raise PropertyViolation(f"decode_tm raised {type(exc).__name__} (not PacketError): "
                                    f"{exc}; {where}") from exc
        if expect == "bad" and reason is None:
            raise PropertyViolation(f"decode_tm accepted a malformed packet; {where}")
        if expect == "good" and reason is not None:
            raise PropertyViolation(f"decode_tm refused a well-formed packet ({reason}); {where}")
        totals0 = g.store.link_totals()
        state0 = self._state()
        ev0 = g.store.events[-1].id if g.store.events else 0
        try:
            g.ingest("tm", raw, self._clock())
        except Exception as exc:  # noqa: BLE001
            raise PropertyViolation(f"ingest raised {type(exc).__name__}: {exc}; {where}") from exc
        totals1 = g.store.link_totals()
        if reason is None:
            if totals1["tm_packets"] != totals0["tm_packets"] + 1 \
                    or totals1["tm_bad_packets"] != totals0["tm_bad_packets"]:
                raise PropertyViolation(f"a good packet was not counted: {totals0} -> {totals1}; "
                                        f"{where}")
            self.outcomes["good"] += 1
            return "good"
        if totals1["tm_bad_packets"] != totals0["tm_bad_packets"] + 1 \
                or totals1["tm_packets"] != totals0["tm_packets"]:
            raise PropertyViolation(f"a bad packet was not counted as bad: {totals0} -> "
                                    f"{totals1}; {where}")
        if self._state() != state0:
            raise PropertyViolation(f"a bad packet ({reason}) changed parameters, alarms or "
                                    f"commands; {where}")
        new = [e for e in g.store.events if e.id > ev0]
        if [e.name for e in new] != ["TM_BAD_PACKET"]:
            raise PropertyViolation(f"a bad packet logged {[e.name for e in new]}, expected one "
                                    f"TM_BAD_PACKET; {where}")
        self.outcomes[f"bad:{reason}"] += 1
        return f"bad:{reason}"


def tm_expectation(raw: bytes, dictionary: Dictionary) -> str:
    """Independent oracle of the ground TM checks: ``bad``, ``good`` or ``either``.

    ``bad``: length, header, CRC, PUS version, APID, time stamp, service or content breaks the
    wire format or the dictionary. ``good``: a housekeeping, event or ping packet that matches
    the dictionary exactly. ``either``: ST[01] reports (their inner layout is spacepackets'
    business), and details the format leaves open (event subtype vs severity).
    """
    n = len(raw)
    if n < TM_DATA_OFFSET + 2:
        return "bad"
    g = {k: get_field(raw, s) for k, s in PRIMARY_FIELDS.items()}
    s = {k: get_field(raw, sp) for k, sp in TM_SECONDARY_FIELDS.items()}
    if (g["version"] != 0 or g["type"] != 0 or g["sec_header"] != 1
            or n != (g["length"] or 0) + 7 or crc16(raw[:-2]) != int.from_bytes(raw[-2:], "big")
            or s["pus_version"] != 2 or g["apid"] not in dictionary.apids.values()
            or s["cds_pfield"] != 0x40 or (s["cds_ms"] or 0) >= 86_400_000):
        return "bad"
    service, subtype, data = s["service"], s["subtype"], raw[TM_DATA_OFFSET:-2]
    if service == 1:
        return "bad" if len(data) < 4 else "either"
    if service == 3 and subtype == 25:
        if len(data) < 2:
            return "bad"
        pk = dictionary.packets_by_sid.get(int.from_bytes(data[:2], "big"))
        return "good" if pk is not None and len(data) == 2 + pk.layout.size else "bad"
    if service == 5:
        if len(data) < 2:
            return "bad"
        ev = dictionary.events_by_id.get(int.from_bytes(data[:2], "big"))
        if ev is None or len(data) != 2 + ev.layout.size:
            return "bad"
        return "good" if subtype == ev.subtype else "either"
    if service == 17 and subtype == 2:
        return "good" if not data else "either"
    return "bad"


# =============================================================================================
# Dictionary target
# =============================================================================================

#: Commands, packets (first N parameters) and events of the small document the loader fuzz
#: mutates (every feature of the format, a tenth of the parse time of the full file).
SMALL_COMMANDS = ("PING", "SET_MODE", "SET_FDIR", "SET_HK_INTERVAL", "LANDING_TARGET",
                  "DV_START", "LLRF_POWER")
SMALL_PACKETS = {"GNC": ("gnc_mode", "rate_x_dps", "rate_y_dps", "rate_z_dps", "sun_angle_deg"),
                 "LDS_THUMB": ("lds_thumb_t_s", "lds_thumb_spot_u", "lds_thumb_image")}
SMALL_FAILURE_CODES = 4
SMALL_EVENTS = ("BOOT", "MODE_CHANGE", "TC_REJECTED")

_REQUIRED = {
    "top": {"format_version", "vehicle", "spacecraft_id", "apids", "epoch", "modes",
            "mode_graph", "failure_codes", "commands", "packets", "events"},
    "command": {"name", "service", "subtype"}, "field": {"name", "type"},
    "packet": {"name", "sid", "interval_ms", "parameters"}, "event": {"id", "name", "severity"},
    "mode": {"name", "value"}, "transition": {"from", "to", "kind"},
    "failure_code": {"code", "name"}, "interlock": {"name", "commands", "reason", "require"},
}
# key -> expected type class per context; a value of another class must be refused.
# "list?"/"dict?": optional, a falsy value means "none".
_TYPED = {
    "top": {"format_version": "int", "vehicle": "str", "spacecraft_id": "int", "apids": "dict",
            "epoch": "str", "modes": "list", "mode_graph": "list", "failure_codes": "list",
            "commands": "list", "packets": "list", "events": "list", "enumerations": "dict?"},
    "command": {"name": "str", "service": "int", "subtype": "int", "apid": "int",
                "args": "list?", "criticality": "str", "allowed_modes": "list?"},
    "field": {"name": "str", "type": "str", "min": "number?", "max": "number?", "size": "int",
              "calibration": "list?", "enum": "str", "values": "dict"},
    "packet": {"name": "str", "sid": "int", "interval_ms": "int", "parameters": "list"},
    "event": {"id": "int", "name": "str", "severity": "str", "args": "list?"},
    "mode": {"name": "str", "value": "int"},
    "transition": {"from": "str", "to": "str", "kind": "str", "command": "str?"},
    "failure_code": {"code": "int", "name": "str"},
    "interlock": {"name": "str", "reason": "str", "require": "list", "when": "dict?"},
}
_CHECKED_KEYS = ("top", "command", "field", "transition", "interlock")
_WRONG = {
    "int": ("x", 1.5, [], {}, True, None, [1]),
    "number": ("x", [], {}, True, None, [1.0]),
    "str": (5, 1.5, [], {}, True, None, ["x"], {"a": 1}),
    "list": ("x", 5, {}, True, None, {"a": 1}, 2.5),
    "dict": ("x", 5, [1], True, None, 2.5),
}


def small_document(doc: dict[str, Any]) -> dict[str, Any]:
    """A reduced, valid dictionary document (see :data:`SMALL_COMMANDS`), without YAML
    aliases (so that mutating one entry never changes another)."""
    def strip(o: Any) -> Any:   # descriptions are free text: parse time, no rules
        if isinstance(o, dict):
            return {k: strip(v) for k, v in o.items() if k != "description"}
        return [strip(x) for x in o] if isinstance(o, list) else o

    doc = strip(json.loads(json.dumps(doc)))
    keep = set(SMALL_COMMANDS) | {t["command"] for t in doc["mode_graph"] if t.get("command")}
    doc["commands"] = [c for c in doc["commands"] if c["name"] in keep]
    doc["packets"] = [dict(p, parameters=[q for q in p["parameters"]
                                          if q["name"] in SMALL_PACKETS[p["name"]]])
                      for p in doc["packets"] if p["name"] in SMALL_PACKETS]
    doc["failure_codes"] = doc["failure_codes"][:SMALL_FAILURE_CODES]
    doc["events"] = [e for e in doc["events"] if e["name"] in SMALL_EVENTS]
    # Interlocks (transmission conditions) whose commands and parameters are all still there.
    params = {q["name"] for p in doc["packets"] for q in p["parameters"]}
    cmds = {c["name"] for c in doc["commands"]}
    used = {f.get("enum") for x in (*doc["commands"], *doc["events"]) for f in x.get("args") or []}
    used |= {f.get("enum") for p in doc["packets"] for f in p["parameters"]}
    doc["enumerations"] = {k: v for k, v in (doc.get("enumerations") or {}).items() if k in used}
    if "interlocks" in doc:
        doc["interlocks"] = [
            il for il in doc["interlocks"]
            if set([il["commands"]] if isinstance(il["commands"], str) else il["commands"]) <= cmds
            and all(c.get("parameter", next(iter(params))) in params for c in il["require"])]
    return doc


def _context(path: tuple) -> str | None:
    """Role of the mapping at ``path`` of a dictionary document."""
    if path == ():
        return "top"
    head = path[0]
    if len(path) == 2:
        return {"commands": "command", "packets": "packet", "events": "event", "modes": "mode",
                "mode_graph": "transition", "failure_codes": "failure_code",
                "interlocks": "interlock"}.get(head)
    if len(path) == 4 and path[2] in ("args", "parameters"):
        return "field"
    return None


def _class_of(v: Any) -> str:
    if isinstance(v, bool):
        return "bool"
    if isinstance(v, int):
        return "int"
    if isinstance(v, float):
        return "float"
    return {str: "str", list: "list", dict: "dict", type(None): "null"}.get(type(v), "other")


def _is_class(v: Any, want: str) -> bool:
    # "x?": None means "not given"; an optional list or mapping may also be any falsy value
    # (the loader reads them with ``or []``).
    if want.endswith("?") and (v is None or (not v and want in ("list?", "dict?"))):
        return True
    want = want.rstrip("?")
    c = _class_of(v)
    return c == want or (want == "number" and c in ("int", "float"))


def _tokens(doc: dict[str, Any], path: tuple) -> tuple[str, ...]:
    """Strings one of which an error about ``path`` must show: the top-level entry
    (``commands[3]``, ``apids.obc``, ``epoch``) and the names of the entries along the path."""
    out: list[str] = []
    if len(path) >= 2 and isinstance(doc.get(path[0]), list):
        out.append(f"{path[0]}[{path[1]}]")
    elif path:
        out.append(str(path[0]))
        if len(path) >= 2:
            out.append(f"{path[0]}.{path[1]}")
    node: Any = doc
    for k in path:
        try:
            node = node[k]
        except (KeyError, IndexError, TypeError):
            break
        if isinstance(node, dict) and isinstance(node.get("name"), str):
            out.append(node["name"])
    return tuple(dict.fromkeys(out))


@dataclass
class DictCase:
    """A mutated dictionary document (or text), whether it must be refused, and what an
    error about it must name."""

    kind: str
    text: str
    must_fail: bool
    tokens: tuple[str, ...]
    what: str


def _dump(doc: Any) -> str:
    dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)
    return yaml.dump(doc, Dumper=dumper, sort_keys=False, allow_unicode=False, width=100)


def _mappings(doc: Any, path: tuple = ()) -> Iterator[tuple[tuple, dict]]:
    if isinstance(doc, dict):
        yield path, doc
        for k, v in doc.items():
            yield from _mappings(v, (*path, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _mappings(v, (*path, i))


def dict_case(d: Draw, base: dict[str, Any]) -> DictCase:
    """One mutation of the dictionary document ``base`` (left unchanged)."""
    doc = copy.deepcopy(base)
    kind = d.choice(("remove", "remove", "wrong_type", "wrong_type", "bad_range", "bad_range",
                     "duplicate", "rename", "unknown_ref", "unknown_key", "text", "top_level"))
    maps = [(p, m) for p, m in _mappings(doc) if m]
    if kind == "top_level":
        return DictCase(kind, _dump(d.choice(([], "x", 5, None, [{"a": 1}]))), True,
                        ("(file)",), "the document is not a mapping")
    if kind == "text":
        text = _dump(doc)
        pos = d.integer(0, len(text))
        op = d.choice(("insert", "delete", "truncate", "tab"))
        if op == "insert":
            text = text[:pos] + d.choice((":", "- ", "{", "]", "&a", "*b", "\n  x", "'", "\x00",
                                          d.text(3))) + text[pos:]
        elif op == "delete":
            text = text[:pos] + text[pos + d.integer(1, 20):]
        elif op == "truncate":
            text = text[:pos]
        else:
            text = text[:pos] + "\t" + text[pos:]
        return DictCase(kind, text, False, (), f"text {op} at {pos}")
    if kind == "remove":
        path, m = d.choice(maps)
        key = d.choice(sorted(m, key=str))
        ctx = _context(path)
        req = key in _REQUIRED.get(ctx or "", set())
        if ctx == "field" and ((m.get("type") == "enum" and key in ("enum", "values"))
                               or (m.get("type") == "bytes" and key == "size")):
            req = True
        if ctx == "command" and key == "criticality_reason" and m.get("criticality") == "critical":
            req = True
        tokens = _tokens(doc, (*path, key))
        del m[key]
        return DictCase(kind, _dump(doc), req, tokens, f"removed {path}.{key}")
    if kind == "wrong_type":
        typed = [(p, m, k) for p, m in maps for k in m if k in _TYPED.get(_context(p) or "", {})]
        path, m, key = d.choice(typed)
        want = _TYPED[_context(path) or ""][key]
        value = d.choice([v for v in _WRONG[want.rstrip("?")] if not _is_class(v, want)])
        tokens = _tokens(doc, (*path, key))
        m[key] = value
        return DictCase(kind, _dump(doc), True, tokens, f"{path}.{key} = {value!r}")
    if kind == "bad_range":
        return _bad_range(d, doc, maps)
    if kind in ("duplicate", "rename"):
        named = ("modes", "failure_codes", "commands", "packets", "events", "args", "parameters",
                 "interlocks")
        lists = [((*p, k), v) for p, m in maps for k, v in m.items()
                 if k in named and isinstance(v, list) and v
                 and all(isinstance(x, dict) and "name" in x for x in v)]
        path, lst = d.choice(lists)
        if kind == "duplicate" or len(lst) < 2:
            i = d.integer(0, len(lst) - 1)
            lst.append(copy.deepcopy(lst[i]))
            j = len(lst) - 1
        else:
            i, j = d.integer(0, len(lst) - 1), d.integer(0, len(lst) - 2)
            j = j + 1 if j >= i else j
            lst[j]["name"] = lst[i]["name"]
        return DictCase(kind, _dump(doc), True, (*_tokens(doc, (*path, j)), str(lst[i]["name"])),
                        f"{path}[{j}] duplicates {path}[{i}] ({lst[i]['name']})")
    if kind == "unknown_ref":
        return _unknown_ref(d, doc, maps)
    # unknown_key
    path, m = d.choice(maps)
    key = d.choice(("colour", "Name", "unit_", d.text(8) or "x"))
    if key in m:
        key = key + "_extra"
    tokens = _tokens(doc, path) or ("(top level)",)
    m[key] = d.choice((1, "x", None))
    if d.integer(0, 3) == 0:
        m[d.choice((5, 2.5, True))] = 1     # YAML keys need not be strings
    return DictCase(kind, _dump(doc), _context(path) in _CHECKED_KEYS,
                    (*tokens, "(top level)") if path == () else tokens,
                    f"unknown key {key!r} at {path}")


def _bad_range(d: Draw, doc: dict[str, Any], maps: list[tuple[tuple, dict]]) -> DictCase:
    """A value of the right type outside what the format allows."""
    options: list[tuple[tuple, dict, str, Any]] = []
    for p, m in maps:
        ctx = _context(p)
        if ctx == "field":
            if m.get("min") is not None and m.get("max") is not None:
                options.append((p, m, "min", m["max"] + 1))
            if m.get("type") in ("u8", "u16", "u32", "i8", "i16", "i32") \
                    and "calibration" not in m:
                options.append((p, m, "min", _INT_RANGES[m["type"]][0] - 1))
                options.append((p, m, "max", _INT_RANGES[m["type"]][1] + 1))
            if m.get("type") == "bytes":
                options += [(p, m, "size", 0), (p, m, "size", 4097)]
            if isinstance(m.get("values"), dict) and m["values"]:
                k = next(iter(m["values"]))
                options += [(p, m, "values", {**m["values"], k: 256}),
                            (p, m, "values", {**m["values"], "DUP_LABEL": m["values"][k]})]
            if m.get("calibration"):
                options.append((p, m, "calibration", [m["calibration"][0], 0.0]))
            if p[2] == "args" and p[0] == "commands":
                options.append((p, m, "calibration", [0.0, 1.0, 0.5]))
            if isinstance(m.get("limits"), dict):
                options.append((p, m, "limits", {"warning": [5.0, -5.0]}))
                options.append((p, m, "limits", {"fatal": [-1.0, 1.0]}))
        elif ctx == "command":
            options += [(p, m, "service", 0), (p, m, "subtype", 256),
                        (p, m, "criticality", "urgent")]
        elif ctx == "packet":
            options.append((p, m, "interval_ms", 9))
        elif ctx == "event":
            options.append((p, m, "severity", "fatal"))
        elif ctx == "transition":
            options.append((p, m, "kind", "sometimes"))
        elif ctx == "top":
            options += [(p, m, "format_version", 2), (p, m, "epoch", "yesterday")]
        elif p == ("apids",):
            k = next(iter(m))
            options += [(p, m, k, 0x7FF), (p, m, k, -1)]
    path, m, key, value = d.choice(options)
    tokens = _tokens(doc, (*path, key))
    m[key] = value
    return DictCase("bad_range", _dump(doc), True, tokens, f"{path}.{key} = {value!r}")


def _unknown_ref(d: Draw, doc: dict[str, Any], maps: list[tuple[tuple, dict]]) -> DictCase:
    """A reference to a mode, enumeration, command or APID that is not defined."""
    options: list[tuple[tuple, dict, str, Any]] = []
    for p, m in maps:
        ctx = _context(p)
        if ctx == "field" and "enum" in m:
            options.append((p, m, "enum", "no_such_enumeration"))
        if ctx == "command":
            options.append((p, m, "allowed_modes", [*(m.get("allowed_modes") or []),
                                                    "NO_SUCH_MODE"]))
            options.append((p, m, "apid", 0x7FE))
        if ctx == "transition":
            options += [(p, m, "from", "NO_SUCH_MODE"), (p, m, "to", "NO_SUCH_MODE"),
                        (p, m, "command", "NO_SUCH_COMMAND")]
        if ctx == "interlock":
            options.append((p, m, "commands", ["NO_SUCH_COMMAND"]))
        if len(p) == 4 and p[0] == "interlocks" and "parameter" in m:
            options.append((p, m, "parameter", "no_such_parameter"))
        if len(p) >= 5 and p[-1] == "limits" and isinstance(m.get("modes"), dict):
            options.append((p, m, "modes", {**m["modes"], "NO_SUCH_MODE": {"warning": [0, 1]}}))
    path, m, key, value = d.choice(options)
    tokens = _tokens(doc, (*path, key))
    m[key] = value
    return DictCase("unknown_ref", _dump(doc), True, tokens, f"{path}.{key} = {value!r}")


class DictTarget:
    """The dictionary loader, checked document by document.

    Args:
        workdir: Where the mutated files are written.
        full: Mutate the whole packaged dictionary instead of the small document.
    """

    def __init__(self, workdir: Path, *, full: bool = False) -> None:
        self.workdir = Path(workdir)
        doc = yaml.safe_load(DEFAULT_DICTIONARY.read_text(encoding="utf-8"))
        self.base = json.loads(json.dumps(doc)) if full else small_document(doc)
        self.path = self.workdir / "dictionary.yaml"
        self.outcomes: Counter[str] = Counter()
        self.path.write_text(_dump(self.base), encoding="utf-8")
        load_dictionary(self.path)   # the base itself must load

    def case(self, d: Draw) -> DictCase:
        """One mutated document."""
        return dict_case(d, self.base)

    def check(self, case: DictCase) -> str:
        """Load one document and check the promises; returns ``loaded`` or ``refused:<kind>``.

        Raises:
            PropertyViolation: the loader raised something else than DictionaryError, accepted
                a document that breaks a rule, or named the wrong entry.
        """
        self.path.write_text(case.text, encoding="utf-8")
        try:
            load_dictionary(self.path)
        except DictionaryError as exc:
            msg = str(exc)
            if not exc.entry or not exc.reason or str(self.path) not in msg:
                raise PropertyViolation(f"{case.what}: error without file, entry or reason: "
                                        f"{msg!r}") from exc
            if case.must_fail and case.tokens and not any(t in msg for t in case.tokens):
                raise PropertyViolation(f"{case.what}: the error names none of "
                                        f"{list(case.tokens)}: {msg}") from exc
            self.outcomes[f"refused:{case.kind}"] += 1
            return f"refused:{case.kind}"
        except Exception as exc:  # noqa: BLE001 - that is the finding
            raise PropertyViolation(f"{case.what}: load raised {type(exc).__name__}: {exc} "
                                    "instead of DictionaryError") from exc
        if case.must_fail:
            raise PropertyViolation(f"{case.what}: the loader accepted a document that breaks a "
                                    "rule")
        self.outcomes["loaded"] += 1
        return "loaded"


# =============================================================================================
# HTTP target (ground server)
# =============================================================================================

FUZZ_PASSWORD = "fuzz-password-1"
FUZZ_USERS = {"view": "viewer", "op": "operator", "fd1": "flight_director",
              "fd2": "flight_director", "cond": "conductor"}
_NASTY_IDS = ("0", "-1", "1", "2", "99999999999999999999999", "1e3", "abc", "", " ", "..",
              "%2e%2e", "null", "None", "1.5", "0x10", "\u0661")
_NASTY_INTS = (0, -1, 1, 2**31, 2**63, 2**64 + 1, -(2**63) - 1, 10**30, -(10**30), 10**400)


@dataclass
class HttpCase:
    """One request (or one WebSocket session) against the server."""

    method: str
    path: str
    params: list[tuple[str, str]] = field(default_factory=list)
    user: str | None = None          # a fuzz user's token, or None
    token: str | None = None         # a literal token (garbage), used when user is None
    body: Any = None
    body_kind: str = "none"          # none | json | bytes
    content_type: str | None = None
    ws_messages: list[str | bytes] = field(default_factory=list)
    origin: str | None = None


def json_value(d: Draw, depth: int = 2) -> Any:
    """Any JSON value (NaN and infinities too: Python's json parser accepts them)."""
    k = d.integer(0, 7 if depth > 0 else 4)
    if k == 0:
        return None
    if k == 1:
        return d.choice((True, False))
    if k == 2:
        return d.choice((*_NASTY_INTS, d.integer(-1000, 1000)))
    if k == 3:
        return d.real()
    if k == 4:
        return d.text(12)
    if k in (5, 6):
        return {d.text(6): json_value(d, depth - 1) for _ in range(d.integer(0, 3))}
    return [json_value(d, depth - 1) for _ in range(d.integer(0, 3))]


def simctl_body(d: Draw, faults: Sequence[str]) -> dict[str, Any]:
    """A test-conductor request (``POST /api/simctl``, the sim's ``simctl`` queryable) with
    something wrong, or nothing, in it. Steps are a few cycles at most and valid resets rare,
    so that a case stays fast."""
    op = d.choice(("status", "pause", "resume", "speed", "fault", "step", "reset", d.text(6)))
    body: dict[str, Any] = {"op": op}
    if op == "step":
        body["count"] = d.choice((0, 1, 2, -1, 100_001, "x", None, 1.5, [1], 10**30, math.inf,
                                  math.nan))
    elif op == "reset":
        body["scenario"] = (d.choice(("lunar-orbit", "capture")) if d.integer(0, 40) == 0
                            else d.choice((d.text(10), None, 5, [], "")))
        body["seed"] = d.choice((0, -1, 10**30, 10**400, "x", None, 1.5, math.inf, math.nan))
    elif op == "fault":
        body["fault"] = d.choice((*faults, d.text(8), 5))
        body["params"] = json_value(d, 1) if d.integer(0, 1) else {
            d.text(6): json_value(d, 0) for _ in range(d.integer(0, 2))}
    elif op == "speed":
        body["factor"] = d.choice(("max", 0, -1, 1e308, math.nan, math.inf, 10**400, "x", None, 2))
    return body


def _near_od(d: Draw) -> dict[str, Any]:
    """An orbit-determination state with something wrong (or nothing) in each field."""
    def vec() -> Any:
        return d.choice(([d.real() for _ in range(3)], [1.7e6, 0.0, 0.0], [1.0, 2.0], "x", 5,
                         [1, "a", 3], None, [[1], [2], [3]]))

    if d.integer(0, 3) == 0:   # the truth-dict form
        return {"epoch_ns": d.choice((*_NASTY_INTS, "x", None)), "time_ns": d.choice((0, "x")),
                "r_BM_I_m": vec(), "v_BM_I_mps": vec()}
    return {"t_ns": d.choice((*_NASTY_INTS, "x", 1.5, None, [1])), "r_I_m": vec(),
            "v_I_mps": vec()}


def _json_arg(value: Any) -> Any:
    return value.hex() if isinstance(value, (bytes, bytearray)) else value


def _schema_props(openapi: dict[str, Any], op: dict[str, Any]) -> dict[str, Any] | None:
    body = op.get("requestBody", {}).get("content", {}).get("application/json", {})
    ref = body.get("schema", {}).get("$ref")
    if not ref:
        return None
    return openapi["components"]["schemas"][ref.rsplit("/", 1)[-1]].get("properties", {})


class HttpTarget:
    """The ground server (``create_app``) over a lockstep rehearsal, checked request by request.

    The app is built exactly as ``groundops server`` builds it; its lifespan's ground segment
    (a zenoh session without peers) is then replaced by the lockstep rehearsal's, so commands
    reach a real onboard TC service and sim control a real sim, without sockets or timing.

    Args:
        workdir: Archive, users file and procedure folder go here.
    """

    def __init__(self, workdir: Path) -> None:
        import argon2
        from fastapi.testclient import TestClient

        from ._procedures_api import ProcedureManager
        from .app import ServerConfig, create_app
        from .auth import Authenticator, UserStore
        from .lockstep import LockstepRehearsal
        from .proc.api import procedures_dir

        self.workdir = Path(workdir)
        self.reh = LockstepRehearsal("lunar-orbit", 0, archive_dir=self.workdir / "archive")
        reh, g = self.reh, self.reh.ground
        reh.advance(4.0)
        # A rate spike above the warning limit: alarms to acknowledge and shelve.
        reh.simctl({"op": "fault", "fault": "rate_spike",
                    "params": {"axis": "x", "delta_dps": 2.0}})
        reh.advance(3.0)
        g.send_command("PING", {}, user="op")
        g.send_command("SET_FDIR", {"check": "SUN_SAFE", "enabled": True}, user="fd1")
        reh.advance(2.0)
        g.archive.flush(10)
        store = UserStore(self.workdir / "users.json", hasher=argon2.PasswordHasher(
            time_cost=1, memory_cost=8, parallelism=1))
        for name, role in FUZZ_USERS.items():
            store.add(name, role, FUZZ_PASSWORD)
        procs = self.workdir / "procedures"
        shutil.copytree(procedures_dir(), procs, ignore=shutil.ignore_patterns("__pycache__"))
        self.app = create_app(ServerConfig(dictionary=g.dictionary,
                                           authenticator=Authenticator(store),
                                           procedures_dir=procs))
        self.client = TestClient(self.app, raise_server_exceptions=False)
        self.client.__enter__()
        state = self.app.state
        state.ground = g
        g.add_listener(state.hub.publish_threadsafe)
        state.procedures = ProcedureManager(g, procs, state.hub.publish_threadsafe)
        self.tokens = {}
        for name in FUZZ_USERS:
            r = self.client.post("/api/login", json={"username": name, "password": FUZZ_PASSWORD})
            assert r.status_code == 200, r.text
            self.tokens[name] = r.json()["token"]
        self.openapi = self.app.openapi()
        self.operations = sorted((path, method.upper()) for path, ops in
                                 self.openapi["paths"].items() for method in ops)
        self.procedures = sorted(p.stem for p in procs.glob("*.py"))
        self.outcomes: Counter[str] = Counter()
        self._probe = 0

    def close(self) -> None:
        """Stop runs, the app and the rehearsal."""
        self._cleanup()
        self.client.__exit__(None, None, None)
        self.reh.close()

    # -- cases ------------------------------------------------------------------------------
    def _known(self, template: str, name: str) -> list[str]:
        g = self.reh.ground
        if name == "command_id":
            return [str(r["id"]) for r in g.commander.history(20)]
        if name == "alarm_id":
            return [str(a["id"]) for a in g.store.alarm_list(include_cleared=True)]
        if name == "run_id":
            return list(self.app.state.procedures.runs)[-5:]
        if name == "action":
            return (["take", "hand_over", "release", "consent"] if "authority" in template
                    else ["pause", "resume", "step", "retry", "skip", "abort"])
        if name == "name":
            if template.startswith("/api/parameters"):
                return sorted(g.dictionary.parameters)[:20]
            if template.startswith("/api/planner"):
                return ["poi", "crc", "doi", "POI"]
            return self.procedures
        return []

    def _near_body(self, d: Draw, path: str, props: dict[str, Any]) -> Any:
        g = self.reh.ground
        dic = g.dictionary
        if path == "/api/commands":
            cmd: CommandDef | None = dic.commands.get(d.choice(sorted(dic.commands)))
            args: dict[str, Any] = {}
            for f in cmd.args if cmd else ():
                k = d.integer(0, 3)
                if k == 0:
                    continue                        # missing
                args[f.name] = (_json_arg(valid_arg(d, f)) if k < 3 else
                                d.choice((json_value(d, 1), *_NASTY_INTS, "x", [], {}, None,
                                          1e308, -1e308, math.nan, True)))
            if d.integer(0, 5) == 0:
                args[d.text(6)] = json_value(d, 1)
            name = cmd.name if cmd and d.integer(0, 5) else d.text(10)
            return {"name": name, "args": args if d.integer(0, 7) else json_value(d, 1)}
        if path == "/api/simctl":
            return simctl_body(d, self.reh.sim.spacecraft.known_faults)
        out = {}
        for key in props:
            if d.integer(0, 4) == 0:
                continue
            out[key] = d.choice((json_value(d, 1), *_NASTY_INTS[:4], d.text(8)))
            if key == "file":
                names = [p.name for p in (self.workdir / "archive").glob("*.mcap")]
                out[key] = d.choice([*names, d.text(10), "../users.json"])
            if key == "user":
                out[key] = d.choice([*FUZZ_USERS, d.text(6)])
            if key == "username":
                out[key] = d.choice([*FUZZ_USERS, d.text(6)])
        return out

    def case(self, d: Draw) -> HttpCase:
        """One request (any route, any parameters, any body, any token) or WebSocket session."""
        user = d.choice((None, "view", "op", "op", "fd1", "fd2", "cond"))
        token = d.choice((None, "garbage", "Bearer", "x" * 300, "0" * 43)) if user is None \
            else None
        if d.integer(0, 19) == 0:
            return self.ws_case(d)
        if d.integer(0, 29) == 0:   # static files and unknown paths
            return HttpCase(d.choice(("GET", "POST", "PUT")), d.choice((
                "/", "/index.html", "/../../etc/passwd", "/api/nosuch", "/api/",
                "/" + urllib.parse.quote(d.text(12)))), user=user, token=token)
        pick = d.integer(0, 9)
        if pick == 0:
            template, method = "/api/commands", "POST"
        elif pick < 5:    # half the requests are the ones that can change something
            template, method = d.choice([o for o in self.operations if o[1] != "GET"])
        else:
            template, method = d.choice(self.operations)
        op = self.openapi["paths"][template][method.lower()]
        if method == "POST" and template == "/api/logout" and user is not None:
            user = None   # logging a fuzz user out would end the session's tokens
        path = template
        params: list[tuple[str, str]] = []
        for p in op.get("parameters", []):
            if p["in"] == "path":
                known = self._known(template, p["name"])
                value = d.choice(known) if known and d.integer(0, 2) else d.choice(
                    (*_NASTY_IDS, d.text(10)))
                path = path.replace("{" + p["name"] + "}", urllib.parse.quote(value, safe=""))
            elif p["in"] == "query" and d.integer(0, 2):
                params.append((p["name"], str(d.choice((*_NASTY_INTS, d.text(10), "true", "0",
                                                        "rate_x_dps", "/tm/parameters",
                                                        "rate_x_dps,nosuch", "md", "html")))))
        if d.integer(0, 9) == 0:
            params.append((d.text(5), d.text(5)))
        if d.integer(0, 14) == 0:
            method = d.choice(("PUT", "DELETE", "PATCH", "GET", "POST"))
        props = _schema_props(self.openapi, op)
        kind = d.choice(("json", "json", "near", "near", "near", "bytes", "none"))
        case = HttpCase(method, path, params, user, token)
        if kind == "json":
            case.body, case.body_kind = json_value(d, 3), "json"
        elif kind == "near" and (props is not None or template in ("/api/commands",
                                                                     "/api/simctl")):
            case.body, case.body_kind = self._near_body(d, template, props or {}), "json"
        if template in ("/api/predescent/plan", "/api/planner/{name}") \
                and isinstance(case.body, dict) and case.body.get("od") is None \
                and d.integer(0, 19):
            case.body["od"] = _near_od(d)   # without one, a real (slow) plan from the truth
        elif kind == "bytes":
            case.body, case.body_kind = d.binary(60), "bytes"
            case.content_type = d.choice(("application/json", "text/plain", None,
                                          "application/x-www-form-urlencoded"))
        return case

    def ws_case(self, d: Draw) -> HttpCase:
        """One ``WS /api/stream`` session: any token, any origin, any client messages."""
        user = d.choice((None, "view", "op", "cond"))
        token = d.choice((None, "garbage", "0" * 43)) if user is None else None
        msgs: list[str | bytes] = [d.choice((d.text(30), d.binary(30), json.dumps(
            json_value(d, 2)), "{}", '{"type":"subscribe"}')) for _ in range(d.integer(0, 4))]
        return HttpCase("WS", "/api/stream", user=user, token=token, ws_messages=msgs,
                        origin=d.choice((None, None, "http://testserver", "http://evil.test",
                                         "null")))

    # -- checking ---------------------------------------------------------------------------
    def _state(self) -> tuple:
        g = self.reh.ground
        from ._console_api import shelf_of

        shelf = shelf_of(g)
        with shelf._lock:
            shelved = repr(sorted(shelf._items.items()))
        auth = dict(g.authority.state())
        auth.pop("ground_ns", None)
        runs = tuple((k, r.state) for k, r in self.app.state.procedures.runs.items())
        sim = self.reh.sim
        with g.commander._lock:
            cmds = tuple((r.id, r.state, len(r.stages), r.released_by, r.seq_count)
                         for r in g.commander.records.values())
        return (cmds, repr(g.store.alarm_list(include_cleared=True)),
                shelved, repr(auth), runs, sim.spacecraft.mode, sim.counters.tc_accepted,
                sim.counters.tc_rejected, sim.time_ns)

    def _cleanup(self) -> None:
        """Between cases: end runs and hand authority back, so every case starts alike."""
        for run in list(self.app.state.procedures.runs.values()):
            if not run.done:
                run.abort()
            # The thread, not just the state: a run is done a moment before its thread gives
            # the command authority back.
            run.join(10.0)
        a = self.reh.ground.authority
        h = a.holder
        if h is not None and h.kind == "user":
            a.release(h.user, is_flight_director=True)

    def _headers(self, case: HttpCase) -> dict[str, str]:
        h: dict[str, str] = {}
        tok = self.tokens[case.user] if case.user else case.token
        if tok is not None:
            h["Authorization"] = f"Bearer {tok}"
        if case.content_type:
            h["Content-Type"] = case.content_type
        return h

    def check(self, case: HttpCase) -> str:
        """Send one request and check the promises; returns the status (``ws:...`` for a
        WebSocket session).

        Raises:
            PropertyViolation: 5xx, a 4xx without a readable JSON message, or a 4xx that
                changed state.
        """
        if case.method == "WS":
            return self._check_ws(case)
        before = self._state()
        kw: dict[str, Any] = {"params": case.params, "headers": self._headers(case)}
        if case.body_kind == "json":
            kw["content"] = json.dumps(case.body).encode()
            kw["headers"].setdefault("Content-Type", "application/json")
        elif case.body_kind == "bytes":
            kw["content"] = case.body
        where = (f"{case.method} {case.path} params={case.params} user={case.user} "
                 f"body={case.body!r:.300}")
        r = self.client.request(case.method, case.path, **kw)
        status = r.status_code
        if status >= 500:
            raise PropertyViolation(f"{status} for {where}: {r.text[:300]}")
        if 400 <= status < 500:
            msg = _error_message(r)
            if msg is None:
                raise PropertyViolation(f"{status} without a JSON message for {where}: "
                                        f"{r.text[:300]}")
            after = self._state()
            if after != before:
                diff = [i for i, (a, b) in enumerate(zip(before, after)) if a != b]
                raise PropertyViolation(f"{status} ({msg}) changed state {diff} for {where}")
        self._cleanup()
        self.outcomes[str(status)] += 1
        return str(status)

    def _check_ws(self, case: HttpCase) -> str:
        from starlette.testclient import WebSocketDenialResponse
        from starlette.websockets import WebSocketDisconnect

        tok = self.tokens[case.user] if case.user else case.token
        url = "/api/stream" + (f"?token={urllib.parse.quote(tok)}" if tok is not None else "")
        headers = {"origin": case.origin} if case.origin else {}
        cross = case.origin is not None and case.origin.split("://", 1)[-1] != "testserver"
        where = f"WS user={case.user} token={case.token!r:.20} origin={case.origin}"
        try:
            with self.client.websocket_connect(url, headers=headers) as ws:
                if case.user is None:
                    raise PropertyViolation(f"a WebSocket without a valid token was accepted; "
                                            f"{where}")
                first = ws.receive_json()
                if cross:
                    raise PropertyViolation(f"a cross-origin WebSocket was accepted; {where}")
                if first.get("type") != "snapshot":
                    raise PropertyViolation(f"first message {first.get('type')!r}, expected "
                                            f"snapshot; {where}")
                for m in case.ws_messages:
                    (ws.send_bytes if isinstance(m, bytes) else ws.send_text)(m)
                self._probe += 1
                probe = {"type": "fuzz_probe", "n": self._probe}
                self.app.state.hub.publish_threadsafe(probe)
                for _ in range(50):
                    msg = ws.receive_json()
                    if msg == probe:
                        break
                    if msg.get("type") == "heartbeat":
                        raise PropertyViolation(f"the stream stopped delivering after client "
                                                f"messages {case.ws_messages!r}; {where}")
                else:
                    raise PropertyViolation(f"live message never arrived; {where}")
            outcome = "ws:open"
        except WebSocketDenialResponse as resp:
            if case.user is not None and not cross:
                raise PropertyViolation(f"a valid WebSocket was refused ({resp.status_code}); "
                                        f"{where}") from None
            if not 400 <= resp.status_code < 500 or _error_message(resp) is None:
                raise PropertyViolation(f"WebSocket denial {resp.status_code} without a JSON "
                                        f"message: {resp.text[:200]}; {where}") from None
            outcome = f"ws:{resp.status_code}"
        except WebSocketDisconnect as exc:
            if not cross or exc.code != 1008:
                raise PropertyViolation(f"WebSocket closed with {exc.code} ({exc.reason}); "
                                        f"{where}") from None
            outcome = "ws:1008"
        self.outcomes[outcome] += 1
        return outcome


def _error_message(r: Any) -> str | None:
    """The human-readable message of a JSON error response, or None if there is none."""
    try:
        body = r.json()
    except ValueError:
        return None
    detail = body.get("detail") if isinstance(body, dict) else None
    if isinstance(detail, str) and detail.strip():
        return detail
    if isinstance(detail, dict) and isinstance(detail.get("message"), str) and detail["message"]:
        return detail["message"]
    if isinstance(detail, list) and detail and all(
            isinstance(e, dict) and isinstance(e.get("msg"), str) and e["msg"] and "loc" in e
            for e in detail):
        return "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in detail)
    return None


# =============================================================================================
# Benchmark
# =============================================================================================

#: Share of the cases per target (the HTTP and dictionary cases cost milliseconds each).
SHARES = {"tc": 0.50, "tm": 0.425, "dictionary": 0.025, "http": 0.05}
TC_EXECUTE_EVERY = 50


def _run(name: str, n: int, gen: Callable[[Draw], Any], check: Callable[[Any], str],
         rng: np.random.Generator, after: Callable[[int], None] | None = None
         ) -> Iterator[dict[str, Any]]:
    draw = NumpyDraw(rng)
    outcomes: Counter[str] = Counter()
    violations: list[str] = []
    worst = 0.0
    t0 = time.perf_counter()
    for i in range(n):
        try:
            case = gen(draw)
            t = time.perf_counter()
            outcomes[check(case)] += 1
            worst = max(worst, time.perf_counter() - t)
            if after is not None:
                after(i)
        except PropertyViolation as exc:
            violations.append(str(exc)[:400])
            outcomes["violation"] += 1
    dt = time.perf_counter() - t0
    ctx = {"target": name, "seconds": round(dt, 3), "outcomes": dict(outcomes)}
    yield {"bench": "fuzz", "figure": f"{name}_cases", "value": n, "unit": "cases", **ctx}
    yield {"bench": "fuzz", "figure": f"{name}_violations", "value": len(violations),
           "unit": "cases", "target": name, "first": violations[:3]}
    yield {"bench": "fuzz", "figure": f"{name}_cases_per_s", "value": round(n / dt, 1) if dt else 0,
           "unit": "1/s", "target": name}
    yield {"bench": "fuzz", "figure": f"{name}_max_case_ms", "value": round(worst * 1e3, 2),
           "unit": "ms", "target": name}


def bench_fuzz(count: int | None = None, *, seed: int = 0) -> Iterator[dict[str, Any]]:
    """``groundops bench fuzz``: ``count`` cases (default 100,000) over the four targets.

    Args:
        count: Total cases, split by :data:`SHARES`.
        seed: Seed of every draw (target ``i`` uses ``default_rng([seed, i])``).

    Yields:
        One JSON-ready figure per line: per target ``<t>_cases``, ``<t>_violations`` (must be
        0), ``<t>_cases_per_s`` and ``<t>_max_case_ms``; then ``cases``, ``violations`` and
        ``cases_per_s`` over all targets.
    """
    import logging

    total = 100_000 if count is None else int(count)
    sizes = {k: int(total * v) for k, v in SHARES.items()}
    sizes["tc"] += total - sum(sizes.values())
    figures: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    # Bad input is logged by design (TM_BAD_PACKET, failed logins): keep the figures readable.
    quiet = [logging.getLogger(n) for n in ("groundops", "onboard_sim")]
    levels = [lg.level for lg in quiet]
    for lg in quiet:
        lg.setLevel(logging.CRITICAL)
    def emit(run: Iterator[dict[str, Any]]) -> Iterator[dict[str, Any]]:
        for f in run:          # each target's figures as soon as it is done
            figures.append(f)
            yield f

    try:
        with tempfile.TemporaryDirectory(prefix="groundops-fuzz-") as tmp:
            dictionary = load_dictionary()
            tc = TcTarget(dictionary)
            yield from emit(_run("tc", sizes["tc"], lambda d: tc_case(d, dictionary, tc.history),
                                 tc.check, np.random.default_rng([seed, 0]),
                                 lambda i: tc.execute() if i % TC_EXECUTE_EVERY == 0 else None))
            tm = TmTarget(dictionary)
            yield from emit(_run("tm", sizes["tm"], tm.case, tm.check,
                                 np.random.default_rng([seed, 1])))
            dt = DictTarget(Path(tmp))
            yield from emit(_run("dictionary", sizes["dictionary"], dt.case, dt.check,
                                 np.random.default_rng([seed, 2])))
            try:
                http = HttpTarget(Path(tmp) / "http")
            except ImportError as exc:   # the server's test client needs httpx (test extra)
                yield {"bench": "fuzz", "figure": "http_cases", "value": 0, "unit": "cases",
                       "target": "http", "note": f"skipped: {exc}"}
            else:
                try:
                    yield from emit(_run("http", sizes["http"], http.case, http.check,
                                         np.random.default_rng([seed, 3])))
                finally:
                    http.close()
    finally:
        for lg, lv in zip(quiet, levels):
            lg.setLevel(lv)
    dt_all = time.perf_counter() - t0
    n_viol = sum(f["value"] for f in figures if f["figure"].endswith("_violations"))
    ran = sum(f["value"] for f in figures if f["figure"].endswith("_cases"))
    yield {"bench": "fuzz", "figure": "cases", "value": ran, "unit": "cases",
           "seconds": round(dt_all, 1), "seed": seed, "asked": total}
    yield {"bench": "fuzz", "figure": "violations", "value": n_viol, "unit": "cases"}
    yield {"bench": "fuzz", "figure": "cases_per_s", "value": round(ran / dt_all, 1),
           "unit": "1/s", "note": "all targets, set-up included"}
