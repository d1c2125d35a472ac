// Small DOM functions shared by the views: element construction, number formatting, status
// badges, progress bars, error notes next to actions, and safe inlining of server SVGs.

/** `h('div', {class: 'x', onclick: f}, child, ...)`: children may be strings, nodes, arrays or null. */
export function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === null || v === undefined || v === false) continue;
    if (k.startsWith('on') && typeof v === 'function') el.addEventListener(k.slice(2), v);
    else if (k === 'class') el.className = v;
    else if (k === 'dataset') Object.assign(el.dataset, v);
    else if (k === 'value') el.value = v;
    else if (k === 'checked') el.checked = !!v;
    else el.setAttribute(k, v === true ? '' : String(v));
  }
  append(el, children);
  return el;
}

function append(el, children) {
  for (const c of children) {
    if (c === null || c === undefined || c === false) continue;
    if (Array.isArray(c)) append(el, c);
    else el.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
}

export function clear(el) {
  while (el.firstChild) el.removeChild(el.firstChild);
  return el;
}

/** A number with about `digits` significant digits, thousands grouped, no exponent for usual sizes. */
export function num(x, digits = 4) {
  if (x === null || x === undefined) return '–';
  if (typeof x !== 'number' || !Number.isFinite(x)) return String(x);
  if (Number.isInteger(x) && Math.abs(x) < 1e9) return x.toLocaleString('en-US');
  const a = Math.abs(x);
  if (a !== 0 && (a < 1e-3 || a >= 1e7)) return x.toExponential(digits - 1);
  return x.toLocaleString('en-US', { maximumSignificantDigits: digits });
}

export function percent(f, digits = 1) {
  if (typeof f !== 'number') return '–';
  return `${(f * 100).toFixed(digits)}%`;
}

export function seconds(s) {
  if (typeof s !== 'number') return '–';
  if (s < 1) return `${Math.round(s * 1000)} ms`;
  if (s < 120) return `${s.toFixed(s < 10 ? 2 : 1)} s`;
  return `${Math.floor(s / 60)} min ${Math.round(s % 60)} s`;
}

export function when(iso) {
  if (!iso) return '–';
  const d = new Date(iso);
  if (Number.isNaN(d.getTime())) return iso;
  const two = (n) => String(n).padStart(2, '0');
  return `${d.getFullYear()}-${two(d.getMonth() + 1)}-${two(d.getDate())} ${two(d.getHours())}:${two(d.getMinutes())}:${two(d.getSeconds())}`;
}

/** A coloured job status badge. */
export function badge(status) {
  const s = status || 'unknown';
  return h('span', { class: `badge badge-${s}`, dataset: { status: s } }, s);
}

/** A pass/fail mark. */
export function passMark(ok) {
  return h('span', { class: ok ? 'pass' : 'fail' }, ok ? '✓ pass' : '✗ fail');
}

/** A progress bar with its stage; `update(job)` moves it. */
export function progressBar() {
  const fill = h('div', { class: 'bar-fill' });
  const label = h('span', { class: 'bar-label' });
  const el = h('div', { class: 'progress', role: 'progressbar', 'aria-valuemin': 0, 'aria-valuemax': 100 },
    h('div', { class: 'bar' }, fill), label);
  const update = (job) => {
    const p = (job && job.progress) || {};
    const f = Math.max(0, Math.min(1, Number(p.fraction) || 0));
    const pct = Math.round(f * 100);
    fill.style.width = `${pct}%`;
    el.setAttribute('aria-valuenow', String(pct));
    el.dataset.fraction = String(f);
    el.dataset.status = job ? job.status : '';
    el.classList.toggle('done', job && job.status === 'succeeded');
    el.classList.toggle('bad', job && (job.status === 'failed' || job.status === 'cancelled'));
    const stage = p.stage ? ` · ${p.stage}` : '';
    const step = p.step ? ` · step ${p.step}` : '';
    label.textContent = `${pct}%${stage}${job && job.status === 'running' ? step : ''}`;
  };
  return { el, update };
}

/**
 * Shows what went wrong next to the element that started it (a button or a field):
 * a 403 becomes "this key is read-only".
 */
export function errorNote(err) {
  if (err && err.readOnly) {
    return h('span', { class: 'note note-error', role: 'alert', dataset: { code: 'forbidden' } },
      'This key is read-only: ', h('span', { class: 'muted' }, err.message));
  }
  const msg = err ? err.message : 'failed';
  const path = err && err.path ? h('code', { class: 'path' }, err.path) : null;
  return h('span', { class: 'note note-error', role: 'alert', dataset: { code: (err && err.code) || '' } },
    path, path ? ' ' : null, msg);
}

/** Replaces the note in `slot` (an element) by the note of `err`, or clears it. */
export function showNote(slot, err) {
  clear(slot);
  if (err) slot.append(errorNote(err));
}

/**
 * Puts a server SVG into `container`, without its scripts or event handlers, scaled to the
 * container's width (its viewBox is kept or made from width/height).
 */
export function inlineSvg(container, text) {
  const doc = new DOMParser().parseFromString(text, 'image/svg+xml');
  const svg = doc.documentElement;
  if (!svg || svg.nodeName.toLowerCase() !== 'svg' || doc.querySelector('parsererror')) {
    clear(container).append(h('p', { class: 'note note-error' }, 'The server sent a picture that is not valid SVG.'));
    return null;
  }
  for (const bad of svg.querySelectorAll('script, foreignObject')) bad.remove();
  for (const el of [svg, ...svg.querySelectorAll('*')]) {
    for (const a of [...el.attributes]) {
      if (a.name.toLowerCase().startsWith('on')) el.removeAttribute(a.name);
      if ((a.name === 'href' || a.name === 'xlink:href') && /^\s*javascript:/i.test(a.value)) el.removeAttribute(a.name);
    }
  }
  const w = parseFloat(svg.getAttribute('width'));
  const hgt = parseFloat(svg.getAttribute('height'));
  if (!svg.getAttribute('viewBox') && w && hgt) svg.setAttribute('viewBox', `0 0 ${w} ${hgt}`);
  svg.removeAttribute('width');
  svg.removeAttribute('height');
  svg.setAttribute('preserveAspectRatio', 'xMidYMid meet');
  svg.classList.add('figure-svg');
  const node = document.importNode(svg, true);
  clear(container).append(node);
  return node;
}

/** A display name with its unit: `v [m/s]`. */
export function withUnit(name, units) {
  const u = units && units[name];
  return u ? `${name} [${u}]` : name;
}

/** Calls `fn` at most once per `ms`, with the last arguments. */
export function debounce(fn, ms) {
  let t = null;
  return (...args) => {
    clearTimeout(t);
    t = setTimeout(() => fn(...args), ms);
  };
}
