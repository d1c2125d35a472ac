// The dashboard in a real headless Chromium against the real server (started by run.sh):
// submit the shipped examples from the page, watch the progress bars, read the report, drive the
// slice viewer and the simulation of the three controllers, see a validation error located in
// the text, and (with API keys) the key prompt and the read-only refusal. Saves screenshots.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { mkdtempSync, rmSync } from 'node:fs';
import { tmpdir } from 'node:os';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';

const here = path.dirname(fileURLToPath(import.meta.url));
const root = path.resolve(here, '../..');
const ACC = path.join(root, 'api/examples/acc.json');
const DUBINS = path.join(root, 'api/examples/dubins.json');
const RING = path.join(root, 'api/examples/ring.json');
const BASE = process.env.HYCBF_URL;
const KEYED = process.env.HYCBF_KEYED_URL;
const SHOTS = process.env.SCREENSHOTS || path.join(here, 'screenshots');
const CHROMIUM = process.env.CHROMIUM || '/usr/bin/chromium';
// The ACC synthesis takes about 3 s in the dev profile on 2 idle cores; this bounds a busy machine.
const SYNTH_TIMEOUT_MS = 240_000;

assert.ok(BASE, 'HYCBF_URL must name the server (run tests/browser/run.sh)');

async function launch() {
  const profile = mkdtempSync(path.join(tmpdir(), 'hycbf-chromium-'));
  const browser = await chromium.launchPersistentContext(profile, {
    executablePath: CHROMIUM,
    headless: true,
    viewport: { width: 1280, height: 800 },
    args: [
      '--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
      '--disable-background-networking', '--disable-component-update', '--disable-sync',
    ],
  });
  const page = browser.pages()[0] || await browser.newPage();
  const problems = [];
  page.on('pageerror', (e) => problems.push(`page error: ${e.message}`));
  page.on('console', (m) => { if (m.type() === 'error' && !/status of 40[13]|status of 422|status of 409/.test(m.text())) problems.push(`console: ${m.text()}`); });
  return {
    page,
    problems,
    async close() {
      await browser.close();
      rmSync(profile, { recursive: true, force: true });
    },
  };
}

const shot = (page, name) => page.screenshot({ path: path.join(SHOTS, name), fullPage: false });

/** The tolerance a report's solves were held to (the solve's own, else the spec's default). */
function doc0Tolerance(report) {
  const s = report.transitions.find((t) => t.solve)?.solve;
  return s && typeof s.tolerance === 'number' ? s.tolerance : 1e-3;
}

