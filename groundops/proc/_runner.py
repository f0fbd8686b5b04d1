"""The procedure runner: one :class:`ProcedureRun` per execution, and the procedure API that
procedure code calls (``send``, ``wait_for``, ``verify``, ``tm``, ``step``, ``prompt``,
``sleep``, ``log``, ``branch``).

States: ``loaded`` → ``running`` ⇄ ``waiting`` (a wait, a prompt, a critical command's
release) ⇄ ``paused`` → ``completed`` | ``failed`` | ``aborted``. A failure (a command that
fails or times out, a verification that is false, a wait or prompt that times out) either
ends the run (unattended runs, ``on_failure="raise"``) or holds it in ``failed`` until an
operator decides (``on_failure="hold"``, the server's default):

* ``retry``: inside a ``@step`` function, run that step again from its start; elsewhere, repeat
  the call that failed (re-send the command, re-check the verification, wait again);
* ``skip``: inside a ``@step`` function, leave the step and go on after it; elsewhere, go on
  after the call that failed, as if it had passed (logged as skipped);
* ``abort``: end the run (``aborted``).

``pause`` holds the run at the next line of the procedure or the next API call; ``step`` runs
to the next ``step()`` marker and pauses there; ``resume`` continues.

Times: waits, timeouts and ``sleep`` are onboard seconds (they work at any sim speed and in
lockstep runs); prompt timeouts are wall seconds (people answer them).

Lines: the current line (``current_file``, ``current_line``) is in the file of the procedure
that runs it: a procedure run through ``call(...)`` reports its own file and line, not the
caller's ``call`` line. ``file`` is the procedure's name (its path when two files of one run
share a name); ``line`` always counts in the file named by ``file``.
"""

from __future__ import annotations

import contextvars
import functools
import itertools
import re
import sys
import threading
import time
import traceback
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .._yaml_file import read_mapping
from ..errors import ArgumentError
from ._asrun import AsRunLog, to_html, to_markdown
from ._library import Procedure, load
from ._predicates import Predicate
from .errors import (
    CommandFailed,
    ProcedureAborted,
    ProcedureError,
    PromptTimeout,
    VerificationFailed,
    WaitTimeout,
)

STATES = ("loaded", "running", "waiting", "paused", "failed", "aborted", "completed")
DONE_STATES = ("failed", "aborted", "completed")
_run_ids = itertools.count(1)
_current: contextvars.ContextVar[ProcedureRun | None] = contextvars.ContextVar(
    "groundops_procedure_run", default=None)


@dataclass
class Policy:
    """How an unattended run answers prompts, releases critical commands and treats failures.

    Attributes:
        answers: Question pattern (regular expression, case-insensitive, searched) → answer.
        default: Answer when no pattern matches: ``"first"`` (the first choice), ``"abort"``,
            or a literal answer.
        release_critical: Release critical commands as ``releaser`` (a campaign has no flight
            director at hand); False leaves them waiting for a person.
        releaser: User name the releases are logged under.
        on_failure: ``"raise"`` (end the run) or ``"hold"`` (wait for an operator).
    """

    answers: dict[str, str] = field(default_factory=dict)
    default: str = "first"
    release_critical: bool = True
    releaser: str = "policy"
    on_failure: str = "raise"

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any]) -> Policy:
        """From a dict (a YAML or JSON policy file's content).

        Raises:
            ProcedureError: Unknown keys or bad values (named).
        """
        known = {"answers", "default", "release_critical", "releaser", "on_failure"}
        extra = set(d) - known
        if extra:
            raise ProcedureError(f"policy: unknown key(s) {', '.join(sorted(extra))}; use "
                                 f"{', '.join(sorted(known))}")
        p = cls(**dict(d))
        if p.on_failure not in ("raise", "hold"):
            raise ProcedureError("policy: on_failure must be 'raise' or 'hold'")
        if not isinstance(p.answers, dict):
            raise ProcedureError("policy: answers must map question patterns to answers")
        for pat in p.answers:
            try:
                re.compile(pat)
            except re.error as exc:
                raise ProcedureError(f"policy: bad question pattern {pat!r}: {exc}") from exc
        return p

    @classmethod
    def from_file(cls, path: str | Path) -> Policy:
        """From a YAML (or JSON) file."""
        return cls.from_mapping(read_mapping(path, "policy file", ProcedureError))

    def answer(self, question: str, choices: list[str] | None) -> str:
        """The policy's answer to a prompt.

        Raises:
            ProcedureAborted: The policy says abort.
        """
        for pat, ans in self.answers.items():
            if re.search(pat, question, re.IGNORECASE):
                return str(ans)
        if self.default == "abort":
            raise ProcedureAborted(f"policy has no answer to {question!r} and says abort")
        if self.default == "first":
            if not choices:
                raise ProcedureAborted(f"policy default 'first' needs choices; {question!r} has "
                                       "none: add an answer pattern")
            return choices[0]
        return self.default


