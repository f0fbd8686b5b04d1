/**
 * groundops web console, core: DOM and formatting helpers, the bus, session and API access, the
 * live model and the WebSocket stream. Views live in their own modules (app.js, overview.js,
 * plots.js, procedures.js, conductor.js, replay.js) and talk to this one only through the model
 * and the bus.
 *
 * Contract: docs/api.md (HTTP under /api, WebSocket /api/stream). Times on the wire are integer
 * nanoseconds since the Unix epoch; they are shown in UTC. JSON numbers lose precision past 2^53,
 * so a ns stamp keeps about 256 ns resolution here, which is far below the millisecond display.
 *
 * Replay: while `model.replay` is set the live stream's messages are dropped (heartbeats still
 * drive the server-connection indicator) and replay.js feeds archived messages through
 * `handleMessage` instead, so every view shows the recording; `model.groundNowMs()` then is the
 * replay clock.
 */

// ============================================================================================
// util
// ============================================================================================

const $ = (sel, root = document) => root.querySelector(sel);

/** Create an element. props: class, text, dataset, title, on<event>, checked/value/…; rest → attributes. */
function h(tag, props = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(props || {})) {
    if (v === undefined || v === null || v === false) continue;
    if (k === 'class') e.className = v;
    else if (k === 'text') e.textContent = String(v);
    else if (k === 'dataset') for (const [dk, dv] of Object.entries(v)) { if (dv != null) e.dataset[dk] = String(dv); }
    else if (k.startsWith('on') && typeof v === 'function') e.addEventListener(k.slice(2), v);
    else if (['checked', 'value', 'disabled', 'hidden', 'selected'].includes(k)) e[k] = v;
    else e.setAttribute(k, v === true ? '' : String(v));
  }
  for (const c of children.flat()) {
    if (c === null || c === undefined || c === false) continue;
    e.append(c instanceof Node ? c : String(c));
  }
  return e;
}

const pad = (n, w = 2) => String(n).padStart(w, '0');
const isNum = (x) => typeof x === 'number' && Number.isFinite(x);

/** ns since epoch (number or numeric string) → ms since epoch, NaN if absent. */
function nsToMs(ns) {
  if (ns === null || ns === undefined || ns === '') return NaN;
  const n = Number(ns);
  return Number.isFinite(n) ? n / 1e6 : NaN;
}

/** UTC text from ns: "YYYY-MM-DD HH:MM:SS.mmm" (or only the time of day). "—" if absent. */
function fmtUtc(ns, withDate = true) {
  return fmtUtcMs(nsToMs(ns), withDate);
}

function fmtUtcMs(ms, withDate = true) {
  if (!Number.isFinite(ms)) return '—';
  const d = new Date(ms);
  if (Number.isNaN(d.getTime())) return '—';
  const t = `${pad(d.getUTCHours())}:${pad(d.getUTCMinutes())}:${pad(d.getUTCSeconds())}.${pad(d.getUTCMilliseconds(), 3)}`;
  return withDate ? `${d.getUTCFullYear()}-${pad(d.getUTCMonth() + 1)}-${pad(d.getUTCDate())} ${t}` : t;
}

/** Day of year (UTC, 1-based) of a ns stamp, as operations usually quote it. */
function fmtDoy(ns) {
  const ms = nsToMs(ns);
  if (!Number.isFinite(ms)) return '';
  const d = new Date(ms);
  const doy = Math.floor((ms - Date.UTC(d.getUTCFullYear(), 0, 1)) / 86400000) + 1;
  return `DOY ${pad(doy, 3)}`;
}

/** Elapsed ms → "m:ss" or "h:mm:ss". */
function fmtDuration(ms) {
  if (!Number.isFinite(ms) || ms < 0) return '';
  const s = Math.floor(ms / 1000);
  const hh = Math.floor(s / 3600);
  const mm = Math.floor(s / 60) % 60;
  return hh ? `${hh}:${pad(mm)}:${pad(s % 60)}` : `${mm}:${pad(s % 60)}`;
}

const INT_TYPE = /^(u?int\d*|integer|int|long|short|byte|[ui]\d+|enum)$/i;
const FLOAT_TYPE = /^(float\d*|double|real|number|f\d+|decimal)$/i;

