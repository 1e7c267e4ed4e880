import { describe, expect, it } from 'vitest';
import { gapText, observedFromDetections, outsideTrim, spanBand, unobservedRuns } from '../src/timeline-math';
import { rowFrames } from '../src/tracks';

describe('timeline gap bands', () => {
  it('finds the runs of frames with no person', () => {
    const obs = [1, 1, 0, 0, 0, 1, 0, 1, 1, 0].map(Boolean);
    expect(unobservedRuns(obs)).toEqual([{ first: 2, last: 4 }, { first: 6, last: 6 }, { first: 9, last: 9 }]);
    expect(unobservedRuns([true, true])).toEqual([]);
  });
  it('reads them from detections (a frame is observed when any keypoint has a score)', () => {
    const T = 4, K = 2, det = new Float32Array(T * K * 3);
    det[(0 * K + 1) * 3 + 2] = 0.9; // frame 0: one keypoint seen
    det[(3 * K + 0) * 3 + 2] = 0.1; // frame 3
    expect([...observedFromDetections(det, K, T)]).toEqual([1, 0, 0, 1]);
    expect(unobservedRuns(observedFromDetections(det, K, T))).toEqual([{ first: 1, last: 2 }]);
  });
  it('places a band over whole frame cells, aligned with the play head, clipped to the timeline', () => {
    // 101 frames: frame i at i %, one frame is 1 % wide
    const b = spanBand({ first: 179 - 100, last: 187 - 100 }, 101);
    expect(b.left).toBeCloseTo(78.5);
    expect(b.width).toBeCloseTo(9);
    expect(spanBand({ first: 0, last: 3 }, 101)).toEqual({ left: 0, width: 3.5 });
    const end = spanBand({ first: 98, last: 100 }, 101);
    expect(end.left + end.width).toBeCloseTo(100);
    expect(spanBand({ first: 0, last: 0 }, 1)).toEqual({ left: 0, width: 100 });
  });
  it('the sports2d gap: frames 179-187 of 230 lie where the play head is at those frames', () => {
    const N = 230, b = spanBand({ first: 179, last: 187 }, N);
    const head = (f: number) => (f / (N - 1)) * 100;
    expect(b.left).toBeLessThan(head(179));
    expect(b.left + b.width).toBeGreaterThan(head(187));
    expect(b.left).toBeGreaterThan(head(178));
    expect(b.left + b.width).toBeLessThan(head(188));
  });
  it('dims what is outside the trim', () => {
    expect(outsideTrim([10, 20], 30)).toEqual([{ first: 0, last: 9 }, { first: 21, last: 29 }]);
    expect(outsideTrim([0, 29], 30)).toEqual([]);
    expect(outsideTrim(null, 30)).toEqual([]);
  });
  it('says what a gap is', () => {
    expect(gapText({ first: 179, last: 187, bridged: true }, 30)).toMatch(/^frames 179–187 \(9 frames, 0.30 s\): bridged/);
    expect(gapText({ first: 10, last: 209, bridged: false }, 30)).toMatch(/cuts the video/);
    expect(gapText({ first: 5, last: 5, bridged: null }, 30)).toMatch(/1 frame,.*no person detected/);
  });
});

describe('tracks in pieces', () => {
  it('maps each row of a track to its video frame from the runs', () => {
    expect([...rowFrames([[0, 2], [10, 11]], [0, 11], 5)]).toEqual([0, 1, 2, 10, 11]);
    expect([...rowFrames(undefined, [4, 6], 3)]).toEqual([4, 5, 6]); // older servers: one run
  });
});
