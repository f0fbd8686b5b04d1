/**
 * Images: the latest LDS (descent camera) thumbnail, the SSI hazard map over it and the chosen
 * safe spot, with the PCOC's figures of the same moment.
 *
 * Sources (onboard_sim/dictionary.yaml): packet LDS_THUMB (every 2 s) carries `lds_thumb_image`
 * (1024 bytes: 32 × 32 8-bit grey, row-major from the top-left), `lds_hazard_map` (128 bytes:
 * 32 × 32 bits, row-major, MSB first, 1 = hazardous), the spot's cell `lds_thumb_spot_u/v`
 * (column/row, 255 = none), the exposure time `lds_thumb_t_s` (simulation time, s) and the
 * ground size of one cell `lds_thumb_gsd_m` (m, at the image centre). Packet LDS (1 Hz) carries
 * the camera, health, feature counts, lateral velocity solution and the SSI result. `bytes`
 * parameters reach the page as lowercase hex strings (groundops/dictionary.py).
 *
 * The thumbnail exists only with the camera pipeline (VehicleConfig.lds_source "cameras") once
 * a frame was taken: without it the exposure time is NaN (null on the wire), before the first
 * frame it is 0 with an unknown cell size; both read as "no image".
 *
 * The view only reads the model, so it shows a replay exactly as it shows live telemetry, and it
 * greys an image whose packet has gone stale by the model's rule (as every other view).
 *
 * Drawing: nearest-neighbour at an integer SCALE written pixel by pixel into an ImageData (no
 * smoothing anywhere), so the canvas pixel at the centre of cell (u, v) is exactly the sent grey
 * level, or that level tinted red (HAZARD_ALPHA over pure red) on a hazardous cell when the
 * overlay is on. The spot ring is stroked afterwards in a colour no grey or red tint can take.
 */

import { $, h, fmtNumber, fmtUtc, fmtUtcMs, frameOnce, isNum, model, on } from './core.js';

/** Thumbnail side, cells. */
export const THUMB = 32;
/** Canvas pixels per thumbnail cell (integer: nearest-neighbour stays exact). */
export const SCALE = 12;
/** Opacity of the red laid over a hazardous cell. */
export const HAZARD_ALPHA = 0.45;
/** Spot ring colour (RGB): green-cyan, unlike any grey or red-tinted grey. */
export const RING_RGB = [0, 255, 170];
/** Spot ring radius, cells (the lander footprint is about 3 m across, a few cells low down). */
const RING_RADIUS_CELLS = 1.5;
const NO_SPOT = 255;

const THUMB_PARAMS = ['lds_thumb_t_s', 'lds_thumb_gsd_m', 'lds_thumb_spot_u', 'lds_thumb_spot_v', 'lds_thumb_image', 'lds_hazard_map'];

/**
 * Caption rows: id, label, the parameters they read (for staleness) and how to show them.
 * `v(name)` is the parameter's value (null if absent or NaN).
 */
