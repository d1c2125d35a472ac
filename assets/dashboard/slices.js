// The slice viewer: pick grids (every mode and transition grid of the automaton), the state on
// each axis of the picture, and, with one slider per other state, where the slice cuts it
// (grid nodes only, values shown in the state's unit). The picture is the server's
// `GET /v1/automata/{id}/plot.svg`, fetched with the API key and inlined.

import { getJSON, getText } from './api.js';
import { clear, debounce, h, inlineSvg, num, showNote, withUnit } from './dom.js';

const MODE_KINDS = ['initial', 'local', 'safe'];
const KIND_HELP = {
  initial: 'the spec’s CBF h_q on the grid',
  local: 'the local CBF used (refined when refine_cbf)',
  safe: 'C*_q, the switch-aware safe set',
  refined: 'h_{q,q′}: avoids the unsafe switching set',
  safe_switching: 'guard ∩ C_q ∩ C_q′',
  unsafe_switching: 'guard ∩ C_q minus C_q′',
  back_unsafe: 'states of C_q that cannot avoid it',
  global: 'the computed global CBF: the set every mode can keep',
};

/** Node coordinate `i` of axis `k` of a grid description. */
export function nodeValue(g, k, i) {
  const n = g.shape[k];
  const step = g.periodic[k] ? (g.hi[k] - g.lo[k]) / n : (g.hi[k] - g.lo[k]) / Math.max(1, n - 1);
  return g.lo[k] + i * step;
}

function fmtCoord(x) {
  return Math.abs(x) < 1e-9 ? '0' : num(Number(x.toPrecision(6)), 5);
}

