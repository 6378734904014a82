// Browser test of the cellguard dashboard: Debian's chromium, headless, driven by playwright-core.
// Run by `cargo test --test dashboard` (tests/dashboard.rs), or by hand:
//
//   CELLGUARD_BIN=target/debug/cellguard node tests/browser/dashboard.test.mjs
//
// Part 1 runs against tests/browser/fake-daemon.mjs for what a real daemon does not produce on
// demand: null fields, malformed messages, a silent stream, dropped streams, a token check.
// Part 2 runs against the real `cellguard demo` (skipped only when CELLGUARD_BIN is unset and
// DASHBOARD_TEST_FAKE_ONLY=1): the page loads, the state changes as the scenario's person
// approaches, the plot has points, the reset works with the token, the page survives a daemon
// restart. Screenshots go to tests/browser/artifacts/ (gitignored).
//
// Exit code 0 when every check passed; otherwise the first failure is printed and the code is 1.
import { spawn } from 'node:child_process';
import fs from 'node:fs';
import net from 'node:net';
import os from 'node:os';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';

const here = path.dirname(fileURLToPath(import.meta.url));
const root = path.resolve(here, '../..');
const artifacts = process.env.DASHBOARD_ARTIFACTS || path.join(here, 'artifacts');
const chromiumPath = process.env.CELLGUARD_CHROMIUM || '/usr/bin/chromium';
const bin = process.env.CELLGUARD_BIN || '';
const fakeOnly = process.env.DASHBOARD_TEST_FAKE_ONLY === '1';
const DEMO_TOKEN = 'browser-test-token';

const children = new Set();
const log = (...a) => process.stdout.write(a.join(' ') + '\n');
let checks = 0;
function ok(what) { checks++; log('ok ' + checks + ' - ' + what); }
function fail(what) { throw new Error(what); }

// ---- processes --------------------------------------------------------------------------------

function freePort() {
  return new Promise((resolve, reject) => {
    const s = net.createServer();
    s.once('error', reject);
    s.listen(0, '127.0.0.1', () => { const p = s.address().port; s.close(() => resolve(p)); });
  });
}

function start(cmd, argv, env, name) {
  const child = spawn(cmd, argv, { cwd: root, env: Object.assign({}, process.env, env), stdio: ['ignore', 'pipe', 'pipe'] });
  children.add(child);
  child.output = '';
  const keep = (d) => { child.output = (child.output + d.toString()).slice(-20000); };
  child.stdout.on('data', keep);
  child.stderr.on('data', keep);
  child.exited = new Promise((resolve) => child.on('exit', (code, signal) => { children.delete(child); resolve({ code, signal }); }));
  child.label = name;
  return child;
}

async function waitHttp(url, child, ms) {
  const until = Date.now() + ms;
  while (Date.now() < until) {
    if (child.exitCode !== null) fail(child.label + ' exited early (code ' + child.exitCode + '):\n' + child.output);
    try {
      const r = await fetch(url, { signal: AbortSignal.timeout(1000) });
      if (r.status < 500) return;
    } catch (e) { /* not up yet */ }
    await new Promise((r) => setTimeout(r, 100));
  }
  fail(child.label + ' did not answer ' + url + ' within ' + ms + ' ms:\n' + child.output);
}

async function stop(child, ms = 10000) {
  if (child.exitCode !== null || child.signalCode !== null) return child.exited;
  child.kill('SIGINT');
  const t = setTimeout(() => child.kill('SIGKILL'), ms);
  const r = await child.exited;
  clearTimeout(t);
  return r;
}

// ---- page helpers -------------------------------------------------------------------------------

async function waitFor(page, fn, arg, ms, what) {
  try {
    await page.waitForFunction(fn, arg, { timeout: ms, polling: 50 });
  } catch (e) {
    const stats = await page.evaluate(() => window.cellguardDashboard && window.cellguardDashboard.stats()).catch(() => null);
    const state = await page.evaluate(() => document.getElementById('state').outerHTML).catch(() => '?');
    fail('timed out (' + ms + ' ms) waiting for: ' + what + '\nstats: ' + JSON.stringify(stats) + '\nstate: ' + state);
  }
}
const stats = (page) => page.evaluate(() => window.cellguardDashboard.stats());
const text = (page, id) => page.evaluate((i) => document.getElementById(i).textContent, id);

