"""Procedures run by the server against the live sim (HTTP API): prompts answered through the
API, command authority held by the run, failures held for retry / skip, pause, step and abort,
the as-run log in Markdown and in the archive."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from tests.conftest import wait_for

pytestmark = pytest.mark.timeout(300)

PROMPT_PROC = '''
HEADER = {"title": "Test: ping, ask, check", "purpose": "server test",
          "preconditions": ["link up"], "status": "draft", "scenario": "lunar-orbit"}

from groundops.api import branch, equals, prompt, send, sleep, step, verify


def main(expect_mode: str = "NORMAL") -> None:
    step("Ping")
    send("PING")
    step("Ask")
    answer = prompt("Go for the mode check?", ["go", "no-go"])
    if answer == "no-go":
        branch("no-go")
        return
    step("Check")
    verify(equals("gnc_mode", expect_mode))
    step("Hold")
    sleep(1.0)
'''

SLEEP_PROC = '''
HEADER = {"title": "Test: steps and sleeps", "purpose": "server test",
          "preconditions": [], "status": "draft", "scenario": "lunar-orbit"}

from groundops.api import log, sleep, step


def main() -> None:
    step("A")
    for _ in range(30):
        sleep(0.2)
    step("B")
    log("in B")
    for _ in range(30):
        sleep(0.2)
    step("C")
'''


@pytest.fixture(scope="module")
def procs(rehearsal) -> Path:
    d = rehearsal.procedures_dir
    (d / "tp_prompt.py").write_text(PROMPT_PROC)
    (d / "tp_sleep.py").write_text(SLEEP_PROC)
    return d


def _run(c, rid):
    return c.get(f"/api/runs/{rid}").json()


def _wait_run(c, rid, pred, what, timeout=60.0):
    return wait_for(lambda: (lambda r: r if pred(r) else None)(_run(c, rid)), timeout, what,
                    interval=0.05)


def test_library_is_listed_with_headers(rehearsal, procs):
    with rehearsal.client("view") as c:
        lib = {p["name"]: p for p in c.get("/api/procedures").json()}
        assert {"delta_v_burn", "tp_prompt", "tp_sleep"} <= set(lib)
        d = lib["delta_v_burn"]
        assert d["title"] == "Delta-V burn" and d["status"] in ("draft", "approved")
        assert d["preconditions"] and d["params"]["dv_mps"] == 1.0
        src = c.get("/api/procedures/tp_prompt").json()["source"]
        assert 'prompt("Go for the mode check?"' in src
        assert c.get("/api/procedures/nope").status_code == 404
    with rehearsal.client("view") as c:
        r = c.post("/api/procedures/tp_prompt/run", json={})
        assert r.status_code == 403      # a viewer cannot start procedures


def test_prompt_answered_over_http_and_authority_held_by_the_run(rehearsal, procs):
    with rehearsal.client("op") as op, rehearsal.client("op2") as op2, \
            rehearsal.client("fd1") as fd:
        r = op.post("/api/procedures/tp_prompt/run", json={"params": {}})
        assert r.status_code == 201, r.text
        rid = r.json()["id"]
        run = _wait_run(op, rid, lambda x: x["prompt"] is not None, "the prompt")
        assert run["state"] == "waiting" and run["step"] == "Ask"
        assert run["prompt"]["choices"] == ["go", "no-go"]
        # the run holds command authority: another operator is refused, a flight director not
        auth = op.get("/api/authority").json()["holder"]
        assert auth["kind"] == "procedure" and auth["name"] == rid and auth["user"] == "op"
        r2 = op2.post("/api/commands", json={"name": "PING", "args": {}})
        assert r2.status_code == 409 and "consent" in r2.json()["detail"]
        assert fd.post("/api/commands", json={"name": "PING", "args": {}}).status_code == 201
        # the holder consents: now op2 may command
        assert op.post("/api/authority/consent", json={"user": "op2"}).status_code == 200
        assert op2.post("/api/commands", json={"name": "PING", "args": {}}).status_code == 201
        # one procedure at a time
        assert op2.post("/api/procedures/tp_sleep/run", json={}).status_code == 409
        assert op.post(f"/api/runs/{rid}/answer", json={"answer": "maybe"}).status_code == 409
        assert op.post(f"/api/runs/{rid}/answer", json={"answer": "go"}).status_code == 200
        run = _wait_run(op, rid, lambda x: x["state"] in ("completed", "failed", "aborted"),
                        "the run to end")
        assert run["state"] == "completed", run
        assert [s["label"] for s in run["steps"]] == ["Ping", "Ask", "Check", "Hold"]
        assert op.get("/api/authority").json()["holder"] is None
        md = op.get(f"/api/runs/{rid}/asrun?format=md").text
        assert "Go for the mode check?" in md and "| answer |" in md
        assert "gnc_mode equals NORMAL" in md and "PASS" in md
        entries = op.get(f"/api/runs/{rid}/asrun").json()
        kinds = [e["kind"] for e in entries]
        for k in ("start", "step", "command", "stage", "prompt", "answer", "verify", "end"):
            assert k in kinds, kinds
        verify_e = next(e for e in entries if e["kind"] == "verify")
        assert verify_e["data"]["observed"] == {"gnc_mode": "NORMAL"}
        assert all(e["obt_ns"] for e in entries if e["kind"] in ("verify", "answer"))
        html = op.get(f"/api/runs/{rid}/asrun?format=html").text
        assert html.startswith("<!doctype html>") and "Go for the mode check?" in html


def test_failed_verification_is_held_then_retried_and_skipped(rehearsal, procs):
    with rehearsal.client("op") as op, rehearsal.client("op2") as op2:
        rid = op.post("/api/procedures/tp_prompt/run",
                      json={"params": {"expect_mode": "SAFE"}}).json()["id"]
        _wait_run(op, rid, lambda x: x["prompt"] is not None, "the prompt")
        op.post(f"/api/runs/{rid}/answer", json={"answer": "go"})
        run = _wait_run(op, rid, lambda x: x["state"] == "failed", "the held failure")
        assert run["failure"]["step"] == "Check"
        assert "gnc_mode equals SAFE" in run["failure"]["error"]
        assert "NORMAL" in run["failure"]["error"]            # the value seen
        # someone else's run: op2 may not decide for it
        assert op2.post(f"/api/runs/{rid}/retry").status_code == 403
        assert op.post(f"/api/runs/{rid}/retry").status_code == 200
        run = _wait_run(op, rid, lambda x: x["state"] == "failed", "the failure again")
        assert op.post(f"/api/runs/{rid}/skip").status_code == 200
        run = _wait_run(op, rid, lambda x: x["state"] == "completed", "completion after skip")
        entries = op.get(f"/api/runs/{rid}/asrun").json()
        texts = [e["text"] for e in entries if e["kind"] in ("failure", "operator")]
        assert sum("verification failed" in t for t in texts) == 2
        assert any(t.startswith("retry") for t in texts) and any(t.startswith("skip")
                                                                  for t in texts)


def test_pause_step_resume_and_abort(rehearsal, procs):
    with rehearsal.client("op") as op, rehearsal.client("fd1") as fd:
        rid = op.post("/api/procedures/tp_sleep/run", json={}).json()["id"]
        _wait_run(op, rid, lambda x: x["step"] == "A", "step A")
        assert op.post(f"/api/runs/{rid}/pause").status_code == 200
        run = _wait_run(op, rid, lambda x: x["state"] == "paused", "paused")
        line = run["line"]
        src = Path(procs / "tp_sleep.py").read_text().splitlines()
        assert "sleep(0.2)" in src[line - 1] or "for _ in range" in src[line - 1], line
        time.sleep(1.0)
        assert _run(op, rid)["state"] == "paused" and _run(op, rid)["line"] == line
        # step: run to the next step marker, pause there
        assert op.post(f"/api/runs/{rid}/step").status_code == 200
        run = _wait_run(op, rid, lambda x: x["state"] == "paused" and x["step"] == "B",
                        "paused at step B", timeout=60)
        assert op.post(f"/api/runs/{rid}/resume").status_code == 200
        _wait_run(op, rid, lambda x: x["state"] in ("running", "waiting"), "running again")
        # a flight director may abort someone else's run
        assert fd.post(f"/api/runs/{rid}/abort").status_code == 200
        run = _wait_run(op, rid, lambda x: x["state"] == "aborted", "aborted")
        assert run["step"] == "B" and "aborted" in run["error"]
        assert op.get("/api/authority").json()["holder"] is None
        assert op.post(f"/api/runs/{rid}/resume").status_code == 409   # it has ended


def test_as_run_entries_are_archived(rehearsal, procs):
    from groundops.archive import iter_messages, session_files

    g = rehearsal.ground()
    assert g.archive is not None
    g.archive.flush() if hasattr(g.archive, "flush") else time.sleep(1.5)
    time.sleep(1.0)
    msgs = [m.json() for m in iter_messages(session_files(rehearsal.archive_dir),
                                            topics=["/procedures/asrun"])]
    runs = {m["run_id"] for m in msgs}
    assert len(runs) >= 3
    assert any(m["kind"] == "answer" and m["data"]["answer"] == "go" for m in msgs)
    auth = [m.json() for m in iter_messages(session_files(rehearsal.archive_dir),
                                            topics=["/authority"])]
    assert any(a["action"] == "procedure_start" for a in auth)
    assert any(a["action"] == "consent" and a["by"] == "op" for a in auth)


def test_run_on_server_from_the_terminal_client(rehearsal, procs):
    """``groundops proc run NAME --server URL``'s client: starts the run, prints the as-run
    entries, answers the prompt from its input, returns the final snapshot."""
    import io

    from groundops.proc._remote import run_on_server
    from tests.conftest import PASSWORD

    out = io.StringIO()
    questions = []

    def ask(q):
        questions.append(q)
        return "go"

    snap = run_on_server(rehearsal.base_url, "op", PASSWORD, "tp_prompt", {}, out=out, ask=ask)
    assert snap["state"] == "completed", snap
    assert questions == ["Go for the mode check? [go/no-go] "]
    text = out.getvalue()
    assert "verify   PASS [Check] gnc_mode equals NORMAL" in text
    from groundops.proc.errors import ProcedureError

    with pytest.raises(ProcedureError, match="refused to run nope"):
        run_on_server(rehearsal.base_url, "op", PASSWORD, "nope", {}, out=out, ask=ask)
    with pytest.raises(ProcedureError, match="login as op refused"):
        run_on_server(rehearsal.base_url, "op", "wrong", "tp_prompt", {}, out=out, ask=ask)


CALLED_PROC = '''
HEADER = {"title": "Test: called", "purpose": "server test", "preconditions": [],
          "status": "draft", "kind": "contingency"}

from groundops.api import prompt, step


def main() -> str:
    step("Inside")
    return prompt("Inside the called procedure?", ["yes"])
'''


def test_a_run_inside_a_called_procedure_shows_its_file_line_and_source(rehearsal, procs):
    """The caller finds tp_called in the server's procedures folder (beside it); while the
    called procedure waits, the run's file and line are the called procedure's, and its
    source is served for the console."""
    (procs / "tp_called.py").write_text(CALLED_PROC)
    (procs / "tp_caller.py").write_text(
        'HEADER = {"title": "Test: caller", "purpose": "server test", "preconditions": [], '
        '"status": "draft"}\nfrom groundops.api import log, step\n'
        'from groundops.proc._library import call\n\n'
        'def main() -> None:\n    step("Outer")\n    log(call("tp_called"))\n')
    prompt_line = CALLED_PROC.splitlines().index(
        '    return prompt("Inside the called procedure?", ["yes"])') + 1
    with rehearsal.client("op") as op:
        rid = op.post("/api/procedures/tp_caller/run", json={}).json()["id"]
        run = _wait_run(op, rid, lambda x: x["prompt"] is not None, "the called prompt")
        assert (run["procedure"], run["file"], run["line"]) == ("tp_caller", "tp_called",
                                                                prompt_line)
        assert run["files"] == ["tp_caller", "tp_called"]
        assert run["steps"][-1] == {"label": "Inside", "file": "tp_called",
                                    "line": prompt_line - 1}
        src = op.get(f"/api/runs/{rid}/source", params={"file": "tp_called"}).json()
        assert src["source"] == CALLED_PROC and src["kind"] == "contingency"
        assert op.get(f"/api/runs/{rid}/source", params={"file": "tp_prompt"}).status_code \
            == 404                      # only files this run loaded
        assert op.post(f"/api/runs/{rid}/answer", json={"answer": "yes"}).status_code == 200
        run = _wait_run(op, rid, lambda x: x["done"], "the run to end")
        assert run["state"] == "completed", run
        assert (run["file"], run["step"]) == ("tp_caller", "Outer")
