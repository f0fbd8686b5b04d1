/**
 * groundops web console: the page's entry module. Header, telemetry table, events, alarms,
 * commanding, session and tabs live here; overview.js (mode graph, key parameters, authority),
 * plots.js, procedures.js, conductor.js, replay.js and images.js add the other views. core.js holds the
 * model, the stream and the helpers every view shares.
 *
 * Rendering rule: a message only changes the model and marks things dirty; DOM writes happen
 * at most once per animation frame per view, and only for what changed (never a whole table
 * per packet).
 */

import {
  $, h, isNum, nsToMs, fmtUtc, fmtUtcMs, fmtDoy, fmtDuration, fmtNumber, fmtValue, fmtArgs,
  INT_TYPE, FLOAT_TYPE, bus, on, emit, session, ApiError, api, model, byCommandTime, handleMessage,
  stream, benchDrawn, frameOnce,
} from './core.js';
import { overviewView } from './overview.js';
import { plotsView, decimate } from './plots.js';
import { proceduresView } from './procedures.js';
import { conductorView } from './conductor.js';
import { replayView } from './replay.js';
import { imagesView } from './images.js';

// ============================================================================================
// telemetry helpers: which parameters are the mode, the attitude quaternion and the body rates
// ============================================================================================

const QUAT_COMPONENTS = [['w', 'x', 'y', 'z'], ['0', '1', '2', '3'], ['q0', 'q1', 'q2', 'q3'], ['s', 'x', 'y', 'z'], ['1', '2', '3', '4']];
const VEC_COMPONENTS = [['x', 'y', 'z'], ['0', '1', '2'], ['1', '2', '3'], ['p', 'q', 'r']];
const QUAT_NAME = /(^|[_.])q($|[_.])|quat|att/i;
const RATE_NAME = /omega|angular|body_?rate|^rates?$|att\w*rate|gyro/i;

/**
 * Group parameters into vectors: either one parameter with an array value of `n` elements, or
 * n scalars `<base><sep><component>` (q_BI_w … q_BI_z, omega_BI_B_x …). Returns [{label, names}].
 */
function findVectors(params, n, nameRe, componentSets) {
  const groups = [];
  const bases = new Map();
  for (const rec of params.values()) {
    if (Array.isArray(rec.value) && rec.value.length === n && nameRe.test(rec.name)) {
      groups.push({ label: rec.name, names: [rec.name], array: true });
    }
    // <base><'_' | '.' | '['><one or two characters>[']']: q_BI_w, omega_BI_B_x, att_q0, q_BI[0]
    const mm = /^(.+?)[_.[]([A-Za-z0-9]{1,2})\]?$/.exec(rec.name);
    if (!mm) continue;
    const base = mm[1];
    const comp = mm[2].toLowerCase();
    if (!bases.has(base)) bases.set(base, new Map());
    bases.get(base).set(comp, rec.name);
  }
  for (const [base, comps] of bases) {
    if (!nameRe.test(base)) continue;
    for (const set of componentSets) {
      if (set.every((c) => comps.has(c))) { groups.push({ label: base, names: set.map((c) => comps.get(c)), array: false }); break; }
    }
  }
  // Estimated body-wrt-inertial attitude first; commanded/reference/truth after.
  const rank = (g) => (/BI/.test(g.label) ? 0 : 1) + (/cmd|ref|target|truth|err/i.test(g.label) ? 2 : 0);
  return groups.sort((a, b) => rank(a) - rank(b) || a.label.localeCompare(b.label)).slice(0, 3);
}

/** Use names the server suggests in config.display (if it ever sends them), else guess. */
function attitudeLayout() {
  const disp = model.config?.display || {};
  const fromConfig = (names, n) => {
    if (!Array.isArray(names) || !names.length) return null;
    const list = Array.isArray(names[0]) ? names : [names];
    // q_BI_w … q_BI_z → "q_BI"; rate_x_dps … rate_z_dps → "rate_dps" (the component dropped).
    const label = (ns) => (ns.length === 1 ? ns[0] : String(ns[0]).replace(/[_.](w|x|y|z|[0-3])(?=[_.]|$)/i, ''));
    return list.map((ns) => ({ label: label(ns), names: ns, array: ns.length === 1 }))
      .filter((g) => g.names.length === 1 || g.names.length === n);
  };
  return {
    quats: fromConfig(disp.attitude, 4) || findVectors(model.params, 4, QUAT_NAME, QUAT_COMPONENTS),
    rates: fromConfig(disp.rates, 3) || findVectors(model.params, 3, RATE_NAME, VEC_COMPONENTS),
  };
}

/** The parameter that carries the flight-software mode (config.mode_parameter wins). */
function findModeParam() {
  const explicit = model.config?.mode_parameter;
  if (explicit && model.params.has(explicit)) return explicit;
  const modes = new Set(Array.isArray(model.config?.modes) ? model.config.modes.map(String) : []);
  let best = null;
  let bestRank = Infinity;
  for (const rec of model.params.values()) {
    const n = rec.name;
    let rank;
    if (/^mode$/i.test(n)) rank = 0;
    else if (/(^|[_.])(fsw|gnc|sys|system|vehicle|current|cur)[_.]?mode$/i.test(n)) rank = 1;
    else if (/(^|[_.])mode($|[_.])/i.test(n) && !/cmd|req|target|prev|next|count|time|transition|submode/i.test(n)) rank = 2;
    else continue;
    if (modes.size && typeof rec.value === 'string' && modes.has(rec.value)) rank -= 0.5;
    if (rank < bestRank || (rank === bestRank && n.length < best.length)) { best = n; bestRank = rank; }
  }
  return best;
}

// ============================================================================================
// views: header
// ============================================================================================

