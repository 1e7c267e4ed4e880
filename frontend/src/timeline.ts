// Timeline: play/pause, frame step, speed, the scrub area (video, overlay and 3d follow), the loop
// range, window segments with their state, the frame counter and time; the keyboard shortcuts.
// Coverage: shaded bands over the frames with no person (bridged gaps lighter, gaps that cut the video
// darker), the edges of the pieces reconstructed, and the frames outside the trim range dimmed; "Trim
// to loop" makes the loop range the frames to reconstruct.
import { h, isTyping } from './dom';
import type { Studio } from './state';
import { isActive } from './jobs';
import { clampFrame, formatTime, frameAtX, nextFrame, setLoop, frameTime, spanBand, outsideTrim, gapText } from './timeline-math';

const svg = (d: string) => `<svg width="14" height="14" viewBox="0 0 14 14" aria-hidden="true"><path fill="currentColor" d="${d}"/></svg>`;
const ICONS = {
  play: svg('M3 1.5v11l9-5.5z'),
  pause: svg('M3 1.5h3v11H3zM8 1.5h3v11H8z'),
  back: svg('M2 2h2v10H2zM12 2v10L5 7z'),
  fwd: svg('M10 2h2v10h-2zM2 2v10l7-5z'),
};

export interface Seeker { seek(f: number): void; play(): void; pause(): void; setSpeed(x: number): void }

export class Timeline {
  readonly el: HTMLElement;
  private scrub: HTMLElement;
  private head: HTMLElement;
  private loopEl: HTMLElement;
  private bar: HTMLElement;
  private counter: HTMLElement;
  private time: HTMLElement;
  private playBtn: HTMLButtonElement;
  private loopText: HTMLElement;
  private coverageEl: HTMLElement;
  private trimBtn: HTMLButtonElement;
  private clearTrimBtn: HTMLButtonElement;
  private trimText: HTMLElement;
  private off: (() => void)[] = [];
  private pendingX: number | null = null;
  private raf = 0;

  constructor(private s: Studio, private player: Seeker, private onTrim?: (range: [number, number] | null) => void) {
    const btn = (testid: string, label: string, title: string, f: () => void) => {
      const b = h('button', { class: 'icon', testid, title, 'aria-label': title, onclick: f }) as HTMLButtonElement;
      b.innerHTML = label;
      return b;
    };
    this.playBtn = btn('play', ICONS.play, 'Play / pause (Space)', () => this.togglePlay());
    const speed = h('select', { testid: 'speed', title: 'Playback speed' },
      ...[0.25, 0.5, 1, 2].map((x) => h('option', { value: String(x), selected: x === 1 }, `${x}×`))) as HTMLSelectElement;
    speed.addEventListener('change', () => { s.speed = Number(speed.value); player.setSpeed(s.speed); });
    this.counter = h('span', { class: 'counter mono', testid: 'frame-counter' }, '0 / 0');
    this.time = h('span', { class: 'time mono', testid: 'time-display' }, '0:00.000');
    this.loopText = h('span', { class: 'loop-text dim' }, '');
    this.trimBtn = h('button', { class: 'chip', testid: 'trim-to-loop', disabled: true,
      onclick: () => { if (s.loop) this.onTrim?.([s.loop.start, s.loop.end]); } }, 'Trim to loop') as HTMLButtonElement;
    this.clearTrimBtn = h('button', { class: 'chip', testid: 'trim-clear', hidden: true, title: 'Reconstruct the whole video again',
      onclick: () => this.onTrim?.(null) }, 'Whole video') as HTMLButtonElement;
    this.trimText = h('span', { class: 'trim-text dim', testid: 'trim-text' }, '');
    const controls = h('div', { class: 'tl-controls' },
      btn('step-back', ICONS.back, 'One frame back (← or ,)', () => this.step(-1)), this.playBtn,
      btn('step-forward', ICONS.fwd, 'One frame forward (→ or .)', () => this.step(1)), speed,
      h('span', { class: 'sep' }), this.counter, this.time, this.loopText,
      h('span', { class: 'sep' }), this.trimText, this.trimBtn, this.clearTrimBtn,
      h('span', { class: 'grow' }),
      h('span', { class: 'hint dim' }, 'Space play · ←/→ frame · Shift ×10 · Home/End · [ ] loop'));
    this.loopEl = h('div', { class: 'tl-loop', hidden: true });
    this.head = h('div', { class: 'tl-head' });
    this.coverageEl = h('div', { class: 'tl-coverage', testid: 'coverage' });
    this.scrub = h('div', { class: 'tl-scrub', testid: 'timeline', role: 'slider', 'aria-label': 'Frame',
      'aria-valuemin': '0', tabindex: '-1' }, this.coverageEl, this.loopEl, this.head);
    this.bar = h('div', { class: 'window-bar', testid: 'window-bar' });
    this.el = h('div', { class: 'timeline' }, controls, h('div', { class: 'tl-track' }, this.scrub, this.bar));

    this.scrub.addEventListener('pointerdown', (e) => {
      this.scrub.setPointerCapture(e.pointerId);
      if (s.playing) this.player.pause();
      this.scrubTo(e.clientX, true);
      const move = (ev: PointerEvent) => this.scrubTo(ev.clientX, false);
      const up = () => {
        this.scrub.removeEventListener('pointermove', move);
        this.scrub.removeEventListener('pointerup', up);
        this.scrub.removeEventListener('pointercancel', up);
        if (this.pendingX != null) this.flushScrub();
      };
      this.scrub.addEventListener('pointermove', move);
      this.scrub.addEventListener('pointerup', up);
      this.scrub.addEventListener('pointercancel', up);
    });
    const onKey = (e: KeyboardEvent) => this.key(e);
    document.addEventListener('keydown', onKey);
    this.off.push(() => document.removeEventListener('keydown', onKey),
      s.on('frame', () => this.update()), s.on('windows', () => this.renderWindows()), s.on('loop', () => { this.update(); this.updateTrim(); }),
      s.on('coverage', () => this.renderCoverage()), s.on('job', () => this.updateTrim()),
      s.on('playing', () => { this.playBtn.innerHTML = s.playing ? ICONS.pause : ICONS.play; this.playBtn.classList.toggle('on', s.playing); }));
    this.update();
    this.renderWindows();
    this.renderCoverage();
  }

