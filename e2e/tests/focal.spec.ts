// The camera's focal length in the scene editor: a project from synthetic detections with no camera shows
// the focal length the kinematic stage estimated (method, uncertainty, field of view); an absurd one typed
// in is refused with a message naming the field and nothing is sent; a real one is stored as
// settings.focal_px and the studio reconstructs with it (shown as given); "Use estimate" goes back.
import { execFileSync } from 'node:child_process';
import path from 'node:path';
import { test, expect, openWorkspace, URL_ } from './fixtures';
import { api, putDoc, runJob, waitJob, ROOT, TEST_SETTINGS } from '../server.mjs';

const MAKE = `
import json, sys
from physmotion.bench.synth import make_clip
det, _ = make_clip("walk", max_frames=16)
det.pop("camera")
json.dump(det, sys.stdout)
`;

test('the focal length is shown, an absurd one is refused, a given one is used and can be undone', async ({ page }) => {
  const url = URL_();
  const det = JSON.parse(execFileSync(path.join(ROOT, '.venv/bin/python'), ['-c', MAKE], { cwd: ROOT, maxBuffer: 1 << 26 }).toString());
  expect(det.image_size).toEqual([1280, 720]);
  const pid = (await api(url, 'POST', '/api/projects', { name: 'focal length', detections: det })).json.id;
  await putDoc(url, pid, 'settings', { ...TEST_SETTINGS, window_frames: 8, overlap_frames: 3, popsize: 6, iterations: 3 });
  await runJob(url, pid, 'kinematic');
  await openWorkspace(page, pid, { loaded: ['kinematic'] });

  const info = page.getByTestId('camera-focal');
  await expect(info).toHaveText(/^fx \d+ px \(estimated: (vertical vanishing point|prior), ±\d+ px; \d+° diagonal FOV\)/);
  const estimated = await info.textContent();

  // an absurd focal length: refused in the studio, with the field named and the valid range; nothing sent
  const puts: string[] = [];
  page.on('request', (r) => { if (r.method() === 'PUT' && r.url().endsWith('/settings')) puts.push(r.postData() ?? ''); });
  const input = page.getByTestId('focal-px');
  await input.fill('5');
  await input.press('Enter');
  const camera = page.getByTestId('camera');
  const error = camera.getByTestId('error');
  await expect(error).toBeVisible();
  await expect(error).toHaveText('Focal length (focal_px): 5 px gives a 179.2° diagonal field of view on this 1280×720 video, '
    + 'outside 5°–170°; give 65 to 16818 px');
  await expect(input).toHaveClass(/invalid/);
  await input.fill('200°');
  await page.getByTestId('focal-apply').click();
  await expect(error).toHaveText('Focal length (focal_px): a diagonal field of view of 200° is outside 5°–170°');
  expect(puts, 'no settings were sent').toEqual([]);
  expect((await api(url, 'GET', `/api/projects/${pid}/settings`)).json.settings.focal_px).toBeUndefined();
  await expect(page.getByTestId('focal-estimate')).toBeDisabled(); // nothing given yet

  // a real one: stored as focal_px, the kinematic stage and the physics run again (no detection)
  await input.fill('1500');
  await expect(error).toHaveCount(0); // typing clears the message
  await page.getByTestId('focal-apply').click();
  await expect.poll(() => puts.length).toBe(1);
  expect(JSON.parse(puts[0]).focal_px).toBe(1500);
  // the request was seen leaving the page; the server stores it a moment later
  await expect.poll(async () => (await api(url, 'GET', `/api/projects/${pid}/settings`)).json.settings.focal_px).toBe(1500);
  let jobs = await until(url, pid, (js) => js.filter((j) => j.kind === 'physics').length === 1);
  expect(jobs.map((j) => j.kind)).toEqual(['kinematic', 'kinematic', 'physics']);
  for (const j of jobs) expect((await waitJob(url, pid, j.id)).state).toBe('done');
  await expect(info).toHaveText('fx 1500 px (given; 52° diagonal FOV)', { timeout: 60_000 });
  await expect(page.getByTestId('run-progress')).toHaveText('physics reconstruction done', { timeout: 60_000 });
  const cam = (await api(url, 'GET', `/api/projects/${pid}/result?summary=1`)).json.camera;
  expect(cam).toMatchObject({ fx: 1500, fy: 1500, estimated: false });
  await expect(input).toHaveValue('1500');

  // "Use estimate": focal_px removed, reconstructed with the estimate again
  await expect(page.getByTestId('focal-estimate')).toBeEnabled();
  await page.getByTestId('focal-estimate').click();
  await expect.poll(() => puts.length).toBe(2);
  expect('focal_px' in JSON.parse(puts[1])).toBe(false);
  jobs = await until(url, pid, (js) => js.filter((j) => j.kind === 'physics').length === 2);
  for (const j of jobs) expect((await waitJob(url, pid, j.id)).state).toBe('done');
  await expect(info).toHaveText(estimated!, { timeout: 60_000 });
  await expect(input).toHaveValue('');
  await expect(page.getByTestId('focal-note')).toHaveText('');
  await expect(page.getByTestId('error')).toHaveCount(0);
});

/** The project's jobs once `ok` holds for them. */
async function until(url: string, pid: string, ok: (jobs: any[]) => boolean): Promise<any[]> {
  let jobs: any[] = [];
  await expect.poll(async () => {
    jobs = (await api(url, 'GET', `/api/projects/${pid}/jobs`)).json.jobs;
    return ok(jobs);
  }, { timeout: 30_000 }).toBe(true);
  return jobs;
}
