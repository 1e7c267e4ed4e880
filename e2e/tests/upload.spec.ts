// Uploads from the start page: a file that is not a video is refused with the service's error in
// plain words (role=alert) next to the drop zone, and no project is made; a real video goes
// through with upload progress into its workspace.
import { api, SAMPLE_VIDEO } from '../server.mjs';
import fs from 'node:fs';
import { test, expect, URL_ } from './fixtures';

test('a non-video upload shows an error (role=alert) and makes no project', async ({ page }) => {
  await page.route('**/mediapipe/**', (r) => r.abort());
  const before = (await api(URL_(), 'GET', '/api/projects')).json.projects.length;
  await page.goto('/');
  await expect(page.getByTestId('start-page')).toBeVisible();
  await page.getByTestId('file-input').setInputFiles({ name: 'holiday.mp4', mimeType: 'video/mp4', buffer: Buffer.from('this is plain text, not a video\n'.repeat(20)) });
  const alert = page.getByRole('alert');
  await expect(alert).toBeVisible();
  await expect(alert).toContainText('holiday.mp4');
  await expect(alert).toContainText(/not a video/i);
  await expect(page.getByTestId('start-page')).toBeVisible();
  expect((await api(URL_(), 'GET', '/api/projects')).json.projects.length).toBe(before);

  // a broken detections file: the JSON error, in words
  await page.getByTestId('file-input').setInputFiles({ name: 'detections.json', mimeType: 'application/json', buffer: Buffer.from('{"schema": "physmotion.detections/1", "frames": [') });
  await expect(alert).toContainText('detections.json');
  await expect(alert).toContainText(/not valid JSON/i);
  expect((await api(URL_(), 'GET', '/api/projects')).json.projects.length).toBe(before);
});

test('a video upload shows its progress and opens the workspace', async ({ page }) => {
  await page.route('**/mediapipe/**', (r) => r.abort());
  await page.goto('/');
  const progress = page.getByTestId('upload-progress');
  const seen: string[] = [];
  await page.exposeFunction('__progress', (v: string) => seen.push(v));
  await page.evaluate(() => {
    const el = document.querySelector('[data-testid=upload-progress]')!;
    new MutationObserver(() => (window as any).__progress(el.getAttribute('aria-valuenow'))).observe(el, { attributes: true });
  });
  await page.getByTestId('file-input').setInputFiles({ name: 'my clip.mp4', mimeType: 'video/mp4', buffer: fs.readFileSync(SAMPLE_VIDEO) });
  const ws = page.getByTestId('workspace');
  await expect(ws).toBeVisible();
  expect(seen.length, 'upload progress was shown').toBeGreaterThan(0);
  expect(seen).toContain('100');
  await expect(progress).toHaveCount(0); // the start page is gone
  const pid = (await ws.getAttribute('data-project-id'))!;
  const proj = (await api(URL_(), 'GET', `/api/projects/${pid}`)).json;
  expect(proj.name).toBe('my clip.mp4');
  expect(proj.video.frame_count).toBe(100);
  // back on the start page the project is listed
  await page.getByText('← Projects').click();
  await expect(page.locator(`[data-testid=project-item][data-project-id="${pid}"]`)).toBeVisible();
  // its detect job started by itself; cancel it so it does not take the CPU of later tests
  const jobs = (await api(URL_(), 'GET', `/api/projects/${pid}/jobs`)).json.jobs;
  for (const j of jobs) if (j.state === 'queued' || j.state === 'running') await api(URL_(), 'POST', `/api/projects/${pid}/jobs/${j.id}/cancel`).catch(() => undefined);
});
