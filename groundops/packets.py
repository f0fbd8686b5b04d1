"""CCSDS space packets with PUS-C headers, built and parsed with ``spacepackets``.

The codecs of the link, shared by the onboard software and the ground segment:

- telecommands from a dictionary :class:`~groundops.dictionary.CommandDef` (:func:`encode_tc`),
  checked on reception (:func:`decode_tc`: CRC, length, version, APID, service/subtype, arguments);
- telemetry: ST[01] verification reports, ST[03] housekeeping TM[3,25], ST[05] events TM[5,1..4],
  ST[17] ping reply TM[17,2] (``encode_*`` / :func:`decode_tm`).

TM carries the onboard time as a CDS-short stamp (7 bytes: P-field, days since 1958-01-01, ms of
day). PEC is CRC-16/CCITT-FALSE over the whole packet.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

from fastcrc import crc16
from spacepackets.ccsds.time import CdsShortTimestamp
from spacepackets.ecss import PusTc, PusTm
from spacepackets.ecss.fields import PacketFieldU16
from spacepackets.ecss.pus_1_verification import (
    FailureNotice,
    ManagedParams,
    ManagedParamsVerification,
    Service1Tm,
    VerificationParams,
)
from spacepackets.ecss.req_id import RequestId
from spacepackets.ccsds.spacepacket import (
    PacketId,
    PacketSeqCtrl,
    PacketType,
    SequenceFlags,
    SpacePacketHeader,
)

from ._tm_fastpath import fast_decoder
from .dictionary import CommandDef, Dictionary, EventDef
from .errors import ArgumentError, PacketError

TIMESTAMP_LEN = CdsShortTimestamp.TIMESTAMP_SIZE  # 7 bytes
_NS_PER_MS = 1_000_000
_MS_PER_DAY = 86_400_000
# CCSDS epoch 1958-01-01 is 4383 days before the Unix epoch.
_CCSDS_TO_UNIX_DAYS = 4383

#: ST[01] message subtypes, in the order the ground shows them.
ST1_ACCEPT_OK, ST1_ACCEPT_FAIL = 1, 2
ST1_START_OK, ST1_START_FAIL = 3, 4
ST1_COMPLETE_OK, ST1_COMPLETE_FAIL = 7, 8
ST1_STAGE = {1: ("accepted", True), 2: ("accepted", False), 3: ("started", True),
             4: ("started", False), 5: ("progress", True), 6: ("progress", False),
             7: ("completed", True), 8: ("completed", False)}
_VERIF_PARAMS = ManagedParamsVerification(bytes_step_id=1, bytes_err_code=2)
_TM_PARAMS = ManagedParams(timestamp_len=TIMESTAMP_LEN)
_CDS = struct.Struct(">BHI")
_CDS_SHORT_PFIELD = 0x40
#: TM primary header + PUS-C secondary header up to the stamp: packet id, sequence control,
#: data length; PUS version | time reference, service, subtype, message counter, destination id.
_TM_HEAD = struct.Struct(">HHHBBBHH")
_TM_PACKET_ID = 0x0800              # version 0, type TM, secondary header present (| APID)
_SEQ_UNSEGMENTED = 0xC000
_PUS_C_TM = 0x20                    # PUS version 2, spacecraft time reference 0
_CRC = struct.Struct(">H")


def cds_from_ns(t_ns: int) -> bytes:
    """Unix-epoch nanoseconds -> CDS-short stamp (7 bytes, ms resolution, truncated).

    >>> cds_from_ns(1_797_120_000_123_456_789).hex(',')
    '40,62,5f,00,00,00,7b'
    """
    ms_total = t_ns // _NS_PER_MS
    days, ms_of_day = divmod(ms_total, _MS_PER_DAY)
    days += _CCSDS_TO_UNIX_DAYS
    if 0 <= days <= 0xFFFF:
        # spacepackets' layout (P-field, u16 days, u32 ms of day) without building its object
        return _CDS.pack(_CDS_SHORT_PFIELD, days, ms_of_day)
    return CdsShortTimestamp(days, ms_of_day).pack()  # out of range: spacepackets says why


def ns_from_cds(stamp: bytes) -> int:
    """CDS-short stamp (7 bytes) -> Unix-epoch nanoseconds."""
    ts = CdsShortTimestamp.unpack(bytes(stamp))
    return ((ts.ccsds_days - _CCSDS_TO_UNIX_DAYS) * _MS_PER_DAY + ts.ms_of_day) * _NS_PER_MS


def _fast_ns_from_cds(stamp: bytes) -> int:
    """:func:`ns_from_cds` on the ingest hot path (a struct read instead of an object).

    A test checks it against spacepackets' decoding.
    """
    if len(stamp) != TIMESTAMP_LEN:
        raise ValueError(f"{len(stamp)} bytes, expected {TIMESTAMP_LEN}")
    pfield, days, ms = _CDS.unpack(stamp)
    if pfield != _CDS_SHORT_PFIELD or ms >= _MS_PER_DAY:
        raise ValueError(f"not a CDS-short stamp (P-field {pfield:#04x}, ms of day {ms})")
    return ((days - _CCSDS_TO_UNIX_DAYS) * _MS_PER_DAY + ms) * _NS_PER_MS


# ---------------------------------------------------------------------------------------------
# Telecommands
# ---------------------------------------------------------------------------------------------


def encode_tc(cmd: CommandDef, args: dict[str, Any], *, seq_count: int, source_id: int = 0) -> bytes:
    """Build a PUS-C TC space packet for a dictionary command.

    Args:
        cmd: The command definition.
        args: Engineering argument values by name (validated here).
        seq_count: CCSDS packet sequence count, 0..16383.
        source_id: PUS source id of the ground station.

    Returns:
        The packed packet, CRC included.

    Raises:
        ArgumentError: an argument breaks a dictionary rule.
    """
    app_data = cmd.encode_args(args)
    tc = PusTc(service=cmd.service, message_subtype=cmd.subtype, apid=cmd.apid,
               seq_count=seq_count & 0x3FFF, source_id=source_id, app_data=app_data)
    return tc.pack()


@dataclass(frozen=True)
class ReceivedTc:
    """A telecommand as the vehicle received it, header fields known even when it is refused."""

    apid: int
    seq_count: int
    service: int | None
    subtype: int | None
    raw: bytes
    command: CommandDef | None = None
    args: dict[str, Any] | None = None


class TcRejected(Exception):
    """Onboard: a received TC failed a check. ``tc`` has whatever header fields could be read.

    Attributes:
        code_name: Failure name from the dictionary (e.g. ``BAD_CRC``).
        message: What was wrong.
        tc: The partly decoded packet, or None when even the primary header was unreadable.
    """

    def __init__(self, code_name: str, message: str, tc: ReceivedTc | None) -> None:
        self.code_name, self.message, self.tc = code_name, message, tc
        super().__init__(f"{code_name}: {message}")


_ARG_RULE_CODES = {"range": "ARG_OUT_OF_RANGE", "enum": "ARG_BAD_ENUM", "type": "ARG_OUT_OF_RANGE",
                   "length": "BAD_LENGTH"}


def decode_tc(raw: bytes, dictionary: Dictionary) -> ReceivedTc:
    """Check and decode a TC packet onboard: header, length, CRC, APID, service/subtype, arguments.

    Raises:
        TcRejected: with the dictionary failure code of the first check that fails.
    """
    raw = bytes(raw)
    if len(raw) < 6:
        raise TcRejected("MALFORMED", f"{len(raw)} bytes is shorter than a primary header", None)
    try:
        sph = SpacePacketHeader.unpack(raw[:6])
    except Exception as exc:  # noqa: BLE001 - any header parse error is "malformed"
        raise TcRejected("MALFORMED", f"unreadable primary header: {exc}", None) from exc
    head = ReceivedTc(sph.apid, sph.seq_count, None, None, raw)
    if sph.packet_type != PacketType.TC or sph.ccsds_version != 0 or not sph.sec_header_flag:
        raise TcRejected("MALFORMED", "not a CCSDS version-1 TC with a secondary header", head)
    if len(raw) != sph.packet_len:
        raise TcRejected("BAD_LENGTH", f"length field says {sph.packet_len} bytes, packet has "
                         f"{len(raw)}", head)
    if len(raw) < 6 + 5 + 2:
        raise TcRejected("BAD_LENGTH", "too short for a PUS-C secondary header and a CRC", head)
    pus_version, service, subtype = raw[6] >> 4, raw[7], raw[8]
    head = ReceivedTc(sph.apid, sph.seq_count, service, subtype, raw)
    try:
        tc = PusTc.unpack(raw)
    except Exception as exc:  # noqa: BLE001 - spacepackets raises several types; all are CRC/format
        name = type(exc).__name__
        if "Crc" in name or "crc" in str(exc).lower():
            raise TcRejected("BAD_CRC", "CRC-16 check failed", head) from exc
        raise TcRejected("MALFORMED", f"not a PUS-C TC: {exc}", head) from exc
    if pus_version != 2:
        raise TcRejected("MALFORMED", f"PUS version {pus_version}, expected 2 (PUS-C)", head)
    if sph.apid not in dictionary.apids.values():
        raise TcRejected("BAD_APID", f"APID {sph.apid:#x} is not served by this vehicle", head)
    cmd = dictionary.commands_by_key.get((sph.apid, service, subtype))
    if cmd is None:
        raise TcRejected("UNKNOWN_SERVICE", f"no command TC[{service},{subtype}]", head)
    head = ReceivedTc(sph.apid, sph.seq_count, service, subtype, raw, cmd)
    try:
        args = cmd.decode_args(bytes(tc.app_data))
    except ArgumentError as exc:
        raise TcRejected(_ARG_RULE_CODES.get(exc.rule, "ARG_OUT_OF_RANGE"), exc.message,
                         head) from exc
    return ReceivedTc(sph.apid, sph.seq_count, service, subtype, raw, cmd, args)


# ---------------------------------------------------------------------------------------------
# Telemetry
# ---------------------------------------------------------------------------------------------


def encode_tm(*, apid: int, service: int, subtype: int, seq_count: int, obt_ns: int,
              source_data: bytes, message_counter: int = 0) -> bytes:
    """Build a PUS-C TM space packet stamped with onboard time ``obt_ns`` (Unix ns).

    The bytes are spacepackets' ``PusTm(...).pack()`` (a test checks it), packed here with one
    ``struct`` call and the same C CRC: every housekeeping packet takes this path. Fields out of
    their wire range go to spacepackets, which refuses them with its own message.
    """
    # CCSDS data length: secondary header (7 bytes + stamp) + source data + CRC, minus one
    data_len = 7 + TIMESTAMP_LEN + len(source_data) + 2 - 1
    if not (0 <= apid <= 0x7FF and 0 <= service <= 0xFF and 0 <= subtype <= 0xFF
            and data_len <= 0xFFFF):
        tm = PusTm(service=service, message_subtype=subtype, apid=apid,
                   seq_count=seq_count & 0x3FFF, timestamp=cds_from_ns(obt_ns),
                   source_data=source_data, message_counter=message_counter & 0xFFFF)
        return bytes(tm.pack())
    body = b"".join((
        _TM_HEAD.pack(_TM_PACKET_ID | apid, _SEQ_UNSEGMENTED | (seq_count & 0x3FFF), data_len,
                      _PUS_C_TM, service, subtype, message_counter & 0xFFFF, 0),
        cds_from_ns(obt_ns), source_data))
    return body + _CRC.pack(crc16.ibm_3740(body))


#: Longest failure text carried in an ST[01] failure notice (UTF-8 bytes).
MAX_FAILURE_TEXT = 160


def encode_verification(*, apid: int, subtype: int, tc: ReceivedTc, seq_count: int, obt_ns: int,
                        code: int | None = None, message_counter: int = 0,
                        text: str = "") -> bytes:
    """Build an ST[01] report for a received TC.

    Args:
        code: Failure code (u16), required for failure subtypes.
        text: Failure data: why, in words (UTF-8, truncated to :data:`MAX_FAILURE_TEXT` bytes).
    """

    req = RequestId(PacketId(PacketType.TC, True, tc.apid),
                    PacketSeqCtrl(SequenceFlags.UNSEGMENTED, tc.seq_count))
    failed = subtype in (ST1_ACCEPT_FAIL, ST1_START_FAIL, ST1_COMPLETE_FAIL, 6)
    data = text.encode("utf-8")[:MAX_FAILURE_TEXT].decode("utf-8", "ignore").encode("utf-8")
    notice = FailureNotice(PacketFieldU16(code or 0), data) if failed else None
    tm = Service1Tm(apid=apid, message_subtype=subtype, timestamp=cds_from_ns(obt_ns),
                    verif_params=VerificationParams(req_id=req, failure_notice=notice),
                    seq_count=seq_count & 0x3FFF)
    tm.pus_tm.message_counter = message_counter & 0xFFFF
    return tm.pack()


@dataclass(frozen=True)
class VerificationReport:
    """A decoded ST[01] report: which TC (apid, seq_count), which stage, success, failure code."""

    tc_apid: int
    tc_seq_count: int
    stage: str
    success: bool
    code: int | None
    text: str = ""


@dataclass(frozen=True)
class TmPacket:
    """A decoded TM packet: header fields, onboard time and the service-specific content.

    ``content`` is a :class:`VerificationReport` (ST[01]), a dict ``{name: (raw, eng)}`` with
    ``packet`` set (ST[03]), ``(EventDef, args)`` (ST[05]) or None (ST[17]).
    """

    apid: int
    seq_count: int
    service: int
    subtype: int
    obt_ns: int
    message_counter: int
    raw: bytes
    content: Any = None
    packet: str | None = None


def _new_tm_packet(apid: int, seq_count: int, service: int, subtype: int, obt_ns: int,
                   message_counter: int, raw: bytes, content: Any = None,
                   packet: str | None = None) -> TmPacket:
    """``TmPacket(...)`` for the ingest hot path: the same object, its fields set directly
    (a frozen dataclass's ``__init__`` sets each through ``object.__setattr__``, 3x slower)."""
    p = object.__new__(TmPacket)
    p.__dict__.update(apid=apid, seq_count=seq_count, service=service, subtype=subtype,
                      obt_ns=obt_ns, message_counter=message_counter, raw=raw, content=content,
                      packet=packet)
    return p


def decode_tm(raw: bytes, dictionary: Dictionary) -> TmPacket:
    """Check (CRC, length) and decode a TM packet through the dictionary.

    Well-formed housekeeping, event and ping packets take a precompiled path
    (:mod:`groundops._tm_fastpath`, about 5x cheaper); everything else, and every packet that
    path cannot prove well formed, is judged by the spacepackets-based reference decoder, so
    what is accepted and every error message are the reference's.

    Raises:
        PacketError: with ``reason`` crc, length, header, apid, service or content.
    """
    raw = bytes(raw)
    pkt = fast_decoder(dictionary).decode(raw, _new_tm_packet)
    if pkt is not None:
        return pkt
    return _decode_tm_reference(raw, dictionary)


def _decode_tm_reference(raw: bytes, dictionary: Dictionary) -> TmPacket:
    """:func:`decode_tm` through spacepackets: the behaviour the fast path must reproduce."""
    raw = bytes(raw)
    if len(raw) < 6 + 10 + 2:
        raise PacketError("length", f"{len(raw)} bytes is too short for a PUS-C TM packet")
    # Two cheap pre-checks give clear reasons before spacepackets does the full parse.
    if raw[0] >> 5 != 0 or (raw[0] >> 3) & 0x3 != 0b01:
        raise PacketError("header", "not a CCSDS version-1 TM packet with a secondary header")
    declared = int.from_bytes(raw[4:6], "big") + 7
    if len(raw) != declared:
        raise PacketError("length", f"length field says {declared} bytes, got {len(raw)}")
    try:
        tm = PusTm.unpack(raw, timestamp_len=TIMESTAMP_LEN)
    except Exception as exc:  # noqa: BLE001
        reason = "crc" if "crc" in (type(exc).__name__ + str(exc)).lower() else "header"
        raise PacketError(reason, f"PUS-C TM check failed: {exc}") from exc
    sph = tm.sp_header
    if sph.apid not in dictionary.apids.values():
        raise PacketError("apid", f"APID {sph.apid:#x} is not one of this vehicle's "
                          f"({', '.join(f'{a:#x}' for a in dictionary.apids.values())})")
    try:
        obt_ns = _fast_ns_from_cds(bytes(tm.timestamp))
    except ValueError as exc:
        raise PacketError("header", f"bad CDS-short time stamp: {exc}") from exc
    base = dict(apid=sph.apid, seq_count=sph.seq_count, service=tm.service,
                subtype=tm.message_subtype, obt_ns=obt_ns,
                message_counter=tm.pus_tm_sec_header.message_counter
                if hasattr(tm, "pus_tm_sec_header") else 0, raw=raw)
    data = bytes(tm.source_data)
    try:
        if tm.service == 1:
            s1 = Service1Tm.unpack(raw, _TM_PARAMS, _VERIF_PARAMS)
            stage, ok = ST1_STAGE.get(tm.message_subtype, ("unknown", False))
            code = s1.error_code.val if s1.has_failure_notice and s1.error_code else None
            text = (bytes(s1.failure_notice.data).decode("utf-8", "replace")
                    if s1.has_failure_notice and s1.failure_notice else "")
            rid = s1.tc_req_id
            return TmPacket(**base, content=VerificationReport(
                rid.tc_packet_id.apid, rid.tc_psc.seq_count, stage, ok, code, text))
        if tm.service == 3 and tm.message_subtype == 25:
            (sid,) = struct.unpack(">H", data[:2])
            pk = dictionary.packets_by_sid.get(sid)
            if pk is None:
                raise PacketError("content", f"housekeeping SID {sid} is not in the dictionary")
            return TmPacket(**base, content=pk.decode(data), packet=pk.name)
        if tm.service == 5:
            (eid,) = struct.unpack(">H", data[:2])
            ev = dictionary.events_by_id.get(eid)
            if ev is None:
                raise PacketError("content", f"event id {eid} is not in the dictionary")
            if len(data) != 2 + ev.layout.size:
                raise PacketError("length", f"event {ev.name}: expected {2 + ev.layout.size} "
                                  f"bytes, got {len(data)}")
            return TmPacket(**base, content=(ev, ev.layout.unpack_eng(data[2:])))
        if tm.service == 17 and tm.message_subtype == 2:
            return TmPacket(**base)
    except PacketError:
        raise
    except (struct.error, ValueError, IndexError) as exc:
        raise PacketError("content", f"TM[{tm.service},{tm.message_subtype}] content does not "
                          f"match the dictionary: {exc}") from exc
    raise PacketError("service", f"TM[{tm.service},{tm.message_subtype}] is not a service this "
                      "ground segment decodes")


def encode_event(ev: EventDef, args: dict[str, Any], *, apid: int, seq_count: int,
                 obt_ns: int, message_counter: int = 0) -> bytes:
    """Build a TM[5,x] event report (x from the event's severity)."""
    return encode_tm(apid=apid, service=5, subtype=ev.subtype, seq_count=seq_count, obt_ns=obt_ns,
                     source_data=ev.encode(args), message_counter=message_counter)
