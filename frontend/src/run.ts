// Run and stream: loads what the project has, starts jobs (detect on a new video; Reconstruct =
// kinematic then physics; Optimize a range), follows the project's event stream (reconnecting
// with Last-Event-ID) and draws each finished window the moment it arrives.
import { h, errorBox } from './dom';
import { getJson, postJson, request, errorText, ApiError } from './api';
import { StreamClient, type StreamStatus } from './sse';
import type { Job, Studio, SubjectPick } from './state';
import { isActive, isResumable, isTerminal, type JobEventData } from './jobs';
import type { FinishedWindow, JobEvent, JobKind } from './generated/events';
import { TrackData, fillWindow, loadTrack } from './tracks';
import { windowStates, etaText, observedFromDetections, unobservedRuns } from './timeline-math';
import { LINK_NAMES, RESULT_JOINTS } from './skeleton';
import { invertRigid } from './projection';
import { linkFrames, centreOfMass, type FkLink } from './fk';

const Q = LINK_NAMES.length - 1; // joint rotations per frame (every non-root link)

export class RunController {
  readonly el: HTMLElement;
  private progress: HTMLElement;
  private cancelBtn: HTMLButtonElement;
  private reconstructBtn: HTMLButtonElement;
  private resumeBtn: HTMLButtonElement;
  private conn: HTMLElement;
  readonly err = errorBox();
  stream: StreamClient | null = null;
  private terminalAtLoad = new Set<string>();
  private jobs = new Map<string, Job>();
  private pendingPhysics: { frames?: [number, number] } | null = null;
  private doneWindows = new Set<number>();
  private filling = new Map<number, Promise<void>>();
  private loadedPhysicsJob: string | null = null;
  private disposed = false;
  private settings: any = {};
  private settingsVersion = 0;
  private kinematicStale = false;
  private pickJob: string | null = null; // the detect job of a subject picked on the video // the trim changed since the kinematic result was made

  constructor(private s: Studio) {
    this.progress = h('span', { class: 'run-progress mono', testid: 'run-progress' }, '');
    this.cancelBtn = h('button', { testid: 'cancel', class: 'ghost', disabled: true, onclick: () => this.cancel() }, 'Cancel') as HTMLButtonElement;
    this.reconstructBtn = h('button', { testid: 'reconstruct', class: 'primary', onclick: () => this.runPhysics() }, 'Reconstruct') as HTMLButtonElement;
    this.resumeBtn = h('button', { testid: 'resume', class: 'ghost', hidden: true, onclick: () => this.resume(),
      title: 'Continue the physics job after its last finished window' }, 'Resume') as HTMLButtonElement;
    this.conn = h('span', { class: 'conn dim', title: 'event stream' }, '');
    this.el = h('div', { class: 'run-bar' }, this.reconstructBtn, this.cancelBtn, this.resumeBtn, this.progress, this.conn, this.err.el);
  }

  // --- loading -----------------------------------------------------------------------------------
  async load() {
    const s = this.s;
    const { jobs } = await getJson<{ jobs: Job[] }>(`/api/projects/${s.projectId}/jobs`);
    s.jobs = jobs;
    for (const j of jobs) {
      this.jobs.set(j.id, j);
      if (isTerminal(j.state)) this.terminalAtLoad.add(j.id);
    }
    const p = s.project;
    await this.loadSettings().catch(() => undefined);
    if (p.has_detections) await this.loadDetections();
    if (p.has_kinematic || p.physics_job) await this.loadResult();
    // the latest physics job is the one the timeline shows
    const phys = jobs.filter((j) => j.kind === 'physics').pop() ?? null;
    if (phys) {
      this.setJob(phys);
      if (isActive(phys.state) || (phys.state !== 'done' && !p.physics_job)) await this.loadFinishedWindows(phys);
      else if (phys.state !== 'done') { // stopped beside an earlier result: mark its finished windows, show the result
        const { windows } = await getJson<{ windows: FinishedWindow[] }>(`/api/projects/${s.projectId}/jobs/${phys.id}/windows`);
        windows.forEach((w) => this.doneWindows.add(w.window));
      } else if (phys.plan) phys.plan.forEach((w) => this.doneWindows.add(w.window));
      this.updateWindows();
      if (phys.state === 'failed') this.err.show(`The physics job failed: ${phys.error}`);
    }
    const detect = jobs.filter((j) => j.kind === 'detect').pop();
    if (p.video && !p.has_detections && (!detect || detect.state === 'cancelled' || detect.state === 'interrupted')) {
      this.start({ kind: 'detect' }).catch(() => undefined);
    } else if (detect?.state === 'failed' && !p.has_detections) {
      this.err.show(`Detection on the server failed: ${detect.error}`);
    }
    this.updateProgress();
    this.openStream();
  }