const CAPTION = [
  { id: 'exposure', label: 'Exposure (sim time)', names: ['lds_thumb_t_s'], text: (v) => (isNum(v('lds_thumb_t_s')) ? `${v('lds_thumb_t_s').toFixed(3)} s` : '—') },
  { id: 'obt', label: 'Thumbnail packet OBT (UTC)', names: ['lds_thumb_image'], text: (v, rec) => fmtUtc(rec('lds_thumb_image')?.obt_ns) },
  {
    id: 'gsd', label: 'Ground sample distance', names: ['lds_thumb_gsd_m'],
    text: (v) => (isNum(v('lds_thumb_gsd_m')) ? `${fmtNumber(v('lds_thumb_gsd_m'))} m/cell · ${fmtNumber(THUMB * v('lds_thumb_gsd_m'))} m across` : '—'),
  },
  {
    id: 'camera', label: 'Active camera', names: ['lds_camera_active', 'lds_source'],
    text: (v) => {
      const c = v('lds_camera_active');
      const src = v('lds_source') != null ? ` (source ${v('lds_source')})` : '';
      return `${isNum(c) && c > 0 ? `LDS ${c}` : 'none'}${src}`;
    },
  },
  {
    id: 'health', label: 'Camera health', names: ['lds1_healthy', 'lds2_healthy', 'lds_source'],
    // Without the camera pipeline the flags are the packet's "unavailable" false, not failures.
    text: (v) => (v('lds_source') !== 'CAMERAS' ? 'n/a (no camera pipeline)'
      : [1, 2].map((i) => `LDS ${i} ${v(`lds${i}_healthy`) == null ? '—' : v(`lds${i}_healthy`) ? 'healthy' : 'FAILED'}`).join(' · ')),
    bad: (v) => v('lds_source') === 'CAMERAS' && (v('lds1_healthy') === false || v('lds2_healthy') === false),
  },
  {
    id: 'features', label: 'Features / matches / inliers', names: ['lds_features', 'lds_matches', 'lds_inliers'],
    text: (v) => ['lds_features', 'lds_matches', 'lds_inliers'].map((n) => (isNum(v(n)) ? String(v(n)) : '—')).join(' / '),
  },
  {
    id: 'velocity', label: 'Lateral velocity (E, N)', names: ['lds_valid', 'lds_vel_e_mps', 'lds_vel_n_mps', 'lds_source'],
    text: (v) => {
      const e = v('lds_vel_e_mps'); const n = v('lds_vel_n_mps');
      const num = (x) => (isNum(x) ? `${x >= 0 ? '+' : ''}${x.toFixed(3)}` : '—');
      return `E ${num(e)} · N ${num(n)} m/s${v('lds_valid') === true ? ' (valid)' : v('lds_valid') === false ? ' (no valid solution)' : ''}`;
    },
    bad: (v) => v('lds_valid') === false && v('lds_source') != null && v('lds_source') !== 'NONE',
  },
  { id: 'hazard', label: 'Hazardous (SSI frame)', names: ['lds_hazard_pct'], text: (v) => (isNum(v('lds_hazard_pct')) ? `${v('lds_hazard_pct').toFixed(1)} %` : '—') },
  {
    id: 'spot', label: 'Safe spot', names: ['lds_ssi_done', 'lds_spot_found', 'lds_spot_e_m', 'lds_spot_n_m'],
    text: (v) => {
      if (v('lds_ssi_done') === false) return 'SSI not run yet';
      if (v('lds_spot_found') == null) return '—';
      if (!v('lds_spot_found')) return 'NOT FOUND within the search radius';
      const e = v('lds_spot_e_m'); const n = v('lds_spot_n_m');
      return `found · E ${isNum(e) ? e.toFixed(2) : '—'} m, N ${isNum(n) ? n.toFixed(2) : '—'} m from the point below`;
    },
    bad: (v) => v('lds_ssi_done') === true && v('lds_spot_found') === false,
  },
  {
    id: 'spot_cell', label: 'Spot cell (column, row)', names: ['lds_thumb_spot_u', 'lds_thumb_spot_v'],
    text: (v) => {
      const u = v('lds_thumb_spot_u'); const w = v('lds_thumb_spot_v');
      return isNum(u) && isNum(w) && u !== NO_SPOT && w !== NO_SPOT ? `(${u}, ${w})` : 'none';
    },
  },
  { id: 'track', label: 'Spot tracking score', names: ['lds_track_score'], text: (v) => (isNum(v('lds_track_score')) ? v('lds_track_score').toFixed(3) : '—') },
];

/** Hex string of exactly n bytes → Uint8Array, else null. */
export function hexBytes(hex, n) {
  if (typeof hex !== 'string' || hex.length !== 2 * n || !/^[0-9a-fA-F]*$/.test(hex)) return null;
  const out = new Uint8Array(n);
  for (let i = 0; i < n; i += 1) out[i] = parseInt(hex.substr(2 * i, 2), 16);
  return out;
}

/** Bit i (row-major, MSB first) of a packed bit map. */
export function bitAt(bits, i) { return (bits[i >> 3] >> (7 - (i & 7))) & 1; }

/** A "nice" scale-bar length (1, 2 or 5 × 10^k m) not longer than maxM. */
function niceLength(maxM) {
  if (!(maxM > 0)) return null;
  const p = 10 ** Math.floor(Math.log10(maxM));
  for (const m of [5, 2, 1]) if (m * p <= maxM) return m * p;
  return p;
}