/**
 * A number for display. Integers as they are. Typed floats keep 6 significant digits with trailing
 * zeros, so a live column does not jitter in width; untyped numbers (arguments, limits) are trimmed.
 * Large values (positions in m, pressures in Pa) stay fixed-point: 1837400.0 reads better than 1.8374e+6.
 */
function fmtNumber(x, type) {
  if (!Number.isFinite(x)) return String(x);
  const typedFloat = FLOAT_TYPE.test(String(type || ''));
  if (Number.isInteger(x) && !typedFloat) return String(x);
  const a = Math.abs(x);
  let text;
  if (a !== 0 && (a < 1e-3 || a >= 1e12)) text = x.toExponential(4);
  else if (a >= 1e5) text = x.toFixed(1);
  else text = x.toPrecision(6);
  return typedFloat ? text : String(Number(text));
}

/** Any telemetry value (number, bool, string, array, object, null) → display text. */
function fmtValue(v, type) {
  if (v === null || v === undefined) return '—';
  if (typeof v === 'number') return fmtNumber(v, type);
  if (typeof v === 'boolean') return v ? 'TRUE' : 'FALSE';
  // A bytes parameter (hex on the wire) reads as its size and first bytes; the Images view
  // draws the thumbnails themselves.
  if (type === 'bytes' && typeof v === 'string') return `${v.length / 2} bytes ${v.slice(0, 16)}…`;
  if (typeof v === 'string') return v;
  if (Array.isArray(v)) return `[${v.map((x) => fmtValue(x, type)).join(', ')}]`;
  try { return JSON.stringify(v); } catch { return String(v); }
}

/** Short "k=v, k=v" text of command or event arguments. */
function fmtArgs(args) {
  if (!args || typeof args !== 'object') return '';
  return Object.entries(args).map(([k, v]) => `${k}=${typeof v === 'number' ? String(v) : fmtValue(v)}`).join(', ');
}

// ============================================================================================
// bus
// ============================================================================================

const bus = new EventTarget();

/** Subscribe to a bus topic; a throwing handler is logged and never breaks the others. */
function on(topic, fn) {
  bus.addEventListener(topic, (e) => {
    try { fn(e.detail); } catch (err) { console.error(`handler for ${topic} failed`, err); }
  });
}
const emit = (topic, detail) => bus.dispatchEvent(new CustomEvent(topic, { detail }));

// ============================================================================================
// session + api
// ============================================================================================

const SESSION_KEY = 'groundops.session';

/** The logged-in user: {token, user, role, expires_at (unix s)} or null. Kept in sessionStorage. */
const session = {
  current: null,
  load() {
    try { this.current = JSON.parse(sessionStorage.getItem(SESSION_KEY) || 'null'); } catch { this.current = null; }
    if (this.current && typeof this.current.token !== 'string') this.current = null;
    return this.current;
  },
  save(s) { this.current = s; sessionStorage.setItem(SESSION_KEY, JSON.stringify(s)); },
  clear() { this.current = null; sessionStorage.removeItem(SESSION_KEY); },
  get token() { return this.current?.token ?? null; },
  get user() { return this.current?.user ?? null; },
  get role() { return this.current?.role ?? null; },
};

class ApiError extends Error {
  /** status 0 means the server could not be reached. detail is the parsed `detail` field. */
  constructor(status, detail, message) {
    super(message);
    this.status = status;
    this.detail = detail;
  }
}

/** Message a person can act on from an error body ({detail: str | {message,…} | [{msg}]}). */
function detailMessage(body) {
  const d = body && typeof body === 'object' && 'detail' in body ? body.detail : body;
  if (d == null) return '';
  if (typeof d === 'string') return d;
  if (Array.isArray(d)) return d.map((x) => (x && x.msg ? `${(x.loc || []).join('.')}: ${x.msg}` : fmtValue(x))).join('; ');
  if (typeof d === 'object') return d.message ? String(d.message) : fmtValue(d);
  return String(d);
}

