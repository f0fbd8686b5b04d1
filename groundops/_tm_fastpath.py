"""The ground's TM hot path: housekeeping, event and ping packets decoded with precompiled structs.

:func:`groundops.packets.decode_tm` first offers each packet to a :class:`TmFastDecoder`, built
once per dictionary. The fast decoder reads the whole primary and secondary header with one
``struct`` call, checks the CRC with the same C CRC spacepackets uses (``fastcrc``, CRC-16/IBM-3740
= CCITT-FALSE), and decodes the parameters of a TM[3,25] packet (or the arguments of a TM[5,x]
event) with one ``struct.Struct`` built from the dictionary for that packet layout.

It only ever *accepts*: a packet it cannot prove well formed (any check fails, a service it does
not handle such as ST[01], an unknown SID) gets ``None``, and decode_tm then runs the reference
decoder (spacepackets), which accepts or refuses it with its own reason and message. So the
accepted set, the decoded values and every error message stay those of the reference; a test
checks that both agree on the fuzzer's packets.
"""

from __future__ import annotations

import struct
from typing import Any

from fastcrc import crc16

from .dictionary import Dictionary, Field

#: Primary header (6 bytes) + PUS-C TM secondary header with a CDS-short stamp (14 bytes):
#: byte 0, byte 1, sequence control, data length; PUS version | time reference, service,
#: subtype, message counter, destination id; stamp P-field, days, ms of day.
_HEADER = struct.Struct(">BBHHBBBHHBHI")
HEADER_LEN = _HEADER.size          # 20
_CRC_LEN = 2
_CDS_SHORT_PFIELD = 0x40
_MS_PER_DAY = 86_400_000
_NS_PER_MS = 1_000_000
_CCSDS_TO_UNIX_DAYS = 4383          # 1958-01-01 -> 1970-01-01


def _eng_converter(f: Field) -> Any:
    """Raw -> engineering conversion of one field, or None when the raw value is the value.

    Mirrors :meth:`Field.to_eng` exactly; calibrated fields use it directly (rare).
    """
    if f.type == "enum":
        labels = f.enum_labels

        def enum_label(raw: int) -> str:
            label = labels.get(raw)
            return label if label is not None else f"UNKNOWN({int(raw)})"
        return enum_label
    if f.type == "bool":
        return bool
    if f.type == "bytes":
        return str                  # the raw value is already the hex string (see _Plan.raws)
    if f.calibration:
        # Field.to_eng computes float(sum(c * raw**i for i, c in enumerate(cal))); the same
        # terms summed in the same order by the same sum() give the same float, without the
        # generator (a third of the cost of decoding a GNC packet).
        cal = tuple(f.calibration)
        if len(cal) == 2:
            c0, c1 = cal

            def linear(raw: Any) -> float:
                return float(sum((c0 * raw ** 0, c1 * raw ** 1)))
            return linear
        items = tuple(enumerate(cal))

        def polynomial(raw: Any) -> float:
            return float(sum([c * raw ** i for i, c in items]))
        return polynomial
    return None


class _Plan:
    """One precompiled layout: a TM[3,25] packet (after its SID) or a TM[5,x] event (after its id).

    Attributes:
        size: Bytes of the packed fields.
        total_len: Length of the whole space packet carrying them [bytes].
    """

    __slots__ = ("name", "struct", "size", "total_len", "fields", "hex_idx", "_items",
                 "_simple", "owner")

    def __init__(self, name: str, fields: tuple[Field, ...], owner: Any) -> None:
        fmt = ">" + "".join(f.fmt for f in fields)
        self.name = name
        self.struct = struct.Struct(fmt)
        self.size = self.struct.size
        self.total_len = HEADER_LEN + 2 + self.size + _CRC_LEN
        self.fields = fields
        self.owner = owner
        self.hex_idx = tuple(i for i, f in enumerate(fields) if f.type == "bytes")
        self._items = tuple((f.name, _eng_converter(f)) for f in fields)
        # Every value is its raw value: one zip, no call per field.
        self._simple = all(conv is None for _n, conv in self._items)

    def raws(self, raw: bytes) -> tuple[Any, ...]:
        """Raw values of the fields (a ``bytes`` field as its lowercase hex string)."""
        vals = self.struct.unpack_from(raw, HEADER_LEN + 2)
        if self.hex_idx:
            lst = list(vals)
            for i in self.hex_idx:
                lst[i] = lst[i].hex()
            return tuple(lst)
        return vals

    def hk_content(self, raw: bytes) -> dict[str, tuple[Any, Any]]:
        """``{name: (raw, engineering)}``, as :meth:`PacketDef.decode`."""
        vals = self.raws(raw)
        if self._simple:
            return {name: (r, r) for (name, _c), r in zip(self._items, vals)}
        return {name: (r, r if conv is None else conv(r))
                for (name, conv), r in zip(self._items, vals)}

    def event_args(self, raw: bytes) -> dict[str, Any]:
        """``{name: engineering}``, as ``EventDef.layout.unpack_eng``."""
        vals = self.raws(raw)
        return {name: (r if conv is None else conv(r))
                for (name, conv), r in zip(self._items, vals)}


