// Scene editor: ground height and tilt (numbers and a TransformControls gizmo), contact
// parameters with presets, box obstacles (add, move, resize, delete, a chair made of boxes), body
// height and mass. Every edit is saved to the server (PUT with If-Match) and undoable
// (Ctrl+Z / Ctrl+Shift+Z); Replay and Optimize use what is saved. The camera's focal length: the one
// the result was made with (given, or estimated and how) and a field to give the real one (pixels, or a
// diagonal field of view in degrees), stored as settings.focal_px; applying it reconstructs again.
import { h, errorBox, isTyping } from './dom';
import { request, errorText, ApiError, postJson } from './api';
import type { Studio } from './state';
import { isActive } from './jobs';
import type { View3D } from './view3d';
import type { RunController } from './run';
import type { Scene } from './generated/scene';
import type { BodySize } from './generated/body';
import sceneSchema from '@shared/schemas/scene.schema.json';
import { loadTrack } from './tracks';
import { LINK_NAMES } from './skeleton';
import { focalRangeText, focalText, parseFocal } from './focal';

type Obstacle = NonNullable<Scene['obstacles']>[number];
type GroundKey = 'lateral_friction' | 'rolling_friction' | 'spinning_friction' | 'restitution' | 'contact_stiffness' | 'contact_damping';

const groundProps = (sceneSchema as any).properties.ground.properties;
const DEFAULT_GROUND = Object.fromEntries(Object.entries(groundProps).map(([k, v]: [string, any]) => [k, v.default]));

export const PRESETS: Record<string, Partial<Record<GroundKey, number | null>> & { label: string }> = {
  'hard-floor': { label: 'Hard floor', lateral_friction: 0.9, rolling_friction: 0, spinning_friction: 0, restitution: 0, contact_stiffness: null, contact_damping: null },
  'gym-mat': { label: 'Gym mat', lateral_friction: 1.0, rolling_friction: 0.05, spinning_friction: 0.02, restitution: 0.05, contact_stiffness: 30000, contact_damping: 1000 },
  trampoline: { label: 'Trampoline', lateral_friction: 0.8, rolling_friction: 0.01, spinning_friction: 0.01, restitution: 0.8, contact_stiffness: 5000, contact_damping: 20 },
};

const FIELDS: [GroundKey, string, string, number, number | null, number][] = [
  // key, testid, label, min, max, step
  ['lateral_friction', 'friction', 'Friction', 0, 10, 0.05],
  ['rolling_friction', 'rolling-friction', 'Rolling friction', 0, 1, 0.01],
  ['spinning_friction', 'spinning-friction', 'Spinning friction', 0, 1, 0.01],
  ['restitution', 'restitution', 'Restitution', 0, 1, 0.05],
  ['contact_stiffness', 'stiffness', 'Stiffness N/m', 0, null, 1000],
  ['contact_damping', 'damping', 'Damping N·s/m', 0, null, 10],
];

interface Snapshot { scene: Scene; body: BodySize }

export class SceneEditor {
  readonly el: HTMLElement;
  readonly err = errorBox();
  private inputs = new Map<string, HTMLInputElement>();
  private saveState: HTMLElement;
  private undoStack: Snapshot[] = [];
  private redoStack: Snapshot[] = [];
  private undoBtn: HTMLButtonElement;
  private redoBtn: HTMLButtonElement;
  private obsList: HTMLElement;
  private preset: HTMLSelectElement;
  private gizmoBtn: HTMLButtonElement;
  private gizmoMode: HTMLSelectElement;
  private rangeBox: HTMLInputElement;
  private replayBtn: HTMLButtonElement;
  private optimizeBtn: HTMLButtonElement;
  private actionNote: HTMLElement;
  private saving: Promise<void> = Promise.resolve();
  private saveTimer = 0;
  private dirtyScene = false;
  private dirtyBody = false;
  private selected: number | null = null;
  private expanded = new Set<number>(); // obstacles whose numbers are shown
  private replayNote = false; // the action note is a replay's
  private replaying = false;
  private off: (() => void)[] = [];
  private focalInfo: HTMLElement;
  private focalInput: HTMLInputElement;
  private focalApply: HTMLButtonElement;
  private focalEstimate: HTMLButtonElement;
  private focalNote: HTMLElement;
  private focalErr = errorBox();
  private focalSaving = false;