/** JSON request to the ground server. Throws ApiError; a 401 also ends the session. */
async function api(method, path, body) {
  const headers = { Accept: 'application/json' };
  if (body !== undefined) headers['Content-Type'] = 'application/json';
  if (session.token) headers.Authorization = `Bearer ${session.token}`;
  let resp;
  try {
    resp = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  } catch (e) {
    throw new ApiError(0, null, `Cannot reach the ground server (${e.message}). Check that groundops is running.`);
  }
  const text = await resp.text();
  let data = null;
  if (text) { try { data = JSON.parse(text); } catch { data = text; } }
  if (!resp.ok) {
    const msg = detailMessage(data) || `${resp.status} ${resp.statusText}`;
    const err = new ApiError(resp.status, data && typeof data === 'object' ? data.detail : data, msg);
    if (resp.status === 401 && path !== '/api/login') emit('session:expired', msg);
    throw err;
  }
  return data;
}

// ============================================================================================
// model: the live state, updated from the stream, announcing changes on the bus
// ============================================================================================

const STALE_DEFAULT_MS = 30000;  // before a packet's period is known (two receptions)
const STALE_MIN_MS = 3000;
const STALE_PERIODS = 3.5;       // missed periods before a value is greyed
const EVENT_KEEP = 1000;
const COMMAND_KEEP = 300;

