// Measurements of the studio (figures, not pass/fail tests), against the real server in headless
// Debian Chromium:
//   scrub    3d-view frame rate while scrubbing a 3000-frame result, from real engine output: the
//            sample reconstructed by the real server (detect, kinematic stage, a `fast` physics
//            run: 100 frames), its responses repeated 30 times on the way to the page
//            (page.route over the real server: project, detections, result summary, tracks and
//            their .bin arrays) so that the studio gets a 3000-frame project with both tracks,
//            contacts and COM (--long: instead a real 3000-frame project, synthetic detections
//            through the server's kinematic stage: e2e/bench/long_detections.py; it needs ~10 GB and
//            far more than half an hour on 2 cores); a real mouse drag across the timeline, then an
//            in-page sweep that steps one frame per animation frame; requestAnimationFrame deltas
//            (window.__studio.frameTimes and our own rAF loop)
//   bundle   the built bundle (frontend/dist): raw and gzip sizes
//   detect   in-browser MediaPipe (WASM, @mediapipe/pose) vs the server's detect job (mediapipe
//            0.10.21) on the sample video: landmark disagreement in pixels over every frame,
//            layouts matched by body point through shared/skeleton.json
//
//   node e2e/bench.mjs [scrub] [bundle] [detect] [--data DIR] [--frames 3000] [--long] [--json FILE]
//   (scripts/bench_studio runs set-up first; default: all three, data e2e/.bench-data)
import fs from 'node:fs';
import path from 'node:path';
import zlib from 'node:zlib';
import os from 'node:os';
import { chromium } from 'playwright-core';
import { CHROMIUM, CHROMIUM_ARGS, ROOT, api, putDoc, runJob, startServer, studioCookies } from './server.mjs';
import { longProject } from './bench/prepare_long.mjs';

const args = process.argv.slice(2);
const opt = (name, def) => { const i = args.indexOf(name); return i >= 0 ? args[i + 1] : def; };
const what = args.filter((a, i) => !a.startsWith('--') && !(i > 0 && args[i - 1].startsWith('--')));
const want = (k) => what.length === 0 || what.includes(k);
const DATA = path.resolve(opt('--data', path.join(ROOT, 'e2e/.bench-data')));
const FRAMES = Number(opt('--frames', '3000'));
const JSON_OUT = opt('--json', path.join(DATA, 'bench-studio.json'));
const log = (...a) => console.log(...a);
const results = { machine: `${os.cpus().length} cores, ${os.cpus()[0]?.model ?? '?'}, load average ${os.loadavg().map((x) => x.toFixed(1)).join(' ')}`, when: new Date().toISOString() };

const stats = (v) => {
  const s = [...v].sort((a, b) => a - b);
  const q = (p) => s[Math.min(s.length - 1, Math.floor(p * s.length))];
  const mean = s.reduce((a, b) => a + b, 0) / Math.max(1, s.length);
  return { n: s.length, mean, median: q(0.5), p95: q(0.95), max: s[s.length - 1] };
};

function bundle() {
  const dist = path.join(ROOT, 'frontend/dist');
  if (!fs.existsSync(dist)) { log('bundle: frontend/dist is missing (scripts/setup builds it)'); return; }
  const files = [];
  const walk = (d) => { for (const e of fs.readdirSync(d, { withFileTypes: true })) { const p = path.join(d, e.name); if (e.isDirectory()) walk(p); else files.push(p); } };
  walk(dist);
  const rows = files.map((f) => {
    const b = fs.readFileSync(f);
    return { file: path.relative(dist, f), raw: b.length, gzip: zlib.gzipSync(b, { level: 9 }).length };
  });
  const app = rows.filter((r) => !r.file.startsWith('mediapipe'));
  const mp = rows.filter((r) => r.file.startsWith('mediapipe'));
  const sum = (rs, k) => rs.reduce((a, r) => a + r[k], 0);
  results.bundle = { app: rows.filter((r) => !r.file.startsWith('mediapipe')), app_raw: sum(app, 'raw'), app_gzip: sum(app, 'gzip'),
    mediapipe_raw: sum(mp, 'raw'), mediapipe_gzip: sum(mp, 'gzip'), mediapipe_files: mp.length };
  log('bundle (frontend/dist, gzip -9):');
  for (const r of app) log(`  ${r.file.padEnd(36)} ${(r.raw / 1024).toFixed(1).padStart(8)} KiB raw ${(r.gzip / 1024).toFixed(1).padStart(8)} KiB gzip`);
  log(`  ${'app total'.padEnd(36)} ${(sum(app, 'raw') / 1024).toFixed(1).padStart(8)} KiB raw ${(sum(app, 'gzip') / 1024).toFixed(1).padStart(8)} KiB gzip`);
  log(`  ${`mediapipe/ (${mp.length} files, loaded on use)`.padEnd(36)} ${(sum(mp, 'raw') / 2 ** 20).toFixed(1).padStart(8)} MiB raw ${(sum(mp, 'gzip') / 2 ** 20).toFixed(1).padStart(8)} MiB gzip`);
}

