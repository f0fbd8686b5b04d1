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


# -- commands: failures with stage and onboard code, time-outs, handles ---------------------------
SEND = '''
HEADER = {"title": "Send paths", "purpose": "exercise send", "preconditions": [],
          "status": "draft", "scenario": "lunar-orbit"}
from groundops.api import ProcedureCommandFailed, log, send, step


def main() -> None:
    step("Caught failure")
    try:
        send("LLRF_CHECKOUT", index=1)
    except ProcedureCommandFailed as e:
        log(f"caught stage={e.stage} code={e.code:#06x}")
    step("Handles")
    h = send("PING", wait=False)
    h.await_complete(10)
    log(f"ping ok={h.is_success()} error={h.error}")
    h2 = send("LLRF_CHECKOUT", index=1, wait=False)
    h2.await_complete(10)
    log(f"checkout ok={h2.is_success()} error={h2.error}")
    step("Uncaught failure")
    send("LLRF_CHECKOUT", index=1)
'''


def test_send_failure_names_stage_and_code_and_handles_report_without_waiting(
        tmp_path: Path) -> None:
    """LLRF_CHECKOUT in lunar orbit fails onboard (no OD state, no terrain model yet): the
    exception and the run's error name the stage and the onboard code 0x0501; wait=False
    returns a handle, logged as continuing without confirmation."""
    p = tmp_path / "send_paths.py"
    p.write_text(SEND)
    with LockstepRehearsal("lunar-orbit", 1) as reh:
        reh.advance(1.0)
        run = ProcedureRun(p, LockstepBackend(reh), policy=Policy()).run()
    logs = [e.text for e in run.asrun.entries if e.kind == "log"]
    assert "caught stage=completed code=0x0501" in logs
    assert "ping ok=True error=None" in logs
    chk = next(t for t in logs if t.startswith("checkout"))
    assert chk.startswith("checkout ok=False error=completed failed (code 0x0501)")
    cont = [e for e in run.asrun.entries if "continuing without confirmation" in e.text]
    assert [e.text for e in cont] == [
        "continuing without confirmation of PING (wait=False)",
        "continuing without confirmation of LLRF_CHECKOUT (wait=False)"]
    assert all(e.kind == "command" and e.step == "Handles" for e in cont)
    assert run.state == "failed"
    assert run.error.startswith("LLRF_CHECKOUT failed at stage 'completed' (onboard code "
                                "0x0501)")
    stage = [e for e in run.asrun.entries if e.kind == "stage" and e.step == "Uncaught failure"
             and e.ok is False]
    assert [(e.text.split(" (")[0], e.data["code"]) for e in stage] == [
        ("LLRF_CHECKOUT: completed failed", 0x0501)]
    assert run.failure["step"] == "Uncaught failure"
    assert 'send("LLRF_CHECKOUT", index=1)' in SEND.splitlines()[run.failure["line"] - 1]


def _tiny(path: Path, imports: str, body: str) -> Path:
    """A small procedure file: line 1 a draft HEADER, line 2 ``imports``, then ``body``."""
    path.write_text(f'HEADER = {{"title": "{path.stem}", "purpose": "test", '
                    f'"preconditions": [], "status": "draft"}}\n{imports}\n{body}')
    return path


def test_send_that_is_never_accepted_times_out_at_stage_accepted(tmp_path: Path) -> None:
    p = _tiny(tmp_path / "lost.py", "from groundops.api import send, step",
              'def main() -> None:\n    step("Lost command")\n    send("PING", timeout=20)\n')
    with LockstepRehearsal("lunar-orbit", 1) as reh:
        reh.advance(1.0)
        reh.ground._local_send = lambda pkt: None      # the uplink loses every TC
        run = ProcedureRun(p, LockstepBackend(reh), policy=Policy()).run()
    assert run.state == "failed"
    assert run.error.startswith("PING failed at stage 'accepted'"), run.error
    fail = next(e for e in run.asrun.entries if e.kind == "failure")
    assert fail.step == "Lost command" and fail.line == 5 and fail.file == "lost"


def test_unanswered_prompt_times_out_and_holds_the_run(tmp_path: Path) -> None:
    """Interactive (no policy): nobody answers within the prompt's 0.2 wall s, the run holds
    in failed with the PromptTimeout; skip goes on after the prompt."""
    p = _tiny(tmp_path / "ask.py", "from groundops.api import log, prompt, step",
              'def main() -> None:\n    step("Ask")\n'
              '    a = prompt("Anyone there?", ["yes"], timeout=0.2)\n'
              '    log(f"answer {a}")\n')
    with LockstepRehearsal("lunar-orbit", 1) as reh:
        reh.advance(1.0)
        run = ProcedureRun(p, LockstepBackend(reh)).start()
        _wait(lambda: run.holding, "the prompt to time out")
        assert run.state == "failed" and run.prompt_pending is None
        assert run.failure["what"] == "prompt 'Anyone there?'"
        assert run.failure["error"] == "nobody answered 'Anyone there?' within 0.2 s"
        assert run.failure["line"] == 5
        run.skip()
        assert run.join(30)
    assert run.state == "completed", run.error
    assert [e.text for e in run.asrun.entries if e.kind == "log"] == ["answer None"]


