// In-browser landmark detection with @mediapipe/pose (BlazePose GHUM full, model_complexity=1,
// the same model as the server's detector). Its script, wasm and model files are copied into the
// build (scripts/copy-mediapipe.mjs) and served by our own server under the studio's base path:
// locateFile points there, nothing is fetched from elsewhere. Runs on a hidden <video> of its own,
// frame by frame, while the upload and the server's pipeline proceed.
import { apiUrl } from './api';
import type { Studio } from './state';
import { layoutPoints } from './skeleton';
import { seekTime } from './timeline-math';

/** Where the MediaPipe files are served: dist/mediapipe/ beside index.html. */
export function mediapipeBase(): string {
  return new URL('mediapipe/', document.baseURI).href;
}

let scriptPromise: Promise<any> | null = null;
function loadPoseScript(): Promise<any> {
  if ((window as any).Pose) return Promise.resolve((window as any).Pose);
  scriptPromise ??= new Promise((resolve, reject) => {
    const el = document.createElement('script');
    el.src = mediapipeBase() + 'pose.js';
    el.crossOrigin = 'anonymous';
    el.onload = () => ((window as any).Pose ? resolve((window as any).Pose) : reject(new Error('pose.js loaded but defines no Pose')));
    el.onerror = () => reject(new Error(`the detector's files are missing (${el.src}); build the studio with npm run build`));
    document.head.append(el);
  });
  return scriptPromise;
}

export class BrowserDetector {
  private video: HTMLVideoElement;
  private pose: any = null;
  private stopped = false;
  private emitTimer = 0;
  done = 0;

  constructor(private s: Studio) {
    this.video = document.createElement('video');
    this.video.muted = true;
    this.video.playsInline = true;
    this.video.preload = 'auto';
    this.video.crossOrigin = 'anonymous';
    this.video.src = apiUrl(`/api/projects/${s.projectId}/video`);
  }

  private status(text: string, short = text) {
    this.s.browserStatus = text;
    this.s.browserStatusShort = short;
    this.s.emit('browser');
  }

  running = false;

  /** Detect until the server's detections arrive (`all`: every frame, then compare with them). */
  async start(all = false) {
    if (this.running) return;
    this.running = true;
    this.stopped = false;
    try {
      const Pose = await loadPoseScript();
      if (this.stopped) return;
      const base = mediapipeBase();
      if (!this.pose) {
        this.pose = new Pose({ locateFile: (file: string) => base + file });
        this.pose.setOptions({ modelComplexity: 1, smoothLandmarks: true, enableSegmentation: false,
          minDetectionConfidence: 0.5, minTrackingConfidence: 0.5, selfieMode: false });
        this.pose.onResults((r: any) => { this.last = r; });
        await this.pose.initialize();
      }
      await new Promise<void>((res, rej) => {
        if (this.video.readyState >= 1) { res(); return; }
        this.video.addEventListener('loadedmetadata', () => res(), { once: true });
        this.video.addEventListener('error', () => rej(new Error('the video cannot be decoded by this browser')), { once: true });
      });
      const [W, H] = this.s.imageSize;
      // the model sees 256 px; a smaller copy of the frame saves most of the upload time
      const k = Math.min(1, 640 / Math.max(W, H));
      const small = document.createElement('canvas');
      small.width = Math.round(W * k);
      small.height = Math.round(H * k);
      const sctx = small.getContext('2d')!;
      const t0 = performance.now();
      const f0 = all ? 0 : this.done;
      for (let f = f0; f < this.s.nFrames && !this.stopped; f++) {
        // the server's detections (the same model) have arrived: the preview is no longer needed,
        // and the detector would only take the main thread from playback and scrubbing
        if (!all && this.s.detections && f > 0) {
          this.status(`browser detection: ${f} frames, stopped (the server's detections are here)`, `browser: ${f} frames`);
          return;
        }
        await this.seek(f);
        if (this.stopped) return;
        this.last = null;
        sctx.drawImage(this.video, 0, 0, small.width, small.height);
        await this.pose.send({ image: small });
        const lm = this.last?.poseLandmarks as { x: number; y: number; visibility?: number }[] | undefined;
        this.s.browserLandmarks[f] = lm ? lm.map((p) => [p.x * W, p.y * H, p.visibility ?? 1] as [number, number, number]) : null;
        this.done = Math.max(this.done, f + 1);
        if (f % 5 === 0 || f === this.s.nFrames - 1) this.status(`browser detection: frame ${f + 1} / ${this.s.nFrames}`, `browser ${f + 1}/${this.s.nFrames}`);
        this.scheduleEmit();
      }
      if (this.stopped) return;
      const ms = (performance.now() - t0) / Math.max(1, this.s.nFrames - f0);
      this.status(`browser detection: ${this.s.nFrames} frames, ${ms.toFixed(0)} ms a frame`, `browser: ${ms.toFixed(0)} ms/frame`);
      this.compare();
      if (!this.s.detections) { const off = this.s.on('detections', () => { this.compare(); off(); }); }
    } catch (e) {
      this.status(`browser detection unavailable: ${e instanceof Error ? e.message : String(e)}`, 'browser: unavailable');
    } finally {
      this.running = false;
    }
  }

  private last: any = null;

  /** Pixel disagreement between the browser's landmarks and the server's detections (same model). */
  compare() {
    const s = this.s;
    if (!s.detections || !s.detLayout) return;
    const server = layoutPoints(s.detLayout), mp = layoutPoints('mediapipe33');
    const pairs: [number, number][] = [];
    mp.forEach((name, i) => { const k = name ? server.indexOf(name) : -1; if (k >= 0) pairs.push([i, k]); });
    const d: number[] = [];
    for (let f = 0; f < s.nFrames; f++) {
      const b = s.browserLandmarks[f];
      if (!b) continue;
      for (const [i, k] of pairs) {
        const o = (f * s.detK + k) * 3;
        if (!(s.detections[o + 2] > 0.5) || !(b[i][2] > 0.5)) continue;
        d.push(Math.hypot(b[i][0] - s.detections[o], b[i][1] - s.detections[o + 1]));
      }
    }
    if (!d.length) return;
    d.sort((a, b) => a - b);
    s.browserDisagreement = { meanPx: d.reduce((a, b) => a + b, 0) / d.length, medianPx: d[Math.floor(d.length / 2)], n: d.length };
    s.emit('browser');
  }

  private scheduleEmit() {
    if (this.emitTimer) return;
    this.emitTimer = window.setTimeout(() => { this.emitTimer = 0; this.s.emit('browser'); }, 100);
  }

  private seek(f: number): Promise<void> {
    return new Promise((resolve) => {
      const t = seekTime(f, this.s.fps);
      const done = () => { this.video.removeEventListener('seeked', done); resolve(); };
      this.video.addEventListener('seeked', done);
      this.video.currentTime = t;
    });
  }

  dispose() {
    this.stopped = true;
    this.running = false;
    clearTimeout(this.emitTimer);
    try { this.pose?.close(); } catch { /* already closed */ }
    this.video.removeAttribute('src');
    this.video.load();
  }
}