  constructor(private s: Studio, private view: View3D, private run: RunController) {
    const num = (testid: string, label: string, opts: { min?: number; max?: number | null; step?: number; placeholder?: string }, onChange: (v: number | null) => void) => {
      const inp = h('input', { type: 'number', testid, min: opts.min, max: opts.max ?? undefined, step: opts.step ?? 'any',
        placeholder: opts.placeholder ?? '', 'aria-label': label }) as HTMLInputElement;
      inp.addEventListener('change', () => {
        const v = inp.value.trim() === '' ? null : Number(inp.value);
        if (v != null && !Number.isFinite(v)) { this.err.show(`${label}: ${inp.value} is not a number`); return; }
        onChange(v);
      });
      this.inputs.set(testid, inp);
      return h('label', { class: 'field' }, h('span', {}, label), inp);
    };
    const ground = (k: 'height_m' | 'tilt_x' | 'tilt_z') => (v: number | null) => this.edit((sc) => {
      const g = (sc.ground ??= {});
      if (k === 'height_m') g.height_m = v ?? 0;
      else {
        const t = (g.tilt_deg ??= [0, 0]);
        t[k === 'tilt_x' ? 0 : 1] = v ?? 0;
      }
    });
    this.gizmoBtn = h('button', { testid: 'ground-gizmo', class: 'chip', 'aria-pressed': 'false', title: 'Drag the ground in the 3d view',
      onclick: () => this.toggleGizmo() }, 'Gizmo') as HTMLButtonElement;
    this.gizmoMode = h('select', { title: 'What the gizmo changes' }, h('option', { value: 'translate' }, 'height'),
      h('option', { value: 'rotate' }, 'tilt')) as HTMLSelectElement;
    this.gizmoMode.addEventListener('change', () => { if (this.gizmoBtn.getAttribute('aria-pressed') === 'true') this.view.attachGizmo('ground', this.gizmoMode.value as any); });
    this.preset = h('select', { testid: 'scene-preset', 'aria-label': 'Surface preset' },
      h('option', { value: '' }, 'custom'), ...Object.entries(PRESETS).map(([k, p]) => h('option', { value: k }, p.label))) as HTMLSelectElement;
    this.preset.addEventListener('change', () => {
      const p = PRESETS[this.preset.value];
      if (!p) return;
      this.edit((sc) => {
        const g = (sc.ground ??= {});
        for (const [k] of FIELDS) (g as any)[k] = p[k] ?? null;
      });
    });
    this.obsList = h('ul', { class: 'obstacle-list', testid: 'obstacle-list' });
    this.saveState = h('span', { class: 'save-state dim', testid: 'save-state', 'aria-live': 'polite' }, 'saved');
    this.undoBtn = h('button', { testid: 'undo', class: 'icon', title: 'Undo (Ctrl+Z)', onclick: () => this.undo(), disabled: true }, '↶') as HTMLButtonElement;
    this.redoBtn = h('button', { testid: 'redo', class: 'icon', title: 'Redo (Ctrl+Shift+Z)', onclick: () => this.redo(), disabled: true }, '↷') as HTMLButtonElement;
    this.rangeBox = h('input', { type: 'checkbox', testid: 'optimize-range' }) as HTMLInputElement;
    this.replayBtn = h('button', { testid: 'replay', title: 'Simulate the current controls under this scene and body (no optimization)',
      onclick: () => this.replay() }, 'Replay') as HTMLButtonElement;
    this.optimizeBtn = h('button', { testid: 'optimize', class: 'primary', title: 'Optimize the physics (all frames, or the loop range)',
      onclick: () => this.optimize() }, 'Optimize') as HTMLButtonElement;
    this.actionNote = h('div', { class: 'note dim' }, '');
    this.focalInfo = h('div', { class: 'camera-focal mono', testid: 'camera-focal' }, '');
    this.focalInput = h('input', { type: 'text', inputmode: 'decimal', testid: 'focal-px', 'aria-label': 'Focal length px',
      placeholder: 'px, or 60°', autocomplete: 'off' }) as HTMLInputElement;
    this.focalInput.addEventListener('keydown', (e) => { if (e.key === 'Enter') { e.preventDefault(); this.applyFocal(); } });
    this.focalInput.addEventListener('input', () => { this.focalErr.show(null); this.focalInput.classList.remove('invalid'); });
    this.focalApply = h('button', { testid: 'focal-apply', class: 'chip', onclick: () => this.applyFocal() }, 'Apply') as HTMLButtonElement;
    this.focalEstimate = h('button', { testid: 'focal-estimate', class: 'chip', onclick: () => this.useEstimate() }, 'Use estimate') as HTMLButtonElement;
    this.focalNote = h('div', { class: 'note dim', testid: 'focal-note' }, '');

    this.el = h('section', { class: 'editor' },
      h('div', { class: 'sec-head' }, h('h3', {}, 'Scene'), h('span', { class: 'grow' }), this.undoBtn, this.redoBtn, this.saveState),
      h('div', { class: 'group' }, h('div', { class: 'group-title' }, 'Ground'),
        h('div', { class: 'row3' },
          num('ground-height', 'Height m', { min: -2, max: 2, step: 0.01 }, ground('height_m')),
          num('ground-tilt-x', 'Tilt x °', { min: -45, max: 45, step: 0.5 }, ground('tilt_x')),
          num('ground-tilt-z', 'Tilt z °', { min: -45, max: 45, step: 0.5 }, ground('tilt_z'))),
        h('div', { class: 'row' }, this.gizmoBtn, this.gizmoMode)),
      h('div', { class: 'group' }, h('div', { class: 'group-title' }, 'Contact ', this.preset),
        h('div', { class: 'row2' }, ...FIELDS.map(([k, id, label, min, max, step]) => num(id, label, { min, max, step,
          placeholder: k === 'contact_stiffness' ? 'rigid' : k === 'contact_damping' ? '–' : '' }, (v) => this.edit((sc) => {
          const g = (sc.ground ??= {});
          (g as any)[k] = v ?? (k.startsWith('contact_') ? null : DEFAULT_GROUND[k]);
        }))))),
      h('div', { class: 'group' }, h('div', { class: 'group-title' }, 'Obstacles', h('span', { class: 'grow' }),
        h('button', { testid: 'add-box', class: 'chip', onclick: () => this.addBox() }, '+ Box'),
        h('button', { testid: 'add-chair', class: 'chip', onclick: () => this.addChair() }, '+ Chair')), this.obsList),
      h('div', { class: 'group', testid: 'camera' }, h('div', { class: 'group-title' }, 'Camera'), this.focalInfo,
        h('div', { class: 'row focal-row' }, h('label', { class: 'field grow' }, h('span', {}, 'Focal length px'), this.focalInput),
          this.focalApply, this.focalEstimate), this.focalErr.el, this.focalNote),
      h('div', { class: 'group' }, h('div', { class: 'group-title' }, 'Body'),
        h('div', { class: 'row2' },
          num('body-height', 'Height m', { min: 0.5, max: 2.6, step: 0.01, placeholder: 'estimated' }, (v) => this.editBody((b) => { b.height_m = v; })),
          num('body-mass', 'Mass kg', { min: 10, max: 400, step: 0.5, placeholder: 'estimated' }, (v) => this.editBody((b) => { b.mass_kg = v; })))),
      this.err.el,
      h('div', { class: 'actions' }, this.replayBtn, this.optimizeBtn,
        h('label', { class: 'toggle', title: 'Optimize only the loop range ([ and ] on the timeline)' }, this.rangeBox, 'only the loop range')),
      this.actionNote);

    view.onGizmoChange = (target, obj, done) => this.fromGizmo(target, obj, done);
    const onKey = (e: KeyboardEvent) => {
      if (isTyping(e) || !(e.ctrlKey || e.metaKey)) return;
      const k = e.key.toLowerCase();
      if (k === 'z' && !e.shiftKey) { e.preventDefault(); this.undo(); }
      else if ((k === 'z' && e.shiftKey) || k === 'y') { e.preventDefault(); this.redo(); }
    };
    document.addEventListener('keydown', onKey);
    this.off.push(() => document.removeEventListener('keydown', onKey), s.on('job', () => { this.updateButtons(); this.renderFocal(); }),
      s.on('loop', () => this.updateButtons()), s.on('result', () => this.render()), s.on('settings', () => this.renderFocal()),
      s.on('detections', () => this.renderFocal()));
  }

