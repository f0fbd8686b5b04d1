"""Procedure files: plain Python modules in ``procedures/`` with a ``HEADER`` and a ``main``.

A procedure module looks like this::

    HEADER = {
        "title": "Delta-V burn",
        "purpose": "Configure, arm and verify the sequencer for one manoeuvre.",
        "preconditions": ["NORMAL mode", "sequencer IDLE"],
        "status": "draft",                  # or "approved"
        "scenario": "lunar-orbit",          # where tests and validation campaigns start it
        "kind": "nominal",                  # optional: or "contingency" (campaign reports)
    }

    from groundops.api import send, wait_for, equals, step

    def main(dv_mps: float = 1.0) -> None:
        step("Configure")
        ...

``main``'s keyword arguments are the procedure's parameters.

A procedure runs another with :func:`call` (``call("llrf_switch", failed_index=1)``): the name
is looked up in the calling procedure's folder first, then in the repository's
``procedures/``, so a copied caller beside a copied (or broken) callee uses that copy.
"""

from __future__ import annotations

import ast
import hashlib
import importlib.util
import inspect
import re
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import ProcedureLoadError

STATUSES = ("draft", "approved")
REQUIRED = ("title", "purpose", "preconditions", "status")
MIN_APPROVAL_RUNS = 20
"""Fewest validation-campaign runs that can approve a procedure (``--min-runs``)."""
KINDS = ("nominal", "contingency")
"""Values of the optional HEADER ``kind`` (default ``nominal``): campaign reports list calls
of ``contingency`` procedures as contingency paths, the others as procedure calls."""


def default_dir() -> Path:
    """The repository's ``procedures/`` folder (next to the ``groundops`` package)."""
    return Path(__file__).resolve().parents[2] / "procedures"


@dataclass
class Procedure:
    """A loaded procedure.

    Attributes:
        name: File stem (``delta_v_burn``).
        path: Source file.
        header: The validated ``HEADER``.
        main: The entry point.
        source: The file text.
        params: Parameter name → default (``inspect.Parameter.empty`` when required).
        sha256: :func:`source_sha256` of the file when it was loaded.
    """

    name: str
    path: Path
    header: dict[str, Any]
    main: Callable[..., Any]
    source: str
    params: dict[str, Any] = field(default_factory=dict)
    sha256: str = ""

    @property
    def title(self) -> str:
        """Header title."""
        return str(self.header["title"])

    @property
    def kind(self) -> str:
        """Header kind: ``nominal`` (the default) or ``contingency``."""
        return str(self.header.get("kind", "nominal"))

    def summary(self) -> dict[str, Any]:
        """JSON-ready listing entry."""
        return {"name": self.name, "path": str(self.path), **{k: self.header.get(k) for k in
                (*REQUIRED, "scenario")}, "kind": self.kind,
                "params": {k: (None if v is inspect.Parameter.empty else v)
                           for k, v in self.params.items()}}


def resolve(name_or_path: str | Path, directory: Path | None = None) -> Path:
    """The file of a procedure given by name (``doi``) or path.

    Raises:
        ProcedureLoadError: No such procedure (the message lists the available ones).
    """
    p = Path(name_or_path)
    if p.suffix == ".py" and p.exists():
        return p.resolve()
    d = directory or default_dir()
    cand = d / f"{name_or_path}.py"
    if cand.exists():
        return cand.resolve()
    names = ", ".join(sorted(x.stem for x in d.glob("*.py") if not x.stem.startswith("_")))
    raise ProcedureLoadError(f"no procedure {str(name_or_path)!r} in {d} (available: {names}); "
                             "give a name from the list or a path to a .py file")


