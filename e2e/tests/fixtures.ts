// Shared fixtures: baseURL = the server of the global setup; `prepared` = a project of the sample
// video with server-side detections, the kinematic stage and a small physics run, made once per
// run through the API (and remembered in the data directory) for the tests that review a result.
import fs from 'node:fs';
import path from 'node:path';
import { test as base, expect, type Page } from '@playwright/test';
import { api, prepareSample, studioCookies } from '../server.mjs';

export const URL_ = () => {
  const u = process.env.STUDIO_URL;
  if (!u) throw new Error('STUDIO_URL is not set: the global setup did not run');
  return u;
};

type Prepared = { pid: string; nFrames: number };

async function prepare(): Promise<Prepared> {
  const url = URL_();
  const memo = process.env.E2E_DATA ? path.join(process.env.E2E_DATA, 'e2e-prepared.json') : null;
  if (memo && fs.existsSync(memo)) {
    const p = JSON.parse(fs.readFileSync(memo, 'utf8')) as Prepared;
    try { await api(url, 'GET', `/api/projects/${p.pid}`); return p; } catch { /* deleted: make it again */ }
  }
  const p: Prepared = await prepareSample(url, 'e2e prepared sample');
  if (memo) fs.writeFileSync(memo, JSON.stringify(p));
  return p;
}

export const test = base.extend<{}, { prepared: Prepared }>({
  baseURL: async ({}, use) => { await use(URL_()); },
  // every page has the studio's cookie, as after opening the link the server printed (access.spec.ts opens it)
  context: async ({ context }, use) => { await context.addCookies(studioCookies(URL_())); await use(context); },
  prepared: [async ({}, use) => { await use(await prepare()); }, { scope: 'worker', timeout: 600_000 }],
});

export { expect };

/** window.__studio is there and describes project `pid`. */
export async function waitStudio(page: Page, pid?: string) {
  await page.waitForFunction((id) => {
    const s = (window as any).__studio;
    return !!s && (!id || s.projectId === id) && s.nFrames > 0;
  }, pid ?? null, { timeout: 60_000 });
}

/**
 * Open project `pid`'s workspace and wait until window.__studio describes it. `detector: false`
 * (the default) blocks the studio's in-browser MediaPipe files, so that the WASM detector (about
 * 2.5 s a frame in software-rendered headless Chromium on 2 cores) does not take the CPU of tests
 * that are not about it; the studio then says the browser detection is unavailable.
 * `loaded`: also wait until the 3d view draws the kinematic (and, if given, the physics) pose.
 */
export async function openWorkspace(page: Page, pid: string, opts: { detector?: boolean; loaded?: ('kinematic' | 'physics')[]; base?: string } = {}) {
  if (!opts.detector) await page.route('**/mediapipe/**', (r) => r.abort());
  await page.goto(`${opts.base ?? ''}/#/p/${pid}`);
  await expect(page.getByTestId('workspace')).toHaveAttribute('data-project-id', pid);
  await waitStudio(page, pid);
  for (const t of opts.loaded ?? []) {
    await page.waitForFunction((tr) => (window as any).__studio.pose3d(tr) !== null, t, { timeout: 60_000 });
  }
  // the workspace has finished loading (the scene editor shows the saved scene) and has settled on
  // frame 0: a seek made before that is undone by the workspace's own last seek(0)
  await expect(page.getByTestId('ground-height')).not.toHaveValue('', { timeout: 60_000 });
  await page.waitForFunction(() => { const s = (window as any).__studio; return s.frame === 0 && s.overlayFrame === 0; }, null, { timeout: 30_000 });
}

/** The studio's state through the test hook. */
export async function studio<T>(page: Page, f: (s: any) => T): Promise<T> {
  return page.evaluate(`(${f.toString()})(window.__studio)`) as Promise<T>;
}
