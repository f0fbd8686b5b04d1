"""Ground telemetry: sequence gaps, limit checking per mode, alarm life cycle, events."""

from __future__ import annotations

from groundops.dictionary import load
from groundops.telemetry import TelemetryStore

D = load()


def _gnc(**over):
    vals = {p.name: (0, 0.0) for p in D.packets["GNC"].parameters}
    vals["gnc_mode"] = (0, "NORMAL")
    for k, v in over.items():
        vals[k] = (v, v)
    return vals


def test_sequence_gaps_lost_packets_wraparound_and_restart():
    st = TelemetryStore(D)
    for seq in (10, 11, 12, 15, 16):          # 13 and 14 missing
        st.count_packet(0x42, seq, 0)
    for seq in (16382, 16383, 0, 1):          # a jump, then the 14-bit wrap (not a gap)
        st.count_packet(0x42, seq, 0)
    totals = st.link_totals()
    assert totals["tm_gaps"] == 2 and totals["tm_lost"] == 2 + (16382 - 17)
    assert totals["tm_packets"] == 9
    st2 = TelemetryStore(D)
    for seq in (5, 6, 0, 1):                  # the vehicle rebooted: counts restart at 0
        st2.count_packet(0x42, seq, 0)
    assert st2.link_totals()["tm_gaps"] == 0 and st2.link_totals()["tm_restarts"] == 1


def test_limits_raise_escalate_acknowledge_and_clear():
    st = TelemetryStore(D)
    _, alarms = st.update_packet("GNC", _gnc(rate_x_dps=0.5), 1, 1)
    assert alarms == []
    _, alarms = st.update_packet("GNC", _gnc(rate_x_dps=1.5), 2, 2)     # warning range ±1
    assert [(a.parameter, a.severity, a.state) for a in alarms] == [("rate_x_dps", "warning",
                                                                     "active")]
    aid = alarms[0].id
    st.acknowledge(aid, "op", 3)
    _, alarms = st.update_packet("GNC", _gnc(rate_x_dps=-3.5), 4, 4)    # critical ±3
    assert alarms[0].id == aid and alarms[0].severity == "critical" and alarms[0].state == "active"
    _, alarms = st.update_packet("GNC", _gnc(rate_x_dps=0.0), 5, 5)
    assert alarms[0].in_limits and alarms[0].state == "active"         # latched until acked
    st.acknowledge(aid, "fd", 6)
    assert st.alarms[aid].state == "cleared" and st.alarm_list() == []
    _, alarms = st.update_packet("GNC", _gnc(rate_x_dps=2.0), 7, 7)
    assert alarms[0].id != aid                                          # a new alarm


def test_limits_follow_the_mode():
    st = TelemetryStore(D)
    values, alarms = st.update_packet("GNC", _gnc(sun_angle_deg=40.0), 1, 1)
    assert values["sun_angle_deg"]["limit"] == "critical"              # NORMAL: critical > 30
    safe = _gnc(sun_angle_deg=40.0)
    safe["gnc_mode"] = (1, "SAFE")
    values, _ = st.update_packet("GNC", safe, 2, 2)
    assert values["sun_angle_deg"]["limit"] == "ok"                    # SAFE: warning > 45
    nan = _gnc(sun_angle_deg=float("nan"))
    values, _ = st.update_packet("GNC", nan, 3, 3)
    assert values["sun_angle_deg"]["value"] is None                     # JSON-safe


def test_staleness_and_events():
    st = TelemetryStore(D)
    st.update_packet("GNC", _gnc(), 1, 1_000_000_000)
    assert not st.parameter("q_BI_w", 1_200_000_000)["stale"]
    assert st.parameter("q_BI_w", 1_400_000_000)["stale"]              # 3 intervals of 100 ms
    assert st.parameter("fuel_kg", 1_000_000_000)["stale"]             # never received
    ev = st.add_onboard_event(D.events["TC_REJECTED"], {"service": 3, "subtype": 31,
                                                        "code": 0x0201}, 5, 6)
    assert "0x0201" in ev.message and st.event_list()[0]["name"] == "TC_REJECTED"


def test_the_cleared_alarm_history_is_bounded_and_open_alarms_are_kept():
    """A parameter that goes out of limits, is acknowledged and comes back, again and again
    (and a link alarm doing the same): the history keeps the newest CLEARED_ALARM_MEMORY
    cleared alarms, newest first, and never drops an open one."""
    from groundops.telemetry import CLEARED_ALARM_MEMORY

    st = TelemetryStore(D)
    _, held = st.update_packet("GNC", _gnc(rate_y_dps=1.5), 0, 0)       # stays open throughout
    n = CLEARED_ALARM_MEMORY + 50
    t = 1
    for _ in range(n):
        _, a = st.update_packet("GNC", _gnc(rate_x_dps=1.5, rate_y_dps=1.5), t, t)
        st.acknowledge(a[0].id, "op", t + 1)
        st.update_packet("GNC", _gnc(rate_y_dps=1.5), t + 2, t + 2)
        link = st.condition_alarm("link", True, severity="warning", value="LOS",
                                  limit="AOS", now_ns=t + 3)
        st.acknowledge(link.id, "op", t + 4)
        st.condition_alarm("link", False, severity="warning", value="AOS", limit="AOS",
                           now_ns=t + 5)
        t += 6
    hist = st.alarm_list(include_cleared=True)
    cleared = [a for a in hist if a["state"] == "cleared"]
    assert len(cleared) == CLEARED_ALARM_MEMORY
    assert [a["id"] for a in cleared] == sorted((a["id"] for a in cleared), reverse=True)
    assert max(a["id"] for a in cleared) == 1 + 2 * n              # the newest is kept
    assert [a["parameter"] for a in st.alarm_list()] == ["rate_y_dps"]
    assert st.alarm_list()[0]["id"] == held[0].id
    _, a = st.update_packet("GNC", _gnc(rate_x_dps=1.5, rate_y_dps=1.5), t, t)
    assert a[0].id == 2 + 2 * n and a[0].state == "active"         # ids go on