const headerView = {
  modeParam: null,
  lastMode: undefined,

  init() {
    on('link:changed', () => this.renderLink());
    // Packet counts change with every packet: written once per frame, not per message.
    on('tm:counted', () => {
      if (this.countsPending) return;
      this.countsPending = true;
      requestAnimationFrame(() => { this.countsPending = false; this.renderCounts(); });
    });
    on('params:structure', () => { this.modeParam = findModeParam(); this.renderMode(); });
    on('params:changed', (names) => {
      if (this.modeParam && names.includes(this.modeParam)) this.renderMode();
      if (names.includes('descent_phase')) this.renderPhase();
    });
    on('alarms:changed', () => this.renderAlarmCount());
    on('authority:changed', () => this.renderAuthority());
    on('replay:state', () => this.renderReplay());
    on('stream:state', () => this.renderConn());
    on('heartbeat', () => this.renderConn());
    // Clocks and ages tick locally; the OBT waits for TM so a frozen vehicle clock shows as frozen.
    setInterval(() => this.tick(), 250);
  },

  tick() {
    const gt = $('#ground-time');
    const now = model.groundNowMs();
    gt.textContent = fmtUtcMs(now, false);
    gt.title = `${fmtUtcMs(now)} UTC${model.clock.haveServerTime ? ' (server clock)' : ' (this computer\'s clock until the first heartbeat)'}`;
    const obt = $('#obt');
    const obtText = fmtUtc(model.lastObtNs);
    if (obt.textContent !== obtText) {
      obt.textContent = obtText;
      obt.dataset.ns = model.lastObtNs == null ? '' : String(model.lastObtNs);
      $('#obt-doy').textContent = fmtDoy(model.lastObtNs);
    }
    this.renderLinkSince();
    this.renderConn();
    // Shelves expire on the clock, not on a message.
    if (model.alarms.size) this.renderAlarmCount();
  },

  renderAuthority() {
    const el = $('#authority');
    const hd = model.authority?.holder;
    if (!hd) {
      el.textContent = 'open';
      el.dataset.kind = 'none';
      el.title = 'Nobody holds command authority: every operator and flight director may command.';
      return;
    }
    el.dataset.kind = hd.kind || 'user';
    el.textContent = hd.kind === 'procedure' ? `procedure ${hd.name} (${hd.user})` : `${hd.user}`;
    const consent = Array.isArray(hd.consent) && hd.consent.length ? `; consented: ${hd.consent.join(', ')}` : '';
    el.title = `Held by ${hd.kind === 'procedure' ? `procedure run ${hd.name} started by ${hd.user}` : hd.user} since ${fmtUtc(hd.since_ns)} UTC${consent}`;
  },

  renderReplay() {
    const r = model.replay;
    $('#replay-badge').hidden = !r;
    $('#ground-time-label').textContent = r ? 'Replay time (UTC)' : 'Ground time (UTC)';
    document.body.classList.toggle('replaying', !!r);
  },

  renderLink() {
    const el = $('#link-status');
    const st = String(model.link.status || '').toUpperCase();
    const status = st === 'AOS' || st === 'LOS' ? st : 'unknown';
    el.textContent = status === 'unknown' ? '—' : status;
    el.dataset.status = status;
    el.title = model.link.since_ns != null ? `since ${fmtUtc(model.link.since_ns)} UTC` : '';
    this.renderLinkSince();
    this.renderCounts();
  },

  renderLinkSince() {
    const since = nsToMs(model.link.since_ns);
    $('#link-since').textContent = Number.isFinite(since) ? fmtDuration(model.groundNowMs() - since) : '';
  },

  renderCounts() {
    const l = model.link;
    const pk = isNum(l.tm_packets) ? l.tm_packets + model.tmSinceLink : null;
    const pkText = pk == null ? '—' : String(pk);
    const pkEl = $('#tm-packets');
    if (pkEl.textContent !== pkText) pkEl.textContent = pkText;
    const gaps = $('#tm-gaps');
    gaps.textContent = isNum(l.tm_gaps) ? String(l.tm_gaps) : '—';
    gaps.dataset.level = isNum(l.tm_gaps) && l.tm_gaps > 0 ? 'warning' : 'none';
    gaps.title = isNum(l.tm_lost) ? `${l.tm_lost} packets lost` : '';
  },

  renderMode() {
    const el = $('#mode');
    const rec = this.modeParam ? model.params.get(this.modeParam) : null;
    el.textContent = rec ? fmtValue(rec.value, rec.type) : '—';
    el.title = rec ? `parameter ${rec.name}` : 'no mode parameter in telemetry yet';
    el.classList.toggle('stale', !!rec?.stale);
    const mode = rec ? rec.value : null;
    if (mode !== this.lastMode) { this.lastMode = mode; emit('mode:changed', mode); }
  },

  renderPhase() {
    const el = $('#descent-phase');
    const rec = model.params.get('descent_phase');
    const v = rec && rec.value != null ? String(rec.value) : '';
    el.textContent = v && v !== 'NONE' ? v : '';
    el.title = rec ? `descent_phase ${v || '—'}${rec.stale ? ' (stale)' : ''}` : '';
    el.classList.toggle('stale', !!rec?.stale);
  },

  renderAlarmCount() {
    const now = model.groundNowMs();
    const live = [...model.alarms.values()].filter((a) => a.state !== 'cleared');
    const shelved = live.filter((a) => isShelved(a, now));
    const active = live.filter((a) => a.state === 'active' && !isShelved(a, now));
    const el = $('#alarm-count');
    const text = String(active.length);
    if (el.textContent !== text) el.textContent = text;
    el.dataset.level = active.some((a) => a.severity === 'critical') ? 'critical' : active.length ? 'warning' : 'none';
    const sh = shelved.length ? `+${shelved.length} shelved` : '';
    const sc = $('#shelved-count');
    if (sc.textContent !== sh) sc.textContent = sh;
  },

  renderConn() {
    const el = $('#server-conn');
    const s = stream.state;
    let state; let text;
    // Any message proves the server alive (it sends heartbeats only while nothing else flows).
    const hbPerf = Math.max(model.clock.lastHeartbeatPerf ?? -Infinity, s === 'open' ? stream.lastMsgPerf : -Infinity);
    const hbAge = Number.isFinite(hbPerf) ? performance.now() - hbPerf : Infinity;
    if (s === 'open') {
      if (hbAge < 2500) { state = 'ok'; text = 'SERVER OK'; }
      else if (hbAge === Infinity) { state = 'stale'; text = 'SERVER …'; }
      else { state = 'stale'; text = `NO HEARTBEAT ${Math.round(hbAge / 1000)} s`; }
    } else if (s === 'connecting') { state = 'down'; text = 'CONNECTING…'; }
    else if (s === 'waiting') {
      state = 'down';
      const left = stream.retryAtPerf == null ? 0 : Math.max(0, Math.ceil((stream.retryAtPerf - performance.now()) / 1000));
      text = `SERVER LOST · retry ${left} s`;
    } else { state = 'down'; text = 'SERVER —'; }
    if (el.textContent !== text) el.textContent = text;
    el.dataset.state = state;
    // Without the server we do not know the space link: show the last known state greyed out.
    const link = $('#link-status');
    const unknown = state === 'down' && !!session.current;
    if ((link.dataset.stale === 'true') !== unknown) {
      link.dataset.stale = unknown ? 'true' : 'false';
      link.title = unknown ? 'Last known link state: no connection to the ground server' : link.title;
    }
  },
};

// ============================================================================================
// views: telemetry table and attitude card
// ============================================================================================

const TABLE_MAX_HZ = 30;

