/**
 * Overview: the vehicle mode graph with the current mode and the transitions allowed from it,
 * the descent phase, key parameters (altitude, speeds, attitude error, rates, propellant,
 * sequencer state, power) and command authority with its controls.
 *
 * The mode graph comes from GET /api/config (`modes`, `mode_graph`); the descent phases from
 * the dictionary enumeration `descent_phase` (GET /api/console/meta).
 */

import {
  $, h, api, emit, fmtNumber, fmtUtc, fmtValue, isNum, model, on, session, frameOnce,
} from './core.js';

const SVG = 'http://www.w3.org/2000/svg';
const svg = (tag, attrs = {}, ...children) => {
  const e = document.createElementNS(SVG, tag);
  for (const [k, v] of Object.entries(attrs)) if (v != null) e.setAttribute(k, String(v));
  for (const c of children) if (c != null) e.append(c);
  return e;
};

/**
 * Key parameters. `value` derives a number from several parameters (speed from the velocity
 * vector); `limitOf` names the parameter whose limit state colours the tile.
 */
const KEY_TILES = [
  { id: 'altitude', label: 'Altitude (orbit)', names: ['altitude_m'], unit: 'km', scale: 1e-3, digits: 2 },
  { id: 'nav_alt', label: 'Altitude (descent nav)', names: ['nav_alt_m'], unit: 'm', digits: 1 },
  {
    id: 'speed', label: 'Orbital speed |v|', names: ['v_BM_I_x_mps', 'v_BM_I_y_mps', 'v_BM_I_z_mps'], unit: 'm/s', digits: 2,
    value: (v) => (v.every(isNum) ? Math.hypot(...v) : null),
  },
  { id: 'vh', label: 'Horizontal speed', names: ['nav_vh_mps'], unit: 'm/s', digits: 2 },
  { id: 'vv', label: 'Vertical speed', names: ['nav_vv_mps'], unit: 'm/s', digits: 2 },
  { id: 'att_err', label: 'Attitude error', names: ['att_err_deg'], unit: 'deg', digits: 3 },
  {
    id: 'rate', label: 'Body rate |ω|', names: ['rate_x_dps', 'rate_y_dps', 'rate_z_dps'], unit: 'deg/s', digits: 3,
    value: (v) => (v.every(isNum) ? Math.hypot(...v) : null),
  },
  { id: 'sun', label: 'Sun angle', names: ['sun_angle_deg'], unit: 'deg', digits: 2 },
  { id: 'fuel', label: 'Propellant', names: ['fuel_kg'], unit: 'kg', digits: 2 },
  { id: 'prop', label: 'Propellant (descent est.)', names: ['prop_kg'], unit: 'kg', digits: 2 },
  { id: 'dvs', label: 'Δv sequencer', names: ['dvs_state'] },
  { id: 'dv', label: 'Δv accumulated / commanded', names: ['dv_accum_mps', 'dv_cmd_mps'], value: (v) => (v.every(isNum) ? `${fmtNumber(v[0])} / ${fmtNumber(v[1])}` : null), unit: 'm/s' },
  { id: 'battery', label: 'Battery', names: ['battery_soc_pct'], unit: '%', digits: 1 },
  { id: 'tgo', label: 'Guidance t-go', names: ['t_go_s'], unit: 's', digits: 1 },
];

const LIMIT_RANK = { ok: 0, warning: 1, critical: 2 };

