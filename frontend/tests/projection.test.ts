import { describe, expect, it } from 'vitest';
import { projectCam, projectMany, letterbox, videoToCanvas, invertRigid, transformPoint } from '../src/projection';

// Values computed with backend/physmotion/physics/losses.py `project` (identity extrinsics):
//   project(np.array([[0.1,-0.2,2.0],[0.5,0.3,4.0],[0.0,0.0,0.0]]), np.eye(4), cam)
//   cam = {fx: 1000, fy: 1100, cx: 640, cy: 360}  ->  [[690, 250], [765, 442.5], [640, 360]]
const cam = { fx: 1000, fy: 1100, cx: 640, cy: 360 };

describe('pinhole projection', () => {
  it('matches losses.project, including the 1 mm depth clamp', () => {
    const out = new Float64Array(6);
    projectMany([0.1, -0.2, 2.0, 0.5, 0.3, 4.0, 0, 0, 0], 3, cam, out);
    expect(Array.from(out)).toEqual([690, 250, 765, 442.5, 640, 360]);
    const o = [0, 0];
    projectCam(1, 1, -5, cam, o); // behind the camera: z clamped to 1e-3 as in the back end
    expect(o).toEqual([1000 / 1e-3 + 640, 1100 / 1e-3 + 360]);
  });
  it('world -> camera via the inverse of T_world_cam', () => {
    const T = [[0, -1, 0, 1], [1, 0, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]];
    const Ti = invertRigid(T);
    const p = [0, 0, 0], q = [0, 0, 0];
    transformPoint(T, 0.3, -0.4, 2, p);
    transformPoint(Ti, p[0], p[1], p[2], q);
    q.forEach((v, i) => expect(v).toBeCloseTo([0.3, -0.4, 2][i], 12));
  });
});

describe('video pixels -> canvas (letterboxing)', () => {
  it('pillarboxes a portrait video in a landscape box', () => {
    const lb = letterbox(1080, 1920, 800, 600);
    expect(lb.scale).toBeCloseTo(600 / 1920);
    expect(lb.offsetY).toBe(0);
    expect(lb.offsetX).toBeCloseTo((800 - 1080 * (600 / 1920)) / 2);
    const o = [0, 0];
    videoToCanvas(lb, 1080, 1920, o);
    expect(o[0]).toBeCloseTo(800 - lb.offsetX);
    expect(o[1]).toBeCloseTo(600);
    videoToCanvas(lb, 540, 960, o);
    expect(o).toEqual([400, 300]);
  });
  it('letterboxes a landscape video in a tall box', () => {
    const lb = letterbox(1280, 720, 640, 720);
    expect(lb.scale).toBe(0.5);
    expect(lb.offsetX).toBe(0);
    expect(lb.offsetY).toBe((720 - 360) / 2);
  });
  it('degenerate sizes give an empty box', () => {
    expect(letterbox(0, 0, 100, 100).width).toBe(0);
  });
});
