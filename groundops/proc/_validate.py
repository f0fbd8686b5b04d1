"""Procedure validation campaigns: one procedure against many fresh, dispersed, fault-injected
lockstep rehearsals, unattended and in parallel, with evidence (``groundops proc validate``).

Run ``i`` of a campaign with seed ``S``:

* gets ``SeedSequence(S, spawn_key=(i,))``, split in three: the first gives the scenario seed
  (:func:`run_seeds`; the scenario's own seeded dispersions of attitude, rates, orbit and
  navigation error), the second one numpy Generator per fault spec (drawn in the parent, in
  order), the third the run's procedure seed (:func:`proc_seed`): the seed of the OD error
  ``od_state()`` uplinks when a procedure leaves its ``seed`` parameter at None, and the value
  of a ``--param KEY=@run``. Run ``i`` is therefore the same run whatever ``--runs`` and
  ``--workers`` are, and ``--only i`` replays it;
* runs the procedure in a fresh :class:`~groundops.lockstep.LockstepRehearsal`, unthrottled,
  answering prompts and releasing critical commands by the policy; a failure ends the run;
* injects each drawn fault at the first flight-software cycle at or after its onboard time
  (seconds after the procedure started; 0: before its first line), noted in the as-run log
  and on the archive topic ``/campaign/faults``;
* writes its own MCAP archive, ``result.json`` and ``asrun.md`` into ``OUT/runs/NNNN/``.

Fault spec grammar (one ``--faults`` argument each; faults of several specs combine)::

    SPEC   := FAULT [":" ARGS] ["@" WHEN]
    ARGS   := KEY "=" VALUE ("," KEY "=" VALUE)*       fault parameters (Spacecraft.inject_fault)
    WHEN   := ("t" | "p") "=" VALUE ("," ...)*          t: onboard s after start (default 0)
                                                        p: probability per run (default 1)
    VALUE  := LITERAL                                   1, 2.5, true, x
            | NUMBER ".." NUMBER                        uniform draw; integers when both are
                                                        integers (inclusive), else real
            | LITERAL "|" LITERAL ("|" LITERAL)*        one of, equally likely

    llrf_failed:index=1@t=300..900          LLRF 1 fails at a time drawn in 300..900 s
    thruster_failed_off:index=0..15@p=0.5   half the runs lose one RCT from the start
    rate_spike:axis=x|y|z,delta_dps=-2.0..2.0@t=60
    sun_sensors_blind

Report (``OUT/``): ``summary.json`` (everything below, machine-readable), ``report.md`` (and
``report.html`` with ``html=True``): per step label the runs that reached and passed it; the
branches (``branch(name)``); the paths (a run's branches and procedure calls in order); the
contingency paths (calls of procedures whose HEADER says ``"kind": "contingency"``, and
branches named ``contingency...``) and how often each ran; the other procedure calls; the
faults drawn and injected; every failure with its run index, seed, faults, step, file and line
(in the called procedure when the failure is inside one), branch, error and MCAP file; and one
line per run.

Approval (:func:`approve`) needs a full campaign of at least :data:`MIN_APPROVAL_RUNS` runs that
all completed, and the procedure file and every procedure file it calls (found in its source,
and recorded by the runs) unchanged since the campaign; their SHA-256 go into the kept
``summary.json`` (``procedure.sha256``, ``procedure.called``), which
:func:`approval_problems` checks later.
"""

from __future__ import annotations

import dataclasses
import html
import inspect
import json
import multiprocessing
import os
import re
import shutil
import signal
import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from ..lockstep import LockstepRehearsal
from ._library import (
    MIN_APPROVAL_RUNS,
    Procedure,
    called_files,
    load,
    resolve,
    set_status,
    source_sha256,
)
from .errors import ProcedureAborted, ProcedureError

CAMPAIGN_TOPIC = "/campaign/run"
"""Archive topic of the campaign record of a run (schema ``groundops.CampaignRun``)."""
FAULT_TOPIC = "/campaign/faults"
"""Archive topic of each fault a campaign injected (schema ``groundops.CampaignFault``)."""
CONTINGENCY_PREFIX = "contingency"
"""Branches whose name starts with this (any case) are listed as contingency paths."""
NOMINAL_PATH = "(no branch)"
"""Name of the path of a run that recorded no branch."""
RUN_SEED = "@run"
"""``--param KEY=@run``: each run gets its own procedure seed (:func:`proc_seed`) as KEY."""

_KEY_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_INT_RE = re.compile(r"^[+-]?\d+$")
_NUM_RE = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")


# -- fault specs ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Draw:
    """A value of a fault spec: a literal, a uniform range, or a choice.

    Attributes:
        kind: ``"literal"``, ``"int"`` (inclusive range), ``"real"`` (range) or ``"choice"``.
        values: The literal (one), the bounds (two) or the choices.
    """

    kind: str
    values: tuple[Any, ...]

    def sample(self, rng: np.random.Generator) -> Any:
        """One draw (a literal draws nothing)."""
        if self.kind == "int":
            return int(rng.integers(self.values[0], self.values[1] + 1))
        if self.kind == "real":
            return float(rng.uniform(self.values[0], self.values[1]))
        if self.kind == "choice":
            return self.values[int(rng.integers(len(self.values)))]
        return self.values[0]

    def text(self) -> str:
        """As written in a spec."""
        if self.kind in ("int", "real"):
            return f"{self.values[0]}..{self.values[1]}"
        return "|".join(_lit_text(v) for v in self.values)


def _lit_text(v: Any) -> str:
    return ("true" if v else "false") if isinstance(v, bool) else str(v)


def _literal(text: str) -> Any:
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    if _INT_RE.match(text):
        return int(text)
    if _NUM_RE.match(text):
        return float(text)
    return text


def _value(spec: str, key: str, text: str) -> Draw:
    text = text.strip()
    if not text:
        raise ProcedureError(f"fault spec {spec!r}: {key}= has no value")
    if ".." in text:
        lo_s, _, hi_s = text.partition("..")
        lo_s, hi_s = lo_s.strip(), hi_s.strip()
        if not (_NUM_RE.match(lo_s) and _NUM_RE.match(hi_s)):
            raise ProcedureError(f"fault spec {spec!r}: {key}={text} is not a range LOW..HIGH "
                                 "of numbers (e.g. index=0..15 or t=300..900)")
        both_int = bool(_INT_RE.match(lo_s) and _INT_RE.match(hi_s))
        lo, hi = (int(lo_s), int(hi_s)) if both_int else (float(lo_s), float(hi_s))
        if hi < lo:
            raise ProcedureError(f"fault spec {spec!r}: {key}={text}: the high end is below "
                                 "the low end")
        return Draw("int" if both_int else "real", (lo, hi))
    if "|" in text:
        opts = tuple(_literal(x.strip()) for x in text.split("|"))
        if any(x == "" for x in opts):
            raise ProcedureError(f"fault spec {spec!r}: {key}={text} has an empty choice")
        return Draw("choice", opts)
    return Draw("literal", (_literal(text),))