export const overviewView = {
  tiles: new Map(),      // id → {def, el, value, sub}
  byParam: new Map(),    // parameter → [tile ids]
  dirty: new Set(),
  graphNodes: new Map(), // mode → <g>
  graphEdges: [],        // [{from, to, kind, el}]
  phaseItems: new Map(),
  phaseText: null,       // <text> under the DESCENT node

  init() {
    this.buildTiles();
    on('config:loaded', () => this.buildGraph());
    on('meta:loaded', () => { this.buildPhases(); for (const id of this.tiles.keys()) this.dirty.add(id); this.schedule(); });
    on('mode:changed', () => this.renderGraph());
    on('params:structure', () => { for (const id of this.tiles.keys()) this.dirty.add(id); this.schedule(); this.renderGraph(); this.renderPhase(); });
    on('params:changed', (names) => {
      for (const n of names) for (const id of this.byParam.get(n) || []) this.dirty.add(id);
      if (this.dirty.size) this.schedule();
      if (names.includes('descent_phase')) this.renderPhase();
    });
    on('authority:changed', () => this.renderAuthority());
    on('console:started', () => this.renderSession());
    on('replay:state', () => this.renderAuthority());
    $('#auth-take').addEventListener('click', () => this.authority('take'));
    $('#auth-release').addEventListener('click', () => this.authority('release'));
    $('#auth-handover').addEventListener('click', () => this.authority('hand_over', true));
    $('#auth-consent').addEventListener('click', () => this.authority('consent', true));
    this.renderAuthority();
  },

  schedule() { frameOnce('overview', () => this.flush()); },

  // -- key parameters --------------------------------------------------------------------------
  buildTiles() {
    const box = $('#key-params');
    const els = KEY_TILES.map((def) => {
      const value = h('span', { class: 'kp-value mono', text: '—' });
      const sub = h('span', { class: 'kp-sub dim mono' });
      const el = h('div', { class: 'kp', dataset: { tile: def.id, limit: '' }, title: def.names.join(', '), onclick: () => emit('plot:add', def.names.filter((n) => !/dvs_state/.test(n))) },
        h('span', { class: 'kp-label', text: def.label }), value, sub);
      this.tiles.set(def.id, { def, el, value, sub, last: {} });
      for (const n of def.names) {
        if (!this.byParam.has(n)) this.byParam.set(n, []);
        this.byParam.get(n).push(def.id);
      }
      return el;
    });
    box.replaceChildren(...els);
  },

  flush() {
    for (const id of this.dirty) {
      const t = this.tiles.get(id);
      if (!t) continue;
      const recs = t.def.names.map((n) => model.params.get(n));
      const present = recs.some((r) => r && r.value !== undefined && r.value !== null);
      let text = '—';
      if (present) {
        const vals = recs.map((r) => r?.value);
        let v = t.def.value ? t.def.value(vals) : vals[0];
        if (isNum(v) && t.def.scale) v *= t.def.scale;
        if (isNum(v)) text = t.def.digits != null ? v.toFixed(t.def.digits) : fmtNumber(v);
        else if (v != null) text = fmtValue(v);
      }
      const unit = t.def.unit && text !== '—' ? ` ${t.def.unit}` : '';
      const full = `${text}${unit}`;
      if (t.last.text !== full) { t.last.text = full; t.value.textContent = full; }
      let worst = '';
      for (const r of recs) if (r?.limit && (LIMIT_RANK[r.limit] ?? -1) > (LIMIT_RANK[worst] ?? -1)) worst = r.limit;
      const stale = !present || recs.some((r) => r && r.stale);
      if (t.last.limit !== worst) { t.last.limit = worst; t.el.dataset.limit = worst; }
      if (t.last.stale !== stale) { t.last.stale = stale; t.el.classList.toggle('stale', stale); }
      const lim = model.limitsFor(t.def.names[0]);
      const subText = lim ? limitText(lim, t.def.scale, t.def.unit) : '';
      if (t.last.sub !== subText) { t.last.sub = subText; t.sub.textContent = subText; }
    }
    this.dirty.clear();
  },

  // -- mode graph ------------------------------------------------------------------------------
  buildGraph() {
    const modes = Array.isArray(model.config?.modes) ? model.config.modes.map(String) : [];
    const edges = Array.isArray(model.config?.mode_graph) ? model.config.mode_graph : [];
    const box = $('#mode-graph');
    this.graphNodes.clear();
    this.graphEdges = [];
    if (!modes.length) { box.replaceChildren(h('div', { class: 'dim pad', text: 'The server sent no mode graph.' })); return; }
    const W = 560; const H = 250; const R = 26; const RX = R + 22; const RY = R - 4;
    // Nodes on an ellipse in dictionary order: no layout engine, readable for a handful of modes.
    const pos = new Map(modes.map((m, i) => {
      const a = -Math.PI / 2 - Math.PI / 2 + (2 * Math.PI * i) / modes.length;
      return [m, { x: W / 2 + (W / 2 - 70) * Math.cos(a), y: H / 2 + (H / 2 - 36) * Math.sin(a) }];
    }));
    const defs = svg('defs', {},
      ...['auto', 'cmd', 'hot'].map((k) => svg('marker', { id: `arrow-${k}`, viewBox: '0 0 10 10', refX: 9, refY: 5, markerWidth: 7, markerHeight: 7, orient: 'auto-start-reverse' },
        svg('path', { d: 'M0,0 L10,5 L0,10 z', class: `arrowhead arrow-${k}` }))));
    const root = svg('svg', { viewBox: `0 0 ${W} ${H}`, class: 'mode-svg', role: 'img' }, defs);
    // Pairs with edges both ways, or several kinds, bend apart so each stays visible.
    const seen = new Map();
    for (const e of edges) {
      const a = pos.get(String(e.from)); const b = pos.get(String(e.to));
      if (!a || !b) continue;
      const key = [e.from, e.to].sort().join('|');
      const k = seen.get(key) || 0;
      seen.set(key, k + 1);
      const dx = b.x - a.x; const dy = b.y - a.y; const len = Math.hypot(dx, dy) || 1;
      const ux = dx / len; const uy = dy / len;
      const dir = String(e.from) < String(e.to) ? 1 : -1;
      const bend = (18 + 16 * k) * dir;
      // Start and end on the node ellipses (rx, ry), so every arrowhead stays visible.
      const rim = Math.min(60, 1 / Math.hypot(ux / RX, uy / RY));
      const sx = a.x + ux * rim; const sy = a.y + uy * rim; const tx = b.x - ux * (rim + 2); const ty = b.y - uy * (rim + 2);
      const cx = (sx + tx) / 2 - uy * bend; const cy = (sy + ty) / 2 + ux * bend;
      const kind = e.kind === 'autonomous' ? 'auto' : 'cmd';
      const title = `${e.from} → ${e.to}: ${e.kind}${e.command ? ` (${e.command})` : ''}${e.trigger ? ` — ${e.trigger}` : ''}`;
      const path = svg('path', { d: `M${sx},${sy} Q${cx},${cy} ${tx},${ty}`, class: `edge edge-${kind}`, 'marker-end': `url(#arrow-${kind})`, 'data-from': e.from, 'data-to': e.to, 'data-kind': e.kind },
        svg('title', {}, document.createTextNode(title)));
      root.append(path);
      this.graphEdges.push({ from: String(e.from), to: String(e.to), kind: e.kind, el: path });
    }
    for (const m of modes) {
      const p = pos.get(m);
      const g = svg('g', { class: 'node', 'data-mode': m, transform: `translate(${p.x},${p.y})` },
        svg('ellipse', { rx: RX, ry: RY }),
        svg('text', { 'text-anchor': 'middle', 'dominant-baseline': 'central' }, document.createTextNode(m)),
        svg('title', {}, document.createTextNode(model.meta?.mode_descriptions?.[m] || m)));
      if (m === 'DESCENT') {
        // The descent phase is drawn on the descent mode itself.
        this.phaseText = svg('text', { 'text-anchor': 'middle', y: R + 10, class: 'node-sub', 'data-phase-label': '' });
        g.append(this.phaseText);
      }
      root.append(g);
      this.graphNodes.set(m, g);
    }
    box.replaceChildren(root, h('div', { id: 'mode-allowed', class: 'mode-allowed dim' }));
    this.renderGraph();
    this.renderPhase();
  },

  renderGraph() {
    const mode = model.mode();
    const cur = mode == null ? null : String(mode);
    const rec = model.params.get(model.config?.mode_parameter || 'gnc_mode');
    for (const [m, g] of this.graphNodes) {
      g.classList.toggle('current', m === cur);
      g.classList.toggle('stale', m === cur && !!rec?.stale);
    }
    const out = [];
    for (const e of this.graphEdges) {
      const hot = e.from === cur;
      e.el.classList.toggle('hot', hot);
      if (hot) out.push(`${e.to} (${e.kind})`);
    }
    const el = $('#mode-allowed');
    if (el) el.textContent = cur ? `From ${cur}: ${out.length ? out.join(', ') : 'no transition'}` : 'Mode unknown: no GNC telemetry yet.';
    const box = $('#mode-graph');
    box.dataset.mode = cur ?? '';
  },

  buildPhases() {
    const phases = model.meta?.enumerations?.descent_phase || [];
    const ol = $('#phase-strip');
    this.phaseItems.clear();
    ol.replaceChildren(...phases.map((p) => {
      const li = h('li', { dataset: { phase: p }, text: p });
      this.phaseItems.set(p, li);
      return li;
    }));
    this.renderPhase();
  },

  renderPhase() {
    const rec = model.params.get('descent_phase');
    const cur = rec?.value == null ? null : String(rec.value);
    const names = [...this.phaseItems.keys()];
    const idx = names.indexOf(cur);
    names.forEach((p, i) => {
      const li = this.phaseItems.get(p);
      li.classList.toggle('current', p === cur);
      li.classList.toggle('done', idx >= 0 && i < idx && p !== 'NONE');
      li.classList.toggle('stale', p === cur && !!rec?.stale);
    });
    $('#phase-strip').dataset.phase = cur ?? '';
    if (this.phaseText) this.phaseText.textContent = cur && cur !== 'NONE' ? cur : '';
  },

  // -- authority -------------------------------------------------------------------------------
  renderAuthority() {
    const el = $('#authority-detail');
    const hd = model.authority?.holder;
    const fd = session.role === 'flight_director';
    if (!hd) {
      el.replaceChildren(h('div', { class: 'auth-open', text: 'Nobody holds command authority: every operator and flight director may command.' }));
    } else {
      el.replaceChildren(
        h('div', { class: 'auth-holder' }, h('strong', { text: hd.kind === 'procedure' ? `Procedure run ${hd.name}` : hd.user }),
          ` holds command authority${hd.kind === 'procedure' ? ` (started by ${hd.user})` : ''} since ${fmtUtc(hd.since_ns, false)} UTC.`),
        h('div', { class: 'dim', text: hd.consent?.length ? `May also command: ${hd.consent.join(', ')} (and flight directors).` : 'Flight directors may always command.' }));
    }
    const mine = hd && hd.user === session.user;
    const off = !!model.replay || !session.current;
    $('#auth-take').disabled = off || !fd || (hd && hd.kind === 'procedure');
    $('#auth-release').disabled = off || !hd || hd.kind === 'procedure' || !(mine || fd);
    $('#auth-handover').disabled = off || !(fd || (mine && hd.kind === 'user'));
    $('#auth-consent').disabled = off || !mine;
  },

  async authority(action, needsUser = false) {
    const err = $('#auth-error');
    err.textContent = '';
    const user = $('#auth-user').value.trim();
    if (needsUser && !user) { err.textContent = 'Type the user name first.'; return; }
    try {
      const st = await api('POST', `/api/authority/${action}`, needsUser ? { user } : {});
      model.setAuthority(st);
    } catch (e) {
      if (e.status !== 401) err.textContent = `${action.replace('_', ' ')}: ${e.message}`;
    }
  },

  renderSession() {
    const s = session.current;
    const rights = {
      viewer: 'reads telemetry, events and history',
      operator: 'reads, sends commands, runs procedures, acknowledges and shelves alarms',
      flight_director: 'as an operator, plus releases critical commands and takes command authority',
      conductor: 'reads and drives the simulation (scenario, speed, faults)',
    };
    $('#session-detail').textContent = s ? `Logged in as ${s.user} (${s.role}): ${rights[s.role] || ''}.` : '';
    this.renderAuthority();
  },
};

function limitText(lim, scale = 1, unit = '') {
  const parts = [];
  const f = (x) => (x == null ? null : fmtNumber(x * (scale || 1)));
  for (const sev of ['warning', 'critical']) {
    const r = lim[sev];
    if (!r) continue;
    const [lo, hi] = r.map(f);
    if (lo != null && hi != null) parts.push(`${sev[0].toUpperCase()} ${lo}…${hi}`);
    else if (lo != null) parts.push(`${sev[0].toUpperCase()} ≥ ${lo}`);
    else if (hi != null) parts.push(`${sev[0].toUpperCase()} ≤ ${hi}`);
  }
  return parts.length ? `limits ${parts.join(' · ')}${unit ? ` ${unit}` : ''}` : '';
}