const model = {
  config: {},
  /** name → {name, packet, unit, type, description, value, raw, obt_ns, ground_ns, limit, stale, t_ms, srvStale} */
  params: new Map(),
  /** packet → {last_ms, period_ms} from successive TM reception times */
  packets: new Map(),
  link: {},
  tmSinceLink: 0,     // TM messages since the last link figures, to keep the count live between them
  lastObtNs: null,
  events: [],         // newest first
  eventIds: new Set(),
  alarms: new Map(),  // id → alarm
  commands: new Map(),  // id → command record
  catalogue: [],
  clock: { offsetMs: 0, lastHeartbeatPerf: null, haveServerTime: false },
  /** Dictionary facts from GET /api/console/meta: {parameters: {name: {unit, limits, mode_limits, enum}}, …}. */
  meta: null,
  /** GET /api/authority: {holder: null | {kind, name, user, since_ns, consent}}. */
  authority: { holder: null },
  /** Procedure runs by id (WebSocket `procedure` messages and GET /api/runs). */
  runs: new Map(),
  /** null (live) or {file, t_ns (replay clock, ground ns), playing, speed}. */
  replay: null,

  /** Best estimate of the server's ground time, ms since epoch (the replay clock in replay). */
  groundNowMs() {
    if (this.replay && Number.isFinite(this.replay.t_ns)) return this.replay.t_ns / 1e6;
    return Date.now() + this.clock.offsetMs;
  },

  /** The live mode of the vehicle as telemetered (null before the first GNC packet). */
  mode() { const r = this.params.get(this.config?.mode_parameter || 'gnc_mode'); return r ? r.value : null; },

  /** Limit ranges of a parameter in a mode: {warning: [lo, hi], critical: [lo, hi]} or null. */
  limitsFor(name, mode = this.mode()) {
    const p = this.meta?.parameters?.[name];
    if (!p) return null;
    return (mode != null && p.mode_limits && p.mode_limits[mode]) || p.limits || null;
  },

  setAuthority(a) {
    if (!a || typeof a !== 'object') return;
    this.authority = { ...a, holder: a.holder ?? null };
    emit('authority:changed', this.authority);
  },

  upsertRun(r) {
    if (!r || r.id == null) return;
    const { type, ...rec } = r;
    const old = this.runs.get(String(rec.id));
    // Snapshots are pushed from more than one server thread and can overtake each other: the
    // as-run entry count only grows, and an ended run never runs again.
    if (old && ((old.done && !rec.done) || (Number(rec.asrun_entries) < Number(old.asrun_entries)))) return;
    this.runs.set(String(rec.id), { ...(old || {}), ...rec });
    emit('run:updated', this.runs.get(String(rec.id)));
  },

  reset() {
    this.params.clear(); this.packets.clear(); this.link = {}; this.tmSinceLink = 0;
    this.lastObtNs = null; this.events = []; this.eventIds.clear(); this.alarms.clear();
    this.commands.clear(); this.runs.clear();
  },

  /**
   * Replace every value from a parameter list (a snapshot). When the list names the same
   * parameters as the table already has, rows are updated in place (a replay seek must not
   * rebuild the table); otherwise the structure is rebuilt.
   */
  replaceParams(list) {
    const arr = (Array.isArray(list) ? list : []).filter((p) => p && typeof p.name === 'string');
    const same = arr.length === this.params.size && arr.every((p) => this.params.has(p.name));
    if (!same) { this.setParams(arr); return; }
    const changed = [];
    for (const p of arr) {
      const rec = this.params.get(p.name);
      rec.value = p.value; rec.limit = p.limit ?? null; rec.obt_ns = p.obt_ns; rec.ground_ns = p.ground_ns;
      if ('raw' in p) rec.raw = p.raw; else delete rec.raw;
      rec.t_ms = nsToMs(p.ground_ns); rec.srvStale = p.stale === true; rec.live = false; rec.stale = rec.srvStale;
      changed.push(p.name);
    }
    this.packets.clear();
    emit('params:changed', changed);
  },

  setParams(list) {
    this.params.clear();
    for (const p of Array.isArray(list) ? list : []) {
      if (!p || typeof p.name !== 'string') continue;
      const t = nsToMs(p.ground_ns);
      this.params.set(p.name, { ...p, limit: p.limit ?? null, t_ms: t, srvStale: p.stale === true, live: false });
    }
    this.recomputeStale();
    emit('params:structure');
  },

  applyTm(m) {
    const params = m.params && typeof m.params === 'object' ? m.params : {};
    const tMs = Number.isFinite(nsToMs(m.ground_ns)) ? nsToMs(m.ground_ns) : this.groundNowMs();
    if (m.packet != null) {
      const pk = this.packets.get(m.packet) || { last_ms: null, period_ms: null };
      if (pk.last_ms != null && tMs > pk.last_ms) {
        const dt = Math.min(Math.max(tMs - pk.last_ms, 20), 120000);
        // EWMA so one decimated or late packet does not swing the staleness threshold.
        pk.period_ms = pk.period_ms == null ? dt : 0.8 * pk.period_ms + 0.2 * dt;
      }
      pk.last_ms = tMs;
      this.packets.set(m.packet, pk);
    }
    const changed = [];
    let added = false;
    for (const name in params) {
      const pv = params[name];
      let rec = this.params.get(name);
      if (!rec) {
        rec = { name, packet: m.packet ?? null, unit: '', type: '', description: '', limit: null };
        this.params.set(name, rec);
        added = true;
      }
      if (pv !== null && typeof pv === 'object' && !Array.isArray(pv)) {
        if ('value' in pv) rec.value = pv.value;
        if ('limit' in pv) rec.limit = pv.limit ?? null;
        if ('raw' in pv) rec.raw = pv.raw;
        rec.srvStale = pv.stale === true;
      } else {
        rec.value = pv;   // tolerate a bare value
        rec.srvStale = false;
      }
      if (m.packet != null) rec.packet = rec.packet ?? m.packet;
      if (m.obt_ns != null) rec.obt_ns = m.obt_ns;
      if (m.ground_ns != null) rec.ground_ns = m.ground_ns;
      rec.t_ms = tMs;
      rec.live = true;
      rec.stale = rec.srvStale;
      changed.push(name);
    }
    if (m.obt_ns != null && (this.lastObtNs == null || Number(m.obt_ns) >= Number(this.lastObtNs) || this.replay)) this.lastObtNs = m.obt_ns;
    this.tmSinceLink += 1;
    if (window.__bench) benchReceived(m);
    if (added) emit('params:structure');
    emit('params:changed', changed);
    emit('tm:counted');
  },

  /** Grey out values not refreshed within a few periods of their packet (30 s until the period is known). */
  recomputeStale() {
    const now = this.groundNowMs();
    const changed = [];
    for (const rec of this.params.values()) {
      let stale;
      if (!Number.isFinite(rec.t_ms)) stale = true;
      else if (!rec.live && rec.srvStale) stale = true;
      else {
        const pk = this.packets.get(rec.packet);
        const limit = pk?.period_ms ? Math.max(STALE_MIN_MS, STALE_PERIODS * pk.period_ms) : STALE_DEFAULT_MS;
        stale = rec.srvStale || now - rec.t_ms > limit;
      }
      if (stale !== rec.stale) { rec.stale = stale; changed.push(rec.name); }
    }
    if (changed.length) emit('params:changed', changed);
  },

  setLink(l) {
    if (!l || typeof l !== 'object') return;
    const { type, ...rest } = l;
    this.link = { ...this.link, ...rest };
    if ('tm_packets' in rest) this.tmSinceLink = 0;
    emit('link:changed', this.link);
  },

  setEvents(list) {
    this.events = [];
    this.eventIds.clear();
    const arr = (Array.isArray(list) ? list : []).filter((e) => e && typeof e === 'object');
    arr.sort((a, b) => eventTime(b) - eventTime(a));
    for (const e of arr.slice(0, EVENT_KEEP)) { this.events.push(e); if (e.id != null) this.eventIds.add(e.id); }
    emit('events:reset', this.events);
  },

  addEvent(e) {
    if (!e || typeof e !== 'object') return;
    if (e.id != null) {
      if (this.eventIds.has(e.id)) return;
      this.eventIds.add(e.id);
    }
    this.events.unshift(e);
    if (this.events.length > EVENT_KEEP) {
      const old = this.events.pop();
      if (old.id != null) this.eventIds.delete(old.id);
    }
    emit('events:added', e);
  },

  setAlarms(list) {
    this.alarms.clear();
    for (const a of Array.isArray(list) ? list : []) if (a && a.id != null) this.alarms.set(String(a.id), a);
    emit('alarms:changed');
  },

  upsertAlarm(a) {
    if (!a || a.id == null) return;
    const { type, ...rest } = a;
    const key = String(a.id);
    this.alarms.set(key, { ...(this.alarms.get(key) || {}), ...rest });
    emit('alarms:changed');
  },

  /** Keep whichever copy of a command record has progressed further (WS and POST reply race). */
  upsertCommand(r) {
    if (!r || r.id == null) return null;
    const { type, ...rec } = r;
    const key = String(rec.id);
    const old = this.commands.get(key);
    if (old && progress(old) > progress(rec)) return old;
    this.commands.set(key, { ...(old || {}), ...rec });
    if (this.commands.size > COMMAND_KEEP) {
      const oldest = [...this.commands.values()].sort(byCommandTime)[this.commands.size - 1];
      this.commands.delete(String(oldest.id));
    }
    emit('command:updated', this.commands.get(key));
    return this.commands.get(key);
  },

  heartbeat(m) {
    const ms = nsToMs(m.ground_ns);
    if (Number.isFinite(ms)) {
      this.clock.offsetMs = ms - Date.now();
      this.clock.haveServerTime = true;
    }
    this.clock.lastHeartbeatPerf = performance.now();
    // Live packet and gap counts (not in replay: the link shown is the recording's).
    if (m.link && typeof m.link === 'object' && !this.replay) this.setLink(m.link);
    emit('heartbeat', m);
  },
};