  /** Gap bands, piece edges and the frames outside the trim (rebuilt: they change once a run). */
  private renderCoverage() {
    const s = this.s, N = s.nFrames, c = s.coverage;
    const band = (cls: string, testid: string, span: { first: number; last: number }, title: string) => {
      const b = spanBand(span, N);
      return h('div', { class: cls, testid, title, style: `left:${b.left}%;width:${b.width}%`,
        'data-first': String(span.first), 'data-last': String(span.last) });
    };
    const els: HTMLElement[] = [];
    for (const span of outsideTrim(c.trim, N)) els.push(band('tl-trim-out', 'trim-out', span, `frames ${span.first}–${span.last}: outside the trim, not reconstructed`));
    for (const g of c.gaps) {
      const el = band('tl-gap', 'gap-band', g, gapText(g, s.fps));
      el.dataset.bridged = g.bridged == null ? 'unknown' : String(g.bridged);
      els.push(el);
    }
    const pieces = c.pieces ?? [];
    const cut = pieces.length > 1 || (pieces.length === 1 && (pieces[0].first > 0 || pieces[0].last < N - 1));
    if (cut) pieces.forEach((p, k) => {
      for (const [f, side] of [[p.first, 'start'], [p.last, 'end']] as [number, string][]) {
        const b = spanBand({ first: f, last: f }, N);
        els.push(h('div', { class: `tl-piece-edge ${side}`, testid: 'piece-edge', 'data-piece': String(k), 'data-frame': String(f),
          title: `piece ${k + 1} of ${pieces.length}: frames ${p.first}–${p.last} (reconstructed separately)`,
          style: `left:${side === 'start' ? b.left : b.left + b.width}%` }));
      }
    });
    this.coverageEl.replaceChildren(...els);
    this.updateTrim();
  }

  private updateTrim() {
    const s = this.s, t = s.coverage.trim;
    const busy = s.jobs.some((j) => isActive(j.state));
    this.trimText.textContent = t ? `trim ${t[0]}–${t[1]}` : '';
    this.clearTrimBtn.hidden = !t;
    this.clearTrimBtn.disabled = busy;
    this.trimBtn.disabled = !s.loop || busy || !this.onTrim;
    this.trimBtn.title = busy ? 'Trim waits for the running job' : s.loop
      ? `Reconstruct only frames ${s.loop.start}–${s.loop.end} (the loop range) from now on`
      : 'Set a loop range first ([ and ] on the timeline), then trim the video to it';
  }

