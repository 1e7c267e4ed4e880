// The scene editor on the prepared sample: change the friction and replay (the replayed motion
// differs), move the ground, add and delete a box; every edit is saved to the server and undoable.
import { api, getDoc, putDoc, trackArray } from '../server.mjs';
import { test, expect, URL_, openWorkspace, studio } from './fixtures';

test.afterEach(async ({ page, prepared }) => {
  // leave the shared project's scene as it was (the default hard floor), once the page is gone
  await page.close();
  await putDoc(URL_(), prepared.pid, 'scene', {});
  await putDoc(URL_(), prepared.pid, 'body', { height_m: null, mass_kg: null });
});

/** largest joint distance between two (T, J, 3) tracks over their common frames, metres */
function maxDiff(a: { data: Float32Array }, b: { data: Float32Array }) {
  let m = 0;
  for (let i = 0; i < Math.min(a.data.length, b.data.length); i++) m = Math.max(m, Math.abs(a.data[i] - b.data[i]));
  return m;
}

test('change the friction, then Replay: the scene is saved and the replayed motion differs', async ({ page, prepared }) => {
  const { pid, nFrames } = prepared;
  await openWorkspace(page, pid, { loaded: ['kinematic', 'physics'] });
  const save = page.getByTestId('save-state');
  const replay = page.getByTestId('replay');
  await expect(replay).toBeEnabled();
  const phys = await trackArray(URL_(), pid, 'physics', 'joints_world');

  // a replay under the unchanged scene reproduces the physics track
  await replay.click();
  await expect(page.getByText(/replayed under scene v\d+/)).toBeVisible({ timeout: 60_000 });
  const same = await trackArray(URL_(), pid, 'replay', 'joints_world');
  expect(same.shape).toEqual(phys.shape);
  const base = maxDiff(same, phys);

  // ice: friction 0.05
  const friction = page.getByTestId('friction');
  await expect(friction).toHaveValue('0.9');
  await friction.fill('0.05');
  await friction.press('Enter');
  await friction.blur();
  await expect(save).toHaveText('saved');
  await expect(page.getByTestId('scene-preset')).toHaveValue('');
  expect((await getDoc(URL_(), pid, 'scene')).scene.ground.lateral_friction).toBe(0.05);

  await replay.click();
  await expect.poll(async () => (await trackArray(URL_(), pid, 'replay', 'joints_world').catch(() => same)).data !== same.data
    && maxDiff(await trackArray(URL_(), pid, 'replay', 'joints_world'), same) > 0, { timeout: 60_000 }).toBe(true);
  const ice = await trackArray(URL_(), pid, 'replay', 'joints_world');
  const diff = maxDiff(ice, phys);
  console.log(`replay vs physics: unchanged scene ${(base * 1000).toFixed(2)} mm, friction 0.05 ${(diff * 1000).toFixed(1)} mm (largest joint difference)`);
  expect(diff).toBeGreaterThan(0.01);
  expect(diff).toBeGreaterThan(10 * base + 1e-4);
  // the 3d body shows the replay
  const f = nFrames - 5;
  await page.evaluate((fr) => (window as any).__studio.seek(fr), f);
  const J = ice.shape[1];
  const drawn: number[][] = await page.evaluate(() => (window as any).__studio.pose3d('physics'));
  let err = 0;
  for (let j = 0; j < J; j++) for (let c = 0; c < 3; c++) err = Math.max(err, Math.abs(drawn[j][c] - ice.data[(f - ice.frames[0]) * J * 3 + j * 3 + c]));
  expect(err).toBeLessThan(1e-5);

  // the preset puts it back
  await page.getByTestId('scene-preset').selectOption('hard-floor');
  await expect(friction).toHaveValue('0.9');
  await expect(save).toHaveText('saved');
  expect((await getDoc(URL_(), pid, 'scene')).scene.ground.lateral_friction).toBe(0.9);
});

