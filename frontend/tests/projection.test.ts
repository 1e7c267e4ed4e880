import { describe, expect, it } from 'vitest';
import { projectCam, projectMany, letterbox, videoToCanvas, invertRigid, transformPoint, clickToVideo } from '../src/projection';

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

describe('a click on the shown video -> the video\'s pixel (the subject pick)', () => {
  it('undoes the scaling of a video shrunk to fit its box exactly', () => {
    // 1920x1080 shown at 960x540: every CSS pixel is two video pixels
    expect(clickToVideo(0, 0, 960, 540, 1920, 1080)).toEqual({ x: 0, y: 0 });
    expect(clickToVideo(480, 270, 960, 540, 1920, 1080)).toEqual({ x: 960, y: 540 });
    expect(clickToVideo(100.3, 49.8, 960, 540, 1920, 1080)).toEqual({ x: 201, y: 100 });
  });
  it('leaves out the bars left and right of a portrait video (pillarbox)', () => {
    // 1080x1920 in 800x600: scale 0.3125, the picture is 337.5 wide from x = 231.25
    expect(clickToVideo(231.25, 0, 800, 600, 1080, 1920)).toEqual({ x: 0, y: 0 });
    expect(clickToVideo(400, 300, 800, 600, 1080, 1920)).toEqual({ x: 540, y: 960 });
    expect(clickToVideo(231.25 + 70 * 0.3125, 450 * 0.3125, 800, 600, 1080, 1920)).toEqual({ x: 70, y: 450 });
    expect(clickToVideo(100, 300, 800, 600, 1080, 1920)).toBeNull(); // the left bar
    expect(clickToVideo(231, 300, 800, 600, 1080, 1920)).toBeNull(); // just left of the picture
    expect(clickToVideo(700, 300, 800, 600, 1080, 1920)).toBeNull(); // the right bar
  });
  it('leaves out the bars above and below a landscape video (letterbox)', () => {
    // 1280x720 in 640x720: scale 0.5, the picture is 360 high from y = 180
    expect(clickToVideo(320, 180, 640, 720, 1280, 720)).toEqual({ x: 640, y: 0 });
    expect(clickToVideo(320, 360, 640, 720, 1280, 720)).toEqual({ x: 640, y: 360 });
    expect(clickToVideo(320, 100, 640, 720, 1280, 720)).toBeNull(); // the top bar
    expect(clickToVideo(320, 179.9, 640, 720, 1280, 720)).toBeNull();
    expect(clickToVideo(320, 540, 640, 720, 1280, 720)).toBeNull(); // the bottom edge is off the picture
    expect(clickToVideo(320, 600, 640, 720, 1280, 720)).toBeNull(); // the bottom bar
  });
  it('the last row and column round to a pixel inside the video, never to its width or height', () => {
    // 1280x720 in 640x720: the click at 539.9 is video row 719.8, which rounds to 720 unless clamped
    expect(clickToVideo(639.9, 539.9, 640, 720, 1280, 720)).toEqual({ x: 1279, y: 719 });
  });
  it('rejects clicks outside the box and a video of no known size', () => {
    expect(clickToVideo(-1, 270, 960, 540, 1920, 1080)).toBeNull();
    expect(clickToVideo(480, -0.5, 960, 540, 1920, 1080)).toBeNull();
    expect(clickToVideo(960, 270, 960, 540, 1920, 1080)).toBeNull();
    expect(clickToVideo(480, 1000, 960, 540, 1920, 1080)).toBeNull();
    expect(clickToVideo(Number.NaN, 10, 960, 540, 1920, 1080)).toBeNull();
    expect(clickToVideo(10, 10, 960, 540, 0, 0)).toBeNull();
    expect(clickToVideo(10, 10, 0, 0, 1920, 1080)).toBeNull();
  });
});
