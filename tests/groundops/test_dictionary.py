"""The spacecraft dictionary: the packaged one loads; malformed ones fail with file, entry, reason."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from groundops.dictionary import DEFAULT_DICTIONARY, load
from groundops.errors import ArgumentError, DictionaryError


def test_packaged_dictionary_loads():
    d = load()
    assert set(d.modes) == {"NORMAL", "SAFE", "RATE_SAFE", "DESCENT", "LANDED"}
    assert d.transition_allowed("NORMAL", "SAFE", "autonomous")
    assert d.transition_allowed("RATE_SAFE", "SAFE")
    assert not d.transition_allowed("SAFE", "RATE_SAFE")       # only autonomous
    assert d.commands["SET_FDIR"].is_critical and d.commands["SET_FDIR"].criticality_reason
    assert d.packets["GNC"].interval_ms == 100 and d.packets["SYSTEM"].interval_ms == 1000
    # 10 Hz GNC packet: mode + 4 f32 + 3 i16 + f32 + bool + f32 + u16 + u8, then the thruster
    # FDIR's declared-failed and firing-confirmation masks (2 u16)
    assert d.packets["GNC"].layout.size == 1 + 16 + 6 + 4 + 1 + 4 + 2 + 1 + 2 + 2


def test_descent_packet_carries_the_navigation_state_at_10_hz():
    """Issue 4: descent telemetry at ≥ 10 Hz with phase, altitude, speeds, t_go, thrust,
    propellant and the navigation state (MCI position f64 as in ORBIT, velocity f32, the mass
    estimate), byte-exact through the packet codec."""
    d = load()
    pk = d.packets["DESCENT"]
    assert pk.interval_ms == 100
    names = [p.name for p in pk.parameters]
    nav = ["nav_r_BM_I_x_m", "nav_r_BM_I_y_m", "nav_r_BM_I_z_m", "nav_v_BM_I_x_mps",
           "nav_v_BM_I_y_mps", "nav_v_BM_I_z_mps", "nav_mass_est_kg"]
    for n in ("descent_phase", "nav_alt_m", "nav_vh_mps", "nav_vv_mps", "t_go_s",
              "thrust_cmd_n", "prop_kg", *nav):
        assert n in names, n
    units = {p.name: (p.type, p.unit) for p in pk.parameters}
    assert [units[n] for n in nav] == [("f64", "m")] * 3 + [("f32", "m/s")] * 3 + [("f32", "kg")]
    # the 18 parameters before (enum u8, 10 f32, 4 bool, 2 u8, u16: 49 bytes) + 3 f64 + 4 f32,
    # and the LLRF status words and PSPO residuals (2 bool + 2 f32)
    assert pk.layout.size == 49 + 24 + 16 + 2 + 8
    values = {p.name: 0 for p in pk.parameters}
    values.update(descent_phase="BRAKING", nav_r_BM_I_x_m=1_750_123.456789,
                  nav_v_BM_I_z_mps=-1234.5, nav_mass_est_kg=447.25)
    out = pk.decode(pk.encode(values))
    assert out["nav_r_BM_I_x_m"][1] == 1_750_123.456789        # f64: no rounding
    assert out["nav_v_BM_I_z_mps"][1] == -1234.5 and out["nav_mass_est_kg"][1] == 447.25


def _broken(tmp_path: Path, edit) -> Path:
    doc = yaml.safe_load(DEFAULT_DICTIONARY.read_text())
    edit(doc)
    path = tmp_path / "dict.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.mark.parametrize("edit, entry, reason", [
    (lambda d: d["commands"][1]["args"][0].update(type="u9"), "commands[1] (SET_MODE).args[0]",
     "unknown type 'u9'"),
    (lambda d: d["commands"][2].pop("criticality_reason"), "commands[2] (SET_FDIR)",
     "criticality_reason"),
    (lambda d: d["commands"][3].update(service=17, subtype=1), "commands[3] (SET_HK_INTERVAL)",
     "duplicate (apid, service, subtype)"),
    (lambda d: d["mode_graph"].insert(0, {"from": "NORMAL", "to": "ORBITING",
                                          "kind": "commanded"}),
     "mode_graph[0]", "unknown mode 'ORBITING'"),
    (lambda d: d["packets"][0]["parameters"][5]["limits"].update(warning=[2.0, 1.0]),
     "packets[0] (GNC).parameters[5] (rate_x_dps).limits.warning", "above high"),
    (lambda d: d["packets"][1]["parameters"][0].update(name="q_BI_w"),
     "packets[1] (ORBIT).parameters[0]", "duplicate parameter"),
    (lambda d: d["commands"][3]["args"][1].update(min=10, max=5),
     "commands[3] (SET_HK_INTERVAL).args[1] (interval_ms)", "min 10 is above max 5"),
    (lambda d: d["events"][1]["args"][0].update(enum="nope"), "events[1] (MODE_CHANGE).args[0]",
     "unknown enumeration 'nope'"),
    (lambda d: d.update(format_version=7), "format_version", "unsupported"),
])
def test_malformed_dictionary_names_file_entry_reason(tmp_path, edit, entry, reason):
    path = _broken(tmp_path, edit)
    with pytest.raises(DictionaryError) as err:
        load(path)
    assert err.value.path == path
    assert err.value.entry.startswith(entry), err.value.entry
    assert reason in err.value.reason
    assert str(path) in str(err.value)


def test_not_yaml_and_missing_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("commands: [unclosed")
    with pytest.raises(DictionaryError, match="not valid YAML"):
        load(bad)
    with pytest.raises(DictionaryError, match="cannot read"):
        load(tmp_path / "missing.yaml")


@pytest.mark.parametrize("args, argument, rule", [
    ({"sid": "GNC", "interval_ms": 50}, "interval_ms", "range"),
    ({"sid": "GNC", "interval_ms": 100.5}, "interval_ms", "type"),
    ({"sid": "GNC", "interval_ms": "fast"}, "interval_ms", "type"),
    ({"sid": "FOO", "interval_ms": 100}, "sid", "enum"),
    ({"sid": "GNC"}, "interval_ms", "missing"),
    ({"sid": "GNC", "interval_ms": 100, "extra": 1}, "extra", "unknown"),
])
def test_argument_validation_names_argument_and_rule(args, argument, rule):
    cmd = load().commands["SET_HK_INTERVAL"]
    with pytest.raises(ArgumentError) as err:
        cmd.encode_args(args)
    assert (err.value.argument, err.value.rule) == (argument, rule)


def test_mode_rules():
    d = load()
    d.check_command_in_mode(d.commands["SET_MODE"], {"mode": "SAFE"}, "NORMAL")
    with pytest.raises(ArgumentError) as err:
        d.check_command_in_mode(d.commands["SET_MODE"], {"mode": "RATE_SAFE"}, "NORMAL")
    assert err.value.rule == "transition" and "SAFE" in err.value.message


def test_dedicated_commands_own_their_mode_edges():
    d = load()
    assert not d.transition_allowed("NORMAL", "DESCENT")                 # not by SET_MODE
    assert d.transition_allowed("NORMAL", "DESCENT", command="DESCENT_ENTER")
    with pytest.raises(ArgumentError) as err:
        d.check_command_in_mode(d.commands["SET_MODE"], {"mode": "DESCENT"}, "NORMAL")
    assert "DESCENT" not in err.value.message.split("command")[-1]