class _RetryStep(Exception):
    pass


class _SkipStep(Exception):
    pass


class ProcCommandHandle:
    """A command sent by a procedure (yamcs-client style).

    Attributes:
        id: Ground command id.
        name: Command name.
    """

    def __init__(self, run: ProcedureRun, record: dict[str, Any]) -> None:
        self._run = run
        self.record = record
        self.id: int = record["id"]
        self.name: str = record["name"]

    @property
    def state(self) -> str:
        """Latest state (``queued`` … ``completed`` / ``failed`` / ``timeout``)."""
        return str(self.record["state"])

    def refresh(self) -> ProcCommandHandle:
        """Fetch the record again."""
        self.record = self._run.backend.command(self.id)
        return self

    def await_complete(self, timeout: float = 30.0) -> ProcCommandHandle:
        """Wait (onboard seconds) until the command completes, fails or times out."""
        be = self._run.backend
        done = be.wait_until(lambda: self.refresh().state in ("completed", "failed", "timeout"),
                             timeout, self._run._checkpoint)
        if not done:
            self.refresh()
        return self

    def is_success(self) -> bool:
        """True once ``completed``."""
        return self.state == "completed"

    @property
    def error(self) -> str | None:
        """What failed, or None."""
        for s in self.record.get("stages", []):
            if s["status"] in ("failed", "timeout"):
                code = s.get("code")
                return (f"{s['stage']} {s['status']}"
                        + (f" (code 0x{code:04X})" if code is not None else "")
                        + (f": {s['message']}" if s.get("message") else ""))
        if self.state not in ("completed",):
            return f"not complete (state {self.state})"
        return None

    def failure(self) -> CommandFailed | None:
        """The failure as an exception, or None."""
        for s in self.record.get("stages", []):
            if s["status"] in ("failed", "timeout"):
                return CommandFailed(self.name, s["stage"], s.get("code"),
                                     s.get("message") or s["status"], self.record)
        if self.state != "completed":
            return CommandFailed(self.name, self.state, None,
                                 f"no completion (state {self.state})", self.record)
        return None


class _View:
    """A TelemetryView over the backend, with events since ``cursor``."""

    def __init__(self, backend: Any, cursor: int) -> None:
        self._be = backend
        self._cursor = cursor
        self._events: list[dict[str, Any]] = []

    def value(self, name: str) -> Any:
        return self._be.value(name)

    def events(self) -> list[dict[str, Any]]:
        new = self._be.events_after(self._cursor)
        if new:
            self._cursor = new[-1]["id"]
            self._events.extend(new)
        return self._events


