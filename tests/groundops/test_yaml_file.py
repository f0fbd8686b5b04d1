"""Campaign and policy files (groundops._yaml_file.read_mapping): a file that cannot be read or
parsed, or holds no mapping, is refused with a message naming the file and the kind of file; an
empty file is an empty mapping (every key optional)."""

from __future__ import annotations

from pathlib import Path

import pytest

from groundops.montecarlo.api import Campaign, CampaignError
from groundops.proc.api import Policy, ProcedureError

KINDS = [(Campaign, CampaignError, "campaign file"), (Policy, ProcedureError, "policy file")]


@pytest.mark.parametrize("cls, error, what", KINDS, ids=["campaign", "policy"])
def test_bad_files_are_refused_naming_the_file(tmp_path: Path, cls, error, what) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("a: [1, 2\n")
    with pytest.raises(error, match=f"cannot read {what} .*bad.yaml"):
        cls.from_file(bad)
    with pytest.raises(error, match=f"cannot read {what} .*missing.yaml"):
        cls.from_file(tmp_path / "missing.yaml")
    seq = tmp_path / "list.yaml"
    seq.write_text("- 1\n- 2\n")
    with pytest.raises(error, match=f"{what} .*list.yaml must hold a mapping"):
        cls.from_file(seq)


@pytest.mark.parametrize("cls, error, what", KINDS, ids=["campaign", "policy"])
def test_an_empty_file_gives_the_defaults(tmp_path: Path, cls, error, what) -> None:
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    assert cls.from_file(empty) == cls.from_mapping({})
