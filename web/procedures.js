/**
 * Procedures: the library (GET /api/procedures), a procedure's source with the running line and
 * step highlighted, its parameters, runs with their controls (pause, resume, step, retry, skip,
 * abort), prompts answered in the page, and the as-run log (GET /api/runs/{id}/asrun).
 *
 * Run snapshots come from POST replies, GET /api/runs and the stream's `procedure` messages
 * (≤ 10 per second per run); the view follows the newest run unless the user picks another.
 * A snapshot's `line` counts in the file named by its `file`: while the run is inside a
 * procedure it runs through call(...), the source shown is that procedure's
 * (GET /api/runs/{id}/source?file=NAME), and the run state names the file.
 */

import { $, h, api, fmtUtc, fmtValue, frameOnce, model, on, session } from './core.js';

const ACTIVE = new Set(['loaded', 'running', 'waiting', 'paused', 'failed']);
const ENDED = new Set(['completed', 'aborted']);

export const proceduresView = {
  library: [],
  selected: null,     // {name, source, params, …}
  fields: [],
  runId: null,        // the run shown
  sourceFor: null,    // procedure (file) name whose source is rendered
  sourceFetch: null,  // "run/file" of a called procedure's source being fetched
  lines: [],
  asrunTimer: null,
  asrunFor: null,

  init() {
    $('#proc-reload').addEventListener('click', () => this.loadLibrary());
    $('#proc-run').addEventListener('click', () => this.run());
    for (const b of document.querySelectorAll('#view-procedures .run-ctl')) b.addEventListener('click', () => this.control(b.dataset.action));
    on('console:started', () => { this.loadLibrary(); this.loadRuns(); });
    on('run:updated', (r) => this.onRun(r));
    on('replay:state', () => this.renderControls());
    on('msg:snapshot', (m) => { if (!m.replay) this.loadRuns(); });
    // Safety net under the stream: the run being watched is re-read every 2 s until it ends.
    setInterval(() => {
      const r = this.run_();
      if (r && !r.done && !model.replay && session.current) api('GET', `/api/runs/${encodeURIComponent(r.id)}`).then((x) => model.upsertRun(x)).catch(() => {});
    }, 2000);
  },

  async loadLibrary() {
    const ul = $('#proc-list');
    try {
      const list = await api('GET', '/api/procedures');
      this.library = Array.isArray(list) ? list : [];
      ul.replaceChildren(...this.library.map((p) => h('li', {
        dataset: { proc: p.name, status: p.status || '' }, tabindex: 0,
        class: this.selected?.name === p.name ? 'selected' : '',
        onclick: () => this.select(p.name), onkeydown: (e) => { if (e.key === 'Enter') this.select(p.name); },
      }, h('span', { class: 'mono p-name', text: p.name }), h('span', { class: `p-status st-${p.status}`, text: p.status || '' }),
      h('div', { class: 'dim p-title', text: p.title || '' }))));
      if (!this.library.length) ul.append(h('li', { class: 'empty dim', text: 'No procedures in the library.' }));
    } catch (e) {
      if (e.status !== 401) ul.replaceChildren(h('li', { class: 'error', text: `Could not list procedures: ${e.message}` }));
    }
  },

  async loadRuns() {
    try {
      const runs = await api('GET', '/api/runs');
      for (const r of (Array.isArray(runs) ? runs : []).slice().reverse()) model.upsertRun(r);
      this.renderRunList();
    } catch (e) {
      if (e.status !== 401) console.warn('runs', e.message);
    }
  },

  async select(name, keepRun = false) {
    $('#proc-error').textContent = '';
    try {
      const p = await api('GET', `/api/procedures/${encodeURIComponent(name)}`);
      this.selected = p;
      this.sourceFetch = null;   // a called file's source still in flight belongs to the old one
      for (const li of document.querySelectorAll('#proc-list li')) li.classList.toggle('selected', li.dataset.proc === name);
      $('#proc-title').textContent = p.title || p.name;
      $('#proc-status').textContent = `${p.name} · ${p.status || '?'}${p.scenario ? ` · scenario ${p.scenario}` : ''}`;
      $('#proc-header').replaceChildren(
        h('div', { text: p.purpose || '' }),
        p.preconditions?.length ? h('div', { class: 'dim' }, 'Preconditions: ', p.preconditions.join('; ')) : null);
      this.buildParams(p.params || {});
      this.renderSource(p.name, p.source || '');
      if (!keepRun) {
        const runs = [...model.runs.values()].filter((r) => r.procedure === name);
        this.runId = runs.length ? String(runs[runs.length - 1].id) : null;
      }
      this.renderRun();
    } catch (e) {
      if (e.status !== 401) $('#proc-error').textContent = `Could not open ${name}: ${e.message}`;
    }
  },

  buildParams(params) {
    const form = $('#proc-params');
    this.fields = [];
    const rows = Object.entries(params).map(([name, def]) => {
      const kind = typeof def === 'number' ? 'number' : typeof def === 'boolean' ? 'bool' : typeof def === 'string' ? 'text' : 'json';
      const input = kind === 'bool'
        ? h('input', { type: 'checkbox', name: `p-${name}`, checked: def })
        : h('input', { type: 'text', name: `p-${name}`, class: 'mono', value: kind === 'json' ? (def == null ? '' : JSON.stringify(def)) : String(def), placeholder: kind === 'json' ? 'default (JSON to set)' : '' });
      const err = h('div', { class: 'arg-error', dataset: { arg: name } });
      const f = { name, kind, def, input, err };
      input.addEventListener('input', () => this.validate());
      this.fields.push(f);
      return h('div', { class: 'arg' }, h('label', { class: 'mono', text: name }), h('div', { class: 'arg-input' }, input, h('span', { class: 'dim small', text: kind === 'json' ? 'JSON' : kind })), err);
    });
    form.replaceChildren(...(rows.length ? rows : [h('div', { class: 'dim', text: 'No parameters.' })]));
    this.validate();
  },

  read(f) {
    if (f.kind === 'bool') return { ok: true, value: f.input.checked };
    const text = f.input.value.trim();
    if (f.kind === 'number') {
      const x = Number(text);
      return text !== '' && Number.isFinite(x) ? { ok: true, value: x } : { ok: false, message: `${f.name} must be a number` };
    }
    if (f.kind === 'text') return { ok: true, value: f.input.value };
    if (text === '') return { ok: true, skip: true };
    try { return { ok: true, value: JSON.parse(text) }; } catch { return { ok: false, message: `${f.name}: not valid JSON` }; }
  },

  validate() {
    let ok = true;
    for (const f of this.fields) {
      const r = this.read(f);
      f.err.textContent = r.ok ? '' : r.message;
      f.input.classList.toggle('invalid', !r.ok);
      if (!r.ok) ok = false;
    }
    this.paramsOk = ok;
    this.renderControls();
    return ok;
  },

  async run() {
    if (!this.selected || !this.validate()) return;
    const params = {};
    for (const f of this.fields) { const r = this.read(f); if (!r.skip) params[f.name] = r.value; }
    $('#proc-error').textContent = '';
    $('#proc-run').disabled = true;
    try {
      const snap = await api('POST', `/api/procedures/${encodeURIComponent(this.selected.name)}/run`, { params });
      this.runId = String(snap.id);
      model.upsertRun(snap);
    } catch (e) {
      if (e.status !== 401) $('#proc-error').textContent = `Not started (${e.status || 'no server'}): ${e.message}`;
    } finally {
      this.renderControls();
    }
  },

  async control(action) {
    const r = this.run_();
    if (!r) return;
    $('#proc-error').textContent = '';
    try {
      model.upsertRun(await api('POST', `/api/runs/${encodeURIComponent(r.id)}/${action}`));
    } catch (e) {
      if (e.status !== 401) $('#proc-error').textContent = `${action}: ${e.message}`;
    }
  },

  async answer(text) {
    const r = this.run_();
    if (!r) return;
    $('#proc-error').textContent = '';
    for (const b of document.querySelectorAll('#run-prompt button')) b.disabled = true;
    try {
      model.upsertRun(await api('POST', `/api/runs/${encodeURIComponent(r.id)}/answer`, { answer: text }));
    } catch (e) {
      if (e.status !== 401) $('#proc-error').textContent = `answer: ${e.message}`;
      for (const b of document.querySelectorAll('#run-prompt button')) b.disabled = false;
    }
  },

  run_() { return this.runId != null ? model.runs.get(this.runId) : null; },

  onRun(r) {
    // Follow a new run as it appears (started here or elsewhere) unless one is being watched live.
    const cur = this.run_();
    if (this.runId == null || (cur && cur.done && String(r.id) !== this.runId && !r.done)) this.runId = String(r.id);
    this.scheduleRunList();
    if (String(r.id) !== this.runId) return;
    if (r.procedure && this.selected?.name !== r.procedure) { this.select(r.procedure, true); return; }
    this.scheduleRender();
  },

  scheduleRender() { frameOnce('procedures:run', () => this.renderRun()); },

  runListPending: false,
  scheduleRunList() {
    if (this.runListPending) return;
    this.runListPending = true;
    setTimeout(() => { this.runListPending = false; this.renderRunList(); }, 100);
  },

  renderRunList() {
    const runs = [...model.runs.values()].reverse();
    const active = runs.filter((r) => !r.done).length;
    const badge = $('#run-badge');
    badge.hidden = !active;
    badge.textContent = active ? String(active) : '';
    const ul = $('#run-list');
    ul.replaceChildren(...runs.slice(0, 30).map((r) => h('li', {
      dataset: { run: r.id, state: r.state }, class: String(r.id) === this.runId ? 'selected' : '', tabindex: 0,
      onclick: () => { this.runId = String(r.id); if (r.procedure) this.select(r.procedure, true); this.renderRunList(); },
    }, h('span', { class: 'mono', text: r.procedure }), h('span', { class: `run-state mono`, dataset: { state: r.state }, text: r.state }),
    h('span', { class: 'dim', text: r.user || '' }))));
    if (!runs.length) ul.append(h('li', { class: 'empty dim', text: 'No runs yet.' }));
  },

  renderSource(name, source) {
    this.sourceFor = name;
    const ol = $('#proc-source');
    ol.dataset.file = name;
    this.lines = source.split('\n').map((text, i) => h('li', { dataset: { line: i + 1 } }, h('code', { text: text || ' ' })));
    ol.replaceChildren(...this.lines);
    this.curLine = null;
    this.stepLinesKey = null;
  },

  renderRun() {
    const r = this.run_();
    const state = $('#run-state');
    if (!r) {
      state.textContent = '';
      state.dataset.state = '';
      $('#run-prompt').hidden = true;
      $('#run-failure').hidden = true;
      $('#run-steps').replaceChildren();
      $('#asrun tbody').replaceChildren();
      $('#asrun-md').hidden = true; $('#asrun-html').hidden = true;
      this.highlight(null);
      this.renderControls();
      return;
    }
    const file = r.file || r.procedure;
    const inCall = file !== r.procedure;
    state.textContent = `run ${r.id} · ${r.state}${r.holding ? ' (holding)' : ''} · step ${r.step ?? '—'} · line ${r.line ?? '—'}${inCall ? ` of ${file}` : ''} · ${r.user ?? ''}`;
    state.dataset.state = r.state || '';
    state.dataset.step = r.step ?? '';
    state.dataset.line = r.line ?? '';
    state.dataset.file = file ?? '';
    const steps = Array.isArray(r.steps) ? r.steps : [];
    if (this.showSource(r, file)) this.highlight(r.line, steps.filter((s) => (s.file || r.procedure) === file));
    // steps (a called procedure's steps are listed too; the latest mark of the current label)
    const idx = steps.map((s) => s.label).lastIndexOf(r.step);
    $('#run-steps').replaceChildren(...steps.map((s, i) => h('li', {
      class: r.state === 'completed' || i < idx ? 'done' : i === idx ? 'current' : '',
      dataset: { step: s.label },
    }, h('span', { text: s.label }), h('span', { class: 'dim mono', text: ` line ${s.line}` }))));
    // prompt
    const pr = r.prompt;
    const box = $('#run-prompt');
    if (pr && !r.done) {
      box.hidden = false;
      $('#run-prompt-q').textContent = pr.question;
      const choices = Array.isArray(pr.choices) ? pr.choices : [];
      const key = JSON.stringify([r.id, pr.question, choices]);
      if (box.dataset.key !== key) {
        box.dataset.key = key;
        const off = !!model.replay || !['operator', 'flight_director'].includes(session.role);
        if (choices.length) {
          $('#run-prompt-choices').replaceChildren(...choices.map((c) => h('button', { type: 'button', class: 'choice', dataset: { choice: c }, disabled: off, text: String(c), onclick: () => this.answer(String(c)) })));
        } else {
          const input = h('input', { type: 'text', class: 'mono', 'aria-label': 'answer' });
          $('#run-prompt-choices').replaceChildren(input, h('button', { type: 'button', class: 'choice', disabled: off, text: 'Answer', onclick: () => this.answer(input.value) }));
        }
      }
    } else {
      box.hidden = true;
      box.dataset.key = '';
    }
    // failure
    const fail = $('#run-failure');
    if (r.failure && r.state === 'failed') {
      fail.hidden = false;
      fail.replaceChildren(h('strong', { text: `Failed in step ${r.failure.step ?? '?'} (line ${r.failure.line ?? '?'}): ` }), r.failure.error || r.failure.what || '',
        h('div', { class: 'dim', text: r.holding ? 'The run holds: Retry, Skip or Abort.' : '' }));
    } else if (r.error && ENDED.has(r.state)) {
      fail.hidden = false;
      fail.textContent = r.error;
    } else fail.hidden = true;
    const md = $('#asrun-md'); const ht = $('#asrun-html');
    md.hidden = false; ht.hidden = false;
    // The log exports need the bearer token: fetch and open as a blob rather than a bare link.
    md.onclick = (e) => { e.preventDefault(); this.openExport(r.id, 'md'); };
    ht.onclick = (e) => { e.preventDefault(); this.openExport(r.id, 'html'); };
    md.href = '#'; ht.href = '#';
    this.renderControls();
    this.scheduleAsrun(r);
  },

  /** The source of `file` is shown (true), or is being fetched for the run (false). */
  showSource(r, file) {
    if (file === this.sourceFor) return true;
    if (r.procedure !== this.selected?.name) return false;
    if (file === r.procedure) { this.renderSource(file, this.selected.source || ''); return true; }
    const key = `${r.id}/${file}`;
    if (this.sourceFetch === key) return false;
    this.sourceFetch = key;
    api('GET', `/api/runs/${encodeURIComponent(r.id)}/source?file=${encodeURIComponent(file)}`)
      .then((x) => {
        if (this.sourceFetch !== key) return;   // another run or procedure was selected since
        this.sourceFetch = null;
        this.renderSource(file, x.source || '');
        this.scheduleRender();
      }, () => {});   // a failed fetch keeps its key, so it is not asked again every snapshot
    return false;
  },

  highlight(line, steps = []) {
    const prev = this.curLine;
    if (prev != null && this.lines[prev - 1]) this.lines[prev - 1].classList.remove('current');
    const stepLines = new Set((steps || []).map((s) => s.line));
    if (this.stepLinesKey !== [...stepLines].join(',')) {
      this.stepLinesKey = [...stepLines].join(',');
      this.lines.forEach((li, i) => li.classList.toggle('step-line', stepLines.has(i + 1)));
    }
    this.curLine = line ?? null;
    const li = line != null ? this.lines[line - 1] : null;
    if (li) {
      li.classList.add('current');
      const box = $('#proc-source').parentElement;
      const top = li.offsetTop; const bottom = top + li.offsetHeight;
      if (top < box.scrollTop || bottom > box.scrollTop + box.clientHeight) box.scrollTop = Math.max(0, top - box.clientHeight / 3);
    }
    $('#proc-source').dataset.current = line ?? '';
  },

  renderControls() {
    const r = this.run_();
    const canRun = ['operator', 'flight_director'].includes(session.role) && !model.replay;
    const busy = [...model.runs.values()].some((x) => !x.done);
    $('#proc-run').disabled = !this.selected || !canRun || busy || this.paramsOk === false;
    $('#proc-run').title = busy ? 'Another run is active: one procedure commands the vehicle at a time' : canRun ? 'Start a run' : 'Operators and flight directors run procedures (not in replay)';
    const mine = r && (r.user === session.user || session.role === 'flight_director');
    const st = r?.state;
    const allow = {
      pause: ['running', 'waiting'].includes(st),
      resume: st === 'paused',
      step: ['paused', 'running', 'waiting'].includes(st),
      retry: st === 'failed' && !!r?.holding,
      skip: st === 'failed' && !!r?.holding,
      abort: !!r && !r.done && ACTIVE.has(st),
    };
    for (const b of document.querySelectorAll('#view-procedures .run-ctl')) b.disabled = !canRun || !mine || !allow[b.dataset.action];
  },

  scheduleAsrun(r) {
    // The as-run log is fetched at most twice a second while the run changes, and once at its end.
    if (this.asrunTimer && this.asrunFor === r.id && !r.done) return;
    clearTimeout(this.asrunTimer);
    this.asrunFor = r.id;
    this.asrunTimer = setTimeout(() => { this.asrunTimer = null; this.loadAsrun(r.id); }, r.done ? 50 : 500);
  },

  async loadAsrun(id) {
    try {
      const entries = await api('GET', `/api/runs/${encodeURIComponent(id)}/asrun`);
      if (String(id) !== this.runId) return;
      renderAsrun($('#asrun tbody'), Array.isArray(entries) ? entries : []);
    } catch (e) {
      if (e.status !== 401) console.warn('asrun', e.message);
    }
  },

  async openExport(id, format) {
    try {
      const resp = await fetch(`/api/runs/${encodeURIComponent(id)}/asrun?format=${format}`, { headers: { Authorization: `Bearer ${session.token}` } });
      if (!resp.ok) throw new Error(`${resp.status}`);
      const blob = new Blob([await resp.text()], { type: format === 'html' ? 'text/html' : 'text/plain' });
      window.open(URL.createObjectURL(blob), '_blank', 'noopener');
    } catch (e) {
      $('#proc-error').textContent = `Could not export the as-run log: ${e.message}`;
    }
  },
};

/** As-run entries into a table body (also used by the replay view). */
export function renderAsrun(tbody, entries) {
  const rows = entries.slice(-500).map((e) => h('tr', { dataset: { kind: e.kind ?? '', ok: e.ok == null ? '' : String(e.ok) }, class: e.ok === false ? 'bad' : '' },
    h('td', { class: 'mono dim', text: fmtUtc(e.obt_ns ?? e.ground_ns, false) }),
    h('td', { class: 'mono', text: e.kind ?? '' }),
    h('td', { class: 'dim', text: e.step ?? '' }),
    h('td', { text: e.text ?? fmtValue(e.data) }),
    h('td', { class: 'mono', text: e.ok == null ? '' : e.ok ? 'PASS' : 'FAIL' })));
  tbody.replaceChildren(...rows);
  const wrap = tbody.closest('.scroll');
  if (wrap) wrap.scrollTop = wrap.scrollHeight;
}
