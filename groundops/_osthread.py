"""OS-level names for the server's own threads (``top -H``, ``/proc/PID/task/*/comm``).

Python 3.11 does not name the OS thread behind a :class:`threading.Thread`, so every Python
thread of the server shows as ``python``; named, the per-thread CPU of the ingest path can be read
from outside (``groundops bench soak``'s ``server_cpu_per_packet`` figure, ``top -H``).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

_PR_SET_NAME = 15
_MAX_NAME = 15          # the kernel's limit, without the terminating NUL
_prctl = None
if sys.platform.startswith("linux"):
    try:
        _prctl = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True).prctl
    except (OSError, AttributeError):   # no libc to call: names are cosmetic, go without
        _prctl = None


def name_this_thread(name: str) -> None:
    """Give the calling thread's OS thread ``name`` (truncated to 15 bytes); no-op off Linux."""
    if _prctl is not None:
        _prctl(_PR_SET_NAME, ctypes.c_char_p(name.encode()[:_MAX_NAME]), 0, 0, 0)
