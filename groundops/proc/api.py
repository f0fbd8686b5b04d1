"""The procedure engine's public names (``groundops.api`` re-exports them).

Procedure code::

    from groundops.api import send, wait_for, verify, tm, step, prompt, sleep, log, branch
    from groundops.api import equals, within, greater_than, less_than, all_of, event

Running one::

    from groundops.api import LockstepRehearsal, LockstepBackend, ProcedureRun, Policy
    with LockstepRehearsal("lunar-orbit", seed=1) as reh:
        run = ProcedureRun("delta_v_burn", LockstepBackend(reh), policy=Policy()).run()
        assert run.state == "completed", run.error
"""

from ..lockstep import LockstepRehearsal as LockstepRehearsal
from ._asrun import AsRunEntry as AsRunEntry
from ._backends import ASRUN_TOPIC as ASRUN_TOPIC
from ._backends import GroundBackend as GroundBackend
from ._backends import LockstepBackend as LockstepBackend
from ._library import Procedure as Procedure
from ._library import default_dir as procedures_dir
from ._library import discover as discover_procedures
from ._library import load as load_procedure
from ._predicates import Predicate as Predicate
from ._predicates import all_of as all_of
from ._predicates import any_of as any_of
from ._predicates import bits_set as bits_set
from ._predicates import equals as equals
from ._predicates import event as event
from ._predicates import greater_than as greater_than
from ._predicates import less_than as less_than
from ._predicates import near as near
from ._predicates import not_ as not_
from ._predicates import not_equals as not_equals
from ._predicates import one_of as one_of
from ._predicates import within as within
from ._runner import Policy as Policy
from ._runner import ProcCommandHandle as ProcCommandHandle
from ._runner import ProcedureRun as ProcedureRun
from ._runner import branch as branch
from ._runner import current_run as current_run
from ._runner import log as log
from ._runner import od_state as od_state
from ._runner import onboard_time_s as onboard_time_s
from ._runner import prompt as prompt
from ._runner import send as send
from ._runner import sleep as sleep
from ._runner import step as step
from ._runner import tm as tm
from ._runner import verify as verify
from ._runner import wait_for as wait_for
from ._validate import FaultSpec as FaultSpec
from ._validate import approval_problems as approval_problems
from ._validate import approve as approve_procedure
from ._validate import validate as validate_procedure
from .errors import AuthorityError as AuthorityError
from .errors import CommandFailed as ProcedureCommandFailed
from .errors import ProcedureAborted as ProcedureAborted
from .errors import ProcedureError as ProcedureError
from .errors import ProcedureLoadError as ProcedureLoadError
from .errors import PromptTimeout as PromptTimeout
from .errors import VerificationFailed as VerificationFailed
from .errors import WaitTimeout as WaitTimeout

__all__ = [
    "ASRUN_TOPIC", "AsRunEntry", "AuthorityError", "GroundBackend", "LockstepBackend",
    "LockstepRehearsal", "Policy", "Predicate", "ProcCommandHandle", "Procedure",
    "ProcedureAborted", "ProcedureCommandFailed", "ProcedureError", "ProcedureLoadError",
    "ProcedureRun", "PromptTimeout", "VerificationFailed", "WaitTimeout", "all_of", "any_of",
    "bits_set", "branch", "current_run", "discover_procedures", "equals", "event",
    "greater_than", "less_than", "load_procedure", "log", "near", "od_state", "onboard_time_s", "not_", "not_equals", "one_of",
    "procedures_dir", "prompt", "send", "sleep", "step", "tm", "verify", "wait_for", "within",
    "FaultSpec", "approval_problems", "approve_procedure", "validate_procedure",
]
