/**
 * Plots: canvas charts of several parameters against onboard time, live from the stream and
 * historical from the archive (GET /api/console/history), with limit lines of the current mode.
 *
 * Decimation never hides a limit violation: each pixel column is drawn as the min…max envelope
 * of every sample that falls into it (`decimate`), and a column holding any sample whose limit
 * state was warning or critical (as the server judged it, with the limit set of the mode in force
 * at that sample) gets a violation mark, even when the envelope stays inside the limit lines
 * drawn for the current mode (Open MCT #3704). History is thinned on the server the same way
 * (min, max and worst-limit sample kept per bucket).
 */

import { $, h, api, emit, fmtNumber, fmtUtcMs, model, nsToMs, on } from './core.js';

const COLORS = ['#58a6ff', '#3fb950', '#f778ba', '#e3b341', '#a371f7', '#ff7b72', '#39c5cf', '#d29922'];
const LIMIT_CODE = { warning: 1, critical: 2 };
const LIMIT_COLOR = { 1: '#e3b341', 2: '#ff5c57' };
const STORE_KEY = 'groundops.plots';
const DEFAULT_CHARTS = [
  ['rate_x_dps', 'rate_y_dps', 'rate_z_dps'],
  ['att_err_deg', 'sun_angle_deg'],
  ['altitude_m'],
];
const HEIGHT = 190;
const PAD = { l: 62, r: 54, t: 10, b: 20 };
const TICKS_S = [0.1, 0.2, 0.5, 1, 2, 5, 10, 15, 30, 60, 120, 300, 600, 900, 1800, 3600, 7200, 14400];

/**
 * Per-pixel-column envelope of a series.
 *
 * @param {ArrayLike<number>} ts sample times (any unit, ascending)
 * @param {ArrayLike<number|null>} vs values (null or NaN: no value)
 * @param {ArrayLike<number>} ss limit codes per sample: 0 ok or none, 1 warning, 2 critical
 * @param {number} t0 time at the left edge of column 0
 * @param {number} t1 time at the right edge of the last column (inclusive)
 * @param {number} ncols number of columns (pixels)
 * @returns {{min: Float64Array, max: Float64Array, first: Float64Array, last: Float64Array,
 *   worst: Int8Array, count: Uint32Array}} per column; min/max/first/last NaN and worst -1
 *   where no sample fell; worst is the highest limit code of any sample in the column, also
 *   of samples without a finite value.
 */
export function decimate(ts, vs, ss, t0, t1, ncols) {
  const n = Math.max(1, Math.floor(ncols));
  const min = new Float64Array(n).fill(NaN);
  const max = new Float64Array(n).fill(NaN);
  const first = new Float64Array(n).fill(NaN);
  const last = new Float64Array(n).fill(NaN);
  const worst = new Int8Array(n).fill(-1);
  const count = new Uint32Array(n);
  const span = t1 - t0;
  if (!(span > 0)) return { min, max, first, last, worst, count };
  const k = n / span;
  for (let i = 0; i < ts.length; i += 1) {
    const t = ts[i];
    if (t < t0 || t > t1) continue;
    let c = Math.floor((t - t0) * k);
    if (c >= n) c = n - 1;
    count[c] += 1;
    const s = ss ? ss[i] || 0 : 0;
    if (s > worst[c]) worst[c] = s;
    const v = vs[i];
    if (v === null || v === undefined || !Number.isFinite(v)) continue;
    if (Number.isNaN(first[c])) { first[c] = v; min[c] = v; max[c] = v; }
    else { if (v < min[c]) min[c] = v; if (v > max[c]) max[c] = v; }
    last[c] = v;
  }
  return { min, max, first, last, worst, count };
}

/** A growable time series (ms onboard time, value, limit code) trimmed from the front. */
class Series {
  constructor(name, color) {
    this.name = name;
    this.color = color;
    this.t = []; this.v = []; this.s = [];
  }

  push(t, v, s) {
    const n = this.t.length;
    if (n && t < this.t[n - 1]) {
      // A late sample (replay seek or reordering): keep the buffer sorted.
      let i = n - 1;
      while (i > 0 && this.t[i - 1] > t) i -= 1;
      this.t.splice(i, 0, t); this.v.splice(i, 0, v); this.s.splice(i, 0, s);
      return;
    }
    this.t.push(t); this.v.push(v); this.s.push(s);
  }

