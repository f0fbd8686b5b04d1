"""Fuzzing ground TM ingest (issue 9, "Bad input"): whatever arrives on
``groundops/<vehicle>/tm``, :meth:`GroundSegment.ingest` never raises and ``decode_tm`` raises
only ``PacketError``; a packet an independent oracle finds malformed (length, header, CRC, PUS
version, APID, time stamp, service, content) is counted bad, logged as TM_BAD_PACKET and changes
no parameter, alarm or command; a well-formed one is counted and decoded. The properties live in
:class:`groundops._bench_fuzz.TmTarget` (shared with ``groundops bench fuzz``).

Budget: ``GROUNDOPS_FUZZ_EXAMPLES`` (default 200) examples per property.
"""

from __future__ import annotations


import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from groundops._bench_fuzz import (
    PRIMARY_FIELDS,
    NumpyDraw,
    TmTarget,
    fix_packet,
    hypothesis_draw,
    set_field,
)
from groundops.dictionary import load
from groundops.packets import encode_tm
from tests.reliability._fuzz import EXAMPLES as BASE_EXAMPLES
from tests.reliability._fuzz import fuzz_settings

EXAMPLES = BASE_EXAMPLES
FUZZ = fuzz_settings(EXAMPLES)
D = load()


@pytest.fixture(scope="module")
def target() -> TmTarget:
    return TmTarget(D)


@FUZZ
@given(raw=st.binary(max_size=300))
def test_any_bytes_are_counted_bad_and_change_no_parameter(target, raw):
    assert target.check(raw).startswith("bad:")   # raises PropertyViolation on a broken promise


@FUZZ
@given(data=st.data())
def test_mutated_packets_are_refused_when_malformed_and_decoded_when_well_formed(target, data):
    target.check(target.case(hypothesis_draw(data)))


def test_the_fuzzer_reaches_every_ingest_outcome():
    """A seeded batch produces good packets and every kind of bad one, with zero violations."""
    t = TmTarget(D)
    draw = NumpyDraw(np.random.default_rng(20261213))
    for _ in range(600):
        t.check(t.case(draw))
    assert t.outcomes["good"] >= 120
    assert {"bad:crc", "bad:length", "bad:header", "bad:content", "bad:service",
            "bad:apid"} <= set(t.outcomes)


def _hk(values: dict | None = None) -> bytes:
    pk = D.packets["GNC"]
    vals = {p.name: 0.0 for p in pk.parameters}
    vals.update({"gnc_mode": "NORMAL"}, **(values or {}))
    apid = next(iter(D.apids.values()))
    return encode_tm(apid=apid, service=3, subtype=25, seq_count=100, obt_ns=D.epoch_ns + 10**9,
                     source_data=pk.encode(vals))


def test_a_well_formed_housekeeping_packet_updates_its_parameters(target):
    assert target.check(_hk({"rate_x_dps": 0.25})) == "good"
    assert target.ground.store.parameter("rate_x_dps", 0)["value"] == pytest.approx(0.25)


def test_a_packet_from_an_unknown_apid_changes_no_parameter(target):
    """Regression: decode_tm did not check the APID, so housekeeping from another source (same
    layout, APID 0x7FE) overwrote this vehicle's parameters."""
    target.check(_hk({"rate_x_dps": 0.25}))
    foreign = fix_packet(set_field(_hk({"rate_x_dps": 2.5}), PRIMARY_FIELDS["apid"], 0x7FE))
    assert target.check(foreign) == "bad:apid"
    assert target.ground.store.parameter("rate_x_dps", 0)["value"] == pytest.approx(0.25)


def test_a_packet_with_another_ccsds_version_is_refused(target):
    """Regression: the version bits (must be 000) were not checked."""
    raw = fix_packet(set_field(_hk({"rate_x_dps": 2.5}), PRIMARY_FIELDS["version"], 5))
    assert target.check(raw) == "bad:header"
