// The dashboard's entry point: a hash router over three views (the automata list, the form for
// a new spec, an automaton's page with its tabs) and the API-key banner. Each view returns a
// cleanup function that stops its polling when the user leaves it.

import { apiKey, forgetApiKey, onAuthChange, setApiKey } from './api.js';
import { clear, h } from './dom.js';
import { renderList } from './list.js';
import { renderSubmit } from './submit.js';
import { renderAutomaton } from './automaton.js';

const main = document.getElementById('main');
let cleanup = null;

function route() {
  if (cleanup) cleanup();
  cleanup = null;
  clear(main);
  const hash = location.hash.replace(/^#/, '') || '/';
  const parts = hash.split('/').filter(Boolean);
  let nav = 'list';
  if (parts[0] === 'new') {
    nav = 'new';
    cleanup = renderSubmit(main);
  } else if (parts[0] === 'automata' && parts[1]) {
    nav = '';
    cleanup = renderAutomaton(main, decodeURIComponent(parts[1]), parts[2] || 'report');
  } else {
    cleanup = renderList(main);
  }
  for (const a of document.querySelectorAll('[data-nav]')) a.classList.toggle('active', a.dataset.nav === nav);
}

// The key banner: opened by api.js on a 401, closed once a key is given.
const banner = document.getElementById('key-banner');
const form = document.getElementById('key-form');
const input = document.getElementById('key-input');
const reason = document.getElementById('key-reason');
const status = document.getElementById('key-status');

function showKeyStatus() {
  const key = apiKey();
  clear(status);
  status.hidden = !key;
  if (key) {
    status.append(
      h('span', {}, 'API key ', h('code', {}, `…${key.slice(-4)}`)),
      h('button', { type: 'button', class: 'link', onclick: () => { forgetApiKey(); route(); } }, 'forget'),
    );
  }
}

onAuthChange((s) => {
  if (s.asking) {
    reason.textContent = s.reason;
    banner.hidden = false;
    input.value = '';
    input.focus();
  } else {
    banner.hidden = true;
  }
  showKeyStatus();
});

form.addEventListener('submit', (ev) => {
  ev.preventDefault();
  if (input.value.trim()) setApiKey(input.value);
});

window.addEventListener('hashchange', route);
showKeyStatus();
route();
