// Video panel: the <video> and a canvas overlay redrawn for each displayed frame
// (requestVideoFrameCallback): detected landmarks (opacity by score), kinematic and physics joints
// reprojected, skeleton lines, toggles and a legend. The overlay of frame i is drawn from the
// frame the video presents (metadata.mediaTime), never from a clock. "pick subject": a click on a
// person in the video starts a detect job that follows them; a box marks the followed person.
import { h } from './dom';
import { apiUrl } from './api';
import type { Studio, SubjectPick } from './state';
import { isActive } from './jobs';
import { clickToVideo, letterbox, projectCam, transformPoint, type Letterbox } from './projection';
import { edgesFor, layoutPoints, resultEdges } from './skeleton';
import { frameAtTime } from './timeline-math';

const COLORS = { detected: '#f2c14e', browser: '#7fd1ff', kinematic: '#8c9eff', physics: '#5ee0a0' };

export class VideoPanel {
  readonly el: HTMLElement;
  readonly video: HTMLVideoElement;
  readonly canvas: HTMLCanvasElement;
  private ctx: CanvasRenderingContext2D;
  private lb: Letterbox = letterbox(0, 0, 0, 0);
  private ro: ResizeObserver;
  private px = new Float64Array(2 * 64);
  private tmp = new Float64Array(3);
  private detEdges: [number, number][] = [];
  private browserEdges: [number, number][] = [];
  private jointEdges: [number, number][] = [];
  private rvfc = 0;
  private disposed = false;
  private off: (() => void)[] = [];

  constructor(private s: Studio) {
    this.video = h('video', { testid: 'video', class: 'video', muted: true, playsInline: true, preload: 'auto',
      crossOrigin: 'anonymous' }) as HTMLVideoElement;
    this.video.muted = true;
    this.canvas = h('canvas', { testid: 'overlay', class: 'overlay' }) as HTMLCanvasElement;
    this.ctx = this.canvas.getContext('2d')!;
    const toggle = (key: keyof Studio['toggles'], label: string, color: string) => {
      const cb = h('input', { type: 'checkbox', testid: `toggle-${key}`, checked: s.toggles[key] }) as HTMLInputElement;
      cb.addEventListener('change', () => { s.toggles[key] = cb.checked; s.emit('toggles'); });
      return h('label', { class: 'toggle' }, cb, h('span', { class: 'swatch', style: { background: color } }), label);
    };
    const legend = h('div', { class: 'legend', testid: 'legend' },
      toggle('detected', 'detected', COLORS.detected), toggle('kinematic', 'kinematic', COLORS.kinematic),
      toggle('physics', 'physics', COLORS.physics), toggle('skeleton', 'skeleton', '#aab'));
    this.legendNote = h('span', { class: 'legend-note dim' }, '');
    this.detStatus = h('span', { class: 'legend-status dim mono' }, '');
    this.compareBtn = h('button', { class: 'chip small', testid: 'compare-detectors', hidden: !s.hasVideo,
      title: 'Run the in-browser detector over every frame and measure how far it is from the server\'s detections (same model)',
      onclick: () => this.onCompare?.() }, 'compare') as HTMLButtonElement;
    this.pickBtn = h('button', { class: 'chip small', testid: 'pick-subject', hidden: !s.hasVideo,
      title: 'Click on the person to follow, on any frame: the server detects the landmarks again, following them through the video',
      onclick: () => this.setPicking(!this.picking) }, 'pick subject') as HTMLButtonElement;
    this.subjectStatus = h('span', { class: 'legend-status dim', testid: 'subject-status' }, '');
    legend.append(this.legendNote, h('span', { class: 'grow' }), this.detStatus, this.compareBtn);
    const subjectBar = h('div', { class: 'legend subject-bar', hidden: !s.hasVideo }, this.pickBtn, this.subjectStatus);
    this.marker = h('div', { class: 'subject-marker', testid: 'subject-marker', hidden: true }, h('span', {}, 'subject'));
    const stage = h('div', { class: 'video-stage' }, this.video, this.canvas, this.marker);
    this.stage = stage;
    stage.addEventListener('click', (e) => this.pickAt(e));
    // Esc while picking cancels the pick and nothing else: this listener (window, capture) runs
    // before the timeline's (document), which leaves a consumed key alone (Esc there clears the loop)
    const esc = (e: KeyboardEvent) => {
      if (e.key !== 'Escape' || !this.picking || e.defaultPrevented) return;
      e.preventDefault();
      this.setPicking(false);
    };
    window.addEventListener('keydown', esc, true);
    this.off.push(() => window.removeEventListener('keydown', esc, true));
    this.el = h('div', { class: 'panel video-panel' }, stage, legend, subjectBar);
    if (!s.hasVideo) {
      this.video.hidden = true;
      stage.classList.add('no-video');
      stage.append(h('div', { class: 'no-video-note dim' }, 'no video (made from a detections file)'));
    }
    this.ro = new ResizeObserver(() => this.resize());
    this.ro.observe(stage);
    this.video.addEventListener('loadedmetadata', () => { this.resize(); });
    this.video.addEventListener('seeked', () => {
      this.loopSeeking = false;
      // scrubbing: seeks are coalesced, one in flight; the latest target goes next
      if (this.queued >= 0 && this.queued !== frameAtTime(this.video.currentTime, s.fps, s.nFrames)) {
        const f = this.queued;
        this.queued = -1;
        this.video.currentTime = (f + 0.5) / s.fps;
        return;
      }
      this.queued = -1;
      this.seekPending = false;
      this.presented(this.video.currentTime);
    });
    this.off.push(s.on('toggles', () => this.draw(s.overlayFrame >= 0 ? s.overlayFrame : s.frame)),
      s.on('detections', () => { this.edges(); this.redraw(); }),
      s.on('tracks', () => this.redraw()), s.on('browser', () => { this.showStatus(); this.redraw(); }), s.on('result', () => this.redraw()),
      s.on('frame', () => { if (!s.hasVideo) this.draw(s.frame); }),
      s.on('detections', () => this.showSubject()), s.on('job', () => this.showSubject()));
    this.edges();
    if (s.hasVideo) {
      this.video.src = apiUrl(`/api/projects/${s.projectId}/video`);
      this.loop();
    }
  }