  async load() {
    const pid = this.s.projectId;
    const [sc, b] = await Promise.all([request<any>('GET', `/api/projects/${pid}/scene`), request<any>('GET', `/api/projects/${pid}/body`)]);
    this.s.scene = sc.data.scene ?? {};
    this.s.sceneVersion = sc.data.version;
    this.s.bodySize = b.data.body ?? {};
    this.s.bodyVersion = b.data.version;
    this.render();
    this.s.emit('scene');
  }

  private snapshot(): Snapshot { return structuredClone({ scene: this.s.scene, body: this.s.bodySize }); }

  edit(f: (sc: Scene) => void) {
    this.undoStack.push(this.snapshot());
    this.redoStack = [];
    const sc = structuredClone(this.s.scene);
    f(sc);
    this.s.scene = sc;
    this.dirtyScene = true;
    this.changed();
  }

  private editBody(f: (b: BodySize) => void) {
    this.undoStack.push(this.snapshot());
    this.redoStack = [];
    const b = structuredClone(this.s.bodySize);
    f(b);
    this.s.bodySize = b;
    this.dirtyBody = true;
    this.changed();
  }

  private changed() {
    this.render();
    this.s.emit('scene');
    this.scheduleSave();
  }

  undo() { this.swap(this.undoStack, this.redoStack); }
  redo() { this.swap(this.redoStack, this.undoStack); }