// The state block must never look green (normal) while its data is stale.
async function assertNotGreenWhenStale(page, what) {
  const r = await page.evaluate(() => {
    const s = document.getElementById('state');
    return { stale: s.dataset.stale, bg: getComputedStyle(s).backgroundImage + ' ' + getComputedStyle(s).backgroundColor };
  });
  if (r.stale !== 'true') fail(what + ': state not marked stale');
  if (/rgb\(26, 127, 55\)/.test(r.bg)) fail(what + ': stale state drawn green: ' + r.bg);
}

// Two clicks (arm, confirm), as an operator does.
async function clickReset(page) {
  await page.click('#reset-btn');
  await page.click('#reset-btn');
}

async function launch() {
  if (!fs.existsSync(chromiumPath)) fail('chromium not found at ' + chromiumPath + ' (run tests/install-deps.sh)');
  const userDataDir = fs.mkdtempSync(path.join(os.tmpdir(), 'cellguard-chromium-'));
  const context = await chromium.launchPersistentContext(userDataDir, {
    executablePath: chromiumPath,
    headless: true,
    args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
      '--disable-background-networking', '--disable-component-update', '--disable-sync'],
    viewport: { width: 1366, height: 768 },
  });
  context.userDataDir = userDataDir;
  return context;
}

async function newPage(context) {
  const page = await context.newPage();
  page.errors = [];
  page.on('pageerror', (e) => page.errors.push(String(e)));
  page.on('console', (m) => { if (m.type() === 'error') page.errors.push('console: ' + m.text()); });
  return page;
}

function noPageErrors(page, what) {
  // A refused connection while the daemon is down is expected and not a page error.
  const real = page.errors.filter((e) => !/ERR_CONNECTION_REFUSED|Failed to load resource/.test(e));
  if (real.length) fail(what + ': page errors:\n' + real.join('\n'));
}

// ---- part 1: fake daemon ------------------------------------------------------------------------