const telemetryView = {
  rows: new Map(),   // name → {tr, value, unit, limit, time}
  dirty: new Set(),
  backlog: new Set(),     // changed rows scrolled out of view, written once a second
  visible: new Set(),     // rows within (or near) the scroller's viewport
  observer: null,
  flushPending: false,
  layout: { quats: [], rates: [] },
  cardNames: new Set(),   // parameters shown in the attitude card
  cardRefresh: [],        // one updater per card block (values, |q|, |ω|)

  init() {
    on('params:structure', () => this.rebuild());
    on('params:changed', (names) => { for (const n of names) this.dirty.add(n); this.scheduleFlush(); });
    $('#param-filter').addEventListener('input', () => this.applyFilter());
    // Writing every changed row each frame costs ~50 ms at 300 rows (layout + paint), so rows out
    // of view are brought up to date once a second instead; visible rows update every frame.
    if ('IntersectionObserver' in window) {
      this.observer = new IntersectionObserver((entries) => {
        for (const e of entries) {
          const name = e.target.dataset.param;
          if (e.isIntersecting) {
            this.visible.add(name);
            if (this.backlog.delete(name)) { this.dirty.add(name); this.scheduleFlush(); }
          } else this.visible.delete(name);
        }
      }, { root: $('#tm-panel .scroll'), rootMargin: '200px 0px' });
    }
    setInterval(() => {
      model.recomputeStale();
      if (this.backlog.size) { for (const n of this.backlog) this.dirty.add(n); this.backlog.clear(); this.flush(true); }
    }, 1000);
  },

  /** Batch DOM writes: at most one per animation frame, with a timer fallback for hidden tabs. */
  scheduleFlush() {
    if (this.flushPending) return;
    this.flushPending = true;
    const run = () => { if (this.flushPending) { this.flushPending = false; this.lastFlush = performance.now(); this.flush(); } };
    // At most TABLE_MAX_HZ: nobody reads a number faster, and at 1,000 packets/s the style,
    // layout and paint of every frame would otherwise starve the stream's message handling.
    const wait = Math.max(0, this.lastFlush + 1000 / TABLE_MAX_HZ - performance.now());
    if (wait > 1) setTimeout(() => requestAnimationFrame(run), wait);
    else requestAnimationFrame(run);
    setTimeout(run, 250 + wait);
  },
  lastFlush: 0,

  rebuild() {
    const tbody = $('#param-table tbody');
    const order = [];
    const packets = new Map();
    for (const rec of model.params.values()) {
      const key = rec.packet == null ? '' : String(rec.packet);
      if (!packets.has(key)) { packets.set(key, []); order.push(key); }
      packets.get(key).push(rec);
    }
    this.rows.clear();
    this.visible.clear();
    this.backlog.clear();
    this.observer?.disconnect();
    const frag = document.createDocumentFragment();
    for (const key of order) {
      frag.append(h('tr', { class: 'group', dataset: { packet: key } }, h('td', { colspan: 5, text: key || '(no packet)' })));
      for (const rec of packets.get(key)) frag.append(this.makeRow(rec));
    }
    tbody.replaceChildren(frag);
    if (this.observer) for (const row of this.rows.values()) this.observer.observe(row.tr);
    this.buildCard();
    this.applyFilter();
    for (const n of model.params.keys()) this.dirty.add(n);
    this.flush(true);
  },

  makeRow(rec) {
    // Live text sits in size-contained boxes: a new value repaints its box and never
    // re-lays out the table (that layout dominated the frame at 1,000 packets/s).
    const box = () => h('span', { class: 'cbox' });
    const cells = { value: box(), limit: box(), time: box() };
    const tr = h('tr', {
      dataset: { param: rec.name }, title: `${rec.description || ''}${rec.description ? ' · ' : ''}click to plot`,
      onclick: () => emit('plot:add', [rec.name]),
    },
    h('td', { class: 'name mono', text: rec.name }),
    h('td', { class: 'value num mono' }, cells.value),
    h('td', { class: 'unit', text: rec.unit || '' }),
    h('td', { class: 'limit' }, cells.limit),
    h('td', { class: 'time mono' }, cells.time));
    this.rows.set(rec.name, { tr, ...cells, last: {} });
    return tr;
  },

  /** Write changed rows to the DOM; `all` includes rows out of view (else they go to the backlog). */
  flush(all = false) {
    const names = [...this.dirty];
    this.dirty.clear();
    let cardDirty = false;
    const drawnPackets = window.__bench ? new Set() : null;
    // Write only what changed: re-setting an unchanged attribute still invalidates style.
    const set = (row, key, value, write) => { if (row.last[key] !== value) { row.last[key] = value; write(value); } };
    for (const name of names) {
      const rec = model.params.get(name);
      const row = this.rows.get(name);
      if (!rec || !row) continue;
      if (this.cardNames.has(name)) cardDirty = true;
      if (!all && this.observer && !this.visible.has(name)) { this.backlog.add(name); continue; }
      if (drawnPackets && rec.packet != null && (!this.observer || this.visible.has(name)) && this.isShown()) drawnPackets.add(rec.packet);
      const text = fmtValue(rec.value, rec.type);
      set(row, 'value', text, (v) => { row.value.textContent = v; });
      // Tooltip: the whole value (long vectors are cut by the column) and the raw count if calibrated.
      const raw = rec.raw !== undefined && rec.raw !== rec.value ? ` (raw ${fmtValue(rec.raw)})` : '';
      set(row, 'tip', text.length > 14 || raw ? `${text}${raw}` : '', (v) => { row.value.title = v; });
      set(row, 'limit', rec.limit || '', (v) => {
        row.limit.textContent = v === 'ok' ? 'OK' : v === 'warning' ? 'WARN' : v === 'critical' ? 'CRIT' : '';
        row.tr.dataset.limit = v;
      });
      set(row, 'stale', !!rec.stale, (v) => row.tr.classList.toggle('stale', v));
      // The onboard time of a 10 Hz row changes every packet: written at most 4 times a second
      // (or when it goes stale), which halves the text the table repaints.
      const nowP = performance.now();
      if (all || rec.stale || !(nowP - (row.timeAt || 0) < 250)) {
        row.timeAt = nowP;
        set(row, 'time', fmtUtc(rec.obt_ns, false), (v) => { row.time.textContent = v; });
      } else if (!row.timeTimer) {
        row.timeTimer = setTimeout(() => { row.timeTimer = null; this.dirty.add(name); this.scheduleFlush(); }, 260);
      }
    }
    if (cardDirty) for (const f of this.cardRefresh) f();
    if (drawnPackets && drawnPackets.size) benchDrawn(drawnPackets);
  },

  isShown() { return !$('#view-telemetry').hidden; },

  applyFilter() {
    const terms = $('#param-filter').value.toLowerCase().split(/\s+/).filter(Boolean);
    for (const [name, row] of this.rows) {
      const rec = model.params.get(name) || {};
      const hay = `${name} ${rec.description || ''} ${rec.packet ?? ''} ${rec.unit || ''}`.toLowerCase();
      row.tr.hidden = !terms.every((t) => hay.includes(t));
    }
    // Hide packet header rows whose parameters are all filtered out.
    for (const g of document.querySelectorAll('#param-table tr.group')) {
      let n = g.nextElementSibling; let any = false;
      while (n && !n.classList.contains('group')) { if (!n.hidden) { any = true; break; } n = n.nextElementSibling; }
      g.hidden = !any;
    }
  },

  /** Component values of a vector group: [{rec, value}] (array parameter or scalars). */
  components(group, n) {
    if (group.array) {
      const rec = model.params.get(group.names[0]);
      const arr = Array.isArray(rec?.value) ? rec.value : [];
      return Array.from({ length: n }, (_, i) => ({ rec, value: arr[i] }));
    }
    return group.names.map((name) => { const rec = model.params.get(name); return { rec, value: rec?.value }; });
  },

  buildCard() {
    const card = $('#attitude');
    this.layout = attitudeLayout();
    this.cardNames.clear();
    this.cardRefresh = [];
    const blocks = [];
    const addVector = (group, labels, kind) => {
      const n = labels.length;
      const valueCells = labels.map(() => h('span', { class: 'vval mono' }));
      const extra = h('span', { class: 'vextra mono' });
      const block = h('div', { class: `vec vec-${kind}`, dataset: { group: group.label } },
        h('div', { class: 'vlabel mono', text: group.label }),
        h('div', { class: 'vrow' }, labels.map((l, i) => h('span', { class: 'vcomp' }, h('span', { class: 'vname', text: l }), valueCells[i]))),
        extra);
      const update = () => {
        const comps = this.components(group, n);
        comps.forEach((c, i) => {
          const cell = valueCells[i];
          cell.textContent = isNum(c.value) ? (kind === 'quat' ? c.value.toFixed(5) : fmtNumber(c.value, 'float')) : fmtValue(c.value);
          cell.dataset.limit = c.rec?.limit || '';
          cell.classList.toggle('stale', !!c.rec?.stale);
        });
        const vals = comps.map((c) => c.value);
        if (vals.every(isNum)) {
          const norm = Math.hypot(...vals);
          const unit = comps[0].rec?.unit || '';
          if (kind === 'quat') {
            // Rotation angle of the attitude, and |q| as a quick health check of the estimator.
            const ang = (2 * Math.acos(Math.min(1, Math.abs(vals[0]) / (norm || 1))) * 180) / Math.PI;
            extra.textContent = `|q| ${norm.toFixed(6)}   angle ${ang.toFixed(2)}°`;
          } else if (/^rad\/s$/i.test(unit)) {
            extra.textContent = `|ω| ${fmtNumber(norm, 'float')} rad/s = ${fmtNumber((norm * 180) / Math.PI, 'float')} °/s`;
          } else {
            extra.textContent = `|ω| ${fmtNumber(norm, 'float')} ${unit}`;
          }
        } else extra.textContent = '';
        block.classList.toggle('stale', comps.some((c) => c.rec?.stale));
      };
      for (const name of group.names) this.cardNames.add(name);
      this.cardRefresh.push(update);
      blocks.push(block);
    };
    for (const g of this.layout.quats) addVector(g, ['w', 'x', 'y', 'z'], 'quat');
    for (const g of this.layout.rates) addVector(g, ['x', 'y', 'z'], 'rate');
    if (!blocks.length) {
      blocks.push(h('div', { class: 'dim', text: model.params.size ? 'No attitude quaternion or body-rate parameters recognised in telemetry.' : 'Waiting for telemetry…' }));
    }
    card.replaceChildren(...blocks);
  },
};

// ============================================================================================
// views: events
// ============================================================================================

const EVENT_DOM_KEEP = 500;

const SEV_RANK = { info: 0, low: 1, medium: 2, high: 3 };

