// Reviewing a reconstruction (the prepared sample: server detections, kinematic stage, a small
// physics run): scrubbing keeps video, overlay and 3d on one frame; the keyboard shortcuts;
// export BVH downloads a file that parses.
import fs from 'node:fs';
import { api, authHeaders, trackArray } from '../server.mjs';
import { test, expect, URL_, openWorkspace, studio } from './fixtures';

test('scrubbing the timeline: the video time, the overlay and the 3d pose show the same frame', async ({ page, prepared }) => {
  await openWorkspace(page, prepared.pid, { loaded: ['kinematic', 'physics'] });
  const { pid, nFrames } = prepared;
  const fps = await studio(page, (s) => s.fps);
  const phys = await trackArray(URL_(), pid, 'physics', 'joints_world');
  const kin = await trackArray(URL_(), pid, 'kinematic', 'joints_world');
  const J = phys.shape[1];
  const box = (await page.getByTestId('timeline').boundingBox())!;
  const xOf = (f: number) => box.x + (f / (nFrames - 1)) * box.width;

  const check = async (f: number) => {
    await expect.poll(() => studio(page, (s) => [s.frame, s.overlayFrame]), { message: `frame and overlay at ${f}` }).toEqual([f, f]);
    // the <video> shows frame f: its time lies inside frame f's display interval
    await expect.poll(() => studio(page, (s) => s.videoTime())).toBeGreaterThanOrEqual(f / fps);
    expect(await studio(page, (s) => s.videoTime())).toBeLessThan((f + 1) / fps);
    await expect(page.getByTestId('frame-counter')).toHaveText(`${f} / ${nFrames}`);
    const ms = Math.round((f / fps) * 1000);
    await expect(page.getByTestId('time-display')).toHaveText(`0:${String(Math.floor(ms / 1000)).padStart(2, '0')}.${String(ms % 1000).padStart(3, '0')}`);
    // the 3d view draws frame f of each track (the server's arrays)
    for (const [name, tr] of [['physics', phys], ['kinematic', kin]] as const) {
      await expect.poll(async () => {
        const p = await page.evaluate((t) => (window as any).__studio.pose3d(t), name);
        if (!p) return Infinity;
        let err = 0;
        for (let j = 0; j < J; j++) for (let c = 0; c < 3; c++) err = Math.max(err, Math.abs(p[j][c] - tr.data[(f - tr.frames[0]) * J * 3 + j * 3 + c]));
        return err;
      }, { message: `${name} pose of frame ${f}` }).toBeLessThan(1e-5);
    }
  };

  // a click
  await page.mouse.click(xOf(37), box.y + box.height / 2);
  await check(37);
  // a drag: press at 10, move to 80 in steps, release
  await page.mouse.move(xOf(10), box.y + box.height / 2);
  await page.mouse.down();
  for (let f = 10; f <= 80; f += 7) await page.mouse.move(xOf(f), box.y + box.height / 2);
  await page.mouse.move(xOf(80), box.y + box.height / 2);
  await page.mouse.up();
  await check(80);
  // the hook's seek resolves once all three show the frame
  await page.evaluate(() => (window as any).__studio.seek(63));
  expect(await studio(page, (s) => [s.frame, s.overlayFrame])).toEqual([63, 63]);
  await check(63);
  // the physics overlay is drawn too (green, #5ee0a0)
  const ink = await page.evaluate(() => {
    const c = document.querySelector('[data-testid=overlay]') as HTMLCanvasElement;
    const d = c.getContext('2d')!.getImageData(0, 0, c.width, c.height).data;
    let green = 0;
    for (let i = 0; i < d.length; i += 4) if (d[i + 3] > 100 && d[i + 1] > 180 && d[i] < 140) green++;
    return green;
  });
  expect(ink, 'green physics joints on the overlay').toBeGreaterThan(50);
});

