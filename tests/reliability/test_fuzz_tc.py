"""Fuzzing the onboard TC service (issue 9, "Bad input"): whatever arrives on
``groundops/<vehicle>/tc``, :meth:`Simulation.submit_tc` (what the zenoh node calls per sample)
never raises; a valid new telecommand is accepted and later executed; anything else is refused
with one TM[1,2] carrying the failure code an independent oracle expects, and changes nothing
onboard but the rejection counter. The properties live in :class:`groundops._bench_fuzz.TcTarget`
(shared with ``groundops bench fuzz``); hypothesis drives them here with a fixed budget and seed.

Budget: ``GROUNDOPS_FUZZ_EXAMPLES`` (default 200) examples per property.
"""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from groundops._bench_fuzz import (
    TC_DATA_OFFSET,
    NumpyDraw,
    TcTarget,
    fix_packet,
    hypothesis_draw,
    tc_case,
)
from groundops.dictionary import load
from groundops.packets import encode_tc
from tests.reliability._fuzz import EXAMPLES as BASE_EXAMPLES
from tests.reliability._fuzz import fuzz_settings

EXAMPLES = BASE_EXAMPLES
FUZZ = fuzz_settings(EXAMPLES)
D = load()


@pytest.fixture(scope="module")
def target() -> TcTarget:
    """The vehicle the fuzz cases go to (its mode wanders as accepted commands execute)."""
    return TcTarget(D)


@pytest.fixture(scope="module")
def quiet() -> TcTarget:
    """A vehicle in Normal mode for the hand-written cases (no fuzzing)."""
    return TcTarget(D)


@FUZZ
@given(raw=st.binary(max_size=300))
def test_any_bytes_are_refused_with_a_failure_code_and_change_nothing(target, raw):
    outcome = target.check(raw)   # raises PropertyViolation on any broken promise
    assert outcome.startswith("rejected:") or outcome == "accepted"


@FUZZ
@given(data=st.data())
def test_mutated_telecommands_are_accepted_only_when_valid_and_executed_only_then(target, data):
    draw = hypothesis_draw(data)
    # History is per example (hypothesis replays an example and must draw the same choices).
    cases = [tc_case(draw, D) for _ in range(draw.integer(1, 4))]
    if draw.integer(0, 3) == 0:
        cases.append(cases[0])      # a replay: a duplicate when the first was accepted
    for raw in cases:
        target.check(raw)
    # One flight-software cycle: exactly the accepted ones start and complete.
    target.execute()


def test_the_fuzzer_reaches_every_acceptance_check():
    """A seeded batch exercises every check (not just CRC failures) with zero violations."""
    t = TcTarget(D)
    draw = NumpyDraw(np.random.default_rng(20261213))
    for i in range(900):
        t.check(tc_case(draw, D, t.history))
        if i % 40 == 39:
            t.execute()
    reached = {o.split(":")[1] for o in t.outcomes if o.startswith("rejected:")}
    assert {"MALFORMED", "BAD_LENGTH", "BAD_CRC", "BAD_APID", "UNKNOWN_SERVICE",
            "ARG_OUT_OF_RANGE", "ARG_BAD_ENUM", "DUPLICATE", "NOT_ALLOWED_IN_MODE"} <= reached
    assert t.outcomes["accepted"] >= 100


def _app_data(cmd, raw_values: dict) -> bytes:
    return b"".join(struct.pack(">" + f.fmt, raw_values[f.name]) for f in cmd.args)


def _with_app_data(valid: bytes, data: bytes) -> bytes:
    return fix_packet(valid[:TC_DATA_OFFSET] + data + b"\0\0")


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
def test_a_non_finite_argument_is_refused_at_acceptance(quiet, bad):
    """Regression: NaN passes both limit comparisons, so DV_START with a NaN ignition time was
    accepted and failed inside the flight software. It must be refused as out of range."""
    cmd = D.commands["DV_START"]
    valid = encode_tc(cmd, {"start_obt_s": 1.9e9}, seq_count=4000)
    raw = _with_app_data(valid, struct.pack(">d", bad))
    assert quiet.check(raw) == "rejected:ARG_OUT_OF_RANGE"


def test_a_float_argument_at_its_limit_is_accepted_as_the_limit(quiet):
    """Regression: the ground accepts dv_mps = 0.01 m/s (the minimum) and sends the nearest
    f32, 0.0099999998; the vehicle refused it as below the minimum."""
    cmd = D.commands["DV_CONFIGURE"]
    args = {"engine": "MAIN", "dv_mps": 0.01, "dir_x": 1.0, "dir_y": -1.0, "dir_z": 0.0,
            "end_mode": "DV", "max_duration_s": 3000.0, "settle_s": 0.0,
            "attitude_ref": "INERTIAL"}
    raw = encode_tc(cmd, args, seq_count=4001)
    assert quiet.check(raw) == "accepted"
    from groundops.packets import decode_tc

    assert decode_tc(raw, D).args["dv_mps"] == 0.01   # the operator's number, not the f32


def test_a_packet_without_a_readable_header_gets_an_event_but_no_report(quiet):
    quiet.out.clear()
    before = quiet.sim.counters.tc_rejected
    assert quiet.check(b"\x18\x42\xc0") == "rejected:MALFORMED"
    assert quiet.sim.counters.tc_rejected == before + 1


def test_a_replayed_telecommand_is_refused_as_duplicate_and_not_run_twice(quiet):
    quiet.execute()                 # what earlier tests left pending
    raw = encode_tc(D.commands["PING"], {}, seq_count=4002)
    assert quiet.check(raw) == "accepted"
    assert quiet.check(raw) == "rejected:DUPLICATE"
    assert quiet.execute() == 1     # once
    assert quiet.check(raw) == "rejected:DUPLICATE"
    assert quiet.execute() == 0     # and never again (execute() fails on any TM[1,3] for it)
