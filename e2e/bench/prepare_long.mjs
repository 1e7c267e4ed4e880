// The 3000-frame project of the smoothness measurement, made once and kept in the benchmark's data
// directory: the long synthetic detections (long_detections.py) through POST /api/projects, then
// the kinematic stage (a physics run over 3000 frames would take far too long on 2 cores).
import fs from 'node:fs';
import path from 'node:path';
import { execFileSync } from 'node:child_process';
import { api, runJob, ROOT } from '../server.mjs';

export const LONG_NAME = 'bench: 3000 frames (synthetic spin, kinematic)';

export async function longProject(url, data, frames = 3000, log = console.log) {
  const name = LONG_NAME.replace('3000', String(frames));
  const { projects } = (await api(url, 'GET', '/api/projects')).json;
  let p = projects.find((x) => x.name === name);
  if (p && p.has_kinematic) return p;
  if (!p) {
    const file = path.join(data, `long-${frames}.detections.json`);
    if (!fs.existsSync(file)) {
      execFileSync(path.join(ROOT, '.venv/bin/python'), [path.join(ROOT, 'e2e/bench/long_detections.py'), '-n', String(frames), '-o', file],
        { stdio: 'inherit' });
    }
    const det = JSON.parse(fs.readFileSync(file, 'utf8'));
    p = (await api(url, 'POST', '/api/projects', { name, detections: det })).json;
  }
  const t0 = Date.now();
  log(`bench: the kinematic stage on ${frames} frames (once; kept in ${data}) ...`);
  await runJob(url, p.id, 'kinematic', {}, 3 * 3600_000);
  log(`bench: kinematic stage done in ${((Date.now() - t0) / 1000).toFixed(0)} s`);
  return (await api(url, 'GET', `/api/projects/${p.id}`)).json;
}