  legendNote: HTMLElement;
  detStatus: HTMLElement;
  subjectStatus: HTMLElement;
  pickBtn: HTMLButtonElement;
  private marker: HTMLElement;
  private stage: HTMLElement;
  private picking = false;
  /** the user clicked on a person: detect again following them */
  onPick: ((p: SubjectPick) => void) | null = null;
  compareBtn: HTMLButtonElement;
  onCompare: (() => void) | null = null;
  /** called after the video presented a frame (the 3d view's camera mode draws it behind) */
  onPresented: (() => void) | null = null;

  private showStatus() {
    const s = this.s, d = s.browserDisagreement;
    const full = s.browserStatus + (d ? ` · vs server ${d.meanPx.toFixed(1)} px mean, ${d.medianPx.toFixed(1)} px median` : '');
    const txt = d ? `vs server ${d.meanPx.toFixed(1)} px` : s.browserStatusShort;
    if (this.detStatus.textContent !== txt) this.detStatus.textContent = txt;
    if (this.detStatus.title !== full) this.detStatus.title = full;
  }

  private setPicking(on: boolean) {
    this.picking = on && !this.pickBtn.disabled;
    this.pickBtn.classList.toggle('on', this.picking);
    this.pickBtn.setAttribute('aria-pressed', String(this.picking));
    this.stage.classList.toggle('picking', this.picking);
    this.showSubject();
  }

