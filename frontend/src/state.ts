// The workspace's state: one object, change notifications by topic. Panels read it and listen;
// only controllers (run, editor, timeline) write it.
import type { Intrinsics } from './projection';
import type { TrackData, TrackName } from './tracks';
import type { GapSpan, LoopRange, Span, WindowInfo } from './timeline-math';
import type { Scene } from './generated/scene';
import type { BodySize } from './generated/body';
import type { JobKind, JobProgress, JobState } from './generated/events';
import type { Subject } from './generated/detections';
import type { Camera } from './generated/result';

export type Topic = 'frame' | 'tracks' | 'detections' | 'windows' | 'scene' | 'body' | 'result' | 'toggles' | 'loop'
  | 'job' | 'browser' | 'playing' | 'layout' | 'coverage' | 'settings';

/** What of the video is (to be) reconstructed: gaps with no person (bridged or cutting, from the
 *  result's `coverage`; before a result, from the detections with `bridged` unknown), the pieces of
 *  the result (null before one), and the trim range of the project's settings. */
export interface Coverage { gaps: GapSpan[]; pieces: Span[] | null; trim: [number, number] | null; fromResult: boolean }

export interface BodyLink { name: string; parent: string | null; offset: number[]; mass_kg?: number; com?: number[]; capsules: { from: number[]; to: number[]; radius: number }[] }
export interface BodyDescription { height_m: number; mass_kg: number; links: BodyLink[] }

/** A person picked on the video: frame index and pixel of the upright video (a detect job's subject). */
export interface SubjectPick { frame: number; x: number; y: number }

/** A job as GET /api/projects/{id}/jobs/{job} answers (kind '?': known from an event before its answer). */
export interface Job { id: string; kind: JobKind | '?'; state: JobState; progress?: JobProgress | null; plan?: { window: number; start: number; end: number; keep_end: number }[] | null; frames?: [number, number] | null; subject?: SubjectPick | null; error?: string | null }

export class Studio {
  projectId = '';
  project: any = null;
  name = '';
  nFrames = 0;
  fps = 30;
  imageSize: [number, number] = [0, 0];
  hasVideo = false;
  /** the camera of the result shown (its `estimated` and `focal` say how fx was found), else of the detections */
  camera: (Intrinsics & Pick<Camera, 'estimated' | 'focal'>) | null = null;
  /** the camera of the detections file (null: none; "estimated" absent or false: given by the file) */
  detCamera: (Intrinsics & Pick<Camera, 'estimated'>) | null = null;
  /** the focal length the project's settings give (settings.focal_px; null: estimated) */
  focalPx: number | null = null;
  T_world_cam: number[][] | null = null;
  T_cam_world: number[][] | null = null;
  groundCam: { normal: number[]; point: number[] } | null = null;

  frame = 0;
  playing = false;
  speed = 1;
  loop: LoopRange | null = null;

  detLayout: string | null = null;
  detections: Float32Array | null = null; // T*K*3 (x px, y px, score)
  detK = 0;
  /** the person the detections follow (their source.subject; null before detections or when not told) */
  detSubject: Subject | null = null;
  /** a subject picked on the video whose detect job has not finished yet */
  pickedSubject: SubjectPick | null = null;
  browserLandmarks: (Array<[number, number, number]> | null)[] = [];

  jointNames: string[] = [];
  tracks: Partial<Record<TrackName, TrackData>> = {};
  /** which track the 3d body and the "physics" overlay show: physics, or replay after a replay */
  physicsSource: 'physics' | 'replay' = 'physics';
  body: BodyDescription | null = null;
  metrics: Record<string, Record<string, number>> | null = null;
  windowLoss: { window: number; start: number; loss: number }[] = [];

  scene: Scene = {};
  sceneVersion = 0;
  bodySize: BodySize = { height_m: null, mass_kg: null };
  bodyVersion = 0;

  windows: WindowInfo[] = [];
  coverage: Coverage = { gaps: [], pieces: null, trim: null, fromResult: false };
  job: Job | null = null; // the physics job shown on the timeline
  jobs: Job[] = [];

  browserStatus = '';
  browserStatusShort = ''; // what fits in the legend (the full text is its tooltip)
  browserDisagreement: { meanPx: number; medianPx: number; n: number } | null = null;
  toggles = { detected: true, kinematic: true, physics: true, skeleton: true };

  /** loads in flight (tracks, windows, replays): seek() waits for them */
  loading = 0;
  overlayFrame = -1;
  videoFrame = -1;
  rendered3dFrame = -1;
  frameTimes: number[] = [];

  private listeners = new Map<Topic, Set<() => void>>();

  on(topic: Topic, f: () => void): () => void {
    let s = this.listeners.get(topic);
    if (!s) this.listeners.set(topic, (s = new Set()));
    s.add(f);
    return () => s!.delete(f);
  }

  emit(topic: Topic): void {
    this.listeners.get(topic)?.forEach((f) => f());
  }

  async track<T>(p: Promise<T>): Promise<T> {
    this.loading++;
    try { return await p; } finally { this.loading--; }
  }

  physicsTrack(): TrackData | undefined {
    return this.physicsSource === 'replay' && this.tracks.replay ? this.tracks.replay : this.tracks.physics;
  }

  dispose() { this.listeners.clear(); }
}
