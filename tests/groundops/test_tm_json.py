"""TelemetryStore.update_packet_json (the ingest hot path) against update_packet + json encoders.

What a user relies on: the live stream and the archive carry, byte for byte, the JSON they
carried when the server encoded the message dicts with ``json`` (console parsers and archive
readers see no difference), and the store ends in the same state with the same alarms.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from groundops._bench_fuzz import NumpyDraw, TmTarget
from groundops._bench_ingest import soak_packets
from groundops._tm_json import TmMessage
from groundops.app import _STREAM_JSON
from groundops.archive import _dumps_json
from groundops.dictionary import load
from groundops.packets import decode_tm
from groundops.telemetry import TelemetryStore

D = load()
GROUND_NS = 1_797_120_000_123_456_789


def _reference_texts(packet: str, seq: int, obt_ns: int, values: dict) -> tuple[str, bytes]:
    stream = _STREAM_JSON.encode({"type": "tm", "packet": packet, "seq": seq, "obt_ns": obt_ns,
                                  "ground_ns": GROUND_NS, "params": values})
    archive = _dumps_json({"packet": packet, "seq": seq, "obt_ns": obt_ns,
                           "ground_ns": GROUND_NS,
                           "values": {k: v["value"] for k, v in values.items()}})
    return stream, archive


def _state(store: TelemetryStore) -> tuple:
    return (tuple((n, repr(v.raw), repr(v.value), v.obt_ns, v.ground_ns, v.limit)
                  for n, v in store.values.items()),
            tuple(repr(a.as_dict()) for a in store.alarms.values()), store.mode)


def _packets() -> list:
    """The soak's housekeeping plus seeded random well-formed ones (NaN, limits, every SID)."""
    out = [decode_tm(r, D) for r in soak_packets(1500) if r[7] == 3]
    t = TmTarget(D)
    draw = NumpyDraw(np.random.default_rng(11))
    while len(out) < 3500:
        raw = bytes(t.valid_packet(draw))
        if raw[7] == 3:
            out.append(decode_tm(raw, D))
    return out


def test_texts_values_alarms_and_state_equal_the_encoders_and_update_packet():
    ref, fast = TelemetryStore(D), TelemetryStore(D)
    kinds = set()
    for p in _packets():
        v1, a1 = ref.update_packet(p.packet, p.content, p.obt_ns, GROUND_NS)
        v2, a2, texts = fast.update_packet_json(p.packet, p.content, p.obt_ns, GROUND_NS,
                                                p.seq_count)
        assert repr(v1) == repr(v2)
        assert [repr(a.as_dict()) for a in a1] == [repr(a.as_dict()) for a in a2]
        assert texts is not None
        assert texts == _reference_texts(p.packet, p.seq_count, p.obt_ns, v2)
        kinds |= {type(x["value"]).__name__ for x in v2.values()}
        kinds |= {str(x["limit"]) for x in v2.values()}
    assert _state(ref) == _state(fast)
    # The cases covered what the encoders format differently: null, bool, int, float, str.
    assert {"NoneType", "bool", "int", "float", "str", "None", "ok"} <= kinds
    assert ref.alarms, "no limit was violated: the alarm path went untested"


@pytest.mark.parametrize("value, exact", [
    (math.inf, True), (-math.inf, True), (math.nan, True), (-0.0, True), (5e-324, True),
    (1e308, True), (2**40, True), ("ÄÖ-label", False), (np.float64(0.25), False),
    ("quote\"back\\slash\x01", True)])
def test_odd_values_are_exact_or_left_to_the_encoders(value, exact):
    """Non-finite floats become null (as before); what the fast texts cannot reproduce exactly
    (non-ASCII text, numpy scalars) gives None and the caller encodes the dicts instead."""
    store = TelemetryStore(D)
    pk = D.packets["GNC"]
    params = {p.name: (0, 0.0) for p in pk.parameters}
    name = next(p.name for p in pk.parameters if p.limits is None and not p.mode_limits)
    params[name] = (value, value)
    ref = TelemetryStore(D)
    v1, _ = ref.update_packet("GNC", params, 5, GROUND_NS)
    v2, _, texts = store.update_packet_json("GNC", params, 5, GROUND_NS, 17)
    assert repr(v1) == repr(v2)
    if exact:
        assert texts == _reference_texts("GNC", 17, 5, v2)
    else:
        assert texts is None


def test_a_tm_message_is_a_plain_dict_to_listeners():
    msg = TmMessage(type="tm", packet="GNC", seq=1, obt_ns=2, ground_ns=3, params={})
    msg.stream_text = "{}"
    assert isinstance(msg, dict) and dict(msg) == {"type": "tm", "packet": "GNC", "seq": 1,
                                                   "obt_ns": 2, "ground_ns": 3, "params": {}}
    assert {"type": "x", **msg}["packet"] == "GNC"
    assert _STREAM_JSON.encode(msg) == ('{"type":"tm","packet":"GNC","seq":1,"obt_ns":2,'
                                        '"ground_ns":3,"params":{}}')