class ProcedureRun:
    """One execution of a procedure against a backend.

    Args:
        procedure: The loaded procedure (or a name/path to load).
        backend: Where commands go and telemetry comes from (a lockstep rehearsal, the
            server's ground segment, or HTTP).
        params: ``main`` keyword arguments.
        user: Who runs it (commands are logged under this name).
        policy: Prompt answers, releases and failure handling; None: interactive (prompts and
            critical releases wait for people, failures hold for an operator).
        trace_lines: Track the current line with a trace function in the run's thread (live
            runs; unattended runs find the line from the call stack).
        seed: The run's seed: what ``od_state()`` (and procedures whose ``seed`` parameter is
            None) draw the OD error from. A validation campaign gives each run its own; 0 else.
    """

    def __init__(self, procedure: Procedure | str | Path, backend: Any, *,
                 params: Mapping[str, Any] | None = None, user: str = "procedure",
                 policy: Policy | None = None, trace_lines: bool = False,
                 seed: int = 0) -> None:
        self.procedure = procedure if isinstance(procedure, Procedure) else load(procedure)
        unknown = set(params or {}) - set(self.procedure.params)
        if unknown:
            raise ProcedureError(f"{self.procedure.name} has no parameter(s) "
                                 f"{', '.join(sorted(unknown))}; it takes "
                                 f"{', '.join(self.procedure.params) or 'none'}")
        self.id = f"{self.procedure.name}-{next(_run_ids)}"
        self.backend = backend
        self.params = dict(params or {})
        self.user = user
        self.policy = policy
        self.trace_lines = trace_lines
        self.seed = int(seed)
        self.state = "loaded"
        self.current_step = ""
        self.current_file = self.procedure.name
        self.current_line = 0
        self.error_where: tuple[str, int] | None = None
        self.files: dict[str, dict[str, str]] = {}
        self._file_keys: dict[str, str] = {}
        self._procs: dict[str, Procedure] = {}
        self.steps: list[dict[str, Any]] = []
        self.branches: list[str] = []
        self.error: str | None = None
        self.failure: dict[str, Any] | None = None
        self.prompt_pending: dict[str, Any] | None = None
        self.asrun = AsRunLog(self.id, sink=getattr(backend, "record_asrun", None))
        self._cv = threading.Condition()
        self._pause_req = False
        self._pause_at_step = False
        self._abort_req = False
        self.holds = 0
        """How many times the run has held (paused); a new hold has a new count."""
        self._decision: str | None = None
        self._answer: str | None = None
        self._thread: threading.Thread | None = None
        self._step_depth = 0
        self._holding = False
        self._listeners: list[Callable[[ProcedureRun], None]] = []
        self._register(self.procedure)

    # -- life cycle ----------------------------------------------------------------------------
    def add_listener(self, fn: Callable[[ProcedureRun], None]) -> None:
        """Call ``fn(run)`` on every state, step or line change (any thread; must not block)."""
        self._listeners.append(fn)

    def _changed(self) -> None:
        for fn in self._listeners:
            try:
                fn(self)
            except Exception:  # noqa: BLE001 - a listener must not break the run
                pass

    def _set_state(self, state: str) -> None:
        if state != self.state:
            self.state = state
            self._changed()

    def start(self) -> ProcedureRun:
        """Run in a background thread; returns at once."""
        if self.state != "loaded":
            raise ProcedureError(f"run {self.id} was already started (state {self.state})")
        self._thread = threading.Thread(target=self._main, name=f"proc-{self.id}", daemon=True)
        self._state_running()
        self._thread.start()
        return self

    def run(self) -> ProcedureRun:
        """Run in the calling thread until the end; returns the finished run."""
        if self.state != "loaded":
            raise ProcedureError(f"run {self.id} was already started (state {self.state})")
        self._state_running()
        self._main()
        return self

    def _state_running(self) -> None:
        self.state = "running"
        self._changed()

    def join(self, timeout: float | None = None) -> bool:
        """Wait for a background run to end (wall seconds); True when it has."""
        if self._thread is not None:
            self._thread.join(timeout)
        return self.done

    @property
    def done(self) -> bool:
        """The run has ended (``failed`` while held for an operator's decision is not)."""
        return self.state in DONE_STATES and not self._holding

    @property
    def holding(self) -> bool:
        """A failure holds the run for retry, skip or abort."""
        return self._holding

    def _main(self) -> None:
        token = _current.set(self)
        be = self.backend
        take = getattr(be, "take_authority", None)
        if take is not None:
            take(self.id, self.user)
        self._log("start", f"{self.procedure.title} ({self.procedure.name}) started by "
                  f"{self.user}", params=self.params, header=self.procedure.header)
        if self.trace_lines:
            sys.settrace(self._trace)
        try:
            self.procedure.main(**self.params)
        except ProcedureAborted as exc:
            self._locate(exc)
            self.error = str(exc)
            self._end("aborted", f"aborted: {exc}", ok=False)
        except ProcedureError as exc:
            self._locate(exc)
            self.error = str(exc)
            self._end("failed", f"failed: {exc}", ok=False)
        except Exception as exc:  # noqa: BLE001 - a procedure bug ends the run, with its line
            hit = self._locate(exc)
            where = "" if hit is None else (f"line {hit[1]}" if hit[0] == self.procedure.name
                                            else f"line {hit[1]} of {hit[0]}")
            self.error = f"{type(exc).__name__}: {exc}" + (f" ({where})" if where else "")
            self._end("failed", f"procedure error: {self.error}", ok=False)
        else:
            self._end("completed", "completed", ok=True)
        finally:
            if self.trace_lines:
                sys.settrace(None)
            rel = getattr(be, "release_authority", None)
            if rel is not None:
                rel(self.id)
            _current.reset(token)

    def _locate(self, exc: BaseException) -> tuple[str, int] | None:
        """Where in the run's procedure files ``exc`` was raised (the innermost such frame),
        also made the current file and line; None when no procedure frame is in it."""
        tb = traceback.extract_tb(exc.__traceback__)
        hit = next(((self._file_keys[f.filename], int(f.lineno or 0)) for f in reversed(tb)
                    if f.filename in self._file_keys), None)
        if hit is not None:
            self.error_where = hit
            self.current_file, self.current_line = hit
        return hit

    def _end(self, state: str, text: str, *, ok: bool) -> None:
        self._log("end", text, ok=ok, state=state, branches=self.branches)
        self._set_state(state)

    # -- operator controls ---------------------------------------------------------------------
    def pause(self) -> None:
        """Hold at the next line or API call."""
        with self._cv:
            self._pause_req = True
            self._cv.notify_all()
        self._log("operator", "pause requested")

    def resume(self) -> None:
        """Continue a paused run."""
        with self._cv:
            self._pause_req = False
            self._pause_at_step = False
            self._cv.notify_all()
        self._log("operator", "resume")

    def step_over(self) -> None:
        """Run to the next ``step()`` marker and pause there."""
        with self._cv:
            self._pause_req = False
            self._pause_at_step = True
            self._cv.notify_all()
        self._log("operator", "run to the next step")

    def retry(self) -> None:
        """After a failure: retry (see the module docstring)."""
        self._decide("retry")

    def skip(self) -> None:
        """After a failure: skip (see the module docstring)."""
        self._decide("skip")

    def abort(self) -> None:
        """End the run as soon as it reaches a line, an API call or a wait."""
        with self._cv:
            self._abort_req = True
            self._decision = "abort"
            self._cv.notify_all()
        self._log("operator", "abort requested")

    def answer(self, text: str) -> None:
        """Answer the pending prompt.

        Raises:
            ProcedureError: No prompt pending, or the answer is not one of its choices.
        """
        with self._cv:
            p = self.prompt_pending
            if p is None:
                raise ProcedureError(f"run {self.id} has no question waiting for an answer")
            if p["choices"] and text not in p["choices"]:
                raise ProcedureError(f"answer {text!r} is not one of {', '.join(p['choices'])}")
            self._answer = text
            self._cv.notify_all()

    def _decide(self, what: str) -> None:
        with self._cv:
            if not self._holding or self.failure is None:
                raise ProcedureError(f"run {self.id} is {self.state}: {what} applies to a failed "
                                     "step")
            self._decision = what
            self._cv.notify_all()

    # -- bookkeeping ---------------------------------------------------------------------------
    def _now(self) -> tuple[int | None, int]:
        be = self.backend
        return be.obt_ns(), be.ground_ns()

    def _log(self, kind: str, text: str, *, ok: bool | None = None, **data: Any) -> None:
        obt, gnd = self._now()
        file, line = self._where()
        self.asrun.add(kind, text, obt_ns=obt, ground_ns=gnd, step=self.current_step,
                       line=line, file=file, ok=ok, **data)

    def _register(self, proc: Procedure) -> str:
        """Track ``proc``'s file in this run (the top-level procedure, or one ``call`` runs).

        Returns:
            Its key in :attr:`files`: the procedure name, or its path when another file of
            this run already has that name.
        """
        fn = str(proc.path)
        key = self._file_keys.get(fn)
        if key is None:
            key = proc.name if proc.name not in self.files else fn
            self._file_keys[fn] = key
            self.files[key] = {"name": proc.name, "path": fn, "sha256": proc.sha256,
                               "kind": proc.kind}
            self._procs[key] = proc
        return key

    def source_of(self, file: str) -> Procedure:
        """A procedure file this run has loaded, by its key (``snapshot()["file"]``).

        Raises:
            ProcedureError: The run has loaded no such file.
        """
        p = self._procs.get(file)
        if p is None:
            raise ProcedureError(f"run {self.id} has not run {file!r}; it ran "
                                 f"{', '.join(self._procs)}")
        return p

    def _where(self) -> tuple[str, int]:
        """File key and line of the innermost procedure frame of the calling thread (else the
        last known ones), also made current."""
        f = sys._getframe(1)
        keys = self._file_keys
        while f is not None:
            key = keys.get(f.f_code.co_filename)
            if key is not None:
                self.current_file, self.current_line = key, f.f_lineno
                return key, f.f_lineno
            f = f.f_back  # type: ignore[assignment]
        return self.current_file, self.current_line

    def _line(self) -> int:
        return self._where()[1]

    def _caller_path(self) -> str | None:
        """Path of the procedure file whose code is running now (``call`` resolves from its
        folder), or None outside procedure code."""
        key = self._where()[0] if self._file_keys else None
        return self.files[key]["path"] if key in self.files else None

    def _trace(self, frame: Any, event: str, arg: Any) -> Any:
        # A procedure's functions, not its module body (run again when call() reloads it).
        if frame.f_code.co_filename not in self._file_keys or frame.f_code.co_name == "<module>":
            return None
        return self._trace_line

    def _trace_line(self, frame: Any, event: str, arg: Any) -> Any:
        if event == "line":
            self.current_file = self._file_keys[frame.f_code.co_filename]
            self.current_line = frame.f_lineno
            self._changed()
            self._checkpoint()
        return self._trace_line

    def _checkpoint(self) -> None:
        """Honour pause and abort requests (called at every line and API call)."""
        with self._cv:
            if self._abort_req:
                raise ProcedureAborted("aborted by an operator")
            if self._pause_req:
                prev = self.state
                self.holds += 1
                self._set_state("paused")
                while self._pause_req and not self._abort_req:
                    self._cv.wait(0.2)
                if self._abort_req:
                    raise ProcedureAborted("aborted by an operator")
                self._set_state(prev if prev not in ("paused",) else "running")

    def snapshot(self) -> dict[str, Any]:
        """JSON-ready state for the API and console."""
        return {"id": self.id, "procedure": self.procedure.name, "title": self.procedure.title,
                "state": self.state, "step": self.current_step, "file": self.current_file,
                "line": self.current_line, "files": list(self.files),
                "user": self.user, "params": self.params, "steps": list(self.steps),
                "branches": list(self.branches), "error": self.error, "failure": self.failure,
                "prompt": self.prompt_pending, "holding": self._holding,
                "done": self.done, "asrun_entries": len(self.asrun.entries)}

    def export(self, fmt: str = "md") -> str:
        """The as-run log as Markdown (``md``) or HTML (``html``)."""
        header = {"procedure": f"{self.procedure.title} ({self.procedure.name})", "run": self.id,
                  "user": self.user, "params": self.params, "state": self.state,
                  "status": self.procedure.header.get("status"),
                  "branches": ", ".join(self.branches) or "-"}
        if fmt == "md":
            return to_markdown(self.procedure.title, header, self.asrun.entries)
        if fmt == "html":
            return to_html(self.procedure.title, header, self.asrun.entries)
        raise ProcedureError(f"unknown export format {fmt!r}; use md or html")

    # -- failures ------------------------------------------------------------------------------
    def _attempt(self, what: str, fn: Callable[[], Any]) -> Any:
        """Run ``fn``; on a procedure failure apply the failure handling."""
        while True:
            self._checkpoint()
            try:
                return fn()
            except (CommandFailed, VerificationFailed, WaitTimeout, PromptTimeout) as exc:
                file, line = self._where()
                self.failure = {"what": what, "error": str(exc), "step": self.current_step,
                                "file": file, "line": line}
                self._log("failure", str(exc), ok=False, what=what)
                hold = (self.policy is None) or self.policy.on_failure == "hold"
                if not hold:
                    raise
                decision = self._await_decision()
                self.failure = None
                if decision == "abort":
                    raise ProcedureAborted(f"aborted after: {exc}") from exc
                if decision == "retry":
                    if self._step_depth:
                        self._log("operator", f"retry step '{self.current_step}'")
                        raise _RetryStep() from exc
                    self._log("operator", f"retry: {what}")
                    continue
                if self._step_depth:
                    self._log("operator", f"skip the rest of step '{self.current_step}'")
                    raise _SkipStep() from exc
                self._log("operator", f"skip: {what} (continuing as if it passed)")
                return None

    def _await_decision(self) -> str:
        with self._cv:
            self._decision = None
            self._holding = True
            self._set_state("failed")
            try:
                while self._decision is None:
                    self._cv.wait(0.2)
            finally:
                self._holding = False
            d = self._decision
            self._decision = None
            if d != "abort":
                self._set_state("running")
            return d

    # -- the procedure API (called through the module functions) -------------------------------
    def send(self, name: str, args: dict[str, Any], *, wait: bool, timeout: float
             ) -> ProcCommandHandle:
        def go() -> ProcCommandHandle:
            be = self.backend
            try:
                rec = be.send(name, args, user=self.user)
            except ArgumentError as exc:
                raise CommandFailed(name, "queued", None, f"refused by the ground: {exc}") \
                    from exc
            self._log("command", f"send {name} {args}", command_id=rec["id"], args=args)
            h = ProcCommandHandle(self, rec)
            if h.state == "awaiting_release":
                self._await_release(h, timeout)
            if not wait:
                self._log("command", f"continuing without confirmation of {name} "
                          f"(wait=False)", command_id=h.id)
                return h
            h.await_complete(timeout)
            for s in h.record.get("stages", []):
                self.asrun.add("stage", f"{name}: {s['stage']} {s['status']}"
                               + (f" ({s['message']})" if s.get("message") else ""),
                               obt_ns=s.get("obt_ns"), ground_ns=s.get("ground_ns") or 0,
                               step=self.current_step, line=self.current_line,
                               file=self.current_file, ok=s["status"] == "ok",
                               command_id=h.id, code=s.get("code"))
            fail = h.failure()
            if fail is not None:
                raise fail
            return h

        return self._attempt(f"send {name}", go)

    def _await_release(self, h: ProcCommandHandle, timeout: float) -> None:
        pol = self.policy
        be = self.backend
        if pol is not None and pol.release_critical:
            be.release(h.id, user=pol.releaser)
            self._log("operator", f"{h.name} released by policy as {pol.releaser}",
                      command_id=h.id)
            h.refresh()
            return
        self._log("wait", f"{h.name} is critical: waiting for a flight director's release",
                  command_id=h.id)
        self._set_state("waiting")
        while h.refresh().state == "awaiting_release":
            self._checkpoint()
            time.sleep(0.1)
        self._set_state("running")

    def wait_for(self, pred: Predicate, timeout: float) -> None:
        def go() -> None:
            be = self.backend
            view = _View(be, be.event_cursor())
            self._log("wait", f"wait up to {timeout:g} s for {pred}")
            self._set_state("waiting")
            try:
                ok = be.wait_until(lambda: pred(view), timeout, self._checkpoint)
            finally:
                if self.state == "waiting":
                    self._set_state("running")
            seen = pred.observed(view)
            if not ok:
                raise WaitTimeout(pred.description, timeout, seen)
            self._log("verify", f"{pred}", ok=True, observed=seen)

        self._attempt(f"wait for {pred}", go)

    def verify(self, pred: Predicate) -> None:
        def go() -> None:
            be = self.backend
            view = _View(be, be.event_cursor())
            seen = pred.observed(view)
            if not pred(view):
                raise VerificationFailed(pred.description, seen)
            self._log("verify", f"{pred}", ok=True, observed=seen)

        self._attempt(f"verify {pred}", go)

    def sleep(self, seconds: float) -> None:
        self._log("wait", f"sleep {seconds:g} s (onboard)")
        self._checkpoint()
        self.backend.wait_until(lambda: False, seconds, self._checkpoint)

    def step(self, label: str) -> None:
        self.current_step = label
        file, line = self._where()
        self.steps.append({"label": label, "line": line, "file": file})
        self._log("step", label)
        if self._pause_at_step:
            with self._cv:
                self._pause_at_step = False
                self._pause_req = True
        self._changed()
        self._checkpoint()

    def prompt(self, question: str, choices: list[str] | None, timeout: float | None) -> str:
        def go() -> str:
            self._log("prompt", question, choices=choices)
            if self.policy is not None:
                ans = self.policy.answer(question, choices)
                self._log("answer", f"{ans} (policy)", answer=ans, by="policy")
                return ans
            with self._cv:
                self.prompt_pending = {"question": question, "choices": choices,
                                       "timeout_s": timeout}
                self._answer = None
                self._set_state("waiting")
                deadline = None if timeout is None else time.monotonic() + timeout
                try:
                    while self._answer is None:
                        if self._abort_req:
                            raise ProcedureAborted("aborted by an operator")
                        if deadline is not None and time.monotonic() > deadline:
                            raise PromptTimeout(f"nobody answered {question!r} within "
                                                f"{timeout:g} s")
                        self._cv.wait(0.2)
                    ans = self._answer
                finally:
                    self.prompt_pending = None
                    if self.state == "waiting":
                        self._set_state("running")
            self._log("answer", ans, answer=ans, by="operator")
            return ans

        return self._attempt(f"prompt {question!r}", go)

    def enter_step_function(self, label: str, fn: Callable[..., Any], args: Any,
                            kwargs: Any) -> Any:
        while True:
            self.step(label)
            self._step_depth += 1
            try:
                return fn(*args, **kwargs)
            except _RetryStep:
                continue
            except _SkipStep:
                self._log("step", f"{label}: skipped", ok=False)
                return None
            finally:
                self._step_depth -= 1


