"""The whole pre-descent sequence and the descent, driven through the HTTP API over zenoh.

The sim runs as its own process, scenario ``descent-orbit`` (S4, 57 min before perilune). The
conductor runs it unthrottled to 14 minutes before perilune and pauses it; the flight dynamics team plans the
pre-descent uplink from the latest state (``POST /api/predescent/plan``: OD state, braking
profile, target, terrain model, LLRF checkout, arm, enter); a flight director sends every
telecommand at 10× real time, honouring each command's wait (onboard time, pre-descent step bits from
telemetry), and critical ones are released by a second flight director. Then the vehicle
descends unthrottled to touchdown, and the ground sees every phase and the touchdown.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from groundops.predescent import PDI_BEFORE_PERILUNE_S
from onboard_sim.scenarios import build_scenario
from tests.conftest import wait_for

pytestmark = pytest.mark.timeout(600)


def _send(c, name, args):
    r = c.post("/api/commands", json={"name": name, "args": args})
    assert r.status_code == 201, (name, r.text)
    return r.json()


def _wait_state(c, cid, states, timeout=60.0):
    def done():
        rec = c.get(f"/api/commands/{cid}").json()
        return rec if rec["state"] in states else None
    return wait_for(done, timeout, f"command {cid} to reach {states}", interval=0.02)


def _param(c, name):
    return c.get(f"/api/parameters/{name}").json()


def _obt_ns(c) -> int:
    return _param(c, "gnc_mode")["obt_ns"] or 0


def test_predescent_sequence_and_descent_over_http(rehearsal):
    s4 = build_scenario("descent-orbit", np.random.default_rng(0))
    perilune_obt_ns = s4.epoch_ns + int(s4.extras["next_perilune_s"] * 1e9)
    with rehearsal.client("cond") as cond, rehearsal.client("view") as view:
        assert cond.post("/api/simctl", json={"op": "reset", "scenario": "descent-orbit",
                                              "seed": 0}).json()["ok"]
        assert cond.post("/api/simctl", json={"op": "speed", "factor": "max"}).json()["ok"]
        # The sim's own clock (the ground's view of it lags while the sim is unthrottled).
        wait_for(lambda: cond.post("/api/simctl", json={"op": "status"}).json()["state"]
                 ["obt_ns"] >= perilune_obt_ns - 840e9, 120,
                 "onboard time 14 min before perilune", interval=0.05)
        assert cond.post("/api/simctl", json={"op": "pause"}).json()["ok"]
        # Unthrottled, the sim outruns the ground's ingest; let the ground drain its backlog
        # (its newest onboard time reaches the sim's) before planning and commanding.
        sim_obt = cond.post("/api/simctl", json={"op": "status"}).json()["state"]["obt_ns"]
        wait_for(lambda: _obt_ns(view) >= sim_obt - 200_000_000, 120,
                 "the ground to catch up with the paused sim", interval=0.1)
    try:
        with rehearsal.client("fd1") as fd1, rehearsal.client("fd2") as fd2:
            r = fd1.post("/api/predescent/plan", json={"od_seed": 0})
            assert r.status_code == 200, r.text
            plan = r.json()
            with rehearsal.client("cond") as cond:
                assert cond.post("/api/simctl", json={"op": "speed", "factor": 10}).json()["ok"]
                assert cond.post("/api/simctl", json={"op": "resume"}).json()["ok"]
            assert (plan["perilune_obt_ns"] - plan["pdi_obt_ns"]) / 1e9 == pytest.approx(
                PDI_BEFORE_PERILUNE_S)
            names = [cmd["name"] for cmd in plan["commands"]]
            assert names[0] == "NAV_LOAD_OD" and names[-2:] == ["DESCENT_ARM", "DESCENT_ENTER"]
            last_done_obt = _obt_ns(fd1)
            for cmd in plan["commands"]:
                wait = cmd["wait"]
                if wait:
                    wait_for(lambda w=wait: _obt_ns(fd1) >= last_done_obt + w["after_s"] * 1e9,
                             60, f"{wait['after_s']} s onboard before {cmd['name']}")
                    if wait["steps_mask"]:
                        mask = wait["steps_mask"]
                        wait_for(lambda m=mask: int(_param(fd1, "predescent_steps")["value"])
                                 & m == m, 120, f"pre-descent steps 0x{mask:03X} "
                                 f"({wait['why']})", interval=0.1)
                    if wait.get("not_before_pdi_s") is not None:
                        t = plan["pdi_obt_ns"] - wait["not_before_pdi_s"] * 1e9
                        wait_for(lambda t=t: _obt_ns(fd1) >= t, 120,
                                 f"{wait['not_before_pdi_s']} s before PDI ({wait['why']})",
                                 interval=0.05)
                rec = _send(fd1, cmd["name"], cmd["args"])
                if rec["state"] == "awaiting_release":
                    assert fd2.post(f"/api/commands/{rec['id']}/release").status_code == 200
                done = _wait_state(fd1, rec["id"], ("completed", "failed", "timeout"))
                assert done["state"] == "completed", (cmd["name"], [
                    (s["stage"], s["status"], s["message"]) for s in done["stages"]])
                last_done_obt = _obt_ns(fd1)
            assert _param(fd1, "gnc_mode")["value"] == "DESCENT"
            assert int(_param(fd1, "predescent_steps")["value"]) == 0x7FF
            assert _obt_ns(fd1) < plan["pdi_obt_ns"], "the sequence ran past PDI"
        with rehearsal.client("cond") as cond:
            assert cond.post("/api/simctl", json={"op": "speed", "factor": "max"}).json()["ok"]
        with rehearsal.client("view") as view:
            wait_for(lambda: _param(view, "gnc_mode")["value"] == "LANDED", 300, "touchdown",
                     interval=0.5)
            time.sleep(0.5)
            events = view.get("/api/events?limit=2000").json()
        td = next(e for e in events if e["name"] == "TOUCHDOWN")
        assert td["args"]["v_vertical_mps"] < 1.0 and td["args"]["v_lateral_mps"] < 0.5
        assert td["args"]["rate_dps"] < 1.0
        phases = [e["args"]["phase"] for e in events[::-1] if e["name"] == "DESCENT_PHASE"]
        assert phases == ["PRE_DESCENT", "BRAKING", "APPROACH", "TURN", "TERMINAL", "VERTICAL",
                          "FREE_FALL", "LANDED"], phases
        truth = rehearsal.ground().last_truth
        assert truth["touchdown"] is not None
        assert truth["touchdown"]["v_vertical_mps"] < 1.0
        assert truth["touchdown"]["miss_m"] < 1000.0
        print(f"\nover HTTP: touchdown {truth['touchdown']['v_vertical_mps']:.2f} m/s vertical, "
              f"{truth['touchdown']['v_lateral_mps']:.2f} m/s lateral, miss "
              f"{truth['touchdown']['miss_m']:.0f} m")
    finally:
        with rehearsal.client("cond") as cond:
            cond.post("/api/simctl", json={"op": "reset", "scenario": "lunar-orbit", "seed": 0})
            cond.post("/api/simctl", json={"op": "speed", "factor": 1})
