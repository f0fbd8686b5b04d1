"""``groundops proc run NAME --server URL``: start a procedure on a ground server and follow it
from the terminal (as-run entries as they come, prompts answered on stdin, Ctrl-C aborts)."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import Any, TextIO

import httpx

from .errors import ProcedureError


def _fmt(e: dict[str, Any]) -> str:
    res = "" if e.get("ok") is None else (" PASS" if e["ok"] else " FAIL")
    step = f"[{e['step']}] " if e.get("step") else ""
    return f"{e['seq']:4d} {e['kind']:<8}{res} {step}{e['text']}"


def run_on_server(base_url: str, username: str, password: str, name: str,
                  params: dict[str, Any], *, out: TextIO = sys.stdout,
                  ask: Callable[[str], str] = input, poll_s: float = 0.2) -> dict[str, Any]:
    """Start ``name`` on the server and follow it to its end.

    Args:
        base_url: Server URL (``http://127.0.0.1:8000``).
        username, password: A user with the ``command`` right.
        name: Procedure name.
        params: Its parameters.
        out: Where as-run entries are printed.
        ask: Reads an answer to a prompt (default ``input``).
        poll_s: Polling interval, s.

    Returns:
        The final run snapshot.

    Raises:
        ProcedureError: Login refused, the server refused the run (the message is its reason).
    """
    with httpx.Client(base_url=base_url, timeout=15.0) as c:
        r = c.post("/api/login", json={"username": username, "password": password})
        if r.status_code != 200:
            raise ProcedureError(f"login as {username} refused: {r.text}")
        c.headers["Authorization"] = f"Bearer {r.json()['token']}"
        r = c.post(f"/api/procedures/{name}/run", json={"params": params})
        if r.status_code != 201:
            detail = r.json().get("detail", r.text) if r.headers.get(
                "content-type", "").startswith("application/json") else r.text
            raise ProcedureError(f"the server refused to run {name}: {detail}")
        rid = r.json()["id"]
        print(f"run {rid} started on {base_url}", file=out)
        seen = 0
        asked: str | None = None
        try:
            while True:
                entries = c.get(f"/api/runs/{rid}/asrun").json()
                for e in entries[seen:]:
                    print(_fmt(e), file=out)
                seen = len(entries)
                snap = c.get(f"/api/runs/{rid}").json()
                p = snap.get("prompt")
                if p is not None and p["question"] != asked:
                    asked = p["question"]
                    choices = f" [{'/'.join(p['choices'])}]" if p.get("choices") else ""
                    ans = ask(f"{p['question']}{choices} ").strip()
                    rr = c.post(f"/api/runs/{rid}/answer", json={"answer": ans})
                    if rr.status_code != 200:
                        print(f"answer refused: {rr.json().get('detail')}", file=out)
                        asked = None
                elif p is None:
                    asked = None
                if snap["done"]:
                    for e in c.get(f"/api/runs/{rid}/asrun").json()[seen:]:
                        print(_fmt(e), file=out)
                    return snap
                if snap.get("holding"):
                    fail = snap.get("failure") or {}
                    ans = ask(f"FAILED: {fail.get('error')} — retry, skip or abort? ").strip()
                    if ans in ("retry", "skip", "abort"):
                        c.post(f"/api/runs/{rid}/{ans}")
                time.sleep(poll_s)
        except KeyboardInterrupt:
            c.post(f"/api/runs/{rid}/abort")
            print(f"run {rid} aborted", file=out)
            time.sleep(poll_s)
            return c.get(f"/api/runs/{rid}").json()