  /** Prepend archived samples older than the first live one. */
  setHistory(rows) {
    const firstLive = this.t.length ? this.t[0] : Infinity;
    const t = []; const v = []; const s = [];
    for (const [obt, , value, limit] of rows) {
      const tm = nsToMs(obt);
      if (!(tm < firstLive)) continue;
      t.push(tm); v.push(typeof value === 'number' ? value : null); s.push(LIMIT_CODE[limit] || 0);
    }
    this.t = t.concat(this.t); this.v = v.concat(this.v); this.s = s.concat(this.s);
  }

  clear() { this.t = []; this.v = []; this.s = []; }

  trim(beforeMs) {
    let i = 0;
    while (i < this.t.length && this.t[i] < beforeMs) i += 1;
    if (i > 0) { this.t.splice(0, i); this.v.splice(0, i); this.s.splice(0, i); }
  }
}

class Chart {
  constructor(view, names, id) {
    this.view = view;
    this.id = id;
    this.series = names.map((n, i) => new Series(n, COLORS[i % COLORS.length]));
    this.includeLimits = true;
    this.canvas = h('canvas', { class: 'plot-canvas', height: HEIGHT, dataset: { chart: id } });
    this.legend = h('div', { class: 'legend' });
    const limitsBox = h('input', { type: 'checkbox', checked: true, onchange: (e) => { this.includeLimits = e.target.checked; this.view.dirty = true; } });
    this.el = h('div', { class: 'chart', dataset: { chart: id, names: names.join(',') } },
      h('div', { class: 'chart-head' }, this.legend,
        h('span', { class: 'spacer' }),
        h('label', { class: 'dim small', title: 'Scale the y axis to include the limit lines' }, limitsBox, ' limits in range'),
        h('button', { type: 'button', class: 'small', title: 'Remove this chart', onclick: () => this.view.remove(this), text: '✕' })),
      this.canvas,
      h('div', { class: 'chart-status dim small' }));
    this.status = this.el.lastElementChild;
    this.last = null;   // last drawn geometry (for hover and tests)
    this.renderLegend();
    this.canvas.addEventListener('mousemove', (e) => this.hover(e));
    this.canvas.addEventListener('mouseleave', () => { this.hoverX = null; this.view.dirty = true; });
  }

  renderLegend() {
    this.legend.replaceChildren(...this.series.map((s) => {
      const rec = model.params.get(s.name);
      const unit = rec?.unit || model.meta?.parameters?.[s.name]?.unit || '';
      return h('span', { class: 'lg', dataset: { series: s.name } },
        h('span', { class: 'lg-swatch', style: `background:${s.color}` }),
        h('span', { class: 'mono', text: s.name }), unit ? h('span', { class: 'dim', text: ` ${unit}` }) : null,
        h('span', { class: 'lg-val mono' }));
    }));
  }

  hover(e) {
    const r = this.canvas.getBoundingClientRect();
    this.hoverX = e.clientX - r.left;
    this.view.dirty = true;
  }

  /** Limit lines of the chart: the first series with limits in the current mode. */
  limits() {
    for (const s of this.series) {
      const lim = model.limitsFor(s.name);
      if (lim) return { name: s.name, lim };
    }
    return null;
  }

