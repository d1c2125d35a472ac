// The one way the dashboard talks to the server: fetch with the API key (if any) as a Bearer
// token, a prompt for a key on 401 (the request is retried once the user gives one), and every
// error answer turned into an ApiError that carries the server's code, message and JSON path.

const KEY_STORAGE = 'hycbf.apiKey';

/** An error answer of the API: `{"error": {"code", "message", "path"?, "kind"?}}`. */
export class ApiError extends Error {
  constructor(status, body, fallback) {
    const e = (body && body.error) || {};
    super(e.message || fallback || `the server answered ${status}`);
    this.status = status;
    this.code = e.code || (status === 0 ? 'network' : `http_${status}`);
    this.path = e.path ?? null;
    this.kind = e.kind ?? null;
  }
  /** True for a 403: a read-only key tried a write. */
  get readOnly() { return this.status === 403; }
  /** True when the request was aborted on purpose (a newer one replaced it). */
  get aborted() { return this.code === 'aborted'; }
}

export function apiKey() {
  return sessionStorage.getItem(KEY_STORAGE) || '';
}

const authListeners = new Set();
/** Calls `fn({asking, reason, key})` whenever the key prompt opens or the key changes. */
export function onAuthChange(fn) {
  authListeners.add(fn);
  return () => authListeners.delete(fn);
}
function emitAuth(state) {
  for (const fn of authListeners) fn({ key: apiKey(), ...state });
}

let waiting = null; // { promise, resolve } while the prompt is open

/** Opens the key prompt (once, however many requests are waiting) and resolves with the new key. */
function askForKey(reason) {
  if (!waiting) {
    let resolve;
    const promise = new Promise((r) => { resolve = r; });
    waiting = { promise, resolve };
    emitAuth({ asking: true, reason });
  }
  return waiting.promise;
}

/** Stores a key for this tab and retries every request that waited for one. */
export function setApiKey(key) {
  sessionStorage.setItem(KEY_STORAGE, key.trim());
  const w = waiting;
  waiting = null;
  emitAuth({ asking: false });
  if (w) w.resolve(key);
}

export function forgetApiKey() {
  sessionStorage.removeItem(KEY_STORAGE);
  emitAuth({ asking: false });
}

/**
 * Sends one request. `body` (a string, sent as is, or a value, sent as JSON) makes it a JSON
 * request. Resolves with the Response for 2xx, rejects with an ApiError otherwise. A 401 opens
 * the key prompt and retries with the key the user gives.
 */
export async function request(path, { method = 'GET', body, signal } = {}) {
  for (let attempt = 0; ; attempt++) {
    const key = apiKey();
    const headers = {};
    if (key) headers.Authorization = `Bearer ${key}`;
    let payload;
    if (body !== undefined) {
      headers['Content-Type'] = 'application/json';
      payload = typeof body === 'string' ? body : JSON.stringify(body);
    }
    let resp;
    try {
      resp = await fetch(path, { method, headers, body: payload, signal });
    } catch (err) {
      if (err && err.name === 'AbortError') throw Object.assign(new ApiError(0, null, 'aborted'), { code: 'aborted' });
      throw new ApiError(0, null, `the server could not be reached (${err && err.message})`);
    }
    if (resp.status === 401 && attempt < 20) {
      await askForKey(key ? 'The server did not accept this key; enter another.' : 'This server needs an API key.');
      continue;
    }
    if (!resp.ok) {
      let parsed = null;
      try { parsed = await resp.json(); } catch { /* not JSON */ }
      throw new ApiError(resp.status, parsed);
    }
    return resp;
  }
}

export async function getJSON(path, opts) {
  return (await request(path, opts)).json();
}

export async function postJSON(path, body, opts = {}) {
  return (await request(path, { ...opts, method: 'POST', body })).json();
}

/** Fetches SVG text (with the key: an <img> could not send it). */
export async function getText(path, opts) {
  return (await request(path, opts)).text();
}
