"""The console's Images view in Debian's headless Chromium against a live rehearsal: real LDS and
LDS_THUMB packets, encoded with the project's TM encoder from a known 32 × 32 image, hazard map
and spot cell, are published on the rehearsal's bus by a test peer (the sim in lunar orbit has no
camera pipeline, so its own LDS packets are switched off with DISABLE_HK first). The page must
draw the sent grey levels exactly (nearest neighbour at an integer scale, read back with
``getImageData``), tint exactly the hazardous cells, ring the spot cell, caption the sent
figures, grey the image when the packets stop, and show the same image in a replay of the
recording (and none before it). Screenshot: ``test-artifacts/images.png``."""

from __future__ import annotations

import re
import time

import pytest

from tests.conftest import PASSWORD, wait_for
from tests._browser import ARTIFACTS, CHROMIUM, FLAGS, VIEWPORT  # skips without Chromium

from playwright.sync_api import expect, sync_playwright  # noqa: E402

pytestmark = pytest.mark.timeout(180)
LONG = 20_000   # ms: other suites load the machine at the same time
STALE = re.compile(r"\bstale\b")

N = 32                     # thumbnail side, cells
SCALE = 12                 # canvas px per cell (web/images.js SCALE)
SPOT = (22, 9)             # spot cell (column u, row v)
T_EXPOSURE_S = 1234.5
GSD_M = 0.25               # → 8 m across, scale bar 2 m = 8 cells = 96 px


def grey(u: int, v: int) -> int:
    """Sent grey level of cell (u, v): a gradient (all levels ≤ 165) with a 250 square."""
    if 18 <= u < 26 and 5 <= v < 13:
        return 250
    return 10 + 3 * u + 2 * v


def hazardous(u: int, v: int) -> bool:
    """Sent hazard map: a block at the bottom left and the main diagonal."""
    return (u < 8 and v >= 24) or u == v


IMAGE = bytes(grey(u, v) for v in range(N) for u in range(N))
HAZARD_CELLS = [hazardous(u, v) for v in range(N) for u in range(N)]
HAZARD_MAP = bytes(sum(bit << (7 - k) for k, bit in enumerate(HAZARD_CELLS[i:i + 8]))
                   for i in range(0, N * N, 8))

LDS_VALUES = {
    "lds_source": "CAMERAS", "lds_valid": True, "lds_vel_e_mps": 0.125, "lds_vel_n_mps": -0.375,
    "lds_spot_e_m": 3.5, "lds_spot_n_m": -1.25, "lds_camera_active": 2, "lds1_healthy": False,
    "lds2_healthy": True, "lds_frames": 123, "lds_solutions": 100, "lds_features": 412,
    "lds_matches": 187, "lds_inliers": 143, "lds_proc_ms": 21.5, "lds_ssi_done": True,
    "lds_spot_found": True, "lds_hazard_pct": 17.5, "lds_track_score": 0.875,
}
THUMB_VALUES = {
    "lds_thumb_t_s": T_EXPOSURE_S, "lds_thumb_gsd_m": GSD_M, "lds_thumb_spot_u": SPOT[0],
    "lds_thumb_spot_v": SPOT[1], "lds_thumb_image": IMAGE, "lds_hazard_map": HAZARD_MAP,
}

# Centre pixel of every cell, and the pixels of the spot ring (its colour, 0/255/170, is unlike
# any grey or red-tinted grey: G − R > 100 only on the ring).
READ_CANVAS = """([n, s]) => {
  const cv = document.querySelector('#img-canvas');
  const d = cv.getContext('2d').getImageData(0, 0, cv.width, cv.height).data;
  const centres = [];
  for (let v = 0; v < n; v++) for (let u = 0; u < n; u++) {
    const o = (((v * s + s / 2) | 0) * cv.width + ((u * s + s / 2) | 0)) * 4;
    centres.push([d[o], d[o + 1], d[o + 2], d[o + 3]]);
  }
  const ring = [];
  for (let y = 0; y < cv.height; y++) for (let x = 0; x < cv.width; x++) {
    const o = (y * cv.width + x) * 4;
    if (d[o + 1] - d[o] > 100) ring.push([x + 0.5, y + 0.5]);
  }
  return { width: cv.width, height: cv.height, centres, ring };
}"""


