"""Reading a YAML (or JSON) file that must hold a mapping: campaign files and policy files."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def read_mapping(path: str | Path, what: str, error: type[Exception]) -> dict[str, Any]:
    """The mapping in the YAML file ``path``.

    Args:
        path: The file.
        what: What the file is, for messages ("campaign file", "policy file").
        error: Exception class raised, with a message naming the file.

    Raises:
        error: The file cannot be read or parsed, or does not hold a mapping (an empty file
            is an empty mapping).
    """
    import yaml

    try:
        data = yaml.safe_load(Path(path).read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise error(f"cannot read {what} {path}: {exc}") from exc
    if not isinstance(data, dict):
        raise error(f"{what} {path} must hold a mapping")
    return data