  private swap(from: Snapshot[], to: Snapshot[]) {
    const snap = from.pop();
    if (!snap) return;
    to.push(this.snapshot());
    if (JSON.stringify(snap.scene) !== JSON.stringify(this.s.scene)) this.dirtyScene = true;
    if (JSON.stringify(snap.body) !== JSON.stringify(this.s.bodySize)) this.dirtyBody = true;
    this.s.scene = snap.scene;
    this.s.bodySize = snap.body;
    this.changed();
  }

  private scheduleSave() {
    this.saveState.textContent = 'saving…';
    this.saveState.className = 'save-state dim';
    clearTimeout(this.saveTimer);
    this.saveTimer = window.setTimeout(() => { this.saving = this.saving.then(() => this.save()); }, 250);
  }

  /** Wait for edits to reach the server (before Replay and Optimize). */
  async flush() {
    if (this.saveTimer) { clearTimeout(this.saveTimer); this.saveTimer = 0; this.saving = this.saving.then(() => this.save()); }
    await this.saving;
  }

  private async save() {
    this.saveTimer = 0;
    const pid = this.s.projectId;
    try {
      if (this.dirtyScene) {
        this.dirtyScene = false;
        this.s.sceneVersion = await this.put(`/api/projects/${pid}/scene`, this.s.scene, () => this.s.sceneVersion, 'scene');
      }
      if (this.dirtyBody) {
        this.dirtyBody = false;
        this.s.bodyVersion = await this.put(`/api/projects/${pid}/body`, this.s.bodySize, () => this.s.bodyVersion, 'body');
      }
      this.saveState.textContent = 'saved';
      this.saveState.className = 'save-state dim';
      this.err.show(null);
      this.markField(null);
    } catch (e) {
      this.saveState.textContent = 'not saved';
      this.saveState.className = 'save-state bad';
      this.err.show(`Not saved: ${errorText(e)}`);
      this.markField(e instanceof ApiError ? e.field : null);
    }
  }