  /** A click on the video in pick mode: its pixel of the upright video on the frame shown. */
  private pickAt(e: MouseEvent) {
    if (!this.picking) return;
    e.preventDefault();
    const r = this.canvas.getBoundingClientRect(), [W, H] = this.s.imageSize;
    const at = clickToVideo(e.clientX - r.left, e.clientY - r.top, r.width, r.height, W, H);
    if (!at) return; // on the letterbox's bars: still picking
    this.setPicking(false);
    this.onPick?.({ frame: this.s.frame, x: at.x, y: at.y });
  }

  /** The legend's line on the followed person, and whether a pick can start now. */
  private showSubject() {
    const s = this.s, sub = s.detSubject, p = s.pickedSubject;
    const busy = s.jobs.some((j) => isActive(j.state) && j.kind !== 'detect');
    this.pickBtn.disabled = busy;
    this.pickBtn.title = busy ? 'Wait for the running job (or cancel it) to pick another person'
      : 'Click on the person to follow, on any frame: the server detects the landmarks again, following them through the video';
    let txt: string;
    if (this.picking) txt = 'click on the person to follow (Esc: cancel)';
    else if (p) txt = `subject: picked at ${p.x}, ${p.y} on frame ${p.frame} · detecting…`;
    else if (!s.detections) txt = '';
    else if (!sub) txt = 'subject: as detected';
    else if (sub.mode === 'point' && sub.point) txt = `subject: the person at ${Math.round(sub.point[0])}, ${Math.round(sub.point[1])} on frame ${sub.frame}`;
    else if (sub.mode === 'box') txt = `subject: the person in the box on frame ${sub.frame}`;
    else txt = 'subject: the first person found';
    if (this.subjectStatus.textContent !== txt) this.subjectStatus.textContent = txt;
    this.subjectStatus.title = sub ? `${txt}${sub.locked === false ? ' (not locked: others are only reported)' : ' · other people are refused'}` : txt;
  }

  /** The box around the followed person's landmarks on frame f (hidden where they are not seen). */
  private placeMarker(f: number) {
    const s = this.s, kp = s.detections, K = s.detK, m = this.marker;
    let x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity;
    if (kp && s.toggles.detected && f >= 0 && f < s.nFrames) {
      for (let k = 0, o = f * K * 3; k < K; k++, o += 3) {
        if (!(kp[o + 2] > 0)) continue;
        x0 = Math.min(x0, kp[o]); y0 = Math.min(y0, kp[o + 1]); x1 = Math.max(x1, kp[o]); y1 = Math.max(y1, kp[o + 1]);
      }
    }
    if (!(x1 > x0 && y1 > y0)) { m.hidden = true; return; }
    const lb = this.lb, css = this.canvas.clientWidth / Math.max(1, this.canvas.width), pad = 0.06 * (y1 - y0);
    const left = (lb.offsetX + (x0 - pad) * lb.scale) * css, top = (lb.offsetY + (y0 - pad) * lb.scale) * css;
    Object.assign(m.style, { left: `${left}px`, top: `${top}px`, width: `${(x1 - x0 + 2 * pad) * lb.scale * css}px`,
      height: `${(y1 - y0 + 2 * pad) * lb.scale * css}px` });
    m.dataset.frame = String(f);
    m.hidden = false;
  }

  private edges() {
    this.detEdges = this.s.detLayout ? edgesFor(layoutPoints(this.s.detLayout)) : [];
    this.browserEdges = edgesFor(layoutPoints('mediapipe33'));
    this.jointEdges = resultEdges(this.s.jointNames.length ? this.s.jointNames : undefined);
  }

  private loop() {
    const v = this.video as any;
    if (typeof v.requestVideoFrameCallback !== 'function') return;
    const cb = (_now: number, meta: any) => {
      if (this.disposed) return;
      this.presented(meta.mediaTime);
      this.rvfc = v.requestVideoFrameCallback(cb);
    };
    this.rvfc = v.requestVideoFrameCallback(cb);
  }