def _send_and_wait(reh, name: str, args: dict) -> None:
    with reh.client("op") as c:
        r = c.post("/api/commands", json={"name": name, "args": args})
        assert r.status_code == 201, r.text
        cid = r.json()["id"]

        def done():
            rec = c.get(f"/api/commands/{cid}").json()
            return rec if rec["state"] in ("completed", "failed", "timeout") else None
        rec = wait_for(done, 15, f"{name} {args} to finish", interval=0.1)
    assert rec["state"] == "completed", rec


def _publish(reh, count: int = 3, period_s: float = 0.5) -> None:
    """LDS and LDS_THUMB packets from a test peer on the ground's bus, ``period_s`` apart."""
    import zenoh

    from groundops.bus import Keys, open_session
    from groundops.packets import encode_tm

    g = reh.ground()
    d = g.dictionary
    # The ground takes TM only from the vehicle's APIDs: the OBC's, so the ground also reports
    # sequence-count gaps (TM_GAP events) around the test's packets, as it should.
    apid = d.apids["obc"]
    s = open_session(connect=[reh.ground_zenoh])
    try:
        time.sleep(0.5)   # let the peers meet
        pub = s.declare_publisher(Keys().tm, congestion_control=zenoh.CongestionControl.BLOCK)
        for k in range(count):
            obt = (g.last_obt_ns or d.epoch_ns) + 1_000_000
            for j, (name, values) in enumerate((("LDS", LDS_VALUES),
                                                ("LDS_THUMB", THUMB_VALUES))):
                pub.put(encode_tm(apid=apid, service=3, subtype=25, seq_count=8000 + 2 * k + j,
                                  obt_ns=obt, source_data=d.packets[name].encode(values)))
            time.sleep(period_s)
    finally:
        s.close()


def _open_images(pg) -> None:
    pg.click('#tabs [data-tab="images"]')
    expect(pg.locator("#view-images")).to_be_visible()


def _check_image(pix: dict, overlay: bool) -> None:
    """Every cell's centre shows its sent grey level (tinted red where hazardous if
    ``overlay``); cells the ring may touch are left to the ring check."""
    assert (pix["width"], pix["height"]) == (N * SCALE, N * SCALE)
    tinted = 0
    for i, (r, g, b, a) in enumerate(pix["centres"]):
        u, v = i % N, i // N
        if max(abs(u - SPOT[0]), abs(v - SPOT[1])) in (1, 2):
            continue   # under the ring's stroke
        level = grey(u, v)
        assert a == 255
        if overlay and hazardous(u, v):
            # red laid over the grey: green and blue darkened alike, red raised well above them
            assert g == b and g < level and r - g > 60, (u, v, level, (r, g, b))
            tinted += 1
        else:
            assert (r, g, b) == (level, level, level), (u, v, level, (r, g, b))
    if overlay:
        assert tinted == sum(HAZARD_CELLS)


def _check_ring(pix: dict) -> None:
    """The ring's pixels circle the spot cell's centre: centroid within a quarter cell, all
    between half a cell and 2.5 cells from it (a ring, not a blob)."""
    ring = pix["ring"]
    assert len(ring) > 50, f"only {len(ring)} ring pixels"
    cx, cy = (SPOT[0] + 0.5) * SCALE, (SPOT[1] + 0.5) * SCALE
    mx = sum(p[0] for p in ring) / len(ring)
    my = sum(p[1] for p in ring) / len(ring)
    assert abs(mx - cx) < 0.25 * SCALE and abs(my - cy) < 0.25 * SCALE, ((mx, my), (cx, cy))
    dist = [((x - cx) ** 2 + (y - cy) ** 2) ** 0.5 for x, y in ring]
    assert 0.5 * SCALE < min(dist) and max(dist) < 2.5 * SCALE, (min(dist), max(dist))


