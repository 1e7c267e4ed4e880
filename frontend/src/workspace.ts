// The project workspace: panels in a CSS grid with drag handles (video | 3d over the timeline and
// plots, the scene editor and metrics on the side); the player that keeps video, overlay and 3d on
// the same frame; the window.__studio test hook (docs/studio-contract.md).
import { h, errorBox } from './dom';
import { getJson, errorText, apiUrl } from './api';
import { Studio } from './state';
import { VideoPanel } from './video';
import { View3D } from './view3d';
import { Timeline, type Seeker } from './timeline';
import { RunController } from './run';
import { SceneEditor } from './editor';
import { Plots } from './plots';
import { MetricsPanel } from './metrics';
import { BrowserDetector } from './detect';
import { clampFrame, nextFrame, seekTime } from './timeline-math';

export async function workspace(root: HTMLElement, pid: string, back: () => void): Promise<() => void> {
  const s = new Studio();
  s.projectId = pid;
  const err = errorBox();
  root.replaceChildren(h('div', { class: 'loading dim' }, 'Opening the project…'), err.el);
  try {
    s.project = await getJson(`/api/projects/${pid}`);
  } catch (e) {
    err.show(`The project cannot be opened: ${errorText(e)}`);
    root.append(h('button', { onclick: back }, 'Back to the projects'));
    return () => undefined;
  }
  const p = s.project;
  s.name = p.name;
  s.hasVideo = !!p.video;
  if (p.video) {
    s.nFrames = p.video.frame_count;
    s.fps = p.video.fps;
    s.imageSize = [p.video.width, p.video.height];
  } else {
    const det = await getJson<any>(`/api/projects/${pid}/detections`);
    s.nFrames = det.frames.length;
    s.fps = det.fps;
    s.imageSize = det.image_size;
  }
  s.browserLandmarks = new Array(s.nFrames).fill(null);

  const video = new VideoPanel(s);
  const view = new View3D(s);
  const run = new RunController(s);
  if (s.hasVideo) {
    view.setBackgroundVideo(video.video);
    video.onPresented = () => view.drawBackground();
  }

  // --- the player: one frame for video, overlay and 3d ------------------------------------------
  let clockRaf = 0;
  let clockLast = 0;
  let clockAcc = 0;
  const player: Seeker = {
    seek(f: number) {
      f = clampFrame(f, s.nFrames);
      if (s.frame !== f) { s.frame = f; s.emit('frame'); }
      video.seek(f);
    },
    play() {
      if (s.playing) return;
      if (s.loop && (s.frame < s.loop.start || s.frame >= s.loop.end)) player.seek(s.loop.start);
      else if (!s.loop && s.frame >= s.nFrames - 1) player.seek(0);
      s.playing = true;
      s.emit('playing');
      if (s.hasVideo) {
        video.video.playbackRate = s.speed;
        video.video.play().catch((e) => { s.playing = false; s.emit('playing'); err.show(`The video cannot play: ${e.message}`); });
      } else {
        clockLast = performance.now();
        clockAcc = 0;
        const tick = (now: number) => {
          if (!s.playing) return;
          clockAcc += ((now - clockLast) / 1000) * s.fps * s.speed;
          clockLast = now;
          let f = s.frame;
          while (clockAcc >= 1) { f = nextFrame(f, 1, s.nFrames, s.loop); clockAcc -= 1; }
          if (f !== s.frame) { s.frame = f; s.emit('frame'); }
          clockRaf = requestAnimationFrame(tick);
        };
        clockRaf = requestAnimationFrame(tick);
      }
    },
    pause() {
      if (!s.playing) return;
      s.playing = false;
      s.emit('playing');
      cancelAnimationFrame(clockRaf);
      if (s.hasVideo) {
        video.video.pause();
        player.seek(s.frame); // settle exactly on the frame shown
      }
    },
    setSpeed(x: number) { video.video.playbackRate = x; },
  };
  video.video.addEventListener('ended', () => {
    if (s.playing && s.loop) { video.video.currentTime = seekTime(s.loop.start, s.fps); video.video.play(); }
    else if (s.playing) { s.playing = false; s.emit('playing'); }
  });

  const timeline = new Timeline(s, player, (range) => { run.setTrim(range); });
  const plots = new Plots(s, player);
  const editor = new SceneEditor(s, view, run);
  const metrics = new MetricsPanel(s);
  const detector = s.hasVideo ? new BrowserDetector(s) : null;
  video.onCompare = () => detector?.start(true);
  video.onPick = (pick) => { if (s.playing) player.pause(); run.pickSubject(pick); };

  // --- layout -------------------------------------------------------------------------------------
  const exportLink = (fmt: string, label: string) => h('a', { class: 'button ghost', testid: `export-${fmt}`, download: `${s.name.replace(/\W+/g, '_')}.${fmt}`,
    href: apiUrl(`/api/projects/${pid}/export?format=${fmt}`), title: `Download the motion as ${label}` }, label);
  const exportBox = h('div', { class: 'export' }, exportLink('bvh', 'BVH'), exportLink('glb', 'GLB'), exportLink('csv', 'CSV'));
  const updateExport = () => {
    const ok = !!(s.tracks.kinematic || s.project.physics_job);
    exportBox.querySelectorAll('a').forEach((a) => a.classList.toggle('disabled', !ok));
    exportBox.title = ok ? '' : 'nothing to export yet: reconstruct first';
  };
  const header = h('header', { class: 'ws-head' },
    h('button', { class: 'ghost', onclick: back, title: 'Back to the projects' }, '← Projects'),
    h('div', { class: 'ws-title' }, s.name, h('span', { class: 'dim' }, ` · ${s.imageSize[0]}×${s.imageSize[1]} · ${s.nFrames} frames · ${Number(s.fps).toFixed(2)} fps`)),
    run.el, h('span', { class: 'grow' }), exportBox);
  const hv = h('div', { class: 'handle v', 'data-var': '--left', title: 'drag to resize' });
  const hh = h('div', { class: 'handle h', 'data-var': '--bottom', title: 'drag to resize' });
  const hs = h('div', { class: 'handle v side', 'data-var': '--side', title: 'drag to resize' });
  const bottom = h('div', { class: 'bottom' }, timeline.el, plots.el);
  const side = h('aside', { class: 'side' }, editor.el, metrics.el);
  const grid = h('div', { class: 'ws-grid' }, video.el, hv, view.el, hs, side, hh, bottom);
  const ws = h('div', { class: 'workspace', testid: 'workspace', 'data-project-id': pid }, header, err.el, grid);
  root.replaceChildren(ws);
  resizable(grid, [hv, hh, hs]);

  // --- the test hook --------------------------------------------------------------------------------
  const hook = {
    get projectId() { return s.projectId; },
    get frame() { return s.frame; },
    get nFrames() { return s.nFrames; },
    get fps() { return s.fps; },
    videoTime: () => video.video.currentTime,
    get overlayFrame() { return s.overlayFrame; },
    pose3d: (t: 'physics' | 'kinematic') => view.pose3d(t),
    cameraPose: () => view.cameraPose(),
    get windows() { return s.windows.map((w) => ({ window: w.window, start: w.start, end: w.end, state: w.state })); },
    get frameTimes() { return s.frameTimes.slice(); },
    get browserLandmarks() { return s.browserLandmarks; },
    seek: (f: number) => seekAll(f),
    get studio() { return s; },
    get renderer() { return view.renderer; },
    get camera3d() { return view.camera; },
    get stream() { return run.stream; },
  };
  (window as any).__studio = hook;

  function seekAll(f: number): Promise<void> {
    f = clampFrame(f, s.nFrames);
    if (s.playing) player.pause();
    player.seek(f);
    const t0 = performance.now();
    return new Promise((resolve, reject) => {
      const check = () => {
        const videoOk = !s.hasVideo || s.videoFrame === f;
        if (s.frame === f && s.overlayFrame === f && s.rendered3dFrame === f && videoOk && s.loading === 0) { resolve(); return; }
        if (performance.now() - t0 > 30000) {
          reject(new Error(`seek(${f}) timed out: frame ${s.frame}, video ${s.videoFrame}, overlay ${s.overlayFrame}, 3d ${s.rendered3dFrame}, loads ${s.loading}`));
          return;
        }
        requestAnimationFrame(check);
      };
      requestAnimationFrame(check);
    });
  }

  const offs = [s.on('tracks', updateExport), s.on('result', updateExport)];
  updateExport();
  player.seek(0); // before the loads: a seek made while they run (a test, the user) is not undone
  // the scene first (two small documents): edits made once the tracks show build on it
  await editor.load().catch((e) => editor.err.show(errorText(e)));
  try {
    await run.load();
  } catch (e) {
    err.show(`The project's data cannot be loaded: ${errorText(e)}`);
  }
  detector?.start();

  return () => {
    offs.forEach((f) => f());
    detector?.dispose();
    run.dispose();
    timeline.dispose();
    plots.dispose();
    editor.dispose();
    metrics.dispose();
    view.dispose();
    video.dispose();
    s.dispose();
    if ((window as any).__studio === hook) delete (window as any).__studio;
  };
}

