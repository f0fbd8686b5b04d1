"""``groundops proc list|show|run|validate|export`` as a user runs them, and the pacing of a
lockstep rehearsal (``--speed``)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import pytest

from groundops.archive import iter_messages
from groundops.cli import main
from groundops.lockstep import LockstepRehearsal
from groundops.proc._library import load

GROUNDOPS = [sys.executable, "-m", "groundops"]

ASK = '''
HEADER = {"title": "Ask the operator", "purpose": "test prompts", "preconditions": ["none"],
          "status": "draft", "scenario": "lunar-orbit"}
from groundops.api import branch, equals, prompt, sleep, step, verify

def main(wait_s: float = 2.0, expect: str = "NORMAL") -> None:
    step("Check mode")
    verify(equals("gnc_mode", expect))
    step("Coast")
    sleep(wait_s)
    step("Decide")
    if prompt("Go for the next step?", ["go", "hold"]) == "go":
        branch("go")
    else:
        branch("hold")
'''


@pytest.fixture
def procs(tmp_path: Path) -> Path:
    d = tmp_path / "procs"
    d.mkdir()
    (d / "ask.py").write_text(ASK)
    (d / "broken.py").write_text("HEADER = {'title': 'x'}\ndef main():\n    pass\n")
    (d / "_helper.py").write_text("X = 1\n")
    return d


def _run(args: list[str], **kw) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*GROUNDOPS, *args], capture_output=True, text=True, timeout=120, **kw)


def test_list_shows_every_procedure_and_names_the_broken_one(procs: Path, capsys):
    assert main(["proc", "list", "--dir", str(procs)]) == 1        # one does not load
    out = capsys.readouterr().out
    ask = next(ln for ln in out.splitlines() if ln.startswith("ask "))
    assert "draft" in ask and "lunar-orbit" in ask and "Ask the operator" in ask
    assert "params: wait_s=2.0, expect='NORMAL'" in out
    assert "BROKEN" in out and "HEADER misses" in out and "_helper" not in out
    assert main(["proc", "list", "--dir", str(procs), "--json"]) == 1
    data = json.loads(capsys.readouterr().out)
    assert [p["name"] for p in data["procedures"]] == ["ask"]
    assert data["procedures"][0]["params"] == {"wait_s": 2.0, "expect": "NORMAL"}
    assert [b["name"] for b in data["unloadable"]] == ["broken"]


def test_show_prints_header_and_numbered_source(procs: Path, capsys):
    assert main(["proc", "show", "ask", "--dir", str(procs)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("Ask the operator (ask)")
    assert "status      : draft" in out and "    - none" in out
    src = ASK.splitlines()
    n = next(i for i, ln in enumerate(src, 1) if "prompt(" in ln)
    assert f"{n:4d}  {src[n - 1]}" in out.splitlines()
    assert main(["proc", "show", "nope", "--dir", str(procs)]) == 2
    assert "available: ask, broken" in capsys.readouterr().err


def test_run_answers_prompts_from_the_terminal_and_exports(procs: Path, tmp_path: Path):
    arch = tmp_path / "arch"
    md = tmp_path / "asrun.md"
    # An answer that is not a choice is refused and asked again.
    r = _run(["proc", "run", "ask", "--dir", str(procs), "--param", "wait_s=3", "--seed", "2",
              "--speed", "50", "--archive", str(arch), "--export", str(md)],
             input="maybe\ngo\n")
    assert r.returncode == 0, r.stdout + r.stderr
    out = r.stdout
    assert "answer 'maybe' is not one of go, hold" in out
    assert "verify PASS: gnc_mode equals NORMAL" in out
    assert "branch: go" in out and out.rstrip().splitlines()[-3] == "completed"
    text = md.read_text()
    assert "| answer |" in text and "go" in text and "- **state**: completed" in text
    files = sorted(arch.glob("*.mcap"))
    assert len(files) == 1
    entries = [m.json() for m in iter_messages(files[0], topics=["/procedures/asrun"])]
    kinds = [e["kind"] for e in entries]
    assert kinds[0] == "start" and kinds[-1] == "end" and "prompt" in kinds
    # Coasting 3 s onboard: the entries after the sleep are 3 s later than the start.
    t = {e["kind"]: e["obt_ns"] for e in entries}
    assert t["prompt"] - t["start"] == pytest.approx(3e9, abs=0.11e9)

    # export rebuilds the same log from the archive.
    out_md = tmp_path / "export.md"
    assert main(["proc", "export", str(files[0]), "-o", str(out_md)]) == 0
    ex = out_md.read_text()
    assert "# As-run: Ask the operator" in ex and "- **state**: completed" in ex
    assert "- **branches**: go" in ex
    assert ex.count("\n| ") == text.count("\n| ")          # same rows as the run's own export
    out_html = tmp_path / "export.html"
    assert main(["proc", "export", str(files[0]), "-o", str(out_html)]) == 0
    assert out_html.read_text().startswith("<!doctype html>")
    assert main(["proc", "export", str(files[0]), "--run", "nope-1"]) == 2


def test_run_exit_code_is_1_when_the_procedure_fails(procs: Path, tmp_path: Path):
    pol = tmp_path / "policy.yaml"
    pol.write_text("answers: {'next step': hold}\n")
    r = _run(["proc", "run", "ask", "--dir", str(procs), "--param", "expect=SAFE",
              "--archive", str(tmp_path / "a"), "--policy", str(pol)])
    assert r.returncode == 1
    assert "failed: verification failed: expected gnc_mode equals SAFE" in r.stdout
    # Interactive, stdin closed at the failure's question: the run is aborted, exit 1.
    r = _run(["proc", "run", "ask", "--dir", str(procs), "--param", "expect=SAFE",
              "--archive", str(tmp_path / "b")], input="")
    assert r.returncode == 1 and "stdin closed: aborting the run" in r.stdout
    assert "aborted" in r.stdout.splitlines()[-2]


def test_validate_cli_refuses_to_approve_a_failing_procedure_and_approves_a_good_one(
        procs: Path, tmp_path: Path, capsys):
    (procs / "broken.py").unlink()
    out = tmp_path / "camp"
    # Approval needs --min-runs runs (default 20): refused before any run is flown.
    assert main(["proc", "validate", "ask", "--dir", str(procs), "--runs", "2", "--out",
                 str(out), "--approve", "--quiet"]) == 2
    assert "at least --min-runs 20 runs (got --runs 2)" in capsys.readouterr().err
    assert not out.exists()
    rc = main(["proc", "validate", "ask", "--dir", str(procs), "--runs", "2", "--seed", "1",
               "--workers", "1", "--param", "wait_s=1", "--param", "expect=SAFE", "--out",
               str(out), "--approve", "--min-runs", "2", "--quiet"])
    cap = capsys.readouterr()
    assert rc == 1
    assert "not approved: 0 of 2 runs completed" in cap.err
    assert "at step 'Check mode' line 8" in cap.out
    assert load(procs / "ask.py").header["status"] == "draft"
    assert not (procs / "reports").exists()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["totals"]["failed"] == 2 and (out / "report.md").exists()

    pol = tmp_path / "p.yaml"
    pol.write_text("answers: {'next step': hold}\n")
    rc = main(["proc", "validate", "ask", "--dir", str(procs), "--runs", "2", "--seed", "1",
               "--workers", "1", "--param", "wait_s=1", "--policy", str(pol),
               "--faults", "sun_sensors_blind@t=0.5,p=0.5", "--out", str(tmp_path / "ok"),
               "--approve", "--min-runs", "2", "--html", "--quiet"])
    cap = capsys.readouterr()
    assert rc == 0, cap.out + cap.err
    assert "PASS: 2 of 2 runs of ask completed" in cap.out and "approved:" in cap.out
    assert load(procs / "ask.py").header["status"] == "approved"
    kept = json.loads((procs / "reports" / "ask" / "summary.json").read_text())
    assert kept["branches"] == [{"name": "hold", "runs": 2, "times": 2, "completed": 2,
                                 "contingency": False}]
    assert (tmp_path / "ok" / "report.html").exists()
    assert main(["proc", "validate", "ask", "--dir", str(procs), "--runs", "1", "--out",
                 str(tmp_path / "x"), "--faults", "bogus"]) == 2
    assert "unknown fault 'bogus'" in capsys.readouterr().err


def test_pacing_keeps_sim_time_below_speed_times_wall_time():
    with LockstepRehearsal("lunar-orbit", 0) as reh:
        assert reh.speed == math.inf
        reh.speed = 20.0
        reh.advance_cycles(1)                 # the pacing anchor
        t0, w0 = reh.sim.obt_ns, time.monotonic()
        reh.advance(10.0)
        sim_s, wall_s = (reh.sim.obt_ns - t0) / 1e9, time.monotonic() - w0
    # 10 s of sim at 20x cannot take less than 0.5 s of wall time (a lower bound only: a
    # loaded machine is slower, never faster).
    assert sim_s == pytest.approx(10.0, abs=0.11)
    assert wall_s >= sim_s / 20.0 - 0.01


def test_run_step_holds_at_each_step_and_asks(procs: Path, tmp_path: Path):
    """``--step`` holds at the first step() marker; "step" (or Enter) runs to the next marker
    and holds again; "continue" runs on without holding; the answers land in the as-run log.
    "abort" at a hold ends the run aborted, exit 1."""
    r = _run(["proc", "run", "ask", "--dir", str(procs), "--param", "wait_s=1", "--step",
              "--archive", str(tmp_path / "a")], input="step\n\ncontinue\ngo\n")
    assert r.returncode == 0, r.stdout + r.stderr
    out = r.stdout
    held = [ln.split("? paused at ")[1].split(":")[0] for ln in out.splitlines()
            if "? paused at " in ln]
    src = ASK.splitlines()
    lines = {name: next(i for i, ln in enumerate(src, 1) if f'step("{name}")' in ln)
             for name in ("Check mode", "Coast", "Decide")}
    # Held at each marker's line, before the next line runs.
    assert held == [f"step 'Check mode', line {lines['Check mode']}",
                    f"step 'Coast', line {lines['Coast']}",
                    f"step 'Decide', line {lines['Decide']}"], out
    assert out.count("operator: run to the next step") == 3 and "operator: resume" in out
    assert "branch: go" in out and out.rstrip().splitlines()[-2] == "completed"
    r = _run(["proc", "run", "ask", "--dir", str(procs), "--step",
              "--archive", str(tmp_path / "b")], input="abort\n")
    assert r.returncode == 1 and "aborted" in r.stdout.splitlines()[-2], r.stdout
    assert "verify" not in r.stdout                    # held before its first verification


def test_ctrl_c_holds_a_running_procedure_and_asks(procs: Path, tmp_path: Path):
    """Ctrl-C during a coast holds the run (the rehearsal waits with it) and asks; "continue"
    finishes it. A second Ctrl-C at a hold would abort."""
    import signal

    p = subprocess.Popen([*GROUNDOPS, "proc", "run", "ask", "--dir", str(procs), "--param",
                          "wait_s=30", "--speed", "10", "--archive", str(tmp_path / "a")],
                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True,
                         # As from a terminal: a test run in a background job inherits SIGINT
                         # ignored, and Python then never raises KeyboardInterrupt.
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    assert p.stdin is not None and p.stdout is not None
    p.stdin.write("continue\ngo\n")
    p.stdin.flush()
    seen = []
    for ln in p.stdout:
        seen.append(ln)
        if "Coast" in ln:
            break
    time.sleep(0.5)
    p.send_signal(signal.SIGINT)
    rest, err = p.communicate(timeout=120)
    out = "".join(seen) + rest
    assert p.returncode == 0, out + err
    assert "interrupt: pausing the run" in out and "? paused at step 'Coast'" in out
    assert "branch: go" in out


def test_step_on_a_server_run_is_refused_with_where_to_step_it(procs: Path, capsys):
    """``--step`` holds an embedded run; a server run is stepped from the console or the API,
    and the refusal says so before anything connects."""
    assert main(["proc", "run", "ask", "--dir", str(procs), "--server", "http://127.0.0.1:9",
                 "--step"]) == 2
    assert "POST /api/runs/{id}/pause|step|resume" in capsys.readouterr().err