export const imagesView = {
  drawnKey: null,
  rows: new Map(),   // caption id → <td>

  init() {
    const tbody = $('#img-caption tbody');
    for (const c of CAPTION) {
      const td = h('td', { dataset: { field: c.id } }, '—');
      this.rows.set(c.id, td);
      tbody.append(h('tr', {}, h('th', { text: c.label }), td));
    }
    this.watched = new Set([...THUMB_PARAMS, ...CAPTION.flatMap((c) => c.names)]);
    // A user's toggle redraws at once (no frame's wait).
    $('#img-hazard').addEventListener('change', () => { this.drawnKey = null; this.render(); });
    on('params:changed', (names) => { if (names.some((n) => this.watched.has(n))) this.schedule(); });
    on('params:structure', () => { this.drawnKey = null; this.schedule(); });
    on('replay:state', () => { this.drawnKey = null; this.schedule(); });
    on('console:stopped', () => { this.drawnKey = null; this.schedule(); });
    on('tab:shown', (t) => { if (t === 'images') this.schedule(); });
    this.render();
  },

  schedule() { frameOnce('images', () => this.render()); },

  /** The latest thumbnail from the model, or null when there is none. */
  thumbnail() {
    const rec = (n) => model.params.get(n);
    const val = (n) => rec(n)?.value ?? null;
    const image = hexBytes(val('lds_thumb_image'), THUMB * THUMB);
    const t = val('lds_thumb_t_s');
    const gsd = val('lds_thumb_gsd_m');
    if (!image || !isNum(t) || !(t > 0 || isNum(gsd))) return null;
    const hazard = hexBytes(val('lds_hazard_map'), THUMB * THUMB / 8);
    const u = val('lds_thumb_spot_u'); const v = val('lds_thumb_spot_v');
    const spot = isNum(u) && isNum(v) && u < THUMB && v < THUMB ? [u, v] : null;
    const stale = THUMB_PARAMS.some((n) => !rec(n) || rec(n).stale);
    const tMs = rec('lds_thumb_image')?.t_ms;
    return { image, hazard, spot, t, gsd: isNum(gsd) ? gsd : null, stale, tMs };
  },

  render() {
    const th = this.thumbnail();
    const fig = $('#img-figure');
    $('#img-empty').hidden = !!th;
    fig.hidden = !th;
    if (th) {
      const overlay = $('#img-hazard').checked;
      const key = `${model.params.get('lds_thumb_image')?.value}|${model.params.get('lds_hazard_map')?.value}|${th.spot}|${overlay}`;
      if (key !== this.drawnKey) { this.draw(th, overlay); this.drawnKey = key; }
      fig.classList.toggle('stale', th.stale);
      fig.dataset.t = String(th.t);
      fig.dataset.stale = th.stale ? 'true' : 'false';
      // Re-rendered only on change, so the note names a time rather than a growing age.
      $('#img-stale-note').textContent = th.stale ? `STALE: no thumbnail since ${fmtUtcMs(th.tMs)} (ground, UTC)` : '';
      this.renderScale(th.gsd);
      let n = 0;
      if (th.hazard) for (let i = 0; i < THUMB * THUMB; i += 1) n += bitAt(th.hazard, i);
      $('#img-hazard-count').textContent = th.hazard ? `${n} of ${THUMB * THUMB} cells hazardous (${(100 * n / (THUMB * THUMB)).toFixed(1)} %)` : 'no hazard map';
    } else {
      this.drawnKey = null;
    }
    this.renderCaption();
  },

  draw(th, overlay) {
    const cv = $('#img-canvas');
    const W = THUMB * SCALE;
    if (cv.width !== W) { cv.width = W; cv.height = W; }
    const ctx = cv.getContext('2d');
    const img = ctx.createImageData(W, W);
    const d = img.data;
    const a = HAZARD_ALPHA;
    for (let v = 0; v < THUMB; v += 1) {
      for (let u = 0; u < THUMB; u += 1) {
        const i = v * THUMB + u;
        const g = th.image[i];
        let r = g; let gb = g;
        if (overlay && th.hazard && bitAt(th.hazard, i)) { r = Math.round(g * (1 - a) + 255 * a); gb = Math.round(g * (1 - a)); }
        for (let y = v * SCALE; y < (v + 1) * SCALE; y += 1) {
          let o = (y * W + u * SCALE) * 4;
          for (let x = 0; x < SCALE; x += 1, o += 4) { d[o] = r; d[o + 1] = gb; d[o + 2] = gb; d[o + 3] = 255; }
        }
      }
    }
    ctx.putImageData(img, 0, 0);
    cv.dataset.overlay = overlay ? 'on' : 'off';
    cv.dataset.spot = th.spot ? `${th.spot[0]},${th.spot[1]}` : '';
    if (th.spot) {
      const cx = (th.spot[0] + 0.5) * SCALE; const cy = (th.spot[1] + 0.5) * SCALE;
      ctx.lineWidth = 2;
      ctx.strokeStyle = `rgb(${RING_RGB.join(',')})`;
      ctx.beginPath();
      ctx.arc(cx, cy, RING_RADIUS_CELLS * SCALE, 0, 2 * Math.PI);
      ctx.stroke();
    }
  },

  renderScale(gsd) {
    const bar = $('#img-scalebar'); const label = $('#img-scale-label');
    const L = gsd ? niceLength(0.3 * THUMB * gsd) : null;
    if (!L) { bar.hidden = true; label.textContent = 'scale unknown'; return; }
    bar.hidden = false;
    bar.style.width = `${(L / gsd) * SCALE}px`;   // the canvas is shown at 1 CSS px per canvas px
    label.textContent = `${fmtNumber(L)} m`;
  },

  renderCaption() {
    const rec = (n) => model.params.get(n);
    const val = (n) => { const x = rec(n)?.value; return x === undefined ? null : x; };
    for (const c of CAPTION) {
      const td = this.rows.get(c.id);
      const present = c.names.some((n) => rec(n) && rec(n).value != null);
      const text = present ? c.text(val, rec) : '—';
      if (td.textContent !== text) td.textContent = text;
      td.classList.toggle('stale', present && c.names.some((n) => rec(n)?.stale));
      td.classList.toggle('bad', present && !!c.bad?.(val));
    }
  },
};