test('move the ground: the height is saved to the server, Ctrl+Z and Ctrl+Shift+Z undo and redo it', async ({ page, prepared }) => {
  const { pid } = prepared;
  await openWorkspace(page, pid, { loaded: ['kinematic'] });
  const v0 = (await getDoc(URL_(), pid, 'scene')).version;
  const height = page.getByTestId('ground-height');
  const save = page.getByTestId('save-state');
  await height.fill('0.12');
  await height.press('Enter');
  await height.blur();
  await expect(save).toHaveText('saved');
  const sc = await getDoc(URL_(), pid, 'scene');
  expect(sc.version).toBeGreaterThan(v0);
  expect(sc.scene.ground.height_m).toBe(0.12);
  await page.getByTestId('ground-tilt-x').fill('5');
  await page.getByTestId('ground-tilt-x').press('Enter');
  await page.getByTestId('ground-tilt-x').blur();
  await expect(save).toHaveText('saved');
  await expect.poll(async () => (await getDoc(URL_(), pid, 'scene')).scene.ground?.tilt_deg).toEqual([5, 0]);

  await page.keyboard.press('Control+z');
  await expect(page.getByTestId('ground-tilt-x')).toHaveValue('0');
  await page.keyboard.press('Control+z');
  await expect(height).toHaveValue('0');
  await expect(save).toHaveText('saved');
  await expect.poll(async () => (await getDoc(URL_(), pid, 'scene')).scene.ground?.height_m ?? 0).toBe(0);
  await page.keyboard.press('Control+Shift+z');
  await expect(height).toHaveValue('0.12');
  await expect.poll(async () => (await getDoc(URL_(), pid, 'scene')).scene.ground?.height_m).toBe(0.12);
  await expect(page.getByTestId('undo')).toBeEnabled();
  // out of range: the server's error in plain words next to the field, nothing saved
  await height.fill('5');
  await height.press('Enter');
  await height.blur();
  await expect(save).toHaveText('not saved');
  const alert = page.getByRole('alert').filter({ hasText: /height_m/ });
  await expect(alert).toBeVisible();
  expect((await getDoc(URL_(), pid, 'scene')).scene.ground.height_m).toBe(0.12);
});

test('add a box: it is listed, saved to the server, and can be deleted; a chair is made of boxes', async ({ page, prepared }) => {
  const { pid } = prepared;
  await openWorkspace(page, pid, { loaded: ['kinematic'] });
  const items = page.getByTestId('obstacle-item');
  await expect(items).toHaveCount(0);
  await page.getByTestId('add-box').click();
  await expect(items).toHaveCount(1);
  await expect(page.getByTestId('save-state')).toHaveText('saved');
  await expect.poll(async () => (await getDoc(URL_(), pid, 'scene')).scene.obstacles?.length ?? 0).toBe(1);
  const box = (await getDoc(URL_(), pid, 'scene')).scene.obstacles[0];
  expect(box.type).toBe('box');
  expect(box.half_extents_m.every((v: number) => v > 0)).toBe(true);
  // the box rests on the ground (world +y up): its bottom at y = 0
  expect(box.center_m[1] - box.half_extents_m[1]).toBeCloseTo(0, 3);

  await page.getByTestId('add-chair').click();
  await expect(items).toHaveCount(7);
  await expect(page.getByTestId('save-state')).toHaveText('saved');
  await expect.poll(async () => (await getDoc(URL_(), pid, 'scene')).scene.obstacles?.length ?? 0).toBe(7);

  await items.first().getByTestId('obstacle-delete').click();
  await expect(items).toHaveCount(6);
  await expect(page.getByTestId('save-state')).toHaveText('saved');
  await expect.poll(async () => (await getDoc(URL_(), pid, 'scene')).scene.obstacles.map((o: any) => o.name)).not.toContain(box.name);
  // the replay takes the obstacles (a PUT scene with boxes is accepted by the simulation)
  await page.getByTestId('replay').click();
  await expect(page.getByText(/replayed under scene v\d+/)).toBeVisible({ timeout: 60_000 });
});

test('body height and mass are saved to the server; the ground gizmo toggles', async ({ page, prepared }) => {
  const { pid } = prepared;
  await openWorkspace(page, pid, { loaded: ['kinematic'] });
  await expect(page.getByTestId('body-height')).toHaveAttribute('placeholder', /estimated/);
  await page.getByTestId('body-height').fill('1.8');
  await page.getByTestId('body-height').press('Enter');
  await page.getByTestId('body-mass').fill('75');
  await page.getByTestId('body-mass').press('Enter');
  await page.getByTestId('body-mass').blur();
  await expect(page.getByTestId('save-state')).toHaveText('saved');
  await expect.poll(async () => (await getDoc(URL_(), pid, 'body')).body).toEqual({ height_m: 1.8, mass_kg: 75 });
  await page.getByTestId('undo').click();
  await page.getByTestId('undo').click();
  await expect(page.getByTestId('save-state')).toHaveText('saved');
  await expect.poll(async () => (await getDoc(URL_(), pid, 'body')).body).toEqual({ height_m: null, mass_kg: null });
  await expect(page.getByTestId('redo')).toBeEnabled();

  const gizmo = page.getByTestId('ground-gizmo');
  await gizmo.click();
  await expect(gizmo).toHaveAttribute('aria-pressed', 'true');
  await gizmo.click();
  await expect(gizmo).toHaveAttribute('aria-pressed', 'false');
});