# -- module-level API (what procedure code imports) ---------------------------------------------
def current_run() -> ProcedureRun:
    """The run this code executes in.

    Raises:
        ProcedureError: Called outside a procedure run.
    """
    run = _current.get()
    if run is None:
        raise ProcedureError("not inside a procedure run: start procedures with "
                             "`groundops proc run NAME` or ProcedureRun(...).run()")
    return run


def send(name: str, *, wait: bool = True, timeout: float = 30.0,
         **args: Any) -> ProcCommandHandle:
    """Send a command; by default return after it completed.

    Args:
        name: Command name (dictionary).
        wait: False: return the handle as soon as it is sent (logged as continuing without
            confirmation).
        timeout: Onboard seconds to wait for completion.
        **args: Command arguments (engineering units).

    Raises:
        CommandFailed: Refused, failed or timed out (names the stage and onboard code), unless
            an operator skips it.
    """
    return current_run().send(name, args, wait=wait, timeout=timeout)


def wait_for(predicate: Predicate, timeout: float = 60.0) -> None:
    """Wait until ``predicate`` holds (onboard seconds).

    Raises:
        WaitTimeout: Not within ``timeout``.
    """
    current_run().wait_for(predicate, timeout)


def verify(predicate: Predicate) -> None:
    """Check ``predicate`` now.

    Raises:
        VerificationFailed: It is false (with the values seen).
    """
    current_run().verify(predicate)


