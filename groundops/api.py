"""The public names of groundops, in one place (like skyfield's ``api.py``).

>>> from groundops.api import load_dictionary, GroundClient   # doctest: +SKIP
"""

from .client import CommandFailed as CommandFailed
from .client import CommandHandle as CommandHandle
from .client import GroundClient as GroundClient
from .dictionary import Dictionary as Dictionary
from .dictionary import load as load_dictionary
from .errors import ArgumentError as ArgumentError
from .errors import DictionaryError as DictionaryError
from .errors import GroundopsError as GroundopsError
from .ground import GroundSegment as GroundSegment
from .lockstep import LockstepRehearsal as LockstepRehearsal
from .proc.api import *  # noqa: F403 - the procedure language and runner, listed in proc/api.py
from .proc.api import __all__ as _proc_all

__all__ = [
    "ArgumentError", "CommandFailed", "CommandHandle", "Dictionary", "DictionaryError",
    "GroundClient", "GroundSegment", "GroundopsError", "load_dictionary", *_proc_all,
]
