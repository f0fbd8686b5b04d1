"""Fuzzing the ground server (issue 9, "Bad input"): every route of the OpenAPI schema and
``WS /api/stream`` with random and near-valid JSON bodies, raw bytes, path parameters, query
strings and tokens. Never a 5xx; every 4xx is JSON with a message a person can read; a 4xx
changes no command, alarm, shelf, authority, procedure run or onboard state; the stream keeps
delivering whatever a client sends it. The properties live in
:class:`groundops._bench_fuzz.HttpTarget`: the app of ``create_app`` over a lockstep rehearsal
(real onboard TC service and sim control, no zenoh peer, no sockets).

Budget: ``GROUNDOPS_FUZZ_EXAMPLES`` (default 200) requests, plus 1/5 as many WebSocket sessions.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from groundops._bench_fuzz import HttpCase, HttpTarget, NumpyDraw, hypothesis_draw, simctl_body
from tests.reliability._fuzz import EXAMPLES as BASE_EXAMPLES
from tests.reliability._fuzz import fuzz_settings

EXAMPLES = BASE_EXAMPLES
FUZZ = fuzz_settings(EXAMPLES)


@pytest.fixture(scope="module")
def target(tmp_path_factory) -> HttpTarget:
    t = HttpTarget(tmp_path_factory.mktemp("http_fuzz"))
    yield t
    t.close()


@FUZZ
@given(data=st.data())
def test_any_request_gets_no_5xx_and_a_rejection_changes_nothing(target, data):
    target.check(target.case(hypothesis_draw(data)))   # raises PropertyViolation


@settings(FUZZ, max_examples=max(5, EXAMPLES // 5))
@given(data=st.data())
def test_the_stream_refuses_bad_tokens_and_survives_any_client_message(target, data):
    target.check(target.ws_case(hypothesis_draw(data)))


def test_the_fuzzer_reaches_every_kind_of_answer(target):
    draw = NumpyDraw(np.random.default_rng(20261213))
    seen = {target.check(target.case(draw)) for _ in range(300)}
    assert {"200", "201", "401", "403", "404", "405", "409", "422"} <= seen
    assert {"ws:open", "ws:401", "ws:1008"} & seen


def _post(target, path, body, user="op", raw=None, content_type=None):
    case = HttpCase("POST", path, user=user, body=raw if raw is not None else body,
                    body_kind="bytes" if raw is not None else "json", content_type=content_type)
    assert target.check(case).startswith("4")
    headers = {**({"Content-Type": "application/json"} if raw is None else {}),
               **target._headers(case)}
    return target.client.post(path, headers=headers,   # json.dumps: NaN allowed, as browsers
                              content=raw if raw is not None else json.dumps(body).encode())


@pytest.mark.parametrize("content_type", [None, "text/plain"])
def test_a_body_that_is_not_utf8_is_a_422_with_a_message(target, content_type):
    """Regression: FastAPI's own 422 echoed the body and failed to encode it (500)."""
    r = _post(target, "/api/commands", None, raw=b"\xcb\xdf3\xc1", content_type=content_type)
    assert r.status_code == 422 and r.json()["detail"][0]["msg"]


def test_a_rejected_body_holding_nan_is_a_422_with_a_message(target):
    """Regression: the 422 echoed the input, and strict JSON cannot carry NaN (500)."""
    r = _post(target, "/api/archive/replay/seek", {"file": "x", "t_ns": None,
                                                    "state": {"a": float("-inf")}}, user="view")
    assert r.status_code == 422 and all(e["msg"] for e in r.json()["detail"])


def test_a_huge_integer_argument_is_refused_and_no_command_is_recorded(target):
    """Regression: math.isfinite(10**400) overflowed in Field.to_raw (500)."""
    n = len(target.reh.ground.commander.records)
    r = _post(target, "/api/commands", {"name": "SET_HK_INTERVAL",
                                        "args": {"sid": "GNC", "interval_ms": 10**400}})
    assert r.status_code == 422
    assert r.json()["detail"]["argument"] == "interval_ms"
    assert len(target.reh.ground.commander.records) == n


@pytest.mark.parametrize("od", [{"t_ns": "x", "r_I_m": [1, 2, 3], "v_I_mps": [1, 2, 3]},
                                {"t_ns": 0, "r_I_m": 5, "v_I_mps": [1, 2, 3]},
                                {"t_ns": 0, "r_I_m": [[1], [2], [3]], "v_I_mps": [1, 2, 3]}])
def test_an_od_state_of_the_wrong_shape_is_a_422(target, od):
    """Regression: OdState.from_dict let TypeError/ValueError through (500)."""
    r = _post(target, "/api/planner/poi", {"od": od}, user="view")
    assert r.status_code == 422 and "OD state" in r.json()["detail"]


def test_a_procedure_name_is_never_a_file_the_server_imports(target, tmp_path, monkeypatch):
    """Regression: GET /api/procedures/x.py imported x.py from the server's working directory
    (running its code) for any logged-in viewer."""
    monkeypatch.chdir(tmp_path)
    marker = tmp_path / "EXECUTED"
    (tmp_path / "probe_module.py").write_text(
        f"import pathlib\npathlib.Path({str(marker)!r}).write_text('ran')\n")
    for method, path in (("GET", "/api/procedures/probe_module.py"),
                         ("POST", "/api/procedures/probe_module.py/run")):
        case = HttpCase(method, path, user="op", body={}, body_kind="json")
        assert target.check(case) == "404"
    assert not marker.exists()


@pytest.fixture(scope="module")
def node():
    from onboard_sim.node import SimNode

    return SimNode(speed=1.0)   # not joined to zenoh: control() is what the queryable calls


@settings(FUZZ, max_examples=max(10, EXAMPLES // 4))
@given(data=st.data())
def test_a_sim_control_request_never_raises_out_of_the_node(node, data):
    """The sim's queryable runs ``control`` on the vehicle's own loop: an exception there ends
    the sim process. Regression: ``{"op": "reset", "seed": Infinity}`` (and a 400-digit
    ``factor``) raised OverflowError."""
    body = simctl_body(hypothesis_draw(data), node.sim.spacecraft.known_faults)
    reply = node.control(body)
    assert isinstance(reply["ok"], bool) and isinstance(reply["message"], str)
    assert reply["ok"] or reply["message"]
    assert reply["state"]["mode"] in node.sim.dictionary.modes