test('keyboard: Space, arrows, Shift+arrows, Home/End, [ ] — and none of them while typing in a field', async ({ page, prepared }) => {
  await openWorkspace(page, prepared.pid, { loaded: ['kinematic'] });
  const N = prepared.nFrames;
  const frame = () => studio(page, (s) => s.frame);
  const counter = page.getByTestId('frame-counter');
  await page.locator('body').click({ position: { x: 5, y: 5 } }).catch(() => undefined);
  await page.keyboard.press('Home');
  await expect(counter).toHaveText(`0 / ${N}`);
  await page.keyboard.press('ArrowRight');
  await expect(counter).toHaveText(`1 / ${N}`);
  await page.keyboard.press('Shift+ArrowRight');
  await expect(counter).toHaveText(`11 / ${N}`);
  await page.keyboard.press('ArrowLeft');
  await expect(counter).toHaveText(`10 / ${N}`);
  await page.keyboard.press('Shift+ArrowLeft');
  await expect(counter).toHaveText(`0 / ${N}`);
  await page.keyboard.press('.');
  await page.keyboard.press('.');
  await page.keyboard.press(',');
  await expect(counter).toHaveText(`1 / ${N}`);
  await page.keyboard.press('End');
  await expect(counter).toHaveText(`${N - 1} / ${N}`);
  await expect.poll(() => studio(page, (s) => s.overlayFrame), { message: 'the overlay follows to the last frame' }).toBe(N - 1);
  await page.keyboard.press('Home');
  await expect(counter).toHaveText(`0 / ${N}`);

  // [ and ] set the loop range
  for (let i = 0; i < 2; i++) await page.keyboard.press('Shift+ArrowRight');
  await page.keyboard.press('[');
  for (let i = 0; i < 3; i++) await page.keyboard.press('Shift+ArrowRight');
  await page.keyboard.press(']');
  expect(await studio(page, (s) => s.studio.loop)).toEqual({ start: 20, end: 50 });
  await expect(page.getByTestId('optimize-range')).toBeEnabled();

  // Space plays (inside the loop), Space again pauses
  await page.keyboard.press('Space');
  await expect.poll(() => studio(page, (s) => s.studio.playing)).toBe(true);
  await expect.poll(frame, { timeout: 10_000 }).toBeGreaterThan(22);
  await page.keyboard.press('Space');
  await expect.poll(() => studio(page, (s) => s.studio.playing)).toBe(false);
  const f = await frame();
  expect(f).toBeGreaterThanOrEqual(20);
  expect(f).toBeLessThanOrEqual(50);
  await page.waitForTimeout(300);
  expect(await frame(), 'paused: the frame stays').toBe(f);

  // typing in a field: the keys edit the field, the timeline does not move
  const field = page.getByTestId('friction');
  await field.focus();
  for (const k of ['ArrowRight', 'Shift+ArrowRight', 'Home', 'End', 'Space', '[', ']', ',', '.']) await page.keyboard.press(k);
  expect(await frame()).toBe(f);
  expect(await studio(page, (s) => [s.studio.playing, s.studio.loop])).toEqual([false, { start: 20, end: 50 }]);
  await field.evaluate((el: HTMLInputElement) => el.blur());
  await page.keyboard.press('ArrowRight');
  await expect.poll(frame).toBe(f + 1);
});

test('export BVH: the download happens and parses (HIERARCHY, MOTION, one line a frame)', async ({ page, prepared }) => {
  await openWorkspace(page, prepared.pid, { loaded: ['kinematic'] });
  const link = page.getByTestId('export-bvh');
  await expect(link).toBeVisible();
  const [download] = await Promise.all([page.waitForEvent('download'), link.click()]);
  expect(download.suggestedFilename()).toMatch(/\.bvh$/);
  const file = await download.path();
  const text = (await import('node:fs')).readFileSync(file, 'utf8');
  const lines = text.split(/\r?\n/);
  expect(lines[0].trim()).toBe('HIERARCHY');
  expect(lines.some((l) => /^ROOT\s+\S+/.test(l.trim()))).toBe(true);
  const channels = lines.filter((l) => l.trim().startsWith('CHANNELS')).reduce((n, l) => n + Number(l.trim().split(/\s+/)[1]), 0);
  expect(channels).toBeGreaterThan(6);
  const m = lines.findIndex((l) => l.trim() === 'MOTION');
  expect(m).toBeGreaterThan(0);
  const frames = Number(lines[m + 1].match(/^Frames:\s*(\d+)/)?.[1]);
  expect(frames).toBe(prepared.nFrames);
  expect(lines[m + 2]).toMatch(/^Frame Time:\s*[0-9.]+/);
  const motion = lines.slice(m + 3).filter((l) => l.trim() !== '');
  expect(motion.length).toBe(frames);
  for (const l of motion) {
    const v = l.trim().split(/\s+/).map(Number);
    expect(v.length).toBe(channels);
    expect(v.every(Number.isFinite)).toBe(true);
  }
  // the same file as the API's
  const api_ = await fetch(`${URL_()}/api/projects/${prepared.pid}/export?format=bvh`, { headers: authHeaders(URL_()) });
  expect(await api_.text()).toBe(text);
});