async function partFake(context) {
  const port = await freePort();
  const fake = start('node', [path.join(here, 'fake-daemon.mjs'), '--port', String(port), '--token', 'fake-token', '--hz', '20'], {}, 'fake daemon');
  const base = 'http://127.0.0.1:' + port + '/';
  await waitHttp(base, fake, 10000);
  const page = await newPage(context);
  const ctl = (what) => fetch(base + '_fake/' + what, { method: 'POST' });
  try {
    await page.goto(base);
    await waitFor(page, () => document.getElementById('state').dataset.stale === 'false', null, 10000, 'live data from the fake daemon');
    ok('fake: page loads and shows live data');

    // A ghost (issue 12): listed with its camera and tracker id, and drawn in both views.
    await waitFor(page, () => !document.getElementById('ghosts').hidden && /person 3 · cam0: lost .* s ago at \(1\.20, -0\.90\) m, may be within/.test(document.getElementById('ghost-list').textContent), null, 5000, 'the ghost listed');
    await waitFor(page, () => document.getElementById('top-view').dataset.ghostsDrawn === '1' && document.getElementById('side-view').dataset.ghostsDrawn === '1', null, 5000, 'the ghost drawn in both views');
    ok('fake: a ghost is listed and drawn');

    await ctl('mode?m=nulls');
    // (The fake also has nobody in view at the start of its loop: wait for the null-mode
    // snapshot itself, recognisable by its robot link being down.)
    await waitFor(page, () => document.getElementById('speed-scaling').textContent === 'robot link down', null, 5000, 'robot link down shown for a null speed scaling');
    const sep = await text(page, 'min-sep');
    if (sep !== 'nobody seen') fail('null separation shown as ' + JSON.stringify(sep) + ', not "nobody seen"');
    const prot = await text(page, 'prot-sep');
    if (prot !== '–') fail('null protective separation shown as ' + JSON.stringify(prot));
    noPageErrors(page, 'null fields');
    if (!(await page.evaluate(() => document.getElementById('ghosts').hidden))) fail('malformed ghosts shown');
    ok('fake: null and missing fields: "nobody seen", no script errors');

    await ctl('mode?m=garbage');
    await waitFor(page, () => document.getElementById('state').dataset.stale === 'true', null, 5000, 'malformed stream shown as stale');
    await assertNotGreenWhenStale(page, 'malformed stream');
    if ((await stats(page)).malformed < 1) fail('malformed messages not counted');
    ok('fake: malformed messages are dropped and the state goes stale, not green');

    await ctl('mode?m=normal');
    await waitFor(page, () => document.getElementById('state').dataset.stale === 'false', null, 15000, 'live again in normal mode');
    await ctl('pause');
    await waitFor(page, () => document.getElementById('state').dataset.stale === 'true', null, 5000, 'a silent stream shown as stale');
    await assertNotGreenWhenStale(page, 'silent stream');
    const bannerVisible = await page.isVisible('#banner');
    if (!bannerVisible) fail('no banner for stale data');
    const opens = (await stats(page)).opens;
    await waitFor(page, (n) => window.cellguardDashboard.stats().opens > n, opens, 10000, 'reconnect after a silent stream');
    await ctl('resume');
    await waitFor(page, () => document.getElementById('state').dataset.stale === 'false', null, 5000, 'live again after resume');
    ok('fake: a silent stream is stale (not green, banner), then reopened');

    const opens2 = (await stats(page)).opens;
    await ctl('drop');
    await waitFor(page, (n) => window.cellguardDashboard.stats().opens > n && document.getElementById('state').dataset.stale === 'false', opens2, 10000, 'reconnect after the stream is dropped');
    ok('fake: reconnects by itself after the stream is dropped');

    await clickReset(page);
    await waitFor(page, () => !document.getElementById('token-form').hidden, null, 5000, 'token form after 401');
    await page.fill('#token-input', 'wrong');
    await page.click('#token-submit');
    await waitFor(page, () => document.getElementById('reset-result').textContent === 'token rejected', null, 5000, 'wrong token rejected');
    await page.fill('#token-input', 'fake-token');
    await page.click('#token-submit');
    await waitFor(page, () => document.getElementById('reset-result').dataset.status === '200', null, 5000, 'reset accepted with the token');
    await clickReset(page);
    await waitFor(page, () => document.getElementById('reset-result').textContent.startsWith('reset accepted') && document.getElementById('token-form').hidden, null, 5000, 'second reset with the remembered token');
    ok('fake: reset asks for the token on 401, rejects a wrong one, remembers the right one');

    // Readable on a 1366x768 panel PC (state, plot and both views above the fold, nothing
    // wider than the screen) and on a phone (one column, state first, no sideways scrolling).
    const layout = () => page.evaluate(() => {
      const box = (id) => document.getElementById(id).getBoundingClientRect();
      return {
        scrollWidth: document.documentElement.scrollWidth,
        width: window.innerWidth,
        height: window.innerHeight,
        state: box('state'), plot: box('plot'), top: box('top-view'), side: box('side-view'),
      };
    });
    let l = await layout();
    if (l.scrollWidth > l.width) fail('1366x768: page is ' + l.scrollWidth + ' px wide');
    for (const k of ['state', 'plot', 'top', 'side']) {
      if (l[k].bottom > l.height || l[k].height < 100) fail('1366x768: ' + k + ' not fully above the fold: ' + JSON.stringify(l[k]));
    }
    await page.setViewportSize({ width: 390, height: 844 });
    await waitFor(page, () => document.documentElement.scrollWidth <= window.innerWidth, null, 3000, 'no sideways scrolling on a phone');
    l = await layout();
    if (l.state.top > 120 || l.state.width < 300) fail('phone: state block not first and full width: ' + JSON.stringify(l.state));
    if (l.top.width < 300 || l.plot.width < 300) fail('phone: views or plot too narrow');
    fs.mkdirSync(artifacts, { recursive: true });
    await page.screenshot({ path: path.join(artifacts, 'dashboard-phone-fake.png'), fullPage: true });
    await page.setViewportSize({ width: 1366, height: 768 });
    ok('fake: layout fits 1366x768 (state, plot, views above the fold) and a 390 px phone');
    noPageErrors(page, 'fake daemon');
  } finally {
    await page.close();
    await stop(fake);
  }
}

