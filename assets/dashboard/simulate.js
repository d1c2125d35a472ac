// The simulation view: one form (mode, initial state, nominal control per control, dt, t_end,
// stop) run through the three controllers (switch-aware, switch-unaware, and the global CBF where
// the spec has one): a metrics table from the JSON simulate and one SVG per controller from
// `POST /v1/automata/{id}/simulate?format=svg`, fetched with the API key and shown one at a time,
// large enough to read. For the shipped examples the form opens on the case study's scenario
// (the one `hycbf demo` runs, from /ui/example-scenarios.json); any start is checked against the
// certified set (`GET .../modes/{mode}/values`) and a start outside it is flagged.

import { getJSON, postJSON, request } from './api.js';
import { clear, debounce, errorNote, h, inlineSvg, num, showNote, withUnit } from './dom.js';

const CONTROLLERS = [
  ['switch_aware', 'switch-aware', 'the refined CBF of each switch ahead'],
  ['switch_unaware', 'switch-unaware', 'the local CBF of the current mode only'],
  ['global', 'global', 'one CBF for every mode'],
];

/** The case study whose scenario fits this automaton: its own example, or one with its name and states. */
async function scenarioFor(doc) {
  let all = [];
  try { all = await getJSON('/ui/example-scenarios.json'); } catch { return null; }
  const same = (a, b) => a.length === b.length && a.every((x, i) => x === b[i]);
  return all.find((s) => s.automaton_id === doc.id)
    || all.find((s) => s.name === doc.spec.name && same(s.states, doc.spec.states))
    || null;
}

export function renderSimulate(root, doc) {
  let stopped = false;
  const holder = h('div', {}, h('p', { class: 'muted' }, 'Loading…'));
  root.append(holder);
  scenarioFor(doc).then((scenario) => {
    if (!stopped) clear(holder).append(...simulateView(doc, scenario, () => stopped));
  });
  return () => { stopped = true; };
}

