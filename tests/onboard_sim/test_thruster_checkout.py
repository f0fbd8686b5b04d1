"""Pre-descent RCT checkout (THR_CHECKOUT): every RCT test-fired, the failed-off one declared.

Lunar orbit, NORMAL mode: the checkout pulses the 16 thrusters one at a time (3 × 20 ms, 1 s
each, ≈ 16 s) while the tracking law holds attitude on the active block; the thruster FDIR
declares a thruster that does not confirm. Measured (seed 31): peak attitude excursion from
the start attitude 0.21°, peak body rate 0.34 deg/s (the outer-block pulses), end rate
0.08 deg/s; the bounds below leave about 2× margin.
"""

from __future__ import annotations

import math

import pytest

from groundops.dictionary import load
from groundops.packets import decode_tm, encode_tc
from onboard_sim.errors import FSW_PRECONDITION_NOT_MET, CommandRejected
from onboard_sim.fsw.thruster_fdir import NO_FIRING
from onboard_sim.simulation import Simulation
from onboard_sim.spacecraft import Spacecraft

S = 1_000_000_000
D = load()
MAX_ATT_DEV_DEG = 0.5
"""Bound on the attitude excursion from the checkout's start attitude, deg."""
MAX_RATE_DPS = 0.7
"""Bound on the body-rate norm during the checkout, deg/s (RATE_SAFE is at 3 deg/s)."""


def _angle_deg(q1: list[float], q2: list[float]) -> float:
    d = abs(sum(a * b for a, b in zip(q1, q2)))
    return math.degrees(2.0 * math.acos(min(1.0, d)))


