"""The onboard side without the bus: determinism, TC checks and ST[01] answers, housekeeping."""

from __future__ import annotations

import hashlib
import json

import pytest
from spacepackets.ecss import PusTc

from groundops.dictionary import load
from groundops.packets import decode_tm, encode_tc
from onboard_sim.errors import CommandRejected
from onboard_sim.scheduler import Scheduler
from onboard_sim.simulation import Simulation

D = load()


def _run(seed: int, commands: list[tuple[int, bytes]], seconds: float = 20.0) -> list[bytes]:
    """Run a fresh simulation, submitting ``commands`` at their simulation times (ns)."""
    out: list[bytes] = []
    sim = Simulation("lunar-orbit", seed, dictionary=D, send_tm=out.append)
    for t_ns, raw in sorted(commands, key=lambda c: c[0]):
        sim.advance_to(t_ns)
        sim.submit_tc(raw)
    sim.advance_to(int(seconds * 1e9))
    return out


def _tc(name: str, args: dict, seq: int) -> bytes:
    return encode_tc(D.commands[name], args, seq_count=seq)


COMMANDS = [(1_000_000_000, _tc("PING", {}, 1)),
            (2_500_000_000, _tc("SET_MODE", {"mode": "SAFE"}, 2)),
            (3_000_000_000, _tc("SET_HK_INTERVAL", {"sid": "ORBIT", "interval_ms": 200}, 3)),
            (9_000_000_000, _tc("SET_MODE", {"mode": "NORMAL"}, 4))]


def test_same_seed_and_commands_give_the_same_packets_bit_for_bit():
    a, b = _run(7, COMMANDS), _run(7, COMMANDS)
    assert len(a) > 300
    assert hashlib.sha256(b"".join(a)).hexdigest() == hashlib.sha256(b"".join(b)).hexdigest()
    c = _run(8, COMMANDS)
    assert b"".join(a) != b"".join(c), "the seed must matter (sensor noise)"


def _decoded(packets):
    return [decode_tm(p, D) for p in packets]


def _reports(pkts, seq):
    return [(p.content.stage, p.content.success, p.content.code) for p in pkts
            if p.service == 1 and p.content.tc_seq_count == seq]


def test_each_command_is_answered_with_acceptance_start_completion():
    pkts = _decoded(_run(0, COMMANDS, seconds=12))
    for _, raw in COMMANDS:
        seq = int.from_bytes(raw[2:4], "big") & 0x3FFF
        assert _reports(pkts, seq) == [("accepted", True, None), ("started", True, None),
                                       ("completed", True, None)]
    assert any(p.service == 17 and p.subtype == 2 for p in pkts)
    modes = [p.content["gnc_mode"][1] for p in pkts if p.packet == "GNC"]
    assert "SAFE" in modes and modes[-1] == "NORMAL"
    # The ORBIT packet went from 1 Hz to 5 Hz after t = 3 s: 3 packets in [0, 3) s, then 5 per s.
    orbit_times = [p.obt_ns - D.epoch_ns for p in pkts if p.packet == "ORBIT"]
    assert sum(1 for t in orbit_times if 4e9 <= t < 8e9) == 20
    events = [p.content[0].name for p in pkts if p.service == 5]
    assert events[0] == "BOOT" and events.count("MODE_CHANGE") == 2


@pytest.mark.parametrize("raw, code", [
    (_tc("PING", {}, 5)[:-1] + b"\x00", 0x0101),                                   # CRC
    (PusTc(service=17, message_subtype=1, apid=0x55, seq_count=5).pack(), 0x0103),  # APID
    (PusTc(service=99, message_subtype=1, apid=0x42, seq_count=5).pack(), 0x0104),  # service
    (PusTc(service=3, message_subtype=31, apid=0x42, seq_count=5,
           app_data=bytes([1]) + (70000).to_bytes(4, "big")).pack(), 0x0201),       # range
    (PusTc(service=200, message_subtype=1, apid=0x42, seq_count=5,
           app_data=bytes([2])).pack(), 0x0204),                                   # transition
    (PusTc(service=200, message_subtype=1, apid=0x42, seq_count=5,
           app_data=bytes([1, 0])).pack(), 0x0102),                                # length
])
def test_rejected_packets_fail_acceptance_with_their_code_and_change_nothing(raw, code):
    reference = _decoded(_run(0, [], seconds=3))
    pkts = _decoded(_run(0, [(1_000_000_000, raw)], seconds=3))
    reports = [p.content for p in pkts if p.service == 1]
    assert [(r.stage, r.success, r.code) for r in reports] == [("accepted", False, code)]
    rejected = [p for p in pkts if p.service == 5 and p.content[0].name == "TC_REJECTED"]
    assert rejected and rejected[0].content[1]["code"] == code
    # Nothing else changed: every GNC packet is identical to a run without the bad packet.
    gnc = [p.raw[6 + 10:] for p in pkts if p.packet == "GNC"]          # skip header (seq differs)
    gnc_ref = [p.raw[6 + 10:] for p in reference if p.packet == "GNC"]
    assert [g[:-2] for g in gnc] == [g[:-2] for g in gnc_ref]


