// Start and stop the real physmotion server (`.venv/bin/physmotion serve`) for the e2e tests,
// the screenshots and the benchmark. Plain ESM so that Playwright's TypeScript and plain node share it.
import { spawn } from 'node:child_process';
import crypto from 'node:crypto';
import fs from 'node:fs';
import net from 'node:net';
import os from 'node:os';
import path from 'node:path';
import { fileURLToPath } from 'node:url';

export const ROOT = path.resolve(path.dirname(fileURLToPath(import.meta.url)), '..');
export const SAMPLE_VIDEO = path.join(ROOT, 'backend/data/samples/pose2sim_single_person_cam01.mp4');
export const CHROMIUM = process.env.CHROMIUM || '/usr/bin/chromium';
export const CHROMIUM_ARGS = ['--no-sandbox', '--disable-gpu', '--disable-background-networking',
  '--disable-component-update', '--no-first-run', '--disable-sync', '--disable-quic'];

export function freePort() {
  return new Promise((resolve, reject) => {
    const s = net.createServer();
    s.unref();
    s.on('error', reject);
    s.listen(0, '127.0.0.1', () => { const { port } = s.address(); s.close(() => resolve(port)); });
  });
}

// The access token of each server this process started or was told about (url -> token); the
// tests' own processes learn the global setup's from STUDIO_URL / STUDIO_TOKEN.
const TOKENS = new Map();
export const COOKIE = 'physmotion_token';

/** The token of the server at `url` (null when it runs without one). */
export function tokenOf(url) {
  if (TOKENS.has(url)) return TOKENS.get(url);
  return url === process.env.STUDIO_URL ? (process.env.STUDIO_TOKEN || null) : null;
}

/** Headers every API call sends: the token, and X-Requested-With (state-changing requests need it unless JSON). */
export function authHeaders(url) {
  const token = tokenOf(url);
  return { 'X-Requested-With': 'physmotion-e2e', ...(token ? { Authorization: `Bearer ${token}` } : {}) };
}

/** The studio's cookie for a browser context (what opening the printed link sets), for context.addCookies. */
export function studioCookies(url) {
  const token = tokenOf(url);
  return token ? [{ name: COOKIE, value: token, url, httpOnly: true, sameSite: 'Lax' }] : [];
}

/**
 * Start `physmotion serve` on a free loopback port with data directory `data` (created; a
 * temporary one when omitted), with an access token (PHYSMOTION_TOKEN; `token: null` for none).
 * `config` lines go to DATA/config.py (the server's instance config).
 * Resolves to {url, token, data, proc, log, stop()} once GET /api/health answers.
 */
export async function startServer({ data, workers = 1, config = {}, timeoutMs = 90_000, token = crypto.randomBytes(18).toString('base64url') } = {}) {
  data = data || fs.mkdtempSync(path.join(os.tmpdir(), 'physmotion-e2e-'));
  fs.mkdirSync(data, { recursive: true });
  const cfg = { PROGRESS_INTERVAL_S: 0.1, ...config };
  if (process.env.E2E_STUDIO_DIR) cfg.STUDIO_DIR = path.resolve(process.env.E2E_STUDIO_DIR);
  fs.writeFileSync(path.join(data, 'config.py'),
    Object.entries(cfg).map(([k, v]) => `${k} = ${JSON.stringify(v)}\n`).join(''));
  const port = await freePort();
  const log = path.join(data, 'server.log');
  const fd = fs.openSync(log, 'a');
  const exe = path.join(ROOT, '.venv/bin/physmotion');
  if (!fs.existsSync(exe)) throw new Error(`${exe} is missing: run scripts/setup first`);
  const env = { ...process.env };
  delete env.PHYSMOTION_TOKEN;
  if (token) env.PHYSMOTION_TOKEN = token;
  const proc = spawn(exe, ['serve', '--port', String(port), '--data', data, '--workers', String(workers)],
    { cwd: ROOT, stdio: ['ignore', fd, fd], env });
  fs.closeSync(fd);
  const url = `http://127.0.0.1:${port}`;
  TOKENS.set(url, token || null);
  let exited = null;
  proc.on('exit', (code, sig) => { exited = `${code ?? sig}`; });
  // never leave the server behind, whatever ends this process (an exception, Ctrl+C, a timeout's SIGTERM)
  const reap = () => { if (exited === null) proc.kill('SIGKILL'); };
  process.once('exit', reap);
  for (const sig of ['SIGINT', 'SIGTERM']) process.once(sig, () => { reap(); process.exit(130); });
  const tail = () => fs.readFileSync(log, 'utf8').split('\n').slice(-30).join('\n');
  const t0 = Date.now();
  for (;;) {
    if (exited !== null) throw new Error(`physmotion serve exited (${exited}) before answering; ${log}:\n${tail()}`);
    try {
      const r = await fetch(`${url}/api/health`);
      if (r.ok) break;
    } catch { /* not up yet */ }
    if (Date.now() - t0 > timeoutMs) { proc.kill('SIGKILL'); throw new Error(`physmotion serve did not answer in ${timeoutMs} ms; ${log}:\n${tail()}`); }
    await new Promise((r) => setTimeout(r, 200));
  }
  const stop = async () => {
    if (exited !== null) return;
    const done = new Promise((r) => proc.once('exit', r));
    proc.kill('SIGTERM');
    const t = setTimeout(() => proc.kill('SIGKILL'), 10_000);
    await done;
    clearTimeout(t);
  };
  return { url, token: token || null, data, proc, log, stop };
}