  /** PUT with If-Match; on a version conflict (another tab saved in between) take the server's version and write ours on top. */
  private async put(path: string, doc: unknown, version: () => number, kind: string): Promise<number> {
    try {
      const r = await request<any>('PUT', path, doc, { 'If-Match': `"${version()}"` });
      return r.data.version;
    } catch (e) {
      if (e instanceof ApiError && e.status === 409) {
        const cur = await request<any>('GET', path);
        const r = await request<any>('PUT', path, doc, { 'If-Match': `"${cur.data.version}"` });
        this.actionNote.textContent = `another window had changed the ${kind}; your edit was saved over it`;
        return r.data.version;
      }
      throw e;
    }
  }

  private markField(field: string | null) {
    this.inputs.forEach((inp) => inp.classList.remove('invalid'));
    if (!field) return;
    const map: Record<string, string> = { 'ground.height_m': 'ground-height', 'ground.tilt_deg': 'ground-tilt-x', 'ground.lateral_friction': 'friction',
      'ground.rolling_friction': 'rolling-friction', 'ground.spinning_friction': 'spinning-friction', 'ground.restitution': 'restitution',
      'ground.contact_stiffness': 'stiffness', 'ground.contact_damping': 'damping', height_m: 'body-height', mass_kg: 'body-mass' };
    const key = Object.keys(map).find((k) => field === k || field.startsWith(k + '.'));
    const inp = key ? this.inputs.get(map[key]) : undefined;
    if (inp) {
      inp.classList.add('invalid');
      inp.parentElement!.after(this.err.el); // the message next to what caused it
    }
  }

  private render() {
    const sc = this.s.scene, g = { ...DEFAULT_GROUND, ...(sc.ground ?? {}) } as any;
    const set = (id: string, v: number | null | undefined) => {
      const inp = this.inputs.get(id)!;
      if (document.activeElement === inp) return;
      const txt = v == null ? '' : String(Math.round(v * 1e4) / 1e4);
      if (inp.value !== txt) inp.value = txt;
    };
    set('ground-height', g.height_m);
    set('ground-tilt-x', g.tilt_deg?.[0] ?? 0);
    set('ground-tilt-z', g.tilt_deg?.[1] ?? 0);
    for (const [k, id] of FIELDS) set(id, g[k]);
    set('body-height', this.s.bodySize.height_m ?? null);
    set('body-mass', this.s.bodySize.mass_kg ?? null);
    const est = this.s.body;
    if (est) {
      this.inputs.get('body-height')!.placeholder = `${est.height_m.toFixed(2)} (estimated)`;
      this.inputs.get('body-mass')!.placeholder = `${est.mass_kg.toFixed(1)} (estimated)`;
    }
    const match = Object.entries(PRESETS).find(([, p]) => FIELDS.every(([k]) => (p[k] ?? null) === (g[k] ?? null)));
    this.preset.value = match ? match[0] : '';
    this.renderObstacles();
    this.renderFocal();
    this.undoBtn.disabled = !this.undoStack.length;
    this.redoBtn.disabled = !this.redoStack.length;
  }

  /** The focal length the result shown was made with, the one the settings give, and the controls. */
  private renderFocal() {
    const s = this.s, [w, hgt] = s.imageSize, cam = s.camera, given = s.focalPx;
    this.focalInfo.textContent = cam ? focalText(cam, w, hgt) : 'fx: estimated by the kinematic stage (Reconstruct)';
    this.focalInfo.title = cam?.focal?.interval_px ? `68 % interval ${cam.focal.interval_px.map(Math.round).join('–')} px` : '';
    if (document.activeElement !== this.focalInput && !this.focalErr.el.textContent) {
      const txt = given == null ? '' : String(given);
      if (this.focalInput.value !== txt) this.focalInput.value = txt;
    }
    this.focalInput.placeholder = cam ? `${Math.round(cam.fx)} px, or 60°` : 'px, or 60°';
    this.focalInput.title = `the real focal length in pixels (${focalRangeText(w, hgt)} on this ${w}×${hgt} video), or a diagonal field of view such as 60°`;
    const busy = this.focalSaving || s.jobs.some((j) => isActive(j.state));
    const running = s.jobs.some((j) => (j.kind === 'kinematic' || j.kind === 'physics') && isActive(j.state));
    this.focalApply.disabled = busy;
    this.focalEstimate.disabled = busy || given == null;
    this.focalApply.title = busy ? 'waits for the running job' : 'Give this focal length and reconstruct again';
    this.focalEstimate.title = given == null ? 'the focal length is estimated' : busy ? 'waits for the running job' : 'Estimate the focal length again and reconstruct';
    // the settings ask for another focal length than the result shown was made with (a camera the
    // detections file gives is what "estimated" keeps)
    const shownGiven = cam && cam.estimated === false ? cam.fx : null;
    const fileGiven = !!s.detCamera && s.detCamera.estimated !== true;
    const pending = !!cam && (given == null ? shownGiven != null && !fileGiven : shownGiven == null || Math.abs(shownGiven - given) > 0.05);
    let note = '';
    if (pending) {
      const what = given == null ? 'the estimated focal length' : `fx ${given} px (given)`;
      note = running ? `reconstructing with ${what}; the result shown stays until the new one arrives` : `the next Reconstruct uses ${what}`;
    }
    if (this.focalNote.textContent !== note) this.focalNote.textContent = note;
  }

