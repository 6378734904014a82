// Takes docs/dashboard.png: `cellguard demo` on a free port, the dashboard in headless chromium
// at 1366x768, captured once the scenario's person has raised a hand (pose stop) after walking
// in, so the plot shows the slow-down and the stop.
//
//   CELLGUARD_BIN=target/debug/cellguard node tests/browser/screenshot.mjs [OUT.png]
import { spawn } from 'node:child_process';
import fs from 'node:fs';
import net from 'node:net';
import os from 'node:os';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';

const here = path.dirname(fileURLToPath(import.meta.url));
const root = path.resolve(here, '../..');
const out = process.argv[2] || path.join(root, 'docs/dashboard.png');
const bin = process.env.CELLGUARD_BIN || path.join(root, 'target/debug/cellguard');

const port = await new Promise((resolve) => {
  const s = net.createServer();
  s.listen(0, '127.0.0.1', () => { const p = s.address().port; s.close(() => resolve(p)); });
});
const demo = spawn(bin, ['demo', '--http', '127.0.0.1:' + port, '--duration', '120'], { stdio: 'ignore', env: Object.assign({}, process.env, { RUST_LOG: 'warn' }) });
const userDataDir = fs.mkdtempSync(path.join(os.tmpdir(), 'cellguard-chromium-'));
const context = await chromium.launchPersistentContext(userDataDir, {
  executablePath: process.env.CELLGUARD_CHROMIUM || '/usr/bin/chromium',
  headless: true,
  args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
    '--disable-background-networking', '--disable-component-update', '--disable-sync'],
  viewport: { width: 1366, height: 768 },
});
try {
  const page = await context.newPage();
  for (let i = 0; ; i++) {
    try { await page.goto('http://127.0.0.1:' + port + '/'); break; } catch (e) { if (i > 100) throw e; await new Promise((r) => setTimeout(r, 200)); }
  }
  await page.evaluate(() => {
    window.seen = [];
    const s = document.getElementById('state');
    new MutationObserver(() => { if (window.seen[window.seen.length - 1] !== s.dataset.state) window.seen.push(s.dataset.state); }).observe(s, { attributes: true });
  });
  await page.waitForFunction(() => window.seen.includes('monitored_stop') && document.getElementById('state').dataset.state === 'pose_stop', null, { timeout: 90000, polling: 50 });
  await page.waitForTimeout(1200);
  await page.screenshot({ path: out });
  process.stdout.write('wrote ' + out + '\n');
} finally {
  await context.close();
  fs.rmSync(userDataDir, { recursive: true, force: true });
  demo.kill('SIGINT');
}
