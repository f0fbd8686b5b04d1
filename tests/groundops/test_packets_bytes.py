"""The ``bytes`` wire type (fixed-size byte arrays, issue 7: LDS thumbnails and hazard maps):
byte-exact housekeeping and telecommand layouts, the hex-string engineering value, telemetry
padding / truncation / "unavailable", and dictionary validation."""

from __future__ import annotations

import pytest
import yaml

from groundops import packets
from groundops.dictionary import DEFAULT_DICTIONARY, load
from groundops.errors import ArgumentError, DictionaryError


def _dict_with(tmp_path, packet=None, command=None):
    doc = yaml.safe_load(DEFAULT_DICTIONARY.read_text())
    if packet is not None:
        doc["packets"].append(packet)
    if command is not None:
        doc["commands"].append(command)
    p = tmp_path / "dict.yaml"
    p.write_text(yaml.safe_dump(doc))
    return p


BLOB = {"name": "BLOB", "sid": 99, "interval_ms": 1000, "description": "test",
        "parameters": [{"name": "blob_n", "type": "u8"},
                       {"name": "blob_data", "type": "bytes", "size": 4},
                       {"name": "blob_f", "type": "f32"}]}


def test_bytes_housekeeping_layout_is_byte_exact(tmp_path):
    """SID, u8, 4 bytes (zero-padded), f32, big-endian; the decoded raw and engineering value
    is the hex string; the whole TM packet decodes through the dictionary."""
    d = load(_dict_with(tmp_path, packet=BLOB))
    pk = d.packets["BLOB"]
    assert pk.layout.size == 1 + 4 + 4
    src = pk.encode({"blob_n": 7, "blob_data": b"\xde\xad", "blob_f": 1.5})
    assert src.hex(",") == "00,63,07,de,ad,00,00,3f,c0,00,00"
    raw = packets.encode_tm(apid=0x42, service=3, subtype=25, seq_count=1, obt_ns=d.epoch_ns,
                            source_data=src)
    pkt = packets.decode_tm(raw, d)
    assert pkt.packet == "BLOB"
    assert pkt.content["blob_data"] == ("dead0000", "dead0000")
    assert pkt.content["blob_n"] == (7, 7) and pkt.content["blob_f"][1] == 1.5


@pytest.mark.parametrize("value, expect", [
    (b"\x01\x02\x03\x04\x05\x06", "01020304"),          # truncated (telemetry saturates)
    ("a1b2", "a1b20000"),                                # hex string, padded
    ([1, 2, 255], "0102ff00"),                           # list of 0..255
    (float("nan"), "00000000"),                          # "unavailable" → zeros
    (0, "00000000"),
])
def test_bytes_telemetry_values_are_padded_truncated_or_zero(tmp_path, value, expect):
    d = load(_dict_with(tmp_path, packet=BLOB))
    pk = d.packets["BLOB"]
    dec = pk.decode(pk.encode({"blob_n": 0, "blob_data": value, "blob_f": 0.0}))
    assert dec["blob_data"][1] == expect


def test_bytes_command_argument_is_strict(tmp_path):
    """A telecommand argument of type bytes: exact layout, hex round trip; too long or the
    wrong type is refused with the argument named."""
    cmd = {"name": "UPLOAD_BLOB", "service": 220, "subtype": 1, "description": "test",
           "args": [{"name": "data", "type": "bytes", "size": 3}]}
    d = load(_dict_with(tmp_path, command=cmd))
    c = d.commands["UPLOAD_BLOB"]
    assert c.encode_args({"data": "0a0b"}) == b"\x0a\x0b\x00"
    tc = packets.decode_tc(packets.encode_tc(c, {"data": b"\x01\x02\x03"}, seq_count=4), d)
    assert tc.args == {"data": "010203"}
    with pytest.raises(ArgumentError, match="holds 3 bytes"):
        c.encode_args({"data": b"\x00" * 4})
    with pytest.raises(ArgumentError, match="'data' must be 3 bytes"):
        c.encode_args({"data": 1.0})


@pytest.mark.parametrize("param, reason", [
    ({"name": "x", "type": "bytes"}, "needs 'size"),
    ({"name": "x", "type": "bytes", "size": 0}, "needs 'size"),
    ({"name": "x", "type": "bytes", "size": 5000}, "needs 'size"),
    ({"name": "x", "type": "u8", "size": 4}, "applies to type bytes only"),
    ({"name": "x", "type": "bytes", "size": 4, "min": 0}, "does not apply to a bytes field"),
])
def test_bytes_field_validation(tmp_path, param, reason):
    pkt = dict(BLOB, parameters=[param])
    with pytest.raises(DictionaryError, match=reason):
        load(_dict_with(tmp_path, packet=pkt))


def test_packaged_lds_thumbnail_packet():
    """The LDS_THUMB packet carries the 32 × 32 thumbnail (1024 bytes) and the 32 × 32-bit
    hazard map (128 bytes) after its scalars."""
    d = load()
    pk = d.packets["LDS_THUMB"]
    assert [p.size for p in pk.parameters if p.type == "bytes"] == [1024, 128]
    assert pk.layout.size == 8 + 4 + 1 + 1 + 1024 + 128
    assert d.enumerations["packet_sid"]["LDS"] == d.packets["LDS"].sid == 7
    assert d.enumerations["packet_sid"]["LDS_THUMB"] == pk.sid == 8
