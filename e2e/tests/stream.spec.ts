// Run a `fast` reconstruction from the studio and watch it stream: the window segments on the
// timeline turn done one by one, in order, while the run progress says where it is; a finished
// window can be scrubbed before the run ends.
import { api } from '../server.mjs';
import { test, expect, URL_, openWorkspace, studio } from './fixtures';

test('Reconstruct streams the physics windows in one by one, each scrubbable at once', async ({ page, prepared }) => {
  const { pid } = prepared;
  await openWorkspace(page, pid, { loaded: ['kinematic', 'physics'] });
  const settings = (await api(URL_(), 'GET', `/api/projects/${pid}/settings`)).json.settings;
  expect(settings.budget).toBe('fast');
  // every change of the segments, with the time it happened
  await page.evaluate(() => {
    const log: { t: number; states: string[] }[] = ((window as any).__segLog = []);
    const bar = document.querySelector('[data-testid=window-bar]')!;
    const snap = () => {
      const states = [...bar.querySelectorAll('[data-testid=window-seg]')].map((e) => (e as HTMLElement).dataset.state!);
      const last = log[log.length - 1];
      if (!last || last.states.join() !== states.join()) log.push({ t: performance.now(), states });
    };
    new MutationObserver(snap).observe(bar, { subtree: true, childList: true, attributes: true, attributeFilter: ['data-state'] });
    snap();
  });
  const before = (await api(URL_(), 'GET', `/api/projects/${pid}`)).json.physics_job;
  const progress = page.getByTestId('run-progress');
  await page.getByTestId('reconstruct').click();
  await expect(page.getByTestId('cancel')).toBeEnabled();
  // the run progress: "window k / n · iteration i / m · best loss x · ~Ns left"
  await expect(progress).toHaveText(/^window \d+ \/ \d+ · iteration \d+ \/ \d+ · best loss \S+ · ~(\d+|\?)s left$/, { timeout: 60_000 });

  // the first window done while the last is not: scrub into it, the 3d view has its physics pose
  const segs = page.getByTestId('window-seg');
  await expect(segs.first()).toHaveAttribute('data-state', 'done', { timeout: 60_000 });
  const n = await segs.count();
  expect(n).toBeGreaterThanOrEqual(4);
  const lastState = await segs.nth(n - 1).getAttribute('data-state');
  expect(lastState, 'the run is still going when the first window arrives').not.toBe('done');
  const w0 = await studio(page, (s) => s.windows[0]);
  await page.evaluate((f) => (window as any).__studio.seek(f), w0.start + 3);
  await expect.poll(() => page.evaluate(() => (window as any).__studio.pose3d('physics') !== null), { timeout: 5_000 }).toBe(true);

  // the end: every window done, the project's physics job is the new one, the button is back
  await expect(segs.nth(n - 1)).toHaveAttribute('data-state', 'done', { timeout: 120_000 });
  await expect(page.getByTestId('reconstruct')).toBeEnabled({ timeout: 30_000 });
  await expect.poll(async () => (await api(URL_(), 'GET', `/api/projects/${pid}`)).json.physics_job).not.toBe(before);
  await expect(page.getByTestId('cancel')).toBeDisabled();

  const log: { t: number; states: string[] }[] = await page.evaluate(() => (window as any).__segLog);
  const done = log.map((e) => e.states.filter((s) => s === 'done').length);
  // the new run starts from no window done ...
  expect(done).toContain(0);
  const from = done.indexOf(0);
  const seen = new Set(done.slice(from));
  // ... and passes through every count 0, 1, ..., n: one window at a time
  for (let k = 0; k <= n; k++) expect(seen.has(k), `a moment with ${k} of ${n} windows done (${done.join(' ')})`).toBe(true);
  for (const e of log.slice(from)) {
    const k = e.states.filter((s) => s === 'done').length;
    expect(e.states.slice(0, k).every((s) => s === 'done'), `windows finish in order: ${e.states.join(' ')}`).toBe(true);
    expect(e.states.filter((s) => s === 'running').length).toBeLessThanOrEqual(1);
  }
  expect(log.slice(from).some((e) => e.states.includes('running')), 'a window is shown running').toBe(true);
  // the stream took its time: the first and the last window arrived seconds apart
  const tFirst = log.find((e, i) => i >= from && e.states[0] === 'done')!.t;
  const tLast = log.find((e, i) => i >= from && e.states.every((s) => s === 'done'))!.t;
  expect(tLast - tFirst).toBeGreaterThan(1000);
});

test('Optimize only the loop range starts a range job on the server; Cancel stops it', async ({ page, prepared }) => {
  const { pid } = prepared;
  await openWorkspace(page, pid, { loaded: ['kinematic', 'physics'] });
  await page.evaluate(() => (window as any).__studio.seek(20));
  await page.keyboard.press('[');
  for (let i = 0; i < 3; i++) await page.keyboard.press('Shift+ArrowRight');
  await page.keyboard.press(']');
  const range = page.getByTestId('optimize-range');
  await expect(range).toBeEnabled();
  await range.check();
  const before = (await api(URL_(), 'GET', `/api/projects/${pid}/jobs`)).json.jobs.length;
  await page.getByTestId('optimize').click();
  await expect.poll(async () => (await api(URL_(), 'GET', `/api/projects/${pid}/jobs`)).json.jobs.length).toBe(before + 1);
  const job = (await api(URL_(), 'GET', `/api/projects/${pid}/jobs`)).json.jobs.at(-1);
  expect(job.kind).toBe('physics');
  expect(job.frames).toEqual([20, 50]);
  await expect(page.getByTestId('cancel')).toBeEnabled();
  await page.getByTestId('cancel').click();
  await expect.poll(async () => (await api(URL_(), 'GET', `/api/projects/${pid}/jobs/${job.id}`)).json.state, { timeout: 60_000 })
    .toBe('cancelled');
  await expect(page.getByTestId('cancel')).toBeDisabled({ timeout: 30_000 });
  await expect(page.getByTestId('reconstruct')).toBeEnabled();
});