def load(name_or_path: str | Path, directory: Path | None = None) -> Procedure:
    """Load and validate a procedure.

    Raises:
        ProcedureLoadError: Missing file, import error (with the line), missing or bad
            ``HEADER``, no ``main``.
    """
    path = resolve(name_or_path, directory)
    raw = path.read_bytes()
    source = path.read_text()
    mod_name = f"groundops_procedure_{path.stem}_{abs(hash(str(path))) & 0xFFFFFF:x}"
    spec = importlib.util.spec_from_file_location(mod_name, path)
    if spec is None or spec.loader is None:
        raise ProcedureLoadError(f"{path}: not a loadable Python file")
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except SyntaxError as exc:
        raise ProcedureLoadError(f"{path}:{exc.lineno}: syntax error: {exc.msg}") from exc
    except Exception as exc:  # noqa: BLE001 - any import-time error is the file's fault
        raise ProcedureLoadError(f"{path}: importing the procedure raised "
                                 f"{type(exc).__name__}: {exc}") from exc
    sys.modules.pop(mod_name, None)
    header = getattr(module, "HEADER", None)
    if not isinstance(header, dict):
        raise ProcedureLoadError(f"{path}: a procedure needs a HEADER dict with "
                                 f"{', '.join(REQUIRED)}")
    missing = [k for k in REQUIRED if k not in header]
    if missing:
        raise ProcedureLoadError(f"{path}: HEADER misses {', '.join(missing)}")
    if header["status"] not in STATUSES:
        raise ProcedureLoadError(f"{path}: HEADER status must be one of {', '.join(STATUSES)}, "
                                 f"got {header['status']!r}")
    if header.get("kind", "nominal") not in KINDS:
        raise ProcedureLoadError(f"{path}: HEADER kind must be one of {', '.join(KINDS)}, "
                                 f"got {header['kind']!r}")
    if not isinstance(header["preconditions"], (list, tuple)):
        raise ProcedureLoadError(f"{path}: HEADER preconditions must be a list of sentences")
    main = getattr(module, "main", None)
    if not callable(main):
        raise ProcedureLoadError(f"{path}: a procedure needs a main(**params) function")
    params = {n: p.default for n, p in inspect.signature(main).parameters.items()
              if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
    return Procedure(path.stem, path, dict(header), main, source, params, source_sha256(raw))


def discover(directory: Path | None = None) -> list[Procedure]:
    """Every loadable procedure in the folder (files starting with ``_`` are skipped).

    Raises:
        ProcedureLoadError: The first procedure that does not load.
    """
    d = directory or default_dir()
    return [load(p) for p in sorted(d.glob("*.py")) if not p.stem.startswith("_")]


_STATUS_RE = re.compile(r"""(["']status["']\s*:\s*)["'](draft|approved)["']""")
_STATUS_BYTES_RE = re.compile(rb"""(["']status["']\s*:\s*)["'](draft|approved)["']""")


def source_sha256(raw: bytes) -> str:
    """Hex SHA-256 of a procedure file's bytes with its first ``"status": ...`` entry read as
    ``"draft"``: what a validation campaign vouches for, unchanged when approval rewrites the
    status (of this procedure or of one it calls)."""
    return hashlib.sha256(_STATUS_BYTES_RE.sub(rb'\1"draft"', raw, count=1)).hexdigest()


def set_status(path: Path, status: str) -> None:
    """Rewrite the ``"status"`` entry of a procedure's HEADER in place.

    Raises:
        ProcedureLoadError: Unknown status, or no literal ``"status": "..."`` entry to rewrite.
    """
    if status not in STATUSES:
        raise ProcedureLoadError(f"status must be one of {', '.join(STATUSES)}")
    text = path.read_text()
    new, n = _STATUS_RE.subn(lambda m: f'{m.group(1)}"{status}"', text, count=1)
    if n != 1:
        raise ProcedureLoadError(f"{path}: no literal \"status\": \"draft|approved\" in HEADER "
                                 "to rewrite; edit the header by hand")
    path.write_text(new)


def resolve_call(name: str | Path, caller: str | Path | None) -> Path:
    """The file ``call(name)`` runs when called from the procedure file ``caller``: a path to
    a ``.py`` file as given, else ``NAME.py`` in the caller's folder, else in
    :func:`default_dir`.

    Raises:
        ProcedureLoadError: No such procedure in either folder.
    """
    p = Path(name)
    if p.suffix == ".py" and p.exists():
        return p.resolve()
    if caller is not None:
        cand = Path(caller).parent / f"{name}.py"
        if cand.is_file():
            return cand.resolve()
    return resolve(name)


def _literal_calls(source: str) -> Iterator[str]:
    """First arguments of ``call("...")`` written as string literals in a procedure's source."""
    try:
        tree = ast.parse(source)
    except SyntaxError:
        return
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and node.args:
            fn = node.func
            fname = fn.id if isinstance(fn, ast.Name) else (
                fn.attr if isinstance(fn, ast.Attribute) else "")
            a = node.args[0]
            if fname == "call" and isinstance(a, ast.Constant) and isinstance(a.value, str):
                yield a.value


def called_files(path: Path) -> list[Path]:
    """The procedure files that ``path`` calls, directly or through the procedures it calls,
    as far as the source shows (``call`` with a literal name), resolved as :func:`call` would;
    names that resolve to nothing are left out (running them fails).

    Returns:
        Resolved paths in the order found, without ``path`` itself.
    """
    top = Path(path).resolve()
    seen: dict[Path, None] = {top: None}
    todo = [top]
    while todo:
        cur = todo.pop(0)
        for ref in _literal_calls(cur.read_text()):
            try:
                f = resolve_call(ref, cur)
            except ProcedureLoadError:
                continue
            if f not in seen:
                seen[f] = None
                todo.append(f)
    return [p for p in seen if p != top]


def call(name: str, **params: Any) -> Any:
    """Run procedure ``name``'s ``main(**params)`` inside the current run (a procedure
    calling another: its steps, commands, waits and branches go into the caller's as-run log,
    under the caller's command authority; its lines are tracked in its own file).

    ``name`` is looked up as :func:`resolve_call` says: the calling procedure's folder first,
    then the repository's ``procedures/``. When it returns, the caller's step is current again.

    Returns:
        What the called ``main`` returns.

    Raises:
        ProcedureLoadError: No such procedure, or a parameter it does not take.
    """
    from ._runner import _current  # here: _runner imports this module

    run = _current.get()
    caller = run._caller_path() if run is not None else None
    if caller is None:
        f1 = sys._getframe(1).f_code.co_filename
        caller = f1 if f1.endswith(".py") else None
    proc = load(resolve_call(name, caller))
    unknown = sorted(set(params) - set(proc.params))
    if unknown:
        raise ProcedureLoadError(f"{proc.name} has no parameter(s) {', '.join(unknown)}; it "
                                 f"takes {', '.join(proc.params) or 'none'}")
    if run is None:
        return proc.main(**params)
    key = run._register(proc)
    run._log("log", f"call {proc.name} ({proc.title}) with {params}", call=key,
             procedure=proc.name, path=str(proc.path), proc_kind=proc.kind,
             sha256=proc.sha256)
    outer_step = run.current_step
    result = proc.main(**params)
    run.current_step = outer_step    # back in the caller (a failure inside keeps the inner step)
    return result
