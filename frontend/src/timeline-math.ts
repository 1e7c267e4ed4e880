// Frame arithmetic of the timeline: time <-> frame, loop ranges, window states. Pure functions.

/** The frame shown at media time t (a frame's presentation time is i / fps). Rounds to the nearest
 *  frame start with a small tolerance so that t = i / fps computed in floating point gives i. */
export function frameAtTime(t: number, fps: number, nFrames: number): number {
  if (!(fps > 0) || nFrames <= 0) return 0;
  const f = Math.floor(t * fps + 1e-3);
  return clampFrame(f, nFrames);
}

/** The time to seek to so that frame i is shown: the middle of its display interval, which no
 *  rounding in the decoder can push into a neighbour. */
export function seekTime(frame: number, fps: number): number {
  return (frame + 0.5) / fps;
}

/** The presentation time of frame i. */
export function frameTime(frame: number, fps: number): number {
  return frame / fps;
}

export function clampFrame(f: number, nFrames: number): number {
  if (nFrames <= 0) return 0;
  return Math.max(0, Math.min(nFrames - 1, Math.trunc(f)));
}

/** "m:ss.mmm" */
export function formatTime(t: number): string {
  const ms = Math.max(0, Math.round(t * 1000));
  const m = Math.floor(ms / 60000);
  const s = Math.floor((ms % 60000) / 1000);
  const r = ms % 1000;
  return `${m}:${String(s).padStart(2, '0')}.${String(r).padStart(3, '0')}`;
}

export interface LoopRange { start: number; end: number }

/** Set the loop start ('[') or end (']') at frame f; the other end is kept when still valid. */
export function setLoop(range: LoopRange | null, which: 'start' | 'end', f: number, nFrames: number): LoopRange {
  const last = Math.max(0, nFrames - 1);
  const cur = range ?? { start: 0, end: last };
  f = clampFrame(f, nFrames);
  if (which === 'start') return { start: f, end: cur.end >= f ? cur.end : last };
  return { start: cur.start <= f ? cur.start : 0, end: f };
}

/** The next frame in playback: wraps inside the loop range (or the whole clip). */
export function nextFrame(f: number, step: number, nFrames: number, loop: LoopRange | null): number {
  const lo = loop ? loop.start : 0;
  const hi = loop ? loop.end : nFrames - 1;
  let n = f + step;
  if (n > hi) n = lo;
  if (n < lo) n = hi;
  return clampFrame(n, nFrames);
}

/** Frame under the pointer at x inside a scrub area of the given width. */
export function frameAtX(x: number, width: number, nFrames: number): number {
  if (width <= 0 || nFrames <= 1) return 0;
  return clampFrame(Math.round((x / width) * (nFrames - 1)), nFrames);
}

export function xAtFrame(f: number, width: number, nFrames: number): number {
  return nFrames <= 1 ? 0 : (f / (nFrames - 1)) * width;
}

export type WindowState = 'pending' | 'running' | 'done';
export interface WindowInfo { window: number; start: number; end: number; keep_end?: number; state: WindowState }

/** Window states from the plan, the windows known finished, and the job's progress. */
export function windowStates(plan: { start: number; end: number; keep_end?: number }[], done: Set<number>,
  running: number | null, jobActive: boolean): WindowInfo[] {
  return plan.map((w, k) => ({
    window: k, start: w.start, end: w.end, keep_end: w.keep_end,
    state: done.has(k) ? 'done' : jobActive && running === k ? 'running' : 'pending',
  }));
}

/** Seconds left, as shown in the run progress. */
export function etaText(eta: number | null | undefined): string {
  if (eta == null || !isFinite(eta)) return '~?s left';
  return `~${Math.max(0, Math.round(eta))}s left`;
}
