"""The console's server support (groundops._console_api) against a lockstep rehearsal's real
archive: extreme-preserving decimation, dictionary metadata, alarm shelving, plot history with
limit states, and archive replay (files, windows with paging, seek with the state then and the
3D view moved to the archived truth)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import argon2
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from hypothesis import given, settings
from hypothesis import strategies as st

from groundops._console_api import console_router, decimate_minmax, limit_state
from groundops.archive import iter_messages, session_files
from groundops.auth import Authenticator, UserStore, login_router
from groundops.lockstep import LockstepRehearsal

PASSWORD = "console-pass"
USERS = {"op": "operator", "fd1": "flight_director", "view": "viewer", "cond": "conductor"}
SPIKE_DPS = 2.0  # above the ±1 deg/s warning limit of rate_x_dps, below ±3 (critical, RATE_SAFE)


class AttitudeView:
    """Stands in for groundops.view3d.LanderView without update_truth."""

    def __init__(self) -> None:
        self.calls: list[tuple[list[float], dict[str, Any]]] = []

    def update_attitude(self, q: list[float], **kw: Any) -> None:
        self.calls.append((list(q), kw))


class TruthView(AttitudeView):
    """A view that has update_truth (the other helper's addition)."""

    def __init__(self) -> None:
        super().__init__()
        self.truths: list[dict[str, Any]] = []
        self.times: list[int] = []

    def update_truth(self, truth: dict[str, Any]) -> None:
        self.truths.append(truth)

    def set_time(self, obt_ns: int) -> None:
        self.times.append(obt_ns)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A lockstep rehearsal with 40 s of archive: quiet, a rate spike (an alarm), a PING."""
    tmp = tmp_path_factory.mktemp("console_api")
    reh = LockstepRehearsal("lunar-orbit", 0, archive_dir=tmp / "archive")
    reh.advance(15.0)
    t_spike = reh.clock_ns()
    assert reh.simctl({"op": "fault", "fault": "rate_spike",
                       "params": {"axis": "x", "delta_dps": SPIKE_DPS}})["ok"]
    reh.advance(10.0)
    reh.ground.send_command("PING", {}, user="op")
    reh.advance(15.0)
    assert reh.ground.archive.flush(10)
    store = UserStore(tmp / "users.json", hasher=argon2.PasswordHasher(
        time_cost=1, memory_cost=8, parallelism=1))
    for name, role in USERS.items():
        store.add(name, role, PASSWORD)
    auth = Authenticator(store)
    views = {"attitude": AttitudeView(), "truth": TruthView()}
    apps = {}
    for kind, view in views.items():
        app = FastAPI()
        app.include_router(login_router(auth))
        app.include_router(console_router(auth, lambda _r: reh.ground, view=view))
        apps[kind] = TestClient(app)
    c = apps["attitude"]
    tokens = {u: c.post("/api/login", json={"username": u, "password": PASSWORD}).json()["token"]
              for u in USERS}
    yield {"reh": reh, "clients": apps, "views": views, "tokens": tokens, "t_spike": t_spike,
           "files": session_files(tmp / "archive")}
    reh.close()


def _h(world, user):
    return {"Authorization": f"Bearer {world['tokens'][user]}"}


def _get(world, path, user="view", kind="attitude", **params):
    r = world["clients"][kind].get(path, headers=_h(world, user), params=params)
    assert r.status_code == 200, r.text
    return r.json()


# -- decimation ---------------------------------------------------------------------------------
LIMITS = [None, "ok", "warning", "critical"]
RANK = {None: 0, "ok": 0, "warning": 1, "critical": 2}


def _buckets(rows, n):
    t0, t1 = rows[0][0], rows[-1][0]
    span = t1 - t0
    out: dict[int, list] = {}
    for r in rows:
        b = 0 if span <= 0 else min(n - 1, int((r[0] - t0) / span * n))
        out.setdefault(b, []).append(r)
    return out


@settings(max_examples=60, deadline=None)
@given(values=st.lists(st.one_of(st.none(), st.floats(-1e6, 1e6)), min_size=1, max_size=600),
       limits=st.lists(st.sampled_from(LIMITS), min_size=600, max_size=600),
       gaps=st.lists(st.integers(0, 50), min_size=600, max_size=600),
       buckets=st.integers(1, 60))
def test_decimation_keeps_every_bucket_extreme_and_worst_violation(values, limits, gaps, buckets):
    t, rows = 0, []
    for i, v in enumerate(values):
        t += gaps[i]
        rows.append([t, t, v, limits[i]])
    kept = decimate_minmax(rows, buckets)
    assert len(kept) <= max(len(rows), 5 * buckets)
    # a subsequence of the input, in time order
    it = iter(rows)
    assert all(any(k is r for r in it) for k in kept)
    if len(rows) <= 5 * buckets:
        assert kept == rows
        return
    full, thin = _buckets(rows, buckets), _buckets(kept, buckets)
    for b, rs in full.items():
        ks = thin.get(b, [])
        nums = [r[2] for r in rs if r[2] is not None]
        knums = [r[2] for r in ks if r[2] is not None]
        if nums:
            assert max(knums) == max(nums) and min(knums) == min(nums)
        assert max(RANK[r[3]] for r in ks) == max(RANK[r[3]] for r in rs)
        assert ks[0] is rs[0] and ks[-1] is rs[-1]


def test_one_violating_sample_in_ten_thousand_survives_thinning_to_fifty_buckets():
    rows = [[i, i, math.sin(i / 50.0), "ok"] for i in range(10_000)]
    rows[6_543] = [6_543, 6_543, 0.2, "critical"]   # inside the envelope, flagged by its mode
    rows[1_234] = [1_234, 1_234, 7.5, "warning"]    # an extreme
    kept = decimate_minmax(rows, 50)
    assert len(kept) <= 250
    assert rows[6_543] in kept and rows[1_234] in kept


# -- metadata, history --------------------------------------------------------------------------
def test_meta_gives_limits_per_mode_enumerations_and_scenarios(world):
    m = _get(world, "/api/console/meta")
    rx = m["parameters"]["rate_x_dps"]
    assert rx["unit"] == "deg/s" and rx["packet"] == "GNC"
    assert rx["limits"] == {"warning": [-1.0, 1.0], "critical": [-3.0, 3.0]}
    sun = m["parameters"]["sun_angle_deg"]
    assert sun["limits"]["warning"] == [None, 15.0]
    assert sun["mode_limits"]["SAFE"]["critical"] == [None, 90.0]
    assert m["enumerations"]["descent_phase"][:3] == ["NONE", "PRE_DESCENT", "BRAKING"]
    assert m["packets"]["GNC"]["interval_ms"] == 100
    assert {"lunar-orbit", "capture", "parking", "descent-orbit", "pre-descent", "pdi",
            "terminal"} <= set(m["scenarios"])
    assert world["clients"]["attitude"].get("/api/console/meta").status_code == 401


def test_history_carries_limit_states_and_keeps_the_spike_when_thinned(world):
    full = _get(world, "/api/console/history", names="rate_x_dps,att_err_deg",
                max_points=200_000)["series"]
    rx = full["rate_x_dps"]
    assert rx["count"] == len(rx["samples"]) > 300          # 10 Hz for 40 s
    peak = max(rx["samples"], key=lambda s: abs(s[2]))
    # The spike is the whole delta (0.01 deg/s per count on the wire), flagged as the dictionary
    # says: |rate| above 1 deg/s is a warning.
    assert abs(abs(peak[2]) - SPIKE_DPS) < 0.05 and peak[3] == "warning"
    for o, _g, v, lim in rx["samples"]:
        assert lim == ("ok" if abs(v) <= 1.0 else "warning")
    assert all(s[3] is None for s in full["att_err_deg"]["samples"])   # no limits defined
    thin = _get(world, "/api/console/history", names="rate_x_dps", max_points=50)["series"]
    ts = thin["rate_x_dps"]["samples"]
    assert len(ts) <= 50 and peak in ts
    # onboard-time window
    o0 = rx["samples"][0][0]
    win = _get(world, "/api/console/history", names="rate_x_dps", obt_start_ns=o0 + 10**10,
               obt_end_ns=o0 + 2 * 10**10)["series"]["rate_x_dps"]["samples"]
    assert win and all(o0 + 10**10 <= s[0] < o0 + 2 * 10**10 for s in win)
    assert 95 <= len(win) <= 101                                    # 10 s at 10 Hz
    r = world["clients"]["attitude"].get("/api/console/history", headers=_h(world, "view"),
                                         params={"names": "nope"})
    assert r.status_code == 404 and "GET /api/parameters" in r.json()["detail"]


# -- shelving -----------------------------------------------------------------------------------
def test_shelve_hides_an_alarm_until_unshelved_or_expired(world):
    reh = world["reh"]
    c = world["clients"]["attitude"]
    alarms = _get(world, "/api/console/alarms")
    rate = next(a for a in alarms if a["parameter"] == "rate_x_dps")
    aid = rate["id"]
    assert rate["shelved"] is False
    seen: list[dict] = []
    reh.ground.add_listener(lambda m: seen.append(m) if m.get("type") == "alarm" else None)
    assert c.post(f"/api/alarms/{aid}/shelve", json={"minutes": 5},
                  headers=_h(world, "view")).status_code == 403
    assert c.post(f"/api/alarms/{aid}/shelve", json={"minutes": 5},
                  headers=_h(world, "cond")).status_code == 403
    assert c.post(f"/api/alarms/{aid}/shelve", json={"minutes": 0},
                  headers=_h(world, "op")).status_code == 422
    assert c.post("/api/alarms/9999/shelve", json={"minutes": 5},
                  headers=_h(world, "op")).status_code == 404
    r = c.post(f"/api/alarms/{aid}/shelve", json={"minutes": 5, "reason": "known spike"},
               headers=_h(world, "op"))
    assert r.status_code == 200, r.text
    d = r.json()
    assert d["shelved"] and d["shelved_by"] == "op" and d["shelve_reason"] == "known spike"
    assert d["shelved_until_ns"] == d["shelved_ns"] + 5 * 60 * 10**9
    assert seen and seen[-1]["id"] == aid and seen[-1]["shelved"] is True   # live stream told
    assert aid not in [a["id"] for a in _get(world, "/api/console/alarms")]
    both = _get(world, "/api/console/alarms", include_shelved="true")
    assert next(a for a in both if a["id"] == aid)["shelved"] is True
    r = c.post(f"/api/alarms/{aid}/unshelve", headers=_h(world, "fd1"))
    assert r.status_code == 200 and r.json()["shelved"] is False
    assert r.json()["unshelved_by"] == "fd1"
    assert aid in [a["id"] for a in _get(world, "/api/console/alarms")]
    assert c.post(f"/api/alarms/{aid}/unshelve", headers=_h(world, "op")).status_code == 409
    # A shelf runs out on the ground's clock (onboard time here): 0.6 s, then 1 s passes.
    assert c.post(f"/api/alarms/{aid}/shelve", json={"minutes": 0.01},
                  headers=_h(world, "op")).status_code == 200
    assert aid not in [a["id"] for a in _get(world, "/api/console/alarms")]
    reh.advance(1.0)
    assert aid in [a["id"] for a in _get(world, "/api/console/alarms")]
    # the shelve and unshelve are in the archive's alarm audit trail
    assert reh.ground.archive.flush(10)
    recs = [m.json() for m in iter_messages(world["files"], topics=["/alarms"])]
    assert [r.get("shelved") for r in recs if r["id"] == aid and "shelved" in r][:2] == \
        [True, False]


# -- replay -------------------------------------------------------------------------------------
def test_files_lists_the_recording_with_its_span(world):
    files = _get(world, "/api/archive/files")
    assert len(files) == 1
    f = files[0]
    assert f["name"] == world["files"][0].name and f["current"] is True
    msgs = list(iter_messages(world["files"]))
    assert f["start_ns"] == min(m.log_time_ns for m in msgs)
    assert f["end_ns"] == max(m.log_time_ns for m in msgs)
    assert f["size_bytes"] == world["files"][0].stat().st_size


def test_replay_window_decodes_every_message_once_across_pages(world):
    f = _get(world, "/api/archive/files")[0]
    start, end = world["t_spike"] - 2 * 10**9, world["t_spike"] + 5 * 10**9
    whole = _get(world, "/api/archive/replay", file=f["name"], start_ns=start, end_ns=end)
    assert not whole["truncated"]
    msgs = whole["messages"]
    expected = [m for m in iter_messages(world["files"], start_ns=start, end_ns=end)
                if m.topic in ("/tm/parameters", "/events", "/alarms", "/commands", "/link",
                               "/authority", "/procedures/asrun")]
    assert len(msgs) == len(expected)
    assert [m["t_ns"] for m in msgs] == [m.log_time_ns for m in expected]
    tm = [m for m in msgs if m["type"] == "tm" and m["packet"] == "GNC"]
    assert len(tm) in (69, 70, 71)                   # 7 s of the 10 Hz GNC packet
    hot = [m for m in tm if abs(m["params"]["rate_x_dps"]["value"]) > 1.0]
    assert hot and all(m["params"]["rate_x_dps"]["limit"] == "warning" for m in hot)
    assert any(m["type"] == "alarm" and m["parameter"] == "rate_x_dps" for m in msgs)
    # paged: every message exactly once, in order
    paged, at, pages = [], start, 0
    while True:
        page = _get(world, "/api/archive/replay", file=f["name"], start_ns=at, end_ns=end,
                    limit=37)
        paged += page["messages"]
        pages += 1
        if not page["truncated"]:
            break
        assert len(page["messages"]) <= 37
        at = page["next_ns"]
    assert pages >= len(msgs) // 37 >= 3 and paged == msgs
    c = world["clients"]["attitude"]
    for bad in ({"file": "../../etc/passwd"}, {"file": "session-nope.mcap"}):
        r = c.get("/api/archive/replay", headers=_h(world, "view"),
                  params={**bad, "start_ns": start, "end_ns": end})
        assert r.status_code == 404 and "GET /api/archive/files" in r.json()["detail"]
    r = c.get("/api/archive/replay", headers=_h(world, "view"),
              params={"file": f["name"], "start_ns": start, "end_ns": end, "topics": "/tm/raw"})
    assert r.status_code == 422


def _latest_gnc(files, t_ns):
    last = None
    for m in iter_messages(files, topics=["/tm/parameters"], end_ns=t_ns + 1):
        d = m.json()
        if d["packet"] == "GNC":
            last = d
    return last


@pytest.mark.parametrize("kind", ["attitude", "truth"])
def test_seek_gives_the_state_then_and_moves_the_3d_view(world, kind):
    f = _get(world, "/api/archive/files")[0]
    t = world["t_spike"] + 700_000_000
    c = world["clients"][kind]
    r = c.post("/api/archive/replay/seek", json={"file": f["name"], "t_ns": t},
               headers=_h(world, "view"))
    assert r.status_code == 200, r.text
    out = r.json()
    snap = out["snapshot"]
    assert snap["type"] == "snapshot" and snap["replay"] is True
    params = {p["name"]: p for p in snap["parameters"]}
    gnc = _latest_gnc(world["files"], t)
    assert params["rate_x_dps"]["value"] == gnc["values"]["rate_x_dps"]
    assert params["rate_x_dps"]["obt_ns"] == gnc["obt_ns"] and not params["rate_x_dps"]["stale"]
    assert params["rate_x_dps"]["limit"] == ("warning" if abs(gnc["values"]["rate_x_dps"]) > 1
                                             else "ok")
    assert snap["obt_ns"] >= gnc["obt_ns"]
    assert any(a["parameter"] == "rate_x_dps" for a in snap["alarms"])
    assert snap["link"]["status"] == "AOS"
    assert not snap["commands"]                                   # the PING came later
    # truth nearest t (1 Hz in lockstep) went to the view
    truth = out["truth"]
    assert abs(truth["obt_ns"] - t) <= 500_000_000 + 1
    view = world["views"][kind]
    if kind == "truth":
        assert out["view"] == "update_truth" and view.truths[-1] == truth
        assert view.times[-1] == truth["obt_ns"]
    else:
        assert out["view"] == "update_attitude"
        q, kw = view.calls[-1]
        assert q == truth["q_BI"] and abs(sum(x * x for x in q) - 1) < 1e-9
        assert kw["obt_s"] == truth["obt_ns"] / 1e9
    # later: the PING is in the command list with every stage
    late = c.post("/api/archive/replay/seek", json={"file": f["name"],
                                                     "t_ns": world["t_spike"] + 24 * 10**9},
                  headers=_h(world, "view")).json()["snapshot"]
    ping = next(x for x in late["commands"] if x["name"] == "PING")
    assert ping["state"] == "completed"
    # without state: only the view moves
    lite = c.post("/api/archive/replay/seek", json={"file": f["name"], "t_ns": t,
                                                     "state": False},
                  headers=_h(world, "view")).json()
    assert "snapshot" not in lite and lite["truth"] == truth


def test_limit_state_follows_the_mode_limit_sets(world):
    d = world["reh"].ground.dictionary
    sun = d.parameters["sun_angle_deg"]
    assert limit_state(sun, "NORMAL", 20.0) == "warning"
    assert limit_state(sun, "SAFE", 20.0) == "ok"
    assert limit_state(sun, "SAFE", 100.0) == "critical"
    assert limit_state(sun, None, float("nan")) == "ok"
    assert limit_state(d.parameters["att_err_deg"], "NORMAL", 5.0) is None
    assert limit_state(d.parameters["gnc_mode"], "NORMAL", "NORMAL") is None


def test_archive_dir_is_the_grounds(world):
    assert Path(world["reh"].ground.archive_dir) == world["files"][0].parent