/** Drag handles that set the grid's CSS variables (px), remembered per browser. */
function resizable(grid: HTMLElement, handles: HTMLElement[]) {
  const saved = JSON.parse(localStorage.getItem('physmotion.layout') || '{}');
  for (const [k, v] of Object.entries(saved)) grid.style.setProperty(k, String(v));
  for (const hd of handles) {
    hd.addEventListener('pointerdown', (e) => {
      e.preventDefault();
      hd.setPointerCapture(e.pointerId);
      const name = hd.dataset.var!;
      const r = grid.getBoundingClientRect();
      const move = (ev: PointerEvent) => {
        let v: number;
        if (name === '--left') v = Math.max(200, Math.min(r.width - 420, ev.clientX - r.left));
        else if (name === '--side') v = Math.max(240, Math.min(560, r.right - ev.clientX));
        else v = Math.max(150, Math.min(r.height - 200, r.bottom - ev.clientY));
        grid.style.setProperty(name, `${Math.round(v)}px`);
      };
      const up = () => {
        hd.removeEventListener('pointermove', move);
        hd.removeEventListener('pointerup', up);
        const all: Record<string, string> = {};
        for (const k of ['--left', '--side', '--bottom']) { const v = grid.style.getPropertyValue(k); if (v) all[k] = v; }
        localStorage.setItem('physmotion.layout', JSON.stringify(all));
      };
      hd.addEventListener('pointermove', move);
      hd.addEventListener('pointerup', up);
    });
  }
}