  async loadDetections() {
    const s = this.s;
    const det = await getJson<any>(`/api/projects/${s.projectId}/detections`);
    const T = det.frames.length, K = det.frames[0]?.keypoints.length ?? 0;
    const a = new Float32Array(s.nFrames * K * 3);
    for (let f = 0; f < Math.min(T, s.nFrames); f++) {
      const kp = det.frames[f].keypoints;
      for (let k = 0; k < K; k++) { a[(f * K + k) * 3] = kp[k][0]; a[(f * K + k) * 3 + 1] = kp[k][1]; a[(f * K + k) * 3 + 2] = kp[k][2]; }
    }
    s.detLayout = det.layout;
    s.detK = K;
    s.detections = a;
    s.detSubject = det.source?.subject ?? null;
    s.detCamera = det.camera ?? null;
    if (!s.camera && det.camera) s.camera = det.camera;
    s.emit('detections');
    if (!s.coverage.fromResult) {
      const gaps = unobservedRuns(observedFromDetections(a, K, s.nFrames)).map((g) => ({ ...g, bridged: null }));
      s.coverage = { ...s.coverage, gaps };
      s.emit('coverage');
    }
  }

  /** The project's trim range (settings.trim), given focal length (settings.focal_px) and the version of its settings. */
  async loadSettings() {
    const r = await request<{ version: number; settings: any }>('GET', `/api/projects/${this.s.projectId}/settings`);
    this.settingsVersion = r.data.version;
    this.settings = r.data.settings ?? {};
    const trim = Array.isArray(this.settings.trim) ? this.settings.trim as [number, number] : null;
    this.s.coverage = { ...this.s.coverage, trim };
    this.s.focalPx = typeof this.settings.focal_px === 'number' ? this.settings.focal_px : null;
    this.s.emit('coverage');
    this.s.emit('settings');
  }

  /** Store a change of the settings (PUT with If-Match; when another tab saved in between, the change goes
   *  on top of its settings). The kinematic stage depends on what changes here: the next run redoes it. */
  private async saveSettings(change: (doc: any) => void) {
    const put = (version: number, doc: any) => request<{ version: number; settings: any }>('PUT',
      `/api/projects/${this.s.projectId}/settings`, doc, { 'If-Match': `"${version}"` });
    const doc = { ...this.settings };
    change(doc);
    let r: Awaited<ReturnType<typeof put>>;
    try { r = await put(this.settingsVersion, doc); } catch (e) {
      if (!(e instanceof ApiError && e.status === 409)) throw e;
      await this.loadSettings();
      const again = { ...this.settings };
      change(again);
      r = await put(this.settingsVersion, again);
    }
    this.settingsVersion = r.data.version;
    this.settings = r.data.settings ?? doc;
    this.kinematicStale = true;
  }

  /** Reconstruct only frames [first, last] (null: the whole video): stored in the project's settings
   *  (kept across reloads); the next Reconstruct runs the kinematic stage again for it. */
  async setTrim(range: [number, number] | null) {
    this.err.show(null);
    try {
      await this.saveSettings((doc) => { if (range) doc.trim = range; else delete doc.trim; });
      this.s.coverage = { ...this.s.coverage, trim: range };
      this.s.emit('coverage');
      this.updateProgress();
    } catch (e) {
      this.err.show(`Trim: ${errorText(e)}`);
    }
  }