test('transport buttons, the two 3d views, plots, metrics, GLB and CSV exports', async ({ page, prepared }) => {
  const { pid, nFrames } = prepared;
  await openWorkspace(page, pid, { loaded: ['kinematic', 'physics'] });
  const counter = page.getByTestId('frame-counter');
  await page.getByTestId('step-forward').click();
  await page.getByTestId('step-forward').click();
  await expect(counter).toHaveText(`2 / ${nFrames}`);
  await page.getByTestId('step-back').click();
  await expect(counter).toHaveText(`1 / ${nFrames}`);
  await page.getByTestId('speed').selectOption('0.5');
  await page.getByTestId('play').click();
  await expect.poll(() => studio(page, (s) => s.frame), { timeout: 10_000 }).toBeGreaterThan(3);
  await page.getByTestId('play').click();
  const f = await studio(page, (s) => s.frame);
  await page.waitForTimeout(300);
  expect(await studio(page, (s) => s.frame)).toBe(f);

  // through the camera: the three.js camera moves to the video camera (at the camera's origin,
  // the world's T_world_cam); orbit brings it back
  const orbit = await studio(page, (s) => s.cameraPose());
  await page.getByTestId('view-camera').click();
  await expect.poll(async () => JSON.stringify(await studio(page, (s) => s.cameraPose()))).not.toBe(JSON.stringify(orbit));
  const cam = await studio(page, (s) => s.cameraPose());
  const result = (await api(URL_(), 'GET', `/api/projects/${pid}/result?summary=1`)).json;
  if (result.T_world_cam) {
    const t = [result.T_world_cam[0][3], result.T_world_cam[1][3], result.T_world_cam[2][3]];
    expect(Math.hypot(cam.position[0] - t[0], cam.position[1] - t[1], cam.position[2] - t[2]), 'the 3d camera sits at the video camera').toBeLessThan(0.01);
  }
  await page.getByTestId('view-orbit').click();
  await expect.poll(async () => Math.hypot(...(await studio(page, (s) => s.cameraPose())).position.map((v: number, i: number) => v - cam.position[i]))).toBeGreaterThan(0.1);

  // plots (uPlot canvases) and the metrics table, kinematic and physics side by side
  await expect(page.getByTestId('plots').locator('canvas').first()).toBeVisible();
  const metrics = page.getByTestId('metrics');
  await expect(metrics).toContainText('kinematic');
  await expect(metrics).toContainText('physics');
  expect(await metrics.locator('tr').count()).toBeGreaterThan(3);
  const m = (await api(URL_(), 'GET', `/api/projects/${pid}/metrics`)).json;
  expect(m).toBeTruthy();

  // GLB: a binary glTF; CSV: a header and rows of joints
  for (const [fmt, check] of [
    ['glb', (b: Buffer) => { expect(b.subarray(0, 4).toString('latin1')).toBe('glTF'); expect(b.readUInt32LE(8)).toBe(b.length); }],
    ['csv', (b: Buffer) => { const rows = b.toString('utf8').trim().split(/\r?\n/); expect(rows.length).toBeGreaterThan(nFrames); expect(rows[0]).toMatch(/frame/i); }],
  ] as const) {
    const [dl] = await Promise.all([page.waitForEvent('download'), page.getByTestId(`export-${fmt}`).click()]);
    expect(dl.suggestedFilename()).toMatch(new RegExp(`\\.${fmt}$`));
    check(fs.readFileSync(await dl.path()));
  }
});
