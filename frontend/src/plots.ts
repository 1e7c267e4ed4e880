// Per-frame plots under the timeline (uPlot): foot heights and contacts, joint speed, 2d error,
// loss per window. The cursor line follows the frame without redrawing the charts.
import uPlot from 'uplot';
import 'uplot/dist/uPlot.min.css';
import { h } from './dom';
import type { Studio } from './state';
import type { Seeker } from './timeline';
import type { TrackData } from './tracks';
import { layoutToResult } from './skeleton';
import { projectCam, transformPoint } from './projection';

const C = { kin: '#8c9eff', phys: '#5ee0a0', left: '#5ee0a0', right: '#f2c14e', contact: 'rgba(255,122,89,0.35)', loss: '#ff7a59' };

interface Chart { u: uPlot; line: HTMLElement; host: HTMLElement; perWindow?: boolean }

export class Plots {
  readonly el: HTMLElement;
  private charts: Chart[] = [];
  private ro: ResizeObserver;
  private off: (() => void)[] = [];
  private timer = 0;
  private tmp = new Float64Array(3);
  private px = new Float64Array(2);

  constructor(private s: Studio, private player: Seeker) {
    this.el = h('div', { class: 'plots', testid: 'plots' });
    const T = s.nFrames;
    const x = Float64Array.from({ length: T }, (_, i) => i);
    const base = (title: string, series: uPlot.Series[], yLabel: string): uPlot.Options => ({
      title, width: 300, height: 120, legend: { show: true, live: false }, cursor: { drag: { x: false, y: false }, points: { show: false } },
      scales: { x: { time: false } }, series: [{ label: 'frame' }, ...series],
      axes: [{ stroke: '#8a90a0', grid: { stroke: '#262a33' }, ticks: { stroke: '#333' }, size: 26 },
        { stroke: '#8a90a0', grid: { stroke: '#262a33' }, ticks: { stroke: '#333' }, size: 44, label: yLabel, labelSize: 14 }],
    });
    const make = (opts: uPlot.Options, data: uPlot.AlignedData, perWindow = false) => {
      const host = h('div', { class: 'plot' });
      const line = h('div', { class: 'plot-cursor' });
      this.el.append(host);
      const u = new uPlot(opts, data, host);
      u.over.append(line);
      u.over.addEventListener('click', () => {
        const idx = u.cursor.idx;
        if (idx == null) return;
        const f = perWindow ? Number(u.data[0][idx]) : idx;
        if (Number.isFinite(f)) this.player.seek(f);
      });
      this.charts.push({ u, line, host, perWindow });
    };
    const empty = () => new Array(T).fill(null);
    make(base('Foot height · contacts', [
      { label: 'L', stroke: C.left, width: 1.5 }, { label: 'R', stroke: C.right, width: 1.5 },
      { label: 'L kin', stroke: C.left, width: 1, dash: [3, 3] }, { label: 'R kin', stroke: C.right, width: 1, dash: [3, 3] },
      { label: 'contact', stroke: C.contact, fill: C.contact, width: 0, paths: uPlot.paths.stepped!({ align: 1 }), scale: 'c' },
    ], 'm'), [x, empty(), empty(), empty(), empty(), empty()]);
    this.charts[0].u.setScale('c', { min: 0, max: 1 });
    make(base('Joint speed', [{ label: 'kinematic', stroke: C.kin, width: 1.2 }, { label: 'physics', stroke: C.phys, width: 1.2 }], 'm/s'),
      [x, empty(), empty()]);
    make(base('2d error', [{ label: 'kinematic', stroke: C.kin, width: 1.2 }, { label: 'physics', stroke: C.phys, width: 1.2 }], 'px'),
      [x, empty(), empty()]);
    const lossOpts = base('Loss per window', [{ label: 'loss', stroke: C.loss, width: 1.5, points: { show: true, size: 5, fill: C.loss } }], 'loss');
    make(lossOpts, [[], []], true);
    this.ro = new ResizeObserver(() => this.resize());
    this.ro.observe(this.el);
    const later = () => this.schedule();
    this.off.push(s.on('tracks', later), s.on('detections', later), s.on('result', later), s.on('windows', later),
      s.on('frame', () => this.cursor()));
  }

  private schedule() {
    if (this.timer) return;
    this.timer = window.setTimeout(() => { this.timer = 0; this.refresh(); }, 200);
  }

  private resize() {
    const w = this.el.clientWidth - 20;
    const n = this.charts.length;
    const cols = w > 820 ? 4 : w > 420 ? 2 : 1;
    const cw = Math.floor((w - (cols - 1) * 8) / cols);
    const rows = Math.ceil(n / cols);
    const hgt = Math.max(60, Math.floor((this.el.clientHeight - 12 - (rows - 1) * 8) / rows) - 44);
    for (const c of this.charts) c.u.setSize({ width: Math.max(160, cw), height: hgt });
    this.cursor();
  }