  private scrubTo(clientX: number, now: boolean) {
    const r = this.scrub.getBoundingClientRect();
    this.pendingX = clientX - r.left;
    if (now) this.flushScrub();
    else if (!this.raf) this.raf = requestAnimationFrame(() => { this.raf = 0; this.flushScrub(); });
  }

  private flushScrub() {
    if (this.pendingX == null) return;
    const w = this.scrub.getBoundingClientRect().width;
    const f = frameAtX(this.pendingX, w, this.s.nFrames);
    this.pendingX = null;
    if (f !== this.s.frame) this.player.seek(f);
  }

  togglePlay() { if (this.s.playing) this.player.pause(); else this.player.play(); }

  step(n: number) {
    const s = this.s;
    if (s.playing) this.player.pause();
    this.player.seek(clampFrame(s.frame + n, s.nFrames));
  }

  private key(e: KeyboardEvent) {
    // a key another control consumed (Esc cancelling a subject pick) is not the timeline's
    if (e.defaultPrevented || isTyping(e) || e.ctrlKey || e.metaKey || e.altKey) return;
    const s = this.s;
    switch (e.key) {
      case ' ': this.togglePlay(); break;
      case 'ArrowLeft': this.step(e.shiftKey ? -10 : -1); break;
      case 'ArrowRight': this.step(e.shiftKey ? 10 : 1); break;
      case ',': this.step(-1); break;
      case '.': this.step(1); break;
      case 'Home': this.step(-s.nFrames); break;
      case 'End': this.step(s.nFrames); break;
      case '[': s.loop = setLoop(s.loop, 'start', s.frame, s.nFrames); s.emit('loop'); break;
      case ']': s.loop = setLoop(s.loop, 'end', s.frame, s.nFrames); s.emit('loop'); break;
      case 'Escape': if (s.loop) { s.loop = null; s.emit('loop'); } else return; break;
      default: return;
    }
    e.preventDefault();
  }

  /** The next frame of playback without a video (detections-only projects). */
  advance(f: number) { return nextFrame(f, 1, this.s.nFrames, this.s.loop); }

  update() {
    const s = this.s, N = s.nFrames;
    const txt = `${s.frame} / ${N}`;
    if (this.counter.textContent !== txt) this.counter.textContent = txt;
    const t = formatTime(frameTime(s.frame, s.fps));
    if (this.time.textContent !== t) this.time.textContent = t;
    const pct = N > 1 ? (s.frame / (N - 1)) * 100 : 0;
    this.head.style.left = `${pct}%`;
    this.scrub.setAttribute('aria-valuenow', String(s.frame));
    this.scrub.setAttribute('aria-valuemax', String(Math.max(0, N - 1)));
    if (s.loop && N > 1) {
      this.loopEl.hidden = false;
      this.loopEl.style.left = `${(s.loop.start / (N - 1)) * 100}%`;
      this.loopEl.style.width = `${((s.loop.end - s.loop.start) / (N - 1)) * 100}%`;
      this.loopText.textContent = `loop ${s.loop.start}–${s.loop.end}`;
    } else {
      this.loopEl.hidden = true;
      this.loopText.textContent = '';
    }
  }

  private renderWindows() {
    const s = this.s, N = s.nFrames;
    const segs = this.bar.children;
    // keep the elements (no layout jumps while windows stream in): update in place
    while (segs.length > s.windows.length) this.bar.lastChild!.remove();
    s.windows.forEach((w, k) => {
      let el = segs[k] as HTMLElement | undefined;
      if (!el) {
        el = h('div', { class: 'window-seg', testid: 'window-seg' });
        el.addEventListener('click', () => this.player.seek(Number(el!.dataset.start)));
        this.bar.append(el);
      }
      const a = w.start, b = w.keep_end ?? w.end - 1;
      el.dataset.window = String(w.window);
      el.dataset.state = w.state;
      el.dataset.start = String(a);
      el.title = `window ${w.window + 1}: frames ${a}–${b} · ${w.state}`;
      el.style.left = `${N > 1 ? (a / (N - 1)) * 100 : 0}%`;
      el.style.width = `${N > 1 ? (Math.max(1, b - a) / (N - 1)) * 100 : 100}%`;
    });
  }

  dispose() {
    this.off.forEach((f) => f());
    cancelAnimationFrame(this.raf);
  }
}
