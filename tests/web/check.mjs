// The live view in a real browser: runs a Teleoperate stream (stream.py) against a served
// instance, opens the page in headless Chromium, waits for the stream's last reply to show
// and checks what the page says against the stream: the outcome, the elbow angle (within
// 1e-6 rad), the number of obstacles drawn, and the page's own FK against the server's points.
// Then plays back a demo CSV in the offline page. Saves a screenshot of the live page.
//
//   WEB_URL=http://127.0.0.1:PORT/ GRPC_ADDR=127.0.0.1:PORT PYTHON=.venv/bin/python \
//   SCREENSHOT=live-view.png [OFFLINE_PAGE=view.html OFFLINE_CSV=paper.csv] node check.mjs
import { spawn } from 'node:child_process';
import { mkdtempSync, readFileSync, rmSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { dirname, join } from 'node:path';
import { fileURLToPath, pathToFileURL } from 'node:url';
import { chromium } from 'playwright-core';

const here = dirname(fileURLToPath(import.meta.url));
const env = (name, fallback) => {
  const v = process.env[name] ?? fallback;
  if (v === undefined) throw new Error(`${name} is not set`);
  return v;
};
const WEB_URL = env('WEB_URL');
const GRPC_ADDR = env('GRPC_ADDR');
const PYTHON = env('PYTHON', 'python3');
const SCREENSHOT = env('SCREENSHOT', join(here, 'live-view.png'));
const CHROMIUM = env('CHROMIUM', '/usr/bin/chromium');

let failures = 0, passes = 0;
function check(ok, what) {
  if (ok) { passes++; console.log(`ok   ${what}`); } else { failures++; console.log(`FAIL ${what}`); }
}

let stream = null;
const profile = mkdtempSync(join(tmpdir(), 'elbowroom-chromium-'));
const context = await chromium.launchPersistentContext(profile, {
  executablePath: CHROMIUM,
  headless: true,
  viewport: { width: 1280, height: 580 },
  args: ['--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
    '--disable-background-networking', '--disable-component-update', '--disable-sync'],
});
try {
  const page = context.pages()[0] || await context.newPage();
  const errors = [];
  page.on('pageerror', (e) => errors.push(String(e)));
  // The page is open before the stream starts, as an operator's would be: it finds the
  // session when it appears and keeps the last seconds of α_E.
  await page.goto(WEB_URL);
  await page.waitForFunction(() => ['waiting', 'live'].includes(document.body.dataset.state), null, { timeout: 10_000 });
  // The stream, until its one line with the last reply.
  stream = spawn(PYTHON, [join(here, 'stream.py'), GRPC_ADDR], { stdio: ['pipe', 'pipe', 'inherit'] });
  const last = await new Promise((resolve, reject) => {
    let out = '';
    stream.stdout.on('data', (d) => {
      out += d;
      const nl = out.indexOf('\n');
      if (nl >= 0) resolve(JSON.parse(out.slice(0, nl)));
    });
    stream.on('exit', (code) => reject(new Error(`stream.py exited with ${code} before its reply line`)));
    setTimeout(() => reject(new Error('no reply line from stream.py within 60 s')), 60_000);
  });
  console.log(`stream: seq ${last.seq}, ${last.outcome}, alpha ${last.alpha}`);
  // Live data: the page shows the stream's last command.
  await page.waitForFunction((seq) => document.getElementById('seq').dataset.seq === String(seq),
    last.seq, { timeout: 20_000 });
  const shown = await page.evaluate(() => ({
    state: document.body.dataset.state,
    outcome: document.getElementById('outcome').dataset.outcome,
    alpha: document.getElementById('alpha').dataset.alpha,
    obstacles: Number(document.getElementById('views').dataset.obstacles),
    drawn: document.querySelectorAll('#view-top [data-obstacle]').length,
    links: document.querySelectorAll('#view-front [data-link]').length,
    labels: [...document.querySelectorAll('#view-top text.label')].map((t) => t.textContent),
    strip: document.querySelectorAll('#strip .strip-alpha').length,
  }));
  check(shown.state === 'live', `page state live (${shown.state})`);
  check(shown.outcome === last.outcome, `outcome shown ${shown.outcome} = stream's ${last.outcome}`);
  const dAlpha = Math.abs(Number(shown.alpha) - last.alpha);
  check(shown.alpha !== '' && dAlpha <= 1e-6, `alpha shown ${shown.alpha} = stream's ${last.alpha} within 1e-6 (|Δ| = ${dAlpha})`);
  check(shown.obstacles === last.obstacles && shown.drawn === last.obstacles,
    `obstacles drawn ${shown.obstacles} (top view ${shown.drawn}) = world's ${last.obstacles}`);
  for (const name of ['table', 'lamp', 'post']) check(shown.labels.includes(name), `obstacle ${name} labelled`);
  check(shown.links === 3, `three link capsules drawn (${shown.links})`);
  check(shown.strip >= 1, 'the α_E strip is drawn');
  // The page's DH chain (what moves the arm offline) against the server's exact FK.
  const fk = await page.evaluate(async () => {
    const live = await (await fetch('api/live')).json();
    const robots = await (await fetch('api/robots')).json();
    const s = live.sessions[0];
    const robot = robots.robots.find((r) => r.name === s.robot);
    const p = window.elbowroom.armPoints(robot, s.frame.q);
    let worst = 0;
    for (const k of ['shoulder', 'elbow', 'wrist', 'tool']) {
      for (let i = 0; i < 3; i++) worst = Math.max(worst, Math.abs(p[k][i] - s.frame.points[k][i]));
    }
    return worst;
  });
  check(fk < 1e-9, `page FK = server FK within 1e-9 m (${fk})`);
  await page.screenshot({ path: SCREENSHOT });
  console.log(`screenshot: ${SCREENSHOT}`);
  check(errors.length === 0, `no script errors (${errors.join('; ')})`);

  // Offline: a demo CSV in the page `elbowroom view` wrote.
  if (process.env.OFFLINE_PAGE && process.env.OFFLINE_CSV) {
    const csv = readFileSync(process.env.OFFLINE_CSV, 'utf8').trim().split('\n');
    const head = csv[0].split(','), lastRow = csv[csv.length - 1].split(',');
    const off = await context.newPage();
    off.on('pageerror', (e) => errors.push(String(e)));
    await off.goto(pathToFileURL(process.env.OFFLINE_PAGE).href);
    await off.setInputFiles('#csv', process.env.OFFLINE_CSV);
    await off.waitForFunction(() => document.body.dataset.state === 'playback', null, { timeout: 10_000 });
    const rows = await off.evaluate(() => Number(document.getElementById('slider').max) + 1);
    check(rows === csv.length - 1, `offline: ${rows} rows loaded of ${csv.length - 1}`);
    await off.evaluate((i) => {
      const s = document.getElementById('slider');
      s.value = String(i);
      s.dispatchEvent(new Event('input'));
    }, rows - 1);
    const o = await off.evaluate(() => ({
      outcome: document.getElementById('outcome').dataset.outcome,
      alpha: document.getElementById('alpha').dataset.alpha,
    }));
    check(o.outcome === lastRow[head.indexOf('outcome')], `offline: last row's outcome ${o.outcome}`);
    const want = Number(lastRow[head.indexOf('alpha')]);
    check(Math.abs(Number(o.alpha) - want) <= 1e-12, `offline: last row's alpha ${o.alpha} = ${want}`);
    check(errors.length === 0, `offline: no script errors (${errors.join('; ')})`);
  }
} finally {
  await context.close();
  rmSync(profile, { recursive: true, force: true });
  if (stream) { stream.stdin.end(); stream.kill(); }
}
console.log(`${passes} passed, ${failures} failed`);
process.exit(failures ? 1 : 0);
