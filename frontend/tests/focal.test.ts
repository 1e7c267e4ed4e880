import { describe, expect, it } from 'vitest';
import { FOV_RANGE_DEG, checkFocal, focalOfFov, focalRange, focalText, fovDeg, parseFocal } from '../src/focal';

// The server's rule (backend/physmotion/server/pipeline.py check_focal, same numbers in its tests): on a
// 1280 x 720 video a given focal length must lie in 64.24..16818.29 px (170 and 5 degree diagonal views).
const W = 1280, H = 720;

describe('focal length and field of view', () => {
  it('reads the range from the settings schema', () => {
    expect(FOV_RANGE_DEG).toEqual([5, 170]);
  });
  it('converts between pixels and the diagonal field of view', () => {
    const d = Math.hypot(W, H);
    expect(fovDeg(d, W, H)).toBeCloseTo(53.13, 2); // the prior: fx = image diagonal
    expect(focalOfFov(fovDeg(1500, W, H), W, H)).toBeCloseTo(1500, 9);
    const [lo, hi] = focalRange(W, H);
    expect(lo).toBeCloseTo(64.2431, 3);
    expect(hi).toBeCloseTo(16818.2898, 3);
  });
  it('accepts what the server accepts and names the field for what it refuses', () => {
    for (const ok of [65, 1500, Math.hypot(W, H), 16818]) expect(checkFocal(ok, W, H)).toBeNull();
    for (const bad of [0, -1200, NaN, Infinity]) expect(checkFocal(bad, W, H)).toMatch(/^Focal length \(focal_px\): give a positive number/);
    expect(checkFocal(10, W, H)).toBe('Focal length (focal_px): 10 px gives a 178.4° diagonal field of view on this 1280×720 video, '
      + 'outside 5°–170°; give 65 to 16818 px');
    expect(checkFocal(64, W, H)).toContain('170.04° diagonal field of view');
    expect(checkFocal(16819, W, H)).toContain('4.9998° diagonal field of view'); // never reads as the bound
    expect(checkFocal(1e5, W, H)).toContain('0.8° diagonal field of view');
  });
  it('parses pixels or degrees', () => {
    expect(parseFocal(' 1500 ', W, H)).toEqual({ px: 1500 });
    expect(parseFocal('1500 px', W, H)).toEqual({ px: 1500 });
    expect(parseFocal('1.5e3', W, H)).toEqual({ px: 1500 });
    const sixty = parseFocal('60°', W, H);
    expect('px' in sixty && sixty.px).toBeCloseTo(focalOfFov(60, W, H), 1);
    expect(parseFocal('60 deg', W, H)).toEqual(sixty);
    expect(parseFocal('3°', W, H)).toEqual({ error: 'Focal length (focal_px): a diagonal field of view of 3° is outside 5°–170°' });
    expect(parseFocal('5', W, H)).toMatchObject({ error: expect.stringContaining('give 65 to 16818 px') });
    expect(parseFocal('-5', W, H)).toMatchObject({ error: expect.stringContaining('positive') });
    expect(parseFocal('wide', W, H)).toMatchObject({ error: expect.stringMatching(/^Focal length \(focal_px\): "wide" is not a number/) });
    expect(parseFocal('', W, H)).toMatchObject({ error: expect.stringContaining('focal_px') });
  });
  it('says how the focal length was found', () => {
    const S = [1080, 1920] as const; // the sample video (portrait)
    expect(focalText({ fx: 2203.4, estimated: true, focal: { method: 'vertical-vanishing-point', sd_px: 140.2, interval_px: [2070, 2350] } }, ...S))
      .toBe('fx 2203 px (estimated: vertical vanishing point, ±140 px; 53° diagonal FOV)');
    expect(focalText({ fx: 1500, estimated: false }, W, H)).toBe('fx 1500 px (given; 52° diagonal FOV)');
    expect(focalText({ fx: 1468.6, estimated: true, focal: { method: 'prior', sd_px: 700, reason: 'too few upright frames (3 of 40)' } }, W, H))
      .toBe('fx 1469 px (estimated: prior, ±700 px; 53° diagonal FOV) — too few upright frames (3 of 40)');
    expect(focalText({ fx: 1468.6, estimated: true }, W, H)).toBe('fx 1469 px (estimated; 53° diagonal FOV)');
  });
});
