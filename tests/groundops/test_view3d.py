"""viser 3D view: loopback only, serves its client, shows telemetered attitude, frees its port."""

from __future__ import annotations

import logging
import math
import socket
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from groundops.view3d import LANDER_NODE, SUN_NODE, LanderView


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listening_addresses(port: int) -> set[str]:
    """Local addresses of every TCP socket in LISTEN state on ``port`` (Linux /proc/net)."""
    found: set[str] = set()
    for name in ("tcp", "tcp6"):
        path = Path("/proc/net") / name
        if not path.exists():
            continue
        for line in path.read_text().splitlines()[1:]:
            fields = line.split()
            local, state = fields[1], fields[3]
            addr_hex, port_hex = local.split(":")
            if state != "0A" or int(port_hex, 16) != port:  # 0A = TCP_LISTEN
                continue
            raw = bytes.fromhex(addr_hex)
            # /proc prints the address as host-order 32-bit words.
            words = b"".join(raw[i : i + 4][::-1] for i in range(0, len(raw), 4))
            if len(words) == 4:
                found.add(socket.inet_ntop(socket.AF_INET, words))
            else:
                found.add(socket.inet_ntop(socket.AF_INET6, words))
    return found


@pytest.fixture
def view() -> Iterator[LanderView]:
    v = LanderView(port=_free_port()).start()
    try:
        yield v
    finally:
        v.stop()


def _lander_wxyz(v: LanderView) -> np.ndarray:
    handle = v.server.scene.get_handle_by_name(LANDER_NODE)
    assert handle is not None, f"scene has no {LANDER_NODE} node"
    return np.asarray(handle.wxyz, dtype=float)


def test_default_host_is_loopback_and_url_matches():
    v = LanderView()
    assert v.host == "127.0.0.1"
    assert v.port == 8080
    assert v.url == "http://127.0.0.1:8080/"


def test_serves_the_client_html_on_loopback(view: LanderView):
    assert view.url == f"http://127.0.0.1:{view.port}/"
    with urllib.request.urlopen(view.url, timeout=10) as resp:
        assert resp.status == 200
        assert resp.headers.get_content_type() == "text/html"
        body = resp.read(4096).decode("utf-8", "replace").lower()
    assert "<html" in body or "<!doctype html" in body


def test_listens_on_loopback_only(view: LanderView):
    assert view.server.get_host() == "127.0.0.1"
    if not Path("/proc/net/tcp").exists():
        pytest.skip("no /proc/net/tcp: cannot list listening sockets on this OS")
    assert _listening_addresses(view.port) == {"127.0.0.1"}


def test_valid_attitude_reaches_the_frame_normalised(view: LanderView):
    # 90 deg about Z_I, scaled by 1.0005 (inside the 1e-3 unit tolerance) -> shown normalised.
    q = np.array([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]) * 1.0005
    view.update_attitude(q, rates_dps=(0.1, -0.2, 0.3), mode="NORMAL", obt_s=12.5)
    assert view.flush(5.0)
    np.testing.assert_allclose(_lander_wxyz(view), q / np.linalg.norm(q), atol=1e-12)
    assert view.stats.accepted == 1 and view.stats.rejected == 0


def test_invalid_quaternions_are_ignored_and_counted(view: LanderView, caplog):
    good = (0.5, 0.5, 0.5, 0.5)
    view.update_attitude(good)
    assert view.flush(5.0)
    with caplog.at_level(logging.WARNING, logger="groundops.view3d"):
        for bad in ([math.nan, 0, 0, 0], [1, 0, 0, math.inf], [2.0, 0, 0, 0], [0, 0, 0, 0],
                    [1, 0, 0], "not a quaternion", None):
            view.update_attitude(bad)  # type: ignore[arg-type]
    assert view.flush(5.0)
    # The frame keeps the last good attitude.
    np.testing.assert_allclose(_lander_wxyz(view), good, atol=1e-12)
    assert view.stats.rejected == 7 and view.stats.accepted == 1
    # Counted warnings: logged at counts 1 (and 10, 100, ...), not seven times.
    warnings = [r for r in caplog.records if "ignored an attitude update" in r.getMessage()]
    assert len(warnings) == 1


def test_bad_optional_fields_do_not_block_the_attitude(view: LanderView):
    q = (0.0, 1.0, 0.0, 0.0)
    view.update_attitude(q, rates_dps=(math.nan, 0, 0), sun_I=(0, 0, 0), obt_s=math.nan)
    assert view.flush(5.0)
    np.testing.assert_allclose(_lander_wxyz(view), q, atol=1e-12)
    assert view.stats.ignored_fields == 3


def test_sun_arrow_points_at_the_sun(view: LanderView):
    sun = view.server.scene.get_handle_by_name(SUN_NODE)
    assert sun is not None and not sun.visible  # hidden until a Sun direction is known
    s_I = np.array([1.0, -2.0, 2.0])
    view.update_attitude((1, 0, 0, 0), sun_I=s_I * 7.0)  # length is irrelevant
    assert view.flush(5.0)
    assert sun.visible
    w, x, y, z = sun.wxyz
    # First column of the rotation matrix = where +X of the arrow frame points, in I.
    x_axis = np.array([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)])
    np.testing.assert_allclose(x_axis, s_I / 3.0, atol=1e-12)
    # Antiparallel to +X: the degenerate shortest-arc case.
    view.set_sun((-1.0, 0.0, 0.0))
    assert view.flush(5.0)
    w, x, y, z = sun.wxyz
    np.testing.assert_allclose(1 - 2 * (y * y + z * z), -1.0, atol=1e-12)


