// A dropped connection during a streamed run: the studio reconnects, resumes the event stream
// after the last event it had (Last-Event-ID), and every window still arrives.
import { api } from '../server.mjs';
import { test, expect, URL_, openWorkspace, studio } from './fixtures';
import { startProxy } from './proxy';

test('the event stream survives a dropped connection mid-run: it resumes with Last-Event-ID and no window is lost', async ({ page, prepared }) => {
  const { pid } = prepared;
  const proxy = await startProxy(URL_());
  test.info().annotations.push({ type: 'proxy', description: proxy.url });
  const streams: { url: string; lastEventId?: string }[] = [];
  page.on('request', (r) => { if (/\/api\/projects\/[0-9a-f]+\/events/.test(r.url())) streams.push({ url: r.url(), lastEventId: r.headers()['last-event-id'] }); });
  await openWorkspace(page, pid, { loaded: ['kinematic', 'physics'], base: proxy.url });
  await expect.poll(() => streams.length).toBeGreaterThan(0);
  const opened = streams.length;
  await page.getByTestId('reconstruct').click();
  const segs = page.getByTestId('window-seg');
  await expect(segs.first()).toHaveAttribute('data-state', 'done', { timeout: 60_000 });
  const n = await segs.count();
  // the connection of the event stream breaks twice while later windows are being optimized
  expect(proxy.dropStreams()).toBeGreaterThan(0);
  await expect.poll(() => streams.length, { timeout: 20_000 }).toBeGreaterThan(opened);
  await page.waitForTimeout(500);
  proxy.dropStreams();
  await expect(segs.nth(n - 1)).toHaveAttribute('data-state', 'done', { timeout: 120_000 });
  await expect(page.getByTestId('reconstruct')).toBeEnabled({ timeout: 30_000 });
  expect(streams.length, 'the stream was opened again').toBeGreaterThan(opened);
  const resumed = streams.slice(opened);
  console.log(`event streams: ${streams.length} opened; resumed with Last-Event-ID ${resumed.map((s) => s.lastEventId ?? '-').join(', ')}`);
  expect(resumed.some((s) => Number(s.lastEventId) > 0 || /[?&]after=\d+/.test(s.url)), `a reconnect resumed after an event id: ${JSON.stringify(resumed)}`).toBe(true);
  // every window's frames are in the physics track: the 3d view draws a physics pose at each window's start
  const windows = await studio(page, (s) => s.windows);
  expect(windows.every((w: any) => w.state === 'done')).toBe(true);
  for (const w of windows) {
    await page.evaluate((f) => (window as any).__studio.seek(f), w.start);
    expect(await page.evaluate(() => (window as any).__studio.pose3d('physics') !== null), `physics pose at frame ${w.start}`).toBe(true);
  }
  const job = (await api(URL_(), 'GET', `/api/projects/${pid}/jobs`)).json.jobs.filter((j: any) => j.kind === 'physics').at(-1);
  expect(job.state).toBe('done');
  await page.close();
  await proxy.close();
});