  draw(tRight, spanMs) {
    const cv = this.canvas;
    const cssW = Math.max(200, cv.clientWidth || cv.parentElement?.clientWidth || 600);
    const dpr = window.devicePixelRatio || 1;
    if (cv.width !== Math.round(cssW * dpr) || cv.height !== Math.round(HEIGHT * dpr)) {
      cv.width = Math.round(cssW * dpr); cv.height = Math.round(HEIGHT * dpr);
    }
    const ctx = cv.getContext('2d');
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, cssW, HEIGHT);
    const pw = Math.max(10, Math.floor(cssW - PAD.l - PAD.r));
    const ph = HEIGHT - PAD.t - PAD.b;
    const t1 = tRight; const t0 = tRight - spanMs;
    const cols = this.series.map((s) => decimate(s.t, s.v, s.s, t0, t1, pw));
    let lo = Infinity; let hi = -Infinity;
    for (const c of cols) for (let i = 0; i < pw; i += 1) if (c.count[i] && Number.isFinite(c.min[i])) { if (c.min[i] < lo) lo = c.min[i]; if (c.max[i] > hi) hi = c.max[i]; }
    const lim = this.limits();
    const lines = [];
    if (lim) {
      for (const sev of ['warning', 'critical']) {
        for (const b of lim.lim[sev] || []) if (Number.isFinite(b)) lines.push({ y: b, code: LIMIT_CODE[sev] });
      }
    }
    if (this.includeLimits && lines.length) {
      // Warning lines always in range; critical ones once the data is beyond a warning line.
      const warn = lines.filter((l) => l.code === 1).map((l) => l.y);
      const beyond = !warn.length || (Number.isFinite(lo) && (lo < Math.min(...warn) || hi > Math.max(...warn)));
      for (const l of lines) if (l.code === 1 || beyond) { lo = Math.min(lo, l.y); hi = Math.max(hi, l.y); }
    }
    if (!Number.isFinite(lo)) { lo = 0; hi = 1; }
    if (hi - lo < 1e-12) { const m = Math.abs(hi) * 0.05 || 0.5; lo -= m; hi += m; }
    const padY = (hi - lo) * 0.06; lo -= padY; hi += padY;
    const X = (i) => PAD.l + i + 0.5;
    const Y = (v) => PAD.t + ph - ((v - lo) / (hi - lo)) * ph;
    // axes and grid
    ctx.strokeStyle = '#2a3441'; ctx.lineWidth = 1;
    ctx.strokeRect(PAD.l + 0.5, PAD.t + 0.5, pw, ph);
    ctx.fillStyle = '#8391a1'; ctx.font = '10px ui-monospace, "DejaVu Sans Mono", monospace';
    ctx.textAlign = 'right'; ctx.textBaseline = 'middle';
    for (const v of niceTicks(lo, hi, 5)) {
      const y = Math.round(Y(v)) + 0.5;
      ctx.strokeStyle = '#1a222c'; ctx.beginPath(); ctx.moveTo(PAD.l, y); ctx.lineTo(PAD.l + pw, y); ctx.stroke();
      ctx.fillText(fmtNumber(v), PAD.l - 4, y);
    }
    const stepS = TICKS_S.find((s) => (spanMs / 1000) / s <= 6) || TICKS_S[TICKS_S.length - 1];
    ctx.textAlign = 'center'; ctx.textBaseline = 'top';
    for (let t = Math.ceil(t0 / (stepS * 1000)) * stepS * 1000; t <= t1; t += stepS * 1000) {
      const x = Math.round(PAD.l + ((t - t0) / spanMs) * pw) + 0.5;
      ctx.strokeStyle = '#1a222c'; ctx.beginPath(); ctx.moveTo(x, PAD.t); ctx.lineTo(x, PAD.t + ph); ctx.stroke();
      ctx.fillText(fmtUtcMs(t, false).slice(0, stepS < 1 ? 10 : 8), x, PAD.t + ph + 4);
    }
    // limit lines (current mode)
    ctx.save();
    ctx.setLineDash([5, 4]);
    ctx.textAlign = 'left'; ctx.textBaseline = 'middle';
    for (const l of lines) {
      if (l.y < lo || l.y > hi) continue;
      const y = Math.round(Y(l.y)) + 0.5;
      ctx.strokeStyle = LIMIT_COLOR[l.code]; ctx.beginPath(); ctx.moveTo(PAD.l, y); ctx.lineTo(PAD.l + pw, y); ctx.stroke();
      ctx.fillStyle = LIMIT_COLOR[l.code]; ctx.fillText(fmtNumber(l.y), PAD.l + pw + 4, y);
    }
    ctx.restore();
    // series: the min…max envelope per column, joined first-to-last between columns
    ctx.save();
    ctx.beginPath(); ctx.rect(PAD.l, PAD.t, pw, ph); ctx.clip();
    const marks = new Int8Array(pw).fill(-1);
    cols.forEach((c, si) => {
      ctx.strokeStyle = this.series[si].color; ctx.lineWidth = 1.25;
      ctx.beginPath();
      let open = false;
      for (let i = 0; i < pw; i += 1) {
        if (c.worst[i] > marks[i]) marks[i] = c.worst[i];
        if (!c.count[i] || Number.isNaN(c.first[i])) continue;
        const x = X(i);
        if (!open) { ctx.moveTo(x, Y(c.first[i])); open = true; } else ctx.lineTo(x, Y(c.first[i]));
        if (c.min[i] !== c.max[i]) { ctx.lineTo(x, Y(c.min[i])); ctx.lineTo(x, Y(c.max[i])); }
        ctx.lineTo(x, Y(c.last[i]));
      }
      ctx.stroke();
    });
    ctx.restore();
    // violation marks: one per column that held any violating sample, in the worst colour
    let nMarks = 0;
    for (let i = 0; i < pw; i += 1) {
      if (marks[i] < 1) continue;
      nMarks += 1;
      ctx.fillStyle = LIMIT_COLOR[marks[i]];
      ctx.fillRect(PAD.l + i, PAD.t, 1, 5);
    }
    // hover read-out
    if (this.hoverX != null && this.hoverX >= PAD.l && this.hoverX <= PAD.l + pw) {
      const i = Math.min(pw - 1, Math.max(0, Math.floor(this.hoverX - PAD.l)));
      ctx.strokeStyle = '#8391a1'; ctx.beginPath(); ctx.moveTo(X(i), PAD.t); ctx.lineTo(X(i), PAD.t + ph); ctx.stroke();
      ctx.fillStyle = '#d4dbe3'; ctx.textAlign = 'left'; ctx.textBaseline = 'top';
      ctx.fillText(fmtUtcMs(t0 + ((i + 0.5) / pw) * spanMs, false), Math.min(X(i) + 4, PAD.l + pw - 90), PAD.t + 8);
    }
    // legend values: the newest sample of each series
    this.legend.querySelectorAll('.lg-val').forEach((el, si) => {
      const s = this.series[si];
      const v = s.v.length ? s.v[s.v.length - 1] : null;
      const text = v == null ? '' : ` = ${fmtNumber(v)}`;
      if (el.textContent !== text) el.textContent = text;
    });
    const n = this.series.reduce((a, s) => a + s.t.length, 0);
    const st = `${n} samples in memory · ${nMarks} column(s) with a limit violation`;
    if (this.status.textContent !== st) this.status.textContent = st;
    this.el.dataset.violationColumns = String(nMarks);
    this.last = { t0, t1, lo, hi, pw, cols: cols.map((c) => ({ count: Array.from(c.count).reduce((a, b) => a + b, 0) })) };
  }
}

