// Smoothness of the 3d view while scrubbing a long result, in headless Chromium.
//
//   node frontend/scripts/measure-scrub.mjs RESULT.json [STUDIO_URL] [FRAMES]
//
// RESULT.json: any physmotion.result/1 file with a physics track (e.g. `physmotion reconstruct
// backend/data/samples/pose2sim_single_person_cam01.mp4 -o out/pose2sim.json --budget fast`); its
// frames are repeated to FRAMES (default 3000). STUDIO_URL (default http://127.0.0.1:8123/) is a
// running `physmotion serve` with the built studio; the project's API is faked with page.route, so
// nothing is stored. A mouse drag crosses the timeline in 600 steps (each a new frame); the result
// is the studio's own requestAnimationFrame deltas (window.__studio.frameTimes, the last 240).
// playwright-core is taken from e2e/node_modules (the e2e tests install it); Debian's chromium.
import { readFileSync } from 'node:fs';
import { createRequire } from 'node:module';
import { fileURLToPath } from 'node:url';
const require_ = createRequire(fileURLToPath(new URL('../../e2e/package.json', import.meta.url)));
const { chromium } = require_('playwright-core');
if (!process.argv[2]) { console.error('usage: node frontend/scripts/measure-scrub.mjs RESULT.json [STUDIO_URL] [FRAMES]'); process.exit(2); }
const R = JSON.parse(readFileSync(process.argv[2], 'utf8'));
const STUDIO = process.argv[3] || 'http://127.0.0.1:8123/';
const T = Number(process.argv[4] || 3000), PID = 'f'.repeat(32);
const src = R.tracks.physics, kin = R.tracks.kinematic, n0 = src.joints_world.length;
const rep = (arr, f) => arr[f % n0];
function bin(track, key) {
  const first = track[key][0];
  const per = first.flat(2).length;
  const a = new Float32Array(T * per);
  for (let f = 0; f < T; f++) a.set(rep(track[key], f).flat(2), f * per);
  return Buffer.from(a.buffer);
}
const arrays = {};
for (const [name, t] of [['physics', src], ['kinematic', kin]])
  for (const k of ['joints_world', 'root_pos_world', 'root_quat_world', 'joint_rotvecs', 'com_world']) arrays[`${name}/${k}`] = bin(t, k);
const shape = (t, k) => [T, ...(Array.isArray(t[k][0][0]) ? [t[k][0].length, t[k][0][0].length] : [t[k][0].length])];
const trackList = { tracks: Object.fromEntries([['kinematic', kin], ['physics', src]].map(([n, t]) => [n, { frames: [0, T - 1], n_frames: T,
  arrays: Object.fromEntries(['joints_world', 'root_pos_world', 'root_quat_world', 'joint_rotvecs', 'com_world'].map((k) => [k, { dtype: 'float32', shape: shape(t, k), href: `/api/projects/${PID}/tracks/${n}/${k}.bin` }])) }])) };
const det = { schema: 'physmotion.detections/1', fps: 30, image_size: R.image_size, layout: 'halpe26',
  frames: Array.from({ length: T }, (_, f) => ({ keypoints: Array.from({ length: 26 }, (_, k) => [500 + 30 * Math.sin(f / 10 + k), 900 + k * 20, 0.9]) })) };
const summary = { ...R, tracks: { kinematic: { n_frames: T }, physics: { n_frames: T, frames: [0, T - 1], contacts: Array.from({ length: T }, (_, f) => rep(src.contacts, f)) } } };
const project = { id: PID, name: `${T} frames (synthetic)`, video: null, has_detections: true, has_kinematic: true, physics_job: 'a'.repeat(32), versions: {} };
const json = (route, body) => route.fulfill({ status: 200, contentType: 'application/json', body: JSON.stringify(body) });

const browser = await chromium.launch({ executablePath: process.env.CHROMIUM || '/usr/bin/chromium', headless: true,
  args: ['--no-sandbox', '--disable-gpu', '--disable-background-networking', '--disable-component-update', '--no-first-run', '--enable-unsafe-swiftshader'] });
const page = await browser.newPage({ viewport: { width: 1440, height: 900 } });
page.on('pageerror', (e) => console.log('pageerror', e.message));
await page.route(/\/api\/projects\/f{32}/, (route) => {
  const u = new URL(route.request().url()); const p = u.pathname.replace(`/api/projects/${PID}`, '');
  if (p === '') return json(route, project);
  if (p === '/detections') return json(route, det);
  if (p === '/jobs') return json(route, { jobs: [] });
  if (p === '/result') return json(route, summary);
  if (p === '/body_description') return json(route, R.body);
  if (p === '/tracks') return json(route, trackList);
  if (p === '/scene') return json(route, { version: 0, scene: {} });
  if (p === '/body') return json(route, { version: 0, body: {} });
  if (p === '/events') return route.fulfill({ status: 200, contentType: 'text/event-stream', body: 'retry: 60000\n\n' });
  const m = p.match(/^\/tracks\/(\w+)\/(\w+)\.bin$/);
  if (m) return route.fulfill({ status: 200, contentType: 'application/octet-stream', body: arrays[`${m[1]}/${m[2]}`] });
  return route.fulfill({ status: 404, body: '{}' });
});
await page.goto(new URL(`#/p/${PID}`, STUDIO).href);
await page.waitForSelector('[data-testid=workspace]');
await page.waitForFunction(() => window.__studio && window.__studio.pose3d('physics'));
await page.waitForTimeout(1500);
const box = await page.locator('[data-testid=timeline]').boundingBox();
const y = box.y + box.height / 2;
await page.mouse.move(box.x + 2, y);
await page.mouse.down();
await page.evaluate(() => { window.__scrubFrames = new Set(); window.__studio.studio.on('frame', () => window.__scrubFrames.add(window.__studio.frame)); });
const t0 = Date.now();
const steps = 600;
for (let i = 0; i <= steps; i++) {
  const x = box.x + 2 + (box.width - 4) * (i / steps) * (i % 2 ? 1 : 1);
  await page.mouse.move(x, y);
}
await page.mouse.up();
const wall = Date.now() - t0;
const r = await page.evaluate(() => {
  const ft = window.__studio.frameTimes.slice(-240);
  const s = [...ft].sort((a, b) => a - b);
  const mean = ft.reduce((a, b) => a + b, 0) / ft.length;
  const mem = window.__studio.renderer.info;
  return { n: ft.length, meanMs: mean, fps: 1000 / mean, p95Ms: s[Math.floor(s.length * 0.95)], maxMs: s[s.length - 1], frame: window.__studio.frame,
    distinctFrames: window.__scrubFrames.size, geometries: mem.memory.geometries, textures: mem.memory.textures, calls: mem.render.calls, triangles: mem.render.triangles };
});
console.log(JSON.stringify({ frames: T, wallMs: wall, ...r }));
await browser.close();
if (r.fps < 50) process.exitCode = 1;
