// Where each value of a JSON text sits: a small JSON parser that records, for every JSON pointer
// (`/modes/0/f/1`), the character range of its value and of its key. It lets the submit form
// put the server's error path back onto the text the user typed. A syntax error stops it; what
// it found before is still returned.

/** Returns `Map(pointer -> {start, end, keyStart?, keyEnd?})`. */
export function locate(text) {
  const map = new Map();
  let i = 0;
  const ws = () => { while (i < text.length && ' \t\r\n'.includes(text[i])) i++; };
  const esc = (s) => s.replace(/~/g, '~0').replace(/\//g, '~1');
  const fail = () => { throw new Error('syntax'); };

  function str() {
    const start = i;
    if (text[i] !== '"') fail();
    i++;
    let out = '';
    while (i < text.length && text[i] !== '"') {
      if (text[i] === '\\') {
        const c = text[i + 1];
        if (c === 'u') { out += String.fromCharCode(parseInt(text.slice(i + 2, i + 6), 16)); i += 6; continue; }
        out += { n: '\n', t: '\t', r: '\r', b: '\b', f: '\f' }[c] ?? c;
        i += 2;
        continue;
      }
      out += text[i++];
    }
    if (text[i] !== '"') fail();
    i++;
    return { value: out, start, end: i };
  }

  function value(ptr, key) {
    ws();
    const start = i;
    const c = text[i];
    if (c === '{') {
      i++;
      ws();
      if (text[i] === '}') i++;
      else {
        for (;;) {
          ws();
          const k = str();
          ws();
          if (text[i] !== ':') fail();
          i++;
          value(`${ptr}/${esc(k.value)}`, k);
          ws();
          if (text[i] === ',') { i++; continue; }
          if (text[i] === '}') { i++; break; }
          fail();
        }
      }
    } else if (c === '[') {
      i++;
      ws();
      if (text[i] === ']') i++;
      else {
        for (let n = 0; ; n++) {
          value(`${ptr}/${n}`, null);
          ws();
          if (text[i] === ',') { i++; continue; }
          if (text[i] === ']') { i++; break; }
          fail();
        }
      }
    } else if (c === '"') {
      str();
    } else {
      const m = /^(-?\d+(\.\d+)?([eE][+-]?\d+)?|true|false|null)/.exec(text.slice(i, i + 64));
      if (!m) fail();
      i += m[0].length;
    }
    const at = { start, end: i };
    if (key) { at.keyStart = key.start; at.keyEnd = key.end; }
    map.set(ptr, at);
  }

  try {
    value('', null);
  } catch { /* partial map */ }
  return map;
}

/** The range of `pointer` in `text`, or of its nearest ancestor that exists; null for none. */
export function rangeOf(text, pointer) {
  const map = locate(text);
  let p = pointer === '/' ? '' : (pointer || '');
  for (;;) {
    const at = map.get(p);
    if (at) return { ...at, pointer: p, exact: p === (pointer === '/' ? '' : pointer) };
    if (!p) return null;
    p = p.slice(0, p.lastIndexOf('/'));
  }
}

/** Character offset of a 1-based line and column. */
export function offsetOf(text, line, column) {
  let off = 0;
  for (let l = 1; l < line; l++) {
    const nl = text.indexOf('\n', off);
    if (nl < 0) return text.length;
    off = nl + 1;
  }
  return Math.min(text.length, off + Math.max(0, column - 1));
}

/** The 1-based line of a character offset. */
export function lineOf(text, offset) {
  let line = 1;
  for (let k = 0; k < offset && k < text.length; k++) if (text[k] === '\n') line++;
  return line;
}

/** A readable form of a JSON pointer into a spec, naming modes: `modes[0] “dry” › f[1]`. */
export function describePointer(pointer, spec) {
  if (!pointer || pointer === '/') return 'the whole document';
  const parts = pointer.split('/').slice(1).map((s) => s.replace(/~1/g, '/').replace(/~0/g, '~'));
  const out = [];
  let node = spec;
  for (const part of parts) {
    const next = node && typeof node === 'object' ? node[part] : undefined;
    if (Array.isArray(node)) {
      const name = next && typeof next === 'object' && !Array.isArray(next) && typeof next.name === 'string'
        ? ` “${next.name}”`
        : next && typeof next === 'object' && next.from && next.to ? ` “${next.from} → ${next.to}”` : '';
      out[out.length - 1] = `${out[out.length - 1] ?? ''}[${part}]${name}`;
    } else {
      out.push(part);
    }
    node = next;
  }
  return out.join(' › ');
}
