"""Procedure validation campaigns (``groundops.proc._validate``): fault specs, deterministic
draws, the report files, the evidence, parallel runs, interrupt and resume, approval.

Most campaigns fly small procedures written into ``tmp_path`` (a few onboard seconds each), so
the file stays well under a minute and a half on two cores; one flies the library's
``delta_v_burn``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from groundops.archive import iter_messages
from groundops.proc._library import default_dir, load
from groundops.proc._validate import (
    FAULT_TOPIC,
    NOMINAL_PATH,
    FaultSpec,
    approval_problems,
    approve,
    proc_seed,
    run_seeds,
    validate,
)
from groundops.proc.errors import ProcedureError

ASRUN = "/procedures/asrun"

# Checks the star sensor after a wait; a blind star sensor takes the contingency branch. The
# broken copy expects the wrong value in that branch (so only faulted runs fail there).
STAR_CHECK = '''
HEADER = {"title": "Star sensor check", "purpose": "test", "preconditions": ["NORMAL mode"],
          "status": "draft", "scenario": "lunar-orbit"}
from groundops.api import branch, equals, prompt, sleep, step, tm, verify

def main(wait_s: float = 12.0) -> None:
    step("Check mode")
    verify(equals("gnc_mode", "NORMAL"))
    step("Wait")
    sleep(wait_s)
    step("Star sensor")
    if tm("ssu_valid"):
        branch("ssu_ok")
        verify(equals("ssu_valid", True))
    else:
        branch("contingency: ssu_lost")
        verify(equals("ssu_valid", False))
    step("Go")
    prompt("Continue?", ["go", "no-go"])
'''
BLIND = "star_sensor_blind@t=2..8,p=0.5"


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / f"{name}.py"
    p.write_text(text)
    return p


def _comparable(summary: dict[str, Any]) -> dict[str, Any]:
    """The summary without what legitimately differs between two identical campaigns: wall
    times, the report folder and archive file names (they carry the wall clock and pid)."""
    s = json.loads(json.dumps(summary))
    s.pop("timing")
    s.pop("out_dir")
    for r in s["runs"]:
        r.pop("timing")
        r.pop("mcap")
    for f in s["failures"]:
        f.pop("mcap")
    return s


# -- fault specs ---------------------------------------------------------------------------------
def test_fault_spec_grammar_and_draws():
    s = FaultSpec.parse("thruster_failed_off:index=0..15@t=300..900,p=0.5")
    assert (s.fault, s.p) == ("thruster_failed_off", 0.5)
    rng = np.random.default_rng(0)
    draws = [s.draw(rng) for _ in range(2000)]
    got = [d for d in draws if d is not None]
    # p = 0.5: the count is binomial(2000, 0.5), sd 22; 5 sd either side.
    assert 1000 - 112 < len(got) < 1000 + 112
    idx = [d["params"]["index"] for d in got]
    assert set(idx) == set(range(16))            # inclusive integer range, every value drawn
    t = [d["t_s"] for d in got]
    assert 300.0 <= min(t) and max(t) <= 900.0 and max(t) - min(t) > 500.0

    c = FaultSpec.parse("rate_spike:axis=x|y|z,delta_dps=-2.0..2.0")
    d = c.draw(np.random.default_rng(1))
    assert d["params"]["axis"] in ("x", "y", "z") and -2.0 <= d["params"]["delta_dps"] <= 2.0
    assert isinstance(d["params"]["delta_dps"], float) and d["t_s"] == 0.0
    assert FaultSpec.parse("llrf_failed:index=1@t=300").draw(np.random.default_rng(2)) == {
        "spec": "llrf_failed:index=1@t=300", "fault": "llrf_failed", "params": {"index": 1},
        "t_s": 300.0}


@pytest.mark.parametrize("bad, says", [
    ("no_such_fault", "unknown fault"),
    ("llrf_failed:index", "KEY=VALUE"),
    ("llrf_failed:index=3..1", "below the low end"),
    ("llrf_failed:index=1@q=2", "only t="),
    ("llrf_failed:index=1@p=1.5", "probability"),
    ("llrf_failed:index=1@t=-5", "onboard seconds"),
])
def test_bad_fault_specs_are_named(bad: str, says: str):
    with pytest.raises(ProcedureError, match=says):
        FaultSpec.parse(bad)


def test_run_seeds_depend_on_seed_and_index_only():
    a, ra = run_seeds(5, 3, 2)
    b, rb = run_seeds(5, 3, 2)
    assert a == b and ra[0].random() == rb[0].random()
    assert len({run_seeds(5, i, 0)[0] for i in range(50)}) == 50
    assert run_seeds(6, 3, 0)[0] != a


def test_a_drawn_fault_the_sim_refuses_stops_the_campaign_before_it_starts(tmp_path: Path):
    p = _write(tmp_path, "star_check", STAR_CHECK)
    with pytest.raises(ProcedureError, match=r"index must be an integer 1\.\.2"):
        validate(p, runs=2, faults=["llrf_failed:index=3"], workers=1, out=tmp_path / "o")
    assert not (tmp_path / "o" / "runs").exists()


# -- campaigns -----------------------------------------------------------------------------------
def test_delta_v_burn_campaign_writes_the_documented_files(tmp_path: Path):
    res = validate("delta_v_burn", runs=2, seed=3, workers=2, out=tmp_path / "c",
                   faults=["thruster_failed_off:index=0..15@t=0..200,p=0.5"], html_report=True)
    s = res.summary
    assert res.ok, s["failures"]
    for f in ("summary.json", "report.md", "report.html"):
        assert (tmp_path / "c" / f).is_file()
    assert json.loads((tmp_path / "c" / "summary.json").read_text())["totals"] == s["totals"]
    labels = [x["label"] for x in s["steps"]]
    assert labels == ["Check preconditions", "Configure the sequencer", "Arm for ignition",
                      "Burn", "Verify the cut-off and the return to Sun pointing"]
    assert all(x["reached"] == x["passed"] == 2 for x in s["steps"])
    for r in s["runs"]:
        run_dir = tmp_path / "c" / "runs" / f"{r['index']:04d}"
        assert (run_dir / "result.json").is_file() and (run_dir / "asrun.md").is_file()
        assert (tmp_path / "c" / r["mcap"]).is_file()
        # The burn took the lead time plus the burn: at least 300 s onboard.
        assert r["obt_s"] > 300.0
    md = (tmp_path / "c" / "report.md").read_text()
    assert "Verdict: PASS" in md and "| 1 | Check preconditions | 2 | 2 | 0 | 100 % |" in md


def test_same_seed_same_summary_whatever_the_workers(tmp_path: Path):
    p = _write(tmp_path, "star_check", STAR_CHECK)
    kw: dict[str, Any] = dict(runs=3, seed=11, faults=[BLIND], params={"wait_s": 9.0})
    a = validate(p, workers=1, out=tmp_path / "a", **kw)      # in this process
    c = validate(p, workers=2, out=tmp_path / "c", **kw)      # two spawned workers
    assert c.summary["timing"]["workers"] == 2
    assert _comparable(a.summary) == _comparable(c.summary)
    assert {r["state"] for r in a.summary["runs"]} == {"completed"}
    assert any(r["faults"] for r in a.summary["runs"])          # the fault was drawn and hit
    # Per-run results on disk agree too (minus wall time and file names).
    for i in range(3):
        ra, rc = (json.loads((tmp_path / x / "runs" / f"{i:04d}" / "result.json").read_text())
                  for x in ("a", "c"))
        for r in (ra, rc):
            r.pop("timing"), r.pop("mcap")
        assert ra == rc
    # Another seed draws other scenario seeds.
    d = validate(p, workers=1, out=tmp_path / "d", **(kw | {"seed": 12, "runs": 2}))
    assert [r["seed"] for r in d.summary["runs"]] != [r["seed"] for r in a.summary["runs"]][:2]


def test_a_fault_that_breaks_a_step_is_named_with_its_step_branch_and_evidence(tmp_path: Path):
    broken = STAR_CHECK.replace('verify(equals("ssu_valid", False))',
                                'verify(equals("ssu_valid", True))')   # the deliberate bug
    p = _write(tmp_path, "star_check_broken", broken)
    bug_line = [i for i, ln in enumerate(broken.splitlines(), 1)
                if 'verify(equals("ssu_valid", True))' in ln][-1]
    res = validate(p, runs=6, seed=2, faults=[BLIND], workers=1, out=tmp_path / "o")
    s = res.summary
    faulted = [r for r in s["runs"] if r["faults"]]
    nominal = [r for r in s["runs"] if not r["faults"]]
    assert faulted and nominal                      # p = 0.5 gave both kinds with this seed
    assert {r["state"] for r in nominal} == {"completed"}
    assert {r["state"] for r in faulted} == {"failed"}
    assert len(s["failures"]) == len(faulted)
    for f in s["failures"]:
        assert f["step"] == "Star sensor" and f["branch"] == "contingency: ssu_lost"
        assert f["line"] == bug_line
        assert "ssu_valid = False" in f["error"]
        assert f["faults"] and f["faults"][0].startswith("star_sensor_blind()")
        mcap = res.out / f["mcap"]
        asrun = [m.json() for m in iter_messages(mcap, topics=[ASRUN])]
        assert asrun and {e["run_id"] for e in asrun} == {f"star_check_broken-{f['index']:04d}"}
        assert [e for e in asrun if e["kind"] == "failure"][0]["step"] == "Star sensor"
        assert any(e["kind"] == "log" and "campaign fault injected" in e["text"] for e in asrun)
        faults = [m.json() for m in iter_messages(mcap, topics=[FAULT_TOPIC])]
        assert [x["fault"] for x in faults] == ["star_sensor_blind"]
        # Injected at the first FSW cycle (0.1 s) at or after the drawn time.
        assert 0.0 <= faults[0]["injected_at_s"] - faults[0]["t_s"] < 0.1 + 1e-9
    steps = {x["label"]: x for x in s["steps"]}
    assert steps["Star sensor"]["reached"] == 6
    assert steps["Star sensor"]["failed"] == len(faulted)
    assert steps["Go"]["reached"] == len(nominal)
    branches = {b["name"]: b for b in s["branches"]}
    assert branches["contingency: ssu_lost"]["runs"] == len(faulted)
    assert branches["contingency: ssu_lost"]["completed"] == 0
    assert branches["ssu_ok"]["completed"] == len(nominal)
    assert [c["name"] for c in s["contingencies"]] == ["contingency: ssu_lost"]
    md = (res.out / "report.md").read_text()
    assert "Verdict: FAIL" in md
    row = next(ln for ln in md.splitlines() if ln.startswith(f"| {s['failures'][0]['index']} |")
               and "contingency: ssu_lost" in ln and "Star sensor" in ln)
    assert s["failures"][0]["mcap"] in row


def test_broken_copy_of_a_library_procedure_is_named(tmp_path: Path):
    src = (default_dir() / "delta_v_burn.py").read_text()
    assert 'near("dv_cmd_mps", dv_mps, 1e-3)' in src
    broken = src.replace('near("dv_cmd_mps", dv_mps, 1e-3)',
                         'near("dv_cmd_mps", dv_mps + 0.5, 1e-3)')      # the deliberate bug
    p = _write(tmp_path, "delta_v_burn_broken", broken)
    res = validate(p, runs=2, seed=1, workers=1, out=tmp_path / "o")
    assert not res.ok
    for f in res.summary["failures"]:
        assert f["step"] == "Configure the sequencer" and f["state"] == "failed"
        assert "dv_cmd_mps" in f["error"] and "timed out" in f["error"]
        assert f["line"] == next(i for i, ln in enumerate(broken.splitlines(), 1)
                                 if "dv_mps + 0.5" in ln)
    steps = {x["label"]: x for x in res.summary["steps"]}
    assert steps["Check preconditions"]["passed"] == 2
    assert steps["Configure the sequencer"]["failed"] == 2 and "Burn" not in steps


def test_interrupted_campaign_keeps_finished_runs_and_resumes(tmp_path: Path):
    p = _write(tmp_path, "star_check", STAR_CHECK)
    kw: dict[str, Any] = dict(runs=3, seed=4, params={"wait_s": 3.0}, workers=1)
    seen: list[int] = []

    def stop_after_first(r: dict[str, Any]) -> None:
        seen.append(r["index"])
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        validate(p, out=tmp_path / "o", on_result=stop_after_first, **kw)
    partial = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert partial["totals"]["interrupted"] and partial["totals"]["finished"] == 1
    assert "INCOMPLETE" in (tmp_path / "o" / "report.md").read_text()
    resumed = validate(p, out=tmp_path / "o", resume=True, **kw)
    assert resumed.ok and resumed.summary["timing"]["runs_run"] == 2
    fresh = validate(p, out=tmp_path / "f", **kw)
    assert _comparable(resumed.summary) == _comparable(fresh.summary)


def test_only_replays_the_same_run(tmp_path: Path):
    p = _write(tmp_path, "star_check", STAR_CHECK)
    kw: dict[str, Any] = dict(seed=9, faults=[BLIND], params={"wait_s": 10.0}, workers=1)
    full = validate(p, runs=3, out=tmp_path / "full", **kw)
    one = validate(p, runs=3, only=[2], out=tmp_path / "one", **kw)
    a = _comparable(full.summary)["runs"][2]
    b = _comparable(one.summary)["runs"][0]
    assert a == b
    with pytest.raises(ProcedureError, match="--only"):
        approve(one)


def test_approve_refuses_failures_and_approves_a_passing_copy(tmp_path: Path):
    p = _write(tmp_path, "star_check", STAR_CHECK)
    # A policy that has no answer to the prompt and says abort: every run ends at "Go".
    aborting = validate(p, runs=2, seed=0, out=tmp_path / "abort", workers=1,
                        params={"wait_s": 3.0}, policy={"default": "abort"})
    assert not aborting.ok
    assert {f["state"] for f in aborting.failures} == {"aborted"}
    assert {f["step"] for f in aborting.failures} == {"Go"}
    with pytest.raises(ProcedureError, match="not approved: 0 of 2 runs completed"):
        approve(aborting, min_runs=2)
    assert load(p).header["status"] == "draft"
    assert not (tmp_path / "reports").exists()

    # Every run blinded from t = 1 s takes the contingency branch, which passes; the policy
    # answers the prompt.
    good = validate(p, runs=2, seed=0, out=tmp_path / "good", workers=1,
                    faults=["star_sensor_blind@t=1"], params={"wait_s": 3.0},
                    policy={"answers": {"continue": "no-go"}})
    assert good.ok
    with pytest.raises(ProcedureError, match="had 2 run.*needs at least 20"):
        approve(good)                   # the default minimum
    dest = approve(good, min_runs=2)
    assert dest == tmp_path / "reports" / "star_check"
    assert load(p).header["status"] == "approved"
    kept = json.loads((dest / "summary.json").read_text())
    assert kept["totals"]["completed"] == 2 and (dest / "report.md").is_file()
    assert kept["procedure"]["called"] == []
    assert approval_problems(p) == []       # the status rewrite does not count as a change
    assert kept["paths"] == [{"path": ["contingency: ssu_lost"], "runs": 2, "completed": 2}]
    assert kept["faults"] == [{"spec": "star_sensor_blind@t=1", "drawn": 2, "injected": 2,
                               "completed": 2}]
    asrun = (tmp_path / "good" / "runs" / "0000" / "asrun.md").read_text()
    assert "no-go (policy)" in asrun


def test_unattended_campaign_refuses_a_holding_policy(tmp_path: Path):
    p = _write(tmp_path, "star_check", STAR_CHECK)
    with pytest.raises(ProcedureError, match="unattended"):
        validate(p, runs=1, out=tmp_path / "o", policy={"on_failure": "hold"})
    with pytest.raises(ProcedureError, match="no parameter"):
        validate(p, runs=1, out=tmp_path / "o", params={"nope": 1})


def test_nominal_path_name(tmp_path: Path):
    p = _write(tmp_path, "plain", STAR_CHECK.replace('branch("ssu_ok")', 'pass'))
    res = validate(p, runs=1, seed=0, params={"wait_s": 1.0}, workers=1, out=tmp_path / "o")
    assert res.summary["paths"] == [{"path": [NOMINAL_PATH], "runs": 1, "completed": 1}]


RECOVER_SSU = '''
HEADER = {"title": "Recover SSU", "purpose": "test", "preconditions": [], "status": "draft",
          "kind": "contingency"}
from groundops.api import log, step

def main() -> None:
    step("Recover")
    log("recovering")
'''
ANNOUNCE = '''
HEADER = {"title": "Announce", "purpose": "test", "preconditions": [], "status": "draft"}
from groundops.api import equals, log, verify

def main() -> None:
    log("announcing")
    verify(equals("gnc_mode", "NORMAL"))
'''
# STAR_CHECK calling the contingency recover_ssu in its contingency branch and the nominal
# announce before its prompt, both by name (found beside it).
CALLER = STAR_CHECK.replace(
    'verify(equals("ssu_valid", False))',
    'verify(equals("ssu_valid", False))\n        call("recover_ssu")').replace(
    'step("Go")', 'step("Go")\n    call("announce")').replace(
    "from groundops.api import", "from groundops.proc._library import call\n"
    "from groundops.api import")


def test_calls_of_contingency_procedures_are_contingency_paths_and_approval_hashes_them(
        tmp_path: Path):
    sub = _write(tmp_path, "recover_ssu", RECOVER_SSU)
    ann = _write(tmp_path, "announce", ANNOUNCE)
    p = _write(tmp_path, "star_check_call", CALLER)
    res = validate(p, runs=3, seed=6, faults=["star_sensor_blind@t=1,p=0.5"],
                   params={"wait_s": 3.0}, workers=1, out=tmp_path / "o")
    s = res.summary
    assert res.ok, s["failures"]
    n_fault = sum(1 for r in s["runs"] if r["faults"])
    assert n_fault == 2                 # seed 6 draws the fault for runs 0 and 1
    assert s["contingencies"] == [
        {"name": "call recover_ssu", "kind": "procedure", "runs": n_fault, "times": n_fault,
         "completed": n_fault},
        {"name": "contingency: ssu_lost", "kind": "branch", "runs": n_fault, "times": n_fault,
         "completed": n_fault}]
    # A nominal procedure's call is a procedure call, not a contingency path.
    assert s["procedure_calls"] == [{"name": "call announce", "kind": "procedure", "runs": 3,
                                     "times": 3, "completed": 3}]
    md = (res.out / "report.md").read_text()
    contingency_md = md.split("## Contingency paths")[1].split("## Procedure calls")[0]
    assert "call recover_ssu" in contingency_md and "announce" not in contingency_md
    assert "- call announce: 3 run(s)" in md.split("## Procedure calls")[1]
    paths = {tuple(x["path"]): x["runs"] for x in s["paths"]}
    assert paths == {("contingency: ssu_lost", "call recover_ssu", "call announce"): n_fault,
                     ("ssu_ok", "call announce"): 3 - n_fault}
    # The called procedure's step shows among the caller's steps.
    assert {x["label"]: x["reached"] for x in s["steps"]}["Recover"] == n_fault

    # Approval: the called files' SHA-256 are kept; a change to one refuses or revokes it.
    called = {c["name"]: c for c in s["procedure"]["called"]}
    assert set(called) == {"recover_ssu", "announce"}
    assert called["announce"]["path"] == "announce.py"          # beside the procedure
    with pytest.raises(ProcedureError, match="needs at least 4"):
        approve(res, min_runs=4)
    ann.write_text(ANNOUNCE + "# edited\n")
    with pytest.raises(ProcedureError, match=r"announce\.py \(called\) changed"):
        approve(res, min_runs=3)
    ann.write_text(ANNOUNCE)
    dest = approve(res, min_runs=3)
    kept = json.loads((dest / "summary.json").read_text())
    assert kept["procedure"]["called"] == s["procedure"]["called"]
    assert approval_problems(p) == []
    sub.write_text(RECOVER_SSU.replace("recovering", "recovering again"))
    assert approval_problems(p) == [f"{sub} (called) changed"]
    # A copy of a called procedure in another folder is not what was validated either.
    assert approval_problems(tmp_path / "announce.py") == [
        f"no kept report {tmp_path / 'reports' / 'announce' / 'summary.json'}: run groundops "
        "proc validate announce --approve"]


def test_a_failure_inside_a_called_procedure_names_its_file_and_line(tmp_path: Path):
    broken = ANNOUNCE.replace('equals("gnc_mode", "NORMAL")', 'equals("gnc_mode", "SAFE")')
    bad = _write(tmp_path, "announce", broken)
    p = _write(tmp_path, "star_check_call", CALLER)
    res = validate(p, runs=1, seed=6, params={"wait_s": 1.0}, workers=1, out=tmp_path / "o")
    (f,) = res.summary["failures"]
    assert (f["file"], f["path"], f["step"]) == ("announce", str(bad), "Go")
    assert f["line"] == next(i for i, ln in enumerate(broken.splitlines(), 1) if "SAFE" in ln)
    row = next(ln for ln in (res.out / "report.md").read_text().splitlines()
               if ln.startswith("| 0 |") and "Go" in ln)
    assert f"| announce:{f['line']} |" in row


OD_PROBE = '''
HEADER = {"title": "OD probe", "purpose": "test", "preconditions": [], "status": "draft"}
from groundops.api import log, od_state

def main(seed: int | None = None, tag: int = 0) -> None:
    od = od_state(seed)
    log(f"od x {od.r_I_m[0]:.3f} tag {tag}")
'''


def test_each_campaign_run_draws_its_own_od_error(tmp_path: Path):
    """``seed=None`` (od_state's default): the run's procedure seed, one per run, independent
    of the scenario seed; ``@run`` hands the same seed to any parameter."""
    p = _write(tmp_path, "od_probe", OD_PROBE)
    res = validate(p, runs=2, seed=5, params={"tag": "@run"}, workers=1, out=tmp_path / "o")
    assert res.ok, res.summary["failures"]
    seeds = [proc_seed(5, i) for i in range(2)]
    assert seeds[0] != seeds[1] and seeds[0] != run_seeds(5, 0, 0)[0]
    for i, ps in enumerate(seeds):
        md = (res.out / "runs" / f"{i:04d}" / "asrun.md").read_text()
        assert f"OD error draw of seed {ps} (the run's seed)" in md
        assert f"tag {ps} |" in md
        task = json.loads((res.out / "runs" / f"{i:04d}" / "result.json").read_text())["task"]
        assert task["params"] == {"tag": ps} and task["proc_seed"] == ps
    assert res.summary["campaign"]["params"] == {"tag": "@run"}     # as given, for replays


def test_broken_copy_of_descent_monitoring_beside_a_landing_copy_is_named(tmp_path: Path):
    """The must-show case, shortened to one run: copies of landing and of a deliberately broken
    descent_monitoring side by side in a folder (landing calls the copy beside it, by name); an
    LLRF 1 failure drawn in Braking sends the descent into its llrf_switch contingency, after
    which the broken line fails. The report names the branch, the step and the broken line of
    the broken file. About 20-30 s of CPU (the run ends in Braking)."""
    lib = default_dir()
    src = (lib / "descent_monitoring.py").read_text()
    good = "    switch(failed_index=failed)\n"
    assert src.count(good) == 1
    bug = '    verify(equals("llrf_active", failed))   # DELIBERATE BUG: expects the failed unit\n'
    broken = src.replace(good, good + bug)
    bad = _write(tmp_path, "descent_monitoring", broken)
    landing = _write(tmp_path, "landing", (lib / "landing.py").read_text())
    res = validate(landing, runs=1, seed=1, workers=1, out=tmp_path / "o",
                   faults=["llrf_failed:index=1@t=800..1000"])
    assert not res.ok
    (f,) = res.summary["failures"]
    assert f["state"] == "failed" and f["branch"] == "llrf_switch"
    assert (f["file"], f["path"]) == ("descent_monitoring", str(bad))
    assert f["line"] == broken.splitlines().index(bug.rstrip("\n")) + 1
    assert f["step"] == "Monitor Braking"       # the monitoring's step, llrf_switch returned
    assert "expected llrf_active equals 1" in f["error"] and "llrf_active = 2" in f["error"]
    assert f["faults"] and f["faults"][0].startswith("llrf_failed(index=1)")
    s = res.summary
    # llrf_switch (the library's: not beside the copies) ran as a contingency path.
    assert [c["name"] for c in s["contingencies"]] == ["call llrf_switch"]
    assert {c["name"] for c in s["procedure_calls"]} == {"call pre_descent",
                                                         "call descent_monitoring"}
    files = {c["name"]: c["path"] for c in s["procedure"]["called"]}
    assert files["descent_monitoring"] == "descent_monitoring.py"
    assert files["llrf_switch"] == str(lib / "llrf_switch.py")
    row = next(ln for ln in (res.out / "report.md").read_text().splitlines()
               if ln.startswith("| 0 |") and "llrf_switch" in ln)
    assert f"| descent_monitoring:{f['line']} | llrf_switch |" in row
