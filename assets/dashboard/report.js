// The synthesis report of one automaton: the conditions of Theorem 2, each worded as what it
// checks, with the grid counts behind it and whether it holds; a flag on every level-set solve
// that stopped before converging; the set volumes per mode, per transition and of the global
// CBF; how each solve stopped; the timings. Fields a report may lack (older reports) are shown
// when present.

import { chainPanel, resetText, semanticsCard } from './chain.js';
import { h, num, passMark, percent, seconds } from './dom.js';

function volume(v) {
  if (!v) return h('td', {}, '–');
  return h('td', { class: 'num' }, h('span', {}, percent(v.fraction)), h('span', { class: 'count' }, num(v.count)));
}

const sub = (q) => h('sub', {}, q);
const cstar = (q) => ['C*', sub(q)];

/** Whether a solve stopped before converging, and why, in words (`null` when it converged). */
export function notConverged(s, spec) {
  if (!s || s.stop === 'converged') return null;
  if (s.stop === 'cancelled') return s.reason || 'cancelled before it converged';
  const tol = typeof s.tolerance === 'number' ? s.tolerance : spec.solver.tolerance;
  const ratio = typeof s.residual === 'number' && tol > 0 ? s.residual / tol : null;
  const times = ratio !== null ? `, ${num(ratio, 2)}× the tolerance ${num(tol)}` : '';
  const why = `stopped at the horizon (${num(s.time_reached)} s) with residual ${num(s.residual, 3)}${times}`;
  return s.reason ? `${why}: ${s.reason}` : why;
}

function stopCell(s, spec) {
  const flag = notConverged(s, spec);
  const label = s.stop === 'converged' ? 'converged' : s.stop === 'cancelled' ? 'cancelled' : 'horizon reached';
  if (!flag) return h('td', {}, label);
  return h('td', { class: 'warn-text', dataset: { converged: 'false' }, title: flag }, `⚠ ${label}, not converged`);
}

function solveCells(s, spec) {
  if (!s) return [h('td', { colspan: 6, class: 'muted' }, 'not refined (the spec’s CBF is used as given)')];
  const tol = typeof s.tolerance === 'number' ? s.tolerance : spec.solver.tolerance;
  const took = [seconds(s.seconds)];
  if (s.reused) took.push(h('div', { class: 'muted small' }, 'reused from an earlier solve'));
  if (typeof s.resumed_from_step === 'number') took.push(h('div', { class: 'muted small' }, `resumed from step ${num(s.resumed_from_step)}`));
  return [
    stopCell(s, spec),
    h('td', { class: 'num' }, num(s.steps)),
    h('td', { class: 'num' }, `${num(s.time_reached)} s`),
    h('td', { class: 'num' }, num(s.residual, 3), h('div', { class: 'muted small' }, `tolerance ${num(tol)}`)),
    h('td', { class: 'num' }, typeof s.sign_changes_last_second === 'number' ? num(s.sign_changes_last_second) : '–'),
    h('td', { class: 'num' }, took),
  ];
}

/** One check of Theorem 2: what it checks, whether it holds, and the counts behind it. */
function check(kind, holds, what, detail) {
  return h('li', { class: holds ? 'ok' : 'bad', dataset: { check: kind, holds: String(holds) } },
    passMark(holds), h('span', {}, what), h('span', { class: 'muted' }, detail));
}

