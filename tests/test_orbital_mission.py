"""The lunar-orbit mission segment end to end on the onboard side: plan DOI on the ground from an
OD state, uplink it as telecommands, let the Delta-V sequencer fly it, and check the new perilune.

Runs the real flight software and truth models unthrottled, in process (no bus), so it is the same
code path a rehearsal uses from the telecommand decoder down.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from groundops.dictionary import load
from groundops.packets import decode_tm, encode_tc
from groundops.planner import od_from_truth, plan
from onboard_sim.simulation import Simulation

pytestmark = pytest.mark.timeout(600)  # long orbital flights; slow on a loaded machine

D = load()
R_MOON_M = 1_737_400.0


class Flight:
    """A simulation with a TM log and telecommand helpers."""

    def __init__(self, scenario: str = "lunar-orbit", seed: int = 0) -> None:
        self.tm: list[bytes] = []
        self.sim = Simulation(scenario, seed, dictionary=D, send_tm=self.tm.append)
        self.seq = 0

    def send(self, name: str, **args) -> None:
        self.seq += 1
        self.sim.submit_tc(encode_tc(D.commands[name], args, seq_count=self.seq))

    def reports(self):
        return [p.content for p in map(lambda r: decode_tm(r, D), self.tm) if p.service == 1]

    def events(self):
        out = []
        for raw in self.tm:
            p = decode_tm(raw, D)
            if p.service == 5:
                out.append((p.obt_ns, p.content[0].name, p.content[1]))
        return out

    def altitude_m(self) -> float:
        r = self.sim.spacecraft.truth()["r_BM_I_m"]
        return math.sqrt(sum(x * x for x in r)) - R_MOON_M


@pytest.fixture(scope="module")
def doi_flight():
    f = Flight("lunar-orbit", seed=3)
    f.sim.step_cycles(50)
    od = od_from_truth(f.sim.spacecraft.truth(), np.random.default_rng(3))
    man = plan("doi", od, gravity="grgm1200a")  # the ±300 m needs the truth field (planner doc)
    f.send("DV_CONFIGURE", **man.to_dv_configure_args())
    f.send("DV_START", **man.to_dv_start_args())
    # Fly through the sequence (ignition, burn, reverse slew) to 10 minutes before the new perilune.
    f.sim.advance_to(man.perilune_obt_ns - D.epoch_ns - 600_000_000_000)
    return f, man


def test_doi_is_accepted_and_the_sequence_runs_through(doi_flight):
    f, man = doi_flight
    reps = [(r.stage, r.success) for r in f.reports()]
    assert reps.count(("completed", True)) >= 2, reps
    names = [e[1] for e in f.events()]
    for expected in ("DV_CONFIGURED", "DV_ARMED", "DV_BURN_END", "DV_COMPLETE"):
        assert expected in names, names
    end = next(e for e in f.events() if e[1] == "DV_BURN_END")
    assert end[2]["reason"] == "DV"
    assert abs(end[2]["dv_mps"] - man.dv_mps) < 0.05 * man.dv_mps
    assert f.sim.spacecraft.mode == "NORMAL"
    assert f.sim.housekeeping_values()["dvs_state"] in ("COMPLETE", "IDLE")


def test_doi_lands_the_perilune_within_300_m_of_12_6_km(doi_flight):
    f, man = doi_flight
    # Record the lowest altitude within ±10 min of the predicted perilune: the real perilune of the
    # truth dynamics (degree-20 gravity, slosh, attitude-control delta-v included).
    lowest = f.altitude_m()
    end_ns = man.perilune_obt_ns - D.epoch_ns + 600_000_000_000
    while f.sim.time_ns < end_ns:
        f.sim.step_cycles(10)
        lowest = min(lowest, f.altitude_m())
    print(f"lowest altitude after DOI: {lowest:.1f} m (target 12600 m)")
    assert abs(lowest - 12_600.0) < 300.0, lowest