/** The sample, reconstructed once by the real server at the `fast` budget (kept in the data directory). */
async function sampleProject(url) {
  const name = 'bench: the sample, fast reconstruction';
  let p = (await api(url, 'GET', '/api/projects')).json.projects.find((x) => x.name === name);
  if (p?.physics_job) return p;
  if (!p) p = (await api(url, 'POST', '/api/projects', { sample: 'pose2sim', name })).json;
  await putDoc(url, p.id, 'settings', { budget: 'fast' });
  const t0 = Date.now();
  log('scrub: reconstructing the sample once (detect, kinematic, physics at the fast budget) ...');
  if (!p.has_detections) await runJob(url, p.id, 'detect');
  if (!p.has_kinematic) await runJob(url, p.id, 'kinematic');
  await runJob(url, p.id, 'physics', {}, 3600_000);
  log(`scrub: reconstructed in ${((Date.now() - t0) / 1000).toFixed(0)} s`);
  return (await api(url, 'GET', `/api/projects/${p.id}`)).json;
}

/**
 * Serve project `pid` to `page` as K times as long: every per-frame thing the studio reads is
 * repeated K times (the project shown without its video: a detections-only project).
 */
async function repeatProject(page, url, pid, K) {
  const P = `/api/projects/${pid}`;
  const rep = (a) => Array.from({ length: K }, () => a).flat();
  await page.route((u) => u.pathname.startsWith(P), async (route) => {
    const u = new URL(route.request().url());
    const rest = u.pathname.slice(P.length);
    if (route.request().method() !== 'GET' || !['', '/detections', '/result', '/tracks'].includes(rest) && !/^\/tracks\/\w+\/\w+\.bin$/.test(rest)) {
      return route.continue();
    }
    const resp = await route.fetch();
    const headers = { ...resp.headers() };
    delete headers['content-length'];
    delete headers['etag'];
    if (rest.endsWith('.bin')) {
      const buf = await resp.body();
      const shape = (headers['x-array-shape'] || '').split(',').map(Number);
      shape[0] *= K;
      headers['x-array-shape'] = shape.join(',');
      return route.fulfill({ status: resp.status(), headers, body: Buffer.concat(Array(K).fill(buf)) });
    }
    const j = await resp.json();
    if (rest === '') { j.video = null; j.source = 'detections'; j.links.video = null; }
    if (rest === '/detections') { j.frames = rep(j.frames); delete j.timestamps_s; }
    if (rest === '/result') {
      for (const t of Object.values(j.tracks ?? {})) {
        if (t.n_frames) t.n_frames *= K;
        if (Array.isArray(t.frames)) t.frames = Array.from({ length: t.frames.length * K }, (_, i) => i);
        if (Array.isArray(t.contacts)) t.contacts = rep(t.contacts);
      }
    }
    if (rest === '/tracks') {
      for (const t of Object.values(j.tracks)) {
        t.frames = [t.frames[0], t.frames[0] + t.n_frames * K - 1];
        t.n_frames *= K;
        for (const a of Object.values(t.arrays)) a.shape[0] *= K;
      }
    }
    return route.fulfill({ status: resp.status(), headers, json: j });
  });
}