function eventTime(e) {
  const g = nsToMs(e.ground_ns);
  if (Number.isFinite(g)) return g;
  const o = nsToMs(e.obt_ns);
  return Number.isFinite(o) ? o : 0;
}

/** How far a command record has got: settled stages count double so ok beats pending. */
function progress(r) {
  const st = Array.isArray(r.stages) ? r.stages : [];
  return st.reduce((n, s) => n + (s && s.status && s.status !== 'pending' ? 2 : 1), 0);
}

function commandTime(r) {
  const st = Array.isArray(r.stages) ? r.stages : [];
  const t = nsToMs(st[0]?.ground_ns);
  return Number.isFinite(t) ? t : 0;
}

/** Newest first, by queued time, then by id. */
function byCommandTime(a, b) {
  const d = commandTime(b) - commandTime(a);
  if (d) return d;
  const na = Number(a.id); const nb = Number(b.id);
  if (Number.isFinite(na) && Number.isFinite(nb)) return nb - na;
  return String(b.id).localeCompare(String(a.id));
}

/** Route one WebSocket message into the model; unknown types only go to the bus. */
function handleMessage(m) {
  switch (m.type) {
    case 'snapshot': applySnapshot(m); break;
    case 'tm': model.applyTm(m); break;
    case 'event': { const { type, ...e } = m; model.addEvent(e); break; }
    case 'alarm': model.upsertAlarm(m); break;
    case 'command': model.upsertCommand(m); break;
    case 'link': model.setLink(m); break;
    case 'heartbeat': model.heartbeat(m); break;
    case 'authority': model.setAuthority(m); break;
    case 'procedure': model.upsertRun(m); break;
    default: break;
  }
  if (typeof m.type === 'string') emit(`msg:${m.type}`, m);
}

