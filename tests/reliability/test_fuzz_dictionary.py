"""Fuzzing the dictionary loader (issue 9, "Bad input"): a mutated spacecraft dictionary
(removed keys, wrong types, bad ranges, duplicate names and ids, unknown references, unknown
keys, damaged YAML) either loads or raises :class:`~groundops.errors.DictionaryError` naming the
file and the offending entry: never a bare KeyError, TypeError or AttributeError. A mutation that
breaks a rule must be refused. The properties live in :class:`groundops._bench_fuzz.DictTarget`.

Most cases mutate a reduced document (every feature of the format, a tenth of the parse time);
a few mutate the packaged file itself.

Budget: ``GROUNDOPS_FUZZ_EXAMPLES`` (default 200) / 4 examples (a load is tens of ms: YAML).
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from groundops._bench_fuzz import DictTarget, NumpyDraw, _dump, dict_case, hypothesis_draw
from groundops.errors import DictionaryError
from tests.reliability._fuzz import EXAMPLES as BASE_EXAMPLES
from tests.reliability._fuzz import fuzz_settings

EXAMPLES = BASE_EXAMPLES // 4
FUZZ = fuzz_settings(EXAMPLES)


@pytest.fixture(scope="module")
def target(tmp_path_factory) -> DictTarget:
    return DictTarget(tmp_path_factory.mktemp("dictionary_fuzz"))


@pytest.fixture(scope="module")
def full(tmp_path_factory) -> DictTarget:
    return DictTarget(tmp_path_factory.mktemp("dictionary_fuzz_full"), full=True)


@FUZZ
@given(data=st.data())
def test_a_mutated_dictionary_loads_or_raises_a_dictionary_error_naming_the_entry(target, data):
    target.check(dict_case(hypothesis_draw(data), target.base))


@settings(FUZZ, max_examples=max(3, EXAMPLES // 12))
@given(data=st.data())
def test_mutations_of_the_packaged_dictionary_too(full, data):
    full.check(dict_case(hypothesis_draw(data), full.base))


def test_the_fuzzer_reaches_every_kind_of_mutation(tmp_path):
    t = DictTarget(tmp_path)
    draw = NumpyDraw(np.random.default_rng(20261213))
    for _ in range(90):
        t.check(t.case(draw))
    kinds = {o.split(":")[1] for o in t.outcomes if o.startswith("refused:")}
    assert {"remove", "wrong_type", "bad_range", "duplicate", "rename", "unknown_ref",
            "unknown_key", "top_level"} <= kinds
    assert t.outcomes["loaded"] > 0          # benign mutations exist and are not refused


def _refused(target: DictTarget, doc) -> DictionaryError:
    target.path.write_text(_dump(doc), encoding="utf-8")
    from groundops.dictionary import load

    with pytest.raises(DictionaryError) as info:
        load(target.path)
    return info.value


def _named(base, section, name):
    return next(i for i, x in enumerate(base[section]) if x["name"] == name)


@pytest.mark.parametrize("section", ["packets", "events", "failure_codes"])
def test_two_entries_with_one_name_are_refused(target, section):
    """Regression: packets, events and failure codes with the same name (different SID, id or
    code) loaded, and the second silently replaced the first."""
    doc = copy.deepcopy(target.base)
    doc[section][1]["name"] = doc[section][0]["name"]
    err = _refused(target, doc)
    assert f"{section}[1]" in err.entry and "duplicate" in err.reason


def test_two_event_arguments_with_one_name_are_refused(target):
    doc = copy.deepcopy(target.base)
    ev = doc["events"][_named(doc, "events", "MODE_CHANGE")]
    ev["args"][1]["name"] = ev["args"][0]["name"]
    assert "duplicate argument" in _refused(target, doc).reason


@pytest.mark.parametrize("key,value", [("args", 5), ("args", True), ("allowed_modes", 2.5),
                                       ("allowed_modes", [["NORMAL"]])])
def test_a_command_list_of_the_wrong_type_is_refused(target, key, value):
    """Regression: these raised TypeError (not iterable, unhashable)."""
    doc = copy.deepcopy(target.base)
    i = _named(doc, "commands", "SET_MODE")
    doc["commands"][i][key] = value
    err = _refused(target, doc)
    assert f"commands[{i}] (SET_MODE)" in err.entry


@pytest.mark.parametrize("where,value", [("enumerations", [1]), ("mode_graph", {"a": 1}),
                                         ("enum_ref", []), ("extra_keys", None)])
def test_other_shapes_that_crashed_the_loader_are_refused(target, where, value):
    """Regression: AttributeError (enumerations a list), TypeError (a mapping as a command or
    enumeration reference; int and str unknown keys side by side)."""
    doc = copy.deepcopy(target.base)
    if where == "enumerations":
        doc["enumerations"] = value
    elif where == "mode_graph":
        doc["mode_graph"][0]["command"] = value
    elif where == "enum_ref":
        doc["commands"][_named(doc, "commands", "SET_MODE")]["args"][0]["enum"] = value
    else:
        doc[7] = 1
        doc["colour"] = 2
    err = _refused(target, doc)
    assert err.entry and str(target.path) in str(err)
