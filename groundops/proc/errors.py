"""Errors of the procedure engine; each message says what happened and what to do."""

from __future__ import annotations

from typing import Any

from ..errors import GroundopsError


class ProcedureError(GroundopsError):
    """Base of every procedure error."""


class ProcedureLoadError(ProcedureError):
    """A procedure file cannot be loaded (missing, syntax error, bad header)."""


class CommandFailed(ProcedureError):
    """A command sent by a procedure failed or timed out.

    Attributes:
        name: Command name.
        stage: The stage that failed or timed out (``accepted``, ``started``, ``completed``...).
        code: Onboard failure code, or None.
        record: The command record (dict) as the ground has it.
    """

    def __init__(self, name: str, stage: str, code: int | None, message: str,
                 record: dict[str, Any] | None = None) -> None:
        self.name, self.stage, self.code, self.record = name, stage, code, record or {}
        code_s = f" (onboard code 0x{code:04X})" if code is not None else ""
        super().__init__(f"{name} failed at stage '{stage}'{code_s}: {message}")


class VerificationFailed(ProcedureError):
    """``verify`` found the predicate false.

    Attributes:
        description: The predicate in words.
        observed: The values seen, by parameter name.
    """

    def __init__(self, description: str, observed: dict[str, Any]) -> None:
        self.description, self.observed = description, observed
        seen = ", ".join(f"{k} = {v!r}" for k, v in observed.items())
        super().__init__(f"verification failed: expected {description}; saw {seen}")


class WaitTimeout(ProcedureError):
    """``wait_for`` did not see the predicate true within its timeout (onboard seconds)."""

    def __init__(self, description: str, timeout_s: float, observed: dict[str, Any]) -> None:
        self.description, self.timeout_s, self.observed = description, timeout_s, observed
        seen = ", ".join(f"{k} = {v!r}" for k, v in observed.items())
        super().__init__(f"timed out after {timeout_s:g} s (onboard) waiting for {description}; "
                         f"last seen {seen}")


class PromptTimeout(ProcedureError):
    """Nobody answered a prompt in time."""


class ProcedureAborted(ProcedureError):
    """The procedure was aborted (by an operator, a policy or a failure)."""


class AuthorityError(ProcedureError):
    """Command authority is held by someone else."""