/** A snapshot replaces the state; any part the server left out is fetched over HTTP instead. */
function applySnapshot(m) {
  const fallback = (path, apply) => { if (!m.replay) api('GET', path).then(apply).catch((e) => console.warn(path, e.message)); };
  if (m.replay) {
    // A replay seek: the recording's state at the replay time, nothing from the live server.
    model.lastObtNs = m.obt_ns ?? null;
    model.replaceParams(m.parameters);
    model.setEvents(m.events || []);
    model.setAlarms(m.alarms || []);
    model.commands.clear();
    for (const r of (m.commands || []).slice().reverse()) model.upsertCommand(r);
    emit('commands:reset');
    model.link = {};
    model.setLink(m.link || {});
    model.setAuthority(m.authority || { holder: null });
    emit('replay:asrun', m.asrun || []);
    return;
  }
  if (Array.isArray(m.parameters)) model.setParams(m.parameters);
  else fallback('/api/parameters', (l) => model.setParams(l));
  if (Array.isArray(m.events)) model.setEvents(m.events);
  else fallback('/api/events?limit=200', (l) => model.setEvents(l));
  if (Array.isArray(m.alarms)) model.setAlarms(m.alarms);
  else fallback('/api/alarms', (l) => model.setAlarms(l));
  if (Array.isArray(m.commands)) for (const r of m.commands) model.upsertCommand(r);
  if (m.link && typeof m.link === 'object') model.setLink(m.link);
  else fallback('/api/link', (l) => model.setLink(l));
}

// ============================================================================================
// stream: WebSocket with reconnect, exponential backoff and a heartbeat watchdog
// ============================================================================================

const BACKOFF_FIRST_MS = 500;
const BACKOFF_MAX_MS = 10000;
const SILENCE_MS = 5000;   // no message at all (heartbeats are 1 s) → assume the socket is dead

