// Pick the subject on the video: on the sample the detector follows the man in front; "pick
// subject" and a click on the woman standing at the left (on frame 30) start a detect job with
// that point, and the studio then marks her as the tracked person (the subject box over the video,
// the legend's subject line). Esc during a pick cancels it without touching the loop range.
import { api, runJob } from '../server.mjs';
import { test, expect, URL_, openWorkspace, studio } from './fixtures';

const IMAGE: [number, number] = [1080, 1920];
const WOMAN = { x: 70, y: 450 }; // video pixels: the woman at the left of the sample

/** Page coordinates of video pixel (x, y): the <video> is letterboxed (object-fit: contain). */
async function pagePoint(page: import('@playwright/test').Page, x: number, y: number) {
  const r = (await page.getByTestId('video').boundingBox())!;
  const scale = Math.min(r.width / IMAGE[0], r.height / IMAGE[1]);
  const ox = (r.width - IMAGE[0] * scale) / 2, oy = (r.height - IMAGE[1] * scale) / 2;
  return { x: Math.round(r.x + ox + x * scale), y: Math.round(r.y + oy + y * scale), scale };
}

test('a click on a person in the video makes the detector follow them, and the studio marks them', async ({ page }) => {
  const url = URL_();
  const pid = (await api(url, 'POST', '/api/projects', { sample: 'pose2sim', name: 'pick the subject' })).json.id;
  await runJob(url, pid, 'detect'); // no subject: the first person found (the man in front)
  await openWorkspace(page, pid);

  const status = page.getByTestId('subject-status');
  const marker = page.getByTestId('subject-marker');
  await expect(status).toHaveText('subject: the first person found');
  await expect(marker).toBeVisible();
  const man = (await marker.boundingBox())!;

  // Esc while picking cancels the pick and only that: the loop range stays; a second Esc clears it
  const loop = () => studio(page, (s) => s.studio.loop);
  await studio(page, (s) => s.seek(20));
  await page.keyboard.press('[');
  await studio(page, (s) => s.seek(40));
  await page.keyboard.press(']');
  expect(await loop()).toEqual({ start: 20, end: 40 });
  await page.getByTestId('pick-subject').click();
  await expect(page.getByTestId('pick-subject')).toHaveAttribute('aria-pressed', 'true');
  await page.keyboard.press('Escape');
  await expect(page.getByTestId('pick-subject')).toHaveAttribute('aria-pressed', 'false');
  await expect(status).toHaveText('subject: the first person found');
  expect(await loop(), 'Esc cancelling the pick leaves the loop range alone').toEqual({ start: 20, end: 40 });
  await page.keyboard.press('Escape');
  expect(await loop(), 'Esc outside a pick still clears the loop range').toBeNull();

  await page.evaluate(() => (window as any).__studio.seek(30));
  await page.getByTestId('pick-subject').click();
  await expect(page.getByTestId('pick-subject')).toHaveAttribute('aria-pressed', 'true');
  await expect(status).toContainText('click on the person to follow');

  const at = await pagePoint(page, WOMAN.x, WOMAN.y);
  expect(at.x < man.x || at.x > man.x + man.width, 'the woman is outside the man\'s box').toBe(true);
  const posted = page.waitForRequest((r) => r.method() === 'POST' && new URL(r.url()).pathname === `/api/projects/${pid}/jobs`);
  await page.mouse.click(at.x, at.y);
  const body = (await posted).postDataJSON();
  expect(body.kind).toBe('detect');
  expect(body.subject.frame).toBe(30);
  expect(Math.abs(body.subject.x - WOMAN.x)).toBeLessThanOrEqual(2);
  expect(Math.abs(body.subject.y - WOMAN.y)).toBeLessThanOrEqual(2);
  await expect(page.getByTestId('pick-subject')).toHaveAttribute('aria-pressed', 'false');

  // the job ran with that point: the detections say so and follow her
  await expect(status).toHaveText(`subject: the person at ${body.subject.x}, ${body.subject.y} on frame 30`, { timeout: 120_000 });
  const det = (await api(url, 'GET', `/api/projects/${pid}/detections`)).json;
  expect(det.source.subject).toMatchObject({ mode: 'point', point: [body.subject.x, body.subject.y], frame: 30 });
  const jobs = (await api(url, 'GET', `/api/projects/${pid}/jobs`)).json.jobs;
  expect(jobs.at(-1)).toMatchObject({ kind: 'detect', state: 'done', subject: body.subject });

  // the marker now frames her on the frame shown (the one picked on), around the clicked point
  expect(await studio(page, (s) => s.frame)).toBe(30);
  await expect(marker).toBeVisible();
  await expect(marker).toHaveAttribute('data-frame', '30');
  await expect.poll(async () => {
    const b = (await marker.boundingBox())!;
    return b.x <= at.x && at.x <= b.x + b.width && b.y <= at.y && at.y <= b.y + b.height && b.x + b.width < man.x + man.width / 2;
  }, { message: 'the subject box is around the picked woman, not the man' }).toBe(true);
  await expect(page.getByTestId('error')).toHaveCount(0);
});