const eventsView = {
  filter: { terms: [], minSev: 0, source: '' },
  pending: [],          // events added since the last frame, newest last

  init() {
    on('events:reset', (list) => {
      this.pending = [];
      $('#event-log').replaceChildren(...list.slice(0, EVENT_DOM_KEEP).map((e) => this.item(e)));
      this.summary();
    });
    // Events arrive in bursts (a mode change brings several): insert them once per frame.
    on('events:added', (e) => { this.pending.push(e); this.schedule(); });
    const refilter = () => { this.readFilter(); this.applyFilter(); };
    $('#event-filter').addEventListener('input', refilter);
    $('#event-severity').addEventListener('change', refilter);
    $('#event-source').addEventListener('change', refilter);
    this.readFilter();
  },

  schedule() { frameOnce('events', () => this.flush()); },

  flush() {
    if (!this.pending.length) return;
    const ul = $('#event-log');
    const frag = document.createDocumentFragment();
    for (const e of this.pending.slice(-EVENT_DOM_KEEP).reverse()) frag.append(this.item(e));
    this.pending = [];
    ul.prepend(frag);
    while (ul.children.length > EVENT_DOM_KEEP) ul.lastElementChild.remove();
    this.summary();
  },

  readFilter() {
    this.filter = {
      terms: $('#event-filter').value.toLowerCase().split(/\s+/).filter(Boolean),
      minSev: SEV_RANK[$('#event-severity').value] ?? 0,
      source: $('#event-source').value,
    };
  },

  matches(li) {
    const f = this.filter;
    if ((SEV_RANK[li.dataset.severity] ?? 0) < f.minSev) return false;
    if (f.source && li.dataset.source !== f.source) return false;
    if (f.terms.length) {
      const hay = li.textContent.toLowerCase();
      if (!f.terms.every((t) => hay.includes(t))) return false;
    }
    return true;
  },

  applyFilter() {
    for (const li of $('#event-log').children) li.hidden = !this.matches(li);
    this.summary();
  },

  item(e) {
    const sev = ['info', 'low', 'medium', 'high'].includes(e.severity) ? e.severity : 'info';
    const onboard = e.source !== 'ground' && e.obt_ns != null;
    const when = onboard ? e.obt_ns : e.ground_ns ?? e.obt_ns;
    const args = fmtArgs(e.args);
    const li = h('li', {
      class: `sev-${sev}`,
      dataset: { event: e.name ?? '', severity: sev, id: e.id, source: e.source === 'ground' ? 'ground' : 'onboard' },
      title: `onboard ${fmtUtc(e.obt_ns)} · ground ${fmtUtc(e.ground_ns)} UTC`,
    },
    h('span', { class: 'ev-time mono', text: fmtUtc(when, false) }),
    h('span', { class: 'ev-sev', text: sev.toUpperCase() }),
    h('span', { class: 'ev-src', text: e.source === 'ground' ? 'GND' : 'OBC' }),
    h('span', { class: 'ev-name mono', text: e.name ?? '?' }),
    h('span', { class: 'ev-msg', text: e.message ?? '' }),
    args ? h('span', { class: 'ev-args mono', text: args }) : null);
    if (!this.matches(li)) li.hidden = true;
    return li;
  },

  summary() {
    const ul = $('#event-log');
    const n = ul.children.length;
    let shown = 0;
    for (const li of ul.children) if (!li.hidden) shown += 1;
    $('#event-summary').textContent = shown === n ? `${n}, newest first` : `${shown} of ${n} match`;
  },
};

// ============================================================================================
// views: alarms
// ============================================================================================

const canAck = () => ['operator', 'flight_director'].includes(session.role);

/** Shelved now (the server's record, checked against the console clock so expiry shows at once). */
function isShelved(a, nowMs = model.groundNowMs()) {
  if (!a || !a.shelved) return false;
  const until = nsToMs(a.shelved_until_ns);
  return !Number.isFinite(until) || until > nowMs;
}

const SHELVE_MINUTES = [5, 15, 60, 240];

const alarmsView = {
  pending: new Set(),

  init() {
    on('alarms:changed', () => this.schedule());
    // A shelf running out must bring its alarm back without waiting for a message.
    setInterval(() => { if ([...model.alarms.values()].some((a) => a.shelved)) this.schedule(); }, 1000);
  },

  schedule() { frameOnce('alarms', () => this.render()); },

  /** The shelve fields of every alarm (the stream's alarm messages do not carry them). */
  async loadShelves() {
    try {
      const list = await api('GET', '/api/console/alarms?include_shelved=true');
      for (const a of Array.isArray(list) ? list : []) model.upsertAlarm(a);
    } catch (e) {
      if (e.status !== 401) console.warn('console alarms', e.message);
    }
  },

  render() {
    const now = model.groundNowMs();
    const sevRank = (a) => (a.severity === 'critical' ? 0 : 1);
    const stateRank = (a) => (a.state === 'active' ? 0 : 1);
    const all = [...model.alarms.values()].filter((a) => a.state !== 'cleared');
    const list = all.filter((a) => !isShelved(a, now))
      .sort((a, b) => stateRank(a) - stateRank(b) || sevRank(a) - sevRank(b) || nsToMs(b.raised_ns) - nsToMs(a.raised_ns));
    const shelved = all.filter((a) => isShelved(a, now));
    const ul = $('#alarm-list');
    ul.replaceChildren(...list.map((a) => this.item(a, false)));
    if (!list.length) ul.append(h('li', { class: 'empty dim', text: 'No active alarms.' }));
    const active = list.filter((a) => a.state === 'active').length;
    $('#alarm-summary').textContent = `${active} active, ${list.length - active} acknowledged`;
    $('#shelved-list').replaceChildren(...shelved.map((a) => this.item(a, true)));
    if (!shelved.length) $('#shelved-list').append(h('li', { class: 'empty dim', text: 'Nothing shelved.' }));
    $('#shelved-summary').textContent = `(${shelved.length})`;
  },

  item(a, shelvedItem) {
    const sev = a.severity === 'critical' ? 'critical' : 'warning';
    const rec = model.params.get(a.parameter);
    const unit = rec?.unit ? ` ${rec.unit}` : '';
    const id = String(a.id);
    const busy = this.pending.has(id) || !!model.replay;
    const why = model.replay ? 'Not in replay' : '';
    const ack = a.state === 'active'
      ? h('button', {
        type: 'button', class: 'ack', dataset: { id },
        disabled: !canAck() || busy,
        title: why || (canAck() ? 'Acknowledge this alarm' : `Your role (${session.role}) cannot acknowledge alarms`),
        onclick: () => this.ack(id),
        text: 'Acknowledge',
      })
      : h('span', { class: 'acked dim', text: `ack by ${a.acknowledged_by ?? '?'}` });
    let shelf;
    if (shelvedItem) {
      const left = nsToMs(a.shelved_until_ns) - model.groundNowMs();
      shelf = [
        h('span', { class: 'al-shelf dim', text: `shelved by ${a.shelved_by ?? '?'}, ${fmtDuration(left)} left` }),
        h('button', { type: 'button', class: 'unshelve', dataset: { id }, disabled: !canAck() || busy, onclick: () => this.unshelve(id), text: 'Unshelve' }),
      ];
    } else {
      const sel = h('select', { class: 'shelve-min', 'aria-label': 'shelve for', disabled: !canAck() || busy },
        SHELVE_MINUTES.map((m) => h('option', { value: String(m), text: m < 60 ? `${m} min` : `${m / 60} h` })));
      shelf = [sel, h('button', {
        type: 'button', class: 'shelve', dataset: { id }, disabled: !canAck() || busy,
        title: why || (canAck() ? 'Hide this alarm for a while (it comes back by itself)' : `Your role (${session.role}) cannot shelve alarms`),
        onclick: () => this.shelve(id, Number(sel.value)), text: 'Shelve',
      })];
    }
    return h('li', { class: `al-${sev} al-${a.state}${shelvedItem ? ' al-shelved' : ''}`, dataset: { alarm: id, state: a.state ?? '', severity: sev, parameter: a.parameter ?? '' } },
      h('span', { class: 'al-sev', text: sev.toUpperCase() }),
      h('span', { class: 'al-param mono', text: a.parameter ?? '?' }),
      h('span', { class: 'al-val mono', text: `${fmtValue(a.value, rec?.type)}${unit}` }),
      h('span', { class: 'al-lim dim', text: a.limit != null ? `limit ${fmtValue(a.limit)}` : '' }),
      h('span', { class: 'al-time mono dim', text: fmtUtc(a.raised_ns, false) }),
      h('span', { class: 'al-actions' }, ack, ...shelf));
  },

  async act(id, what, path, body, fallback) {
    $('#alarm-error').textContent = '';
    this.pending.add(id);
    this.render();
    try {
      const res = await api('POST', path, body);
      if (res && typeof res === 'object' && res.id != null) model.upsertAlarm(res);
      else if (fallback) model.upsertAlarm(fallback);
    } catch (e) {
      if (e.status !== 401) $('#alarm-error').textContent = `Could not ${what} alarm ${id}: ${e.message}`;
    } finally {
      this.pending.delete(id);
      this.render();
    }
  },

  ack(id) { return this.act(id, 'acknowledge', `/api/alarms/${encodeURIComponent(id)}/ack`, undefined, { id, state: 'acknowledged', acknowledged_by: session.user }); },
  shelve(id, minutes) { return this.act(id, 'shelve', `/api/alarms/${encodeURIComponent(id)}/shelve`, { minutes }); },
  unshelve(id) { return this.act(id, 'unshelve', `/api/alarms/${encodeURIComponent(id)}/unshelve`); },
};