def test_link_status_is_shown(view: LanderView):
    view.set_link(True)
    assert view.flush(5.0)
    # The GUI handle is private; there is no public read-back of GUI widgets in viser by label.
    assert view._gui is not None and view._gui.link.value == "AOS"
    view.set_link(False)
    assert view.flush(5.0)
    assert view._gui.link.value.startswith("LOS")


def test_burst_is_throttled_and_keeps_the_latest(view: LanderView):
    assert view.flush(5.0)  # start() pushes the initial state; count only the burst's pushes
    pushes_before = view.stats.pushes
    n = 2000
    t0 = time.monotonic()
    for k in range(n):
        a = 0.001 * k  # rotation angle about X_I [rad]
        view.update_attitude((math.cos(a / 2), math.sin(a / 2), 0.0, 0.0))
    assert view.flush(5.0)
    elapsed = time.monotonic() - t0
    a_last = 0.001 * (n - 1)
    q_last = (math.cos(a_last / 2), math.sin(a_last / 2), 0.0, 0.0)
    np.testing.assert_allclose(_lander_wxyz(view), q_last, atol=1e-12)
    st = view.stats
    assert st.accepted == n
    pushes = st.pushes - pushes_before
    # Every accepted update was either shown or superseded, and the push rate never exceeded
    # 30 Hz (a bound that a slow machine can only make easier to meet): pushes inside the burst
    # window are at least 1/30 s apart, so at most floor(elapsed * 30) + 1 of them.
    assert pushes <= math.floor(elapsed * LanderView.MAX_RATE_HZ) + 1
    assert st.accepted - st.coalesced <= pushes


def test_updates_before_start_and_after_stop_never_raise():
    v = LanderView(port=_free_port())
    v.update_attitude((1, 0, 0, 0), mode="SAFE")
    assert not v.flush(0.1)  # not running: nothing to wait for
    v.start()
    try:
        assert v.flush(5.0)  # the state received before start() is shown at once
        np.testing.assert_allclose(_lander_wxyz(v), (1, 0, 0, 0), atol=1e-12)
    finally:
        v.stop()
    v.update_attitude((1, 0, 0, 0))
    v.set_link(False)
    v.stop()  # idempotent


def test_stop_frees_the_port():
    v = LanderView(port=_free_port()).start()
    port = v.port
    v.stop()
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))  # raises OSError if the port were still held


def test_taken_port_moves_up_and_warns(caplog):
    with socket.socket() as blocker:
        blocker.bind(("127.0.0.1", 0))
        blocker.listen(1)
        taken = blocker.getsockname()[1]
        with caplog.at_level(logging.WARNING, logger="groundops.view3d"):
            v = LanderView(port=taken).start()
        try:
            assert v.port > taken
            assert v.url == f"http://127.0.0.1:{v.port}/"
            assert any(f"Port {taken} was already in use" in r.getMessage() for r in caplog.records)
        finally:
            v.stop()


# --- the full 3D view: Moon, site, lander, ghost, beams, tracks, presets ------------------------

from groundops import view3d as v3d  # noqa: E402
from groundops._view3d_geometry import (  # noqa: E402
    FlownTrack,
    enu_from_map,
    kepler_positions,
    predicted_orbit_I,
)
from groundops.orbits import kepler_propagate  # noqa: E402
from onboard_sim.actuators import lander_rct_layout  # noqa: E402
from onboard_sim.environment import MU_MOON_M3_S2, R_MOON_M, moon_pa_from_i  # noqa: E402
from onboard_sim.terrain import default_terrain  # noqa: E402

EPOCH_NS = 1_797_120_000_000_000_000  # the scenarios' default epoch, 2026-12-13T00:00Z


def _truth(t_s: float, r, v, q=(1.0, 0.0, 0.0, 0.0), thr=None, me=0.0, **extra) -> dict:
    """A truth dict shaped like ``Vehicle.truth()`` (only the keys the view reads)."""
    return {"time_ns": int(round(t_s * 1e9)), "epoch_ns": EPOCH_NS, "r_BM_I_m": list(r),
            "v_BM_I_mps": list(v), "q_BI": list(q), "omega_BI_B_rps": [0.0, 0.0, 0.0],
            "thr_on": list(thr) if thr is not None else [False] * 16, "me_thrust_n": me,
            "sun_I": [1.0, 0.0, 0.0], "altitude_terrain_m": math.nan, "landed": False,
            "touchdown": None, **extra}


def _circular(t_s: float, radius_m: float = R_MOON_M + 100e3):
    """Circular equatorial orbit in frame I: (r, v) at t_s."""
    w = math.sqrt(MU_MOON_M3_S2 / radius_m ** 3)
    c, s = math.cos(w * t_s), math.sin(w * t_s)
    return np.array([radius_m * c, radius_m * s, 0.0]), radius_m * w * np.array([-s, c, 0.0])


