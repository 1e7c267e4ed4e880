// Screenshots of the studio's main views, made against the real server on the built-in sample,
// into docs/studio/ (PNG, 1440×900):
//   start.png       the start page with the project list
//   workspace.png   a project: video with the detected / kinematic / physics overlays, 3d view, timeline, plots, editor
//   view3d.png      the 3d panel (orbit), view3d-camera.png through the camera
//   editor.png      the scene editor with a chair and a changed friction, after Replay
//   streaming.png   during a streamed physics run (windows done / running / pending)
//   metrics.png     the metrics panel after the run
//   error.png       a non-video upload refused on the start page
//
//   node e2e/screenshots.mjs [--out docs/studio]      (scripts/screenshots runs set-up first)
import fs from 'node:fs';
import path from 'node:path';
import { chromium } from 'playwright-core';
import { CHROMIUM, CHROMIUM_ARGS, ROOT, api, prepareSample, startServer, studioCookies } from './server.mjs';

const argOut = process.argv.indexOf('--out');
const OUT = path.resolve(argOut > 0 ? process.argv[argOut + 1] : path.join(ROOT, 'docs/studio'));
fs.mkdirSync(OUT, { recursive: true });
const log = (...a) => console.log('screenshots:', ...a);

const server = await startServer({ workers: 1 });
const browser = await chromium.launch({ executablePath: CHROMIUM, args: CHROMIUM_ARGS });
const errors = [];
try {
  const t0 = Date.now();
  log(`server ${server.url}; preparing the sample (detect, kinematic, a small physics run) ...`);
  const { pid, nFrames } = await prepareSample(server.url, 'Pose2Sim sample (single person, camera 1)');
  log(`prepared in ${((Date.now() - t0) / 1000).toFixed(0)} s`);
  const ctx = await browser.newContext({ viewport: { width: 1440, height: 900 }, deviceScaleFactor: 1 });
  await ctx.addCookies(studioCookies(server.url));
  const page = await ctx.newPage();
  page.on('pageerror', (e) => errors.push(`pageerror: ${e.message}`));
  page.on('console', (m) => { if (m.type() === 'error' && !/ERR_FAILED|mediapipe/.test(m.text())) errors.push(`console: ${m.text()}`); });
  // the browser's WASM detector is not needed here (the server's detections are in) and takes ~2.5 s a frame on software WebGL
  await page.route('**/mediapipe/**', (r) => r.abort());
  const shot = async (name, target = page) => {
    const file = path.join(OUT, name);
    await target.screenshot({ path: file });
    log(`wrote ${path.relative(ROOT, file)}`);
  };
  const settle = () => page.waitForTimeout(400);
  // seek, and again until it sticks (a seek made while the workspace still loads is reset to 0)
  const seek = async (f) => {
    for (let i = 0; i < 20; i++) {
      await page.evaluate((fr) => window.__studio.seek(fr).catch(() => undefined), f);
      await page.waitForTimeout(500);
      if (await page.evaluate((fr) => window.__studio.frame === fr && window.__studio.overlayFrame === fr, f)) return;
    }
    throw new Error(`seek(${f}) does not stick`);
  };

  // start page
  await page.goto(server.url + '/');
  await page.getByTestId('project-item').first().waitFor();
  await settle();
  await shot('start.png');

  // a non-video upload
  await page.getByTestId('file-input').setInputFiles({ name: 'holiday.mp4', mimeType: 'video/mp4', buffer: Buffer.from('plain text\n'.repeat(50)) });
  await page.getByRole('alert').waitFor();
  await settle();
  await shot('error.png');

  // the workspace with overlays, at a frame in mid-stride
  await page.goto(`${server.url}/#/p/${pid}`);
  await page.waitForFunction((id) => window.__studio?.projectId === id && window.__studio.pose3d('physics') !== null, pid, { timeout: 60_000 });
  await seek(Math.round(nFrames * 0.45));
  await settle();
  await shot('workspace.png');
  await shot('view3d.png', page.getByTestId('view3d'));
  await page.getByTestId('view-camera').click();
  await settle();
  await shot('view3d-camera.png', page.getByTestId('view3d'));
  await page.getByTestId('view-orbit').click();

  // the scene editor: a chair, icy friction, then Replay
  await page.getByTestId('add-chair').click();
  await page.getByTestId('friction').fill('0.3');
  await page.getByTestId('friction').press('Enter');
  await page.getByTestId('friction').blur();
  await page.getByTestId('save-state').filter({ hasText: /^saved$/ }).waitFor();
  await page.getByTestId('replay').click();
  await page.getByText(/replayed under scene/).waitFor({ timeout: 60_000 });
  await settle();
  await shot('editor.png');

  // a streamed run at the `fast` preset, back on the hard floor: Reconstruct again, caught with
  // some windows done and one running
  await page.getByTestId('scene-preset').selectOption('hard-floor');
  await page.getByTestId('save-state').filter({ hasText: /^saved$/ }).waitFor();
  await api(server.url, 'PUT', `/api/projects/${pid}/settings`, { budget: 'fast' },
    { 'If-Match': `"${(await api(server.url, 'GET', `/api/projects/${pid}/settings`)).json.version}"` });
  await page.getByTestId('reconstruct').click();
  await page.waitForFunction(() => {
    const w = window.__studio.windows;
    return w.length > 2 && w.filter((x) => x.state === 'done').length >= 2 && w.some((x) => x.state === 'running');
  }, null, { timeout: 120_000 });
  await page.evaluate(() => window.__studio.seek(20));
  await settle();
  await shot('streaming.png');
  const t1 = Date.now();
  await page.getByTestId('reconstruct').and(page.locator(':enabled')).waitFor({ timeout: 480_000 });
  log(`the fast-preset physics run took ${((Date.now() - t1) / 1000).toFixed(0)} s after the screenshot`);
  await page.waitForFunction(() => window.__studio.windows.every((w) => w.state === 'done'), null, { timeout: 60_000 });
  await page.waitForTimeout(1000);
  await shot('metrics.png', page.getByTestId('metrics'));
  await seek(Math.round(nFrames * 0.45));
  await settle();
  await shot('workspace-after-run.png');
  await ctx.close();
  if (errors.length) log(`the page reported ${errors.length} error(s):\n  ${errors.slice(0, 10).join('\n  ')}`);
} finally {
  await browser.close();
  await server.stop();
  fs.rmSync(server.data, { recursive: true, force: true });
}
