"""The audit trail: who did what, when, from where.

Every request that changes anything (every HTTP method but GET, HEAD and OPTIONS) is recorded
after it was answered: ground time, user (when the token was valid), client address, method,
path, status and, for the operations that matter most, what was asked (command name and
arguments, simctl request, procedure and run actions). Records go to the archive (topic
``/audit``, schema ``groundops.Audit``) and stay queryable in memory (``GET /api/audit``).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

AUDIT_TOPIC = "/audit"
MEMORY = 100_000
"""Records kept in memory (the archive keeps all)."""


@dataclass
class AuditRecord:
    """One audited request."""

    seq: int
    ground_ns: int
    user: str | None
    client: str | None
    method: str
    path: str
    status: int
    detail: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return asdict(self)


class AuditTrail:
    """Thread-safe audit records with an archive sink.

    Args:
        sink: Called with each record (archive writer), or None.
        clock_ns: Ground clock.
    """

    def __init__(self, sink: Callable[[AuditRecord], None] | None = None,
                 clock_ns: Callable[[], int] = time.time_ns) -> None:
        self._sink = sink
        self._clock = clock_ns
        self._lock = threading.Lock()
        self._records: deque[AuditRecord] = deque(maxlen=MEMORY)
        self._seq = 0

    def record(self, *, user: str | None, client: str | None, method: str, path: str,
               status: int, **detail: Any) -> AuditRecord:
        """Append one record."""
        with self._lock:
            self._seq += 1
            rec = AuditRecord(self._seq, self._clock(), user, client, method, path, status,
                              detail)
            self._records.append(rec)
        if self._sink is not None:
            self._sink(rec)
        return rec

    def query(self, *, user: str | None = None, path_prefix: str | None = None,
              since_ns: int | None = None, limit: int = 1000) -> list[dict[str, Any]]:
        """Records matching every filter given, newest first."""
        with self._lock:
            recs = list(self._records)
        out = []
        for r in reversed(recs):
            if user is not None and r.user != user:
                continue
            if path_prefix is not None and not r.path.startswith(path_prefix):
                continue
            if since_ns is not None and r.ground_ns < since_ns:
                continue
            out.append(r.as_dict())
            if len(out) >= limit:
                break
        return out
