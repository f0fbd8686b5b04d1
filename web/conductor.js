/**
 * Test conductor panel (role conductor): scenario reset, sim speed, pause / resume / step and
 * fault injection through POST /api/simctl. The sim's reply (ok, message, state with
 * known_faults) is shown as it comes back.
 */

import { $, h, api, fmtValue, model, on, session } from './core.js';

/** Parameters each fault takes (onboard_sim Spacecraft.inject_fault), as editable templates. */
const FAULT_TEMPLATES = {
  rate_spike: { axis: 'x', delta_dps: 2.0 },
  sun_sensors_blind: { enabled: true },
  star_sensor_blind: { enabled: true },
  thruster_failed_off: { index: 0, enabled: true },
  thruster_stuck_on: { index: 0, enabled: true },
  main_engine_failed_off: { enabled: true },
  main_engine_stuck_on: { enabled: true },
  sensor_failed: { sensor: 'SSU', enabled: true },
  llrf_failed: { index: 1, enabled: true },
  llrf_silent: { index: 1, enabled: true },
  llrf_bias: { index: 1, bias_m: 500.0 },
  slrf_failed: { index: 1, enabled: true },
  clear: {},
};

export const conductorView = {
  faults: Object.keys(FAULT_TEMPLATES),

  init() {
    $('#cond-reset').addEventListener('click', () => {
      const scenario = $('#cond-scenario').value;
      const seed = Number($('#cond-seed').value);
      if (!Number.isInteger(seed) || seed < 0) { this.show({ ok: false, message: 'seed must be a whole number ≥ 0' }); return; }
      if (!window.confirm(`Reset the sim to scenario ${scenario} (seed ${seed})? The vehicle state is lost.`)) return;
      this.send({ op: 'reset', scenario, seed });
    });
    $('#cond-speed-set').addEventListener('click', () => {
      const v = $('#cond-speed').value;
      this.send({ op: 'speed', factor: v === 'max' ? 'max' : Number(v) });
    });
    $('#cond-pause').addEventListener('click', () => this.send({ op: 'pause' }));
    $('#cond-resume').addEventListener('click', () => this.send({ op: 'resume' }));
    $('#cond-step').addEventListener('click', () => this.send({ op: 'step', count: Number($('#cond-step-count').value) || 1 }));
    $('#cond-status').addEventListener('click', () => this.send({ op: 'status' }));
    $('#cond-fault').addEventListener('change', () => this.template());
    $('#cond-inject').addEventListener('click', () => this.inject());
    $('#cond-clear').addEventListener('click', () => this.send({ op: 'fault', fault: 'clear', params: {} }));
    on('meta:loaded', () => this.fillScenarios());
    on('console:started', () => { this.renderRole(); if (session.role === 'conductor') this.send({ op: 'status' }, true); });
    on('replay:state', () => this.renderRole());
    this.fillFaults();
  },

  fillScenarios() {
    const list = model.meta?.scenarios || [];
    const sel = $('#cond-scenario');
    const keep = sel.value;
    sel.replaceChildren(...list.map((s) => h('option', { value: s, text: s })));
    if (list.includes(keep)) sel.value = keep;
  },

  fillFaults() {
    const sel = $('#cond-fault');
    const keep = sel.value;
    sel.replaceChildren(...this.faults.map((f) => h('option', { value: f, text: f })));
    sel.value = this.faults.includes(keep) ? keep : this.faults[0];
    this.template();
  },

  template() {
    const f = $('#cond-fault').value;
    $('#cond-fault-params').value = JSON.stringify(FAULT_TEMPLATES[f] ?? {});
  },

  renderRole() {
    const ok = session.role === 'conductor' && !model.replay;
    for (const el of document.querySelectorAll('#conductor-panel button, #conductor-panel select, #conductor-panel input')) el.disabled = !ok;
    $('#cond-role-note').textContent = ok ? '' : model.replay ? 'not during a replay' : `only a conductor drives the sim (you are ${session.role ?? 'not logged in'})`;
  },

  inject() {
    const fault = $('#cond-fault').value;
    let params;
    try { params = JSON.parse($('#cond-fault-params').value || '{}'); } catch { this.show({ ok: false, message: 'The fault parameters are not valid JSON, e.g. {"axis": "x", "delta_dps": 2}' }); return; }
    if (!params || typeof params !== 'object' || Array.isArray(params)) { this.show({ ok: false, message: 'The fault parameters must be a JSON object' }); return; }
    this.send({ op: 'fault', fault, params });
  },

  async send(body, quiet = false) {
    try {
      const res = await api('POST', '/api/simctl', body);
      this.show(res, body);
    } catch (e) {
      if (e.status !== 401 && !quiet) this.show({ ok: false, message: `${e.status || ''} ${e.message}`.trim() }, body);
    }
  },

  show(res, body = null) {
    const el = $('#cond-reply');
    el.dataset.ok = res?.ok ? 'true' : 'false';
    el.dataset.op = body?.op ?? '';
    el.textContent = `${res?.ok ? 'OK' : 'REFUSED'}${body ? ` ${body.op}${body.fault ? ` ${body.fault}` : ''}` : ''}: ${res?.message ?? ''}`;
    const st = res?.state;
    if (st && typeof st === 'object') {
      if (Array.isArray(st.known_faults) && st.known_faults.length) {
        const before = this.faults.join();
        this.faults = st.known_faults.map(String);
        if (this.faults.join() !== before) this.fillFaults();
      }
      $('#cond-state tbody').replaceChildren(...Object.entries(st).map(([k, v]) => h('tr', { dataset: { key: k } },
        h('th', { text: k }), h('td', { text: k.endsWith('_ns') && typeof v === 'number' ? `${v} (${new Date(v / 1e6).toISOString()})` : fmtValue(v) }))));
    }
  },
};