  /** A frame was presented at media time t: the studio's frame follows the video. While a seek
   *  is pending, frames decoded on the way (not the target) are not drawn. */
  private presented(t: number) {
    const s = this.s;
    const f = frameAtTime(t, s.fps, s.nFrames);
    if (s.playing && s.loop && (f > s.loop.end || f < s.loop.start)) {
      // past the loop's end: back to its start once; frames decoded meanwhile are not shown
      if (!this.loopSeeking) { this.loopSeeking = true; this.video.currentTime = (s.loop.start + 0.5) / s.fps; }
      return;
    }
    s.videoFrame = f;
    if (this.seekPending && !s.playing) {
      if (f !== this.seekTarget) return;
      this.seekPending = false;
    }
    this.draw(f);
    this.onPresented?.();
    if (s.frame !== f && s.playing) {
      s.frame = f;
      s.emit('frame');
    }
  }

  seekPending = false;
  seekTarget = -1;
  private queued = -1;
  private loopSeeking = false;

  /** Show frame f: seek the video to the middle of its display interval. The overlay of f is
   *  drawn at once (scrubbing stays responsive) and again when the video presents f. */
  seek(f: number) {
    const s = this.s;
    if (!s.hasVideo) { s.videoFrame = f; this.draw(f); return; }
    const t = (f + 0.5) / s.fps;
    if (!s.playing) this.draw(f);
    if (this.video.seeking && this.seekPending) {
      this.seekTarget = f;
      this.queued = f; // issued when the seek in flight is done
    } else if (Math.abs(this.video.currentTime - t) > 1e-6) {
      this.seekPending = true;
      this.seekTarget = f;
      this.queued = -1;
      this.video.currentTime = t;
    } else {
      this.seekPending = false;
      s.videoFrame = f;
    }
  }

  redraw() { this.draw(this.s.overlayFrame >= 0 ? this.s.overlayFrame : this.s.frame); }

  private resize() {
    const r = this.canvas.parentElement!.getBoundingClientRect();
    const dpr = Math.min(2, window.devicePixelRatio || 1);
    this.canvas.width = Math.max(1, Math.round(r.width * dpr));
    this.canvas.height = Math.max(1, Math.round(r.height * dpr));
    const [W, H] = this.s.imageSize;
    this.lb = letterbox(W, H, this.canvas.width, this.canvas.height);
    this.redraw();
  }

  /** Draw the overlay of frame f. */
  draw(f: number) {
    const s = this.s, ctx = this.ctx;
    ctx.clearRect(0, 0, this.canvas.width, this.canvas.height);
    s.overlayFrame = f;
    if (f < 0 || f >= s.nFrames) return;
    if (!s.hasVideo) { // the image's outline stands in for the missing video
      ctx.strokeStyle = '#2a2f3a';
      ctx.lineWidth = 1;
      ctx.strokeRect(this.lb.offsetX + 0.5, this.lb.offsetY + 0.5, this.lb.width - 1, this.lb.height - 1);
    }
    const dpr = Math.min(2, window.devicePixelRatio || 1);
    const r = 3.5 * dpr, lw = 2 * dpr;
    let note = '';
    if (s.toggles.detected) {
      if (s.detections) {
        this.drawKeypoints(s.detections, f * s.detK * 3, s.detK, this.detEdges, COLORS.detected, r, lw);
      } else if (s.browserLandmarks[f]) {
        const lm = s.browserLandmarks[f]!;
        const n = lm.length;
        const buf = this.browserBuf.length >= n * 3 ? this.browserBuf : (this.browserBuf = new Float32Array(n * 3));
        for (let i = 0; i < n; i++) { buf[3 * i] = lm[i][0]; buf[3 * i + 1] = lm[i][1]; buf[3 * i + 2] = lm[i][2]; }
        this.drawKeypoints(buf, 0, n, this.browserEdges, COLORS.browser, r, lw);
        note = 'detected in the browser';
      }
    }
    if (s.camera && s.T_cam_world) {
      const kin = s.tracks.kinematic;
      if (s.toggles.kinematic && kin?.have[f]) this.drawJoints(kin.jointsWorld, f * kin.J * 3, kin.J, COLORS.kinematic, r * 0.8, lw, true);
      const phys = s.physicsTrack();
      if (s.toggles.physics && phys?.have[f]) this.drawJoints(phys.jointsWorld, f * phys.J * 3, phys.J, COLORS.physics, r * 0.8, lw, false);
    }
    if (this.legendNote.textContent !== note) this.legendNote.textContent = note;
    this.placeMarker(f);
  }