def _node(view: LanderView, name: str):
    handle = view.server.scene.get_handle_by_name(name)
    assert handle is not None, f"scene has no {name} node"
    return handle


def _site_I(t_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """Site surface point and its unit up, frame I, at onboard time t_ns."""
    site = default_terrain().site
    r_IM = np.asarray(moon_pa_from_i(t_ns)).T
    return r_IM @ np.asarray(site.r_M), r_IM @ np.asarray(site.up_M)


def test_scene_has_every_documented_node(view: LanderView):
    assert view.flush(5.0)
    names = [v3d.INERTIAL_NODE, v3d.AXES_NODE, v3d.MOON_NODE, v3d.MOON_SPHERE_NODE,
             v3d.FLOWN_TRACK_NODE, v3d.SITE_NODE, v3d.TERRAIN_NODE, v3d.TARGET_NODE,
             v3d.SAFE_SPOT_NODE, v3d.DISPERSION_NODE, v3d.TOUCHDOWN_NODE, v3d.PREDICTED_NODE,
             v3d.LANDER_NODE, v3d.LLRF_NODE, v3d.SLRF_NODE, v3d.GHOST_NODE, v3d.PLUMES_NODE,
             v3d.MAIN_PLUME_NODE, v3d.SUN_NODE]
    names += [f"{v3d.TERRAIN_NODE}/{lv.name}" for lv in v3d.DEFAULT_LODS]
    names += [f"{v3d.PLUMES_NODE}/{s.name}" for s in lander_rct_layout()]
    names += [f"{v3d.LLRF_NODE}/LLRF{k}" for k in (1, 2)]
    names += [f"{v3d.SLRF_NODE}/SLRF{k}" for k in (1, 2, 3, 4)]
    for part in ("body", "solar_panel", "engine/nozzle", "rct", "legs/leg1", "legs/pad4"):
        names += [f"{v3d.LANDER_NODE}/{part}", f"{v3d.GHOST_NODE}/{part}"]
    for name in names:
        _node(view, name)
    # Nothing of the truth is shown before a truth sample arrives.
    assert not _node(view, v3d.GHOST_NODE).visible


def test_ghost_takes_the_fed_truth_pose(view: LanderView):
    # A synthetic sequence: 200 samples, 0.1 s apart, of a circular orbit with a slow roll.
    for k in range(200):
        t = 0.1 * k
        r, v = _circular(t)
        a = 0.01 * k
        q = (math.cos(a / 2), 0.0, 0.0, math.sin(a / 2))
        view.update_truth(_truth(t, r, v, q))
    assert view.flush(5.0)
    ghost = _node(view, v3d.GHOST_NODE)
    assert ghost.visible
    np.testing.assert_allclose(ghost.position, r, rtol=0, atol=1e-6)  # same sample time: exact
    np.testing.assert_allclose(ghost.wxyz, q, atol=1e-12)
    # Without onboard nav the lander model stands at the truth position, with its own attitude.
    np.testing.assert_allclose(_node(view, LANDER_NODE).position, r, atol=1e-6)
    assert view.stats.accepted == 200 and view.stats.rejected == 0


def test_ghost_is_carried_to_the_display_time_by_two_body_motion(view: LanderView):
    r, v = _circular(0.0)
    view.update_truth(_truth(0.0, r, v))
    view.update_attitude((1, 0, 0, 0), obt_s=EPOCH_NS / 1e9 + 0.08)  # GNC packet 80 ms later
    assert view.flush(5.0)
    r_later, _ = _circular(0.08)
    # Attitude time is represented in float seconds (≈ 0.2 µs at 1.8e9 s): 1.6 km/s × 0.2 µs.
    np.testing.assert_allclose(_node(view, v3d.GHOST_NODE).position, r_later, atol=1e-3)


def test_plumes_show_exactly_the_fired_thrusters(view: LanderView):
    r, v = _circular(0.0)
    fired = {0, 5, 9, 15}
    thr = [i in fired for i in range(16)]
    view.update_truth(_truth(0.0, r, v, thr=thr, me=345.0))
    assert view.flush(5.0)
    specs = lander_rct_layout()
    shown = {i for i, s in enumerate(specs) if _node(view, f"{v3d.PLUMES_NODE}/{s.name}").visible}
    assert shown == fired
    main = _node(view, v3d.MAIN_PLUME_NODE)
    assert main.visible
    assert main.scale == pytest.approx(345.0 / 460.0, abs=1e-4)
    # A plume points along the exhaust: local +Z of RCT01's cone is minus its force direction.
    w, x, y, z = _node(view, f"{v3d.PLUMES_NODE}/{specs[0].name}").wxyz
    z_axis = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
    np.testing.assert_allclose(z_axis, -np.asarray(specs[0].direction_B), atol=1e-9)
    # Next sample: nothing fires, main engine off.
    view.update_truth(_truth(0.1, *_circular(0.1), thr=[False] * 16, me=0.0))
    assert view.flush(5.0)
    assert not any(_node(view, f"{v3d.PLUMES_NODE}/{s.name}").visible for s in specs)
    assert not main.visible


def test_llrf_beam_has_the_measured_length_and_the_30_degree_cant(view: LanderView):
    view.update_descent({"llrf_active": 2, "llrf_range_m": 1234.5, "llrf_valid": True,
                         "descent_phase": "BRAKING"})
    assert view.flush(5.0)
    beam1 = _node(view, f"{v3d.LLRF_NODE}/LLRF1")
    beam2 = _node(view, f"{v3d.LLRF_NODE}/LLRF2")
    assert beam2.visible and not beam1.visible  # only the active unit
    p0, p1 = np.asarray(beam2.points[0], dtype=float)
    np.testing.assert_allclose(p0, (-0.25, 0.70, -0.55), atol=1e-6)  # rangefinders.llrf_config
    d = p1 - p0
    assert np.linalg.norm(d) == pytest.approx(1234.5, abs=1e-3)  # float32 vertices
    cant = math.degrees(math.acos(float(d @ (0, 0, -1)) / np.linalg.norm(d)))
    assert cant == pytest.approx(30.0, abs=1e-4)
    assert d[1] > 0  # canted towards +Y_B
    view.update_descent({"llrf_valid": False})
    assert view.flush(5.0)
    assert not beam2.visible


def test_slrf_beams_from_the_terminal_descent_altitude(view: LanderView):
    # Lander upright over its local vertical: body +Z along r (a quarter turn about Y_I).
    r, v = _circular(0.0)
    q_up = (math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0)
    view.update_truth(_truth(0.0, r, v, q_up))
    view.update_attitude(q_up)
    view.update_descent({"slrf_valid_count": 4, "tdd_alt_m": 10.0})
    assert view.flush(5.0)
    for k in (1, 2, 3, 4):
        beam = _node(view, f"{v3d.SLRF_NODE}/SLRF{k}")
        assert beam.visible
        p0, p1 = np.asarray(beam.points[0], dtype=float)
        # Level ground: sensor 0.70 m above the pads, boresight -Z_B.
        np.testing.assert_allclose(p1 - p0, (0.0, 0.0, -10.70), atol=1e-5)
    # Per-unit ranges, when a dictionary telemeters them, win over the estimate.
    view.update_descent({"slrf1_range_m": 3.25, "slrf1_valid": True, "slrf2_range_m": None})
    assert view.flush(5.0)
    p0, p1 = np.asarray(_node(view, f"{v3d.SLRF_NODE}/SLRF1").points[0], dtype=float)
    assert np.linalg.norm(p1 - p0) == pytest.approx(3.25, abs=1e-6)
    assert not _node(view, f"{v3d.SLRF_NODE}/SLRF2").visible
    view.update_descent({"slrf1_range_m": None, "slrf_valid_count": 0})
    assert view.flush(5.0)
    assert not any(_node(view, f"{v3d.SLRF_NODE}/SLRF{k}").visible for k in (1, 2, 3, 4))


def test_flown_track_is_bounded_and_spans_the_flight():
    v = LanderView(port=_free_port(), track_points=64).start()
    try:
        first = None
        for k in range(1500):  # 25 min of a 100 km orbit, one sample per second
            r, vel = _circular(float(k))
            v.update_truth(_truth(float(k), r, vel))
            first = r if first is None else first
        assert v.flush(5.0)
        n = v.stats.track_points
        assert 32 <= n <= 64  # compaction halves the older half: never above capacity
        pts_M = v.flown_track_M()
        t_first, t_last = EPOCH_NS, EPOCH_NS + 1499 * 10 ** 9
        np.testing.assert_allclose(pts_M[0], np.asarray(moon_pa_from_i(t_first)) @ first,
                                   atol=1e-6)
        r_last, _ = _circular(1499.0)
        last_M = np.asarray(moon_pa_from_i(t_last)) @ r_last
        assert np.linalg.norm(pts_M[-1] - last_M) <= 1000.0  # within one spacing (1 % of 100 km)
        chunks = [c for c in range(64) if v.server.scene.get_handle_by_name(
            f"{v3d.FLOWN_TRACK_NODE}/c{c:03d}") is not None]
        assert chunks == [0]  # 64 points fit in one 256-point node
    finally:
        v.stop()


def test_flown_track_decimates_with_height_and_trims_on_replay():
    tr = FlownTrack(max_points=1000)
    # 100 m up, moving 0.4 m per sample: spacing 1 m (1 % of the height) keeps every 3rd sample.
    for k in range(30):
        tr.add(k * 10 ** 8, np.array([0.4 * k, 0.0, 0.0]), 100.0)
    kept = tr.points_M()[:, 0]
    assert np.all(np.diff(kept) >= 1.0 - 1e-12) and np.all(np.diff(kept) < 1.4)
    # A replay going back trims the later points first.
    times = tr.times_ns()
    assert len(tr) == 10
    tr.add(int(times[4]) - 1, np.array([0.0, 5.0, 0.0]), 100.0)
    assert len(tr) == 4 + 1  # times[0..3] kept, then the new sample
    np.testing.assert_allclose(tr.points_M()[-1], (0.0, 5.0, 0.0))
    tr.trim(int(times[2]))
    np.testing.assert_array_equal(tr.times_ns(), times[:3])


def test_replay_clock_trims_the_track_and_turns_the_moon(view: LanderView):
    t0 = EPOCH_NS
    site_I, up_I = _site_I(t0)
    for k in range(100):  # hovering descent over the site, 5 m steps
        r = site_I + up_I * (500.0 - 5.0 * k)
        view.update_truth(_truth(0.1 * k, r, (0.0, 0.0, 0.0), altitude_terrain_m=500.0 - 5 * k))
    assert view.flush(5.0)
    assert view.stats.track_points == 100
    t_mid = t0 + int(4.95e9)
    view.set_time(t_mid)
    assert view.flush(5.0)
    assert view.stats.track_points == 50
    # The Moon is drawn at the replay time: M -> I rotation of moon_pa_from_i(t_mid).
    w, x, y, z = _node(view, v3d.MOON_NODE).wxyz
    r_IM = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    np.testing.assert_allclose(r_IM, np.asarray(moon_pa_from_i(t_mid)).T, atol=1e-12)


def test_predicted_orbit_closes_for_an_elliptic_orbit(view: LanderView):
    # Perilune 50 km, apolune 300 km, inclined: e ≈ 0.07.
    rp, ra = R_MOON_M + 50e3, R_MOON_M + 300e3
    a = 0.5 * (rp + ra)
    vp = math.sqrt(MU_MOON_M3_S2 * (2 / rp - 1 / a))
    inc = math.radians(30.0)
    r0 = np.array([rp, 0.0, 0.0])
    v0 = vp * np.array([0.0, math.cos(inc), math.sin(inc)])
    pts = predicted_orbit_I(r0, v0)
    assert pts is not None and len(pts) == 257
    assert np.linalg.norm(pts[-1] - pts[0]) < 1.0
    radii = np.linalg.norm(pts, axis=1)
    assert radii.min() == pytest.approx(rp, abs=1e-3)
    assert radii.max() == pytest.approx(ra, rel=1e-4)  # sampled near apolune (half period)
    # The scene's predicted orbit, from a truth sample (float32 vertices about an anchor).
    view.update_truth(_truth(0.0, r0, v0))
    assert view.flush(5.0)
    node = _node(view, v3d.PREDICTED_NODE)
    assert node.visible and view.stats.predicted_points == 257
    seg = np.asarray(node.points, dtype=float)
    np.testing.assert_allclose(node.position, r0, atol=1e-6)
    assert np.linalg.norm(seg[-1, 1] - seg[0, 0]) < 1.0


def test_predicted_arc_ends_at_the_site_datum():
    # 15 km up, 100 m/s short of circular: the two-body arc meets the ground.
    r0 = np.array([R_MOON_M + 15e3, 0.0, 0.0])
    v_c = math.sqrt(MU_MOON_M3_S2 / np.linalg.norm(r0))
    r_stop = R_MOON_M - 2400.0
    pts = predicted_orbit_I(r0, (0.0, v_c - 100.0, 0.0), r_stop_m=r_stop)
    assert pts is not None
    assert np.linalg.norm(pts[-1]) == pytest.approx(r_stop, abs=50.0)  # chord interpolation
    assert np.all(np.linalg.norm(pts[:-1], axis=1) > r_stop)


def test_vectorised_kepler_matches_the_scalar_propagator():
    r0 = np.array([R_MOON_M + 80e3, 2e3, -3e3])
    v0 = np.array([15.0, 1650.0, 400.0])
    for dt in (-2500.0, 0.0, 0.1, 1234.5, 7000.0):
        np.testing.assert_allclose(kepler_positions(r0, v0, [dt])[0],
                                   kepler_propagate(r0, v0, dt)[0], rtol=0, atol=1e-6)


def test_terrain_lods_are_bounded_nested_and_on_the_terrain():
    terrain = default_terrain()
    meshes = v3d.build_terrain_lods(terrain)
    total = sum(m.triangles for m in meshes)
    assert total < 200_000
    assert [m.spacing_m for m in meshes] == [8000.0, 2000.0, 50.0, 5.0]  # finer towards the site
    site = terrain.site
    # The mesh transform agrees with the terrain module's own frame functions.
    for e, n in ((0.0, 0.0), (350.0, -120.0), (-3900.0, 2500.0)):
        h = terrain.height_m(e, n)
        np.testing.assert_allclose(enu_from_map(site, e, n, h),
                                   site.enu_from_M(site.M_from_map(e, n, h)), atol=1e-6)
    # Each coarser level has a hole where the finer one is: no coarse triangle centroid
    # inside the finer level's extent (axes: along/across the track).
    az = math.radians(terrain.patches[0].azimuth_deg)
    rho = R_MOON_M + site.elevation_m
    for coarse, fine in zip(meshes[:-1], meshes[1:]):
        v = coarse.vertices.astype(float)
        c = v[coarse.faces].mean(axis=1)  # skirts hang from the outer edge: outside too
        # back to map (gnomonic) coordinates: the ENU point seen from the Moon's centre
        e, n = rho * c[:, 0] / (c[:, 2] + rho), rho * c[:, 1] / (c[:, 2] + rho)
        x = e * math.sin(az) + n * math.cos(az)
        y = e * math.cos(az) - n * math.sin(az)
        x0, x1, y0, y1 = fine.extent
        margin = 1e-3 * coarse.spacing_m + 1.0
        inside = (x > x0 + margin) & (x < x1 - margin) & (y > y0 + margin) & (y < y1 - margin)
        assert not inside.any(), f"{coarse.name} overlaps {fine.name}"
    # The finest level samples the truth at its 5 m nodes: the vertex over the site is the site.
    close = meshes[-1]
    k = int(np.argmin(np.linalg.norm(close.vertices[:, :2], axis=1)))
    np.testing.assert_allclose(close.vertices[k], (0.0, 0.0, 0.0), atol=1e-3)
    # Top faces face up (towards +U near the site).
    v = close.vertices.astype(float)
    f = close.faces[: 160 * 160 * 2]
    normal = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    assert np.all(normal[:, 2] > 0)


def test_view_reports_bounded_triangle_counts(view: LanderView):
    st = view.stats
    assert 100_000 < st.terrain_triangles < 200_000
    assert st.terrain_triangles < st.triangles < 200_000  # Moon, models and plumes included


def test_bad_input_is_rejected_and_counted_without_raising(view: LanderView):
    r, v = _circular(0.0)
    good = _truth(0.0, r, v, thr=[i == 3 for i in range(16)], me=100.0)
    view.update_truth(good)
    assert view.flush(5.0)
    nan_r = {**good, "r_BM_I_m": [math.nan, 0.0, 0.0]}
    short_q = {**good, "q_BI": [1.0, 0.0, 0.0]}
    no_time = {k: val for k, val in good.items() if k != "time_ns"}
    for bad in (nan_r, short_q, no_time, "garbage", None, {**good, "q_BI": [2.0, 0, 0, 0]}):
        view.update_truth(bad)  # type: ignore[arg-type]
    # Malformed optional fields: the pose is still shown, the fields keep their last values.
    r2, v2 = _circular(0.1)
    view.update_truth({**_truth(0.1, r2, v2), "thr_on": [True] * 15, "me_thrust_n": math.nan,
                       "v_BM_I_mps": [1.0, 2.0]})
    view.update_descent(["not", "a", "dict"])  # type: ignore[arg-type]
    view.update_descent({"llrf_range_m": "far", "slrf_valid_count": 9, "llrf_valid": True})
    view.set_safe_spot(math.nan, 0.0)
    view.set_dispersion_ellipse(0.0, 0.0, -5.0, 3.0)
    view.set_time(-1)
    view.set_time("now")  # type: ignore[arg-type]
    view.update_nav([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], obt_ns=EPOCH_NS)
    listener = v3d.view_listener(view)
    listener({"type": "tm", "packet": "GNC", "obt_ns": EPOCH_NS,
              "params": {k: {"value": math.nan} for k in ("q_BI_w", "q_BI_x", "q_BI_y",
                                                          "q_BI_z")}})
    listener({"type": "tm", "packet": "ORBIT", "params": "broken"})  # type: ignore[dict-item]
    listener(None)  # type: ignore[arg-type]
    listener({"type": "truth", "r_BM_I_m": "here"})
    assert view.flush(5.0)
    st = view.stats
    assert st.rejected == 6 + 1 + 1 + 1 + 2 + 1 + 1 + 2 + 1
    assert st.ignored_fields == 3 + 2
    by_kind = view.rejected_by_kind
    assert by_kind["truth"] == 7 and by_kind["descent"] == 1 and by_kind["time"] == 2
    assert by_kind["message"] == 2 and by_kind["attitude"] == 1 and by_kind["nav"] == 1
    ghost = _node(view, v3d.GHOST_NODE)
    np.testing.assert_allclose(ghost.position, r2, atol=1e-6)
    specs = lander_rct_layout()
    assert [_node(view, f"{v3d.PLUMES_NODE}/{s.name}").visible for s in specs] == [
        i == 3 for i in range(16)]
    assert _node(view, v3d.MAIN_PLUME_NODE).scale == pytest.approx(100.0 / 460.0, abs=1e-4)
    assert not _node(view, v3d.SAFE_SPOT_NODE).visible
    assert view._gui.rejected.value == st.rejected


def _world(view: LanderView, node: str) -> np.ndarray:
    """World position of a direct child of /inertial (or of /inertial itself)."""
    origin = np.asarray(_node(view, v3d.INERTIAL_NODE).position, dtype=float)
    return origin if node == v3d.INERTIAL_NODE else origin + _node(view, node).position


def test_camera_presets_set_the_documented_camera(view: LanderView):
    t_s = 0.0
    r = np.array([R_MOON_M + 15e3, 0.0, 0.0])
    v = np.array([0.0, 1690.0, 0.0])
    view.update_truth(_truth(t_s, r, v))
    cam = view.server.initial_camera

    view.set_camera("descent")
    assert view.flush(5.0)
    # World origin re-centred on the lander: its world position is exactly zero.
    np.testing.assert_allclose(_world(view, LANDER_NODE), 0.0, atol=1e-9)
    # 30 m behind (against the velocity over the ground) and 12 m above (local vertical +X),
    # looking at the lander, up the local vertical. The Moon's rotation rate from a finite
    # difference of its orientation: skew(ω_I) = dR_IM/dt R_IMᵀ.
    t_ns = EPOCH_NS + int(t_s * 1e9)
    a_ = np.asarray(moon_pa_from_i(t_ns)).T
    b_ = np.asarray(moon_pa_from_i(t_ns + 10 ** 9)).T
    skew = (b_ - a_) @ a_.T
    omega = np.array([skew[2, 1], skew[0, 2], skew[1, 0]])
    assert np.linalg.norm(omega) == pytest.approx(2.6617e-6, rel=1e-3)  # sidereal month
    v_rel = v - np.cross(omega, r)
    h = v_rel - (v_rel @ (1, 0, 0)) * np.array([1.0, 0, 0])
    h /= np.linalg.norm(h)
    np.testing.assert_allclose(cam.position, -30.0 * h + 12.0 * np.array([1.0, 0, 0]),
                               atol=1e-4)
    assert float(np.asarray(cam.position) @ (1, 0, 0)) == pytest.approx(12.0, abs=1e-9)
    assert np.linalg.norm(cam.position) == pytest.approx(math.hypot(30.0, 12.0), abs=1e-9)
    np.testing.assert_allclose(cam.look_at, 0.0, atol=1e-12)
    np.testing.assert_allclose(cam.up, (1.0, 0.0, 0.0), atol=1e-12)
    assert (cam.near, cam.far) == (1.0, 3.0e6)
    assert not _node(view, v3d.MOON_SPHERE_NODE).visible  # the site is 2.4 km below it

    view.set_camera("terminal")
    assert view.flush(5.0)
    eye, look = np.asarray(cam.position), np.asarray(cam.look_at)
    np.testing.assert_allclose(look, (-3.0, 0.0, 0.0), atol=1e-12)  # under the lander
    assert 10.0 < np.linalg.norm(eye) < 100.0  # tens of metres
    np.testing.assert_allclose(eye, -16.0 * h + 7.0 * np.array([1.0, 0, 0]), atol=1e-4)
    assert view.camera is not None and view.camera.preset == "terminal"

    view.set_camera("orbit")
    assert view.flush(5.0)
    np.testing.assert_allclose(_node(view, v3d.INERTIAL_NODE).position, 0.0, atol=0)
    expected = 3.5 * R_MOON_M * np.array([1.0, 0.0, 1.0]) / math.sqrt(2.0)  # unit(r̂ + ĥ)
    np.testing.assert_allclose(cam.position, expected, rtol=1e-12)
    np.testing.assert_allclose(cam.look_at, 0.0, atol=1e-12)
    np.testing.assert_allclose(cam.up, (0.0, 0.0, 1.0), atol=1e-12)  # the orbit normal
    assert cam.far > 3.5 * R_MOON_M + R_MOON_M
    assert _node(view, v3d.MOON_SPHERE_NODE).visible
    assert view._gui.layers["moon"].value

    with pytest.raises(ValueError, match="orbit"):
        view.set_camera("sideways")


def test_near_views_keep_gpu_coordinates_small(view: LanderView):
    # A lander 100 m over the site: in the terminal preset everything near it is within a few
    # hundred metres of the world origin, although it is 1735 km from the Moon's centre.
    t_ns = EPOCH_NS
    site_I, up_I = _site_I(t_ns)
    r = site_I + 100.0 * up_I
    view.update_truth(_truth(0.0, r, (0.0, 0.0, 0.0), altitude_terrain_m=100.0))
    view.set_camera("terminal")
    assert view.flush(5.0)
    assert np.linalg.norm(_world(view, v3d.GHOST_NODE)) < 1e-6
    # The site frame: /inertial -> /moon (rotation) -> /site (translation in M).
    w, x, y, z = _node(view, v3d.MOON_NODE).wxyz
    r_IM = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    site_world = _world(view, v3d.INERTIAL_NODE) + r_IM @ _node(view, v3d.SITE_NODE).position
    np.testing.assert_allclose(site_world, -100.0 * up_I, atol=1e-6)  # 100 m below the lander


def test_markers_sit_on_the_terrain(view: LanderView):
    terrain = default_terrain()
    site = terrain.site
    view.set_safe_spot(30.0, -20.0)
    view.set_dispersion_ellipse(10.0, 20.0, 300.0, 100.0, 30.0)
    assert view.flush(5.0)
    spot = _node(view, v3d.SAFE_SPOT_NODE)
    assert spot.visible
    h = terrain.height_m(30.0, -20.0)
    np.testing.assert_allclose(spot.position, site.enu_from_M(site.M_from_map(30.0, -20.0, h)),
                               atol=1e-6)
    ell = _node(view, v3d.DISPERSION_NODE)
    assert ell.visible
    p = np.asarray(ell.points, dtype=float)[:, 0, :]
    de, dn = p[:, 0] - 10.0, p[:, 1] - 20.0
    az = math.radians(30.0)
    u = de * math.sin(az) + dn * math.cos(az)  # along the major axis
    w = de * math.cos(az) - dn * math.sin(az)
    np.testing.assert_allclose((u / 300.0) ** 2 + (w / 100.0) ** 2, 1.0, atol=1e-4)
    # Draped: every point 0.5 m above the terrain under it.
    np.testing.assert_allclose(p[:, 2], [enu_from_map(site, e, n, terrain.height_m(e, n) + 0.5)[2]
                                         for e, n in zip(p[:, 0], p[:, 1])], atol=0.05)
    view.set_safe_spot(None)
    view.set_dispersion_ellipse(None)
    assert view.flush(5.0)
    assert not spot.visible and not ell.visible


def test_listener_routes_ground_messages(view: LanderView):
    listener = v3d.view_listener(view)
    q = (0.5, 0.5, 0.5, 0.5)
    r, v = _circular(0.0)
    gnc = {"q_BI_w": q[0], "q_BI_x": q[1], "q_BI_y": q[2], "q_BI_z": q[3], "rate_x_dps": 0.1,
           "rate_y_dps": 0.0, "rate_z_dps": 0.0, "gnc_mode": "NORMAL"}
    orbit = {f"r_BM_I_{a}_m": float(r[i]) for i, a in enumerate("xyz")}
    orbit.update({f"v_BM_I_{a}_mps": float(v[i]) for i, a in enumerate("xyz")})
    descent = {"llrf_active": 1, "llrf_range_m": 812.0, "llrf_valid": True,
               "descent_phase": "APPROACH", "slrf_valid_count": 0, "tdd_alt_m": None}
    for packet, params in (("GNC", gnc), ("ORBIT", orbit), ("DESCENT", descent)):
        listener({"type": "tm", "packet": packet, "obt_ns": EPOCH_NS,
                  "params": {k: {"value": val, "limit": None} for k, val in params.items()}})
    listener({"type": "link", "status": "AOS"})
    r_true = r + np.array([0.0, 0.0, 40.0])  # the truth 40 m off the onboard estimate
    listener({"type": "truth", **_truth(0.0, r_true, v, thr=[True] + [False] * 15)})
    listener({"type": "event", "name": "ignored"})
    assert view.flush(5.0)
    lander = _node(view, LANDER_NODE)
    np.testing.assert_allclose(lander.wxyz, q, atol=1e-12)  # telemetered attitude
    # With truth the lander stands at the true position; the onboard nav gets a marker.
    np.testing.assert_allclose(lander.position, r_true, atol=1e-6)
    np.testing.assert_allclose(_node(view, v3d.GHOST_NODE).position, r_true, atol=1e-6)
    nav = _node(view, v3d.NAV_NODE)
    assert nav.visible
    np.testing.assert_allclose(nav.position, r, atol=1e-6)
    assert "off by 40.0 m" in view._gui.position_source.value
    assert _node(view, f"{v3d.PLUMES_NODE}/RCT01").visible
    p0, p1 = np.asarray(_node(view, f"{v3d.LLRF_NODE}/LLRF1").points[0], dtype=float)
    assert np.linalg.norm(p1 - p0) == pytest.approx(812.0, abs=1e-3)
    assert view._gui.link.value == "AOS" and view._gui.phase.value == "APPROACH"
    assert view.stats.rejected == 0


def test_without_truth_the_lander_stands_at_the_onboard_navigation(view: LanderView):
    r, v = _circular(0.0)
    view.update_nav(r, v, obt_ns=EPOCH_NS)
    view.update_attitude((1, 0, 0, 0), obt_s=(EPOCH_NS + 500_000_000) / 1e9)
    assert view.flush(5.0)
    r_later, _ = _circular(0.5)  # carried to the attitude's time (display time) by two-body
    np.testing.assert_allclose(_node(view, LANDER_NODE).position, r_later, atol=2e-3)
    assert not _node(view, v3d.NAV_NODE).visible and not _node(view, v3d.GHOST_NODE).visible


def test_a_replay_holds_live_telemetry_off_the_view_until_it_ends(view: LanderView):
    """While a replay shows archived states, live attitude telemetry must not overwrite them;
    when the replay ends, live telemetry is drawn again."""
    listener = v3d.view_listener(view)

    def gnc(q):
        return {"type": "tm", "packet": "GNC", "obt_ns": EPOCH_NS, "params": {
            k: {"value": c} for k, c in zip(("q_BI_w", "q_BI_x", "q_BI_y", "q_BI_z"), q)}}
    replayed, live = (1.0, 0.0, 0.0, 0.0), (0.5, 0.5, 0.5, 0.5)
    view.hold_live()
    view.update_attitude(replayed)              # what the replay seek pushes
    listener(gnc(live))                          # live TM still arriving
    assert view.flush(5.0)
    np.testing.assert_allclose(_node(view, LANDER_NODE).wxyz, replayed, atol=1e-12)
    view.release_live()
    listener(gnc(live))
    assert view.flush(5.0)
    np.testing.assert_allclose(_node(view, LANDER_NODE).wxyz, live, atol=1e-12)