export function renderSlices(root, doc) {
  const id = doc.id;
  const states = doc.spec.states;
  const units = doc.spec.units || {};
  const memoKey = `hycbf.slice.${id}`;
  let memo = {};
  try { memo = JSON.parse(sessionStorage.getItem(memoKey) || '{}'); } catch { memo = {}; }
  let stopped = false;
  let inflight = null;

  const gridBox = h('fieldset', { class: 'grid-picker', id: 'grid-picker' }, h('legend', {}, 'Grids'));
  const gridNote = h('div', { class: 'field-note' });
  const xSel = h('select', { id: 'slice-x', 'aria-label': 'horizontal axis' });
  const ySel = h('select', { id: 'slice-y', 'aria-label': 'vertical axis' });
  const axisNote = h('div', { class: 'field-note' });
  const sliders = h('div', { class: 'sliders', id: 'slice-sliders' });
  const atNote = h('div', { class: 'field-note' });
  const figure = h('div', { class: 'figure', id: 'slice-figure' }, h('p', { class: 'muted' }, 'Loading the grids…'));
  const caption = h('div', { class: 'muted figure-caption', id: 'slice-caption' });
  const status = h('span', { class: 'muted', id: 'slice-status' });

  root.append(h('div', { class: 'viewer' },
    h('aside', { class: 'viewer-controls' },
      gridBox, gridNote,
      h('fieldset', {}, h('legend', {}, 'Axes'),
        h('label', { class: 'row' }, h('span', {}, 'horizontal'), xSel),
        h('label', { class: 'row' }, h('span', {}, 'vertical'), ySel)),
      axisNote,
      h('fieldset', {}, h('legend', {}, 'Cut the other states at'), sliders),
      atNote),
    h('div', { class: 'viewer-main' }, h('div', { class: 'figure-head' }, caption, status), figure)));

  let grid = null; // shape, bounds of the automaton's grid
  const checks = new Map(); // grid name -> checkbox
  const sliderIdx = new Map(); // state index -> slider input

  function selectedGrids() {
    return [...checks].filter(([, c]) => c.checked).map(([name]) => name);
  }

  function buildSliders() {
    clear(sliders);
    sliderIdx.clear();
    const x = Number(xSel.value);
    const y = Number(ySel.value);
    const others = states.map((_, k) => k).filter((k) => k !== x && k !== y);
    if (others.length === 0) sliders.append(h('p', { class: 'muted' }, 'None: the grid has two states.'));
    for (const k of others) {
      const n = grid.shape[k];
      const saved = memo.at && memo.at[states[k]];
      const init = Number.isInteger(saved) && saved >= 0 && saved < n ? saved : Math.floor(n / 2);
      const out = h('output', { class: 'slider-value', id: `slider-value-${states[k]}` });
      const input = h('input', {
        type: 'range', min: 0, max: n - 1, step: 1, value: init, id: `slider-${states[k]}`,
        'aria-label': `${states[k]} of the slice`,
      });
      const show = () => { out.textContent = `${fmtCoord(nodeValue(grid, k, Number(input.value)))}${units[states[k]] ? ` ${units[states[k]]}` : ''}`; };
      input.addEventListener('input', () => { show(); redrawSoon(); });
      show();
      sliderIdx.set(k, input);
      sliders.append(h('div', { class: 'slider' },
        h('div', { class: 'slider-head' }, h('label', { for: input.id }, withUnit(states[k], units)), out),
        input,
        h('div', { class: 'slider-range muted' },
          h('span', {}, fmtCoord(grid.lo[k])), h('span', {}, `${n} nodes`), h('span', {}, fmtCoord(nodeValue(grid, k, n - 1))))));
    }
  }

  function query() {
    const params = new URLSearchParams();
    const names = selectedGrids();
    if (names.length) params.set('grids', names.join(','));
    params.set('x', states[Number(xSel.value)]);
    params.set('y', states[Number(ySel.value)]);
    const at = [...sliderIdx].map(([k, input]) => `${states[k]}=${nodeValue(grid, k, Number(input.value))}`);
    if (at.length) params.set('at', at.join(','));
    const w = Math.round(Math.max(560, Math.min(900, figure.clientWidth || 860)));
    params.set('width', String(w));
    params.set('height', String(Math.round(w * 0.62)));
    return params;
  }

  async function redraw() {
    if (stopped || !grid) return;
    memo = {
      grids: selectedGrids(), x: Number(xSel.value), y: Number(ySel.value),
      at: Object.fromEntries([...sliderIdx].map(([k, input]) => [states[k], Number(input.value)])),
    };
    sessionStorage.setItem(memoKey, JSON.stringify(memo));
    for (const n of [gridNote, axisNote, atNote]) showNote(n, null);
    if (selectedGrids().length === 0) {
      clear(figure).append(h('p', { class: 'placeholder' }, 'Pick at least one grid.'));
      return;
    }
    const params = query();
    if (inflight) inflight.abort();
    const ctl = new AbortController();
    inflight = ctl;
    status.textContent = 'drawing…';
    figure.classList.add('busy');
    try {
      const svg = await getText(`/v1/automata/${encodeURIComponent(id)}/plot.svg?${params}`, { signal: ctl.signal });
      if (ctl.signal.aborted) return;
      const node = inlineSvg(figure, svg);
      if (node) figure.dataset.query = params.toString();
      status.textContent = '';
    } catch (err) {
      if (err.aborted) return;
      status.textContent = '';
      const slot = err.path === 'grids' ? gridNote : err.path === 'x' || err.path === 'y' ? axisNote : err.path === 'at' ? atNote : null;
      if (slot) showNote(slot, err);
      else showNote(clear(figure), err);
    } finally {
      if (inflight === ctl) { inflight = null; figure.classList.remove('busy'); }
    }
  }
  const redrawSoon = debounce(redraw, 120);

  function onAxis(changed) {
    if (xSel.value === ySel.value) {
      // Keep two different states: move the other selector to the first state left free.
      const other = changed === xSel ? ySel : xSel;
      other.value = String(states.findIndex((_, k) => String(k) !== changed.value));
    }
    buildSliders();
    redraw();
  }

  (async () => {
    let list;
    try {
      list = await getJSON(`/v1/automata/${encodeURIComponent(id)}/grids`);
    } catch (err) {
      showNote(clear(figure), err);
      return;
    }
    if (stopped) return;
    const g0 = list.grids[0];
    if (!g0) { clear(figure).append(h('p', { class: 'placeholder' }, 'This automaton has no grids.')); return; }
    grid = { shape: g0.shape, lo: g0.lo, hi: g0.hi, periodic: g0.periodic };
    const wanted = new Set(memo.grids || doc.spec.modes.map((m) => `${m.name}.safe`));
    const groups = new Map();
    for (const g of list.grids) {
      const name = g.file.replace(/\.npy$/, '');
      const group = g.to ? `${g.mode} → ${g.to}` : g.mode ? `mode ${g.mode}` : 'every mode';
      if (!groups.has(group)) groups.set(group, []);
      groups.get(group).push({ name, kind: g.kind });
    }
    for (const [group, items] of groups) {
      items.sort((a, b) => MODE_KINDS.indexOf(a.kind) - MODE_KINDS.indexOf(b.kind));
      const isTransition = items.some(({ kind }) => !MODE_KINDS.includes(kind));
      gridBox.append(h('div', { class: `grid-group${isTransition ? ' transition' : ''}` }, h('div', { class: 'grid-group-name' }, group),
        items.map(({ name, kind }) => {
          const c = h('input', { type: 'checkbox', value: name, checked: wanted.has(name), dataset: { grid: name } });
          c.addEventListener('change', redrawSoon);
          checks.set(name, c);
          return h('label', { class: 'check', title: `${name}: ${KIND_HELP[kind] || kind}` }, c, h('code', {}, kind));
        })));
    }
    states.forEach((s, k) => {
      xSel.append(h('option', { value: k }, withUnit(s, units)));
      ySel.append(h('option', { value: k }, withUnit(s, units)));
    });
    const okAxis = (v) => Number.isInteger(v) && v >= 0 && v < states.length;
    xSel.value = String(okAxis(memo.x) ? memo.x : 0);
    ySel.value = String(okAxis(memo.y) && memo.y !== Number(xSel.value) ? memo.y : (Number(xSel.value) === 1 ? 0 : 1));
    xSel.addEventListener('change', () => onAxis(xSel));
    ySel.addEventListener('change', () => onAxis(ySel));
    caption.textContent = `Zero level sets and superlevel sets {h ≥ 0} of the chosen grids; ${grid.shape.join(' × ')} nodes.`;
    buildSliders();
    redraw();
  })();

  return () => {
    stopped = true;
    if (inflight) inflight.abort();
  };
}