def tm(name: str) -> Any:
    """Current engineering value of a telemetry parameter.

    Raises:
        KeyError: Unknown parameter.
    """
    return current_run().backend.value(name)


def onboard_time_s() -> float:
    """Onboard time now, seconds since 1970-01-01 UTC (the unit of time-tagged arguments).

    Raises:
        ProcedureError: No telemetry received yet.
    """
    obt = current_run().backend.obt_ns()
    if obt is None:
        raise ProcedureError("no telemetry received yet: onboard time is unknown")
    return obt / 1e9


def od_state(seed: int | None = None) -> Any:
    """The latest orbit-determination state from flight dynamics (``groundops.planner.OdState``).

    In a rehearsal the OD is the sim's truth plus one draw of the paper's OD errors from
    ``seed`` (what a tracking campaign would deliver); None: the run's seed
    (:attr:`ProcedureRun.seed`: each run of a validation campaign has its own, else 0).

    Raises:
        ProcedureError: No truth from the sim yet.
    """
    from ..planner import od_from_truth

    import numpy as np

    run = current_run()
    s = run.seed if seed is None else int(seed)
    truth = run.backend.truth()
    if truth is None:
        raise ProcedureError("no state from the sim yet to build an OD state")
    run._log("log", f"OD state: the sim's truth plus the OD error draw of seed {s}"
             + (" (the run's seed)" if seed is None else ""), od_seed=s)
    return od_from_truth(truth, np.random.default_rng(s))


