// The server the tests run against: it answers, takes the sample video, refuses a non-video,
// and serves the built studio at /.
import { api, authHeaders, uploadSample } from '../server.mjs';
import { test, expect, URL_ } from './fixtures';

test('the real server is up and takes the sample video', async () => {
  const health = await api(URL_(), 'GET', '/api/health');
  expect(health.status).toBe(200);
  const proj = await uploadSample(URL_(), 'e2e smoke');
  expect(proj.id).toMatch(/^[0-9a-f]{32}$/);
  expect(proj.video).toMatchObject({ width: 1080, height: 1920, frame_count: 100 });
  const list = (await api(URL_(), 'GET', '/api/projects')).json;
  expect(list.projects.map((p: any) => p.id)).toContain(proj.id);
  await api(URL_(), 'DELETE', `/api/projects/${proj.id}`);
});

test('a non-video upload is refused with a plain-words error', async () => {
  const form = new FormData();
  form.append('video', new Blob(['this is not a video\n']), 'notes.txt');
  const r = await fetch(URL_() + '/api/projects', { method: 'POST', body: form, headers: authHeaders(URL_()) });
  expect(r.status).toBe(415);
  const body = await r.json();
  expect(body.error.code).toBe('not_a_video');
  expect(body.error.message).toContain('is not a video');
});

test('the built studio is served at /', async ({ page }) => {
  const r = await page.goto('/');
  expect(r?.status()).toBe(200);
  await expect(page.locator('body')).not.toBeEmpty();
});