function theoremChecks(t2) {
  const items = [];
  for (const c of t2.nonempty_safe_sets) {
    items.push(check('nonempty', c.holds,
      [...cstar(c.mode), ' is non-empty: some states of ', c.mode, ' are certified safe'],
      `condition 1 · ${c.holds ? `the switch-aware safe set holds ${num(c.safe_count)} grid nodes` : 'no grid node is certified'}`));
  }
  for (const c of t2.switching) {
    let detail;
    if (c.safe_from_in_guard === 0) detail = `${c.holds ? 'holds' : 'fails'}: the safe set of ${c.from} never reaches the guard`;
    else if (c.safe_both_in_guard > 0) detail = `holds: ${num(c.safe_both_in_guard)} guard nodes lie in both safe sets (that of ${c.from} meets the guard at ${num(c.safe_from_in_guard)}; one is enough)`;
    else detail = `fails: the safe set of ${c.from} meets the guard at ${num(c.safe_from_in_guard)} nodes, none of them safe in ${c.to}`;
    items.push(check('switching', c.holds,
      [`${c.from} → ${c.to}: a safe switch exists — `, ...cstar(c.from), ' ∩ ', ...cstar(c.to), ' ∩ Guard is non-empty, or ', ...cstar(c.from), ' never reaches the guard'],
      `condition 2 · ${detail}`));
  }
  for (const c of t2.control_feasibility) {
    const cells = typeof c.cells_checked === 'number'
      ? `; ${num(c.cells_failed)} of the ${num(c.cells_checked)} grid cells that meet the safe set fail` : '';
    items.push(check('feasibility', c.holds,
      [`${c.mode}: at every state of `, ...cstar(c.mode), ' an admissible control meets every CBF condition of K*', sub(c.mode)],
      `condition 3 · ${num(c.infeasible)} of ${num(c.checked)} nodes infeasible (${percent(c.infeasible_fraction, 2)})${cells}`));
  }
  for (const c of t2.guard_invariant || []) {
    items.push(check('guard_invariant', c.holds,
      [`${c.from} → ${c.to}: no unsafe switching state is left inside the refined set C`, sub(`${c.from},${c.to}`)],
      `${num(c.unsafe_nodes_inside)} nodes of the unsafe switching set have a refined value ≥ 0 (must be 0)`));
  }
  return items;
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
  const checks = theoremChecks(t2);
  const all = [...t2.nonempty_safe_sets, ...t2.switching, ...t2.control_feasibility, ...(t2.guard_invariant || [])];
  const passed = all.filter((c) => c.holds).length;
  const total = all.length;
  const solves = [
    ...r.modes.map((m) => [`refine ${m.name} (step 1)`, m.refinement]),
    ...r.transitions.map((t) => [`refine ${t.from} → ${t.to}`, t.solve]),
    ...(r.global ? [['refine the global CBF', r.global.solve]] : []),
  ].filter(([, s]) => s);
  const unconverged = solves.map(([name, s]) => [name, notConverged(s, spec)]).filter(([, why]) => why);

  root.append(
    h('div', { class: 'cards' },
      h('div', { class: `card verdict ${t2.holds ? 'ok' : 'bad'}`, id: 'theorem2-verdict' },
        h('div', { class: 'card-label' }, 'Theorem 2'),
        h('div', { class: 'card-value' }, t2.holds ? 'holds' : 'does not hold'),
        h('div', { class: 'muted' }, `${passed} of ${total} checks pass`),
        unconverged.length
          ? h('div', { class: 'warn-text', id: 'theorem2-convergence', dataset: { converged: 'false' } },
            solves.length === 1
              ? '⚠ The solve did not converge: its sets may still move'
              : `⚠ ${unconverged.length} of ${solves.length} solves did not converge: their sets may still move`)
          : h('div', { class: 'muted', id: 'theorem2-convergence', dataset: { converged: 'true' } },
            solves.length ? 'every solve converged' : 'nothing was refined')),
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
        h('div', { class: 'muted' }, spec.global_cbf ? 'with a global CBF baseline' : 'no global CBF')),
      semanticsCard(r)),

    h('div', { class: 'report-grid' },
      h('section', { class: 'panel' },
        h('h2', {}, 'Theorem 2 checks'),
        h('p', { class: 'muted small' }, 'The conditions under which the switch-aware filter keeps every run that starts in C* safe across every switch, checked on the grid.'),
        h('ol', { class: 'checks', id: 'theorem2-checks' }, checks),
        unconverged.length
          ? h('div', { class: 'note-warn', id: 'convergence-flags' },
            h('strong', {}, 'Not converged. '),
            'These solves stopped before their residual fell below the tolerance, so the sets they computed may still change with a longer horizon: ',
            h('ul', {}, unconverged.map(([name, why]) => h('li', {}, h('strong', {}, name), `: ${why}`))))
          : null),
      h('section', { class: 'panel' },
        h('h2', {}, 'Modes'),
        h('p', { class: 'muted small' }, 'Share of the grid’s nodes inside each set, and the node count.'),
        h('table', { class: 'table compact', id: 'report-modes' },
          h('thead', {}, h('tr', {}, h('th', {}, 'mode'), h('th', { class: 'num' }, 'initial C', h('sub', {}, 'q')), h('th', { class: 'num' }, 'local'), h('th', { class: 'num' }, 'safe C*', h('sub', {}, 'q')))),
          h('tbody', {}, r.modes.map((m) => h('tr', {}, h('th', {}, m.name), volume(m.initial), volume(m.local), volume(m.safe))),
            r.global ? h('tr', { dataset: { global: 'true' } }, h('th', {}, 'global'), h('td', {}, '–'), h('td', {}, '–'), volume(r.global.safe)) : null)),
        r.modes.some((m) => m.refinement)
          ? h('table', { class: 'table compact' },
            h('thead', {}, h('tr', {}, h('th', {}, 'step-1 refinement'), h('th', {}, 'stop'), h('th', {}, 'steps'), h('th', {}, 'time'), h('th', {}, 'residual'), h('th', {}, 'sign changes, last s'), h('th', {}, 'took'))),
            h('tbody', {}, r.modes.map((m) => h('tr', {}, h('th', {}, m.name), solveCells(m.refinement, spec)))))
          : null,
        h('h3', {}, 'State space'),
        h('table', { class: 'table compact', id: 'report-states' },
          h('thead', {}, h('tr', {}, h('th', {}, 'state'), h('th', {}, 'unit'), h('th', { class: 'num' }, 'from'), h('th', { class: 'num' }, 'to'), h('th', { class: 'num' }, 'nodes'))),
          h('tbody', {}, spec.states.map((st, k) => h('tr', {},
            h('th', {}, st), h('td', {}, (spec.units || {})[st] || '–'),
            h('td', { class: 'num' }, num(spec.grid.lo[k])), h('td', { class: 'num' }, num(spec.grid.hi[k])),
            h('td', { class: 'num' }, `${num(spec.grid.points[k])}${(spec.grid.periodic || []).includes(st) ? ' (periodic)' : ''}`))))),
        h('p', { class: 'muted small' }, spec.transitions.map((t, i) => [i ? h('br') : null,
          `${t.from} → ${t.to} when `, h('code', {}, typeof t.guard === 'string' ? `${t.guard} ≥ 0` : JSON.stringify(t.guard)), ...resetText(t)])))),

    chainPanel(r),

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
        h('thead', {}, h('tr', {}, h('th', {}, 'solve'), h('th', {}, 'stop'), h('th', { class: 'num' }, 'steps'), h('th', { class: 'num' }, 'time reached'), h('th', { class: 'num' }, 'residual'), h('th', { class: 'num' }, 'sign changes, last s'), h('th', { class: 'num' }, 'took'))),
        h('tbody', {}, r.transitions.map((t) => h('tr', {}, h('th', {}, `refine ${t.from} → ${t.to}`), solveCells(t.solve, spec))),
          r.global ? h('tr', {}, h('th', {}, 'refine the global CBF'), solveCells(r.global.solve, spec)) : null))),
  );
}
