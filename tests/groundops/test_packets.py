"""Golden-byte tests of the CCSDS/PUS-C codecs, cross-checked by an independent CRC."""

from __future__ import annotations

import math
import struct

import pytest

from groundops import packets
from groundops.dictionary import load
from groundops.errors import PacketError


def crc16_ccitt_false(data: bytes) -> int:
    """Reference CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF), written out bit by bit."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


@pytest.fixture(scope="module")
def d():
    return load()


def test_set_mode_tc_golden_bytes(d):
    raw = packets.encode_tc(d.commands["SET_MODE"], {"mode": "SAFE"}, seq_count=7)
    assert raw.hex(",") == "18,42,c0,07,00,07,2f,c8,01,00,00,01,d5,ad"
    # Primary header: version 0, type TC (1), sec header (1), APID 0x042; unsegmented, seq 7;
    # data length = packet length - 7.
    assert raw[0] >> 5 == 0 and (raw[0] >> 4) & 1 == 1 and (raw[0] >> 3) & 1 == 1
    assert ((raw[0] & 0x07) << 8 | raw[1]) == 0x42
    assert raw[2] >> 6 == 0b11 and ((raw[2] & 0x3F) << 8 | raw[3]) == 7
    assert int.from_bytes(raw[4:6], "big") == len(raw) - 7
    # PUS-C secondary header: version 2, ack flags 0xF; service 200, subtype 1, source id 0.
    assert raw[6] == 0x2F and raw[7] == 200 and raw[8] == 1 and raw[9:11] == b"\x00\x00"
    assert raw[11] == d.modes["SAFE"]
    assert int.from_bytes(raw[-2:], "big") == crc16_ccitt_false(raw[:-2])


def test_tc_round_trip_every_command(d):
    samples = {"PING": {}, "SET_MODE": {"mode": "NORMAL"},
               "SET_FDIR": {"check": "RATE_SAFE", "enabled": False},
               "SET_HK_INTERVAL": {"sid": "ORBIT", "interval_ms": 250},
               "ENABLE_HK": {"sid": "GNC"}, "DISABLE_HK": {"sid": "SYSTEM"},
               "DV_CONFIGURE": {"engine": "MAIN", "dv_mps": 20.5, "dir_x": -0.5, "dir_y": 0.25,
                                "dir_z": 0.75, "end_mode": "DV", "max_duration_s": 40.0,
                                "settle_s": 30.0, "attitude_ref": "INERTIAL"},
               "DV_START": {"start_obt_s": 1797120600.25},
               "DV_ABORT": {}, "DV_PROFILE_CLEAR": {},
               "DV_PROFILE_POINT": {"index": 3, "t_s": 12.5, "q_w": 0.5, "q_x": -0.5,
                                    "q_y": 0.5, "q_z": -0.5},
               "THR_DECLARE_FAILED": {"index": 5, "failed": True},
               "THR_SELECT_BLOCK": {"block": 2}, "THR_CHECKOUT": {},
               "NAV_UPLOAD_STATE": {"r_x_m": 1837400.0, "r_y_m": -1.5, "r_z_m": 0.125,
                                    "v_x_mps": 0.0, "v_y_mps": 1633.5, "v_z_mps": -0.25},
               "NAV_LOAD_OD": {"r_x_m": 1.75e6, "r_y_m": 0.0, "r_z_m": 0.5, "v_x_mps": 0.0,
                               "v_y_mps": 1694.125, "v_z_mps": 0.0, "epoch_obt_s": 1797120000.5},
               "SSU_ENABLE": {"enabled": False},
               "BRAKING_ROW": {"index": 7, "t_s": 120.5, "pitch_deg": 12.25, "thrust_n": 636.0},
               "BRAKING_COMMIT": {"n_rows": 32, "crc32": 0xB11E94CD, "pdi_obt_s": 1797123600.0},
               "ORIENT_BURN_START": {}, "DESCENT_ARM": {}, "DESCENT_ENTER": {},
               "LANDING_TARGET": {"lat_deg": 12.5, "lon_deg": -33.25, "elevation_m": -1500.0},
               "TERRAIN_LOAD": {"model_id": 1, "crc32": 0x12345678},
               "LLRF_POWER": {"index": 2, "on": True}, "LLRF_CHECKOUT": {"index": 1},
               "LLRF_SELECT": {"index": 2}}
    assert set(samples) == set(d.commands)
    for seq, (name, args) in enumerate(samples.items()):
        raw = packets.encode_tc(d.commands[name], args, seq_count=seq)
        rx = packets.decode_tc(raw, d)
        assert (rx.command.name, rx.args, rx.seq_count) == (name, args, seq)


def test_dv_start_golden_bytes(d):
    raw = packets.encode_tc(d.commands["DV_START"], {"start_obt_s": 1797120600.25}, seq_count=1)
    # TC[202,2], app data = IEEE-754 big-endian f64 of the ignition time.
    assert raw.hex(",") == "18,42,c0,01,00,0e,2f,ca,02,00,00,41,da,c7,78,96,10,00,00,36,4c"
    assert raw[11:19] == struct.pack(">d", 1797120600.25)
    assert int.from_bytes(raw[-2:], "big") == crc16_ccitt_false(raw[:-2])


@pytest.mark.parametrize("mutate, code", [
    (lambda b: b[:-1] + bytes([b[-1] ^ 1]), "BAD_CRC"),
    (lambda b: b[:-1], "BAD_LENGTH"),
    (lambda b: b[:3], "MALFORMED"),
    (lambda b: bytes([b[0] & 0xEF]) + b[1:], "MALFORMED"),   # TM type bit
])
def test_tc_rejections(d, mutate, code):
    raw = packets.encode_tc(d.commands["PING"], {}, seq_count=1)
    with pytest.raises(packets.TcRejected) as err:
        packets.decode_tc(mutate(raw), d)
    assert err.value.code_name == code


def test_tc_unknown_apid_and_service(d):
    from spacepackets.ecss import PusTc

    bad_apid = PusTc(service=17, message_subtype=1, apid=0x43, seq_count=1).pack()
    with pytest.raises(packets.TcRejected) as err:
        packets.decode_tc(bad_apid, d)
    assert err.value.code_name == "BAD_APID"
    unknown = PusTc(service=17, message_subtype=9, apid=0x42, seq_count=1).pack()
    with pytest.raises(packets.TcRejected) as err:
        packets.decode_tc(unknown, d)
    assert err.value.code_name == "UNKNOWN_SERVICE"
    out_of_range = PusTc(service=3, message_subtype=31, apid=0x42, seq_count=2,
                         app_data=bytes([1]) + (50).to_bytes(4, "big")).pack()
    with pytest.raises(packets.TcRejected) as err:
        packets.decode_tc(out_of_range, d)
    assert err.value.code_name == "ARG_OUT_OF_RANGE"
    bad_enum = PusTc(service=200, message_subtype=1, apid=0x42, seq_count=3,
                     app_data=bytes([9])).pack()
    with pytest.raises(packets.TcRejected) as err:
        packets.decode_tc(bad_enum, d)
    assert err.value.code_name == "ARG_BAD_ENUM"


def test_cds_short_time_golden():
    # 2026-12-13T00:00:00.123Z: 20800 Unix days = 25183 (0x625F) CCSDS days; 123 ms of day.
    t_ns = 1_797_120_000_123_456_789
    stamp = packets.cds_from_ns(t_ns)
    assert stamp.hex(",") == "40,62,5f,00,00,00,7b"
    assert packets.ns_from_cds(stamp) == t_ns // 1_000_000 * 1_000_000


def test_verification_report_golden_and_decode(d):
    tc = packets.decode_tc(packets.encode_tc(d.commands["SET_MODE"], {"mode": "SAFE"},
                                             seq_count=7), d)
    raw = packets.encode_verification(apid=0x42, subtype=packets.ST1_ACCEPT_FAIL, tc=tc,
                                      seq_count=3, obt_ns=d.epoch_ns + 1_500_000_000,
                                      code=0x0204)
    assert raw.hex(",") == ("08,42,c0,03,00,15,20,01,02,00,00,00,00,40,62,5f,00,00,05,dc,"
                            "18,42,c0,07,02,04,c3,0e")
    assert int.from_bytes(raw[-2:], "big") == crc16_ccitt_false(raw[:-2])
    rep = packets.decode_tm(raw, d).content
    assert (rep.tc_apid, rep.tc_seq_count, rep.stage, rep.success, rep.code) == \
        (0x42, 7, "accepted", False, 0x0204)


def test_housekeeping_calibration_saturation_and_nan(d):
    gnc = d.packets["GNC"]
    values = {p.name: 0 for p in gnc.parameters}
    values.update(gnc_mode="SAFE", sun_valid=True, sun_angle_deg=float("nan"),
                  rate_x_dps=1.234, rate_y_dps=-1000.0, q_BI_w=1.0)
    raw = packets.encode_tm(apid=0x42, service=3, subtype=25, seq_count=5, obt_ns=d.epoch_ns,
                            source_data=gnc.encode(values))
    pkt = packets.decode_tm(raw, d)
    assert pkt.packet == "GNC" and pkt.seq_count == 5 and pkt.obt_ns == d.epoch_ns
    assert pkt.content["rate_x_dps"] == (123, pytest.approx(1.23, abs=1e-12))
    assert pkt.content["rate_y_dps"][0] == -32768          # saturated, not dropped
    assert math.isnan(pkt.content["sun_angle_deg"][1])
    assert pkt.content["gnc_mode"][1] == "SAFE"


def test_tm_bad_crc_and_length(d):
    raw = packets.encode_tm(apid=0x42, service=17, subtype=2, seq_count=1, obt_ns=d.epoch_ns,
                            source_data=b"")
    with pytest.raises(PacketError) as err:
        packets.decode_tm(raw[:-1] + bytes([raw[-1] ^ 0xFF]), d)
    assert err.value.reason == "crc"
    with pytest.raises(PacketError):
        packets.decode_tm(raw[:-3], d)
    with pytest.raises(PacketError):
        packets.decode_tm(b"\x00" * 40, d)


def test_fast_cds_decode_matches_spacepackets():
    import random

    rng = random.Random(3)
    for _ in range(500):
        t_ns = rng.randrange(0, 4_000_000_000) * 1_000_000_000 + rng.randrange(0, 10**9)
        stamp = packets.cds_from_ns(t_ns)
        assert packets._fast_ns_from_cds(stamp) == packets.ns_from_cds(stamp)
    with pytest.raises(ValueError):
        packets._fast_ns_from_cds(b"\x41" + bytes(6))


def test_failure_notice_carries_the_reason_in_words(d):
    tc = packets.decode_tc(packets.encode_tc(d.commands["PING"], {}, seq_count=4), d)
    raw = packets.encode_verification(apid=0x42, subtype=packets.ST1_COMPLETE_FAIL, tc=tc,
                                      seq_count=1, obt_ns=d.epoch_ns, code=0x0501,
                                      text="choose a start at least 182 s ahead")
    rep = packets.decode_tm(raw, d).content
    assert (rep.stage, rep.success, rep.code) == ("completed", False, 0x0501)
    assert rep.text == "choose a start at least 182 s ahead"
    long = packets.encode_verification(apid=0x42, subtype=packets.ST1_COMPLETE_FAIL, tc=tc,
                                       seq_count=2, obt_ns=d.epoch_ns, code=1, text="é" * 500)
    assert len(packets.decode_tm(long, d).content.text.encode()) <= packets.MAX_FAILURE_TEXT


def test_tm_encoding_is_spacepackets_bytes():
    """encode_tm packs the header itself (the housekeeping hot path): its bytes are exactly
    spacepackets' PusTm(...).pack() and cds_from_ns spacepackets' CDS-short stamp, over random
    headers, stamps and source lengths (0..300 bytes)."""
    import random

    from spacepackets.ccsds.time import CdsShortTimestamp
    from spacepackets.ecss import PusTm

    rng = random.Random(11)
    for _ in range(400):
        apid, service, subtype = rng.randrange(0x800), rng.randrange(256), rng.randrange(256)
        seq, counter = rng.randrange(-5, 40_000), rng.randrange(0, 80_000)
        obt_ns = rng.randrange(0, 4_000_000_000) * 1_000_000_000 + rng.randrange(0, 10**9)
        src = rng.randbytes(rng.choice((0, 1, 2, 37, 300)))
        ms, day_ms = divmod(obt_ns // 1_000_000, 86_400_000)
        stamp = CdsShortTimestamp(ms + 4383, day_ms).pack()
        assert packets.cds_from_ns(obt_ns) == stamp
        ref = PusTm(service=service, message_subtype=subtype, apid=apid, seq_count=seq & 0x3FFF,
                    timestamp=stamp, source_data=src, message_counter=counter & 0xFFFF).pack()
        raw = packets.encode_tm(apid=apid, service=service, subtype=subtype, seq_count=seq,
                                obt_ns=obt_ns, source_data=src, message_counter=counter)
        assert raw == bytes(ref)
        assert int.from_bytes(raw[-2:], "big") == crc16_ccitt_false(raw[:-2])


def test_housekeeping_converters_are_to_raw_tm(d):
    """The per-field converters the housekeeping layouts use give to_raw_tm's raw value for
    every parameter of the dictionary, including NaN, ±inf, out-of-range and boolean inputs."""
    samples = [0, 1, -1, 0.49, 0.5, 1.5, -2.5, 255.6, 70_000, -70_000, 1e30, float("nan"),
               float("inf"), float("-inf"), True, False]
    for p in d.parameters.values():
        conv = p.tm_converter()
        values = list(p.enum) if p.type == "enum" else [b"\x01\x02", "a1", [1, 2]] \
            if p.type == "bytes" else samples
        if p.type == "enum":
            values += [0, 1, True]
        for v in values:
            ref, got = p.to_raw_tm(v), conv(v)
            assert type(got) is type(ref) and (got == ref or (got != got and ref != ref)), (p.name, v)
