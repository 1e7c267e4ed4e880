// Open the built-in sample from the start page: the server detects the landmarks and the studio
// draws them on the video (checked on the overlay canvas's pixels at the landmarks' positions);
// the in-browser MediaPipe detector (WASM, served by our own server) finds the same person.
import fs from 'node:fs';
import path from 'node:path';
import { api, ROOT } from '../server.mjs';
import { test, expect, URL_, waitStudio, studio } from './fixtures';
import { overlayInk, overlayPixels } from './overlay';

const skeleton = JSON.parse(fs.readFileSync(path.join(ROOT, 'shared/skeleton.json'), 'utf8'));
/** body point name of each keypoint of a layout (shared/skeleton.json) */
const points = (layout: string): (string | null)[] => skeleton.layouts[layout].map((e: [string, string | null]) => e[1]);

test('the sample opens with landmarks drawn on the video: the browser\'s at once, then the server\'s', async ({ page }) => {
  const external: string[] = [];
  page.on('request', (r) => { if (!/^(data|blob):/.test(r.url()) && !r.url().startsWith(URL_())) external.push(r.url()); });
  // hold the server's detections back until the browser has drawn its own (here the server's
  // detect job is faster than WASM on software WebGL, and the studio stops the browser's preview
  // once the server's landmarks are in)
  let release!: () => void;
  const held = new Promise<void>((r) => { release = r; });
  await page.route('**/api/projects/*/detections', async (route) => { await held; await route.continue(); });

  await page.goto('/');
  await expect(page.getByTestId('start-page')).toBeVisible();
  await page.getByTestId('sample-button').click();
  const ws = page.getByTestId('workspace');
  await expect(ws).toBeVisible();
  const pid = (await ws.getAttribute('data-project-id'))!;
  await waitStudio(page, pid);
  expect(await studio(page, (s) => [s.nFrames, s.fps])).toEqual([100, 60]);
  const imageSize: [number, number] = [1080, 1920];

  // 1. the in-browser MediaPipe (WASM, served by our server) finds the person of frame 0 and the
  //    overlay draws its landmarks (light blue, #7fd1ff) where they are
  await page.waitForFunction(() => (window as any).__studio.browserLandmarks[0] != null, null, { timeout: 150_000 });
  const b0: [number, number, number][] = await studio(page, (s) => s.browserLandmarks[0]);
  expect(b0.length).toBe(33);
  await page.evaluate(() => (window as any).__studio.seek(0));
  const bConf = b0.filter((k) => k[2] > 0.8).map((k) => [k[0], k[1]] as [number, number]);
  expect(bConf.length).toBeGreaterThan(15);
  await expect.poll(async () => {
    const px = await overlayPixels(page, imageSize, bConf);
    return px.filter((p) => p.a > 150 && p.b > 180 && p.g > 150 && p.r < 170).length / bConf.length;
  }, { timeout: 30_000, message: 'the browser\'s landmarks of frame 0 are drawn where they are' }).toBeGreaterThan(0.8);
  await expect(page.getByTestId('legend')).toContainText('detected in the browser');

  // 2. the server's detect job (it started by itself) has finished: its landmarks replace them (yellow, #f2c14e)
  await expect.poll(async () => (await api(URL_(), 'GET', `/api/projects/${pid}`)).json.has_detections, { timeout: 90_000 }).toBe(true);
  release();
  const det = (await api(URL_(), 'GET', `/api/projects/${pid}/detections`)).json;
  expect(det.image_size).toEqual(imageSize);
  const kp0: [number, number, number][] = det.frames[0].keypoints;
  const confident = kp0.filter((k) => k[2] > 0.8).map((k) => [k[0], k[1]] as [number, number]);
  expect(confident.length).toBeGreaterThan(15);
  await page.evaluate(() => (window as any).__studio.seek(0));
  await expect.poll(async () => {
    const px = await overlayPixels(page, imageSize, confident);
    return px.filter((p) => p.a > 150 && p.r > 180 && p.g > 130 && p.b < 140).length / confident.length;
  }, { timeout: 30_000, message: 'the server\'s confident landmarks of frame 0 are drawn where they are' }).toBeGreaterThan(0.8);
  // nothing is drawn far from the person (two corners of the image)
  const corner = await overlayPixels(page, imageSize, [[15, 15], [imageSize[0] - 15, imageSize[1] - 15]], 4);
  expect(corner.map((p) => p.a)).toEqual([0, 0]);
  expect(await studio(page, (s) => s.overlayFrame)).toBe(0);

  // the toggle hides them and shows them again
  const ink = await overlayInk(page);
  expect(ink).toBeGreaterThan(200);
  await page.getByTestId('toggle-detected').uncheck();
  await expect.poll(() => overlayInk(page)).toBeLessThan(ink / 10);
  await page.getByTestId('toggle-detected').check();
  await expect.poll(() => overlayInk(page)).toBeGreaterThan(ink / 2);

  // 3. the two detectors (the same model) agree on frame 0
  const server = points(det.layout), browser = points('mediapipe33');
  const d: number[] = [];
  browser.forEach((name, i) => {
    const k = name ? server.indexOf(name) : -1;
    if (k >= 0 && kp0[k][2] > 0.8 && b0[i][2] > 0.8) d.push(Math.hypot(b0[i][0] - kp0[k][0], b0[i][1] - kp0[k][1]));
  });
  d.sort((a, b) => a - b);
  expect(d.length).toBeGreaterThan(10);
  const median = d[Math.floor(d.length / 2)];
  console.log(`frame 0: browser vs server landmarks, median ${median.toFixed(1)} px over ${d.length} points`);
  expect(median).toBeLessThan(20); // px on a 1080×1920 video: the same model on both sides
  expect(external, 'nothing is fetched from elsewhere').toEqual([]);
});