def _pairs(spec: str, text: str) -> dict[str, Draw]:
    out: dict[str, Draw] = {}
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        key, eq, val = part.partition("=")
        key = key.strip()
        if not eq or not _KEY_RE.match(key):
            raise ProcedureError(f"fault spec {spec!r}: {part!r} is not KEY=VALUE")
        if key in out:
            raise ProcedureError(f"fault spec {spec!r}: {key} is given twice")
        out[key] = _value(spec, key, val)
    return out


@dataclass(frozen=True)
class FaultSpec:
    """One ``--faults`` argument (grammar in the module docstring).

    Attributes:
        text: The spec as written.
        fault: Fault name (``Spacecraft.known_faults``).
        params: Fault parameter → draw.
        t_s: Injection time, onboard s after the procedure started.
        p: Probability that a run gets this fault, 0..1.
    """

    text: str
    fault: str
    params: tuple[tuple[str, Draw], ...] = ()
    t_s: Draw = Draw("literal", (0.0,))
    p: float = 1.0

    @classmethod
    def parse(cls, text: str) -> FaultSpec:
        """Parse a spec.

        Raises:
            ProcedureError: Bad syntax, an unknown fault or a bad ``t``/``p`` (named).
        """
        from onboard_sim.spacecraft import Spacecraft

        spec = text.strip()
        head, _, when = spec.partition("@")
        fault, _, args = head.partition(":")
        fault = fault.strip()
        known = tuple(f for f in Spacecraft.known_faults if f != "clear")
        if fault not in known:
            raise ProcedureError(f"fault spec {text!r}: unknown fault {fault!r}; use one of "
                                 f"{', '.join(known)}")
        params = _pairs(text, args)
        w = _pairs(text, when)
        extra = set(w) - {"t", "p"}
        if extra:
            raise ProcedureError(f"fault spec {text!r}: after '@' only t= (onboard s after the "
                                 f"start) and p= (probability) are allowed, not "
                                 f"{', '.join(sorted(extra))}")
        t = w.get("t", Draw("literal", (0.0,)))
        if t.kind == "choice" or any(not isinstance(v, (int, float)) or isinstance(v, bool)
                                     or v < 0 for v in t.values):
            raise ProcedureError(f"fault spec {text!r}: t must be onboard seconds >= 0, one "
                                 "number or a range LOW..HIGH")
        p_draw = w.get("p", Draw("literal", (1.0,)))
        p = p_draw.values[0]
        if p_draw.kind != "literal" or isinstance(p, bool) or not isinstance(p, (int, float)) \
                or not 0.0 <= p <= 1.0:
            raise ProcedureError(f"fault spec {text!r}: p must be one probability in 0..1")
        if t.kind == "int":   # times are real seconds
            t = Draw("real", tuple(float(v) for v in t.values))
        return cls(spec, fault, tuple(sorted(params.items())), t, float(p))

    def draw(self, rng: np.random.Generator) -> dict[str, Any] | None:
        """This spec's fault for one run, or None when the probability draw says no.

        Every random number is drawn whatever the outcome (p, then t, then the parameters in
        name order), so a run's draws do not depend on each other.

        Returns:
            ``{"spec", "fault", "params", "t_s"}`` or None.
        """
        u = float(rng.random())
        t_s = float(self.t_s.sample(rng))
        params = {k: d.sample(rng) for k, d in self.params}
        if u >= self.p:
            return None
        return {"spec": self.text, "fault": self.fault, "params": params, "t_s": t_s}


def fault_text(f: Mapping[str, Any]) -> str:
    """A drawn fault in words: ``llrf_failed(index=1) @ 432.1 s``."""
    args = ", ".join(f"{k}={_lit_text(v)}" for k, v in f["params"].items())
    return f"{f['fault']}({args}) @ {f['t_s']:.1f} s"


def run_seeds(seed: int, index: int, n_specs: int) -> tuple[int, list[np.random.Generator]]:
    """Scenario seed and fault Generators of run ``index`` of a campaign with ``seed``.

    Returns:
        (scenario seed 0..2**32-1, one Generator per fault spec).
    """
    base = np.random.SeedSequence(int(seed), spawn_key=(int(index),))
    sim_ss, fault_ss = base.spawn(2)
    sim_seed = int(sim_ss.generate_state(1, dtype=np.uint32)[0])
    return sim_seed, [np.random.Generator(np.random.PCG64(s)) for s in fault_ss.spawn(n_specs)]


def proc_seed(seed: int, index: int) -> int:
    """The procedure seed of run ``index`` of a campaign with ``seed`` (0..2**32-1): the third
    child of the run's ``SeedSequence`` (the first two give :func:`run_seeds`, unchanged)."""
    ss = np.random.SeedSequence(int(seed), spawn_key=(int(index), 2))
    return int(ss.generate_state(1, dtype=np.uint32)[0])


def _check_faults(draws: Iterable[Mapping[str, Any]], scenario: str) -> None:
    """Inject every distinct drawn fault once into a throwaway spacecraft of the scenario, so
    a bad parameter is reported before the campaign starts."""
    from onboard_sim.spacecraft import Spacecraft

    seen: dict[str, Mapping[str, Any]] = {}
    for f in draws:
        key = json.dumps([f["fault"], f["params"]], sort_keys=True)
        seen.setdefault(key, f)
    if not seen:
        return
    sc = Spacecraft(scenario, 0)
    for f in seen.values():
        try:
            sc.inject_fault(f["fault"], **f["params"])
        except Exception as exc:  # noqa: BLE001 - the sim's own message names the parameter
            raise ProcedureError(f"fault spec {f['spec']!r} drew {fault_text(f)}, which the sim "
                                 f"refuses: {exc}") from exc
        sc.inject_fault("clear")


# -- one run (in a worker process, or in this one) -----------------------------------------------
@dataclass(frozen=True)
class RunTask:
    """Everything one run needs (plain data: it crosses to spawned workers).

    Attributes:
        index: Run index in the campaign.
        seed: Scenario seed (from :func:`run_seeds`).
        procedure: Procedure file.
        scenario: Scenario name.
        params: Procedure parameters.
        policy: Policy as a mapping (``Policy.from_mapping``).
        faults: Drawn faults (``FaultSpec.draw`` results).
        run_dir: Where the run writes its archive and results.
        max_onboard_s: Abort a run after this many onboard seconds (None: no limit).
        proc_seed: The run's procedure seed (:func:`proc_seed`; ``ProcedureRun.seed``).
    """

    index: int
    seed: int
    procedure: str
    scenario: str
    params: dict[str, Any]
    policy: dict[str, Any]
    faults: tuple[dict[str, Any], ...]
    run_dir: str
    max_onboard_s: float | None = None
    proc_seed: int = 0

    def key(self) -> dict[str, Any]:
        """What makes two runs the same run (``--resume`` compares it)."""
        d = dataclasses.asdict(self)
        d.pop("run_dir")
        d["faults"] = list(d["faults"])
        return json.loads(json.dumps(d, default=str))


