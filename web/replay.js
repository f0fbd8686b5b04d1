/**
 * Replay: open a recording of the archive (GET /api/archive/files), scrub through it and play
 * it at a chosen speed. While a replay is open the live stream is ignored and every view (tables,
 * plots, mode graph, events, alarms, commands, authority, as-run log, and the 3D view through
 * the server) shows the recording at the replay clock:
 *
 * - a seek asks the server for the state at the replay time (POST /api/archive/replay/seek,
 *   which also moves the 3D view to the archived truth) and applies it like a stream snapshot;
 * - playing fetches the archived messages ahead of the clock in windows (GET
 *   /api/archive/replay) and feeds each to `handleMessage` when the clock passes its time.
 *
 * The replay clock is ground time (MCAP log time); onboard time comes from the packets.
 */

import { $, h, api, emit, fmtUtc, fmtDuration, handleMessage, model, on, stream } from './core.js';
import { renderAsrun } from './procedures.js';

const TICK_MS = 50;
const VIEW_PUSH_MS = 250;
const LOOKAHEAD_S = 3;
const FETCH_LIMIT = 5000;

export const replayView = {
  files: [],
  file: null,         // {name, start_ns, end_ns, current}
  buffer: [],         // fetched messages not yet applied, in time order
  fetchedUntil: null, // ground ns up to which the buffer is complete
  fetching: false,
  seekSeq: 0,
  timer: null,
  lastPerf: 0,
  lastViewPush: 0,
  dragging: false,
  asrun: [],
  asrunPending: false,

  init() {
    $('#replay-refresh').addEventListener('click', () => this.loadFiles());
    $('#replay-open').addEventListener('click', () => this.open($('#replay-file').value));
    $('#replay-live').addEventListener('click', () => this.close());
    $('#replay-bar-live').addEventListener('click', () => this.close());
    $('#replay-play').addEventListener('click', () => this.togglePlay());
    $('#replay-bar-play').addEventListener('click', () => this.togglePlay());
    $('#replay-speed').addEventListener('change', () => { if (model.replay) model.replay.speed = Number($('#replay-speed').value) || 1; });
    const slider = $('#replay-slider');
    let debounce = null;
    slider.addEventListener('input', () => {
      this.dragging = true;
      const t = this.sliderTime();
      this.renderClock(t);
      clearTimeout(debounce);
      debounce = setTimeout(() => this.seek(t), 120);
    });
    slider.addEventListener('change', () => { clearTimeout(debounce); this.dragging = false; this.seek(this.sliderTime()); });
    on('tab:shown', (t) => { if (t === 'replay') this.loadFiles(); });
    on('console:started', () => this.loadFiles());
    on('replay:asrun', (list) => { this.asrun = list.slice(); this.renderAsrun(); });
    on('msg:asrun', (e) => { if (model.replay) { this.asrun.push(e); if (this.asrun.length > 500) this.asrun.shift(); this.scheduleAsrun(); } });
  },

  async loadFiles() {
    try {
      const list = await api('GET', '/api/archive/files');
      this.files = Array.isArray(list) ? list : [];
      const sel = $('#replay-file');
      const keep = sel.value || this.file?.name;
      sel.replaceChildren(...this.files.slice().reverse().map((f) => h('option', {
        value: f.name,
        text: `${f.name}${f.current ? ' (this session, recording)' : ''} · ${f.start_ns ? fmtUtc(f.start_ns) : '?'} · ${f.start_ns && f.end_ns ? fmtDuration((f.end_ns - f.start_ns) / 1e6) : ''} · ${(f.size_bytes / 1e6).toFixed(1)} MB`,
      })));
      if (this.files.some((f) => f.name === keep)) sel.value = keep;
      if (!this.files.length) sel.append(h('option', { value: '', text: 'no recordings in the archive', disabled: true }));
      if (this.file) {
        const f = this.files.find((x) => x.name === this.file.name);
        if (f) { this.file = f; this.renderRange(); }
      }
    } catch (e) {
      if (e.status !== 401) $('#replay-error').textContent = `Could not list recordings: ${e.message}`;
    }
  },

  async open(name) {
    $('#replay-error').textContent = '';
    if (!name) { $('#replay-error').textContent = 'Pick a recording first.'; return; }
    await this.loadFiles();
    const f = this.files.find((x) => x.name === name);
    if (!f || f.start_ns == null) { $('#replay-error').textContent = `Recording ${name} has no readable messages yet.`; return; }
    this.pause();
    this.file = f;
    model.replay = { file: f.name, t_ns: Number(f.start_ns), playing: false, speed: Number($('#replay-speed').value) || 1 };
    // Forget the live state: from here on only the recording speaks.
    model.commands.clear();
    model.runs.clear();
    emit('replay:state', model.replay);
    $('#replay-controls').hidden = false;
    $('#replay-live').hidden = false;
    $('#replay-bar').hidden = false;
    $('#replay-bar-file').textContent = f.name;
    this.renderRange();
    await this.seek(Number(f.start_ns));
  },

  /** Leave the replay; `toLive` reconnects the stream so the live state comes back at once. */
  close(toLive = true) {
    if (!model.replay) return;
    this.pause();
    model.replay = null;
    model.lastObtNs = null;   // the live onboard time comes with the next packet
    this.buffer = [];
    this.fetchedUntil = null;
    this.seekSeq += 1;
    $('#replay-controls').hidden = true;
    $('#replay-live').hidden = true;
    $('#replay-bar').hidden = true;
    model.commands.clear();
    model.runs.clear();
    emit('commands:reset');
    emit('replay:state', null);
    // The 3D view was held on the replay's states; let it draw live telemetry again.
    api('POST', '/api/archive/replay/end').catch(() => {});
    if (toLive) {
      // A fresh connection brings a fresh live snapshot (parameters, events, alarms, commands).
      stream.stop();
      stream.start();
      api('GET', '/api/authority').then((a) => model.setAuthority(a)).catch(() => {});
    }
  },

  sliderTime() {
    const f = this.file;
    return Number(f.start_ns) + Number($('#replay-slider').value) * 1e6;
  },

  renderRange() {
    const f = this.file;
    if (!f) return;
    const spanMs = Math.max(1, (Number(f.end_ns) - Number(f.start_ns)) / 1e6);
    const slider = $('#replay-slider');
    slider.max = String(Math.round(spanMs));
    $('#replay-range').textContent = `${fmtUtc(f.start_ns, false)} … ${fmtUtc(f.end_ns, false)} (${fmtDuration(spanMs)})`;
  },

  renderClock(t) {
    const el = $('#replay-clock');
    el.textContent = fmtUtc(t);
    el.dataset.ns = String(Math.round(t));
    $('#replay-bar-time').textContent = fmtUtc(t);
    if (!this.dragging && this.file) $('#replay-slider').value = String(Math.round((t - Number(this.file.start_ns)) / 1e6));
    const playing = !!model.replay?.playing;
    $('#replay-play').textContent = playing ? 'Pause' : 'Play';
    $('#replay-bar-play').textContent = playing ? 'Pause' : 'Play';
    $('#replay-play').dataset.playing = playing ? 'true' : 'false';
  },

  async seek(t) {
    if (!model.replay || !this.file) return;
    const seq = ++this.seekSeq;
    const f = this.file;
    t = Math.min(Math.max(t, Number(f.start_ns)), Number(f.end_ns));
    model.replay.t_ns = t;
    this.renderClock(t);
    $('#replay-status').textContent = 'seeking…';
    try {
      const res = await api('POST', '/api/archive/replay/seek', { file: f.name, t_ns: Math.round(t), state: true });
      if (seq !== this.seekSeq || !model.replay) return;
      this.buffer = [];
      this.fetchedUntil = Math.round(t) + 1;
      handleMessage(res.snapshot);
      emit('replay:seeked', t);
      $('#replay-status').textContent = res.view ? `3D view: ${res.view}` : (res.truth ? '' : 'no truth recorded near this time');
      $('#replay-clock').dataset.seeked = String(Math.round(t));
    } catch (e) {
      if (e.status !== 401 && seq === this.seekSeq) $('#replay-status').textContent = `seek failed: ${e.message}`;
    }
  },

  togglePlay() { if (model.replay?.playing) this.pause(); else this.play(); },

  play() {
    if (!model.replay) return;
    model.replay.playing = true;
    model.replay.speed = Number($('#replay-speed').value) || 1;
    this.lastPerf = performance.now();
    clearInterval(this.timer);
    this.timer = setInterval(() => this.tick(), TICK_MS);
    this.renderClock(model.replay.t_ns);
  },

  pause() {
    clearInterval(this.timer);
    this.timer = null;
    if (model.replay) { model.replay.playing = false; this.renderClock(model.replay.t_ns); }
  },

  tick() {
    const r = model.replay;
    if (!r || !r.playing) return;
    const now = performance.now();
    const dt = now - this.lastPerf;
    this.lastPerf = now;
    let t = r.t_ns + dt * 1e6 * r.speed;
    const end = Number(this.file.end_ns);
    if (t >= end) {
      t = end;
      // The session being recorded grows: look for more before stopping.
      if (this.file.current) this.loadFiles();
      else this.pause();
    }
    // Never run past what has been fetched: every message up to the clock is applied, in order.
    if (this.fetchedUntil != null && t > this.fetchedUntil - 1) t = Math.max(r.t_ns, this.fetchedUntil - 1);
    r.t_ns = t;
    let n = 0;
    while (this.buffer.length && this.buffer[0].t_ns <= t) {
      const m = this.buffer.shift();
      try { handleMessage(m); } catch (err) { console.error('replay message', err); }
      n += 1;
    }
    if (this.fetchedUntil != null && this.fetchedUntil < t + LOOKAHEAD_S * 1e9 * Math.max(1, r.speed) && this.fetchedUntil < end) this.fetchMore();
    this.renderClock(t);
    if (now - this.lastViewPush > VIEW_PUSH_MS) {
      this.lastViewPush = now;
      api('POST', '/api/archive/replay/seek', { file: this.file.name, t_ns: Math.round(t), state: false }).catch(() => {});
    }
    return n;
  },

  async fetchMore() {
    if (this.fetching || !model.replay) return;
    this.fetching = true;
    const seq = this.seekSeq;
    const from = this.fetchedUntil;
    const win = Math.max(2e9, LOOKAHEAD_S * 2e9 * (model.replay.speed || 1));
    const to = Math.min(from + win, Number(this.file.end_ns) + 1);
    try {
      const q = new URLSearchParams({ file: this.file.name, start_ns: String(Math.round(from)), end_ns: String(Math.round(to)), limit: String(FETCH_LIMIT) });
      const res = await api('GET', `/api/archive/replay?${q}`);
      if (seq !== this.seekSeq || !model.replay) return;
      for (const m of res.messages || []) this.buffer.push(m);
      this.fetchedUntil = res.truncated && res.next_ns != null ? Number(res.next_ns) : to;
    } catch (e) {
      if (e.status !== 401) $('#replay-status').textContent = `replay fetch failed: ${e.message}`;
    } finally {
      this.fetching = false;
    }
  },

  scheduleAsrun() {
    if (this.asrunPending) return;
    this.asrunPending = true;
    setTimeout(() => { this.asrunPending = false; this.renderAsrun(); }, 250);
  },

  renderAsrun() { renderAsrun($('#replay-asrun tbody'), this.asrun); },
};