/** About `n` round tick values covering [lo, hi]. */
function niceTicks(lo, hi, n) {
  const raw = (hi - lo) / n;
  const mag = 10 ** Math.floor(Math.log10(raw));
  const step = [1, 2, 5, 10].map((m) => m * mag).find((s) => raw <= s) || 10 * mag;
  const out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) out.push(Math.abs(v) < step * 1e-9 ? 0 : v);
  return out;
}

export const plotsView = {
  charts: [],
  byName: new Map(),   // parameter → [Series]
  dirty: false,
  nextId: 1,
  spanS: 300,
  loop: null,

  init() {
    this.spanS = Number($('#plot-span').value) || 300;
    $('#plot-span').addEventListener('change', () => { this.spanS = Number($('#plot-span').value) || 300; this.reloadHistory(); this.dirty = true; });
    $('#plot-add').addEventListener('click', () => this.addFromInput());
    $('#plot-add-names').addEventListener('keydown', (e) => { if (e.key === 'Enter') { e.preventDefault(); this.addFromInput(); } });
    on('msg:tm', (m) => this.onTm(m));
    on('params:structure', () => this.fillNames());
    on('meta:loaded', () => { this.fillNames(); for (const c of this.charts) c.renderLegend(); this.dirty = true; });
    on('plot:add', (names) => { if (names?.length) { this.add(names); emit('tab:request', 'plots'); } });
    on('console:started', () => this.restore());
    on('console:stopped', () => this.clearAll());
    on('replay:seeked', () => { for (const c of this.charts) for (const s of c.series) s.clear(); this.reloadHistory(); });
    on('replay:state', () => { for (const c of this.charts) for (const s of c.series) s.clear(); this.reloadHistory(); });
    // A live snapshot (back from a replay, or a reconnect that may have missed packets): the
    // archive fills the charts again.
    on('msg:snapshot', (m) => {
      if (m.replay || !this.charts.length) return;
      for (const c of this.charts) for (const s of c.series) s.clear();
      this.reloadHistory();
    });
    on('tab:shown', (t) => { if (t === 'plots') this.dirty = true; });
    const frame = () => {
      if (this.dirty && !$('#view-plots').hidden) { this.dirty = false; this.drawAll(); }
      this.loop = requestAnimationFrame(frame);
    };
    this.loop = requestAnimationFrame(frame);
    // Trim old samples now and then (memory stays bounded at high TM rates).
    setInterval(() => this.trim(), 5000);
  },

  fillNames() {
    const dl = $('#param-names');
    const names = model.meta?.parameters ? Object.keys(model.meta.parameters) : [...model.params.keys()];
    if (dl.children.length === names.length) return;
    dl.replaceChildren(...names.map((n) => h('option', { value: n })));
  },

  addFromInput() {
    const names = $('#plot-add-names').value.split(/[\s,]+/).filter(Boolean);
    const err = $('#plot-error');
    err.textContent = '';
    const known = model.meta?.parameters || Object.fromEntries([...model.params.keys()].map((k) => [k, {}]));
    const bad = names.filter((n) => !(n in known));
    if (!names.length) { err.textContent = 'Type one or more parameter names (comma-separated).'; return; }
    if (bad.length) { err.textContent = `Unknown parameter(s): ${bad.join(', ')}. Pick names from the list.`; return; }
    this.add(names);
    $('#plot-add-names').value = '';
  },

  add(names, save = true) {
    const uniq = [...new Set(names)].slice(0, COLORS.length);
    const c = new Chart(this, uniq, `c${this.nextId++}`);
    this.charts.push(c);
    for (const s of c.series) {
      if (!this.byName.has(s.name)) this.byName.set(s.name, []);
      this.byName.get(s.name).push(s);
    }
    $('#charts').append(c.el);
    if (save) this.save();
    this.loadHistory(c);
    this.dirty = true;
    return c;
  },

  remove(c) {
    this.charts = this.charts.filter((x) => x !== c);
    for (const s of c.series) this.byName.set(s.name, (this.byName.get(s.name) || []).filter((x) => x !== s));
    c.el.remove();
    this.save();
  },

  clearAll() {
    for (const c of [...this.charts]) { c.el.remove(); }
    this.charts = []; this.byName.clear();
  },

  save() {
    try { localStorage.setItem(STORE_KEY, JSON.stringify(this.charts.map((c) => c.series.map((s) => s.name)))); } catch { /* private mode */ }
  },

  restore() {
    this.clearAll();
    let lists = null;
    try { lists = JSON.parse(localStorage.getItem(STORE_KEY) || 'null'); } catch { lists = null; }
    if (!Array.isArray(lists) || !lists.length) lists = DEFAULT_CHARTS;
    for (const names of lists) if (Array.isArray(names) && names.length) this.add(names.map(String), false);
  },

  onTm(m) {
    const params = m.params;
    if (!params || m.obt_ns == null) return;
    const t = nsToMs(m.obt_ns);
    let any = false;
    for (const name in params) {
      const list = this.byName.get(name);
      if (!list || !list.length) continue;
      const pv = params[name];
      const v = pv && typeof pv === 'object' ? pv.value : pv;
      const s = LIMIT_CODE[pv?.limit] || 0;
      for (const series of list) series.push(t, typeof v === 'number' ? v : null, s);
      any = true;
    }
    if (any) this.dirty = true;
  },

  /** Right edge of every chart: the newest onboard time seen (live or in the replay). */
  rightEdgeMs() {
    const t = nsToMs(model.lastObtNs);
    return Number.isFinite(t) ? t : model.groundNowMs();
  },

  drawAll() {
    const tRight = this.rightEdgeMs();
    for (const c of this.charts) c.draw(tRight, this.spanS * 1000);
  },

  trim() {
    const keepFrom = this.rightEdgeMs() - 1.5 * this.spanS * 1000;
    for (const c of this.charts) for (const s of c.series) s.trim(keepFrom);
  },

  reloadHistory() { for (const c of this.charts) this.loadHistory(c); },

  /** Archived samples for the chart's window (onboard time), thinned by the server. */
  async loadHistory(c) {
    if (!model.meta?.parameters && !model.params.size) { setTimeout(() => this.loadHistory(c), 500); return; }
    const spanNs = this.spanS * 1e9;
    const gNow = model.groundNowMs() * 1e6;
    const obtRight = model.lastObtNs != null ? Number(model.lastObtNs) : null;
    const width = Math.max(200, c.canvas.clientWidth || 800);
    const q = new URLSearchParams({
      names: c.series.map((s) => s.name).join(','),
      // Ground window with margin (the sim may run faster or slower than real time); the
      // onboard-time filter then picks exactly the chart's span.
      start_ns: String(Math.round(gNow - 1.5 * spanNs - 5e9)),
      end_ns: String(Math.round(gNow + 1e6)),
      max_points: String(Math.min(200000, width * 5)),
    });
    if (obtRight != null) q.set('obt_start_ns', String(Math.round(obtRight - spanNs)));
    c.status.textContent = 'loading history from the archive…';
    try {
      const res = await api('GET', `/api/console/history?${q}`);
      if (!this.charts.includes(c)) return;
      for (const s of c.series) s.setHistory(res?.series?.[s.name]?.samples || []);
      c.el.dataset.history = 'loaded';
      this.dirty = true;
    } catch (e) {
      if (e.status !== 401) c.status.textContent = `history: ${e.message}`;
    }
  },
};