// ---- part 2: the real demo ----------------------------------------------------------------------

function startDemo(port, seconds) {
  return start(bin, ['demo', '--http', '127.0.0.1:' + port, '--duration', String(seconds)],
    { CELLGUARD_DEMO_TOKEN: DEMO_TOKEN, RUST_LOG: process.env.RUST_LOG || 'warn' }, 'cellguard demo');
}

async function partDemo(context) {
  if (!fs.existsSync(bin)) fail('cellguard binary not found at ' + bin);
  const port = await freePort();
  const base = 'http://127.0.0.1:' + port + '/';
  let demo = startDemo(port, 180);
  const page = await newPage(context);
  try {
    await waitHttp(base + 'healthz', demo, 30000);
    await page.goto(base);
    await waitFor(page, () => document.getElementById('state').dataset.stale === 'false', null, 20000, 'live data from the demo');
    ok('demo: page loads and shows live data');

    // Record every state the page shows; the scenario's person walks up to the robot.
    await page.evaluate(() => {
      window.seenStates = [];
      const s = document.getElementById('state');
      const note = () => { const v = s.dataset.state; if (s.dataset.stale === 'false' && window.seenStates[window.seenStates.length - 1] !== v) window.seenStates.push(v); };
      note();
      new MutationObserver(note).observe(s, { attributes: true });
    });
    await waitFor(page, () => window.seenStates.includes('normal'), null, 60000, 'the demo to reach normal');
    await waitFor(page, () => {
      const i = window.seenStates.indexOf('normal');
      return i >= 0 && window.seenStates.slice(i + 1).some((v) => v === 'reduced_speed' || v === 'monitored_stop' || v === 'pose_stop');
    }, null, 90000, 'the state element to change from normal to a slower state as the person approaches');
    const seen = await page.evaluate(() => window.seenStates);
    ok('demo: state element changes as the person approaches: ' + seen.join(' -> '));

    const st = await stats(page);
    if (st.plotPoints < 10) fail('plot has only ' + st.plotPoints + ' points');
    if (st.separationPoints < 1) fail('plot has no separation points');
    if (!(await page.$('#plot canvas'))) fail('no plot canvas');
    ok('demo: the plot has ' + st.plotPoints + ' points (' + st.separationPoints + ' with a separation)');

    fs.mkdirSync(artifacts, { recursive: true });
    await page.screenshot({ path: path.join(artifacts, 'dashboard-demo.png') });
    ok('demo: screenshot written to ' + path.join(artifacts, 'dashboard-demo.png'));

    // Reset. When the demo has a token (CELLGUARD_DEMO_TOKEN) the first attempt is answered
    // 401 and the page asks for it; without one the reset goes through at once. Part 3 checks
    // the token prompt against `cellguard run` with a configured token either way.
    await clickReset(page);
    await waitFor(page, () => !document.getElementById('token-form').hidden || /^\d+$/.test(document.getElementById('reset-result').dataset.status), null, 5000, 'an answer to the reset');
    const asked = await page.isVisible('#token-form');
    if (asked) {
      await page.fill('#token-input', DEMO_TOKEN);
      await page.click('#token-submit');
    }
    await waitFor(page, () => /^2\d\d$/.test(document.getElementById('reset-result').dataset.status), null, 5000, 'the reset to be accepted');
    ok('demo: reset works' + (asked ? ' with the token' : ' (the demo has no token)') + ': ' + (await text(page, 'reset-result')));

    // Daemon goes away: disconnected banner, stale, never green.
    await stop(demo);
    await waitFor(page, () => document.getElementById('state').dataset.stale === 'true' && !document.getElementById('banner').hidden, null, 5000, 'stale state and banner after the demo exits');
    await assertNotGreenWhenStale(page, 'demo stopped');
    const health = await page.evaluate(() => ({
      cameraRowsBad: [...document.querySelectorAll('#cameras tbody tr')].every((r) => r.classList.contains('bad')),
      robotLink: document.getElementById('robot-link').textContent,
    }));
    if (!health.cameraRowsBad || health.robotLink !== 'stale') fail('camera and robot health not marked stale: ' + JSON.stringify(health));
    await waitFor(page, () => document.getElementById('banner').dataset.kind === 'disconnected', null, 10000, 'the disconnected banner');
    await page.screenshot({ path: path.join(artifacts, 'dashboard-disconnected.png') });
    ok('demo: daemon stopped: "disconnected" banner, state stale and not green');

    // Daemon comes back on the same port: the page reconnects by itself.
    demo = startDemo(port, 60);
    await waitHttp(base + 'healthz', demo, 30000);
    await waitFor(page, () => document.getElementById('state').dataset.stale === 'false' && document.getElementById('banner').hidden, null, 20000, 'reconnection after the daemon restarts');
    ok('demo: reconnects by itself after the daemon restarts');
    noPageErrors(page, 'demo');
  } finally {
    await page.close();
    await stop(demo);
  }
}

