// The synthesis report of one automaton: the three conditions of Theorem 2 as a pass/fail list
// with the grid counts behind each, the set volumes per mode and per transition, how each
// level-set solve stopped, and the timings.

import { h, num, passMark, percent, seconds } from './dom.js';

function volume(v) {
  if (!v) return h('td', {}, '–');
  return h('td', { class: 'num' }, h('span', {}, percent(v.fraction)), h('span', { class: 'count' }, num(v.count)));
}

function solveCells(s) {
  if (!s) return [h('td', { colspan: 5, class: 'muted' }, 'not refined (the spec’s CBF is used as given)')];
  return [
    h('td', {}, s.stop === 'converged' ? 'converged' : 'horizon reached'),
    h('td', { class: 'num' }, num(s.steps)),
    h('td', { class: 'num' }, `${num(s.time_reached)} s`),
    h('td', { class: 'num' }, num(s.residual, 3)),
    h('td', { class: 'num' }, seconds(s.seconds)),
  ];
}

export function renderReport(root, doc) {
  const r = doc.report;
  if (!r) {
    root.append(h('p', { class: 'placeholder' }, 'This automaton has no report.'));
    return;
  }
  const t2 = r.theorem2;
  const spec = doc.spec;
  const shape = (r.shape || []).map((n, i) => `${n} ${spec.states[i]}`).join(' × ');
  const checks = [];
  for (const c of t2.nonempty_safe_sets) {
    checks.push(h('li', { class: c.holds ? 'ok' : 'bad', dataset: { check: 'nonempty', holds: String(c.holds) } },
      passMark(c.holds),
      h('span', {}, 'C*', h('sub', {}, c.mode), ' is non-empty'),
      h('span', { class: 'muted' }, `condition 1 · ${num(c.safe_count)} grid nodes`)));
  }
  for (const c of t2.switching) {
    checks.push(h('li', { class: c.holds ? 'ok' : 'bad', dataset: { check: 'switching', holds: String(c.holds) } },
      passMark(c.holds),
      h('span', {}, `${c.from} → ${c.to}: the guard meets C*`, h('sub', {}, c.from), ' ∩ C*', h('sub', {}, c.to),
        ' (or C*', h('sub', {}, c.from), ' never reaches it)'),
      h('span', { class: 'muted' }, `condition 2 · ${num(c.safe_both_in_guard)} of the ${num(c.safe_from_in_guard)} guard nodes of C*`, h('sub', {}, c.from),
        ` are in C*`, h('sub', {}, c.to))));
  }
  for (const c of t2.control_feasibility) {
    checks.push(h('li', { class: c.holds ? 'ok' : 'bad', dataset: { check: 'feasibility', holds: String(c.holds) } },
      passMark(c.holds),
      h('span', {}, `${c.mode}: an admissible control meets every constraint of K*`, h('sub', {}, c.mode)),
      h('span', { class: 'muted' }, `condition 3 · ${num(c.infeasible)} infeasible of ${num(c.checked)} nodes checked (${percent(c.infeasible_fraction, 2)})`)));
  }
  const passed = [...t2.nonempty_safe_sets, ...t2.switching, ...t2.control_feasibility].filter((c) => c.holds).length;
  const total = t2.nonempty_safe_sets.length + t2.switching.length + t2.control_feasibility.length;

  root.append(
    h('div', { class: 'cards' },
      h('div', { class: `card verdict ${t2.holds ? 'ok' : 'bad'}`, id: 'theorem2-verdict' },
        h('div', { class: 'card-label' }, 'Theorem 2'),
        h('div', { class: 'card-value' }, t2.holds ? 'holds' : 'does not hold'),
        h('div', { class: 'muted' }, `${passed} of ${total} checks pass`)),
      h('div', { class: 'card' },
        h('div', { class: 'card-label' }, 'Grid'),
        h('div', { class: 'card-value' }, num(r.grid_points)),
        h('div', { class: 'muted' }, `nodes: ${shape}`)),
      h('div', { class: 'card' },
        h('div', { class: 'card-label' }, 'Synthesis time'),
        h('div', { class: 'card-value' }, seconds(r.seconds)),
        h('div', { class: 'muted' }, `${spec.solver.accuracy} accuracy, horizon ${num(spec.solver.horizon)} s`)),
      h('div', { class: 'card' },
        h('div', { class: 'card-label' }, 'Modes · transitions'),
        h('div', { class: 'card-value' }, `${r.modes.length} · ${r.transitions.length}`),
        h('div', { class: 'muted' }, spec.global_cbf ? 'with a global CBF baseline' : 'no global CBF'))),

    h('div', { class: 'report-grid' },
      h('section', { class: 'panel' },
        h('h2', {}, 'Theorem 2 checks'),
        h('ol', { class: 'checks', id: 'theorem2-checks' }, checks)),
      h('section', { class: 'panel' },
        h('h2', {}, 'Modes'),
        h('p', { class: 'muted small' }, 'Share of the grid’s nodes inside each set, and the node count.'),
        h('table', { class: 'table compact', id: 'report-modes' },
          h('thead', {}, h('tr', {}, h('th', {}, 'mode'), h('th', { class: 'num' }, 'initial C', h('sub', {}, 'q')), h('th', { class: 'num' }, 'local'), h('th', { class: 'num' }, 'safe C*', h('sub', {}, 'q')))),
          h('tbody', {}, r.modes.map((m) => h('tr', {}, h('th', {}, m.name), volume(m.initial), volume(m.local), volume(m.safe))))),
        r.modes.some((m) => m.refinement)
          ? h('table', { class: 'table compact' },
            h('thead', {}, h('tr', {}, h('th', {}, 'step-1 refinement'), h('th', {}, 'stop'), h('th', {}, 'steps'), h('th', {}, 'time'), h('th', {}, 'residual'), h('th', {}, 'took'))),
            h('tbody', {}, r.modes.map((m) => h('tr', {}, h('th', {}, m.name), solveCells(m.refinement)))))
          : null,
        h('h3', {}, 'State space'),
        h('table', { class: 'table compact', id: 'report-states' },
          h('thead', {}, h('tr', {}, h('th', {}, 'state'), h('th', {}, 'unit'), h('th', { class: 'num' }, 'from'), h('th', { class: 'num' }, 'to'), h('th', { class: 'num' }, 'nodes'))),
          h('tbody', {}, spec.states.map((st, k) => h('tr', {},
            h('th', {}, st), h('td', {}, (spec.units || {})[st] || '–'),
            h('td', { class: 'num' }, num(spec.grid.lo[k])), h('td', { class: 'num' }, num(spec.grid.hi[k])),
            h('td', { class: 'num' }, `${num(spec.grid.points[k])}${(spec.grid.periodic || []).includes(st) ? ' (periodic)' : ''}`))))),
        h('p', { class: 'muted small' }, spec.transitions.map((t, i) => [i ? h('br') : null,
          `${t.from} → ${t.to} when `, h('code', {}, typeof t.guard === 'string' ? `${t.guard} ≥ 0` : JSON.stringify(t.guard))])))),

    h('section', { class: 'panel' },
      h('h2', {}, 'Transitions'),
      h('table', { class: 'table compact', id: 'report-transitions' },
        h('thead', {}, h('tr', {},
          h('th', {}, 'transition'), h('th', { class: 'num' }, 'guard'), h('th', { class: 'num' }, 'safe switching'), h('th', { class: 'num' }, 'unsafe switching'),
          h('th', { class: 'num' }, 'refined C', h('sub', {}, 'q,q′')), h('th', { class: 'num' }, 'back-unsafe'))),
        h('tbody', {}, r.transitions.map((t) => h('tr', {},
          h('th', {}, `${t.from} → ${t.to}`), volume(t.guard), volume(t.safe_switching), volume(t.unsafe_switching),
          volume(t.refined), volume(t.back_unsafe))))),
      h('h3', {}, 'Convergence of the refinements'),
      h('table', { class: 'table compact', id: 'report-convergence' },
        h('thead', {}, h('tr', {}, h('th', {}, 'solve'), h('th', {}, 'stop'), h('th', { class: 'num' }, 'steps'), h('th', { class: 'num' }, 'time reached'), h('th', { class: 'num' }, 'residual'), h('th', { class: 'num' }, 'took'))),
        h('tbody', {}, r.transitions.map((t) => h('tr', {}, h('th', {}, `refine ${t.from} → ${t.to}`), solveCells(t.solve)))))),
  );
}