# -- procedures calling procedures: file and line in the called one ------------------------------
SUB = '''
HEADER = {"title": "Sub", "purpose": "called", "preconditions": [], "status": "draft",
          "kind": "contingency"}
from groundops.api import equals, log, step, verify


def main(expect: str = "NORMAL", crash: bool = False) -> str:
    step("Sub step")
    log("in sub")
    if crash:
        raise RuntimeError("sub crashed")
    verify(equals("gnc_mode", expect))
    return "sub done"
'''
CALLER = '''
HEADER = {"title": "Caller", "purpose": "calls sub", "preconditions": [], "status": "draft"}
from groundops.api import equals, log, step, verify
from groundops.proc._library import call


def main(expect: str = "NORMAL", crash: bool = False) -> None:
    step("Outer")
    r = call("sub", expect=expect, crash=crash)
    log(f"back: {r}")
    verify(equals("gnc_mode", "NORMAL"))
'''


def _line_of(text: str, needle: str) -> int:
    return next(i for i, ln in enumerate(text.splitlines(), 1) if needle in ln)


@pytest.fixture
def caller(tmp_path: Path) -> Path:
    (tmp_path / "sub.py").write_text(SUB)
    p = tmp_path / "caller.py"
    p.write_text(CALLER)
    return p


def test_lines_inside_a_called_procedure_are_in_its_own_file(caller: Path) -> None:
    seen: set[tuple[str, int]] = set()
    with LockstepRehearsal("lunar-orbit", 2) as reh:
        reh.advance(1.0)
        run = ProcedureRun(caller, LockstepBackend(reh), policy=Policy(), trace_lines=True)
        run.add_listener(lambda r: seen.add((r.current_file, r.current_line)))
        run.run()
    assert run.state == "completed", run.error
    by_text = {e.text: e for e in run.asrun.entries}
    sub_log = by_text["in sub"]
    assert (sub_log.file, sub_log.line, sub_log.step) == ("sub", _line_of(SUB, 'log("in sub")'),
                                                          "Sub step")
    call_e = next(e for e in run.asrun.entries if e.text.startswith("call sub"))
    assert (call_e.file, call_e.line) == ("caller", _line_of(CALLER, "call("))
    assert call_e.data["path"] == str(caller.parent / "sub.py")    # the caller's folder first
    assert call_e.data["proc_kind"] == "contingency"
    back = by_text["back: sub done"]
    assert (back.file, back.step) == ("caller", "Outer")         # the caller's step again
    assert [(s["label"], s["file"]) for s in run.steps] == [("Outer", "caller"),
                                                            ("Sub step", "sub")]
    assert set(run.files) == {"caller", "sub"}
    assert run.source_of("sub").source == SUB
    # the live line (trace) visits the called procedure's lines too
    assert ("sub", _line_of(SUB, "verify(")) in seen and ("caller", _line_of(CALLER, "log(")) \
        in seen
    md = run.export("md")
    assert f"| Sub step | sub:{_line_of(SUB, 'verify(')} | verify | PASS |" in md


def test_a_failure_in_a_called_procedure_names_its_file_and_line(caller: Path) -> None:
    with LockstepRehearsal("lunar-orbit", 2) as reh:
        reh.advance(1.0)
        run = ProcedureRun(caller, LockstepBackend(reh), policy=Policy(),
                           params={"expect": "SAFE"}).run()
        crashed = ProcedureRun(caller, LockstepBackend(reh), policy=Policy(),
                               params={"crash": True}).run()
    assert run.state == "failed"
    assert (run.failure["file"], run.failure["line"], run.failure["step"]) == (
        "sub", _line_of(SUB, "verify("), "Sub step")
    snap = run.snapshot()
    assert (snap["file"], snap["line"]) == ("sub", _line_of(SUB, "verify("))
    assert crashed.state == "failed"
    raise_line = _line_of(SUB, "raise RuntimeError")
    assert crashed.error == f"RuntimeError: sub crashed (line {raise_line} of sub)"
    assert crashed.error_where == ("sub", raise_line)


def test_call_uses_the_copy_beside_the_caller_before_the_library(tmp_path: Path) -> None:
    """A caller copied into a folder with its own delta_v_burn.py runs that copy, not the
    library's; a name found in neither folder says where it looked."""
    _tiny(tmp_path / "delta_v_burn.py", "from groundops.api import log",
          'def main(dv_mps: float = 1.0) -> None:\n    log(f"local copy {dv_mps}")\n')
    p = _tiny(tmp_path / "uses_copy.py", "from groundops.proc._library import call",
              'def main(name: str = "delta_v_burn") -> None:\n    call(name, dv_mps=2.0)\n')
    with LockstepRehearsal("lunar-orbit", 2) as reh:
        reh.advance(1.0)
        run = ProcedureRun(p, LockstepBackend(reh), policy=Policy()).run()
        missing = ProcedureRun(p, LockstepBackend(reh), policy=Policy(),
                               params={"name": "no_such_proc"}).run()
    assert run.state == "completed", run.error
    assert "local copy 2.0" in [e.text for e in run.asrun.entries]
    assert missing.state == "failed" and "no procedure 'no_such_proc'" in missing.error