  private async applyFocal() {
    const [w, hgt] = this.s.imageSize;
    const r = parseFocal(this.focalInput.value, w, hgt);
    if ('error' in r) {
      this.focalErr.show(r.error);
      this.focalInput.classList.add('invalid');
      return;
    }
    await this.saveFocal(r.px);
  }

  private async useEstimate() { await this.saveFocal(null); }

  private async saveFocal(px: number | null) {
    this.focalErr.show(null);
    this.focalInput.classList.remove('invalid');
    this.focalSaving = true;
    this.renderFocal();
    try {
      await this.flush(); // scene and body edits first: the run uses what is saved
      await this.run.setFocal(px);
      this.focalInput.value = px == null ? '' : String(px);
    } catch (e) {
      this.focalErr.show(`Not saved: ${errorText(e)}`);
      this.focalInput.classList.add('invalid');
    } finally {
      this.focalSaving = false;
      this.renderFocal();
    }
  }

  private renderObstacles() {
    const obs = this.s.scene.obstacles ?? [];
    if (!obs.length) { this.obsList.replaceChildren(h('li', { class: 'empty dim' }, 'none: add a box or a chair')); return; }
    const items = obs.map((o, i) => {
      const vec = (key: 'center_m' | 'half_extents_m', label: string) => h('div', { class: 'vec' }, h('span', { class: 'dim' }, label),
        ...[0, 1, 2].map((c) => {
          const inp = h('input', { type: 'number', step: 0.01, value: String(Math.round(o[key][c] * 1000) / 1000),
            'aria-label': `${o.name ?? 'box'} ${label} ${'xyz'[c]}`, min: key === 'half_extents_m' ? 0.005 : -100,
            max: key === 'half_extents_m' ? 20 : 100, 'data-field': `${key}.${c}` }) as HTMLInputElement;
          inp.addEventListener('change', () => {
            const v = Number(inp.value);
            if (!Number.isFinite(v) || (key === 'half_extents_m' && v <= 0)) { this.err.show(`${label} ${'xyz'[c]} must be a ${key === 'half_extents_m' ? 'positive ' : ''}number`); return; }
            this.edit((sc) => { sc.obstacles![i][key][c] = v; });
          });
          return inp;
        }));
      const turn = () => {
        const inp = h('input', { type: 'number', step: 5, min: -180, max: 180, value: String(o.rotation_deg?.[1] ?? 0),
          'aria-label': `${o.name ?? 'box'} turn about the vertical, degrees` }) as HTMLInputElement;
        inp.addEventListener('change', () => {
          const v = Number(inp.value);
          if (!Number.isFinite(v)) { this.err.show('turn must be a number of degrees'); return; }
          this.edit((sc) => { const r = sc.obstacles![i].rotation_deg ?? [0, 0, 0]; sc.obstacles![i].rotation_deg = [r[0], v, r[2]]; });
        });
        return h('div', { class: 'vec' }, h('span', { class: 'dim' }, 'turn °'), inp);
      };
      const del = h('button', { testid: 'obstacle-delete', class: 'icon small', title: 'Delete this obstacle', 'aria-label': `Delete ${o.name ?? 'box'}` }, '✕');
      del.addEventListener('click', (e) => {
        e.stopPropagation();
        if (this.selected === i) this.select(null);
        this.expanded = new Set([...this.expanded].filter((k) => k !== i).map((k) => (k > i ? k - 1 : k)));
        this.edit((sc) => { sc.obstacles!.splice(i, 1); if (!sc.obstacles!.length) delete sc.obstacles; });
      });
      // one line each (name and size); a click on it shows the numbers
      const open = this.expanded.has(i) || this.selected === i;
      const size = o.half_extents_m.map((v) => String(Math.round(v * 200) / 100)).join('×');
      const toggle = h('button', { class: 'oi-toggle', 'aria-expanded': String(open), title: open ? 'Hide the numbers' : 'Show centre, size and turn',
        onclick: () => { if (this.expanded.has(i)) this.expanded.delete(i); else this.expanded.add(i); this.renderObstacles(); } },
        h('span', { class: 'dim' }, open ? '▾' : '▸'), h('span', { class: 'oi-name' }, o.name ?? `box ${i + 1}`), h('span', { class: 'oi-size dim mono' }, `${size} m`));
      const li = h('li', { class: `obstacle-item${this.selected === i ? ' selected' : ''}${open ? ' open' : ''}`, testid: 'obstacle-item', 'data-index': String(i) },
        h('div', { class: 'oi-head' }, toggle, h('span', { class: 'grow' }),
          h('button', { class: 'chip small', title: 'Move it with the gizmo', onclick: () => this.select(this.selected === i ? null : i) }, this.selected === i ? 'done' : 'move'), del),
        ...(open ? [vec('center_m', 'centre'), vec('half_extents_m', 'half size'), turn()] : []));
      return li;
    });
    this.obsList.replaceChildren(...items);
  }