  private refresh() {
    const s = this.s, T = s.nFrames;
    const kin = s.tracks.kinematic, phys = s.physicsTrack();
    const names = s.jointNames;
    const idx = (n: string) => names.indexOf(n);
    const la = idx('l_ankle'), lt = idx('l_toe'), ra = idx('r_ankle'), rt = idx('r_toe');
    const foot = (t: TrackData | undefined, a: number, b: number) => {
      const out: (number | null)[] = new Array(T).fill(null);
      if (!t || a < 0) return out;
      for (let f = 0; f < T; f++) if (t.have[f]) {
        const ya = t.jointsWorld[(f * t.J + a) * 3 + 1];
        out[f] = b >= 0 ? Math.min(ya, t.jointsWorld[(f * t.J + b) * 3 + 1]) : ya;
      }
      return out;
    };
    const contact: (number | null)[] = new Array(T).fill(null);
    if (phys) for (let f = 0; f < T; f++) if (phys.have[f]) contact[f] = phys.contacts[f]?.length ? 1 : 0;
    const x = this.charts[0].u.data[0];
    this.charts[0].u.setData([x, foot(phys, la, lt), foot(phys, ra, rt), foot(kin, la, lt), foot(kin, ra, rt), contact] as any);
    this.charts[1].u.setData([x, speed(kin, T, s.fps), speed(phys, T, s.fps)] as any);
    this.charts[2].u.setData([x, this.err2d(kin), this.err2d(phys)] as any);
    const wl = s.windowLoss.filter((w) => Number.isFinite(w.loss));
    this.charts[3].u.setData([wl.map((w) => w.start), wl.map((w) => w.loss)] as any);
    this.cursor();
  }

  /** Score-weighted mean distance (px) between the detected keypoints and the track's reprojected joints. */
  private err2d(t: TrackData | undefined): (number | null)[] {
    const s = this.s, T = s.nFrames;
    const out: (number | null)[] = new Array(T).fill(null);
    if (!t || !s.detections || !s.detLayout || !s.camera || !s.T_cam_world) return out;
    const map = layoutToResult(s.detLayout, s.jointNames);
    const K = s.detK, tmp = this.tmp, px = this.px;
    for (let f = 0; f < T; f++) {
      if (!t.have[f]) continue;
      let num = 0, den = 0;
      for (let k = 0; k < K; k++) {
        const j = map[k];
        const sc = s.detections[(f * K + k) * 3 + 2];
        if (j < 0 || !(sc > 0)) continue;
        const o = (f * t.J + j) * 3;
        transformPoint(s.T_cam_world, t.jointsWorld[o], t.jointsWorld[o + 1], t.jointsWorld[o + 2], tmp);
        projectCam(tmp[0], tmp[1], tmp[2], s.camera, px);
        num += sc * Math.hypot(px[0] - s.detections[(f * K + k) * 3], px[1] - s.detections[(f * K + k) * 3 + 1]);
        den += sc;
      }
      if (den > 0) out[f] = num / den;
    }
    return out;
  }

  private cursor() {
    for (const c of this.charts) {
      const f = this.s.frame;
      let left: number;
      if (c.perWindow) {
        const xs = c.u.data[0] as number[];
        if (!xs.length) { c.line.style.display = 'none'; continue; }
        left = c.u.valToPos(f, 'x');
      } else left = c.u.valToPos(f, 'x');
      c.line.style.display = Number.isFinite(left) ? '' : 'none';
      c.line.style.transform = `translateX(${left}px)`;
    }
  }

  dispose() {
    this.ro.disconnect();
    clearTimeout(this.timer);
    this.off.forEach((f) => f());
    this.charts.forEach((c) => c.u.destroy());
  }
}

/** Mean joint speed (m/s) per frame, from consecutive known frames. */
function speed(t: TrackData | undefined, T: number, fps: number): (number | null)[] {
  const out: (number | null)[] = new Array(T).fill(null);
  if (!t) return out;
  for (let f = 1; f < T; f++) {
    if (!t.have[f] || !t.have[f - 1]) continue;
    let sum = 0;
    for (let j = 0; j < t.J; j++) {
      const a = (f * t.J + j) * 3, b = ((f - 1) * t.J + j) * 3;
      sum += Math.hypot(t.jointsWorld[a] - t.jointsWorld[b], t.jointsWorld[a + 1] - t.jointsWorld[b + 1], t.jointsWorld[a + 2] - t.jointsWorld[b + 2]);
    }
    out[f] = (sum / t.J) * fps;
  }
  return out;
}
