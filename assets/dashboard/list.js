// The automata list: every automaton with its job's status badge, a live progress bar while the
// job is queued or running (the job polled every 400 ms), and cancel / delete buttons.

import { getJSON, request } from './api.js';
import { badge, clear, errorNote, h, progressBar, seconds, showNote, when } from './dom.js';

const LIST_EVERY_MS = 2000;
const JOB_EVERY_MS = 400;
const PAGE = 50;

export function renderList(root) {
  let stopped = false;
  let offset = 0;
  const rows = new Map(); // automaton id -> row state
  const jobTimers = new Map(); // job id -> timer
  const tbody = h('tbody');
  const summary = h('span', { class: 'muted' });
  const pager = h('div', { class: 'pager' });
  const listNote = h('div');

  root.append(
    h('div', { class: 'page-head' },
      h('h1', {}, 'Automata'),
      h('a', { class: 'button primary', href: '#/new' }, 'New automaton…')),
    h('p', { class: 'lede' },
      'Each automaton is a hybrid system with one local CBF per mode. Its synthesis refines them by Hamilton-Jacobi reachability so that every switch lands safely; open one for its report, its sets and simulations.'),
    listNote,
    h('table', { class: 'table automata', id: 'automata' },
      h('thead', {}, h('tr', {},
        h('th', {}, 'Name'), h('th', {}, 'Id'), h('th', {}, 'Status'), h('th', { class: 'col-progress' }, 'Synthesis'),
        h('th', {}, 'Created'), h('th', {}, ''))),
      tbody),
    h('div', { class: 'list-foot' }, summary, pager),
  );

  function pollJob(jobId, row) {
    if (stopped || jobTimers.has(jobId)) return;
    const tick = async () => {
      if (stopped) return;
      try {
        const job = await getJSON(`/v1/jobs/${encodeURIComponent(jobId)}`);
        updateJob(row, job);
        if (job.status === 'queued' || job.status === 'running') {
          jobTimers.set(jobId, setTimeout(tick, JOB_EVERY_MS));
          return;
        }
      } catch (err) {
        if (err.status !== 404) showNote(row.note, err);
      }
      jobTimers.delete(jobId);
    };
    jobTimers.set(jobId, setTimeout(tick, 0));
  }

  function updateJob(row, job) {
    row.job = job;
    row.status = job.status;
    clear(row.statusCell).append(badge(job.status));
    row.bar.update(job);
    const active = job.status === 'queued' || job.status === 'running';
    row.bar.el.hidden = !(active || job.status === 'succeeded');
    clear(row.detail);
    if (job.status === 'succeeded') row.detail.append(`done in ${seconds(job.elapsed_seconds)}`);
    else if (job.status === 'failed') row.detail.append(h('span', { class: 'error-text' }, job.error || 'failed'));
    else if (job.status === 'cancelled') row.detail.append('cancelled; submit the spec again to re-queue it');
    else if (job.status === 'queued') row.detail.append('waiting for a worker');
    row.cancel.hidden = !active;
    row.tr.dataset.status = job.status;
  }

  function makeRow(item) {
    const bar = progressBar();
    const row = {
      id: item.id, jobId: item.job_id, status: item.status, bar,
      statusCell: h('td', {}, badge(item.status)),
      detail: h('div', { class: 'bar-detail muted' }),
      note: h('div', { class: 'action-note' }),
    };
    row.cancel = h('button', { type: 'button', class: 'small', onclick: () => act(row, 'cancel') }, 'Cancel');
    row.del = h('button', { type: 'button', class: 'small danger', onclick: () => act(row, 'delete') }, 'Delete');
    row.tr = h('tr', { dataset: { id: item.id, status: item.status || '' } },
      h('td', {}, h('a', { href: `#/automata/${item.id}`, class: 'name' }, item.name)),
      h('td', {}, h('code', { class: 'id' }, item.id)),
      row.statusCell,
      h('td', { class: 'col-progress' }, bar.el, row.detail),
      h('td', { class: 'nowrap' }, when(item.created_at)),
      h('td', { class: 'actions' },
        h('a', { class: 'button small', href: `#/automata/${item.id}` }, 'Open'), row.cancel, row.del, row.note),
    );
    bar.update({ status: item.status, progress: { fraction: item.status === 'succeeded' ? 1 : 0 } });
    bar.el.hidden = item.status !== 'succeeded' && item.status !== 'running' && item.status !== 'queued';
    row.cancel.hidden = !(item.status === 'queued' || item.status === 'running');
    return row;
  }

  async function act(row, what) {
    showNote(row.note, null);
    if (what === 'delete' && !row.confirming) {
      row.confirming = true;
      row.del.textContent = 'Really delete?';
      setTimeout(() => { row.confirming = false; row.del.textContent = 'Delete'; }, 4000);
      return;
    }
    try {
      if (what === 'cancel') {
        await request(`/v1/jobs/${encodeURIComponent(row.jobId)}`, { method: 'DELETE' });
        pollJob(row.jobId, row);
      } else {
        await request(`/v1/automata/${encodeURIComponent(row.id)}`, { method: 'DELETE' });
        row.tr.remove();
        rows.delete(row.id);
        refresh();
      }
    } catch (err) {
      showNote(row.note, err);
    }
  }

  async function refresh() {
    if (stopped) return;
    try {
      const list = await getJSON(`/v1/automata?limit=${PAGE}&offset=${offset}`);
      showNote(listNote, null);
      const seen = new Set();
      list.items.forEach((item, i) => {
        seen.add(item.id);
        let row = rows.get(item.id);
        if (!row) {
          row = makeRow(item);
          rows.set(item.id, row);
        }
        row.jobId = item.job_id;
        if (tbody.children[i] !== row.tr) tbody.insertBefore(row.tr, tbody.children[i] || null);
        const active = item.status === 'queued' || item.status === 'running';
        if (active || (row.status !== item.status) || !row.job) {
          if (item.job_id) pollJob(item.job_id, row);
        }
      });
      for (const [id, row] of rows) if (!seen.has(id)) { row.tr.remove(); rows.delete(id); }
      if (list.items.length === 0) {
        clear(tbody).append(h('tr', {}, h('td', { colspan: 6, class: 'empty' },
          'No automata yet. ', h('a', { href: '#/new' }, 'Submit a spec'), ' to start a synthesis.')));
      } else {
        const empty = tbody.querySelector('td.empty');
        if (empty) empty.parentElement.remove();
      }
      summary.textContent = list.total
        ? `${offset + 1}–${offset + list.items.length} of ${list.total}` : '';
      clear(pager);
      if (offset > 0) pager.append(h('button', { type: 'button', class: 'small', onclick: () => { offset = Math.max(0, offset - PAGE); rows.clear(); clear(tbody); refresh(); } }, '← Newer'));
      if (list.next_offset) pager.append(h('button', { type: 'button', class: 'small', onclick: () => { offset = list.next_offset; rows.clear(); clear(tbody); refresh(); } }, 'Older →'));
    } catch (err) {
      clear(listNote).append(h('p', {}, errorNote(err)));
    }
  }

  refresh();
  const timer = setInterval(refresh, LIST_EVERY_MS);
  return () => {
    stopped = true;
    clearInterval(timer);
    for (const t of jobTimers.values()) clearTimeout(t);
  };
}