def sleep(seconds: float) -> None:
    """Let ``seconds`` of onboard time pass."""
    current_run().sleep(seconds)


def log(message: str) -> None:
    """Write a line into the as-run log."""
    current_run()._log("log", str(message))


def branch(name: str) -> None:
    """Record that the procedure took branch ``name`` (campaign reports count branches)."""
    run = current_run()
    run.branches.append(name)
    run._log("branch", name)


def prompt(question: str, choices: list[str] | None = None, timeout: float | None = None) -> str:
    """Ask the operator (or the policy); returns the answer.

    Args:
        question: The question.
        choices: Allowed answers (None: free text).
        timeout: Wall seconds to wait for a person (None: no limit).

    Raises:
        PromptTimeout: Nobody answered in time.
    """
    return current_run().prompt(question, list(choices) if choices else None, timeout)


class step:  # noqa: N801 - reads as a verb in procedures
    """Mark a step: ``step("Load OD")`` as a statement, or ``@step("Load OD")`` on a function
    (then retry and skip act on the whole function)."""

    def __init__(self, label: str) -> None:
        self.label = label
        run = _current.get()
        self._marked = False
        if run is not None and not _decorating():
            run.step(label)
            self._marked = True

    def __call__(self, fn: Callable[..., Any]) -> Callable[..., Any]:
        label = self.label

        @functools.wraps(fn)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            return current_run().enter_step_function(label, fn, args, kwargs)

        return wrapper


def _decorating() -> bool:
    # ``@step("x")`` is evaluated on a line that starts with "@": then it is not a marker.
    f = sys._getframe(2)
    try:
        import linecache

        line = linecache.getline(f.f_code.co_filename, f.f_lineno).strip()
    except Exception:  # noqa: BLE001
        return False
    return line.startswith("@")
