"""The procedure engine (groundops.proc): predicates in English, the runner's states and
controls, failure handling (retry / skip / abort, step-level and call-level), prompts by
policy, as-run log, determinism of lockstep runs."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from groundops.api import (
    LockstepBackend,
    LockstepRehearsal,
    Policy,
    ProcedureError,
    ProcedureLoadError,
    ProcedureRun,
    all_of,
    any_of,
    bits_set,
    equals,
    event,
    greater_than,
    less_than,
    load_procedure,
    near,
    not_,
    one_of,
    within,
)


class _View:
    def __init__(self, values, events=()):
        self.values, self._events = values, list(events)

    def value(self, name):
        return self.values[name]

    def events(self):
        return self._events


def test_predicates_print_as_english_and_evaluate() -> None:
    v = _View({"gnc_mode": "NORMAL", "att_err_deg": 0.4, "fuel_kg": float("nan"),
               "steps": 0b1011})
    p = all_of(equals("gnc_mode", "NORMAL"), less_than("att_err_deg", 1.0))
    assert str(p) == "gnc_mode equals NORMAL and att_err_deg is less than 1"
    assert p(v) and p.observed(v) == {"gnc_mode": "NORMAL", "att_err_deg": 0.4}
    assert str(within("att_err_deg", 0, 0.5)) == "att_err_deg is within [0, 0.5]"
    assert within("att_err_deg", 0, 0.5)(v) and not within("att_err_deg", 0.5, 1)(v)
    assert str(near("att_err_deg", 0.5, 0.2)) == "att_err_deg is 0.5 ± 0.2"
    assert str(one_of("gnc_mode", ["SAFE", "NORMAL"])) == "gnc_mode is one of SAFE, NORMAL"
    # NaN is neither greater nor less: a missing value never passes a bound
    assert not greater_than("fuel_kg", 0.0)(v) and not less_than("fuel_kg", 1e9)(v)
    assert bits_set("steps", 0b0011)(v) and not bits_set("steps", 0b0100)(v)
    q = any_of(equals("gnc_mode", "SAFE"), all_of(equals("gnc_mode", "NORMAL"),
                                                 greater_than("att_err_deg", 0.1)))
    assert str(q) == ("gnc_mode equals SAFE or (gnc_mode equals NORMAL and att_err_deg is "
                      "greater than 0.1)")
    assert q(v) and not (~q)(v) and str(not_(q)).startswith("not (")
    assert (equals("gnc_mode", "NORMAL") & less_than("att_err_deg", 0.1))(v) is False
    ev = event("TOUCHDOWN", stable=True)
    assert str(ev) == "event TOUCHDOWN with stable=True is received"
    assert not ev(v)
    assert ev(_View({}, [{"name": "TOUCHDOWN", "args": {"stable": True}}]))
    with pytest.raises(ValueError, match="low must not exceed high"):
        within("x", 2, 1)


def test_policy_answers_by_pattern_then_default() -> None:
    pol = Policy.from_mapping({"answers": {"go.*descent": "GO"}, "default": "first"})
    assert pol.answer("Go for descent?", ["GO", "NO-GO"]) == "GO"
    assert pol.answer("Continue?", ["yes", "no"]) == "yes"
    with pytest.raises(ProcedureError, match="unknown key"):
        Policy.from_mapping({"answer": {}})
    with pytest.raises(ProcedureError, match="bad question pattern"):
        Policy.from_mapping({"answers": {"(": "x"}})


PROC = '''
HEADER = {"title": "Engine test", "purpose": "exercise the runner", "preconditions": [],
          "status": "draft", "scenario": "lunar-orbit"}
from groundops.api import branch, equals, log, prompt, send, sleep, step, verify, wait_for


@step("Flaky step")
def flaky(expect):
    send("PING")
    verify(equals("gnc_mode", expect))


def main(expect: str = "NORMAL", linear_expect: str = "NORMAL") -> None:
    step("Start")
    log("hello")
    flaky(expect)
    step("Linear")
    verify(equals("gnc_mode", linear_expect))
    ans = prompt("Take branch B?", ["A", "B"])
    branch(ans)
    wait_for(equals("gnc_mode", "NORMAL"), 5)
    sleep(1.0)
'''


@pytest.fixture
def proc_file(tmp_path: Path) -> Path:
    p = tmp_path / "engine_test.py"
    p.write_text(PROC)
    return p


def _lockstep_run(proc_file: Path, policy: Policy, **params):
    reh = LockstepRehearsal("lunar-orbit", 2)
    reh.advance(1.0)
    return reh, ProcedureRun(proc_file, LockstepBackend(reh), params=params, policy=policy)


def test_unattended_run_completes_with_policy_answers_and_branches(proc_file: Path) -> None:
    reh, run = _lockstep_run(proc_file, Policy(answers={"branch B": "B"}))
    with reh:
        run.run()
    assert run.state == "completed", run.error
    assert run.branches == ["B"]
    assert [s["label"] for s in run.steps] == ["Start", "Flaky step", "Linear"]
    kinds = [e.kind for e in run.asrun.entries]
    assert kinds[0] == "start" and kinds[-1] == "end" and "answer" in kinds
    ans = next(e for e in run.asrun.entries if e.kind == "answer")
    assert ans.data == {"answer": "B", "by": "policy"}
    # every entry carries onboard and ground time, steps and lines of the procedure file
    # (ground-side command stages, queued and sent, have no onboard time)
    assert all(e.ground_ns for e in run.asrun.entries)
    assert all(e.obt_ns for e in run.asrun.entries
               if e.kind != "stage" or e.text.split(": ")[1].split()[0] in
               ("accepted", "started", "completed"))
    lines = PROC.splitlines()
    v = next(e for e in run.asrun.entries if e.kind == "verify" and e.step == "Linear")
    assert "verify(equals(\"gnc_mode\", linear_expect))" in lines[v.line - 1]
    md = run.export("md")
    assert "| verify | PASS | gnc_mode equals NORMAL |" in md


def test_unattended_failure_ends_the_run_with_the_value_seen(proc_file: Path) -> None:
    reh, run = _lockstep_run(proc_file, Policy(), linear_expect="SAFE")
    with reh:
        run.run()
    assert run.state == "failed" and not run.holding and run.done
    assert "gnc_mode equals SAFE" in run.error and "NORMAL" in run.error
    fail = next(e for e in run.asrun.entries if e.kind == "failure")
    assert fail.step == "Linear" and fail.ok is False


def _wait(pred, what, timeout=30.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if pred():
            return
        time.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


def test_held_failure_in_a_step_function_retries_the_whole_step(proc_file: Path) -> None:
    """Inside @step: retry re-runs the step function (the PING is sent again); skip leaves it;
    outside a step function, skip continues after the failing call."""
    reh, run = _lockstep_run(proc_file, Policy(on_failure="hold", answers={".": "A"}),
                             expect="SAFE", linear_expect="SAFE")
    with reh:
        run.start()
        _wait(lambda: run.holding, "the first held failure")
        assert run.state == "failed" and run.failure["step"] == "Flaky step"
        with pytest.raises(ProcedureError, match="applies to a failed step"):
            ProcedureRun(proc_file, LockstepBackend(reh)).retry()
        run.retry()
        _wait(lambda: run.holding and sum(e.kind == "failure" for e in run.asrun.entries) == 2,
              "the retried step to fail again")
        pings = [e for e in run.asrun.entries if e.kind == "command" and "PING" in e.text]
        assert len(pings) == 2                     # the whole step ran again
        run.skip()                                 # leave the step
        _wait(lambda: run.holding and run.failure["step"] == "Linear", "the linear failure")
        run.skip()                                 # continue after the failing verify
        assert run.join(30)
    assert run.state == "completed", run.error
    ops = [e.text for e in run.asrun.entries if e.kind == "operator"]
    assert ops == ["retry step 'Flaky step'", "skip the rest of step 'Flaky step'",
                   "skip: verify gnc_mode equals SAFE (continuing as if it passed)"]
    assert any(e.text == "Flaky step: skipped" for e in run.asrun.entries)


def test_abort_and_pause_from_another_thread(proc_file: Path) -> None:
    reh, run = _lockstep_run(proc_file, Policy(on_failure="hold"), linear_expect="SAFE")
    with reh:
        run.start()
        _wait(lambda: run.holding, "the held failure")
        run.abort()
        assert run.join(30)
    assert run.state == "aborted" and "aborted" in run.error


def test_lockstep_runs_repeat_bit_for_bit(proc_file: Path) -> None:
    out = []
    for _ in range(2):
        reh, run = _lockstep_run(proc_file, Policy())
        with reh:
            run.run()
            out.append(([(e.kind, e.text, e.obt_ns, e.ok) for e in run.asrun.entries],
                        reh.sim.spacecraft.truth()))
    assert out[0] == out[1]


def test_bad_procedures_and_parameters_are_named(tmp_path: Path, proc_file: Path) -> None:
    bad = tmp_path / "bad.py"
    bad.write_text("HEADER = {'title': 't'}\ndef main():\n    pass\n")
    with pytest.raises(ProcedureLoadError, match="HEADER misses purpose, preconditions, status"):
        load_procedure(bad)
    bad.write_text("def main(:\n")
    with pytest.raises(ProcedureLoadError, match="syntax error"):
        load_procedure(bad)
    with pytest.raises(ProcedureLoadError, match="available: .*delta_v_burn"):
        load_procedure("no_such_procedure")
    with LockstepRehearsal() as reh:
        with pytest.raises(ProcedureError, match="has no parameter"):
            ProcedureRun(proc_file, LockstepBackend(reh), params={"dv": 1})
    from groundops.api import send

    with pytest.raises(ProcedureError, match="not inside a procedure run"):
        send("PING")
