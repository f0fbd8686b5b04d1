"""The as-run log of a procedure run: every step, command and stage, verification with the value
seen, wait, prompt and answer, operator action and failure, with onboard and ground time.

Entries go to the archive as they happen (topic ``/procedures/asrun``, schema
``groundops.AsRun``) and export as Markdown or HTML.
"""

from __future__ import annotations

import html
import json
import threading
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from typing import Any

KINDS = ("start", "step", "command", "stage", "verify", "wait", "prompt", "answer", "log",
         "branch", "failure", "operator", "end")
"""Entry kinds, in the order they usually appear."""


@dataclass
class AsRunEntry:
    """One as-run record.

    Attributes:
        seq: Running number in the run, from 0.
        run_id: The run.
        kind: One of :data:`KINDS`.
        text: What happened, in words.
        obt_ns: Onboard time (Unix ns) when it happened, or None before any telemetry.
        ground_ns: Ground time (Unix ns).
        step: Current step label ("" before the first).
        line: Current line in the procedure source (0 when unknown).
        ok: For verifications, stages, waits and the end: success; None otherwise.
        data: Details (command args and id, values seen, answer...).
        file: Procedure file ``line`` counts in: the run's procedure, or one it runs through
            ``call`` (its name; "" in logs written before files were recorded).
    """

    seq: int
    run_id: str
    kind: str
    text: str
    obt_ns: int | None
    ground_ns: int
    step: str = ""
    line: int = 0
    ok: bool | None = None
    data: dict[str, Any] = field(default_factory=dict)
    file: str = ""

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return asdict(self)


class AsRunLog:
    """Append-only, thread-safe list of entries with a sink called for each (the archive)."""

    def __init__(self, run_id: str, sink: Any = None) -> None:
        self.run_id = run_id
        self.entries: list[AsRunEntry] = []
        self._sink = sink
        self._lock = threading.Lock()

    def add(self, kind: str, text: str, *, obt_ns: int | None, ground_ns: int, step: str = "",
            line: int = 0, file: str = "", ok: bool | None = None,
            **data: Any) -> AsRunEntry:
        """Append an entry (and hand it to the sink)."""
        with self._lock:
            e = AsRunEntry(len(self.entries), self.run_id, kind, text, obt_ns, ground_ns, step,
                           line, ok, _jsonable(data), file)
            self.entries.append(e)
        if self._sink is not None:
            self._sink(e)
        return e

    def since(self, seq: int) -> list[AsRunEntry]:
        """Entries with ``seq`` ≥ the given one."""
        with self._lock:
            return self.entries[seq:]


def _jsonable(x: Any) -> Any:
    try:
        json.dumps(x, allow_nan=True)
        return x
    except (TypeError, ValueError):
        if isinstance(x, dict):
            return {str(k): _jsonable(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [_jsonable(v) for v in x]
        return repr(x)


def _t(ns: int | None) -> str:
    if ns is None:
        return "-"
    return datetime.fromtimestamp(ns / 1e9, tz=timezone.utc).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3]


def _where(e: AsRunEntry, top: str) -> str:
    """The line cell: ``12``, or ``llrf_switch:40`` for a line in a called procedure."""
    if not e.line:
        return ""
    return f"{e.file}:{e.line}" if e.file and e.file != top else str(e.line)


def to_markdown(title: str, header: dict[str, Any], entries: list[AsRunEntry]) -> str:
    """The as-run log as a Markdown document (header, then one table row per entry)."""
    top = entries[0].file if entries else ""
    lines = [f"# As-run: {title}", ""]
    for k, v in header.items():
        lines.append(f"- **{k}**: {v}")
    lines += ["", "| # | onboard (UTC) | ground (UTC) | step | line | kind | result | what |",
              "|---|---|---|---|---|---|---|---|"]
    for e in entries:
        res = "" if e.ok is None else ("PASS" if e.ok else "FAIL")
        what = e.text.replace("|", "\\|").replace("\n", " ")
        lines.append(f"| {e.seq} | {_t(e.obt_ns)} | {_t(e.ground_ns)} | {e.step} | "
                     f"{_where(e, top)} | {e.kind} | {res} | {what} |")
    return "\n".join(lines) + "\n"


def to_html(title: str, header: dict[str, Any], entries: list[AsRunEntry]) -> str:
    """The as-run log as a standalone HTML page (no external resources)."""
    esc = html.escape
    top = entries[0].file if entries else ""
    rows = []
    for e in entries:
        res = "" if e.ok is None else ("PASS" if e.ok else "FAIL")
        cls = "" if e.ok is None else ("pass" if e.ok else "fail")
        rows.append(f"<tr class='{cls}'><td>{e.seq}</td><td>{_t(e.obt_ns)}</td>"
                    f"<td>{_t(e.ground_ns)}</td><td>{esc(e.step)}</td>"
                    f"<td>{esc(_where(e, top))}</td>"
                    f"<td>{e.kind}</td><td>{res}</td><td>{esc(e.text)}</td></tr>")
    meta = "".join(f"<li><b>{esc(str(k))}</b>: {esc(str(v))}</li>" for k, v in header.items())
    return ("<!doctype html><html><head><meta charset='utf-8'>"
            f"<title>As-run: {esc(title)}</title><style>"
            "body{font-family:sans-serif}table{border-collapse:collapse}"
            "td,th{border:1px solid #999;padding:2px 6px;font-size:13px}"
            "tr.fail{background:#fdd}tr.pass{background:#dfd}</style></head><body>"
            f"<h1>As-run: {esc(title)}</h1><ul>{meta}</ul><table><tr><th>#</th>"
            "<th>onboard (UTC)</th><th>ground (UTC)</th><th>step</th><th>line</th><th>kind</th>"
            f"<th>result</th><th>what</th></tr>{''.join(rows)}</table></body></html>\n")