@pytest.fixture(scope="module")
def page(rehearsal):
    # The sim's own LDS packets (lunar orbit: no cameras, thumbnail "unavailable") would
    # overwrite the test's: switch them off on board, as an operator would, once one of each
    # has reached the ground (the page's starting state).
    def received(name):
        with rehearsal.client("view") as c:
            return c.get(f"/api/parameters/{name}").json()["ground_ns"] is not None
    wait_for(lambda: received("lds_source") and received("lds_thumb_t_s"), 15,
             "the sim's first LDS and LDS_THUMB packets")
    for sid in ("LDS", "LDS_THUMB"):
        _send_and_wait(rehearsal, "DISABLE_HK", {"sid": sid})
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=FLAGS)
        external: list[str] = []
        errors: list[str] = []
        pg = browser.new_context(viewport=VIEWPORT).new_page()
        pg.on("request", lambda r: None if r.url.startswith(
            ("http://127.0.0.1", "ws://127.0.0.1", "data:", "blob:")) else external.append(r.url))
        pg.on("pageerror", lambda e: errors.append(str(e)))
        pg.goto(f"{rehearsal.base_url}/#images")
        pg.fill("#login-user", "op")
        pg.fill("#login-pass", PASSWORD)
        pg.click("#login-submit")
        expect(pg.locator("#whoami")).to_contain_text("op", timeout=LONG)
        expect(pg.locator("#link-status")).to_contain_text("AOS", timeout=LONG)
        yield pg
        assert external == [], f"the console fetched from outside loopback: {external}"
        assert errors == [], f"uncaught errors in the page: {errors}"
        browser.close()


def test_no_image_before_the_camera_pipeline_sends_one(page):
    _open_images(page)
    expect(page.locator("#img-empty")).to_have_text(
        "No LDS images yet (they come in terminal descent with the camera pipeline)")
    expect(page.locator("#img-empty")).to_be_visible()
    expect(page.locator("#img-figure")).to_be_hidden()
    # lunar orbit sends the LDS packet "unavailable": not shown as failed cameras
    health = page.locator('#img-caption td[data-field="health"]')
    expect(health).to_have_text("n/a (no camera pipeline)")
    expect(health).not_to_have_class(re.compile(r"\bbad\b"))


def test_live_thumbnail_hazard_map_spot_and_caption(page, rehearsal):
    _open_images(page)
    _publish(rehearsal)
    fig = page.locator("#img-figure")
    expect(fig).to_be_visible(timeout=LONG)
    expect(fig).to_have_attribute("data-t", str(T_EXPOSURE_S))
    expect(page.locator("#img-empty")).to_be_hidden()

    pix = page.evaluate(READ_CANVAS, [N, SCALE])
    _check_image(pix, overlay=True)
    _check_ring(pix)
    # the spot cell itself is clear of the ring and shows its grey
    assert pix["centres"][SPOT[1] * N + SPOT[0]][:3] == [grey(*SPOT)] * 3

    cap = {f: page.locator(f'#img-caption td[data-field="{f}"]') for f in (
        "exposure", "gsd", "camera", "health", "features", "velocity", "hazard", "spot",
        "spot_cell", "track")}
    expect(cap["exposure"]).to_have_text("1234.500 s")
    expect(cap["gsd"]).to_have_text("0.25 m/cell · 8 m across")
    expect(cap["camera"]).to_have_text("LDS 2 (source CAMERAS)")
    expect(cap["health"]).to_have_text("LDS 1 FAILED · LDS 2 healthy")
    expect(cap["features"]).to_have_text("412 / 187 / 143")
    expect(cap["velocity"]).to_have_text("E +0.125 · N -0.375 m/s (valid)")
    expect(cap["hazard"]).to_have_text("17.5 %")
    expect(cap["spot"]).to_have_text("found · E 3.50 m, N -1.25 m from the point below")
    expect(cap["spot_cell"]).to_have_text("(22, 9)")
    expect(cap["track"]).to_have_text("0.875")
    n_haz = sum(HAZARD_CELLS)
    expect(page.locator("#img-hazard-count")).to_contain_text(f"{n_haz} of 1024 cells hazardous")
    # scale bar: 0.3 × 8 m rounds down to 2 m = 8 cells = 96 canvas px, shown 1:1
    expect(page.locator("#img-scale-label")).to_have_text("2 m")
    canvas_box = page.locator("#img-canvas").bounding_box()
    bar_box = page.locator("#img-scalebar").bounding_box()
    assert abs(bar_box["width"] - 8 * SCALE) < 0.5, bar_box
    assert abs(canvas_box["width"] - (N * SCALE + 2)) < 0.5   # + 1 px border each side
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "images.png"))

    # overlay off: every cell (hazardous ones too) back to its exact grey, the ring stays
    page.uncheck("#img-hazard")
    expect(page.locator("#img-canvas")).to_have_attribute("data-overlay", "off")
    pix = page.evaluate(READ_CANVAS, [N, SCALE])
    _check_image(pix, overlay=False)
    _check_ring(pix)
    page.check("#img-hazard")
    expect(page.locator("#img-canvas")).to_have_attribute("data-overlay", "on")
    _check_image(page.evaluate(READ_CANVAS, [N, SCALE]), overlay=True)


