"""Run procedures as tests: :func:`run_procedure` (lockstep, deterministic) and the pytest
fixture ``procedure`` (:mod:`groundops.proc.pytest_plugin`)::

    def test_doi(procedure):
        run = procedure("doi", seed=3)
        assert run.state == "completed", run.error
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from ..lockstep import LockstepRehearsal
from ._backends import LockstepBackend
from ._library import Procedure, load
from ._runner import Policy, ProcedureRun


def run_procedure(procedure: str | Path | Procedure, *, scenario: str | None = None,
                  seed: int = 0, params: Mapping[str, Any] | None = None,
                  policy: Policy | None = None, archive_dir: Path | None = None,
                  setup: Callable[[LockstepRehearsal], None] | None = None,
                  user: str = "test") -> tuple[ProcedureRun, LockstepRehearsal]:
    """Run a procedure to its end against a fresh lockstep rehearsal.

    Args:
        procedure: Name in ``procedures/``, a path, or a loaded procedure.
        scenario: Scenario; default the procedure header's ``scenario`` (else lunar-orbit).
        seed: Scenario seed.
        params: Procedure parameters.
        policy: Unattended policy (default: answer the first choice, release critical
            commands, a failure ends the run).
        archive_dir: Write the run's MCAP file there (None: no archive).
        setup: Called with the rehearsal before the procedure starts (faults, a coast...).
        user: Name the commands are logged under.

    Returns:
        The finished run and the rehearsal (closed: its archive file is complete).
    """
    proc = procedure if isinstance(procedure, Procedure) else load(procedure)
    reh = LockstepRehearsal(scenario or proc.header.get("scenario", "lunar-orbit"), seed,
                            archive_dir=archive_dir)
    try:
        reh.advance(1.0)          # first housekeeping in the ground's store
        if setup is not None:
            setup(reh)
        run = ProcedureRun(proc, LockstepBackend(reh), params=params, user=user,
                           policy=policy or Policy())
        run.run()
    finally:
        reh.close()
    return run, reh
