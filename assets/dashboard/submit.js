// The form for a new automaton: paste a spec or load a file (or one of the examples), POST
// it as typed, and on 400/422 show the server's message with its JSON path, the field that path
// names, and the offending text highlighted in the editor. On 202/200 it opens the automaton's
// page, where the synthesis progress shows.

import { postJSON } from './api.js';
import { clear, errorNote, h } from './dom.js';
import { describePointer, lineOf, offsetOf, rangeOf } from './jsonpos.js';

const DRAFT = 'hycbf.draft';

export function renderSubmit(root) {
  const textarea = h('textarea', {
    id: 'spec-text', class: 'code-input', spellcheck: 'false', wrap: 'off', autocomplete: 'off',
    'aria-label': 'Automaton spec (JSON)',
    placeholder: '{\n  "name": "my-automaton",\n  "states": ["p", "v", "d"],\n  …\n}',
  });
  textarea.value = sessionStorage.getItem(DRAFT) || '';
  const gutter = h('pre', { class: 'gutter', 'aria-hidden': 'true' });
  const backdrop = h('pre', { class: 'backdrop', 'aria-hidden': 'true' });
  const editor = h('div', { class: 'editor' }, gutter, h('div', { class: 'code-wrap' }, backdrop, textarea));
  const fileInput = h('input', { type: 'file', id: 'spec-file', accept: '.json,application/json' });
  const fileName = h('span', { class: 'muted' });
  const result = h('div', { id: 'submit-result', class: 'submit-result' });
  const submit = h('button', { type: 'submit', class: 'primary', id: 'submit-spec' }, 'Submit and synthesise');
  const actionNote = h('span', { class: 'action-note' });
  let mark = null; // {start, end, line} of the error shown

  function paint() {
    const text = textarea.value;
    const lines = text.split('\n').length;
    const errLine = mark ? mark.line : -1;
    clear(gutter);
    for (let l = 1; l <= Math.max(lines, 1); l++) {
      gutter.append(h('span', { class: l === errLine ? 'err-line' : null }, String(l)), '\n');
    }
    clear(backdrop);
    if (mark && mark.end <= text.length) {
      backdrop.append(text.slice(0, mark.start), h('mark', {}, text.slice(mark.start, Math.max(mark.end, mark.start + 1)) || ' '),
        text.slice(Math.max(mark.end, mark.start + 1)), '\n');
    } else {
      backdrop.append(text, '\n');
    }
    syncScroll();
  }
  function syncScroll() {
    backdrop.scrollTop = textarea.scrollTop;
    backdrop.scrollLeft = textarea.scrollLeft;
    gutter.scrollTop = textarea.scrollTop;
  }
  textarea.addEventListener('scroll', syncScroll);
  textarea.addEventListener('input', () => {
    mark = null;
    sessionStorage.setItem(DRAFT, textarea.value);
    paint();
  });

  function load(text, name) {
    textarea.value = text;
    sessionStorage.setItem(DRAFT, text);
    fileName.textContent = name ? `loaded ${name}` : '';
    mark = null;
    clear(result);
    paint();
  }

  fileInput.addEventListener('change', async () => {
    const f = fileInput.files && fileInput.files[0];
    if (f) load(await f.text(), `${f.name} (${f.size.toLocaleString('en-US')} bytes)`);
  });

  async function loadExample(file) {
    const r = await fetch(`/ui/${file}`);
    load(await r.text(), file.replace('example-', 'api/examples/'));
  }

  /** Shows a 400/422 with its path, the field it names and the text around it. */
  function showError(err) {
    const text = textarea.value;
    let spec = null;
    try { spec = JSON.parse(text); } catch { /* malformed */ }
    let at = null;
    const lc = /line (\d+),? column (\d+)/.exec(err.message);
    if (err.code === 'malformed_json' && lc) {
      const off = Math.min(offsetOf(text, Number(lc[1]), Number(lc[2])), Math.max(0, text.length - 1));
      at = { start: off, end: off + 1, exact: true };
    } else if (err.path) {
      at = rangeOf(text, err.path);
      // An expression error says where in the string: mark that token.
      const pos = /at position (\d+)/.exec(err.message);
      if (at && at.exact && pos && text[at.start] === '"') {
        const tok = /`([^`]+)` at position/.exec(err.message);
        const s = at.start + 1 + Number(pos[1]);
        const len = tok ? tok[1].length : 1;
        if (s + len < at.end) at = { ...at, start: s, end: s + len };
      } else if (at && !at.exact && at.keyStart !== undefined) {
        at = { ...at, end: Math.min(at.end, at.start + 1) };
      }
      // A whole object or array (a missing field, say): mark where the parser stopped, if it
      // said, or else the opening bracket, rather than paint every line of it.
      if (at && text.slice(at.start, at.end).includes('\n')) {
        if (lc) {
          const off = Math.min(offsetOf(text, Number(lc[1]), Number(lc[2])), Math.max(0, text.length - 1));
          at = { ...at, start: off, end: off + 1 };
        } else {
          at = { ...at, end: at.start + 1 };
        }
      }
    }
    mark = at ? { start: at.start, end: at.end, line: lineOf(text, at.start) } : null;
    paint();

    const where = err.path
      ? h('div', { class: 'error-path' },
        h('span', { class: 'error-label' }, 'Field'),
        h('code', { class: 'path', id: 'error-path' }, err.path),
        spec ? h('span', { class: 'muted' }, describePointer(err.path, spec)) : null,
        err.kind ? h('span', { class: 'muted kind' }, `(${err.kind.replace(/_/g, ' ')})`) : null)
      : null;
    let excerpt = null;
    if (mark) {
      const lines = text.split('\n');
      const from = Math.max(1, mark.line - 1);
      const to = Math.min(lines.length, mark.line + 1);
      const rows = [];
      for (let l = from; l <= to; l++) {
        const line = lines[l - 1];
        let body = line;
        if (l === mark.line) {
          const lineStart = offsetOf(text, l, 1);
          const s = mark.start - lineStart;
          const e = Math.min(line.length, Math.max(s + 1, mark.end - lineStart));
          body = [line.slice(0, s), h('mark', {}, line.slice(s, e) || ' '), line.slice(e)];
        }
        rows.push(h('div', { class: l === mark.line ? 'ex-line err-line' : 'ex-line' },
          h('span', { class: 'ex-no' }, String(l)), h('span', {}, body)));
      }
      excerpt = h('div', { class: 'excerpt' },
        at && !at.exact ? h('div', { class: 'muted' }, `Nearest text to ${err.path} (the field is missing there):`) : null,
        h('pre', {}, rows));
    }
    clear(result).append(h('div', { class: 'error-panel', role: 'alert', id: 'spec-error', dataset: { code: err.code } },
      h('div', { class: 'error-title' }, err.status === 422 ? 'The spec is not valid' : `The server refused it (${err.status})`),
      where,
      h('p', { class: 'error-message', id: 'error-message' }, err.message),
      excerpt));
    if (mark) {
      textarea.focus({ preventScroll: true });
      textarea.setSelectionRange(mark.start, Math.max(mark.end, mark.start + 1));
      const lineHeight = parseFloat(getComputedStyle(textarea).lineHeight) || 20;
      textarea.scrollTop = Math.max(0, (mark.line - 5) * lineHeight);
      syncScroll();
    }
  }

  const form = h('form', { class: 'submit-form', id: 'submit-form' },
    h('div', { class: 'submit-tools' },
      h('label', { class: 'button' }, 'Upload a file…', fileInput),
      h('button', { type: 'button', onclick: () => loadExample('example-acc.json') }, 'Load the ACC example'),
      h('button', { type: 'button', onclick: () => loadExample('example-dubins.json') }, 'Load the Dubins example'),
      h('button', { type: 'button', onclick: () => loadExample('example-ring.json') }, 'Load the ring road example'),
      fileName),
    result,
    editor,
    h('div', { class: 'submit-row' }, submit, actionNote));

  form.addEventListener('submit', async (ev) => {
    ev.preventDefault();
    clear(actionNote);
    clear(result);
    mark = null;
    paint();
    if (!textarea.value.trim()) {
      actionNote.append(h('span', { class: 'note note-error' }, 'Paste a spec or load a file first.'));
      return;
    }
    submit.disabled = true;
    try {
      const r = await postJSON('/v1/automata', textarea.value);
      location.hash = `#/automata/${encodeURIComponent(r.id)}`;
    } catch (err) {
      if (err.status === 400 || err.status === 422) showError(err);
      else actionNote.append(errorNote(err));
    } finally {
      submit.disabled = false;
    }
  });

  root.append(
    h('div', { class: 'page-head' }, h('h1', {}, 'New automaton')),
    h('p', { class: 'lede' },
      'Paste an automaton spec (JSON, the ', h('code', {}, 'Spec'), ' schema of ', h('a', { href: '/openapi.json', target: '_blank' }, '/openapi.json'),
      ') or load a file. The server validates it, stores it under a hash of its canonical form and queues its synthesis; the same spec again reuses the stored one.'),
    form);
  paint();
  return () => {};
}