  private browserBuf = new Float32Array(33 * 3);

  private drawKeypoints(kp: Float32Array, o: number, n: number, edges: [number, number][], color: string, r: number, lw: number) {
    const ctx = this.ctx, lb = this.lb, px = this.px;
    for (let i = 0; i < n && i < 64; i++) {
      px[2 * i] = lb.offsetX + kp[o + 3 * i] * lb.scale;
      px[2 * i + 1] = lb.offsetY + kp[o + 3 * i + 1] * lb.scale;
    }
    ctx.strokeStyle = color;
    ctx.lineWidth = lw;
    if (this.s.toggles.skeleton) {
      for (const [a, b] of edges) {
        const sa = kp[o + 3 * a + 2], sb = kp[o + 3 * b + 2];
        if (sa <= 0 || sb <= 0) continue;
        ctx.globalAlpha = 0.25 + 0.6 * Math.min(sa, sb);
        ctx.beginPath();
        ctx.moveTo(px[2 * a], px[2 * a + 1]);
        ctx.lineTo(px[2 * b], px[2 * b + 1]);
        ctx.stroke();
      }
    }
    ctx.fillStyle = color;
    for (let i = 0; i < n && i < 64; i++) {
      const sc = kp[o + 3 * i + 2];
      if (!(sc > 0)) continue;
      ctx.globalAlpha = 0.15 + 0.85 * Math.min(1, sc);
      ctx.beginPath();
      ctx.arc(px[2 * i], px[2 * i + 1], r, 0, Math.PI * 2);
      ctx.fill();
    }
    ctx.globalAlpha = 1;
  }

  private drawJoints(jw: Float32Array, o: number, J: number, color: string, r: number, lw: number, hollow: boolean) {
    const s = this.s, ctx = this.ctx, lb = this.lb, px = this.px, t = this.tmp, T = s.T_cam_world!, cam = s.camera!;
    for (let j = 0; j < J && j < 64; j++) {
      transformPoint(T, jw[o + 3 * j], jw[o + 3 * j + 1], jw[o + 3 * j + 2], t);
      projectCam(t[0], t[1], t[2], cam, px, 2 * j);
      px[2 * j] = lb.offsetX + px[2 * j] * lb.scale;
      px[2 * j + 1] = lb.offsetY + px[2 * j + 1] * lb.scale;
    }
    ctx.strokeStyle = color;
    ctx.lineWidth = lw;
    ctx.globalAlpha = 0.9;
    if (s.toggles.skeleton) {
      ctx.beginPath();
      for (const [a, b] of this.jointEdges) {
        if (a >= J || b >= J) continue;
        ctx.moveTo(px[2 * a], px[2 * a + 1]);
        ctx.lineTo(px[2 * b], px[2 * b + 1]);
      }
      ctx.stroke();
    }
    ctx.fillStyle = color;
    for (let j = 0; j < J && j < 64; j++) {
      ctx.beginPath();
      ctx.arc(px[2 * j], px[2 * j + 1], r, 0, Math.PI * 2);
      if (hollow) ctx.stroke(); else ctx.fill();
    }
    ctx.globalAlpha = 1;
  }

  dispose() {
    this.disposed = true;
    const v = this.video as any;
    if (this.rvfc && v.cancelVideoFrameCallback) v.cancelVideoFrameCallback(this.rvfc);
    this.ro.disconnect();
    this.off.forEach((f) => f());
    this.video.removeAttribute('src');
    this.video.load();
  }
}
