// Gaps with no person on the timeline, and the trim: a project from synthetic detections that lose
// the person twice (a short gap, bridged, and a long one that cuts the video in two pieces) shows
// both as bands, marked bridged / cutting once the kinematic stage has run, with the pieces' edges;
// "Trim to loop" stores the loop range as the frames to reconstruct and the next Reconstruct uses it.
import { execFileSync } from 'node:child_process';
import path from 'node:path';
import { test, expect, openWorkspace, studio } from './fixtures';
import { URL_ } from './fixtures';
import { api, putDoc, runJob, waitJob, ROOT, TEST_SETTINGS } from '../server.mjs';

const MAKE = `
import json, sys
from physmotion.bench.synth import make_clip
det, _ = make_clip("walk", max_frames=38)
for t in list(range(5, 8)) + list(range(14, 24)):
    for kp in det["frames"][t]["keypoints"]:
        kp[2] = 0.0
json.dump(det, sys.stdout)
`;

test('gaps and pieces on the timeline; trim to the loop range and reconstruct it', async ({ page }) => {
  const url = URL_();
  const det = JSON.parse(execFileSync(path.join(ROOT, '.venv/bin/python'), ['-c', MAKE], { cwd: ROOT, maxBuffer: 1 << 26 }).toString());
  const pid = (await api(url, 'POST', '/api/projects', { name: 'gaps', detections: det })).json.id;
  await putDoc(url, pid, 'settings', { ...TEST_SETTINGS, window_frames: 8, overlap_frames: 2, max_gap_s: 0.2 });

  // before any result: the detections' gaps, not yet classified
  await openWorkspace(page, pid);
  const bands = page.getByTestId('gap-band');
  await expect(bands).toHaveCount(2);
  expect(await bands.evaluateAll((els) => els.map((e) => [e.dataset.first, e.dataset.last, e.dataset.bridged])))
    .toEqual([['5', '7', 'unknown'], ['14', '23', 'unknown']]);
  await expect(page.getByTestId('piece-edge')).toHaveCount(0);

  // after the kinematic stage: bridged / cutting, and the two pieces' edges
  await runJob(url, pid, 'kinematic');
  await openWorkspace(page, pid, { loaded: ['kinematic'] });
  await expect(bands.first()).toHaveAttribute('data-bridged', 'true');
  await expect(bands.nth(1)).toHaveAttribute('data-bridged', 'false');
  await expect(bands.nth(1)).toHaveAttribute('title', /frames 14–23 .*cuts the video/);
  const edges = page.getByTestId('piece-edge');
  await expect(edges).toHaveCount(4);
  expect(await edges.evaluateAll((els) => els.map((e) => Number(e.dataset.frame)))).toEqual([0, 13, 24, 37]);
  // a frame in the long gap has no kinematic pose; one in the bridged gap has
  await studio(page, (s) => s.seek(18));
  expect(await studio(page, (s) => s.pose3d('kinematic'))).toBeNull();
  await studio(page, (s) => s.seek(6));
  expect(await studio(page, (s) => s.pose3d('kinematic'))).not.toBeNull();

  // trim to the loop range 2..12 (inside the first piece)
  const trimBtn = page.getByTestId('trim-to-loop');
  await expect(trimBtn).toBeDisabled(); // no loop range yet
  await studio(page, (s) => s.seek(2));
  await page.keyboard.press('[');
  await studio(page, (s) => s.seek(12));
  await page.keyboard.press(']');
  await expect(trimBtn).toBeEnabled();
  await trimBtn.click();
  await expect(page.getByTestId('trim-text')).toHaveText('trim 2–12');
  await expect(page.getByTestId('trim-out')).toHaveCount(2);
  expect((await api(url, 'GET', `/api/projects/${pid}/settings`)).json.settings.trim).toEqual([2, 12]);

  // Reconstruct runs the kinematic stage again for the trim, then the physics over frames 2..12 only
  await page.getByTestId('reconstruct').click();
  await expect.poll(async () => {
    const { jobs } = (await api(url, 'GET', `/api/projects/${pid}/jobs`)).json;
    return jobs.filter((j: any) => j.kind === 'physics').length;
  }, { timeout: 30_000 }).toBe(1);
  const { jobs } = (await api(url, 'GET', `/api/projects/${pid}/jobs`)).json;
  expect(jobs.filter((j: any) => j.kind === 'kinematic').length).toBe(2);
  const phys = jobs.find((j: any) => j.kind === 'physics');
  expect((await waitJob(url, pid, phys.id)).state).toBe('done');
  const result = (await api(url, 'GET', `/api/projects/${pid}/result?summary=1`)).json;
  expect(result.coverage.trim).toEqual([2, 12]);
  expect(result.tracks.physics.frames[0]).toBe(2);
  expect(result.tracks.physics.frames.at(-1)).toBe(12);
  await expect(page.getByTestId('run-progress')).toHaveText('physics reconstruction done', { timeout: 60_000 });

  // back to the whole video
  await page.getByTestId('trim-clear').click();
  await expect(page.getByTestId('trim-text')).toHaveText('');
  await expect(page.getByTestId('trim-out')).toHaveCount(0);
  expect((await api(url, 'GET', `/api/projects/${pid}/settings`)).json.settings.trim).toBeUndefined();
});