  private select(i: number | null) {
    this.selected = i;
    if (i != null) { this.setGizmoPressed(false); this.view.attachGizmo(i, 'translate'); }
    else this.view.attachGizmo(null);
    this.renderObstacles();
  }

  private personAt(): [number, number] {
    const t = this.s.tracks.kinematic ?? this.s.physicsTrack();
    const f = this.s.frame;
    if (t?.have[f]) return [t.jointsWorld[f * t.J * 3], t.jointsWorld[f * t.J * 3 + 2]];
    return [0, 0];
  }

  addBox() {
    const [x, z] = this.personAt();
    const n = (this.s.scene.obstacles?.length ?? 0) + 1;
    this.expanded.add(n - 1);
    this.edit((sc) => { (sc.obstacles ??= []).push({ type: 'box', name: `box ${n}`, center_m: [r3(x + 0.7), 0.2, r3(z)], half_extents_m: [0.2, 0.2, 0.2] }); });
  }

  addChair() {
    const [x0, z0] = this.personAt();
    const x = r3(x0 + 0.8), z = r3(z0);
    const parts: Obstacle[] = [
      { type: 'box', name: 'chair seat', center_m: [x, 0.44, z], half_extents_m: [0.22, 0.025, 0.22] },
      { type: 'box', name: 'chair back', center_m: [x, 0.72, r3(z + 0.2)], half_extents_m: [0.22, 0.25, 0.02] },
      ...[[-1, -1], [1, -1], [-1, 1], [1, 1]].map(([sx, sz], k) => ({ type: 'box' as const, name: `chair leg ${k + 1}`,
        center_m: [r3(x + sx * 0.19), 0.21, r3(z + sz * 0.19)] as [number, number, number], half_extents_m: [0.02, 0.21, 0.02] as [number, number, number] })),
    ];
    this.edit((sc) => { (sc.obstacles ??= []).push(...parts); });
  }

  private setGizmoPressed(on: boolean) {
    this.gizmoBtn.setAttribute('aria-pressed', String(on));
    this.gizmoBtn.classList.toggle('on', on);
  }