def test_duplicate_sequence_count_is_not_executed_twice():
    ping = _tc("PING", {}, 77)
    pkts = _decoded(_run(0, [(1_000_000_000, ping), (2_000_000_000, ping)], seconds=3))
    assert _reports(pkts, 77) == [("accepted", True, None), ("started", True, None),
                                  ("completed", True, None), ("accepted", False, 0x0106)]
    assert sum(1 for p in pkts if p.service == 17) == 1


def test_scheduler_is_integer_exact_and_ordered():
    sched = Scheduler()
    calls: list[tuple[str, int]] = []
    sched.add("a", 10_000_000, lambda t: calls.append(("a", t)))
    sched.add("b", 100_000_000, lambda t: calls.append(("b", t)))
    sched.run_until(1_000_000_000)
    assert sum(1 for c in calls if c[0] == "a") == 101 and sum(1 for c in calls if c[0] == "b") == 11
    # Same instant: registration order.
    assert calls[:2] == [("a", 0), ("b", 0)]
    assert all(t % 10_000_000 == 0 for _, t in calls)
    with pytest.raises(ValueError):
        sched.add("bad", 0, lambda t: None)


def test_execution_refusal_says_why_on_the_wire():
    # Ignition 5 s ahead cannot fit the forward slew and settling: completion fails with the
    # FSW precondition code and the flight software's reason as failure data.
    out: list[bytes] = []
    sim = Simulation("lunar-orbit", 0, dictionary=D, send_tm=out.append)
    sim.step_cycles(10)
    cfg = {"engine": "MAIN", "dv_mps": 20.0, "dir_x": 0.0, "dir_y": 1.0, "dir_z": 0.0,
           "end_mode": "DV", "max_duration_s": 60.0, "settle_s": 30.0, "attitude_ref": "INERTIAL"}
    sim.submit_tc(_tc("DV_CONFIGURE", cfg, 1))
    sim.step_cycles(1)
    sim.submit_tc(_tc("DV_START", {"start_obt_s": (sim.obt_ns + 5_000_000_000) / 1e9}, 2))
    sim.step_cycles(1)
    rep = [r for r in (p.content for p in _decoded(out) if p.service == 1)
           if r.tc_seq_count == 2 and r.stage == "completed"][0]
    assert not rep.success and rep.code == 0x0501
    assert "ahead" in rep.text


S = 1_000_000_000
DT = 10_000_000        # lunar-orbit physics period, ns
FSW = 100_000_000      # lunar-orbit FSW period, ns

# Sim-control faults and telecommands between cycles, off the physics and FSW grids and on them.
_PLAN: list[tuple[int, str, object]] = [
    (2_500_000_000, "tc", ("SET_MODE", {"mode": "SAFE"})),
    (3_333_000_000, "tc", ("SET_FDIR", {"check": "SUN_SAFE", "enabled": False})),
    (4_123_456_789, "fault", ("rate_spike", {"axis": "y", "delta_dps": 2.0})),
    (5_005_000_000, "fault", ("thruster_stuck_on", {"index": 3})),
    (7_777_000_001, "fault", ("clear", {})),
    (9_000_000_000, "tc", ("SET_FDIR", {"check": "RATE_SAFE", "enabled": False})),
    (9_000_000_000, "fault", ("sun_sensors_blind", {"enabled": True})),
    (11_010_000_000, "fault", ("clear", {})),
]
_END_NS = 14 * S