/** Submits a spec file through the form's file upload. */
async function submitFile(page, base, file) {
  await page.goto(`${base}/#/new`);
  await page.locator('#spec-file').setInputFiles(file);
  await page.waitForFunction(() => document.querySelector('#spec-text').value.length > 100);
  await page.click('#submit-spec');
  await page.waitForFunction(() => /^#\/automata\/[0-9a-f]+/.test(location.hash), null, { timeout: 15_000 });
  return page.evaluate(() => location.hash.split('/')[2]);
}

async function svgText(page, selector) {
  return page.locator(`${selector} svg`).first().evaluate((n) => n.outerHTML);
}

/** The text elements of the SVG shown in `selector`, trimmed. */
async function svgLabels(page, selector) {
  return page.locator(`${selector} svg`).first().evaluate((n) => [...n.querySelectorAll('text')].map((t) => t.textContent.trim()));
}

test('the dashboard, open server', async (t) => {
  const { page, problems, close } = await launch();
  t.after(close);

  await t.test('the shell and its assets are served with types and validators', async () => {
    const index = await fetch(`${BASE}/`);
    assert.equal(index.status, 200);
    assert.match(index.headers.get('content-type'), /^text\/html/);
    assert.equal(index.headers.get('cache-control'), 'no-cache');
    const js = await fetch(`${BASE}/ui/app.js`);
    assert.match(js.headers.get('content-type'), /^text\/javascript/);
    const etag = js.headers.get('etag');
    assert.ok(etag, 'assets carry an ETag');
    const again = await fetch(`${BASE}/ui/app.js`, { headers: { 'If-None-Match': etag } });
    assert.equal(again.status, 304);
    const css = await fetch(`${BASE}/ui/style.css`);
    assert.match(css.headers.get('content-type'), /^text\/css/);
    const missing = await fetch(`${BASE}/ui/nothing.js`);
    assert.equal(missing.status, 404);
    assert.equal((await missing.json()).error.code, 'not_found');
  });

  let accId;
  await t.test('ACC submitted from the page: the bar reaches 100% and the report shows', async () => {
    await page.goto(`${BASE}/`);
    await page.waitForSelector('#automata td.empty');
    accId = await submitFile(page, BASE, ACC);
    const seen = [];
    const started = Date.now();
    for (;;) {
      const st = await page.evaluate(() => {
        const bar = document.querySelector('#automaton-progress');
        return { f: Number(bar.dataset.fraction || 0), status: bar.dataset.status, badge: document.querySelector('#automaton-status .badge')?.textContent };
      });
      seen.push(st.f);
      if (st.badge === 'succeeded') break;
      assert.ok(Date.now() - started < SYNTH_TIMEOUT_MS, `the synthesis did not finish (last ${JSON.stringify(st)})`);
      await page.waitForTimeout(100);
    }
    for (let i = 1; i < seen.length; i++) assert.ok(seen[i] >= seen[i - 1], `progress went back: ${seen}`);
    assert.equal(await page.locator('#automaton-progress').getAttribute('aria-valuenow'), '100');
    assert.match(await page.locator('#automaton-progress .bar-label').textContent(), /^100%/);
    await page.waitForSelector('#theorem2-checks li');
    assert.match(await page.locator('#theorem2-verdict').textContent(), /holds/);
    // Two non-empty safe sets, one switch, two feasibility checks (and a guard check per
    // transition where the report has them), all passing.
    const report = (await (await fetch(`${BASE}/v1/automata/${accId}`)).json()).report;
    const t2 = report.theorem2;
    const nChecks = t2.nonempty_safe_sets.length + t2.switching.length + t2.control_feasibility.length + (t2.guard_invariant || []).length;
    assert.ok(nChecks >= 5, `the report has ${nChecks} checks`);
    assert.equal(await page.locator('#theorem2-checks li').count(), nChecks);
    assert.equal(await page.locator('#theorem2-checks li[data-holds="true"]').count(), nChecks);
    // Each condition says what it checks; the switching one reads as a non-empty intersection.
    const switching = await page.locator('#theorem2-checks li[data-check="switching"]').textContent();
    assert.match(switching, /a safe switch exists/);
    assert.match(switching, /∩ Guard is non-empty, or C\*dry never reaches the guard/);
    assert.match(switching, /holds: [\d,]+ guard nodes lie in both safe sets/);
    assert.match(await page.locator('#theorem2-checks li[data-check="nonempty"]').first().textContent(), /certified safe/);
    // A solve stopped at the horizon with its residual above the tolerance is flagged.
    const tol = doc0Tolerance(report);
    const unconverged = report.transitions.filter((t) => t.solve && t.solve.stop !== 'converged');
    const flag = page.locator('#theorem2-convergence');
    assert.equal(await flag.getAttribute('data-converged'), unconverged.length ? 'false' : 'true');
    if (unconverged.length) {
      assert.match(await flag.textContent(), /did not converge/);
      const flags = await page.locator('#convergence-flags').textContent();
      assert.match(flags, /refine dry → ice/);
      const ratio = unconverged[0].solve.residual / tol;
      assert.match(flags, new RegExp(`${Math.round(ratio)}(\\.\\d+)?× the tolerance`), `the flag gives the residual in tolerances (${ratio}): ${flags}`);
      assert.match(await page.locator('#report-convergence tbody').textContent(), /not converged/);
    }
    const modes = await page.locator('#report-modes tbody tr').allTextContents();
    assert.equal(modes.length, 2);
    assert.match(modes[0], /^dry/);
    assert.match(await page.locator('#report-transitions tbody').textContent(), /dry → ice/);
    // The figures agree with the API's report.
    const doc = await (await fetch(`${BASE}/v1/automata/${accId}`)).json();
    const safe = doc.report.modes[0].safe.count.toLocaleString('en-US');
    assert.ok(modes[0].includes(safe), `the dry row shows C*_dry's count ${safe}: ${modes[0]}`);
    await shot(page, '02-report.png');
  });

  await t.test('the report renders the fields a report may gain', async () => {
    // The real report with the planned fields added: the card must show them when present.
    const doc = await (await fetch(`${BASE}/v1/automata/${accId}`)).json();
    const r = doc.report;
    const solve = r.transitions[0].solve;
    Object.assign(solve, { stop: 'horizon_reached', reason: 'the horizon came first', tolerance: 0.002, sign_changes_last_second: 7, reused: true, resumed_from_step: 40 });
    r.theorem2.control_feasibility[0].cells_checked = 12345;
    r.theorem2.control_feasibility[0].cells_failed = 0;
    r.theorem2.guard_invariant = [{ from: 'dry', to: 'ice', holds: true, unsafe_nodes_inside: 0 }];
    r.global = { safe: { count: 20000, fraction: 0.2136 }, solve: { ...solve, stop: 'converged', reused: false, resumed_from_step: null } };
    const text = await page.evaluate(async (d) => {
      const { renderReport } = await import('/ui/report.js');
      const root = document.createElement('div');
      renderReport(root, d);
      return {
        all: root.textContent,
        guard: root.querySelector('[data-check="guard_invariant"]')?.textContent,
        checks: root.querySelectorAll('#theorem2-checks li').length,
        flag: root.querySelector('#convergence-flags')?.textContent,
        global: root.querySelector('#report-modes tr[data-global="true"]')?.textContent,
      };
    }, doc);
    assert.match(text.guard, /no unsafe switching state is left inside the refined set/);
    assert.match(text.guard, /0 nodes of the unsafe switching set have a refined value ≥ 0/);
    assert.equal(text.checks, 6);
    assert.match(text.all, /0 of the 12,345 grid cells that meet the safe set fail/);
    assert.match(text.flag, /refine dry → ice/);
    assert.match(text.flag, /× the tolerance 0\.002: the horizon came first/);
    assert.match(text.global, /global.*21\.4%.*20,000/);
    assert.match(text.all, /reused from an earlier solve/);
    assert.match(text.all, /resumed from step 40/);
    assert.match(text.all, /refine the global CBF/);
  });

  await t.test('the slice viewer draws the chosen grids and follows the controls', async () => {
    await page.goto(`${BASE}/#/automata/${accId}/slices`);
    await page.waitForSelector('#slice-figure svg');
    const first = await svgText(page, '#slice-figure');
    const labels1 = await svgLabels(page, '#slice-figure');
    for (const label of ['dry.safe', 'ice.safe']) assert.ok(labels1.includes(label), `the default picture has a legend entry ${label}: ${labels1}`);
    assert.ok(labels1.includes('p [m]') && labels1.includes('v [m/s]'), `the axes are p and v with units: ${labels1}`);
    // Another grid: the unsafe switching set of dry -> ice.
    const q1 = await page.locator('#slice-figure').getAttribute('data-query');
    await page.locator('input[data-grid="dry-ice.unsafe_switching"]').check();
    await page.waitForFunction((q) => document.querySelector('#slice-figure').dataset.query !== q, q1);
    await page.waitForFunction(() => !document.querySelector('#slice-figure').classList.contains('busy'));
    const second = await svgText(page, '#slice-figure');
    assert.notEqual(second, first);
    const labels2 = await svgLabels(page, '#slice-figure');
    assert.ok(labels2.includes('dry-ice.unsafe_switching'), `the new grid is in the legend: ${labels2}`);
    assert.match(await page.locator('#slice-figure').getAttribute('data-query'), /grids=dry.safe%2Cice.safe%2Cdry-ice.unsafe_switching|unsafe_switching/);
    // Move the slider of p (the axes are v and d when x = v, y = d).
    await page.selectOption('#slice-x', { label: 'v [m/s]' });
    await page.selectOption('#slice-y', { label: 'd [m]' });
    await page.waitForSelector('#slider-p');
    // Wait for the v-d picture itself (an earlier one may still be on its way).
    await page.waitForFunction(() => {
      const f = document.querySelector('#slice-figure');
      return /(^|&)x=v&y=d&/.test(f.dataset.query || '') && !f.classList.contains('busy');
    });
    const middle = await svgText(page, '#slice-figure');
    assert.notEqual(middle, second);
    const before = await page.locator('#slider-value-p').textContent();
    await page.locator('#slider-p').evaluate((el) => { el.value = String(Number(el.max) - 3); el.dispatchEvent(new Event('input', { bubbles: true })); });
    const after = await page.locator('#slider-value-p').textContent();
    assert.notEqual(after, before);
    assert.match(after, / m$/, 'the slider value is shown in the state\'s unit');
    const pValue = after.replace(/ m$/, '').replace(/,/g, '');
    await page.waitForFunction((p) => {
      const f = document.querySelector('#slice-figure');
      return (f.dataset.query || '').includes(`at=p%3D${p}&`) && !f.classList.contains('busy');
    }, pValue);
    const third = await svgText(page, '#slice-figure');
    assert.notEqual(third, middle, 'moving the slider changes the picture');
    const labels3 = await svgLabels(page, '#slice-figure');
    assert.ok(labels3.some((l) => l.includes(`p = ${pValue}`)), `the subtitle says the cut p = ${pValue}: ${labels3}`);
    assert.ok(labels3.includes('d [m]') && labels3.includes('v [m/s]'), `the axes are now v and d: ${labels3}`);
    await shot(page, '03-slices.png');
  });

  await t.test('the simulation opens on the ACC scenario, checks the start, runs the three controllers', async () => {
    await page.goto(`${BASE}/#/automata/${accId}/simulate`);
    await page.waitForSelector('#sim-form');
    // The case study's scenario (the one `hycbf demo` runs), not a corner of the grid.
    assert.match(await page.locator('#sim-scenario').textContent(), /case study’s scenario/);
    const value = (sel) => page.locator(sel).inputValue();
    assert.deepEqual(
      [await value('#sim-mode'), await value('#sim-state-p'), await value('#sim-state-v'), await value('#sim-state-d')],
      ['dry', '0', '22', '85']);
    assert.equal(await value('#sim-nominal-u'), 'm*(30 - v)');
    assert.deepEqual([await value('#sim-dt'), await value('#sim-tend'), await value('#sim-stop')], ['0.05', '30', 'p - 150']);
    // The start lies in the certified set; one too close for its speed does not, and says so.
    await page.waitForSelector('#sim-start-check[data-inside="true"]');
    assert.match(await page.locator('#sim-start-check').textContent(), /Inside the certified set C\*dry/);
    await page.fill('#sim-state-p', '95');
    await page.fill('#sim-state-v', '30');
    await page.fill('#sim-state-d', '40');
    await page.waitForSelector('#sim-start-check[data-inside="false"]');
    const outside = await page.locator('#sim-start-check').textContent();
    assert.match(outside, /Outside the certified set C\*dry/);
    assert.match(outside, /safe = -\d+(\.\d+)?/);
    assert.match(outside, /infeasible/);
    await shot(page, '04a-simulation-outside.png');
    await page.click('#sim-load-scenario');
    await page.waitForSelector('#sim-start-check[data-inside="true"]');
    await page.click('#sim-run');
    await page.waitForSelector('#sim-metrics-table tbody tr[data-controller="global"]', { timeout: 60_000 });
    const violated = async (c) => page.locator(`#sim-metrics-table tr[data-controller="${c}"]`).getAttribute('data-violated');
    assert.equal(await violated('switch_aware'), 'false');
    assert.equal(await violated('switch_unaware'), 'true');
    assert.equal(await violated('global'), 'false');
    const aware = await page.locator('#sim-metrics-table tr[data-controller="switch_aware"]').textContent();
    assert.match(aware, /in the safe switching set/);
    assert.match(await page.locator('#sim-metrics-table tr[data-controller="switch_unaware"]').textContent(), /outside the safe switching set/);
    await page.waitForFunction(() => document.querySelectorAll('#sim-figures svg').length === 3, null, { timeout: 60_000 });
    const svgs = await page.locator('#sim-figures svg').evaluateAll((ns) => ns.map((n) => n.outerHTML));
    assert.equal(new Set(svgs).size, 3, 'each controller has its own picture');
    // One picture at a time, wide enough to read at 1280 px: the switch-unaware one on its tab.
    await page.locator('#sim-figure-tabs button[data-controller="switch_unaware"]').click();
    const shown = await page.locator('.sim-panel:not([hidden])').evaluateAll((ps) => ps.map((p) => p.dataset.controller));
    assert.deepEqual(shown, ['switch_unaware']);
    const width = await page.locator('.sim-panel[data-controller="switch_unaware"] svg').evaluate((s) => s.getBoundingClientRect().width);
    assert.ok(width >= 900, `the figure is ${width} px wide at a 1280 px window`);
    const labels = await svgLabels(page, '.sim-panel[data-controller="switch_unaware"]');
    assert.ok(labels.some((l) => /VIOLATED/.test(l)), `the switch-unaware picture says the constraint was violated: ${labels}`);
    assert.ok(labels.includes('dry.safe') && labels.includes('ice.safe'), `the trajectory is drawn over both safe sets: ${labels}`);
    assert.ok(labels.includes('v [m/s]') && labels.includes('d [m]'), `drawn in the v-d plane, as the demo draws it: ${labels}`);
    await page.screenshot({ path: path.join(SHOTS, '04-simulation.png'), fullPage: true });
    // A row of the table selects its figure too.
    await page.locator('#sim-metrics-table tr[data-controller="switch_aware"]').click();
    assert.deepEqual(await page.locator('.sim-panel:not([hidden])').evaluateAll((ps) => ps.map((p) => p.dataset.controller)), ['switch_aware']);
    await shot(page, '04b-simulation-figure.png');
  });

  await t.test('the ring road: chained semantics, the rounds of its cycle and its reset in the report', async () => {
    const id = await submitFile(page, BASE, RING);
    await page.waitForFunction(() => document.querySelector('#automaton-status .badge')?.textContent === 'succeeded', null, { timeout: SYNTH_TIMEOUT_MS });
    await page.waitForSelector('#report-rounds tbody tr');
    assert.match(await page.locator('#report-semantics').textContent(), /chained.*fixed point after 3 rounds/);
    const doc = await (await fetch(`${BASE}/v1/automata/${id}`)).json();
    const rounds = await page.locator('#report-rounds tbody tr').allTextContents();
    assert.equal(rounds.length, doc.report.chain.rounds.length);
    assert.match(rounds[0], /asphalt → gravel, gravel → ice, ice → asphalt/);
    assert.match(rounds.at(-1), /ice → asphalt.*0$/);
    assert.match(await page.locator('code.reset').first().textContent(), /x⁺ = \(s, 0\.9\*v\)/);
    await shot(page, '02b-ring-report.png');
  });

  await t.test('the list shows a running job with its progress bar, and cancels it', async () => {
    // Dubins (2 million nodes, high accuracy) runs long enough to be seen and cancelled.
    const id = await submitFile(page, BASE, DUBINS);
    await page.goto(`${BASE}/#/`);
    const row = page.locator(`#automata tr[data-id="${id}"]`);
    await row.waitFor();
    await page.waitForFunction((id) => {
      const bar = document.querySelector(`#automata tr[data-id="${id}"] .progress`);
      return bar && !bar.hidden && bar.dataset.status === 'running' && Number(bar.dataset.fraction) >= 0.01;
    }, id, { timeout: SYNTH_TIMEOUT_MS, polling: 200 });
    assert.equal(await row.locator('.badge').textContent(), 'running');
    // The ACC row below it is done: a full bar and its time.
    const accRow = page.locator(`#automata tr[data-id="${accId}"]`);
    assert.equal(await accRow.getAttribute('data-status'), 'succeeded');
    assert.equal(await accRow.locator('.progress').getAttribute('aria-valuenow'), '100');
    await shot(page, '01-list-running.png');
    await row.locator('button', { hasText: 'Cancel' }).click();
    await page.waitForFunction((id) => document.querySelector(`#automata tr[data-id="${id}"]`)?.dataset.status === 'cancelled', id, { timeout: 15_000 });
    // Delete asks once more, then removes the row.
    await row.locator('button.danger').click();
    await row.locator('button.danger', { hasText: 'Really delete?' }).click();
    await page.waitForFunction((id) => !document.querySelector(`#automata tr[data-id="${id}"]`), id, { timeout: 10_000 });
    const gone = await fetch(`${BASE}/v1/automata/${id}`);
    assert.equal(gone.status, 404);
  });

  await t.test('a simulation error lands next to its field', async () => {
    await page.goto(`${BASE}/#/automata/${accId}/simulate`);
    await page.waitForSelector('#sim-form');
    await page.fill('#sim-nominal-u', 'm*(30 - speed)');
    await page.click('#sim-run');
    const note = page.locator('.field-note .note-error').first();
    await note.waitFor({ timeout: 30_000 });
    assert.match(await note.textContent(), /\/nominal\/0/);
    assert.match(await note.textContent(), /speed/);
  });

  await t.test('an invalid spec: the error path and the offending text are shown', async () => {
    const spec = JSON.parse(readFileSync(ACC, 'utf8'));
    spec.name = 'acc-typo';
    spec.modes[0].f[1] = '-(0.3 + 15*v + 0.75*w^2)/m';
    await page.goto(`${BASE}/#/new`);
    await page.fill('#spec-text', JSON.stringify(spec, null, 2));
    await page.click('#submit-spec');
    await page.waitForSelector('#spec-error');
    assert.equal(await page.locator('#error-path').textContent(), '/modes/0/f/1');
    assert.match(await page.locator('#spec-error .error-path').textContent(), /modes\[0\] “dry” › f\[1\]/);
    assert.match(await page.locator('#error-message').textContent(), /unknown name `w`/);
    // The unknown name is marked in the editor and in the excerpt, on its line.
    assert.equal(await page.locator('.editor .backdrop mark').textContent(), 'w');
    assert.equal(await page.locator('#spec-error .excerpt mark').textContent(), 'w');
    const line = await page.locator('.editor .gutter .err-line').textContent();
    const text = await page.locator('#spec-text').inputValue();
    assert.match(text.split('\n')[Number(line) - 1], /0\.75\*w\^2/);
    const sel = await page.locator('#spec-text').evaluate((t) => t.value.slice(t.selectionStart, t.selectionEnd));
    assert.equal(sel, 'w');
    await shot(page, '05-validation-error.png');
  });

  await t.test('no script errors', () => {
    assert.deepEqual(problems, []);
  });
});

test('the dashboard with API keys', { skip: KEYED ? false : 'the binary has no --api-key' }, async (t) => {
  const { page, problems, close } = await launch();
  t.after(close);

  await t.test('the shell is public; the page asks for a key; the rw key submits', async () => {
    assert.equal((await fetch(`${KEYED}/`)).status, 200);
    assert.equal((await fetch(`${KEYED}/ui/app.js`)).status, 200);
    assert.equal((await fetch(`${KEYED}/v1/automata`)).status, 401);
    await page.goto(`${KEYED}/`);
    await page.waitForSelector('#key-banner:not([hidden])');
    assert.match(await page.locator('#key-reason').textContent(), /needs an API key/);
    await page.fill('#key-input', 'not-a-key');
    await page.click('#key-form button[type=submit]');
    await page.waitForFunction(() => /did not accept/.test(document.querySelector('#key-reason').textContent) && !document.querySelector('#key-banner').hidden);
    await shot(page, '06-key-prompt.png');
    await page.fill('#key-input', process.env.HYCBF_RW_KEY);
    await page.click('#key-form button[type=submit]');
    await page.waitForSelector('#automata td.empty');
    assert.ok(await page.locator('#key-banner').isHidden());
    const id = await submitFile(page, KEYED, ACC);
    await page.waitForSelector('#automaton-status .badge');
    const stored = await fetch(`${KEYED}/v1/automata/${id}`, { headers: { Authorization: `Bearer ${process.env.HYCBF_RW_KEY}` } });
    assert.equal(stored.status, 200);
  });

  await t.test('the ro key reads the list and is told it is read-only on POST', async () => {
    await page.goto(`${KEYED}/#/`);
    await page.click('#key-status button');
    await page.waitForSelector('#key-banner:not([hidden])');
    await page.fill('#key-input', process.env.HYCBF_RO_KEY);
    await page.click('#key-form button[type=submit]');
    await page.waitForSelector('#automata tbody tr[data-id]');
    await page.goto(`${KEYED}/#/new`);
    const spec = JSON.parse(readFileSync(ACC, 'utf8'));
    spec.name = 'acc-read-only';
    await page.fill('#spec-text', JSON.stringify(spec, null, 2));
    await page.click('#submit-spec');
    const note = page.locator('.submit-row .note-error');
    await note.waitFor();
    assert.match(await note.textContent(), /This key is read-only/);
    assert.equal(await note.getAttribute('data-code'), 'forbidden');
    await shot(page, '07-read-only.png');
  });

  await t.test('no script errors', () => {
    assert.deepEqual(problems, []);
  });
});
