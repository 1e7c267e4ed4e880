// The result's metrics for both tracks side by side (rows = metric names).
import { h } from './dom';
import type { Studio } from './state';
import { isActive } from './jobs';

const LABELS: Record<string, [string, string]> = {
  foot_skate_pct: ['foot skate', '%'], float_pct: ['float', '%'], penetration_cm: ['penetration', 'cm'],
  accel_mps2: ['joint acceleration', 'm/s²'], reproj_px: ['2d error', 'px'], mpjpe_g_mm: ['MPJPE-G', 'mm'], mpjpe_mm: ['MPJPE', 'mm'],
  mpjpe_pa_mm: ['MPJPE-PA', 'mm'], vel_err_mps: ['velocity error', 'm/s'], jitter: ['jitter', '×GT'],
};

export class MetricsPanel {
  readonly el: HTMLElement;
  private table: HTMLTableElement;
  private timing: HTMLElement;
  private off: () => void;

  constructor(private s: Studio) {
    this.table = h('table', { class: 'metrics', testid: 'metrics' }) as HTMLTableElement;
    this.timing = h('div', { class: 'note dim' }, '');
    this.staleNote = h('span', { class: 'stale-note', hidden: true, title: 'A physics run is in progress; these are the metrics of the result before it' }, 'previous result');
    this.el = h('section', { class: 'metrics-panel' }, h('div', { class: 'sec-head' }, h('h3', {}, 'Metrics'), h('span', { class: 'grow' }), this.staleNote),
      this.table, this.timing);
    const offResult = s.on('result', () => { if (!this.running()) this.stale = false; this.render(); });
    const offJob = s.on('job', () => {
      // from a run's start until its result arrives (a run that stops without one: until it stops)
      if (this.running()) this.stale = true;
      else if (this.stale && s.job?.state !== 'done') this.stale = false;
      this.showStale();
    });
    this.off = () => { offResult(); offJob(); };
    this.render();
  }

  private staleNote: HTMLElement;
  private stale = false;

  private running() {
    return this.s.jobs.some((j) => j.kind === 'physics' && isActive(j.state));
  }

  private showStale() {
    const on = this.stale && !!this.s.metrics;
    this.staleNote.hidden = !on;
    this.table.classList.toggle('stale', on);
  }

  render() {
    const m = this.s.metrics ?? {};
    const tracks = ['kinematic', 'physics'];
    const names = [...new Set(tracks.flatMap((t) => Object.keys((m as any)[t] ?? {})))];
    const head = h('tr', {}, h('th', {}, 'metric'), ...tracks.map((t) => h('th', { scope: 'col' }, t)));
    const rows = names.map((n) => {
      const [label, unit] = LABELS[n] ?? [n.replace(/_/g, ' '), ''];
      const vals = tracks.map((t) => (m as any)[t]?.[n]);
      const better = n === 'reproj_px' || n.endsWith('_pct') || n.endsWith('_cm') || n.endsWith('_mm') || n.includes('err') || n.includes('accel') ? 'low' : null;
      return h('tr', { 'data-metric': n }, h('th', { scope: 'row' }, label, unit ? h('span', { class: 'dim' }, ` ${unit}`) : ''),
        ...vals.map((v, i) => {
          const other = vals[1 - i];
          const best = better && typeof v === 'number' && typeof other === 'number' && v < other;
          return h('td', { class: `mono${best ? ' best' : ''}` }, typeof v === 'number' ? fmt(v) : '–');
        }));
    });
    this.table.replaceChildren(h('thead', {}, head), h('tbody', {}, ...(rows.length ? rows
      : [h('tr', {}, h('td', { colspan: '3', class: 'dim' }, 'no result yet'))])));
    const t = (m as any).timing;
    const parts = t ? [t.kinematic_s != null && `kinematic ${t.kinematic_s} s`, t.physics_s != null && `physics ${t.physics_s} s`,
      t.rollouts != null && `${t.rollouts} rollouts`, t.wall_s_per_video_s != null && `${t.wall_s_per_video_s} s per video second`].filter(Boolean) : [];
    this.timing.textContent = parts.join(' · ');
    this.showStale();
  }

  dispose() { this.off(); }
}

function fmt(v: number) {
  const a = Math.abs(v);
  return a >= 100 ? v.toFixed(0) : a >= 10 ? v.toFixed(1) : v.toFixed(2);
}