// ---- part 3: `cellguard run` with a reset token --------------------------------------------------

// config/demo.toml, pointed at a sim-robot and a sim-camera on free ports, with a reset token
// and its latch state in `stateDir`.
function runConfig(robotBase, skeletonPort, httpPort, token, stateDir) {
  let text = fs.readFileSync(path.join(root, 'config/demo.toml'), 'utf8');
  const sub = (re, by, what) => {
    if (!re.test(text)) fail('config/demo.toml has no ' + what + ' to adapt for the test');
    text = text.replace(re, by);
  };
  sub(/^host = .*$/m, 'host = "127.0.0.1"\nrtde_port = ' + (robotBase + 4) + '\ndashboard_port = ' + robotBase + '\nscript_port = ' + (robotBase + 2), '[robot] host');
  sub(/^skeleton_listen = .*$/m, 'skeleton_listen = "127.0.0.1:' + skeletonPort + '"', '[sensors] skeleton_listen');
  sub(/^listen = .*$/m, 'listen = "127.0.0.1:' + httpPort + '"\nreset_token = "' + token + '"', '[http] listen');
  return text + '\n[state]\ndir = ' + JSON.stringify(stateDir) + '\n';
}

async function partRun(context) {
  const [robotBase, skeletonPort, httpPort] = await freePorts(3, 5);
  const dir = fs.mkdtempSync(path.join(os.tmpdir(), 'cellguard-dashboard-test-'));
  const configPath = path.join(dir, 'cellguard.toml');
  // This host had a state file (the marker) and it is now damaged: cellguard starts latched
  // (fault latch_state_lost), and the page must show that latch until the reset.
  const stateDir = path.join(dir, 'state');
  fs.mkdirSync(stateDir);
  fs.writeFileSync(path.join(stateDir, 'latches.initialized'), '');
  fs.writeFileSync(path.join(stateDir, 'latches.json'), '{"format":"cellguard-latches","vers');
  fs.writeFileSync(configPath, runConfig(robotBase, skeletonPort, httpPort, DEMO_TOKEN, stateDir));
  const check = start(bin, ['check-config', configPath], {}, 'cellguard check-config');
  const checked = await check.exited;
  if (checked.code !== 0) fail('the test config derived from config/demo.toml is invalid:\n' + check.output);
  const base = 'http://127.0.0.1:' + httpPort + '/';
  const robot = start(bin, ['sim-robot', '--port-base', String(robotBase)], {}, 'cellguard sim-robot');
  const daemon = start(bin, ['run', '--config', configPath], { RUST_LOG: process.env.RUST_LOG || 'warn' }, 'cellguard run');
  let camera = null;
  const page = await newPage(context);
  try {
    await waitHttp(base + 'healthz', daemon, 30000);
    camera = start(bin, ['sim-camera', '--scenario', path.join(root, 'config/scenarios/demo.toml'), '--connect', '127.0.0.1:' + skeletonPort], {}, 'cellguard sim-camera');
    await page.goto(base);
    await waitFor(page, () => document.getElementById('state').dataset.stale === 'false', null, 20000, 'live data from cellguard run');
    await waitFor(page, () => !document.getElementById('latches').hidden && /fault: latch_state_lost \(.*reset needed\)/.test(document.getElementById('latch-list').textContent), null, 20000, 'the restored latch (state file lost) drawn');
    ok('run: the latch restored at start is drawn: ' + (await text(page, 'latch-list')));
    await clickReset(page);
    await waitFor(page, () => !document.getElementById('token-form').hidden, null, 5000, 'the token form (cellguard answers 401 without the token)');
    await page.fill('#token-input', 'not-the-token');
    await page.click('#token-submit');
    await waitFor(page, () => document.getElementById('reset-result').dataset.status === '401', null, 5000, 'a wrong token answered 401');
    await page.fill('#token-input', DEMO_TOKEN);
    await page.click('#token-submit');
    await waitFor(page, () => /^2\d\d$/.test(document.getElementById('reset-result').dataset.status), null, 5000, 'the reset accepted with the token');
    const stored = await page.evaluate(() => sessionStorage.getItem('cellguard.token'));
    if (stored !== DEMO_TOKEN) fail('the accepted token was not kept in sessionStorage');
    ok('run: reset asks for the token, cellguard rejects a wrong one and accepts the right one: ' + (await text(page, 'reset-result')));
    await waitFor(page, () => !/latch_state_lost/.test(document.getElementById('latch-list').textContent), null, 20000, 'the released latch gone from the page');
    ok('run: the released latch is no longer drawn');
    noPageErrors(page, 'cellguard run');
  } finally {
    await page.close();
    if (camera) await stop(camera);
    await stop(daemon);
    await stop(robot);
    fs.rmSync(dir, { recursive: true, force: true });
  }
}