  /** Give the camera's focal length in pixels (null: estimate it), stored as settings.focal_px, and
   *  reconstruct again: the kinematic stage, then the physics (the detections stay). What is shown stays
   *  until the new result replaces it. Throws what the server refused (an ApiError naming focal_px). */
  async setFocal(px: number | null) {
    await this.saveSettings((doc) => { if (px != null) doc.focal_px = px; else delete doc.focal_px; });
    this.s.focalPx = px;
    this.s.emit('settings');
    this.updateProgress();
    await this.runPhysics();
  }

  /** The result's summary (camera, extrinsics, windows, contacts), the body and the tracks' arrays. */
  async loadResult() { return this.s.track(this.loadResultNow()); }

  private async loadResultNow() {
    const s = this.s, pid = s.projectId;
    const r = await getJson<any>(`/api/projects/${pid}/result?summary=1`);
    s.camera = r.camera;
    s.T_world_cam = r.T_world_cam ?? null;
    s.T_cam_world = r.T_world_cam ? invert(r.T_world_cam) : null;
    s.groundCam = r.ground ?? null;
    s.jointNames = r.joint_names ?? RESULT_JOINTS;
    s.metrics = r.metrics ?? null;
    if (r.coverage) {
      const c = r.coverage;
      s.coverage = { ...s.coverage, gaps: c.gaps.map((g: any) => ({ first: g.first, last: g.last, bridged: g.bridged })),
        pieces: c.pieces.map((p: any) => ({ first: p.first, last: p.last })), fromResult: true };
      s.emit('coverage');
    }
    const J = s.jointNames.length;
    s.body = await getJson(`/api/projects/${pid}/body_description`);
    const kin = await loadTrack(pid, 'kinematic', s.nFrames, J, Q);
    if (kin) s.tracks.kinematic = kin;
    const pc = r.tracks?.physics;
    if (pc) {
      const phys = await loadTrack(pid, 'physics', s.nFrames, J, Q, pc.contacts);
      if (phys) { s.tracks.physics = phys; s.physicsSource = 'physics'; this.loadedPhysicsJob = s.project.physics_job; }
    }
    if (Array.isArray(r.windows) && pc) {
      s.windowLoss = r.windows.map((w: any, k: number) => ({ window: k, start: w.start, loss: w.loss?.total ?? NaN }));
    }
    s.emit('result');
    s.emit('body');
    s.emit('tracks');
  }

  private async loadFinishedWindows(job: Job) {
    const { windows } = await getJson<{ windows: FinishedWindow[] }>(`/api/projects/${this.s.projectId}/jobs/${job.id}/windows`);
    await Promise.all(windows.map((w) => this.onWindow(job.id, w)));
  }

  // --- jobs ----------------------------------------------------------------------------------------
  private async start(body: { kind: JobKind; frames?: [number, number]; subject?: SubjectPick }): Promise<Job> {
    let job = await postJson<Job>(`/api/projects/${this.s.projectId}/jobs`, body);
    const seen = this.jobs.get(job.id);
    if (seen) { // its events came before this answer: they are newer than the answer's state
      Object.assign(seen, { kind: job.kind, plan: job.plan, frames: job.frames });
      job = seen;
    } else this.jobs.set(job.id, job);
    if (job.kind === 'physics') this.setJob(job);
    this.updateProgress();
    return job;
  }