class _CampaignRehearsal(LockstepRehearsal):
    """A lockstep rehearsal that injects scheduled faults and enforces a time limit."""

    def __init__(self, task: RunTask) -> None:
        super().__init__(task.scenario, task.seed,
                         archive_dir=Path(task.run_dir))
        self.task = task
        self.pending: list[dict[str, Any]] = []
        self.injected: list[dict[str, Any]] = []
        self.t0_ns = 0
        self.on_inject: Callable[[dict[str, Any]], None] | None = None

    def arm(self) -> None:
        """Start the clock of the fault times (the procedure starts now)."""
        self.t0_ns = self.sim.obt_ns
        self.pending = sorted((dict(f) for f in self.task.faults), key=lambda f: f["t_s"])
        self._inject_due()

    def _inject_due(self) -> None:
        while self.pending and self.t0_ns + round(self.pending[0]["t_s"] * 1e9) \
                <= self.sim.obt_ns:
            f = self.pending.pop(0)
            self.sim.spacecraft.inject_fault(f["fault"], **f["params"])
            f["injected_at_s"] = (self.sim.obt_ns - self.t0_ns) / 1e9
            self.injected.append(f)
            arch = self.ground.archive if self.ground is not None else None
            if arch is not None:
                arch.write_json(FAULT_TOPIC, {"run": self.task.index, **f}, self.sim.obt_ns,
                                schema_name="groundops.CampaignFault")
            if self.on_inject is not None:
                self.on_inject(f)

    def advance_cycles(self, count: int = 1) -> None:
        """Step like the parent class, stopping at each fault's cycle to inject it.

        Raises:
            ProcedureAborted: The run passed its onboard time limit.
        """
        cyc = self.sim.spacecraft.fsw_period_ns
        while count > 0:
            if self.pending:
                due = self.t0_ns + round(self.pending[0]["t_s"] * 1e9)
                n = max(1, min(count, -(-(due - self.sim.obt_ns) // cyc)))
            else:
                n = count
            super().advance_cycles(n)
            count -= n
            self._inject_due()
        lim = self.task.max_onboard_s
        if lim is not None and self.t0_ns and self.sim.obt_ns - self.t0_ns > lim * 1e9:
            raise ProcedureAborted(f"campaign time limit: {lim:g} onboard s passed "
                                   "(raise --max-onboard-s)")


def _failure_of(run: Any) -> dict[str, Any] | None:
    if run.state == "completed":
        return None
    f = dict(run.failure or {})
    fe = [e for e in run.asrun.entries if e.kind == "failure"]
    if f and fe and fe[-1].line:
        # The as-run "failure" entry carries the file and line of the failing call itself.
        file, line = fe[-1].file or run.procedure.name, fe[-1].line
    elif f:
        file, line = f.get("file", run.current_file), f.get("line", run.current_line)
    elif run.error_where is not None:
        file, line = run.error_where           # where the exception that ended the run was
    else:
        file, line = run.current_file, run.current_line
    return {"state": run.state, "step": f.get("step", run.current_step), "file": file,
            "path": run.files.get(file, {}).get("path", ""), "line": int(line or 0),
            "what": f.get("what", "procedure error" if run.state == "failed" else run.state),
            "error": run.error or f.get("error", ""),
            "branch": run.branches[-1] if run.branches else ""}


def _calls_and_path(entries: Iterable[Any]) -> tuple[list[str], dict[str, str], list[str]]:
    """Procedures the run called (``call(name)``), their HEADER kinds, and the run's path:
    branches and calls in the order they happened (calls as ``call NAME``)."""
    calls: list[str] = []
    kinds: dict[str, str] = {}
    path: list[str] = []
    for e in entries:
        if e.kind == "branch":
            path.append(e.text)
        elif e.kind == "log" and "call" in e.data:
            name = str(e.data.get("procedure", e.data["call"]))
            calls.append(name)
            kinds[name] = str(e.data.get("proc_kind", "nominal"))
            path.append(f"call {name}")
    return calls, kinds, path


def execute_run(task: RunTask) -> dict[str, Any]:
    """Run one campaign run to its end (any process; never raises for a procedure failure).

    Returns:
        The run's result (also written to ``run_dir/result.json``): ``index``, ``seed``,
        ``state``, ``steps`` (labels in order reached), ``branches``, ``calls`` (procedures
        called), ``call_kinds`` (their HEADER kinds), ``path`` (branches and calls in order),
        ``files`` (every procedure file the run loaded: name, path, sha256, kind), ``faults``
        (drawn, with ``injected_at_s`` when injected), ``failure`` (None or state, step, file,
        path, line, what, error, branch), ``obt_s`` (onboard s the procedure ran), ``mcap``
        (file name in the run dir), ``timing``.
    """
    from ._backends import LockstepBackend
    from ._runner import Policy, ProcedureRun

    w0 = time.monotonic()
    rd = Path(task.run_dir)
    rd.mkdir(parents=True, exist_ok=True)
    for old in [*rd.glob("*.mcap"), rd / "result.json", rd / "asrun.md"]:
        old.unlink(missing_ok=True)   # a rerun into the same folder: only this run's evidence
    res: dict[str, Any] = {"index": task.index, "seed": task.seed, "task": task.key(),
                           "state": "error", "steps": [], "branches": [], "calls": [],
                           "call_kinds": {}, "path": [], "files": {},
                           "faults": [dict(f) for f in task.faults], "failure": None,
                           "obt_s": 0.0, "mcap": None}
    reh = None
    run = None
    try:
        proc = load(task.procedure)
        reh = _CampaignRehearsal(task)
        reh.advance(1.0)            # first housekeeping in the ground's store
        arch = reh.ground.archive
        if arch is not None:
            arch.write_json(CAMPAIGN_TOPIC, task.key() | {"index": task.index},
                            reh.sim.obt_ns, schema_name="groundops.CampaignRun")
        run = ProcedureRun(proc, LockstepBackend(reh), params=task.params, user="campaign",
                           policy=Policy.from_mapping(task.policy), seed=task.proc_seed)
        # A run id that does not depend on the process (deterministic as-run logs).
        run.id = run.asrun.run_id = f"{proc.name}-{task.index:04d}"
        reh.on_inject = lambda f: run.asrun.add(
            "log", f"campaign fault injected: {fault_text(f)}", obt_ns=reh.sim.obt_ns,
            ground_ns=reh.sim.obt_ns, step=run.current_step, line=run.current_line,
            file=run.current_file, fault=f["fault"], params=f["params"])
        t0 = reh.sim.obt_ns
        reh.arm()                   # faults due at t=0 go in before the first line
        run.run()
        res["obt_s"] = (reh.sim.obt_ns - t0) / 1e9
        calls, kinds, path = _calls_and_path(run.asrun.entries)
        res.update(state=run.state, steps=[s["label"] for s in run.steps],
                   branches=list(run.branches), calls=calls, call_kinds=kinds, path=path,
                   files=dict(run.files),
                   failure=_failure_of(run),
                   faults=sorted([*reh.injected, *reh.pending],
                                 key=lambda f: (f["t_s"], f["spec"])))
    except Exception as exc:  # noqa: BLE001 - a campaign reports a broken run, it does not die
        res["state"] = "error"
        res["failure"] = {"state": "error", "step": run.current_step if run else "",
                          "file": run.current_file if run else "",
                          "path": run.files.get(run.current_file, {}).get("path", "")
                          if run else "",
                          "line": run.current_line if run else 0, "what": "campaign",
                          "error": f"{type(exc).__name__}: {exc}", "branch": ""}
    finally:
        if reh is not None:
            reh.close()
    if run is not None:
        (rd / "asrun.md").write_text(run.export("md"))
    mc = sorted(rd.glob("*.mcap"))
    res["mcap"] = mc[-1].name if mc else None
    res["timing"] = {"wall_s": round(time.monotonic() - w0, 3)}
    (rd / "result.json").write_text(json.dumps(res, indent=1, default=str))
    return res


def _worker_init() -> None:
    # Ctrl-C reaches the whole process group: the parent decides, workers just get terminated.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


# -- the campaign ------------------------------------------------------------------------------
@dataclass
class CampaignResult:
    """What :func:`validate` returns.

    Attributes:
        summary: The content of ``summary.json``.
        out: The report folder.
    """

    summary: dict[str, Any]
    out: Path

    @property
    def ok(self) -> bool:
        """Every run of the full campaign finished and completed."""
        t = self.summary["totals"]
        return (not t["interrupted"] and t["finished"] == t["planned"] and t["planned"] > 0
                and t["completed"] == t["finished"])

    @property
    def failures(self) -> list[dict[str, Any]]:
        """The failure records."""
        return list(self.summary["failures"])


def parse_params(items: Sequence[str]) -> dict[str, Any]:
    """``["dv_mps=1.5", "engine=RCT", "dir_I=[0,0,1]"]`` → dict (values read as YAML).

    Raises:
        ProcedureError: An item is not KEY=VALUE.
    """
    import yaml

    out: dict[str, Any] = {}
    for it in items:
        k, eq, v = it.partition("=")
        if not eq or not k.strip():
            raise ProcedureError(f"--param {it!r}: write KEY=VALUE (e.g. dv_mps=1.5)")
        try:
            val = yaml.safe_load(v) if v.strip() else ""
        except yaml.YAMLError:
            val = v
        out[k.strip()] = val
    return out


def _sha256(path: Path) -> str:
    return source_sha256(path.read_bytes())


def plan(procedure: Procedure, *, runs: int, seed: int, faults: Sequence[FaultSpec],
         scenario: str, params: Mapping[str, Any], policy: Mapping[str, Any], out: Path,
         only: Sequence[int] | None = None, max_onboard_s: float | None = None
         ) -> list[RunTask]:
    """The campaign's runs (seeds and faults drawn here, deterministically; a parameter given
    as :data:`RUN_SEED` becomes the run's procedure seed)."""
    idx = sorted(set(only)) if only else list(range(runs))
    tasks = []
    for i in idx:
        sim_seed, rngs = run_seeds(seed, i, len(faults))
        drawn = tuple(d for d in (s.draw(r) for s, r in zip(faults, rngs)) if d is not None)
        ps = proc_seed(seed, i)
        run_params = {k: (ps if v == RUN_SEED else v) for k, v in params.items()}
        tasks.append(RunTask(i, sim_seed, str(procedure.path), scenario, run_params,
                             dict(policy), drawn, str(out / "runs" / f"{i:04d}"), max_onboard_s,
                             ps))
    return tasks


def _iter_results(tasks: list[RunTask], workers: int) -> Iterator[dict[str, Any]]:
    if workers <= 1:
        for t in tasks:
            yield execute_run(t)
        return
    ctx = multiprocessing.get_context("spawn")
    pool = ctx.Pool(workers, initializer=_worker_init)
    try:
        yield from pool.imap_unordered(execute_run, tasks)
        pool.close()
    finally:
        pool.terminate()   # after close() a no-op wait; on Ctrl-C or an error: stop the workers
        pool.join()


def validate(procedure: str | Path | Procedure, *, runs: int, seed: int = 0,
             faults: Sequence[str | FaultSpec] = (), policy: Any = None,
             workers: int | None = None, params: Mapping[str, Any] | None = None,
             scenario: str | None = None, out: Path, only: Sequence[int] | None = None,
             max_onboard_s: float | None = None, html_report: bool = False,
             resume: bool = False, progress: bool = False,
             on_result: Callable[[dict[str, Any]], None] | None = None) -> CampaignResult:
    """Run a validation campaign and write its report.

    Args:
        procedure: Name in ``procedures/``, a path, or a loaded procedure.
        runs: Number of runs (indexes 0..runs-1).
        seed: Campaign seed.
        faults: Fault specs (text or parsed).
        policy: A :class:`~groundops.proc._runner.Policy`, a mapping, a YAML file path, or None
            (the default unattended policy: first choice, release critical commands).
        workers: Parallel processes (None: all cores; 1: in this process).
        params: Procedure parameters.
        scenario: Scenario (default the procedure header's, else lunar-orbit).
        out: Report folder (created).
        only: Run only these indexes (a replay of runs of the same campaign).
        max_onboard_s: Abort a run after this many onboard seconds.
        html_report: Also write ``report.html``.
        resume: Reuse finished runs in ``out/runs`` whose task is identical.
        progress: Show a rich progress bar (rate, ETA) on the terminal.
        on_result: Called with each run's result as it finishes.

    Returns:
        The campaign result; on Ctrl-C the finished runs are reported (``interrupted``) and
        KeyboardInterrupt is raised again after the report is written.

    Raises:
        ProcedureError: Bad procedure, parameters, fault spec or policy (before any run).
    """
    from ._runner import Policy

    proc = procedure if isinstance(procedure, Procedure) else load(procedure)
    if runs < 1 and not only:
        raise ProcedureError("--runs must be at least 1")
    if only and any(i < 0 for i in only):
        raise ProcedureError("--only takes run indexes >= 0")
    params = dict(params or {})
    unknown = set(params) - set(proc.params)
    if unknown:
        raise ProcedureError(f"{proc.name} has no parameter(s) {', '.join(sorted(unknown))}; "
                             f"it takes {', '.join(proc.params) or 'none'}")
    missing = [k for k, v in proc.params.items() if v is inspect.Parameter.empty
               and k not in params]
    if missing:
        raise ProcedureError(f"{proc.name} needs --param {'=... --param '.join(missing)}=...")
    if policy is None:
        pol = Policy()
    elif isinstance(policy, Policy):
        pol = policy
    elif isinstance(policy, Mapping):
        pol = Policy.from_mapping(policy)
    else:
        pol = Policy.from_file(policy)
    if pol.on_failure != "raise" or not pol.release_critical:
        raise ProcedureError("a campaign runs unattended: its policy needs on_failure: raise and "
                             "release_critical: true (nobody is there to decide or release)")
    specs = [f if isinstance(f, FaultSpec) else FaultSpec.parse(f) for f in faults]
    scen = scenario or str(proc.header.get("scenario", "lunar-orbit"))
    out = Path(out).resolve()
    tasks = plan(proc, runs=runs, seed=seed, faults=specs, scenario=scen, params=params,
                 policy=dataclasses.asdict(pol), out=out, only=only,
                 max_onboard_s=max_onboard_s)
    _check_faults((f for t in tasks for f in t.faults), scen)
    out.mkdir(parents=True, exist_ok=True)
    sha = _sha256(proc.path)
    called = {str(f): _sha256(f) for f in called_files(proc.path)}
    n_workers = max(1, min(workers or _cores(), len(tasks)))
    started = datetime.now(timezone.utc)
    w0 = time.monotonic()

    results: dict[int, dict[str, Any]] = {}
    todo = []
    for t in tasks:
        old = Path(t.run_dir) / "result.json"
        if resume and old.exists():
            try:
                r = json.loads(old.read_text())
            except (OSError, ValueError):
                r = None
            if r is not None and r.get("task") == t.key():
                results[t.index] = r
                continue
        todo.append(t)

    interrupted = False
    n_new = 0
    bar = _Progress(len(tasks), len(results), proc.name) if progress else None
    try:
        for r in _iter_results(todo, n_workers):
            results[r["index"]] = r
            n_new += 1
            if bar is not None:
                bar.advance(r)
            if on_result is not None:
                on_result(r)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if bar is not None:
            bar.stop()
    wall = time.monotonic() - w0
    config = {"runs": runs, "only": sorted(set(only)) if only else None, "seed": seed,
              "scenario": scen, "params": params, "faults": [s.text for s in specs],
              "policy": dataclasses.asdict(pol), "max_onboard_s": max_onboard_s}
    summary = summarize(proc, sha, config, [results[k] for k in sorted(results)],
                        planned=len(tasks), interrupted=interrupted, out=out, called=called)
    summary["timing"] = {"started_utc": started.isoformat(timespec="seconds"),
                         "wall_s": round(wall, 3), "workers": n_workers,
                         "runs_run": n_new,
                         "runs_per_min": round(60.0 * n_new / wall, 2) if wall > 0 else None}
    write_report(summary, out, html_report=html_report)
    if interrupted:
        raise KeyboardInterrupt
    return CampaignResult(summary, out)


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:   # not Linux
        return os.cpu_count() or 1


class _Progress:
    """A rich progress bar: runs done of planned, runs/min, ETA, failures so far."""

    def __init__(self, total: int, done: int, name: str) -> None:
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, ProgressColumn,
                                   TextColumn, TimeElapsedColumn, TimeRemainingColumn)
        from rich.console import Console
        from rich.text import Text

        class Rate(ProgressColumn):
            def render(self, task: Any) -> Text:
                sp = task.finished_speed or task.speed
                return Text("-- runs/min" if sp is None else f"{60 * sp:.1f} runs/min")

        self.failed = 0
        self.p = Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                          MofNCompleteColumn(), Rate(), TextColumn("{task.fields[fails]}"),
                          TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                          console=Console(stderr=True))
        self.p.start()
        self.task = self.p.add_task(f"validate {name}", total=total, completed=done,
                                    fails="0 failed")

    def advance(self, r: dict[str, Any]) -> None:
        if r["state"] != "completed":
            self.failed += 1
        self.p.update(self.task, advance=1, fails=f"{self.failed} failed")

    def stop(self) -> None:
        self.p.stop()


# -- the summary and the report -----------------------------------------------------------------
def _called_files(proc: Procedure, sha256: str, static: Mapping[str, str],
                  results: Iterable[Mapping[str, Any]]) -> tuple[list[dict[str, str]], list[str]]:
    """The procedure files the campaign's procedure calls: those its source names
    (``static``: path → SHA-256 at the start) and those its runs loaded.

    Returns:
        (``[{"name", "path", "sha256"}]`` sorted by path, paths relative to the procedure's
        folder when inside it; the files whose SHA-256 differed between the start and a run,
        the procedure's own file included: they changed during the campaign).
    """
    top = str(proc.path)
    first: dict[str, str] = dict(static)
    first.setdefault(top, sha256)
    changed: list[str] = []
    for r in results:
        for f in r.get("files", {}).values():
            old = first.setdefault(f["path"], f["sha256"])
            if old != f["sha256"] and f["path"] not in changed:
                changed.append(f["path"])
    rows = [{"name": Path(pth).stem, "path": _rel_to(pth, proc.path.parent), "sha256": h}
            for pth, h in sorted(first.items()) if pth != top]
    return rows, changed


def _rel_to(path: str, folder: Path) -> str:
    try:
        return str(Path(path).relative_to(folder))
    except ValueError:
        return str(path)


def summarize(proc: Procedure, sha256: str, config: dict[str, Any],
              results: list[dict[str, Any]], *, planned: int, interrupted: bool,
              out: Path, called: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The campaign summary (``summary.json``) from the run results (sorted by index).

    A run *reached* a step when it marked it; it *passed* it unless the run ended (failed,
    aborted, error) while that step was current. A step reached several times in a run counts
    once. ``called``: path → SHA-256 of the procedure files the procedure's source calls, at
    the start of the campaign.
    """
    states = Counter(r["state"] for r in results)
    order: list[str] = []
    reached: Counter[str] = Counter()
    passed: Counter[str] = Counter()
    for r in results:
        labels = list(dict.fromkeys(r["steps"]))
        fail_step = r["failure"]["step"] if r["failure"] else None
        for lab in labels:
            if lab not in order:
                order.append(lab)
            reached[lab] += 1
            if r["state"] == "completed" or lab != fail_step:
                passed[lab] += 1
    steps = [{"label": lab, "reached": reached[lab], "passed": passed[lab],
              "failed": reached[lab] - passed[lab],
              "pass_rate": round(passed[lab] / reached[lab], 4)} for lab in order]

    br_runs: Counter[str] = Counter()
    br_times: Counter[str] = Counter()
    br_ok: Counter[str] = Counter()
    paths: Counter[tuple[str, ...]] = Counter()
    paths_ok: Counter[tuple[str, ...]] = Counter()
    for r in results:
        ok = r["state"] == "completed"
        for b, n in Counter(r["branches"]).items():
            br_runs[b] += 1
            br_times[b] += n
            br_ok[b] += ok
        pth = tuple(r.get("path", r["branches"]))
        paths[pth] += 1
        paths_ok[pth] += ok
    branches = [{"name": b, "runs": br_runs[b], "times": br_times[b], "completed": br_ok[b],
                 "contingency": b.lower().startswith(CONTINGENCY_PREFIX)}
                for b in sorted(br_runs, key=lambda b: (-br_runs[b], b))]
    c_runs: Counter[str] = Counter()
    c_times: Counter[str] = Counter()
    c_ok: Counter[str] = Counter()
    c_kind: dict[str, str] = {}
    for r in results:
        c_kind.update(r.get("call_kinds", {}))
        for c, n in Counter(r.get("calls", [])).items():
            c_runs[c] += 1
            c_times[c] += n
            c_ok[c] += r["state"] == "completed"
    call_rows = [{"name": f"call {c}", "kind": "procedure", "runs": c_runs[c],
                  "times": c_times[c], "completed": c_ok[c],
                  "contingency": c_kind.get(c) == "contingency"}
                 for c in sorted(c_runs, key=lambda c: (-c_runs[c], c))]
    contingencies = ([{k: v for k, v in c.items() if k != "contingency"}
                      for c in call_rows if c["contingency"]]
                     + [{"name": b["name"], "kind": "branch", "runs": b["runs"],
                         "times": b["times"], "completed": b["completed"]}
                        for b in branches if b["contingency"]])
    procedure_calls = [{k: v for k, v in c.items() if k != "contingency"}
                       for c in call_rows if not c["contingency"]]
    path_rows = [{"path": list(p) or [NOMINAL_PATH], "runs": n, "completed": paths_ok[p]}
                 for p, n in sorted(paths.items(), key=lambda kv: (-kv[1], kv[0]))]

    by_spec: dict[str, dict[str, int]] = {s: {"drawn": 0, "injected": 0, "completed": 0}
                                          for s in config["faults"]}
    for r in results:
        for f in r["faults"]:
            row = by_spec.setdefault(f["spec"], {"drawn": 0, "injected": 0, "completed": 0})
            row["drawn"] += 1
            if "injected_at_s" in f:
                row["injected"] += 1
                row["completed"] += r["state"] == "completed"

    failures = []
    for r in results:
        if r["state"] == "completed":
            continue
        f = r["failure"] or {}
        failures.append({
            "index": r["index"], "seed": r["seed"], "state": r["state"],
            "faults": [fault_text(x) for x in r["faults"] if "injected_at_s" in x],
            "step": f.get("step", ""), "file": f.get("file", proc.name),
            "path": f.get("path", ""), "line": f.get("line", 0), "what": f.get("what", ""),
            "error": f.get("error", ""), "branch": f.get("branch", ""),
            "branches": r["branches"],
            "mcap": _rel(out, r), "asrun": f"runs/{r['index']:04d}/asrun.md"})

    run_rows = [{"index": r["index"], "seed": r["seed"], "state": r["state"],
                 "faults": [fault_text(x) for x in r["faults"] if "injected_at_s" in x],
                 "faults_not_reached": [fault_text(x) for x in r["faults"]
                                        if "injected_at_s" not in x],
                 "branches": r["branches"], "calls": r.get("calls", []),
                 "steps": len(r["steps"]),
                 "obt_s": round(r["obt_s"], 3), "mcap": _rel(out, r),
                 "timing": r.get("timing", {})} for r in results]
    called_rows, changed = _called_files(proc, sha256, called or {}, results)
    return {
        "procedure": {"name": proc.name, "title": proc.title, "path": str(proc.path),
                      "status": proc.header.get("status"), "sha256": sha256,
                      "called": called_rows, "changed": changed},
        "campaign": config,
        "out_dir": str(out),
        "totals": {"planned": planned, "finished": len(results), "interrupted": interrupted,
                   "completed": states.get("completed", 0), "failed": states.get("failed", 0),
                   "aborted": states.get("aborted", 0), "error": states.get("error", 0)},
        "steps": steps,
        "branches": branches,
        "contingencies": contingencies,
        "procedure_calls": procedure_calls,
        "paths": path_rows,
        "faults": [{"spec": s, **v} for s, v in by_spec.items()],
        "failures": failures,
        "runs": run_rows,
    }


def _rel(out: Path, r: dict[str, Any]) -> str | None:
    return f"runs/{r['index']:04d}/{r['mcap']}" if r.get("mcap") else None


def verdict(summary: Mapping[str, Any]) -> str:
    """PASS (every planned run completed), FAIL, or INCOMPLETE (interrupted)."""
    t = summary["totals"]
    if t["interrupted"] or t["finished"] < t["planned"]:
        return "INCOMPLETE"
    return "PASS" if t["completed"] == t["finished"] and t["finished"] > 0 else "FAIL"


def _where(f: Mapping[str, Any], top: str) -> str:
    """A failure's line cell: ``12``, or ``descent_monitoring:109`` in a called procedure."""
    if not f.get("line"):
        return ""
    file = f.get("file") or top
    return str(f["line"]) if file == top else f"{file}:{f['line']}"


def _md_cell(x: Any) -> str:
    return str(x).replace("|", "\\|").replace("\n", " ")


def to_markdown_report(s: Mapping[str, Any]) -> str:
    """The campaign report as Markdown (layout: see the module docstring)."""
    p, c, t = s["procedure"], s["campaign"], s["totals"]
    tm = s.get("timing", {})
    L = [f"# Validation campaign: {p['title']} ({p['name']})", "",
         f"**Verdict: {verdict(s)}** — {t['completed']} of {t['finished']} runs completed "
         f"({t['failed']} failed, {t['aborted']} aborted, {t['error']} broken)"
         + (f"; interrupted after {t['finished']} of {t['planned']}" if t["interrupted"] else ""),
         "",
         f"- procedure: `{p['path']}` (status {p['status']}, sha256 `{p['sha256'][:16]}…`)",
         "- called procedures: " + (", ".join(f"`{x['path']}` (sha256 `{x['sha256'][:16]}…`)"
                                              for x in p.get("called", [])) or "none"),
         f"- scenario: {c['scenario']}; seed {c['seed']}; runs {c['runs']}"
         + (f" (only {c['only']})" if c.get("only") else ""),
         f"- parameters: {json.dumps(c['params']) if c['params'] else 'defaults'}",
         f"- faults: {', '.join(f'`{x}`' for x in c['faults']) or 'none'}",
         f"- policy: {json.dumps(c['policy'])}",
         f"- evidence: `{s['out_dir']}/runs/NNNN/` (MCAP archive, result.json, asrun.md)"]
    if tm:
        L.append(f"- wall time {tm.get('wall_s')} s on {tm.get('workers')} worker(s), "
                 f"{tm.get('runs_per_min')} runs/min; started {tm.get('started_utc')}")
    L += ["", "## Steps", "", "| # | step | reached | passed | failed | pass rate |",
          "|---|---|---|---|---|---|"]
    for i, st in enumerate(s["steps"], 1):
        L.append(f"| {i} | {_md_cell(st['label'])} | {st['reached']} | {st['passed']} | "
                 f"{st['failed']} | {100 * st['pass_rate']:.0f} % |")
    L += ["", "## Branches", ""]
    if s["branches"]:
        L += ["| branch | runs | times | runs completed | contingency |", "|---|---|---|---|---|"]
        L += [f"| {_md_cell(b['name'])} | {b['runs']} | {b['times']} | {b['completed']} | "
              f"{'yes' if b['contingency'] else ''} |" for b in s["branches"]]
    else:
        L.append("No run recorded a branch.")
    L += ["", "## Paths (each run's branches and procedure calls, in order)", "",
          "| path | runs | completed |", "|---|---|---|"]
    L += [f"| {_md_cell(' → '.join(x['path']))} | {x['runs']} | {x['completed']} |"
          for x in s["paths"]]
    L += ["", "## Contingency paths", ""]
    L += ([f"- {_md_cell(b['name'])} ({b['kind']}): {b['runs']} run(s), {b['times']} "
           f"time(s), {b['completed']} run(s) completed" for b in s["contingencies"]]
          or ["None ran (no contingency procedure was called and no branch is named "
              "contingency...)."])
    L += ["", "## Procedure calls", ""]
    L += ([f"- {_md_cell(b['name'])}: {b['runs']} run(s), {b['times']} time(s), "
           f"{b['completed']} run(s) completed" for b in s.get("procedure_calls", [])]
          or ["None (no nominal procedure was called)."])
    L += ["", "## Faults", ""]
    if s["faults"]:
        L += ["| spec | runs drawn | injected | completed when injected |", "|---|---|---|---|"]
        L += [f"| `{_md_cell(f['spec'])}` | {f['drawn']} | {f['injected']} | {f['completed']} |"
              for f in s["faults"]]
    else:
        L.append("No faults were injected.")
    L += ["", "## Failures", ""]
    if s["failures"]:
        L += ["| run | seed | state | faults injected | step | line (file:line in a called "
              "procedure) | branch | error | "
              "evidence |", "|---|---|---|---|---|---|---|---|---|"]
        for f in s["failures"]:
            L.append(f"| {f['index']} | {f['seed']} | {f['state']} | "
                     f"{_md_cell('; '.join(f['faults']) or 'none')} | {_md_cell(f['step'])} | "
                     f"{_where(f, p['name'])} | {_md_cell(f['branch'])} | "
                     f"{_md_cell(f['error'])} | "
                     f"`{f['mcap']}`, `{f['asrun']}` |")
        from ._library import default_dir

        where = p["name"] if Path(p["path"]).parent == default_dir() else p["path"]
        fl = "".join(f" --faults '{x}'" for x in c["faults"])
        pl = "".join(f" --param {k}={json.dumps(v)}" for k, v in c["params"].items())
        sc = f" --scenario {c['scenario']}"
        L += ["", "Replay a failed run (same seed, same faults): `groundops proc validate "
              f"{where} --seed {c['seed']} --only INDEX{sc}{pl}{fl} --out DIR` (add --policy "
              "if the campaign had one); its as-run log: "
              "`groundops proc export runs/NNNN/<file>.mcap --format md`."]
    else:
        L.append("None.")
    L += ["", "## Runs", "", "| run | seed | state | faults injected | branches | steps | "
          "onboard s |", "|---|---|---|---|---|---|---|"]
    for r in s["runs"]:
        L.append(f"| {r['index']} | {r['seed']} | {r['state']} | "
                 f"{_md_cell('; '.join(r['faults']) or '-')} | "
                 f"{_md_cell(', '.join(r['branches']) or '-')} | {r['steps']} | {r['obt_s']:.0f} |")
    return "\n".join(L) + "\n"


def to_html_report(s: Mapping[str, Any]) -> str:
    """The campaign report as a standalone HTML page (same content as the Markdown)."""
    e = html.escape
    p, t = s["procedure"], s["totals"]

    def table(head: list[str], rows: list[list[Any]], cls: list[str] | None = None) -> str:
        hs = "".join(f"<th>{e(h)}</th>" for h in head)
        body = "".join(f"<tr class='{(cls or [''] * len(rows))[i]}'>"
                       + "".join(f"<td>{e(str(x))}</td>" for x in row) + "</tr>"
                       for i, row in enumerate(rows))
        return f"<table><tr>{hs}</tr>{body}</table>"

    v = verdict(s)
    parts = [f"<h1>Validation campaign: {e(p['title'])} ({e(p['name'])})</h1>",
             f"<p class='{v.lower()}'><b>Verdict: {v}</b> — {t['completed']} of "
             f"{t['finished']} runs completed</p>",
             "<pre>" + e(json.dumps(s["campaign"], indent=1)) + "</pre>",
             "<h2>Steps</h2>",
             table(["step", "reached", "passed", "failed", "pass rate"],
                   [[x["label"], x["reached"], x["passed"], x["failed"],
                     f"{100 * x['pass_rate']:.0f} %"] for x in s["steps"]],
                   ["fail" if x["failed"] else "pass" for x in s["steps"]]),
             "<h2>Branches</h2>",
             table(["branch", "runs", "times", "runs completed", "contingency"],
                   [[b["name"], b["runs"], b["times"], b["completed"],
                     "yes" if b["contingency"] else ""] for b in s["branches"]]),
             "<h2>Paths</h2>",
             table(["path", "runs", "completed"],
                   [[" → ".join(x["path"]), x["runs"], x["completed"]] for x in s["paths"]]),
             "<h2>Contingency paths</h2>",
             table(["path", "kind", "runs", "times", "runs completed"],
                   [[b["name"], b["kind"], b["runs"], b["times"], b["completed"]]
                    for b in s["contingencies"]]),
             "<h2>Procedure calls</h2>",
             table(["call", "runs", "times", "runs completed"],
                   [[b["name"], b["runs"], b["times"], b["completed"]]
                    for b in s.get("procedure_calls", [])]),
             "<h2>Faults</h2>",
             table(["spec", "runs drawn", "injected", "completed when injected"],
                   [[f["spec"], f["drawn"], f["injected"], f["completed"]]
                    for f in s["faults"]]),
             "<h2>Failures</h2>",
             table(["run", "seed", "state", "faults injected", "step", "line", "branch", "error",
                    "MCAP"],
                   [[f["index"], f["seed"], f["state"], "; ".join(f["faults"]) or "none",
                     f["step"], _where(f, p["name"]), f["branch"], f["error"], f["mcap"]]
                    for f in s["failures"]], ["fail"] * len(s["failures"])),
             "<h2>Runs</h2>",
             table(["run", "seed", "state", "faults injected", "branches", "steps", "onboard s"],
                   [[r["index"], r["seed"], r["state"], "; ".join(r["faults"]) or "-",
                     ", ".join(r["branches"]) or "-", r["steps"], f"{r['obt_s']:.0f}"]
                    for r in s["runs"]],
                   ["pass" if r["state"] == "completed" else "fail" for r in s["runs"]])]
    return ("<!doctype html><html><head><meta charset='utf-8'>"
            f"<title>Validation: {e(p['name'])}</title><style>"
            "body{font-family:sans-serif}table{border-collapse:collapse;margin-bottom:1em}"
            "td,th{border:1px solid #999;padding:2px 6px;font-size:13px}"
            "tr.fail,.fail{background:#fdd}tr.pass,.pass{background:#dfd}"
            ".incomplete{background:#ffd}</style></head><body>" + "".join(parts)
            + "</body></html>\n")


def write_report(summary: Mapping[str, Any], out: Path, *, html_report: bool = False) -> None:
    """Write ``summary.json`` and ``report.md`` (and ``report.html``) into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    _atomic_write(out / "summary.json", json.dumps(summary, indent=1, default=str) + "\n")
    _atomic_write(out / "report.md", to_markdown_report(summary))
    if html_report:
        _atomic_write(out / "report.html", to_html_report(summary))


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def approve(result: CampaignResult, procedure: str | Path | Procedure | None = None, *,
            min_runs: int = MIN_APPROVAL_RUNS) -> Path:
    """Keep the campaign's report beside the procedure and mark it approved.

    Writes ``<procedures dir>/reports/<name>/report.md`` and ``summary.json`` (with the SHA-256
    of the procedure and of every procedure it calls) and rewrites the header status to
    ``approved``.

    Args:
        result: The campaign.
        procedure: The procedure (default the campaign's).
        min_runs: Fewest runs the campaign must have had.

    Returns:
        The report folder beside the procedure.

    Raises:
        ProcedureError: Fewer than ``min_runs`` runs, not every run completed, the campaign
            was partial (``only``) or interrupted, or the procedure file or a file it calls
            changed since (or during) the campaign.
    """
    s = result.summary
    path = Path(s["procedure"]["path"]) if procedure is None else (
        procedure.path if isinstance(procedure, Procedure) else load(procedure).path)
    t = s["totals"]
    if s["campaign"].get("only"):
        raise ProcedureError("not approved: a campaign of selected runs (--only) cannot approve "
                             "a procedure; run the full campaign with --approve")
    if t["planned"] < min_runs:
        raise ProcedureError(f"not approved: the campaign had {t['planned']} run(s), approval "
                             f"needs at least {min_runs}; run it again with --runs {min_runs} "
                             "or more")
    if not result.ok:
        bad = ", ".join(f"run {f['index']} ({f['state']} at step '{f['step']}')"
                        for f in s["failures"][:5])
        raise ProcedureError(
            f"not approved: {t['completed']} of {t['planned']} runs completed"
            + (f"; failures: {bad}" if bad else "")
            + (" (campaign interrupted)" if t["interrupted"] else "")
            + f". Fix the procedure, run the campaign again; the report is in {result.out}")
    changed = list(s["procedure"].get("changed", []))
    if changed:
        raise ProcedureError(f"not approved: {', '.join(changed)} changed while the campaign "
                             "ran; run it again")
    problems = _hash_problems(path, s["procedure"])
    if problems:
        raise ProcedureError(f"not approved: {'; '.join(problems)} since the campaign; run it "
                             "again")
    dest = path.parent / "reports" / path.stem
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(result.out / "summary.json", dest / "summary.json")
    shutil.copyfile(result.out / "report.md", dest / "report.md")
    set_status(path, "approved")
    return dest


def _hash_problems(path: Path, recorded: Mapping[str, Any]) -> list[str]:
    """What differs between the procedure files now and a summary's ``procedure`` record
    (the file's own SHA-256, and each of ``called``: paths relative to the procedure's
    folder, or absolute)."""
    out = []
    if not path.is_file() or _sha256(path) != recorded.get("sha256"):
        out.append(f"{path} changed")
    for c in recorded.get("called", []):
        f = path.parent / c["path"]         # an absolute path stays absolute
        if not f.is_file():
            out.append(f"{f} (called) is missing")
        elif _sha256(f) != c["sha256"]:
            out.append(f"{f} (called) changed")
    # A procedure the source calls now but the campaign never ran.
    known = {(path.parent / c["path"]).resolve() for c in recorded.get("called", [])}
    out += [f"{f} is called but was not part of the campaign"
            for f in called_files(path) if f not in known]
    return out


def approval_problems(procedure: str | Path | Procedure) -> list[str]:
    """Why an approved procedure's kept report no longer vouches for it (empty: it does).

    Checks that ``reports/<name>/summary.json`` exists beside the procedure, that its campaign
    completed every run, and that the procedure file and every procedure file it calls have
    the SHA-256 the report recorded.

    Returns:
        One sentence per problem.
    """
    path = procedure.path if isinstance(procedure, Procedure) else resolve(procedure)
    kept = path.parent / "reports" / path.stem / "summary.json"
    if not kept.is_file():
        return [f"no kept report {kept}: run groundops proc validate {path.stem} --approve"]
    try:
        s = json.loads(kept.read_text())
        t = s["totals"]
        rec = s["procedure"]
    except (OSError, ValueError, KeyError) as exc:
        return [f"{kept} is not a campaign summary ({exc})"]
    out = []
    if t.get("completed") != t.get("planned") or not t.get("planned"):
        out.append(f"{kept}: {t.get('completed')} of {t.get('planned')} runs completed")
    return out + _hash_problems(path, rec)


__all__ = ["CAMPAIGN_TOPIC", "FAULT_TOPIC", "MIN_APPROVAL_RUNS", "RUN_SEED", "CampaignResult",
           "Draw", "FaultSpec", "RunTask", "approval_problems", "approve", "execute_run",
           "fault_text", "parse_params", "plan", "proc_seed", "run_seeds", "summarize",
           "to_html_report", "to_markdown_report", "validate", "verdict", "write_report"]
