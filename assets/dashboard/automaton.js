// One automaton's page: its name, status and live synthesis progress (the job polled every
// 400 ms until it ends), cancel / delete, and four tabs: the report, the slice viewer, the
// simulation of the three controllers, and the canonical spec.

import { getJSON, request } from './api.js';
import { badge, clear, errorNote, h, progressBar, seconds, showNote, when } from './dom.js';
import { renderReport } from './report.js';
import { renderSlices } from './slices.js';
import { renderSimulate } from './simulate.js';

const JOB_EVERY_MS = 400;
const TABS = [
  ['report', 'Report'],
  ['slices', 'Slice viewer'],
  ['simulate', 'Simulation'],
  ['spec', 'Spec'],
];

export function renderAutomaton(root, id, tab) {
  let stopped = false;
  let timer = null;
  let tabCleanup = null;
  const base = `/v1/automata/${encodeURIComponent(id)}`;
  const title = h('h1', {}, id);
  const status = h('span', { id: 'automaton-status' });
  const bar = progressBar();
  bar.el.id = 'automaton-progress';
  const jobLine = h('div', { class: 'muted job-line' });
  const actionNote = h('span', { class: 'action-note' });
  const cancelBtn = h('button', { type: 'button', class: 'small', hidden: true, onclick: () => cancel() }, 'Cancel synthesis');
  const deleteBtn = h('button', { type: 'button', class: 'small danger', onclick: () => remove() }, 'Delete');
  const tabBar = h('nav', { class: 'tabs', role: 'tablist' });
  const body = h('section', { class: 'tab-body', id: 'tab-body' });
  let doc = null;
  let confirming = false;

  root.append(
    h('div', { class: 'page-head' },
      h('div', {},
        h('div', { class: 'title-line' }, title, h('code', { class: 'muted' }, id)),
        h('div', { class: 'progress-row' }, bar.el, jobLine)),
      h('div', { class: 'head-status' }, status, cancelBtn, deleteBtn, actionNote)),
    tabBar,
    body);

  function drawTabs() {
    clear(tabBar);
    for (const [key, label] of TABS) {
      const ready = doc && doc.status === 'succeeded';
      const needsReady = key === 'slices' || key === 'simulate';
      tabBar.append(h('a', {
        href: `#/automata/${encodeURIComponent(id)}/${key}`,
        class: `tab${key === tab ? ' active' : ''}${needsReady && !ready ? ' waiting' : ''}`,
        role: 'tab', 'aria-selected': key === tab ? 'true' : 'false', dataset: { tab: key },
      }, label));
    }
  }

  function drawJob(job) {
    clear(status).append(badge(job ? job.status : null));
    if (!job) return;
    bar.update(job);
    const active = job.status === 'queued' || job.status === 'running';
    cancelBtn.hidden = !active;
    const parts = [];
    if (job.status === 'queued') parts.push('queued, waiting for a worker');
    if (job.started_at) parts.push(`started ${when(job.started_at)}`);
    if (job.elapsed_seconds !== null && job.elapsed_seconds !== undefined) parts.push(`${active ? 'running for' : 'took'} ${seconds(job.elapsed_seconds)}`);
    if (job.attempts > 1) parts.push(`attempt ${job.attempts}`);
    clear(jobLine).append(parts.join(' · '));
    if (job.status === 'failed') jobLine.append(h('div', { class: 'error-text' }, `Failed: ${job.error || 'no reason given'}`));
    if (job.status === 'cancelled') jobLine.append(h('div', {}, 'Cancelled. Submit the same spec again to queue it again.'));
  }

  function drawBody() {
    if (tabCleanup) tabCleanup();
    tabCleanup = null;
    clear(body);
    if (!doc) return;
    const ready = doc.status === 'succeeded';
    if (tab === 'spec') {
      body.append(h('pre', { class: 'code-block' }, JSON.stringify(doc.spec, null, 2)));
    } else if (!ready) {
      const what = doc.status === 'failed' || doc.status === 'cancelled'
        ? `The synthesis ${doc.status}; there is nothing to show.`
        : 'The report, the grids and simulations are available once the synthesis has succeeded. This page updates by itself.';
      body.append(h('p', { class: 'placeholder' }, what));
    } else if (tab === 'slices') {
      tabCleanup = renderSlices(body, doc);
    } else if (tab === 'simulate') {
      tabCleanup = renderSimulate(body, doc);
    } else {
      renderReport(body, doc);
    }
  }

  async function load() {
    try {
      doc = await getJSON(base);
    } catch (err) {
      clear(body).append(h('p', {}, errorNote(err)));
      return;
    }
    if (stopped) return;
    title.textContent = doc.name;
    document.title = `${doc.name} · hycbf`;
    drawJob(doc.job);
    drawTabs();
    drawBody();
    if (doc.status === 'queued' || doc.status === 'running') poll();
  }

  async function poll() {
    if (stopped || !doc || !doc.job_id) return;
    try {
      const job = await getJSON(`/v1/jobs/${encodeURIComponent(doc.job_id)}`);
      if (stopped) return;
      drawJob(job);
      if (job.status === 'queued' || job.status === 'running') {
        timer = setTimeout(poll, JOB_EVERY_MS);
      } else {
        load(); // The report (or the error) is in the automaton's document.
      }
    } catch (err) {
      showNote(actionNote, err);
      timer = setTimeout(poll, JOB_EVERY_MS * 5);
    }
  }

  async function cancel() {
    showNote(actionNote, null);
    try {
      await request(`/v1/jobs/${encodeURIComponent(doc.job_id)}`, { method: 'DELETE' });
      clearTimeout(timer);
      poll();
    } catch (err) {
      showNote(actionNote, err);
    }
  }

  async function remove() {
    showNote(actionNote, null);
    if (!confirming) {
      confirming = true;
      deleteBtn.textContent = 'Really delete?';
      setTimeout(() => { confirming = false; deleteBtn.textContent = 'Delete'; }, 4000);
      return;
    }
    try {
      await request(base, { method: 'DELETE' });
      location.hash = '#/';
    } catch (err) {
      showNote(actionNote, err);
    }
  }

  load();
  return () => {
    stopped = true;
    clearTimeout(timer);
    if (tabCleanup) tabCleanup();
  };
}