  /** Reconstruct (all frames) or Optimize a range: detections, kinematic stage, then physics. */
  async runPhysics(frames?: [number, number]) {
    const s = this.s;
    this.err.show(null);
    try {
      if (!s.project.has_detections) {
        this.pendingPhysics = { frames };
        const active = [...this.jobs.values()].find((j) => j.kind === 'detect' && isActive(j.state));
        if (!active) await this.start({ kind: 'detect' });
        this.updateProgress();
        return;
      }
      const kinActive = [...this.jobs.values()].some((j) => j.kind === 'kinematic' && isActive(j.state));
      if ((!s.project.has_kinematic || this.kinematicStale) && !kinActive) { await this.start({ kind: 'kinematic' }); this.kinematicStale = false; }
      await this.start(frames ? { kind: 'physics', frames } : { kind: 'physics' });
    } catch (e) {
      this.err.show(errorText(e));
    }
  }

  /** Detect again following the person picked on the video (a detect job under way is replaced). */
  async pickSubject(subject: SubjectPick) {
    const s = this.s;
    this.err.show(null);
    const active = [...this.jobs.values()].filter((j) => isActive(j.state));
    if (active.some((j) => j.kind !== 'detect')) {
      this.err.show('Wait for the running job to finish (or cancel it) before picking another person.');
      return;
    }
    s.pickedSubject = subject;
    s.emit('detections');
    try {
      for (const j of active) {
        try { await postJson(`/api/projects/${s.projectId}/jobs/${j.id}/cancel`); } catch (e) {
          if (!(e instanceof ApiError && e.status === 409)) throw e;
        }
      }
      this.pickJob = (await this.start({ kind: 'detect', subject })).id;
    } catch (e) {
      s.pickedSubject = null;
      s.emit('detections');
      this.err.show(`Picking the subject: ${errorText(e)}`);
    }
  }

  async cancel() {
    const active = [...this.jobs.values()].filter((j) => isActive(j.state));
    this.pendingPhysics = null;
    for (const j of active) {
      try { await postJson(`/api/projects/${this.s.projectId}/jobs/${j.id}/cancel`); } catch (e) {
        if (!(e instanceof ApiError && e.status === 409)) this.err.show(errorText(e));
      }
    }
  }

  async resume() {
    const job = this.s.job;
    if (!job) return;
    this.err.show(null);
    try {
      const j = await postJson<Job>(`/api/projects/${this.s.projectId}/jobs/${job.id}/resume`);
      this.terminalAtLoad.delete(job.id);
      if (j.state && job.state !== 'running') job.state = j.state;
      this.updateWindows();
      this.updateProgress();
    } catch (e) { this.err.show(errorText(e)); }
  }

  private setJob(job: Job) {
    const s = this.s;
    const isNew = s.job?.id !== job.id;
    s.job = job;
    if (isNew) {
      this.doneWindows = new Set();
      this.filling = new Map();
      const fresh = isActive(job.state);
      // a new whole-clip run fills a fresh physics track window by window; a range run, or a
      // stopped run beside an earlier result, fills the track that is there
      if ((fresh && !job.frames) || !s.tracks.physics) {
        s.tracks.physics = new TrackData(s.nFrames, (s.jointNames.length || RESULT_JOINTS.length), Q);
        s.physicsSource = 'physics';
        if (fresh) s.windowLoss = [];
        s.emit('tracks');
      }
      if (job.frames && job.plan) {
        // windows outside the range keep their results
        for (const w of job.plan) if (w.keep_end <= job.frames[0] || w.start >= job.frames[1]) this.doneWindows.add(w.window);
      }
    }
    this.updateWindows();
  }

  private updateWindows() {
    const s = this.s, job = s.job;
    if (!job?.plan) { s.windows = []; s.emit('windows'); return; }
    const running = job.state === 'running' ? (job.progress?.window ?? null) : null;
    const done = job.state === 'done' ? new Set(job.plan.map((w) => w.window)) : this.doneWindows;
    s.windows = windowStates(job.plan, done, running, job.state === 'running');
    s.emit('windows');
  }

  // --- the stream ----------------------------------------------------------------------------------
  private openStream() {
    this.stream = new StreamClient<JobEventData>(`/api/projects/${this.s.projectId}/events`.replace(/^/, basePrefix()), {
      onEvent: (type, data, id) => this.onEvent({ id, event: type, data } as JobEvent),
      onStatus: (st: StreamStatus, e) => {
        this.conn.textContent = st === 'open' ? '' : st === 'reconnecting' ? 'reconnecting…' : st === 'connecting' ? 'connecting…' : '';
        this.conn.title = e ? `event stream: ${e.message}` : 'event stream';
      },
    }).start();
  }

