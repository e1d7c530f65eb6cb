// Drives the viewer in Debian's headless Chromium: load the page from a running `wam serve`,
// check the 3D scene was built and drawn, start a rollout from the page's button, watch the
// poses, camera frames and score arrive, and save screenshots (one mid-rollout).
// Usage: node web/tests/viewer.mjs URL OUTDIR
import { chromium } from 'playwright-core';
import fs from 'node:fs';

const [url, out] = process.argv.slice(2);
if (!url || !out) { console.error('usage: node viewer.mjs URL OUTDIR'); process.exit(2); }
fs.mkdirSync(out, { recursive: true });
const fail = (m) => { console.error('FAIL: ' + m); process.exit(1); };
const browser = await chromium.launch({
  executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
  args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run', '--disable-background-networking',
    '--disable-component-update', '--disable-sync'],
});
try {
  const page = await browser.newPage({ viewport: { width: 1280, height: 760 } });
  const errors = [];
  page.on('pageerror', (e) => errors.push(String(e)));
  await page.goto(url);
  await page.waitForFunction(() => window.wamState && window.wamState.connected && window.wamState.nodes > 30 && window.wamState.poseFrames > 0, null, { timeout: 30000 });
  const before = await page.evaluate(() => ({ ...window.wamState }));
  if (before.version !== 1) fail('protocol version ' + before.version);
  // The WebGL canvas shows something: its pixels are not all one colour.
  const spread = await page.evaluate(() => {
    const src = document.querySelector('#scene canvas');
    const c = document.createElement('canvas'); c.width = 64; c.height = 64;
    const g = c.getContext('2d'); g.drawImage(src, 0, 0, 64, 64);
    const d = g.getImageData(0, 0, 64, 64).data; const seen = new Set();
    for (let i = 0; i < d.length; i += 4) seen.add(d[i] << 16 | d[i + 1] << 8 | d[i + 2]);
    return seen.size;
  });
  if (spread < 20) fail(`the 3D view has only ${spread} colours: nothing drawn`);
  await page.screenshot({ path: `${out}/viewer-scene.png` });
  // Start a rollout from the page.
  await page.selectOption('#ctl-variant', 'right');
  await page.click('#btn-rollout');
  await page.waitForFunction(() => window.wamState.poseStep >= 40 && window.wamState.images[0] >= 40, null, { timeout: 60000 });
  await page.screenshot({ path: `${out}/viewer-rollout.png` });
  const mid = await page.evaluate(() => ({ step: window.wamState.poseStep, checklist: window.wamState.checklist.length }));
  if (mid.checklist < 2) fail('no rubric checklist');
  await page.waitForFunction(() => window.wamState.score !== null, null, { timeout: 120000 });
  const after = await page.evaluate(() => ({ ...window.wamState, text: document.getElementById('checklist').innerText }));
  if (!after.jobs.includes('rollout:started') || !after.jobs.includes('rollout:done')) fail('jobs ' + after.jobs);
  if (after.poseFrames < 150) fail('only ' + after.poseFrames + ' pose frames');
  if (!after.text.includes('drink')) fail('checklist text: ' + after.text);
  // The scrubber replays the rollout.
  await page.evaluate(() => { const s = document.getElementById('scrub'); s.value = '10'; s.dispatchEvent(new Event('input')); });
  const info = await page.textContent('#scrubinfo');
  if (!/step 10/.test(info)) fail('scrubber shows ' + info);
  if (errors.length) fail('page errors: ' + errors.join('; '));
  console.log(JSON.stringify({ ok: true, nodes: after.nodes, poseFrames: after.poseFrames, camera: after.images[0], score: after.score, midStep: mid.step }));
} finally {
  await browser.close();
}