// ---- the HTTP API (docs/user/service.md) ----

export async function api(url, method, route, body, headers = {}) {
  const init = { method, headers: { ...authHeaders(url), ...headers } };
  if (body instanceof FormData) init.body = body;
  else if (body !== undefined) { init.body = JSON.stringify(body); init.headers['Content-Type'] = 'application/json'; }
  const r = await fetch(url + route, init);
  const text = await r.text();
  let json = null;
  try { json = text ? JSON.parse(text) : null; } catch { /* not JSON */ }
  if (!r.ok) throw new Error(`${method} ${route} -> ${r.status}: ${text.slice(0, 500)}`);
  return { status: r.status, json, headers: r.headers, text };
}

/** A project from the built-in sample video (multipart upload, as the studio sends it). */
export async function uploadSample(url, name = 'sample') {
  const form = new FormData();
  form.append('video', new Blob([fs.readFileSync(SAMPLE_VIDEO)], { type: 'video/mp4' }), path.basename(SAMPLE_VIDEO));
  form.append('name', name);
  return (await api(url, 'POST', '/api/projects', form)).json;
}

export async function startJob(url, pid, kind, extra = {}) {
  return (await api(url, 'POST', `/api/projects/${pid}/jobs`, { kind, ...extra })).json;
}

export async function waitJob(url, pid, jid, { states = ['done', 'failed', 'cancelled'], timeoutMs = 600_000 } = {}) {
  const t0 = Date.now();
  for (;;) {
    const job = (await api(url, 'GET', `/api/projects/${pid}/jobs/${jid}`)).json;
    if (states.includes(job.state)) return job;
    if (Date.now() - t0 > timeoutMs) throw new Error(`job ${jid} (${job.kind}) still ${job.state} after ${timeoutMs} ms`);
    await new Promise((r) => setTimeout(r, 250));
  }
}

/** Run a job to the end; throw unless it is done. */
export async function runJob(url, pid, kind, extra = {}, timeoutMs = 600_000) {
  const job = await waitJob(url, pid, (await startJob(url, pid, kind, extra)).id, { timeoutMs });
  if (job.state !== 'done') throw new Error(`${kind} job of ${pid} ended ${job.state}: ${JSON.stringify(job.error)}`);
  return job;
}

/** GET P/<kind> -> {version, <kind>}. */
export async function getDoc(url, pid, kind) {
  return (await api(url, 'GET', `/api/projects/${pid}/${kind}`)).json;
}

/** PUT P/<kind> with the current version in If-Match. */
export async function putDoc(url, pid, kind, doc) {
  const cur = await getDoc(url, pid, kind);
  return (await api(url, 'PUT', `/api/projects/${pid}/${kind}`, doc, { 'If-Match': `"${cur.version}"` })).json;
}

/** Small physics settings for tests: a few windows, few samples (seconds, not minutes, on 2 cores). */
export const TEST_SETTINGS = { budget: 'fast', window_frames: 20, overlap_frames: 4, popsize: 8, iterations: 6 };

/** A track's array as {shape, data: Float32Array} (GET P/tracks, then the .bin href). */
export async function trackArray(url, pid, track, name) {
  const { tracks } = (await api(url, 'GET', `/api/projects/${pid}/tracks`)).json;
  const a = tracks?.[track]?.arrays?.[name];
  if (!a) throw new Error(`project ${pid} has no ${track}/${name} (tracks: ${Object.keys(tracks || {})})`);
  const r = await fetch(url + a.href, { headers: authHeaders(url) });
  if (!r.ok) throw new Error(`GET ${a.href} -> ${r.status}`);
  const buf = await r.arrayBuffer();
  return { shape: a.shape, frames: tracks[track].frames, data: new Float32Array(buf) };
}

/**
 * The built-in sample as a reviewed project: POST {sample: 'pose2sim'}, small physics settings,
 * then the server's detect, kinematic and physics jobs. Resolves to {pid, nFrames}.
 */
export async function prepareSample(url, name = 'sample', settings = TEST_SETTINGS) {
  const proj = (await api(url, 'POST', '/api/projects', { sample: 'pose2sim', name })).json;
  const pid = proj.id;
  await putDoc(url, pid, 'settings', settings);
  await runJob(url, pid, 'detect');
  await runJob(url, pid, 'kinematic');
  await runJob(url, pid, 'physics');
  const det = (await api(url, 'GET', `/api/projects/${pid}/detections`)).json;
  return { pid, nFrames: det.frames.length };
}
