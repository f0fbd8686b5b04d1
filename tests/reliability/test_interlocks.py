"""Transmission interlocks from the dictionary, enforced on the ground (issue 9, "Command safety").

What an operator relies on: a command whose interlock does not hold in the latest telemetry never
leaves the ground (nothing sent, a 409 naming the interlock, the condition, the current value and
how to override); telemetry the ground cannot trust (never received, stale, NaN) counts as
violated; only a flight director may override, and the override is on the command record, in the
audit trail and in the event log; the library procedures fly their nominal flow with every
interlock enforced; a malformed interlock section fails the dictionary load with file, entry and
reason.

Cost: ≈ 15 s lockstep procedures + ≈ 15 s of live rehearsal (sim process + server).
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import pytest
import yaml

from groundops._interlocks import InterlockError, parse_interlocks
from groundops.commanding import Commander
from groundops.dictionary import DEFAULT_DICTIONARY, load
from groundops.errors import ArgumentError, DictionaryError
from groundops.telemetry import TelemetryStore
from tests.conftest import wait_for

pytestmark = pytest.mark.timeout(300)

T0_NS = 1_800_000_000_000_000_000
NOMINAL = {"gnc_mode": "NORMAL", "dvs_state": "CONFIGURED", "fuel_kg": 120.0,
           "rate_x_dps": 0.01, "rate_y_dps": -0.02, "rate_z_dps": 0.0,
           "predescent_steps": 0x1FF, "llrf1_healthy": True, "llrf2_healthy": False}


class _Clock:
    def __init__(self) -> None:
        self.t_ns = T0_NS

    def __call__(self) -> int:
        return self.t_ns

    def advance(self, seconds: float) -> None:
        self.t_ns += int(seconds * 1e9)


@pytest.fixture
def bench() -> tuple[Any, Commander, TelemetryStore, _Clock, list[bytes]]:
    """A commander with interlocks wired to a telemetry store, on a fake ground clock."""
    d = load()
    clock = _Clock()
    sent: list[bytes] = []
    cmd = Commander(d, sent.append, lambda rec: None, clock_ns=clock, seq_start=0x100)
    store = TelemetryStore(d)
    cmd.attach_telemetry(store)
    return d, cmd, store, clock, sent


def _tm(d: Any, store: TelemetryStore, clock: _Clock, **values: Any) -> None:
    """Ingest these engineering values now, grouped by their housekeeping packet."""
    by_packet: dict[str, dict[str, tuple[Any, Any]]] = {}
    for name, v in values.items():
        by_packet.setdefault(d.parameters[name].packet, {})[name] = (v, v)
    for packet, params in by_packet.items():
        store.update_packet(packet, params, clock.t_ns, clock.t_ns)


# -- the packaged dictionary ---------------------------------------------------------------------
def test_packaged_interlocks_guard_the_burn_and_descent_commands() -> None:
    d = load()
    by_cmd: dict[str, set[str]] = {}
    for il in d.interlocks:
        assert il.reason and len(il.reason) > 30, il.name           # a reason an operator reads
        for c in il.commands:
            by_cmd.setdefault(c, set()).add(il.name)
    assert by_cmd["DV_START"] == {"DV_SEQUENCE_CONFIGURED", "BURN_PROPELLANT", "BURN_RATES_LOW"}
    assert by_cmd["DESCENT_ARM"] == {"PREDESCENT_COMPLETE", "DESCENT_PROPELLANT"}
    assert by_cmd["DESCENT_ENTER"] == {"PREDESCENT_COMPLETE", "DESCENT_ARMED",
                                       "DESCENT_PROPELLANT"}
    assert by_cmd["LLRF_SELECT"] == {"LLRF1_HEALTHY", "LLRF2_HEALTHY"}
    # The propellant floors sit at the dictionary's own limits / the descent's needs.
    fuel = d.parameters["fuel_kg"].limits.ranges["critical"][0]
    burn = next(i for i in d.interlocks if i.name == "BURN_PROPELLANT")
    assert burn.require[0].text == f"fuel_kg >= {fuel:g} kg"
    assert "PING" not in by_cmd and "DV_ABORT" not in by_cmd   # safing commands never blocked


# -- evaluation ------------------------------------------------------------------------------------
def test_all_interlocks_hold_then_the_held_command_goes_out(bench) -> None:
    d, cmd, store, clock, sent = bench
    _tm(d, store, clock, **NOMINAL)
    rec = cmd.submit("DV_START", {"start_obt_s": 2e9}, user="fd1", mode="NORMAL")
    assert rec.state == "awaiting_release" and sent == []     # critical: checked at release
    clock.advance(1.0)
    rec = cmd.release(rec.id, user="fd2")
    assert rec.state == "sent" and len(sent) == 1
    assert {i["name"]: i["status"] for i in rec.interlocks} == {
        "DV_SEQUENCE_CONFIGURED": "ok", "BURN_PROPELLANT": "ok", "BURN_RATES_LOW": "ok"}
    assert rec.interlock_override is None


def test_violated_interlock_refuses_with_condition_value_and_override_hint(bench) -> None:
    d, cmd, store, clock, sent = bench
    _tm(d, store, clock, **{**NOMINAL, "fuel_kg": 12.5})
    rec = cmd.submit("DV_START", {"start_obt_s": 2e9}, user="fd1", mode="NORMAL")
    with pytest.raises(InterlockError) as err:
        cmd.release(rec.id, user="fd2")
    e = err.value
    assert e.interlocks == ["BURN_PROPELLANT"] and e.command_id == rec.id
    (v,) = e.violations
    assert (v.parameter, v.value, v.state, v.condition) == ("fuel_kg", 12.5, "violated",
                                                            "fuel_kg >= 20 kg")
    msg = str(e)
    for text in ("BURN_PROPELLANT", "fuel_kg >= 20 kg", "12.5 kg", "override_interlocks",
                 "flight director", "run dry"):
        assert text in msg, (text, msg)
    assert sent == [] and cmd.get(rec.id).state == "awaiting_release"   # still held
    # Back within the condition: the same held command releases.
    _tm(d, store, clock, **NOMINAL)
    assert cmd.release(rec.id, user="fd2").state == "sent" and len(sent) == 1


def test_stale_missing_and_nan_telemetry_count_as_violated(bench) -> None:
    d, cmd, store, clock, sent = bench
    # Never received: fail safe.
    with pytest.raises(InterlockError) as err:
        cmd.submit("LLRF_SELECT", {"index": 1}, user="op", mode="NORMAL")
    (v,) = err.value.violations
    assert v.state == "missing" and "has not been received yet" in str(err.value)
    assert "fail safe" in str(err.value) and not cmd.records and sent == []
    # Fresh and good: goes out.
    _tm(d, store, clock, **NOMINAL)
    assert cmd.submit("LLRF_SELECT", {"index": 1}, user="op", mode="NORMAL").state == "sent"
    # DESCENT packet at 10 Hz: stale after max(3 x 0.1 s, 2 s) = 2 s of silence.
    clock.advance(1.9)
    assert cmd.submit("LLRF_SELECT", {"index": 1}, user="op", mode="NORMAL").state == "sent"
    clock.advance(0.2)
    with pytest.raises(InterlockError) as err:
        cmd.submit("LLRF_SELECT", {"index": 1}, user="op", mode="NORMAL")
    (v,) = err.value.violations
    assert v.state == "stale" and v.max_age_s == 2.0 and math.isclose(v.age_s, 2.1, abs_tol=1e-6)
    assert "stale" in v.message and "2.1 s old" in v.message and "fail safe" in v.message
    assert len(sent) == 2
    # A NaN measurement is no measurement.
    _tm(d, store, clock, **{**NOMINAL, "fuel_kg": math.nan})
    rec = cmd.submit("DESCENT_ARM", {}, user="fd1", mode="NORMAL")
    with pytest.raises(InterlockError) as err:
        cmd.release(rec.id, user="fd2")
    assert [(v.interlock, v.state) for v in err.value.violations] == [
        ("DESCENT_PROPELLANT", "missing")]
    assert "not available (NaN)" in str(err.value)


def test_bit_mask_and_argument_conditions(bench) -> None:
    d, cmd, store, clock, sent = bench
    # Steps 0..8 but the burn attitude (bit 3) not reached: DESCENT_ARM stays held.
    _tm(d, store, clock, **{**NOMINAL, "fuel_kg": 240.0, "predescent_steps": 0x1F7})
    rec = cmd.submit("DESCENT_ARM", {}, user="fd1", mode="NORMAL")
    with pytest.raises(InterlockError) as err:
        cmd.release(rec.id, user="fd2")
    (v,) = err.value.violations
    assert v.condition == "predescent_steps & 0x1FF == 0x1FF" and v.value_text == "0x01F7"
    _tm(d, store, clock, predescent_steps=0x1FF)
    assert cmd.release(rec.id, user="fd2").state == "sent"
    # DESCENT_ENTER also needs the arm confirmed in telemetry (bit 9).
    rec = cmd.submit("DESCENT_ENTER", {}, user="fd1", mode="NORMAL")
    with pytest.raises(InterlockError, match="DESCENT_ARMED"):
        cmd.release(rec.id, user="fd2")
    _tm(d, store, clock, predescent_steps=0x3FF)
    assert cmd.release(rec.id, user="fd2").state == "sent"
    # `when: {index: N}`: each LLRF_SELECT is checked against its own unit's health.
    with pytest.raises(InterlockError) as err:
        cmd.submit("LLRF_SELECT", {"index": 2}, user="op", mode="NORMAL")
    assert err.value.interlocks == ["LLRF2_HEALTHY"]
    assert cmd.submit("LLRF_SELECT", {"index": 1}, user="op", mode="NORMAL").interlocks == [
        {"name": "LLRF1_HEALTHY", "status": "ok"}]
    # Commands without interlocks are unaffected, even with no telemetry at all.
    store2 = TelemetryStore(d)
    cmd.attach_telemetry(store2)
    assert cmd.submit("PING", {}, user="op", mode=None).state == "sent"


def test_override_by_name_is_recorded_and_only_covers_what_it_names(bench) -> None:
    d, cmd, store, clock, sent = bench
    _tm(d, store, clock, **{**NOMINAL, "fuel_kg": 5.0, "rate_z_dps": 2.5})
    rec = cmd.submit("DV_START", {"start_obt_s": 2e9}, user="fd1", mode="NORMAL")
    # Naming one of two violated interlocks is not enough.
    with pytest.raises(InterlockError) as err:
        cmd.release(rec.id, user="fd2", override_interlocks=["BURN_PROPELLANT"])
    assert err.value.interlocks == ["BURN_RATES_LOW"] and sent == []
    assert cmd.get(rec.id).interlock_override is None                   # nothing applied
    # A name that is not an interlock of the command is a bad request, not an override.
    with pytest.raises(ArgumentError) as aerr:
        cmd.release(rec.id, user="fd2", override_interlocks=["BURN_PROPELANT"])
    assert aerr.value.rule == "override" and "BURN_PROPELLANT" in aerr.value.message
    rec = cmd.release(rec.id, user="fd2", override_interlocks=["BURN_PROPELLANT",
                                                               "BURN_RATES_LOW"])
    assert rec.state == "sent" and len(sent) == 1
    assert rec.interlock_override == {"by": "fd2", "names": ["BURN_PROPELLANT",
                                                             "BURN_RATES_LOW"]}
    status = {i["name"]: i for i in rec.interlocks}
    assert status["DV_SEQUENCE_CONFIGURED"]["status"] == "ok"
    fuel = status["BURN_PROPELLANT"]
    assert fuel["status"] == "overridden" and fuel["by"] == "fd2"
    assert fuel["violations"][0]["value"] == 5.0 and fuel["violations"][0]["state"] == "violated"
    assert status["BURN_RATES_LOW"]["violations"][0]["parameter"] == "rate_z_dps"
    # override_interlocks=True on a normal command: everything that applies.
    rec2 = cmd.submit("LLRF_SELECT", {"index": 2}, user="fd1", mode="NORMAL",
                      override_interlocks=True)
    assert rec2.state == "sent" and rec2.interlock_override == {"by": "fd1", "names": "all"}
    assert rec2.interlocks[0]["status"] == "overridden"


def test_without_telemetry_attached_records_say_not_checked() -> None:
    d = load()
    sent: list[bytes] = []
    cmd = Commander(d, sent.append, lambda rec: None, seq_start=1)
    rec = cmd.submit("LLRF_SELECT", {"index": 2}, user="op", mode="NORMAL")
    assert rec.state == "sent" and rec.interlocks == [{"name": "LLRF2_HEALTHY",
                                                       "status": "not_checked"}]


# -- the dictionary loader -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def packaged() -> Any:
    return load()


def _with_interlock(tmp_path: Path, interlock: dict[str, Any]) -> Path:
    doc = yaml.safe_load(DEFAULT_DICTIONARY.read_text())
    doc["interlocks"].append(interlock)
    path = tmp_path / "dict.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def _il(**kw: Any) -> dict[str, Any]:
    base = {"name": "TEST_IL", "commands": ["DV_START"], "reason": "a test interlock",
            "require": [{"parameter": "fuel_kg", "min": 1.0}]}
    base.update(kw)
    return base


@pytest.mark.parametrize("interlock, where, reason", [
    (_il(require=[{"parameter": "fuel_kgs", "min": 20}]), "require[0].parameter",
     "unknown telemetry parameter 'fuel_kgs'; did you mean fuel_kg"),
    (_il(require=[{"mode": ["ORBITING"]}]), "require[0].mode", "unknown mode 'ORBITING'"),
    (_il(commands=["DV_BEGIN"]), "commands", "unknown command 'DV_BEGIN'"),
    (_il(require=[{"parameter": "dvs_state", "equals": "BURNING"}]), "require[0].equals",
     "'BURNING' is not a value of dvs_state"),
    (_il(require=[{"parameter": "dvs_state", "min": 2}]), "require[0].min",
     "needs a numeric parameter"),
    (_il(require=[{"parameter": "llrf1_healthy", "equals": 1}]), "require[0].equals",
     "compare with true or false"),
    (_il(require=[{"parameter": "fuel_kg", "mask": 3, "equals": 3}]), "require[0].mask",
     "unsigned integers"),
    (_il(require=[{"parameter": "predescent_steps", "mask": 0x0F, "equals": 0x10}]),
     "require[0].equals", "bits outside the mask"),
    (_il(require=[{"parameter": "fuel_kg", "min": 30, "max": 10}]), "require[0]",
     "can never hold"),
    (_il(require=[{"parameter": "fuel_kg"}]), "require[0]", "needs a comparator"),
    (_il(require=[{"parameter": "fuel_kg", "above": 3}]), "require[0]", "unknown key 'above'"),
    (_il(require=[]), "require", "non-empty list"),
    (_il(when={"engine": "MAIN"}), "when", "DV_START has no argument 'engine'"),
    (_il(commands=["DV_CONFIGURE"], when={"engine": "ION"}), "when.engine",
     "'engine' must be one of MAIN, RCT"),
    (_il(reason=""), "", "needs a 'reason:'"),
    (_il(name="lower_case"), "", "upper case"),
    (_il(name="BURN_PROPELLANT"), "", "duplicate interlock name"),
    (_il(max_age_s=-1), "max_age_s", "positive number"),
])
def test_malformed_interlocks_are_refused_with_entry_and_reason(packaged, interlock, where,
                                                                reason) -> None:
    # The loader's interlock validation on the packaged dictionary plus one bad entry (the
    # whole-file path is checked below; parsing the YAML each time would cost 1 s a case).
    d = packaged
    doc_entries = [{"name": i.name, "commands": list(i.commands), "reason": i.reason,
                    "require": [{"parameter": "fuel_kg", "min": 0.0}]} for i in d.interlocks]
    path = Path("dict.yaml")
    with pytest.raises(DictionaryError) as err:
        parse_interlocks([*doc_entries, interlock], commands=d.commands,
                         parameters=d.parameters, modes=d.modes,
                         fail=lambda entry, why: DictionaryError(path, entry, why))
    n = len(d.interlocks)
    assert err.value.entry.startswith(f"interlocks[{n}]"), err.value.entry
    assert err.value.entry.endswith(where), err.value.entry
    assert reason in err.value.reason, err.value.reason


@pytest.mark.parametrize("interlock, where, reason", [
    (_il(require=[{"parameter": "fuel_kgs", "min": 20}]), "require[0].parameter",
     "did you mean fuel_kg"),
    (_il(require=[{"mode": ["ORBITING"]}]), "require[0].mode", "unknown mode 'ORBITING'"),
])
def test_malformed_interlocks_fail_the_load_with_file_entry_and_reason(tmp_path, interlock,
                                                                       where, reason) -> None:
    path = _with_interlock(tmp_path, interlock)
    with pytest.raises(DictionaryError) as err:
        load(path)
    n = len(yaml.safe_load(DEFAULT_DICTIONARY.read_text())["interlocks"])
    assert err.value.entry == f"interlocks[{n}] (TEST_IL).{where}", err.value.entry
    assert reason in err.value.reason, err.value.reason
    assert str(path) in str(err.value)


def test_interlock_section_shape_errors(tmp_path) -> None:
    doc = yaml.safe_load(DEFAULT_DICTIONARY.read_text())
    for bad, reason in (("DV_START needs fuel", "must be a list"),
                        ([["not", "a", "mapping"]], "must be a mapping")):
        doc["interlocks"] = bad
        path = tmp_path / "d.yaml"
        path.write_text(yaml.safe_dump(doc))
        with pytest.raises(DictionaryError, match=reason):
            load(path)


# -- the library procedures fly their nominal flow with every interlock enforced -------------------
def _enforce(reh: Any) -> None:
    reh.ground.commander.attach_telemetry(reh.ground.store)


@pytest.mark.parametrize("name, kwargs, guarded", [
    ("delta_v_burn", {"seed": 1, "params": {"dv_mps": 1.0}}, {"DV_START"}),
    ("pre_descent", {"params": {"seed": 0}}, {"LLRF_SELECT", "DESCENT_ARM", "DESCENT_ENTER"}),
])
def test_library_procedures_pass_their_interlocks(procedure, name, kwargs, guarded) -> None:
    run = procedure(name, setup=_enforce, **kwargs)
    assert run.state == "completed", run.error
    recs = list(run.rehearsal.ground.commander.records.values())
    checked = {r.name for r in recs if r.interlocks}
    assert checked == guarded
    for r in recs:
        assert all(i["status"] == "ok" for i in r.interlocks), (r.name, r.interlocks)
        assert r.interlock_override is None


def test_a_procedure_cannot_fly_through_a_violated_interlock(procedure) -> None:
    def low_propellant(reh: Any) -> None:
        _enforce(reh)
        reh.sim.spacecraft.fsw.fuel_kg = 15.0     # the onboard book-keeping the TM reports
        reh.advance(2.0)                          # a SYSTEM packet carries it to the ground
        assert reh.ground.store.values["fuel_kg"].value == 15.0
    run = procedure("delta_v_burn", seed=1, params={"dv_mps": 1.0}, setup=low_propellant)
    assert run.state != "completed"
    assert "BURN_PROPELLANT" in str(run.error) and "fuel_kg is 15 kg" in str(run.error)
    reh = run.rehearsal
    start = next(r for r in reh.ground.commander.records.values() if r.name == "DV_START")
    assert start.state == "awaiting_release" and start.seq_count is None    # never sent
    assert reh.ground.store.values["dv_accum_mps"].value == 0.0             # no burn


# -- over HTTP, against the live sim ---------------------------------------------------------------
def _post(reh: Any, user: str, path: str, body: dict[str, Any] | None = None):
    with reh.client(user) as c:
        return c.post(path, json=body) if body is not None else c.post(path)


def test_http_409_then_flight_director_override_is_audited(rehearsal) -> None:
    # Lunar orbit: no pre-descent step done, so DESCENT_ARM's PREDESCENT_COMPLETE is violated.
    values = rehearsal.ground().store.values
    wait_for(lambda: values["predescent_steps"].ground_ns and values["fuel_kg"].ground_ns, 10,
             "DESCENT and SYSTEM telemetry")
    r = _post(rehearsal, "fd1", "/api/commands", {"name": "DESCENT_ARM", "args": {}})
    assert r.status_code == 201 and r.json()["state"] == "awaiting_release"
    cid = r.json()["id"]
    r = _post(rehearsal, "fd2", f"/api/commands/{cid}/release")
    assert r.status_code == 409
    det = r.json()["detail"]
    assert det["rule"] == "interlock" and det["interlocks"] == ["PREDESCENT_COMPLETE"], det
    (v,) = det["violations"]
    assert v["parameter"] == "predescent_steps" and v["value"] == 0 and v["state"] == "violated"
    assert v["condition"] == "predescent_steps & 0x1FF == 0x1FF"
    assert "override_interlocks" in det["message"] and "override_interlocks" in det["override"]
    with rehearsal.client("view") as c:
        assert c.get(f"/api/commands/{cid}").json()["state"] == "awaiting_release"
    # The catalogue shows each command's interlocks.
    with rehearsal.client("view") as c:
        cat = {x["name"]: x for x in c.get("/api/commands").json()}
    assert [i["name"] for i in cat["DESCENT_ARM"]["interlocks"]] == ["PREDESCENT_COMPLETE",
                                                                     "DESCENT_PROPELLANT"]
    assert cat["PING"]["interlocks"] == []
    # A flight director overrides it at release: it goes out and the vehicle itself refuses
    # (the onboard arm check is the last line of defence).
    r = _post(rehearsal, "fd2", f"/api/commands/{cid}/release",
              {"override_interlocks": ["PREDESCENT_COMPLETE"]})
    assert r.status_code == 200, r.text
    rec = r.json()
    assert rec["interlock_override"] == {"by": "fd2", "names": ["PREDESCENT_COMPLETE"]}
    ov = {i["name"]: i for i in rec["interlocks"]}
    assert ov["PREDESCENT_COMPLETE"]["status"] == "overridden"
    assert ov["DESCENT_PROPELLANT"]["status"] == "ok"

    def finished():
        with rehearsal.client("view") as c:
            got = c.get(f"/api/commands/{cid}").json()
        return got if got["state"] in ("completed", "failed", "timeout") else None
    done = wait_for(finished, 15, "the onboard verdict")
    assert done["state"] == "failed"
    assert any(s["code"] == 0x0501 for s in done["stages"] if s["code"])   # PRECONDITION
    # Audit: the refused release and the override, with who and what.
    with rehearsal.client("fd1") as c:
        audit = c.get(f"/api/audit?path_prefix=/api/commands/{cid}/release").json()
        events = c.get("/api/events").json()
    refused = [a for a in audit if a["status"] == 409]
    granted = [a for a in audit if a["status"] == 200]
    assert refused[0]["user"] == "fd2"
    assert refused[0]["detail"]["interlocks_violated"] == ["PREDESCENT_COMPLETE"]
    assert granted[0]["detail"]["override_interlocks"] == ["PREDESCENT_COMPLETE"]
    assert granted[0]["detail"]["interlocks_overridden"] == ["PREDESCENT_COMPLETE"]
    ev = next(e for e in events if e["name"] == "INTERLOCK_OVERRIDE")
    assert "fd2" in ev["message"] and "PREDESCENT_COMPLETE" in ev["message"]


def test_http_operator_may_not_override(rehearsal) -> None:
    wait_for(lambda: rehearsal.ground().store.values["llrf1_healthy"].ground_ns, 10,
             "DESCENT telemetry")
    body = {"name": "LLRF_SELECT", "args": {"index": 1}}
    n_before = len(rehearsal.ground().commander.records)
    r = _post(rehearsal, "op", "/api/commands", body)           # LLRF 1 not checked out
    assert r.status_code == 409 and r.json()["detail"]["interlocks"] == ["LLRF1_HEALTHY"]
    r = _post(rehearsal, "op", "/api/commands", {**body, "override_interlocks": True})
    assert r.status_code == 403 and "flight_director" in r.json()["detail"]
    assert len(rehearsal.ground().commander.records) == n_before   # nothing recorded or sent
    r = _post(rehearsal, "fd1", "/api/commands", {**body, "override_interlocks": ["LLRF1_HEALTHY"]})
    assert r.status_code == 201, r.text
    assert r.json()["interlocks"][0]["status"] == "overridden"
    r = _post(rehearsal, "fd1", "/api/commands", {**body, "override_interlocks": ["NOPE"]})
    assert r.status_code == 422 and r.json()["detail"]["rule"] == "override"
    with rehearsal.client("fd1") as c:
        audit = c.get("/api/audit?user=op&path_prefix=/api/commands").json()
    assert any(a["status"] == 403 and a["detail"].get("override_interlocks") is True
               for a in audit)


def test_http_paused_sim_makes_telemetry_stale_and_blocks_the_release(rehearsal) -> None:
    g = rehearsal.ground()
    r = _post(rehearsal, "fd1", "/api/commands", {"name": "DV_START",
                                                  "args": {"start_obt_s": 3.9e9}})
    assert r.status_code == 201
    cid = r.json()["id"]
    try:
        assert _post(rehearsal, "cond", "/api/simctl", {"op": "pause"}).json()["ok"]
        # fuel_kg (SYSTEM, 1 Hz) is stale after 3 s without a packet.
        last = g.store.values["fuel_kg"].ground_ns
        wait_for(lambda: time.time_ns() - g.store.values["fuel_kg"].ground_ns > 3.3e9, 10,
                 "fuel_kg to go stale")
        assert g.store.values["fuel_kg"].ground_ns == last          # no TM while paused
        r = _post(rehearsal, "fd2", f"/api/commands/{cid}/release")
        assert r.status_code == 409
        states = {v["parameter"]: v["state"] for v in r.json()["detail"]["violations"]}
        assert states["fuel_kg"] == "stale" and set(states.values()) == {"stale"}
        assert "stale" in r.json()["detail"]["message"]
    finally:
        assert _post(rehearsal, "cond", "/api/simctl", {"op": "resume"}).json()["ok"]
    # Fresh again: the sequencer is IDLE (nothing configured), so it is violated, not stale.
    wait_for(lambda: time.time_ns() - g.store.values["fuel_kg"].ground_ns < 1.5e9, 10,
             "fresh telemetry")
    r = _post(rehearsal, "fd2", f"/api/commands/{cid}/release")
    assert r.status_code == 409
    det = r.json()["detail"]
    assert det["interlocks"] == ["DV_SEQUENCE_CONFIGURED"]
    assert det["violations"][0]["value"] == "IDLE" and det["violations"][0]["state"] == "violated"