const stream = {
  ws: null,
  stopped: true,
  attempt: 0,
  retryTimer: null,
  watchdog: null,
  lastMsgPerf: 0,
  retryAtPerf: null,
  state: 'stopped',   // stopped | connecting | open | waiting

  start() {
    this.stopped = false;
    this.attempt = 0;
    clearInterval(this.watchdog);
    this.watchdog = setInterval(() => this.checkSilence(), 1000);
    this.connect();
  },

  stop() {
    this.stopped = true;
    clearTimeout(this.retryTimer);
    clearInterval(this.watchdog);
    this.drop();
    this.setState('stopped');
  },

  url() {
    const proto = location.protocol === 'https:' ? 'wss' : 'ws';
    return `${proto}://${location.host}/api/stream?batch=true&token=${encodeURIComponent(session.token || '')}`;
  },

  connect() {
    if (this.stopped) return;
    let ws;
    try { ws = new WebSocket(this.url()); } catch (e) { this.reconnectLater(); return; }
    this.ws = ws;
    this.lastMsgPerf = performance.now();
    model.clock.lastHeartbeatPerf = null;   // the heartbeat indicator speaks for this connection only
    this.setState('connecting');
    ws.onopen = () => { if (this.ws === ws) { this.lastMsgPerf = performance.now(); this.setState('open'); } };
    ws.onmessage = (ev) => {
      if (this.ws !== ws) return;
      this.lastMsgPerf = performance.now();
      let m;
      try { m = JSON.parse(ev.data); } catch { return; }
      if (!m || typeof m !== 'object' || Array.isArray(m)) return;
      if (m.type === 'snapshot') this.attempt = 0;   // a full snapshot means the server really accepted us
      // Several messages in one frame (`batch`) cost the page one task instead of many.
      const list = m.type === 'batch' && Array.isArray(m.messages) ? m.messages : [m];
      for (const x of list) {
        if (!x || typeof x !== 'object') continue;
        // In replay the recording drives every view; only heartbeats (server liveness) pass.
        if (model.replay && x.type !== 'heartbeat') continue;
        try { handleMessage(x); } catch (err) { console.error('message handling failed', x.type, err); }
      }
    };
    ws.onerror = () => {};   // a close event always follows
    ws.onclose = () => { if (this.ws === ws) { this.ws = null; this.reconnectLater(); } };
  },

  drop() {
    const ws = this.ws;
    this.ws = null;
    if (ws) { ws.onclose = null; ws.onmessage = null; try { ws.close(1000); } catch { /* already closed */ } }
  },

  checkSilence() {
    if (this.stopped || !this.ws) return;
    // Open but silent, or an upgrade that never completes: both count as a dead connection.
    const limit = this.state === 'open' ? SILENCE_MS : 2 * SILENCE_MS;
    if (performance.now() - this.lastMsgPerf > limit) { this.drop(); this.reconnectLater(); }
  },

  async reconnectLater() {
    if (this.stopped) return;
    this.retryAtPerf = null;
    this.setState('waiting');
    // The browser hides the HTTP status of a refused upgrade: ask /api/me whether the token is still good.
    try { await api('GET', '/api/me'); } catch (e) { if (e.status === 401 || this.stopped) return; }
    if (this.stopped) return;
    const base = Math.min(BACKOFF_MAX_MS, BACKOFF_FIRST_MS * 2 ** this.attempt);
    const delay = base * (0.8 + 0.4 * Math.random());   // jitter so many consoles do not reconnect in step
    this.attempt += 1;
    this.retryAtPerf = performance.now() + delay;
    clearTimeout(this.retryTimer);
    this.retryTimer = setTimeout(() => this.connect(), delay);
    this.setState('waiting');
  },

  setState(s) { this.state = s; emit('stream:state', s); },
};


// ============================================================================================
// bench hook: with window.__bench set (groundops bench console), record when each TM packet's
// values reach the DOM, keyed by packet sequence count
// ============================================================================================

const benchPending = new Map();   // packet → [[seq, received epoch ms], …] not yet drawn

function benchNow() { return performance.timeOrigin + performance.now(); }

function benchReceived(m) {
  const b = window.__bench;
  if (!b || m.packet == null || m.seq == null) return;
  const t = benchNow();
  if (!benchPending.has(m.packet)) benchPending.set(m.packet, []);
  benchPending.get(m.packet).push([m.seq, t, Number(m.ground_ns) / 1e6]);
  b.received = (b.received || 0) + 1;
  if (b.recvs) b.recvs.push([m.seq, t, Number(m.ground_ns) / 1e6]);
}

/** Called by a view right after it wrote a packet's values into the visible DOM. */
function benchDrawn(packets) {
  const b = window.__bench;
  if (!b) return;
  const t = benchNow();
  if (!b.draws) b.draws = [];
  for (const pk of packets) {
    const list = benchPending.get(pk);
    if (!list || !list.length) continue;
    for (const [seq, tr, tg] of list) b.draws.push([pk, seq, tr, t, tg]);
    list.length = 0;
  }
}

const framePending = new Set();

/**
 * Run `fn` once on the next animation frame (or within 250 ms when the tab is hidden and
 * frames stop), however often this is called with the same `key` before then: a burst of
 * updates is drawn once.
 */
function frameOnce(key, fn) {
  if (framePending.has(key)) return;
  framePending.add(key);
  const run = () => { if (framePending.delete(key)) fn(); };
  requestAnimationFrame(run);
  setTimeout(run, 250);
}

export {
  $, h, pad, isNum, nsToMs, fmtUtc, fmtUtcMs, fmtDoy, fmtDuration, fmtNumber, fmtValue, fmtArgs,
  INT_TYPE, FLOAT_TYPE, bus, on, emit, session, ApiError, detailMessage, api, model, eventTime,
  progress, byCommandTime, handleMessage, applySnapshot, stream, benchDrawn, frameOnce,
  STALE_DEFAULT_MS,
};
