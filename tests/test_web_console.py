"""The web console in Debian's headless Chromium against a live rehearsal (no mock-up): login,
live telemetry and plots, commanding with the server's reasons and every stage, a critical
command released by a second flight director, alarms raised by a conductor's fault then
acknowledged and shelved, a procedure run with its prompt answered in the page, and a
recording replayed and scrubbed. Screenshots of the main views go to
``test-artifacts/screenshots/``."""

from __future__ import annotations

import json
import math
import re

import pytest

from tests.conftest import PASSWORD, wait_for
from tests._browser import CHROMIUM, FLAGS, SHOTS, VIEWPORT  # skips without Chromium

from playwright.sync_api import expect, sync_playwright  # noqa: E402

pytestmark = pytest.mark.timeout(300)

LONG = 20_000   # ms: other test suites load the machine at the same time
CURRENT = re.compile(r"\bcurrent\b")

PROMPT_PROC = '''
HEADER = {"title": "Console test: ping and ask", "purpose": "browser test of the console",
          "preconditions": ["link up"], "status": "draft", "scenario": "lunar-orbit"}

from groundops.api import log, prompt, send, step


def main(note: str = "from the console") -> None:
    step("Ping")
    send("PING")
    step("Ask")
    answer = prompt("Go for the console check?", ["go", "no-go"])
    step("Note")
    log(f"answer {answer}: {note}")
'''


def _authenticator(app):
    """The app's Authenticator, found in a route dependency's closure."""
    from groundops.auth import Authenticator

    for r in app.router.routes:
        dep = getattr(r, "dependant", None)
        stack = list(dep.dependencies) if dep else []
        while stack:
            d = stack.pop()
            for cell in getattr(d.call, "__closure__", None) or ():
                if isinstance(cell.cell_contents, Authenticator):
                    return cell.cell_contents
            stack.extend(d.dependencies)
    raise LookupError("no Authenticator in the app's routes")


def _wire_console_router(reh) -> None:
    """Serve groundops._console_api's routes if groundops/app.py does not include them yet."""
    from groundops._console_api import ensure_console_routes

    ensure_console_routes(reh.app, _authenticator(reh.app), view=reh.view)


class Browser:
    """One Chromium; each login gets its own context (its own sessionStorage)."""

    def __init__(self, pw, base_url: str) -> None:
        self.browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=FLAGS)
        self.base_url = base_url
        self.external: list[str] = []
        self.errors: list[str] = []

    def login(self, user: str, tab: str = "overview"):
        ctx = self.browser.new_context(viewport=VIEWPORT)
        pg = ctx.new_page()
        pg.on("request", lambda r: None if r.url.startswith(
            ("http://127.0.0.1", "ws://127.0.0.1", "data:", "blob:")) else self.external.append(r.url))
        pg.on("pageerror", lambda e: self.errors.append(f"{user}: {e}"))
        pg.goto(f"{self.base_url}/#{tab}")
        pg.fill("#login-user", user)
        pg.fill("#login-pass", PASSWORD)
        pg.click("#login-submit")
        expect(pg.locator("#whoami")).to_contain_text(user, timeout=LONG)
        return pg


def tab(pg, name: str) -> None:
    pg.click(f'#tabs [data-tab="{name}"]')
    expect(pg.locator(f"#view-{name}")).to_be_visible()


def shot(pg, name: str, timeout_ms: float = 30_000) -> None:
    SHOTS.mkdir(parents=True, exist_ok=True)
    pg.screenshot(path=str(SHOTS / f"{name}.png"), timeout=timeout_ms)


@pytest.fixture(scope="module")
def browser(rehearsal):
    _wire_console_router(rehearsal)
    (rehearsal.procedures_dir / "tw_console.py").write_text(PROMPT_PROC)
    with sync_playwright() as p:
        b = Browser(p, rehearsal.base_url)
        yield b
        assert b.external == [], f"the console fetched from outside loopback: {b.external}"
        assert b.errors == [], f"uncaught errors in the page: {b.errors}"
        b.browser.close()


