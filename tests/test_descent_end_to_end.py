"""The whole pre-descent sequence and the descent, driven through the HTTP API over zenoh,
unthrottled.

The sim runs as its own process, scenario ``descent-orbit`` (S4, 57 min before perilune). The
conductor pauses it, resets it and steps it (``simctl step``, as fast as the machine) to
14 minutes before perilune; the flight dynamics team plans the pre-descent uplink from the
latest state (``POST /api/predescent/plan``: OD state, braking profile, target, terrain model,
LLRF checkout, arm, enter). A flight director sends every telecommand while the sim is paused;
the conductor steps the sim between commands, as many onboard cycles as each command's wait
asks (onboard time, pre-descent step bits from telemetry) and then cycle by cycle until the
ground sees the command completed. Critical ones are released by a second flight director.
Every decision is taken once the ground has ingested every packet the sim sent, so the
onboard time of every command is the same from run to run. Then the vehicle descends at speed
``max`` to touchdown, and the ground sees every phase, the touchdown and the DESCENT packets
at 10 Hz with the navigation state.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import pytest

from groundops.predescent import PDI_BEFORE_PERILUNE_S
from onboard_sim.scenarios import build_scenario
from tests.conftest import wait_for

pytestmark = pytest.mark.timeout(600)

CYCLE_NS = 100_000_000
"""Flight-software cycle, ns (one ``simctl step``)."""
STEP_CHUNK = 600
"""Cycles per ``simctl step`` request: 60 onboard s, well inside the 10 s reply window."""
COMPLETION_MAX_CYCLES = 600
"""Cycles stepped at most for a command to complete after its acceptance."""

DESCENT_CONTENT = ("descent_phase", "nav_alt_m", "nav_vh_mps", "nav_vv_mps", "t_go_s",
                   "thrust_cmd_n", "prop_kg", "nav_r_BM_I_x_m", "nav_r_BM_I_y_m",
                   "nav_r_BM_I_z_m", "nav_v_BM_I_x_mps", "nav_v_BM_I_y_mps", "nav_v_BM_I_z_mps",
                   "nav_mass_est_kg")
"""What the issue asks of descent telemetry: phase, altitude, speeds, t_go, thrust, propellant
and the navigation state (MCI position and velocity, mass estimate)."""


def _send(c, name, args):
    r = c.post("/api/commands", json={"name": name, "args": args})
    assert r.status_code == 201, (name, r.text)
    return r.json()


def _record(c, cid) -> dict[str, Any]:
    return c.get(f"/api/commands/{cid}").json()


def _param(c, name):
    return c.get(f"/api/parameters/{name}").json()


def _simctl(cond, body: dict[str, Any]) -> dict[str, Any]:
    r = cond.post("/api/simctl", json=body).json()
    assert r["ok"], (body, r)
    return r["state"]


class SteppedSim:
    """The paused sim, stepped by the conductor; after every step the ground has ingested
    every TM packet the sim sent (counted against the sim's ``tm_sent``)."""

    def __init__(self, cond, view) -> None:
        self.cond, self.view = cond, view
        self.state = _simctl(cond, {"op": "status"})
        assert self.state["paused"]
        # Nothing is sent while paused: once the ground's count stands still it has it all.
        n = -1
        while True:
            time.sleep(0.3)
            m = view.get("/api/link").json()["tm_packets"]
            if m == n:
                break
            n = m
        self.state = _simctl(cond, {"op": "status"})
        self._offset = n - self.state["tm_sent"]

    @property
    def obt_ns(self) -> int:
        return int(self.state["obt_ns"])

    def _settle(self) -> None:
        want = self.state["tm_sent"] + self._offset
        wait_for(lambda: self.view.get("/api/link").json()["tm_packets"] >= want, 120,
                 "the ground to ingest every packet the sim sent", interval=0.02)

    def step(self, cycles: int) -> None:
        """Run ``cycles`` flight-software cycles unthrottled, then let the ground catch up."""
        while cycles > 0:
            n = min(cycles, STEP_CHUNK)
            self.state = _simctl(self.cond, {"op": "step", "count": n})
            cycles -= n
        self._settle()

    def step_to(self, obt_ns: float) -> None:
        """Step until onboard time is at or after ``obt_ns``."""
        cycles = math.ceil((obt_ns - self.obt_ns) / CYCLE_NS)
        if cycles > 0:
            self.step(cycles)


def _fly_predescent(sim: SteppedSim, fd1, fd2, plan: dict[str, Any]) -> None:
    last_done_obt = sim.obt_ns
    for cmd in plan["commands"]:
        wait = cmd["wait"]
        if wait:
            sim.step_to(last_done_obt + wait["after_s"] * 1e9)
            if wait["steps_mask"]:
                mask, waited = wait["steps_mask"], 0
                while int(_param(fd1, "predescent_steps")["value"]) & mask != mask:
                    assert waited < wait["timeout_s"], (
                        f"pre-descent steps 0x{mask:03X} ({wait['why']}) not set after "
                        f"{waited} onboard s")
                    sim.step(10)
                    waited += 1
            if wait.get("not_before_pdi_s") is not None:
                sim.step_to(plan["pdi_obt_ns"] - wait["not_before_pdi_s"] * 1e9)
        rec = _send(fd1, cmd["name"], cmd["args"])
        if rec["state"] == "awaiting_release":
            assert fd2.post(f"/api/commands/{rec['id']}/release").status_code == 200
        # The paused sim accepts (or rejects) the packet on arrival: wait for that report
        # before stepping, so execution falls in the same cycle every run.
        wait_for(lambda: _record(fd1, rec["id"])["state"] in
                 ("accepted", "started", "completed", "failed", "timeout"), 30,
                 f"the acceptance report of {cmd['name']}", interval=0.02)
        for _ in range(COMPLETION_MAX_CYCLES):
            done = _record(fd1, rec["id"])
            if done["state"] in ("completed", "failed", "timeout"):
                break
            sim.step(1)
        assert done["state"] == "completed", (cmd["name"], [
            (s["stage"], s["status"], s["message"]) for s in done["stages"]])
        last_done_obt = sim.obt_ns


def _check_descent_packets(view, events, t0_ground_ns: int) -> None:
    """The ground archived DESCENT samples at ≥ 10 per onboard second through Braking, each
    with the issue's content."""
    obt = {e["args"]["phase"]: e["obt_ns"] for e in events if e["name"] == "DESCENT_PHASE"}
    b0, b1 = obt["BRAKING"], obt["APPROACH"]
    r = view.get("/api/console/history", params={
        "names": ",".join(DESCENT_CONTENT), "start_ns": t0_ground_ns, "obt_start_ns": b0,
        "obt_end_ns": b1, "max_points": 200_000}, timeout=180.0)   # reads the archive
    assert r.status_code == 200, r.text
    series = r.json()["series"]
    braking_s = (b1 - b0) / 1e9
    for name in DESCENT_CONTENT:
        s = series[name]
        assert s["packet"] == "DESCENT", name
        # 10 Hz over the whole phase (one sample of slack for the window's ends) and no gap
        # longer than one 100 ms interval.
        assert s["count"] >= 10.0 * braking_s - 1, (name, s["count"], braking_s)
        t = [row[0] for row in s["samples"]]
        assert len(t) == s["count"]                      # below max_points: nothing thinned
        assert max(b - a for a, b in zip(t, t[1:])) <= CYCLE_NS, name
    vals = {n: [row[2] for row in series[n]["samples"]] for n in DESCENT_CONTENT}
    # (the window's first sample may be the cycle's packet before the phase switch)
    assert set(vals["descent_phase"][1:]) == {"BRAKING"}
    for n in DESCENT_CONTENT[1:]:
        assert all(isinstance(v, float) and math.isfinite(v) for v in vals[n]), n
    r_mid = [vals[f"nav_r_BM_I_{a}_m"][len(vals["nav_alt_m"]) // 2] for a in "xyz"]
    v_mid = [vals[f"nav_v_BM_I_{a}_mps"][len(vals["nav_alt_m"]) // 2] for a in "xyz"]
    # An MCI state a few km above the Moon at orbital to half-orbital speed.
    assert 1737.4e3 < math.dist(r_mid, (0.0, 0.0, 0.0)) < 1737.4e3 + 20e3, r_mid
    assert 800.0 < math.dist(v_mid, (0.0, 0.0, 0.0)) < 1750.0, v_mid
    # between the 210 kg dry mass and the ≈ 455 kg of the S4 orbit (Braking burns ≈ 110 kg)
    assert all(210.0 < m < 460.0 for m in vals["nav_mass_est_kg"])
    assert vals["nav_mass_est_kg"][-1] < vals["nav_mass_est_kg"][0] - 50.0
    assert all(455.0 <= f <= 805.0 for f in vals["thrust_cmd_n"])
    print(f"\nDESCENT at the ground in Braking: {series['nav_alt_m']['count']} samples over "
          f"{braking_s:.1f} onboard s = {series['nav_alt_m']['count'] / braking_s:.2f} per s")


def test_predescent_sequence_and_descent_over_http(rehearsal):
    s4 = build_scenario("descent-orbit", np.random.default_rng(0))
    perilune_obt_ns = s4.epoch_ns + int(s4.extras["next_perilune_s"] * 1e9)
    try:
        with rehearsal.client("cond") as cond, rehearsal.client("view") as view, \
                rehearsal.client("fd1") as fd1, rehearsal.client("fd2") as fd2:
            # Paused before the reset, the sim starts the scenario standing still. (The first
            # query after start-up can miss the sim's queryable: retried.)
            wait_for(lambda: cond.post("/api/simctl", json={"op": "pause"}).json()["ok"], 60,
                     "the sim to answer sim control", interval=0.5)
            _simctl(cond, {"op": "reset", "scenario": "descent-orbit", "seed": 0})
            sim = SteppedSim(cond, view)
            sim.step_to(perilune_obt_ns - 840e9)
            # The plan's OD is the ground's latest truth: the one at the paused time.
            wait_for(lambda: (rehearsal.ground().last_truth or {}).get("time_ns", -1)
                     >= sim.state["time_ns"] - CYCLE_NS, 30, "the truth at the paused time",
                     interval=0.02)
            r = fd1.post("/api/predescent/plan", json={"od_seed": 0})
            assert r.status_code == 200, r.text
            plan = r.json()
            assert (plan["perilune_obt_ns"] - plan["pdi_obt_ns"]) / 1e9 == pytest.approx(
                PDI_BEFORE_PERILUNE_S)
            names = [cmd["name"] for cmd in plan["commands"]]
            assert names[0] == "NAV_LOAD_OD" and names[-2:] == ["DESCENT_ARM", "DESCENT_ENTER"]
            _fly_predescent(sim, fd1, fd2, plan)
            assert _param(fd1, "gnc_mode")["value"] == "DESCENT"
            assert int(_param(fd1, "predescent_steps")["value"]) == 0x7FF
            assert sim.obt_ns < plan["pdi_obt_ns"], "the sequence ran past PDI"
            print(f"\npre-descent done {(plan['pdi_obt_ns'] - sim.obt_ns) / 1e9:.1f} onboard s "
                  f"before PDI, {len(names)} telecommands")
            t_descent_ground_ns = time.time_ns()    # the archive is read from here on
            _simctl(cond, {"op": "speed", "factor": "max"})
            _simctl(cond, {"op": "resume"})
            wait_for(lambda: _param(view, "gnc_mode")["value"] == "LANDED", 300, "touchdown",
                     interval=0.5)
            time.sleep(0.5)
            events = view.get("/api/events?limit=2000").json()
            td = next(e for e in events if e["name"] == "TOUCHDOWN")
            assert td["args"]["v_vertical_mps"] < 1.0 and td["args"]["v_lateral_mps"] < 0.5
            assert td["args"]["rate_dps"] < 1.0
            phases = [e["args"]["phase"] for e in events[::-1] if e["name"] == "DESCENT_PHASE"]
            assert phases == ["PRE_DESCENT", "BRAKING", "APPROACH", "TURN", "TERMINAL",
                              "VERTICAL", "FREE_FALL", "LANDED"], phases
            truth = rehearsal.ground().last_truth
            assert truth["touchdown"] is not None
            assert truth["touchdown"]["v_vertical_mps"] < 1.0
            assert truth["touchdown"]["miss_m"] < 1000.0
            print(f"over HTTP: touchdown {truth['touchdown']['v_vertical_mps']:.2f} m/s "
                  f"vertical, {truth['touchdown']['v_lateral_mps']:.2f} m/s lateral, miss "
                  f"{truth['touchdown']['miss_m']:.0f} m")
            _check_descent_packets(view, events, t_descent_ground_ns)
            link = view.get("/api/link").json()
            assert link["tm_lost"] == 0 and link["tm_gaps"] == 0, link
    finally:
        with rehearsal.client("cond") as cond:
            cond.post("/api/simctl", json={"op": "reset", "scenario": "lunar-orbit", "seed": 0})
            cond.post("/api/simctl", json={"op": "speed", "factor": 1})
            cond.post("/api/simctl", json={"op": "resume"})