// ============================================================================================
// views: commanding (catalogue, argument form, send, verification stages, history, release)
// ============================================================================================

const STAGE_ORDER = ['queued', 'awaiting_release', 'released', 'sent', 'accepted', 'started', 'completed'];
const RELEASE_STAGES = new Set(['awaiting_release', 'released']);
const STAGE_ICON = { ok: '✔', failed: '✖', timeout: '⏱', pending: '…' };
const HISTORY_DOM_KEEP = 100;

const canCommand = () => !['viewer', 'conductor'].includes(session.role);

function canRelease(rec) {
  return session.role === 'flight_director' && rec?.state === 'awaiting_release' && rec.user !== session.user;
}

function isTerminal(rec) {
  const st = Array.isArray(rec.stages) ? rec.stages : [];
  return ['completed', 'failed', 'timeout'].includes(rec.state)
    || st.some((s) => s && (s.status === 'failed' || s.status === 'timeout'))
    || st.some((s) => s && s.stage === 'completed' && s.status === 'ok');
}

/** Classify an argument definition into the input to show for it. */
function argKind(a) {
  if (Array.isArray(a.enum) && a.enum.length) return 'enum';
  const t = String(a.type || '').toLowerCase();
  if (/bool/.test(t)) return 'bool';
  if (INT_TYPE.test(t)) return 'int';
  if (FLOAT_TYPE.test(t)) return 'float';
  if (isNum(a.min) || isNum(a.max) || isNum(a.default)) return 'float';
  return 'text';
}

/** Range implied by a fixed-width integer type when the dictionary gives none (uint8 → 0..255). */
function intTypeRange(t) {
  const m = /^(u?)int(\d+)$/i.exec(String(t || '')) || /^([ui])(\d+)$/i.exec(String(t || ''));
  if (!m) return [null, null];
  const bits = Number(m[2]);
  if (!(bits > 0 && bits <= 53)) return [null, null];
  const unsigned = m[1].toLowerCase() === 'u';
  return unsigned ? [0, 2 ** bits - 1] : [-(2 ** (bits - 1)), 2 ** (bits - 1) - 1];
}

/** What an enum entry is sent as, and shown as (entries may be strings, numbers or {name,value}). */
function enumSendValue(item) {
  if (item && typeof item === 'object') return item.name ?? item.label ?? item.value;
  return item;
}
function enumLabel(item) {
  if (item && typeof item === 'object') {
    const n = item.name ?? item.label ?? item.value;
    return item.value !== undefined && item.value !== n ? `${n} (${item.value})` : String(n);
  }
  return String(item);
}