@pytest.fixture(scope="module")
def page(browser):
    return browser.login("op")


# -- live view ----------------------------------------------------------------------------------
def test_live_header_and_telemetry(page):
    expect(page.locator("#whoami")).to_contain_text("op · operator")
    expect(page.locator("#link-status")).to_contain_text("AOS", timeout=LONG)
    expect(page.locator("#mode")).to_contain_text("NORMAL", timeout=LONG)
    expect(page.locator("#authority")).to_have_text("open")
    obt = page.locator("#obt")
    expect(obt).not_to_have_text("—", timeout=LONG)
    first = obt.get_attribute("data-ns")
    wait_for(lambda: obt.get_attribute("data-ns") != first, 20, "onboard time to advance live")
    # overview: the mode graph marks the current mode; key parameters are live
    expect(page.locator('#mode-graph g.node[data-mode="NORMAL"]')).to_have_class(CURRENT)
    expect(page.locator('#mode-graph path.hot[data-to="SAFE"]').first).to_be_attached()
    expect(page.locator('#phase-strip li[data-phase="NONE"]')).to_have_class(CURRENT, timeout=LONG)
    alt = page.locator('.kp[data-tile="altitude"] .kp-value')
    expect(alt).to_contain_text("km", timeout=LONG)
    assert 90 < float(alt.inner_text().split()[0]) < 115     # the 100 km lunar orbit
    expect(page.locator('.kp[data-tile="fuel"]')).to_have_attribute("data-limit", "ok")
    shot(page, "overview")
    tab(page, "telemetry")
    row = page.locator('#param-table tr[data-param="q_BI_w"] td.value')
    expect(row).not_to_be_empty(timeout=LONG)
    expect(page.locator('#param-table tr[data-param="rate_x_dps"]')).to_have_attribute(
        "data-limit", "ok", timeout=LONG)
    expect(page.locator('#param-table tr[data-param="rate_x_dps"] td.unit')).to_have_text("deg/s")
    shot(page, "telemetry")


def _columns_py(ts, vs, ss, t0, t1, n):
    """Reference per-column envelope (what web/plots.js decimate must give)."""
    mn, mx, worst, count = [None] * n, [None] * n, [-1] * n, [0] * n
    for t, v, s in zip(ts, vs, ss):
        if t < t0 or t > t1:
            continue
        c = min(n - 1, math.floor((t - t0) * (n / (t1 - t0))))
        count[c] += 1
        worst[c] = max(worst[c], s)
        if v is not None:
            mn[c] = v if mn[c] is None else min(mn[c], v)
            mx[c] = v if mx[c] is None else max(mx[c], v)
    return mn, mx, worst, count