def test_image_greys_when_the_thumbnails_stop(page):
    # Packets came 0.5 s apart, so the model's staleness limit is its 3 s floor.
    _open_images(page)
    fig = page.locator("#img-figure")
    expect(fig).to_have_attribute("data-stale", "true", timeout=LONG)
    expect(fig).to_have_class(STALE)
    expect(page.locator("#img-stale-note")).to_contain_text("STALE")
    expect(page.locator('#img-caption td[data-field="exposure"]')).to_have_class(STALE)
    # greyed on screen only: the canvas still holds the last image
    _check_image(page.evaluate(READ_CANVAS, [N, SCALE]), overlay=True)


def test_replay_shows_the_recorded_image_and_none_before_it(page, rehearsal):
    with rehearsal.client("op") as c:
        thumb = c.get("/api/parameters/lds_thumb_image").json()
        current = rehearsal.ground().archive.path.name
        start_ns = next(f["start_ns"] for f in c.get("/api/archive/files").json()
                        if f["name"] == current)
    assert thumb["value"] == IMAGE.hex()
    page.click('#tabs [data-tab="replay"]')
    expect(page.locator(f'#replay-file option[value="{current}"]')).to_be_attached(timeout=LONG)
    page.select_option("#replay-file", current)
    page.click("#replay-open")
    expect(page.locator("#replay-badge")).to_be_visible(timeout=LONG)
    clock = page.locator("#replay-clock")

    def seek(t_ns: int) -> None:
        page.evaluate("""(ms) => { const s = document.querySelector('#replay-slider');
            s.value = String(ms); s.dispatchEvent(new Event('change')); }""",
                      (t_ns - start_ns) // 10**6)
        wait_for(lambda: clock.get_attribute("data-seeked") is not None
                 and clock.get_attribute("data-seeked") == clock.get_attribute("data-ns"), 20,
                 "the seek to be applied")

    try:
        seek(thumb["ground_ns"] + 300_000_000)   # just after the last thumbnail
        _open_images(page)
        fig = page.locator("#img-figure")
        expect(fig).to_be_visible(timeout=LONG)
        expect(fig).to_have_attribute("data-stale", "false")
        expect(page.locator('#img-caption td[data-field="spot_cell"]')).to_have_text("(22, 9)")
        pix = page.evaluate(READ_CANVAS, [N, SCALE])
        _check_image(pix, overlay=True)
        _check_ring(pix)
        seek(start_ns + 200_000_000)              # before any thumbnail was sent
        _open_images(page)
        expect(page.locator("#img-empty")).to_be_visible(timeout=LONG)
        expect(fig).to_be_hidden()
    finally:
        page.click("#replay-bar-live")
        expect(page.locator("#replay-badge")).to_be_hidden()
