"""Procedure files: plain Python modules in ``procedures/`` with a ``HEADER`` and a ``main``.

A procedure module looks like this::

    HEADER = {
        "title": "Delta-V burn",
        "purpose": "Configure, arm and verify the sequencer for one manoeuvre.",
        "preconditions": ["NORMAL mode", "sequencer IDLE"],
        "status": "draft",                  # or "approved"
        "scenario": "lunar-orbit",          # where tests and validation campaigns start it
    }

    from groundops.api import send, wait_for, equals, step

    def main(dv_mps: float = 1.0) -> None:
        step("Configure")
        ...

``main``'s keyword arguments are the procedure's parameters.
"""

from __future__ import annotations

import importlib.util
import inspect
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import ProcedureLoadError

STATUSES = ("draft", "approved")
REQUIRED = ("title", "purpose", "preconditions", "status")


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
    """

    name: str
    path: Path
    header: dict[str, Any]
    main: Callable[..., Any]
    source: str
    params: dict[str, Any] = field(default_factory=dict)

    @property
    def title(self) -> str:
        """Header title."""
        return str(self.header["title"])

    def summary(self) -> dict[str, Any]:
        """JSON-ready listing entry."""
        return {"name": self.name, "path": str(self.path), **{k: self.header.get(k) for k in
                (*REQUIRED, "scenario")},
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
    if not isinstance(header["preconditions"], (list, tuple)):
        raise ProcedureLoadError(f"{path}: HEADER preconditions must be a list of sentences")
    main = getattr(module, "main", None)
    if not callable(main):
        raise ProcedureLoadError(f"{path}: a procedure needs a main(**params) function")
    params = {n: p.default for n, p in inspect.signature(main).parameters.items()
              if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
    return Procedure(path.stem, path, dict(header), main, source, params)


def discover(directory: Path | None = None) -> list[Procedure]:
    """Every loadable procedure in the folder (files starting with ``_`` are skipped).

    Raises:
        ProcedureLoadError: The first procedure that does not load.
    """
    d = directory or default_dir()
    return [load(p) for p in sorted(d.glob("*.py")) if not p.stem.startswith("_")]


_STATUS_RE = re.compile(r"""(["']status["']\s*:\s*)["'](draft|approved)["']""")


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


def call(name: str, **params: Any) -> Any:
    """Run library procedure ``name``'s ``main(**params)`` inside the current run (a procedure
    calling another: its steps, commands, waits and branches go into the caller's as-run log,
    under the caller's command authority).

    Returns:
        What the called ``main`` returns.

    Raises:
        ProcedureLoadError: No such procedure, or a parameter it does not take.
    """
    proc = load(name)
    unknown = sorted(set(params) - set(proc.params))
    if unknown:
        raise ProcedureLoadError(f"{proc.name} has no parameter(s) {', '.join(unknown)}; it "
                                 f"takes {', '.join(proc.params) or 'none'}")
    from ._runner import _current  # here: _runner imports this module

    run = _current.get()
    if run is not None:
        run._log("log", f"call {proc.name} ({proc.title}) with {params}")
    return proc.main(**params)