function simulateView(doc, scenario, isStopped) {
  const id = doc.id;
  const spec = doc.spec;
  const units = spec.units || {};
  const memoKey = `hycbf.sim.${id}`;
  let memo = null;
  try { memo = JSON.parse(sessionStorage.getItem(memoKey) || 'null'); } catch { memo = null; }
  const hasGlobal = !!spec.global_cbf;
  const notes = new Map(); // JSON path -> note slot
  const mid = spec.grid.lo.map((lo, k) => (lo + spec.grid.hi[k]) / 2);
  const start = memo || (scenario && scenario.request) || {
    mode: spec.modes[0].name, state: mid, nominal: spec.controls.map(() => '0'), dt: 0.05, t_end: 20,
  };

  const field = (path, label, input, hint) => {
    const note = h('div', { class: 'field-note' });
    notes.set(path, note);
    input.dataset.path = path;
    return h('div', { class: 'field' }, h('label', { for: input.id }, label), input, hint ? h('div', { class: 'hint muted' }, hint) : null, note);
  };

  const modeSel = h('select', { id: 'sim-mode' }, spec.modes.map((m) => h('option', { value: m.name }, m.name)));
  const stateInputs = spec.states.map((s, k) => h('input', {
    id: `sim-state-${s}`, type: 'number', step: 'any', required: true, class: 'num-input', value: start.state[k],
  }));
  const nominalInputs = spec.controls.map((c, k) => h('input', {
    id: `sim-nominal-${c}`, type: 'text', spellcheck: 'false', required: true, class: 'expr-input', value: start.nominal[k] ?? '0',
  }));
  const dtInput = h('input', { id: 'sim-dt', type: 'number', step: 'any', min: 0, required: true, class: 'num-input', value: start.dt });
  const tEndInput = h('input', { id: 'sim-tend', type: 'number', step: 'any', min: 0, required: true, class: 'num-input', value: start.t_end });
  const stopInput = h('input', { id: 'sim-stop', type: 'text', spellcheck: 'false', class: 'expr-input', value: start.stop || '' });
  modeSel.value = start.mode;
  const runBtn = h('button', { type: 'submit', class: 'primary', id: 'sim-run' }, 'Run the controllers');
  const runNote = h('span', { class: 'action-note' });
  const startCheck = h('div', { class: 'start-check', id: 'sim-start-check', role: 'status' });
  const metrics = h('div', { id: 'sim-metrics' });
  const figureTabs = h('div', { class: 'figure-tabs', id: 'sim-figure-tabs', role: 'tablist', hidden: true });
  const figures = h('div', { class: 'sim-figures', id: 'sim-figures' });

  function fill(req) {
    modeSel.value = req.mode;
    req.state.forEach((v, k) => { stateInputs[k].value = v; });
    req.nominal.forEach((v, k) => { if (nominalInputs[k]) nominalInputs[k].value = v; });
    dtInput.value = req.dt;
    tEndInput.value = req.t_end;
    stopInput.value = req.stop || '';
    checkStart();
  }

  const scenarioLine = scenario
    ? h('p', { class: 'scenario-line', id: 'sim-scenario' },
      memo ? 'Your last inputs. ' : h('strong', {}, 'The case study’s scenario. '),
      scenario.description, ' ',
      h('button', { type: 'button', class: 'link', id: 'sim-load-scenario', onclick: () => fill(scenario.request) }, 'Use the case study’s scenario'))
    : null;

  const form = h('form', { class: 'sim-form', id: 'sim-form' },
    h('div', { class: 'sim-fields' },
      h('fieldset', { class: 'inline' }, h('legend', {}, 'Start'),
        field('/mode', 'mode', modeSel),
        spec.states.map((s, k) => field(`/state/${k}`, withUnit(s, units), stateInputs[k],
          `grid ${num(spec.grid.lo[k])} … ${num(spec.grid.hi[k])}`)),
        startCheck),
      h('fieldset', {}, h('legend', {}, 'Nominal control'),
        spec.controls.map((c, k) => field(`/nominal/${k}`, withUnit(c, units), nominalInputs[k],
          'an expression of the states and params, filtered at every step')),
        field('/stop', 'stop when ≥ 0 (optional)', stopInput, 'an expression, e.g. p - 150')),
      h('fieldset', { class: 'inline' }, h('legend', {}, 'Time'),
        field('/dt', 'dt [s]', dtInput, 'the control is held for dt'),
        field('/t_end', 't_end [s]', tEndInput))),
    h('div', { class: 'submit-row' }, runBtn, runNote,
      hasGlobal ? null : h('span', { class: 'muted', id: 'sim-global-note' }, 'The spec has no global_cbf: the global controller is skipped.')));

  // Whether the start lies in the certified set C*_q of its mode, as the API says.
  let checkSeq = 0;
  async function checkStart() {
    const seq = ++checkSeq;
    const mode = modeSel.value;
    const state = stateInputs.map((i) => i.value.trim());
    if (state.some((v) => v === '' || !Number.isFinite(Number(v)))) { clear(startCheck); return; }
    try {
      const v = await getJSON(`/v1/automata/${encodeURIComponent(id)}/modes/${encodeURIComponent(mode)}/values?state=${state.map(Number).join(',')}`);
      if (isStopped() || seq !== checkSeq) return;
      startCheck.dataset.inside = String(v.in_safe_set);
      startCheck.className = `start-check ${v.in_safe_set ? 'inside' : 'outside'}`;
      clear(startCheck).append(h('span', {}, v.in_safe_set
        ? ['✓ Inside the certified set C*', h('sub', {}, mode), ` (safe = ${num(v.safe, 3)} ≥ 0): the switch-aware filter keeps a run from here safe across every switch.`]
        : [h('strong', {}, '⚠ Outside the certified set C*'), h('sub', {}, mode), ` (safe = ${num(v.safe, 3)} < 0 at this start). `,
          'No controller is guaranteed to keep a run from here safe: the filter may answer “infeasible” (no admissible control meets every CBF condition, and it applies the one that violates them least). Pick a start where safe ≥ 0 to see what the certificate gives.']));
    } catch (err) {
      if (isStopped() || seq !== checkSeq) return;
      startCheck.dataset.inside = '';
      startCheck.className = 'start-check';
      clear(startCheck).append(errorNote(err));
    }
  }
  const recheck = debounce(checkStart, 250);
  modeSel.addEventListener('change', recheck);
  for (const i of stateInputs) i.addEventListener('input', recheck);
  checkStart();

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

  // Whether a switch's reset moved the state.
  function jumped(s) {
    return (s.state_after || []).some((v, i) => v !== s.state[i]);
  }

  function switchesCell(sw) {
    if (!sw.length) return h('td', { class: 'muted' }, 'none');
    return h('td', {}, sw.map((s) => h('div', { class: 'switch' },
      `t = ${num(s.t, 3)} s, ${s.from} → ${s.to}: `,
      h('span', { class: s.in_safe_switching_set ? 'pass' : 'fail', dataset: { inSafe: String(s.in_safe_switching_set) } },
        s.in_safe_switching_set ? 'in the safe switching set' : 'outside the safe switching set'),
      h('span', { class: 'muted' }, ' (h', h('sub', {}, s.to), ` = ${num(s.h_next, 3)})`),
      jumped(s) ? h('span', { class: 'muted reset' }, `, reset to (${s.state_after.map((v) => num(v, 3)).join(', ')})`) : null)));
  }

  function drawMetrics(rows) {
    clear(metrics).append(h('table', { class: 'table metrics', id: 'sim-metrics-table' },
      h('thead', {}, h('tr', {},
        h('th', {}, 'controller'), h('th', {}, 'safety'), h('th', { class: 'num' }, 'min constraint'), h('th', { class: 'num' }, 'min CBF'),
        h('th', { class: 'num' }, 't_final'), h('th', {}, 'ended'), h('th', {}, 'switches'))),
      h('tbody', {}, rows.map(({ key, label, res, err }) => {
        if (err) return h('tr', { dataset: { controller: key } }, h('th', {}, label), h('td', { colspan: 6 }, errorNote(err)));
        const m = res.metrics;
        return h('tr', { dataset: { controller: key, violated: String(m.violated) }, class: 'selectable', onclick: () => select(key) },
          h('th', {}, label),
          h('td', { class: 'nowrap' }, h('span', { class: m.violated ? 'fail' : 'pass', dataset: { field: 'violated' } }, m.violated ? '✗ violated' : '✓ not violated')),
          h('td', { class: 'num' }, num(m.min_constraint, 4)),
          h('td', { class: 'num' }, num(m.min_cbf, 4)),
          h('td', { class: 'num' }, `${num(m.t_final, 4)} s`),
          h('td', {}, m.stopped ? 'stop reached' : (m.ended_by || 'at t_end').replace(/_/g, ' '),
            m.infeasible_steps ? h('div', { class: 'muted small', title: 'steps at which no admissible control met every enforced CBF condition; the filter applied the one that violates them least' }, `${m.infeasible_steps} infeasible steps`) : null),
          switchesCell(res.switches || []));
      }))),
    h('p', { class: 'muted small' }, 'min constraint: the smallest value of the mode’s constraint along the run (below 0: unsafe). min CBF: the smallest enforced CBF value. Click a row to see its figure.'));
  }

  // The figures: one panel per controller, one shown at a time at a readable size.
  let panels = [];
  function select(key) {
    for (const p of panels) {
      const on = p.dataset.controller === key;
      p.hidden = !on;
      p.classList.toggle('shown', on);
    }
    for (const b of figureTabs.querySelectorAll('button')) {
      const on = b.dataset.controller === key;
      b.classList.toggle('active', on);
      b.setAttribute('aria-selected', String(on));
    }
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
    clear(figureTabs);
    figureTabs.hidden = false;
    panels = chosen.map(([key, label, help]) => {
      const fig = h('div', { class: 'figure sim-figure', dataset: { controller: key } }, h('p', { class: 'muted' }, 'drawing…'));
      const panel = h('div', { class: 'sim-panel', dataset: { controller: key }, role: 'tabpanel' },
        h('div', { class: 'sim-panel-head' }, h('h3', {}, label), h('span', { class: 'muted small' }, help)), fig);
      figures.append(panel);
      figureTabs.append(h('button', { type: 'button', class: 'tab-button', role: 'tab', dataset: { controller: key }, onclick: () => select(key) }, label));
      return panel;
    });
    select(chosen[0][0]);
    const url = `/v1/automata/${encodeURIComponent(id)}/simulate`;
    const results = await Promise.all(chosen.map(async ([key, label]) => {
      try {
        return { key, label, res: await postJSON(url, { ...base, controller: key }) };
      } catch (err) {
        return { key, label, err };
      }
    }));
    if (isStopped()) return;
    runBtn.disabled = false;
    clear(runNote);
    const firstErr = results.find((r) => r.err);
    if (firstErr && firstErr.err.status === 422 && results.every((r) => r.err) && showFieldError(firstErr.err)) {
      clear(figures);
      clear(figureTabs);
      figureTabs.hidden = true;
      clear(metrics);
      return;
    }
    if (firstErr && firstErr.err.readOnly) runNote.append(errorNote(firstErr.err));
    drawMetrics(results);
    await Promise.all(chosen.map(async ([key], i) => {
      const fig = panels[i].querySelector('.figure');
      if (results[i].err) { showNote(clear(fig), results[i].err); return; }
      try {
        const plane = scenario && scenario.plane ? `&x=${encodeURIComponent(scenario.plane[0])}&y=${encodeURIComponent(scenario.plane[1])}` : '';
        const svg = await (await request(`${url}?format=svg${plane}`, { method: 'POST', body: { ...base, controller: key } })).text();
        if (!isStopped()) inlineSvg(fig, svg);
      } catch (err) {
        showNote(clear(fig), err);
      }
    }));
  });

  return [
    h('p', { class: 'lede' }, 'The same start and nominal control through each controller; the filter keeps the control admissible and the chosen CBFs non-negative.'),
    scenarioLine, form, metrics, figureTabs, figures,
  ];
}