// `n` distinct free ports; the first one has `span` free ports above it (sim-robot's port base).
async function freePorts(n, span) {
  for (let attempt = 0; attempt < 20; attempt++) {
    const first = await freePort();
    if (first + span > 65535) continue;
    const taken = [];
    let free = true;
    for (let p = first; p < first + span && free; p++) free = await canBind(p);
    if (!free) continue;
    const rest = [];
    while (rest.length < n - 1) {
      const p = await freePort();
      if ((p < first || p >= first + span) && !rest.includes(p)) rest.push(p);
    }
    taken.push(first, ...rest);
    return taken;
  }
  fail('no block of free ports found');
}

function canBind(port) {
  return new Promise((resolve) => {
    const s = net.createServer();
    s.once('error', () => resolve(false));
    s.listen(port, '127.0.0.1', () => s.close(() => resolve(true)));
  });
}

// ---- main ---------------------------------------------------------------------------------------

// The whole run is bounded: a hang anywhere ends in a failure, not a stuck `cargo test`.
const OVERALL_TIMEOUT_MS = 300000;

async function main() {
  setTimeout(() => {
    log('not ok - the browser test did not finish within ' + OVERALL_TIMEOUT_MS + ' ms');
    for (const c of children) { log('--- output of ' + c.label + ':\n' + c.output); c.kill('SIGKILL'); }
    process.exit(1);
  }, OVERALL_TIMEOUT_MS).unref();
  if (!bin && !fakeOnly) fail('CELLGUARD_BIN is not set (path to the cellguard binary); set DASHBOARD_TEST_FAKE_ONLY=1 to run only the fake-daemon part');
  const context = await launch();
  try {
    await partFake(context);
    if (!fakeOnly) {
      await partDemo(context);
      await partRun(context);
    }
  } finally {
    await context.close();
    fs.rmSync(context.userDataDir, { recursive: true, force: true });
  }
  log('all ' + checks + ' checks passed');
}

main().then(
  () => process.exit(0),
  async (e) => {
    log('not ok - ' + (e && e.stack ? e.stack : e));
    for (const c of children) { log('--- output of ' + c.label + ':\n' + c.output); c.kill('SIGKILL'); }
    process.exit(1);
  },
);
