"""pytest fixture ``procedure``: run a library procedure in lockstep as a test.

Enable with ``pytest_plugins = ["groundops.proc.pytest_plugin"]`` in a ``conftest.py``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest

from ._runner import ProcedureRun
from .testing import run_procedure


@pytest.fixture
def procedure(tmp_path: Any) -> Callable[..., ProcedureRun]:
    """``procedure(name, **kwargs) -> ProcedureRun``: :func:`run_procedure` with the run's
    archive in the test's temporary folder (``run.archive_dir``); prints the as-run log of a
    run that did not complete."""

    def go(name: str, **kwargs: Any) -> ProcedureRun:
        kwargs.setdefault("archive_dir", tmp_path / "archive")
        run, reh = run_procedure(name, **kwargs)
        run.archive_dir = kwargs["archive_dir"]  # type: ignore[attr-defined]
        run.rehearsal = reh  # type: ignore[attr-defined]
        if run.state != "completed":
            print(run.export("md"))
        return run

    return go