const commandView = {
  selected: null,       // catalogue entry
  fields: [],           // [{def, kind, input, error, min, max}], read with read(field)
  sending: false,
  serverArgError: null,   // {name, message} of the argument the server's last 422 named
  shownId: null,        // command record whose stages are shown
  currentMode: null,

  init() {
    $('#cmd-search').addEventListener('input', () => this.renderOptions());
    $('#cmd-search').addEventListener('keydown', (e) => {
      if (e.key !== 'Enter') return;
      e.preventDefault();
      const first = $('#cmd-select').options[0];
      if (first) { $('#cmd-select').value = first.value; this.select(first.value); }
    });
    $('#cmd-select').addEventListener('change', () => this.select($('#cmd-select').value));
    // Never send on Enter: a command goes out only from an explicit click on Send.
    $('#cmd-args').addEventListener('submit', (e) => e.preventDefault());
    $('#cmd-send').addEventListener('click', () => this.send());
    $('#cmd-release').addEventListener('click', () => { if (this.shownId != null) this.release(this.shownId); });
    on('command:updated', (rec) => {
      this.scheduleHistory();
      if (String(rec.id) === String(this.shownId)) this.renderStages();
    });
    on('commands:reset', () => { this.scheduleHistory(); this.renderStages(); });
    // Waiting ages in the release queue tick.
    setInterval(() => { if (!$('#view-commanding').hidden && $('#release-queue li[data-cmd-id]')) this.renderQueue(); }, 1000);
    on('replay:state', () => this.updateSend());
    on('authority:changed', () => this.updateSend());
    on('mode:changed', (mode) => { this.currentMode = mode; this.renderModes(); });
  },

  async loadCatalogue() {
    const sel = $('#cmd-select');
    sel.replaceChildren(h('option', { disabled: true, text: 'loading catalogue…' }));
    try {
      const list = await api('GET', '/api/commands');
      model.catalogue = (Array.isArray(list) ? list : []).filter((c) => c && typeof c.name === 'string');
      this.renderOptions();
      this.renderQueue();   // the queue shows the catalogue's criticality reasons
      if (this.selected) this.select(this.selected.name);
    } catch (e) {
      if (e.status === 401) return;
      sel.replaceChildren();
      $('#cmd-desc').replaceChildren(
        h('span', { class: 'error', text: `Could not load the command catalogue: ${e.message} ` }),
        h('button', { type: 'button', text: 'Retry', onclick: () => this.loadCatalogue() }));
    }
  },

  async loadHistory() {
    try {
      const list = await api('GET', '/api/commands/history?limit=100');
      for (const r of Array.isArray(list) ? list : []) model.upsertCommand(r);
      this.renderHistory();
    } catch (e) {
      if (e.status !== 401) console.warn('command history', e.message);
    }
  },

  renderOptions() {
    const terms = $('#cmd-search').value.toLowerCase().split(/\s+/).filter(Boolean);
    const sel = $('#cmd-select');
    const keep = this.selected?.name ?? sel.value;
    const matches = model.catalogue.filter((c) => {
      const hay = `${c.name} ${c.description || ''} ${c.criticality || ''}`.toLowerCase();
      return terms.every((t) => hay.includes(t));
    });
    sel.replaceChildren(...matches.map((c) => h('option', {
      value: c.name,
      class: c.criticality === 'critical' ? 'crit' : '',
      title: c.description || '',
      text: c.criticality === 'critical' ? `${c.name}  ⚠ critical` : c.name,
    })));
    if (matches.some((c) => c.name === keep)) sel.value = keep;
    else sel.selectedIndex = -1;
  },

  select(name) {
    const cmd = model.catalogue.find((c) => c.name === name) || null;
    this.selected = cmd;
    this.serverArgError = null;
    $('#cmd-error').textContent = '';
    $('#cmd-info').textContent = '';
    const desc = $('#cmd-desc');
    const crit = $('#cmd-crit');
    if (!cmd) {
      desc.textContent = 'Select a command from the catalogue.';
      desc.className = 'dim';
      crit.replaceChildren();
      $('#cmd-args').replaceChildren();
      this.fields = [];
      this.renderModes();
      this.updateSend();
      return;
    }
    desc.className = '';
    const svc = cmd.service != null ? ` · TC(${cmd.service},${cmd.subtype ?? '?'})` : '';
    desc.replaceChildren(
      h('div', { class: 'cmd-name mono', text: `${cmd.name}${svc}${cmd.apid != null ? ` · APID ${cmd.apid}` : ''}` }),
      h('div', { text: cmd.description || '(no description)' }));
    if (cmd.criticality === 'critical') {
      crit.replaceChildren(h('div', { class: 'crit-box', dataset: { criticality: 'critical' } },
        h('strong', { text: 'CRITICAL' }),
        ` — ${cmd.criticality_reason || 'no reason given in the dictionary'}. It waits for a flight director's release before it is sent.`));
    } else {
      crit.replaceChildren(h('div', { class: 'normal-box dim', dataset: { criticality: cmd.criticality || 'normal' }, text: 'Criticality: normal' }));
    }
    this.buildArgs(cmd);
    this.renderModes();
    this.validate();
  },

  renderModes() {
    const el = $('#cmd-modes');
    const cmd = this.selected;
    const allowed = Array.isArray(cmd?.allowed_modes) ? cmd.allowed_modes.map(String) : [];
    if (!cmd || !allowed.length) { el.replaceChildren(); return; }
    const mode = this.currentMode == null ? null : String(this.currentMode);
    const bad = mode != null && !allowed.includes(mode);
    // Advice only: the server checks the mode against its own, fresher telemetry.
    el.replaceChildren(h('div', { class: bad ? 'mode-warn' : 'dim' },
      `Allowed in: ${allowed.join(', ')}`,
      bad ? ` — current mode is ${mode}; the server will probably reject it.` : ''));
  },

  buildArgs(cmd) {
    const form = $('#cmd-args');
    this.fields = [];
    const rows = [];
    for (const def of Array.isArray(cmd.args) ? cmd.args : []) {
      if (!def || typeof def.name !== 'string') continue;
      const kind = argKind(def);
      const [tmin, tmax] = kind === 'int' ? intTypeRange(def.type) : [null, null];
      const min = isNum(def.min) ? def.min : tmin;
      const max = isNum(def.max) ? def.max : tmax;
      const id = `arg-input-${def.name}`;
      let input;
      if (kind === 'enum') {
        input = h('select', { id, name: `arg-${def.name}` },
          def.enum.map((item, i) => h('option', { value: String(i), text: enumLabel(item) })));
        const di = def.enum.findIndex((item) => item === def.default || enumSendValue(item) === def.default
          || (item && typeof item === 'object' && item.value === def.default));
        input.selectedIndex = di >= 0 ? di : 0;
      } else if (kind === 'bool') {
        input = h('input', { id, name: `arg-${def.name}`, type: 'checkbox', checked: def.default === true });
      } else if (kind === 'int' || kind === 'float') {
        input = h('input', {
          id, name: `arg-${def.name}`, type: 'number', class: 'mono',
          step: kind === 'int' ? '1' : 'any', min: min ?? undefined, max: max ?? undefined,
          value: isNum(def.default) ? String(def.default) : '', inputmode: kind === 'int' ? 'numeric' : 'decimal',
        });
      } else {
        input = h('input', { id, name: `arg-${def.name}`, type: 'text', value: def.default != null ? String(def.default) : '' });
      }
      const error = h('div', { class: 'arg-error', dataset: { arg: def.name } });
      const range = (min != null || max != null) ? `[${min ?? '−∞'} … ${max ?? '+∞'}]` : '';
      const field = { def, kind, input, error, min, max };
      this.fields.push(field);
      input.addEventListener('input', () => this.onArgInput(field));
      input.addEventListener('change', () => this.onArgInput(field));
      rows.push(h('div', { class: 'arg', dataset: { arg: def.name } },
        h('label', { for: id, class: 'mono', text: def.name }),
        h('div', { class: 'arg-input' }, input, h('span', { class: 'arg-unit', text: def.unit || '' }), h('span', { class: 'arg-range dim mono', text: range })),
        def.description ? h('div', { class: 'arg-desc dim', text: def.description }) : null,
        error));
    }
    if (!rows.length) rows.push(h('div', { class: 'dim', text: 'No arguments.' }));
    form.replaceChildren(...rows);
  },

  onArgInput(field) {
    if (this.serverArgError?.name === field.def.name) {
      this.serverArgError = null;
      $('#cmd-error').textContent = '';
    }
    this.validate();
  },

  /** Read one field: {ok, value, message}. */
  read(f) {
    const { def, kind, input } = f;
    if (kind === 'bool') return { ok: true, value: input.checked };
    if (kind === 'enum') return { ok: true, value: enumSendValue(def.enum[Number(input.value)]) };
    if (kind === 'text') return { ok: true, value: input.value };
    const unit = def.unit ? ` ${def.unit}` : '';
    if (input.value.trim() === '') {
      return { ok: false, message: input.validity?.badInput ? `${def.name} is not a number` : `${def.name} needs a value` };
    }
    const x = Number(input.value);
    if (!Number.isFinite(x)) return { ok: false, message: `${def.name} is not a number` };
    if (kind === 'int' && !Number.isInteger(x)) return { ok: false, message: `${def.name} must be a whole number` };
    if (f.min != null && x < f.min) return { ok: false, message: `${def.name} must be ≥ ${f.min}${unit} (is ${x})` };
    if (f.max != null && x > f.max) return { ok: false, message: `${def.name} must be ≤ ${f.max}${unit} (is ${x})` };
    return { ok: true, value: x };
  },

  validate() {
    let ok = true;
    for (const f of this.fields) {
      const r = this.read(f);
      const serverMsg = this.serverArgError?.name === f.def.name ? this.serverArgError.message : '';
      f.error.textContent = r.ok ? serverMsg : r.message;
      const bad = !r.ok || !!serverMsg;
      f.input.classList.toggle('invalid', bad);
      f.input.setAttribute('aria-invalid', bad ? 'true' : 'false');
      if (!r.ok) ok = false;
    }
    this.argsValid = ok;
    this.updateSend();
    return ok;
  },

  updateSend() {
    const btn = $('#cmd-send');
    let reason = '';
    const hd = model.authority?.holder;
    if (model.replay) reason = 'Replaying a recording: go back to live to command';
    else if (!this.selected) reason = 'Select a command first';
    else if (!canCommand()) reason = `Your role (${session.role}) cannot send commands`;
    else if (!this.argsValid) reason = 'Fix the highlighted arguments first';
    else if (this.sending) reason = 'Sending…';
    btn.disabled = !!reason;
    btn.title = reason;
    btn.textContent = this.sending ? 'Sending…' : this.selected?.criticality === 'critical' ? 'Send (critical)' : 'Send';
    btn.classList.toggle('crit', this.selected?.criticality === 'critical');
    if (this.selected && !canCommand()) $('#cmd-info').textContent = reason;
    else if (!reason && hd && hd.user !== session.user && session.role !== 'flight_director'
      && !(hd.consent || []).includes(session.user)) {
      $('#cmd-info').textContent = `Command authority: ${hd.kind === 'procedure' ? `procedure ${hd.name} of ${hd.user}` : hd.user}; the server will refuse unless they consent.`;
    }
  },

  async send() {
    const cmd = this.selected;
    if (!cmd || this.sending || !this.validate()) return;
    const args = {};
    for (const f of this.fields) args[f.def.name] = this.read(f).value;
    const errEl = $('#cmd-error');
    errEl.textContent = '';
    delete errEl.dataset.argument;
    delete errEl.dataset.rule;
    this.serverArgError = null;
    this.sending = true;
    this.updateSend();
    try {
      const rec = await api('POST', '/api/commands', { name: cmd.name, args });
      const stored = model.upsertCommand(rec) || rec;
      $('#cmd-info').textContent = stored?.id != null ? `Command ${stored.id} accepted by the ground server.` : 'Sent.';
      if (stored?.id != null) this.show(stored.id);
    } catch (e) {
      if (e.status === 401) return;
      const d = e.detail && typeof e.detail === 'object' && !Array.isArray(e.detail) ? e.detail : null;
      if (e.status === 422 && d) {
        const arg = d.argument ?? null;
        errEl.textContent = `Rejected: ${d.message ?? e.message}${arg ? ` (argument ${arg})` : ''}${d.rule ? ` [${d.rule}]` : ''}`;
        if (arg) errEl.dataset.argument = arg;
        if (d.rule) errEl.dataset.rule = d.rule;
        this.serverArgError = arg ? { name: arg, message: d.message ?? e.message } : null;
        const f = this.fields.find((x) => x.def.name === arg);
        if (f) f.input.focus();
      } else if (e.status === 403) {
        errEl.textContent = `Not allowed: ${e.message}`;
      } else {
        errEl.textContent = e.status ? `Rejected (${e.status}): ${e.message}` : e.message;
      }
    } finally {
      this.sending = false;
      this.validate();
    }
  },

  /** Show one command's stages; refetch it so the view holds every stage the server has. */
  show(id) {
    this.shownId = String(id);
    this.renderStages();
    this.renderHistory();
    api('GET', `/api/commands/${encodeURIComponent(id)}`).then((r) => model.upsertCommand(r)).catch(() => {});
  },

  renderStages() {
    const ol = $('#cmd-stages');
    const rec = this.shownId != null ? model.commands.get(this.shownId) : null;
    const title = $('#cmd-stages-title');
    const rel = $('#cmd-release');
    if (!rec) {
      title.textContent = '';
      rel.hidden = true;
      $('#cmd-timeline').replaceChildren();
      ol.replaceChildren(h('li', { class: 'empty dim', text: 'Send a command, or pick one from the history.' }));
      return;
    }
    title.textContent = `${rec.name ?? '?'} #${rec.id} · ${rec.user ?? '?'} · ${rec.state ?? ''}`;
    this.renderTimeline(rec);
    title.dataset.state = rec.state ?? '';
    rel.hidden = !canRelease(rec) || !!model.replay;
    const stages = (Array.isArray(rec.stages) ? rec.stages : []).filter((s) => s && typeof s === 'object');
    const t0 = nsToMs(stages[0]?.ground_ns);
    const items = stages.map((s) => {
      const status = s.status || 'pending';
      const t = nsToMs(s.ground_ns);
      const dt = Number.isFinite(t) && Number.isFinite(t0) ? `+${Math.round(t - t0)} ms` : '';
      return h('li', { class: `st-${status}`, dataset: { stage: s.stage ?? '?', status } },
        h('span', { class: 'st-icon', text: STAGE_ICON[status] ?? '•' }),
        h('span', { class: 'st-name', text: s.stage ?? '?' }),
        h('span', { class: 'st-status', text: status }),
        h('span', { class: 'st-time mono', text: fmtUtc(s.ground_ns, false), title: s.obt_ns != null ? `onboard ${fmtUtc(s.obt_ns)} UTC` : '' }),
        h('span', { class: 'st-dt mono dim', text: dt }),
        s.code != null ? h('span', { class: 'st-code mono', text: `code ${s.code}` }) : null,
        s.message ? h('span', { class: 'st-msg', text: s.message }) : null);
    });
    // Expected stages still to come, as hints (no data-stage: they are not reports).
    if (!isTerminal(rec)) {
      const have = new Set(stages.map((s) => s.stage));
      const critical = rec.criticality === 'critical' || have.has('awaiting_release');
      const lastIdx = Math.max(-1, ...stages.map((s) => STAGE_ORDER.indexOf(s.stage)));
      for (const st of STAGE_ORDER.slice(lastIdx + 1)) {
        if (RELEASE_STAGES.has(st) && !critical) continue;
        items.push(h('li', { class: 'st-expected', dataset: { expected: st } },
          h('span', { class: 'st-icon', text: '○' }), h('span', { class: 'st-name', text: st }), h('span', { class: 'st-status dim', text: 'expected' })));
      }
    }
    ol.replaceChildren(...items);
  },

  /** The stages on a time axis (ground time from queued), so a slow stage stands out. */
  renderTimeline(rec) {
    const el = $('#cmd-timeline');
    const stages = (Array.isArray(rec.stages) ? rec.stages : []).filter((s) => s && Number.isFinite(nsToMs(s.ground_ns)));
    if (!stages.length) { el.replaceChildren(); return; }
    const t0 = nsToMs(stages[0].ground_ns);
    const tEnd = Math.max(...stages.map((s) => nsToMs(s.ground_ns)));
    const span = Math.max(tEnd - t0, 1);
    const marks = stages.map((s) => {
      const x = ((nsToMs(s.ground_ns) - t0) / span) * 100;
      return h('span', {
        class: `tl-mark st-${s.status || 'pending'}`, style: `left:${x.toFixed(2)}%`,
        title: `${s.stage} ${s.status} +${Math.round(nsToMs(s.ground_ns) - t0)} ms`,
        dataset: { stage: s.stage },
      }, h('span', { class: 'tl-label', text: s.stage }));
    });
    el.replaceChildren(h('div', { class: 'tl-axis' }, ...marks), h('div', { class: 'tl-scale dim mono', text: `0 … ${Math.round(span)} ms` }));
  },

  /** Held critical commands, oldest first, with the dictionary's reason and a Release button. */
  renderQueue() {
    const held = [...model.commands.values()].filter((r) => r.state === 'awaiting_release').sort(byCommandTime).reverse();
    const ul = $('#release-queue');
    const badge = $('#release-badge');
    badge.hidden = !held.length;
    badge.textContent = String(held.length);
    $('#release-summary').textContent = held.length ? `${held.length} awaiting a flight director` : '';
    const key = JSON.stringify([held.map((r) => r.id), model.catalogue.length, !!model.replay, session.user]);
    if (key === this.queueKey) {
      // Same queue: only the waiting times move (the buttons stay put under the mouse).
      for (const el of ul.querySelectorAll('[data-queued]')) el.textContent = `waiting ${fmtDuration(model.groundNowMs() - Number(el.dataset.queued))}`;
      return;
    }
    this.queueKey = key;
    if (!held.length) { ul.replaceChildren(h('li', { class: 'empty dim', text: 'No critical command is waiting.' })); return; }
    ul.replaceChildren(...held.map((r) => {
      const id = String(r.id);
      const cat = model.catalogue.find((c) => c.name === r.name);
      const queued = r.stages?.[0]?.ground_ns;
      let note = '';
      if (session.role !== 'flight_director') note = 'a flight director releases it';
      else if (r.user === session.user) note = 'you sent it: another flight director releases it';
      return h('li', { dataset: { cmdId: id, name: r.name ?? '' } },
        h('div', { class: 'q-head' },
          h('span', { class: 'hist-name mono', text: `${r.name} #${id}` }),
          h('span', { class: 'dim', text: `by ${r.user ?? '?'}` }),
          h('span', { class: 'dim mono', dataset: { queued: nsToMs(queued) }, text: `waiting ${fmtDuration(model.groundNowMs() - nsToMs(queued))}` }),
          canRelease(r) && !model.replay ? h('button', { type: 'button', class: 'release', dataset: { id }, text: 'Release', onclick: () => this.release(id) })
            : h('span', { class: 'dim', text: note })),
        h('div', { class: 'mono dim q-args', text: fmtArgs(r.args) }),
        h('div', { class: 'crit-box small', text: cat?.criticality_reason || 'critical command' }));
    }));
  },

  historyPending: false,
  scheduleHistory() {
    if (this.historyPending) return;
    this.historyPending = true;
    setTimeout(() => { this.historyPending = false; this.renderHistory(); this.renderQueue(); }, 50);
  },

  renderHistory() {
    const list = [...model.commands.values()].sort(byCommandTime).slice(0, HISTORY_DOM_KEEP);
    const ul = $('#cmd-history');
    ul.replaceChildren(...list.map((r) => {
      const id = String(r.id);
      const state = r.state ?? '';
      const cls = ['failed', 'timeout'].includes(state) ? 'bad' : state === 'completed' ? 'good' : 'busy';
      return h('li', {
        class: `hist-${cls}${id === this.shownId ? ' selected' : ''}`,
        dataset: { cmdId: id, state },
        tabindex: 0,
        title: 'Show the verification stages of this command',
        onclick: () => this.show(id),
        onkeydown: (e) => { if (e.key === 'Enter') this.show(id); },
      },
      h('span', { class: 'hist-time mono dim', text: fmtUtc(r.stages?.[0]?.ground_ns, false) }),
      h('span', { class: 'hist-name mono', text: r.name ?? '?' }),
      h('span', { class: 'hist-args mono dim', text: fmtArgs(r.args) }),
      h('span', { class: 'hist-user dim', text: r.user ?? '' }),
      h('span', { class: `hist-state state-${cls}`, text: state }),
      canRelease(r) && !model.replay ? h('button', {
        type: 'button', class: 'release', dataset: { id }, text: 'Release',
        onclick: (e) => { e.stopPropagation(); this.release(id); },
      }) : null);
    }));
    if (!list.length) ul.append(h('li', { class: 'empty dim', text: 'No commands yet.' }));
  },

  async release(id) {
    const errEl = $('#view-commanding #release-error');
    errEl.textContent = '';
    $('#cmd-error').textContent = '';
    try {
      const rec = await api('POST', `/api/commands/${encodeURIComponent(id)}/release`);
      model.upsertCommand(rec);
      this.show(id);
    } catch (e) {
      if (e.status !== 401) errEl.textContent = `Could not release command ${id}: ${e.message}`;
    }
  },

  reset() {
    this.shownId = null;
    this.renderStages();
    this.renderHistory();
    this.renderQueue();
    this.updateSend();
  },
};

