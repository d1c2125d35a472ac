// How the transitions of one automaton were refined: the semantics (chained or the paper's
// Algorithm 1), and for chained semantics the order of the solves (no cycle) or the rounds of the
// fixed point (a cycle) with each round's sign changes per mode; and each transition's reset.
// It reads the report and the spec only.

import { h, num } from './dom.js';

// The card beside the Theorem 2 verdict.
export function semanticsCard(r) {
  const c = r.chain;
  let note = 'Algorithm 1: each transition against the next local set';
  if (c && c.cyclic) {
    note = c.fixed_point ? `a cycle: fixed point after ${c.rounds.length} rounds` : `a cycle: no fixed point in ${c.rounds.length} rounds`;
  } else if (c) {
    note = `against the next C*: ${c.order.length} wave${c.order.length === 1 ? '' : 's'} in reverse topological order`;
  }
  return h('div', { class: 'card', id: 'report-semantics' },
    h('div', { class: 'card-label' }, 'Semantics'),
    h('div', { class: 'card-value' }, r.semantics || 'paper'),
    h('div', { class: 'muted' }, note));
}

// `x⁺ = (…)` for a transition with a reset, else nothing.
export function resetText(t) {
  return t.reset ? [', then ', h('code', { class: 'reset' }, `x⁺ = (${t.reset.join(', ')})`)] : [];
}

// The order or the rounds, as a panel (null for the paper's semantics).
export function chainPanel(r) {
  const c = r.chain;
  if (!c) return null;
  if (!c.cyclic) {
    return h('section', { class: 'panel', id: 'report-chain' },
      h('h2', {}, 'Chained refinement: the order'),
      h('p', { class: 'muted small' }, 'Each transition is refined against the next mode’s certified set C*, once every transition out of that mode is done; the transitions of one wave are solved in parallel.'),
      h('ol', { class: 'waves' }, c.order.map((wave) => h('li', {}, wave.map((t) => t.replace('-', ' → ')).join(', ')))));
  }
  const modes = r.modes.map((m) => m.name);
  return h('section', { class: 'panel', id: 'report-chain' },
    h('h2', {}, 'Chained refinement: rounds to the fixed point'),
    h('p', { class: 'muted small' },
      `The transitions form a cycle. Round 1 refines every transition against C* = C; each later round redoes those whose next mode’s C* changed, and the sets only shrink. ${c.fixed_point ? 'The last round changed no node’s sign: the fixed point.' : 'The rounds ran out before the fixed point.'}`),
    h('table', { class: 'table compact', id: 'report-rounds' },
      h('thead', {}, h('tr', {}, h('th', {}, 'round'), h('th', {}, 'solved'),
        ...modes.map((m) => h('th', { class: 'num' }, 'C*', h('sub', {}, m))), h('th', { class: 'num' }, 'sign changes'))),
      h('tbody', {}, c.rounds.map((rd) => h('tr', { dataset: { round: String(rd.round) } },
        h('th', {}, String(rd.round)),
        h('td', {}, rd.solved.map((t) => t.replace('-', ' → ')).join(', ')),
        ...modes.map((m) => {
          const s = rd.sign_changes.find((x) => x.mode === m);
          return h('td', { class: 'num' }, s ? num(s.count) : '–');
        }),
        h('td', { class: 'num' }, num(rd.total_sign_changes)))))));
}