class TmFastDecoder:
    """Decodes well-formed TM[3,25], TM[5,x] and TM[17,2] packets of one dictionary.

    Args:
        dictionary: The spacecraft dictionary (treated as immutable, as everywhere).
    """

    def __init__(self, dictionary: Dictionary) -> None:
        self.apids = frozenset(dictionary.apids.values())
        self.hk: dict[int, _Plan] = {
            sid: _Plan(pk.name, pk.parameters, pk) for sid, pk in dictionary.packets_by_sid.items()}
        self.events: dict[int, _Plan] = {
            eid: _Plan(ev.name, ev.args, ev) for eid, ev in dictionary.events_by_id.items()}

    def decode(self, raw: bytes, tm_packet: Any) -> Any:
        """The decoded packet (``tm_packet(...)``), or None: let the reference decoder judge it.

        Args:
            raw: The whole space packet (``bytes``).
            tm_packet: Makes the packet from ``(apid, seq_count, service, subtype, obt_ns,
                message_counter, raw[, content[, packet]])``: the
                :class:`~groundops.packets.TmPacket` class or its faster equivalent
                ``packets._new_tm_packet`` (passed in: packets imports this module).
        """
        n = len(raw)
        if n < HEADER_LEN + _CRC_LEN:
            return None
        (b0, b1, psc, dlen, pus, service, subtype, counter, _dest, pfield, days,
         ms) = _HEADER.unpack_from(raw)
        # Version 000, type TM, secondary header present; length field; PUS-C; CDS-short stamp.
        if (b0 & 0xF8 != 0x08 or dlen + 7 != n or pus >> 4 != 2 or pfield != _CDS_SHORT_PFIELD
                or ms >= _MS_PER_DAY):
            return None
        apid = (b0 & 0x07) << 8 | b1
        if apid not in self.apids or crc16.ibm_3740(raw) != 0:
            return None
        obt_ns = ((days - _CCSDS_TO_UNIX_DAYS) * _MS_PER_DAY + ms) * _NS_PER_MS
        seq = psc & 0x3FFF
        if service == 3:
            if subtype != 25 or n < HEADER_LEN + 2 + _CRC_LEN:
                return None
            plan = self.hk.get(raw[HEADER_LEN] << 8 | raw[HEADER_LEN + 1])
            if plan is None or n != plan.total_len:
                return None
            return tm_packet(apid, seq, 3, 25, obt_ns, counter, raw, plan.hk_content(raw),
                             plan.name)
        if service == 5:
            if n < HEADER_LEN + 2 + _CRC_LEN:
                return None
            plan = self.events.get(raw[HEADER_LEN] << 8 | raw[HEADER_LEN + 1])
            if plan is None or n != plan.total_len:
                return None
            return tm_packet(apid, seq, 5, subtype, obt_ns, counter, raw,
                             (plan.owner, plan.event_args(raw)))
        if service == 17 and subtype == 2:
            return tm_packet(apid, seq, 17, 2, obt_ns, counter, raw)
        return None


def fast_decoder(dictionary: Dictionary) -> TmFastDecoder:
    """The dictionary's fast decoder, built on first use and kept on the dictionary object."""
    dec = dictionary.__dict__.get("_tm_fast_decoder")
    if dec is None:
        dec = TmFastDecoder(dictionary)
        dictionary.__dict__["_tm_fast_decoder"] = dec
    return dec


__all__ = ["HEADER_LEN", "TmFastDecoder", "fast_decoder"]