// ============================================================================================
// views: session (login, logout, whoami) and console lifecycle
// ============================================================================================

let expiryTimer = null;
let healthTimer = null;

const sessionView = {
  init() {
    $('#login-form').addEventListener('submit', (e) => { e.preventDefault(); this.login(); });
    $('#logout').addEventListener('click', () => this.logout('You are logged out.'));
    on('session:expired', (msg) => {
      if (!session.current) return;
      this.logout(`The server ended your session: ${msg || 'token not accepted (401)'} Please log in again.`);
    });
  },

  async login() {
    const btn = $('#login-submit');
    const err = $('#login-error');
    err.textContent = '';
    btn.disabled = true;
    try {
      const res = await api('POST', '/api/login', { username: $('#login-user').value, password: $('#login-pass').value });
      if (!res || typeof res.token !== 'string') throw new ApiError(500, null, 'The server answered the login without a token.');
      session.save({ token: res.token, user: res.user ?? $('#login-user').value, role: res.role ?? null, expires_at: res.expires_at ?? null });
      $('#login-pass').value = '';
      startConsole();
    } catch (e) {
      err.textContent = e.status === 401 || e.status === 403 ? `Login refused: ${e.message}` : e.message;
    } finally {
      btn.disabled = false;
    }
  },

  logout(message) {
    stopConsole();
    session.clear();
    this.showLogin(message);
  },

  showLogin(message = '') {
    $('#console').hidden = true;
    $('#login-view').hidden = false;
    $('#logout').hidden = true;
    this.renderWhoami();
    $('#login-error').textContent = message;
    $('#login-user').focus();
    // Link status is public (GET /api/health): keep it honest on the login screen too.
    const poll = () => api('GET', '/api/health').then((hl) => { if (hl?.link) model.setLink(hl.link); }).catch(() => {});
    poll();
    clearInterval(healthTimer);
    healthTimer = setInterval(poll, 5000);
  },

  renderWhoami() {
    const el = $('#whoami');
    el.textContent = session.current ? `${session.user ?? '?'} · ${session.role ?? '?'}` : 'not logged in';
    el.dataset.role = session.role ?? '';
  },
};