def _simulation_run() -> tuple[list[dict], list[dict], list[str], list[int], dict]:
    """The plan in a Simulation (advanced in uneven 13.7 ms chunks): truth samples, the FSW
    telemetry at each sample, onboard event names, MODE_CHANGE times and the final state."""
    out: list[bytes] = []
    truth: list[dict] = []
    fsw: list[dict] = []
    sim = Simulation("lunar-orbit", 3, dictionary=D, send_tm=out.append,
                     send_truth=lambda t: (truth.append(t), fsw.append(sim.spacecraft.telemetry())))
    seq = 0
    for t_ns, kind, (name, args) in _PLAN:
        while sim.time_ns + 13_700_000 < t_ns:
            sim.advance_to(sim.time_ns + 13_700_000)
        sim.advance_to(t_ns)
        if kind == "tc":
            seq += 1
            sim.submit_tc(_tc(name, args, seq))
        else:
            sim.spacecraft.inject_fault(name, **args)
    sim.advance_to(_END_NS)
    pkts = _decoded(out)
    events = [p.content[0].name for p in pkts if p.service == 5]
    mode_changes = [p.obt_ns - D.epoch_ns for p in pkts
                    if p.service == 5 and p.content[0].name == "MODE_CHANGE"]
    final = {"truth": sim.spacecraft.truth(), "telemetry": sim.spacecraft.telemetry()}
    return truth, fsw, events, mode_changes, final


def _facade_run(sample_times: list[int]) -> tuple[list[dict], list[dict], list[str], dict]:
    """The same plan through ``Spacecraft.advance``, which runs physics in compiled bursts: a
    fault given at T acts from the first physics step after T, a command submitted at T executes
    just before the first FSW cycle after T; a truth sample at t is the state after the physics
    step starting at t."""
    from onboard_sim.spacecraft import Spacecraft

    sc = Spacecraft("lunar-orbit", 3, epoch_ns=D.epoch_ns)
    actions = []   # (vehicle time, order, what): faults at the step end, commands at the cycle
    for i, (t_ns, kind, what) in enumerate(_PLAN):
        at = (t_ns // DT + 1) * DT if kind == "fault" else (t_ns // FSW + 1) * FSW
        actions.append((at, i, kind, what))
    samples = [(t + DT, -1, "sample", None) for t in sample_times]
    truth: list[dict] = []
    fsw: list[dict] = []
    events: list[str] = []
    for at, _, kind, what in sorted(actions + samples, key=lambda a: (a[0], a[1])):
        events += [n for n, _ in sc.advance(at - sc.time_ns)]
        if kind == "sample":
            truth.append(sc.truth())
            fsw.append(sc.telemetry())
        elif kind == "tc":
            try:
                sc.execute_command(*what)
            except CommandRejected:
                pass    # the Simulation answers it with a completion failure
        else:
            sc.inject_fault(what[0], **what[1])
    events += [n for n, _ in sc.advance((_END_NS // DT + 1) * DT - sc.time_ns)]
    return truth, fsw, events, {"truth": sc.truth(), "telemetry": sc.telemetry()}


def test_simulation_and_facade_fly_the_same_run_bit_for_bit():
    """A Simulation run (physics stepped lazily, in bursts between FSW cycles and truth samples)
    and the same scenario through the facade ``Spacecraft.advance`` give identical truth
    samples, FSW telemetry and onboard events (==, every float), across sim-control faults and
    telecommands arriving between cycles, off the grids and on them. A telecommand executes at
    the first FSW cycle after it arrives (the mode changes are stamped there)."""
    truth, fsw, events, mode_changes, final = _simulation_run()
    assert len(truth) == _END_NS // 100_000_000 + 1
    times = [t.pop("obt_ns") - D.epoch_ns for t in truth]
    assert times == [k * 100_000_000 for k in range(len(truth))]
    f_truth, f_fsw, f_events, f_final = _facade_run(times)
    # Compared through their JSON text: every float exactly, and NaN (unavailable) equal to NaN.
    assert json.dumps(truth, sort_keys=True) == json.dumps(f_truth, sort_keys=True)
    assert json.dumps(fsw, sort_keys=True) == json.dumps(f_fsw, sort_keys=True)
    assert json.dumps(final, sort_keys=True) == json.dumps(f_final, sort_keys=True)
    onboard = [e for e in events if e not in ("BOOT", "TC_REJECTED")]
    assert onboard == [e for e in f_events if e in D.events]
    # SAFE arrived on the 2.5 s tick, after that cycle ran: it executed at 2.6 s. Sun FDIR off
    # (3.333 s) shows from the 3.4 s cycle on, rate FDIR off (on the 9 s tick) from 9.1 s on.
    assert mode_changes[0] == 2_600_000_000
    assert [f["fdir_sun_enabled"] for f in fsw[33:35]] == [True, False]
    assert [f["fdir_rate_enabled"] for f in fsw[90:92]] == [True, False]
    # The faults did something: the stuck thruster fired, the spike moved the rates.
    assert any(t["thr_on"][3] for t in truth[51:77])
    assert truth[42]["omega_BI_B_rps"] != truth[41]["omega_BI_B_rps"]
