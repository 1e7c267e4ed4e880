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

/** A frame range, inclusive (the result's `coverage` ranges). */
export interface Span { first: number; last: number }
/** A gap with no person: bridged (reconstructed through), cut (between pieces) or, before a result, unknown (null). */
export interface GapSpan extends Span { bridged: boolean | null }
/** Where a band over frames first..last sits on the timeline, in percent of its width. */
export interface Band { left: number; width: number }

/** Runs of frames whose flag is false (no person): from per-frame observed flags. */
export function unobservedRuns(observed: ArrayLike<boolean | number>): Span[] {
  const out: Span[] = [];
  for (let f = 0; f < observed.length; f++) {
    if (observed[f]) continue;
    const last = out[out.length - 1];
    if (last && last.last === f - 1) last.last = f;
    else out.push({ first: f, last: f });
  }
  return out;
}

/** Per-frame "a keypoint has a score" of detections stored as T*K*3 (x, y, score). */
export function observedFromDetections(det: Float32Array, K: number, T: number): Uint8Array {
  const out = new Uint8Array(T);
  for (let f = 0; f < T; f++) {
    for (let k = 0; k < K; k++) if (det[(f * K + k) * 3 + 2] > 0) { out[f] = 1; break; }
  }
  return out;
}

/** The band of frames first..last: each frame is a cell one frame wide centred on its tick (frame i at
 *  i / (N - 1) of the width, as the play head), clipped to the timeline. */
export function spanBand(span: Span, nFrames: number): Band {
  if (nFrames <= 1) return { left: 0, width: 100 };
  const step = 100 / (nFrames - 1);
  const a = Math.max(0, (span.first - 0.5) * step), b = Math.min(100, (span.last + 0.5) * step);
  return { left: a, width: Math.max(0, b - a) };
}

/** The stretches outside a trim range [first, last] (none without a trim). */
export function outsideTrim(trim: [number, number] | null | undefined, nFrames: number): Span[] {
  if (!trim || nFrames <= 0) return [];
  const out: Span[] = [];
  if (trim[0] > 0) out.push({ first: 0, last: trim[0] - 1 });
  if (trim[1] < nFrames - 1) out.push({ first: trim[1] + 1, last: nFrames - 1 });
  return out;
}

/** The text of a gap's tooltip. */
export function gapText(g: GapSpan, fps: number): string {
  const n = g.last - g.first + 1;
  const what = g.bridged === true ? 'bridged: reconstructed without image weight, the physics simulates it'
    : g.bridged === false ? 'too long to bridge: cuts the video, not reconstructed' : 'no person detected';
  return `frames ${g.first}–${g.last} (${n} frame${n === 1 ? '' : 's'}, ${(n / fps).toFixed(2)} s): ${what}`;
}