def _checkout(sc: Spacecraft, limit_s: float = 30.0) -> tuple[list[tuple[str, dict]], float,
                                                               float]:
    """Run THR_CHECKOUT to its event; returns (events, peak attitude dev deg, peak rate dps)."""
    q0 = sc.truth()["q_BI"]
    sc.execute_command("THR_CHECKOUT", {})
    ev: list[tuple[str, dict]] = []
    dev = rate = 0.0
    for _ in range(int(limit_s * 10)):
        ev.extend(sc.advance(S // 10))
        tr = sc.truth()
        dev = max(dev, _angle_deg(q0, tr["q_BI"]))
        rate = max(rate, math.degrees(math.sqrt(sum(w * w for w in tr["omega_BI_B_rps"]))))
        if any(n == "THR_CHECKOUT" for n, _ in ev):
            return ev, dev, rate
    pytest.fail(f"no THR_CHECKOUT event within {limit_s} s: {ev}")


def _settled(fault: int | None = None) -> Spacecraft:
    sc = Spacecraft("lunar-orbit", seed=31)
    if fault is not None:
        sc.inject_fault("thruster_failed_off", index=fault)
    sc.advance(5 * S)
    assert sc.mode == "NORMAL"
    return sc


def _tc(name: str, seq: int, **args: object) -> bytes:
    return encode_tc(D.commands[name], args, seq_count=seq)


def test_healthy_checkout_fires_all_16_declares_none_and_completes_on_its_event() -> None:
    """On the wire: ST[01] completion comes with the THR_CHECKOUT event (16 s after the
    start), tested_mask 0xFFFF, failed_mask 0; attitude held within the bound, NORMAL kept,
    block 1 still active."""
    out: list[bytes] = []
    sim = Simulation("lunar-orbit", 31, dictionary=D, send_tm=out.append)
    sim.advance_to(5 * S)
    q0 = sim.spacecraft.truth()["q_BI"]
    sim.submit_tc(_tc("THR_CHECKOUT", 1))
    dev = rate = 0.0
    for k in range(1, 251):
        sim.advance_to(5 * S + k * S // 10)
        if not sim.spacecraft.fsw.thr_checkout.active:
            continue                  # after the checkout: back to the NORMAL deadband
        tr = sim.spacecraft.truth()
        dev = max(dev, _angle_deg(q0, tr["q_BI"]))
        rate = max(rate, math.degrees(math.sqrt(sum(w * w for w in tr["omega_BI_B_rps"]))))
    pkts = [decode_tm(p, D) for p in out]
    reps = [p for p in pkts if p.service == 1 and p.content.tc_seq_count == 1]
    assert [(p.content.stage, p.content.success) for p in reps] == [
        ("accepted", True), ("started", True), ("completed", True)]
    done = [p for p in pkts if p.service == 5 and p.content[0].name == "THR_CHECKOUT"]
    assert len(done) == 1
    assert dict(done[0].content[1]) == {"tested_mask": 0xFFFF, "failed_mask": 0,
                                        "aborted": False}
    assert reps[2].obt_ns == done[0].obt_ns
    assert 15.0 <= (reps[2].obt_ns - reps[1].obt_ns) * 1e-9 <= 18.0
    assert not any(p.service == 5 and p.content[0].name == "THRUSTER_DECLARED" for p in pkts)
    tm = sim.spacecraft.telemetry()
    assert tm["gnc_mode"] == "NORMAL" and tm["thr_failed_mask"] == 0
    assert tm["thr_active_block"] == 1
    assert dev < MAX_ATT_DEV_DEG and rate < MAX_RATE_DPS


@pytest.mark.parametrize("index", [6, 11])
def test_failed_off_standby_or_inner_rct_is_declared_by_the_checkout(index: int) -> None:
    """RCT 6 (standby block 2) or RCT 11 (inner ring) failed off from t = 0 is never commanded
    in NORMAL; the checkout declares exactly it (autonomous, NO_FIRING), block 1 stays active,
    and for the inner thruster its matched partner leaves the Δv set too."""
    sc = _settled(index)
    fsw = sc.fsw
    assert not fsw.declared_failed
    ev, dev, rate = _checkout(sc)
    decl = [a for n, a in ev if n == "THRUSTER_DECLARED"]
    assert decl == [{"index": index, "failed": True, "autonomous": True, "reason": NO_FIRING}]
    assert ev[-1] == ("THR_CHECKOUT", {"tested_mask": 0xFFFF, "failed_mask": 1 << index,
                                       "aborted": False})
    tm = sc.telemetry()
    assert tm["thr_failed_mask"] == 1 << index and tm["thr_active_block"] == 1
    assert sc.mode == "NORMAL" and dev < MAX_ATT_DEV_DEG and rate < MAX_RATE_DPS
    inner = set(fsw.inner_dv_thrusters())
    if index >= 8:
        partner = fsw.thrusters[index].partner
        assert inner == set(range(8, 16)) - {index, partner}
    else:
        assert inner == set(range(8, 16))


def test_checkout_refused_outside_normal_and_during_a_dv_sequence() -> None:
    """SAFE: the FSW refuses (0x0501) and the TC is refused at acceptance (NORMAL only); an armed
    Δv sequence: refused (0x0501)."""
    sc = _settled()
    sc.execute_command("DV_CONFIGURE", {
        "engine": "MAIN", "dv_mps": 1.0, "dir_x": 0.0, "dir_y": 1.0, "dir_z": 0.0,
        "end_mode": "DV", "max_duration_s": 60.0, "settle_s": 30.0, "attitude_ref": "INERTIAL"})
    sc.execute_command("DV_START", {"start_obt_s": (sc.fsw.epoch_ns + sc.time_ns) / 1e9 + 600.0})
    with pytest.raises(CommandRejected) as exc:
        sc.execute_command("THR_CHECKOUT", {})
    assert exc.value.code == FSW_PRECONDITION_NOT_MET
    sc.execute_command("DV_ABORT", {})
    sc.execute_command("SET_MODE", {"mode": "SAFE"})
    with pytest.raises(CommandRejected) as exc:
        sc.execute_command("THR_CHECKOUT", {})
    assert exc.value.code == FSW_PRECONDITION_NOT_MET
    assert D.commands["THR_CHECKOUT"].allowed_modes == ("NORMAL",)


def test_leaving_normal_aborts_the_checkout_and_fails_its_completion() -> None:
    """SET_MODE SAFE 3 s into the checkout: THR_CHECKOUT {aborted} with the thrusters fired so
    far, and the TC's ST[01] completion fails."""
    out: list[bytes] = []
    sim = Simulation("lunar-orbit", 31, dictionary=D, send_tm=out.append)
    sim.advance_to(5 * S)
    sim.submit_tc(_tc("THR_CHECKOUT", 1))
    sim.advance_to(8 * S)
    sim.submit_tc(_tc("SET_MODE", 2, mode="SAFE"))
    sim.advance_to(9 * S)
    pkts = [decode_tm(p, D) for p in out]
    done = [dict(p.content[1]) for p in pkts
            if p.service == 5 and p.content[0].name == "THR_CHECKOUT"]
    assert len(done) == 1 and done[0]["aborted"]
    assert done[0]["tested_mask"] in (0b111, 0b1111)      # 1 s per thruster, 3 s in
    comp = [p.content for p in pkts if p.service == 1 and p.content.tc_seq_count == 1
            and p.content.stage == "completed"]
    assert len(comp) == 1 and not comp[0].success