async function scrub(server, browser) {
  const page = await browser.newPage({ viewport: { width: 1440, height: 900 } });
  await page.context().addCookies(studioCookies(server.url));
  let p, how;
  if (args.includes('--long')) {
    p = await longProject(server.url, DATA, FRAMES, log);
    how = 'a real project of synthetic detections, the server\'s kinematic stage';
  } else {
    p = await sampleProject(server.url);
    const K = Math.ceil(FRAMES / p.video.frame_count);
    await repeatProject(page, server.url, p.id, K);
    how = `the sample's real reconstruction (${p.video.frame_count} frames, kinematic + physics) repeated ${K}×`;
  }
  await page.route('**/mediapipe/**', (r) => r.abort());
  await page.goto(`${server.url}/#/p/${p.id}`);
  await page.waitForFunction((id) => window.__studio?.projectId === id && window.__studio.pose3d('kinematic') !== null, p.id, { timeout: 120_000 });
  const n = await page.evaluate(() => window.__studio.nFrames);
  const tracks = await page.evaluate(() => ['kinematic', 'physics'].filter((t) => window.__studio.pose3d(t) !== null));
  log(`scrub: project ${p.id}, ${n} frames: ${how}; tracks drawn: ${tracks.join(', ')}; no video (a detections-only view), viewport 1440×900`);
  await page.waitForTimeout(2000);
  const info = await page.evaluate(() => {
    const r = window.__studio.renderer;
    const gl = r?.getContext?.();
    const ext = gl?.getExtension('WEBGL_debug_renderer_info');
    return { renderer: ext ? gl.getParameter(ext.UNMASKED_RENDERER_WEBGL) : '?', memory: r?.info?.memory, calls: r?.info?.render?.calls, triangles: r?.info?.render?.triangles };
  });
  // our own rAF recorder beside the studio's frameTimes
  await page.evaluate(() => {
    window.__bench = { deltas: [], frames: new Set(), on: false };
    let last = 0;
    const tick = (t) => {
      if (window.__bench.on) { if (last) window.__bench.deltas.push(t - last); window.__bench.frames.add(window.__studio.frame); }
      last = t;
      requestAnimationFrame(tick);
    };
    requestAnimationFrame(tick);
  });
  const start = () => page.evaluate(() => { window.__bench.deltas = []; window.__bench.frames = new Set(); window.__bench.on = true; });
  const stop = () => page.evaluate(() => {
    window.__bench.on = false;
    return { deltas: window.__bench.deltas, frames: window.__bench.frames.size, studio: window.__studio.frameTimes, rendered: window.__studio.studio.rendered3dFrame };
  });
  const out = {};

  // 1. a real mouse drag across the timeline (CDP input events), 600 steps there and back
  const box = await page.getByTestId('timeline').boundingBox();
  const y = box.y + box.height / 2;
  await page.mouse.move(box.x + 1, y);
  await start();
  const t0 = Date.now();
  await page.mouse.down();
  await page.mouse.move(box.x + box.width - 1, y, { steps: 600 });
  await page.mouse.move(box.x + 1, y, { steps: 600 });
  await page.mouse.up();
  const drag = await stop();
  out.drag = { wall_s: (Date.now() - t0) / 1000, distinct_frames: drag.frames, raf: stats(drag.deltas), studio_frameTimes: stats(drag.studio) };

  // 2. an in-page sweep: every rAF steps one frame forward (the → key, dispatched in the page so
  //    that input does not limit the rate), 0 .. N-1: every displayed frame is a new pose
  await page.keyboard.press('Home');
  await start();
  const sweep = await page.evaluate((N) => new Promise((resolve) => {
    let k = 0, renderedNew = 0, lastRendered = -1;
    const t0 = performance.now();
    const step = () => {
      const r = window.__studio.studio.rendered3dFrame;
      if (r !== lastRendered) { renderedNew++; lastRendered = r; }
      if (k++ >= N - 1) { resolve({ ms: performance.now() - t0, renderedNew, last: window.__studio.frame }); return; }
      document.dispatchEvent(new KeyboardEvent('keydown', { key: 'ArrowRight', bubbles: true }));
      requestAnimationFrame(step);
    };
    requestAnimationFrame(step);
  }), n);
  if (sweep.last !== n - 1) throw new Error(`the sweep ended on frame ${sweep.last}, not ${n - 1}: the → key did not step`);
  const sw = await stop();
  out.sweep = { frames: n, wall_s: sweep.ms / 1000, fps_overall: n / (sweep.ms / 1000), new_3d_renders: sweep.renderedNew,
    raf: stats(sw.deltas), studio_frameTimes: stats(sw.studio) };
  out.renderer = info;
  out.source = how;
  out.tracks = tracks;
  results.scrub = out;
  const fps = (s) => (1000 / s.mean).toFixed(1);
  log(`scrub: WebGL ${info.renderer}; ${info.calls} draw calls, ${info.triangles} triangles, geometries ${info.memory?.geometries}`);
  log(`scrub: mouse drag 2 × 600 steps in ${out.drag.wall_s.toFixed(1)} s, ${out.drag.distinct_frames} distinct frames shown: ` +
      `rAF mean ${out.drag.raf.mean.toFixed(1)} ms = ${fps(out.drag.raf)} fps, median ${out.drag.raf.median.toFixed(1)} ms, p95 ${out.drag.raf.p95.toFixed(1)} ms, max ${out.drag.raf.max.toFixed(0)} ms ` +
      `(__studio.frameTimes, last ${out.drag.studio_frameTimes.n}: ${fps(out.drag.studio_frameTimes)} fps)`);
  log(`scrub: sweep of all ${n} frames, one → step per rAF, in ${out.sweep.wall_s.toFixed(1)} s = ${out.sweep.fps_overall.toFixed(1)} frames/s; ` +
      `${out.sweep.new_3d_renders} new 3d renders; rAF mean ${out.sweep.raf.mean.toFixed(1)} ms = ${fps(out.sweep.raf)} fps, median ${out.sweep.raf.median.toFixed(1)} ms, ` +
      `p95 ${out.sweep.raf.p95.toFixed(1)} ms, max ${out.sweep.raf.max.toFixed(0)} ms (__studio.frameTimes, last ${out.sweep.studio_frameTimes.n}: ${fps(out.sweep.studio_frameTimes)} fps)`);
  await page.close();
}