let linkPoll = null;

/** Forget the previous session's data so nothing stale is shown as if it were live. */
function clearState() {
  model.reset();
  model.setParams([]);
  model.setEvents([]);
  model.setAlarms([]);
  model.setLink({});
  model.setAuthority({ holder: null });
  commandView.reset();
}

// ============================================================================================
// views: tabs (the choice is kept in the URL hash, so a link opens the same view)
// ============================================================================================

const TABS = ['overview', 'telemetry', 'plots', 'images', 'commanding', 'procedures', 'conductor', 'replay', 'view3d'];

const tabsView = {
  current: null,

  init() {
    for (const b of document.querySelectorAll('#tabs [data-tab]')) b.addEventListener('click', () => this.show(b.dataset.tab));
    window.addEventListener('hashchange', () => this.fromHash());
    on('tab:request', (t) => this.show(t));
  },

  fromHash() {
    const t = location.hash.replace(/^#/, '');
    this.show(TABS.includes(t) ? t : this.current || 'overview', false);
  },

  show(tab, setHash = true) {
    if (!TABS.includes(tab)) return;
    this.current = tab;
    for (const v of document.querySelectorAll('#views > .view')) v.hidden = v.dataset.view !== tab;
    for (const b of document.querySelectorAll('#tabs [data-tab]')) {
      const on = b.dataset.tab === tab;
      b.setAttribute('aria-selected', on ? 'true' : 'false');
      b.classList.toggle('active', on);
    }
    if (setHash && location.hash !== `#${tab}`) history.replaceState(null, '', `#${tab}`);
    emit('tab:shown', tab);
  },
};

// ============================================================================================
// views: 3D (viser, served by the ground server's view on its own port); loaded on first show
// so a console that never opens it pays nothing for WebGL
// ============================================================================================

const view3d = {
  init() {
    on('tab:shown', (t) => { if (t === 'view3d') this.load(); });
    on('replay:state', () => this.note());
  },
  load() {
    const url = model.config?.viewUrl;
    const frame = $('#viser-frame');
    if (!url) { $('#viser-note').textContent = 'This server has no 3D view (start it with a viser port).'; return; }
    if (!frame.getAttribute('src')) frame.setAttribute('src', url);
    this.note();
  },
  note() {
    $('#viser-note').textContent = model.replay ? 'replay: the view shows the archived truth at the replay time (live attitude updates may overwrite it between seeks)' : 'live';
  },
};

// ============================================================================================
// lifecycle
// ============================================================================================

async function loadMeta() {
  try {
    model.meta = await api('GET', '/api/console/meta');
    emit('meta:loaded', model.meta);
  } catch (e) {
    if (e.status !== 401) console.warn('console meta', e.message);
  }
}

function startConsole() {
  clearInterval(healthTimer);
  $('#login-view').hidden = true;
  $('#console').hidden = false;
  $('#logout').hidden = false;
  sessionView.renderWhoami();
  clearState();
  const exp = Number(session.current?.expires_at);
  clearTimeout(expiryTimer);
  if (Number.isFinite(exp) && exp > 0) {
    const left = exp * 1000 - Date.now();
    expiryTimer = setTimeout(() => sessionView.logout('Your session has expired. Please log in again.'), Math.min(Math.max(left, 0), 2 ** 31 - 1));
  }
  stream.start();
  commandView.loadCatalogue();
  commandView.loadHistory();
  loadMeta();
  alarmsView.loadShelves();
  api('GET', '/api/authority').then((a) => model.setAuthority(a)).catch(() => {});
  emit('console:started', session.current);
  tabsView.fromHash();
  // Link counters may only be pushed on change; a slow poll keeps packet and gap counts current.
  clearInterval(linkPoll);
  linkPoll = setInterval(() => { if (!model.replay) api('GET', '/api/link').then((l) => { if (!model.replay) model.setLink(l); }).catch(() => {}); }, 5000);
}

function stopConsole() {
  if (model.replay) replayView.close(false);
  stream.stop();
  clearInterval(linkPoll);
  clearTimeout(expiryTimer);
  clearState();
  emit('console:stopped');
}

// A fresh snapshot (a reconnect) drops shelve fields: fetch them again.
on('msg:snapshot', (m) => { if (!m.replay) alarmsView.loadShelves(); });

async function loadConfig() {
  try {
    const cfg = await api('GET', '/api/config');
    model.config = cfg && typeof cfg === 'object' ? cfg : {};
  } catch (e) {
    console.warn('config', e.message);
    return;
  }
  const cfg = model.config;
  if (cfg.vehicle) { $('#vehicle').textContent = cfg.vehicle; document.title = `groundops · ${cfg.vehicle}`; }
  let url = typeof cfg.viser_url === 'string' && cfg.viser_url ? cfg.viser_url : null;
  if (!url && isNum(cfg.viser_port)) url = `${location.protocol}//${location.hostname}:${cfg.viser_port}/`;
  model.config.viewUrl = url;
  const a = $('#viser-link');
  if (url) { a.href = url; a.hidden = false; $('#viser-open').href = url; } else { a.hidden = true; $('#viser-open').hidden = true; }
  emit('config:loaded', cfg);
  emit('params:structure');   // config may name the mode and attitude parameters
}

async function boot() {
  headerView.init();
  telemetryView.init();
  eventsView.init();
  alarmsView.init();
  commandView.init();
  sessionView.init();
  tabsView.init();
  overviewView.init();
  plotsView.init();
  proceduresView.init();
  conductorView.init();
  replayView.init();
  imagesView.init();
  view3d.init();
  alarmsView.render();
  headerView.renderLink();
  headerView.renderAuthority();
  const cfgDone = loadConfig();
  const saved = session.load();
  if (!saved) { sessionView.showLogin(); return; }
  const exp = Number(saved.expires_at);
  if (Number.isFinite(exp) && exp > 0 && exp * 1000 <= Date.now()) {
    session.clear();
    sessionView.showLogin('Your session has expired. Please log in again.');
    return;
  }
  try {
    const me = await api('GET', '/api/me');
    session.save({ ...saved, user: me?.user ?? saved.user, role: me?.role ?? saved.role });
  } catch (e) {
    if (e.status === 401) return;   // session:expired already showed the login
    // Server unreachable: start anyway, the stream keeps retrying with backoff.
  }
  await cfgDone;
  startConsole();
}

// Hooks for tests, benchmarks and debugging in the browser console.
window.groundops = { api, bus, on, model, session, stream, handleMessage, decimate, tabs: tabsView };

boot();
