"""The TM hot path (groundops._tm_fastpath) against the spacepackets-based reference decoder.

What a user relies on: the ground accepts and refuses exactly the packets it did before the fast
path existed, with the same reasons and messages, and decodes the same values. The reference is
``packets._decode_tm_reference`` (the former ``decode_tm``); equality is checked on ``repr`` so
that NaN values compare equal and an int never passes for a float.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from groundops import packets
from groundops._bench_fuzz import TmTarget, NumpyDraw, hypothesis_draw
from groundops._bench_ingest import soak_packets
from groundops._tm_fastpath import TmFastDecoder, _eng_converter, fast_decoder
from groundops.dictionary import Field, load
from groundops.errors import PacketError
from tests.reliability._fuzz import fuzz_settings

D = load()
FAST = TmFastDecoder(D)


def _outcome(fn, raw: bytes) -> str:
    """repr of the decoded packet, or the refusal's reason and message."""
    try:
        return repr(fn(bytes(raw), D))
    except PacketError as exc:
        return f"PacketError({exc.reason!r}, {str(exc)!r})"


@pytest.fixture(scope="module")
def stream() -> list[bytes]:
    return soak_packets(2000)


@pytest.fixture(scope="module")
def target() -> TmTarget:
    return TmTarget(D)


def test_every_soak_packet_takes_the_fast_path_and_decodes_as_the_reference(stream):
    for raw in stream:
        fast = FAST.decode(raw, packets.TmPacket)
        assert fast is not None, raw.hex()
        assert repr(fast) == repr(packets._decode_tm_reference(raw, D))


def test_decode_tm_matches_the_reference_on_seeded_fuzz_cases(target):
    """Random bytes, bit flips, truncations, bad CRCs, header and content mutations: the same
    accepted packets and the same error reason and message for every refused one; the fast path
    accepts only what the reference accepts and takes most well-formed packets."""
    draw = NumpyDraw(np.random.default_rng(20261213))
    fast_taken = refused = 0
    for _ in range(4000):
        raw = bytes(target.case(draw))
        assert _outcome(packets.decode_tm, raw) == _outcome(packets._decode_tm_reference, raw)
        fast = FAST.decode(raw, packets.TmPacket)
        if fast is not None:
            fast_taken += 1
            assert repr(fast) == _outcome(packets._decode_tm_reference, raw)
        elif _outcome(packets._decode_tm_reference, raw).startswith("PacketError"):
            refused += 1
    assert fast_taken > 500 and refused > 1500


def test_well_formed_housekeeping_event_and_ping_packets_all_take_the_fast_path(target):
    draw = NumpyDraw(np.random.default_rng(7))
    for _ in range(1500):
        raw = bytes(target.valid_packet(draw))
        fast = FAST.decode(raw, packets.TmPacket)
        if raw[7] == 1:               # ST[01] verification: always the reference decoder
            assert fast is None
            continue
        assert fast is not None, raw.hex()
        assert repr(fast) == repr(packets._decode_tm_reference(raw, D))


@fuzz_settings()
@given(data=st.data())
def test_fast_path_never_accepts_what_the_reference_refuses(target, data):
    raw = bytes(target.case(hypothesis_draw(data)))
    fast = FAST.decode(raw, packets.TmPacket)
    assert fast is None or repr(fast) == _outcome(packets._decode_tm_reference, raw)


@fuzz_settings()
@given(raw=st.binary(max_size=120))
def test_arbitrary_bytes_never_raise_in_the_fast_path(raw):
    assert FAST.decode(raw, packets.TmPacket) is None or _outcome(
        packets._decode_tm_reference, raw).startswith("TmPacket")


@pytest.mark.parametrize("calibration", [(0.0, 0.01), (-0.0, 0.01), (1.5, -2.0, 0.25),
                                         (3.0,), (0.1, 0.2, 0.3, 0.4)])
def test_calibrated_conversion_is_bit_identical_to_field_to_eng(calibration):
    f = Field("x", "i16", calibration=calibration)
    conv = _eng_converter(f)
    for raw in (-32768, -1, 0, 1, 7, 255, 32767):
        a, b = conv(raw), f.to_eng(raw)
        assert type(a) is type(b) and (a == b or (math.isnan(a) and math.isnan(b)))
        assert math.copysign(1.0, a) == math.copysign(1.0, b)


def test_enum_bool_and_bytes_conversions_match_field_to_eng():
    cases = [(Field("e", "enum", enum={"A": 0, "B": 3}), (0, 3, 7)),
             (Field("b", "bool"), (0, 1, 2)),
             (Field("y", "bytes", size=2), ("00ff",))]
    for f, raws in cases:
        conv = _eng_converter(f)
        for raw in raws:
            assert repr(conv(raw)) == repr(f.to_eng(raw))


def test_the_hot_path_packet_object_equals_the_dataclass_one():
    args = (66, 5, 3, 25, 1_800_000_000_000_000_000, 9, b"\x08\x42", {"a": (1, 1.0)}, "GNC")
    fast, slow = packets._new_tm_packet(*args), packets.TmPacket(*args)
    assert fast == slow and repr(fast) == repr(slow) and hash(repr(fast)) == hash(repr(slow))
    with pytest.raises(AttributeError):   # still frozen
        fast.apid = 1  # type: ignore[misc]


def test_the_decoder_is_built_once_per_dictionary():
    assert fast_decoder(D) is fast_decoder(D)
    assert fast_decoder(load()) is not fast_decoder(D)