def test_plots_show_live_and_archived_data_and_decimation_keeps_violations(page, rehearsal):
    tab(page, "plots")
    chart = page.locator('#charts .chart[data-names="rate_x_dps,rate_y_dps,rate_z_dps"]')
    expect(chart).to_have_attribute("data-history", "loaded", timeout=LONG)
    status = chart.locator(".chart-status")
    wait_for(lambda: int(status.inner_text().split()[0]) > 20, 20, "samples in the rate chart")
    expect(chart.locator('.lg[data-series="rate_x_dps"] .lg-val')).to_contain_text("=")
    # One violating sample among 20,000 reaches its pixel column (20,000 samples on 400 px).
    n, spike, flagged = 20_000, 12_345, 15_000
    ts = list(range(n))
    vs = [0.1 * math.sin(i / 300.0) for i in range(n)]
    vs[spike] = 5.0
    ss = [0] * n
    ss[spike] = 2
    ss[flagged] = 1          # in limits by value, flagged by the limit set of its mode
    vs[7_000] = None         # a gap
    js = page.evaluate("""([ts, vs, ss]) => {
        const c = window.groundops.decimate(ts, vs, ss, 0, 19999, 400);
        const arr = (a) => Array.from(a, (x) => (Number.isNaN(x) ? null : x));
        return {min: arr(c.min), max: arr(c.max), worst: Array.from(c.worst), count: Array.from(c.count)};
    }""", [ts, vs, ss])
    mn, mx, worst, count = _columns_py(ts, vs, ss, 0, 19999, 400)
    assert js["count"] == count and sum(count) == n
    assert js["worst"] == worst
    assert all(abs(a - b) < 1e-12 for a, b in zip(js["max"], mx) if a is not None)
    assert all(abs(a - b) < 1e-12 for a, b in zip(js["min"], mn) if a is not None)
    col = spike * 400 // 20_000
    assert js["max"][col] == 5.0 and js["worst"][col] == 2
    assert js["worst"][flagged * 400 // 20_000] == 1
    # a chart added from the input, filled from the archive too
    page.fill("#plot-add-names", "fuel_kg, battery_soc_pct")
    page.click("#plot-add")
    new = page.locator('#charts .chart[data-names="fuel_kg,battery_soc_pct"]')
    expect(new).to_have_attribute("data-history", "loaded", timeout=LONG)
    page.fill("#plot-add-names", "no_such_parameter")
    page.click("#plot-add")
    expect(page.locator("#plot-error")).to_contain_text("Unknown parameter")
    shot(page, "plots")
    new.locator("button", has_text="✕").click()
    expect(new).to_have_count(0)


# -- commanding ---------------------------------------------------------------------------------
def test_send_ping_and_watch_stages(page):
    tab(page, "commanding")
    page.fill("#cmd-search", "PING")
    page.select_option("#cmd-select", "PING")
    page.click("#cmd-send")
    for stage in ("queued", "sent", "accepted", "started", "completed"):
        expect(page.locator(f'#cmd-stages li[data-stage="{stage}"]')).to_have_attribute(
            "data-status", "ok", timeout=LONG)
        expect(page.locator(f'#cmd-timeline .tl-mark[data-stage="{stage}"]')).to_be_attached()
    expect(page.locator('#event-log li[data-event="PING_REPLY"]').first).to_be_visible(
        timeout=LONG)
    expect(page.locator('#cmd-history li[data-state="completed"]').first).to_be_visible()
    # event filters: text, severity, source
    page.fill("#event-filter", "PING_REPLY")
    expect(page.locator("#event-log li:visible").first).to_have_attribute("data-event",
                                                                         "PING_REPLY")
    assert all(e == "PING_REPLY" for e in page.eval_on_selector_all(
        "#event-log li:not([hidden])", "els => els.map((e) => e.dataset.event)"))
    page.fill("#event-filter", "")
    page.select_option("#event-source", "onboard")
    assert "ground" not in page.eval_on_selector_all(
        "#event-log li:not([hidden])", "els => els.map((e) => e.dataset.source)")
    page.select_option("#event-source", "")
    page.select_option("#event-severity", "medium")
    assert set(page.eval_on_selector_all(
        "#event-log li:not([hidden])", "els => els.map((e) => e.dataset.severity)")) <= {
        "medium", "high"}
    page.select_option("#event-severity", "info")


def test_argument_checked_as_you_type_and_server_reason_shown(page):
    page.fill("#cmd-search", "")
    page.select_option("#cmd-select", "SET_HK_INTERVAL")
    page.fill('#cmd-args [name="arg-interval_ms"]', "5")
    expect(page.locator('#cmd-args .arg-error[data-arg="interval_ms"]')).to_contain_text("≥ 100")
    expect(page.locator("#cmd-send")).to_be_disabled()
    page.fill('#cmd-args [name="arg-interval_ms"]', "1000")
    expect(page.locator("#cmd-send")).to_be_enabled()
    # A rule only the server knows: NORMAL -> RATE_SAFE is not a commanded transition.
    page.select_option("#cmd-select", "SET_MODE")
    page.select_option('#cmd-args [name="arg-mode"]', "RATE_SAFE")
    page.click("#cmd-send")
    expect(page.locator("#cmd-error")).to_contain_text("mode graph", timeout=LONG)
    expect(page.locator("#cmd-error")).to_have_attribute("data-rule", "transition")


def test_critical_command_held_and_released_by_a_second_flight_director(page, browser):
    page.fill("#cmd-search", "FDIR")
    page.select_option("#cmd-select", "SET_FDIR")
    crit = page.locator('#cmd-crit [data-criticality="critical"]')
    expect(crit).to_contain_text("flight director must agree")
    page.select_option('#cmd-args [name="arg-check"]', "SUN_SAFE")
    page.check('#cmd-args [name="arg-enabled"]')
    expect(page.locator("#cmd-send")).to_have_text("Send (critical)")
    page.click("#cmd-send")
    expect(page.locator('#cmd-stages li[data-stage="awaiting_release"]')).to_have_attribute(
        "data-status", "pending", timeout=LONG)
    expect(page.locator('#cmd-stages li[data-stage="sent"]')).to_have_count(0)
    # the sender, an operator, sees it queued but cannot release it
    queued = page.locator('#release-queue li[data-name="SET_FDIR"]')
    expect(queued).to_contain_text("a flight director releases it", timeout=LONG)
    expect(queued.locator("button.release")).to_have_count(0)
    fd = browser.login("fd2", tab="commanding")
    item = fd.locator('#release-queue li[data-name="SET_FDIR"]')
    expect(item).to_contain_text("removes the vehicle's protection", timeout=LONG)
    expect(item).to_contain_text("by op")
    expect(fd.locator("#release-badge")).to_have_text("1")
    shot(fd, "commanding_release_queue")
    item.locator("button.release").click()
    for stage in ("released", "sent", "accepted", "completed"):
        expect(page.locator(f'#cmd-stages li[data-stage="{stage}"]')).to_have_attribute(
            "data-status", "ok", timeout=LONG)
    expect(fd.locator('#release-queue li[data-name="SET_FDIR"]')).to_have_count(0, timeout=LONG)
    shot(page, "commanding")
    fd.context.close()


def test_mode_change_from_the_console_on_the_mode_graph(page):
    page.fill("#cmd-search", "")
    page.select_option("#cmd-select", "SET_MODE")
    page.select_option('#cmd-args [name="arg-mode"]', "SAFE")
    page.click("#cmd-send")
    expect(page.locator('#cmd-stages li[data-stage="completed"]')).to_have_attribute(
        "data-status", "ok", timeout=LONG)
    expect(page.locator("#mode")).to_contain_text("SAFE", timeout=LONG)
    expect(page.locator('#event-log li[data-event="MODE_CHANGE"]').first).to_be_visible(
        timeout=LONG)
    expect(page.locator('#mode-graph g.node[data-mode="SAFE"]')).to_have_class(CURRENT)
    # from SAFE the graph allows NORMAL (commanded) and RATE_SAFE (autonomous) only
    hot = page.eval_on_selector_all("#mode-graph path.hot",
                                    "els => els.map((e) => e.dataset.to + ':' + e.dataset.kind)")
    assert sorted(hot) == ["NORMAL:commanded", "RATE_SAFE:autonomous"]
    page.select_option('#cmd-args [name="arg-mode"]', "NORMAL")
    page.click("#cmd-send")
    expect(page.locator("#mode")).to_contain_text("NORMAL", timeout=LONG)


# -- alarms -------------------------------------------------------------------------------------
def _inject(cond, axis: str) -> None:
    cond.select_option("#cond-fault", "rate_spike")
    cond.fill("#cond-fault-params", json.dumps({"axis": axis, "delta_dps": 2.0}))
    cond.click("#cond-inject")
    expect(cond.locator("#cond-reply")).to_contain_text(f"'axis': '{axis}'", timeout=LONG)
    expect(cond.locator("#cond-reply")).to_have_attribute("data-ok", "true")


def test_conductor_fault_raises_alarms_acknowledged_and_shelved(page, browser, rehearsal):
    # an operator sees the conductor panel but cannot drive the sim
    tab(page, "conductor")
    expect(page.locator("#cond-role-note")).to_contain_text("only a conductor")
    expect(page.locator("#cond-inject")).to_be_disabled()
    cond = browser.login("cond", tab="conductor")
    expect(cond.locator("#cond-reply")).to_contain_text("OK status", timeout=LONG)
    expect(cond.locator('#cond-state tr[data-key="known_faults"]')).to_contain_text("rate_spike")
    expect(cond.locator('#cond-scenario option[value="pdi"]')).to_be_attached()
    _inject(cond, "x")
    shot(cond, "conductor")
    # 2 deg/s on X: above the ±1 deg/s warning limit of rate_x_dps
    li = page.locator('#alarm-list li[data-parameter="rate_x_dps"]')
    expect(li).to_have_attribute("data-state", "active", timeout=LONG)
    expect(li).to_have_attribute("data-severity", "warning")
    expect(page.locator("#alarm-count")).not_to_have_text("0")
    aid = li.get_attribute("data-alarm")
    li.locator("button.ack").click()

    def acked():
        with rehearsal.client("op") as c:
            a = {x["id"]: x for x in c.get("/api/alarms?include_cleared=true").json()}
        return a.get(int(aid), {}).get("acknowledged_by") == "op"
    wait_for(acked, 20, "the server to record op's acknowledgement")
    expect(page.locator(f'#alarm-list li[data-alarm="{aid}"][data-state="active"]')).to_have_count(
        0, timeout=LONG)
    # shelve another one: it leaves the list and the count, and comes back when unshelved
    _inject(cond, "y")
    li = page.locator('#alarm-list li[data-parameter="rate_y_dps"]')
    expect(li).to_have_attribute("data-state", "active", timeout=LONG)
    aid = li.get_attribute("data-alarm")
    li.locator("select.shelve-min").select_option("15")
    li.locator("button.shelve").click()
    expect(page.locator(f'#shelved-list li[data-alarm="{aid}"]')).to_be_attached(timeout=LONG)
    expect(page.locator(f'#alarm-list li[data-alarm="{aid}"]')).to_have_count(0)
    expect(page.locator("#shelved-count")).to_have_text("+1 shelved")
    with rehearsal.client("op") as c:
        assert int(aid) not in [a["id"] for a in c.get("/api/console/alarms").json()]
    page.locator("#shelved-box summary").click()
    expect(page.locator(f'#shelved-list li[data-alarm="{aid}"]')).to_contain_text("shelved by op")
    shot(page, "alarms")
    page.locator(f'#shelved-list li[data-alarm="{aid}"] button.unshelve').click()
    expect(page.locator(f'#alarm-list li[data-alarm="{aid}"]')).to_be_attached(timeout=LONG)
    page.locator(f'#alarm-list li[data-alarm="{aid}"] button.ack').click()
    cond.context.close()


# -- procedures ---------------------------------------------------------------------------------
def test_procedure_run_with_its_prompt_answered_in_the_page(page, rehearsal):
    tab(page, "procedures")
    page.click("#proc-reload")
    page.click('#proc-list li[data-proc="tw_console"]')
    expect(page.locator("#proc-title")).to_have_text("Console test: ping and ask", timeout=LONG)
    expect(page.locator("#proc-source")).to_contain_text('prompt("Go for the console check?"')
    page.fill('#proc-params [name="p-note"]', "browser run")
    page.click("#proc-run")
    prompt = page.locator("#run-prompt")
    expect(prompt).to_be_visible(timeout=LONG)
    expect(page.locator("#run-prompt-q")).to_have_text("Go for the console check?")
    expect(page.locator("#run-state")).to_have_attribute("data-step", "Ask")
    # the source shows the waiting line, the run holds command authority
    src = rehearsal.procedures_dir.joinpath("tw_console.py").read_text().splitlines()
    line = int(page.locator("#run-state").get_attribute("data-line"))
    assert "prompt(" in src[line - 1]
    expect(page.locator("#proc-source li.current")).to_contain_text("prompt(")
    expect(page.locator("#proc-source li.current")).to_have_attribute("data-line", str(line))
    expect(page.locator("#authority")).to_contain_text("procedure", timeout=LONG)
    expect(page.locator('#run-steps li[data-step="Ask"]')).to_have_class(CURRENT)
    shot(page, "procedures")
    page.click('#run-prompt-choices button[data-choice="go"]')
    expect(page.locator("#run-state")).to_have_attribute("data-state", "completed",
                                                         timeout=LONG)
    expect(prompt).to_be_hidden()
    expect(page.locator("#authority")).to_have_text("open", timeout=LONG)
    asrun = page.locator("#asrun tbody")
    expect(asrun.locator('tr[data-kind="answer"]')).to_contain_text("go", timeout=LONG)
    expect(asrun).to_contain_text("answer go: browser run")
    expect(page.locator('#run-steps li[data-step="Note"]')).to_have_class(re.compile(r"\bdone\b"))


CALLED_PROC = '''
HEADER = {"title": "Console test: called", "purpose": "browser test", "preconditions": [],
          "status": "draft"}
from groundops.api import prompt, step


def main() -> str:
    step("Inside")
    return prompt("Inside the called one?", ["yes"])
'''


def test_a_called_procedure_shows_its_own_source_and_line(page, rehearsal):
    """While a run is inside a procedure it call()s, the page shows that procedure's source
    with its current line, and says so in the run state; at the end, the caller's again."""
    d = rehearsal.procedures_dir
    (d / "tw_called.py").write_text(CALLED_PROC)
    (d / "tw_caller.py").write_text(
        'HEADER = {"title": "Console test: caller", "purpose": "browser test", '
        '"preconditions": [], "status": "draft"}\nfrom groundops.api import log, step\n'
        'from groundops.proc._library import call\n\n'
        'def main() -> None:\n    step("Outer")\n    log(call("tw_called"))\n')
    line = CALLED_PROC.splitlines().index('    return prompt("Inside the called one?", '
                                          '["yes"])') + 1
    tab(page, "procedures")
    page.click("#proc-reload")
    page.click('#proc-list li[data-proc="tw_caller"]')
    expect(page.locator("#proc-title")).to_have_text("Console test: caller", timeout=LONG)
    page.click("#proc-run")
    expect(page.locator("#run-prompt")).to_be_visible(timeout=LONG)
    state = page.locator("#run-state")
    expect(state).to_have_attribute("data-file", "tw_called")
    expect(state).to_contain_text(f"line {line} of tw_called")
    src = page.locator("#proc-source")
    expect(src).to_have_attribute("data-file", "tw_called", timeout=LONG)
    expect(src.locator("li.current")).to_have_attribute("data-line", str(line))
    expect(src.locator("li.current")).to_contain_text('prompt("Inside the called one?"')
    page.click('#run-prompt-choices button[data-choice="yes"]')
    expect(state).to_have_attribute("data-state", "completed", timeout=LONG)
    expect(src).to_have_attribute("data-file", "tw_caller", timeout=LONG)
    expect(src).to_contain_text('log(call("tw_called"))')


# -- replay -------------------------------------------------------------------------------------
def _archived(rehearsal, packet: str, name: str, t_ns: int):
    """The value of a parameter in the newest archived packet at or before t_ns."""
    from groundops.archive import iter_messages, session_files

    value = None
    for m in iter_messages(session_files(rehearsal.archive_dir), topics=["/tm/parameters"],
                           start_ns=t_ns - 120 * 10**9, end_ns=t_ns + 1):
        d = m.json()
        if d["packet"] == packet:
            value = d["values"][name]
    return value


def _first_archived_below(rehearsal, packet: str, name: str, limit: int) -> int | None:
    """Log time (ns) of the first packet in the current file whose parameter is below ``limit``."""
    from groundops.archive import iter_messages

    for m in iter_messages([rehearsal.ground().archive.path], topics=["/tm/parameters"]):
        d = m.json()
        if d["packet"] == packet and d["values"][name] < limit:
            return m.log_time_ns
    return None


def test_replay_a_recording_scrub_and_play_then_back_to_live(page, rehearsal):
    with rehearsal.client("op") as c:
        live = c.get("/api/parameters/tc_accepted_count").json()["value"]
    assert live >= 3      # PING, SET_FDIR, SET_MODE twice were accepted on board
    tab(page, "replay")
    current = rehearsal.ground().archive.path.name
    expect(page.locator(f'#replay-file option[value="{current}"]')).to_be_attached(timeout=LONG)
    page.select_option("#replay-file", current)
    page.click("#replay-open")
    expect(page.locator("#replay-badge")).to_be_visible(timeout=LONG)
    expect(page.locator("#replay-controls")).to_be_visible()
    # scrub to just after the first archived SYSTEM packet with a count below the live one (how
    # long after the file's start that is depends on how fast the sim came up): the table shows
    # the archived count, not the live one
    with rehearsal.client("op") as c:
        start_ns = next(f["start_ns"] for f in c.get("/api/archive/files").json()
                        if f["name"] == current)
    first_ns = _first_archived_below(rehearsal, "SYSTEM", "tc_accepted_count", live)
    assert first_ns is not None, "no archived SYSTEM packet before the commands"
    offset_ms = (first_ns - start_ns) // 10**6 + 200
    page.evaluate("""(ms) => { const s = document.querySelector('#replay-slider');
        s.value = String(ms); s.dispatchEvent(new Event('input')); s.dispatchEvent(new Event('change')); }""",
                  offset_ms)
    clock = page.locator("#replay-clock")
    wait_for(lambda: clock.get_attribute("data-seeked") == clock.get_attribute("data-ns"), 20,
             "the seek to be applied")
    t_ns = int(clock.get_attribute("data-ns"))
    early = _archived(rehearsal, "SYSTEM", "tc_accepted_count", t_ns)
    assert early is not None and early < live
    cell = page.locator('#param-table tr[data-param="tc_accepted_count"] td.value')
    expect(cell).to_have_text(str(early), timeout=LONG)
    expect(page.locator("#ground-time-label")).to_have_text("Replay time (UTC)")
    tab(page, "commanding")
    expect(page.locator("#cmd-send")).to_be_disabled()
    assert "Replaying" in page.locator("#cmd-send").get_attribute("title")
    tab(page, "telemetry")
    expect(cell).to_have_text(str(early))
    # play at 10x: the replay clock and the onboard time move, TM flows from the recording
    tab(page, "replay")
    page.select_option("#replay-speed", "10")
    page.click("#replay-play")
    tab(page, "telemetry")
    obt0 = page.locator("#obt").get_attribute("data-ns")
    wait_for(lambda: int(clock.get_attribute("data-ns")) > t_ns + 5 * 10**9, 30,
             "the replay clock to advance")
    wait_for(lambda: page.locator("#obt").get_attribute("data-ns") != obt0, 20,
             "onboard time to follow the replay")
    page.click("#replay-bar-play")
    expect(page.locator("#replay-play")).to_have_attribute("data-playing", "false")
    t2 = int(clock.get_attribute("data-ns"))
    expect(cell).to_have_text(str(_archived(rehearsal, "SYSTEM", "tc_accepted_count", t2)),
                              timeout=LONG)
    tab(page, "replay")
    shot(page, "replay")
    page.click("#replay-live")
    expect(page.locator("#replay-badge")).to_be_hidden()
    expect(page.locator("#ground-time-label")).to_have_text("Ground time (UTC)")
    tab(page, "telemetry")

    def shows_live():
        with rehearsal.client("op") as c:
            now = c.get("/api/parameters/tc_accepted_count").json()["value"]
        return cell.text_content() == str(now) and now >= live
    wait_for(shows_live, 20, "the live value back in the table")
    expect(page.locator("#link-status")).to_contain_text("AOS")


def test_the_3d_view_is_embedded_and_can_open_on_its_own(page, rehearsal):
    tab(page, "view3d")
    frame = page.locator("#viser-frame")
    expect(frame).to_have_attribute("src", rehearsal.view.url)
    expect(page.locator("#viser-open")).to_have_attribute("href", rehearsal.view.url)
    # viser draws with software WebGL here: slow on a loaded machine, so generous waits
    expect(page.frame_locator("#viser-frame").locator("body")).not_to_be_empty(timeout=60_000)
    shot(page, "view3d", timeout_ms=90_000)
    tab(page, "overview")
