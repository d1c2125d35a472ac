// The simulation view: one form (mode, initial state, nominal control per control, dt, t_end,
// stop) run through the three controllers side by side (switch-aware, switch-unaware, and the
// global CBF where the spec has one): a metrics table from the JSON simulate and one SVG per
// controller from `POST /v1/automata/{id}/simulate?format=svg`, fetched with the API key.

import { postJSON, request } from './api.js';
import { clear, errorNote, h, inlineSvg, num, showNote, withUnit } from './dom.js';

const CONTROLLERS = [
  ['switch_aware', 'switch-aware', 'the refined CBF of each switch ahead'],
  ['switch_unaware', 'switch-unaware', 'the local CBF of the current mode only'],
  ['global', 'global', 'one CBF for every mode'],
];

export function renderSimulate(root, doc) {
  const id = doc.id;
  const spec = doc.spec;
  const units = spec.units || {};
  const memoKey = `hycbf.sim.${id}`;
  let memo = null;
  try { memo = JSON.parse(sessionStorage.getItem(memoKey) || 'null'); } catch { memo = null; }
  const hasGlobal = !!spec.global_cbf;
  let stopped = false;
  const notes = new Map(); // JSON path -> note slot

  const field = (path, label, input, hint) => {
    const note = h('div', { class: 'field-note' });
    notes.set(path, note);
    input.dataset.path = path;
    return h('div', { class: 'field' }, h('label', { for: input.id }, label), input, hint ? h('div', { class: 'hint muted' }, hint) : null, note);
  };

  const modeSel = h('select', { id: 'sim-mode' }, spec.modes.map((m) => h('option', { value: m.name }, m.name)));
  const mid = spec.grid.lo.map((lo, k) => (lo + spec.grid.hi[k]) / 2);
  const stateInputs = spec.states.map((s, k) => h('input', {
    id: `sim-state-${s}`, type: 'number', step: 'any', required: true, class: 'num-input',
    value: memo && memo.state ? memo.state[k] : mid[k],
  }));
  const nominalInputs = spec.controls.map((c, k) => h('input', {
    id: `sim-nominal-${c}`, type: 'text', spellcheck: 'false', required: true, class: 'expr-input',
    value: memo && memo.nominal ? memo.nominal[k] : '0',
  }));
  const dtInput = h('input', { id: 'sim-dt', type: 'number', step: 'any', min: 0, required: true, class: 'num-input', value: memo ? memo.dt : 0.05 });
  const tEndInput = h('input', { id: 'sim-tend', type: 'number', step: 'any', min: 0, required: true, class: 'num-input', value: memo ? memo.t_end : 20 });
  const stopInput = h('input', { id: 'sim-stop', type: 'text', spellcheck: 'false', class: 'expr-input', value: memo ? memo.stop || '' : '' });
  if (memo && memo.mode) modeSel.value = memo.mode;
  const runBtn = h('button', { type: 'submit', class: 'primary', id: 'sim-run' }, 'Run the controllers');
  const runNote = h('span', { class: 'action-note' });
  const metrics = h('div', { id: 'sim-metrics' });
  const figures = h('div', { class: 'sim-figures', id: 'sim-figures' });

  const form = h('form', { class: 'sim-form', id: 'sim-form' },
    h('div', { class: 'sim-fields' },
      h('fieldset', { class: 'inline' }, h('legend', {}, 'Start'),
        field('/mode', 'mode', modeSel),
        spec.states.map((s, k) => field(`/state/${k}`, withUnit(s, units), stateInputs[k],
          `grid ${num(spec.grid.lo[k])} … ${num(spec.grid.hi[k])}`))),
      h('fieldset', {}, h('legend', {}, 'Nominal control'),
        spec.controls.map((c, k) => field(`/nominal/${k}`, withUnit(c, units), nominalInputs[k],
          'an expression of the states and params, filtered at every step')),
        field('/stop', 'stop when ≥ 0 (optional)', stopInput, 'an expression, e.g. p - 150')),
      h('fieldset', { class: 'inline' }, h('legend', {}, 'Time'),
        field('/dt', 'dt [s]', dtInput, 'the control is held for dt'),
        field('/t_end', 't_end [s]', tEndInput))),
    h('div', { class: 'submit-row' }, runBtn, runNote,
      hasGlobal ? null : h('span', { class: 'muted', id: 'sim-global-note' }, 'The spec has no global_cbf: the global controller is skipped.')));

  root.append(
    h('p', { class: 'lede' }, 'The same start and nominal control through each controller; the filter keeps the control admissible and the chosen CBFs non-negative.'),
    form, metrics, figures);

  function readRequest(controller) {
    return {
      mode: modeSel.value,
      state: stateInputs.map((i) => Number(i.value)),
      controller,
      nominal: nominalInputs.map((i) => i.value),
      dt: Number(dtInput.value),
      t_end: Number(tEndInput.value),
      ...(stopInput.value.trim() ? { stop: stopInput.value.trim() } : {}),
    };
  }

  function showFieldError(err) {
    const slot = err.path && (notes.get(err.path) || notes.get(err.path.replace(/\/\d+$/, '/0')));
    if (slot) {
      showNote(slot, err);
      const input = slot.parentElement.querySelector('input, select');
      if (input) { input.classList.add('invalid'); input.focus(); }
      return true;
    }
    return false;
  }

  function switchesCell(sw, next) {
    if (!sw.length) return h('td', { class: 'muted' }, 'none');
    return h('td', {}, sw.map((s) => h('div', { class: 'switch' },
      `t = ${num(s.t, 3)} s, ${s.from} → ${s.to}: `,
      h('span', { class: s.in_safe_switching_set ? 'pass' : 'fail', dataset: { inSafe: String(s.in_safe_switching_set) } },
        s.in_safe_switching_set ? 'in the safe switching set' : 'outside the safe switching set'),
      h('span', { class: 'muted' }, ` (h`, h('sub', {}, s.to), ` = ${num(s.h_next, 3)})`))));
  }

  function drawMetrics(rows) {
    clear(metrics).append(h('table', { class: 'table metrics', id: 'sim-metrics-table' },
      h('thead', {}, h('tr', {},
        h('th', {}, 'controller'), h('th', {}, 'safety'), h('th', { class: 'num' }, 'min constraint'), h('th', { class: 'num' }, 'min CBF'),
        h('th', { class: 'num' }, 't_final'), h('th', {}, 'ended'), h('th', {}, 'switches'))),
      h('tbody', {}, rows.map(({ key, label, res, err }) => {
        if (err) return h('tr', { dataset: { controller: key } }, h('th', {}, label), h('td', { colspan: 6 }, errorNote(err)));
        const m = res.metrics;
        return h('tr', { dataset: { controller: key, violated: String(m.violated) } },
          h('th', {}, label),
          h('td', { class: 'nowrap' }, h('span', { class: m.violated ? 'fail' : 'pass', dataset: { field: 'violated' } }, m.violated ? '✗ violated' : '✓ not violated')),
          h('td', { class: 'num' }, num(m.min_constraint, 4)),
          h('td', { class: 'num' }, num(m.min_cbf, 4)),
          h('td', { class: 'num' }, `${num(m.t_final, 4)} s`),
          h('td', {}, m.stopped ? 'stop reached' : (m.ended_by || 'at t_end').replace(/_/g, ' '),
            m.infeasible_steps ? h('div', { class: 'muted small' }, `${m.infeasible_steps} infeasible steps`) : null),
          switchesCell(res.switches || []));
      }))));
  }

  form.addEventListener('submit', async (ev) => {
    ev.preventDefault();
    for (const n of notes.values()) showNote(n, null);
    for (const i of form.querySelectorAll('.invalid')) i.classList.remove('invalid');
    clear(runNote);
    const base = readRequest('switch_aware');
    sessionStorage.setItem(memoKey, JSON.stringify(base));
    const chosen = CONTROLLERS.filter(([key]) => key !== 'global' || hasGlobal);
    runBtn.disabled = true;
    runNote.textContent = 'simulating…';
    clear(figures);
    const panels = chosen.map(([key, label, help]) => {
      const fig = h('div', { class: 'figure small-figure', dataset: { controller: key } }, h('p', { class: 'muted' }, 'drawing…'));
      const panel = h('div', { class: 'sim-panel', dataset: { controller: key } });
      const toggle = h('button', {
        type: 'button', class: 'small enlarge', 'aria-pressed': 'false',
        onclick: () => {
          const large = !panel.classList.contains('large');
          for (const other of figures.querySelectorAll('.sim-panel.large')) {
            other.classList.remove('large');
            const b = other.querySelector('button.enlarge');
            b.textContent = 'Enlarge';
            b.setAttribute('aria-pressed', 'false');
          }
          panel.classList.toggle('large', large);
          toggle.textContent = large ? 'Side by side' : 'Enlarge';
          toggle.setAttribute('aria-pressed', String(large));
          if (large) panel.scrollIntoView({ block: 'start', behavior: 'instant' });
        },
      }, 'Enlarge');
      panel.append(h('div', { class: 'sim-panel-head' }, h('div', {}, h('h3', {}, label), h('div', { class: 'muted small' }, help)), toggle), fig);
      figures.append(panel);
      return fig;
    });
    const url = `/v1/automata/${encodeURIComponent(id)}/simulate`;
    const results = await Promise.all(chosen.map(async ([key, label]) => {
      try {
        return { key, label, res: await postJSON(url, { ...base, controller: key }) };
      } catch (err) {
        return { key, label, err };
      }
    }));
    if (stopped) return;
    runBtn.disabled = false;
    clear(runNote);
    const firstErr = results.find((r) => r.err);
    if (firstErr && firstErr.err.status === 422 && results.every((r) => r.err) && showFieldError(firstErr.err)) {
      clear(figures);
      clear(metrics);
      return;
    }
    if (firstErr && firstErr.err.readOnly) runNote.append(errorNote(firstErr.err));
    drawMetrics(results);
    await Promise.all(chosen.map(async ([key], i) => {
      if (results[i].err) { showNote(clear(panels[i]), results[i].err); return; }
      try {
        const svg = await (await request(`${url}?format=svg`, { method: 'POST', body: { ...base, controller: key } })).text();
        if (!stopped) inlineSvg(panels[i], svg);
      } catch (err) {
        showNote(clear(panels[i]), err);
      }
    }));
  });

  return () => { stopped = true; };
}