  private onEvent(ev: JobEvent) {
    if (this.disposed) return;
    const d = ev.data, type = ev.event;
    const jid = d.job_id;
    if (!jid || this.terminalAtLoad.has(jid)) return; // history of jobs already loaded
    const kind = 'kind' in d ? d.kind : undefined, state = 'state' in d ? d.state : undefined;
    let job = this.jobs.get(jid);
    if (!job) { job = { id: jid, kind: kind ?? '?', state: 'queued' }; this.jobs.set(jid, job); this.refreshJob(jid); }
    if (kind && job.kind === '?') job.kind = kind;
    if (state) job.state = state;
    if (ev.event === 'progress') {
      job.progress = ev.data;
      if (job.kind === 'physics' && this.s.job?.id === jid) this.updateWindows();
    } else if (ev.event === 'window') {
      this.onWindow(jid, ev.data);
    } else if (ev.event === 'done') {
      this.onDone(job);
    } else if (ev.event === 'failed') {
      this.err.show(`The ${job.kind} job failed: ${ev.data.error ?? 'unknown error'}`);
      this.pendingPhysics = null;
      if (job.kind === 'detect') this.endPick();
    } else if (ev.event === 'cancelled') {
      this.pendingPhysics = null;
      if (jid === this.pickJob) this.endPick();
    }
    if ((type === 'cancelled' || type === 'failed' || type === 'interrupted') && job.kind === 'physics' && this.s.job?.id === jid) {
      // a stopped run that finished no window: show the earlier result again
      const prev = this.s.project?.physics_job;
      if (prev && prev !== jid && this.doneWindows.size === 0) this.loadResult().catch((e) => this.err.show(errorText(e)));
    }
    if (this.s.job?.id === jid) this.updateWindows();
    this.updateProgress();
  }

  private async refreshJob(jid: string) {
    try {
      const j = await getJson<Job>(`/api/projects/${this.s.projectId}/jobs/${jid}`);
      const mine = this.jobs.get(jid);
      if (mine) Object.assign(mine, { kind: j.kind, plan: j.plan, frames: j.frames });
      if (j.kind === 'physics' && (!this.s.job || this.s.job.id !== jid)) this.setJob(mine ?? j);
      this.updateWindows();
      this.updateProgress();
    } catch { /* shown by the next event */ }
  }

  private onWindow(jid: string, w: FinishedWindow) {
    const s = this.s;
    if (s.job?.id !== jid) return;
    if (this.doneWindows.has(w.window) && !s.job.frames) return;
    this.doneWindows.add(w.window);
    s.windowLoss = s.windowLoss.filter((x) => x.window !== w.window).concat([{ window: w.window, start: w.start, loss: w.loss }])
      .sort((a, b) => a.window - b.window);
    this.updateWindows();
    const t = s.tracks.physics;
    if (!t) return;
    const p = s.track(fillWindow(t, w)).then(() => { this.windowCom(t, w.frames); s.physicsSource = 'physics'; s.emit('tracks'); })
      .catch((e) => this.err.show(`window ${w.window + 1} could not be loaded: ${errorText(e)}`));
    this.filling.set(w.window, p);
    return p;
  }

  /** The COM of a streamed window's frames (its arrays have none) from the body description. */
  private windowCom(t: TrackData, frames: [number, number]) {
    const body = this.s.body;
    if (!body || !t.hasPose) return;
    const names = body.links.map((l) => l.name);
    const links: FkLink[] = body.links.map((l) => ({ parent: l.parent ? names.indexOf(l.parent) : -1, offset: l.offset as [number, number, number] }));
    const mass = body.links.map((l) => l.mass_kg ?? 0), com = body.links.flatMap((l) => l.com ?? [0, 0, 0]);
    const pos = new Float64Array(links.length * 3), quat = new Float64Array(links.length * 4), tmp = new Float64Array(4);
    for (let f = frames[0]; f <= frames[1] && f < t.T; f++) {
      if (linkFrames(links, f, t.rootPos, t.rootQuat, t.jointQuat, t.Q, pos, quat, tmp)) centreOfMass(mass, com, pos, quat, t.com, f * 3);
    }
  }