  private toggleGizmo() {
    const on = this.gizmoBtn.getAttribute('aria-pressed') !== 'true';
    this.setGizmoPressed(on);
    if (on) { this.selected = null; this.renderObstacles(); this.view.attachGizmo('ground', this.gizmoMode.value as any); }
    else this.view.attachGizmo(null);
  }

  private fromGizmo(target: 'ground' | number, obj: any, done: boolean) {
    if (target === 'ground') {
      const hgt = r3(obj.position.y);
      const tx = Math.round(((obj.rotation.x * 180) / Math.PI) * 10) / 10;
      const tz = Math.round(((obj.rotation.z * 180) / Math.PI) * 10) / 10;
      this.inputs.get('ground-height')!.value = String(hgt);
      this.inputs.get('ground-tilt-x')!.value = String(tx);
      this.inputs.get('ground-tilt-z')!.value = String(tz);
      if (done) this.edit((sc) => {
        const g = (sc.ground ??= {});
        g.height_m = Math.max(-2, Math.min(2, hgt));
        g.tilt_deg = [Math.max(-45, Math.min(45, tx)), Math.max(-45, Math.min(45, tz))];
      });
    } else if (done) {
      this.edit((sc) => { const o = sc.obstacles?.[target]; if (o) o.center_m = [r3(obj.position.x), r3(obj.position.y), r3(obj.position.z)]; });
    }
  }

  private updateButtons() {
    const active = this.s.jobs.some((j) => isActive(j.state)) || isActive(this.s.job?.state);
    const physics = this.s.jobs.some((j) => j.kind === 'physics' && isActive(j.state)) || isActive(this.s.job?.state);
    // a run replaces what a replay showed: its note goes
    if (physics && this.replayNote) { this.replayNote = false; this.actionNote.textContent = ''; }
    this.replayBtn.disabled = !this.s.project?.physics_job || physics || this.replaying;
    this.replayBtn.title = physics ? 'Replay waits for the physics run to end' : this.s.project?.physics_job ? 'Simulate the current controls under this scene and body (no optimization)' : 'Replay needs a finished physics reconstruction';
    this.optimizeBtn.disabled = !!active;
    this.rangeBox.disabled = !this.s.loop;
    this.rangeBox.parentElement!.title = this.s.loop ? `Optimize only frames ${this.s.loop.start}–${this.s.loop.end}` : 'Set a loop range first ([ and ] on the timeline)';
  }

  private async replay() {
    this.err.show(null);
    this.replayBtn.disabled = true;
    this.replaying = true;
    this.replayNote = false;
    this.actionNote.textContent = 'replaying…';
    const s = this.s;
    s.loading++; // seek() waits for the replayed track
    try {
      await this.flush();
      const r = await postJson<any>(`/api/projects/${this.s.projectId}/replay`);
      const t = await loadTrack(s.projectId, 'replay', s.nFrames, s.jointNames.length || 20, LINK_NAMES.length - 1);
      if (t) { s.tracks.replay = t; s.physicsSource = 'replay'; s.emit('tracks'); }
      this.actionNote.textContent = `replayed under scene v${r.versions?.scene ?? '?'} in ${Number(r.wall_s).toFixed(2)} s (no optimization); the physics body shows the replay`;
      this.replayNote = true;
    } catch (e) {
      this.actionNote.textContent = '';
      this.err.show(`Replay: ${errorText(e)}`);
    } finally { s.loading--; this.replaying = false; this.updateButtons(); }
  }

  private async optimize() {
    this.err.show(null);
    await this.flush();
    const range = this.rangeBox.checked && this.s.loop ? [this.s.loop.start, this.s.loop.end] as [number, number] : undefined;
    this.replayNote = false;
    this.actionNote.textContent = range ? `optimizing frames ${range[0]}–${range[1]}, warm-started from the stored controls` : 'optimizing all frames';
    await this.run.runPhysics(range);
  }

  dispose() {
    clearTimeout(this.saveTimer);
    this.off.forEach((f) => f());
  }
}

const r3 = (v: number) => Math.round(v * 1000) / 1000;
