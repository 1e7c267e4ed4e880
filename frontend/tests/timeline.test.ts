import { describe, expect, it } from 'vitest';
import { frameAtTime, seekTime, frameTime, formatTime, setLoop, nextFrame, frameAtX, xAtFrame, windowStates, clampFrame } from '../src/timeline-math';

describe('time <-> frame', () => {
  it('maps presentation times and seek times back to their frame, at common rates', () => {
    for (const fps of [24, 25, 29.97, 30, 59.94, 60]) {
      for (let i = 0; i < 3000; i += 7) {
        expect(frameAtTime(frameTime(i, fps), fps, 3000)).toBe(i);
        expect(frameAtTime(seekTime(i, fps), fps, 3000)).toBe(i);
        // a decoder reporting a timestamp a hair early (timebase rounding) is still frame i
        expect(frameAtTime(frameTime(i, fps) - 1e-6, fps, 3000)).toBe(i);
      }
    }
  });
  it('clamps to the clip', () => {
    expect(frameAtTime(-1, 30, 100)).toBe(0);
    expect(frameAtTime(1000, 30, 100)).toBe(99);
    expect(clampFrame(3.7, 10)).toBe(3);
  });
  it('formats m:ss.mmm', () => {
    expect(formatTime(0)).toBe('0:00.000');
    expect(formatTime(61.2345)).toBe('1:01.235');
    expect(formatTime(frameTime(45, 30))).toBe('0:01.500');
  });
});

describe('loop ranges', () => {
  it('sets start and end, keeping the other end when still valid', () => {
    let r = setLoop(null, 'start', 10, 100);
    expect(r).toEqual({ start: 10, end: 99 });
    r = setLoop(r, 'end', 40, 100);
    expect(r).toEqual({ start: 10, end: 40 });
    r = setLoop(r, 'start', 50, 100); // past the end: the end moves to the clip's end
    expect(r).toEqual({ start: 50, end: 99 });
    r = setLoop(r, 'end', 20, 100); // before the start: the start moves to 0
    expect(r).toEqual({ start: 0, end: 20 });
  });
  it('playback wraps inside the loop', () => {
    const loop = { start: 10, end: 12 };
    expect(nextFrame(12, 1, 100, loop)).toBe(10);
    expect(nextFrame(10, -1, 100, loop)).toBe(12);
    expect(nextFrame(99, 1, 100, null)).toBe(0);
  });
});

describe('scrubbing and windows', () => {
  it('x <-> frame round trip', () => {
    for (const f of [0, 1, 50, 99]) expect(frameAtX(xAtFrame(f, 640, 100), 640, 100)).toBe(f);
    expect(frameAtX(-5, 640, 100)).toBe(0);
    expect(frameAtX(700, 640, 100)).toBe(99);
  });
  it('window states', () => {
    const plan = [{ start: 0, end: 16 }, { start: 10, end: 26 }, { start: 20, end: 36 }];
    const s = windowStates(plan, new Set([0]), 1, true).map((w) => w.state);
    expect(s).toEqual(['done', 'running', 'pending']);
    expect(windowStates(plan, new Set([0]), 1, false).map((w) => w.state)).toEqual(['done', 'pending', 'pending']);
  });
});