  private async onDone(job: Job) {
    const s = this.s, pid = s.projectId;
    try {
      if (job.kind === 'detect') {
        if (s.project.has_kinematic) this.kinematicStale = true; // made from the detections before these
        s.project.has_detections = true;
        await this.loadDetections();
        this.endPick();
        if (this.pendingPhysics) { const p = this.pendingPhysics; this.pendingPhysics = null; await this.runPhysics(p.frames); }
      } else if (job.kind === 'kinematic') {
        s.project.has_kinematic = true;
        await this.loadResult();
      } else if (job.kind === 'physics') {
        s.project = await getJson(`/api/projects/${pid}`);
        if (this.loadedPhysicsJob !== s.project.physics_job) {
          await Promise.all(this.filling.values());
          await this.loadResult();
        }
      }
    } catch (e) {
      this.err.show(errorText(e));
    }
    this.updateWindows();
    this.updateProgress();
  }

  /** A picked subject's detect job has ended (done or failed): the legend shows the detections' subject again. */
  private endPick() {
    this.pickJob = null;
    if (!this.s.pickedSubject) return;
    this.s.pickedSubject = null;
    this.s.emit('detections');
  }

  private updateProgress() {
    const active = [...this.jobs.values()].filter((j) => isActive(j.state));
    this.cancelBtn.disabled = active.length === 0;
    const sj = this.s.job;
    this.resumeBtn.hidden = !(sj && isResumable(sj.state) && active.length === 0);
    this.reconstructBtn.disabled = active.length > 0;
    this.reconstructBtn.textContent = this.s.project?.physics_job ? 'Reconstruct again' : 'Reconstruct';
    const run = active.find((j) => j.state === 'running') ?? active[0];
    let text = '';
    if (run) {
      const p = run.progress;
      if (run.state === 'queued') text = `${run.kind}: queued`;
      else if (run.kind === 'physics' && p && p.n_windows) {
        const best = p.best_loss != null ? Number(p.best_loss).toPrecision(4) : '–';
        text = `window ${(p.window ?? 0) + 1} / ${p.n_windows} · iteration ${p.iteration ?? 0} / ${p.iterations ?? '?'} · best loss ${best} · ${etaText(p.eta_s)}`;
      } else if (run.kind === 'physics') text = 'physics: starting…';
      else if (run.kind === 'detect') text = p?.frames_total ? `detecting landmarks on the server · frame ${p.frames_done} / ${p.frames_total}` : 'detecting landmarks on the server…';
      else if (run.kind === 'kinematic') text = 'kinematic stage: camera, body shape, pose, ground…';
      if (this.pendingPhysics) text += ' · then reconstruct';
    } else {
      const last = [...this.jobs.values()].pop();
      const p = this.s.project;
      if (last && last.state !== 'done') text = `${last.kind} ${last.state}`;
      else if (p?.physics_job) text = 'physics reconstruction done';
      else if (p?.has_kinematic) text = 'kinematic estimate ready · optimize the physics';
      else if (p?.has_detections) text = 'landmarks detected · ready to reconstruct';
    }
    if (this.progress.textContent !== text) this.progress.textContent = text;
    this.s.jobs = [...this.jobs.values()];
    this.s.emit('job');
  }

  dispose() { this.disposed = true; this.stream?.stop(); }
}

function basePrefix(): string {
  const u = new URL('.', document.baseURI);
  return u.pathname.replace(/\/$/, '');
}

function invert(T: number[][]): number[][] { return invertRigid(T); }