async function detect(server, browser) {
  const skeleton = JSON.parse(fs.readFileSync(path.join(ROOT, 'shared/skeleton.json'), 'utf8'));
  const pts = (layout) => skeleton.layouts[layout].map((e) => e[1]);
  const name = 'bench: the sample, detectors compared';
  let p = (await api(server.url, 'GET', '/api/projects')).json.projects.find((x) => x.name === name);
  if (!p) p = (await api(server.url, 'POST', '/api/projects', { sample: 'pose2sim', name })).json;
  if (!p.has_detections) await runJob(server.url, p.id, 'detect');
  const det = (await api(server.url, 'GET', `/api/projects/${p.id}/detections`)).json;
  const page = await browser.newPage({ viewport: { width: 1440, height: 900 } });
  await page.context().addCookies(studioCookies(server.url));
  await page.goto(`${server.url}/#/p/${p.id}`);
  await page.waitForFunction((id) => window.__studio?.projectId === id, p.id, { timeout: 60_000 });
  const N = await page.evaluate(() => window.__studio.nFrames);
  log(`detect: the sample (${N} frames, ${det.image_size.join('×')}); in-browser detection of every frame ("compare with the server") ...`);
  const t0 = Date.now();
  await page.getByText('compare with the server').click();
  let last = -1;
  for (;;) {
    const k = await page.evaluate(() => window.__studio.browserLandmarks.filter((x) => x != null).length);
    const status = await page.getByTestId('legend').textContent();  // the detector's status, shown in the legend
    if (/ms a frame/.test(status ?? '')) break;
    if (/unavailable/.test(status ?? '')) throw new Error(status);
    if (k !== last && k % 20 === 0) log(`detect: ${k} / ${N} frames (${((Date.now() - t0) / 1000).toFixed(0)} s)`);
    last = k;
    if (Date.now() - t0 > 15 * 60_000) throw new Error(`browser detection did not finish in 15 min (${k} / ${N})`);
    await page.waitForTimeout(2000);
  }
  const wall = (Date.now() - t0) / 1000;
  const browserLm = await page.evaluate(() => window.__studio.browserLandmarks);
  const status = ((await page.getByTestId('legend').textContent()) ?? '').match(/browser detection[^·]*/)?.[0]?.trim();
  await page.close();
  const srv = pts(det.layout), mp = pts('mediapipe33');
  const pairs = [];
  mp.forEach((nm, i) => { const k = nm ? srv.indexOf(nm) : -1; if (k >= 0) pairs.push([i, k, nm]); });
  const all = [], visible = [], perPoint = {}, perFrame = [];
  let framesBoth = 0, onlyBrowser = 0, onlyServer = 0;
  for (let f = 0; f < N; f++) {
    const b = browserLm[f], s = det.frames[f]?.keypoints;
    const sHas = s && s.some((k) => k[2] > 0);
    if (!b && sHas) onlyServer++;
    if (b && !sHas) onlyBrowser++;
    if (!b || !sHas) continue;
    framesBoth++;
    const fd = [];
    for (const [i, k, nm] of pairs) {
      const d = Math.hypot(b[i][0] - s[k][0], b[i][1] - s[k][1]);
      all.push(d);
      if (b[i][2] > 0.5 && s[k][2] > 0.5) { visible.push(d); (perPoint[nm] ??= []).push(d); fd.push(d); }
    }
    if (fd.length) perFrame.push(stats(fd).median);
  }
  const pp = Object.fromEntries(Object.entries(perPoint).map(([k, v]) => [k, stats(v)]));
  const worst = Object.entries(pp).sort((a, b) => b[1].median - a[1].median).slice(0, 5);
  const person = det.image_size[1];
  results.detect = { frames: N, frames_both: framesBoth, frames_only_browser: onlyBrowser, frames_only_server: onlyServer, landmarks_matched: pairs.length,
    all: stats(all), visible: stats(visible), per_frame_median: stats(perFrame), per_point: pp, browser_wall_s: wall, browser_status: status };
  const f1 = (s) => `mean ${s.mean.toFixed(1)}, median ${s.median.toFixed(1)}, p95 ${s.p95.toFixed(1)}, max ${s.max.toFixed(0)} px (n = ${s.n})`;
  log(`detect: in-browser detection took ${wall.toFixed(0)} s for ${N} frames (${status})`);
  log(`detect: frames with a person on both sides ${framesBoth} / ${N} (browser only ${onlyBrowser}, server only ${onlyServer}); ${pairs.length} landmarks matched by body point`);
  log(`detect: browser vs server, every matched landmark: ${f1(results.detect.all)}`);
  log(`detect: both visibilities > 0.5: ${f1(results.detect.visible)}; per-frame median: ${f1(results.detect.per_frame_median)}`);
  log(`detect: image height ${person} px; largest medians: ${worst.map(([k, v]) => `${k} ${v.median.toFixed(1)}`).join(', ')}`);
}

fs.mkdirSync(DATA, { recursive: true });
if (want('bundle')) bundle();
if (want('scrub') || want('detect')) {
  const server = await startServer({ data: DATA, workers: 1 });
  const browser = await chromium.launch({ executablePath: CHROMIUM, args: CHROMIUM_ARGS });
  try {
    if (want('scrub')) await scrub(server, browser);
    if (want('detect')) await detect(server, browser);
  } finally {
    await browser.close();
    await server.stop();
  }
}
fs.writeFileSync(JSON_OUT, JSON.stringify(results, null, 1));
log(`bench: figures also in ${path.relative(process.cwd(), JSON_OUT)}`);
